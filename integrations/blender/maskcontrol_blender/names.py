"""Joint names: ours, SMPL's and Mixamo's, in one table, and how empties and bones are matched to our joints.

The table has one row per joint of our 22-joint skeleton (`maskcontrol.motion.skeleton.JOINT_NAMES`, SMPL
order): our name, the SMPL name (what the server's BVH and rig use) and the Mixamo name. Names are compared
normalised: a namespace (``mixamorig:``, ``rig|``) and Blender's duplicate suffix (``.001``) dropped,
lower case, only letters and digits (``L_Wrist``, ``l_wrist`` and ``LWrist`` are one name).

Mixamo's ``Spine1`` / ``Spine2`` are our spine2 / spine3 while SMPL's are spine1 / spine2: an empty named
``Spine1`` is read the SMPL way (our names and SMPL names come first); an armature is read as one family,
SMPL when it has a ``Pelvis`` bone, Mixamo when it has ``Hips``.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

# (ours, SMPL, Mixamo), our joint order (the server's `joint_names`, `parents`)
JOINT_TABLE: tuple[tuple[str, str, str], ...] = (
    ("pelvis", "Pelvis", "Hips"),
    ("left_hip", "L_Hip", "LeftUpLeg"),
    ("right_hip", "R_Hip", "RightUpLeg"),
    ("spine1", "Spine1", "Spine"),
    ("left_knee", "L_Knee", "LeftLeg"),
    ("right_knee", "R_Knee", "RightLeg"),
    ("spine2", "Spine2", "Spine1"),
    ("left_ankle", "L_Ankle", "LeftFoot"),
    ("right_ankle", "R_Ankle", "RightFoot"),
    ("spine3", "Spine3", "Spine2"),
    ("left_foot", "L_Foot", "LeftToeBase"),
    ("right_foot", "R_Foot", "RightToeBase"),
    ("neck", "Neck", "Neck"),
    ("left_collar", "L_Collar", "LeftShoulder"),
    ("right_collar", "R_Collar", "RightShoulder"),
    ("head", "Head", "Head"),
    ("left_shoulder", "L_Shoulder", "LeftArm"),
    ("right_shoulder", "R_Shoulder", "RightArm"),
    ("left_elbow", "L_Elbow", "LeftForeArm"),
    ("right_elbow", "R_Elbow", "RightForeArm"),
    ("left_wrist", "L_Wrist", "LeftHand"),
    ("right_wrist", "R_Wrist", "RightHand"),
)
JOINT_NAMES: tuple[str, ...] = tuple(row[0] for row in JOINT_TABLE)
SMPL_NAMES: tuple[str, ...] = tuple(row[1] for row in JOINT_TABLE)
MIXAMO_NAMES: tuple[str, ...] = tuple(row[2] for row in JOINT_TABLE)
JOINT_IDS: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}
PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
NUM_JOINTS = len(JOINT_NAMES)


def normalise(name: str) -> str:
    """A name as it is compared: no namespace, no ``.001`` suffix, lower-case letters and digits only."""
    name = re.sub(r"\.\d{3,}$", "", str(name).strip())
    name = name.rsplit(":", 1)[-1].rsplit("|", 1)[-1]
    return re.sub(r"[^a-z0-9]", "", name.lower())


def _table(names: Iterable[str]) -> dict[str, str]:
    return {normalise(name): ours for name, ours in zip(names, JOINT_NAMES, strict=True)}


_OURS = _table(JOINT_NAMES)
_SMPL = _table(SMPL_NAMES)
_MIXAMO = _table(MIXAMO_NAMES)
_EMPTY_LOOKUP: dict[str, str] = {**_MIXAMO, **_SMPL, **_OURS}  # ours and SMPL win over Mixamo


def joint_for_name(name: str) -> str | None:
    """Our joint name for an empty's (or a bone's) name, or None when it names none of our joints."""
    return _EMPTY_LOOKUP.get(normalise(name))


def armature_family(bone_names: Iterable[str]) -> str | None:
    """'smpl' (a Pelvis bone; our own names count as SMPL), 'mixamo' (a Hips bone) or None."""
    normalised = {normalise(n) for n in bone_names}
    if "pelvis" in normalised:
        return "smpl"
    if "hips" in normalised:
        return "mixamo"
    return None


def bone_map(bone_names: Iterable[str]) -> dict[str, str]:
    """{bone name: our joint} for the bones of an armature named the SMPL way (Pelvis, L_Hip, ... or our
    own names) or the Mixamo way (Hips, LeftUpLeg, ..., with or without a ``mixamorig:`` prefix). The
    first bone of each joint wins; an armature of neither family maps to {}."""
    bone_names = list(bone_names)
    family = armature_family(bone_names)
    if family is None:
        return {}
    table = {**_SMPL, **_OURS} if family == "smpl" else _MIXAMO
    out: dict[str, str] = {}
    taken: set[str] = set()
    for bone in bone_names:
        joint = table.get(normalise(bone))
        if joint is not None and joint not in taken:
            out[bone] = joint
            taken.add(joint)
    return out


def missing_joints(mapping: dict[str, str]) -> list[str]:
    """Our joints that no bone of a `bone_map` maps to, in our joint order."""
    found = set(mapping.values())
    return [name for name in JOINT_NAMES if name not in found]
