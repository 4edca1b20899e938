"""Spatial control signals: (frame, joint, xyz) targets in the HumanML3D world frame, their
files and validation.

World frame: metres, Y up, floor at y = 0; the motion starts with the pelvis above the origin facing +Z.

File formats
  .json  {"length": 120, "targets": [{"joint": "right_wrist", "frame": 60, "position": [x, y, z],
          "weight": 1.0}, ...]}          joint by name or id; weight optional (default 1)
         A target may give "frames": [a, b, ...] with "positions": [[x,y,z], ...] for a path of one joint.
  .npy   float array (T, 22, 3), NaN where a joint is free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from maskcontrol.errors import InputError
from maskcontrol.files import load_npy, read_json
from maskcontrol.motion import skeleton as sk

MAX_SPEC_BYTES = 20 * 1024 * 1024  # refuse larger control files
# Targets a person of the canonical size cannot reach (scaled with the rig): higher than a raised hand, below
# the floor, faster than a sprinting pelvis (the 100 m record peaks near 12.4 m/s) or a striking hand or foot.
MAX_TARGET_HEIGHT = 3.0  # metres
MAX_DEPTH_BELOW_FLOOR = 0.05  # metres
MAX_PELVIS_SPEED = 12.0  # m/s between two targets of the pelvis
MAX_JOINT_SPEED = 20.0  # m/s between two targets of any other joint
CENTIMETRE_HINT = 30.0  # metres: a target this high is a centimetre value read as metres
REACH_SLACK = 0.02  # metres of tolerance on the skeleton's reach between two joints


@dataclass
class ControlSignal:
    """Dense control of one motion: targets (T, 22, 3) metres, mask (T, 22) bool, weights (T, 22) float."""

    targets: np.ndarray
    mask: np.ndarray
    weights: np.ndarray

    def __post_init__(self) -> None:
        self.targets = np.asarray(self.targets, dtype=np.float32)
        self.mask = np.asarray(self.mask, dtype=bool)
        self.weights = np.asarray(self.weights, dtype=np.float32)
        if self.targets.ndim != 3 or self.targets.shape[1:] != (sk.NUM_JOINTS, 3):
            raise InputError(f"control targets must have shape (T, 22, 3), got {self.targets.shape}")
        if self.mask.shape != self.targets.shape[:2] or self.weights.shape != self.targets.shape[:2]:
            raise InputError("control mask and weights must have shape (T, 22)")
        self.targets = np.where(self.mask[..., None], self.targets, 0.0).astype(np.float32)
        if not np.isfinite(self.targets).all():
            raise InputError("control targets contain NaN or infinite values")

    @property
    def length(self) -> int:
        return int(self.targets.shape[0])

    @property
    def num_targets(self) -> int:
        return int(self.mask.sum())

    def controlled_joints(self) -> list[int]:
        return [int(j) for j in np.flatnonzero(self.mask.any(axis=0))]

    def as_dense(self, length: int | None = None) -> np.ndarray:
        """Targets (length, 22, 3) with NaN where free, cropped or NaN-padded to `length`."""
        dense = np.where(self.mask[..., None], self.targets, np.nan).astype(np.float32)
        if length is None or length == self.length:
            return dense
        out = np.full((length, sk.NUM_JOINTS, 3), np.nan, dtype=np.float32)
        out[: min(length, self.length)] = dense[:length]
        return out

    def padded(self, frames: int) -> ControlSignal:
        """The same control over `frames` >= length frames (extra frames free)."""
        if frames < self.length:
            raise InputError(f"cannot pad a {self.length}-frame control to {frames} frames")
        pad = frames - self.length
        return ControlSignal(
            np.pad(self.targets, ((0, pad), (0, 0), (0, 0))),
            np.pad(self.mask, ((0, pad), (0, 0))),
            np.pad(self.weights, ((0, pad), (0, 0))),
        )

    @classmethod
    def empty(cls, length: int) -> ControlSignal:
        shape = (length, sk.NUM_JOINTS)
        return cls(np.zeros(shape + (3,)), np.zeros(shape, bool), np.zeros(shape))

    @classmethod
    def from_dense(cls, dense: np.ndarray, weights: np.ndarray | None = None) -> ControlSignal:
        """From targets (T, 22, 3) with NaN where free (a joint is controlled when all 3 values are
        finite)."""
        dense = np.asarray(dense, dtype=np.float64)
        if dense.ndim != 3 or dense.shape[1:] != (sk.NUM_JOINTS, 3):
            raise InputError(f"control array must have shape (T, 22, 3), got {dense.shape}")
        if np.isinf(dense).any():
            raise InputError("control array contains infinite values (use NaN for free joints)")
        partial = np.isnan(dense).any(-1) & ~np.isnan(dense).all(-1)
        if partial.any():
            frame, joint = np.argwhere(partial)[0]
            raise InputError(f"control target at frame {frame}, joint {sk.JOINT_NAMES[joint]} is partly NaN")
        mask = np.isfinite(dense).all(-1)
        if (np.abs(np.nan_to_num(dense)) > sk.MAX_COORDINATE).any():
            raise InputError(f"control targets must be within +-{sk.MAX_COORDINATE:g} m")
        w = mask.astype(np.float32) if weights is None else np.where(mask, weights, 0.0)
        return cls(np.nan_to_num(dense, nan=0.0), mask, w)


def _number(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{what} must be a number, got {value!r}"[:200])
    try:
        number = float(value)
    except OverflowError:  # an integer beyond the float range
        raise InputError(f"{what} must be finite, got a number too large") from None
    if not math.isfinite(number):
        raise InputError(f"{what} must be finite, got {value!r}")
    return number


def _position(value, what: str) -> list[float]:
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise InputError(f"{what} must be a list of 3 numbers [x, y, z]")
    xyz = [_number(v, what) for v in value]
    if max(abs(v) for v in xyz) > sk.MAX_COORDINATE:
        raise InputError(f"{what} must be within +-{sk.MAX_COORDINATE:g} m (positions are in metres)")
    return xyz


def _frame(value, length: int, what: str) -> int:
    if not sk.is_whole_number(value):
        raise InputError(f"{what} must be an integer frame index, got {value!r}"[:200])
    frame = int(value)
    if not 0 <= frame < length:
        raise InputError(f"{what} {sk.short_number(frame)} is outside the motion (0..{length - 1})")
    return frame


def control_from_spec(
    spec: dict, *, length: int | None = None, max_frames: int = sk.MAX_FRAMES
) -> ControlSignal:
    """Build a ControlSignal from a parsed JSON spec (see the module docstring)."""
    if not isinstance(spec, dict):
        raise InputError("a control spec must be a JSON object with 'length' and 'targets'")
    unknown = set(spec) - {"length", "targets", "text", "description"}
    if unknown:
        raise InputError(f"unknown control spec field(s): {', '.join(sorted(map(repr, unknown)))}"[:200])
    if length is None:
        if "length" not in spec:
            raise InputError("control spec needs a 'length' (frames) or a --length")
        length = spec["length"]
    length = sk.validate_length(length, max_frames=max_frames)
    targets = spec.get("targets")
    if not isinstance(targets, list):
        raise InputError("control spec 'targets' must be a list")
    dense, weights = parse_targets(targets, length)
    signal = ControlSignal.from_dense(dense, weights)
    return signal


def parse_targets(
    targets: list, length: int, *, allow_zero_weight: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """The "targets" list of a control spec (see the module docstring) as dense float64 arrays: positions
    (length, 22, 3), NaN where a joint is free, and weights (length, 22), 0 where free; frames must lie in
    0..length-1 and a later target of the same (frame, joint) wins. Weights must be positive, or >= 0 with
    `allow_zero_weight` (the `joint_targets` objective keeps a zero-weight target in its spec)."""
    dense = np.full((length, sk.NUM_JOINTS, 3), np.nan)
    weights = np.zeros((length, sk.NUM_JOINTS))
    for i, target in enumerate(targets):
        where = f"targets[{i}]"
        if not isinstance(target, dict):
            raise InputError(f"{where} must be an object with joint, frame and position")
        extra = set(target) - {"joint", "frame", "position", "frames", "positions", "weight"}
        if extra:
            raise InputError(f"{where} has unknown field(s): {', '.join(sorted(map(repr, extra)))}"[:200])
        if "joint" not in target:
            raise InputError(f"{where} needs a 'joint'")
        try:
            joint = sk.joint_id(target["joint"])
        except ValueError as error:
            raise InputError(f"{where}: {error}") from None
        weight = _number(target.get("weight", 1.0), f"{where}.weight")
        if weight < 0 or (weight == 0 and not allow_zero_weight):
            raise InputError(f"{where}.weight must be {'>= 0' if allow_zero_weight else 'positive'}")
        if "frames" in target or "positions" in target:
            frames, positions = target.get("frames"), target.get("positions")
            if (
                not isinstance(frames, list)
                or not isinstance(positions, list)
                or len(frames) != len(positions)
            ):
                raise InputError(f"{where}: 'frames' and 'positions' must be lists of the same length")
            pairs = zip(frames, positions, strict=True)
        else:
            if "frame" not in target or "position" not in target:
                raise InputError(f"{where} needs 'frame' and 'position'")
            pairs = [(target["frame"], target["position"])]
        for frame_value, position_value in pairs:
            frame = _frame(frame_value, length, f"{where}.frame")
            dense[frame, joint] = _position(position_value, f"{where}.position")
            weights[frame, joint] = weight
    return dense, weights


def load_control(
    path: str | Path, *, length: int | None = None, max_frames: int = sk.MAX_FRAMES
) -> ControlSignal:
    """Read a control file (.json spec or .npy (T, 22, 3) with NaN where free) and validate it."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"control file not found: {path}")
    if path.stat().st_size > MAX_SPEC_BYTES:
        raise InputError(f"control file {path} is larger than {MAX_SPEC_BYTES // (1024 * 1024)} MB")
    suffix = path.suffix.lower()
    if suffix == ".json":
        spec = read_json(path, "control file", max_bytes=MAX_SPEC_BYTES)
        signal = control_from_spec(spec, length=length, max_frames=max_frames)
    elif suffix == ".npy":
        try:
            dense = load_npy(path)  # a header that declares more data than the file holds is refused unread
        except InputError as error:
            raise InputError(f"cannot read control array {error}") from None
        if not np.issubdtype(dense.dtype, np.number):
            raise InputError(f"control array {path} must hold numbers, got dtype {dense.dtype}")
        signal = ControlSignal.from_dense(dense)
        sk.validate_length(signal.length if length is None else length, max_frames=max_frames)
        if length is not None:
            signal = ControlSignal.from_dense(signal.as_dense(length))
    else:
        raise InputError(f"control file must be .json or .npy, got {path.name}")
    if signal.num_targets == 0:
        raise InputError(f"control file {path} has no targets")
    return signal


def control_to_spec(signal: ControlSignal) -> dict:
    """The JSON spec of a signal (inverse of `control_from_spec`)."""
    targets = []
    for frame, joint in np.argwhere(signal.mask):
        entry = {
            "joint": sk.JOINT_NAMES[joint],
            "frame": int(frame),
            "position": [round(float(v), 6) for v in signal.targets[frame, joint]],
        }
        if signal.weights[frame, joint] != 1.0:
            entry["weight"] = float(signal.weights[frame, joint])
        targets.append(entry)
    return {"length": signal.length, "targets": targets}


def stack_controls(
    signals: list[ControlSignal], frames: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Batch tensors: targets (B, frames, 22, 3), mask (B, frames, 22) bool, weights (B, frames, 22)."""
    padded = [s.padded(frames) for s in signals]
    targets = torch.as_tensor(np.stack([s.targets for s in padded]))
    mask = torch.as_tensor(np.stack([s.mask for s in padded]))
    weights = torch.as_tensor(np.stack([s.weights for s in padded]))
    return targets, mask, weights


def _tree_distances(bone_lengths: np.ndarray) -> np.ndarray:
    """(22, 22) length of the bone path between every two joints of the skeleton tree (its longest reach)."""
    depth = [0] * sk.NUM_JOINTS
    for joint in range(1, sk.NUM_JOINTS):
        depth[joint] = depth[sk.PARENTS[joint]] + 1
    to_root = np.zeros(sk.NUM_JOINTS)
    for joint in range(1, sk.NUM_JOINTS):
        to_root[joint] = to_root[sk.PARENTS[joint]] + bone_lengths[joint]
    out = np.zeros((sk.NUM_JOINTS, sk.NUM_JOINTS))
    for a in range(sk.NUM_JOINTS):
        for b in range(sk.NUM_JOINTS):
            x, y = a, b
            while x != y:  # climb to the lowest common ancestor
                if depth[x] >= depth[y]:
                    x = sk.PARENTS[x]
                else:
                    y = sk.PARENTS[y]
            out[a, b] = to_root[a] + to_root[b] - 2 * to_root[x]
    return out


def check_reachable(signal: ControlSignal, rig) -> None:
    """InputError, saying why and what to fix, for targets no person on `rig` (a `motion.rig.Rig`) can reach:
    heights above a raised hand (or that look like centimetres), below the floor, two joints at one frame
    farther apart than the skeleton reaches, or a joint moving between its targets faster than people do."""
    scale = rig.scale
    frames, joints = np.nonzero(signal.mask)
    if len(frames) == 0:
        return
    positions = signal.targets[frames, joints]  # (M, 3)
    highest = int(np.argmax(positions[:, 1]))
    height = float(positions[highest, 1])
    where = f"{sk.JOINT_NAMES[joints[highest]]} at frame {frames[highest]}"
    if height > CENTIMETRE_HINT * scale:
        raise InputError(
            f"control target of {where} is {height:.4g} m high: positions look like centimetres; "
            "control files are in metres (divide by 100)"
        )
    if height > MAX_TARGET_HEIGHT * scale:
        raise InputError(
            f"control target of {where} is {height:.3g} m high, out of a person's reach "
            f"(at most {MAX_TARGET_HEIGHT * scale:.3g} m); lower it"
        )
    lowest = int(np.argmin(positions[:, 1]))
    if positions[lowest, 1] < -MAX_DEPTH_BELOW_FLOOR * scale:
        raise InputError(
            f"control target of {sk.JOINT_NAMES[joints[lowest]]} at frame {frames[lowest]} is "
            f"{-positions[lowest, 1]:.3g} m below the floor (y = 0); raise it"
        )
    reach = _tree_distances(rig.bone_lengths) + REACH_SLACK * scale
    for frame in np.unique(frames):
        ids = np.flatnonzero(signal.mask[frame])
        if len(ids) < 2:
            continue
        points = signal.targets[frame, ids]  # (K, 3)
        apart = np.linalg.norm(points[:, None] - points[None], axis=-1) - reach[np.ix_(ids, ids)]  # (K, K)
        a, b = np.unravel_index(int(np.argmax(apart)), apart.shape)
        if apart[a, b] > 0:
            distance = float(np.linalg.norm(points[a] - points[b]))
            raise InputError(
                f"control targets of {sk.JOINT_NAMES[ids[a]]} and {sk.JOINT_NAMES[ids[b]]} "
                f"at frame {frame} are {distance:.3g} m apart; the skeleton reaches at most "
                f"{reach[ids[a], ids[b]]:.3g} m between them"
            )
    for joint in np.unique(joints):
        controlled = np.flatnonzero(signal.mask[:, joint])
        if len(controlled) < 2:
            continue
        steps = np.linalg.norm(np.diff(signal.targets[controlled, joint], axis=0), axis=-1)  # (K-1,)
        speeds = steps / (np.diff(controlled) / sk.FPS)
        limit = (MAX_PELVIS_SPEED if joint == sk.PELVIS else MAX_JOINT_SPEED) * scale
        fastest = int(np.argmax(speeds))
        if speeds[fastest] > limit:
            raise InputError(
                f"control targets of {sk.JOINT_NAMES[joint]} move {steps[fastest]:.3g} m from frame "
                f"{controlled[fastest]} to {controlled[fastest + 1]}, {speeds[fastest]:.3g} m/s "
                f"(people reach about {limit:.3g} m/s); space the targets out in time"
            )
