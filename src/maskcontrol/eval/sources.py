"""Where the samples of an evaluation come from: the split's ground-truth clips, or HSI prompts.

A source hands the loop batches of sample indices (`batches`) and loads each one (`load`) as a `SourceBatch`:
captions, evaluator tokens, lengths and, for a dataset, the ground truth that becomes the control targets and
the "Real" row. A dataset source re-draws each record's caption and crop every repeat (the dataset's epoch is
the repeat) and shuffles the records with a fixed seed; a prompt source cycles ProgMoGen's HSI captions at one
length and has no ground truth.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maskcontrol.data.dataset import TextMotionDataset
from maskcontrol.errors import InputError
from maskcontrol.eval.protocols import Protocol
from maskcontrol.generation.objectives import HSI_PROMPTS
from maskcontrol.motion import skeleton as sk

__all__ = ["DatasetSource", "PromptSource", "SourceBatch", "protocol_source"]


@dataclass
class SourceBatch:
    """The samples of one batch that a source loaded (those too short for the protocol dropped)."""

    indices: list[int]
    texts: list[str]
    tokens: list[str] | None  # `word/POS` captions for the evaluator; None for prompt sources
    lengths: list[int]
    features: np.ndarray | None  # (B, 196, 263) raw GT, zero after each length
    joints: np.ndarray | None  # (B, 196, 22, 3) GT metres, zero after each length


class DatasetSource:
    """The split's clips: (caption, crop, length) of each record, re-drawn each repeat (dataset epoch)."""

    def __init__(self, data_dir: Path, split: str, limit: int | None, seed: int, min_length: int) -> None:
        self.dataset = TextMotionDataset(data_dir, split, with_joints=True, seed=seed)
        self.size = len(self.dataset) if limit is None else min(limit, len(self.dataset))
        self.seed = seed
        self.min_length = min_length

    def batches(self, repeat: int, batch_size: int) -> list[list[int]]:
        order = np.random.default_rng([self.seed, repeat, 11]).permutation(self.size).tolist()
        return [order[i : i + batch_size] for i in range(0, len(order), batch_size)]

    def load(self, indices: list[int], repeat: int) -> SourceBatch | None:
        self.dataset.set_epoch(repeat)
        items = [self.dataset[i] for i in indices]
        keep = [k for k, it in enumerate(items) if int(it["length"]) >= self.min_length]
        if not keep:
            return None
        items = [items[k] for k in keep]
        frames = self.dataset.max_frames
        lengths = [int(it["length"]) for it in items]
        valid = (np.arange(frames)[None] < np.array(lengths)[:, None])[..., None]  # (B, T, 1)
        features = self.dataset.normalizer.denormalize(np.stack([it["features"].numpy() for it in items]))
        return SourceBatch(
            [indices[k] for k in keep],
            [it["caption"] for it in items],
            [it["tokens"] for it in items],
            lengths,
            (features * valid).astype(np.float32),
            np.stack([it["joints"].numpy() for it in items]),
        )

    @property
    def settings(self) -> dict:
        return {"source": "dataset", "records": len(self.dataset), "samples": self.size}


class PromptSource:
    """HSI prompts (objectives.HSI_PROMPTS, ProgMoGen's locomotion captions) cycled, all `frames` long."""

    def __init__(self, count: int, frames: int) -> None:
        self.prompts = HSI_PROMPTS
        self.size = count
        self.frames = frames

    def batches(self, repeat: int, batch_size: int) -> list[list[int]]:
        return [list(range(i, min(i + batch_size, self.size))) for i in range(0, self.size, batch_size)]

    def load(self, indices: list[int], repeat: int) -> SourceBatch:
        texts = [self.prompts[i % len(self.prompts)] for i in indices]
        return SourceBatch(indices, texts, None, [self.frames] * len(indices), None, None)

    @property
    def settings(self) -> dict:
        return {
            "source": "prompts",
            "samples": self.size,
            "frames": self.frames,
            "prompts": list(self.prompts),
        }


def protocol_source(
    protocol: Protocol, data_dir: str | os.PathLike | None, split: str, limit: int | None, seed: int
) -> DatasetSource | PromptSource:
    """The source of a protocol: the split of `data_dir` (its first `limit` records), or `limit` prompts
    (default: the protocol's `num_prompts`). HSI protocols on a dataset keep only clips of at least 40 frames
    (what the presets need)."""
    if protocol.source == "prompts":
        return PromptSource(limit or protocol.num_prompts, protocol.frames)
    if data_dir is None:
        raise InputError(f"protocol {protocol.name!r} needs a dataset folder (--data)")
    min_length = sk.MIN_FRAMES if protocol.hsi_task else sk.UNIT_LENGTH
    return DatasetSource(Path(data_dir), split, limit, seed, min_length)
