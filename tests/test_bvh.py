"""BVH export/import: exact round trips, other writers' conventions, file structure, and one-line errors."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from maskcontrol import files
from maskcontrol.errors import InputError
from maskcontrol.motion import bvh
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.features import features_to_joints
from maskcontrol.motion.kinematics import forward_kinematics
from maskcontrol.motion.quaternion import qnormalize

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "000612.npy"
MM = 1e-3


@pytest.fixture(scope="module")
def real_joints() -> np.ndarray:
    return features_to_joints(torch.as_tensor(np.load(EXAMPLE))).numpy()  # (199, 22, 3)


@pytest.fixture(scope="module")
def fk_joints() -> np.ndarray:
    """HumanML3D-style FK with random smooth local rotations: its branches are not rigid."""
    g = np.random.default_rng(0)
    frames = 90
    quats = gaussian_filter1d(g.normal(size=(frames, sk.NUM_JOINTS, 4)), 5, axis=0) * 3 + np.array(
        [1.0, 0, 0, 0]
    )
    root = np.cumsum(g.normal(size=(frames, 3)) * 0.01, axis=0) + [0.0, 0.9, 0.0]
    return forward_kinematics(qnormalize(torch.as_tensor(quats)), torch.as_tensor(root)).numpy()


def max_error(a: np.ndarray, b: np.ndarray) -> float:
    assert a.shape == b.shape
    return float(np.linalg.norm(a - b, axis=-1).max())


# --- round trips
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("units", ["m", "cm"])
def test_round_trip_real_clip(tmp_path, real_joints, units):
    path = tmp_path / "clip.bvh"
    bvh.write_bvh(path, real_joints, units=units)
    text = path.read_text()
    assert "_Branch" not in text  # a real body's branches are rigid: the standard 22 joints suffice
    assert max_error(bvh.read_bvh(path), real_joints) < 0.01 * MM


def test_round_trip_fk_motion_uses_helper_joints(tmp_path, fk_joints):
    path = tmp_path / "fk.bvh"
    bvh.write_bvh(path, fk_joints)
    assert path.read_text().count("_Branch") == 6  # pelvis and spine3 each get one per child
    assert max_error(bvh.read_bvh(path), fk_joints) < 0.01 * MM
    # Without helpers one rotation cannot place three independently moving children.
    bvh.write_bvh(path, fk_joints, helper_joints="never")
    assert max_error(bvh.read_bvh(path), fk_joints) > 10 * MM


def test_round_trip_through_gimbal_lock(tmp_path):
    """Arms pointing straight forward from the collars are a 90-degree turn about Y: ZYX gimbal lock."""
    rest = np.zeros((sk.NUM_JOINTS, 3))
    for j in range(1, sk.NUM_JOINTS):
        rest[j] = rest[sk.PARENTS[j]] + bvh.TPOSE_DIRECTIONS[j] * sk.BONE_LENGTHS[j]
    pose = rest.copy()
    for shoulder, elbow, wrist in ((16, 18, 20), (17, 19, 21)):
        pose[elbow] = pose[shoulder] + [0, 0, sk.BONE_LENGTHS[elbow]]
        pose[wrist] = pose[elbow] + [0, 0, sk.BONE_LENGTHS[wrist]]
    joints = np.stack([pose, pose, rest]) + [0.0, 0.95, 0.0]
    path = tmp_path / "lock.bvh"
    for order in ("ZYX", "XYZ", "ZXY"):
        bvh.write_bvh(path, joints, rotation_order=order)
        assert max_error(bvh.read_bvh(path), joints) < 0.01 * MM


@pytest.mark.parametrize(
    ("order", "units", "names", "fps"),
    [
        ("XYZ", "cm", "mixamo", 30),
        ("ZXY", "m", "smpl", 60),
        ("ZYX", "cm", "smpl", 20),
        ("YXZ", "mm", "mixamo", 20),
    ],
)
def test_other_channel_orders_units_names_and_rates(tmp_path, real_joints, order, units, names, fps):
    path = tmp_path / "other.bvh"
    bvh.write_bvh(path, real_joints, fps, rotation_order=order, units=units, names=names)
    text = path.read_text()
    assert " ".join(f"{axis}rotation" for axis in order) in text
    assert ("LeftUpLeg" in text) == (names == "mixamo")
    native = bvh.read_bvh(path, fps=None)
    assert max_error(native, real_joints) < 0.01 * MM
    # Resampled to 20 fps: frame k sits at input frame k * fps / 20, linearly interpolated.
    at_20 = bvh.read_bvh(path)
    source = np.arange(len(real_joints))
    wanted = np.arange(len(at_20)) * fps / 20
    assert wanted[-1] <= source[-1] < wanted[-1] + fps / 20
    expected = np.stack(
        [np.interp(wanted, source, real_joints[:, j, c]) for j in range(22) for c in range(3)], axis=-1
    ).reshape(len(wanted), 22, 3)
    assert max_error(at_20, expected) < 0.01 * MM


def test_names_with_prefixes_are_mapped(tmp_path, real_joints):
    path = tmp_path / "prefixed.bvh"
    prefixed = [f"mixamorig:{n}" for n in bvh.MIXAMO_BVH_NAMES]
    bvh.write_bvh(path, real_joints, names=prefixed)
    assert max_error(bvh.read_bvh(path), real_joints) < 0.01 * MM
    spelled = ["m_avg_Pelvis"] + [
        n.replace("L_", "Left_").replace("R_", "Right_") for n in bvh.SMPL_BVH_NAMES[1:]
    ]
    bvh.write_bvh(path, real_joints, names=[s.lower() if i % 2 else s for i, s in enumerate(spelled)])
    assert max_error(bvh.read_bvh(path), real_joints) < 0.01 * MM


# --- a file from "another tool", built independently with scipy
# ----------------------------------------------

# (name, parent, offset in metres, Y up); Mixamo-like with extra joints our skeleton lacks.
_MIXAMO_RIG = [
    ("Hips", None, (0.0, 0.0, 0.0)),
    ("Spine", "Hips", (0.0, 0.10, -0.01)),
    ("Spine1", "Spine", (0.0, 0.12, 0.0)),
    ("Spine2", "Spine1", (0.0, 0.13, 0.01)),
    ("Neck", "Spine2", (0.0, 0.15, 0.0)),
    ("Head", "Neck", (0.0, 0.10, 0.02)),
    ("HeadTop_End", "Head", (0.0, 0.18, 0.0)),
    ("LeftShoulder", "Spine2", (0.06, 0.12, 0.0)),
    ("LeftArm", "LeftShoulder", (0.12, 0.0, 0.0)),
    ("LeftForeArm", "LeftArm", (0.27, 0.0, 0.0)),
    ("LeftHand", "LeftForeArm", (0.26, 0.0, 0.0)),
    ("LeftHandIndex1", "LeftHand", (0.09, 0.0, 0.02)),
    ("RightShoulder", "Spine2", (-0.06, 0.12, 0.0)),
    ("RightArm", "RightShoulder", (-0.12, 0.0, 0.0)),
    ("RightForeArm", "RightArm", (-0.27, 0.0, 0.0)),
    ("RightHand", "RightForeArm", (-0.26, 0.0, 0.0)),
    ("LeftUpLeg", "Hips", (0.09, -0.06, 0.0)),
    ("LeftLeg", "LeftUpLeg", (0.0, -0.42, 0.0)),
    ("LeftFoot", "LeftLeg", (0.0, -0.41, -0.02)),
    ("LeftToeBase", "LeftFoot", (0.0, -0.05, 0.12)),
    ("LeftToe_End", "LeftToeBase", (0.0, 0.0, 0.06)),
    ("RightUpLeg", "Hips", (-0.09, -0.06, 0.0)),
    ("RightLeg", "RightUpLeg", (0.0, -0.42, 0.0)),
    ("RightFoot", "RightLeg", (0.0, -0.41, -0.02)),
    ("RightToeBase", "RightFoot", (0.0, -0.05, 0.12)),
]
_OURS_FROM_MIXAMO = {
    "Hips": sk.PELVIS,
    "Spine": sk.SPINE1,
    "Spine1": sk.SPINE2,
    "Spine2": sk.SPINE3,
    "Neck": sk.NECK,
    "Head": sk.HEAD,
    "LeftShoulder": sk.LEFT_COLLAR,
    "LeftArm": sk.LEFT_SHOULDER,
    "LeftForeArm": sk.LEFT_ELBOW,
    "LeftHand": sk.LEFT_WRIST,
    "RightShoulder": sk.RIGHT_COLLAR,
    "RightArm": sk.RIGHT_SHOULDER,
    "RightForeArm": sk.RIGHT_ELBOW,
    "RightHand": sk.RIGHT_WRIST,
    "LeftUpLeg": sk.LEFT_HIP,
    "LeftLeg": sk.LEFT_KNEE,
    "LeftFoot": sk.LEFT_ANKLE,
    "LeftToeBase": sk.LEFT_FOOT,
    "RightUpLeg": sk.RIGHT_HIP,
    "RightLeg": sk.RIGHT_KNEE,
    "RightFoot": sk.RIGHT_ANKLE,
    "RightToeBase": sk.RIGHT_FOOT,
}


def _foreign_bvh(
    frames: int, fps: float, order: str, scale: float, z_up: bool, prefix: str
) -> tuple[str, np.ndarray]:
    """A BVH text as another tool might write it, and our 22 joints (frames, 22, 3) metres, Y up, it encodes.

    Every joint carries position channels (Mixamo style) placed after the rotations; the non-root position
    values differ slightly from the OFFSETs, and they replace them. Expected positions come from scipy
    rotations.
    """
    g = np.random.default_rng(1)
    names = [n for n, _, _ in _MIXAMO_RIG]
    parents = [None if p is None else names.index(p) for _, p, _ in _MIXAMO_RIG]
    offsets = np.array([o for _, _, o in _MIXAMO_RIG])
    angles = gaussian_filter1d(g.normal(size=(frames, len(names), 3)), 4, axis=0) * 200  # degrees, smooth
    translations = offsets[None] + g.normal(size=(frames, len(names), 3)) * 0.002
    translations[:, 0] = [0.1, 0.95, 0.2] + np.cumsum(g.normal(size=(frames, 3)) * 0.01, axis=0)
    to_file = (
        np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]) if z_up else np.eye(3)
    )  # Y-up -> Z-up: (x, -z, y)
    world_rot, world_pos = [], []
    for j in range(len(names)):
        local = Rotation.from_euler(order, angles[:, j], degrees=True)  # upper case = intrinsic, as in BVH
        if parents[j] is None:
            world_rot.append(local)
            world_pos.append(translations[:, j])
        else:
            world_pos.append(world_pos[parents[j]] + world_rot[parents[j]].apply(translations[:, j]))
            world_rot.append(world_rot[parents[j]] * local)
    expected = np.zeros((frames, 22, 3))
    for name, ours in _OURS_FROM_MIXAMO.items():
        expected[:, ours] = world_pos[names.index(name)]

    # The file's numbers: rotations conjugated into the file's axes, lengths scaled.
    file_angles = np.stack(
        [
            Rotation.from_matrix(
                to_file @ Rotation.from_euler(order, angles[:, j], degrees=True).as_matrix() @ to_file.T
            ).as_euler(order, degrees=True)
            for j in range(len(names))
        ],
        axis=1,
    )
    file_offsets = offsets @ to_file.T * scale
    file_translations = translations @ to_file.T * scale
    channels = " ".join(["Xposition", "Yposition", "Zposition"] + [f"{a}rotation" for a in order])
    lines = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        pad = "  " * depth  # spaces, not tabs: readers must not care
        kind = "ROOT" if parents[j] is None else "JOINT"
        lines.extend(
            [
                f"{pad}{kind} {prefix}{names[j]}",
                f"{pad}{{",
                f"{pad}  OFFSET " + " ".join(map(str, file_offsets[j])),
            ]
        )
        lines.append(f"{pad}  CHANNELS 6 {channels}")
        kids = [k for k in range(len(names)) if parents[k] == j]
        for k in kids:
            emit(k, depth + 1)
        if not kids:
            lines.extend(
                [f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET 0 {scale * 0.05} 0", f"{pad}  }}"]
            )
        lines.append(f"{pad}}}")

    emit(0, 0)
    order_of_joints = []

    def visit(j: int) -> None:
        order_of_joints.append(j)
        for k in range(len(names)):
            if parents[k] == j:
                visit(k)

    visit(0)
    values = np.concatenate(
        [np.concatenate([file_translations[:, j], file_angles[:, j]], axis=1) for j in order_of_joints],
        axis=1,
    )
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {1 / fps:.6f}"]
    lines += [" ".join(f"{v:.8g}" for v in row) for row in values]
    return "\r\n".join(lines) + "\r\n", expected


@pytest.mark.parametrize(
    ("order", "scale", "z_up", "fps", "prefix"),
    [("XYZ", 100.0, False, 60, "mixamorig:"), ("ZYX", 1.0, True, 30, ""), ("YZX", 100.0, True, 20, "rig:")],
)
def test_reads_foreign_files(tmp_path, order, scale, z_up, fps, prefix):
    text, expected = _foreign_bvh(61, fps, order, scale, z_up, prefix)
    path = tmp_path / "foreign.bvh"
    path.write_text(text, newline="")
    joints = bvh.read_bvh(path)
    step = fps / 20
    wanted = np.arange(len(joints)) * step
    assert len(joints) == int(60 / step + 1e-9) + 1
    lower = np.floor(wanted).astype(int)
    upper = np.minimum(lower + 1, 60)
    w = (wanted - lower)[:, None, None]
    assert max_error(joints, (1 - w) * expected[lower] + w * expected[upper]) < 0.01 * MM
    assert max_error(bvh.read_bvh(path, fps=None), expected) < 0.01 * MM


# --- structure as a second, independent reader sees it
# ---------------------------------------------------------


def test_file_structure_for_other_readers(tmp_path, fk_joints):
    path = tmp_path / "structure.bvh"
    bvh.write_bvh(path, fk_joints)
    text = path.read_text()
    head, motion = text.split("\nMOTION\n")
    lines = head.split("\n")
    assert lines[0] == "HIERARCHY" and lines[1] == "ROOT Pelvis"
    assert all(re.fullmatch(r"\t*\S.*", line) for line in lines[1:])  # tab indentation only
    depth, channel_counts, names, end_sites = 0, [], [], 0
    for line in lines[1:]:
        tokens = line.split()
        assert line.startswith("\t" * (depth - (tokens[0] == "}")))
        if tokens[0] == "{":
            depth += 1
        elif tokens[0] == "}":
            depth -= 1
        elif tokens[0] in ("ROOT", "JOINT"):
            names.append(tokens[1])
        elif tokens[0] == "OFFSET":
            assert len(tokens) == 4 and all(np.isfinite(float(v)) for v in tokens[1:])
        elif tokens[0] == "CHANNELS":
            assert int(tokens[1]) == len(tokens) - 2
            channel_counts.append(int(tokens[1]))
        elif tokens[:2] == ["End", "Site"]:
            end_sites += 1
    assert depth == 0
    assert channel_counts[0] == 6 and set(channel_counts[1:]) == {3}
    assert lines[4].split()[2:5] == ["Xposition", "Yposition", "Zposition"]
    assert len(names) == len(set(names)) == 22 + 6 and end_sites == 5
    assert set(bvh.SMPL_BVH_NAMES) <= set(names)
    motion_lines = motion.rstrip("\n").split("\n")
    assert motion_lines[0] == f"Frames: {len(fk_joints)}"
    assert motion_lines[1].startswith("Frame Time:") and float(motion_lines[1].split()[2]) == pytest.approx(
        0.05
    )
    rows = motion_lines[2:]
    assert len(rows) == len(fk_joints)
    assert all(len(row.split()) == sum(channel_counts) for row in rows)


def test_fps_and_motion_lengths(tmp_path, real_joints):
    path = tmp_path / "fps.bvh"
    bvh.write_bvh(path, real_joints, 30)
    assert "Frame Time: 0.03333333" in path.read_text()
    bvh.write_bvh(path, real_joints, bone_lengths="motion")
    assert max_error(bvh.read_bvh(path), real_joints) < 0.01 * MM


def test_non_canonical_skeleton_needs_motion_lengths(tmp_path, real_joints):
    bigger = real_joints * 1.1
    path = tmp_path / "big.bvh"
    bvh.write_bvh(path, bigger, bone_lengths="motion")
    assert max_error(bvh.read_bvh(path), bigger) < 0.01 * MM
    bvh.write_bvh(path, bigger)  # canonical lengths keep the directions, not the positions
    assert max_error(bvh.read_bvh(path), bigger) > 10 * MM


# --- errors
# ----------------------------------------------------------------------------------------------------

_SMALL = """HIERARCHY
ROOT Pelvis
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
\tEnd Site
\t{
\t\tOFFSET 0 1 0
\t}
}
MOTION
Frames: 2
Frame Time: 0.05
0 0 0 0 0 0
1 0 0 0 0 0
"""


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("hello world\n", "not a BVH"),
        ("\x00\x01\x02binary", "not a BVH"),
        (_SMALL.split("MOTION")[0], "no MOTION"),
        (_SMALL.replace("1 0 0 0 0 0\n", ""), "truncated"),
        (_SMALL.replace("1 0 0 0 0 0\n", "1 0 0\n"), "truncated"),
        (_SMALL.replace("CHANNELS 6", "CHANNELS 5"), "declares 5 channels"),
        (
            _SMALL.replace("\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n", ""),
            "no CHANNELS",
        ),
        (_SMALL.replace("Xrotation", "Wrotation"), "unknown channel"),
        (_SMALL.replace("Frames: 2", "Frames: 1"), "at least 2 frames"),
        (_SMALL.replace("Frame Time: 0.05", "Frame Time: 0"), "Frame Time"),
        (_SMALL.replace("Frame Time: 0.05\n", ""), "Frame Time"),
        (_SMALL.replace("Frames: 2\n", ""), "Frames:"),
        (_SMALL.replace("1 0 0 0 0 0", "1 0 nan 0 0 0"), "NaN"),
        (_SMALL.replace("1 0 0 0 0 0", "1 0 x 0 0 0"), "not a number"),
        (_SMALL.replace("}\nMOTION", "MOTION"), "not closed"),
        (_SMALL, "unknown skeleton, no joint found for left_hip"),
    ],
)
def test_bad_files_raise_one_line_errors(tmp_path, text, message):
    path = tmp_path / "bad.bvh"
    path.write_bytes(text.encode("latin-1"))
    with pytest.raises(InputError, match=re.escape(message)) as info:
        bvh.read_bvh(path)
    assert "\n" not in str(info.value)


def test_missing_file_and_short_clip(tmp_path, real_joints):
    with pytest.raises(InputError, match="no such file"):
        bvh.read_bvh(tmp_path / "absent.bvh")
    with pytest.raises(InputError, match="not a file"):
        bvh.read_bvh(tmp_path)
    path = tmp_path / "short.bvh"
    bvh.write_bvh(path, real_joints[:2], 60)  # 2 frames at 60 fps last 1/60 s: one frame at 20 fps
    with pytest.raises(InputError, match="shorter than 2 frames"):
        bvh.read_bvh(path)


def test_bad_joints_are_refused_and_leave_no_file(tmp_path, real_joints):
    path = tmp_path / "out.bvh"
    bad = real_joints.copy()
    bad[3, 4, 1] = np.nan
    for joints, message in [
        (bad, "NaN"),
        (real_joints[:1], "at least 2 frames"),
        (real_joints[:, :21], "shape"),
    ]:
        with pytest.raises(InputError, match=message):
            bvh.write_bvh(path, joints)
    with pytest.raises(InputError, match="permutation"):
        bvh.write_bvh(path, real_joints, rotation_order="XYX")
    with pytest.raises(InputError, match="does not exist"):
        bvh.write_bvh(tmp_path / "nowhere" / "out.bvh", real_joints)
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_old_file(tmp_path, real_joints, monkeypatch):
    path = tmp_path / "keep.bvh"
    path.write_text("old")

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(files.os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        bvh.write_bvh(path, real_joints)
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["keep.bvh"]
