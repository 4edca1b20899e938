"""Motion quality measures shared by the data statistics, the evaluation and the output reports: foot skating
and bone-length deviation.

Inputs are numpy arrays or torch tensors of joints (B, T, 22, 3) in metres, Y up, floor at y = 0, converted to
float64 numpy; `lengths` (B,) gives each motion's real frames (default: all T).
"""

from __future__ import annotations

import numpy as np
import torch

from maskcontrol.errors import InputError
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.filters import moving_average_zero_padded

SKATING_HEIGHT = 0.05  # m: a foot below this height is on the ground
SKATING_SPEED = 0.5  # m/s: a grounded foot moving faster than this (and on average over the window) skates
SKATING_WINDOW = 5  # frames of the moving average of the foot speed

ArrayLike = np.ndarray | torch.Tensor


def as_array(x: ArrayLike | list | tuple, name: str, ndim: int | None = None) -> np.ndarray:
    """Any array-like as float64 numpy (tensors are detached and moved to the CPU)."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().double().numpy()
    a = np.asarray(x, dtype=np.float64)
    if ndim is not None and a.ndim != ndim:
        raise InputError(f"{name} must have {ndim} dimensions, got shape {tuple(a.shape)}")
    return a


def as_bool_array(x: ArrayLike, name: str) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    a = np.asarray(x)
    if a.dtype != np.bool_:
        a = a != 0
    return a


def as_lengths(lengths: ArrayLike | list | None, batch: int, frames: int) -> np.ndarray:
    """(B,) int64 lengths, defaulting to the full T; each must be in [1, T]."""
    if lengths is None:
        return np.full(batch, frames, dtype=np.int64)
    if isinstance(lengths, torch.Tensor):
        lengths = lengths.detach().cpu().numpy()
    out = np.asarray(lengths).astype(np.int64).reshape(-1)
    if out.shape != (batch,):
        raise InputError(f"lengths must hold one value per sample ({batch}), got shape {out.shape}")
    if (out < 1).any() or (out > frames).any():
        raise InputError(f"lengths must be in [1, {frames}], got min {out.min()} max {out.max()}")
    return out


def as_joints(x: ArrayLike, name: str) -> np.ndarray:
    a = as_array(x, name)
    if a.ndim != 4 or a.shape[2:] != (sk.NUM_JOINTS, 3):
        raise InputError(f"{name} must have shape (B, T, {sk.NUM_JOINTS}, 3), got {tuple(a.shape)}")
    return a


def foot_skating_ratios(
    joints: ArrayLike,
    lengths: ArrayLike | list | None = None,
    *,
    fps: float = sk.FPS,
    height: float = SKATING_HEIGHT,
    speed: float = SKATING_SPEED,
    window: int = SKATING_WINDOW,
    trim_to_length: bool = True,
) -> np.ndarray:
    """Per-sample foot skating ratio (B,) of joints (B, T, 22, 3) (GMD `calculate_skating_ratio`).

    For each foot (sk.LEFT_FOOT, sk.RIGHT_FOOT) and frame pair (t, t+1): horizontal speed
    v_t = |Δ(x, z)| * fps (m/s); smoothed speed = the `window`-frame moving average of v, zeros beyond the
    ends (scipy's `uniform_filter1d(v, size=window, mode="constant")`); contact = height y < `height` at both
    t and t+1. The foot skates at t when in contact, v_t > `speed` and the smoothed speed > `speed`. A frame
    pair skates when either foot does.

    trim_to_length=True (ProgMoGen, and our default): each motion is cut to its length L first and the ratio
    is skating pairs / (L - 1). trim_to_length=False (the authors' OmniControl/MaskControl code): the whole
    padded tensor is measured and divided by T - 1 (195 for the 196-frame window), `lengths` ignored.
    """
    x = as_joints(joints, "joints")
    b, t = x.shape[:2]
    if t < 2:
        raise InputError(f"foot skating needs at least 2 frames, got {t}")
    n = as_lengths(lengths, b, t) if trim_to_length else np.full(b, t, dtype=np.int64)
    if (n < 2).any():
        raise InputError("foot skating needs lengths of at least 2 frames")
    feet = x[:, :, list(sk.FEET)]  # (B, T, 2, 3)
    valid = np.arange(t - 1)[None, :] < (n - 1)[:, None]  # (B, T-1) frame pairs inside the length
    vel = np.linalg.norm(feet[:, 1:, :, [0, 2]] - feet[:, :-1, :, [0, 2]], axis=-1) * fps  # (B, T-1, 2)
    vel = np.where(valid[..., None], vel, 0.0)  # zeros past the length == the trimmed filter's zero padding
    vel_avg = moving_average_zero_padded(vel, window, axis=1)
    contact = foot_contact_pairs(x, n, height=height)  # (B, T-1, 2)
    skating = (contact & (vel > speed) & (vel_avg > speed)).any(-1)  # (B, T-1)
    return skating.sum(-1) / (n - 1)


def foot_contact_pairs(
    joints: ArrayLike, lengths: ArrayLike | list | None = None, *, height: float = SKATING_HEIGHT
) -> np.ndarray:
    """(B, T-1, 2) bool: the frame pairs inside each length where the foot joint (sk.FEET order) of joints
    (B, T, 22, 3) is below `height` metres at both frames: the foot-skating metric's contact."""
    x = as_joints(joints, "joints")
    b, t = x.shape[:2]
    n = as_lengths(lengths, b, t)
    valid = np.arange(t - 1)[None, :] < (n - 1)[:, None]  # (B, T-1)
    low = x[:, :, list(sk.FEET), 1] < height  # (B, T, 2)
    return low[:, :-1] & low[:, 1:] & valid[..., None]


def foot_skating_ratio(joints: ArrayLike, lengths: ArrayLike | list | None = None, **options) -> float:
    """Mean over samples of `foot_skating_ratios` (same arguments: the keyword `options` are its fps,
    height, speed, window and trim_to_length)."""
    return float(foot_skating_ratios(joints, lengths, **options).mean())


def bone_length_deviations(joints: ArrayLike, lengths: ArrayLike | list | None = None) -> np.ndarray:
    """Per-sample bone-length deviation (B,) of joints (B, T, 22, 3): the largest standard deviation over a
    motion's frames of any bone's length, metres (0 for a rigid skeleton)."""
    x = as_joints(joints, "joints")
    b, t = x.shape[:2]
    n = as_lengths(lengths, b, t)
    bones = np.linalg.norm(x[:, :, 1:] - x[:, :, list(sk.PARENTS[1:])], axis=-1)  # (B, T, 21)
    return np.array([bones[i, : n[i]].std(0).max() for i in range(b)])


def bone_length_deviation(joints: ArrayLike, lengths: ArrayLike | list | None = None) -> float:
    """Mean over samples of `bone_length_deviations`."""
    return float(bone_length_deviations(joints, lengths).mean())
