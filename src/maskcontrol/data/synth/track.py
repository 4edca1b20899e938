"""The per-segment channels (`Track`) that motion primitives and arm actions write, and helpers to write them.

A track holds, per frame of one segment, the support-path velocities, pelvis height, offset and tilt, torso
and head angles, hand targets and elbow poles, and optionally a gait and a foot script. `neutral_track` is a
body standing at rest; `set_arm` / `set_arms` lay explicit arm poses over a track.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maskcontrol.data.synth.feet import FootScript, Gait
from maskcontrol.data.synth.programs import Style
from maskcontrol.data.synth.rig import LEFT, RIGHT, hanging_arm_pose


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
    script: FootScript | None = None  # takes over the feet (kicks, jumps, hops)
    script_start: float = 0.0  # seconds from the segment start at which the script first needs the feet
    script_end: float = 0.0  # seconds from the segment start after which the feet are free again


def rest_hands(style: Style) -> np.ndarray:
    """Relaxed wrist positions (2, 3) relative to the shoulders."""
    hands = np.zeros((2, 3))
    for arm in (LEFT, RIGHT):
        hands[arm] = hanging_arm_pose(0.0, style.arm_out, style.elbow, arm)[0]
    return hands


def neutral_track(n: int, style: Style) -> Track:
    """A standing body at rest: every channel at its neutral value."""
    rest = rest_hands(style)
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


def set_arm(track: Track, arm: int, envelope: np.ndarray, hand: np.ndarray, pole: np.ndarray) -> None:
    """Lay an explicit pose of one arm (hand and pole (3,) or (n, 3)) over a track where envelope (n,) > 0."""
    e = envelope[:, None]
    track.hands[:, arm] = e * hand + (1 - e) * track.hands[:, arm]
    track.poles[:, arm] = e * pole + (1 - e) * track.poles[:, arm]
    track.natural[:, arm] = track.natural[:, arm] * (1 - envelope)


def set_arms(
    track: Track, envelope: np.ndarray, hands: np.ndarray, poles: np.ndarray, follow: float | None = None
) -> None:
    """Both arms: hands and poles (2, 3) or (n, 2, 3); `follow` sets how much the arm frame bends with the
    chest."""
    for arm in (LEFT, RIGHT):
        set_arm(track, arm, envelope, hands[..., arm, :], poles[..., arm, :])
    if follow is not None:
        track.follow[:] = envelope * follow + (1 - envelope) * track.follow
