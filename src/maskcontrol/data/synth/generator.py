"""Procedural text-motion data: kinematic motion synthesis on the canonical HumanML3D skeleton.

The project cannot ship HumanML3D, so this module writes its own dataset in the exact HumanML3D layout. A clip
is a *program*: 1-4 segments in sequence (walk, turn, jump, wave, ...; legs and arms may do different things),
sampled from a per-clip seeded generator together with a body *style* (height, step length, cadence, arm
swing, posture).

How a program becomes joints (vectorised over frames; loops run over segments, steps and joints only):
  1. every segment writes per-frame channels (support-path velocity and turn rate, pelvis height and offset,
     torso and head angles, hand targets, gait parameters); the channels are cross-faded at segment
     boundaries (`_blend_parts`) and the path velocities low-pass and rate limited, so poses and root
     velocity never jump;
  2. the support path (root xz and heading) is integrated from the velocities;
  3. a footstep planner walks through time: during gait it places each foot under the hip along the path,
     after gait it closes the stance, and scripted segments (kicks, jumps, hops) insert their own foot events.
     Every foot is either planted (fixed on the floor, rolling over heel or toe) or in a swing between two
     plants, so planted feet never slide;
  4. the pelvis is lowered wherever a leg could not reach its planted foot, so legs never over-stretch;
  5. forward kinematics over PARENTS (the arms follow the spine) builds pelvis, spine, head, collars and
     shoulders; analytic two-bone IK solves hip-knee-ankle (knees bend forward, toward the foot) and
     shoulder-elbow-wrist (to hand targets); the toe (HumanML3D 'foot' joint) is rigid with the ankle;
  6. `features.joints_to_features` turns the joints into the 263-d features, and the saved joints are
     `features_to_joints` of the saved features.

Conventions: metres, Y up, the body faces +Z at heading 0 and its left is +X; heading (yaw) grows about +Y, so
a positive turn is a turn to the left (counter-clockwise seen from above). `side` is +1 for left, -1 for right.
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.ndimage import distance_transform_edt, gaussian_filter1d, uniform_filter1d

from maskcontrol.motion import skeleton as sk
from maskcontrol.data.synth.captions import CaptionLine, describe
from maskcontrol.errors import InputError
from maskcontrol.motion.quality import foot_skating_ratio

GENERATOR_VERSION = "1.1"
FPS = sk.FPS
DT = 1.0 / FPS
GRAVITY = 9.81
LEFT, RIGHT = 0, 1
SIDES = (1.0, -1.0)  # lateral sign of the left / right limb (+X is the body's left)

# ------------------------------------------------------------------------------------------------------------
# The rig: canonical bone lengths with a natural rest posture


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
REST_OFFSETS = np.zeros((sk.NUM_JOINTS, 3))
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
    """Toe and heel in the foot frame (origin at the ankle, z along the foot)."""
    length = float(sk.BONE_LENGTHS[(sk.LEFT_FOOT, sk.RIGHT_FOOT)[foot]])
    drop = ANKLE_HEIGHT - TOE_HEIGHT
    toe = np.array([0.0, -drop, math.sqrt(length**2 - drop**2)])
    heel = np.array([0.0, -(ANKLE_HEIGHT - 0.01), -0.045])
    return toe, heel


FOOT_TOE = (_foot_points(LEFT)[0], _foot_points(RIGHT)[0])
FOOT_HEEL = (_foot_points(LEFT)[1], _foot_points(RIGHT)[1])

# ------------------------------------------------------------------------------------------------------------
# Small maths (numpy, vectorised over frames)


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


def _rot_x(angle: np.ndarray) -> np.ndarray:
    """(...) -> (..., 3, 3); positive tips +Y toward +Z (bend forward) and +Z toward -Y (pitch down)."""
    return _axis_rotation(angle, 1, 2)


def _rot_y(angle: np.ndarray) -> np.ndarray:
    """(...) -> (..., 3, 3); positive turns +Z toward +X (a turn to the left)."""
    return _axis_rotation(angle, 2, 0)


def _rot_z(angle: np.ndarray) -> np.ndarray:
    """(...) -> (..., 3, 3); positive tips +Y toward -X (lean to the right)."""
    return _axis_rotation(angle, 0, 1)


def _euler(pitch: np.ndarray, side: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Joint rotation from forward bend (pitch), lean to the left (side) and turn to the left (twist)."""
    return _rot_y(twist) @ _rot_x(pitch) @ _rot_z(-side)


def _apply(rotation: np.ndarray, vector: np.ndarray) -> np.ndarray:
    """(T, 3, 3) x (T, 3) or (3,) -> (T, 3)."""
    if vector.ndim == 1:
        return rotation @ vector
    return np.einsum("tij,tj->ti", rotation, vector)


def _smoothstep(x: np.ndarray | float) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _minjerk(x: np.ndarray | float) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10.0 - 15.0 * x + 6.0 * x * x)


def _ease7(x: np.ndarray | float) -> np.ndarray:
    """0 -> 1 with zero velocity, acceleration and jerk at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x**4 * (35.0 - 84.0 * x + 70.0 * x * x - 20.0 * x**3)


def _window(t: np.ndarray, start: float, end: float, ramp: float) -> np.ndarray:
    """Smooth 0 -> 1 -> 0 window: rises over [start, start+ramp], falls over [end-ramp, end]."""
    ramp = max(min(ramp, 0.5 * (end - start)), 1e-6)
    return _smoothstep((t - start) / ramp) * (1.0 - _smoothstep((t - (end - ramp)) / ramp))


def _forward(heading: np.ndarray) -> np.ndarray:
    """Horizontal forward direction (..., 2) as (x, z)."""
    return np.stack([np.sin(heading), np.cos(heading)], -1)


def _leftward(heading: np.ndarray) -> np.ndarray:
    """Horizontal left direction (..., 2) as (x, z)."""
    return np.stack([np.cos(heading), -np.sin(heading)], -1)


def _wrap(angle: np.ndarray | float) -> np.ndarray:
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def _keyframes(times: np.ndarray, key_times: Sequence[float], key_values: np.ndarray) -> np.ndarray:
    """Piecewise-cubic C1 interpolation (Catmull-Rom tangents, zero tangents at both ends), held outside.

    times (n,), key_times (k,) increasing, key_values (k, ...) -> (n, ...).
    """
    key_t = np.asarray(key_times, dtype=np.float64)
    values = np.asarray(key_values, dtype=np.float64)
    count = len(key_t)
    tangents = np.zeros_like(values)
    if count > 2:
        spans = (key_t[2:] - key_t[:-2]).reshape((-1,) + (1,) * (values.ndim - 1))
        tangents[1:-1] = (values[2:] - values[:-2]) / np.maximum(spans, 1e-9)
    t = np.clip(times, key_t[0], key_t[-1])
    index = np.clip(np.searchsorted(key_t, t, side="right") - 1, 0, count - 2)
    t0, t1 = key_t[index], key_t[index + 1]
    h = np.maximum(t1 - t0, 1e-9)
    u = ((t - t0) / h).reshape((-1,) + (1,) * (values.ndim - 1))
    hh = h.reshape(u.shape)
    u2, u3 = u * u, u * u * u
    return (
        (2 * u3 - 3 * u2 + 1) * values[index]
        + (u3 - 2 * u2 + u) * hh * tangents[index]
        + (-2 * u3 + 3 * u2) * values[index + 1]
        + (u3 - u2) * hh * tangents[index + 1]
    )


def _blend_parts(parts: Sequence[np.ndarray], fade: int) -> np.ndarray:
    """Concatenate per-segment channels (n_i, ...) with a C1 cross-fade of +-fade frames at each boundary.

    Across a boundary each side is extended by holding its edge value, and the two are mixed with a smoothstep
    weight, so values and velocities stay continuous.
    """
    out = np.concatenate(parts, axis=0)
    boundary = 0
    for left, right in zip(parts[:-1], parts[1:], strict=True):
        boundary += len(left)
        half = min(fade, len(left) // 2, len(right) // 2)
        if half <= 0:
            continue
        weight = _smoothstep((np.arange(2 * half) + 0.5) / (2 * half))
        weight = weight.reshape((-1,) + (1,) * (left.ndim - 1))
        left_ext = np.concatenate([left[len(left) - half :], np.repeat(left[-1:], half, axis=0)])
        right_ext = np.concatenate([np.repeat(right[:1], half, axis=0), right[:half]])
        out[boundary - half : boundary + half] = (1 - weight) * left_ext + weight * right_ext
    return out


def _two_bone_ik(
    base: np.ndarray, target: np.ndarray, pole: np.ndarray, upper: float, lower: float
) -> tuple[np.ndarray, np.ndarray]:
    """Analytic two-bone IK: middle joint (T, 3) and end joint (T, 3) for a chain from base toward target.

    The middle joint bends toward `pole` (a direction, (T, 3)); an unreachable target is approached along the
    base->target line as far as the chain reaches.
    """
    delta = target - base
    distance = np.linalg.norm(delta, axis=-1, keepdims=True)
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


# ------------------------------------------------------------------------------------------------------------
# Style and programs


@dataclass(frozen=True)
class Style:
    """The body and manner of one clip's performer (constant over the clip)."""

    stand_height: float  # pelvis height when standing (m)
    stance_width: float  # lateral distance of each ankle from the path centre (m)
    toe_out: float  # outward turn of each foot (rad)
    cadence: float  # step-rate multiplier (>1: quicker, shorter steps)
    arm_swing: float  # arm swing multiplier during gait
    elbow: float  # elbow flexion of relaxed arms (rad)
    arm_out: float  # abduction of relaxed arms (rad)
    posture: float  # constant forward lean of the torso (rad)
    head_pitch: float  # head nod (rad, + looks down)
    bounce: float  # multiplier of the vertical pelvis bob in gait
    step_height: float  # multiplier of the swing-foot lift
    energy: float  # amplitude multiplier of actions
    tempo: float  # speed multiplier of actions (>1: quicker)

    @staticmethod
    def sample(rng: np.random.Generator) -> Style:
        return Style(
            stand_height=float(rng.uniform(0.915, 0.955)),
            stance_width=float(rng.uniform(0.085, 0.125)),
            toe_out=float(rng.uniform(0.04, 0.24)),
            cadence=float(rng.uniform(0.9, 1.12)),
            arm_swing=float(rng.uniform(0.45, 1.35)),
            elbow=float(rng.uniform(0.12, 0.45)),
            arm_out=float(rng.uniform(0.06, 0.2)),
            posture=float(rng.uniform(-0.02, 0.12)),
            head_pitch=float(rng.uniform(-0.08, 0.16)),
            bounce=float(rng.uniform(0.7, 1.3)),
            step_height=float(rng.uniform(0.8, 1.25)),
            energy=float(rng.uniform(0.75, 1.25)),
            tempo=float(rng.uniform(0.85, 1.2)),
        )


@dataclass(frozen=True)
class Action:
    """One thing a body does: a kind (MOTION_KINDS for a segment, ARM_KINDS for an arm layer) and parameters."""

    kind: str
    params: dict[str, Any] = field(default_factory=dict)

    def get(self, name: str, default: Any = None) -> Any:
        return self.params.get(name, default)


@dataclass(frozen=True)
class Segment:
    """A stretch of frames with a body action and, optionally, an arm action layered on top."""

    action: Action
    frames: int
    arms: Action | None = None  # an arm action done at the same time (legs keep doing `action`)


@dataclass(frozen=True)
class Program:
    segments: tuple[Segment, ...]
    style: Style

    @property
    def frames(self) -> int:
        return sum(segment.frames for segment in self.segments)


# ------------------------------------------------------------------------------------------------------------
# Per-segment channels


@dataclass(frozen=True)
class Gait:
    """Stepping parameters of a locomotion segment."""

    name: str  # walk | jog | run | back | side | turn
    period: float  # time between consecutive foot strikes (s)
    swing: float  # swing duration as a fraction of the period (>1: flight phases)
    lift: float  # swing-foot lift (m)
    lift_pitch: float  # foot pitch at lift-off (rad, + toes down: heel raised)
    land_pitch: float  # foot pitch at touch-down (rad, - toes up: heel strike)
    width: float  # lateral ankle offset from the path centre (m)
    place: float  # fraction of the stance at which the ankle passes under the hip
    bob: float  # vertical pelvis oscillation amplitude (m)
    bob_phase: float  # phase (fraction of a step after a strike) of the lowest pelvis
    arm_elbow: float  # elbow flexion of the swinging arms (rad)
    arm_amp: float  # arm swing amplitude (rad)
    first: int | None = None  # the foot that must step first (sidesteps, turns), None: any
    skip_small: bool = False  # skip steps that would move the foot less than 3 cm
    travel: tuple[float, float] = (0.08, 0.86)  # swing fractions within which the foot travels horizontally
    skew: float = 0.65  # swing lift ~ sin^2(pi u^skew): < 1 peaks early
    max_apart: float = 0.55  # widest lateral distance between the feet (m)
    max_step: float = 0.9  # longest step (m): a body moving faster than the cadence allows quickens the steps


@dataclass
class Track:
    """Per-frame channels of one segment (n frames)."""

    n: int
    v_fwd: np.ndarray  # (n,) support-path speed along the heading (m/s), low-pass filtered later
    v_lat: np.ndarray  # (n,) support-path speed to the left (m/s), filtered later
    turn: np.ndarray  # (n,) heading rate (rad/s, + left), filtered later
    height: np.ndarray  # (n,) desired pelvis height (m)
    offset: np.ndarray  # (n, 2) pelvis offset from the path in the heading frame (left, forward) (m)
    tilt: np.ndarray  # (n, 3) pelvis pitch (forward), side (lean left), twist (turn left) (rad)
    torso: np.ndarray  # (n, 3) spine pitch / side / twist, spread over spine1-3 (rad)
    head: np.ndarray  # (n, 3) neck+head pitch / side / twist (rad)
    natural: np.ndarray  # (n, 2) weight of the relaxed / gait-swing pose of each arm
    hands: np.ndarray  # (n, 2, 3) wrist targets relative to the shoulder, arm frame (m)
    poles: np.ndarray  # (n, 2, 3) elbow directions, arm frame
    follow: np.ndarray  # (n,) how much the arm frame follows the chest's bend (0: gravity frame, 1: chest)
    extra_fwd: np.ndarray  # (n,) unfiltered extra path speed (jumps) (m/s)
    extra_turn: np.ndarray  # (n,) unfiltered extra heading rate (jump turns) (rad/s)
    gait: Gait | None = None
    gait_frames: tuple[int, int] | None = None  # frames of the segment in which the gait is on
    script: Callable[[FootContext], list[Swing]] | None = None
    script_start: float = 0.0  # seconds from the segment start at which the script first needs the feet
    script_end: float = 0.0  # seconds from the segment start after which the feet are free again


def _rest_hands(style: Style) -> np.ndarray:
    """Relaxed wrist positions (2, 3) relative to the shoulders."""
    hands = np.zeros((2, 3))
    for arm in (LEFT, RIGHT):
        hands[arm] = _arm_pose(0.0, style.arm_out, style.elbow, arm)[0]
    return hands


def _arm_pose(swing: np.ndarray | float, abduct: float, elbow: np.ndarray | float, arm: int) -> tuple:
    """Wrist offset (..., 3) and elbow pole (..., 3) of an arm hanging with a forward swing angle and elbow
    bend."""
    swing = np.asarray(swing, dtype=np.float64)
    elbow = np.broadcast_to(np.asarray(elbow, dtype=np.float64), swing.shape)
    side = SIDES[arm]
    down = np.array([0.0, -1.0, 0.0])
    # A hanging arm swings forward under a negative x rotation (+x rotation tips -y toward -z).
    upper_dir = _apply(_rot_x(np.atleast_1d(-swing)) @ _rot_z(np.array(-side * abduct)), down)
    fore_dir = _apply(_rot_x(np.atleast_1d(-(swing + elbow))) @ _rot_z(np.array(-side * abduct * 0.6)), down)
    wrist = UPPER_ARM[arm] * upper_dir + FOREARM[arm] * fore_dir
    pole = upper_dir - fore_dir + np.array([side * 0.15, 0.0, -0.05])
    if swing.ndim == 0:
        return wrist[0], pole[0]
    return wrist, pole


def _base_track(n: int, style: Style) -> Track:
    """A standing body at rest: every channel at its neutral value."""
    rest = _rest_hands(style)
    poles = np.array([[0.3, -0.2, -1.0], [-0.3, -0.2, -1.0]])
    return Track(
        n=n,
        v_fwd=np.zeros(n),
        v_lat=np.zeros(n),
        turn=np.zeros(n),
        height=np.full(n, style.stand_height),
        offset=np.zeros((n, 2)),
        tilt=np.zeros((n, 3)),
        torso=np.tile([style.posture, 0.0, 0.0], (n, 1)),
        head=np.tile([style.head_pitch, 0.0, 0.0], (n, 1)),
        natural=np.ones((n, 2)),
        hands=np.tile(rest, (n, 1, 1)),
        poles=np.tile(poles, (n, 1, 1)),
        follow=np.full(n, 0.3),
        extra_fwd=np.zeros(n),
        extra_turn=np.zeros(n),
    )


# ------------------------------------------------------------------------------------------------------------
# Feet: plants, swings, the footstep planner and the per-frame foot trajectories


@dataclass(frozen=True)
class Plant:
    """A foot flat on the floor: ankle position (x, z) and yaw."""

    x: float
    z: float
    yaw: float

    def ankle(self) -> np.ndarray:
        return np.array([self.x, ANKLE_HEIGHT, self.z])

    def moved(self, dx: float, dz: float, dyaw: float = 0.0) -> Plant:
        return Plant(self.x + dx, self.z + dz, self.yaw + dyaw)


@dataclass(frozen=True)
class Swing:
    """A foot in the air from t0 (lift-off) to t1 (touch-down), between two plants.

    kind "step": minimum-jerk travel with a lift; "jump": travel plus a ballistic rise; "custom": `path` gives
    (ankle (n, 3), yaw (n,), pitch (n,)) for times (n,). The stance before lift-off rolls the foot to
    `lift_pitch` over `roll_out` seconds (about the toe if pitch > 0), the stance after touch-down rolls from
    `land_pitch` to flat over `roll_in` seconds (about the heel if pitch < 0, the toe if > 0)."""

    foot: int
    t0: float
    t1: float
    start: Plant
    end: Plant
    kind: str = "step"
    lift: float = 0.0
    lift_pitch: float = 0.0
    land_pitch: float = 0.0
    roll_out: float = 0.0
    roll_in: float = 0.0
    path: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
    gait: str | None = None  # the gait that made this step (None: scripted or closing step)
    travel: tuple[float, float] = (0.08, 0.86)  # "step": swing fractions of horizontal travel
    skew: float = 0.65  # "step": lift ~ sin^2(pi u^skew)


@dataclass
class Path2D:
    """The support path: root position on the floor (N, 2) as (x, z) and heading (N,), sampled at FPS."""

    xz: np.ndarray
    heading: np.ndarray

    def at(self, t: float) -> tuple[tuple[float, float], float]:
        """Position (x, z) and heading at time t (linear interpolation, held at the ends)."""
        last = len(self.heading) - 1
        position = min(max(t * FPS, 0.0), float(last))
        i = min(int(position), last - 1)
        a = position - i
        x0, z0 = self._xz[i]
        x1, z1 = self._xz[i + 1]
        h0, h1 = self._heading[i], self._heading[i + 1]
        return (x0 + a * (x1 - x0), z0 + a * (z1 - z0)), h0 + a * (h1 - h0)

    def __post_init__(self) -> None:
        self._xz = self.xz.tolist()  # plain floats: the planner queries single times thousands of times
        self._heading = self.heading.tolist()

    def frames(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated (n, 2) positions and (n,) headings at times (n,)."""
        grid = np.arange(len(self.heading)) * DT
        xz = np.stack([np.interp(times, grid, self.xz[:, 0]), np.interp(times, grid, self.xz[:, 1])], -1)
        return xz, np.interp(times, grid, self.heading)


@dataclass
class FootContext:
    """What a scripted segment (kick, jump, hop) sees when it takes over the feet."""

    start: float  # segment start (s, internal timeline)
    plants: list[Plant]
    free: list[float]  # when each foot finished its last swing (s)
    path: Path2D
    style: Style


def ideal_plant(path: Path2D, foot: int, t: float, width: float, toe_out: float) -> Plant:
    """Where a foot stands when the body is at its path pose at time t: beside the path, toes turned out."""
    (x, z), heading = path.at(t)
    side = SIDES[foot]
    return Plant(x + side * width * math.cos(heading), z - side * width * math.sin(heading),
                 heading + side * toe_out)


def _deviation(a: Plant, b: Plant) -> float:
    turn = (a.yaw - b.yaw + math.pi) % (2.0 * math.pi) - math.pi
    return math.hypot(a.x - b.x, a.z - b.z) + 0.2 * abs(turn)


def _separate(target: Plant, other: Plant, foot: int, heading: float, minimum: float,
              maximum: float) -> Plant:
    """Keep a landing foot on its own side of the other foot (no crossing), at most `maximum` apart."""
    left_x, left_z = math.cos(heading), -math.sin(heading)
    lateral = (target.x - other.x) * left_x + (target.z - other.z) * left_z
    side = SIDES[foot]
    wanted = min(max(side * lateral, minimum), maximum)
    shift = side * wanted - lateral
    return Plant(target.x + shift * left_x, target.z + shift * left_z, target.yaw)


def _limit_stride(start: Plant, target: Plant, path: Path2D, land: float, gait: Gait) -> Plant:
    """Shorten a step that would be longer than the gait's stride at the path's current speed (gait
    starts)."""
    (x0, z0), _ = path.at(land)
    (x1, z1), _ = path.at(land + DT)
    speed = math.hypot(x1 - x0, z1 - z0) * FPS
    longest = 1.25 * 2.0 * speed * gait.period + 0.2
    dx, dz = target.x - start.x, target.z - start.z
    distance = math.hypot(dx, dz)
    if distance <= longest:
        return target
    scale = longest / distance
    return Plant(start.x + dx * scale, start.z + dz * scale, target.yaw)


FRONT_FOOT_REACH = 0.44  # m: a landing foot lands at most this far from the path point under the body


def _within_reach(target: Plant, path: Path2D, land: float, width: float) -> Plant:
    """Pull a landing foot back toward the body if it would land out of the leg's comfortable reach."""
    (x, z), _ = path.at(land)
    dx, dz = target.x - x, target.z - z
    distance = math.hypot(dx, dz)
    limit = math.hypot(FRONT_FOOT_REACH, width)
    if distance <= limit:
        return target
    return Plant(x + dx * limit / distance, z + dz * limit / distance, target.yaw)


def _foot_apply(yaw: np.ndarray | float, pitch: np.ndarray, vector: np.ndarray) -> np.ndarray:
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


def _rolled_ankle(plant: Plant, pitch: np.ndarray, foot: int) -> np.ndarray:
    """Ankle positions (n, 3) of a planted foot rolled by pitch (n,): about the toe if pitch > 0, else the
    heel."""
    pitch = np.atleast_1d(np.asarray(pitch, dtype=np.float64))
    pivot_local = np.where((pitch > 0)[:, None], FOOT_TOE[foot], FOOT_HEEL[foot])  # (n, 3)
    pivot_world = plant.ankle() + _foot_apply(plant.yaw, np.zeros_like(pitch), pivot_local)
    return pivot_world - _foot_apply(plant.yaw, pitch, pivot_local)


def _stance_frames(
    foot: int, plant: Plant, times: np.ndarray, start: float, end: float,
    land_pitch: float, roll_in: float, lift_pitch: float, roll_out: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Ankle (n, 3) and pitch (n,) of a stance from `start` (touch-down) to `end` (next lift-off)."""
    duration = end - start
    if roll_in + roll_out > 0.9 * duration:
        scale = 0.9 * duration / (roll_in + roll_out)
        roll_in, roll_out = roll_in * scale, roll_out * scale
    pitch = np.zeros_like(times)
    if roll_in > 0:
        early = times < start + roll_in
        pitch[early] = land_pitch * (1.0 - _smoothstep((times[early] - start) / roll_in))
    if roll_out > 0:
        late = times > end - roll_out
        pitch[late] = lift_pitch * _smoothstep((times[late] - (end - roll_out)) / roll_out)
    return _rolled_ankle(plant, pitch, foot), pitch


def _swing_frames(swing: Swing, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ankle (n, 3), yaw (n,), pitch (n,) of a foot in the air."""
    if swing.kind == "custom" and swing.path is not None:
        return swing.path(times)
    foot = swing.foot
    u = np.clip((times - swing.t0) / max(swing.t1 - swing.t0, 1e-6), 0.0, 1.0)
    a0 = _rolled_ankle(swing.start, np.array([swing.lift_pitch]), foot)[0]
    a1 = _rolled_ankle(swing.end, np.array([swing.land_pitch]), foot)[0]
    if swing.kind == "jump":
        ankle = a0 + (a1 - a0) * _minjerk(u)[:, None]
        tau = times - swing.t0
        rise_speed = 0.5 * GRAVITY * (swing.t1 - swing.t0)
        ankle[:, 1] += np.maximum(rise_speed * tau - 0.5 * GRAVITY * tau**2,
                                  0.0) + swing.lift * np.sin(np.pi * u) ** 2
        pitch = swing.lift_pitch + (swing.land_pitch - swing.lift_pitch) * _smoothstep(u)
    else:
        # The foot leaves and meets the floor almost vertically: travel starts and ends very gently (zero
        # velocity, acceleration and jerk), the lift peaks early, and the toe-off roll unwinds in the first
        # half.
        travel = _ease7((u - swing.travel[0]) / (swing.travel[1] - swing.travel[0]))
        ankle = a0 + (a1 - a0) * travel[:, None]
        ankle[:, 1] += swing.lift * np.sin(np.pi * u**swing.skew) ** 2
        unroll, reach_down = _smoothstep(2.0 * u), _smoothstep(2.0 * u - 1.0)
        pitch = swing.lift_pitch * (1.0 - unroll) + swing.land_pitch * reach_down
        yaw = swing.start.yaw + float(_wrap(swing.end.yaw - swing.start.yaw)) * travel  # turns in the air
        return ankle, yaw, pitch
    yaw = swing.start.yaw + float(_wrap(swing.end.yaw - swing.start.yaw)) * _smoothstep(u)
    return ankle, yaw, pitch


@dataclass
class FootTrack:
    ankle: np.ndarray  # (N, 3)
    yaw: np.ndarray  # (N,)
    pitch: np.ndarray  # (N,)
    airborne: np.ndarray  # (N,) bool

    def toe(self, foot: int) -> np.ndarray:
        return self.ankle + _foot_apply(self.yaw, self.pitch, FOOT_TOE[foot])


def _fill_foot(foot: int, swings: list[Swing], initial: Plant, times: np.ndarray) -> FootTrack:
    """Per-frame foot pose from its swings (sorted by time): planted (with rolls) between them."""
    count = len(times)
    ankle = np.empty((count, 3))
    yaw = np.empty(count)
    pitch = np.empty(count)
    airborne = np.zeros(count, dtype=bool)
    plant, stance_start, land_pitch, roll_in = initial, -1e9, 0.0, 0.0
    for k in range(len(swings) + 1):
        swing = swings[k] if k < len(swings) else None
        stance_end = swing.t0 if swing is not None else 1e9
        i0, i1 = np.searchsorted(times, [stance_start, stance_end], side="left")
        if i1 > i0:
            ankle[i0:i1], pitch[i0:i1] = _stance_frames(
                foot, plant, times[i0:i1], stance_start, stance_end, land_pitch, roll_in,
                swing.lift_pitch if swing is not None else 0.0, swing.roll_out if swing is not None else 0.0,
            )
            yaw[i0:i1] = plant.yaw
        if swing is None:
            break
        j1 = int(np.searchsorted(times, swing.t1, side="left"))
        if j1 > i1:
            ankle[i1:j1], yaw[i1:j1], pitch[i1:j1] = _swing_frames(swing, times[i1:j1])
            airborne[i1:j1] = True
        plant, stance_start, land_pitch, roll_in = swing.end, swing.t1, swing.land_pitch, swing.roll_in
    return FootTrack(ankle, yaw, pitch, airborne)


@dataclass(frozen=True)
class ScriptSlot:
    begin: float  # absolute time (s) from which the script owns the feet
    end: float  # absolute time after which the planner may step again
    segment_start: float
    script: Callable[[FootContext], list[Swing]]


def _step_swing(foot: int, t0: float, start: Plant, end: Plant, gait: Gait, style: Style) -> Swing:
    duration = gait.swing * gait.period
    stance = max(2.0 * gait.period - duration, 0.12)
    distance = math.hypot(end.x - start.x, end.z - start.z)
    lift = gait.lift * style.step_height * float(np.clip(0.35 + distance / 0.6, 0.35, 1.0))
    if distance / duration > 0.2:  # a foot that moves must clear the floor: toe above 5 cm while it travels
        lift = max(lift, 0.085)
    return Swing(
        foot, t0, t0 + duration, start, end, "step", lift, gait.lift_pitch, gait.land_pitch,
        roll_out=min(0.4 * stance, 0.22), roll_in=min(0.2 * stance, 0.12), gait=gait.name,
        travel=gait.travel, skew=gait.skew,
    )


_BLENDED_GAIT_FIELDS = ("period", "swing", "lift", "lift_pitch", "land_pitch", "width", "place")


def _blended_gait_fields(gait_ids: np.ndarray, gaits: Sequence[Gait], sigma: float = 6.0) -> dict[str,
                                                                                                  np.ndarray]:
    """Per-frame numeric gait parameters (N,), eased across gait changes (walk -> run changes cadence
    gradually)."""
    valid = np.flatnonzero(gait_ids >= 0)
    if len(valid) == 0:
        return {}
    # Frames without a gait take the parameters of the nearest gait frame.
    nearest = valid[np.clip(np.searchsorted(valid, np.arange(len(gait_ids))), 0, len(valid) - 1)]
    before = valid[np.clip(np.searchsorted(valid, np.arange(len(gait_ids))) - 1, 0, len(valid) - 1)]
    frames = np.arange(len(gait_ids))
    nearest = np.where(np.abs(before - frames) < np.abs(nearest - frames), before, nearest)
    ids = gait_ids[nearest]
    fields = {}
    for name in _BLENDED_GAIT_FIELDS:
        table = np.array([getattr(gait, name) for gait in gaits])
        fields[name] = gaussian_filter1d(table[ids], sigma, mode="nearest")
    return fields


REAR_FOOT_REACH = 0.62  # m: a planted foot lifts early rather than let the path get further ahead of it


def _next_lift(path: Path2D, rear: Plant, scheduled: float, earliest: float) -> float:
    """When the rear foot lifts: on schedule, or earlier if the path would leave it too far behind by then."""
    if earliest >= scheduled:
        return scheduled
    for k in range(1, 9):
        probe = earliest + (scheduled - earliest) * k / 8
        (x, z), _ = path.at(probe)
        if math.hypot(x - rear.x, z - rear.z) > REAR_FOOT_REACH:
            return max(earliest, probe - (scheduled - earliest) / 8)
    return scheduled


def plan_feet(
    num_frames: int,
    gait_ids: np.ndarray,
    gaits: Sequence[Gait],
    scripts: Sequence[ScriptSlot],
    path: Path2D,
    style: Style,
    rng: np.random.Generator,
) -> tuple[list[list[Swing]], list[Plant]]:
    """Footsteps over the whole timeline: gait steps, closing steps after gait, and the scripted segments'
    swings.

    Returns the swings of each foot (time-ordered) and the initial plants.
    """
    t_end = (num_frames - 1) * DT
    plants = [ideal_plant(path, foot, 0.0, style.stance_width, style.toe_out) for foot in (LEFT, RIGHT)]
    initial = list(plants)
    free = [0.0, 0.0]
    swings: list[list[Swing]] = [[], []]
    gait_on = gait_ids >= 0
    gait_starts = np.flatnonzero(gait_on & ~np.concatenate([[False], gait_on[:-1]])) * DT
    t, next_foot, script_index = 0.0, None, 0
    close_gait = Gait("close", 0.5, 0.8, 0.09, 0.25, -0.12, style.stance_width, 0.5, 0.0, 0.1, 0.0, 0.0,
                      travel=(0.12, 0.8), skew=0.9)
    blended = _blended_gait_fields(gait_ids, gaits)
    while t < t_end:
        slot = scripts[script_index] if script_index < len(scripts) else None
        if slot is not None and t >= slot.begin - 1e-9:
            context = FootContext(slot.segment_start, list(plants), list(free), path, style)
            for swing in slot.script(context):
                swings[swing.foot].append(swing)
                plants[swing.foot] = swing.end
                free[swing.foot] = max(free[swing.foot], swing.t1)
            t = max(t, slot.end, min(free))
            script_index += 1
            next_foot = None
            continue
        limit = slot.begin if slot is not None else 1e9
        gait_id = int(gait_ids[min(int(round(t * FPS)), num_frames - 1)])
        if gait_id >= 0:
            frame = min(int(round(t * FPS)), num_frames - 1)
            gait = replace(gaits[gait_id], **{name: float(values[frame]) for name, values in blended.items()})
            (x0, z0), _ = path.at(t)
            (x1, z1), _ = path.at(t + DT)
            speed = math.hypot(x1 - x0, z1 - z0) * FPS
            if speed * gait.period > gait.max_step:
                gait = replace(gait, period=gait.max_step / speed)
            duration = gait.swing * gait.period
            if next_foot is not None:
                foot = next_foot
            elif gait.first is not None:
                foot = gait.first
            else:
                foot = int(rng.integers(2))
            if t + duration > limit:
                t = limit
                continue
            if t < free[foot] - 1e-9:
                t = free[foot]
                continue
            land = t + duration
            stance = max(2.0 * gait.period - duration, 0.12)
            target = ideal_plant(path, foot, min(land + gait.place * stance, t_end), gait.width,
                                 style.toe_out)
            target = _separate(target, plants[1 - foot], foot, path.at(land)[1], 0.09, gait.max_apart)
            target = _limit_stride(plants[foot], target, path, land, gait)
            target = _within_reach(target, path, land, gait.width)
            if not (gait.skip_small and _deviation(plants[foot], target) < 0.04):
                swings[foot].append(_step_swing(foot, t, plants[foot], target, gait, style))
                plants[foot] = target
                free[foot] = land
            next_foot = 1 - foot
            # The next foot lifts after it has landed and, while walking, after this foot has landed (double
            # support).
            earliest = max(free[next_foot] + 0.05, land if gait.swing < 1.0 else t + 0.05)
            t = _next_lift(path, plants[next_foot], t + gait.period, earliest)
            continue
        # No gait here: bring the feet back under the body if they are away from their standing places.
        candidates = []
        for foot in (LEFT, RIGHT):
            target = ideal_plant(path, foot, min(t + 0.45, t_end), style.stance_width, style.toe_out)
            target = _separate(target, plants[1 - foot], foot, path.at(t + 0.45)[1], 0.09, 0.55)
            candidates.append((_deviation(plants[foot], target), foot, target))
        # Deviation first, but the feet alternate: the foot due next goes first when it is away too.
        candidates.sort(key=lambda item: (0 if (item[0] > 0.06 and item[1] == next_foot) else 1, -item[0]))
        stepped = False
        duration = close_gait.swing * close_gait.period
        for dev, foot, target in candidates:
            if dev > 0.06 and t >= free[foot] - 1e-9 and t + duration <= limit:
                swings[foot].append(_step_swing(foot, t, plants[foot], target, close_gait, style))
                plants[foot] = target
                free[foot] = t + duration
                next_foot = 1 - foot
                t += close_gait.period
                stepped = True
                break
        if not stepped:
            upcoming = gait_starts[gait_starts > t + 1e-9]
            t = min(t + 0.1, upcoming[0] if len(upcoming) else 1e9, limit)
            next_foot = None
    for foot in (LEFT, RIGHT):
        swings[foot].sort(key=lambda swing: swing.t0)
    return swings, initial


# ------------------------------------------------------------------------------------------------------------
# Body assembly: hierarchical FK for the trunk, two-bone IK for the limbs


@dataclass
class Timeline:
    """All channels of a program over its internal timeline (N frames, with pre- and post-roll)."""

    path: Path2D
    height: np.ndarray  # (N,) desired pelvis height before gait bob and reach limits
    offset: np.ndarray  # (N, 2)
    tilt: np.ndarray  # (N, 3)
    torso: np.ndarray  # (N, 3)
    head: np.ndarray  # (N, 3)
    natural: np.ndarray  # (N, 2)
    hands: np.ndarray  # (N, 2, 3)
    poles: np.ndarray  # (N, 2, 3)
    follow: np.ndarray  # (N,)
    arm_amp: np.ndarray  # (N,) gait arm swing amplitude (rad)
    arm_elbow: np.ndarray  # (N,) elbow flexion of swinging arms (rad)
    bob: np.ndarray  # (N,) gait pelvis bob (m)
    sway: np.ndarray  # (N,) gait lateral sway amplitude (m)
    feet: tuple[FootTrack, FootTrack]


def _gait_bob(times: np.ndarray, strikes: list[tuple[float, Gait]], style: Style) -> np.ndarray:
    """Vertical pelvis oscillation (N,) locked to the foot strikes of the gait, faded in and out."""
    bob = np.zeros_like(times)
    if len(strikes) < 2:
        return bob
    strike_t = np.array([s for s, _ in strikes])
    index = np.clip(np.searchsorted(strike_t, times, side="right") - 1, 0, len(strike_t) - 2)
    gap = strike_t[index + 1] - strike_t[index]
    phase = (times - strike_t[index]) / gap
    amplitude = np.array([g.bob for _, g in strikes])[index] * style.bounce
    phase0 = np.array([g.bob_phase for _, g in strikes])[index]
    period = np.array([g.period for _, g in strikes])[index]
    covered = (gap < 1.6 * period) & (times >= strike_t[0]) & (times <= strike_t[-1])
    eroded = uniform_filter1d(covered.astype(np.float64), 11, mode="constant") > 0.999
    envelope = gaussian_filter1d(eroded.astype(np.float64), 2.0)
    return -amplitude * np.cos(2.0 * np.pi * (phase - phase0)) * envelope


def _limit_pelvis_height(
    desired: np.ndarray, pelvis_xz: np.ndarray, pelvis_rot: np.ndarray, feet: tuple[FootTrack, FootTrack]
) -> np.ndarray:
    """Lower the pelvis (N,) wherever a leg could not reach its planted foot (smoothly).

    A foot in the air constrains the pelvis less and less over its first and last frames of swing (it is
    raised toward the hip instead, see `_reachable_swing`)."""
    limit = np.full_like(desired, np.inf)
    for foot, hip in ((LEFT, sk.LEFT_HIP), (RIGHT, sk.RIGHT_HIP)):
        hip_offset = _apply(pelvis_rot, REST_OFFSETS[hip])  # (N, 3)
        ankle = feet[foot].ankle
        horizontal = np.hypot(pelvis_xz[:, 0] + hip_offset[:, 0] - ankle[:, 0],
                              pelvis_xz[:, 1] + hip_offset[:, 2] - ankle[:, 2])
        vertical = np.sqrt(np.maximum(LEG_REACH[foot] ** 2 - horizontal**2, 0.0))
        into_swing = distance_transform_edt(feet[foot].airborne)  # (N,) frames to the nearest planted frame
        relax = 2.0 * _smoothstep(into_swing / 3.0)
        limit = np.minimum(limit, ankle[:, 1] - hip_offset[:, 1] + vertical - 0.004 + relax)
    height = np.minimum(desired, limit)
    height = gaussian_filter1d(height, 1.2, mode="nearest")
    return np.minimum(height, limit + 0.003)


def _reachable_swing(hip: np.ndarray, track: FootTrack, reach: float) -> np.ndarray:
    """Ankle targets (N, 3): an airborne foot out of reach behind the hip is raised until the leg reaches it.

    Behind the hip the knee folds (a heel kick); the horizontal offset is kept up to 0.97 of the reach. A foot
    out of reach ahead is left to the IK, which stretches the leg toward it (reaching for the next step).
    """
    target = track.ankle.copy()
    delta = target - hip
    behind = delta[:, 0] * np.sin(track.yaw) + delta[:, 2] * np.cos(track.yaw) < 0
    far = track.airborne & behind & (np.linalg.norm(delta, axis=-1) > reach)
    if not far.any():
        return target
    horizontal = np.hypot(delta[:, 0], delta[:, 2])
    scale = np.minimum(1.0, 0.97 * reach / np.maximum(horizontal, 1e-9))
    raised = hip + np.stack([delta[:, 0] * scale, np.zeros_like(scale), delta[:, 2] * scale], -1)
    raised[:, 1] = hip[:, 1] - np.sqrt(np.maximum(reach**2 - (horizontal * scale) ** 2, 0.0))
    target[far] = raised[far]
    return target


def assemble_body(timeline: Timeline, style: Style) -> np.ndarray:
    """Joint positions (N, 22, 3) from the timeline's channels."""
    path, feet = timeline.path, timeline.feet
    heading = path.heading
    count = len(heading)
    forward, leftward = _forward(heading), _leftward(heading)  # (N, 2)

    # Gait-coupled signals: which foot is ahead, which foot carries the weight.
    ahead = np.sum((feet[LEFT].ankle[:, [0, 2]] - feet[RIGHT].ankle[:, [0, 2]]) * forward, -1)
    stride = np.tanh(ahead / 0.4)  # (N,) +1: left foot ahead
    weight = gaussian_filter1d(feet[RIGHT].airborne.astype(np.float64) - feet[LEFT].airborne, 2.0)
    pelvis_twist = -0.09 * stride * np.clip(timeline.arm_amp / 0.4, 0.0, 1.5)
    chest_twist = 0.07 * stride * np.clip(timeline.arm_amp / 0.4, 0.0, 1.5)

    lateral = timeline.offset[:, 0] + timeline.sway * weight
    pelvis_xz = path.xz + leftward * lateral[:, None] + forward * timeline.offset[:, 1:2]
    tilt = timeline.tilt
    pelvis_yaw = heading + tilt[:, 2] + pelvis_twist
    pelvis_rot = _rot_y(pelvis_yaw) @ _rot_x(tilt[:, 0]) @ _rot_z(-(tilt[:, 1] - 0.04 * weight))
    height = _limit_pelvis_height(timeline.height + timeline.bob, pelvis_xz, pelvis_rot, feet)
    pelvis = np.stack([pelvis_xz[:, 0], height, pelvis_xz[:, 1]], -1)

    joints = np.zeros((count, sk.NUM_JOINTS, 3))
    world_rot: dict[int, np.ndarray] = {sk.PELVIS: pelvis_rot}
    joints[:, sk.PELVIS] = pelvis

    def place(joint: int, local: np.ndarray | None = None) -> None:
        parent = sk.PARENTS[joint]
        joints[:, joint] = joints[:, parent] + _apply(world_rot[parent], REST_OFFSETS[joint])
        if local is not None:
            world_rot[joint] = world_rot[parent] @ local

    torso = timeline.torso.copy()
    torso[:, 2] = torso[:, 2] - pelvis_twist + chest_twist - tilt[:, 2]  # the chest keeps facing the heading
    for joint, share in ((sk.SPINE1, 0.35), (sk.SPINE2, 0.35), (sk.SPINE3, 0.3)):
        place(joint, _euler(share * torso[:, 0], share * torso[:, 1], share * torso[:, 2]))
    head = timeline.head
    place(sk.NECK, _euler(0.5 * head[:, 0], 0.5 * head[:, 1], 0.5 * head[:, 2]))
    place(sk.HEAD)

    hands = timeline.hands.copy()
    poles = timeline.poles.copy()
    # Relaxed / gait arms: swing opposite to the legs.
    for arm in (LEFT, RIGHT):
        swing = -SIDES[arm] * stride * timeline.arm_amp * style.arm_swing
        elbow = timeline.arm_elbow + 0.25 * np.maximum(swing, 0.0)
        natural_hand, natural_pole = _arm_pose(swing, style.arm_out, elbow, arm)
        w = timeline.natural[:, arm : arm + 1]
        hands[:, arm] = w * natural_hand + (1 - w) * hands[:, arm]
        poles[:, arm] = w * natural_pole + (1 - w) * poles[:, arm]
    # Collars lift a little when a hand goes above the shoulder.
    for arm, collar in ((LEFT, sk.LEFT_COLLAR), (RIGHT, sk.RIGHT_COLLAR)):
        lift = 0.3 * _smoothstep((hands[:, arm, 1] + 0.05) / 0.5)
        place(collar, _rot_z(SIDES[arm] * lift))
    place(sk.LEFT_SHOULDER)
    place(sk.RIGHT_SHOULDER)

    chest_pitch = tilt[:, 0] + torso[:, 0]
    chest_side = tilt[:, 1] + torso[:, 1]
    chest_yaw = heading + tilt[:, 2] + pelvis_twist + torso[:, 2]
    follow = timeline.follow
    arm_frame = _rot_y(chest_yaw) @ _rot_x(follow * chest_pitch) @ _rot_z(-follow * chest_side)
    for arm, (shoulder, elbow, wrist) in enumerate(
        ((sk.LEFT_SHOULDER, sk.LEFT_ELBOW, sk.LEFT_WRIST), (sk.RIGHT_SHOULDER, sk.RIGHT_ELBOW,
                                                            sk.RIGHT_WRIST))
    ):
        rel = hands[:, arm]
        length = np.linalg.norm(rel, axis=-1, keepdims=True)
        rel = rel * np.minimum(1.0, ARM_REACH[arm] / np.maximum(length, 1e-9))
        target = joints[:, shoulder] + _apply(arm_frame, rel)
        target[:, 1] = np.maximum(target[:, 1], 0.04)
        joints[:, elbow], joints[:, wrist] = _two_bone_ik(
            joints[:, shoulder], target, _apply(arm_frame, poles[:, arm]), UPPER_ARM[arm], FOREARM[arm]
        )

    for foot, (hip, knee, ankle, toe) in enumerate(
        ((sk.LEFT_HIP, sk.LEFT_KNEE, sk.LEFT_ANKLE, sk.LEFT_FOOT),
         (sk.RIGHT_HIP, sk.RIGHT_KNEE, sk.RIGHT_ANKLE, sk.RIGHT_FOOT))
    ):
        place(hip)
        track = feet[foot]
        target = _reachable_swing(joints[:, hip], track, LEG_REACH[foot])
        knee_pole = _apply(_rot_y(track.yaw - SIDES[foot] * 0.1), np.array([0.0, 0.5, 1.0]))
        joints[:, knee], joints[:, ankle] = _two_bone_ik(joints[:, hip], target, knee_pole, THIGH[foot],
                                                         SHIN[foot])
        joints[:, toe] = joints[:, ankle] + _foot_apply(track.yaw, track.pitch, FOOT_TOE[foot])
    return joints


# ------------------------------------------------------------------------------------------------------------
# Motion primitives: each writes a Track for its segment

LOCOMOTION_KINDS = ("walk", "jog", "run", "walk_backward", "sidestep", "turn_in_place", "walk_turn")


@dataclass(frozen=True)
class SegmentContext:
    """What a primitive knows about its place in the program."""

    after_locomotion: bool  # the previous segment moved the feet (give the stance time to settle)
    index: int
    count: int


def _times(n: int) -> np.ndarray:
    return np.arange(n) * DT


def _bell_rate(n: int, total: float, start: float = 0.0, end: float = 1.0) -> np.ndarray:
    """A rate (n,) whose integral over the segment is `total`, shaped sin^2 over [start, end] (fractions)."""
    u = (np.arange(n) + 0.5) / n
    shape = np.where((u >= start) & (u <= end), np.sin(np.pi * np.clip((u - start) / (end - start), 0,
                                                                       1)) ** 2, 0.0)
    return total * shape / max(shape.sum() * DT, 1e-9)


def _walk_gait(speed: float, style: Style) -> Gait:
    period = 0.55 * (1.3 / speed) ** 0.4 / style.cadence
    return Gait("walk", period, 0.78, 0.10, 0.55, -0.28, style.stance_width, 0.45, 0.022, 0.1,
                style.elbow + 0.1, 0.32, max_step=0.9)


def _jog_gait(speed: float, style: Style) -> Gait:
    period = 0.37 * (2.5 / speed) ** 0.3 / style.cadence**0.5
    swing = 1.18 + 0.04 * (speed - 2.0)  # the stance shortens as the speed grows (about 0.27 s at 2.5 m/s)
    return Gait("jog", period, swing, 0.20, 0.6, -0.12, 0.75 * style.stance_width, 0.42, 0.035, 0.39, 1.3,
                0.5,
                max_step=1.25, travel=(0.06, 0.93))


def _run_gait(speed: float, style: Style) -> Gait:
    period = 0.33 * (4.0 / speed) ** 0.3 / style.cadence**0.5
    swing = 1.26 + 0.05 * (speed - 3.0)  # contact about 0.22 s at 3 m/s, 0.19 s at 5 m/s
    return Gait("run", period, swing, 0.30, 0.7, -0.08, 0.6 * style.stance_width, 0.4, 0.045, 0.34, 1.5, 0.7,
                max_step=1.75, travel=(0.06, 0.93))


def gen_locomotion(action: Action, n: int, style: Style, rng: np.random.Generator,
                   ctx: SegmentContext) -> Track:
    """walk / jog / run (straight, curve, circle, zigzag), walk_backward, sidestep, turn_in_place,
    walk_turn."""
    track = _base_track(n, style)
    kind = action.kind
    t = _times(n)
    speed = float(action.get("speed", 1.2))
    turn_total = float(action.get("angle", 0.0))  # rad, + left
    if kind in ("walk", "walk_turn"):
        gait = _walk_gait(speed, style)
        track.v_fwd[:] = speed
        track.height[:] = style.stand_height - 0.012 * speed
    elif kind == "jog":
        gait = _jog_gait(speed, style)
        track.v_fwd[:] = speed
        track.height[:] = style.stand_height - 0.04
        track.torso[:, 0] += 0.08
        track.head[:, 0] -= 0.06
    elif kind == "run":
        gait = _run_gait(speed, style)
        track.v_fwd[:] = speed
        track.height[:] = style.stand_height - 0.05
        track.torso[:, 0] += 0.08 + 0.025 * speed
        track.head[:, 0] -= 0.08 + 0.02 * speed
    elif kind == "walk_backward":
        period = 0.62 * (0.8 / speed) ** 0.3 / style.cadence
        gait = Gait("back", period, 0.75, 0.11, 0.12, 0.12, style.stance_width, 0.5, 0.012, 0.1,
                    style.elbow + 0.1, 0.2, travel=(0.15, 0.72), skew=1.0, max_step=0.65)
        track.v_fwd[:] = -speed
        track.height[:] = style.stand_height - 0.02
        track.torso[:, 0] -= 0.03
    elif kind == "sidestep":
        side = float(action.get("side", 1.0))
        period = float(np.clip(0.2 / max(speed, 1e-3), 0.42, 0.62)) / style.cadence
        gait = Gait("side", period, 0.72, 0.1, 0.1, -0.05, 1.15 * style.stance_width, 0.5, 0.008,
                    0.1, style.elbow, 0.04, first=LEFT if side > 0 else RIGHT, travel=(0.12, 0.78), skew=0.9,
                    max_apart=0.6, max_step=0.3)
        track.v_lat[:] = side * speed
        track.height[:] = style.stand_height - 0.02
    elif kind == "turn_in_place":
        gait = Gait("turn", 0.5 / style.cadence, 0.7, 0.09, 0.1, -0.05, style.stance_width, 0.5, 0.006, 0.1,
                    style.elbow, 0.05, first=LEFT if turn_total > 0 else RIGHT, skip_small=True,
                    travel=(0.12, 0.78), skew=0.9, max_step=0.5)
        track.height[:] = style.stand_height - 0.01
        track.turn[:] = _bell_rate(n, turn_total, 0.1, 0.85)
    else:
        raise ValueError(f"not a locomotion kind: {kind}")

    path_kind = action.get("path", "straight")
    if kind == "walk_turn":
        track.turn[:] = _bell_rate(n, turn_total, 0.15, 0.85)
    elif path_kind in ("curve", "circle"):
        track.turn[:] = turn_total / (n * DT)
    elif path_kind == "zigzag":
        legs = int(action.get("legs", 4))
        amplitude = float(action.get("amplitude", 0.6))
        # Heading swings between +-amplitude: a smoothed square wave, one leg per half period.
        square = np.tanh(3.0 * np.sin(np.pi * legs * t / (n * DT))) / np.tanh(3.0)
        heading = amplitude * square * float(action.get("first_side", 1.0))
        track.turn[:] = np.gradient(heading, DT)
    elif kind in ("walk", "jog", "run"):
        drift = float(action.get("drift", 0.0))
        track.turn[:] = drift
    # A body leaning into the curve.
    lean = np.clip(track.turn * track.v_fwd / GRAVITY, -0.25, 0.25)
    track.tilt[:, 1] += 0.5 * lean
    track.torso[:, 1] += 0.5 * lean
    # Look a little into the turn.
    track.head[:, 2] += np.clip(0.25 * track.turn, -0.35, 0.35)
    track.gait = gait
    track.gait_frames = (0, n)
    return track


def gen_stand(action: Action, n: int, style: Style, rng: np.random.Generator, ctx: SegmentContext) -> Track:
    """Standing: weight shifts and breathing; variants: look around, hands on hips, arms crossed."""
    track = _base_track(n, style)
    t = _times(n)
    shift_period = float(rng.uniform(2.0, 5.0))
    shift = float(rng.uniform(0.008, 0.03)) * np.sin(2 * np.pi * t / shift_period + rng.uniform(0, 2 * np.pi))
    track.offset[:, 0] = shift * _window(t, 0.0, n * DT, 0.6)
    track.tilt[:, 1] += -0.5 * track.offset[:, 0]
    breathing = 0.015 * np.sin(2 * np.pi * t / rng.uniform(3.0, 4.5) + rng.uniform(0, 2 * np.pi))
    track.torso[:, 0] += breathing
    pose = action.get("pose", "idle")
    if pose == "look":
        first = float(action.get("first_side", 1.0))
        keys_t = np.linspace(0.1, 0.9, 5) * n * DT
        yaw = np.array([0.0, first * 0.65, first * 0.1, -first * 0.65, 0.0]) * style.energy
        track.head[:, 2] += _keyframes(t, keys_t, yaw)
        track.torso[:, 2] += 0.3 * _keyframes(t, keys_t, yaw)
    elif pose in ("hips", "crossed"):
        envelope = _window(t, 0.05 * n * DT, 0.95 * n * DT, min(0.6, 0.25 * n * DT))
        for arm in (LEFT, RIGHT):
            side = SIDES[arm]
            if pose == "hips":
                hand, pole = np.array([-side * 0.06, -0.42, -0.02]), np.array([side * 1.0, 0.0, -0.3])
            else:
                hand, pole = np.array([-side * 0.26, -0.2, 0.2]), np.array([side * 0.6, -0.8, 0.3])
            track.hands[:, arm] = hand
            track.poles[:, arm] = pole
            track.natural[:, arm] = 1.0 - envelope
        track.follow[:] = 0.3 + 0.7 * envelope
    return track


def _ease_keys(times: np.ndarray, key_times: Sequence[float], key_values: Sequence[float]) -> np.ndarray:
    """Smoothstep between successive keys (zero velocity at every key), held outside; (n,)."""
    key_t = np.asarray(key_times, dtype=np.float64)
    values = np.asarray(key_values, dtype=np.float64)
    t = np.clip(times, key_t[0], key_t[-1])
    index = np.clip(np.searchsorted(key_t, t, side="right") - 1, 0, len(key_t) - 2)
    span = np.maximum(key_t[index + 1] - key_t[index], 1e-9)
    return values[index] + (values[index + 1] - values[index]) * _smoothstep((t - key_t[index]) / span)


def _hermite(t: np.ndarray, t0: float, t1: float, y0: float, y1: float, v0: float, v1: float) -> np.ndarray:
    """Cubic with values and velocities given at both ends."""
    h = max(t1 - t0, 1e-9)
    u = (t - t0) / h
    u2, u3 = u * u, u * u * u
    return (2 * u3 - 3 * u2 + 1) * y0 + (u3 - 2 * u2 + u) * h * v0 + (-2 * u3 + 3 * u2) * y1 \
        + (u3 - u2) * h * v1


def _settle(ctx: SegmentContext) -> float:
    """Seconds a primitive waits before it moves the feet: the stance settles after locomotion."""
    return 0.25 + (0.75 if ctx.after_locomotion else 0.0)


def _shoulder_x(arm: int) -> float:
    collar, shoulder = ((sk.LEFT_COLLAR, sk.LEFT_SHOULDER), (sk.RIGHT_COLLAR, sk.RIGHT_SHOULDER))[arm]
    return float(abs(REST_OFFSETS[collar, 0] + REST_OFFSETS[shoulder, 0]))


def _set_arm(track: Track, arm: int, envelope: np.ndarray, hand: np.ndarray, pole: np.ndarray) -> None:
    """Lay an explicit pose of one arm (hand and pole (3,) or (n, 3)) over a track where envelope (n,) > 0."""
    e = envelope[:, None]
    track.hands[:, arm] = e * hand + (1 - e) * track.hands[:, arm]
    track.poles[:, arm] = e * pole + (1 - e) * track.poles[:, arm]
    track.natural[:, arm] = track.natural[:, arm] * (1 - envelope)


def _set_arms(track: Track, envelope: np.ndarray, hands: np.ndarray, poles: np.ndarray,
              follow: float | None = None) -> None:
    """Both arms: hands and poles (2, 3) or (n, 2, 3); `follow` sets how much the arm frame bends with the
    chest."""
    for arm in (LEFT, RIGHT):
        _set_arm(track, arm, envelope, hands[..., arm, :], poles[..., arm, :])
    if follow is not None:
        track.follow[:] = envelope * follow + (1 - envelope) * track.follow


def _squat_like(track: Track, amount: np.ndarray, drop: float, back: float, lean: float,
                style: Style) -> None:
    """Lower the body by amount (n,) in [0, 1]: pelvis down and back, torso leaning forward, head up."""
    track.height[:] = style.stand_height - drop * amount
    track.offset[:, 1] -= back * amount
    track.tilt[:, 0] += 0.35 * lean * amount
    track.torso[:, 0] += 0.65 * lean * amount
    track.head[:, 0] -= 0.6 * lean * amount


def gen_squat(action: Action, n: int, style: Style, rng: np.random.Generator, ctx: SegmentContext) -> Track:
    """Squats (repetitions) and crouches (down, hold, maybe back up)."""
    track = _base_track(n, style)
    t = _times(n)
    depth = float(action.get("depth", 0.8))
    down, up = 0.75 / style.tempo, 0.7 / style.tempo
    hold = float(action.get("hold", 0.2))
    start = 0.2
    keys_t, keys_v = [0.0, start], [0.0, 0.0]
    reps = 1 if action.kind == "crouch" else int(action.get("count", 1))
    stay_down = bool(action.get("stay_down", False))
    for rep in range(reps):
        keys_t += [keys_t[-1] + down, keys_t[-1] + down + hold]
        keys_v += [1.0, 1.0]
        if rep < reps - 1 or not stay_down:
            keys_t.append(keys_t[-1] + up)
            keys_v.append(0.0)
            if rep < reps - 1:
                keys_t.append(keys_t[-1] + 0.15)
                keys_v.append(0.0)
    amount = _ease_keys(t, keys_t, keys_v)
    if action.kind == "crouch":
        _squat_like(track, amount, 0.36 + 0.12 * depth, 0.16, 0.75, style)
        hands = np.array([[-0.04, -0.36, 0.28], [0.04, -0.36, 0.28]])
        poles = np.array([[1.0, -0.3, 0.2], [-1.0, -0.3, 0.2]])
        _set_arms(track, _smoothstep(amount / 0.7), hands, poles, follow=0.0)
    else:
        _squat_like(track, amount, 0.22 + 0.2 * depth, 0.1 + 0.08 * depth, 0.35 + 0.3 * depth, style)
        arms = action.get("arms", "forward")
        if arms == "forward":
            hands = np.array([[-0.04, -0.02, 0.5], [0.04, -0.02, 0.5]])
            poles = np.array([[0.3, -1.0, 0.0], [-0.3, -1.0, 0.0]])
            _set_arms(track, _smoothstep(amount / 0.8), hands, poles, follow=0.0)
        elif arms == "hips":
            hands = np.array([[-0.06, -0.42, -0.02], [0.06, -0.42, -0.02]])
            poles = np.array([[1.0, 0.0, -0.3], [-1.0, 0.0, -0.3]])
            _set_arms(track, _window(t, 0.0, n * DT, 0.5), hands, poles, follow=1.0)
    return track


def gen_sit(action: Action, n: int, style: Style, rng: np.random.Generator, ctx: SegmentContext) -> Track:
    """Sit down on an implied chair, stand up from it, or both."""
    track = _base_track(n, style)
    t = _times(n)
    mode = action.get("mode", "down_up")
    move = 1.5 / style.tempo
    if mode == "down":
        amount = _ease_keys(t, [0.2, 0.2 + move], [0.0, 1.0])
    elif mode == "up":
        end = n * DT - 0.3
        amount = _ease_keys(t, [end - move, end], [1.0, 0.0])
    else:
        hold = float(action.get("hold", 1.0))
        amount = _ease_keys(t, [0.2, 0.2 + move, 0.2 + move + hold, 0.2 + 2 * move + hold], [0, 1, 1, 0])
    seat = float(action.get("seat", 0.5))
    track.height[:] = style.stand_height - (style.stand_height - seat) * amount
    track.offset[:, 1] -= 0.34 * amount
    transit = 4.0 * amount * (1.0 - amount)  # lean forward while getting down / up
    track.torso[:, 0] += 0.1 * amount + 0.35 * transit
    track.tilt[:, 0] += 0.05 * amount + 0.25 * transit
    track.head[:, 0] -= 0.3 * transit
    hands = np.array([[-0.06, -0.4, 0.3], [0.06, -0.4, 0.3]])
    poles = np.array([[1.0, -0.2, -0.4], [-1.0, -0.2, -0.4]])
    _set_arms(track, _smoothstep(amount / 0.8), hands, poles, follow=0.0)
    return track


def gen_bend(action: Action, n: int, style: Style, rng: np.random.Generator, ctx: SegmentContext) -> Track:
    """Bend over (hands hanging) or pick something up from the floor (knees bend too)."""
    track = _base_track(n, style)
    t = _times(n)
    down, up = 1.0 / style.tempo, 0.9 / style.tempo
    hold = float(action.get("hold", 0.8))
    amount = _ease_keys(t, [0.2, 0.2 + down, 0.2 + down + hold, 0.2 + down + hold + up], [0, 1, 1, 0])
    depth = float(action.get("depth", 1.0))
    pick = action.get("variant", "bend") == "pick_up"
    if pick:
        track.height[:] = style.stand_height - 0.28 * amount
        track.offset[:, 1] -= 0.2 * amount
        track.tilt[:, 0] += 0.45 * amount
        track.torso[:, 0] += 0.65 * amount
        hands = np.array([[-0.1, -0.55, 0.12], [0.1, -0.55, 0.12]])
    else:
        track.height[:] = style.stand_height - 0.05 * amount
        track.offset[:, 1] -= 0.12 * amount
        track.tilt[:, 0] += (0.35 + 0.2 * depth) * amount
        track.torso[:, 0] += (0.55 + 0.35 * depth) * amount
        hands = np.array([[-0.05, -0.5, 0.06], [0.05, -0.5, 0.06]])
    track.head[:, 0] += 0.1 * amount
    poles = np.array([[0.4, 0.0, -1.0], [-0.4, 0.0, -1.0]])
    _set_arms(track, _smoothstep(amount / 0.6), hands, poles, follow=0.0)
    return track


def gen_kick(action: Action, n: int, style: Style, rng: np.random.Generator, ctx: SegmentContext) -> Track:
    """Front kicks with one leg while standing on the other."""
    track = _base_track(n, style)
    t = _times(n)
    leg = LEFT if action.get("side", "left") == "left" else RIGHT
    support = 1 - leg
    count = int(action.get("count", 1))
    height = float(action.get("height", 0.6)) * min(style.energy, 1.1)
    tempo = style.tempo
    start = _settle(ctx) + 0.2
    phases = np.array([0.0, 0.3, 0.48, 0.58, 0.76,
                       1.06]) / tempo  # lift, chamber, extend, hold, retract, down
    kick_starts = [start + k * (phases[-1] + 0.2) for k in range(count)]
    end = kick_starts[-1] + phases[-1]
    shift = _window(t, start - 0.3, end + 0.3, 0.3)
    track.offset[:, 0] += SIDES[support] * 0.055 * shift
    track.height[:] -= 0.025 * shift
    extension = np.zeros(n)
    for k0 in kick_starts:
        extension = np.maximum(extension, _ease_keys(t, k0 + phases[[1, 2, 3, 4]], [0.0, 1.0, 1.0, 0.0]))
    track.torso[:, 0] -= 0.2 * extension
    track.tilt[:, 0] -= 0.1 * extension
    hands = np.zeros((2, 3))
    for arm in (LEFT, RIGHT):
        hands[arm] = [SIDES[arm] * 0.22, -0.3, 0.18]
    poles = np.array([[0.6, -0.8, -0.2], [-0.6, -0.8, -0.2]])
    _set_arms(track, shift, hands, poles, follow=0.5)

    def script(feet: FootContext) -> list[Swing]:
        swings = []
        plant = feet.plants[leg]
        for k0 in kick_starts:
            base = feet.start + k0
            key_t = base + phases
            xz, heading = feet.path.at(base)
            fwd, left = _forward(np.array(heading)), _leftward(np.array(heading))
            ankle0 = plant.ankle()

            def point(forward_m: float, up_m: float, inward_m: float) -> np.ndarray:
                offset = fwd * forward_m - left * SIDES[leg] * inward_m
                return ankle0 + np.array([offset[0], up_m, offset[1]])

            keys = np.stack([ankle0, point(0.24, 0.42, 0.02), point(0.62, height, 0.05),
                             point(0.64, height + 0.02, 0.05), point(0.24, 0.42, 0.02), ankle0])
            pitches = np.array([0.0, 0.35, 0.75, 0.75, 0.35, 0.0])

            def path(times: np.ndarray, key_t=key_t, keys=keys, pitches=pitches, yaw=plant.yaw) -> tuple:
                return (_keyframes(times, key_t, keys), np.full(len(times), yaw),
                        _keyframes(times, key_t, pitches))

            swings.append(Swing(leg, key_t[0], key_t[-1], plant, plant, "custom", path=path))
        return swings

    track.script = script
    track.script_start = start - 0.05
    track.script_end = end + 0.05
    return track


def _ballistic_profile(
    jumps: Sequence[tuple[float, float, float, float, float]], rise_speed: float, h0: float, bottom: float,
    takeoff: float, times: np.ndarray,
) -> np.ndarray:
    """Pelvis height (n,) through a series of jumps (start, crouched, takeoff, landing, absorbed) with
    rebounds."""
    height = np.full(len(times), h0)
    for k, (t_s, t_c, t_to, t_land, t_ab) in enumerate(jumps):
        rebound_from = k > 0 and abs(jumps[k - 1][4] - t_s) < 1e-9
        if not rebound_from:
            m = (times >= t_s) & (times < t_c)
            height[m] = _hermite(times[m], t_s, t_c, h0, bottom, 0.0, 0.0)
            m = (times >= t_c) & (times < t_to)
            height[m] = _hermite(times[m], t_c, t_to, bottom, takeoff, 0.0, rise_speed)
        else:
            m = (times >= t_s) & (times < t_to)
            height[m] = _hermite(times[m], t_s, t_to, bottom, takeoff, 0.0, rise_speed)
        m = (times >= t_to) & (times < t_land)
        tau = times[m] - t_to
        height[m] = takeoff + rise_speed * tau - 0.5 * GRAVITY * tau**2
        m = (times >= t_land) & (times < t_ab)
        height[m] = _hermite(times[m], t_land, t_ab, takeoff, bottom, -rise_speed, 0.0)
        rebound_next = k + 1 < len(jumps) and abs(jumps[k + 1][0] - t_ab) < 1e-9
        if not rebound_next:
            recover = t_ab + 0.4
            m = (times >= t_ab) & (times < recover)
            height[m] = _hermite(times[m], t_ab, recover, bottom, h0, 0.0, 0.0)
    return height


def _jump_times(start: float, count: int, crouch: float, push: float, flight: float, absorb: float,
                rebound: bool) -> list[tuple[float, float, float, float, float]]:
    jumps = []
    t_s = start
    for k in range(count):
        t_c = t_s if (k > 0 and rebound) else t_s + crouch
        t_to = t_c + push
        t_land = t_to + flight
        t_ab = t_land + absorb
        jumps.append((t_s, t_c, t_to, t_land, t_ab))
        t_s = t_ab if rebound else t_ab + 0.4 + 0.15
    return jumps


def gen_jump(action: Action, n: int, style: Style, rng: np.random.Generator, ctx: SegmentContext) -> Track:
    """Two-footed jumps: in place, forward (distance per jump), with a turn in the air; one or several."""
    track = _base_track(n, style)
    t = _times(n)
    count = int(action.get("count", 1))
    rise = float(action.get("height", 0.25))
    distance = float(action.get("distance", 0.0))
    turn = float(action.get("angle", 0.0))
    rise_speed = math.sqrt(2.0 * GRAVITY * rise)
    flight = 2.0 * rise_speed / GRAVITY
    crouch, push, absorb = 0.4 / style.tempo, 0.2, 0.24
    jumps = _jump_times(_settle(ctx), count, crouch, push, flight, absorb, bool(action.get("rebound",
                                                                                           count > 1)))
    h0 = style.stand_height
    dip = 0.12 + 0.12 * min(rise / 0.4, 1.0) * style.energy
    takeoff = min(h0 + 0.06, 1.02)
    track.height[:] = _ballistic_profile(jumps, rise_speed, h0, h0 - dip, takeoff, t)
    crouched = np.clip((h0 - track.height) / dip, 0.0, 1.0)
    track.torso[:, 0] += 0.3 * crouched + 0.05 * distance
    track.tilt[:, 0] += 0.2 * crouched
    track.head[:, 0] -= 0.3 * crouched
    track.offset[:, 1] -= 0.06 * crouched
    # Arms swing back in the crouch and up through the take-off.
    key_t, key_swing = [jumps[0][0] - 0.1], [0.0]
    for t_s, t_c, t_to, t_land, t_ab in jumps:
        key_t += [t_c, t_to, 0.5 * (t_to + t_land), t_land, t_ab]
        key_swing += [-0.7, 1.5, 1.8, 0.9, 0.2]
    key_t.append(jumps[-1][4] + 0.4)
    key_swing.append(0.0)
    swing = _keyframes(t, key_t, np.array(key_swing) * style.energy)
    envelope = _window(t, key_t[0], key_t[-1], 0.2)
    for arm in (LEFT, RIGHT):
        hand, pole = _arm_pose(swing, style.arm_out + 0.1, style.elbow + 0.2, arm)
        _set_arm(track, arm, envelope, hand, pole)
    track.follow[:] = (1 - envelope) * track.follow
    velocity = distance / (0.5 * push + flight + 0.5 * absorb)
    for t_s, t_c, t_to, t_land, t_ab in jumps:
        ramp_up = _smoothstep((t - t_c) / push)
        ramp_down = 1.0 - _smoothstep((t - t_land) / absorb)
        inside = (t >= t_c) & (t < t_ab)
        track.extra_fwd += np.where(inside, velocity * ramp_up * ramp_down, 0.0)
        track.extra_turn += np.where((t >= t_to) & (t < t_land), turn / flight, 0.0)
    tuck = 0.05 + 0.08 * min(rise / 0.4, 1.0)

    def script(feet: FootContext) -> list[Swing]:
        swings = []
        plants = list(feet.plants)
        for t_s, t_c, t_to, t_land, t_ab in jumps:
            xz0, heading0 = feet.path.at(feet.start + t_c)
            xz1, heading1 = feet.path.at(feet.start + t_ab)
            rotation = _rot_y(np.array(heading1 - heading0))
            for foot in (LEFT, RIGHT):
                plant = plants[foot]
                rel = rotation @ np.array([plant.x - xz0[0], 0.0, plant.z - xz0[1]])
                end = Plant(float(xz1[0] + rel[0]), float(xz1[1] + rel[2]), plant.yaw + heading1 - heading0)
                swings.append(Swing(foot, feet.start + t_to, feet.start + t_land, plant, end, "jump", tuck,
                                    lift_pitch=0.6, land_pitch=0.35, roll_out=push + 0.04, roll_in=0.14))
                plants[foot] = end
        return swings

    track.script = script
    track.script_start = jumps[0][1] - 0.05
    track.script_end = jumps[-1][4] + 0.05
    return track


def gen_hop(action: Action, n: int, style: Style, rng: np.random.Generator, ctx: SegmentContext) -> Track:
    """Hops on one leg (the other held up behind), in place or forward."""
    track = _base_track(n, style)
    t = _times(n)
    support = LEFT if action.get("side", "left") == "left" else RIGHT
    raised = 1 - support
    count = int(action.get("count", 3))
    rise = float(action.get("height", 0.1))
    distance = float(action.get("distance", 0.0))
    rise_speed = math.sqrt(2.0 * GRAVITY * rise)
    flight = 2.0 * rise_speed / GRAVITY
    lift_start = _settle(ctx)
    lift_time = 0.4 / style.tempo
    crouch, push, absorb = 0.2, 0.14, 0.16
    jumps = _jump_times(lift_start + lift_time, count, crouch, push, flight, absorb, True)
    lower_start = jumps[-1][4] + 0.3
    lower_end = lower_start + 0.4 / style.tempo
    on_one_leg = _window(t, lift_start - 0.15, lower_end, 0.4)
    h0 = style.stand_height - 0.045 * on_one_leg
    base_height = _ballistic_profile(jumps, rise_speed, style.stand_height - 0.045, style.stand_height - 0.11,
                                     style.stand_height - 0.02, t)
    track.height[:] = np.where((t >= jumps[0][0]) & (t < jumps[-1][4] + 0.4), base_height, h0)
    track.offset[:, 0] += SIDES[support] * 0.8 * style.stance_width * on_one_leg
    track.tilt[:, 1] += SIDES[support] * 0.05 * on_one_leg
    track.torso[:, 1] -= SIDES[support] * 0.08 * on_one_leg
    track.torso[:, 0] += 0.08 * on_one_leg
    hands = np.array([[0.25, -0.3, 0.12], [-0.25, -0.3, 0.12]])
    poles = np.array([[0.7, -0.7, -0.2], [-0.7, -0.7, -0.2]])
    _set_arms(track, on_one_leg, hands, poles, follow=0.5)
    velocity = distance / (0.5 * push + flight + 0.5 * absorb)
    for t_s, t_c, t_to, t_land, t_ab in jumps:
        inside = (t >= t_c) & (t < t_ab)
        ramp = _smoothstep((t - t_c) / push) * (1.0 - _smoothstep((t - t_land) / absorb))
        track.extra_fwd += np.where(inside, velocity * ramp, 0.0)
    bounce_grid = t.copy()
    bounce = track.height - h0  # (n,) the hop's vertical motion, the raised foot rides it

    def script(feet: FootContext) -> list[Swing]:
        swings = []
        plant = feet.plants[support]
        for t_s, t_c, t_to, t_land, t_ab in jumps:
            xz0, _ = feet.path.at(feet.start + t_c)
            xz1, _ = feet.path.at(feet.start + t_ab)
            end = plant.moved(float(xz1[0] - xz0[0]), float(xz1[1] - xz0[1]))
            swings.append(Swing(support, feet.start + t_to, feet.start + t_land, plant, end, "jump", 0.03,
                                lift_pitch=0.45, land_pitch=0.3, roll_out=push + 0.03, roll_in=0.1))
            plant = end
        start_plant = feet.plants[raised]
        xz_end, heading_end = feet.path.at(feet.start + lower_end)
        end_plant = ideal_plant(feet.path, raised, feet.start + lower_end, style.stance_width, style.toe_out)
        t0, t1 = feet.start + lift_start, feet.start + lower_end
        side = SIDES[raised]

        ramp = 0.4 / style.tempo

        def path(times: np.ndarray) -> tuple:
            # Up first, then back (and the reverse on the way down): the toe leaves the floor vertically.
            xz, heading = feet.path.frames(times)
            held_xz = xz + _leftward(heading) * (side * 0.7 * style.stance_width) - _forward(heading) * 0.22
            ride = np.interp(times - feet.start, bounce_grid, bounce)
            moved = _smoothstep((times - t0 - ramp) / max(t1 - t0 - 2 * ramp, 1e-6))[:, None]
            base = (1 - moved) * start_plant.ankle()[[0, 2]] + moved * end_plant.ankle()[[0, 2]]
            up = _window(times, t0, t1, ramp)
            back = _window(times, t0 + 0.35 * ramp, t1 - 0.35 * ramp, 0.65 * ramp)[:, None]
            horizontal = (1 - back) * base + back * held_xz
            height = ANKLE_HEIGHT + up * (0.3 + ride)
            ankle = np.stack([horizontal[:, 0], height, horizontal[:, 1]], -1)
            yaw = start_plant.yaw + float(_wrap(end_plant.yaw - start_plant.yaw)) * moved[:, 0]
            return ankle, yaw, 0.7 * up

        swings.append(Swing(raised, t0, t1, start_plant, end_plant, "custom", path=path))
        return swings

    track.script = script
    track.script_start = lift_start - 0.05
    track.script_end = lower_end + 0.05
    return track


# ------------------------------------------------------------------------------------------------------------
# Arm actions: laid over any segment's track (standing, walking, ...) between `start` and `end` seconds

ARM_KINDS = ("wave", "raise", "clap", "punch", "reach", "stretch", "drink", "throw")


def _arms_of(action: Action) -> tuple[int, ...]:
    hand = action.get("hand", "right")
    return {"left": (LEFT,), "right": (RIGHT,), "both": (LEFT, RIGHT)}[hand]


def arm_wave(track: Track, action: Action, t: np.ndarray, start: float, end: float, style: Style) -> None:
    ramp = 0.45 / style.tempo
    envelope = _window(t, start, end, ramp)
    swinging = _window(t, start + 0.7 * ramp, end - 0.7 * ramp, 0.2)
    frequency = float(action.get("frequency", 2.0))
    high = action.get("variant", "normal") == "high"
    for k, arm in enumerate(_arms_of(action)):
        side = SIDES[arm]
        phase = 2 * np.pi * frequency * (t - start) + (np.pi * k if action.get("hand") == "both" else 0.0)
        oscillation = np.sin(phase) * swinging * style.energy
        if high:
            base, amplitude, pole = np.array([side * 0.12, 0.48, 0.1]), 0.15, np.array([side, -0.2, -0.3])
        else:
            base, amplitude, pole = np.array([side * 0.2, 0.3, 0.14]), 0.09, np.array([side, -0.9, -0.1])
        hand = base + np.stack([side * amplitude * oscillation, -0.02 * oscillation**2, np.zeros_like(t)], -1)
        _set_arm(track, arm, envelope, hand, pole)
    track.follow[:] = envelope + (1 - envelope) * track.follow


_RAISE_POSES = {  # wrist offset from the shoulder and elbow pole, for the left arm (x mirrors for the right)
    "up": (np.array([0.1, 0.5, 0.08]), np.array([1.0, 0.0, -0.4])),
    "forward": (np.array([0.02, 0.02, 0.51]), np.array([0.5, -1.0, 0.0])),
    "side": (np.array([0.5, 0.05, 0.03]), np.array([0.0, -0.5, -1.0])),
}


def _mirror(vector: np.ndarray, arm: int) -> np.ndarray:
    return vector * np.array([SIDES[arm], 1.0, 1.0])


def arm_raise(track: Track, action: Action, t: np.ndarray, start: float, end: float, style: Style) -> None:
    envelope = _window(t, start, end, 0.55 / style.tempo)
    hand, pole = _RAISE_POSES[action.get("variant", "up")]
    for arm in _arms_of(action):
        _set_arm(track, arm, envelope, _mirror(hand, arm), _mirror(pole, arm))
    track.follow[:] = envelope + (1 - envelope) * track.follow


def arm_clap(track: Track, action: Action, t: np.ndarray, start: float, end: float, style: Style) -> None:
    ramp = 0.4 / style.tempo
    envelope = _window(t, start, end, ramp)
    frequency = float(action.get("frequency", 2.4))
    count = int(action.get("count", 4))
    first = start + ramp + 0.5 / frequency
    tau = np.clip(t - first, -0.5 / frequency, (count - 0.5) / frequency)
    opening = 0.13 * style.energy
    separation = opening * 0.5 * (1.0 - np.cos(2 * np.pi * frequency * tau))  # 0 when the hands meet
    above = action.get("variant", "front") == "above"
    for arm in (LEFT, RIGHT):
        side = SIDES[arm]
        inward = -side * (_shoulder_x(arm) - 0.015 - 0.5 * separation)
        y, z = (0.44, 0.1) if above else (-0.13, 0.32)
        hand = np.stack([inward, np.full_like(t, y), np.full_like(t, z)], -1)
        pole = np.array([side, 0.0, -0.3]) if above else np.array([side, -0.6, -0.3])
        _set_arm(track, arm, envelope, hand, pole)
    track.follow[:] = envelope + (1 - envelope) * track.follow


def punch_times(action: Action, start: float, style: Style) -> list[tuple[float, int]]:
    """(time, arm) of each punch."""
    count = int(action.get("count", 2))
    period = float(action.get("period", 0.55)) / style.tempo
    arms = _arms_of(action)
    first = int(action.get("first", 0)) % len(arms)
    return [(start + 0.5 / style.tempo + k * period, arms[(first + k) % len(arms)]) for k in range(count)]


def arm_punch(track: Track, action: Action, t: np.ndarray, start: float, end: float, style: Style) -> None:
    envelope = _window(t, start, end, 0.4 / style.tempo)
    extension = np.zeros((len(t), 2))
    for moment, arm in punch_times(action, start, style):
        hit = _ease_keys(t, [moment, moment + 0.12, moment + 0.2, moment + 0.42], [0.0, 1.0, 1.0, 0.0])
        extension[:, arm] = np.maximum(extension[:, arm], hit)
        track.torso[:, 2] += -SIDES[arm] * 0.28 * hit * style.energy
    for arm in (LEFT, RIGHT):
        side = SIDES[arm]
        guard = np.array([-side * 0.08, 0.06, 0.22])
        strike = np.array([-side * 0.1, 0.06, 0.5])
        hand = guard + extension[:, arm : arm + 1] * (strike - guard)
        _set_arm(track, arm, envelope, hand, np.array([side * 0.6, -1.0, -0.1]))
    track.follow[:] = envelope + (1 - envelope) * track.follow
    track.torso[:, 0] += 0.08 * envelope


_REACH_POSES = {
    "forward": (np.array([0.0, 0.02, 0.51]), np.array([0.5, -1.0, 0.0])),
    "up": (np.array([0.06, 0.51, 0.08]), np.array([1.0, 0.0, -0.4])),
    "side": (np.array([0.51, 0.05, 0.05]), np.array([0.0, -0.5, -1.0])),
    "down": (np.array([-0.05, -0.38, 0.34]), np.array([0.5, 0.0, -1.0])),
}


def arm_reach(track: Track, action: Action, t: np.ndarray, start: float, end: float, style: Style) -> None:
    envelope = _window(t, start, end, 0.6 / style.tempo)
    direction = action.get("variant", "forward")
    hand, pole = _REACH_POSES[direction]
    (arm,) = _arms_of(action)
    side = SIDES[arm]
    _set_arm(track, arm, envelope, _mirror(hand, arm), _mirror(pole, arm))
    if direction == "forward":
        track.torso[:, 0] += 0.15 * envelope
        track.torso[:, 2] += -side * 0.2 * envelope
    elif direction == "up":
        track.torso[:, 1] += -side * 0.06 * envelope
    elif direction == "side":
        track.torso[:, 1] += side * 0.14 * envelope
    else:
        track.torso[:, 0] += 0.5 * envelope
        track.tilt[:, 0] += 0.25 * envelope
        track.offset[:, 1] -= 0.08 * envelope
        track.height[:] -= 0.08 * envelope
    track.follow[:] = envelope * (0.0 if direction == "down" else 1.0) + (1 - envelope) * track.follow


def arm_stretch(track: Track, action: Action, t: np.ndarray, start: float, end: float, style: Style) -> None:
    ramp = 0.7 / style.tempo
    envelope = _window(t, start, end, ramp)
    variant = action.get("variant", "up_side")
    if variant == "out":
        hand, pole = _RAISE_POSES["side"]
        track.torso[:, 0] -= 0.1 * envelope
        track.head[:, 0] -= 0.1 * envelope
    else:
        hand, pole = np.array([0.08, 0.51, 0.02]), np.array([1.0, 0.0, -0.4])
        if variant == "up_side":
            inner = _window(t, start + ramp, end - ramp, 0.3)
            cycles = max(1, int(action.get("count", 1)))
            phase = np.clip((t - start - ramp) / max(end - start - 2 * ramp, 1e-6), 0.0, 1.0)
            first = float(action.get("first_side", 1.0))
            track.torso[:, 1] += first * 0.3 * style.energy * np.sin(2 * np.pi * cycles * phase) * inner
        else:
            track.torso[:, 0] -= 0.12 * envelope
            track.head[:, 0] -= 0.15 * envelope
    for arm in (LEFT, RIGHT):
        _set_arm(track, arm, envelope, _mirror(hand, arm), _mirror(pole, arm))
    track.follow[:] = envelope + (1 - envelope) * track.follow


def arm_drink(track: Track, action: Action, t: np.ndarray, start: float, end: float, style: Style) -> None:
    ramp = 0.6 / style.tempo
    envelope = _window(t, start, end, ramp)
    (arm,) = _arms_of(action)
    side = SIDES[arm]
    _set_arm(track, arm, envelope, np.array([-side * 0.16, 0.1, 0.15]), np.array([side * 0.6, -1.0, 0.1]))
    track.head[:, 0] -= 0.25 * _window(t, start + ramp, end - ramp, 0.25)
    track.follow[:] = envelope + (1 - envelope) * track.follow


def arm_throw(track: Track, action: Action, t: np.ndarray, start: float, end: float, style: Style) -> None:
    (arm,) = _arms_of(action)
    side = SIDES[arm]
    rest = _rest_hands(style)[arm]
    tempo = style.tempo
    key_t = start + np.array([0.0, 0.5, 0.72, 0.95, 1.5]) / tempo
    hands = np.stack([rest, [side * 0.15, 0.22, -0.3], [side * 0.05, 0.22, 0.45], [-side * 0.08, -0.3, 0.35],
                      rest])
    poles = np.stack([[side, -0.2, -1.0], [side, 0.2, -0.6], [side * 0.5, -0.5, -0.5], [side * 0.3, -1.0,
                                                                                        0.3],
                      [side, -0.2, -1.0]])
    envelope = _window(t, key_t[0], key_t[-1], 0.2)
    _set_arm(track, arm, envelope, _keyframes(t, key_t, hands), _keyframes(t, key_t, poles))
    track.torso[:, 2] += _keyframes(t, key_t, np.array([0.0, side * 0.4, -side * 0.3, -side * 0.35, 0.0]))
    track.torso[:, 0] += _keyframes(t, key_t, np.array([0.0, -0.08, 0.15, 0.25, 0.0]))
    track.follow[:] = envelope + (1 - envelope) * track.follow


ARM_ACTIONS: dict[str, Callable[[Track, Action, np.ndarray, float, float, Style], None]] = {
    "wave": arm_wave, "raise": arm_raise, "clap": arm_clap, "punch": arm_punch, "reach": arm_reach,
    "stretch": arm_stretch, "drink": arm_drink, "throw": arm_throw,
}


def apply_arm_action(track: Track, arms: Action, style: Style, rng: np.random.Generator) -> Track:
    """Lay an arm action over a track, active from params `start` to `n - end` seconds (defaults 0.25 s)."""
    t = _times(track.n)
    start = float(arms.get("start", 0.25))
    end = track.n * DT - float(arms.get("end", 0.25))
    ARM_ACTIONS[arms.kind](track, arms, t, start, end, style)
    return track


def gen_arm_only(action: Action, n: int, style: Style, rng: np.random.Generator,
                 ctx: SegmentContext) -> Track:
    """An arm action done standing."""
    return apply_arm_action(gen_stand(Action("stand"), n, style, rng, ctx), action, style, rng)


GENERATORS: dict[str, Generator] = {  # body action kind -> its primitive
    **{kind: gen_locomotion for kind in LOCOMOTION_KINDS},
    "stand": gen_stand,
    "squat": gen_squat,
    "crouch": gen_squat,
    "sit": gen_sit,
    "bend": gen_bend,
    "kick": gen_kick,
    "jump": gen_jump,
    "hop": gen_hop,
    **{kind: gen_arm_only for kind in ARM_KINDS},
}
MOTION_KINDS = tuple(GENERATORS)


# ------------------------------------------------------------------------------------------------------------
# Composition: segments -> timeline -> joints

PRE_ROLL_MOVING = 40  # frames simulated (and cropped) before a clip that starts moving: frame 0 is mid-gait
PRE_ROLL_STILL = 10
POST_ROLL = 20  # frames simulated after the clip (cropped), so the last steps are planned with a future
FADE = 8  # half-width (frames) of the cross-fade between segments
SPEED_SMOOTHING = 8.0  # sigma (frames) of the low-pass filter on the path speed (starts and stops take ~1 s)
MAX_ACCELERATION = 3.0  # m/s^2: larger speed changes (run -> stop) take proportionally longer
TURN_SMOOTHING = 4.0  # sigma (frames) of the low-pass filter on the turn rate

_SWAY = {"walk": 0.025, "back": 0.02, "jog": 0.012, "run": 0.008, "side": 0.012, "turn": 0.012}

Generator = Callable[[Action, int, Style, np.random.Generator, SegmentContext], Track]
_CHANNELS = ("height", "offset", "tilt", "torso", "head", "natural", "hands", "poles", "follow")


def _pad_track(track: Track, before: int, after: int) -> Track:
    """Extend a track by holding its first / last frame (the pre- and post-roll)."""
    if before == 0 and after == 0:
        return track
    padded = {}
    for name in ("v_fwd", "v_lat", "turn", "extra_fwd", "extra_turn", *_CHANNELS):
        value = getattr(track, name)
        padded[name] = np.concatenate(
            [np.repeat(value[:1], before, axis=0), value, np.repeat(value[-1:], after, axis=0)]
        )
    padded["extra_fwd"][:before] = 0.0
    padded["extra_fwd"][before + track.n :] = 0.0
    padded["extra_turn"][:before] = 0.0
    padded["extra_turn"][before + track.n :] = 0.0
    gait_frames = track.gait_frames
    if gait_frames is not None:
        start = 0 if gait_frames[0] == 0 else gait_frames[0] + before
        end = track.n + before + after if gait_frames[1] == track.n else gait_frames[1] + before
        gait_frames = (start, end)
    return replace(track, n=track.n + before + after, gait_frames=gait_frames, **padded)


def _integrate_path(v_fwd: np.ndarray, v_lat: np.ndarray, turn: np.ndarray) -> Path2D:
    heading = np.concatenate([[0.0], np.cumsum(0.5 * (turn[1:] + turn[:-1]))]) * DT
    velocity = _forward(heading) * v_fwd[:, None] + _leftward(heading) * v_lat[:, None]  # (N, 2)
    xz = np.concatenate([np.zeros((1, 2)), np.cumsum(0.5 * (velocity[1:] + velocity[:-1]), 0)]) * DT
    return Path2D(xz, heading)


def _rate_limit(values: np.ndarray, max_rate: float) -> np.ndarray:
    """Limit the rate of change of a signal (N,) to max_rate per second, centred on each change.

    A forward pass (the change lags) and a backward pass (it leads) are averaged.
    """
    step = max_rate * DT
    items = values.tolist()
    forward, backward = items[:], items[:]
    for i in range(1, len(items)):
        forward[i] = min(max(items[i], forward[i - 1] - step), forward[i - 1] + step)
    for i in range(len(items) - 2, -1, -1):
        backward[i] = min(max(items[i], backward[i + 1] - step), backward[i + 1] + step)
    return 0.5 * (np.asarray(forward) + np.asarray(backward))


def _extend_gait(gait_ids: np.ndarray, moving: np.ndarray, reach: int) -> np.ndarray:
    """Give moving frames without a gait the id of the nearest gait frame (within `reach` frames)."""
    gait_frames = np.flatnonzero(gait_ids >= 0)
    if len(gait_frames) == 0:
        return gait_ids
    out = gait_ids.copy()
    for frame in np.flatnonzero(moving & (gait_ids < 0)):
        nearest = gait_frames[np.argmin(np.abs(gait_frames - frame))]
        if abs(nearest - frame) <= reach:
            out[frame] = gait_ids[nearest]
    return out


def program_to_joints(program: Program, rng: np.random.Generator) -> np.ndarray:
    """Synthesize the joints (T, 22, 3) of a program; T = program.frames."""
    style = program.style
    segments = program.segments
    tracks: list[Track] = []
    for index, segment in enumerate(segments):
        previous = segments[index - 1].action.kind if index > 0 else None
        ctx = SegmentContext(previous in LOCOMOTION_KINDS, index, len(segments))
        track = GENERATORS[segment.action.kind](segment.action, segment.frames, style, rng, ctx)
        if segment.arms is not None:
            track = apply_arm_action(track, segment.arms, style, rng)
        tracks.append(track)
    pre = PRE_ROLL_MOVING if segments[0].action.kind in LOCOMOTION_KINDS else PRE_ROLL_STILL
    tracks[0] = _pad_track(tracks[0], pre, 0)
    tracks[-1] = _pad_track(tracks[-1], 0, POST_ROLL)
    starts = np.cumsum([0] + [track.n for track in tracks[:-1]])
    real_starts = starts.copy()
    real_starts[0] = pre
    total = int(sum(track.n for track in tracks))
    times = _times(total)

    def smooth(name: str, sigma: float) -> np.ndarray:
        return gaussian_filter1d(np.concatenate([getattr(tr, name) for tr in tracks]), sigma, mode="nearest")

    v_fwd = _rate_limit(smooth("v_fwd", SPEED_SMOOTHING), MAX_ACCELERATION)
    v_lat = _rate_limit(smooth("v_lat", SPEED_SMOOTHING), MAX_ACCELERATION)
    turn = smooth("turn", TURN_SMOOTHING)
    extra_fwd = np.concatenate([tr.extra_fwd for tr in tracks])
    extra_turn = np.concatenate([tr.extra_turn for tr in tracks])
    path = _integrate_path(v_fwd + extra_fwd, v_lat, turn + extra_turn)

    gaits: list[Gait] = []
    gait_ids = np.full(total, -1)
    arm_amp, arm_elbow, sway = [], [], []
    scripts: list[ScriptSlot] = []
    for track, start, real_start in zip(tracks, starts, real_starts, strict=True):
        amp = np.full(track.n, 0.1)
        elbow = np.full(track.n, style.elbow)
        segment_sway = np.full(track.n, 0.02)
        if track.gait is not None and track.gait_frames is not None:
            g0, g1 = track.gait_frames
            gait_ids[start + g0 : start + g1] = len(gaits)
            gaits.append(track.gait)
            amp[g0:g1] = track.gait.arm_amp
            elbow[g0:g1] = track.gait.arm_elbow
            segment_sway[g0:g1] = _SWAY.get(track.gait.name, 0.02)
        arm_amp.append(amp)
        arm_elbow.append(elbow)
        sway.append(segment_sway)
        if track.script is not None:
            begin = real_start * DT + track.script_start
            scripts.append(ScriptSlot(begin, real_start * DT + track.script_end, real_start * DT,
                                      track.script))

    # The filtered path starts moving a little before a gait segment and stops a little after it: keep
    # stepping wherever the path moves, with the parameters of the nearest gait.
    moving = (np.hypot(v_fwd, v_lat) > 0.08) | (np.abs(turn) > 0.2)
    gait_ids = _extend_gait(gait_ids, moving, reach=30)
    swings, initial = plan_feet(total, gait_ids, gaits, scripts, path, style, rng)
    feet = tuple(_fill_foot(foot, swings[foot], initial[foot], times) for foot in (LEFT, RIGHT))
    strikes = []
    for foot in (LEFT, RIGHT):
        for swing in swings[foot]:
            gait_id = gait_ids[min(int(swing.t0 * FPS), total - 1)]
            if swing.gait is not None and gait_id >= 0:
                strikes.append((swing.t1, gaits[gait_id]))
    strikes.sort(key=lambda item: item[0])

    blended = {name: _blend_parts([getattr(tr, name) for tr in tracks], FADE) for name in _CHANNELS}
    timeline = Timeline(
        path=path,
        bob=_gait_bob(times, strikes, style),
        arm_amp=_blend_parts(arm_amp, FADE),
        arm_elbow=_blend_parts(arm_elbow, FADE),
        sway=_blend_parts(sway, FADE),
        feet=feet,  # type: ignore[arg-type]
        **blended,
    )
    joints = assemble_body(timeline, style)
    return joints[pre : pre + program.frames]


# ------------------------------------------------------------------------------------------------------------
# Random programs

MAX_CLIP_FRAMES = sk.MAX_FRAMES + 1  # joint frames; the features have one frame less
MIN_CLIP_FRAMES = sk.MIN_FRAMES + 1

_BODY_WEIGHTS: dict[str, float] = {
    "walk": 14.0, "jog": 4.0, "run": 4.0, "walk_backward": 3.0, "sidestep": 3.0, "turn_in_place": 3.0,
    "stand": 2.0, "squat": 2.5, "crouch": 1.5, "sit": 2.5, "bend": 2.5, "kick": 3.0, "jump": 4.0, "hop": 2.0,
    "wave": 3.0, "raise": 3.0, "clap": 2.0, "punch": 3.0, "reach": 2.0, "stretch": 1.5, "drink": 1.2,
    "throw": 1.3,
}
_OVERLAY_WEIGHTS = {
    "walk": (0.35, {"wave": 3.0, "raise": 2.0, "clap": 1.5, "drink": 1.0, "reach": 0.5, "punch": 0.5}),
    "jog": (0.12, {"wave": 1.0, "raise": 1.0}),
    "walk_backward": (0.15, {"wave": 1.0, "clap": 1.0, "raise": 1.0}),
    "sidestep": (0.15, {"wave": 1.0, "clap": 1.0, "raise": 1.0}),
    "turn_in_place": (0.1, {"wave": 1.0, "raise": 1.0}),
}


def _pick(rng: np.random.Generator, weights: dict[str, float]) -> str:
    names = list(weights)
    p = np.array([weights[name] for name in names])
    return names[int(rng.choice(len(names), p=p / p.sum()))]


def _hand(rng: np.random.Generator, both: float = 0.0) -> str:
    u = rng.random()
    return "both" if u < both else ("left" if rng.random() < 0.5 else "right")


def _sign(rng: np.random.Generator) -> float:
    return 1.0 if rng.random() < 0.5 else -1.0


def _jump_seconds(action: Action, style: Style, settle: float) -> float:
    count = int(action.get("count", 1))
    flight = 2.0 * math.sqrt(2.0 * GRAVITY * float(action.get("height", 0.25))) / GRAVITY
    rebound = bool(action.get("rebound", count > 1))
    per_jump = 0.2 + flight + 0.24
    pauses = 0.0 if rebound else (count - 1) * (0.55 + 0.4 / style.tempo)
    total = 0.4 / style.tempo + count * per_jump + pauses
    return settle + total + 0.6


def _hop_seconds(action: Action, style: Style, settle: float) -> float:
    count = int(action.get("count", 3))
    flight = 2.0 * math.sqrt(2.0 * GRAVITY * float(action.get("height", 0.1))) / GRAVITY
    return settle + 0.4 / style.tempo + 0.2 + count * (0.14 + flight + 0.16) + 0.3 + 0.4 / style.tempo + 0.3


def sample_action(
    kind: str, rng: np.random.Generator, style: Style, *, first: bool, last: bool, after_locomotion: bool
) -> tuple[Action, float, float]:
    """Random parameters for an action of `kind`, and the (min, max) seconds its segment may last."""
    settle = 0.25 + (0.75 if after_locomotion else 0.0)
    tempo = style.tempo
    if kind == "walk":
        path = _pick(rng, {"straight": 10.0, "curve": 4.0, "circle": 2.0, "zigzag": 2.0})
        u = rng.random()
        speed = float(rng.uniform(0.75, 1.0) if u < 0.25 else rng.uniform(1.0, 1.45) if u < 0.75 else
                      rng.uniform(1.45, 1.75))
        if path == "circle":
            return Action(kind, {"speed": speed, "path": path, "angle": _sign(rng) * 2 * np.pi}), \
                max(5.5, 2 * np.pi * 0.9 / speed), 9.6
        if path == "curve":
            return Action(kind, {"speed": speed, "path": path,
                                 "angle": _sign(rng) * math.radians(rng.uniform(45, 160))}), 2.5, 7.5
        if path == "zigzag":
            return Action(kind, {"speed": speed, "path": path, "legs": int(rng.integers(3, 6)),
                                 "amplitude": float(rng.uniform(0.45,
                                                                0.8)), "first_side": _sign(rng)}), 4.5, 9.6
        return Action(kind, {"speed": speed, "path": path, "drift": float(rng.normal(0, 0.03))}), 2.0, 8.0
    if kind in ("jog", "run"):
        speed = float(rng.uniform(1.9, 3.0) if kind == "jog" else rng.uniform(3.0, 5.0))
        path = _pick(rng, {"straight": 5.0, "curve": 2.0, "circle": 1.0 if kind == "jog" else 0.0})
        params: dict[str, Any] = {"speed": speed, "path": path}
        if path == "circle":
            params["angle"] = _sign(rng) * 2 * np.pi
            return Action(kind, params), max(4.5, 2 * np.pi * 1.6 / speed), 9.6
        if path == "curve":
            params["angle"] = _sign(rng) * math.radians(rng.uniform(45, 150))
        return Action(kind, params), 1.8, 6.0
    if kind == "walk_backward":
        return Action(kind, {"speed": float(rng.uniform(0.45, 1.0))}), 2.0, 6.0
    if kind == "sidestep":
        return Action(kind, {"side": _sign(rng), "speed": float(rng.uniform(0.25, 0.45))}), 1.8, 5.0
    if kind in ("turn_in_place", "walk_turn"):
        magnitude = float(rng.choice([45.0, 90.0, 90.0, 135.0, 180.0, 180.0, 360.0] if kind == "turn_in_place"
                                     else [45.0, 90.0, 90.0, 90.0, 135.0, 180.0]))
        angle = _sign(rng) * math.radians(magnitude + rng.uniform(-10.0, 10.0))
        if kind == "walk_turn":
            return Action(kind, {"angle": angle, "speed": float(rng.uniform(0.8, 1.2))}), \
                1.4 + 0.4 * abs(angle), 3.0 + 0.3 * abs(angle)
        return Action(kind, {"angle": angle}), 1.0 + 0.35 * abs(angle), 2.2 + 0.4 * abs(angle)
    if kind == "stand":
        pose = _pick(rng, {"idle": 5.0, "look": 2.5, "hips": 1.2, "crossed": 1.3})
        params = {"pose": pose, "first_side": _sign(rng)}
        return Action(kind, params), {"idle": (1.0, 4.0), "look": (3.0, 6.0)}.get(pose, (2.5, 5.0))[0], \
            {"idle": (1.0, 4.0), "look": (3.0, 6.0)}.get(pose, (2.5, 5.0))[1]
    if kind == "squat":
        count = int(rng.choice([1, 1, 2, 2, 3]))
        hold = float(rng.uniform(0.0, 0.5))
        arms = _pick(rng, {"forward": 4.5, "hips": 1.5, "natural": 4.0})
        need = 0.2 + count * (1.45 / tempo + hold) + (count - 1) * 0.15 + 0.4
        return Action(kind, {"count": count, "depth": float(rng.uniform(0.5, 1.0)), "hold": hold,
                             "arms": arms}), \
            need, need + 1.0
    if kind == "crouch":
        hold = float(rng.uniform(0.5, 2.0))
        stay = last and rng.random() < 0.4
        need = 0.2 + 0.75 / tempo + hold + (0.3 if stay else 0.7 / tempo + 0.4)
        return Action(kind, {"depth": float(rng.uniform(0.5, 1.0)), "hold": hold, "stay_down": stay}), \
            need, need + 1.0
    if kind == "sit":
        modes = {"down_up": 6.0} | ({"down": 2.0} if last else {}) | ({"up": 2.0} if first else {})
        mode = _pick(rng, modes)
        hold = float(rng.uniform(0.8, 3.0))
        need = {"down": 0.2 + 1.5 / tempo + 0.5, "up": 1.5 / tempo + 0.8,
                "down_up": 0.2 + 3.0 / tempo + hold + 0.4}[mode]
        return Action(kind, {"mode": mode, "hold": hold, "seat": float(rng.uniform(0.46, 0.56))}), \
            need, need + 1.5
    if kind == "bend":
        variant = "pick_up" if rng.random() < 0.35 else "bend"
        hold = float(rng.uniform(0.3, 1.5))
        need = 0.2 + 1.9 / tempo + hold + 0.4
        return Action(kind, {"variant": variant, "hold": hold, "depth": float(rng.uniform(0.6, 1.0))}), \
            need, need + 1.0
    if kind == "kick":
        count = 1 if rng.random() < 0.75 else 2
        need = settle + 0.2 + count * (1.06 / tempo + 0.2) + 0.4
        return Action(kind, {"side": _hand(rng), "count": count, "height": float(rng.uniform(0.45, 0.75))}), \
            need, need + 1.0
    if kind == "jump":
        variant = _pick(rng, {"in_place": 5.0, "forward": 3.5, "turn": 1.5})
        if variant == "turn":
            params = {"count": 1, "height": float(rng.uniform(0.3, 0.45)),
                      "angle": _sign(rng) * (np.pi if rng.random() < 0.6 else np.pi / 2)}
        elif variant == "forward":
            params = {"count": int(rng.integers(1, 4)), "height": float(rng.uniform(0.15, 0.3)),
                      "distance": float(rng.uniform(0.35, 1.0))}
        else:
            params = {"count": int(rng.integers(1, 4)), "height": float(rng.uniform(0.12, 0.4))}
        action = Action(kind, params)
        need = _jump_seconds(action, style, settle)
        return action, need, need + 1.0
    if kind == "hop":
        params = {"side": _hand(rng), "count": int(rng.integers(2, 7)), "height": float(rng.uniform(0.06,
                                                                                                    0.14)),
                  "distance": 0.0 if rng.random() < 0.5 else float(rng.uniform(0.12, 0.3))}
        action = Action(kind, params)
        need = _hop_seconds(action, style, settle)
        return action, need, need + 0.8
    return sample_arm_action(kind, rng, style)


def sample_arm_action(kind: str, rng: np.random.Generator, style: Style,
                      seconds: float | None = None) -> tuple[Action, float, float]:
    """Random parameters of an arm action and its (min, max) duration; `seconds` fits it to a given
    segment."""
    tempo = style.tempo
    margin = 0.5
    if kind == "wave":
        params: dict[str, Any] = {"hand": _hand(rng, 0.15), "frequency": float(rng.uniform(1.5, 2.6))}
        if params["hand"] != "both" and rng.random() < 0.25:
            params["variant"] = "high"
        return Action(kind, params), margin + 0.9 / tempo + 1.0, 5.0
    if kind == "raise":
        params = {"hand": _hand(rng, 0.4), "variant": _pick(rng, {"up": 5.0, "forward": 2.5, "side": 2.5})}
        hold = float(rng.uniform(0.5, 2.0))
        return Action(kind, params), margin + 1.1 / tempo + hold, margin + 1.1 / tempo + hold + 1.0
    if kind == "clap":
        frequency = float(rng.uniform(1.8, 3.0))
        variant = "above" if rng.random() < 0.2 else "front"
        if seconds is not None:
            count = max(2, int(frequency * (seconds - margin - 0.8 / tempo - 0.3)))
        else:
            count = int(rng.integers(2, 8))
        need = margin + 0.8 / tempo + count / frequency + 0.2
        return Action(kind, {"count": count, "frequency": frequency, "variant": variant}), need, need + 0.4
    if kind == "punch":
        hand = _hand(rng, 0.4)
        period = float(rng.uniform(0.45, 0.65))
        count = int(rng.integers(2, 7)) if hand == "both" else int(rng.integers(1, 6))
        if seconds is not None:
            count = max(1, min(count, int((seconds - margin - 1.0 / tempo) * tempo / period)))
        need = margin + 0.5 / tempo + count * period / tempo + 0.5 / tempo
        return Action(kind, {"hand": hand, "count": count, "period": period,
                             "first": int(rng.integers(2))}), \
            need, need + 0.6
    if kind == "reach":
        variant = _pick(rng, {"forward": 4.0, "up": 3.0, "side": 2.0, "down": 1.0})
        hold = float(rng.uniform(0.5, 1.5))
        return Action(kind, {"hand": _hand(rng), "variant": variant}), margin + 1.2 / tempo + hold, \
            margin + 1.2 / tempo + hold + 1.0
    if kind == "stretch":
        variant = _pick(rng, {"up_side": 4.5, "out": 2.5, "up": 3.0})
        count = int(rng.integers(1, 3))
        need = margin + 1.4 / tempo + (1.6 * count if variant == "up_side" else 1.0)
        return Action(kind, {"variant": variant, "count": count, "first_side": _sign(rng)}), need, need + 1.5
    if kind == "drink":
        hold = float(rng.uniform(0.8, 1.8))
        return Action(kind,
                      {"hand": _hand(rng)}), margin + 1.2 / tempo + hold, margin + 1.2 / tempo + hold + 0.8
    if kind == "throw":
        need = margin + 1.5 / tempo + 0.2
        return Action(kind, {"hand": _hand(rng)}), need, need + 0.6
    raise ValueError(f"unknown action kind {kind!r}")


def sample_program(rng: np.random.Generator) -> Program:
    """A random program: 1-4 segments (some with an arm action on top) and a style, 41-197 joint frames."""
    style = Style.sample(rng)
    count = int(rng.choice([1, 2, 3, 4], p=[0.42, 0.3, 0.18, 0.1]))
    planned: list[tuple[Action, float, float]] = []
    previous: str | None = None
    for index in range(count):
        weights = dict(_BODY_WEIGHTS)
        if previous in ("walk", "jog"):
            weights["walk_turn"] = 12.0
            weights["stand"] = 4.0
        if previous == "walk_turn":
            weights = {"walk": 10.0, "jog": 1.0, "stand": 2.0, "wave": 1.0, "raise": 1.0}
        if previous is not None:
            weights.pop(previous, None)
        kind = _pick(rng, weights)
        planned.append(sample_action(kind, rng, style, first=index == 0, last=index == count - 1,
                                     after_locomotion=previous in LOCOMOTION_KINDS))
        previous = kind
    # Fit 41..197 frames: drop segments from the end, then shorten the flexible part of each.
    while len(planned) > 1 and sum(low for _, low, _ in planned) * FPS > MAX_CLIP_FRAMES:
        planned.pop()
    durations = np.array([low + (high - low) * rng.beta(1.3, 2.0) for _, low, high in planned])
    lows = np.array([low for _, low, _ in planned])
    limit = MAX_CLIP_FRAMES / FPS
    if durations.sum() > limit:
        slack = durations - lows
        durations = lows + slack * max(limit - lows.sum(), 0.0) / max(slack.sum(), 1e-9)
    frames = np.maximum(np.round(durations * FPS).astype(int), 2)
    while frames.sum() > MAX_CLIP_FRAMES:
        frames[int(np.argmax(frames))] -= 1
    if frames.sum() < MIN_CLIP_FRAMES:
        frames[-1] += MIN_CLIP_FRAMES - frames.sum()
    segments = []
    for (action, _, _), n in zip(planned, frames, strict=True):
        arms = None
        overlay = _OVERLAY_WEIGHTS.get(action.kind)
        if overlay is not None and rng.random() < overlay[0] and n * DT >= 2.5:
            arm_kind = _pick(rng, overlay[1])
            arms, _, _ = sample_arm_action(arm_kind, rng, style, seconds=n * DT)
            if arm_kind in ("reach",):
                arms = Action(arm_kind, {**arms.params, "variant": "up" if rng.random() < 0.5 else "forward"})
            if arm_kind == "wave" and arms.get("hand") == "both":
                arms = Action(arm_kind, {**arms.params, "hand": _hand(rng)})
        segments.append(Segment(action, int(n), arms))
    return Program(tuple(segments), style)


# ------------------------------------------------------------------------------------------------------------
# Clips and the dataset writer


@dataclass
class SynthClip:
    """One synthesized clip in HumanML3D form."""

    name: str
    program: Program
    features: np.ndarray  # (T-1, 263) float32
    joints: np.ndarray  # (T-1, 22, 3) float32, features_to_joints(features)
    captions: list[CaptionLine]

    def text(self) -> str:
        return "".join(line.line() + "\n" for line in self.captions)


def clip_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of clip `index` of a dataset with global `seed` (independent of every other clip)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), int(index)])))


def synthesize_clip(seed: int, index: int, program: Program | None = None) -> SynthClip:
    """Clip `index` of the dataset with this seed: a random program (or the one given), its motion and
    captions."""
    import torch

    from maskcontrol.motion.features import features_to_joints, joints_to_features

    rng = clip_rng(seed, index)
    if program is None:
        program = sample_program(rng)
    joints = program_to_joints(program, rng)  # (T, 22, 3) float64
    captions = describe(program, rng)
    features, _ = joints_to_features(joints, retarget=False)  # the skeleton is already canonical
    recovered = features_to_joints(torch.from_numpy(features.astype(np.float64))).numpy().astype(np.float32)
    return SynthClip(f"{index:06d}", program, features, recovered, captions)


def _clip_kinds(program: Program) -> list[str]:
    kinds = [segment.action.kind for segment in program.segments]
    kinds += [f"{segment.action.kind}+{segment.arms.kind}" for segment in program.segments if segment.arms]
    return kinds


@dataclass(frozen=True)
class _ClipSummary:
    index: int
    frames: int
    kinds: tuple[str, ...]
    segments: int
    mean: np.ndarray  # (263,) float64 per-clip feature mean
    m2: np.ndarray  # (263,) float64 sum of squared deviations from the clip mean


def _write_clip(task: tuple[str, int, int]) -> _ClipSummary:
    out, seed, index = task
    root = Path(out)
    clip = synthesize_clip(seed, index)
    np.save(root / "new_joint_vecs" / f"{clip.name}.npy", clip.features)
    np.save(root / "new_joints" / f"{clip.name}.npy", clip.joints)
    (root / "texts" / f"{clip.name}.txt").write_text(clip.text(), encoding="utf-8")
    values = clip.features.astype(np.float64)
    mean = values.mean(0)
    return _ClipSummary(index, len(values), tuple(_clip_kinds(clip.program)), len(clip.program.segments),
                        mean, ((values - mean) ** 2).sum(0))


def _worker_init() -> None:
    import torch

    torch.set_num_threads(1)


def split_names(names: Sequence[str], seed: int) -> dict[str, list[str]]:
    """Deterministic 80/10/10 train/val/test split (each list sorted)."""
    order = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed),
                                                                        0x5EED]))).permutation(len(names))
    n_val = n_test = len(names) // 10
    n_train = len(names) - n_val - n_test
    parts = {"train": order[:n_train], "val": order[n_train : n_train + n_val],
             "test": order[n_train + n_val :]}
    return {split: sorted(names[i] for i in index) for split, index in parts.items()}


def _merge_moments(summaries: Sequence[_ClipSummary]) -> tuple[np.ndarray, np.ndarray]:
    """Mean and (population) std over all frames of the clips, merged clip by clip (Chan et al.)."""
    count, mean, m2 = 0, np.zeros(263), np.zeros(263)
    for s in summaries:
        total = count + s.frames
        delta = s.mean - mean
        mean = mean + delta * (s.frames / total)
        m2 = m2 + s.m2 + delta**2 * (count * s.frames / total)
        count = total
    return mean, np.sqrt(m2 / max(count, 1))


def synthesize_dataset(out_dir: str | os.PathLike[str], n: int, seed: int = 0,
                       workers: int | None = None) -> dict:
    """Write n synthetic clips in the HumanML3D layout and return the contents of synth_info.json.

    Layout of out_dir:
      new_joint_vecs/<id>.npy   features (T-1, 263) float32
      new_joints/<id>.npy       joints (T-1, 22, 3) float32: features_to_joints of the features
      texts/<id>.txt            `caption#word/POS ...#from#to` lines (3 whole-clip lines, plus one timed line per
                                segment of at least 40 frames in composed clips)
      train.txt val.txt test.txt   80/10/10 split, one id per line
      Mean.npy Std.npy          (263,) from the train split, HumanML3D's per-group std (`Normalizer.fit`)
      synth_info.json           generator version, seed, n, split sizes, counts per motion type
    Ids are 000000, 000001, ... Clip i depends only on (seed, i), so the same seed writes byte-identical files
    with any number of workers. workers: processes (default 2, at most the CPU count); 1 runs in this process.
    """
    from maskcontrol.motion.features import Normalizer

    if n < 1:
        raise InputError(f"n must be at least 1, got {n}")
    if workers is not None and workers < 1:
        raise InputError(f"workers must be at least 1, got {workers}")
    root = Path(out_dir)
    for folder in ("new_joint_vecs", "new_joints", "texts"):
        (root / folder).mkdir(parents=True, exist_ok=True)
    workers = min(workers or 2, os.cpu_count() or 1, n)
    tasks = [(str(root), int(seed), index) for index in range(n)]
    if workers == 1:
        summaries = [_write_clip(task) for task in tasks]
    else:
        import multiprocessing

        # fork where there is one (fast start, as torch's DataLoader does; the workers run torch on one
        # thread, so no OpenMP pool is entered after the fork); spawn elsewhere.
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        with multiprocessing.get_context(method).Pool(workers, initializer=_worker_init) as pool:
            summaries = list(pool.imap(_write_clip, tasks, chunksize=max(1, min(16, n // (4 * workers)))))
    names = [f"{index:06d}" for index in range(n)]
    splits = split_names(names, seed)
    for split, members in splits.items():
        (root / f"{split}.txt").write_text("".join(name + "\n" for name in members), encoding="utf-8")
    train = set(splits["train"])
    mean, std = _merge_moments([s for s in summaries if f"{s.index:06d}" in train])
    # Normalizer.fit averages the std within each feature group; two rows mean -+ std have exactly this
    # mean/std.
    normalizer = Normalizer.fit(np.stack([mean - std, mean + std]))
    np.save(root / "Mean.npy", normalizer.mean)
    np.save(root / "Std.npy", normalizer.std)
    kinds = Counter(kind for s in summaries for kind in s.kinds)
    info = {
        "generator": "maskcontrol.data.synth.generator",
        "generator_version": GENERATOR_VERSION,
        "seed": int(seed),
        "n": int(n),
        "fps": FPS,
        "splits": {split: len(members) for split, members in splits.items()},
        "frames_total": int(sum(s.frames for s in summaries)),
        "segments_per_clip": {str(k): v for k, v in sorted(Counter(s.segments for s in summaries).items())},
        "motion_types": dict(sorted(kinds.items())),
    }
    (root / "synth_info.json").write_text(json.dumps(info, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return info


# ------------------------------------------------------------------------------------------------------------
# Dataset statistics

LOCOMOTION_SPEED = 0.5  # m/s: clips whose mean root speed reaches this count as locomotion in the statistics
_LENGTH_BINS = (40, 60, 80, 100, 120, 140, 160, 180, 200)
_SPEED_BINS = (0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 100.0)


def _histogram(values: Sequence[float], edges: Sequence[float]) -> dict[str, int]:
    counts, _ = np.histogram(np.asarray(values, dtype=np.float64), bins=np.asarray(edges, dtype=np.float64))
    return {f"{edges[i]:g}-{edges[i + 1]:g}": int(c) for i, c in enumerate(counts)}


def dataset_stats(directory: str | os.PathLike[str]) -> dict:
    """Statistics of a HumanML3D-layout folder (synthetic or real).

    Returns counts (clips, frames, splits, captions), histograms of clip length (frames) and of mean root speed
    (m/s), the caption vocabulary, the motion types recorded in synth_info.json (if any), and the foot-skating
    ratio of the locomotion clips (mean root speed >= 0.5 m/s) and of all clips.
    """
    import torch

    from maskcontrol.motion.features import features_to_joints

    from maskcontrol.motion.feature_layout import ROOT_LIN_VEL

    root = Path(directory)
    vectors = root / "new_joint_vecs"
    if not vectors.is_dir():
        raise InputError(f"{root} is not a HumanML3D-layout folder: missing new_joint_vecs/")
    names = sorted(path.stem for path in vectors.glob("*.npy"))
    if not names:
        raise InputError(f"{vectors} holds no .npy clips")
    splits = {}
    for split in ("train", "val", "test"):
        path = root / f"{split}.txt"
        splits[split] = len(path.read_text().split()) if path.is_file() else 0
    lengths, speeds, skating_all, skating_locomotion = [], [], [], []
    words: Counter[str] = Counter()
    tokens: set[str] = set()
    captions = timed = 0
    distinct: set[str] = set()
    for name in names:
        features = np.load(vectors / f"{name}.npy", allow_pickle=False)
        lengths.append(len(features))
        speed = float(np.linalg.norm(features[:, ROOT_LIN_VEL], axis=-1).mean() * FPS)
        speeds.append(speed)
        joints = features_to_joints(torch.from_numpy(features.astype(np.float64))).numpy()
        ratio = foot_skating_ratio(joints[None])
        skating_all.append(ratio)
        if speed >= LOCOMOTION_SPEED:
            skating_locomotion.append(ratio)
        text_path = root / "texts" / f"{name}.txt"
        if text_path.is_file():
            for line in text_path.read_text(encoding="utf-8").splitlines():
                parts = line.strip().split("#")
                if len(parts) < 2 or not parts[0]:
                    continue
                captions += 1
                distinct.add(parts[0].strip().lower())
                for token in parts[1].split():
                    tokens.add(token)
                    words[token.rsplit("/", 1)[0].lower()] += 1
                if len(parts) >= 4 and parts[2:4] != ["0.0", "0.0"]:
                    try:
                        timed += (float(parts[2]), float(parts[3])) != (0.0, 0.0)
                    except ValueError:
                        pass
    info_path = root / "synth_info.json"
    info = json.loads(info_path.read_text()) if info_path.is_file() else {}

    def summary(values: list[float]) -> dict[str, float]:
        if not values:
            return {"clips": 0, "mean": 0.0, "max": 0.0, "over_0.02": 0}
        array = np.asarray(values)
        return {"clips": len(values), "mean": float(array.mean()), "max": float(array.max()),
                "over_0.02": int((array > 0.02).sum())}

    return {
        "directory": str(root),
        "clips": len(names),
        "frames": int(sum(lengths)),
        "hours": float(sum(lengths) / FPS / 3600.0),
        "splits": splits,
        "length_frames": {"min": int(min(lengths)), "mean": float(np.mean(lengths)), "max": int(max(lengths)),
                          "histogram": _histogram(lengths, _LENGTH_BINS)},
        "root_speed_mps": {"mean": float(np.mean(speeds)), "histogram": _histogram(speeds, _SPEED_BINS)},
        "captions": {"lines": captions, "distinct": len(distinct), "timed_lines": timed,
                     "vocabulary_words": len(words), "vocabulary_tokens": len(tokens),
                     "top_words": dict(words.most_common(15))},
        "motion_types": info.get("motion_types", {}),
        "generator": {key: info[key] for key in ("generator", "generator_version", "seed",
                                                 "n") if key in info},
        "skating_ratio": {"locomotion": summary(skating_locomotion), "all": summary(skating_all)},
    }


def format_stats(stats: dict) -> str:
    """Human-readable text of `dataset_stats`."""
    lines = [f"dataset {stats['directory']}"]
    generator = stats.get("generator") or {}
    if generator:
        lines.append("  generator: " + ", ".join(f"{k}={v}" for k, v in generator.items()))
    splits = stats["splits"]
    lines.append(f"  clips {stats['clips']}  (train {splits['train']}, val {splits['val']}, "
                 f"test {splits['test']})"
                 f"  frames {stats['frames']}  ({stats['hours']:.2f} h at {FPS} fps)")

    def bars(histogram: dict[str, int], unit: str) -> list[str]:
        top = max(histogram.values()) or 1
        return [f"    {label:>10} {unit:<4} {count:7d} {'#' * round(40 * count / top)}"
                for label, count in histogram.items()]

    length = stats["length_frames"]
    lines.append(f"  length: min {length['min']}, mean {length['mean']:.1f}, max {length['max']} frames")
    lines += bars(length["histogram"], "fr")
    speed = stats["root_speed_mps"]
    lines.append(f"  mean root speed per clip: {speed['mean']:.2f} m/s")
    lines += bars(speed["histogram"], "m/s")
    cap = stats["captions"]
    lines.append(f"  captions: {cap['lines']} lines ({cap['distinct']} distinct, "
                 f"{cap['timed_lines']} timed), "
                 f"vocabulary {cap['vocabulary_words']} words / {cap['vocabulary_tokens']} word/POS tokens")
    lines.append("    most frequent: " + ", ".join(f"{w} {c}" for w, c in cap["top_words"].items()))
    if stats["motion_types"]:
        lines.append("  motion types (segments; body+arms for layered actions):")
        items = sorted(stats["motion_types"].items(), key=lambda item: -item[1])
        for i in range(0, len(items), 4):
            lines.append("    " + "  ".join(f"{k:<18} {v:6d}" for k, v in items[i : i + 4]))
    for group in ("locomotion", "all"):
        skate = stats["skating_ratio"][group]
        lines.append(f"  foot skating ({group}, {skate['clips']} clips): mean {skate['mean']:.4f}, "
                     f"max {skate['max']:.4f}, clips over 0.02: {skate['over_0.02']}")
    return "\n".join(lines)
