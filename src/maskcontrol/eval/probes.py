"""Kinematic probes of text following: single-action prompts from the synthesizer's vocabulary, each with an
automatic check of what the motion must do (a wave lifts the hand to head height and swings it, a jump leaves
the ground, sitting lowers the pelvis, walking backward moves backward, turning left turns left, ...).

Every check reads joints (T, 22, 3) in metres, Y up, at 20 fps, the motion starting at the origin facing +Z
(the body's left is +X), as the model generates them; directions are measured in the motion's first facing
frame. `run_probes` generates every probe for several seeds and returns the pass rate; the checks are tested
on the synthesizer's own clips of each action (tests/test_probes.py), which must pass them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.kinematics import facing_forward

Check = Callable[[np.ndarray], tuple[bool, str]]  # joints (T, 22, 3) -> (passed, what was measured)


def _frame_axes(joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit forward and left directions (x, z) of the first frames' facing."""
    forward = facing_forward(torch.as_tensor(np.asarray(joints[:5], dtype=np.float64))).numpy().mean(0)
    forward = forward[[0, 2]] / max(np.linalg.norm(forward[[0, 2]]), 1e-9)
    left = np.array([forward[1], -forward[0]])  # +90 degrees about +Y: +Z -> +X
    return forward, left


def _yaw(joints: np.ndarray) -> np.ndarray:
    """(T,) facing angle about +Y in radians, unwrapped: 0 facing +Z, +90 degrees facing +X (a left turn)."""
    forward = facing_forward(torch.as_tensor(np.asarray(joints, dtype=np.float64))).numpy()
    return np.unwrap(np.arctan2(forward[:, 0], forward[:, 2]))


def _travel(joints: np.ndarray) -> tuple[float, float, float]:
    """(forward, leftward, mean horizontal speed m/s) of the pelvis over the motion."""
    forward, left = _frame_axes(joints)
    path = joints[:, sk.PELVIS, [0, 2]]  # (T, 2)
    shift = path[-1] - path[0]
    speed = float(np.linalg.norm(np.diff(path, axis=0), axis=-1).sum() / max(len(path) - 1, 1) * sk.FPS)
    return float(shift @ forward), float(shift @ left), speed


def _reversals(values: np.ndarray, threshold: float = 0.02) -> int:
    """How often a signal (T,) turns back after moving at least `threshold` one way (a swing count)."""
    count, anchor, direction = 0, values[0], 0
    for value in values[1:]:
        if direction >= 0 and value < anchor - threshold:
            count, direction, anchor = count + (direction > 0), -1, value
        elif direction <= 0 and value > anchor + threshold:
            count, direction, anchor = count + (direction < 0), 1, value
        elif (direction > 0 and value > anchor) or (direction < 0 and value < anchor):
            anchor = value
    return count


def moves(direction: str, *, at_least: float) -> Check:
    """The pelvis ends at least `at_least` metres away in `direction` (forward / backward / left / right)."""

    def check(joints: np.ndarray) -> tuple[bool, str]:
        ahead, leftward, _ = _travel(joints)
        value = {"forward": ahead, "backward": -ahead, "left": leftward, "right": -leftward}[direction]
        return value >= at_least, f"{direction} {value:.2f} m"

    return check


def speed_at_least(minimum: float) -> Check:
    def check(joints: np.ndarray) -> tuple[bool, str]:
        ahead, _, speed = _travel(joints)
        return speed >= minimum and ahead > 0, f"speed {speed:.2f} m/s, forward {ahead:.2f} m"

    return check


def stays_in_place(max_travel: float = 0.35) -> Check:
    def check(joints: np.ndarray) -> tuple[bool, str]:
        path = joints[:, sk.PELVIS, [0, 2]]
        travel = float(np.linalg.norm(path - path[0], axis=-1).max())
        return travel <= max_travel, f"pelvis travels {travel:.2f} m"

    return check


def turns(direction: str, *, degrees: float) -> Check:
    """The facing turns at least `degrees` left (+) or right (-), or either way for "around"."""

    def check(joints: np.ndarray) -> tuple[bool, str]:
        yaw = _yaw(joints)
        turned = math.degrees(float(yaw[-5:].mean() - yaw[:5].mean()))
        value = {"left": turned, "right": -turned, "around": abs(turned)}[direction]
        return value >= degrees, f"turned {turned:+.0f} degrees"

    return check


def pelvis_drops(at_least: float) -> Check:
    """The pelvis goes at least `at_least` metres below its starting height (sitting, squatting,
    crouching)."""

    def check(joints: np.ndarray) -> tuple[bool, str]:
        height = joints[:, sk.PELVIS, 1]
        drop = float(height[:5].mean() - height.min())
        return drop >= at_least, f"pelvis drops {drop:.2f} m"

    return check


def leaves_the_ground(height: float = 0.08) -> Check:
    """At some frame both feet are above `height` (a jump)."""

    def check(joints: np.ndarray) -> tuple[bool, str]:
        lowest = joints[:, list(sk.FEET), 1].min(-1)  # (T,) the lower foot
        return float(lowest.max()) >= height, f"both feet up to {lowest.max():.2f} m"

    return check


def one_foot_up(side: str, height: float = 0.1, share: float = 0.4) -> Check:
    """The other foot stays off the ground in at least `share` of the frames (a hop on `side`)."""
    lifted = sk.RIGHT_FOOT if side == "left" else sk.LEFT_FOOT

    def check(joints: np.ndarray) -> tuple[bool, str]:
        up = float((joints[:, lifted, 1] > height).mean())
        return up >= share, f"{'right' if side == 'left' else 'left'} foot up in {up:.0%} of frames"

    return check


def hand_above_head(side: str, *, swings: int = 0, other_below: bool = False) -> Check:
    """The hand reaches head height (wrist above the head joint minus 10 cm); with `swings`, it swings
    sideways that many times while raised (a wave); `other_below`: the other hand stays below the
    shoulders."""
    wrists = {"left": (sk.LEFT_WRIST,), "right": (sk.RIGHT_WRIST,), "both": (sk.LEFT_WRIST, sk.RIGHT_WRIST)}[
        side
    ]

    def check(joints: np.ndarray) -> tuple[bool, str]:
        head = joints[:, sk.HEAD, 1]
        raised = np.all([joints[:, w, 1] > head - 0.1 for w in wrists], axis=0)  # (T,)
        notes = [f"raised in {raised.mean():.0%} of frames"]
        passed = bool(raised.any())
        if swings and passed:
            _, left = _frame_axes(joints)
            lateral = (joints[:, wrists[0], [0, 2]] - joints[:, sk.PELVIS, [0, 2]]) @ left  # (T,)
            count = _reversals(lateral[raised])
            notes.append(f"{count} swings")
            passed = count >= swings
        if other_below and side != "both":
            other = sk.LEFT_WRIST if side == "right" else sk.RIGHT_WRIST
            shoulders = joints[:, [sk.LEFT_SHOULDER, sk.RIGHT_SHOULDER], 1].min(-1)
            high = float((joints[:, other, 1] > shoulders).mean())
            notes.append(f"other hand up in {high:.0%}")
            passed = passed and high < 0.2
        return passed, ", ".join(notes)

    return check


def foot_kicks(side: str, height: float = 0.3) -> Check:
    foot = sk.LEFT_FOOT if side == "left" else sk.RIGHT_FOOT

    def check(joints: np.ndarray) -> tuple[bool, str]:
        top = float(joints[:, foot, 1].max())
        return top >= height, f"{side} foot up to {top:.2f} m"

    return check


def hand_punches(side: str, reach: float = 0.4) -> Check:
    """The wrist gets `reach` metres in front of the pelvis (in the body's own facing)."""
    wrist = sk.LEFT_WRIST if side == "left" else sk.RIGHT_WRIST

    def check(joints: np.ndarray) -> tuple[bool, str]:
        yaw = _yaw(joints)
        forward = np.stack([np.sin(yaw), np.cos(yaw)], axis=-1)  # (T, 2) each frame's facing
        ahead = ((joints[:, wrist, [0, 2]] - joints[:, sk.PELVIS, [0, 2]]) * forward).sum(-1)
        return float(ahead.max()) >= reach, f"{side} wrist {ahead.max():.2f} m ahead"

    return check


def hands_meet(times: int = 2, close: float = 0.06, apart: float = 0.09) -> Check:
    """The wrists come within `close` of each other at least `times` separate times (claps), parting by more
    than `apart` in between."""

    def check(joints: np.ndarray) -> tuple[bool, str]:
        gap = np.linalg.norm(joints[:, sk.LEFT_WRIST] - joints[:, sk.RIGHT_WRIST], axis=-1)  # (T,)
        meetings, parted = 0, True
        for value in gap:
            if parted and value < close:
                meetings, parted = meetings + 1, False
            elif value > apart:
                parted = True
        return meetings >= times, f"hands meet {meetings} times (closest {gap.min():.2f} m)"

    return check


def head_lowers(at_least: float, pelvis_at_most: float) -> Check:
    """The head drops `at_least` metres while the pelvis drops at most `pelvis_at_most` (bending over)."""

    def check(joints: np.ndarray) -> tuple[bool, str]:
        head, pelvis = joints[:, sk.HEAD, 1], joints[:, sk.PELVIS, 1]
        lowest = int(np.argmin(head))
        head_drop = float(head[:5].mean() - head[lowest])
        pelvis_drop = float(pelvis[:5].mean() - pelvis[lowest])
        passed = head_drop >= at_least and pelvis_drop <= pelvis_at_most
        return passed, f"head drops {head_drop:.2f} m, pelvis {pelvis_drop:.2f} m"

    return check


@dataclass(frozen=True)
class Probe:
    name: str
    text: str
    check: Check
    length: int = 120  # frames


PROBES: tuple[Probe, ...] = (
    Probe("walk forward", "a person walks forward", moves("forward", at_least=1.5)),
    Probe("walk backward", "a person walks backward", moves("backward", at_least=0.5)),
    Probe("jog", "a person jogs forward", speed_at_least(1.3)),
    Probe("run", "a person runs forward quickly", speed_at_least(2.2)),
    Probe("sidestep left", "a person sidesteps to the left", moves("left", at_least=0.4)),
    Probe("sidestep right", "a person sidesteps to the right", moves("right", at_least=0.4)),
    Probe("turn left", "a person turns left", turns("left", degrees=60)),
    Probe("turn right", "a person turns right", turns("right", degrees=60)),
    Probe("turn around", "a person turns around", turns("around", degrees=120)),
    Probe("stand still", "a person stands still", stays_in_place()),
    Probe("jump", "a person jumps in place", leaves_the_ground()),
    Probe("jump forward", "a person jumps forward", moves("forward", at_least=0.3)),
    Probe("hop", "a person hops on the left leg", one_foot_up("left")),
    Probe("sit down", "a person sits down", pelvis_drops(0.3)),
    Probe("squat", "a person squats down", pelvis_drops(0.25)),
    Probe("crouch", "a person crouches down", pelvis_drops(0.25)),
    Probe("bend over", "a person bends over", head_lowers(0.3, pelvis_at_most=0.25)),
    Probe("wave right", "a person waves with the right hand", hand_above_head("right", swings=2)),
    Probe("wave left", "a person waves with the left hand", hand_above_head("left", swings=2)),
    Probe("raise right arm", "a person raises the right arm", hand_above_head("right", other_below=True)),
    Probe("raise both arms", "a person raises both arms", hand_above_head("both")),
    Probe("kick", "a person kicks with the right leg", foot_kicks("right")),
    Probe("punch", "a person punches with the right hand", hand_punches("right")),
    Probe("clap", "a person claps", hands_meet()),
)


@dataclass
class ProbeResult:
    name: str
    text: str
    seed: int
    passed: bool
    measured: str


def run_probes(
    pipe, seeds: tuple[int, ...] = (0, 1, 2), probes: tuple[Probe, ...] = PROBES, **options
) -> list[ProbeResult]:
    """Generate every probe's prompt for every seed (text only; `options` go to the pipeline call, e.g.
    finish=False) and check it."""
    results = []
    for seed in seeds:
        out = pipe([p.text for p in probes], [p.length for p in probes], seed=seed, **options)
        for i, probe in enumerate(probes):
            passed, measured = probe.check(out.motion(i))
            results.append(ProbeResult(probe.name, probe.text, seed, bool(passed), measured))
    return results
