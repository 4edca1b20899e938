"""ProgMoGen's human-scene-interaction (HSI) tasks (MaskControl Tab. 4), as defined in HanchaoLiu/ProgMoGen
task_configs_eval/*: the one owner of their names, constants, prompts, objectives and measures.

Tasks, on a motion of L frames (keyframes 0, L//2, L-1):
  head_height  the head at given heights at the keyframes; error: mean |y_head - h| over the keyframes;
               unsuccessful when any keyframe is off by >= HEAD_HEIGHT_TOLERANCE.
  barrier      head above BARRIER_HIGH at frames 0 and L-1, below BARRIER_LOW at L//2, both feet on the floor
               at L//2; error: ProgMoGen's loss (mean of the head term and the foot term, hinges in metres).
  square       every joint inside |x|, |z| <= SQUARE_HALF_SIZE; error: mean of the four per-axis hinges.
  barrier and square are unsuccessful where their error is > 0 (ProgMoGen has no success script for them).

`hsi_preset` builds a task's objective and measure for one length (what generation and the evaluation use);
`measure_hsi` measures any batch with per-sample lengths (what `eval.metrics.hsi_metrics` calls).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import torch
from torch import Tensor

from maskcontrol.errors import InputError
from maskcontrol.generation.objectives.base import WeightedSum
from maskcontrol.generation.objectives.limits import HeightLimit
from maskcontrol.generation.objectives.regions import StayInRegion
from maskcontrol.generation.objectives.tensors import constant_like, masked_mean, prepare_joints
from maskcontrol.generation.objectives.values import parse_coordinate, parse_length, show_value
from maskcontrol.motion import skeleton as sk

HSI_TASKS = ("head_height", "barrier", "square")
HEAD_HEIGHT_TOLERANCE = 0.05  # m; a head-height sample is unsuccessful if any keyframe is off by >= this
BARRIER_HIGH = 1.5  # m; head above this at the first and last frames
BARRIER_LOW = 0.5  # m; head below this at the middle frame
SQUARE_HALF_SIZE = 1.0  # m; every joint inside |x| <= 1, |z| <= 1
# Weight of the floor term the barrier objective adds to ProgMoGen's loss (every joint at or above y = 0,
# linear hinge, mean over frames and joints): the loss alone is met by sinking the whole body into the ground
# (24 motions: the lowest joint down to 24 m below the floor before the rig solve, 13 of 24 finished motions
# then unsuccessful; with the floor term at 1 / 4 / 16: 4 / 5 / 1 of 24).
BARRIER_FLOOR_WEIGHT = 16.0
# Locomotion captions of ProgMoGen's my_data/test_plane_v0.txt (used for the barrier and square tasks).
HSI_PROMPTS = (
    "a man walks forwards and then stops.",
    "a person starts to walk backwards.",
    "a person jogs in place",
    "a person runs forward in a line.",
    "a person runs back and forth",
    "a man is running in place and then steps backwards and crouches.",
)
DEFAULT_HEAD_HEIGHTS = (1.53, 1.47, 1.50)  # mean GT head heights (m) of ProgMoGen's 544 eval rows


class HSITask(NamedTuple):
    """A human-scene-interaction benchmark task: prompt, objective and its measurement.

    measure(joints (B, T, 22, 3), lengths (B,)) -> {"constraint_error": (B,) metres,
    "unsuccessful": (B,) bool}.
    """

    text: str
    objective: WeightedSum
    measure: Callable[[Tensor, Tensor], dict[str, Tensor]]


def check_task(name) -> str:
    """`name` if it is one of HSI_TASKS, else an InputError."""
    if name not in HSI_TASKS:
        raise InputError(f"unknown HSI task {show_value(name)}; choose one of {', '.join(HSI_TASKS)}")
    return name


def keyframes(lengths: Tensor) -> Tensor:
    """The keyframes (B, 3) long of each sample: 0, L//2, L-1 for lengths L (B,)."""
    return torch.stack([torch.zeros_like(lengths), lengths // 2, lengths - 1], dim=-1)


def measure_head_height(joints: Tensor, lengths: Tensor, heights: Tensor) -> dict[str, Tensor]:
    """Head-height error (B,): mean |y_head - h| over the keyframes; unsuccessful (B,) if any is >= 0.05 m.

    joints (B, T, 22, 3), lengths (B,) long, heights (3,) or (B, 3) metres at frames 0, L//2, L-1.
    """
    rows = torch.arange(joints.shape[0], device=joints.device)[:, None]  # (B, 1)
    y = joints[rows, keyframes(lengths), sk.HEAD, 1]  # (B, 3)
    error = (y - heights).abs()  # (B, 3)
    return {"constraint_error": error.mean(-1), "unsuccessful": (error >= HEAD_HEIGHT_TOLERANCE).any(-1)}


def measure_barrier(joints: Tensor, lengths: Tensor) -> dict[str, Tensor]:
    """ProgMoGen's overhead-barrier loss (B,): mean of (head term, foot term), hinges in metres.

    Head term: mean of relu(1.5 - y_head(0)), relu(1.5 - y_head(L-1)), relu(y_head(L//2) - 0.5).
    Foot term: mean over both feet of relu(y_foot(L//2)). joints (B, T, 22, 3), lengths (B,) long.
    """
    rows = torch.arange(joints.shape[0], device=joints.device)  # (B,)
    first, middle, last = keyframes(lengths).unbind(-1)  # (B,) each
    head = joints[:, :, sk.HEAD, 1]  # (B, T)
    head_term = (
        torch.relu(BARRIER_HIGH - head[rows, first])
        + torch.relu(BARRIER_HIGH - head[rows, last])
        + torch.relu(head[rows, middle] - BARRIER_LOW)
    ) / 3
    foot_term = torch.relu(joints[rows, middle][:, list(sk.FEET), 1]).mean(-1)  # (B, 22, 3) -> (B, 2) -> (B,)
    error = (head_term + foot_term) / 2
    return {"constraint_error": error, "unsuccessful": error > 0}


def measure_square(
    joints: Tensor,
    lengths: Tensor | None = None,
    *,
    half_size: float = SQUARE_HALF_SIZE,
    trim_to_length: bool = True,
) -> dict[str, Tensor]:
    """ProgMoGen's limited-space loss (B,): mean of relu(x-1), relu(-1-x), relu(z-1), relu(-1-z), each
    averaged over all joints and the valid frames (trim_to_length) or every frame of the padded tensor
    (trim_to_length=False, what ProgMoGen's script does on its 196-frame tensors: equal at length 196)."""
    joints, lengths, valid = prepare_joints(joints, lengths if trim_to_length else None)  # valid (B, T)
    x, z = joints[..., 0], joints[..., 2]  # (B, T, 22)
    h = half_size
    terms = torch.relu(x - h) + torch.relu(-h - x) + torch.relu(z - h) + torch.relu(-h - z)  # (B, T, 22)
    error = masked_mean(terms / 4, valid)
    return {"constraint_error": error, "unsuccessful": error > 0}


def measure_hsi(
    task: str,
    joints: Tensor,
    lengths: Tensor | None = None,
    *,
    heights=None,
    trim_to_length: bool = True,
) -> dict[str, Tensor]:
    """Constraint error (B,) metres and unsuccessful (B,) bool of an HSI task on joints (B, T, 22, 3) with
    per-sample lengths (B,) (None: all T frames); `heights` (3,) or (B, 3) are head_height's targets at frames
    0, L//2, L-1; `trim_to_length` is square's (see `measure_square`)."""
    check_task(task)
    batch, frames = joints.shape[:2]
    if lengths is None:
        lengths = torch.full((batch,), frames, dtype=torch.long, device=joints.device)
    lengths = torch.as_tensor(lengths, device=joints.device).long()
    if task == "head_height":
        if heights is None:
            raise InputError("the head_height task needs targets: head heights (B, 3) at frames 0, L//2, L-1")
        heights = constant_like(heights, joints)
        if heights.shape not in ((3,), (batch, 3)):
            raise InputError(f"head_height targets must have shape ({batch}, 3), got {tuple(heights.shape)}")
        return measure_head_height(joints, lengths, heights)
    if task == "barrier":
        return measure_barrier(joints, lengths)
    return measure_square(joints, lengths, trim_to_length=trim_to_length)


def _preset_measure(
    task: str, length: int, heights, joints: Tensor, lengths: Tensor | None = None
) -> dict[str, Tensor]:
    """The measure of a preset built for `length` frames: keyframes of `length`, samples at least as long."""
    batch = joints.shape[0]
    if lengths is not None and (torch.as_tensor(lengths).reshape(batch) < length).any():
        raise InputError(f"this task was built for {length}-frame motions; a sample is shorter")
    fixed = torch.full((batch,), length, dtype=torch.long, device=joints.device)
    return measure_hsi(task, joints, fixed, heights=heights)


def hsi_preset(
    name: str,
    length: int,
    *,
    text: str | None = None,
    head_heights: tuple[float, float, float] = DEFAULT_HEAD_HEIGHTS,
) -> HSITask:
    """One of ProgMoGen's HSI tasks for motions of `length` frames: "head_height", "barrier" or "square".

    head_height: head y equals head_heights at frames 0, L//2, L-1; loss (y-h)^2 with the middle frame x2
        (ProgMoGen: 2*eq(mid) + eq(0) + eq(L-1)); measure: MAE, and unsuccessful when any error >= 0.05 m.
    barrier: head above 1.5 m at frames 0 and L-1 and below 0.5 m at L//2, both feet at y <= 0 at L//2; the
        measure is ProgMoGen's loss (linear hinges, weights 1/6, 1/6, 1/6 and 1/2), the objective that loss
        plus a floor (`BARRIER_FLOOR_WEIGHT` x every joint's depth below y = 0), so that the body ducks
        instead of sinking.
    square: all joints inside |x|, |z| <= 1 m; objective: StayInRegion (linear distance outside the square);
        measure: ProgMoGen's per-axis hinge mean over the valid frames.
    """
    check_task(name)
    length = parse_length(length)
    first, middle, last = 0, length // 2, length - 1
    if name == "head_height":
        heights = tuple(parse_coordinate(h, "head height") for h in head_heights)
        if len(heights) != 3:
            raise InputError("head_heights must give 3 heights (frames 0, L//2, L-1)")
        terms = [
            (weight, HeightLimit((sk.HEAD,), min_height=h, max_height=h, frames=(frame, frame + 1)))
            for weight, h, frame in zip((1.0, 2.0, 1.0), heights, (first, middle, last), strict=True)
        ]
        measure = functools.partial(_preset_measure, name, length, heights)
        return HSITask(text or "a person walks forward.", WeightedSum(tuple(terms)), measure)
    if name == "barrier":
        high, low = BARRIER_HIGH, BARRIER_LOW
        terms = (
            (1 / 6, HeightLimit((sk.HEAD,), min_height=high, frames=(first, first + 1), penalty="linear")),
            (1 / 6, HeightLimit((sk.HEAD,), min_height=high, frames=(last, last + 1), penalty="linear")),
            (1 / 6, HeightLimit((sk.HEAD,), max_height=low, frames=(middle, middle + 1), penalty="linear")),
            (1 / 2, HeightLimit(sk.FEET, max_height=0.0, frames=(middle, middle + 1), penalty="linear")),
            (BARRIER_FLOOR_WEIGHT, HeightLimit(sk.ALL_JOINTS, min_height=0.0, penalty="linear")),
        )
        measure = functools.partial(_preset_measure, name, length, None)
        return HSITask(text or HSI_PROMPTS[0], WeightedSum(terms), measure)
    region = StayInRegion(half_size=SQUARE_HALF_SIZE, joints=sk.ALL_JOINTS, penalty="linear")
    measure = functools.partial(measure_square, half_size=SQUARE_HALF_SIZE)
    return HSITask(text or HSI_PROMPTS[3], WeightedSum(((1.0, region),)), measure)
