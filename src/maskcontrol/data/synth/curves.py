"""Curves over time for the synthesizer (numpy, vectorised over frames).

Easings (smoothstep, minimum jerk, a 7th-order ease), smooth windows, keyframe interpolation (Catmull-Rom,
smoothstep between keys, a Hermite cubic), and the cross-fade that joins per-segment channels.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from maskcontrol.data.synth.rig import DT


def frame_times(n: int) -> np.ndarray:
    """Times (n,) in seconds of n frames starting at 0."""
    return np.arange(n) * DT


def smoothstep(x: np.ndarray | float) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def minjerk(x: np.ndarray | float) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10.0 - 15.0 * x + 6.0 * x * x)


def ease7(x: np.ndarray | float) -> np.ndarray:
    """0 -> 1 with zero velocity, acceleration and jerk at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x**4 * (35.0 - 84.0 * x + 70.0 * x * x - 20.0 * x**3)


def window(t: np.ndarray, start: float, end: float, ramp: float) -> np.ndarray:
    """Smooth 0 -> 1 -> 0 window: rises over [start, start+ramp], falls over [end-ramp, end]."""
    ramp = max(min(ramp, 0.5 * (end - start)), 1e-6)
    return smoothstep((t - start) / ramp) * (1.0 - smoothstep((t - (end - ramp)) / ramp))


def keyframes(times: np.ndarray, key_times: Sequence[float], key_values: np.ndarray) -> np.ndarray:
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
    u = ((t - t0) / h).reshape((-1,) + (1,) * (values.ndim - 1))  # (n, 1, ...) to broadcast over the values
    hh = h.reshape(u.shape)
    u2, u3 = u * u, u * u * u
    return (
        (2 * u3 - 3 * u2 + 1) * values[index]
        + (u3 - 2 * u2 + u) * hh * tangents[index]
        + (-2 * u3 + 3 * u2) * values[index + 1]
        + (u3 - u2) * hh * tangents[index + 1]
    )


def ease_keys(times: np.ndarray, key_times: Sequence[float], key_values: Sequence[float]) -> np.ndarray:
    """Smoothstep between successive keys (zero velocity at every key), held outside; (n,)."""
    key_t = np.asarray(key_times, dtype=np.float64)
    values = np.asarray(key_values, dtype=np.float64)
    t = np.clip(times, key_t[0], key_t[-1])
    index = np.clip(np.searchsorted(key_t, t, side="right") - 1, 0, len(key_t) - 2)
    span = np.maximum(key_t[index + 1] - key_t[index], 1e-9)
    return values[index] + (values[index + 1] - values[index]) * smoothstep((t - key_t[index]) / span)


def hermite(t: np.ndarray, t0: float, t1: float, y0: float, y1: float, v0: float, v1: float) -> np.ndarray:
    """Cubic with values and velocities given at both ends."""
    h = max(t1 - t0, 1e-9)
    u = (t - t0) / h
    u2, u3 = u * u, u * u * u
    return (
        (2 * u3 - 3 * u2 + 1) * y0 + (u3 - 2 * u2 + u) * h * v0 + (-2 * u3 + 3 * u2) * y1 + (u3 - u2) * h * v1
    )


def blend_parts(parts: Sequence[np.ndarray], fade: int) -> np.ndarray:
    """Concatenate per-segment channels (n_i, ...) with a C1 cross-fade of +-fade frames at each boundary.

    Across a boundary each side is extended by holding its edge value, and the two are mixed with a smoothstep
    weight, so values and velocities stay continuous. Returns (sum n_i, ...).
    """
    out = np.concatenate(parts, axis=0)
    boundary = 0
    for left, right in zip(parts[:-1], parts[1:], strict=True):
        boundary += len(left)
        half = min(fade, len(left) // 2, len(right) // 2)
        if half <= 0:
            continue
        weight = smoothstep((np.arange(2 * half) + 0.5) / (2 * half))
        weight = weight.reshape((-1,) + (1,) * (left.ndim - 1))
        left_ext = np.concatenate([left[len(left) - half :], np.repeat(left[-1:], half, axis=0)])
        right_ext = np.concatenate([np.repeat(right[:1], half, axis=0), right[:half]])
        out[boundary - half : boundary + half] = (1 - weight) * left_ext + weight * right_ext
    return out
