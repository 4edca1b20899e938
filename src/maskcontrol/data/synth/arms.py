"""Layered arm actions (wave, raise, clap, punch, reach, stretch, drink, throw).

Each is laid over any segment's track (standing, walking, ...) between `start` and `end` seconds: it blends
explicit hand targets and elbow poles in with a smooth envelope, and may add torso and head motion.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from maskcontrol.data.synth.curves import ease_keys, frame_times, keyframes, window
from maskcontrol.data.synth.programs import Action, Style
from maskcontrol.data.synth.rig import DT, LEFT, REST_OFFSETS, RIGHT, SIDES
from maskcontrol.data.synth.track import Track, rest_hands, set_arm
from maskcontrol.motion import skeleton as sk


def _arms_of(action: Action) -> tuple[int, ...]:
    hand = action.get("hand", "right")
    return {"left": (LEFT,), "right": (RIGHT,), "both": (LEFT, RIGHT)}[hand]


def _shoulder_x(arm: int) -> float:
    collar, shoulder = ((sk.LEFT_COLLAR, sk.LEFT_SHOULDER), (sk.RIGHT_COLLAR, sk.RIGHT_SHOULDER))[arm]
    return float(abs(REST_OFFSETS[collar, 0] + REST_OFFSETS[shoulder, 0]))


def arm_wave(track: Track, action: Action, t: np.ndarray, start: float, end: float, style: Style) -> None:
    ramp = 0.45 / style.tempo
    envelope = window(t, start, end, ramp)
    swinging = window(t, start + 0.7 * ramp, end - 0.7 * ramp, 0.2)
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
        set_arm(track, arm, envelope, hand, pole)
    track.follow[:] = envelope + (1 - envelope) * track.follow


_RAISE_POSES = {  # wrist offset from the shoulder and elbow pole, for the left arm (x mirrors for the right)
    "up": (np.array([0.1, 0.5, 0.08]), np.array([1.0, 0.0, -0.4])),
    "forward": (np.array([0.02, 0.02, 0.51]), np.array([0.5, -1.0, 0.0])),
    "side": (np.array([0.5, 0.05, 0.03]), np.array([0.0, -0.5, -1.0])),
}


def _mirror(vector: np.ndarray, arm: int) -> np.ndarray:
    return vector * np.array([SIDES[arm], 1.0, 1.0])


def arm_raise(track: Track, action: Action, t: np.ndarray, start: float, end: float, style: Style) -> None:
    envelope = window(t, start, end, 0.55 / style.tempo)
    hand, pole = _RAISE_POSES[action.get("variant", "up")]
    for arm in _arms_of(action):
        set_arm(track, arm, envelope, _mirror(hand, arm), _mirror(pole, arm))
    track.follow[:] = envelope + (1 - envelope) * track.follow


def arm_clap(track: Track, action: Action, t: np.ndarray, start: float, end: float, style: Style) -> None:
    ramp = 0.4 / style.tempo
    envelope = window(t, start, end, ramp)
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
        set_arm(track, arm, envelope, hand, pole)
    track.follow[:] = envelope + (1 - envelope) * track.follow


def punch_times(action: Action, start: float, style: Style) -> list[tuple[float, int]]:
    """(time, arm) of each punch."""
    count = int(action.get("count", 2))
    period = float(action.get("period", 0.55)) / style.tempo
    arms = _arms_of(action)
    first = int(action.get("first", 0)) % len(arms)
    return [(start + 0.5 / style.tempo + k * period, arms[(first + k) % len(arms)]) for k in range(count)]


def arm_punch(track: Track, action: Action, t: np.ndarray, start: float, end: float, style: Style) -> None:
    envelope = window(t, start, end, 0.4 / style.tempo)
    extension = np.zeros((len(t), 2))
    for moment, arm in punch_times(action, start, style):
        hit = ease_keys(t, [moment, moment + 0.12, moment + 0.2, moment + 0.42], [0.0, 1.0, 1.0, 0.0])
        extension[:, arm] = np.maximum(extension[:, arm], hit)
        track.torso[:, 2] += -SIDES[arm] * 0.28 * hit * style.energy
    for arm in (LEFT, RIGHT):
        side = SIDES[arm]
        guard = np.array([-side * 0.08, 0.06, 0.22])
        strike = np.array([-side * 0.1, 0.06, 0.5])
        hand = guard + extension[:, arm : arm + 1] * (strike - guard)
        set_arm(track, arm, envelope, hand, np.array([side * 0.6, -1.0, -0.1]))
    track.follow[:] = envelope + (1 - envelope) * track.follow
    track.torso[:, 0] += 0.08 * envelope


_REACH_POSES = {
    "forward": (np.array([0.0, 0.02, 0.51]), np.array([0.5, -1.0, 0.0])),
    "up": (np.array([0.06, 0.51, 0.08]), np.array([1.0, 0.0, -0.4])),
    "side": (np.array([0.51, 0.05, 0.05]), np.array([0.0, -0.5, -1.0])),
    "down": (np.array([-0.05, -0.38, 0.34]), np.array([0.5, 0.0, -1.0])),
}


def arm_reach(track: Track, action: Action, t: np.ndarray, start: float, end: float, style: Style) -> None:
    envelope = window(t, start, end, 0.6 / style.tempo)
    direction = action.get("variant", "forward")
    hand, pole = _REACH_POSES[direction]
    (arm,) = _arms_of(action)
    side = SIDES[arm]
    set_arm(track, arm, envelope, _mirror(hand, arm), _mirror(pole, arm))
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
    envelope = window(t, start, end, ramp)
    variant = action.get("variant", "up_side")
    if variant == "out":
        hand, pole = _RAISE_POSES["side"]
        track.torso[:, 0] -= 0.1 * envelope
        track.head[:, 0] -= 0.1 * envelope
    else:
        hand, pole = np.array([0.08, 0.51, 0.02]), np.array([1.0, 0.0, -0.4])
        if variant == "up_side":
            inner = window(t, start + ramp, end - ramp, 0.3)
            cycles = max(1, int(action.get("count", 1)))
            phase = np.clip((t - start - ramp) / max(end - start - 2 * ramp, 1e-6), 0.0, 1.0)
            first = float(action.get("first_side", 1.0))
            track.torso[:, 1] += first * 0.3 * style.energy * np.sin(2 * np.pi * cycles * phase) * inner
        else:
            track.torso[:, 0] -= 0.12 * envelope
            track.head[:, 0] -= 0.15 * envelope
    for arm in (LEFT, RIGHT):
        set_arm(track, arm, envelope, _mirror(hand, arm), _mirror(pole, arm))
    track.follow[:] = envelope + (1 - envelope) * track.follow


def arm_drink(track: Track, action: Action, t: np.ndarray, start: float, end: float, style: Style) -> None:
    ramp = 0.6 / style.tempo
    envelope = window(t, start, end, ramp)
    (arm,) = _arms_of(action)
    side = SIDES[arm]
    set_arm(track, arm, envelope, np.array([-side * 0.16, 0.1, 0.15]), np.array([side * 0.6, -1.0, 0.1]))
    track.head[:, 0] -= 0.25 * window(t, start + ramp, end - ramp, 0.25)
    track.follow[:] = envelope + (1 - envelope) * track.follow


def arm_throw(track: Track, action: Action, t: np.ndarray, start: float, end: float, style: Style) -> None:
    (arm,) = _arms_of(action)
    side = SIDES[arm]
    rest = rest_hands(style)[arm]
    tempo = style.tempo
    key_t = start + np.array([0.0, 0.5, 0.72, 0.95, 1.5]) / tempo
    hands = np.stack(
        [rest, [side * 0.15, 0.22, -0.3], [side * 0.05, 0.22, 0.45], [-side * 0.08, -0.3, 0.35], rest]
    )
    poles = np.stack(
        [
            [side, -0.2, -1.0],
            [side, 0.2, -0.6],
            [side * 0.5, -0.5, -0.5],
            [side * 0.3, -1.0, 0.3],
            [side, -0.2, -1.0],
        ]
    )
    envelope = window(t, key_t[0], key_t[-1], 0.2)
    set_arm(track, arm, envelope, keyframes(t, key_t, hands), keyframes(t, key_t, poles))
    track.torso[:, 2] += keyframes(t, key_t, np.array([0.0, side * 0.4, -side * 0.3, -side * 0.35, 0.0]))
    track.torso[:, 0] += keyframes(t, key_t, np.array([0.0, -0.08, 0.15, 0.25, 0.0]))
    track.follow[:] = envelope + (1 - envelope) * track.follow


# An arm action writes into a track (track, action, times (n,), start (s), end (s), style).
ArmAction = Callable[[Track, Action, np.ndarray, float, float, Style], None]
ARM_ACTIONS: dict[str, ArmAction] = {
    "wave": arm_wave,
    "raise": arm_raise,
    "clap": arm_clap,
    "punch": arm_punch,
    "reach": arm_reach,
    "stretch": arm_stretch,
    "drink": arm_drink,
    "throw": arm_throw,
}
ARM_KINDS = tuple(ARM_ACTIONS)


def apply_arm_action(track: Track, arms: Action, style: Style, rng: np.random.Generator) -> Track:
    """Lay an arm action over a track, active from params `start` to `n - end` seconds (defaults 0.25 s)."""
    t = frame_times(track.n)
    start = float(arms.get("start", 0.25))
    end = track.n * DT - float(arms.get("end", 0.25))
    ARM_ACTIONS[arms.kind](track, arms, t, start, end, style)
    return track
