"""What every objective shares: the `Objective` protocol, `BaseObjective` (a library objective: a frozen
dataclass whose fields are its spec) and `WeightedSum` (`a + b`, `2.0 * a`).

Conventions of the library objectives (see the package docstring): a constraint's violation v >= 0 becomes
v^2 (`penalty="squared"`) or v (`"linear"`); the per-sample loss is the mean penalty over the selected
(frame, joint[, obstacle]) entries; frames at or beyond each sample's length are ignored.
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, fields
from typing import Any, ClassVar, Protocol, runtime_checkable

from torch import Tensor

from maskcontrol.errors import InputError
from maskcontrol.generation.objectives.tensors import prepare_joints
from maskcontrol.generation.objectives.values import (
    CONVERTERS,
    check_frame,
    check_frames,
    field_names,
    parse_number,
    show_value,
    spec_value,
)


@runtime_checkable
class Objective(Protocol):
    """A differentiable loss on joints (B, T, 22, 3) with valid lengths (B,): a loss per sample (B,)."""

    def __call__(self, joints: Tensor, lengths: Tensor) -> Tensor: ...


# ------------------------------------------------------------------------------------------------------------
# Base classes


class CombinableObjective:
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


class BaseObjective(CombinableObjective):
    """A library objective: a frozen dataclass whose fields are its spec.

    Subclasses declare fields with a conversion kind in their metadata (`values.spec_field`,
    `values.required_field`); `__post_init__` converts and validates them (InputError with a one-line
    message), so Python construction and spec parsing share one check.
    """

    type_name: ClassVar[str]
    # How much more the rig solve weighs this objective than Logits Optimization does (`for_rig_solve`):
    # the rig solve's soft penalty leaves some one-sided constraints a fraction of a millimetre violated.
    rig_solve_weight: ClassVar[float] = 1.0

    def for_rig_solve(self):
        """This objective as the rig solve weighs it (x `rig_solve_weight`)."""
        return self if self.rig_solve_weight == 1.0 else WeightedSum(((self.rig_solve_weight, self),))

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.init and "kind" in f.metadata:
                convert = CONVERTERS[f.metadata["kind"]]
                object.__setattr__(self, f.name, convert(getattr(self, f.name), f.name))
        self._validate()

    def _validate(self) -> None:
        """Checks across fields; raise InputError."""

    def __call__(self, joints: Tensor, lengths: Tensor | None = None) -> Tensor:
        """Loss per sample (B,) of joints (B, T, 22, 3) with valid lengths (B,) (default: all frames)."""
        joints, lengths, _ = prepare_joints(joints, lengths)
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
                spec[f.name] = spec_value(f.metadata.get("kind", ""), value)
        return spec

    @classmethod
    def from_spec(cls, spec: Mapping, *, length: int | None = None) -> BaseObjective:
        """Build from a spec entry (its "type", if given, must match); frames are checked against `length`."""
        if not isinstance(spec, Mapping):
            raise InputError(f"a {cls.type_name} spec must be a JSON object")
        spec = dict(spec)
        kind = spec.pop("type", cls.type_name)
        if kind != cls.type_name:
            raise InputError(f"spec type {show_value(kind)} is not {cls.type_name}")
        names = {f.name: f for f in fields(cls) if f.init}
        unknown = set(spec) - set(names)
        if unknown:
            raise InputError(
                f"unknown field(s) {field_names(unknown)[:100]}; {cls.type_name} takes {', '.join(names)}"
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
                check_frames(getattr(self, f.name), length, f.name)
            elif kind == "frame":
                check_frame(getattr(self, f.name), length, f.name)


def _is_required(f) -> bool:
    return f.default is MISSING and f.default_factory is MISSING


def _safe_equal(a, b) -> bool:
    try:
        return bool(a == b)
    except (RuntimeError, ValueError, TypeError):
        return False


@dataclass(frozen=True, eq=False)
class WeightedSum(CombinableObjective):
    """Sum of weight * objective: terms ((weight, objective), ...), weights >= 0; nested sums flatten."""

    terms: tuple[tuple[float, Objective], ...]

    def __post_init__(self) -> None:
        flat: list[tuple[float, Objective]] = []
        for term in self.terms:
            if not isinstance(term, tuple | list) or len(term) != 2:
                raise InputError("WeightedSum terms must be (weight, objective) pairs")
            weight, objective = parse_number(term[0], "objective weight"), term[1]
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
        joints, lengths, _ = prepare_joints(joints, lengths)
        total = joints.new_zeros(joints.shape[0])  # (B,)
        for weight, objective in self.terms:
            total = total + weight * objective(joints, lengths)
        return total

    def for_rig_solve(self) -> WeightedSum:
        """The sum as the rig solve weighs it: each library term x its class's `rig_solve_weight`."""
        return WeightedSum(tuple((w, for_rig_solve(o)) for w, o in self.terms))  # nested sums flatten

    def to_spec(self) -> dict:
        """{"objectives": [...]} (library and "module:function" objectives only)."""
        entries = []
        for weight, objective in self.terms:
            if not isinstance(objective, BaseObjective):
                raise TypeError(f"{objective!r} has no spec (only library and module:function objectives do)")
            entries.append({**objective.to_spec(), "weight": weight})
        return {"objectives": entries}


def for_rig_solve(objective):
    """The objective the rig solve uses for `objective`: its own `for_rig_solve()` where it has one (library
    objectives and their sums: each term scaled by its class's `rig_solve_weight`; batch wrappers pass it on
    to their parts), else `objective` unchanged (a user's callable)."""
    method = getattr(objective, "for_rig_solve", None)
    return method() if callable(method) else objective
