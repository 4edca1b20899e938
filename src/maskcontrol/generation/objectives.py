"""Differentiable objectives on decoded joints: the zero-shot targets of MaskControl's logits optimization.

An objective is any callable `(joints (B, T, 22, 3), lengths (B,) long) -> loss (B,)`, differentiable in the
joints. Logits optimization decodes the current logits to joints and descends on the sum of the objective's
per-sample losses, so any constraint a user can write as a function of joints steers generation without
retraining. World frame: metres, Y up, floor at y = 0, the motion starts above the origin facing +Z, 20 fps.

Conventions of the library objectives below:
  * a constraint is 0 where it is satisfied and positive where it is violated; its violation v >= 0 (metres,
    m/s or m/s^2) becomes v^2 (`penalty="squared"`, the default: smooth, in the same units as the target MSE)
    or v (`penalty="linear"`, the hinge of the MaskControl and ProgMoGen scripts);
  * the per-sample loss is the mean penalty over the selected (frame, joint[, obstacle]) entries;
  * frames at or beyond each sample's length are ignored (their values, even NaN, get zero gradient);
  * `frames=[start, end]` selects the half-open range start <= t < end; `end` may be None (to the end of the
    motion) and negative values count from each sample's end, as in Python slicing (`frame=-1` is the last
    valid frame of each sample).

Spec files (JSON), read by `load_objective`:
  {"length": 196,                                   optional: validates frame ranges
   "text": "the man walks zigzag.",                 optional, ignored here (a prompt for the user)
   "objectives": [
     {"type": "avoid_spheres", "weight": 1.0, "centers": [[0.5, 0.95, 1.5]], "radii": [1.0],
      "joints": "pelvis", "penalty": "linear"},
     {"type": "reach_goal", "joint": "pelvis", "position": [0.5, 1.02, 6.5], "frame": -1}]}
  One entry per objective: "type" (see `OBJECTIVE_TYPES`), an optional "weight" (>= 0, default 1) and the
  constructor fields of that class. Joints are given by name or id, as a list, or as a body part
  ("upper_body", "feet", "all", ...). See examples/objectives/ for one file per use case.

User code: `resolve_objective("mymodule:my_loss")` imports `mymodule` (from sys.path or the current
directory) and returns an objective calling `my_loss`; a spec entry {"type": "python", "function":
"mymodule:my_loss"} does the same when `load_objective(..., allow_python=True)`. Importing a module runs its
code: that is the point, and it is why such references must only ever come from the user's own trusted files
and command line, never from an untrusted source (a web form, an uploaded spec, a shared link).
`load_objective` refuses them by default.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import json
import math
import numbers
import re
import sys
from collections.abc import Callable, Mapping
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar, NamedTuple, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from maskcontrol.motion import skeleton as sk
from maskcontrol.generation.control import MAX_SPEC_BYTES, ControlSignal, validate_length
from maskcontrol.errors import InputError

PENALTIES = ("squared", "linear")
MAX_SPEC_FRAMES = 4096  # largest frame index a joint-targets spec may name
MAX_POLYGON_VERTICES = 1000
HEAD_HEIGHT_TOLERANCE = 0.05  # metres; ProgMoGen's success threshold for the head-height task
JOINT_GROUPS: dict[str, tuple[int, ...]] = {"all": sk.ALL_JOINTS, "feet": sk.FEET, **sk.BODY_PARTS}


@runtime_checkable
class Objective(Protocol):
    """A differentiable loss on joints (B, T, 22, 3) with valid lengths (B,): a loss per sample (B,)."""

    def __call__(self, joints: Tensor, lengths: Tensor) -> Tensor: ...


# ------------------------------------------------------------------------------------------------------------
# Tensor helpers


def _prepare(joints: Tensor, lengths: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
    """Check shapes; joints with invalid frames zeroed, lengths (B,) long clamped to T, and valid (B, T)."""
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


def _window(lengths: Tensor, frames: int, window: tuple[int, int | None] | None) -> Tensor:
    """Selected frames (B, T) bool: valid and inside `window` (negative bounds count from each length)."""
    t = torch.arange(frames, device=lengths.device)
    length = lengths[:, None]
    mask = t < length
    if window is not None:
        start, end = window
        lo = start if start >= 0 else length + start
        hi = length if end is None else (end if end >= 0 else length + end)
        mask = mask & (t >= lo) & (t < hi)
    return mask


def _masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    """Mean of values (B, T, ...) over the entries of frames selected by mask (B, T); 0 where none is."""
    inner = math.prod(values.shape[2:])
    mask_full = mask.reshape(mask.shape + (1,) * (values.ndim - 2))
    total = torch.where(mask_full, values, torch.zeros((), dtype=values.dtype, device=values.device))
    count = (mask.sum(1) * inner).clamp(min=1)
    return total.flatten(1).sum(1) / count


def _norm(vectors: Tensor) -> Tensor:
    """Euclidean norm over the last axis with a zero (not NaN) gradient at the origin."""
    squared = (vectors * vectors).sum(-1)
    positive = squared > 0
    safe = torch.where(positive, squared, torch.ones_like(squared))
    return torch.where(positive, safe.sqrt(), torch.zeros_like(squared))


def _penalize(violation: Tensor, penalty: str) -> Tensor:
    return violation * violation if penalty == "squared" else violation


def _constant(values, like: Tensor) -> Tensor:
    return torch.as_tensor(values, dtype=like.dtype, device=like.device)


def _velocity_mask(selected: Tensor, order: int) -> Tensor:
    """Finite differences of `order` (B, T - order) count where all the frames they use are selected."""
    mask = selected[:, order:]
    for k in range(order):
        mask = mask & selected[:, k : selected.shape[1] - order + k]
    return mask


# ------------------------------------------------------------------------------------------------------------
# Field conversion and validation (shared by Python construction and spec parsing)


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _names(keys) -> str:
    """Field names for a message, sorted, odd ones (newlines, non-strings) shown escaped."""
    shown = sorted(k if isinstance(k, str) and k.isidentifier() else repr(k) for k in keys)
    return ", ".join(shown)[:100]


def _plain(value):
    """numpy / torch values as plain Python lists and scalars."""
    if isinstance(value, Tensor | np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _number(value, what: str) -> float:
    value = _plain(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(f"{what} must be a number, got {_show(value)}")
    try:
        number = float(value)
    except OverflowError:
        raise InputError(f"{what} must be finite, got a number too large") from None
    if not math.isfinite(number):
        raise InputError(f"{what} must be finite, got {_show(value)}")
    return number


def _coordinate(value, what: str) -> float:
    number = _number(value, what)
    if abs(number) > sk.MAX_COORDINATE:
        raise InputError(f"{what} must be within +-{sk.MAX_COORDINATE:g} m (positions are in metres)")
    return number


def _integer(value, what: str) -> int:
    value = _plain(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(f"{what} must be an integer frame index, got {_show(value)}")
    number = float(value) if not isinstance(value, numbers.Integral) else 0.0
    integral = isinstance(value, numbers.Integral) or math.isfinite(number) and number == int(number)
    if not integral:
        raise InputError(f"{what} must be an integer frame index, got {_show(value)}")
    if abs(int(value)) > MAX_SPEC_FRAMES:
        raise InputError(f"{what} {int(value)} is beyond +-{MAX_SPEC_FRAMES} frames")
    return int(value)


def _vector(value, size: int, what: str) -> tuple[float, ...]:
    value = _plain(value)
    if not isinstance(value, list | tuple) or len(value) != size:
        names = " [x, y, z]" if size == 3 else " [x, z]"
        raise InputError(f"{what} must be a list of {size} numbers{names}")
    return tuple(_coordinate(v, what) for v in value)


def _points(value, size: int, what: str) -> tuple[tuple[float, ...], ...]:
    value = _plain(value)
    if not isinstance(value, list | tuple) or not value:
        raise InputError(f"{what} must be a non-empty list of points")
    return tuple(_vector(v, size, f"{what}[{i}]") for i, v in enumerate(value))


def _numbers(value, what: str) -> tuple[float, ...]:
    value = _plain(value)
    if not isinstance(value, list | tuple) or not value:
        raise InputError(f"{what} must be a non-empty list of numbers")
    return tuple(_number(v, f"{what}[{i}]") for i, v in enumerate(value))


def _joint(value, what: str) -> int:
    value = _plain(value)
    try:
        return sk.joint_id(value)
    except ValueError as error:
        raise InputError(f"{what}: {error}") from None


def _joints(value, what: str) -> tuple[int, ...]:
    value = _plain(value)
    if isinstance(value, str):
        key = value.strip().lower().replace("-", "_").replace(" ", "_")
        if key in JOINT_GROUPS:
            return JOINT_GROUPS[key]
        value = [value]
    elif isinstance(value, numbers.Integral) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, list | tuple) or not value:
        raise InputError(f"{what} must be a joint, a body part or a non-empty list of joints")
    return tuple(dict.fromkeys(_joint(v, what) for v in value))


def _optional_number(value, what: str) -> float | None:
    return None if value is None else _number(value, what)


def _optional_coordinate(value, what: str) -> float | None:
    return None if value is None else _coordinate(value, what)


def _frames(value, what: str) -> tuple[int, int | None] | None:
    value = _plain(value)
    if value is None:
        return None
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise InputError(f"{what} must be [start, end] (end exclusive or null; negatives count from the end)")
    start = _integer(value[0], f"{what} start")
    end = None if value[1] is None else _integer(value[1], f"{what} end")
    if end == 0 or (end is not None and (start >= 0) == (end >= 0) and end <= start):
        raise InputError(f"{what} [{start}, {end}] is an empty frame range")
    return start, end


def _penalty(value, what: str) -> str:
    if not isinstance(value, str) or value not in PENALTIES:
        raise InputError(f"{what} must be one of {', '.join(PENALTIES)}, got {_show(value)}")
    return value


def _target(value, what: str) -> int | tuple[float, ...]:
    value = _plain(value)
    if isinstance(value, str) or isinstance(value, numbers.Integral) and not isinstance(value, bool):
        return _joint(value, what)
    if isinstance(value, list | tuple):
        return _vector(value, 3, what)
    raise InputError(f"{what} must be a joint (name or id) or a point [x, y, z]")


def _function(value, what: str) -> str:
    if not isinstance(value, str) or not _REFERENCE.fullmatch(value):
        raise InputError(f"{what} must be 'module:function' (dotted names), got {_show(value)}")
    return value


_CONVERTERS: dict[str, Callable[[Any, str], Any]] = {
    "number": _number,
    "coordinate": _coordinate,
    "optional_number": _optional_number,
    "optional_coordinate": _optional_coordinate,
    "frame": _integer,
    "frames": _frames,
    "joint": _joint,
    "joints": _joints,
    "vec3": lambda value, what: _vector(value, 3, what),
    "vec2": lambda value, what: _vector(value, 2, what),
    "points3": lambda value, what: _points(value, 3, what),
    "polygon": lambda value, what: None if value is None else _points(value, 2, what),
    "numbers": _numbers,
    "penalty": _penalty,
    "target": _target,
    "function": _function,
}


def _length(value, *, min_frames: int = sk.MIN_FRAMES) -> int:
    """A motion length in frames (InputError unless a finite integer in min_frames..MAX_SPEC_FRAMES)."""
    value = _plain(value)
    if isinstance(value, float) and not math.isfinite(value):
        raise InputError(f"length must be an integer number of frames, got {_show(value)}")
    return validate_length(value, min_frames=min_frames, max_frames=MAX_SPEC_FRAMES)


def _spec_value(kind: str, value):
    """A converted field value as JSON."""
    if kind == "joints":
        for name, group in JOINT_GROUPS.items():
            if value == group:
                return name
        return sk.JOINT_NAMES[value[0]] if len(value) == 1 else [sk.JOINT_NAMES[j] for j in value]
    if kind in ("joint", "target") and isinstance(value, int):
        return sk.JOINT_NAMES[value]
    if kind == "frames" and value is not None:
        return list(value)
    if isinstance(value, tuple):
        return [list(v) if isinstance(v, tuple) else v for v in value]
    return value


def _check_frame(frame: int, length: int, what: str) -> None:
    if not -length <= frame < length:
        raise InputError(f"{what} {frame} is outside the motion (0..{length - 1} or -{length}..-1)")


def _check_frames(window: tuple[int, int | None] | None, length: int, what: str) -> None:
    if window is None:
        return
    start, end = window
    lo = start if start >= 0 else length + start
    hi = length if end is None else (end if end >= 0 else length + end)
    if not (0 <= lo < length and lo < hi <= length):
        raise InputError(f"{what} [{start}, {end}] is outside the motion (0..{length - 1}) or empty")


def _spec_field(kind: str, default=None, **kw):
    return field(default=default, metadata={"kind": kind}, **kw)


def _required(kind: str):
    return field(metadata={"kind": kind})


# ------------------------------------------------------------------------------------------------------------
# Base classes


class _Combinable:
    """`a + b` and `2.0 * a` build a WeightedSum."""

    def __add__(self, other):
        if not callable(other):
            return NotImplemented
        return WeightedSum(((1.0, self), (1.0, other)))

    def __radd__(self, other):
        if not callable(other):
            return NotImplemented
        return WeightedSum(((1.0, other), (1.0, self)))

    def __mul__(self, weight):
        if isinstance(weight, bool) or not isinstance(weight, numbers.Real):
            return NotImplemented
        return WeightedSum(((float(weight), self),))

    __rmul__ = __mul__


class BaseObjective(_Combinable):
    """A library objective: a frozen dataclass whose fields are its spec.

    Subclasses declare fields with a conversion kind in their metadata; `__post_init__` converts and validates
    them (InputError with a one-line message), so Python construction and spec parsing share one check.
    """

    type_name: ClassVar[str]

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.init and "kind" in f.metadata:
                convert = _CONVERTERS[f.metadata["kind"]]
                object.__setattr__(self, f.name, convert(getattr(self, f.name), f.name))
        self._validate()

    def _validate(self) -> None:
        """Checks across fields; raise InputError."""

    def __call__(self, joints: Tensor, lengths: Tensor | None = None) -> Tensor:
        """Loss per sample (B,) of joints (B, T, 22, 3) with valid lengths (B,) (default: all frames)."""
        joints, lengths, _ = _prepare(joints, lengths)
        return self._loss(joints, lengths)

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        """joints (B, T, 22, 3) with invalid frames zeroed, lengths (B,) long <= T -> loss (B,)."""
        raise NotImplementedError

    def to_spec(self) -> dict:
        """The JSON spec entry (without weight) that `from_spec` turns back into an equal objective."""
        spec: dict[str, Any] = {"type": self.type_name}
        for f in fields(self):
            if f.init:
                value = getattr(self, f.name)
                if f.default is not MISSING and _safe_equal(value, f.default):
                    continue  # defaults stay implicit
                spec[f.name] = _spec_value(f.metadata.get("kind", ""), value)
        return spec

    @classmethod
    def from_spec(cls, spec: Mapping, *, length: int | None = None) -> BaseObjective:
        """Build from a spec entry (its "type", if given, must match); frames are checked against `length`."""
        if not isinstance(spec, Mapping):
            raise InputError(f"a {cls.type_name} spec must be a JSON object")
        spec = dict(spec)
        kind = spec.pop("type", cls.type_name)
        if kind != cls.type_name:
            raise InputError(f"spec type {_show(kind)} is not {cls.type_name}")
        names = {f.name: f for f in fields(cls) if f.init}
        unknown = set(spec) - set(names)
        if unknown:
            raise InputError(
                f"unknown field(s) {_names(unknown)[:100]}; "
                f"{cls.type_name} takes {', '.join(names)}"
            )
        missing = [n for n, f in names.items() if _is_required(f) and n not in spec]
        if missing:
            raise InputError(f"{cls.type_name} needs field(s) {', '.join(missing)}")
        objective = cls(**spec)
        if length is not None:
            objective.check_frames(length)
        return objective

    def check_frames(self, length: int) -> None:
        """Raise InputError if a frame or frame range of this objective falls outside a motion of `length`."""
        for f in fields(self):
            kind = f.metadata.get("kind")
            if kind == "frames":
                _check_frames(getattr(self, f.name), length, f.name)
            elif kind == "frame":
                _check_frame(getattr(self, f.name), length, f.name)


def _is_required(f) -> bool:
    return f.default is MISSING and f.default_factory is MISSING


def _safe_equal(a, b) -> bool:
    try:
        return bool(a == b)
    except (RuntimeError, ValueError, TypeError):
        return False


# ------------------------------------------------------------------------------------------------------------
# Library objectives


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
        weights = mask.to(targets.dtype) if self.weights is None else torch.as_tensor(
            _plain_array(self.weights, "weights"), dtype=targets.dtype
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
        if targets.ndim == 3:
            targets, mask, weights = targets[None], mask[None], weights[None]
        if targets.shape[0] not in (1, batch):
            raise ValueError(f"joint targets have batch {targets.shape[0]}, joints have batch {batch}")
        pad = frames - targets.shape[1]
        if pad > 0:
            targets = torch.nn.functional.pad(targets, (0, 0, 0, 0, 0, pad))
            mask = torch.nn.functional.pad(mask, (0, 0, 0, pad))
            weights = torch.nn.functional.pad(weights, (0, 0, 0, pad))
        targets, mask, weights = targets[:, :frames], mask[:, :frames], weights[:, :frames]
        valid = torch.arange(frames, device=joints.device) < lengths[:, None]  # (B, T)
        w = weights.to(joints) * (mask.to(joints.device) & valid[:, :, None])  # (B, T, 22)
        squared = ((joints - targets.to(joints)) ** 2).sum(-1)  # (B, T, 22)
        return (w * squared).sum((1, 2)) / (3 * w.sum((1, 2))).clamp(min=torch.finfo(joints.dtype).tiny)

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
        "positions", "weight"?}, ...]; frames are absolute (0-based) indices."""
        if not isinstance(spec, Mapping):
            raise InputError("a joint_targets spec must be a JSON object")
        unknown = set(spec) - {"type", "targets"}
        if unknown:
            raise InputError(f"unknown field(s) {_names(unknown)[:100]}; joint_targets takes targets")
        entries = spec.get("targets")
        if not isinstance(entries, list) or not entries:
            raise InputError("joint_targets needs 'targets': a non-empty list of {joint, frame, position}")
        limit = MAX_SPEC_FRAMES if length is None else length
        points: list[tuple[int, int, tuple[float, ...], float]] = []
        for i, entry in enumerate(entries):
            where = f"targets[{i}]"
            if not isinstance(entry, dict):
                raise InputError(f"{where} must be an object with joint, frame and position")
            extra = set(entry) - {"joint", "frame", "position", "frames", "positions", "weight"}
            if extra:
                raise InputError(f"{where} has unknown field(s): {_names(extra)}"[:200])
            if "joint" not in entry:
                raise InputError(f"{where} needs a 'joint'")
            joint = _joint(entry["joint"], where)
            weight = _number(entry.get("weight", 1.0), f"{where}.weight")
            if weight < 0:
                raise InputError(f"{where}.weight must be >= 0")
            if "frames" in entry or "positions" in entry:
                frames, positions = entry.get("frames"), entry.get("positions")
                lists = isinstance(frames, list) and isinstance(positions, list)
                if not lists or len(frames) != len(positions):
                    raise InputError(f"{where}: 'frames' and 'positions' must be lists of the same length")
                pairs = list(zip(frames, positions, strict=True))
            else:
                if "frame" not in entry or "position" not in entry:
                    raise InputError(f"{where} needs 'frame' and 'position'")
                pairs = [(entry["frame"], entry["position"])]
            for frame_value, position in pairs:
                frame = _integer(frame_value, f"{where}.frame")
                if not 0 <= frame < limit:
                    raise InputError(f"{where}.frame {frame} is outside the motion (0..{limit - 1})")
                points.append((frame, joint, _vector(position, 3, f"{where}.position"), weight))
        if not points:  # every entry gave empty "frames" / "positions" lists
            raise InputError("joint_targets needs at least one (frame, position) target")
        frames_needed = max(p[0] for p in points) + 1
        targets = torch.zeros(frames_needed, sk.NUM_JOINTS, 3, dtype=torch.float64)
        mask = torch.zeros(frames_needed, sk.NUM_JOINTS, dtype=torch.bool)
        weights = torch.zeros(frames_needed, sk.NUM_JOINTS, dtype=torch.float64)
        for frame, joint, position, weight in points:
            targets[frame, joint] = torch.tensor(position, dtype=torch.float64)
            mask[frame, joint] = True
            weights[frame, joint] = weight
        return cls(targets, mask, weights)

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


@dataclass(frozen=True, eq=True)
class HeightLimit(BaseObjective):
    """Keep joints above `min_height` and/or below `max_height` (metres, y) over `frames`.

    Violation per (frame, joint): relu(min - y) + relu(y - max); with min == max it is |y - h| (a target).
    """

    type_name: ClassVar[str] = "height_limit"
    joints: tuple[int, ...] = _spec_field("joints", (sk.HEAD,))
    min_height: float | None = _spec_field("optional_coordinate")
    max_height: float | None = _spec_field("optional_coordinate")
    frames: tuple[int, int | None] | None = _spec_field("frames")
    penalty: str = _spec_field("penalty", "squared")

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
        return _masked_mean(_penalize(violation, self.penalty), _window(lengths, y.shape[1], self.frames))


@dataclass(frozen=True, eq=True)
class AvoidSpheres(BaseObjective):
    """Keep joints out of spheres: violation relu(r - |p - c|) (penetration depth) per (frame, joint, sphere).

    centers (K, 3) metres, radii (K,) metres > 0. With `joints="pelvis", penalty="linear"` this is the
    authors' L_avoid (mean over frames and obstacles of the hinge on penetration depth).
    """

    type_name: ClassVar[str] = "avoid_spheres"
    centers: tuple[tuple[float, float, float], ...] = _required("points3")
    radii: tuple[float, ...] = _required("numbers")
    joints: tuple[int, ...] = _spec_field("joints", sk.ALL_JOINTS)
    frames: tuple[int, int | None] | None = _spec_field("frames")
    penalty: str = _spec_field("penalty", "squared")

    def _validate(self) -> None:
        if len(self.radii) != len(self.centers):
            raise InputError(f"avoid_spheres has {len(self.centers)} centers but {len(self.radii)} radii")
        if min(self.radii) <= 0:
            raise InputError("sphere radii must be positive")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        points = joints[:, :, list(self.joints), None, :]  # (B, T, J, 1, 3)
        distance = _norm(points - _constant(self.centers, joints))  # (B, T, J, K)
        depth = torch.relu(_constant(self.radii, joints) - distance)
        return _masked_mean(_penalize(depth, self.penalty), _window(lengths, joints.shape[1], self.frames))


@dataclass(frozen=True, eq=True)
class AvoidBoxes(BaseObjective):
    """Keep joints at least `margin` outside axis-aligned boxes: violation relu(margin - sdf(p)) per (frame,
    joint, box), with the exact box signed distance sdf (negative inside: the violation is margin + depth).

    mins, maxs (K, 3) metres, each max > min.
    """

    type_name: ClassVar[str] = "avoid_boxes"
    mins: tuple[tuple[float, float, float], ...] = _required("points3")
    maxs: tuple[tuple[float, float, float], ...] = _required("points3")
    joints: tuple[int, ...] = _spec_field("joints", sk.ALL_JOINTS)
    margin: float = _spec_field("number", 0.0)
    frames: tuple[int, int | None] | None = _spec_field("frames")
    penalty: str = _spec_field("penalty", "squared")

    def _validate(self) -> None:
        if len(self.mins) != len(self.maxs):
            raise InputError(f"avoid_boxes has {len(self.mins)} mins but {len(self.maxs)} maxs")
        if (np.asarray(self.maxs) <= np.asarray(self.mins)).any():
            raise InputError("every box max must be greater than its min on x, y and z")
        if self.margin < 0:
            raise InputError("margin must be >= 0")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        lo, hi = _constant(self.mins, joints), _constant(self.maxs, joints)  # (K, 3)
        points = joints[:, :, list(self.joints), None, :]  # (B, T, J, 1, 3)
        q = (points - (lo + hi) / 2).abs() - (hi - lo) / 2  # (B, T, J, K, 3)
        sdf = _norm(torch.relu(q)) + q.amax(-1).clamp(max=0)  # (B, T, J, K)
        violation = torch.relu(self.margin - sdf)
        selected = _window(lengths, joints.shape[1], self.frames)
        return _masked_mean(_penalize(violation, self.penalty), selected)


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
    height: float = _required("coordinate")
    z: float = _required("coordinate")
    depth: float = _spec_field("number", 0.2)
    x_min: float | None = _spec_field("optional_coordinate")
    x_max: float | None = _spec_field("optional_coordinate")
    margin: float = _spec_field("number", 0.1)
    joints: tuple[int, ...] = _spec_field("joints", sk.UPPER_BODY)
    frames: tuple[int, int | None] | None = _spec_field("frames")
    penalty: str = _spec_field("penalty", "squared")

    def _validate(self) -> None:
        if self.depth <= 0:
            raise InputError("bar depth must be positive")
        if self.margin < 0:
            raise InputError("margin must be >= 0")
        if self.x_min is not None and self.x_max is not None and self.x_min >= self.x_max:
            raise InputError("bar x_min must be below x_max")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        points = joints[:, :, list(self.joints)]  # (B, T, J, 3)
        x, y, z = points.unbind(-1)
        under = (z - self.z).abs() <= self.depth / 2 + self.margin
        if self.x_min is not None:
            under = under & (x >= self.x_min - self.margin)
        if self.x_max is not None:
            under = under & (x <= self.x_max + self.margin)
        violation = torch.where(under, torch.relu(y - (self.height - self.margin)), torch.zeros_like(y))
        selected = _window(lengths, joints.shape[1], self.frames)
        return _masked_mean(_penalize(violation, self.penalty), selected)


@dataclass(frozen=True, eq=True)
class StayInRegion(BaseObjective):
    """Keep joints inside a simple polygon on the floor plane: violation = distance (m, in x-z) to the
    polygon for joints outside it, 0 inside (even-odd crossing test for the sign, point-to-segment distances
    for the size).

    Give `polygon` [[x, z], ...] (>= 3 vertices, convex or not, not self-intersecting) or a square `half_size`
    around `center` (ProgMoGen's "walking inside a square" is half_size=1: |x|, |z| <= 1 m).
    """

    type_name: ClassVar[str] = "stay_in_region"
    polygon: tuple[tuple[float, float], ...] | None = _spec_field("polygon")
    half_size: float | None = _spec_field("optional_number")
    center: tuple[float, float] = _spec_field("vec2", (0.0, 0.0))
    joints: tuple[int, ...] = _spec_field("joints", sk.ALL_JOINTS)
    frames: tuple[int, int | None] | None = _spec_field("frames")
    penalty: str = _spec_field("penalty", "squared")
    vertices: tuple[tuple[float, float], ...] = field(init=False, repr=False, default=())

    def _validate(self) -> None:
        if (self.polygon is None) == (self.half_size is None):
            raise InputError("stay_in_region needs exactly one of polygon or half_size")
        if self.half_size is not None:
            if self.half_size <= 0:
                raise InputError("half_size must be positive")
            cx, cz, h = *self.center, self.half_size
            vertices = ((cx - h, cz - h), (cx + h, cz - h), (cx + h, cz + h), (cx - h, cz + h))
        else:
            if self.center != (0.0, 0.0):
                raise InputError("center goes with half_size; a polygon gives its vertices directly")
            vertices = self.polygon
            _check_polygon(np.asarray(vertices, dtype=np.float64))
        object.__setattr__(self, "vertices", vertices)

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        points = joints[:, :, list(self.joints)][..., [0, 2]]  # (B, T, J, 2) floor-plane x, z
        return _masked_mean(
            _penalize(polygon_distance(points, _constant(self.vertices, joints)), self.penalty),
            _window(lengths, joints.shape[1], self.frames),
        )


def polygon_distance(points: Tensor, vertices: Tensor) -> Tensor:
    """Distance (...,) from points (..., 2) to a simple polygon vertices (V, 2): 0 inside, > 0 outside."""
    a, b = vertices, vertices.roll(-1, dims=0)  # (V, 2) edge starts and ends
    edge = b - a
    rel = points[..., None, :] - a  # (..., V, 2)
    t = ((rel * edge).sum(-1) / (edge * edge).sum(-1)).clamp(0, 1)  # (..., V)
    distance = _norm(rel - t[..., None] * edge).amin(-1)  # (...,)
    px, pz = points[..., None, 0], points[..., None, 1]  # (..., 1)
    straddles = (a[:, 1] > pz) != (b[:, 1] > pz)  # (..., V) the edge crosses the horizontal line through p
    dz = torch.where(edge[:, 1] == 0, torch.ones_like(edge[:, 1]), edge[:, 1])
    crossing_x = a[:, 0] + (pz - a[:, 1]) * edge[:, 0] / dz
    inside = (straddles & (px < crossing_x)).sum(-1) % 2 == 1
    return torch.where(inside, torch.zeros_like(distance), distance)


def _cross2(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _check_polygon(vertices: np.ndarray) -> None:
    """InputError unless vertices (V, 2) form a simple polygon with non-zero area."""
    count = len(vertices)
    if count < 3:
        raise InputError(f"a polygon needs at least 3 vertices, got {count}")
    if count > MAX_POLYGON_VERTICES:
        raise InputError(f"a polygon may have at most {MAX_POLYGON_VERTICES} vertices, got {count}")
    a, b = vertices, np.roll(vertices, -1, axis=0)
    edges = b - a
    lengths = np.linalg.norm(edges, axis=1)
    if (lengths < 1e-9).any():
        raise InputError("polygon has repeated consecutive vertices")
    scale = max(float(np.abs(vertices).max()), 1.0)
    if abs(float(_cross2(a, b).sum())) / 2 < 1e-9 * scale * scale:
        raise InputError("polygon has zero area")

    def orient(p, q, r):  # sign of the turn p -> q -> r, broadcast
        value = _cross2(q - p, r - p)
        return np.sign(np.where(np.abs(value) < 1e-12 * scale * scale, 0.0, value))

    def on_segment(p, q, r):  # r on the bounding box of p-q (used when collinear)
        return ((np.minimum(p, q) <= r) & (r <= np.maximum(p, q))).all(-1)

    i, j = np.triu_indices(count, k=2)
    keep = ~((i == 0) & (j == count - 1))  # the first and last edges share a vertex
    i, j = i[keep], j[keep]
    p1, p2, p3, p4 = a[i], b[i], a[j], b[j]
    o1, o2, o3, o4 = orient(p1, p2, p3), orient(p1, p2, p4), orient(p3, p4, p1), orient(p3, p4, p2)
    crossing = (o1 != o2) & (o3 != o4) & (o1 != 0) & (o2 != 0) & (o3 != 0) & (o4 != 0)
    touching = (
        (o1 == 0) & on_segment(p1, p2, p3)
        | (o2 == 0) & on_segment(p1, p2, p4)
        | (o3 == 0) & on_segment(p3, p4, p1)
        | (o4 == 0) & on_segment(p3, p4, p2)
    )
    # adjacent edges that fold back onto each other
    folds = (np.abs(_cross2(edges, np.roll(edges, -1, axis=0))) < 1e-12 * scale * scale) & (
        (edges * np.roll(edges, -1, axis=0)).sum(1) < 0
    )
    if (crossing | touching).any() or folds.any():
        raise InputError("polygon edges intersect; give the vertices of a simple polygon in order")


@dataclass(frozen=True, eq=True)
class ReachGoal(BaseObjective):
    """Bring `joint` to `position` (metres) at `frame` (negative: from each sample's end; -1: last valid).

    Violation relu(|p - goal| - tolerance); a frame outside a sample's length contributes 0.
    """

    type_name: ClassVar[str] = "reach_goal"
    joint: int = _required("joint")
    position: tuple[float, float, float] = _required("vec3")
    frame: int = _spec_field("frame", -1)
    tolerance: float = _spec_field("number", 0.0)
    penalty: str = _spec_field("penalty", "squared")

    def _validate(self) -> None:
        if self.tolerance < 0:
            raise InputError("tolerance must be >= 0")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        frame = torch.full_like(lengths, self.frame) if self.frame >= 0 else lengths + self.frame  # (B,)
        inside = (frame >= 0) & (frame < lengths)
        index = frame.clamp(0, joints.shape[1] - 1)
        point = joints[torch.arange(joints.shape[0], device=joints.device), index, self.joint]  # (B, 3)
        violation = torch.relu(_norm(point - _constant(self.position, joints)) - self.tolerance)
        return torch.where(inside, _penalize(violation, self.penalty), torch.zeros_like(violation))


@dataclass(frozen=True, eq=True)
class FeetOnGround(BaseObjective):
    """No penetration and no floating: per frame, mean over `joints` of relu(floor - y) (below the floor) plus
    relu(min_j y_j - floor - tolerance) (the lowest foot joint off the ground: the body floats).

    The floating term assumes ground contact in every selected frame; restrict `frames` around jumps.
    HumanML3D foot joints sit 0..0.05 m above the floor when planted, hence the default tolerance.
    """

    type_name: ClassVar[str] = "feet_on_ground"
    joints: tuple[int, ...] = _spec_field("joints", sk.FEET)
    floor: float = _spec_field("coordinate", 0.0)
    tolerance: float = _spec_field("number", 0.05)
    frames: tuple[int, int | None] | None = _spec_field("frames")
    penalty: str = _spec_field("penalty", "squared")

    def _validate(self) -> None:
        if self.tolerance < 0:
            raise InputError("tolerance must be >= 0")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        y = joints[:, :, list(self.joints), 1]  # (B, T, J)
        below = _penalize(torch.relu(self.floor - y), self.penalty).mean(-1)  # (B, T)
        floating = _penalize(torch.relu(y.amin(-1) - self.floor - self.tolerance), self.penalty)  # (B, T)
        return _masked_mean(below + floating, _window(lengths, y.shape[1], self.frames))


@dataclass(frozen=True, eq=True)
class NoSkating(BaseObjective):
    """Penalise horizontal foot speed while the foot is low: per transition t -> t+1 and joint,
    c * penalty(relu(v - max_speed)) with v the x-z speed (m/s at `fps`) and the soft contact weight
    c = sigmoid((height_threshold - y_mid) / softness), y_mid the mean height over the two frames.

    Both c and v are differentiable, so the optimiser may stop the foot or lift it. 0 for a still foot; a high
    foot contributes only the sigmoid's tail (about 1e-11 of its speed penalty at 0.25 m above the threshold).
    """

    type_name: ClassVar[str] = "no_skating"
    joints: tuple[int, ...] = _spec_field("joints", sk.FEET)
    height_threshold: float = _spec_field("number", 0.05)
    softness: float = _spec_field("number", 0.01)
    max_speed: float = _spec_field("number", 0.0)
    fps: float = _spec_field("number", float(sk.FPS))
    frames: tuple[int, int | None] | None = _spec_field("frames")
    penalty: str = _spec_field("penalty", "squared")

    def _validate(self) -> None:
        if self.softness <= 0 or self.fps <= 0:
            raise InputError("softness and fps must be positive")
        if self.max_speed < 0:
            raise InputError("max_speed must be >= 0")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        feet = joints[:, :, list(self.joints)]  # (B, T, J, 3)
        step = feet[:, 1:] - feet[:, :-1]  # (B, T-1, J, 3)
        speed = _norm(step[..., [0, 2]]) * self.fps  # (B, T-1, J)
        height = (feet[:, 1:, :, 1] + feet[:, :-1, :, 1]) / 2
        contact = torch.sigmoid((self.height_threshold - height) / self.softness)
        value = contact * _penalize(torch.relu(speed - self.max_speed), self.penalty)
        return _masked_mean(value, _velocity_mask(_window(lengths, feet.shape[1], self.frames), 1))


@dataclass(frozen=True, eq=True)
class HandContact(BaseObjective):
    """Keep `joint` (a wrist, say) within `distance` of `target` (a point [x, y, z] or a joint) over `frames`.

    Violation relu(|p - q| - distance) per frame.
    """

    type_name: ClassVar[str] = "hand_contact"
    joint: int = _required("joint")
    target: int | tuple[float, float, float] = _required("target")
    distance: float = _spec_field("number", 0.0)
    frames: tuple[int, int | None] | None = _spec_field("frames")
    penalty: str = _spec_field("penalty", "squared")

    def _validate(self) -> None:
        if self.distance < 0:
            raise InputError("distance must be >= 0")
        if self.target == self.joint:
            raise InputError("hand_contact target joint is the hand joint itself")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        hand = joints[:, :, self.joint]  # (B, T, 3)
        target = joints[:, :, self.target] if isinstance(self.target, int) else _constant(self.target, joints)
        violation = torch.relu(_norm(hand - target) - self.distance)  # (B, T)
        selected = _window(lengths, joints.shape[1], self.frames)
        return _masked_mean(_penalize(violation, self.penalty), selected)


@dataclass(frozen=True, eq=True)
class SpeedLimit(BaseObjective):
    """Keep joint speeds (m/s, first differences at `fps`) at most `max_speed`: violation relu(v - max)."""

    type_name: ClassVar[str] = "speed_limit"
    joints: tuple[int, ...] = _required("joints")
    max_speed: float = _required("number")
    fps: float = _spec_field("number", float(sk.FPS))
    frames: tuple[int, int | None] | None = _spec_field("frames")
    penalty: str = _spec_field("penalty", "squared")

    def _validate(self) -> None:
        if self.max_speed < 0 or self.fps <= 0:
            raise InputError("max_speed must be >= 0 and fps positive")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        points = joints[:, :, list(self.joints)]  # (B, T, J, 3)
        speed = _norm(points[:, 1:] - points[:, :-1]) * self.fps  # (B, T-1, J)
        violation = torch.relu(speed - self.max_speed)
        selected = _velocity_mask(_window(lengths, points.shape[1], self.frames), 1)
        return _masked_mean(_penalize(violation, self.penalty), selected)


@dataclass(frozen=True, eq=True)
class AccelerationLimit(BaseObjective):
    """Keep joint accelerations (m/s^2, second differences at `fps`) at most `max_acceleration`."""

    type_name: ClassVar[str] = "acceleration_limit"
    joints: tuple[int, ...] = _required("joints")
    max_acceleration: float = _required("number")
    fps: float = _spec_field("number", float(sk.FPS))
    frames: tuple[int, int | None] | None = _spec_field("frames")
    penalty: str = _spec_field("penalty", "squared")

    def _validate(self) -> None:
        if self.max_acceleration < 0 or self.fps <= 0:
            raise InputError("max_acceleration must be >= 0 and fps positive")

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        points = joints[:, :, list(self.joints)]  # (B, T, J, 3)
        accel = _norm(points[:, 2:] - 2 * points[:, 1:-1] + points[:, :-2]) * self.fps**2  # (B, T-2, J)
        violation = torch.relu(accel - self.max_acceleration)
        selected = _velocity_mask(_window(lengths, points.shape[1], self.frames), 2)
        return _masked_mean(_penalize(violation, self.penalty), selected)


# ------------------------------------------------------------------------------------------------------------
# User objectives ("module:function"): these run user code, so they must only come from trusted input.

_NAME = r"[A-Za-z_][A-Za-z0-9_]*"
_REFERENCE = re.compile(rf"{_NAME}(\.{_NAME})*:{_NAME}(\.{_NAME})*")


@dataclass(frozen=True, eq=True)
class PythonObjective(BaseObjective):
    """A user objective `function="module:attr"`: importing the module runs its code (trusted input only).

    The callable gets joints (B, T, 22, 3) with frames beyond each length zeroed and lengths (B,), and must
    return a loss tensor (B,).
    """

    type_name: ClassVar[str] = "python"
    function: str = _required("function")
    fn: Callable[[Tensor, Tensor], Tensor] = field(init=False, repr=False, compare=False, default=None)

    def _validate(self) -> None:
        object.__setattr__(self, "fn", _import_callable(self.function))

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        try:
            loss = self.fn(joints, lengths)
        except Exception as error:  # the user's function failed: one line, not a traceback deep in sampling
            raise InputError(f"user objective {self.function} failed: {_one_line(error)}") from None
        if not isinstance(loss, Tensor) or loss.shape != (joints.shape[0],):
            shape = tuple(loss.shape) if isinstance(loss, Tensor) else type(loss).__name__
            expected = (joints.shape[0],)
            message = f"user objective {self.function} must return a loss of shape {expected}, got {shape}"
            raise InputError(message)
        return loss


def _one_line(error: BaseException) -> str:
    return " ".join(f"{type(error).__name__}: {error}".split())[:200]


def _import_module(name: str):
    """Import `name` from sys.path, or else from the current directory (without changing sys.path)."""
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as error:
        top = name.split(".")[0]
        if error.name != top:
            raise
        package = Path.cwd() / top
        path = package / "__init__.py" if (package / "__init__.py").is_file() else Path.cwd() / f"{top}.py"
        if not path.is_file():
            raise
        spec = importlib.util.spec_from_file_location(
            top, path, submodule_search_locations=[str(package)] if path.name == "__init__.py" else None
        )
        module = importlib.util.module_from_spec(spec)
        sys.modules[top] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            sys.modules.pop(top, None)
            raise
        return importlib.import_module(name)


def _import_callable(reference: str) -> Callable:
    module_name, _, attribute = reference.partition(":")
    try:
        target = _import_module(module_name)
    except ModuleNotFoundError as error:
        raise InputError(
            f"cannot import {module_name!r} for objective {reference!r}: no module {error.name!r} on "
            "sys.path or in the current directory"
        ) from None
    except Exception as error:  # the user's module failed while running
        message = f"importing {module_name!r} for objective {reference!r} failed: {_one_line(error)}"
        raise InputError(message) from None
    for part in attribute.split("."):
        if not hasattr(target, part):
            raise InputError(f"module {module_name!r} has no attribute {attribute!r}")
        target = getattr(target, part)
    if not callable(target):
        raise InputError(f"objective {reference!r} is a {type(target).__name__}, not a callable")
    return target


def resolve_objective(objective: Objective | str) -> Objective:
    """A callable objective as is, or "module:function" imported: this RUNS the module, trusted input only."""
    if isinstance(objective, str):
        if not _REFERENCE.fullmatch(objective):
            raise InputError(f"an objective reference looks like 'module:function', got {_show(objective)}")
        return PythonObjective(objective)
    if not callable(objective):
        kind = type(objective).__name__
        raise InputError(f"an objective must be callable or 'module:function', got {kind}")
    return objective


# ------------------------------------------------------------------------------------------------------------
# Weighted sums and spec files


@dataclass(frozen=True, eq=False)
class WeightedSum(_Combinable):
    """Sum of weight * objective: terms ((weight, objective), ...), weights >= 0; nested sums flatten."""

    terms: tuple[tuple[float, Objective], ...]

    def __post_init__(self) -> None:
        flat: list[tuple[float, Objective]] = []
        for term in self.terms:
            if not isinstance(term, tuple | list) or len(term) != 2:
                raise InputError("WeightedSum terms must be (weight, objective) pairs")
            weight, objective = _number(term[0], "objective weight"), term[1]
            if weight < 0:
                raise InputError("objective weights must be >= 0 (objectives are penalties)")
            if not callable(objective):
                raise InputError(f"objective {type(objective).__name__} is not callable")
            if isinstance(objective, WeightedSum):
                flat.extend((weight * w, o) for w, o in objective.terms)
            else:
                flat.append((weight, objective))
        object.__setattr__(self, "terms", tuple(flat))

    def __call__(self, joints: Tensor, lengths: Tensor | None = None) -> Tensor:
        """Loss per sample (B,) of joints (B, T, 22, 3) with valid lengths (B,)."""
        joints, lengths, _ = _prepare(joints, lengths)
        total = joints.new_zeros(joints.shape[0])
        for weight, objective in self.terms:
            total = total + weight * objective(joints, lengths)
        return total

    def to_spec(self) -> dict:
        """{"objectives": [...]} (library and "module:function" objectives only)."""
        entries = []
        for weight, objective in self.terms:
            if not isinstance(objective, BaseObjective):
                raise TypeError(f"{objective!r} has no spec (only library and module:function objectives do)")
            entries.append({**objective.to_spec(), "weight": weight})
        return {"objectives": entries}


OBJECTIVE_TYPES: dict[str, type[BaseObjective]] = {
    cls.type_name: cls
    for cls in (
        JointTargets, HeightLimit, AvoidSpheres, AvoidBoxes, OverheadBar, StayInRegion, ReachGoal,
        FeetOnGround, NoSkating, HandContact, SpeedLimit, AccelerationLimit, PythonObjective,
    )
}


def objective_from_spec(
    spec: Mapping, *, length: int | None = None, allow_python: bool = False
) -> WeightedSum:
    """Build a WeightedSum from a parsed spec {"objectives": [...], "length"?, "text"?, "description"?}."""
    if not isinstance(spec, Mapping):
        raise InputError("an objective spec must be a JSON object with 'objectives'")
    unknown = set(spec) - {"objectives", "length", "text", "description"}
    if unknown:
        raise InputError(f"unknown objective spec field(s): {_names(unknown)}"[:200])
    if spec.get("length") is not None:
        own_length = _length(spec["length"], min_frames=1)
        length = own_length if length is None else length
    if length is not None:
        length = _length(length, min_frames=1)
    entries = spec.get("objectives")
    if not isinstance(entries, list) or not entries:
        raise InputError("objective spec 'objectives' must be a non-empty list")
    terms = []
    for i, entry in enumerate(entries):
        where = f"objectives[{i}]"
        if not isinstance(entry, Mapping):
            raise InputError(f"{where} must be an object with a 'type'")
        kind = entry.get("type")
        if not isinstance(kind, str) or kind not in OBJECTIVE_TYPES:
            known = ", ".join(OBJECTIVE_TYPES)
            raise InputError(f"{where}: unknown objective type {_show(kind)}; known: {known}")
        if kind == PythonObjective.type_name and not allow_python:
            raise InputError(f"{where}: 'python' objectives run user code and are disabled here")
        fields_ = {k: v for k, v in entry.items() if k != "weight"}
        try:
            weight = _number(entry.get("weight", 1.0), "weight")
            if weight < 0:
                raise InputError("weight must be >= 0")
            terms.append((weight, OBJECTIVE_TYPES[kind].from_spec(fields_, length=length)))
        except InputError as error:
            raise InputError(f"{where} ({kind}): {error}"[:300]) from None
    return WeightedSum(tuple(terms))


def load_objective(
    source: str | Path | Mapping, *, length: int | None = None, allow_python: bool = False
) -> WeightedSum:
    """Read an objective spec (a .json path or a parsed dict) and validate it; frames are checked against
    `length` (or the spec's "length") when given. `allow_python=True` admits "python" entries, which import
    and run user modules: never set it for specs from an untrusted source.
    """
    if isinstance(source, Mapping):
        return objective_from_spec(source, length=length, allow_python=allow_python)
    if not isinstance(source, str | Path):
        raise InputError(f"an objective spec must be a JSON object with 'objectives' or a path to one, "
                         f"got {type(source).__name__}")
    path = Path(source)
    if path.suffix.lower() != ".json":
        raise InputError(f"objective spec must be a .json file, got {path.name!r}")
    if not path.is_file():
        raise InputError(f"objective spec not found: {path}")
    if path.stat().st_size > MAX_SPEC_BYTES:
        raise InputError(f"objective spec {path} is larger than {MAX_SPEC_BYTES // (1024 * 1024)} MB")
    try:
        spec = json.loads(path.read_text(encoding="utf-8"))
    except ValueError as error:  # JSONDecodeError, UnicodeDecodeError, an integer of > 4300 digits
        message = " ".join(str(error).split())[:200]
        raise InputError(f"objective spec {path} is not valid JSON: {message}") from None
    except RecursionError:
        raise InputError(f"objective spec {path} is nested too deeply") from None
    return objective_from_spec(spec, length=length, allow_python=allow_python)


# ------------------------------------------------------------------------------------------------------------
# ProgMoGen's HSI tasks (MaskControl Tab. 4), as defined in HanchaoLiu/ProgMoGen task_configs_eval/*


class HSITask(NamedTuple):
    """A human-scene-interaction benchmark task: prompt, objective and its measurement.

    measure(joints (B, T, 22, 3), lengths (B,)) -> {"constraint_error": (B,) metres, ...}; head_height adds
    "unsuccessful" (B,) bool.
    """

    text: str
    objective: WeightedSum
    measure: Callable[[Tensor, Tensor], dict[str, Tensor]]


HSI_TASKS = ("head_height", "barrier", "square")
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


def _keyframes(length: int) -> tuple[int, int, int]:
    return 0, length // 2, length - 1


def _require_length(lengths: Tensor | None, length: int, batch: int) -> None:
    if lengths is not None and (torch.as_tensor(lengths).reshape(batch) < length).any():
        raise InputError(f"this task was built for {length}-frame motions; a sample is shorter")


def measure_head_height(
    joints: Tensor, lengths: Tensor | None = None, *, length: int, heights: tuple[float, float, float]
) -> dict[str, Tensor]:
    """Head-height error: mean |y_head - h| over frames (0, L//2, L-1); unsuccessful if any is >= 0.05 m."""
    _require_length(lengths, length, joints.shape[0])
    y = joints[:, list(_keyframes(length)), sk.HEAD, 1]  # (B, 3)
    error = (y - _constant(heights, joints)).abs()
    return {"constraint_error": error.mean(-1), "unsuccessful": (error >= HEAD_HEIGHT_TOLERANCE).any(-1)}


def measure_barrier(joints: Tensor, lengths: Tensor | None = None, *, length: int) -> dict[str, Tensor]:
    """ProgMoGen's overhead-barrier loss: mean of (head term, foot term), hinges in metres.

    Head term: mean of relu(1.5 - y_head(0)), relu(1.5 - y_head(L-1)), relu(y_head(L//2) - 0.5).
    Foot term: mean over both feet of relu(y_foot(L//2)).
    """
    _require_length(lengths, length, joints.shape[0])
    first, middle, last = _keyframes(length)
    head = joints[:, :, sk.HEAD, 1]  # (B, T)
    head_term = (
        torch.relu(1.5 - head[:, first]) + torch.relu(1.5 - head[:, last]) + torch.relu(head[:, middle] - 0.5)
    ) / 3
    foot_term = torch.relu(joints[:, middle, list(sk.FEET), 1]).mean(-1)
    return {"constraint_error": (head_term + foot_term) / 2}


def measure_square(
    joints: Tensor, lengths: Tensor | None = None, *, half_size: float = 1.0
) -> dict[str, Tensor]:
    """ProgMoGen's limited-space loss: mean of relu(x-1), relu(-1-x), relu(z-1), relu(-1-z), each averaged
    over all joints and valid frames (ProgMoGen averages its full 196-frame tensor: equal at length 196)."""
    joints, lengths, valid = _prepare(joints, lengths)
    x, z = joints[..., 0], joints[..., 2]  # (B, T, 22)
    h = half_size
    terms = torch.relu(x - h) + torch.relu(-h - x) + torch.relu(z - h) + torch.relu(-h - z)
    return {"constraint_error": _masked_mean(terms / 4, valid)}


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
        objective equals ProgMoGen's loss (linear hinges, weights 1/6, 1/6, 1/6 and 1/2), as does the measure.
    square: all joints inside |x|, |z| <= 1 m; objective: StayInRegion (linear distance outside the square);
        measure: ProgMoGen's per-axis hinge mean.
    """
    if name not in HSI_TASKS:
        raise InputError(f"unknown HSI task {_show(name)}; choose one of {', '.join(HSI_TASKS)}")
    length = _length(length)
    first, middle, last = _keyframes(length)
    if name == "head_height":
        heights = tuple(_coordinate(h, "head height") for h in head_heights)
        if len(heights) != 3:
            raise InputError("head_heights must give 3 heights (frames 0, L//2, L-1)")
        terms = [
            (weight, HeightLimit((sk.HEAD,), min_height=h, max_height=h, frames=(frame, frame + 1)))
            for weight, h, frame in zip((1.0, 2.0, 1.0), heights, (first, middle, last), strict=True)
        ]
        measure = functools.partial(measure_head_height, length=length, heights=heights)
        return HSITask(text or "a person walks forward.", WeightedSum(tuple(terms)), measure)
    if name == "barrier":
        terms = (
            (1 / 6, HeightLimit((sk.HEAD,), min_height=1.5, frames=(first, first + 1), penalty="linear")),
            (1 / 6, HeightLimit((sk.HEAD,), min_height=1.5, frames=(last, last + 1), penalty="linear")),
            (1 / 6, HeightLimit((sk.HEAD,), max_height=0.5, frames=(middle, middle + 1), penalty="linear")),
            (1 / 2, HeightLimit(sk.FEET, max_height=0.0, frames=(middle, middle + 1), penalty="linear")),
        )
        measure = functools.partial(measure_barrier, length=length)
        return HSITask(text or HSI_PROMPTS[0], WeightedSum(terms), measure)
    objective = WeightedSum(((1.0, StayInRegion(half_size=1.0, joints=sk.ALL_JOINTS, penalty="linear")),))
    return HSITask(text or HSI_PROMPTS[3], objective, functools.partial(measure_square, half_size=1.0))


def scene_overlays(objective) -> tuple[list[dict], list[list[list[float]]]]:
    """Obstacles and floor regions of an objective, in the renderer's overlay format."""
    obstacles: list[dict] = []
    regions: list[list[list[float]]] = []
    terms = objective.terms if isinstance(objective, WeightedSum) else ((1.0, objective),)
    for _, term in terms:
        if isinstance(term, AvoidSpheres):
            obstacles += [{"type": "sphere", "center": list(c), "radius": r}
                          for c, r in zip(term.centers, term.radii, strict=True)]
        elif isinstance(term, AvoidBoxes):
            obstacles += [{"type": "box", "min": list(lo), "max": list(hi)}
                          for lo, hi in zip(term.mins, term.maxs, strict=True)]
        elif isinstance(term, StayInRegion):
            regions.append([list(v) for v in term.vertices])
    return obstacles, regions


def load_objective_for_cli(spec: str, length: int) -> tuple[Objective, list[dict], list[list[list[float]]]]:
    """`--objective` of the CLI: a .json spec, `hsi:head_height|barrier|square`, or `module:function` (runs
    the user's own code, which is what a command-line user asks for). Returns (objective, obstacles, regions)."""
    if spec.startswith("hsi:"):
        objective = hsi_preset(spec[4:], length).objective
    elif spec.lower().endswith(".json"):
        objective = load_objective(spec, length=length, allow_python=True)
    elif ":" in spec:
        objective = resolve_objective(spec)
    else:
        raise InputError(f"--objective must be a .json spec, hsi:NAME ({', '.join(HSI_TASKS)}) or module:function")
    obstacles, regions = scene_overlays(objective)
    return objective, obstacles, regions
