"""The HumanML3D 263-d motion representation: joints <-> features (layout in
`feature_layout`), normalisation."""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from maskcontrol.errors import InputError
from maskcontrol.files import load_npy, save_npy
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.feature_layout import (
    FEATURE_DIM,
    FOOT_CONTACT,
    LOCAL_VEL,
    RIC,
    ROOT_HEIGHT,
    ROOT_LIN_VEL,
    ROOT_ROT_VEL,
    ROT6D,
)
from maskcontrol.motion.kinematics import (
    facing_forward,
    forward_kinematics,
    inverse_kinematics,
    retarget_to_canonical,
    root_rotations,
)
from maskcontrol.motion.quaternion import cont6d_to_quat, qbetween, qinv, qmul, qrot, quat_to_cont6d

FOOT_CONTACT_THRESHOLD = 0.002  # squared per-frame displacement (m^2) under which a foot joint is in contact


def _as_joints(joints: np.ndarray | Tensor) -> Tensor:
    array = joints.detach().cpu().numpy() if isinstance(joints, Tensor) else np.asarray(joints)
    if array.ndim != 3 or array.shape[1:] != (sk.NUM_JOINTS, 3):
        raise InputError(f"joints must have shape (T, {sk.NUM_JOINTS}, 3), got {tuple(array.shape)}")
    if array.shape[0] < 2:
        raise InputError(f"a motion needs at least 2 frames, got {array.shape[0]}")
    if not np.isfinite(array).all():
        raise InputError("joints contain NaN or infinite values")
    return torch.as_tensor(array, dtype=torch.float64)


def canonicalize_joints(joints: np.ndarray | Tensor, *, retarget: bool = True) -> np.ndarray:
    """HumanML3D canonical placement of a motion (T, 22, 3) -> (T, 22, 3) float64.

    Retarget to the canonical skeleton (optional), put the lowest point of the clip on the floor, move the
    frame-0 root to x = z = 0, and turn the body so that at frame 0 it faces +Z.
    """
    positions = _as_joints(joints)
    if retarget:
        positions = retarget_to_canonical(positions)
    positions = positions.clone()
    positions[..., 1] -= positions[..., 1].min()
    root_xz = positions[0, sk.PELVIS].clone()
    root_xz[1] = 0.0
    positions = positions - root_xz
    forward = facing_forward(positions[0])
    target = forward.new_tensor([0.0, 0.0, 1.0])
    turn = qbetween(forward, target)
    positions = qrot(turn.expand(positions.shape[:-1] + (4,)), positions)
    return positions.numpy()


def foot_contacts(positions: Tensor, threshold: float = FOOT_CONTACT_THRESHOLD) -> Tensor:
    """Binary contacts (T-1, 4) [L ankle, L foot, R ankle, R foot] from squared per-frame displacement."""
    joints = list(sk.FOOT_CONTACT_JOINTS_LEFT + sk.FOOT_CONTACT_JOINTS_RIGHT)
    displacement = (positions[1:, joints] - positions[:-1, joints]).pow(2).sum(-1)
    return (displacement < threshold).to(positions.dtype)


def joints_to_features(
    joints: np.ndarray | Tensor, *, retarget: bool = True, contact_threshold: float = FOOT_CONTACT_THRESHOLD
) -> tuple[np.ndarray, np.ndarray]:
    """The full HumanML3D process: joints (T, 22, 3) in metres, Y up -> features (T-1, 263) float32.

    Returns (features, canonical_joints): the second is the motion after retargeting and canonical placement
    (what `features_to_joints(features)` reproduces for its T-1 frames).

    One deliberate difference from the original script: the root angular velocity takes the sign-canonical
    quaternion (w >= 0) before arcsin, so a facing that crosses +-180 degrees between two frames gives the
    small true turn instead of a sign-flipped one.
    """
    positions = torch.as_tensor(canonicalize_joints(joints, retarget=retarget))  # (T, 22, 3) float64
    num_frames = positions.shape[0]
    contacts = foot_contacts(positions, contact_threshold)  # (T-1, 4)

    root_quat = root_rotations(positions)  # (T, 4)
    local_quats = inverse_kinematics(positions, root_quat)  # (T, 22, 4)
    cont6d = quat_to_cont6d(local_quats)  # (T, 22, 6)

    root = positions[:, sk.PELVIS]  # (T, 3)
    root_velocity = qrot(root_quat[1:], root[1:] - root[:-1])  # (T-1, 3)
    yaw_change = qmul(root_quat[1:], qinv(root_quat[:-1]))  # (T-1, 4)
    yaw_change = torch.where(yaw_change[:, :1] < 0, -yaw_change, yaw_change)
    root_angular = torch.asin(yaw_change[:, 2:3].clamp(-1.0, 1.0))

    ric = positions.clone()
    ric[..., 0] -= root[:, None, 0]
    ric[..., 2] -= root[:, None, 2]
    ric = qrot(root_quat[:, None].expand(-1, sk.NUM_JOINTS, -1), ric)  # (T, 22, 3)

    local_velocity = qrot(
        root_quat[:-1, None].expand(-1, sk.NUM_JOINTS, -1), positions[1:] - positions[:-1]
    )  # (T-1, 22, 3)

    features = torch.cat(
        [
            root_angular,
            root_velocity[:, [0, 2]],
            root[:-1, 1:2],
            ric[:-1, 1:].reshape(num_frames - 1, -1),
            cont6d[:-1, 1:].reshape(num_frames - 1, -1),
            local_velocity.reshape(num_frames - 1, -1),
            contacts,
        ],
        dim=-1,
    )
    return features.numpy().astype(np.float32), positions.numpy()


def _root_yaw(features: Tensor) -> Tensor:
    """Half yaw angles (..., T): the running sum of the root angular velocities of the previous frames."""
    angular = features[..., ROOT_ROT_VEL.start]  # (..., T)
    return torch.cumsum(torch.cat([torch.zeros_like(angular[..., :1]), angular[..., :-1]], dim=-1), dim=-1)


def _unturn(cos: Tensor, sin: Tensor, x: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
    """x, z rotated by qinv of the yaw quaternion [cos h, 0, sin h, 0], given cos 2h and sin 2h (a turn by -2h
    about Y; the same as `qrot(qinv(q), v)` in a few elementwise products instead of two cross products)."""
    return cos * x - sin * z, sin * x + cos * z


def facing_turn(features: Tensor) -> tuple[Tensor, Tensor]:
    """cos and sin (..., T) of the turn that takes a frame's facing-frame x, z to the world's:
    world x = cos x - sin z, world z = sin x + cos z (for ric offsets and, one frame later, root
    velocities)."""
    half_angle = _root_yaw(features)
    return torch.cos(2 * half_angle), torch.sin(2 * half_angle)


def _root_path(features: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """cos, sin of the facing turn (..., T) and root positions (..., T, 3)."""
    cos, sin = facing_turn(features)
    velocity_xz = features[..., :-1, ROOT_LIN_VEL]  # (..., T-1, 2)
    zero = torch.zeros_like(velocity_xz[..., :1, 0])
    vx = torch.cat([zero, velocity_xz[..., 0]], dim=-1)  # (..., T): frame t moves by the velocity of t-1
    vz = torch.cat([zero, velocity_xz[..., 1]], dim=-1)
    world_x, world_z = _unturn(cos, sin, vx, vz)
    root_pos = torch.stack([world_x.cumsum(-1), features[..., ROOT_HEIGHT.start], world_z.cumsum(-1)], dim=-1)
    return cos, sin, root_pos


def recover_root(features: Tensor) -> tuple[Tensor, Tensor]:
    """Root rotation quaternions (..., T, 4) and root positions (..., T, 3) from features (..., T, 263).

    The yaw is the running sum of the angular velocities of the previous frames; positions integrate the local
    velocities of the previous frames rotated back to the world; the height is read directly. Differentiable.
    """
    half_angle = _root_yaw(features)
    zeros = torch.zeros_like(half_angle)
    root_quat = torch.stack([half_angle.cos(), zeros, half_angle.sin(), zeros], dim=-1)  # (..., T, 4)
    return root_quat, _root_path(features)[2]


def _mask_padding(joints: Tensor, lengths: Tensor | list[int] | None) -> Tensor:
    if lengths is None:
        return joints
    lengths = torch.as_tensor(lengths, device=joints.device)
    frames = torch.arange(joints.shape[-3], device=joints.device)
    valid = frames[None, :] < lengths[:, None]  # (B, T)
    return joints * valid[:, :, None, None].to(joints.dtype)


def features_to_joints(features: Tensor | np.ndarray, lengths: Tensor | list[int] | None = None) -> Tensor:
    """HumanML3D `recover_from_ric`: features (..., T, 263) -> global joints (..., T, 22, 3), differentiable.

    lengths: optional (B,) valid frame counts for a batch (B, T, 263); frames at or after a sample's length
    are zeroed. Recovery is causal in time, so padding never changes the valid frames.
    """
    if isinstance(features, np.ndarray):
        features = torch.as_tensor(features)
    if features.shape[-1] != FEATURE_DIM:
        raise InputError(
            f"features must have {FEATURE_DIM} values per frame, got shape {tuple(features.shape)}"
        )
    return _mask_padding(_joints_on_path(features, *_root_path(features)), lengths)


def _joints_on_path(features: Tensor, cos: Tensor, sin: Tensor, root_pos: Tensor) -> Tensor:
    """Global joints (..., T, 22, 3): the ric offsets turned to the world and put on the root path."""
    ric = features[..., RIC].reshape(features.shape[:-1] + (sk.NUM_JOINTS - 1, 3))  # (..., T, 21, 3)
    x, z = _unturn(cos[..., None], sin[..., None], ric[..., 0], ric[..., 2])  # (..., T, 21) each
    body = torch.stack([x + root_pos[..., None, 0], ric[..., 1], z + root_pos[..., None, 2]], dim=-1)
    return torch.cat([root_pos[..., None, :], body], dim=-2)  # (..., T, 22, 3)


def with_consistent_velocities(features: Tensor) -> Tensor:
    """Features (..., T, 263) whose local-velocity channels are recomputed from the joints they give (frame t:
    joints t -> t+1 in the root's facing frame at t; the last frame keeps its own), e.g. after an edit of the
    channels the kinematics read (root and ric)."""
    cos, sin, root_pos = _root_path(features)
    joints = _joints_on_path(features, cos, sin, root_pos)  # (..., T, 22, 3)
    step = joints[..., 1:, :, :] - joints[..., :-1, :, :]  # (..., T-1, 22, 3)
    # Into the facing frame: the inverse of `_unturn`, i.e. the turn by +2h.
    x, z = _unturn(cos[..., :-1, None], -sin[..., :-1, None], step[..., 0], step[..., 2])
    local = torch.stack([x, step[..., 1], z], dim=-1).flatten(-2)  # (..., T-1, 66)
    edited = torch.cat(
        [features[..., :-1, : LOCAL_VEL.start], local, features[..., :-1, LOCAL_VEL.stop :]], dim=-1
    )
    return torch.cat([edited, features[..., -1:, :]], dim=-2)  # (..., T, 263)


def features_to_joints_fk(features: Tensor | np.ndarray, lengths: Tensor | list[int] | None = None) -> Tensor:
    """HumanML3D `recover_from_rot`: forward kinematics from the 6D rotations with the canonical skeleton.

    features (..., T, 263) -> joints (..., T, 22, 3).
    """
    if isinstance(features, np.ndarray):
        features = torch.as_tensor(features)
    root_quat, root_pos = recover_root(features)
    local = cont6d_to_quat(features[..., ROT6D].reshape(features.shape[:-1] + (sk.NUM_JOINTS - 1, 6)))
    quats = torch.cat([root_quat[..., None, :], local], dim=-2)  # (..., T, 22, 4)
    joints = forward_kinematics(quats, root_pos)
    return _mask_padding(joints, lengths)


@dataclass
class Normalizer:
    """Feature z-normalisation with a per-dimension mean and std (263,), saved with every model."""

    mean: np.ndarray
    std: np.ndarray

    def __post_init__(self) -> None:
        self.mean = np.asarray(self.mean, dtype=np.float32).reshape(-1)
        self.std = np.asarray(self.std, dtype=np.float32).reshape(-1)
        if self.mean.shape != (FEATURE_DIM,) or self.std.shape != (FEATURE_DIM,):
            raise InputError(f"normalizer mean/std must have {FEATURE_DIM} values each")
        if not (np.isfinite(self.mean).all() and np.isfinite(self.std).all()) or (self.std <= 0).any():
            raise InputError("normalizer std must be finite and positive")

    @classmethod
    def fit(cls, features: np.ndarray, *, min_std: float = 1e-3) -> Normalizer:
        """Mean/std of stacked features (N, 263), with the HumanML3D per-group std (each feature group shares
        the average std of its dimensions, as in the dataset's preprocessing)."""
        mean = features.mean(axis=0)
        std = features.std(axis=0)
        for group in (ROOT_ROT_VEL, ROOT_LIN_VEL, ROOT_HEIGHT, RIC, ROT6D, LOCAL_VEL, FOOT_CONTACT):
            std[group] = std[group].mean()
        return cls(mean, np.maximum(std, min_std))

    def with_feature_bias(self, bias: float = 5.0) -> Normalizer:
        """MoMask's tokenizer trick: divide the std of root and contact features by `bias`
        (up-weights them)."""
        std = self.std.copy()
        for group in (ROOT_ROT_VEL, ROOT_LIN_VEL, ROOT_HEIGHT, FOOT_CONTACT):
            std[group] = std[group] / bias
        return Normalizer(self.mean.copy(), std)

    def normalize(self, features: Tensor | np.ndarray):
        if isinstance(features, Tensor):
            return (features - features.new_tensor(self.mean)) / features.new_tensor(self.std)
        return (features - self.mean) / self.std

    def denormalize(self, features: Tensor | np.ndarray):
        if isinstance(features, Tensor):
            return features * features.new_tensor(self.std) + features.new_tensor(self.mean)
        return features * self.std + self.mean

    def save(self, path: str | Path) -> None:
        save_npy(
            path, np.stack([self.mean, self.std])
        )  # atomic: ranks of a multi-process run write it at once

    @classmethod
    def load(cls, path: str | Path) -> Normalizer:
        try:
            stacked = load_npy(path)  # refuses a header declaring more data than the file holds, unread
        except InputError as error:
            raise InputError(f"cannot read normalizer {error}") from None
        if stacked.shape != (2, FEATURE_DIM) or stacked.dtype.kind not in "fiu":
            raise InputError(f"normalizer file {path} must hold a numeric array of shape (2, {FEATURE_DIM})")
        return cls(stacked[0], stacked[1])


def humanml3d_normalizer() -> Normalizer:
    """The real HumanML3D dataset's feature mean/std (row 0 mean, row 1 std), as used by
    MoMask/MaskControl."""
    with resources.as_file(resources.files("maskcontrol") / "assets" / "humanml3d_mean_std.npy") as path:
        return Normalizer.load(path)
