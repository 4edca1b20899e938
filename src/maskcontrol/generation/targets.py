"""Joint targets as batched tensors, and the losses and errors of a motion against them.

The one owner of the joint-target loss: generation's Logits Optimization and the `joint_targets` objective
both use `joint_target_loss`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

# Weight of the plain residuals added to the differenced ones: keeps every target in the loss (a joint's first
# target anchors the chain) without undoing the better conditioning of the differences.
ABSOLUTE_WEIGHT = 0.03


@dataclass
class ControlTensors:
    """Batched joint control: targets (B, T, 22, 3) metres, mask (B, T, 22) bool, weights (B, T, 22)."""

    targets: Tensor
    mask: Tensor
    weights: Tensor

    def to(self, device: torch.device) -> ControlTensors:
        return ControlTensors(self.targets.to(device), self.mask.to(device), self.weights.to(device))

    def within(self, valid: Tensor) -> ControlTensors:
        """The same control with targets outside `valid` (B, T) frames dropped."""
        return ControlTensors(self.targets, self.mask & valid[..., None], self.weights)

    @property
    def masked_weights(self) -> Tensor:
        """(B, T, 22) weights, zero where no target."""
        return self.weights * self.mask.to(self.weights.dtype)


def joint_target_loss(joints: Tensor, control: ControlTensors) -> Tensor:
    """Per-sample weighted masked MSE (B,): sum w (pred - target)^2 / (3 sum w) (the authors' `get_loss`)."""
    w = control.masked_weights[..., None]  # (B, T, 22, 1)
    squared = ((joints - control.targets) ** 2 * w).sum(dim=(1, 2, 3))
    return squared / (3 * w.sum(dim=(1, 2, 3))).clamp_min(1e-8)


def differenced_target_loss(
    joints: Tensor, control: ControlTensors, absolute_weight: float = ABSOLUTE_WEIGHT
) -> Tensor:
    """Per-sample loss (B,) on joint targets whose residuals are differenced along each joint's
    controlled frames.

    With r(t) = pred - target at a joint's controlled frames t_1 < t_2 < ..., the terms are r(t_1) and
    r(t_k) - r(t_{k-1}), plus `absolute_weight` x every r(t): zero exactly where `joint_target_loss` is, but a
    difference only depends on the frames between its two targets, while a position integrates the root
    velocities of every earlier frame, so the least-squares problem is much better conditioned. Weighted and
    normalised as `joint_target_loss`.
    """
    mask = control.mask  # (B, T, 22)
    w = control.masked_weights[..., None]  # (B, T, 22, 1)
    residual = joints - control.targets  # (B, T, 22, 3)
    frames = torch.arange(mask.shape[1], device=mask.device)[None, :, None].expand_as(mask)
    last = (
        torch.where(mask, frames, torch.full_like(frames, -1)).cummax(dim=1).values
    )  # latest controlled <= t
    previous = torch.cat([torch.full_like(last[:, :1], -1), last[:, :-1]], dim=1)  # latest controlled < t
    earlier = torch.gather(residual, 1, previous.clamp_min(0)[..., None].expand_as(residual))
    difference = residual - earlier * (previous >= 0)[..., None].to(residual.dtype)
    squared = ((difference**2 + absolute_weight * residual**2) * w).sum(dim=(1, 2, 3))
    return squared / (3 * w.sum(dim=(1, 2, 3))).clamp_min(1e-8)


def max_target_error(joints: Tensor, control: ControlTensors) -> Tensor:
    """Largest distance (B,) in metres between a controlled joint and its target; 0 without targets."""
    distance = (joints - control.targets).norm(dim=-1)  # (B, T, 22)
    return distance.masked_fill(~control.mask, 0.0).flatten(1).max(dim=1).values
