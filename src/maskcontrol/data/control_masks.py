"""Random control masks: which (frame, joint) pairs are controlled, for training the control branch and for
the evaluation protocols. Targets always come from ground-truth joints; these functions only choose where.

Training modes (as in the authors' code, extended to any joint pool):
  trajectory  pelvis only, K ~ round(U(0,1) * T) frames (at least 1)
  random      one joint of the pool per sample, K frames as above
  cross       K ~ round(U(0,1) * length * |pool|) (frame, joint) pairs of the length x pool grid
  mixed       one of the three above per sample
Evaluation densities: an integer number of frames (1, 2, 5), a fraction of the length ("25%"), "all", or
"mixed" (one of {1, 2, 5, 25%, all} per sample, the authors' --density -1).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from torch import Tensor

from maskcontrol.errors import InputError
from maskcontrol.motion import skeleton as sk

TRAINING_MODES = ("trajectory", "random", "cross", "mixed")
EVAL_DENSITIES = ("1", "2", "5", "25%", "all")


def _random_frames(length: int, count: int, frames: int, generator: torch.Generator) -> Tensor:
    """A bool (frames,) vector with `count` distinct True entries among the first `length`."""
    chosen = torch.zeros(frames, dtype=torch.bool)
    order = torch.randperm(length, generator=generator)[: max(1, min(count, length))]
    chosen[order] = True
    return chosen


def sample_training_mask(
    lengths: Sequence[int],
    frames: int,
    *,
    mode: str = "cross",
    joints: Sequence[int] = sk.ALL_JOINTS,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Control masks (B, frames, 22) bool for a batch of motions with the given valid lengths."""
    if mode not in TRAINING_MODES:
        raise InputError(f"unknown control mode {mode!r}; expected one of {', '.join(TRAINING_MODES)}")
    generator = generator or torch.Generator().manual_seed(0)
    pool = torch.as_tensor(list(joints))
    masks = torch.zeros(len(lengths), frames, sk.NUM_JOINTS, dtype=torch.bool)
    for b, length in enumerate(lengths):
        sample_mode = mode
        if mode == "mixed":
            sample_mode = TRAINING_MODES[int(torch.randint(3, (1,), generator=generator))]
        u = float(torch.rand((), generator=generator))
        if sample_mode in ("trajectory", "random"):
            count = max(1, round(u * frames))
            chosen = _random_frames(length, count, frames, generator)
            if sample_mode == "trajectory":
                joint = sk.PELVIS
            else:
                joint = int(pool[torch.randint(len(pool), (1,), generator=generator)])
            masks[b, :, joint] = chosen
        else:
            grid = length * len(pool)
            count = max(1, round(u * grid))
            picks = torch.randperm(grid, generator=generator)[:count]
            masks[b, picks // len(pool), pool[picks % len(pool)]] = True
    return masks


def density_frame_count(density: str, length: int) -> int:
    """Number of controlled frames for an evaluation density on a motion of `length` frames."""
    if density == "all":
        return length
    if density.endswith("%"):
        return max(1, int(length * float(density[:-1]) / 100))
    return min(length, int(density))


def sample_eval_mask(
    lengths: Sequence[int],
    frames: int,
    *,
    joints: Sequence[int],
    density: str,
    generator: torch.Generator,
) -> Tensor:
    """Evaluation masks (B, frames, 22): the same random frame set for every joint in `joints`."""
    if density != "mixed" and density not in EVAL_DENSITIES and not density.isdigit():
        raise InputError(
            f"unknown density {density!r}; expected mixed, all, a number of frames or a percentage"
        )
    masks = torch.zeros(len(lengths), frames, sk.NUM_JOINTS, dtype=torch.bool)
    for b, length in enumerate(lengths):
        level = density
        if density == "mixed":
            level = EVAL_DENSITIES[int(torch.randint(len(EVAL_DENSITIES), (1,), generator=generator))]
        chosen = _random_frames(length, density_frame_count(level, length), frames, generator)
        for joint in joints:
            masks[b, :, joint] = chosen
    return masks


def cross_combinations(joints: Sequence[int] = sk.STANDARD_CONTROL_JOINTS) -> list[tuple[int, ...]]:
    """All non-empty subsets of `joints` (63 for the six standard joints), the paper's cross protocol."""
    return [c for r in range(1, len(joints) + 1) for c in itertools.combinations(joints, r)]
