"""Bounds on how joints move: `HeightLimit` (height above the floor), `SpeedLimit` and `AccelerationLimit`
(finite differences at the motion's frame rate)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor

from maskcontrol.errors import InputError
from maskcontrol.generation.objectives.base import BaseObjective
from maskcontrol.generation.objectives.tensors import penalized_mean, safe_norm
from maskcontrol.generation.objectives.values import required_field, spec_field
from maskcontrol.motion import skeleton as sk


@dataclass(frozen=True, eq=True)
class HeightLimit(BaseObjective):
    """Keep joints above `min_height` and/or below `max_height` (metres, y) over `frames`.

    Violation per (frame, joint): relu(min - y) + relu(y - max); with min == max it is |y - h| (a target).
    """

    type_name: ClassVar[str] = "height_limit"
    joints: tuple[int, ...] = spec_field("joints", (sk.HEAD,))
    min_height: float | None = spec_field("optional_coordinate")
    max_height: float | None = spec_field("optional_coordinate")
    frames: tuple[int, int | None] | None = spec_field("frames")
    penalty: str = spec_field("penalty", "squared")

    def _validate(self) -> None:
        if self.min_height is None and self.max_height is None:
            raise InputError("height_limit needs min_height, max_height or both")
        if self.min_height is not None and self.max_height is not None and self.min_height > self.max_height:
            raise InputError(f"min_height {self.min_height:g} is above max_height {self.max_height:g}")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        y = joints[:, :, list(self.joints), 1]  # (B, T, J)
        violation = torch.zeros_like(y)
        if self.min_height is not None:
            violation = violation + torch.relu(self.min_height - y)
        if self.max_height is not None:
            violation = violation + torch.relu(y - self.max_height)
        return penalized_mean(violation, lengths, self.frames, self.penalty)


def _rate_loss(objective, joints: Tensor, lengths: Tensor, order: int, limit: float) -> Tensor:
    """Mean penalty (B,) of joint speeds (order 1, m/s) or accelerations (order 2, m/s^2) above `limit`."""
    points = joints[:, :, list(objective.joints)]  # (B, T, J, 3)
    if order == 1:
        rate = safe_norm(points[:, 1:] - points[:, :-1]) * objective.fps  # (B, T-1, J)
    else:
        second = points[:, 2:] - 2 * points[:, 1:-1] + points[:, :-2]  # (B, T-2, J, 3)
        rate = safe_norm(second) * objective.fps**2  # (B, T-2, J)
    violation = torch.relu(rate - limit)
    return penalized_mean(violation, lengths, objective.frames, objective.penalty, order)


@dataclass(frozen=True, eq=True)
class SpeedLimit(BaseObjective):
    """Keep joint speeds (m/s, first differences at `fps`) at most `max_speed`: violation relu(v - max)."""

    type_name: ClassVar[str] = "speed_limit"
    joints: tuple[int, ...] = required_field("joints")
    max_speed: float = required_field("number")
    fps: float = spec_field("number", float(sk.FPS))
    frames: tuple[int, int | None] | None = spec_field("frames")
    penalty: str = spec_field("penalty", "squared")

    def _validate(self) -> None:
        if self.max_speed < 0 or self.fps <= 0:
            raise InputError("max_speed must be >= 0 and fps positive")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        return _rate_loss(self, joints, lengths, 1, self.max_speed)


@dataclass(frozen=True, eq=True)
class AccelerationLimit(BaseObjective):
    """Keep joint accelerations (m/s^2, second differences at `fps`) at most `max_acceleration`."""

    type_name: ClassVar[str] = "acceleration_limit"
    joints: tuple[int, ...] = required_field("joints")
    max_acceleration: float = required_field("number")
    fps: float = spec_field("number", float(sk.FPS))
    frames: tuple[int, int | None] | None = spec_field("frames")
    penalty: str = spec_field("penalty", "squared")

    def _validate(self) -> None:
        if self.max_acceleration < 0 or self.fps <= 0:
            raise InputError("max_acceleration must be >= 0 and fps positive")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        return _rate_loss(self, joints, lengths, 2, self.max_acceleration)
