"""Training the evaluator: `EvaluatorTask`, the `training.fit` task of the text-motion matching model.

Training follows T2M's `TextMotionMatchTrainer`: `evaluator.contrastive_loss` of the co-embeddings of a batch
of `TextMotionDataset` items, positive pairs pulled together and negatives (the motions of the batch shifted
by a random offset) pushed beyond a margin of 10. The official shift can be 0 (negatives equal to positives);
ours is drawn in [1, B-1]. The official movement encoder was pre-trained in a motion autoencoder (T2M
"Decomp") and frozen; that pre-training is skipped here: by default the movement encoder is trained jointly by
the contrastive loss, and `freeze_movement=True` keeps it fixed (e.g. when it was initialised from the
official checkpoint). Validation reports R-precision and the matching score of the validation split.

`evaluator_stage(data_dir, preset_name)` builds the task of `maskcontrol train evaluator` at a preset size.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import default_collate

from maskcontrol.data.dataset import TextMotionDataset
from maskcontrol.errors import InputError
from maskcontrol.eval.evaluator import Evaluator, EvaluatorConfig, contrastive_loss
from maskcontrol.eval.metrics import matching_score, r_precision
from maskcontrol.eval.word_vectors import MiniLMWordVectorizer, WordVectorizer, encode_captions

__all__ = ["EVALUATOR_PRESETS", "EvaluatorTask", "embed_pairs", "evaluator_stage"]

EVALUATOR_PRESETS = ("tiny", "small", "paper")  # the --preset names of `maskcontrol train evaluator`


@torch.no_grad()
def embed_pairs(
    evaluator: Evaluator,
    vectorizer: WordVectorizer,
    dataset: Any,
    *,
    batch_size: int = 32,
    order: Sequence[int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Text and motion embeddings (N, coemb) of a `TextMotionDataset`'s items (features, tokens, length),
    in `order` (default: the dataset order), computed in eval mode (the module's mode is restored)."""
    indices = list(range(len(dataset))) if order is None else list(order)
    was_training = evaluator.training
    evaluator.eval()
    texts, motions = [], []
    try:
        for start in range(0, len(indices), batch_size):
            batch = default_collate([dataset[i] for i in indices[start : start + batch_size]])
            words, pos, sent_len = encode_captions(vectorizer, batch["tokens"], evaluator.config.max_text_len)
            t, m = evaluator(words, pos, sent_len, batch["features"], batch["length"])
            texts.append(t.float().cpu().numpy())
            motions.append(m.float().cpu().numpy())
    finally:
        evaluator.train(was_training)
    return np.concatenate(texts), np.concatenate(motions)


class EvaluatorTask:
    """Training the evaluator with `training.fit`: a `TrainingTask` over a HumanML3D-layout folder.

    Batches are `TextMotionDataset` items (normalised features, caption tokens, length); the loss is
    `contrastive_loss` with a shift drawn from the step's generator. Validation embeds the validation split in
    a fixed shuffled order and reports R-precision (top-3 first, the metric to watch) and the matching score.

    Args:
        dataset_dir: the dataset folder (its Mean.npy / Std.npy become the evaluator's normaliser).
        config: model sizes; `word_dim` must match the vectorizer.
        vectorizer: word vectors (default: `MiniLMWordVectorizer()`).
        margin: negative margin of the contrastive loss (T2M: 10).
        freeze_movement: keep the movement encoder fixed and in eval mode (T2M trains it beforehand).
        train_split, val_split: split names.
        val_batch_size: R-precision batch (32 in every paper; smaller validation sets use one batch of all).
        seed: the datasets' crop/caption seed and the validation order.
    """

    def __init__(
        self,
        dataset_dir: str | os.PathLike,
        config: EvaluatorConfig | None = None,
        *,
        vectorizer: WordVectorizer | None = None,
        margin: float = 10.0,
        freeze_movement: bool = False,
        train_split: str = "train",
        val_split: str = "val",
        val_batch_size: int = 32,
        seed: int = 0,
    ) -> None:
        self.config = config or EvaluatorConfig()
        self.vectorizer = vectorizer or MiniLMWordVectorizer()
        if self.vectorizer.dim != self.config.word_dim:
            raise InputError(
                f"the vectorizer gives {self.vectorizer.dim}-d words, config.word_dim is "
                f"{self.config.word_dim}"
            )
        if margin <= 0:
            raise InputError(f"margin must be positive, got {margin}")
        self.margin = float(margin)
        self.freeze_movement = freeze_movement
        self.val_batch_size = val_batch_size
        self.seed = seed
        frames = self.config.max_motion_len
        self.dataset = TextMotionDataset(dataset_dir, train_split, max_frames=frames, seed=seed)
        self.val_dataset = TextMotionDataset(
            dataset_dir,
            val_split,
            normalizer=self.dataset.normalizer,
            max_frames=self.config.max_motion_len,
            seed=seed + 1,
        )
        self.module = Evaluator(self.config)
        self.module.set_normalizer(self.dataset.normalizer)
        if freeze_movement:
            self.module.movement_encoder.requires_grad_(False)

    def parameters(self) -> Iterator[nn.Parameter]:
        return (p for p in self.module.parameters() if p.requires_grad)

    def training_step(
        self, module: nn.Module, batch: dict, generator: torch.Generator
    ) -> tuple[Tensor, dict]:
        if self.freeze_movement:
            self.module.movement_encoder.eval()
        words, pos, sent_len = encode_captions(self.vectorizer, batch["tokens"], self.config.max_text_len)
        text_embs, motion_embs = module(words, pos, sent_len, batch["features"], batch["length"])
        b = text_embs.shape[0]
        shift = 1 + int(torch.randint(b - 1, (1,), generator=generator)) if b > 1 else 0
        loss, positive, negative = contrastive_loss(text_embs, motion_embs, shift, self.margin)
        return loss, {"loss_pos": positive.detach(), "loss_neg": negative.detach()}

    def validate(self) -> dict[str, float]:
        order = np.random.default_rng(self.seed).permutation(len(self.val_dataset)).tolist()
        text, motion = embed_pairs(self.module, self.vectorizer, self.val_dataset, order=order)
        batch = min(self.val_batch_size, len(text))
        r = r_precision(text, motion, batch=batch, top_k=min(3, batch))
        metrics = {f"r_precision_top{k + 1}": float(v) for k, v in enumerate(r)}
        metrics = {"r_precision_top3": metrics.pop("r_precision_top3", float("nan")), **metrics}
        metrics["matching_score"] = matching_score(text, motion, batch=batch)
        return metrics


def evaluator_stage(data_dir: Path, preset_name: str) -> EvaluatorTask:
    """The `EvaluatorTask` of `maskcontrol train evaluator` over `data_dir` at a preset size: "tiny", "small",
    or "paper" (the official sizes, with the default vectorizer's word size instead of GloVe's 300)."""
    if preset_name == "tiny":
        config = EvaluatorConfig.tiny()
    elif preset_name == "small":
        config = EvaluatorConfig.small()
    elif preset_name == "paper":
        config = EvaluatorConfig.paper(word_dim=EvaluatorConfig().word_dim)
    else:
        raise InputError(
            f"unknown evaluator preset {preset_name!r}; choose one of {', '.join(EVALUATOR_PRESETS)}"
        )
    return EvaluatorTask(data_dir, config)
