"""The synthesizer's rig: units, the canonical HumanML3D skeleton in a natural rest posture, and kinematics.

Holds the frame rate and gravity, the rest bone offsets and limb lengths, the foot geometry (ankle and toe
heights, toe and heel points), rotations about the body axes, heading directions, two-bone IK and the pose
of a hanging arm. Everything is numpy, vectorised over frames.

Conventions: metres, Y up, the body faces +Z at heading 0 and its left is +X; heading (yaw) grows about +Y,
so a positive turn is a turn to the left (counter-clockwise seen from above). `side` is +1 for left, -1 for
right.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from maskcontrol.motion import skeleton as sk

FPS = sk.FPS
DT = 1.0 / FPS
GRAVITY = 9.81
LEFT, RIGHT = 0, 1
SIDES = (1.0, -1.0)  # lateral sign of the left / right limb (+X is the body's left)


def _unit(vector: Sequence[float]) -> np.ndarray:
    array = np.asarray(vector, dtype=np.float64)
    return array / np.linalg.norm(array)


# Rest directions (body frame: x left, y up, z forward) of the bones whose pose comes from rotations; legs and
# arms are placed by IK and only need their lengths. Close to the mean posture of real HumanML3D clips
# (S-shaped spine, head forward of the neck, collars rising to the shoulders).
_REST_DIRECTIONS: dict[int, np.ndarray] = {
    sk.LEFT_HIP: _unit([0.56, -0.82, 0.05]),
    sk.RIGHT_HIP: _unit([-0.56, -0.82, 0.05]),
    sk.SPINE1: _unit([0.0, 0.95, -0.30]),
    sk.SPINE2: _unit([0.0, 0.94, 0.30]),
    sk.SPINE3: _unit([0.0, 0.98, 0.18]),
    sk.NECK: _unit([0.0, 0.985, 0.12]),
    sk.HEAD: _unit([0.0, 0.62, 0.78]),
    sk.LEFT_COLLAR: _unit([0.52, 0.83, 0.12]),
    sk.RIGHT_COLLAR: _unit([-0.52, 0.83, 0.12]),
    sk.LEFT_SHOULDER: _unit([0.985, -0.05, -0.12]),
    sk.RIGHT_SHOULDER: _unit([-0.985, -0.05, -0.12]),
}
REST_OFFSETS = np.zeros((sk.NUM_JOINTS, 3))  # (22, 3) offset of each joint from its parent at rest
for _joint, _direction in _REST_DIRECTIONS.items():
    REST_OFFSETS[_joint] = _direction * sk.BONE_LENGTHS[_joint]

THIGH = (float(sk.BONE_LENGTHS[sk.LEFT_KNEE]), float(sk.BONE_LENGTHS[sk.RIGHT_KNEE]))
SHIN = (float(sk.BONE_LENGTHS[sk.LEFT_ANKLE]), float(sk.BONE_LENGTHS[sk.RIGHT_ANKLE]))
UPPER_ARM = (float(sk.BONE_LENGTHS[sk.LEFT_ELBOW]), float(sk.BONE_LENGTHS[sk.RIGHT_ELBOW]))
FOREARM = (float(sk.BONE_LENGTHS[sk.LEFT_WRIST]), float(sk.BONE_LENGTHS[sk.RIGHT_WRIST]))
LEG_REACH = tuple(0.998 * (THIGH[i] + SHIN[i]) for i in (LEFT, RIGHT))
ARM_REACH = tuple(0.995 * (UPPER_ARM[i] + FOREARM[i]) for i in (LEFT, RIGHT))

ANKLE_HEIGHT = 0.085  # ankle joint above the floor when the foot is flat
TOE_HEIGHT = 0.025  # HumanML3D 'foot' joint (ball of the foot) above the floor when flat


def _foot_points(foot: int) -> tuple[np.ndarray, np.ndarray]:
    """Toe and heel (3,) in the foot frame (origin at the ankle, z along the foot)."""
    length = float(sk.BONE_LENGTHS[(sk.LEFT_FOOT, sk.RIGHT_FOOT)[foot]])
    drop = ANKLE_HEIGHT - TOE_HEIGHT
    toe = np.array([0.0, -drop, math.sqrt(length**2 - drop**2)])
    heel = np.array([0.0, -(ANKLE_HEIGHT - 0.01), -0.045])
    return toe, heel


FOOT_TOE = (_foot_points(LEFT)[0], _foot_points(RIGHT)[0])
FOOT_HEEL = (_foot_points(LEFT)[1], _foot_points(RIGHT)[1])


def jump_flight(rise: float) -> tuple[float, float]:
    """Take-off speed (m/s) and time in the air (s) of a ballistic jump that rises `rise` metres."""
    takeoff_speed = math.sqrt(2.0 * GRAVITY * rise)
    return takeoff_speed, 2.0 * takeoff_speed / GRAVITY


# ------------------------------------------------------------------------------------------------------------
# Rotations and headings


def _axis_rotation(angle: np.ndarray, i: int, j: int) -> np.ndarray:
    """Rotation (..., 3, 3) by angle in the plane of axes i -> j (axis i turns toward axis j)."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(angle.shape + (3, 3))
    k = 3 - i - j
    out[..., k, k] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., j, i] = s
    out[..., i, j] = -s
    return out


def rot_x(angle: np.ndarray) -> np.ndarray:
    """(...) -> (..., 3, 3); positive tips +Y toward +Z (bend forward) and +Z toward -Y (pitch down)."""
    return _axis_rotation(angle, 1, 2)


def rot_y(angle: np.ndarray) -> np.ndarray:
    """(...) -> (..., 3, 3); positive turns +Z toward +X (a turn to the left)."""
    return _axis_rotation(angle, 2, 0)


def rot_z(angle: np.ndarray) -> np.ndarray:
    """(...) -> (..., 3, 3); positive tips +Y toward -X (lean to the right)."""
    return _axis_rotation(angle, 0, 1)


def joint_rotation(pitch: np.ndarray, side: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Joint rotation from forward bend (pitch), lean to the left (side) and turn to the left (twist)."""
    return rot_y(twist) @ rot_x(pitch) @ rot_z(-side)


def rotate(rotation: np.ndarray, vector: np.ndarray) -> np.ndarray:
    """(T, 3, 3) x (T, 3) or (3,) -> (T, 3)."""
    if vector.ndim == 1:
        return rotation @ vector
    return np.einsum("tij,tj->ti", rotation, vector)


def rotate_foot(yaw: np.ndarray | float, pitch: np.ndarray, vector: np.ndarray) -> np.ndarray:
    """Ry(yaw) Rx(pitch) applied to foot-frame vectors (3,) or (n, 3), for yaw and pitch (n,) -> (n, 3)."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    vx, vy, vz = vector[..., 0], vector[..., 1], vector[..., 2]
    along = sp * vy + cp * vz
    out = np.empty(np.broadcast_shapes(np.shape(pitch), np.shape(vx)) + (3,))
    out[..., 0] = cy * vx + sy * along
    out[..., 1] = cp * vy - sp * vz
    out[..., 2] = -sy * vx + cy * along
    return out


def heading_forward(heading: np.ndarray) -> np.ndarray:
    """Horizontal forward direction (..., 2) as (x, z) of headings (...)."""
    return np.stack([np.sin(heading), np.cos(heading)], -1)


def heading_left(heading: np.ndarray) -> np.ndarray:
    """Horizontal left direction (..., 2) as (x, z) of headings (...)."""
    return np.stack([np.cos(heading), -np.sin(heading)], -1)


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Angles wrapped into [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


# ------------------------------------------------------------------------------------------------------------
# Limbs


def two_bone_ik(
    base: np.ndarray, target: np.ndarray, pole: np.ndarray, upper: float, lower: float
) -> tuple[np.ndarray, np.ndarray]:
    """Analytic two-bone IK: middle joint (T, 3) and end joint (T, 3) for a chain from base toward target.

    The middle joint bends toward `pole` (a direction, (T, 3)); an unreachable target is approached along the
    base->target line as far as the chain reaches.
    """
    delta = target - base
    distance = np.linalg.norm(delta, axis=-1, keepdims=True)  # (T, 1)
    direction = delta / np.maximum(distance, 1e-9)
    reach = np.clip(distance, abs(upper - lower) + 1e-3, (upper + lower) * 0.9999)
    end = base + direction * reach
    cos_a = np.clip((upper**2 + reach**2 - lower**2) / (2.0 * upper * reach), -1.0, 1.0)
    sin_a = np.sqrt(1.0 - cos_a**2)
    bend = pole - np.sum(pole * direction, -1, keepdims=True) * direction
    bend_norm = np.linalg.norm(bend, axis=-1, keepdims=True)
    fallback = np.cross(direction, np.array([1.0, 0.0, 0.0]))
    bend = np.where(bend_norm > 1e-6, bend / np.maximum(bend_norm, 1e-12), fallback)
    middle = base + upper * (cos_a * direction + sin_a * bend)
    return middle, end


def hanging_arm_pose(
    swing: np.ndarray | float, abduct: float, elbow: np.ndarray | float, arm: int
) -> tuple[np.ndarray, np.ndarray]:
    """Wrist offset from the shoulder and elbow pole of an arm hanging with a forward swing angle and elbow
    bend: (3,) each for a scalar swing, (n, 3) each for swings (n,)."""
    swing = np.asarray(swing, dtype=np.float64)
    elbow = np.broadcast_to(np.asarray(elbow, dtype=np.float64), swing.shape)
    side = SIDES[arm]
    down = np.array([0.0, -1.0, 0.0])
    # A hanging arm swings forward under a negative x rotation (+x rotation tips -y toward -z).
    upper_dir = rotate(rot_x(np.atleast_1d(-swing)) @ rot_z(np.array(-side * abduct)), down)
    fore_dir = rotate(rot_x(np.atleast_1d(-(swing + elbow))) @ rot_z(np.array(-side * abduct * 0.6)), down)
    wrist = UPPER_ARM[arm] * upper_dir + FOREARM[arm] * fore_dir
    pole = upper_dir - fore_dir + np.array([side * 0.15, 0.0, -0.05])
    if swing.ndim == 0:
        return wrist[0], pole[0]
    return wrist, pole
