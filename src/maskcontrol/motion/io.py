"""Loading, saving and converting motion files: `.npy` joints (T, 22, 3) or features (T, 263), and `.bvh`.

`convert_motion` is what `maskcontrol convert IN --to {joints,features,bvh} -o OUT [--fps F]` calls.

Conventions: joints in metres, Y up, at 20 fps (HumanML3D). A `.npy` file holding an array of shape (T, 22, 3)
is joints, one of shape (T, 263) is features (raw, not normalised); a leading batch axis of size 1 is
accepted. A `.npy` input is taken to be at 20 fps unless told otherwise; a `.bvh` file states its own frame
rate and is resampled to 20 fps on reading. Every file is written atomically (a temporary file in the same
folder, then renamed), so a failed save never leaves a partial file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from maskcontrol.errors import InputError
from maskcontrol.files import load_npy, save_npy
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.bvh import read_bvh, resample_joints, write_bvh
from maskcontrol.motion.feature_layout import FEATURE_DIM
from maskcontrol.motion.features import features_to_joints, joints_to_features

MotionKind = Literal["joints", "features", "bvh"]
TARGETS: tuple[str, ...] = ("joints", "features", "bvh")
_SUFFIX = {"joints": ".npy", "features": ".npy", "bvh": ".bvh"}


@dataclass(frozen=True)
class LoadedMotion:
    """A motion read from a file.

    joints: (T, 22, 3) float32 metres, Y up, 20 fps.
    features: HumanML3D features float32: (T, 263) as read when the input was features, else (T-1, 263)
        computed from the joints with `joints_to_features` (which retargets to the canonical skeleton and
        moves the clip to the canonical start pose).
    kind: what the file held: "joints", "features" or "bvh".
    """

    joints: np.ndarray
    features: np.ndarray
    kind: MotionKind

    @property
    def num_frames(self) -> int:
        return int(self.joints.shape[0])


def _check_finite_numeric(array: np.ndarray, source: str) -> None:
    if array.dtype.kind not in "fiu":
        raise InputError(f"{source}: expected a numeric array, got dtype {array.dtype}")
    if not np.isfinite(array).all():
        raise InputError(f"{source}: contains NaN or infinite values")


def _classify(array: np.ndarray, source: str) -> tuple[Literal["joints", "features"], np.ndarray]:
    shape = tuple(array.shape)
    if array.ndim == 4 and shape[0] == 1 and shape[2:] == (sk.NUM_JOINTS, 3):
        array = array[0]
    elif array.ndim == 3 and shape[0] == 1 and shape[2] == FEATURE_DIM:
        array = array[0]
    if array.ndim == 3 and array.shape[1:] == (sk.NUM_JOINTS, 3):
        kind: Literal["joints", "features"] = "joints"
    elif array.ndim == 2 and array.shape[1] == FEATURE_DIM:
        kind = "features"
    else:
        raise InputError(
            f"{source}: expected joints of shape (T, {sk.NUM_JOINTS}, 3) "
            f"or features of shape (T, {FEATURE_DIM}), "
            f"got {shape}"
        )
    if array.shape[0] < 2:
        raise InputError(f"{source}: a motion needs at least 2 frames, got {array.shape[0]}")
    _check_finite_numeric(array, source)
    return kind, array


def _check_range(joints: np.ndarray, source: str) -> np.ndarray:
    """Joints finite and within +-sk.MAX_COORDINATE metres (larger is a unit mistake, and overflows
    float32)."""
    if not np.isfinite(joints).all():
        raise InputError(f"{source}: the joint positions contain NaN or infinite values")
    if joints.size and np.abs(joints).max() > sk.MAX_COORDINATE:
        raise InputError(
            f"{source}: joint positions must be within +-{sk.MAX_COORDINATE:g} m (metres, Y up), "
            f"got {np.abs(joints).max():.3g}"
        )
    return joints


def _features_of(joints: np.ndarray) -> np.ndarray:
    features, _ = joints_to_features(joints)
    return features


def load_motion(path: str | Path, *, fps: float | None = None) -> LoadedMotion:
    """Load a motion from `.npy` (joints or features, told apart by shape) or `.bvh`.

    Args:
        path: the file.
        fps: frame rate of a `.npy` input (20 when None); other rates are resampled to 20 fps by linear
            interpolation of the joint positions (features are then recomputed from the resampled joints). Not
            accepted for `.bvh`, whose frame rate is read from its `Frame Time`.

    Raises InputError (one line) for a missing file, an unknown suffix, a wrong shape, NaN/inf, an empty,
    truncated or pickled `.npy`, a malformed BVH, or fewer than 2 frames.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".npy", ".bvh"):
        raise InputError(f"{path}: unknown motion file type {path.suffix or '(none)'!r}; use .npy or .bvh")
    if not path.exists():
        raise InputError(f"no such file: {path}")
    if not path.is_file():
        raise InputError(f"not a file: {path}")
    if fps is not None and (not np.isfinite(fps) or fps <= 0):
        raise InputError(f"fps must be a positive number, got {fps}")
    if suffix == ".bvh":
        if fps is not None:
            raise InputError(f"{path}: fps applies to .npy inputs only; a .bvh file gives its own Frame Time")
        joints = _check_range(read_bvh(path), str(path)).astype(np.float32)
        return LoadedMotion(joints, _features_of(joints), "bvh")
    kind, array = _classify(load_npy(path), str(path))
    array = array.astype(np.float64)
    resample = fps is not None and abs(fps - sk.FPS) > 1e-9
    if kind == "features":
        joints = features_to_joints(torch.as_tensor(array)).numpy()
        joints = _check_range(joints, f"{path} (joints of the features)")
        if not resample:
            return LoadedMotion(joints.astype(np.float32), array.astype(np.float32), "features")
    else:
        joints = _check_range(array, str(path))
    if resample:
        joints = resample_joints(joints, float(fps), sk.FPS)
        if joints.shape[0] < 2:
            raise InputError(f"{path}: the clip is shorter than 2 frames at {sk.FPS} fps")
    joints = joints.astype(np.float32)
    return LoadedMotion(joints, _features_of(joints), kind)


def _check_target(path: Path, to: str) -> None:
    if to not in TARGETS:
        raise InputError(f"unknown output format {to!r}; choose one of {', '.join(TARGETS)}")
    if path.suffix.lower() != _SUFFIX[to]:
        raise InputError(f"{path}: a {to} file must end in {_SUFFIX[to]}")


def save_motion(
    path: str | Path,
    joints: np.ndarray,
    to: Literal["joints", "features", "bvh"] = "joints",
    fps: float = sk.FPS,
) -> None:
    """Save joints (T, 22, 3) in metres, Y up, given at `fps`, atomically.

    to="joints": `.npy` (T', 22, 3) float32 at 20 fps; to="features": `.npy` HumanML3D features (T'-1, 263)
    float32 at 20 fps (the joints are resampled to 20 fps first when `fps` differs); to="bvh": a `.bvh` file
    at `fps` itself (BVH states its frame rate, so nothing is resampled).
    """
    path = Path(path)
    _check_target(path, to)
    array = np.asarray(joints)
    if array.ndim != 3 or array.shape[1:] != (sk.NUM_JOINTS, 3):
        raise InputError(f"joints must have shape (T, {sk.NUM_JOINTS}, 3), got {tuple(array.shape)}")
    if array.shape[0] < 2:
        raise InputError(f"a motion needs at least 2 frames, got {array.shape[0]}")
    _check_finite_numeric(array, "joints")
    if not np.isfinite(fps) or fps <= 0:
        raise InputError(f"fps must be a positive number, got {fps}")
    if to == "bvh":
        write_bvh(path, array, fps)
        return
    array = resample_joints(array.astype(np.float64), fps, sk.FPS)
    if array.shape[0] < 2:
        raise InputError(f"the clip is shorter than 2 frames at {sk.FPS} fps")
    data = array.astype(np.float32) if to == "joints" else _features_of(array)
    save_npy(path, data)


def convert_motion(
    in_path: str | Path,
    to: Literal["joints", "features", "bvh"],
    out_path: str | Path,
    fps: float | None = None,
) -> Path:
    """Convert a motion file (`maskcontrol convert IN --to {joints,features,bvh} -o OUT [--fps F]`).

    Args:
        in_path: `.npy` joints / features or `.bvh`.
        to: output format: "joints" (.npy), "features" (.npy) or "bvh" (.bvh).
        out_path: output file, written atomically.
        fps: frame rate of a `.npy` input (20 when None); it is resampled to 20 fps. A `.bvh` input gives its
            own frame rate, so fps is refused there.

    Features that are converted to features without resampling are copied unchanged (features -> joints ->
    features is not the identity: it re-canonicalises); likewise joints -> joints. Returns the output path.
    """
    out = Path(out_path)
    _check_target(out, to)
    motion = load_motion(in_path, fps=fps)
    if to == "features":
        save_npy(out, motion.features)
    else:
        save_motion(out, motion.joints, to)
    return out
