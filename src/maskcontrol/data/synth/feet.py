"""Feet of the synthesizer: plants, swings, the footstep planner and the per-frame foot trajectories.

Every foot is either planted (fixed on the floor, rolling over heel or toe) or in a swing between two plants,
so planted feet never slide. `plan_feet` walks through time: during gait it places each foot under the hip
along the support path, after gait it closes the stance, and scripted segments (kicks, jumps, hops) insert
their own swings. `foot_track` turns a foot's swings into per-frame ankle positions, yaw and pitch.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.ndimage import gaussian_filter1d

from maskcontrol.data.synth.curves import ease7, minjerk, smoothstep
from maskcontrol.data.synth.programs import Style
from maskcontrol.data.synth.rig import (
    ANKLE_HEIGHT,
    DT,
    FOOT_HEEL,
    FOOT_TOE,
    FPS,
    GRAVITY,
    LEFT,
    RIGHT,
    SIDES,
    rotate_foot,
    wrap_angle,
)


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

    def __post_init__(self) -> None:
        self._xz = self.xz.tolist()  # plain floats: the planner queries single times thousands of times
        self._heading = self.heading.tolist()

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

    def speed(self, t: float) -> float:
        """Speed (m/s) along the path over the frame that starts at time t."""
        (x0, z0), _ = self.at(t)
        (x1, z1), _ = self.at(t + DT)
        return math.hypot(x1 - x0, z1 - z0) * FPS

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


FootScript = Callable[[FootContext], list[Swing]]  # a scripted segment's swings, given the feet it takes over


@dataclass(frozen=True)
class ScriptSlot:
    """When a segment's foot script runs on the program's timeline."""

    begin: float  # absolute time (s) from which the script owns the feet
    end: float  # absolute time after which the planner may step again
    segment_start: float
    script: FootScript


@dataclass
class FootTrack:
    """Per-frame pose of one foot over the whole timeline (N frames)."""

    ankle: np.ndarray  # (N, 3)
    yaw: np.ndarray  # (N,)
    pitch: np.ndarray  # (N,)
    airborne: np.ndarray  # (N,) bool

    def toe(self, foot: int) -> np.ndarray:
        return self.ankle + rotate_foot(self.yaw, self.pitch, FOOT_TOE[foot])


# ------------------------------------------------------------------------------------------------------------
# Where a foot lands


def ideal_plant(path: Path2D, foot: int, t: float, width: float, toe_out: float) -> Plant:
    """Where a foot stands when the body is at its path pose at time t: beside the path, toes turned out."""
    (x, z), heading = path.at(t)
    side = SIDES[foot]
    return Plant(
        x + side * width * math.cos(heading), z - side * width * math.sin(heading), heading + side * toe_out
    )


def _deviation(a: Plant, b: Plant) -> float:
    turn = (a.yaw - b.yaw + math.pi) % (2.0 * math.pi) - math.pi
    return math.hypot(a.x - b.x, a.z - b.z) + 0.2 * abs(turn)


def _separate(
    target: Plant, other: Plant, foot: int, heading: float, minimum: float, maximum: float
) -> Plant:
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
    speed = path.speed(land)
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


# ------------------------------------------------------------------------------------------------------------
# Per-frame foot poses


def _rolled_ankle(plant: Plant, pitch: np.ndarray, foot: int) -> np.ndarray:
    """Ankle positions (n, 3) of a planted foot rolled by pitch (n,): about the toe if pitch > 0, else the
    heel."""
    pitch = np.atleast_1d(np.asarray(pitch, dtype=np.float64))
    pivot_local = np.where((pitch > 0)[:, None], FOOT_TOE[foot], FOOT_HEEL[foot])  # (n, 3)
    pivot_world = plant.ankle() + rotate_foot(plant.yaw, np.zeros_like(pitch), pivot_local)
    return pivot_world - rotate_foot(plant.yaw, pitch, pivot_local)


def _stance_frames(
    foot: int,
    plant: Plant,
    times: np.ndarray,
    start: float,
    end: float,
    land_pitch: float,
    roll_in: float,
    lift_pitch: float,
    roll_out: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Ankle (n, 3) and pitch (n,) of a stance from `start` (touch-down) to `end` (next lift-off)."""
    duration = end - start
    if roll_in + roll_out > 0.9 * duration:
        scale = 0.9 * duration / (roll_in + roll_out)
        roll_in, roll_out = roll_in * scale, roll_out * scale
    pitch = np.zeros_like(times)
    if roll_in > 0:
        early = times < start + roll_in
        pitch[early] = land_pitch * (1.0 - smoothstep((times[early] - start) / roll_in))
    if roll_out > 0:
        late = times > end - roll_out
        pitch[late] = lift_pitch * smoothstep((times[late] - (end - roll_out)) / roll_out)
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
        ankle = a0 + (a1 - a0) * minjerk(u)[:, None]
        tau = times - swing.t0
        rise_speed = 0.5 * GRAVITY * (swing.t1 - swing.t0)
        ankle[:, 1] += (
            np.maximum(rise_speed * tau - 0.5 * GRAVITY * tau**2, 0.0) + swing.lift * np.sin(np.pi * u) ** 2
        )
        pitch = swing.lift_pitch + (swing.land_pitch - swing.lift_pitch) * smoothstep(u)
    else:
        # The foot leaves and meets the floor almost vertically: travel starts and ends very gently (zero
        # velocity, acceleration and jerk), the lift peaks early, and the toe-off roll unwinds in the first
        # half.
        travel = ease7((u - swing.travel[0]) / (swing.travel[1] - swing.travel[0]))
        ankle = a0 + (a1 - a0) * travel[:, None]
        ankle[:, 1] += swing.lift * np.sin(np.pi * u**swing.skew) ** 2
        unroll, reach_down = smoothstep(2.0 * u), smoothstep(2.0 * u - 1.0)
        pitch = swing.lift_pitch * (1.0 - unroll) + swing.land_pitch * reach_down
        # The foot turns while it travels through the air.
        yaw = swing.start.yaw + float(wrap_angle(swing.end.yaw - swing.start.yaw)) * travel
        return ankle, yaw, pitch
    yaw = swing.start.yaw + float(wrap_angle(swing.end.yaw - swing.start.yaw)) * smoothstep(u)
    return ankle, yaw, pitch


def foot_track(foot: int, swings: list[Swing], initial: Plant, times: np.ndarray) -> FootTrack:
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
                foot,
                plant,
                times[i0:i1],
                stance_start,
                stance_end,
                land_pitch,
                roll_in,
                swing.lift_pitch if swing is not None else 0.0,
                swing.roll_out if swing is not None else 0.0,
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


# ------------------------------------------------------------------------------------------------------------
# The footstep planner


def _step_swing(foot: int, t0: float, start: Plant, end: Plant, gait: Gait, style: Style) -> Swing:
    """A gait step of `foot` lifting off at t0 from `start` to `end`."""
    duration = gait.swing * gait.period
    stance = max(2.0 * gait.period - duration, 0.12)
    distance = math.hypot(end.x - start.x, end.z - start.z)
    lift = gait.lift * style.step_height * float(np.clip(0.35 + distance / 0.6, 0.35, 1.0))
    if distance / duration > 0.2:  # a foot that moves must clear the floor: toe above 5 cm while it travels
        lift = max(lift, 0.085)
    return Swing(
        foot,
        t0,
        t0 + duration,
        start,
        end,
        "step",
        lift,
        gait.lift_pitch,
        gait.land_pitch,
        roll_out=min(0.4 * stance, 0.22),
        roll_in=min(0.2 * stance, 0.12),
        gait=gait.name,
        travel=gait.travel,
        skew=gait.skew,
    )


_BLENDED_GAIT_FIELDS = ("period", "swing", "lift", "lift_pitch", "land_pitch", "width", "place")


def _blended_gait_fields(
    gait_ids: np.ndarray, gaits: Sequence[Gait], sigma: float = 6.0
) -> dict[str, np.ndarray]:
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
    close_gait = Gait("close", period=0.5, swing=0.8, lift=0.09, lift_pitch=0.25, land_pitch=-0.12,
                      width=style.stance_width, place=0.5, bob=0.0, bob_phase=0.1, arm_elbow=0.0, arm_amp=0.0,
                      travel=(0.12, 0.8), skew=0.9)  # fmt: skip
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
            speed = path.speed(t)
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
            target = ideal_plant(
                path, foot, min(land + gait.place * stance, t_end), gait.width, style.toe_out
            )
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
