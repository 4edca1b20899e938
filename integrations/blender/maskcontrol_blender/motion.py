"""The server's answer as a motion: parsing and checking the JSON of POST /generate, forward kinematics.

`parse_response` reads the rig motion of a `GenerateResponse` (formats with "json", finish true):
``offsets`` (22, 3), ``root_translation`` (T, 3), ``local_rotations`` (T, 22, 4) w, x, y, z local to the
parent, ``global_positions`` (T, 22, 3), all metres, our axes (Y up). A rig joint j sits at
``p_j = p_parent + R_parent o_j`` with ``R_j = R_parent r_j`` (`forward_kinematics`), which the server's
``global_positions`` are, rounded to 1e-6.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

from . import geometry as g
from .names import JOINT_NAMES, NUM_JOINTS, PARENTS

# End Site offsets of the leaves in their own frame (metres, ours): the canonical rig's bone tails there.
END_SITES: dict[str, tuple[float, float, float]] = {
    "head": (0.0, 0.10, 0.0),
    "left_foot": (0.0, 0.0, 0.05),
    "right_foot": (0.0, 0.0, 0.05),
    "left_wrist": (0.08, 0.0, 0.0),
    "right_wrist": (-0.08, 0.0, 0.0),
}
# The child a joint with several children points its bone at.
PRIMARY_CHILD: dict[str, str] = {"pelvis": "spine1", "spine3": "neck"}


class MotionError(ValueError):
    """The server's answer is not a rig motion the add-on can import, said on one line."""


@dataclass
class Motion:
    """A rig motion in our axes (metres, Y up, 20 fps)."""

    fps: float
    joint_names: list[str]
    rig_joint_names: list[str]
    parents: list[int]
    offsets: list[g.Vec]  # (22,)
    root: list[g.Vec]  # (T,)
    rotations: list[list[g.Quat]]  # (T, 22) local, w x y z
    positions: list[list[g.Vec]]  # (T, 22) the server's global positions
    report: dict = field(default_factory=dict)
    text: str = ""

    @property
    def frames(self) -> int:
        return len(self.root)


def _vectors(value, width: int, what: str) -> list[tuple[float, ...]]:
    if not isinstance(value, list):
        raise MotionError(f"the answer's {what} is missing (ask with formats ['json'] and finish true)")
    out = []
    for row in value:
        if not isinstance(row, list) or len(row) != width or not g.is_finite(row):
            raise MotionError(f"the answer's {what} holds a row that is not {width} finite numbers")
        out.append(tuple(float(c) for c in row))
    return out


def parse_response(data: dict | bytes | str) -> Motion:
    """A `Motion` from the JSON (a dict, or its text) of POST /generate; MotionError when it is not one."""
    if isinstance(data, (bytes, str)):
        try:
            data = json.loads(data)
        except ValueError:
            raise MotionError("the answer is not JSON") from None
    if not isinstance(data, dict):
        raise MotionError("the answer is not a JSON object")
    if "error" in data and "frames" not in data:
        raise MotionError(f"the server said: {data['error']}")
    names = data.get("joint_names")
    if names != list(JOINT_NAMES):
        raise MotionError("the answer's joint_names are not the 22 joints this add-on knows")
    if data.get("parents") != list(PARENTS):
        raise MotionError("the answer's parents are not the skeleton this add-on knows")
    rig_names = data.get("rig_joint_names")
    if (
        not isinstance(rig_names, list)
        or len(rig_names) != NUM_JOINTS
        or len(set(rig_names)) != NUM_JOINTS
        or not all(isinstance(n, str) and n.strip() for n in rig_names)
    ):
        raise MotionError("the answer's rig_joint_names are not 22 distinct names (was finish false?)")
    offsets = _vectors(data.get("offsets"), 3, "offsets")
    if len(offsets) != NUM_JOINTS:
        raise MotionError(f"the answer has {len(offsets)} offsets, not {NUM_JOINTS}")
    root = _vectors(data.get("root_translation"), 3, "root_translation")
    frames = len(root)
    if frames < 1:
        raise MotionError("the answer's motion has no frames")
    rotations_in = data.get("local_rotations")
    positions_in = data.get("global_positions")
    for what, value in (("local_rotations", rotations_in), ("global_positions", positions_in)):
        if value is None:
            raise MotionError(f"the answer's {what} are missing (ask with formats ['json'] and finish true)")
    if not isinstance(rotations_in, list) or len(rotations_in) != frames:
        raise MotionError("the answer's local_rotations do not have one row per frame")
    if not isinstance(positions_in, list) or len(positions_in) != frames:
        raise MotionError("the answer's global_positions do not have one row per frame")
    rotations, positions = [], []
    for t in range(frames):
        quats = _vectors(rotations_in[t], 4, "local_rotations")
        joints = _vectors(positions_in[t], 3, "global_positions")
        if len(quats) != NUM_JOINTS or len(joints) != NUM_JOINTS:
            raise MotionError(f"frame {t} of the answer does not have {NUM_JOINTS} joints")
        try:
            rotations.append([g.quat_normalized(q) for q in quats])
        except ValueError:
            raise MotionError(f"frame {t} of the answer has a zero rotation") from None
        positions.append(joints)
    fps = data.get("fps", 20.0)
    if not isinstance(fps, (int, float)) or not 1 <= fps <= 1000:
        raise MotionError(f"the answer's fps is {fps!r}")
    report = data.get("report") if isinstance(data.get("report"), dict) else {}
    return Motion(
        fps=float(fps),
        joint_names=list(names),
        rig_joint_names=[str(n) for n in rig_names],
        parents=list(PARENTS),
        offsets=offsets,  # type: ignore[arg-type]
        root=root,  # type: ignore[arg-type]
        rotations=rotations,  # type: ignore[arg-type]
        positions=positions,  # type: ignore[arg-type]
        report=report,
        text=str(report.get("text", "")),
    )


def forward_kinematics(motion: Motion) -> tuple[list[list[g.Vec]], list[list[g.Quat]]]:
    """(T, 22) joint positions and world rotations (ours) of the motion's root and local rotations."""
    positions, world = [], []
    for t in range(motion.frames):
        pos: list[g.Vec] = [motion.root[t]]
        rot: list[g.Quat] = [motion.rotations[t][0]]
        for j in range(1, NUM_JOINTS):
            parent = PARENTS[j]
            pos.append(g.add(pos[parent], g.quat_rotate(rot[parent], motion.offsets[j])))
            rot.append(g.quat_normalized(g.quat_mul(rot[parent], motion.rotations[t][j])))
        positions.append(pos)
        world.append(rot)
    return positions, world


def rest_positions(offsets: list[g.Vec]) -> list[g.Vec]:
    """(22,) joint positions of the rest pose (ours), the root at the origin."""
    out: list[g.Vec] = [(0.0, 0.0, 0.0)]
    for j in range(1, NUM_JOINTS):
        out.append(g.add(out[PARENTS[j]], offsets[j]))
    return out


def leg_length(offsets: list[g.Vec]) -> float:
    """Mean thigh + shin length (the retargeting scale, as `maskcontrol.motion.rig.Rig.leg_length`)."""
    ids = {name: i for i, name in enumerate(JOINT_NAMES)}
    return 0.5 * sum(
        g.norm(offsets[ids[f"{side}_knee"]]) + g.norm(offsets[ids[f"{side}_ankle"]])
        for side in ("left", "right")
    )


def max_position_error(motion: Motion) -> float:
    """Largest distance (m) between the server's global positions and the forward kinematics of its rig
    motion (a consistency check: about 1e-6)."""
    positions, _ = forward_kinematics(motion)
    return max(
        g.distance(a, b)
        for frame, server in zip(positions, motion.positions, strict=True)
        for a, b in zip(frame, server, strict=True)
    )
