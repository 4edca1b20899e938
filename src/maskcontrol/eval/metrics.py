"""Evaluation metrics: text-motion (Guo et al. 2022), spatial control (GMD / OmniControl / MaskControl), foot
skating, HSI constraints (ProgMoGen) and the confidence interval over repeats.

Every function is pure: inputs are numpy arrays or torch tensors (converted to float64 numpy), randomness
comes only from an explicit `rng` argument, and nothing is printed or cached. Shapes use B samples, T frames,
22 joints, D embedding channels. Positions are global joint coordinates in metres with Y up (HumanML3D); the
tables in the papers show control errors in cm, the functions here return metres.

Sources (see shared/design/*.md for the reading of each repository):
- text-motion metrics: T2M `utils/metrics.py` as used by MoMask `utils/eval_t2m.py` and MaskControl;
- control metrics: MaskControl / GMD `data_loaders/humanml/utils/metrics.py` (`compute_kps_error`,
  `calculate_trajectory_error`, strict), and OmniControl's `control_l2` as an option;
- foot skating: `calculate_skating_ratio` (GMD, copied by OmniControl and MaskControl);
- HSI tasks and max acceleration: ProgMoGen `task_configs_eval/*`, `atomic_lib/math_utils.py`,
  `eval/metrics2.py`.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from scipy import linalg

from maskcontrol.errors import InputError
from maskcontrol.generation.objectives.hsi import HSI_TASKS, measure_hsi
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.quality import ArrayLike, as_array, as_bool_array, as_joints, as_lengths

__all__ = [
    "HSI_TASKS",
    "confidence_interval",
    "constraint_metrics",
    "control_errors",
    "diversity",
    "euclidean_distance_matrix",
    "fid",
    "frechet_distance",
    "gaussian_statistics",
    "hsi_constraint_error",
    "hsi_metrics",
    "matching_score",
    "max_acceleration",
    "multimodality",
    "per_joint_errors",
    "r_precision",
]


def _rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


# ============================================================================================================
# Text-motion metrics (Guo et al. 2022 evaluator embeddings)
# ============================================================================================================


def euclidean_distance_matrix(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Pairwise Euclidean distances (..., N, M) between rows of a (..., N, D) and b (..., M, D).

    The T2M formula sqrt(|a|^2 - 2 a.b + |b|^2), clamped at 0 before the root (the reference can return NaN
    for a tiny negative value; here it returns 0).
    """
    a, b = as_array(a, "a"), as_array(b, "b")
    squared = (a**2).sum(-1)[..., :, None] - 2.0 * a @ np.swapaxes(b, -1, -2) + (b**2).sum(-1)[..., None, :]
    return np.sqrt(np.maximum(squared, 0.0))


def gaussian_statistics(embeddings: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Mean (D,) and covariance (D, D) of embeddings (N, D): `mean(axis=0)`, `np.cov(rowvar=False)`."""
    x = as_array(embeddings, "embeddings", ndim=2)
    if x.shape[0] < 2:
        raise InputError(f"a covariance needs at least 2 embeddings, got {x.shape[0]}")
    return x.mean(axis=0), np.cov(x, rowvar=False)


def frechet_distance(
    mu1: ArrayLike, sigma1: ArrayLike, mu2: ArrayLike, sigma2: ArrayLike, eps: float = 1e-6
) -> float:
    """Fréchet distance between N(mu1, sigma1) and N(mu2, sigma2).

    d^2 = |mu1 - mu2|^2 + Tr(sigma1 + sigma2 - 2 sqrtm(sigma1 sigma2)), with scipy's `sqrtm` (T2M
    `calculate_frechet_distance`). As in the reference: if the matrix root is not finite, eps*I is added to
    both covariances and the root retaken; an imaginary part is dropped when the diagonal's is below 1e-3,
    otherwise a ValueError is raised.
    """
    mu1, mu2 = np.atleast_1d(as_array(mu1, "mu1")), np.atleast_1d(as_array(mu2, "mu2"))
    sigma1, sigma2 = np.atleast_2d(as_array(sigma1, "sigma1")), np.atleast_2d(as_array(sigma2, "sigma2"))
    if mu1.shape != mu2.shape or sigma1.shape != sigma2.shape or sigma1.shape != mu1.shape * 2:
        raise InputError(
            f"mismatched Gaussian statistics: means {mu1.shape} / {mu2.shape}, covariances "
            f"{sigma1.shape} / {sigma2.shape}"
        )
    diff = mu1 - mu2
    covmean = linalg.sqrtm(sigma1 @ sigma2)
    if not np.isfinite(covmean).all():
        offset = np.eye(sigma1.shape[0]) * eps
        covmean = linalg.sqrtm((sigma1 + offset) @ (sigma2 + offset))
    if np.iscomplexobj(covmean):
        if not np.allclose(np.diagonal(covmean).imag, 0, atol=1e-3):
            raise ValueError(f"imaginary component {np.max(np.abs(covmean.imag))} in the FID matrix root")
        covmean = covmean.real
    return float(diff @ diff + np.trace(sigma1) + np.trace(sigma2) - 2.0 * np.trace(covmean))


def fid(real_embeddings: ArrayLike, generated_embeddings: ArrayLike, eps: float = 1e-6) -> float:
    """FID of real (N, D) and generated (M, D) motion embeddings: Fréchet distance of the Gaussian fits."""
    mu1, sigma1 = gaussian_statistics(real_embeddings)
    mu2, sigma2 = gaussian_statistics(generated_embeddings)
    return frechet_distance(mu1, sigma1, mu2, sigma2, eps=eps)


def _full_batches(text: np.ndarray, motion: np.ndarray, batch: int) -> tuple[np.ndarray, np.ndarray]:
    """(nb, batch, D) views of the first nb*batch rows (the reference loader has drop_last=True)."""
    if text.shape != motion.shape:
        raise InputError(f"text and motion embeddings differ in shape: {text.shape} vs {motion.shape}")
    if batch < 1 or text.shape[0] < batch:
        raise InputError(f"R-precision needs at least one full batch of {batch} pairs, got {text.shape[0]}")
    nb = text.shape[0] // batch
    d = text.shape[1]
    return text[: nb * batch].reshape(nb, batch, d), motion[: nb * batch].reshape(nb, batch, d)


def r_precision(
    text_embeddings: ArrayLike, motion_embeddings: ArrayLike, batch: int = 32, top_k: int = 3
) -> np.ndarray:
    """R-precision top-1..top-k of matched text (N, D) / motion (N, D) embeddings; returns (top_k,).

    T2M `calculate_R_precision`: the pairs are cut into consecutive batches of `batch` (32 in every paper; a
    trailing partial batch is dropped, as the reference's drop_last loader does). In each batch, the Euclidean
    distance matrix (batch, batch) between texts and motions is argsorted along each row (stable sort here); a
    text scores a hit at k when its own motion is among the k nearest. Entry k-1 is the hit rate at k over all
    rows of the full batches. Random embeddings give about k / batch.
    """
    text, motion = as_array(text_embeddings, "text", 2), as_array(motion_embeddings, "motion", 2)
    text, motion = _full_batches(text, motion, batch)
    if not 1 <= top_k <= batch:
        raise InputError(f"top_k must be in [1, {batch}], got {top_k}")
    order = np.argsort(euclidean_distance_matrix(text, motion), axis=-1, kind="stable")  # (nb, batch, batch)
    rank = np.argmax(order == np.arange(batch)[None, :, None], axis=-1)  # (nb, batch) position of the pair
    return np.array([(rank < k).mean() for k in range(1, top_k + 1)])


def matching_score(
    text_embeddings: ArrayLike, motion_embeddings: ArrayLike, batch: int | None = None
) -> float:
    """MM-Dist: mean Euclidean distance |t_i - m_i| between matched text and motion embeddings (N, D).

    The reference sums the trace of each batch's distance matrix and divides by the number of samples; with
    `batch` given, only the full batches count (as with its drop_last loader), otherwise every row does.
    """
    text, motion = as_array(text_embeddings, "text", 2), as_array(motion_embeddings, "motion", 2)
    if batch is not None:
        text, motion = (x.reshape(-1, x.shape[-1]) for x in _full_batches(text, motion, batch))
    if text.shape != motion.shape or text.shape[0] == 0:
        raise InputError(f"need matched, non-empty embeddings, got {text.shape} and {motion.shape}")
    return float(np.linalg.norm(text - motion, axis=-1).mean())


def diversity(
    embeddings: ArrayLike,
    pairs: int = 300,
    rng: np.random.Generator | int | None = None,
    small_set_pairs: int = 100,
) -> float:
    """Mean distance between random pairs of motion embeddings (N, D).

    T2M `calculate_diversity`: two index sets of size S are drawn independently, each without replacement, and
    Diversity = mean_i |x[a_i] - x[b_i]| (a_i may equal b_i). MoMask/MaskControl use S = `pairs` = 300 when
    N > 300 and S = `small_set_pairs` = 100 otherwise. Needs N >= S (the reference asserts N > S).
    """
    x = as_array(embeddings, "embeddings", ndim=2)
    n = x.shape[0]
    times = pairs if n > pairs else small_set_pairs
    if n < times:
        raise InputError(f"diversity draws {times} pairs without replacement; needs {times} samples, got {n}")
    g = _rng(rng)
    first = g.choice(n, times, replace=False)
    second = g.choice(n, times, replace=False)
    return float(np.linalg.norm(x[first] - x[second], axis=-1).mean())


def multimodality(
    embeddings: ArrayLike, pairs: int = 10, rng: np.random.Generator | int | None = None
) -> float:
    """Mean distance between pairs of motions generated for the same text; embeddings (N, R, D).

    T2M `calculate_multimodality`: two sets of `pairs` repeat indices among the R are drawn (each without
    replacement, shared by every text) and MModality = mean over texts and pairs of |x[n, a_i] - x[n, b_i]|.
    The protocol uses R = 30 generations per text and 10 pairs.
    """
    x = as_array(embeddings, "embeddings", ndim=3)
    if x.shape[1] < pairs:
        raise InputError(f"multimodality draws {pairs} of the {x.shape[1]} repeats per text; generate more")
    g = _rng(rng)
    first = g.choice(x.shape[1], pairs, replace=False)
    second = g.choice(x.shape[1], pairs, replace=False)
    return float(np.linalg.norm(x[:, first] - x[:, second], axis=-1).mean())


# ============================================================================================================
# Spatial-control metrics
# ============================================================================================================


def control_errors(
    pred_joints: ArrayLike,
    target_joints: ArrayLike,
    mask: ArrayLike,
    lengths: ArrayLike | list | None = None,
    *,
    reduction: Literal["frame", "location"] = "frame",
) -> dict[str, float]:
    """The strict trajectory / location / average control errors (GMD, OmniControl, MaskControl).

    Args:
        pred_joints: (B, T, 22, 3) generated global joints, metres.
        target_joints: (B, T, 22, 3) control targets (only the masked entries are read).
        mask: (B, T, 22) bool, True where a joint is controlled at a frame.
        lengths: (B,) valid frames per sample; frames >= length are ignored (default: all T).
        reduction: what one "location" is.
            "frame" (default, MaskControl/GMD `compute_kps_error`): e_{s,f} = mean over the controlled joints
            j of frame f of |pred - target|_2; the locations of sample s are its controlled frames F_s.
            "location" (OmniControl `control_l2`): every controlled (frame, joint) pair is a location.
            The two agree whenever one joint is controlled per frame.

    Returns:
        dict with, each averaged over the samples that have at least one controlled location (samples without
        any are skipped):
        traj_fail_50cm / traj_fail_20cm: 1 - all(e <= threshold) per sample (fails if any location is off);
        loc_fail_50cm / loc_fail_20cm: fraction of the sample's locations with e > threshold;
        avg_err: mean e over the sample's locations, metres.
    """
    pred, target = as_joints(pred_joints, "pred_joints"), as_joints(target_joints, "target_joints")
    if pred.shape != target.shape:
        raise InputError(f"pred_joints {pred.shape} and target_joints {target.shape} differ in shape")
    b, t = pred.shape[:2]
    m = as_bool_array(mask, "mask")
    if m.shape != (b, t, sk.NUM_JOINTS):
        raise InputError(f"mask must have shape {(b, t, sk.NUM_JOINTS)}, got {m.shape}")
    n_frames = as_lengths(lengths, b, t)
    m = m & (np.arange(t)[None, :] < n_frames[:, None])[..., None]  # (B, T, 22)
    dist = np.linalg.norm(np.where(m[..., None], pred - target, 0.0), axis=-1)  # (B, T, 22)
    if reduction == "frame":
        per_frame = m.sum(-1)  # (B, T)
        located = per_frame > 0  # (B, T) controlled frames
        err = dist.sum(-1) / np.maximum(per_frame, 1)  # (B, T) e_{s,f}
    elif reduction == "location":
        located = m.reshape(b, -1)  # (B, T*22)
        err = dist.reshape(b, -1)
    else:
        raise InputError(f"reduction must be 'frame' or 'location', got {reduction!r}")
    count = located.sum(-1)  # (B,)
    keep = count > 0
    if not keep.any():
        raise InputError("no sample has a controlled joint inside its length; nothing to measure")
    located, err, count = located[keep], err[keep], count[keep]
    out: dict[str, float] = {}
    for cm, threshold in ((50, 0.5), (20, 0.2)):
        ok = np.where(located, err <= threshold, True)  # uncontrolled locations never fail
        out[f"traj_fail_{cm}cm"] = float((1.0 - ok.all(-1)).mean())
        out[f"loc_fail_{cm}cm"] = float(((located & (err > threshold)).sum(-1) / count).mean())
    out["avg_err"] = float(((err * located).sum(-1) / count).mean())
    keys = ("traj_fail_50cm", "loc_fail_50cm", "avg_err", "traj_fail_20cm", "loc_fail_20cm")
    return {k: out[k] for k in keys}


def per_joint_errors(
    pred_joints: ArrayLike, target_joints: ArrayLike, mask: ArrayLike, length: int | None = None
) -> dict[str, dict[str, float]]:
    """Per-joint control report of one motion: for each controlled joint, by name (`sk.JOINT_NAMES`).

    Args:
        pred_joints, target_joints: (T, 22, 3) metres.
        mask: (T, 22) bool controlled entries.
        length: valid frames (default T).

    Returns:
        {joint_name: {"frames": n controlled frames, "mean": mean L2 error (m), "max": max L2 error (m),
        "share_over_50cm": fraction of its controlled frames with error > 0.5 m}}, joints in id order.
    """
    pred, target = as_array(pred_joints, "pred_joints", 3), as_array(target_joints, "target_joints", 3)
    m = as_bool_array(mask, "mask")
    if pred.shape != target.shape or pred.shape[1:] != (sk.NUM_JOINTS, 3) or m.shape != pred.shape[:2]:
        raise InputError(
            f"need pred/target (T, {sk.NUM_JOINTS}, 3) and mask (T, {sk.NUM_JOINTS}); got {pred.shape}, "
            f"{target.shape}, {m.shape}"
        )
    t = pred.shape[0]
    n = t if length is None else int(as_lengths([length], 1, t)[0])
    m = m.copy()
    m[n:] = False
    dist = np.linalg.norm(pred - target, axis=-1)  # (T, 22)
    report: dict[str, dict[str, float]] = {}
    for j in np.flatnonzero(m.any(0)):
        e = dist[m[:, j], j]
        report[sk.JOINT_NAMES[j]] = {
            "frames": int(e.size),
            "mean": float(e.mean()),
            "max": float(e.max()),
            "share_over_50cm": float((e > 0.5).mean()),
        }
    return report


# ============================================================================================================
# Motion quality: acceleration (foot skating: motion.quality)
# ============================================================================================================


def max_acceleration(
    joints: ArrayLike, lengths: ArrayLike | list | None = None, *, fps: float | None = None
) -> float:
    """ "Max Acc." of ProgMoGen (`get_jittor_stat(order=2, stat="max")`): joints (B, T, 22, 3) -> float.

    Per sample, over its valid frames: a_t = x_{t+2} - 2 x_{t+1} + x_t (t = 0..L-3), |a_t|_2 per joint; the
    max over frames and joints; then the mean over samples. Units m/frame^2 as in ProgMoGen (no fps scaling);
    pass `fps` (e.g. 20) to get m/s^2 (multiplied by fps^2).
    """
    x = as_joints(joints, "joints")
    b, t = x.shape[:2]
    n = as_lengths(lengths, b, t)
    if (n < 3).any():
        raise InputError("max acceleration needs lengths of at least 3 frames")
    acc = np.linalg.norm(x[:, 2:] - 2.0 * x[:, 1:-1] + x[:, :-2], axis=-1)  # (B, T-2, 22)
    valid = np.arange(t - 2)[None, :] < (n - 2)[:, None]  # (B, T-2)
    peak = np.where(valid[..., None], acc, 0.0).max(axis=(1, 2))  # (B,)
    scale = 1.0 if fps is None else float(fps) ** 2
    return float(peak.mean() * scale)


# ============================================================================================================
# HSI tasks (ProgMoGen, MaskControl Tab. 4)
# ============================================================================================================


def _hsi_measures(
    task: str,
    joints: ArrayLike,
    lengths: ArrayLike | list | None,
    targets: ArrayLike | None,
    trim_to_length: bool,
) -> dict[str, np.ndarray]:
    """`generation.objectives.hsi.measure_hsi` (the one definition of the tasks) on float64 inputs."""
    x = as_joints(joints, "joints")
    n = as_lengths(lengths, x.shape[0], x.shape[1])
    heights = None if targets is None else as_array(targets, "targets")
    measured = measure_hsi(
        task, torch.as_tensor(x), torch.as_tensor(n), heights=heights, trim_to_length=trim_to_length
    )
    return {key: value.numpy() for key, value in measured.items()}


def hsi_constraint_error(
    task: str,
    joints: ArrayLike,
    lengths: ArrayLike | list | None = None,
    targets: ArrayLike | None = None,
    *,
    trim_to_length: bool = False,
) -> np.ndarray:
    """Per-sample constraint error (B,) of a ProgMoGen HSI task (`HSI_TASKS`: head_height, barrier, square;
    defined in `generation.objectives.hsi`), metres; joints (B, T, 22, 3), L = lengths, `targets` (B, 3) the
    GT head heights of head_height at frames 0, L//2, L-1. "square" averages over the full padded tensor as
    ProgMoGen does (trim_to_length=False, the default); with trim_to_length=True only frames < L count.
    """
    return _hsi_measures(task, joints, lengths, targets, trim_to_length)["constraint_error"]


def constraint_metrics(violations: ArrayLike, threshold: float = 0.0) -> dict[str, float]:
    """Generic constraint summary of per-sample violations (B,): constraint_error = mean violation,
    unsuccessful_rate = fraction of samples with violation > threshold."""
    v = as_array(violations, "violations").reshape(-1)
    if v.size == 0:
        raise InputError("constraint_metrics needs at least one sample")
    return {"constraint_error": float(v.mean()), "unsuccessful_rate": float((v > threshold).mean())}


def hsi_metrics(
    task: str,
    joints: ArrayLike,
    lengths: ArrayLike | list | None = None,
    targets: ArrayLike | None = None,
    *,
    trim_to_length: bool = False,
) -> dict[str, float]:
    """Constraint error (mean over samples of `hsi_constraint_error`) and unsuccessful rate of an HSI task:
    head_height: any keyframe error >= 0.05 m (ProgMoGen); barrier, square: a hinge error > 0 (ProgMoGen has
    no success script for them)."""
    measured = _hsi_measures(task, joints, lengths, targets, trim_to_length)
    if measured["constraint_error"].size == 0:
        raise InputError("hsi_metrics needs at least one sample")
    return {
        "constraint_error": float(measured["constraint_error"].mean()),
        "unsuccessful_rate": float(measured["unsuccessful"].mean()),
    }


# ============================================================================================================
# Repeats
# ============================================================================================================


def confidence_interval(values: ArrayLike | list) -> tuple[np.ndarray | float, np.ndarray | float]:
    """(mean, 1.96 * std / sqrt(R)) over R repeats along axis 0 of values (R, ...).

    MoMask `get_metric_statistics`: np.std with ddof=0 (population std), R = number of repeats (20 in MoMask,
    10 in MaskControl). Scalars are returned for 1-D input.
    """
    v = as_array(values, "values")
    if v.ndim == 0 or v.shape[0] == 0:
        raise InputError("confidence_interval needs a non-empty sequence of repeats")
    mean = v.mean(axis=0)
    half = 1.96 * v.std(axis=0) / np.sqrt(v.shape[0])
    if v.ndim == 1:
        return float(mean), float(half)
    return mean, half
