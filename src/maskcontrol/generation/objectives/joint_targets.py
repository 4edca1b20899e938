"""`JointTargets`: the joint-target objective, whose loss is `generation.targets.joint_target_loss` and whose
spec "targets" list is parsed by `generation.control.parse_targets` (the format of control files)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch
from torch import Tensor

from maskcontrol.errors import InputError
from maskcontrol.generation.control import ControlSignal, parse_targets
from maskcontrol.generation.objectives.base import BaseObjective
from maskcontrol.generation.objectives.values import MAX_SPEC_FRAMES, field_names
from maskcontrol.generation.targets import ControlTensors, joint_target_loss
from maskcontrol.motion import skeleton as sk


@dataclass(frozen=True, eq=False)
class JointTargets(BaseObjective):
    """Weighted masked MSE to joint targets (the authors' `get_loss`): sum m*w*(p-q)^2 / (3 * sum m*w).

    targets (T, 22, 3) or (B, T, 22, 3) m, mask (T, 22) or (B, T, 22) bool, weights like mask (default 1).
    Targets shorter than the motion leave the extra frames free; longer ones are cropped.
    """

    type_name: ClassVar[str] = "joint_targets"
    targets: Tensor
    mask: Tensor
    weights: Tensor | None = None

    def __post_init__(self) -> None:
        targets = torch.as_tensor(_plain_array(self.targets, "targets"))
        targets = targets if targets.is_floating_point() else targets.float()
        mask = torch.as_tensor(_plain_array(self.mask, "mask")).bool()
        if targets.ndim not in (3, 4) or targets.shape[-2:] != (sk.NUM_JOINTS, 3):
            shape = tuple(targets.shape)
            raise InputError(f"targets must have shape (T, 22, 3) or (B, T, 22, 3), got {shape}")
        if mask.shape != targets.shape[:-1]:
            raise InputError(f"mask must have shape {tuple(targets.shape[:-1])}, got {tuple(mask.shape)}")
        weights = (
            mask.to(targets.dtype)
            if self.weights is None
            else torch.as_tensor(_plain_array(self.weights, "weights"), dtype=targets.dtype)
        )
        if weights.shape != mask.shape:
            raise InputError(f"weights must have shape {tuple(mask.shape)}, got {tuple(weights.shape)}")
        targets = torch.where(mask[..., None], targets, torch.zeros(()))
        if not torch.isfinite(targets).all() or not torch.isfinite(weights).all():
            raise InputError("joint targets and weights must be finite where the mask is set")
        if (weights < 0).any():
            raise InputError("joint target weights must be >= 0")
        if targets.abs().max() > sk.MAX_COORDINATE if targets.numel() else False:
            raise InputError(f"joint targets must be within +-{sk.MAX_COORDINATE:g} m")
        object.__setattr__(self, "targets", targets)
        object.__setattr__(self, "mask", mask)
        object.__setattr__(self, "weights", torch.where(mask, weights, torch.zeros(())))

    @classmethod
    def from_control(cls, signal: ControlSignal) -> JointTargets:
        """The objective of a control signal (its targets, mask and weights)."""
        return cls(*(torch.as_tensor(a) for a in (signal.targets, signal.mask, signal.weights)))

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        batch, frames = joints.shape[:2]
        targets, mask, weights = self.targets, self.mask, self.weights
        if targets.ndim == 3:  # (T', 22, 3) -> (1, T', 22, 3); mask and weights (T', 22) -> (1, T', 22)
            targets, mask, weights = targets[None], mask[None], weights[None]
        if targets.shape[0] not in (1, batch):
            raise ValueError(f"joint targets have batch {targets.shape[0]}, joints have batch {batch}")
        pad = frames - targets.shape[1]
        if pad > 0:  # free frames after the last target: T' -> T
            targets = torch.nn.functional.pad(targets, (0, 0, 0, 0, 0, pad))
            mask = torch.nn.functional.pad(mask, (0, 0, 0, pad))
            weights = torch.nn.functional.pad(weights, (0, 0, 0, pad))
        control = ControlTensors(  # (B, T, 22, 3), (B, T, 22), (B, T, 22)
            targets[:, :frames].to(joints).expand(batch, -1, -1, -1),
            mask[:, :frames].to(joints.device).expand(batch, -1, -1),
            weights[:, :frames].to(joints).expand(batch, -1, -1),
        )
        valid = torch.arange(frames, device=joints.device) < lengths[:, None]  # (B, T)
        return joint_target_loss(joints, control.within(valid))

    def to_spec(self) -> dict:
        targets, mask, weights = self.targets, self.mask, self.weights
        if targets.ndim == 4:
            if targets.shape[0] != 1:
                raise TypeError("batched joint targets (B > 1) have no spec; write one spec per sample")
            targets, mask, weights = targets[0], mask[0], weights[0]
        entries = []
        for frame, joint in mask.nonzero().tolist():
            position = targets[frame, joint].tolist()
            entry = {"joint": sk.JOINT_NAMES[joint], "frame": frame, "position": position}
            if weights[frame, joint] != 1.0:
                entry["weight"] = float(weights[frame, joint])
            entries.append(entry)
        return {"type": self.type_name, "targets": entries}

    @classmethod
    def from_spec(cls, spec: Mapping, *, length: int | None = None) -> JointTargets:
        """Targets as in control specs: [{"joint", "frame", "position", "weight"?} or {"joint", "frames",
        "positions", "weight"?}, ...]; frames are absolute (0-based) indices, below `length` when given."""
        if not isinstance(spec, Mapping):
            raise InputError("a joint_targets spec must be a JSON object")
        unknown = set(spec) - {"type", "targets"}
        if unknown:
            raise InputError(f"unknown field(s) {field_names(unknown)[:100]}; joint_targets takes targets")
        entries = spec.get("targets")
        if not isinstance(entries, list) or not entries:
            raise InputError("joint_targets needs 'targets': a non-empty list of {joint, frame, position}")
        dense, weights = parse_targets(
            entries, MAX_SPEC_FRAMES if length is None else length, allow_zero_weight=True
        )  # (L, 22, 3) NaN where free, (L, 22)
        mask = np.isfinite(dense).all(-1)  # (L, 22)
        if not mask.any():  # every entry gave empty "frames" / "positions" lists
            raise InputError("joint_targets needs at least one (frame, position) target")
        frames_needed = int(np.flatnonzero(mask.any(-1))[-1]) + 1  # up to the last target: (L', 22, 3)
        targets = np.nan_to_num(dense[:frames_needed], nan=0.0)
        return cls(
            torch.as_tensor(targets),
            torch.as_tensor(mask[:frames_needed]),
            torch.as_tensor(weights[:frames_needed]),
        )

    def check_frames(self, length: int) -> None:
        if self.mask.ndim and self.mask[..., length:, :].any():
            raise InputError(f"joint targets name frames beyond the motion (0..{length - 1})")


def _plain_array(value, what: str):
    if isinstance(value, Tensor):
        return value.detach()
    try:
        return np.asarray(value, dtype=np.float64 if what != "mask" else bool)
    except (TypeError, ValueError):
        raise InputError(f"joint {what} must be an array of numbers") from None
