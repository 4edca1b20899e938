"""Joint targets from the scene: empties named after our joints, their keyframes, our frames and axes.

The Blender side (`ui.py`) describes each empty as a `SceneEmpty`: its name, the world positions at its
location keyframes (Blender frames), and its world position now. `collect_targets` turns those into the
targets of a control spec:

- an empty whose name is one of our joint names, or an SMPL / Mixamo name (`names.joint_for_name`:
  ``right_wrist``, ``R_Wrist``, ``RightHand``, ``mixamorig:RightHand``, ``right_wrist.001``) is a target of
  that joint; other empties are ignored (and listed, so the panel can say so);
- each keyframe of its location is a target at that frame, an empty without keyframes one target at the
  current frame; Blender frame f is our frame f - frame_start (the motion's first frame sits on the scene's
  start frame, one motion frame per scene frame);
- positions are world space, turned from Blender's Z up to our Y up: (x, y, z)_ours = (x_b, z_b, -y_b).

Bad targets raise `TargetError` with one line that names the empty: a frame outside the motion, a
fractional keyframe, a position that is not finite or unreasonably far, two different positions for one
joint at one frame, more targets than the server takes.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from . import geometry, names

MIN_FRAMES, MAX_FRAMES = 40, 196  # the server's limits (frames at 20 fps)
MAX_TARGETS = 2000
MAX_COORDINATE = 1000.0  # metres: farther than this is a unit mistake
SAME_POSITION_M = 1e-4  # two targets of one joint at one frame this close are one target


class TargetError(ValueError):
    """A target that cannot be sent, said on one line."""


@dataclass(frozen=True)
class SceneEmpty:
    """What the add-on reads of one empty. `keys`: (Blender frame, world position at that frame) for each
    keyframe of its location (empty: not animated); `position`: its world position at the current frame
    (Blender axes, Z up)."""

    name: str
    position: tuple[float, float, float]
    keys: tuple[tuple[float, tuple[float, float, float]], ...] = ()


@dataclass(frozen=True)
class Target:
    joint: str
    frame: int  # our frame, 0-based
    position: tuple[float, float, float]  # ours: metres, Y up
    source: str  # the empty's name


@dataclass
class Collected:
    targets: list[Target] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)  # empties whose names are not joints

    def spec(self, length: int) -> dict | None:
        """The control spec of the targets ({"length", "targets": [{"joint", "frame", "position"}]}), or
        None without targets."""
        return control_spec(self.targets, length)


def check_length(length: int) -> int:
    if isinstance(length, bool) or not isinstance(length, int) or not MIN_FRAMES <= length <= MAX_FRAMES:
        raise TargetError(f"the length must be {MIN_FRAMES}..{MAX_FRAMES} frames (20 fps), got {length!r}")
    return length


def our_frame(blender_frame: float, frame_start: int, source: str) -> int:
    """Our (0-based) frame of a Blender frame: f - frame_start; keyframes must sit on whole frames."""
    rounded = round(float(blender_frame))
    if abs(float(blender_frame) - rounded) > 1e-3:
        raise TargetError(
            f"empty {source!r} has a keyframe at frame {blender_frame:g}, between frames: "
            "snap it to a whole frame"
        )
    return int(rounded) - int(frame_start)


def our_position(position: Sequence[float], source: str) -> tuple[float, float, float]:
    """A Blender world position in our axes, checked (finite, at most MAX_COORDINATE m away)."""
    if len(position) != 3 or not geometry.is_finite(position):
        raise TargetError(f"empty {source!r} has a position that is not three finite numbers")
    ours = geometry.blender_to_ours(position)
    if max(abs(c) for c in ours) > MAX_COORDINATE:
        raise TargetError(
            f"empty {source!r} is {max(abs(c) for c in ours):.0f} m from the origin: targets are in metres "
            "(is the scene in centimetres?)"
        )
    return ours


def collect_targets(
    empties: Iterable[SceneEmpty], *, frame_start: int, frame_current: int, length: int
) -> Collected:
    """The targets of the empties (see the module's docstring); TargetError for bad ones."""
    length = check_length(length)
    last = frame_start + length - 1
    out = Collected()
    seen: dict[tuple[str, int], Target] = {}
    for empty in sorted(empties, key=lambda e: e.name):
        joint = names.joint_for_name(empty.name)
        if joint is None:
            out.ignored.append(empty.name)
            continue
        keys = list(empty.keys) or [(frame_current, empty.position)]
        for blender_frame, position in keys:
            frame = our_frame(blender_frame, frame_start, empty.name)
            if not 0 <= frame < length:
                where = "keyframe" if empty.keys else "the current frame (no keyframes)"
                raise TargetError(
                    f"empty {empty.name!r}: {where} {round(float(blender_frame))} is outside the motion, "
                    f"frames {frame_start}..{last} (start frame {frame_start}, length {length})"
                )
            target = Target(joint, frame, our_position(position, empty.name), empty.name)
            other = seen.get((joint, frame))
            if other is not None:
                if geometry.distance(other.position, target.position) > SAME_POSITION_M:
                    raise TargetError(
                        f"empties {other.source!r} and {empty.name!r} both set {joint} at frame "
                        f"{frame + frame_start}, at different positions"
                    )
                continue
            seen[(joint, frame)] = target
            out.targets.append(target)
    if len(out.targets) > MAX_TARGETS:
        raise TargetError(f"{len(out.targets)} targets: the server takes at most {MAX_TARGETS}")
    out.targets.sort(key=lambda t: (names.JOINT_IDS[t.joint], t.frame))
    return out


def control_spec(targets: Sequence[Target], length: int) -> dict | None:
    """A control spec for the server ({"length", "targets": [...]}), None without targets."""
    if not targets:
        return None
    return {
        "length": check_length(length),
        "targets": [
            {"joint": t.joint, "frame": t.frame, "position": [_round(c) for c in t.position]} for t in targets
        ],
    }


def _round(value: float) -> float:
    rounded = round(float(value), 6)
    return 0.0 if rounded == 0 or math.isnan(rounded) else rounded
