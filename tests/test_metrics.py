"""Metric sanity values on constructed inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.ndimage import uniform_filter1d

from maskcontrol.errors import InputError
from maskcontrol.eval import metrics as M
from maskcontrol.motion import quality as Q
from maskcontrol.motion import skeleton as sk

# -------------------------------------------------------------------------------------------------------- FID


def _psd_sqrt(a: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh(a)
    return (v * np.sqrt(np.clip(w, 0, None))) @ v.T


def test_fid_of_a_set_with_itself_is_zero_and_grows_with_a_shift():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 8))
    assert abs(M.fid(x, x)) < 1e-6
    shifts = [M.fid(x, x + s) for s in (0.5, 1.0, 2.0)]
    # A pure shift changes only the mean term: |s * 1|^2 = 8 s^2.
    assert np.allclose(shifts, [8 * 0.25, 8 * 1.0, 8 * 4.0], rtol=1e-6)
    assert M.fid(torch.from_numpy(x), torch.from_numpy(x + 1.0)) == pytest.approx(8.0, rel=1e-6)


def test_frechet_distance_matches_the_closed_form_for_known_gaussians():
    rng = np.random.default_rng(1)
    d = 5
    a, b = rng.normal(size=(d, d)), rng.normal(size=(d, d))
    s1, s2 = a @ a.T + 0.1 * np.eye(d), b @ b.T + 0.1 * np.eye(d)
    mu1, mu2 = rng.normal(size=d), rng.normal(size=d)
    r1 = _psd_sqrt(s1)
    closed = np.sum((mu1 - mu2) ** 2) + np.trace(s1 + s2 - 2 * _psd_sqrt(r1 @ s2 @ r1))
    assert M.frechet_distance(mu1, s1, mu2, s2) == pytest.approx(closed, rel=1e-8)
    # Diagonal covariances: sum (sigma1 - sigma2)^2 + |mu1 - mu2|^2.
    v1, v2 = np.array([1.0, 4.0, 9.0]), np.array([4.0, 4.0, 1.0])
    expected = 1.0 + (1 - 2) ** 2 + 0 + (3 - 1) ** 2
    assert M.frechet_distance([1, 0, 0], np.diag(v1), [0, 0, 0], np.diag(v2)) == pytest.approx(expected)
    # Samples of the two Gaussians approach the closed form.
    x = rng.multivariate_normal(mu1, s1, size=40_000)
    y = rng.multivariate_normal(mu2, s2, size=40_000)
    assert M.fid(x, y) == pytest.approx(closed, rel=0.05)


def test_frechet_distance_singular_covariances_use_the_fallback():
    # Rank-deficient covariances (fewer samples than dimensions) still give a finite, non-negative value.
    rng = np.random.default_rng(2)
    x, y = rng.normal(size=(4, 10)), rng.normal(size=(4, 10))
    value = M.fid(x, y)
    assert np.isfinite(value) and value > 0


# ------------------------------------------------------------------------------------------- R-precision etc.


def test_r_precision_of_identical_embeddings_is_one_and_of_random_is_chance():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(64, 16))
    assert np.array_equal(M.r_precision(x, x), [1.0, 1.0, 1.0])
    assert M.matching_score(x, x) == pytest.approx(0.0, abs=1e-12)
    t, m = rng.normal(size=(3200, 16)), rng.normal(size=(3200, 16))
    r = M.r_precision(t, m, batch=32, top_k=3)
    assert np.allclose(r, [1 / 32, 2 / 32, 3 / 32], atol=0.02)
    assert np.all(np.diff(r) >= 0)


def test_r_precision_constructed_ranks_and_partial_batch():
    # Text i sits nearest to motion (i + 1) mod 4, its own motion is second nearest: top-1 = 0, top-2 = 1.
    n = 4
    angles = np.arange(n) * 2 * np.pi / n
    motion = np.stack([np.cos(angles), np.sin(angles)], -1)
    text = 0.6 * np.roll(motion, -1, axis=0) + 0.4 * motion
    assert np.array_equal(M.r_precision(text, motion, batch=4, top_k=3), [0.0, 1.0, 1.0])
    # A trailing partial batch is dropped (drop_last), as the reference loader does.
    extra = np.concatenate([text, np.zeros((3, 2))]), np.concatenate([motion, np.ones((3, 2))])
    assert np.array_equal(M.r_precision(*extra, batch=4, top_k=2), [0.0, 1.0])
    assert M.matching_score(*extra, batch=4) == pytest.approx(np.linalg.norm(text - motion, axis=1).mean())
    with pytest.raises(InputError):
        M.r_precision(text, motion, batch=32)


def test_diversity_on_a_circle_and_its_sampling():
    n, radius = 1000, 2.0
    angles = np.arange(n) * 2 * np.pi / n
    circle = radius * np.stack([np.cos(angles), np.sin(angles)], -1)
    # E|a - b| for independent uniform points on a circle = 4 r / pi.
    assert M.diversity(circle, rng=0) == pytest.approx(4 * radius / np.pi, rel=0.08)
    # Exactly the reference recipe: two index sets of 300, each without replacement.
    g = np.random.default_rng(5)
    a, b = g.choice(n, 300, replace=False), g.choice(n, 300, replace=False)
    expected = np.linalg.norm(circle[a] - circle[b], axis=1).mean()
    assert M.diversity(circle, rng=np.random.default_rng(5)) == pytest.approx(expected)
    assert M.diversity(np.ones((400, 3))) == 0.0
    # <= 300 samples: 100 pairs; fewer than 100: refused.
    assert np.isfinite(M.diversity(circle[:200], rng=1))
    with pytest.raises(InputError):
        M.diversity(circle[:50])


def test_multimodality_zero_for_identical_repeats_and_known_for_two_modes():
    rng = np.random.default_rng(6)
    same = np.repeat(rng.normal(size=(8, 1, 4)), 30, axis=1)
    assert M.multimodality(same, rng=0) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(InputError):
        M.multimodality(same[:, :5])
    g = np.random.default_rng(7)
    x = rng.normal(size=(8, 30, 4))
    a, b = g.choice(30, 10, replace=False), g.choice(30, 10, replace=False)
    expected = np.linalg.norm(x[:, a] - x[:, b], axis=-1).mean()
    assert M.multimodality(x, rng=np.random.default_rng(7)) == pytest.approx(expected)


# --------------------------------------------------------------------------------------------- control errors


def _random_motion(b: int, t: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(b, t, sk.NUM_JOINTS, 3))


def test_control_errors_of_ground_truth_and_of_a_known_offset():
    gt = _random_motion(4, 60)
    mask = np.zeros((4, 60, sk.NUM_JOINTS), dtype=bool)
    mask[:, ::7, sk.PELVIS] = True
    mask[2, 3, sk.LEFT_WRIST] = True
    zero = M.control_errors(gt, gt, mask)
    assert set(zero) == {"traj_fail_50cm", "loc_fail_50cm", "avg_err", "traj_fail_20cm", "loc_fail_20cm"}
    assert all(v == 0.0 for v in zero.values())
    offset = np.array([0.3, 0.0, 0.0])
    shifted = M.control_errors(torch.from_numpy(gt + offset), gt, torch.from_numpy(mask))
    assert shifted["avg_err"] == pytest.approx(0.3)
    assert shifted["traj_fail_50cm"] == 0.0 and shifted["loc_fail_50cm"] == 0.0
    assert shifted["traj_fail_20cm"] == 1.0 and shifted["loc_fail_20cm"] == 1.0


def test_control_errors_location_fractions_lengths_and_reductions():
    t = 10
    target = np.zeros((2, t, sk.NUM_JOINTS, 3))
    pred = target.copy()
    mask = np.zeros((2, t, sk.NUM_JOINTS), dtype=bool)
    # Sample 0: pelvis controlled at frames 0..3 with errors 0, 0.1, 0.3, 0.6 m.
    mask[0, :4, sk.PELVIS] = True
    pred[0, :4, sk.PELVIS, 2] = [0.0, 0.1, 0.3, 0.6]
    # Sample 1: pelvis + head at frame 2, errors 0.1 and 0.7 (frame mean 0.4); frame 8 lies past its length.
    mask[1, 2, [sk.PELVIS, sk.HEAD]] = True
    pred[1, 2, sk.PELVIS, 0] = 0.1
    pred[1, 2, sk.HEAD, 1] = 0.7
    mask[1, 8, sk.PELVIS] = True
    pred[1, 8, sk.PELVIS, 0] = 5.0
    lengths = [10, 5]
    frame = M.control_errors(pred, target, mask, lengths)
    assert frame["traj_fail_50cm"] == pytest.approx((1 + 0) / 2)
    assert frame["loc_fail_50cm"] == pytest.approx((1 / 4 + 0) / 2)
    assert frame["traj_fail_20cm"] == pytest.approx(1.0)
    assert frame["loc_fail_20cm"] == pytest.approx((2 / 4 + 1) / 2)
    assert frame["avg_err"] == pytest.approx((1.0 / 4 + 0.4) / 2)
    loc = M.control_errors(pred, target, mask, lengths, reduction="location")
    assert loc["traj_fail_50cm"] == pytest.approx(1.0)  # the head at 0.7 m fails on its own
    assert loc["loc_fail_50cm"] == pytest.approx((1 / 4 + 1 / 2) / 2)
    assert loc["avg_err"] == pytest.approx((1.0 / 4 + 0.4) / 2)
    # A sample without any controlled location is skipped.
    mask[1] = False
    assert M.control_errors(pred, target, mask)["avg_err"] == pytest.approx(1.0 / 4)
    with pytest.raises(InputError):
        M.control_errors(pred, target, np.zeros_like(mask))


def test_per_joint_errors_report():
    t = 20
    target = np.zeros((t, sk.NUM_JOINTS, 3))
    pred = target.copy()
    mask = np.zeros((t, sk.NUM_JOINTS), dtype=bool)
    mask[:10, sk.LEFT_FOOT] = True
    pred[:10, sk.LEFT_FOOT, 0] = np.linspace(0, 0.9, 10)
    mask[5, sk.HEAD] = True
    report = M.per_joint_errors(pred, target, mask)
    assert list(report) == ["left_foot", "head"]
    foot = report["left_foot"]
    assert foot["frames"] == 10 and foot["mean"] == pytest.approx(0.45) and foot["max"] == pytest.approx(0.9)
    assert foot["share_over_50cm"] == pytest.approx(0.4)
    assert report["head"] == {"frames": 1, "mean": 0.0, "max": 0.0, "share_over_50cm": 0.0}
    assert M.per_joint_errors(pred, target, mask, length=4)["left_foot"]["frames"] == 4


# ----------------------------------------------------------------------------------------------- foot skating


def _feet_motion(t: int, speed: float, height: float, moving: int | None = None) -> np.ndarray:
    """(1, t, 22, 3): every joint at `height`, the feet sliding along x at `speed` m/s for `moving` frames and
    standing still after."""
    moving = t if moving is None else moving
    x = np.zeros((1, t, sk.NUM_JOINTS, 3))
    x[..., 1] = height
    steps = np.minimum(np.arange(t), moving - 1) * speed / sk.FPS
    x[0][:, list(sk.FEET), 0] = steps[:, None]
    return x


def test_skating_of_sliding_planted_and_lifted_feet():
    assert Q.foot_skating_ratio(_feet_motion(60, speed=1.0, height=0.0)) == pytest.approx(1.0)
    assert Q.foot_skating_ratio(_feet_motion(60, speed=0.0, height=0.0)) == 0.0
    assert Q.foot_skating_ratio(_feet_motion(60, speed=3.0, height=0.08)) == 0.0  # above 5 cm: not in contact
    assert Q.foot_skating_ratio(_feet_motion(60, speed=0.4, height=0.0)) == 0.0  # under 0.5 m/s
    # One foot sliding is enough for a frame to skate.
    one = _feet_motion(60, speed=1.0, height=0.0)
    one[0, :, sk.RIGHT_FOOT, 0] = 0.0
    assert Q.foot_skating_ratio(one) == pytest.approx(1.0)


def test_skating_trimmed_versus_the_fixed_195_variant():
    # 100 sliding frames, then the motion stands still up to the 196-frame window.
    x = _feet_motion(sk.MAX_FRAMES, speed=1.0, height=0.0, moving=100)
    assert Q.foot_skating_ratio(x, [100]) == pytest.approx(1.0)
    assert Q.foot_skating_ratio(x, [100], trim_to_length=False) == pytest.approx(99 / 195)
    # Batched lengths give the same per-sample values as one at a time.
    batch = np.concatenate([x, _feet_motion(sk.MAX_FRAMES, 1.0, 0.0), _feet_motion(sk.MAX_FRAMES, 0.0, 0.0)])
    ratios = Q.foot_skating_ratios(batch, [100, 60, 196])
    single = [Q.foot_skating_ratios(batch[i : i + 1, :n], [n])[0] for i, n in enumerate([100, 60, 196])]
    assert np.allclose(ratios, single) and np.allclose(ratios, [1.0, 1.0, 0.0])


def test_skating_matches_a_direct_transcription_of_the_reference():
    rng = np.random.default_rng(8)
    x = np.cumsum(rng.normal(scale=0.03, size=(3, 50, sk.NUM_JOINTS, 3)), axis=1)
    x[..., 1] = np.abs(rng.normal(scale=0.04, size=(3, 50, sk.NUM_JOINTS)))
    feet = np.transpose(x[:, :, [10, 11]], (0, 2, 3, 1))  # reference layout [bs, 2, 3, T]
    vel = np.linalg.norm(feet[:, :, [0, 2], 1:] - feet[:, :, [0, 2], :-1], axis=2) * 20.0
    avg = uniform_filter1d(vel, axis=-1, size=5, mode="constant", origin=0)
    h = feet[:, :, 1, :]
    contact = (h[:, :, :-1] < 0.05) & (h[:, :, 1:] < 0.05)
    skating = (contact & (vel > 0.5) & (avg > 0.5)).any(1)
    expected = skating.sum(1) / skating.shape[1]
    assert np.allclose(Q.foot_skating_ratios(x, trim_to_length=False), expected)
    assert expected.max() > 0  # the case exercises skating frames


# ------------------------------------------------------------------------------------------ acceleration, HSI


def test_max_acceleration():
    t = 30
    x = np.zeros((2, t, sk.NUM_JOINTS, 3))
    frames = np.arange(t, dtype=float)
    x[0, :, sk.LEFT_WRIST, 0] = 0.5 * 0.01 * frames**2  # constant 0.01 m/frame^2
    x[1, 10, sk.HEAD, 1] = 0.2  # a spike: second difference -0.4 at frame 10
    x[1, 25, sk.HEAD, 1] = 5.0  # past the length: ignored
    assert M.max_acceleration(x, [t, 20]) == pytest.approx((0.01 + 0.4) / 2)
    assert M.max_acceleration(x, [t, 20], fps=20) == pytest.approx((0.01 + 0.4) / 2 * 400)


def test_head_height_task():
    t = 41
    x = np.zeros((2, t, sk.NUM_JOINTS, 3))
    x[:, :, sk.HEAD, 1] = 1.5
    targets = np.array([[1.5, 1.5, 1.5], [1.5, 1.44, 1.52]])
    errors = M.hsi_constraint_error("head_height", x, [t, 21], targets)
    assert np.allclose(errors, [0.0, (0.0 + 0.06 + 0.02) / 3])
    out = M.hsi_metrics("head_height", x, [t, 21], targets)
    assert out["constraint_error"] == pytest.approx(0.08 / 6)
    assert out["unsuccessful_rate"] == 0.5
    with pytest.raises(InputError):
        M.hsi_constraint_error("head_height", x, [t, 21])


def test_barrier_task():
    t, n = 40, 30
    x = np.zeros((1, t, sk.NUM_JOINTS, 3))
    x[0, :, sk.HEAD, 1] = 1.6
    x[0, n // 2, sk.HEAD, 1] = 0.4  # ducks under the bar
    assert M.hsi_constraint_error("barrier", x, [n])[0] == pytest.approx(0.0)
    x[0, n - 1, sk.HEAD, 1] = 1.2  # 0.3 too low at the end
    x[0, n // 2, sk.HEAD, 1] = 0.7  # 0.2 too high under the bar
    x[0, n // 2, sk.LEFT_FOOT, 1] = 0.1  # a foot 10 cm off the floor
    expected = ((0.3 + 0.2) / 3 + 0.1 / 2) / 2
    assert M.hsi_constraint_error("barrier", x, [n])[0] == pytest.approx(expected)
    assert M.hsi_metrics("barrier", x, [n]) == {
        "constraint_error": pytest.approx(expected),
        "unsuccessful_rate": 1.0,
    }


def test_square_task():
    t = 10
    x = np.zeros((2, t, sk.NUM_JOINTS, 3))
    assert np.all(M.hsi_constraint_error("square", x) == 0.0)
    x[1, :5, sk.PELVIS, 0] = 1.5  # 0.5 m outside at 5 of 10 frames, one of 22 joints
    x[1, 5:, :, 2] = -3.0  # everything 2 m outside past frame 5 (padding when the length is 5)
    full = 0.5 * 5 / (t * 22) + 2.0 * 5 * 22 / (t * 22)
    assert M.hsi_constraint_error("square", x, [t, 5])[1] == pytest.approx(full / 4)
    trimmed = 0.5 * 5 / (5 * 22)
    assert M.hsi_constraint_error("square", x, [t, 5], trim_to_length=True)[1] == pytest.approx(trimmed / 4)
    with pytest.raises(InputError):
        M.hsi_constraint_error("maze", x)


def test_constraint_metrics_and_confidence_interval():
    assert M.constraint_metrics([0.0, 0.2, 0.0, 0.4], threshold=0.1) == {
        "constraint_error": pytest.approx(0.15),
        "unsuccessful_rate": 0.5,
    }
    values = np.array([1.0, 2.0, 3.0, 4.0])
    mean, half = M.confidence_interval(values)
    assert mean == 2.5 and half == pytest.approx(1.96 * np.std(values) / 2)  # ddof 0, as MoMask
    means, halves = M.confidence_interval(np.stack([values, 2 * values], -1))
    assert np.allclose(means, [2.5, 5.0]) and np.allclose(halves, [half, 2 * half])
    assert M.confidence_interval([0.7]) == (0.7, 0.0)
