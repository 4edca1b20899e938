"""The rig solve alone on the bench's motions, with other budgets and scalings.

Generates the bench's 5 samples of each case (pelvis at 1-5 frames, at every frame, the six standard joints at
25 % of the frames; `maskcontrol bench`'s samples and masks, batch 1, schedule `fast`) once, keeps the decoded
motions that reach the rig solve, then solves each again per variant and prints the finished motions' average
and max control error (cm), foot skating and seconds per motion.

A variant is comma-separated `RigSolveConfig` fields plus `lever_floor` (the module's LEVER_FLOOR), e.g.
  preconditioned=0,iterations=60     the unscaled solve of sessions 6-8
  iterations=45                      the default
  iterations=45,lever_floor=0.1

usage: python scripts/experiments/rig_solve_budget.py DATA VARIANT [VARIANT ...]
"""

import sys
import time

import numpy as np
import torch

from maskcontrol.eval import bench
from maskcontrol.generation import generate as generation
from maskcontrol.generation import rig_solve
from maskcontrol.generation.pipeline import MaskControlPipeline
from maskcontrol.generation.targets import ControlTensors
from maskcontrol.motion.quality import foot_skating_ratio
from maskcontrol.motion.rig import canonical_rig

CASES = ("sparse_pelvis", "dense_pelvis", "multi_joint")


def captured_inputs(data: str) -> list[dict]:
    """The rig-solve inputs of the bench's generations at batch 1."""
    captured = []
    solve = generation.solve_rig

    def spy(rig, joints, features, lengths, *, control=None, objective=None, config=None):
        captured.append(dict(joints=joints, features=features, lengths=lengths, control=control))
        return solve(rig, joints, features, lengths, control=control, objective=objective, config=config)

    generation.solve_rig = spy
    pipe = MaskControlPipeline.from_pretrained()
    samples = bench.data_samples(data, 5)
    cond = pipe.encode_text([s.text for s in samples])
    for name in CASES:
        generator = torch.Generator().manual_seed(0)
        for i, sample in enumerate(samples):
            mask = bench.case_mask(bench.CASES[name], sample.length, sample.length, generator)[None]
            control = ControlTensors(torch.as_tensor(sample.joints)[None], mask, mask.float())
            generation.generate_motion(
                pipe.models, cond[i : i + 1], torch.tensor([sample.length]), control=control,
                rig=canonical_rig(), generator=torch.Generator().manual_seed(i),
            )  # fmt: skip
            captured[-1]["case"] = name
    generation.solve_rig = solve
    return captured


def parse_variant(text: str) -> tuple[rig_solve.RigSolveConfig, float]:
    fields, floor = {}, rig_solve.LEVER_FLOOR
    for part in text.split(","):
        key, value = part.split("=")
        if key == "lever_floor":
            floor = float(value)
        elif key == "preconditioned":
            fields[key] = value in ("1", "true", "True")
        elif key in ("iterations", "history"):
            fields[key] = int(value)
        else:
            fields[key] = float(value)
    return rig_solve.RigSolveConfig(**fields), floor


def main(data: str, variants: list[str]) -> None:
    torch.set_num_threads(2)
    inputs = captured_inputs(data)
    rig = canonical_rig()
    default_floor = rig_solve.LEVER_FLOOR
    for variant in variants:
        config, rig_solve.LEVER_FLOOR = parse_variant(variant)
        rows: dict[str, list] = {}
        started = time.perf_counter()
        for item in inputs:
            control = item["control"]
            joints = rig_solve.solve_rig(
                rig, item["joints"], item["features"], item["lengths"], control=control, config=config
            ).joints
            error = (joints - control.targets).norm(dim=-1)[control.mask] * 100
            skating = foot_skating_ratio(joints.numpy(), item["lengths"].numpy())
            rows.setdefault(item["case"], []).append((float(error.mean()), float(error.max()), skating))
        seconds = (time.perf_counter() - started) / len(inputs)
        cells = [
            f"{case}: {np.mean([r[0] for r in rs]):.3f} / {max(r[1] for r in rs):.2f} cm, "
            f"skating {np.mean([r[2] for r in rs]):.3f}"
            for case, rs in rows.items()
        ]
        print(f"{variant}  {seconds:.3f} s | " + " | ".join(cells), flush=True)
        rig_solve.LEVER_FLOOR = default_floor


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2:])
