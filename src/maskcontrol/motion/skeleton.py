"""The 22-joint SMPL / HumanML3D skeleton: the one source of truth for joint ids, names, chains and groups.

Every other module refers to joints through the names defined here, never through bare numbers.
"""

from __future__ import annotations

import math

import numpy as np

from maskcontrol.errors import InputError

FPS = 20  # HumanML3D frame rate (frames per second)
NUM_JOINTS = 22
MIN_FRAMES = 40  # shortest clip HumanML3D keeps
MAX_FRAMES = 196  # longest motion the models generate in one window
UNIT_LENGTH = 4  # frames per motion token (temporal downsampling of the tokenizer)
MAX_COORDINATE = 1000.0  # metres; a position farther from the origin is a unit mistake (and overflows fp16)

# Joint ids, SMPL order.
PELVIS = 0
LEFT_HIP = 1
RIGHT_HIP = 2
SPINE1 = 3
LEFT_KNEE = 4
RIGHT_KNEE = 5
SPINE2 = 6
LEFT_ANKLE = 7
RIGHT_ANKLE = 8
SPINE3 = 9
LEFT_FOOT = 10
RIGHT_FOOT = 11
NECK = 12
LEFT_COLLAR = 13
RIGHT_COLLAR = 14
HEAD = 15
LEFT_SHOULDER = 16
RIGHT_SHOULDER = 17
LEFT_ELBOW = 18
RIGHT_ELBOW = 19
LEFT_WRIST = 20
RIGHT_WRIST = 21

JOINT_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
)
JOINT_IDS: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}

# Parent of each joint (-1 for the root).
PARENTS: tuple[int, ...] = (
    -1,
    PELVIS,
    PELVIS,
    PELVIS,
    LEFT_HIP,
    RIGHT_HIP,
    SPINE1,
    LEFT_KNEE,
    RIGHT_KNEE,
    SPINE2,
    LEFT_ANKLE,
    RIGHT_ANKLE,
    SPINE3,
    SPINE3,
    SPINE3,
    NECK,
    LEFT_COLLAR,
    RIGHT_COLLAR,
    LEFT_SHOULDER,
    RIGHT_SHOULDER,
    LEFT_ELBOW,
    RIGHT_ELBOW,
)


def ancestors(joint: int) -> tuple[int, ...]:
    """The joints above `joint` in the tree, its parent first and the pelvis last (() for the pelvis)."""
    chain = []
    while PARENTS[joint] >= 0:
        joint = PARENTS[joint]
        chain.append(joint)
    return tuple(chain)


# The five kinematic chains of HumanML3D (`t2m_kinematic_chain`), each starting at its root joint.
RIGHT_LEG_CHAIN = (PELVIS, RIGHT_HIP, RIGHT_KNEE, RIGHT_ANKLE, RIGHT_FOOT)
LEFT_LEG_CHAIN = (PELVIS, LEFT_HIP, LEFT_KNEE, LEFT_ANKLE, LEFT_FOOT)
SPINE_CHAIN = (PELVIS, SPINE1, SPINE2, SPINE3, NECK, HEAD)
RIGHT_ARM_CHAIN = (SPINE3, RIGHT_COLLAR, RIGHT_SHOULDER, RIGHT_ELBOW, RIGHT_WRIST)
LEFT_ARM_CHAIN = (SPINE3, LEFT_COLLAR, LEFT_SHOULDER, LEFT_ELBOW, LEFT_WRIST)
KINEMATIC_CHAINS = (RIGHT_LEG_CHAIN, LEFT_LEG_CHAIN, SPINE_CHAIN, RIGHT_ARM_CHAIN, LEFT_ARM_CHAIN)

# Rest-pose bone directions (`t2m_raw_offsets`): the unit vector from each joint's parent to it.
# The body faces +Z, its left side is +X, up is +Y.
RAW_OFFSETS = np.array(
    [
        [0, 0, 0],
        [1, 0, 0],
        [-1, 0, 0],
        [0, 1, 0],
        [0, -1, 0],
        [0, -1, 0],
        [0, 1, 0],
        [0, -1, 0],
        [0, -1, 0],
        [0, 1, 0],
        [0, 0, 1],
        [0, 0, 1],
        [0, 1, 0],
        [1, 0, 0],
        [-1, 0, 0],
        [0, 0, 1],
        [0, -1, 0],
        [0, -1, 0],
        [0, -1, 0],
        [0, -1, 0],
        [0, -1, 0],
        [0, -1, 0],
    ],
    dtype=np.float64,
)

# Canonical bone lengths in metres, for joints 1..21 (the bone from PARENTS[j] to j).
# HumanML3D retargets every subject to one skeleton, so these are dataset constants. Measured from the real
# clip 000612 (shared/data/humanml3d, copied to examples/000612.npy): joints recovered from its features with
# `features_to_joints`, then the mean over 199 frames of |joint - parent|; over the clip every length varies
# by less than 4 micrometres (see tests/test_features.py::test_bone_lengths_constant_on_real_clip).
BONE_LENGTHS = np.array(
    [
        0.0,
        0.103074,
        0.109883,
        0.131568,
        0.393623,
        0.390188,
        0.14319,
        0.432433,
        0.425643,
        0.057365,
        0.143382,
        0.149419,
        0.21936,
        0.137487,
        0.143383,
        0.103039,
        0.131614,
        0.122984,
        0.25684,
        0.263092,
        0.266012,
        0.269876,
    ],
    dtype=np.float64,
)
CANONICAL_OFFSETS = RAW_OFFSETS * BONE_LENGTHS[:, None]  # (22, 3) rest-pose offsets, metres

# Rest offsets (metres, in the parent's frame) of the children of the two branching joints, as bodies hold
# them: HumanML3D aims every bone on its own (its raw offsets point the hips straight sideways), but in real
# motions the pelvis's children (hips, spine1) and spine3's (neck, collars) keep one rigid arrangement.
# Measured from clip 000612: the Procrustes mean of each arrangement over its frames, turned as a whole to
# best match the T-pose; a rigid skeleton with these offsets reproduces the clip within 0.002 mm
# (tests/test_rig.py).
BRANCH_REST_OFFSETS: dict[int, tuple[float, float, float]] = {
    LEFT_HIP: (0.059376, -0.07577, -0.036846),
    RIGHT_HIP: (-0.065731, -0.080989, -0.034562),
    SPINE1: (0.00828, 0.131307, 0.0),
    NECK: (-0.006222, 0.219272, 0.0),
    LEFT_COLLAR: (0.076493, 0.114242, 0.000533),
    RIGHT_COLLAR: (-0.079889, 0.119063, 0.000511),
}

# Joints used by the feature pipeline.
FOOT_CONTACT_JOINTS_LEFT = (LEFT_ANKLE, LEFT_FOOT)
FOOT_CONTACT_JOINTS_RIGHT = (RIGHT_ANKLE, RIGHT_FOOT)
FEET = (LEFT_FOOT, RIGHT_FOOT)  # the joints the foot-skating metric watches
FACE_JOINTS = (RIGHT_HIP, LEFT_HIP, RIGHT_SHOULDER, LEFT_SHOULDER)  # define the facing direction
LEG_SCALE_JOINTS = (RIGHT_KNEE, RIGHT_ANKLE)  # thigh + shin lengths set the retargeting scale

# Named joint groups (body parts).
LOWER_BODY = (
    PELVIS,
    LEFT_HIP,
    RIGHT_HIP,
    LEFT_KNEE,
    RIGHT_KNEE,
    LEFT_ANKLE,
    RIGHT_ANKLE,
    LEFT_FOOT,
    RIGHT_FOOT,
)
UPPER_BODY = tuple(j for j in range(NUM_JOINTS) if j not in LOWER_BODY)
LEFT_ARM = (LEFT_COLLAR, LEFT_SHOULDER, LEFT_ELBOW, LEFT_WRIST)
RIGHT_ARM = (RIGHT_COLLAR, RIGHT_SHOULDER, RIGHT_ELBOW, RIGHT_WRIST)
LEFT_LEG = (LEFT_HIP, LEFT_KNEE, LEFT_ANKLE, LEFT_FOOT)
RIGHT_LEG = (RIGHT_HIP, RIGHT_KNEE, RIGHT_ANKLE, RIGHT_FOOT)
SPINE_HEAD = (SPINE1, SPINE2, SPINE3, NECK, HEAD)
ALL_JOINTS = tuple(range(NUM_JOINTS))
# The six joints of the standard control protocols (OmniControl / MaskControl).
STANDARD_CONTROL_JOINTS = (PELVIS, LEFT_FOOT, RIGHT_FOOT, HEAD, LEFT_WRIST, RIGHT_WRIST)

BODY_PARTS: dict[str, tuple[int, ...]] = {
    "whole_body": ALL_JOINTS,
    "lower_body": LOWER_BODY,
    "upper_body": UPPER_BODY,
    "left_arm": LEFT_ARM,
    "right_arm": RIGHT_ARM,
    "left_leg": LEFT_LEG,
    "right_leg": RIGHT_LEG,
    "spine_head": SPINE_HEAD,
}


def is_whole_number(value) -> bool:
    """True for an int, or a finite float without a fractional part; False for bools and anything else."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    return isinstance(value, int) or (math.isfinite(value) and float(value).is_integer())


def short_number(number: int) -> str:
    """An integer for a message: huge ones (user input) shortened."""
    if abs(number) < 10**30:
        return str(number)
    return f"{float(number):.3g}" if abs(number) < 10**308 else "(huge)"


def validate_length(length, *, min_frames: int = MIN_FRAMES, max_frames: int = MAX_FRAMES) -> int:
    """A motion length in frames, checked (an integer in min_frames..max_frames), as an int."""
    if not is_whole_number(length):
        raise InputError(f"length must be an integer number of frames, got {length!r}"[:200])
    length = int(length)
    if not min_frames <= length <= max_frames:
        raise InputError(f"length {short_number(length)} is outside {min_frames}..{max_frames} frames")
    return length


def joint_id(joint: int | str) -> int:
    """Resolve a joint given by id or name (case-insensitive, '-'/' ' accepted for '_') to its id."""
    shown = repr(joint) if len(repr(joint)) <= 60 else repr(joint)[:57] + "..."  # user input: keep it short
    if isinstance(joint, bool):
        raise ValueError(f"unknown joint {shown}")
    if isinstance(joint, int | np.integer):
        if 0 <= int(joint) < NUM_JOINTS:
            return int(joint)
        raise ValueError(f"joint id {shown} out of range 0..{NUM_JOINTS - 1}")
    if isinstance(joint, str):
        key = joint.strip().lower().replace("-", "_").replace(" ", "_")
        if key in JOINT_IDS:
            return JOINT_IDS[key]
        if key.isascii() and key.isdigit() and len(key) <= 6:
            return joint_id(int(key))
        raise ValueError(f"unknown joint {shown}; known joints: {', '.join(JOINT_NAMES)}")
    raise ValueError(f"unknown joint {shown}")


def bone_lengths(joints: np.ndarray) -> np.ndarray:
    """Per-frame bone lengths (T, 22) of joints (T, 22, 3); entry 0 is 0."""
    parents = np.array(PARENTS[1:])
    lengths = np.linalg.norm(joints[:, 1:] - joints[:, parents], axis=-1)
    return np.concatenate([np.zeros_like(lengths[:, :1]), lengths], axis=1)
