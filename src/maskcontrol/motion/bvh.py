"""BVH export and import for motions on the HumanML3D 22-joint skeleton.

Export (`write_bvh`) turns joint positions (T, 22, 3) into a standard BVH file: ROOT `Pelvis` with 6 channels
(position + rotation), every other joint 3 rotation channels, End Sites after the five leaves (head, feet,
wrists), SMPL joint names (`Pelvis`, `L_Hip`, ..., `R_Wrist`), metres by default (Blender's unit at its
default import scale 1.0; `units="cm"` for tools that expect centimetres), Y up, rest pose a T-pose with the
HumanML3D bone lengths. Rotations come from inverse kinematics:

* a joint with one child gets the shortest-arc rotation that points its bone at the child (no twist added to
  what the parent already carries);
* a joint with several children (pelvis: hips + spine1; spine3: neck + collars) gets the least-squares
  (Kabsch) rotation of its children's rest offsets onto their posed directions. The rest offsets of those
  children keep the arrangement the motion itself has (a Procrustes mean over the frames, turned to match the
  T-pose), so motions of real bodies, whose branches are rigid, are reproduced exactly with the 22 standard
  joints;
* when a branch is not rigid over the clip (e.g. motions built with HumanML3D's chain-wise forward kinematics,
  or noisy generated motions), `helper_joints="auto"` inserts a zero-length joint `<Child>_Branch` between the
  branching joint and each of its children, whose rotation carries that child's deviation from the fit.
  Readers that map joints by name (ours, most retargeters) ignore them.

Re-importing an exported file reproduces the input joints to well under 1 mm wherever the bone lengths equal
the exported skeleton's (the canonical HumanML3D lengths by default).

Import (`read_bvh`) reads any standard BVH: any channel order per joint, position channels on any joint (they
replace that joint's OFFSET, as in Blender), End Sites, any frame time. Joints are mapped to ours by name:
SMPL-style names (`Pelvis`, `L_Hip` / `Left_hip` / `left_hip`, ..., optional `m_avg_` prefix) or
Mixamo/CMU-style names (`Hips`, `LeftUpLeg`, `LeftLeg`, `LeftFoot`, `LeftToeBase`, `Spine`..., `LeftShoulder`,
`LeftArm`, `LeftForeArm`, `LeftHand`, optional `mixamorig:` or any other `namespace:` prefix). Units (m, cm,
mm) are detected from the leg length, a Z-up skeleton is detected from its rest pose and turned to Y up, and
other frame rates are resampled to 20 fps by linear interpolation of the joint positions.
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from maskcontrol.errors import InputError
from maskcontrol.files import atomic_write
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.quaternion import (
    euler_to_quat,
    matrix_to_quat,
    qbetween,
    qinv,
    qmul,
    qrot,
    quat_to_euler,
)

Units = Literal["m", "cm", "mm"]
UNIT_SCALE: dict[str, float] = {"m": 1.0, "cm": 100.0, "mm": 1000.0}  # file units per metre
MAX_BVH_VALUE = 1e7  # largest |channel value| or |OFFSET| read (1e7 mm = 10 km, or 1e7 degrees): else corrupt
MAX_RESAMPLED_FRAMES = 200_000  # largest resampled clip (2.8 h at 20 fps); a wrong frame rate asks far more

# Names written by `write_bvh`, the SMPL body model's own joint names (also used by SMPL-to-BVH tools).
SMPL_BVH_NAMES: tuple[str, ...] = (
    "Pelvis",
    "L_Hip",
    "R_Hip",
    "Spine1",
    "L_Knee",
    "R_Knee",
    "Spine2",
    "L_Ankle",
    "R_Ankle",
    "Spine3",
    "L_Foot",
    "R_Foot",
    "Neck",
    "L_Collar",
    "R_Collar",
    "Head",
    "L_Shoulder",
    "R_Shoulder",
    "L_Elbow",
    "R_Elbow",
    "L_Wrist",
    "R_Wrist",
)
# The same joints in Mixamo's naming (write_bvh(names="mixamo"); read_bvh maps these too).
MIXAMO_BVH_NAMES: tuple[str, ...] = (
    "Hips",
    "LeftUpLeg",
    "RightUpLeg",
    "Spine",
    "LeftLeg",
    "RightLeg",
    "Spine1",
    "LeftFoot",
    "RightFoot",
    "Spine2",
    "LeftToeBase",
    "RightToeBase",
    "Neck",
    "LeftShoulder",
    "RightShoulder",
    "Head",
    "LeftArm",
    "RightArm",
    "LeftForeArm",
    "RightForeArm",
    "LeftHand",
    "RightHand",
)
BVH_NAME_SETS: dict[str, tuple[str, ...]] = {"smpl": SMPL_BVH_NAMES, "mixamo": MIXAMO_BVH_NAMES}

# Rest pose of the export: a T-pose facing +Z (arms along +-X, legs down, spine and head up, feet forward).
TPOSE_DIRECTIONS = sk.RAW_OFFSETS.copy()
TPOSE_DIRECTIONS[[sk.LEFT_SHOULDER, sk.LEFT_ELBOW, sk.LEFT_WRIST]] = (1.0, 0.0, 0.0)
TPOSE_DIRECTIONS[[sk.RIGHT_SHOULDER, sk.RIGHT_ELBOW, sk.RIGHT_WRIST]] = (-1.0, 0.0, 0.0)
TPOSE_DIRECTIONS[sk.HEAD] = (0.0, 1.0, 0.0)
# End Site offsets of the leaves, in the leaf's own frame (metres): top of the head, toe tips, hands.
END_SITES: dict[int, tuple[float, float, float]] = {
    sk.HEAD: (0.0, 0.10, 0.0),
    sk.LEFT_FOOT: (0.0, 0.0, 0.05),
    sk.RIGHT_FOOT: (0.0, 0.0, 0.05),
    sk.LEFT_WRIST: (0.08, 0.0, 0.0),
    sk.RIGHT_WRIST: (-0.08, 0.0, 0.0),
}
CHILDREN: tuple[tuple[int, ...], ...] = tuple(
    tuple(c for c in range(sk.NUM_JOINTS) if sk.PARENTS[c] == j) for j in range(sk.NUM_JOINTS)
)
_BRANCHING = tuple(j for j in range(sk.NUM_JOINTS) if len(CHILDREN[j]) > 1)  # (pelvis, spine3)
_HELPER_TOLERANCE = 1e-4  # metres: a branch whose least-squares fit misses a child by more gets helper joints


def resample_joints(joints: np.ndarray, fps_in: float, fps_out: float = sk.FPS) -> np.ndarray:
    """Resample positions (T, J, 3) from `fps_in` to `fps_out` by linear interpolation in time.

    The output covers the same duration: frame k is at time k / fps_out, up to the last input frame's time.
    Linear interpolation of positions slightly shortens bones between frames when they turn fast; at capture
    frame rates (>= 20 fps) that is well under a millimetre.
    """
    if fps_in <= 0 or fps_out <= 0 or not (math.isfinite(fps_in) and math.isfinite(fps_out)):
        raise InputError(f"frame rates must be positive, got {fps_in} -> {fps_out}")
    if abs(fps_in - fps_out) <= 1e-9 * fps_out:
        return joints
    duration = (joints.shape[0] - 1) / fps_in
    frames = math.floor(duration * fps_out + 1e-6) + 1 if math.isfinite(duration * fps_out) else math.inf
    if frames > MAX_RESAMPLED_FRAMES:  # a wrong rate (Frame Time: 1000, --fps 0.001) must not eat memory
        raise InputError(
            f"resampling {joints.shape[0]} frames from {fps_in:g} to {fps_out:g} fps would give "
            f"{frames:.3g} frames (at most {MAX_RESAMPLED_FRAMES}); check the frame rate"
        )
    count = int(frames)
    position = np.arange(count) * (fps_in / fps_out)  # fractional input frame of each output frame
    lower = np.clip(np.floor(position).astype(np.int64), 0, joints.shape[0] - 1)
    upper = np.minimum(lower + 1, joints.shape[0] - 1)
    weight = (position - lower).reshape(-1, *([1] * (joints.ndim - 1)))
    return (1.0 - weight) * joints[lower] + weight * joints[upper]


# ------------------------------------------------------------------------------------------------------------
# Export


@dataclass(frozen=True)
class ExportJoint:
    """One joint of the exported hierarchy (a skeleton joint or a helper)."""

    name: str
    parent: int  # index into the export list, -1 for the root
    offset: np.ndarray  # (3,) metres, in the parent's rest frame
    skeleton_joint: int | None  # our joint id, None for a helper
    end_site: tuple[float, float, float] | None = None


def kabsch(rest: Tensor, posed: Tensor) -> Tensor:
    """Rotation matrices (..., 3, 3) minimising sum_k |R rest_k - posed_k|^2; rest, posed (..., K, 3)."""
    covariance = rest.transpose(-1, -2) @ posed  # (..., 3, 3) = sum_k rest_k posed_k^T
    u, _, vh = torch.linalg.svd(covariance)
    v = vh.transpose(-1, -2)
    det = torch.linalg.det(v @ u.transpose(-1, -2))
    fix = torch.ones(det.shape + (3,), dtype=rest.dtype, device=rest.device)
    fix[..., 2] = torch.where(det < 0, -1.0, 1.0)  # a rotation, never a reflection
    return v @ torch.diag_embed(fix) @ u.transpose(-1, -2)


def _branch_rest_offsets(directions: Tensor, tpose: Tensor, lengths: Tensor, iterations: int = 4) -> Tensor:
    """Rest offsets (K, 3) for the K children of a branching joint.

    directions: (T, K, 3) unit posed directions of the children; tpose: (K, 3) unit T-pose directions;
    lengths: (K,). The arrangement is the Procrustes mean of the posed arrangements over the frames, turned as
    a whole to best match the T-pose directions.
    """
    reference = tpose.clone()
    for _ in range(iterations):
        rotation = kabsch(reference * lengths[:, None], directions * lengths[:, None])  # (T, 3, 3)
        local = torch.einsum("tji,tkj->tki", rotation, directions)  # R^T u, (T, K, 3)
        reference = local.mean(0)
        reference = reference / reference.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    align = kabsch(reference * lengths[:, None], tpose * lengths[:, None])  # (3, 3)
    return (reference @ align.T) * lengths[:, None]


def _check_joints(joints: np.ndarray | Tensor, what: str = "joints") -> np.ndarray:
    array = joints.detach().cpu().numpy() if isinstance(joints, Tensor) else np.asarray(joints)
    if array.ndim != 3 or array.shape[1:] != (sk.NUM_JOINTS, 3):
        raise InputError(f"{what} must have shape (T, {sk.NUM_JOINTS}, 3), got {tuple(array.shape)}")
    if array.shape[0] < 2:
        raise InputError(f"a motion needs at least 2 frames, got {array.shape[0]}")
    if not np.issubdtype(array.dtype, np.number) or np.issubdtype(array.dtype, np.complexfloating):
        raise InputError(f"{what} must be real numbers, got dtype {array.dtype}")
    if not np.isfinite(array).all():
        raise InputError(f"{what} contain NaN or infinite values")
    return array.astype(np.float64)


def solve_bvh_pose(
    joints: np.ndarray | Tensor,
    *,
    bone_lengths: Literal["canonical", "motion"] = "canonical",
    helper_joints: Literal["auto", "never", "always"] = "auto",
    names: Sequence[str] = SMPL_BVH_NAMES,
) -> tuple[list[ExportJoint], Tensor, Tensor]:
    """Inverse kinematics for BVH export.

    Args:
        joints: (T, 22, 3) positions in metres, Y up.
        bone_lengths: "canonical" (HumanML3D skeleton) or "motion" (each bone's mean length over the clip).
        helper_joints: "auto" adds zero-length helper joints under a branching joint whose children are not
            rigid over the clip, "never" / "always" force the choice.
        names: the 22 joint names to write.

    Returns:
        (hierarchy, local_quats (T, H, 4), root_position (T, 3)) with H = len(hierarchy) >= 22 joints, in
        parent-before-child order.
    """
    positions = torch.as_tensor(_check_joints(joints), dtype=torch.float64)  # (T, 22, 3)
    frames = positions.shape[0]
    if bone_lengths == "canonical":
        lengths = torch.as_tensor(sk.BONE_LENGTHS, dtype=torch.float64)
    elif bone_lengths == "motion":
        lengths = torch.as_tensor(sk.bone_lengths(positions.numpy()).mean(0), dtype=torch.float64)
    else:
        raise InputError(f"bone_lengths must be 'canonical' or 'motion', got {bone_lengths!r}")
    if helper_joints not in ("auto", "never", "always"):
        raise InputError(f"helper_joints must be 'auto', 'never' or 'always', got {helper_joints!r}")
    if len(names) != sk.NUM_JOINTS:
        raise InputError(f"names must give {sk.NUM_JOINTS} joint names, got {len(names)}")
    tpose = torch.as_tensor(TPOSE_DIRECTIONS, dtype=torch.float64)
    offsets = tpose * lengths[:, None]  # (22, 3) rest offsets, replaced below for children of branches
    for branch in _BRANCHING:
        children = list(CHILDREN[branch])
        bones = positions[:, children] - positions[:, branch : branch + 1]  # (T, K, 3)
        directions = bones / bones.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        offsets[children] = _branch_rest_offsets(directions, tpose[children], lengths[children])

    identity = positions.new_tensor([1.0, 0.0, 0.0, 0.0]).expand(frames, 4)
    world: dict[int, Tensor] = {}  # export index -> (T, 4) world rotation
    locals_: dict[int, Tensor] = {}
    rebuilt = [positions[:, sk.PELVIS]] + [None] * (sk.NUM_JOINTS - 1)  # positions as the BVH will give them
    hierarchy: list[ExportJoint] = []
    export_index: dict[int, int] = {}  # skeleton joint -> export index
    attach: dict[int, int] = {}  # skeleton joint -> export index of the joint whose rotation moves its offset

    def add(joint: ExportJoint) -> int:
        hierarchy.append(joint)
        return len(hierarchy) - 1

    export_index[sk.PELVIS] = add(
        ExportJoint(names[sk.PELVIS], -1, np.zeros(3), sk.PELVIS, END_SITES.get(sk.PELVIS))
    )
    for joint in range(sk.NUM_JOINTS):
        index = export_index[joint]
        parent_world = world[hierarchy[index].parent] if hierarchy[index].parent >= 0 else identity
        if joint != sk.PELVIS:
            rebuilt[joint] = rebuilt[sk.PARENTS[joint]] + qrot(
                world[attach[joint]], offsets[joint].expand(frames, 3)
            )
        children = CHILDREN[joint]
        use_helpers = False
        if not children:
            rotation = parent_world
        elif len(children) == 1:
            child = children[0]
            target = positions[:, child] - rebuilt[joint]
            rotation = qmul(
                qbetween(qrot(parent_world, offsets[child].expand(frames, 3)), target), parent_world
            )
        else:
            rest = offsets[list(children)].expand(frames, -1, -1)  # (T, K, 3)
            target = positions[:, list(children)] - rebuilt[joint][:, None]
            target = (
                target / target.norm(dim=-1, keepdim=True).clamp_min(1e-12) * lengths[list(children), None]
            )
            rotation = matrix_to_quat(kabsch(rest, target))
            fitted = qrot(rotation[:, None].expand(-1, len(children), -1), rest)
            miss = float((fitted - target).norm(dim=-1).max())
            use_helpers = helper_joints == "always" or (helper_joints == "auto" and miss > _HELPER_TOLERANCE)
        world[index] = rotation
        locals_[index] = qmul(qinv(parent_world), rotation)
        for child in children:
            if len(children) > 1 and use_helpers:
                target = positions[:, child] - rebuilt[joint]
                offset = offsets[child].expand(frames, 3)
                helper_world = qmul(qbetween(qrot(rotation, offset), target), rotation)
                helper = add(ExportJoint(f"{names[child]}_Branch", index, np.zeros(3), None))
                world[helper] = helper_world
                locals_[helper] = qmul(qinv(rotation), helper_world)
                attach[child] = helper
            else:
                attach[child] = index
            export_index[child] = add(
                ExportJoint(
                    names[child], attach[child], offsets[child].numpy().copy(), child, END_SITES.get(child)
                )
            )
    # Children were appended right after their parent was solved, so `hierarchy` is parent-before-child; the
    # depth-first order the file needs is produced by the writer.
    local_quats = torch.stack([locals_[i] for i in range(len(hierarchy))], dim=1)  # (T, H, 4)
    return hierarchy, local_quats, positions[:, sk.PELVIS]


def _rotation_channels(order: str) -> list[str]:
    order = order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise InputError(f"rotation_order must be a permutation of XYZ, got {order!r}")
    return [f"{axis}rotation" for axis in order]


def format_bvh(
    joints: np.ndarray | Tensor,
    fps: float = sk.FPS,
    *,
    units: Units = "m",
    rotation_order: str = "ZYX",
    names: Literal["smpl", "mixamo"] | Sequence[str] = "smpl",
    bone_lengths: Literal["canonical", "motion"] = "canonical",
    helper_joints: Literal["auto", "never", "always"] = "auto",
) -> str:
    """The text of the BVH file `write_bvh` writes.

    Args:
        joints: (T, 22, 3) positions in metres, Y up, T >= 2.
        fps: frame rate of `joints`, written as `Frame Time: 1/fps` (no resampling).
        units: "m" (default: Blender imports it at true size with its default scale 1.0), "cm" (MotionBuilder,
            Mixamo-style files) or "mm".
        rotation_order: Euler order of the rotation channels, as written in the file (`ZYX` -> `Zrotation
            Yrotation Xrotation`, intrinsic, the first axis outermost).
        names: "smpl" (`Pelvis`, `L_Hip`, ...), "mixamo" (`Hips`, `LeftUpLeg`, ...) or 22 names in our joint
            order.
        bone_lengths: "canonical" (HumanML3D skeleton, default) or "motion" (each bone's mean length over the
            clip, for motions on another skeleton).
        helper_joints: "auto" (zero-length `<Child>_Branch` joints only under a branching joint whose children
            are not rigid over the clip), "never" or "always".
    """
    if units not in UNIT_SCALE:
        raise InputError(f"units must be one of {', '.join(UNIT_SCALE)}, got {units!r}")
    try:
        rate = float(fps)
    except (TypeError, ValueError):
        rate = float("nan")
    if not (math.isfinite(rate) and rate > 0):
        raise InputError(f"fps must be a positive number, got {fps!r}")
    name_list = BVH_NAME_SETS[names] if isinstance(names, str) and names in BVH_NAME_SETS else names
    if isinstance(name_list, str):
        raise InputError(f"names must be 'smpl', 'mixamo' or a list of {sk.NUM_JOINTS} names, got {names!r}")
    bad = [n for n in name_list if not re.fullmatch(r"[^\s{}]+", str(n))]
    if bad or len(set(name_list)) != len(name_list):
        raise InputError(
            f"joint names must be unique, non-empty and without spaces or braces: {bad or name_list}"
        )
    hierarchy, local_quats, root = solve_bvh_pose(
        joints, bone_lengths=bone_lengths, helper_joints=helper_joints, names=list(name_list)
    )
    return format_bvh_hierarchy(
        hierarchy, local_quats, root, rate, units=units, rotation_order=rotation_order
    )


def format_bvh_hierarchy(
    hierarchy: Sequence[ExportJoint],
    local_quats: Tensor,
    root: Tensor,
    fps: float,
    *,
    units: Units = "m",
    rotation_order: str = "ZYX",
) -> str:
    """BVH text of a posed hierarchy: joints in parent-before-child order, their local rotations (T, H, 4) and
    the root position (T, 3) in metres; the one writer of every BVH file."""
    if units not in UNIT_SCALE:
        raise InputError(f"units must be one of {', '.join(UNIT_SCALE)}, got {units!r}")
    channels = _rotation_channels(rotation_order)
    scale = UNIT_SCALE[units]
    euler = torch.rad2deg(quat_to_euler(local_quats, rotation_order.upper())).numpy()  # (T, H, 3)
    euler = np.unwrap(euler, period=360.0, axis=0)  # continuous angles for interpolating viewers

    children: dict[int, list[int]] = {i: [] for i in range(len(hierarchy))}
    for i, joint in enumerate(hierarchy):
        if joint.parent >= 0:
            children[joint.parent].append(i)
    lines = ["HIERARCHY"]
    order: list[int] = []  # depth-first order of the channels in each frame line

    def emit(i: int, depth: int) -> None:
        joint = hierarchy[i]
        pad = "\t" * depth
        keyword = "ROOT" if joint.parent < 0 else "JOINT"
        offset = joint.offset * scale
        lines.append(f"{pad}{keyword} {joint.name}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}\tOFFSET {offset[0]:.6f} {offset[1]:.6f} {offset[2]:.6f}")
        if joint.parent < 0:
            lines.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition {' '.join(channels)}")
        else:
            lines.append(f"{pad}\tCHANNELS 3 {' '.join(channels)}")
        order.append(i)
        for child in children[i]:
            emit(child, depth + 1)
        if not children[i]:
            end = np.asarray(joint.end_site if joint.end_site is not None else (0.0, 0.0, 0.0)) * scale
            lines.append(f"{pad}\tEnd Site")
            lines.append(f"{pad}\t{{")
            lines.append(f"{pad}\t\tOFFSET {end[0]:.6f} {end[1]:.6f} {end[2]:.6f}")
            lines.append(f"{pad}\t}}")
        lines.append(f"{pad}}}")

    emit(0, 0)
    frames = root.shape[0]
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {1.0 / fps:.8f}"]
    values = np.concatenate(
        [root.numpy() * scale, euler[:, order].reshape(frames, -1)], axis=1
    )  # (T, 3 + 3H)
    buffer = io.StringIO()
    np.savetxt(buffer, values, fmt="%.6f", delimiter=" ")
    return "\n".join(lines) + "\n" + buffer.getvalue()


def write_bvh(path: str | Path, joints: np.ndarray | Tensor, fps: float = sk.FPS, **options) -> None:
    """Export joint positions as a BVH file at `path` (written atomically); `fps` and the keyword `options`
    (units, rotation_order, names, bone_lengths, helper_joints) are `format_bvh`'s."""
    text = format_bvh(joints, fps, **options)
    atomic_write(path, text.encode("utf-8"))


# ------------------------------------------------------------------------------------------------------------
# Import


@dataclass
class BvhJoint:
    """One joint of a parsed BVH hierarchy (End Sites are not joints)."""

    name: str
    parent: int  # index into BvhData.joints, -1 for the root
    offset: np.ndarray  # (3,) file units
    channels: list[str] = field(default_factory=list)  # e.g. ["Xposition", ..., "Zrotation", ...]
    channel_start: int = 0  # column of the first channel in a frame line


@dataclass
class BvhData:
    """A parsed BVH file: hierarchy, frame time and the raw channel values (frames, channels)."""

    joints: list[BvhJoint]
    frame_time: float  # seconds
    values: np.ndarray  # (N, C) float64

    @property
    def fps(self) -> float:
        fps = 1.0 / self.frame_time
        nearest = round(fps)
        # Frame Time is usually rounded in the file (0.033333 for 30 fps): snap to the integer rate.
        return float(nearest) if nearest > 0 and abs(fps - nearest) < 1e-3 * nearest else fps


_CHANNEL_NAMES = {f"{axis}{kind}" for axis in "XYZ" for kind in ("position", "rotation")}


def parse_bvh(text: str, source: str = "BVH", *, min_frames: int = 2) -> BvhData:
    """Parse BVH text into its hierarchy and channel values; raises InputError naming the problem. A motion
    needs `min_frames` frames (0 to read just a skeleton)."""
    text = text.lstrip("\ufeff")
    head, sep, motion = _split_motion(text)
    lines = [line.split() for line in head.splitlines()]
    lines = [tokens for tokens in lines if tokens]
    if not lines or lines[0][0].upper() != "HIERARCHY":
        raise InputError(f"{source} is not a BVH file (it does not start with HIERARCHY)")
    if not sep:
        raise InputError(f"{source}: no MOTION section (the file ends after the hierarchy)")
    joints: list[BvhJoint] = []
    declared: set[int] = set()  # joints whose CHANNELS line was seen
    stack: list[int | None] = []  # open braces: joint index, or None for an End Site
    awaiting_brace = False  # a ROOT / JOINT / End Site line was read and its "{" is still to come
    opens: int | None = None  # what that "{" opens
    column = 0
    for number, tokens in enumerate(lines[1:], start=2):
        keyword = tokens[0].upper()
        if keyword in ("ROOT", "JOINT"):
            name = " ".join(t for t in tokens[1:] if t != "{").strip()
            if not name:
                raise InputError(f"{source}: {keyword} without a name (hierarchy line {number})")
            if keyword == "ROOT" and (joints or stack):
                raise InputError(
                    f"{source}: more than one ROOT, or ROOT inside a joint (hierarchy line {number})"
                )
            if keyword == "JOINT" and (not stack or stack[-1] is None):
                raise InputError(f"{source}: JOINT {name} outside a joint (hierarchy line {number})")
            joints.append(BvhJoint(name, stack[-1] if stack else -1, np.zeros(3)))  # type: ignore[arg-type]
            opens, awaiting_brace = len(joints) - 1, "{" not in tokens[1:]
            if not awaiting_brace:
                stack.append(opens)
        elif keyword == "END":
            if not stack or stack[-1] is None:
                raise InputError(f"{source}: End Site outside a joint (hierarchy line {number})")
            opens, awaiting_brace = None, "{" not in tokens[1:]
            if not awaiting_brace:
                stack.append(opens)
        elif keyword == "{":
            if not awaiting_brace:
                raise InputError(f"{source}: unexpected '{{' (hierarchy line {number})")
            stack.append(opens)
            awaiting_brace = False
        elif keyword == "}":
            if not stack:
                raise InputError(f"{source}: unbalanced '}}' (hierarchy line {number})")
            stack.pop()
        elif keyword == "OFFSET":
            try:
                offset = np.array([float(v) for v in tokens[1:4]])
            except ValueError:
                offset = np.zeros(0)
            if offset.shape != (3,) or not np.isfinite(offset).all():
                raise InputError(f"{source}: OFFSET needs 3 numbers (hierarchy line {number})")
            if np.abs(offset).max() > MAX_BVH_VALUE:
                raise InputError(f"{source}: OFFSET beyond +-{MAX_BVH_VALUE:g} (hierarchy line {number})")
            if stack and stack[-1] is not None:
                joints[stack[-1]].offset = offset
        elif keyword == "CHANNELS":
            if not stack or stack[-1] is None:
                raise InputError(f"{source}: CHANNELS outside a joint (hierarchy line {number})")
            joint = joints[stack[-1]]
            try:
                count = int(tokens[1])
            except (IndexError, ValueError):
                raise InputError(f"{source}: CHANNELS needs a count (hierarchy line {number})") from None
            names = tokens[2:]
            if len(names) != count:
                raise InputError(
                    f"{source}: joint {joint.name} declares {count} channels but lists {len(names)} "
                    f"(hierarchy line {number})"
                )
            normalised = [n[0].upper() + n[1:].lower() for n in names]
            unknown = [n for n, c in zip(names, normalised, strict=True) if c not in _CHANNEL_NAMES]
            if unknown:
                raise InputError(f"{source}: joint {joint.name} has unknown channel {unknown[0]!r}")
            joint.channels = normalised
            joint.channel_start = column
            declared.add(stack[-1])
            column += count
        else:
            raise InputError(f"{source}: unexpected {tokens[0]!r} in the hierarchy (line {number})")
    if stack:
        raise InputError(f"{source}: hierarchy not closed (missing '}}')")
    if not joints:
        raise InputError(f"{source}: the hierarchy has no ROOT joint")
    missing = [j.name for i, j in enumerate(joints) if i not in declared]
    if missing:
        raise InputError(f"{source}: joint {missing[0]} has no CHANNELS line")

    frames, frame_time, data = _parse_motion(motion, source)
    if frames < min_frames:
        raise InputError(f"{source}: a motion needs at least {min_frames} frames, the file has {frames}")
    data_lines = [line for line in data.splitlines() if line.strip()]
    if len(data_lines) < frames:
        raise InputError(
            f"{source}: MOTION data is truncated: Frames: {frames} but {len(data_lines)} frame lines"
        )
    data_lines = data_lines[:frames]
    try:
        values = np.array(" ".join(data_lines).split(), dtype=np.float64)
    except ValueError:
        raise InputError(f"{source}: MOTION data contains a value that is not a number") from None
    if values.size != frames * column:
        for index, line in enumerate(data_lines):
            if len(line.split()) != column:
                raise InputError(
                    f"{source}: frame {index} has {len(line.split())} values, "
                    f"the hierarchy has {column} channels"
                    + (" (truncated MOTION data?)" if len(line.split()) < column else "")
                )
    if not np.isfinite(values).all():
        raise InputError(f"{source}: MOTION data contains NaN or infinite values")
    if values.size and np.abs(values).max() > MAX_BVH_VALUE:
        raise InputError(f"{source}: MOTION data holds a value beyond +-{MAX_BVH_VALUE:g} (corrupt file?)")
    return BvhData(joints, frame_time, values.reshape(frames, column))


def _split_motion(text: str) -> tuple[str, str, str]:
    match = re.search(r"^[ \t]*MOTION[ \t]*\r?$", text, flags=re.MULTILINE)
    if match is None:
        return text, "", ""
    return text[: match.start()], "MOTION", text[match.end() :]


def _header_value(pattern: str, text: str, source: str, missing: str) -> tuple[str, str]:
    """The value a header line `pattern` captures at the start of `text`, and the text after that line."""
    match = re.match(pattern, text, flags=re.IGNORECASE)
    if match is None:
        raise InputError(f"{source}: {missing}")
    return match.group(1), text[match.end() :]


def _parse_motion(motion: str, source: str) -> tuple[int, float, str]:
    frames_text, rest = _header_value(
        r"\s*Frames:\s*(\S+)[ \t]*\r?\n", motion, source, "MOTION section has no 'Frames:' line"
    )
    try:
        frames = int(frames_text)
    except ValueError:
        raise InputError(f"{source}: 'Frames:' must be a whole number, got {frames_text[:40]!r}") from None
    time_text, rest = _header_value(
        r"\s*Frame\s+Time:\s*(\S+)[ \t]*(?:\r?\n|$)",
        rest,
        source,
        "MOTION section has no 'Frame Time:' line after 'Frames:'",
    )
    try:
        frame_time = float(time_text)
    except ValueError:
        frame_time = float("nan")
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise InputError(
            f"{source}: 'Frame Time:' must be a positive number of seconds, got {time_text[:40]!r}"
        )
    return frames, frame_time, rest


def bvh_forward_kinematics(data: BvhData) -> np.ndarray:
    """World positions (N, J, 3) in file units of every BVH joint (End Sites excluded), per frame.

    Rotation channels compose in the order listed (intrinsic: the first one listed is outermost); position
    channels replace the joint's OFFSET (the convention of Blender and most readers; files normally give
    position channels on the root only, whose OFFSET is then usually 0).
    """
    values = torch.as_tensor(data.values, dtype=torch.float64)
    frames = values.shape[0]
    world_rot: list[Tensor] = []
    world_pos: list[Tensor] = []
    identity = values.new_tensor([1.0, 0.0, 0.0, 0.0]).expand(frames, 4)
    for joint in data.joints:
        translation = torch.as_tensor(joint.offset, dtype=torch.float64).expand(frames, 3).clone()
        local = identity
        for k, channel in enumerate(joint.channels):
            column = values[:, joint.channel_start + k]
            axis = "XYZ".index(channel[0])
            if channel.endswith("position"):
                translation[:, axis] = column
            else:
                local = qmul(local, euler_to_quat(torch.deg2rad(column)[:, None], channel[0]))
        if joint.parent < 0:
            world_rot.append(local)
            world_pos.append(translation)
        else:
            parent_rot = world_rot[joint.parent]
            world_pos.append(world_pos[joint.parent] + qrot(parent_rot, translation))
            world_rot.append(qmul(parent_rot, local))
    return torch.stack(world_pos, dim=1).numpy()


def _normalise_name(name: str) -> str:
    name = name.rsplit(":", 1)[-1].rsplit("|", 1)[-1]  # namespaces: mixamorig:Hips, rig|Hips
    name = re.sub(r"^(m_avg_|f_avg_|smpl_|smplx_)", "", name, flags=re.IGNORECASE)
    return re.sub(r"[^a-z0-9]", "", name.lower())


def _smpl_aliases() -> dict[str, int]:
    aliases: dict[str, int] = {}
    sided = {"hip", "knee", "ankle", "foot", "collar", "shoulder", "elbow", "wrist"}
    for joint, name in enumerate(sk.JOINT_NAMES):
        side, _, base = name.partition("_")
        if side in ("left", "right") and base in sided:
            for s in (side, side[0]):
                for alias in (s + base, base + s):
                    aliases.setdefault(alias, joint)
        else:
            aliases[name.replace("_", "")] = joint
    return aliases


_SMPL_ALIASES = _smpl_aliases()
_MIXAMO_LIMBS = {
    "upleg": "hip",
    "leg": "knee",
    "foot": "ankle",
    "toebase": "foot",
    "toe": "foot",
    "shoulder": "collar",
    "arm": "shoulder",
    "forearm": "elbow",
    "hand": "wrist",
}
_MIXAMO_ALIASES = {
    f"{side}{limb}": sk.JOINT_IDS[f"{side}_{ours}"]
    for side in ("left", "right")
    for limb, ours in _MIXAMO_LIMBS.items()
} | {"hips": sk.PELVIS, "neck": sk.NECK, "head": sk.HEAD}


def map_bvh_joints(bvh_joints: Sequence[BvhJoint], source: str = "BVH") -> list[int]:
    """For each of our 22 joints, the index of the BVH joint it is read from.

    SMPL-style skeletons (a joint named Pelvis) are mapped by name. Mixamo/CMU-style skeletons (Hips,
    LeftUpLeg, ...) are mapped by name for the limbs, neck and head; their spine joints (Spine/Spine1/Spine2
    in Mixamo, LowerBack/Spine/Spine1 in CMU) are the joints between Hips and Neck: spine1 the first, spine3
    the last and spine2 the middle one. Raises InputError listing the joints that could not be found.
    """
    normalised = [_normalise_name(j.name) for j in bvh_joints]
    family = "smpl" if "pelvis" in normalised or not ({"hips", "leftupleg"} & set(normalised)) else "mixamo"
    aliases = _SMPL_ALIASES if family == "smpl" else _MIXAMO_ALIASES
    found: dict[int, int] = {}
    for index, name in enumerate(normalised):
        if name in aliases:
            found.setdefault(aliases[name], index)
    if family == "mixamo" and sk.PELVIS in found and sk.NECK in found:
        path = []
        node = bvh_joints[found[sk.NECK]].parent
        while node >= 0 and node != found[sk.PELVIS]:
            path.append(node)
            node = bvh_joints[node].parent
        path.reverse()
        if node == found[sk.PELVIS] and len(path) >= 3:
            found[sk.SPINE1], found[sk.SPINE2], found[sk.SPINE3] = path[0], path[len(path) // 2], path[-1]
    missing = [sk.JOINT_NAMES[j] for j in range(sk.NUM_JOINTS) if j not in found]
    if missing:
        names = ", ".join(j.name for j in bvh_joints[:12]) + (", ..." if len(bvh_joints) > 12 else "")
        raise InputError(
            f"{source}: unknown skeleton, no joint found for {', '.join(missing)} "
            "(expected SMPL names like Pelvis, L_Hip or Mixamo names like Hips, LeftUpLeg; "
            f"the file has {names})"
        )
    return [found[j] for j in range(sk.NUM_JOINTS)]


def detect_scale(joints: np.ndarray) -> float:
    """Metres per file unit, from the mean leg length (thigh + shin) over the clip: m, cm or mm."""
    legs = []
    for hip, knee, ankle in (
        (sk.LEFT_HIP, sk.LEFT_KNEE, sk.LEFT_ANKLE),
        (sk.RIGHT_HIP, sk.RIGHT_KNEE, sk.RIGHT_ANKLE),
    ):
        legs.append(
            np.linalg.norm(joints[:, knee] - joints[:, hip], axis=-1)
            + np.linalg.norm(joints[:, ankle] - joints[:, knee], axis=-1)
        )
    leg = float(np.median(np.concatenate(legs)))
    if leg < 3.0:
        return 1.0
    if leg < 300.0:
        return 0.01
    return 0.001


def rest_up_axis(data: BvhData, mapping: list[int]) -> str:
    """'y' or 'z': the axis along which the head sits above the ankles in the hierarchy's rest pose."""
    rest = np.zeros((len(data.joints), 3))
    for index, joint in enumerate(data.joints):
        rest[index] = joint.offset + (rest[joint.parent] if joint.parent >= 0 else 0.0)
    up = rest[mapping[sk.HEAD]] - 0.5 * (rest[mapping[sk.LEFT_ANKLE]] + rest[mapping[sk.RIGHT_ANKLE]])
    return "z" if up[2] > abs(up[1]) and up[2] > abs(up[0]) else "y"


def read_bvh(
    path: str | Path,
    *,
    units: Literal["auto", "m", "cm", "mm"] = "auto",
    up_axis: Literal["auto", "y", "z"] = "auto",
    fps: float | None = sk.FPS,
) -> np.ndarray:
    """Read a BVH file as joints (T, 22, 3) in metres, Y up, float64.

    Args:
        path: the .bvh file.
        units: the file's length unit; "auto" detects m / cm / mm from the leg length (thigh + shin).
        up_axis: "auto" treats the file as Z-up when its rest pose stands along +Z (then turned to Y up by
            (x, y, z) -> (x, z, -y)); "y" / "z" force it.
        fps: resample to this frame rate by linear interpolation of joint positions (20 by default); None
            keeps the file's own frames.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"no such file: {path}")
    if not path.is_file():
        raise InputError(f"not a file: {path}")
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError as error:
        raise InputError(f"cannot read {path}: {error.strerror or error}") from None
    data = parse_bvh(text, source=str(path))
    mapping = map_bvh_joints(data.joints, source=str(path))
    positions = bvh_forward_kinematics(data)[:, mapping]  # (N, 22, 3) file units
    if units == "auto":
        scale = detect_scale(positions)
    elif units in UNIT_SCALE:
        scale = 1.0 / UNIT_SCALE[units]
    else:
        raise InputError(f"units must be 'auto', 'm', 'cm' or 'mm', got {units!r}")
    positions = positions * scale
    axis = rest_up_axis(data, mapping) if up_axis == "auto" else up_axis
    if axis == "z":
        positions = np.stack([positions[..., 0], positions[..., 2], -positions[..., 1]], axis=-1)
    elif axis != "y":
        raise InputError(f"up_axis must be 'auto', 'y' or 'z', got {up_axis!r}")
    if fps is not None:
        positions = resample_joints(positions, data.fps, fps)
        if positions.shape[0] < 2:
            raise InputError(f"{path}: the clip is shorter than 2 frames at {fps:g} fps")
    return positions
