"""A rigid 22-joint skeleton (a rig) and its kinematics: forward kinematics, an inverse-kinematics fit, and
the files a rig motion is written to (BVH on the rig itself, one rotation per joint, and an npz for scripts).

A rig has our joint topology (`skeleton.PARENTS`) and its own rest offsets: joint j sits at
    p_j = p_parent + R_parent o_j,     R_j = R_parent r_j,
with o_j the rest offset of j in its parent's frame, r_j the local rotation of j and R_0 = r_0, p_0 the root
translation. The canonical rig is the HumanML3D skeleton in a T-pose facing +Z (Y up), its hips and collars
where real bodies hold them (`skeleton.BRANCH_REST_OFFSETS`); a user's rig is read from a BVH file (SMPL or
Hips/LeftUpLeg naming): its rest offsets and joint names, the bones between our joints (e.g. Mixamo's three
spine joints) merged into the offsets of the joints we keep.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from maskcontrol.errors import InputError
from maskcontrol.files import atomic_output, atomic_write
from maskcontrol.motion import bvh
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.quaternion import matrix_to_quat, qbetween, quat_to_matrix

MAX_RIG_FILE_BYTES = 50 * 1024 * 1024  # a skeleton file larger than this is not a rig
# A rig whose leg (thigh + shin) is outside this range is not a human-sized skeleton in metres.
MIN_LEG_METRES, MAX_LEG_METRES = 0.3, 3.0
# Joints with children: the only ones whose world rotation forward kinematics needs.
_PARENT_JOINTS = frozenset(sk.PARENTS[1:])


def _ancestor_bones() -> Tensor:
    """(22, 21): entry [j, b] is 1 where bone b (from joint b + 1's parent to joint b + 1) lies on the chain
    from the root to joint j."""
    chains = torch.zeros(sk.NUM_JOINTS, sk.NUM_JOINTS - 1)
    for joint in range(1, sk.NUM_JOINTS):
        for on_chain in (joint, *sk.ancestors(joint)[:-1]):  # the pelvis has no bone of its own
            chains[joint, on_chain - 1] = 1.0
    return chains


_ANCESTOR_BONES = _ancestor_bones()


@dataclass(frozen=True)
class Rig:
    """A rigid skeleton on our 22-joint topology."""

    names: tuple[str, ...]  # the 22 joint names written to files (SMPL names for the canonical rig)
    offsets: np.ndarray  # (22, 3) rest offset of each joint in its parent's frame, metres (row 0: zero)
    end_sites: np.ndarray  # (22, 3) End Site offset of each leaf joint in its own frame (zero elsewhere)

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "offsets", np.asarray(self.offsets, dtype=np.float64).reshape(sk.NUM_JOINTS, 3)
        )
        object.__setattr__(
            self, "end_sites", np.asarray(self.end_sites, dtype=np.float64).reshape(sk.NUM_JOINTS, 3)
        )
        if len(self.names) != sk.NUM_JOINTS or len(set(self.names)) != sk.NUM_JOINTS:
            raise InputError(f"a rig needs {sk.NUM_JOINTS} distinct joint names")
        if not np.isfinite(self.offsets).all() or not np.isfinite(self.end_sites).all():
            raise InputError("rig offsets must be finite")

    @property
    def bone_lengths(self) -> np.ndarray:
        """(22,) length of the bone from each joint's parent to it (0 for the root)."""
        return np.linalg.norm(self.offsets, axis=-1)

    @property
    def leg_length(self) -> float:
        """Mean thigh + shin length in metres (the retargeting scale of HumanML3D)."""
        lengths = self.bone_lengths
        return float(
            np.mean(
                [
                    lengths[sk.LEFT_KNEE] + lengths[sk.LEFT_ANKLE],
                    lengths[sk.RIGHT_KNEE] + lengths[sk.RIGHT_ANKLE],
                ]
            )
        )

    @property
    def scale(self) -> float:
        """This rig's size relative to the canonical skeleton (leg length ratio)."""
        canonical = sk.BONE_LENGTHS
        return self.leg_length / float(
            np.mean(
                [
                    canonical[sk.LEFT_KNEE] + canonical[sk.LEFT_ANKLE],
                    canonical[sk.RIGHT_KNEE] + canonical[sk.RIGHT_ANKLE],
                ]
            )
        )

    def rest_positions(self) -> np.ndarray:
        """(22, 3) joint positions of the rest pose with the root at the origin."""
        positions = np.zeros((sk.NUM_JOINTS, 3))
        for joint in range(1, sk.NUM_JOINTS):
            positions[joint] = positions[sk.PARENTS[joint]] + self.offsets[joint]
        return positions


def canonical_rig(names: str = "smpl") -> Rig:
    """The HumanML3D skeleton (canonical bone lengths) in a T-pose facing +Z; names "smpl" or "mixamo"."""
    if names not in bvh.BVH_NAME_SETS:
        raise InputError(f"rig names must be one of {', '.join(bvh.BVH_NAME_SETS)}, got {names!r}")
    end_sites = np.zeros((sk.NUM_JOINTS, 3))
    for joint, offset in bvh.END_SITES.items():
        end_sites[joint] = offset
    return Rig(bvh.BVH_NAME_SETS[names], _tpose_offsets(sk.BONE_LENGTHS), end_sites)


def _tpose_offsets(lengths: np.ndarray) -> np.ndarray:
    """(22, 3) T-pose rest offsets for bone lengths (22,): bones along the T-pose directions, the branches'
    children where bodies hold them (`skeleton.BRANCH_REST_OFFSETS`, scaled to the lengths)."""
    offsets = bvh.TPOSE_DIRECTIONS * np.asarray(lengths, dtype=np.float64)[:, None]
    for joint, offset in sk.BRANCH_REST_OFFSETS.items():
        direction = np.asarray(offset) / np.linalg.norm(offset)
        offsets[joint] = direction * lengths[joint]
    return offsets


def rig_with_bone_lengths(lengths: np.ndarray) -> Rig:
    """The canonical rig's T-pose and names with other bone lengths (22,) (e.g. a motion's own, `skeleton.
    bone_lengths(joints).mean(0)`), end sites scaled with it."""
    canonical = canonical_rig()
    rig = Rig(canonical.names, _tpose_offsets(np.asarray(lengths, dtype=np.float64)), canonical.end_sites)
    return Rig(rig.names, rig.offsets, canonical.end_sites * rig.scale)


def load_rig(path: str | Path) -> Rig:
    """A user's rig from a BVH file's hierarchy (its motion, if any, is ignored): SMPL names (Pelvis, L_Hip,
    ...) or Hips/LeftUpLeg naming, any unit (m / cm / mm, detected from the leg length), Y or Z up."""
    path = Path(path)
    if path.suffix.lower() != ".bvh":
        raise InputError(f"a skeleton must be a .bvh file, got {path.name}")
    if not path.is_file():
        raise InputError(f"skeleton file not found: {path}")
    if path.stat().st_size > MAX_RIG_FILE_BYTES:
        raise InputError(f"skeleton file {path} is larger than {MAX_RIG_FILE_BYTES // (1024 * 1024)} MB")
    data = bvh.parse_bvh(path.read_bytes().decode("utf-8", errors="replace"), source=str(path), min_frames=0)
    mapping = bvh.map_bvh_joints(data.joints, source=str(path))
    rest = np.zeros((len(data.joints), 3))
    for index, joint in enumerate(data.joints):
        rest[index] = joint.offset + (rest[joint.parent] if joint.parent >= 0 else 0.0)
    ours = rest[mapping]  # (22, 3) rest positions of our joints, file units
    scale = bvh.detect_scale(ours[None])
    ours = ours * scale
    if bvh.rest_up_axis(data, mapping) == "z":
        ours = np.stack([ours[:, 0], ours[:, 2], -ours[:, 1]], axis=-1)
    offsets = np.zeros_like(ours)
    for joint in range(1, sk.NUM_JOINTS):
        offsets[joint] = ours[joint] - ours[sk.PARENTS[joint]]
    short = [sk.JOINT_NAMES[j] for j in range(1, sk.NUM_JOINTS) if np.linalg.norm(offsets[j]) < 1e-4]
    if short:
        raise InputError(f"skeleton {path}: the bone to {', '.join(short)} has zero length in the rest pose")
    rig_names = tuple(_clean_name(data.joints[index].name) for index in mapping)
    if len(set(rig_names)) != sk.NUM_JOINTS:
        raise InputError(f"skeleton {path}: two of the mapped joints have the same name")
    rig = Rig(rig_names, offsets, canonical_rig().end_sites * 1.0)
    if not MIN_LEG_METRES <= rig.leg_length <= MAX_LEG_METRES:
        raise InputError(f"skeleton {path}: a leg of {rig.leg_length:.3g} m is not a human skeleton's")
    return Rig(rig.names, rig.offsets, rig.end_sites * rig.scale)


def _clean_name(name: str) -> str:
    """A joint name that a BVH file can hold (no spaces or braces)."""
    cleaned = "".join(c if not (c.isspace() or c in "{}") else "_" for c in name)
    return cleaned or "joint"


# ------------------------------------------------------------------------------------------------ kinematics


def forward_kinematics(rig_offsets: Tensor, root: Tensor, rotations: Tensor) -> Tensor:
    """Joint positions (..., 22, 3) of local rotations (..., 22, 3, 3) and root translations (..., 3) on a rig
    with rest offsets (22, 3). A leaf joint's rotation moves no joint, so its world rotation is not formed.

    Only the world rotations are chained joint by joint; the 21 bones are then turned by their parents' world
    rotations in one product and summed along the chains by one product with the ancestor matrix, so the
    graph holds a few large operations instead of a matrix product and an addition per joint (the rig solve
    evaluates it, forward and backward, about 60 times per motion).
    """
    # One unbind instead of a slice per joint: each slice's backward would write a zero tensor of the full
    # (..., 22, 3, 3) size, 22 times per gradient.
    local = rotations.unbind(-3)  # 22 x (..., 3, 3)
    world: dict[int, Tensor] = {sk.PELVIS: local[sk.PELVIS]}
    for joint in range(1, sk.NUM_JOINTS):
        if joint in _PARENT_JOINTS:
            world[joint] = world[sk.PARENTS[joint]] @ local[joint]
    parent_world = torch.stack(
        [world[sk.PARENTS[j]] for j in range(1, sk.NUM_JOINTS)], dim=-3
    )  # (..., 21, 3, 3)
    bones = (parent_world @ rig_offsets.to(rotations.dtype)[1:, :, None])[..., 0]  # (..., 21, 3)
    chains = _ANCESTOR_BONES.to(rotations.dtype)  # (22, 21)
    return root[..., None, :] + torch.einsum("jb,...bc->...jc", chains, bones)  # (..., 22, 3)


def fit_rig(rig: Rig, joints: Tensor) -> tuple[Tensor, Tensor]:
    """Root translations (..., 3) and local rotations (..., 22, 3, 3) that pose `rig` like
    `joints` (..., 22, 3).

    Inverse kinematics joint by joint from the root: a joint with one child turns (by the shortest arc, no
    added twist) so that its bone points at the child's position; a joint with several children (pelvis,
    spine3) takes the least-squares (Kabsch) rotation of its children's rest offsets onto their directions;
    a leaf keeps its parent's orientation. Bone lengths are the rig's, so a motion with other lengths is
    matched in its bone directions, not exactly in its positions.
    """
    joints = joints.to(torch.float64)
    offsets = torch.as_tensor(rig.offsets, dtype=torch.float64)
    lead = joints.shape[:-2]
    identity = torch.eye(3, dtype=torch.float64).expand(*lead, 3, 3)
    world: list[Tensor | None] = [None] * sk.NUM_JOINTS
    local: list[Tensor | None] = [None] * sk.NUM_JOINTS
    rebuilt: list[Tensor | None] = [None] * sk.NUM_JOINTS
    rebuilt[sk.PELVIS] = joints[..., sk.PELVIS, :]
    for joint in range(sk.NUM_JOINTS):
        parent = sk.PARENTS[joint]
        parent_world = identity if parent < 0 else world[parent]
        if parent >= 0:
            rebuilt[joint] = rebuilt[parent] + (parent_world @ offsets[joint][:, None])[..., 0]
        children = bvh.CHILDREN[joint]
        if not children:
            rotation = parent_world
        elif len(children) == 1:
            child = children[0]
            rest = (parent_world @ offsets[child][:, None])[..., 0]  # the bone as the parent carries it
            turn = quat_to_matrix(qbetween(rest, joints[..., child, :] - rebuilt[joint]))
            rotation = turn @ parent_world
        else:
            rest = offsets[list(children)].expand(*lead, len(children), 3)  # (..., K, 3)
            target = joints[..., list(children), :] - rebuilt[joint][..., None, :]
            target = (
                target / target.norm(dim=-1, keepdim=True).clamp_min(1e-12) * rest.norm(dim=-1, keepdim=True)
            )
            rotation = bvh.kabsch(rest, target)
        world[joint] = rotation
        local[joint] = parent_world.transpose(-1, -2) @ rotation
    return joints[..., sk.PELVIS, :], torch.stack(local, dim=-3)


# ------------------------------------------------------------------------------------------------ rig motions


@dataclass
class RigMotion:
    """A motion of a rig: root translations (T, 3) and local rotations (T, 22, 3, 3), metres, Y up, 20 fps."""

    rig: Rig
    root: np.ndarray  # (T, 3)
    rotations: np.ndarray  # (T, 22, 3, 3)

    @property
    def frames(self) -> int:
        return int(self.root.shape[0])

    def joints(self) -> np.ndarray:
        """(T, 22, 3) joint positions (forward kinematics)."""
        positions = forward_kinematics(
            torch.as_tensor(self.rig.offsets), torch.as_tensor(self.root), torch.as_tensor(self.rotations)
        )
        return positions.numpy()

    def quaternions(self) -> np.ndarray:
        """(T, 22, 4) local rotations as unit quaternions (w, x, y, z)."""
        return matrix_to_quat(torch.as_tensor(self.rotations)).numpy()

    def resampled(self, fps: float) -> RigMotion:
        """The motion at another frame rate: root positions interpolated linearly, rotations by slerp."""
        if not (math.isfinite(fps) and 1.0 <= fps <= 1000.0):
            raise InputError(f"a frame rate must be between 1 and 1000 fps, got {fps:g}")
        if abs(fps - sk.FPS) < 1e-9:
            return self
        duration = (self.frames - 1) / sk.FPS
        count = int(math.floor(duration * fps + 1e-6)) + 1
        position = np.arange(count) * (sk.FPS / fps)  # fractional source frame of each output frame
        lower = np.clip(np.floor(position).astype(np.int64), 0, self.frames - 1)
        upper = np.minimum(lower + 1, self.frames - 1)
        weight = position - lower
        root = (1 - weight)[:, None] * self.root[lower] + weight[:, None] * self.root[upper]
        quats = self.quaternions()
        rotations = quat_to_matrix(torch.as_tensor(_slerp(quats[lower], quats[upper], weight))).numpy()
        return RigMotion(self.rig, root, rotations)


def _slerp(a: np.ndarray, b: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit quaternions a, b (T, J, 4) at weights (T,) in [0, 1]."""
    dot = (a * b).sum(-1, keepdims=True)
    b = np.where(dot < 0, -b, b)  # the short way round
    dot = np.abs(dot).clip(-1.0, 1.0)
    angle = np.arccos(dot)
    w = weight[:, None, None]
    small = angle < 1e-6
    sin = np.where(small, 1.0, np.sin(angle))
    wa = np.where(small, 1 - w, np.sin((1 - w) * angle) / sin)
    wb = np.where(small, w, np.sin(w * angle) / sin)
    out = wa * a + wb * b
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def rig_bvh_text(
    motion: RigMotion, *, fps: float = sk.FPS, units: bvh.Units = "m", rotation_order: str = "ZYX"
) -> str:
    """The BVH text of a rig motion: the rig's 22 joints (no helper bones), one rotation per joint."""
    motion = motion.resampled(fps)
    hierarchy = [
        bvh.ExportJoint(
            motion.rig.names[j],
            sk.PARENTS[j],
            motion.rig.offsets[j].copy(),
            j,
            tuple(motion.rig.end_sites[j]) if not bvh.CHILDREN[j] else None,
        )
        for j in range(sk.NUM_JOINTS)
    ]
    quats = torch.as_tensor(motion.quaternions())
    return bvh.format_bvh_hierarchy(
        hierarchy, quats, torch.as_tensor(motion.root), fps, units=units, rotation_order=rotation_order
    )


def write_rig_bvh(path: str | Path, motion: RigMotion, **options) -> None:
    """Write `rig_bvh_text(motion, **options)` to `path`, atomically."""
    atomic_write(path, rig_bvh_text(motion, **options))


def write_rig_npz(
    path: str | Path, motion: RigMotion, *, contacts: np.ndarray, extra: dict | None = None
) -> None:
    """An npz with what downstream tools want: fps, joint names (ours and the rig's), parents, rest offsets,
    root translation (T, 3), local rotations as quaternions (T, 22, 4) (w, x, y, z), global positions
    (T, 22, 3), foot contacts (T, 4) [left ankle, left foot, right ankle, right foot], and `extra` arrays
    (e.g. the prompt and the control targets)."""
    arrays = {
        "fps": np.float64(sk.FPS),
        "joint_names": np.array(sk.JOINT_NAMES),
        "rig_joint_names": np.array(motion.rig.names),
        "parents": np.array(sk.PARENTS, dtype=np.int64),
        "offsets": motion.rig.offsets.astype(np.float32),
        "root_translation": motion.root.astype(np.float32),
        "local_rotations": motion.quaternions().astype(np.float32),
        "global_positions": motion.joints().astype(np.float32),
        "foot_contacts": np.asarray(contacts, dtype=bool),
        **(extra or {}),
    }
    with atomic_output(path) as partial, open(partial, "wb") as stream:
        np.savez(stream, **arrays)
