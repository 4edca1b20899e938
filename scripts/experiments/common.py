"""Shared set-up of the experiment scripts: the bench's samples, prompts and masks, a decoder-call counter,
and one loop that runs a schedule over a case and prints errors, decoder passes and time.

Every script takes THREADS CASE DATA_DIR VARIANTS (comma-separated names of its own variants). A variant is a
named schedule with `+field=value` changes, the field a path into the schedule (`latent.iterations=70`,
`latent.warm_start=False`, `tolerance=0`; values are Python literals).
"""

import ast
import dataclasses
import sys
import time

import numpy as np
import torch

from maskcontrol.eval import bench as B
from maskcontrol.generation import generate as generation
from maskcontrol.generation.pipeline import MaskControlPipeline
from maskcontrol.generation.schedule import SCHEDULES, OptimizationSchedule


def schedule_variant(variant: str) -> OptimizationSchedule:
    """`fast+latent.iterations=70+tolerance=0` -> SCHEDULES["fast"] with those fields replaced."""
    base, *changes = variant.split("+")
    schedule = SCHEDULES[base]
    for change in changes:
        path, value = change.split("=", 1)
        *outer, name = path.split(".")
        if outer:
            stage = getattr(schedule, outer[0])
            schedule = dataclasses.replace(
                schedule, **{outer[0]: dataclasses.replace(stage, **{name: ast.literal_eval(value)})}
            )
        else:
            schedule = dataclasses.replace(schedule, **{name: ast.literal_eval(value)})
    return schedule


class Experiment:
    def __init__(self, argv: list[str]):
        torch.set_num_threads(int(argv[1]))
        self.case, self.variants = argv[2], argv[4].split(",")
        self.pipe = MaskControlPipeline.from_pretrained()
        self.models = self.pipe.models
        self.samples = B.data_samples(argv[3], 5, seed=0)
        self.cond, _ = B.encode_prompts(self.pipe, [s.text for s in self.samples], seed=0)
        generator = torch.Generator().manual_seed(0)
        self.masks = {
            c.name: [B.case_mask(c, s.length, s.length, generator) for s in self.samples]
            for c in B.parse_cases(None)
        }
        self.decodes = 0
        decode = self.models.tokenizer.decode_embedding

        def counted(x):
            self.decodes += 1
            return decode(x)

        self.models.tokenizer.decode_embedding = counted
        self.real_optimize_latent = generation.optimize_latent
        self.rig = B.canonical_rig()  # the bench's finish: every case ends with the rig solve

    def run(self, name: str, schedule, optimize_latent=None, extra=lambda: "") -> None:
        """Generate every sample at batch 1 with `schedule` (and a replacement of the final-latent
        optimiser)."""
        generation.optimize_latent = optimize_latent or self.real_optimize_latent
        items = B._batches(self.samples, self.cond, self.masks[self.case], 1, 1, 0, torch.device("cpu"))
        outs, per, start = [], [], time.perf_counter()
        self.decodes = 0
        for item in items:
            out = B._generate(self.models, item, schedule, torch.device("cpu"), self.rig)[2]
            outs.append(out)
            per.append(B._errors([out], [item])["avg_err_cm"])
        seconds = (time.perf_counter() - start) / len(items)
        e = B._errors(outs, items)
        print(
            f"{self.case} {name}: avg {e['avg_err_cm']:.2f} cm max {e['max_err_cm']:.1f} "
            f">20 {e['over_20cm_pct']:.1f}% per-sample {np.round(per, 2).tolist()} "
            f"decodes/motion {self.decodes / len(items):.0f}{extra()} {seconds:.2f} s/motion",
            flush=True,
        )


def usage(doc: str) -> list[str]:
    if len(sys.argv) != 5:
        raise SystemExit(f"{doc}\nusage: python {sys.argv[0]} THREADS CASE DATA_DIR VARIANT[,VARIANT...]")
    return sys.argv
