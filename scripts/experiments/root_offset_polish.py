"""Experiment (not in the pipeline): a smooth root offset after the rig solve that removes the residual target
errors, on the rig-solve inputs captured by `rig_solve_budget.py`'s cases.

At each targeted frame the residual is the weighted mean of (target - joint) over its targeted joints; a sum
of Gaussian bumps (width SIGMA frames) centred on the targeted frames that interpolates those residuals is
added to the root translation. Exact for one targeted joint per frame; the mean only for several.

usage: [CASES=...] [SAMPLES=8] python scripts/experiments/root_offset_polish.py DATA [SIGMA]
"""

import os
import sys

import numpy as np
import rig_solve_budget
import torch

from maskcontrol.generation.rig_solve import solve_rig
from maskcontrol.generation.targets import ControlTensors
from maskcontrol.motion.quality import foot_skating_ratio
from maskcontrol.motion.rig import canonical_rig


def root_offset(joints: torch.Tensor, control: ControlTensors, sigma: float) -> torch.Tensor:
    """joints (B, T, 22, 3) moved by the smooth root offset that meets each targeted frame's mean residual."""
    frames_total = joints.shape[1]
    time = torch.arange(frames_total, dtype=joints.dtype)
    out = joints.clone()
    for b in range(joints.shape[0]):
        mask = control.mask[b, :frames_total]  # (T, 22)
        frames = mask.any(1).nonzero()[:, 0]
        if len(frames) == 0:
            continue
        weights = control.weights[b, :frames_total] * mask
        residual = ((control.targets[b, :frames_total] - joints[b]) * weights[..., None]).sum(1)
        residual = residual / weights.sum(1).clamp_min(1e-9)[:, None]  # (T, 3)
        bumps = torch.exp(-0.5 * ((time[:, None] - frames[None].to(joints.dtype)) / sigma) ** 2)  # (T, K)
        system = bumps[frames] + 1e-6 * torch.eye(len(frames), dtype=joints.dtype)
        coefficients = torch.linalg.solve(system, residual[frames])  # (K, 3)
        out[b] = joints[b] + (bumps @ coefficients)[:, None, :]
    return out


def main(data: str, sigma: float, cases: tuple[str, ...], count: int) -> None:
    torch.set_num_threads(2)
    rig = canonical_rig()
    rows: dict[str, list] = {}
    for item in rig_solve_budget.captured_inputs(data, cases, count):
        control = item["control"]
        before = solve_rig(rig, item["joints"], item["features"], item["lengths"], control=control).joints
        after = root_offset(before, control, sigma)
        lengths = item["lengths"].numpy()
        errors = [(j - control.targets).norm(dim=-1)[control.mask] * 100 for j in (before, after)]
        skating = [foot_skating_ratio(j.numpy(), lengths) for j in (before, after)]
        rows.setdefault(item["case"], []).append((*(float(e.mean()) for e in errors), *skating))
    for case, values in rows.items():
        a = np.array(values)
        print(
            f"{case}: error {a[:, 0].mean():.4f} -> {a[:, 1].mean():.4f} cm, "
            f"foot skating {a[:, 2].mean():.3f} -> {a[:, 3].mean():.3f}"
        )


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    chosen = tuple(os.environ.get("CASES", ",".join(rig_solve_budget.CASES)).split(","))
    sigma = float(sys.argv[2]) if len(sys.argv) > 2 else 3.0
    main(sys.argv[1], sigma, chosen, int(os.environ.get("SAMPLES", 8)))
