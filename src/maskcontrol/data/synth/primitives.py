"""Motion primitives: the body motion kinds (walk, jog, run, turn, stand, squat, sit, bend, kick, jump, ...).

Each primitive writes the `Track` of its segment: path velocities and turn rate, pelvis, torso, head and arm
channels, the gait of locomotion, and for kicks, jumps and hops a script that takes over the feet. An arm
action done standing is a primitive too (`gen_arm_only`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from maskcontrol.data.synth.arms import ARM_KINDS, apply_arm_action
from maskcontrol.data.synth.curves import ease_keys, frame_times, hermite, keyframes, smoothstep, window
from maskcontrol.data.synth.feet import FootContext, FootScript, Gait, Plant, Swing, ideal_plant
from maskcontrol.data.synth.programs import LOCOMOTION_KINDS, Action, Style, settle_seconds
from maskcontrol.data.synth.rig import (
    ANKLE_HEIGHT,
    DT,
    GRAVITY,
    LEFT,
    RIGHT,
    SIDES,
    hanging_arm_pose,
    heading_forward,
    heading_left,
    jump_flight,
    rot_y,
    wrap_angle,
)
from maskcontrol.data.synth.track import Track, neutral_track, set_arm, set_arms


@dataclass(frozen=True)
class SegmentContext:
    """What a primitive knows about its place in the program."""

    after_locomotion: bool  # the previous segment moved the feet (give the stance time to settle)
    index: int
    count: int


# A primitive writes the track of one segment: (action, frames, style, rng, context) -> Track.
Primitive = Callable[[Action, int, Style, np.random.Generator, SegmentContext], Track]


# ------------------------------------------------------------------------------------------------------------
# Locomotion


def _bell_rate(n: int, total: float, start: float = 0.0, end: float = 1.0) -> np.ndarray:
    """A rate (n,) whose integral over the segment is `total`, shaped sin^2 over [start, end] (fractions)."""
    u = (np.arange(n) + 0.5) / n
    shape = np.where(
        (u >= start) & (u <= end), np.sin(np.pi * np.clip((u - start) / (end - start), 0, 1)) ** 2, 0.0
    )
    return total * shape / max(shape.sum() * DT, 1e-9)


def _walk_gait(speed: float, style: Style) -> Gait:
    period = 0.55 * (1.3 / speed) ** 0.4 / style.cadence
    return Gait("walk", period=period, swing=0.78, lift=0.10, lift_pitch=0.55, land_pitch=-0.28,
                width=style.stance_width, place=0.45, bob=0.022, bob_phase=0.1, arm_elbow=style.elbow + 0.1,
                arm_amp=0.32, max_step=0.9)  # fmt: skip


def _jog_gait(speed: float, style: Style) -> Gait:
    period = 0.37 * (2.5 / speed) ** 0.3 / style.cadence**0.5
    swing = 1.18 + 0.04 * (speed - 2.0)  # the stance shortens as the speed grows (about 0.27 s at 2.5 m/s)
    return Gait("jog", period=period, swing=swing, lift=0.20, lift_pitch=0.6, land_pitch=-0.12,
                width=0.75 * style.stance_width, place=0.42, bob=0.035, bob_phase=0.39, arm_elbow=1.3,
                arm_amp=0.5, max_step=1.25, travel=(0.06, 0.93))  # fmt: skip


def _run_gait(speed: float, style: Style) -> Gait:
    period = 0.33 * (4.0 / speed) ** 0.3 / style.cadence**0.5
    swing = 1.26 + 0.05 * (speed - 3.0)  # contact about 0.22 s at 3 m/s, 0.19 s at 5 m/s
    return Gait("run", period=period, swing=swing, lift=0.30, lift_pitch=0.7, land_pitch=-0.08,
                width=0.6 * style.stance_width, place=0.4, bob=0.045, bob_phase=0.34, arm_elbow=1.5,
                arm_amp=0.7, max_step=1.75, travel=(0.06, 0.93))  # fmt: skip


def gen_locomotion(
    action: Action, n: int, style: Style, rng: np.random.Generator, ctx: SegmentContext
) -> Track:
    """walk / jog / run (straight, curve, circle, zigzag), walk_backward, sidestep, turn_in_place,
    walk_turn."""
    track = neutral_track(n, style)
    kind = action.kind
    t = frame_times(n)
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
        gait = Gait("back", period=period, swing=0.75, lift=0.11, lift_pitch=0.12, land_pitch=0.12,
                    width=style.stance_width, place=0.5, bob=0.012, bob_phase=0.1,
                    arm_elbow=style.elbow + 0.1, arm_amp=0.2, travel=(0.15, 0.72), skew=1.0,
                    max_step=0.65)  # fmt: skip
        track.v_fwd[:] = -speed
        track.height[:] = style.stand_height - 0.02
        track.torso[:, 0] -= 0.03
    elif kind == "sidestep":
        side = float(action.get("side", 1.0))
        period = float(np.clip(0.2 / max(speed, 1e-3), 0.42, 0.62)) / style.cadence
        gait = Gait("side", period=period, swing=0.72, lift=0.1, lift_pitch=0.1, land_pitch=-0.05,
                    width=1.15 * style.stance_width, place=0.5, bob=0.008, bob_phase=0.1,
                    arm_elbow=style.elbow, arm_amp=0.04, first=LEFT if side > 0 else RIGHT,
                    travel=(0.12, 0.78), skew=0.9, max_apart=0.6, max_step=0.3)  # fmt: skip
        track.v_lat[:] = side * speed
        track.height[:] = style.stand_height - 0.02
    elif kind == "turn_in_place":
        gait = Gait("turn", period=0.5 / style.cadence, swing=0.7, lift=0.09, lift_pitch=0.1,
                    land_pitch=-0.05, width=style.stance_width, place=0.5, bob=0.006, bob_phase=0.1,
                    arm_elbow=style.elbow, arm_amp=0.05, first=LEFT if turn_total > 0 else RIGHT,
                    skip_small=True, travel=(0.12, 0.78), skew=0.9, max_step=0.5)  # fmt: skip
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


# ------------------------------------------------------------------------------------------------------------
# Standing, squats, sitting, bending


def gen_stand(action: Action, n: int, style: Style, rng: np.random.Generator, ctx: SegmentContext) -> Track:
    """Standing: weight shifts and breathing; variants: look around, hands on hips, arms crossed."""
    track = neutral_track(n, style)
    t = frame_times(n)
    shift_period = float(rng.uniform(2.0, 5.0))
    shift = float(rng.uniform(0.008, 0.03)) * np.sin(2 * np.pi * t / shift_period + rng.uniform(0, 2 * np.pi))
    track.offset[:, 0] = shift * window(t, 0.0, n * DT, 0.6)
    track.tilt[:, 1] += -0.5 * track.offset[:, 0]
    breathing = 0.015 * np.sin(2 * np.pi * t / rng.uniform(3.0, 4.5) + rng.uniform(0, 2 * np.pi))
    track.torso[:, 0] += breathing
    pose = action.get("pose", "idle")
    if pose == "look":
        first = float(action.get("first_side", 1.0))
        keys_t = np.linspace(0.1, 0.9, 5) * n * DT
        yaw = np.array([0.0, first * 0.65, first * 0.1, -first * 0.65, 0.0]) * style.energy
        track.head[:, 2] += keyframes(t, keys_t, yaw)
        track.torso[:, 2] += 0.3 * keyframes(t, keys_t, yaw)
    elif pose in ("hips", "crossed"):
        envelope = window(t, 0.05 * n * DT, 0.95 * n * DT, min(0.6, 0.25 * n * DT))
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


def _squat_like(
    track: Track, amount: np.ndarray, drop: float, back: float, lean: float, style: Style
) -> None:
    """Lower the body by amount (n,) in [0, 1]: pelvis down and back, torso leaning forward, head up."""
    track.height[:] = style.stand_height - drop * amount
    track.offset[:, 1] -= back * amount
    track.tilt[:, 0] += 0.35 * lean * amount
    track.torso[:, 0] += 0.65 * lean * amount
    track.head[:, 0] -= 0.6 * lean * amount


def gen_squat(action: Action, n: int, style: Style, rng: np.random.Generator, ctx: SegmentContext) -> Track:
    """Squats (repetitions) and crouches (down, hold, maybe back up)."""
    track = neutral_track(n, style)
    t = frame_times(n)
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
    amount = ease_keys(t, keys_t, keys_v)
    if action.kind == "crouch":
        _squat_like(track, amount, 0.36 + 0.12 * depth, 0.16, 0.75, style)
        hands = np.array([[-0.04, -0.36, 0.28], [0.04, -0.36, 0.28]])
        poles = np.array([[1.0, -0.3, 0.2], [-1.0, -0.3, 0.2]])
        set_arms(track, smoothstep(amount / 0.7), hands, poles, follow=0.0)
    else:
        _squat_like(track, amount, 0.22 + 0.2 * depth, 0.1 + 0.08 * depth, 0.35 + 0.3 * depth, style)
        arms = action.get("arms", "forward")
        if arms == "forward":
            hands = np.array([[-0.04, -0.02, 0.5], [0.04, -0.02, 0.5]])
            poles = np.array([[0.3, -1.0, 0.0], [-0.3, -1.0, 0.0]])
            set_arms(track, smoothstep(amount / 0.8), hands, poles, follow=0.0)
        elif arms == "hips":
            hands = np.array([[-0.06, -0.42, -0.02], [0.06, -0.42, -0.02]])
            poles = np.array([[1.0, 0.0, -0.3], [-1.0, 0.0, -0.3]])
            set_arms(track, window(t, 0.0, n * DT, 0.5), hands, poles, follow=1.0)
    return track


def gen_sit(action: Action, n: int, style: Style, rng: np.random.Generator, ctx: SegmentContext) -> Track:
    """Sit down on an implied chair, stand up from it, or both."""
    track = neutral_track(n, style)
    t = frame_times(n)
    mode = action.get("mode", "down_up")
    move = 1.5 / style.tempo
    if mode == "down":
        amount = ease_keys(t, [0.2, 0.2 + move], [0.0, 1.0])
    elif mode == "up":
        end = n * DT - 0.3
        amount = ease_keys(t, [end - move, end], [1.0, 0.0])
    else:
        hold = float(action.get("hold", 1.0))
        amount = ease_keys(t, [0.2, 0.2 + move, 0.2 + move + hold, 0.2 + 2 * move + hold], [0, 1, 1, 0])
    seat = float(action.get("seat", 0.5))
    track.height[:] = style.stand_height - (style.stand_height - seat) * amount
    track.offset[:, 1] -= 0.34 * amount
    transit = 4.0 * amount * (1.0 - amount)  # lean forward while getting down / up
    track.torso[:, 0] += 0.1 * amount + 0.35 * transit
    track.tilt[:, 0] += 0.05 * amount + 0.25 * transit
    track.head[:, 0] -= 0.3 * transit
    hands = np.array([[-0.06, -0.4, 0.3], [0.06, -0.4, 0.3]])
    poles = np.array([[1.0, -0.2, -0.4], [-1.0, -0.2, -0.4]])
    set_arms(track, smoothstep(amount / 0.8), hands, poles, follow=0.0)
    return track


def gen_bend(action: Action, n: int, style: Style, rng: np.random.Generator, ctx: SegmentContext) -> Track:
    """Bend over (hands hanging) or pick something up from the floor (knees bend too)."""
    track = neutral_track(n, style)
    t = frame_times(n)
    down, up = 1.0 / style.tempo, 0.9 / style.tempo
    hold = float(action.get("hold", 0.8))
    amount = ease_keys(t, [0.2, 0.2 + down, 0.2 + down + hold, 0.2 + down + hold + up], [0, 1, 1, 0])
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
    set_arms(track, smoothstep(amount / 0.6), hands, poles, follow=0.0)
    return track


# ------------------------------------------------------------------------------------------------------------
# Kicks, jumps and hops: scripts that take over the feet


def _hand_feet_to_script(track: Track, script: FootScript, first: float, last: float) -> Track:
    """Let `script` own the feet from 0.05 s before `first` to 0.05 s after `last` (segment seconds)."""
    track.script = script
    track.script_start = first - 0.05
    track.script_end = last + 0.05
    return track


def _named_and_other_leg(action: Action) -> tuple[int, int]:
    """The leg an action names in its `side` parameter ('left' by default) and the other leg."""
    named = LEFT if action.get("side", "left") == "left" else RIGHT
    return named, 1 - named


def _kick_point(
    ankle: np.ndarray,
    fwd: np.ndarray,
    left: np.ndarray,
    side: float,
    forward_m: float,
    up_m: float,
    inward_m: float,
) -> np.ndarray:
    """A point (3,) ahead of, above and inward of a planted ankle (3,); fwd, left (2,) as (x, z)."""
    offset = fwd * forward_m - left * side * inward_m
    return ankle + np.array([offset[0], up_m, offset[1]])


def gen_kick(action: Action, n: int, style: Style, rng: np.random.Generator, ctx: SegmentContext) -> Track:
    """Front kicks with one leg while standing on the other."""
    track = neutral_track(n, style)
    t = frame_times(n)
    leg, support = _named_and_other_leg(action)
    count = int(action.get("count", 1))
    height = float(action.get("height", 0.6)) * min(style.energy, 1.1)
    tempo = style.tempo
    start = settle_seconds(ctx.after_locomotion) + 0.2
    phases = (
        np.array([0.0, 0.3, 0.48, 0.58, 0.76, 1.06]) / tempo
    )  # lift, chamber, extend, hold, retract, down
    kick_starts = [start + k * (phases[-1] + 0.2) for k in range(count)]
    end = kick_starts[-1] + phases[-1]
    shift = window(t, start - 0.3, end + 0.3, 0.3)
    track.offset[:, 0] += SIDES[support] * 0.055 * shift
    track.height[:] -= 0.025 * shift
    extension = np.zeros(n)
    for k0 in kick_starts:
        extension = np.maximum(extension, ease_keys(t, k0 + phases[[1, 2, 3, 4]], [0.0, 1.0, 1.0, 0.0]))
    track.torso[:, 0] -= 0.2 * extension
    track.tilt[:, 0] -= 0.1 * extension
    hands = np.zeros((2, 3))
    for arm in (LEFT, RIGHT):
        hands[arm] = [SIDES[arm] * 0.22, -0.3, 0.18]
    poles = np.array([[0.6, -0.8, -0.2], [-0.6, -0.8, -0.2]])
    set_arms(track, shift, hands, poles, follow=0.5)

    # (forward, up, inward) of the kicking ankle from its plant at chamber, extension, hold and retraction (m)
    reach = ((0.24, 0.42, 0.02), (0.62, height, 0.05), (0.64, height + 0.02, 0.05), (0.24, 0.42, 0.02))

    def script(feet: FootContext) -> list[Swing]:
        swings = []
        plant = feet.plants[leg]
        for k0 in kick_starts:
            base = feet.start + k0
            key_t = base + phases
            _, heading = feet.path.at(base)
            fwd, left = heading_forward(np.array(heading)), heading_left(np.array(heading))
            ankle0 = plant.ankle()
            points = [_kick_point(ankle0, fwd, left, SIDES[leg], *offsets) for offsets in reach]
            keys = np.stack([ankle0, *points, ankle0])  # (6, 3) lift, chamber, extend, hold, retract, down
            pitches = np.array([0.0, 0.35, 0.75, 0.75, 0.35, 0.0])

            def path(times: np.ndarray, key_t=key_t, keys=keys, pitches=pitches, yaw=plant.yaw) -> tuple:
                return (
                    keyframes(times, key_t, keys),
                    np.full(len(times), yaw),
                    keyframes(times, key_t, pitches),
                )

            swings.append(Swing(leg, key_t[0], key_t[-1], plant, plant, "custom", path=path))
        return swings

    return _hand_feet_to_script(track, script, start, end)


def _ballistic_profile(
    jumps: Sequence[tuple[float, float, float, float, float]],
    rise_speed: float,
    h0: float,
    bottom: float,
    takeoff: float,
    times: np.ndarray,
) -> np.ndarray:
    """Pelvis height (n,) through a series of jumps (start, crouched, takeoff, landing, absorbed) with
    rebounds."""
    height = np.full(len(times), h0)
    for k, (t_s, t_c, t_to, t_land, t_ab) in enumerate(jumps):
        rebound_from = k > 0 and abs(jumps[k - 1][4] - t_s) < 1e-9
        if not rebound_from:
            m = (times >= t_s) & (times < t_c)
            height[m] = hermite(times[m], t_s, t_c, h0, bottom, 0.0, 0.0)
            m = (times >= t_c) & (times < t_to)
            height[m] = hermite(times[m], t_c, t_to, bottom, takeoff, 0.0, rise_speed)
        else:
            m = (times >= t_s) & (times < t_to)
            height[m] = hermite(times[m], t_s, t_to, bottom, takeoff, 0.0, rise_speed)
        m = (times >= t_to) & (times < t_land)
        tau = times[m] - t_to
        height[m] = takeoff + rise_speed * tau - 0.5 * GRAVITY * tau**2
        m = (times >= t_land) & (times < t_ab)
        height[m] = hermite(times[m], t_land, t_ab, takeoff, bottom, -rise_speed, 0.0)
        rebound_next = k + 1 < len(jumps) and abs(jumps[k + 1][0] - t_ab) < 1e-9
        if not rebound_next:
            recover = t_ab + 0.4
            m = (times >= t_ab) & (times < recover)
            height[m] = hermite(times[m], t_ab, recover, bottom, h0, 0.0, 0.0)
    return height


def _jump_times(
    start: float, count: int, crouch: float, push: float, flight: float, absorb: float, rebound: bool
) -> list[tuple[float, float, float, float, float]]:
    """(start, crouched, take-off, landing, absorbed) times of `count` jumps; rebounds skip the crouch."""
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
    track = neutral_track(n, style)
    t = frame_times(n)
    count = int(action.get("count", 1))
    rise = float(action.get("height", 0.25))
    distance = float(action.get("distance", 0.0))
    turn = float(action.get("angle", 0.0))
    rise_speed, flight = jump_flight(rise)
    crouch, push, absorb = 0.4 / style.tempo, 0.2, 0.24
    rebound = bool(action.get("rebound", count > 1))
    jumps = _jump_times(settle_seconds(ctx.after_locomotion), count, crouch, push, flight, absorb, rebound)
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
    for _, t_c, t_to, t_land, t_ab in jumps:
        key_t += [t_c, t_to, 0.5 * (t_to + t_land), t_land, t_ab]
        key_swing += [-0.7, 1.5, 1.8, 0.9, 0.2]
    key_t.append(jumps[-1][4] + 0.4)
    key_swing.append(0.0)
    swing = keyframes(t, key_t, np.array(key_swing) * style.energy)
    envelope = window(t, key_t[0], key_t[-1], 0.2)
    for arm in (LEFT, RIGHT):
        hand, pole = hanging_arm_pose(swing, style.arm_out + 0.1, style.elbow + 0.2, arm)
        set_arm(track, arm, envelope, hand, pole)
    track.follow[:] = (1 - envelope) * track.follow
    velocity = distance / (0.5 * push + flight + 0.5 * absorb)
    for _, t_c, t_to, t_land, t_ab in jumps:
        ramp_up = smoothstep((t - t_c) / push)
        ramp_down = 1.0 - smoothstep((t - t_land) / absorb)
        inside = (t >= t_c) & (t < t_ab)
        track.extra_fwd += np.where(inside, velocity * ramp_up * ramp_down, 0.0)
        track.extra_turn += np.where((t >= t_to) & (t < t_land), turn / flight, 0.0)
    tuck = 0.05 + 0.08 * min(rise / 0.4, 1.0)

    def script(feet: FootContext) -> list[Swing]:
        swings = []
        plants = list(feet.plants)
        for _, t_c, t_to, t_land, t_ab in jumps:
            xz0, heading0 = feet.path.at(feet.start + t_c)
            xz1, heading1 = feet.path.at(feet.start + t_ab)
            rotation = rot_y(np.array(heading1 - heading0))
            for foot in (LEFT, RIGHT):
                plant = plants[foot]
                rel = rotation @ np.array([plant.x - xz0[0], 0.0, plant.z - xz0[1]])
                end = Plant(float(xz1[0] + rel[0]), float(xz1[1] + rel[2]), plant.yaw + heading1 - heading0)
                swings.append(
                    Swing(
                        foot,
                        feet.start + t_to,
                        feet.start + t_land,
                        plant,
                        end,
                        "jump",
                        tuck,
                        lift_pitch=0.6,
                        land_pitch=0.35,
                        roll_out=push + 0.04,
                        roll_in=0.14,
                    )
                )
                plants[foot] = end
        return swings

    return _hand_feet_to_script(track, script, jumps[0][1], jumps[-1][4])


def gen_hop(action: Action, n: int, style: Style, rng: np.random.Generator, ctx: SegmentContext) -> Track:
    """Hops on one leg (the other held up behind), in place or forward."""
    track = neutral_track(n, style)
    t = frame_times(n)
    support, raised = _named_and_other_leg(action)
    count = int(action.get("count", 3))
    rise = float(action.get("height", 0.1))
    distance = float(action.get("distance", 0.0))
    rise_speed, flight = jump_flight(rise)
    lift_start = settle_seconds(ctx.after_locomotion)
    lift_time = 0.4 / style.tempo
    crouch, push, absorb = 0.2, 0.14, 0.16
    jumps = _jump_times(lift_start + lift_time, count, crouch, push, flight, absorb, True)
    lower_start = jumps[-1][4] + 0.3
    lower_end = lower_start + 0.4 / style.tempo
    on_one_leg = window(t, lift_start - 0.15, lower_end, 0.4)
    h0 = style.stand_height - 0.045 * on_one_leg
    base_height = _ballistic_profile(
        jumps, rise_speed, style.stand_height - 0.045, style.stand_height - 0.11, style.stand_height - 0.02, t
    )
    track.height[:] = np.where((t >= jumps[0][0]) & (t < jumps[-1][4] + 0.4), base_height, h0)
    track.offset[:, 0] += SIDES[support] * 0.8 * style.stance_width * on_one_leg
    track.tilt[:, 1] += SIDES[support] * 0.05 * on_one_leg
    track.torso[:, 1] -= SIDES[support] * 0.08 * on_one_leg
    track.torso[:, 0] += 0.08 * on_one_leg
    hands = np.array([[0.25, -0.3, 0.12], [-0.25, -0.3, 0.12]])
    poles = np.array([[0.7, -0.7, -0.2], [-0.7, -0.7, -0.2]])
    set_arms(track, on_one_leg, hands, poles, follow=0.5)
    velocity = distance / (0.5 * push + flight + 0.5 * absorb)
    for _, t_c, _, t_land, t_ab in jumps:
        inside = (t >= t_c) & (t < t_ab)
        ramp = smoothstep((t - t_c) / push) * (1.0 - smoothstep((t - t_land) / absorb))
        track.extra_fwd += np.where(inside, velocity * ramp, 0.0)
    bounce_grid = t.copy()
    bounce = track.height - h0  # (n,) the hop's vertical motion, the raised foot rides it

    def script(feet: FootContext) -> list[Swing]:
        swings = []
        plant = feet.plants[support]
        for _, t_c, t_to, t_land, t_ab in jumps:
            xz0, _ = feet.path.at(feet.start + t_c)
            xz1, _ = feet.path.at(feet.start + t_ab)
            end = plant.moved(float(xz1[0] - xz0[0]), float(xz1[1] - xz0[1]))
            swings.append(
                Swing(
                    support,
                    feet.start + t_to,
                    feet.start + t_land,
                    plant,
                    end,
                    "jump",
                    0.03,
                    lift_pitch=0.45,
                    land_pitch=0.3,
                    roll_out=push + 0.03,
                    roll_in=0.1,
                )
            )
            plant = end
        start_plant = feet.plants[raised]
        end_plant = ideal_plant(feet.path, raised, feet.start + lower_end, style.stance_width, style.toe_out)
        t0, t1 = feet.start + lift_start, feet.start + lower_end
        side = SIDES[raised]

        ramp = 0.4 / style.tempo

        def path(times: np.ndarray) -> tuple:
            # Up first, then back (and the reverse on the way down): the toe leaves the floor vertically.
            xz, heading = feet.path.frames(times)
            held_xz = (
                xz
                + heading_left(heading) * (side * 0.7 * style.stance_width)
                - heading_forward(heading) * 0.22
            )
            ride = np.interp(times - feet.start, bounce_grid, bounce)
            moved = smoothstep((times - t0 - ramp) / max(t1 - t0 - 2 * ramp, 1e-6))[:, None]
            base = (1 - moved) * start_plant.ankle()[[0, 2]] + moved * end_plant.ankle()[[0, 2]]
            up = window(times, t0, t1, ramp)
            back = window(times, t0 + 0.35 * ramp, t1 - 0.35 * ramp, 0.65 * ramp)[:, None]
            horizontal = (1 - back) * base + back * held_xz
            height = ANKLE_HEIGHT + up * (0.3 + ride)
            ankle = np.stack([horizontal[:, 0], height, horizontal[:, 1]], -1)
            yaw = start_plant.yaw + float(wrap_angle(end_plant.yaw - start_plant.yaw)) * moved[:, 0]
            return ankle, yaw, 0.7 * up

        swings.append(Swing(raised, t0, t1, start_plant, end_plant, "custom", path=path))
        return swings

    return _hand_feet_to_script(track, script, lift_start, lower_end)


# ------------------------------------------------------------------------------------------------------------
# Arm actions done standing, and the table of primitives


def gen_arm_only(
    action: Action, n: int, style: Style, rng: np.random.Generator, ctx: SegmentContext
) -> Track:
    """An arm action done standing."""
    return apply_arm_action(gen_stand(Action("stand"), n, style, rng, ctx), action, style, rng)


PRIMITIVES: dict[str, Primitive] = {  # body action kind -> its primitive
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
MOTION_KINDS = tuple(PRIMITIVES)
