"""Composition: a program's segments -> one timeline of channels -> joints (`program_to_joints`).

How a program becomes joints (vectorised over frames; loops run over segments, steps and joints only):
  1. every segment's primitive (and arm action) writes per-frame channels (support-path velocity and turn
     rate, pelvis height and offset, torso and head angles, hand targets, gait parameters); the channels are
     cross-faded at segment boundaries (`blend_parts`) and the path velocities low-pass and rate limited, so
     poses and root velocity never jump;
  2. the support path (root xz and heading) is integrated from the velocities;
  3. the footstep planner (`feet.plan_feet`) places every foot event, gait steps and scripted ones;
  4. the body is assembled by FK and IK (`body.assemble_body`), the pre- and post-roll cropped.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.ndimage import gaussian_filter1d, uniform_filter1d

from maskcontrol.data.synth.arms import apply_arm_action
from maskcontrol.data.synth.body import Timeline, assemble_body
from maskcontrol.data.synth.curves import blend_parts, frame_times
from maskcontrol.data.synth.feet import Gait, Path2D, ScriptSlot, foot_track, plan_feet
from maskcontrol.data.synth.primitives import PRIMITIVES, SegmentContext
from maskcontrol.data.synth.programs import LOCOMOTION_KINDS, Program, Style
from maskcontrol.data.synth.rig import DT, FPS, LEFT, RIGHT, heading_forward, heading_left
from maskcontrol.data.synth.track import Track

PRE_ROLL_MOVING = 40  # frames simulated (and cropped) before a clip that starts moving: frame 0 is mid-gait
PRE_ROLL_STILL = 10
POST_ROLL = 20  # frames simulated after the clip (cropped), so the last steps are planned with a future
FADE = 8  # half-width (frames) of the cross-fade between segments
SPEED_SMOOTHING = 8.0  # sigma (frames) of the low-pass filter on the path speed (starts and stops take ~1 s)
MAX_ACCELERATION = 3.0  # m/s^2: larger speed changes (run -> stop) take proportionally longer
TURN_SMOOTHING = 4.0  # sigma (frames) of the low-pass filter on the turn rate

_SWAY = {"walk": 0.025, "back": 0.02, "jog": 0.012, "run": 0.008, "side": 0.012, "turn": 0.012}  # m, by gait
# The pose channels of a track that are cross-faded between segments.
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
    """The support path from per-frame forward and leftward speed and turn rate (N,) (trapezoidal rule)."""
    heading = np.concatenate([[0.0], np.cumsum(0.5 * (turn[1:] + turn[:-1]))]) * DT
    velocity = heading_forward(heading) * v_fwd[:, None] + heading_left(heading) * v_lat[:, None]  # (N, 2)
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


def program_to_joints(program: Program, rng: np.random.Generator) -> np.ndarray:
    """Synthesize the joints (T, 22, 3) of a program; T = program.frames."""
    style = program.style
    segments = program.segments
    tracks: list[Track] = []
    for index, segment in enumerate(segments):
        previous = segments[index - 1].action.kind if index > 0 else None
        ctx = SegmentContext(previous in LOCOMOTION_KINDS, index, len(segments))
        track = PRIMITIVES[segment.action.kind](segment.action, segment.frames, style, rng, ctx)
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
    times = frame_times(total)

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
            scripts.append(
                ScriptSlot(begin, real_start * DT + track.script_end, real_start * DT, track.script)
            )

    # The filtered path starts moving a little before a gait segment and stops a little after it: keep
    # stepping wherever the path moves, with the parameters of the nearest gait.
    moving = (np.hypot(v_fwd, v_lat) > 0.08) | (np.abs(turn) > 0.2)
    gait_ids = _extend_gait(gait_ids, moving, reach=30)
    swings, initial = plan_feet(total, gait_ids, gaits, scripts, path, style, rng)
    feet = tuple(foot_track(foot, swings[foot], initial[foot], times) for foot in (LEFT, RIGHT))
    strikes = []
    for foot in (LEFT, RIGHT):
        for swing in swings[foot]:
            gait_id = gait_ids[min(int(swing.t0 * FPS), total - 1)]
            if swing.gait is not None and gait_id >= 0:
                strikes.append((swing.t1, gaits[gait_id]))
    strikes.sort(key=lambda item: item[0])

    blended = {name: blend_parts([getattr(tr, name) for tr in tracks], FADE) for name in _CHANNELS}
    timeline = Timeline(
        path=path,
        bob=_gait_bob(times, strikes, style),
        arm_amp=blend_parts(arm_amp, FADE),
        arm_elbow=blend_parts(arm_elbow, FADE),
        sway=blend_parts(sway, FADE),
        feet=feet,  # type: ignore[arg-type]
        **blended,
    )
    joints = assemble_body(timeline, style)  # (total, 22, 3), with the pre- and post-roll
    return joints[pre : pre + program.frames]
