"""One-dimensional filters along an axis of a numpy array: a Gaussian and a moving average.

They give the numbers of `scipy.ndimage.gaussian_filter1d(mode="nearest")` and
`scipy.ndimage.uniform_filter1d(mode="constant")` (the tests compare them), for the motion code on the
generation path: importing scipy.ndimage costs about 0.3 s, a tenth of what `maskcontrol generate` spends
outside the generation itself. The data synthesizer, which is not on that path, uses scipy's.
"""

from __future__ import annotations

import numpy as np

GAUSSIAN_TRUNCATE = 4.0  # the kernel reaches this many sigmas, as scipy's default


def _along_last_axis(values: np.ndarray, axis: int) -> np.ndarray:
    return np.moveaxis(np.asarray(values), axis, -1)


def _correlate(padded: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """(..., N + K - 1) padded signals, (K,) kernel -> (..., N) windowed sums, in float64."""
    windows = np.lib.stride_tricks.sliding_window_view(padded.astype(np.float64), len(kernel), axis=-1)
    return windows @ kernel


def gaussian_filter1d_nearest(values: np.ndarray, sigma: float, axis: int = -1) -> np.ndarray:
    """Gaussian smoothing of `values` along `axis`, the ends extended by their edge values; same shape.

    The kernel is exp(-x^2 / (2 sigma^2)) for |x| <= round(4 sigma), normalised to sum 1; float input keeps
    its dtype (the sums are taken in float64).
    """
    if sigma <= 0:
        raise ValueError(f"sigma must be positive, got {sigma}")
    moved = _along_last_axis(values, axis)  # (..., N)
    radius = int(GAUSSIAN_TRUNCATE * float(sigma) + 0.5)
    offsets = np.arange(-radius, radius + 1, dtype=np.float64)
    kernel = np.exp(-0.5 * (offsets / sigma) ** 2)
    kernel /= kernel.sum()
    padded = np.pad(moved, [(0, 0)] * (moved.ndim - 1) + [(radius, radius)], mode="edge")  # (..., N + 2r)
    smoothed = _correlate(padded, kernel)
    dtype = moved.dtype if np.issubdtype(moved.dtype, np.floating) else np.float64
    return np.moveaxis(smoothed.astype(dtype, copy=False), -1, axis)


def moving_average_zero_padded(values: np.ndarray, size: int, axis: int = -1) -> np.ndarray:
    """Mean over a window of `size` samples along `axis`, zeros beyond the ends; same shape.

    The window of sample i is [i - size // 2, i - size // 2 + size - 1] (centred for an odd size), as in
    scipy's uniform_filter1d with origin 0.
    """
    if size < 1:
        raise ValueError(f"size must be at least 1, got {size}")
    moved = _along_last_axis(values, axis)  # (..., N)
    before = size // 2
    padded = np.pad(moved, [(0, 0)] * (moved.ndim - 1) + [(before, size - 1 - before)])  # (..., N + size - 1)
    averaged = _correlate(padded, np.full(size, 1.0 / size))
    dtype = moved.dtype if np.issubdtype(moved.dtype, np.floating) else np.float64
    return np.moveaxis(averaged.astype(dtype, copy=False), -1, axis)
