"""Tensor helpers of the library objectives: valid frames and frame windows, masked means, a norm with a
zero gradient at the origin, penalties, and the mean penalty over a window that most losses end with.

Shapes: B samples, T frames, 22 joints; lengths (B,) long; masks of selected frames (B, T) bool.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from maskcontrol.motion import skeleton as sk


def prepare_joints(joints: Tensor, lengths: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
    """Check shapes; joints (B, T, 22, 3) with invalid frames zeroed, lengths (B,) long clamped to T (None:
    all frames), and valid (B, T) bool."""
    if not isinstance(joints, Tensor) or joints.ndim != 4 or joints.shape[2:] != (sk.NUM_JOINTS, 3):
        shape = tuple(joints.shape) if isinstance(joints, Tensor) else type(joints).__name__
        raise ValueError(f"joints must be a tensor of shape (B, T, 22, 3), got {shape}")
    batch, frames = joints.shape[:2]
    if lengths is None:
        lengths = torch.full((batch,), frames, dtype=torch.long, device=joints.device)
    lengths = torch.as_tensor(lengths, device=joints.device)
    if lengths.shape != (batch,) or lengths.is_floating_point() or lengths.dtype == torch.bool:
        raise ValueError(f"lengths must be an integer tensor of shape ({batch},), got {tuple(lengths.shape)}")
    lengths = lengths.long().clamp(0, frames)
    valid = torch.arange(frames, device=joints.device) < lengths[:, None]  # (B, T)
    zero = torch.zeros((), dtype=joints.dtype, device=joints.device)
    joints = torch.where(valid[:, :, None, None], joints, zero)
    return joints, lengths, valid


def frame_window(lengths: Tensor, frames: int, window: tuple[int, int | None] | None) -> Tensor:
    """Selected frames (B, T) bool: valid and inside `window` (negative bounds count from each length)."""
    t = torch.arange(frames, device=lengths.device)
    length = lengths[:, None]  # (B, 1)
    mask = t < length
    if window is not None:
        start, end = window
        lo = start if start >= 0 else length + start
        hi = length if end is None else (end if end >= 0 else length + end)
        mask = mask & (t >= lo) & (t < hi)
    return mask


def masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    """Mean (B,) of values (B, T, ...) over the entries of frames selected by mask (B, T); 0 where none is."""
    inner = math.prod(values.shape[2:])
    mask_full = mask.reshape(mask.shape + (1,) * (values.ndim - 2))  # (B, T, 1, ...)
    total = torch.where(mask_full, values, torch.zeros((), dtype=values.dtype, device=values.device))
    count = (mask.sum(1) * inner).clamp(min=1)
    return total.flatten(1).sum(1) / count


def safe_norm(vectors: Tensor) -> Tensor:
    """Euclidean norm (...,) over the last axis of (..., D) with a zero (not NaN) gradient at the origin."""
    squared = (vectors * vectors).sum(-1)
    positive = squared > 0
    safe = torch.where(positive, squared, torch.ones_like(squared))
    return torch.where(positive, safe.sqrt(), torch.zeros_like(squared))


def apply_penalty(violation: Tensor, penalty: str) -> Tensor:
    """A violation >= 0 as its penalty: squared ("squared") or as is ("linear")."""
    return violation * violation if penalty == "squared" else violation


def constant_like(values, like: Tensor) -> Tensor:
    """Constant values (numbers, nested tuples) as a tensor of `like`'s dtype and device."""
    return torch.as_tensor(values, dtype=like.dtype, device=like.device)


def difference_mask(selected: Tensor, order: int) -> Tensor:
    """Finite differences of `order` (B, T - order) that count: all their frames are selected (B, T)."""
    mask = selected[:, order:]
    for k in range(order):
        mask = mask & selected[:, k : selected.shape[1] - order + k]
    return mask


def penalized_mean(
    violation: Tensor, lengths: Tensor, window: tuple[int, int | None] | None, penalty: str, order: int = 0
) -> Tensor:
    """Mean (B,) of the penalised violation (B, T - order, ...) over the valid frames inside `window`; with
    order > 0 the entries are finite differences of that order, counted where all their frames are."""
    selected = frame_window(lengths, violation.shape[1] + order, window)  # (B, T)
    if order:
        selected = difference_mask(selected, order)  # (B, T - order)
    return masked_mean(apply_penalty(violation, penalty), selected)
