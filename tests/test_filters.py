"""The numpy filters of the generation path give scipy.ndimage's numbers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d, uniform_filter1d

from maskcontrol.motion.filters import gaussian_filter1d_nearest, moving_average_zero_padded

SIGNALS = np.random.default_rng(0).normal(size=(5, 3, 30))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("sigma", [0.3, 1.0, 2.5, 12.0])  # 12: the kernel is longer than the signal
@pytest.mark.parametrize("axis", [0, 1, -1])
def test_gaussian_matches_scipy_nearest(dtype: type, sigma: float, axis: int) -> None:
    values = SIGNALS.astype(dtype)
    ours = gaussian_filter1d_nearest(values, sigma, axis=axis)
    assert ours.dtype == dtype and ours.shape == values.shape
    np.testing.assert_allclose(ours, gaussian_filter1d(values, sigma, axis=axis, mode="nearest"), atol=1e-6)


@pytest.mark.parametrize("size", [1, 2, 4, 5, 6, 31, 70])
@pytest.mark.parametrize("axis", [0, 2])
def test_moving_average_matches_scipy_constant(size: int, axis: int) -> None:
    ours = moving_average_zero_padded(SIGNALS, size, axis=axis)
    expected = uniform_filter1d(SIGNALS, size, axis=axis, mode="constant")
    np.testing.assert_allclose(ours, expected, atol=1e-12)


def test_a_constant_stays_constant_under_the_gaussian() -> None:
    np.testing.assert_allclose(gaussian_filter1d_nearest(np.full((4, 9), 2.5), 3.0), 2.5)


@pytest.mark.parametrize(
    "call",
    [lambda: gaussian_filter1d_nearest(SIGNALS, 0.0), lambda: moving_average_zero_padded(SIGNALS, 0)],
    ids=["zero-sigma", "zero-size"],
)
def test_bad_widths_are_refused(call) -> None:
    with pytest.raises(ValueError):
        call()
