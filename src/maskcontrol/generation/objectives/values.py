"""Spec values of the library objectives: each field kind's conversion and check, shared by Python
construction and spec parsing, and the way back to JSON.

A field of a library objective declares its kind (`spec_field("joints", ...)`, `required_field("vec3")`);
`CONVERTERS[kind](value, name)` turns what a user gave (a JSON value, a tuple, a numpy or torch value) into
the stored value or raises an `InputError` with a one-line message naming the field, and
`spec_value(kind, value)` writes the stored value back as JSON.
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Callable
from dataclasses import field
from typing import Any

import numpy as np
from torch import Tensor

from maskcontrol.errors import InputError
from maskcontrol.motion import skeleton as sk

PENALTIES = ("squared", "linear")
MAX_SPEC_FRAMES = 4096  # largest frame index (and motion length) a spec may name
JOINT_GROUPS: dict[str, tuple[int, ...]] = {"all": sk.ALL_JOINTS, "feet": sk.FEET, **sk.BODY_PARTS}

_NAME = r"[A-Za-z_][A-Za-z0-9_]*"
REFERENCE_PATTERN = re.compile(rf"{_NAME}(\.{_NAME})*:{_NAME}(\.{_NAME})*")  # "module.sub:function.attr"


def show_value(value) -> str:
    """A user's value for a message: its repr, cut to 60 characters."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def field_names(keys) -> str:
    """Field names for a message, sorted, odd ones (newlines, non-strings) shown escaped."""
    shown = sorted(k if isinstance(k, str) and k.isidentifier() else repr(k) for k in keys)
    return ", ".join(shown)[:100]


def plain_value(value):
    """numpy / torch values as plain Python lists and scalars."""
    if isinstance(value, Tensor | np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def parse_number(value, what: str) -> float:
    value = plain_value(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(f"{what} must be a number, got {show_value(value)}")
    try:
        number = float(value)
    except OverflowError:
        raise InputError(f"{what} must be finite, got a number too large") from None
    if not math.isfinite(number):
        raise InputError(f"{what} must be finite, got {show_value(value)}")
    return number


def parse_coordinate(value, what: str) -> float:
    number = parse_number(value, what)
    if abs(number) > sk.MAX_COORDINATE:
        raise InputError(f"{what} must be within +-{sk.MAX_COORDINATE:g} m (positions are in metres)")
    return number


def parse_frame(value, what: str) -> int:
    """An integer frame index within +-MAX_SPEC_FRAMES (negative: counted from each sample's end)."""
    value = plain_value(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(f"{what} must be an integer frame index, got {show_value(value)}")
    number = float(value) if not isinstance(value, numbers.Integral) else 0.0
    integral = isinstance(value, numbers.Integral) or math.isfinite(number) and number == int(number)
    if not integral:
        raise InputError(f"{what} must be an integer frame index, got {show_value(value)}")
    if abs(int(value)) > MAX_SPEC_FRAMES:
        raise InputError(f"{what} {int(value)} is beyond +-{MAX_SPEC_FRAMES} frames")
    return int(value)


def parse_vector(value, size: int, what: str) -> tuple[float, ...]:
    value = plain_value(value)
    if not isinstance(value, list | tuple) or len(value) != size:
        names = " [x, y, z]" if size == 3 else " [x, z]"
        raise InputError(f"{what} must be a list of {size} numbers{names}")
    return tuple(parse_coordinate(v, what) for v in value)


def parse_points(value, size: int, what: str) -> tuple[tuple[float, ...], ...]:
    value = plain_value(value)
    if not isinstance(value, list | tuple) or not value:
        raise InputError(f"{what} must be a non-empty list of points")
    return tuple(parse_vector(v, size, f"{what}[{i}]") for i, v in enumerate(value))


def parse_numbers(value, what: str) -> tuple[float, ...]:
    value = plain_value(value)
    if not isinstance(value, list | tuple) or not value:
        raise InputError(f"{what} must be a non-empty list of numbers")
    return tuple(parse_number(v, f"{what}[{i}]") for i, v in enumerate(value))


def parse_joint(value, what: str) -> int:
    value = plain_value(value)
    try:
        return sk.joint_id(value)
    except ValueError as error:
        raise InputError(f"{what}: {error}") from None


def parse_joints(value, what: str) -> tuple[int, ...]:
    """Joint ids of a joint (name or id), a body part ("upper_body", "feet", "all", ...) or a joint list."""
    value = plain_value(value)
    if isinstance(value, str):
        key = value.strip().lower().replace("-", "_").replace(" ", "_")
        if key in JOINT_GROUPS:
            return JOINT_GROUPS[key]
        value = [value]
    elif isinstance(value, numbers.Integral) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, list | tuple) or not value:
        raise InputError(f"{what} must be a joint, a body part or a non-empty list of joints")
    return tuple(dict.fromkeys(parse_joint(v, what) for v in value))


def parse_optional_number(value, what: str) -> float | None:
    return None if value is None else parse_number(value, what)


def parse_optional_coordinate(value, what: str) -> float | None:
    return None if value is None else parse_coordinate(value, what)


def parse_frames(value, what: str) -> tuple[int, int | None] | None:
    """A frame range [start, end) (end None: to the end; negatives count from each sample's end) or None."""
    value = plain_value(value)
    if value is None:
        return None
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise InputError(f"{what} must be [start, end] (end exclusive or null; negatives count from the end)")
    start = parse_frame(value[0], f"{what} start")
    end = None if value[1] is None else parse_frame(value[1], f"{what} end")
    if end == 0 or (end is not None and (start >= 0) == (end >= 0) and end <= start):
        raise InputError(f"{what} [{start}, {end}] is an empty frame range")
    return start, end


def parse_penalty(value, what: str) -> str:
    if not isinstance(value, str) or value not in PENALTIES:
        raise InputError(f"{what} must be one of {', '.join(PENALTIES)}, got {show_value(value)}")
    return value


def parse_target(value, what: str) -> int | tuple[float, ...]:
    """A joint (name or id) or a point [x, y, z]."""
    value = plain_value(value)
    if isinstance(value, str) or isinstance(value, numbers.Integral) and not isinstance(value, bool):
        return parse_joint(value, what)
    if isinstance(value, list | tuple):
        return parse_vector(value, 3, what)
    raise InputError(f"{what} must be a joint (name or id) or a point [x, y, z]")


def parse_function(value, what: str) -> str:
    """A "module:function" reference (checked for its form only: nothing is imported here)."""
    if not isinstance(value, str) or not REFERENCE_PATTERN.fullmatch(value):
        raise InputError(f"{what} must be 'module:function' (dotted names), got {show_value(value)}")
    return value


CONVERTERS: dict[str, Callable[[Any, str], Any]] = {
    "number": parse_number,
    "coordinate": parse_coordinate,
    "optional_number": parse_optional_number,
    "optional_coordinate": parse_optional_coordinate,
    "frame": parse_frame,
    "frames": parse_frames,
    "joint": parse_joint,
    "joints": parse_joints,
    "vec3": lambda value, what: parse_vector(value, 3, what),
    "vec2": lambda value, what: parse_vector(value, 2, what),
    "points3": lambda value, what: parse_points(value, 3, what),
    "polygon": lambda value, what: None if value is None else parse_points(value, 2, what),
    "numbers": parse_numbers,
    "penalty": parse_penalty,
    "target": parse_target,
    "function": parse_function,
}


def parse_length(value, *, min_frames: int = sk.MIN_FRAMES) -> int:
    """A motion length in frames (InputError unless a finite integer in min_frames..MAX_SPEC_FRAMES)."""
    value = plain_value(value)
    if isinstance(value, float) and not math.isfinite(value):
        raise InputError(f"length must be an integer number of frames, got {show_value(value)}")
    return sk.validate_length(value, min_frames=min_frames, max_frames=MAX_SPEC_FRAMES)


def spec_value(kind: str, value):
    """A converted field value as JSON (joint ids as names, a known joint group by its name)."""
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


def check_frame(frame: int, length: int, what: str) -> None:
    """InputError unless `frame` (negative: from the end) lies inside a motion of `length` frames."""
    if not -length <= frame < length:
        raise InputError(f"{what} {frame} is outside the motion (0..{length - 1} or -{length}..-1)")


def check_frames(window: tuple[int, int | None] | None, length: int, what: str) -> None:
    """InputError unless the frame range `window` is non-empty inside a motion of `length` frames."""
    if window is None:
        return
    start, end = window
    lo = start if start >= 0 else length + start
    hi = length if end is None else (end if end >= 0 else length + end)
    if not (0 <= lo < length and lo < hi <= length):
        raise InputError(f"{what} [{start}, {end}] is outside the motion (0..{length - 1}) or empty")


def spec_field(kind: str, default=None, **kw):
    """An optional objective field converted as `kind` (see CONVERTERS)."""
    return field(default=default, metadata={"kind": kind}, **kw)


def required_field(kind: str):
    """A required objective field converted as `kind` (see CONVERTERS)."""
    return field(metadata={"kind": kind})
