"""Inverse and forward kinematics on the HumanML3D skeleton (torch, batched over leading dims).

These follow HumanML3D's `Skeleton` semantics: the rotation stored for joint j is the local rotation that
turns the rest-pose direction of bone (parent(j) -> j) into its posed direction, and every kinematic chain
starts from the root rotation (the arm chains start at spine3 but accumulate from the root rotation, as in
HumanML3D).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.filters import gaussian_filter1d_nearest
from maskcontrol.motion.quaternion import qbetween, qinv, qmul, qrot


def facing_forward(joints: Tensor, *, humanml3d_ik_variant: bool = False) -> Tensor:
    """Horizontal facing direction per frame, (..., 22, 3) -> (..., 3), unit length.

    across = (right_hip - left_hip) + (right_shoulder - left_shoulder); forward = up x across.
    HumanML3D's `inverse_kinematics_np` unpacks its face-joint list in another order and so uses
    (left_hip - right_hip) + (right_shoulder - left_shoulder): `humanml3d_ik_variant=True` reproduces that,
    which the root rotations of the 263-d features depend on.
    """
    r_hip, l_hip, r_sdr, l_sdr = sk.FACE_JOINTS
    hips = joints[..., r_hip, :] - joints[..., l_hip, :]
    if humanml3d_ik_variant:
        hips = -hips
    across = hips + (joints[..., r_sdr, :] - joints[..., l_sdr, :])
    across = across / across.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    up = torch.zeros_like(across)
    up[..., 1] = 1.0
    forward = torch.cross(up, across, dim=-1)
    return forward / forward.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def root_rotations(joints: Tensor, *, smooth_sigma: float = 20.0) -> Tensor:
    """HumanML3D root rotations (T, 4): yaw turning each frame's (smoothed) facing onto +Z;
    frame 0 is identity.

    joints: (T, 22, 3) one clip (the Gaussian smoothing runs along time).
    """
    forward = facing_forward(joints, humanml3d_ik_variant=True)  # (T, 3)
    if smooth_sigma > 0:
        smoothed = gaussian_filter1d_nearest(forward.detach().cpu().numpy(), smooth_sigma, axis=0)
        forward = torch.as_tensor(smoothed, dtype=joints.dtype, device=joints.device)
        forward = forward / forward.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    target = torch.zeros_like(forward)
    target[..., 2] = 1.0
    root_quat = qbetween(forward, target)
    identity = root_quat.new_tensor([1.0, 0.0, 0.0, 0.0])
    return torch.cat([identity[None], root_quat[1:]], dim=0)


def inverse_kinematics(joints: Tensor, root_quat: Tensor) -> Tensor:
    """Local joint rotations (..., 22, 4) from positions (..., 22, 3) and the root rotation (..., 4).

    For each chain, R starts at the root rotation; the local rotation of joint j is R^-1 * shortest_arc(raw
    direction of j, posed bone direction), and R accumulates it.
    """
    raw = torch.as_tensor(sk.RAW_OFFSETS, dtype=joints.dtype, device=joints.device)
    quats = [None] * sk.NUM_JOINTS
    quats[sk.PELVIS] = root_quat
    for chain in sk.KINEMATIC_CHAINS:
        rotation = root_quat
        for parent, child in zip(chain[:-1], chain[1:], strict=True):
            bone = joints[..., child, :] - joints[..., parent, :]
            world = qbetween(raw[child].expand_as(bone), bone)
            local = qmul(qinv(rotation), world)
            quats[child] = local
            rotation = qmul(rotation, local)
    return torch.stack(quats, dim=-2)


def forward_kinematics(quats: Tensor, root_pos: Tensor, offsets: Tensor | np.ndarray | None = None) -> Tensor:
    """Joint positions (..., 22, 3) from local rotations (..., 22, 4) and root positions (..., 3).

    offsets: rest-pose bone vectors (22, 3) or (..., 22, 3); the canonical skeleton by default.
    Differentiable.
    """
    if offsets is None:
        offsets = sk.CANONICAL_OFFSETS
    offsets = torch.as_tensor(offsets, dtype=quats.dtype, device=quats.device)
    offsets = offsets.expand(quats.shape[:-1] + (3,))
    positions = [None] * sk.NUM_JOINTS
    positions[sk.PELVIS] = root_pos
    for chain in sk.KINEMATIC_CHAINS:
        rotation = quats[..., sk.PELVIS, :]
        for parent, child in zip(chain[:-1], chain[1:], strict=True):
            rotation = qmul(rotation, quats[..., child, :])
            positions[child] = positions[parent] + qrot(rotation, offsets[..., child, :])
    return torch.stack(positions, dim=-2)


def retarget_to_canonical(joints: Tensor) -> Tensor:
    """Give a motion (T, 22, 3) the canonical bone lengths, keeping every bone direction (HumanML3D
    `uniform_skeleton`): the root trajectory is scaled by the ratio of canonical to source leg length
    (thigh+shin), then IK and FK with the canonical offsets rebuild the joints."""
    knee, ankle = sk.LEG_SCALE_JOINTS
    first = joints[0]
    thigh = (first[knee] - first[sk.PARENTS[knee]]).norm()
    shin = (first[ankle] - first[sk.PARENTS[ankle]]).norm()
    source_leg = thigh + shin
    target_leg = float(sk.BONE_LENGTHS[knee] + sk.BONE_LENGTHS[ankle])
    scale = target_leg / source_leg.clamp_min(1e-9)
    root_quat = _unsmoothed_root(joints)
    quats = inverse_kinematics(joints, root_quat)
    return forward_kinematics(quats, joints[:, sk.PELVIS] * scale)


def _unsmoothed_root(joints: Tensor) -> Tensor:
    forward = facing_forward(joints, humanml3d_ik_variant=True)
    target = torch.zeros_like(forward)
    target[..., 2] = 1.0
    return qbetween(forward, target)
