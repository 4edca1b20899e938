"""Where a joint must be: `ReachGoal` (a point at one frame) and `HandContact` (near a point or another
joint over a frame range)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor

from maskcontrol.errors import InputError
from maskcontrol.generation.objectives.base import BaseObjective
from maskcontrol.generation.objectives.tensors import apply_penalty, constant_like, penalized_mean, safe_norm
from maskcontrol.generation.objectives.values import required_field, spec_field


@dataclass(frozen=True, eq=True)
class ReachGoal(BaseObjective):
    """Bring `joint` to `position` (metres) at `frame` (negative: from each sample's end; -1: last valid).

    Violation relu(|p - goal| - tolerance); a frame outside a sample's length contributes 0.
    """

    type_name: ClassVar[str] = "reach_goal"
    joint: int = required_field("joint")
    position: tuple[float, float, float] = required_field("vec3")
    frame: int = spec_field("frame", -1)
    tolerance: float = spec_field("number", 0.0)
    penalty: str = spec_field("penalty", "squared")

    def _validate(self) -> None:
        if self.tolerance < 0:
            raise InputError("tolerance must be >= 0")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        frame = torch.full_like(lengths, self.frame) if self.frame >= 0 else lengths + self.frame  # (B,)
        inside = (frame >= 0) & (frame < lengths)
        index = frame.clamp(0, joints.shape[1] - 1)
        point = joints[torch.arange(joints.shape[0], device=joints.device), index, self.joint]  # (B, 3)
        violation = torch.relu(
            safe_norm(point - constant_like(self.position, joints)) - self.tolerance
        )  # (B,)
        return torch.where(inside, apply_penalty(violation, self.penalty), torch.zeros_like(violation))


@dataclass(frozen=True, eq=True)
class HandContact(BaseObjective):
    """Keep `joint` (a wrist, say) within `distance` of `target` (a point [x, y, z] or a joint) over `frames`.

    Violation relu(|p - q| - distance) per frame.
    """

    type_name: ClassVar[str] = "hand_contact"
    joint: int = required_field("joint")
    target: int | tuple[float, float, float] = required_field("target")
    distance: float = spec_field("number", 0.0)
    frames: tuple[int, int | None] | None = spec_field("frames")
    penalty: str = spec_field("penalty", "squared")

    def _validate(self) -> None:
        if self.distance < 0:
            raise InputError("distance must be >= 0")
        if self.target == self.joint:
            raise InputError("hand_contact target joint is the hand joint itself")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        hand = joints[:, :, self.joint]  # (B, T, 3)
        target = (
            joints[:, :, self.target] if isinstance(self.target, int) else constant_like(self.target, joints)
        )  # (B, T, 3) or (3,)
        violation = torch.relu(safe_norm(hand - target) - self.distance)  # (B, T)
        return penalized_mean(violation, lengths, self.frames, self.penalty)
