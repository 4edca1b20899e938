"""The feet and the floor: `FeetOnGround` (no penetration, no floating) and `NoSkating` (no horizontal foot
speed while a foot is low)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor

from maskcontrol.errors import InputError
from maskcontrol.generation.objectives.base import BaseObjective
from maskcontrol.generation.objectives.tensors import (
    apply_penalty,
    difference_mask,
    frame_window,
    masked_mean,
    safe_norm,
)
from maskcontrol.generation.objectives.values import spec_field
from maskcontrol.motion import skeleton as sk


@dataclass(frozen=True, eq=True)
class FeetOnGround(BaseObjective):
    """No penetration and no floating: per frame, mean over `joints` of relu(floor - y) (below the floor) plus
    relu(min_j y_j - floor - tolerance) (the lowest foot joint off the ground: the body floats).

    The floating term assumes ground contact in every selected frame; restrict `frames` around jumps.
    HumanML3D foot joints sit 0..0.05 m above the floor when planted, hence the default tolerance.
    """

    type_name: ClassVar[str] = "feet_on_ground"
    joints: tuple[int, ...] = spec_field("joints", sk.FEET)
    floor: float = spec_field("coordinate", 0.0)
    tolerance: float = spec_field("number", 0.05)
    frames: tuple[int, int | None] | None = spec_field("frames")
    penalty: str = spec_field("penalty", "squared")

    def _validate(self) -> None:
        if self.tolerance < 0:
            raise InputError("tolerance must be >= 0")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        y = joints[:, :, list(self.joints), 1]  # (B, T, J)
        below = apply_penalty(torch.relu(self.floor - y), self.penalty).mean(-1)  # (B, T)
        floating = apply_penalty(torch.relu(y.amin(-1) - self.floor - self.tolerance), self.penalty)  # (B, T)
        return masked_mean(below + floating, frame_window(lengths, y.shape[1], self.frames))


@dataclass(frozen=True, eq=True)
class NoSkating(BaseObjective):
    """Penalise horizontal foot speed while the foot is low: per transition t -> t+1 and joint,
    c * penalty(relu(v - max_speed)) with v the x-z speed (m/s at `fps`) and the soft contact weight
    c = sigmoid((height_threshold - y_mid) / softness), y_mid the mean height over the two frames.

    Both c and v are differentiable, so the optimiser may stop the foot or lift it. 0 for a still foot; a high
    foot contributes only the sigmoid's tail (about 1e-11 of its speed penalty at 0.25 m above the threshold).
    """

    type_name: ClassVar[str] = "no_skating"
    joints: tuple[int, ...] = spec_field("joints", sk.FEET)
    height_threshold: float = spec_field("number", 0.05)
    softness: float = spec_field("number", 0.01)
    max_speed: float = spec_field("number", 0.0)
    fps: float = spec_field("number", float(sk.FPS))
    frames: tuple[int, int | None] | None = spec_field("frames")
    penalty: str = spec_field("penalty", "squared")

    def _validate(self) -> None:
        if self.softness <= 0 or self.fps <= 0:
            raise InputError("softness and fps must be positive")
        if self.max_speed < 0:
            raise InputError("max_speed must be >= 0")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        feet = joints[:, :, list(self.joints)]  # (B, T, J, 3)
        step = feet[:, 1:] - feet[:, :-1]  # (B, T-1, J, 3)
        speed = safe_norm(step[..., [0, 2]]) * self.fps  # (B, T-1, J)
        height = (feet[:, 1:, :, 1] + feet[:, :-1, :, 1]) / 2  # (B, T-1, J)
        contact = torch.sigmoid((self.height_threshold - height) / self.softness)
        value = contact * apply_penalty(torch.relu(speed - self.max_speed), self.penalty)
        return masked_mean(value, difference_mask(frame_window(lengths, feet.shape[1], self.frames), 1))
