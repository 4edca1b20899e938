"""The rig solve alone on the bench's motions, with other budgets and scalings.

Generates the bench's 5 samples of each case (pelvis at 1-5 frames, at every frame, the six standard joints at
25 % of the frames; `maskcontrol bench`'s samples and masks, batch 1, schedule `fast`) once, keeps the decoded
motions that reach the rig solve, then solves each again per variant and prints the finished motions' average
and max control error (cm), foot skating and seconds per motion.

A variant is comma-separated `RigSolveConfig` fields plus `lever_floor` (the module's LEVER_FLOOR), e.g.
  preconditioned=0,iterations=60,planted_reference=0     the unscaled solve of sessions 6-8
  iterations=60,planted_reference=0                      session 9's default
  iterations=45                                          the default
  iterations=45,lever_floor=1.0
  polish_iterations=0                                    without the target polish (session 10's solve)

usage: [CASES=sparse_pelvis,dense_pelvis,multi_joint] [SAMPLES=5] \
       python scripts/experiments/rig_solve_budget.py DATA VARIANT [VARIANT ...]
(CASES may also name random_sparse: one of the six standard joints per sample at 1 to 5 frames.)
"""

import os
import sys
import time

import numpy as np
import torch

from maskcontrol.eval import bench
from maskcontrol.generation import generate as generation
from maskcontrol.generation import rig_solve
from maskcontrol.generation.pipeline import MaskControlPipeline
from maskcontrol.generation.targets import ControlTensors
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.quality import foot_skating_ratio
from maskcontrol.motion.rig import canonical_rig

# Beside the bench's cases: one of the six standard joints per sample (as the evaluation's `random` protocol)
# at 1 to 5 random frames.
RANDOM_SPARSE = "random_sparse"
CASES = ("sparse_pelvis", "dense_pelvis", "multi_joint", RANDOM_SPARSE)


def case_mask(name: str, length: int, generator: torch.Generator) -> torch.Tensor:
    """A (length, 22) control mask of case `name`."""
    if name != RANDOM_SPARSE:
        return bench.case_mask(bench.CASES[name], length, length, generator)
    joints = sk.STANDARD_CONTROL_JOINTS
    joint = joints[int(torch.randint(len(joints), (1,), generator=generator))]
    case = bench.BenchCase(RANDOM_SPARSE, (joint,), "1-5", "one of the six at 1 to 5 frames")
    return bench.case_mask(case, length, length, generator)


def captured_inputs(data: str, cases: tuple[str, ...], count: int) -> list[dict]:
    """The rig-solve inputs of the bench's generations at batch 1."""
    captured = []
    solve = generation.solve_rig

    def spy(rig, joints, features, lengths, *, control=None, objective=None, config=None):
        captured.append(dict(joints=joints, features=features, lengths=lengths, control=control))
        return solve(rig, joints, features, lengths, control=control, objective=objective, config=config)

    generation.solve_rig = spy
    pipe = MaskControlPipeline.from_pretrained()
    samples = bench.data_samples(data, count)
    cond = pipe.encode_text([s.text for s in samples])
    for name in cases:
        generator = torch.Generator().manual_seed(0)
        for i, sample in enumerate(samples):
            mask = case_mask(name, sample.length, generator)[None]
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
        elif key in ("preconditioned", "planted_reference"):
            fields[key] = value in ("1", "true", "True")
        elif key in ("iterations", "objective_iterations", "history", "polish_iterations", "polish_radius"):
            fields[key] = int(value)
        else:
            fields[key] = float(value)
    return rig_solve.RigSolveConfig(**fields), floor


def main(data: str, variants: list[str], cases: tuple[str, ...], count: int) -> None:
    torch.set_num_threads(2)
    inputs = captured_inputs(data, cases, count)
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
    chosen = tuple(os.environ.get("CASES", ",".join(CASES[:3])).split(","))
    main(sys.argv[1], sys.argv[2:], chosen, int(os.environ.get("SAMPLES", 5)))
