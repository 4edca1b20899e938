"""Reader of the HumanML3D dataset layout (the real dataset, or one written by `maskcontrol data synth`).

Layout of a dataset folder:
  new_joint_vecs/<id>.npy   features (T, 263), 20 fps
  texts/<id>.txt            one `caption#word/POS word/POS ...#from#to` line per annotation (seconds;
                            0.0#0.0 or NaN = the whole clip; other spans become samples of their own)
  train.txt val.txt test.txt   one id per line
  Mean.npy Std.npy          feature mean/std (263,)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from maskcontrol.errors import InputError
from maskcontrol.files import load_npy
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.feature_layout import FEATURE_DIM
from maskcontrol.motion.features import Normalizer, features_to_joints

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class Caption:
    text: str
    tokens: tuple[str, ...]  # `word/POS` pairs


@dataclass
class MotionRecord:
    """One sample: a motion (or a sub-segment of one) and the captions that describe it."""

    name: str
    features: np.ndarray  # (T, 263), raw (not normalised)
    captions: list[Caption]


def require_layout(root: Path, split: str) -> None:
    """Raise an InputError naming the first missing part of a HumanML3D-layout folder."""
    if not root.is_dir():
        raise InputError(f"dataset folder not found: {root}")
    for part in ("new_joint_vecs", "texts"):
        if not (root / part).is_dir():
            raise InputError(f"dataset {root} is incomplete: missing folder {part}/")
    for part in (f"{split}.txt", "Mean.npy", "Std.npy"):
        if not (root / part).is_file():
            raise InputError(f"dataset {root} is incomplete: missing file {part}")


def parse_text_line(line: str) -> tuple[Caption, float, float] | None:
    """`caption#tokens#from#to` -> (Caption, from, to); None for a blank line. NaN times mean 0."""
    line = line.strip()
    if not line:
        return None
    parts = line.split("#")
    if len(parts) < 4:
        # Tolerate lines without tokens/times: the whole clip.
        return Caption(parts[0].strip(), tuple(parts[1].split()) if len(parts) > 1 else ()), 0.0, 0.0
    caption, tokens, start, end = parts[0], parts[1], parts[2], parts[3]
    try:
        start_s, end_s = float(start), float(end)
    except ValueError:
        start_s = end_s = 0.0
    start_s = 0.0 if math.isnan(start_s) else start_s
    end_s = 0.0 if math.isnan(end_s) else end_s
    return Caption(caption.strip(), tuple(tokens.split())), start_s, end_s


def read_split(
    root: Path, split: str, *, min_frames: int = sk.MIN_FRAMES, max_frames: int = 200
) -> list[MotionRecord]:
    """All samples of a split: whole clips with their whole-clip captions, and each timed caption's segment.

    Clips and segments are kept when min_frames <= length < max_frames (HumanML3D: 40 <= T < 200).
    """
    require_layout(root, split)
    if split not in SPLITS:
        raise InputError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
    ids = [line.strip() for line in (root / f"{split}.txt").read_text().splitlines() if line.strip()]
    records: list[MotionRecord] = []
    for clip_id in ids:
        motion_path = root / "new_joint_vecs" / f"{clip_id}.npy"
        text_path = root / "texts" / f"{clip_id}.txt"
        if not motion_path.is_file() or not text_path.is_file():
            # HumanML3D's split files list a few ids without files; the original loaders skip them too.
            continue
        features = load_npy(motion_path)  # header-checked, never unpickled
        if features.ndim != 2 or features.shape[1] != FEATURE_DIM:
            raise InputError(f"{motion_path} has shape {features.shape}, expected (T, {FEATURE_DIM})")
        whole: list[Caption] = []
        for line in text_path.read_text(encoding="utf-8").splitlines():
            parsed = parse_text_line(line)
            if parsed is None:
                continue
            caption, start, end = parsed
            if start == 0.0 and end == 0.0:
                whole.append(caption)
                continue
            segment = features[int(start * sk.FPS) : int(end * sk.FPS)]
            if min_frames <= len(segment) < max_frames:
                records.append(MotionRecord(f"{clip_id}@{start:g}-{end:g}", segment, [caption]))
        if whole and min_frames <= len(features) < max_frames:
            records.append(MotionRecord(clip_id, features, whole))
    if not records:
        raise InputError(
            f"split {split} of {root} holds no usable clips ({min_frames} to {max_frames - 1} frames)"
        )
    return records


def load_normalizer(root: Path) -> Normalizer:
    """The dataset's Mean.npy / Std.npy."""
    try:
        return Normalizer(load_npy(root / "Mean.npy"), load_npy(root / "Std.npy"))
    except InputError as error:
        raise InputError(f"cannot read Mean.npy/Std.npy of {root}: {error}") from None
    except ValueError as error:  # Normalizer's own shape check
        raise InputError(f"bad Mean.npy/Std.npy of {root}: {error}") from None


class TextMotionDataset(Dataset):
    """(normalised features padded to max_frames, caption, length[, joints]) samples, as in MoMask.

    Each item picks one of its captions, crops the motion to a multiple of `unit_length` frames (with
    probability 1/3 one unit shorter) at a random start. Randomness comes from (seed, epoch, index), so an
    epoch is the same whatever the number of workers or processes; call `set_epoch` every epoch.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        *,
        normalizer: Normalizer | None = None,
        max_frames: int = sk.MAX_FRAMES,
        unit_length: int = sk.UNIT_LENGTH,
        with_joints: bool = False,
        seed: int = 0,
    ) -> None:
        self.root = Path(root)
        self.records = read_split(self.root, split)
        self.normalizer = normalizer or load_normalizer(self.root)
        self.max_frames = max_frames
        self.unit_length = unit_length
        self.with_joints = with_joints
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.records)

    def captions(self) -> list[str]:
        return sorted({c.text for r in self.records for c in r.captions})

    def __getitem__(self, index: int) -> dict:
        rng = np.random.default_rng([self.seed, self.epoch, index])
        record = self.records[index]
        caption = record.captions[int(rng.integers(len(record.captions)))]
        available = min(len(record.features), self.max_frames)
        units = available // self.unit_length
        if rng.integers(3) == 2 and units > 1:  # MoMask: one unit shorter with probability 1/3
            units -= 1
        length = units * self.unit_length
        start = int(rng.integers(0, len(record.features) - length + 1))
        raw = record.features[start : start + length].astype(np.float32)  # (L, 263)
        padded = np.zeros((self.max_frames, FEATURE_DIM), dtype=np.float32)
        padded[:length] = self.normalizer.normalize(raw)
        item = {
            "features": torch.from_numpy(padded),  # (max_frames, 263) normalised, zero-padded
            "caption": caption.text,
            "tokens": " ".join(caption.tokens),
            "length": length,
            "record": index,  # which record and where the crop starts: the stages look up its token ids
            "start": start,
        }
        if self.with_joints:
            joints = np.zeros((self.max_frames, sk.NUM_JOINTS, 3), dtype=np.float32)
            joints[:length] = features_to_joints(torch.from_numpy(raw)).numpy()
            item["joints"] = torch.from_numpy(joints)  # (max_frames, 22, 3) metres, crop-relative world frame
        return item


class MotionWindowDataset(Dataset):
    """Every `window`-frame window of every clip of a split (normalised), for tokenizer training (MoMask:
    64)."""

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        *,
        normalizer: Normalizer | None = None,
        window: int = 64,
    ) -> None:
        self.root = Path(root)
        records = read_split(self.root, split)
        self.normalizer = normalizer or load_normalizer(self.root)
        self.window = window
        # Whole clips only once each (segments are parts of them).
        self.clips = [
            self.normalizer.normalize(r.features).astype(np.float32) for r in records if "@" not in r.name
        ]
        self.clips = [c for c in self.clips if len(c) >= window]
        if not self.clips:
            raise InputError(f"no clip of {root} ({split}) is at least {window} frames long")
        counts = np.array([len(c) - window + 1 for c in self.clips])
        self.offsets = np.concatenate([[0], np.cumsum(counts)])

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def __getitem__(self, index: int) -> torch.Tensor:
        clip = int(np.searchsorted(self.offsets, index, side="right") - 1)
        start = index - int(self.offsets[clip])
        return torch.from_numpy(self.clips[clip][start : start + self.window])  # (window, 263)
