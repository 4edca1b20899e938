"""The points table of the floor plan: its rows checked into `CanvasPoint`s, their frames spread per joint,
and the points turned into a `ControlSignal` (keyframes: one target per point; path: a polyline per joint).

Everything here is a pure function of the table's value (tested without a browser or a model).
"""

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from maskcontrol.apps.web.limits import HEIGHT_RANGE, MAX_POINTS, cell_number, is_blank
from maskcontrol.errors import InputError
from maskcontrol.generation.control import ControlSignal
from maskcontrol.motion import skeleton as sk

MODES = ("keyframes", "path")
FRAME_MODES = ("spread evenly", "from table")
COLUMNS = ["joint", "x (m)", "z (m)", "height (m)", "frame"]

# Typical standing heights (m) of each joint: the default height of a new point for that joint.
DEFAULT_HEIGHTS = {
    "pelvis": 0.92,
    "left_hip": 0.88,
    "right_hip": 0.88,
    "spine1": 1.0,
    "left_knee": 0.5,
    "right_knee": 0.5,
    "spine2": 1.12,
    "left_ankle": 0.08,
    "right_ankle": 0.08,
    "spine3": 1.18,
    "left_foot": 0.04,
    "right_foot": 0.04,
    "neck": 1.42,
    "left_collar": 1.36,
    "right_collar": 1.36,
    "head": 1.55,
    "left_shoulder": 1.38,
    "right_shoulder": 1.38,
    "left_elbow": 1.1,
    "right_elbow": 1.1,
    "left_wrist": 0.9,
    "right_wrist": 0.9,
}


@dataclass(frozen=True)
class CanvasPoint:
    joint: int
    x: float
    z: float
    height: float
    frame: int | None = None

    @property
    def position(self) -> tuple[float, float, float]:
        return (self.x, self.height, self.z)  # world frame: Y up


def table_rows(value: Any) -> list[list]:
    """The rows of a Dataframe value (list of lists, a {"data": ...} dict, a pandas frame or None)."""
    if value is None:
        return []
    if hasattr(value, "values") and hasattr(value, "columns"):  # pandas
        value = value.values.tolist()
    elif isinstance(value, dict):
        value = value.get("data") or []
    elif isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list):
        raise InputError("the points table is malformed")
    rows = []
    for row in value:
        row = list(row) if isinstance(row, list | tuple) else [row]
        if all(is_blank(cell) for cell in row):
            continue
        rows.append(row)
    return rows


def parse_points(value: Any) -> list[CanvasPoint]:
    """Validate the points table: rows [joint, x, z, height, frame (blank: assigned)]."""
    rows = table_rows(value)
    if len(rows) > MAX_POINTS:
        raise InputError(f"at most {MAX_POINTS} points, got {len(rows)}")
    points = []
    for i, row in enumerate(rows, start=1):
        where = f"point {i}"
        row = row + [None] * (len(COLUMNS) - len(row))
        if len(row) > len(COLUMNS):
            raise InputError(f"{where}: expected {len(COLUMNS)} columns")
        joint_value = row[0].strip() if isinstance(row[0], str) else row[0]
        try:
            joint = sk.joint_id(joint_value if not isinstance(joint_value, float) else int(joint_value))
        except (ValueError, TypeError):
            raise InputError(f"{where}: unknown joint {str(row[0])[:30]!r}") from None
        x = cell_number(row[1], f"{where}: x")
        z = cell_number(row[2], f"{where}: z")
        if max(abs(x), abs(z)) > 100:
            raise InputError(f"{where}: x and z must be within +-100 m")
        height = cell_number(row[3], f"{where}: height")
        if not HEIGHT_RANGE[0] <= height <= HEIGHT_RANGE[1]:
            raise InputError(
                f"{where}: height {height:g} m is outside {HEIGHT_RANGE[0]:g}..{HEIGHT_RANGE[1]:g} m"
            )
        frame = None
        if not is_blank(row[4]):
            number = cell_number(row[4], f"{where}: frame")
            if not number.is_integer():
                raise InputError(f"{where}: frame must be a whole number, got {number:g}")
            frame = int(number)
        points.append(CanvasPoint(joint, x, z, height, frame))
    return points


def rows_are_valid(rows: Any) -> bool:
    """Whether `parse_points` accepts the table (undo re-spreads frames only then)."""
    try:
        parse_points(rows)
    except InputError:
        return False
    return True


def even_frames(count: int, length: int) -> list[int]:
    """Frames of `count` keyframes spread evenly over a `length`-frame motion: first at 0, last at length-1
    (a single keyframe goes to the last frame: "get there")."""
    if count <= 0:
        return []
    if count == 1:
        return [length - 1]
    return [int(round(f)) for f in np.linspace(0, length - 1, count)]


def _by_joint(points: Sequence[CanvasPoint]) -> dict[int, list[int]]:
    groups: dict[int, list[int]] = {}
    for i, point in enumerate(points):
        groups.setdefault(point.joint, []).append(i)
    return groups


def assign_frames(points: Sequence[CanvasPoint], length: int) -> list[CanvasPoint]:
    """The points with their frames spread evenly per joint (the table's "spread evenly")."""
    out = list(points)
    for indices in _by_joint(points).values():
        for i, frame in zip(indices, even_frames(len(indices), length), strict=True):
            p = out[i]
            out[i] = CanvasPoint(p.joint, p.x, p.z, p.height, frame)
    return out


def points_to_rows(points: Sequence[CanvasPoint]) -> list[list]:
    return [
        [
            sk.JOINT_NAMES[p.joint],
            round(p.x, 3),
            round(p.z, 3),
            round(p.height, 3),
            "" if p.frame is None else int(p.frame),
        ]
        for p in points
    ]


def resample_polyline(vertices: np.ndarray, count: int) -> np.ndarray:
    """`count` points evenly spaced by arc length along a polyline (K, 3), first and last on its ends."""
    vertices = np.asarray(vertices, dtype=np.float64)
    if len(vertices) == 1 or count == 1:
        return np.repeat(vertices[-1:] if count == 1 and len(vertices) > 1 else vertices[:1], count, axis=0)
    steps = np.linalg.norm(np.diff(vertices, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(steps)])
    if arc[-1] <= 1e-9:
        return np.repeat(vertices[:1], count, axis=0)
    wanted = np.linspace(0.0, arc[-1], count)
    return np.stack([np.interp(wanted, arc, vertices[:, k]) for k in range(vertices.shape[1])], axis=1)


def points_to_control(
    points: Sequence[CanvasPoint], length: int, *, mode: str = "keyframes", frame_mode: str = "spread evenly"
) -> ControlSignal | None:
    """The canvas points as a ControlSignal of `length` frames (None without points).

    keyframes: one target per point, at its frame (spread evenly per joint, or the table's frame).
    path: per joint, the points are a polyline. Spread evenly: resampled by arc length over all frames
    0..length-1. From table: each vertex at its frame (strictly increasing), positions linearly
    interpolated between them; frames before the first / after the last vertex are free.
    """
    if mode not in MODES:
        raise InputError(f"canvas mode must be one of {', '.join(MODES)}")
    if frame_mode not in FRAME_MODES:
        raise InputError(f"frame assignment must be one of {', '.join(FRAME_MODES)}")
    if not points:
        return None
    if len(points) > MAX_POINTS:
        raise InputError(f"at most {MAX_POINTS} points, got {len(points)}")
    if frame_mode == "spread evenly":
        points = assign_frames(points, length)
    dense = np.full((length, sk.NUM_JOINTS, 3), np.nan)
    for joint, indices in _by_joint(points).items():
        name = sk.JOINT_NAMES[joint]
        group = [points[i] for i in indices]
        for i, p in zip(indices, group, strict=True):
            if p.frame is None:
                raise InputError(
                    f"point {i + 1} ({name}) has no frame: fill the table's frame column "
                    "or choose 'spread evenly'"
                )
            if not 0 <= p.frame < length:
                raise InputError(
                    f"point {i + 1} ({name}): frame {p.frame} is outside the motion (0..{length - 1})"
                )
        vertices = np.array([p.position for p in group])
        if mode == "keyframes":
            for i, p in zip(indices, group, strict=True):
                if np.isfinite(dense[p.frame, joint]).all():
                    raise InputError(f"point {i + 1} ({name}): two points on frame {p.frame}")
                dense[p.frame, joint] = p.position
        elif frame_mode == "spread evenly":
            dense[:, joint] = resample_polyline(vertices, length)
        else:
            frames = [p.frame for p in group]
            if any(b <= a for a, b in zip(frames, frames[1:], strict=False)):
                raise InputError(f"path of {name}: table frames must increase along the path")
            span = np.arange(frames[0], frames[-1] + 1)
            for k in range(3):
                dense[span, joint, k] = np.interp(span, frames, vertices[:, k])
    return ControlSignal.from_dense(dense)
