"""Motion programs: the data types (Style, Action, Segment, Program) and how random programs are drawn.

A clip is a *program*: 1-4 segments in sequence (walk, turn, jump, wave, ...; legs and arms may do different
things), drawn from a per-clip seeded generator together with a body *style* (height, step length, cadence,
arm swing, posture). `sample_program` picks the kinds, `sample_action` / `sample_arm_action` their parameters
and how long their segments may last, and the segment lengths are fitted to HumanML3D's clip lengths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from maskcontrol.data.synth.rig import DT, FPS, jump_flight
from maskcontrol.motion import skeleton as sk

# Body action kinds that travel or turn in a gait (the feet step); every other kind stands its ground.
LOCOMOTION_KINDS = ("walk", "jog", "run", "walk_backward", "sidestep", "turn_in_place", "walk_turn")
MAX_CLIP_FRAMES = sk.MAX_FRAMES + 1  # joint frames; the features have one frame less
MIN_CLIP_FRAMES = sk.MIN_FRAMES + 1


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
    """One thing a body does: a kind and its parameters.

    The kind is one of `primitives.MOTION_KINDS` for a segment's body action, one of `arms.ARM_KINDS` for an
    arm action layered on top."""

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
    """A clip to synthesize: its segments in order and the performer's style."""

    segments: tuple[Segment, ...]
    style: Style

    @property
    def frames(self) -> int:
        return sum(segment.frames for segment in self.segments)


# ------------------------------------------------------------------------------------------------------------
# Random programs

_BODY_WEIGHTS: dict[str, float] = {
    "walk": 14.0,
    "jog": 4.0,
    "run": 4.0,
    "walk_backward": 3.0,
    "sidestep": 3.0,
    "turn_in_place": 3.0,
    "stand": 2.0,
    "squat": 2.5,
    "crouch": 1.5,
    "sit": 2.5,
    "bend": 2.5,
    "kick": 3.0,
    "jump": 4.0,
    "hop": 2.0,
    "wave": 3.0,
    "raise": 3.0,
    "clap": 2.0,
    "punch": 3.0,
    "reach": 2.0,
    "stretch": 1.5,
    "drink": 1.2,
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


def settle_seconds(after_locomotion: bool) -> float:
    """Seconds a segment waits before it moves the feet: the stance settles after locomotion."""
    return 0.25 + (0.75 if after_locomotion else 0.0)


def _jump_seconds(action: Action, style: Style, settle: float) -> float:
    """Seconds a jump segment needs (the timing of `primitives.gen_jump`)."""
    count = int(action.get("count", 1))
    _, flight = jump_flight(float(action.get("height", 0.25)))
    rebound = bool(action.get("rebound", count > 1))
    per_jump = 0.2 + flight + 0.24
    pauses = 0.0 if rebound else (count - 1) * (0.55 + 0.4 / style.tempo)
    total = 0.4 / style.tempo + count * per_jump + pauses
    return settle + total + 0.6


def _hop_seconds(action: Action, style: Style, settle: float) -> float:
    """Seconds a hop segment needs (the timing of `primitives.gen_hop`)."""
    count = int(action.get("count", 3))
    _, flight = jump_flight(float(action.get("height", 0.1)))
    return settle + 0.4 / style.tempo + 0.2 + count * (0.14 + flight + 0.16) + 0.3 + 0.4 / style.tempo + 0.3


def sample_action(
    kind: str, rng: np.random.Generator, style: Style, *, first: bool, last: bool, after_locomotion: bool
) -> tuple[Action, float, float]:
    """Random parameters for an action of `kind`, and the (min, max) seconds its segment may last."""
    settle = settle_seconds(after_locomotion)
    tempo = style.tempo
    if kind == "walk":
        path = _pick(rng, {"straight": 10.0, "curve": 4.0, "circle": 2.0, "zigzag": 2.0})
        u = rng.random()
        speed = float(
            rng.uniform(0.75, 1.0)
            if u < 0.25
            else rng.uniform(1.0, 1.45)
            if u < 0.75
            else rng.uniform(1.45, 1.75)
        )
        if path == "circle":
            return (
                Action(kind, {"speed": speed, "path": path, "angle": _sign(rng) * 2 * np.pi}),
                max(5.5, 2 * np.pi * 0.9 / speed),
                9.6,
            )
        if path == "curve":
            return (
                Action(
                    kind,
                    {"speed": speed, "path": path, "angle": _sign(rng) * math.radians(rng.uniform(45, 160))},
                ),
                2.5,
                7.5,
            )
        if path == "zigzag":
            return (
                Action(
                    kind,
                    {
                        "speed": speed,
                        "path": path,
                        "legs": int(rng.integers(3, 6)),
                        "amplitude": float(rng.uniform(0.45, 0.8)),
                        "first_side": _sign(rng),
                    },
                ),
                4.5,
                9.6,
            )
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
        magnitude = float(
            rng.choice(
                [45.0, 90.0, 90.0, 135.0, 180.0, 180.0, 360.0]
                if kind == "turn_in_place"
                else [45.0, 90.0, 90.0, 90.0, 135.0, 180.0]
            )
        )
        angle = _sign(rng) * math.radians(magnitude + rng.uniform(-10.0, 10.0))
        if kind == "walk_turn":
            return (
                Action(kind, {"angle": angle, "speed": float(rng.uniform(0.8, 1.2))}),
                1.4 + 0.4 * abs(angle),
                3.0 + 0.3 * abs(angle),
            )
        return Action(kind, {"angle": angle}), 1.0 + 0.35 * abs(angle), 2.2 + 0.4 * abs(angle)
    if kind == "stand":
        pose = _pick(rng, {"idle": 5.0, "look": 2.5, "hips": 1.2, "crossed": 1.3})
        params = {"pose": pose, "first_side": _sign(rng)}
        return (
            Action(kind, params),
            {"idle": (1.0, 4.0), "look": (3.0, 6.0)}.get(pose, (2.5, 5.0))[0],
            {"idle": (1.0, 4.0), "look": (3.0, 6.0)}.get(pose, (2.5, 5.0))[1],
        )
    if kind == "squat":
        count = int(rng.choice([1, 1, 2, 2, 3]))
        hold = float(rng.uniform(0.0, 0.5))
        arms = _pick(rng, {"forward": 4.5, "hips": 1.5, "natural": 4.0})
        need = 0.2 + count * (1.45 / tempo + hold) + (count - 1) * 0.15 + 0.4
        return (
            Action(kind, {"count": count, "depth": float(rng.uniform(0.5, 1.0)), "hold": hold, "arms": arms}),
            need,
            need + 1.0,
        )
    if kind == "crouch":
        hold = float(rng.uniform(0.5, 2.0))
        stay = last and rng.random() < 0.4
        need = 0.2 + 0.75 / tempo + hold + (0.3 if stay else 0.7 / tempo + 0.4)
        return (
            Action(kind, {"depth": float(rng.uniform(0.5, 1.0)), "hold": hold, "stay_down": stay}),
            need,
            need + 1.0,
        )
    if kind == "sit":
        modes = {"down_up": 6.0} | ({"down": 2.0} if last else {}) | ({"up": 2.0} if first else {})
        mode = _pick(rng, modes)
        hold = float(rng.uniform(0.8, 3.0))
        need = {
            "down": 0.2 + 1.5 / tempo + 0.5,
            "up": 1.5 / tempo + 0.8,
            "down_up": 0.2 + 3.0 / tempo + hold + 0.4,
        }[mode]
        return (
            Action(kind, {"mode": mode, "hold": hold, "seat": float(rng.uniform(0.46, 0.56))}),
            need,
            need + 1.5,
        )
    if kind == "bend":
        variant = "pick_up" if rng.random() < 0.35 else "bend"
        hold = float(rng.uniform(0.3, 1.5))
        need = 0.2 + 1.9 / tempo + hold + 0.4
        return (
            Action(kind, {"variant": variant, "hold": hold, "depth": float(rng.uniform(0.6, 1.0))}),
            need,
            need + 1.0,
        )
    if kind == "kick":
        count = 1 if rng.random() < 0.75 else 2
        need = settle + 0.2 + count * (1.06 / tempo + 0.2) + 0.4
        return (
            Action(kind, {"side": _hand(rng), "count": count, "height": float(rng.uniform(0.45, 0.75))}),
            need,
            need + 1.0,
        )
    if kind == "jump":
        variant = _pick(rng, {"in_place": 5.0, "forward": 3.5, "turn": 1.5})
        if variant == "turn":
            params = {
                "count": 1,
                "height": float(rng.uniform(0.3, 0.45)),
                "angle": _sign(rng) * (np.pi if rng.random() < 0.6 else np.pi / 2),
            }
        elif variant == "forward":
            params = {
                "count": int(rng.integers(1, 4)),
                "height": float(rng.uniform(0.15, 0.3)),
                "distance": float(rng.uniform(0.35, 1.0)),
            }
        else:
            params = {"count": int(rng.integers(1, 4)), "height": float(rng.uniform(0.12, 0.4))}
        action = Action(kind, params)
        need = _jump_seconds(action, style, settle)
        return action, need, need + 1.0
    if kind == "hop":
        params = {
            "side": _hand(rng),
            "count": int(rng.integers(2, 7)),
            "height": float(rng.uniform(0.06, 0.14)),
            "distance": 0.0 if rng.random() < 0.5 else float(rng.uniform(0.12, 0.3)),
        }
        action = Action(kind, params)
        need = _hop_seconds(action, style, settle)
        return action, need, need + 0.8
    return sample_arm_action(kind, rng, style)


def sample_arm_action(
    kind: str, rng: np.random.Generator, style: Style, seconds: float | None = None
) -> tuple[Action, float, float]:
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
        return (
            Action(kind, {"hand": hand, "count": count, "period": period, "first": int(rng.integers(2))}),
            need,
            need + 0.6,
        )
    if kind == "reach":
        variant = _pick(rng, {"forward": 4.0, "up": 3.0, "side": 2.0, "down": 1.0})
        hold = float(rng.uniform(0.5, 1.5))
        return (
            Action(kind, {"hand": _hand(rng), "variant": variant}),
            margin + 1.2 / tempo + hold,
            margin + 1.2 / tempo + hold + 1.0,
        )
    if kind == "stretch":
        variant = _pick(rng, {"up_side": 4.5, "out": 2.5, "up": 3.0})
        count = int(rng.integers(1, 3))
        need = margin + 1.4 / tempo + (1.6 * count if variant == "up_side" else 1.0)
        return Action(kind, {"variant": variant, "count": count, "first_side": _sign(rng)}), need, need + 1.5
    if kind == "drink":
        hold = float(rng.uniform(0.8, 1.8))
        return (
            Action(kind, {"hand": _hand(rng)}),
            margin + 1.2 / tempo + hold,
            margin + 1.2 / tempo + hold + 0.8,
        )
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
        planned.append(
            sample_action(
                kind,
                rng,
                style,
                first=index == 0,
                last=index == count - 1,
                after_locomotion=previous in LOCOMOTION_KINDS,
            )
        )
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
