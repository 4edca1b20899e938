"""Things in the scene to keep out of: `AvoidSpheres`, `AvoidBoxes` (axis-aligned) and `OverheadBar` (duck
under a horizontal bar)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch
from torch import Tensor

from maskcontrol.errors import InputError
from maskcontrol.generation.objectives.base import BaseObjective
from maskcontrol.generation.objectives.tensors import constant_like, penalized_mean, safe_norm
from maskcontrol.generation.objectives.values import required_field, spec_field
from maskcontrol.motion import skeleton as sk


@dataclass(frozen=True, eq=True)
class AvoidSpheres(BaseObjective):
    """Keep joints out of spheres: violation relu(r - |p - c|) (penetration depth) per (frame, joint, sphere).

    centers (K, 3) metres, radii (K,) metres > 0. With `joints="pelvis", penalty="linear"` this is the
    authors' L_avoid (mean over frames and obstacles of the hinge on penetration depth).
    """

    type_name: ClassVar[str] = "avoid_spheres"
    centers: tuple[tuple[float, float, float], ...] = required_field("points3")
    radii: tuple[float, ...] = required_field("numbers")
    joints: tuple[int, ...] = spec_field("joints", sk.ALL_JOINTS)
    frames: tuple[int, int | None] | None = spec_field("frames")
    penalty: str = spec_field("penalty", "squared")

    def _validate(self) -> None:
        if len(self.radii) != len(self.centers):
            raise InputError(f"avoid_spheres has {len(self.centers)} centers but {len(self.radii)} radii")
        if min(self.radii) <= 0:
            raise InputError("sphere radii must be positive")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        points = joints[:, :, list(self.joints), None, :]  # (B, T, J, 1, 3)
        distance = safe_norm(points - constant_like(self.centers, joints))  # (B, T, J, K)
        depth = torch.relu(constant_like(self.radii, joints) - distance)
        return penalized_mean(depth, lengths, self.frames, self.penalty)


@dataclass(frozen=True, eq=True)
class AvoidBoxes(BaseObjective):
    """Keep joints at least `margin` outside axis-aligned boxes: violation relu(margin - sdf(p)) per (frame,
    joint, box), with the exact box signed distance sdf (negative inside: the violation is margin + depth).

    mins, maxs (K, 3) metres, each max > min.
    """

    type_name: ClassVar[str] = "avoid_boxes"
    mins: tuple[tuple[float, float, float], ...] = required_field("points3")
    maxs: tuple[tuple[float, float, float], ...] = required_field("points3")
    joints: tuple[int, ...] = spec_field("joints", sk.ALL_JOINTS)
    margin: float = spec_field("number", 0.0)
    frames: tuple[int, int | None] | None = spec_field("frames")
    penalty: str = spec_field("penalty", "squared")

    def _validate(self) -> None:
        if len(self.mins) != len(self.maxs):
            raise InputError(f"avoid_boxes has {len(self.mins)} mins but {len(self.maxs)} maxs")
        if (np.asarray(self.maxs) <= np.asarray(self.mins)).any():
            raise InputError("every box max must be greater than its min on x, y and z")
        if self.margin < 0:
            raise InputError("margin must be >= 0")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        lo, hi = constant_like(self.mins, joints), constant_like(self.maxs, joints)  # (K, 3)
        points = joints[:, :, list(self.joints), None, :]  # (B, T, J, 1, 3)
        q = (points - (lo + hi) / 2).abs() - (hi - lo) / 2  # (B, T, J, K, 3)
        sdf = safe_norm(torch.relu(q)) + q.amax(-1).clamp(max=0)  # (B, T, J, K)
        violation = torch.relu(self.margin - sdf)
        return penalized_mean(violation, lengths, self.frames, self.penalty)


@dataclass(frozen=True, eq=True)
class OverheadBar(BaseObjective):
    """Duck under a horizontal bar whose underside is at `height`, centred at depth `z` (thickness `depth`
    along z) and spanning x in [x_min, x_max] (None: unbounded).

    A joint is under the bar when |z_j - z| <= depth / 2 + margin and x_min - margin <= x_j <= x_max + margin;
    there it must stay below height - margin: violation relu(y_j - (height - margin)), 0 elsewhere. The gate
    is a hard footprint test, so the gradient lowers the joint (it does not push it around the bar). Positions
    are skeleton joints: the head joint is about 0.1 m below the crown, which the default margin covers.
    """

    type_name: ClassVar[str] = "overhead_bar"
    height: float = required_field("coordinate")
    z: float = required_field("coordinate")
    depth: float = spec_field("number", 0.2)
    x_min: float | None = spec_field("optional_coordinate")
    x_max: float | None = spec_field("optional_coordinate")
    margin: float = spec_field("number", 0.1)
    joints: tuple[int, ...] = spec_field("joints", sk.UPPER_BODY)
    frames: tuple[int, int | None] | None = spec_field("frames")
    penalty: str = spec_field("penalty", "squared")

    def _validate(self) -> None:
        if self.depth <= 0:
            raise InputError("bar depth must be positive")
        if self.margin < 0:
            raise InputError("margin must be >= 0")
        if self.x_min is not None and self.x_max is not None and self.x_min >= self.x_max:
            raise InputError("bar x_min must be below x_max")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        points = joints[:, :, list(self.joints)]  # (B, T, J, 3)
        x, y, z = points.unbind(-1)  # (B, T, J) each
        under = (z - self.z).abs() <= self.depth / 2 + self.margin
        if self.x_min is not None:
            under = under & (x >= self.x_min - self.margin)
        if self.x_max is not None:
            under = under & (x <= self.x_max + self.margin)
        violation = torch.where(under, torch.relu(y - (self.height - self.margin)), torch.zeros_like(y))
        return penalized_mean(violation, lengths, self.frames, self.penalty)
