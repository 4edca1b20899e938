"""The metrics of one row of a table in one repeat: the same code for the ground truth and for every variant.

A row's motions of a repeat are gathered batch by batch in `RowSamples` (padded to 196 frames by
`pad_frames`), then `row_metrics` computes, per metric group of the protocol:
  text     FID, R-precision top-1/2/3 (32 texts ranked against each other), MM-Dist (`matching_score`) and
           Diversity, from the embeddings of the Guo et al. evaluator (`TextMotionEmbedder`), plus
           Multimodality when its extra generations were made
  quality  foot skating (trimmed to each length, ProgMoGen; the authors' code divides by 195) and the
           max acceleration
  control  trajectory / location failure rates at 50 and 20 cm and the average error
           (`metrics.control_errors`)
  hsi      the mean constraint error and the unsuccessful rate of the HSI task
A metric that cannot be computed on the samples at hand (e.g. FID with singular covariances) is NaN, with a
note saying why.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.linalg import LinAlgWarning

from maskcontrol.errors import InputError, one_line
from maskcontrol.eval import metrics as M
from maskcontrol.eval.evaluator import Evaluator
from maskcontrol.eval.word_vectors import WordVectorizer, encode_captions
from maskcontrol.motion.quality import bone_length_deviation, foot_skating_ratio

__all__ = [
    "MULTIMODALITY_PAIRS",
    "R_PRECISION_BATCH",
    "RowSamples",
    "TextMotionEmbedder",
    "pad_frames",
    "row_metrics",
]

R_PRECISION_BATCH = 32  # texts ranked against each other (every paper)
MULTIMODALITY_PAIRS = 10


@dataclass
class RowSamples:
    """One row's motions (and HSI scores, multimodality embeddings) over the batches of one repeat."""

    joints: list[np.ndarray] = field(default_factory=list)  # (B, 196, 22, 3)
    features: list[np.ndarray] = field(default_factory=list)  # (B, 196, 263) raw
    hsi_error: list[np.ndarray] = field(default_factory=list)
    hsi_failed: list[np.ndarray] = field(default_factory=list)
    mm_embeddings: list[np.ndarray] = field(default_factory=list)  # (B, S, D)


def pad_frames(x: np.ndarray, frames: int, lengths: list[int]) -> np.ndarray:
    """(B, T, ...) -> (B, frames, ...), zero at and after each length."""
    x = np.asarray(x, dtype=np.float32)
    if x.shape[1] < frames:
        x = np.concatenate([x, np.zeros((x.shape[0], frames - x.shape[1], *x.shape[2:]), np.float32)], axis=1)
    x = x[:, :frames].copy()
    for b, length in enumerate(lengths):
        x[b, length:] = 0.0
    return x


class TextMotionEmbedder:
    """Text and motion embeddings of the Guo et al. evaluator, in batches of 64 (its own normaliser)."""

    def __init__(self, evaluator: Evaluator, vectorizer: WordVectorizer) -> None:
        self.evaluator = evaluator.eval()
        self.vectorizer = vectorizer
        self.normalizer = evaluator.normalizer
        self.device = evaluator.feature_mean.device

    @torch.no_grad()
    def texts(self, tokens: list[str]) -> np.ndarray:
        """(N, coemb) embeddings of N `word/POS` captions."""
        out = []
        for i in range(0, len(tokens), 64):
            words, pos, n = encode_captions(
                self.vectorizer, tokens[i : i + 64], self.evaluator.config.max_text_len
            )
            out.append(self.evaluator.embed_texts(words, pos, n).float().cpu().numpy())
        return np.concatenate(out)

    @torch.no_grad()
    def motions(self, features: np.ndarray, lengths: np.ndarray) -> np.ndarray:
        """(N, coemb) embeddings of N raw motions (N, T, 263) of `lengths` (N,) frames."""
        out = []
        for i in range(0, len(features), 64):
            x = torch.as_tensor(self.normalizer.normalize(features[i : i + 64]), dtype=torch.float32)
            embedded = self.evaluator.embed_motions(x.to(self.device), lengths[i : i + 64])
            out.append(embedded.float().cpu().numpy())
        return np.concatenate(out)


def _guarded(fn: Callable[[], float], notes: set[str], what: str) -> float:
    """fn(), or NaN with a note when the samples do not allow it (too few, singular covariances)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", LinAlgWarning)  # singular covariances: noted by the caller
            return float(fn())
    except (InputError, ValueError, np.linalg.LinAlgError) as error:
        notes.add(f"{what}: not computed ({one_line(error, 160)})")
        return float("nan")


def row_metrics(
    samples: RowSamples,
    lengths: np.ndarray,
    masks: np.ndarray | None,
    gt_joints: np.ndarray | None,
    text: TextMotionEmbedder | None,
    text_embeddings: np.ndarray | None,
    gt_embeddings: np.ndarray | None,
    rng_seed: int,
    groups: set[str],
    notes: set[str],
) -> dict[str, float]:
    """metric -> value of one row in one repeat (N samples), for the metric `groups` asked.

    Args:
        samples: the row's motions of the repeat.
        lengths: (N,) frames; masks: (N, 196, 22) control targets (None without joint control);
            gt_joints: (N, 196, 22, 3) the ground truth they were taken from.
        text: the evaluator (None: no text-motion metrics); text_embeddings (N, coemb) of the captions,
            gt_embeddings (N, coemb) of the ground-truth motions (the FID reference).
        rng_seed: the draws of Diversity and Multimodality.
        notes: collects why a metric is NaN or computed on fewer samples than the papers.
    """
    joints = np.concatenate(samples.joints)
    out: dict[str, float] = {}
    n = len(joints)
    if "text" in groups and text is not None and text_embeddings is not None:
        motion = text.motions(np.concatenate(samples.features), lengths)
        batch = min(R_PRECISION_BATCH, n)
        top = min(3, batch)
        r = M.r_precision(text_embeddings, motion, batch=batch, top_k=top)
        for k in range(3):
            out[f"r_precision_top{k + 1}"] = float(r[k]) if k < top else float("nan")
        out["matching_score"] = M.matching_score(text_embeddings, motion, batch=batch)
        out["fid"] = _guarded(lambda: M.fid(gt_embeddings, motion), notes, "fid")
        if n <= motion.shape[1]:
            notes.add(f"fid: {n} samples for {motion.shape[1]}-d embeddings (singular covariances)")
        pairs = min(100, n)
        out["diversity"] = _guarded(
            lambda: M.diversity(motion, pairs=300, small_set_pairs=pairs, rng=rng_seed), notes, "diversity"
        )
        if n <= 300 and pairs < 100:
            notes.add(f"diversity: {pairs} pairs (fewer than 100 samples)")
        if samples.mm_embeddings:
            out["multimodality"] = M.multimodality(
                np.concatenate(samples.mm_embeddings), MULTIMODALITY_PAIRS, rng=rng_seed
            )
    if "quality" in groups:
        out["foot_skating"] = foot_skating_ratio(joints, lengths)
        out["max_acceleration"] = M.max_acceleration(joints, lengths)
        out["bone_length_deviation"] = bone_length_deviation(joints, lengths)
    if "control" in groups and masks is not None:
        out.update(M.control_errors(joints, gt_joints, masks, lengths))
    if "hsi" in groups and samples.hsi_error:
        errors, failed = np.concatenate(samples.hsi_error), np.concatenate(samples.hsi_failed)
        out["constraint_error"] = float(errors.mean())
        out["unsuccessful_rate"] = float(failed.mean())
    return out
