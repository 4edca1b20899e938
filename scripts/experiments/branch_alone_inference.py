"""Tab. 5's "w/o Logits Optimization" row (the control branch alone, no rig solve) beside "No Control", under
inference variants: `current` (what generation does) or `textcfg` (the unconditional pass of classifier-free
guidance runs the base without the branch, so the guidance scales the control as well as the text), each
optionally under other sampling settings (`current@temperature=0.3+control_cond_scale=1`: the branch row's
guidance is `control_cond_scale`, the No Control row's `cond_scale`; `strength=2` multiplies the branch's
per-layer offsets, as ControlNet's conditioning scale).

usage: python branch_alone_inference.py THREADS DATA_DIR LIMIT REPEATS MODEL VARIANT[,VARIANT...]
(MODEL: a model folder or `-` for the bundled one; SPLIT=val for the validation split)
"""

import dataclasses
import functools
import os
import sys
import time

import torch

from maskcontrol.eval import protocols
from maskcontrol.eval.loop import run_evaluation
from maskcontrol.generation import generate, unmasking
from maskcontrol.generation.unmasking import SamplingConfig
from maskcontrol.models.control_branch import ControlBranch

original_guidance = unmasking.classifier_free_guidance


def control_guidance(model, inputs, cond, lengths, cond_scale, **batched):
    """u + s (c - u) with u the base alone on the null text and c the controlled model on the text."""
    if "control" not in batched or cond_scale == 1:
        return original_guidance(model, inputs, cond, lengths, cond_scale, **batched)
    conditional = model(inputs, cond, lengths, **batched)
    unconditional = model.base(inputs, torch.zeros_like(cond), lengths)
    return unconditional + cond_scale * (conditional - unconditional)


original_branch = ControlBranch.forward


def scaled_branch(strength):
    """The branch's per-layer offsets times `strength` (ControlNet's conditioning scale)."""

    def forward(self, *args, **kwargs):
        return [strength * offset for offset in original_branch(self, *args, **kwargs)]

    return forward


threads, data, limit, repeats, model, variants = sys.argv[1:]
tab5 = protocols.PROTOCOLS["tab5"]
rows = (protocols.Variant("No Control", control=False), protocols.Variant("Branch", schedule="none"))
branch_only = dataclasses.replace(tab5, variants=rows)
for variant in variants.split(","):
    name, _, fields = variant.partition("@")
    unmasking.classifier_free_guidance = control_guidance if name == "textcfg" else original_guidance
    changes = {}
    for field in filter(None, fields.split("+")):
        key, value = field.split("=")
        changes[key] = float(value)
    ControlBranch.forward = scaled_branch(changes.pop("strength", 1.0))
    generate.SamplingConfig = unmasking.SamplingConfig = functools.partial(SamplingConfig, **changes)
    start = time.perf_counter()
    result = run_evaluation(
        branch_only,
        data,
        model_dir=None if model == "-" else model,
        limit=int(limit),
        repeats=int(repeats),
        threads=int(threads),
        finish=False,
        split=os.environ.get("SPLIT", "test"),
        progress=False,
    )
    print(f"{variant} ({time.perf_counter() - start:.0f} s)", flush=True)
    for line in result.to_markdown().splitlines():
        if line.startswith("| No Control") or line.startswith("| Branch"):
            print("   ", line, flush=True)
