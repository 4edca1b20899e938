"""Writing synthetic clips and datasets in the HumanML3D layout.

`synthesize_clip` draws one clip (program, joints, features, captions) from (seed, index);
`synthesize_dataset` writes n of them with the train/val/test split (`split_names`), Mean/Std and
synth_info.json.
"""

from __future__ import annotations

import json
import multiprocessing
import os
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from maskcontrol.data.synth.captions import CaptionLine, describe
from maskcontrol.data.synth.compose import program_to_joints
from maskcontrol.data.synth.programs import Program, sample_program
from maskcontrol.data.synth.rig import FPS
from maskcontrol.errors import InputError
from maskcontrol.motion.features import Normalizer, features_to_joints, joints_to_features
from maskcontrol.progress import bar_over, progress_bar

GENERATOR_VERSION = "1.1"


@dataclass
class SynthClip:
    """One synthesized clip in HumanML3D form."""

    name: str
    program: Program
    features: np.ndarray  # (T-1, 263) float32
    joints: np.ndarray  # (T-1, 22, 3) float32, features_to_joints(features)
    captions: list[CaptionLine]

    def text(self) -> str:
        return "".join(line.line() + "\n" for line in self.captions)


def clip_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of clip `index` of a dataset with global `seed` (independent of every other clip)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), int(index)])))


def synthesize_clip(seed: int, index: int, program: Program | None = None) -> SynthClip:
    """Clip `index` of the dataset with this seed: a random program (or the one given), its motion and
    captions."""
    rng = clip_rng(seed, index)
    if program is None:
        program = sample_program(rng)
    joints = program_to_joints(program, rng)  # (T, 22, 3) float64
    captions = describe(program, rng)
    features, _ = joints_to_features(joints, retarget=False)  # the skeleton is already canonical
    recovered = features_to_joints(torch.from_numpy(features.astype(np.float64))).numpy().astype(np.float32)
    return SynthClip(f"{index:06d}", program, features, recovered, captions)


def _clip_kinds(program: Program) -> list[str]:
    kinds = [segment.action.kind for segment in program.segments]
    kinds += [f"{segment.action.kind}+{segment.arms.kind}" for segment in program.segments if segment.arms]
    return kinds


@dataclass(frozen=True)
class _ClipSummary:
    index: int
    frames: int
    kinds: tuple[str, ...]
    segments: int
    mean: np.ndarray  # (263,) float64 per-clip feature mean
    m2: np.ndarray  # (263,) float64 sum of squared deviations from the clip mean


def _write_clip(task: tuple[str, int, int]) -> _ClipSummary:
    out, seed, index = task
    root = Path(out)
    clip = synthesize_clip(seed, index)
    np.save(root / "new_joint_vecs" / f"{clip.name}.npy", clip.features)
    np.save(root / "new_joints" / f"{clip.name}.npy", clip.joints)
    (root / "texts" / f"{clip.name}.txt").write_text(clip.text(), encoding="utf-8")
    values = clip.features.astype(np.float64)
    mean = values.mean(0)
    return _ClipSummary(
        index,
        len(values),
        tuple(_clip_kinds(clip.program)),
        len(clip.program.segments),
        mean,
        ((values - mean) ** 2).sum(0),
    )


def _worker_init() -> None:
    torch.set_num_threads(1)


def split_names(names: Sequence[str], seed: int) -> dict[str, list[str]]:
    """Deterministic 80/10/10 train/val/test split (each list sorted)."""
    order = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), 0x5EED]))).permutation(
        len(names)
    )
    n_val = n_test = len(names) // 10
    n_train = len(names) - n_val - n_test
    parts = {
        "train": order[:n_train],
        "val": order[n_train : n_train + n_val],
        "test": order[n_train + n_val :],
    }
    return {split: sorted(names[i] for i in index) for split, index in parts.items()}


def _merge_moments(summaries: Sequence[_ClipSummary]) -> tuple[np.ndarray, np.ndarray]:
    """Mean and (population) std over all frames of the clips, merged clip by clip (Chan et al.)."""
    count, mean, m2 = 0, np.zeros(263), np.zeros(263)
    for s in summaries:
        total = count + s.frames
        delta = s.mean - mean
        mean = mean + delta * (s.frames / total)
        m2 = m2 + s.m2 + delta**2 * (count * s.frames / total)
        count = total
    return mean, np.sqrt(m2 / max(count, 1))


def synthesize_dataset(
    out_dir: str | os.PathLike[str], n: int, seed: int = 0, workers: int | None = None, progress: bool = False
) -> dict:
    """Write n synthetic clips in the HumanML3D layout and return the contents of synth_info.json.

    Layout of out_dir:
      new_joint_vecs/<id>.npy   features (T-1, 263) float32
      new_joints/<id>.npy       joints (T-1, 22, 3) float32: features_to_joints of the features
      texts/<id>.txt            `caption#word/POS ...#from#to` lines (3 whole-clip lines, plus one timed line
                                per segment of at least 40 frames in composed clips)
      train.txt val.txt test.txt   80/10/10 split, one id per line
      Mean.npy Std.npy          (263,) from the train split, HumanML3D's per-group std (`Normalizer.fit`)
      synth_info.json           generator version, seed, n, split sizes, counts per motion type
    Ids are 000000, 000001, ... Clip i depends only on (seed, i), so the same seed writes byte-identical files
    with any number of workers. workers: processes (default 2, at most the CPU count); 1 runs in this process.
    progress: a bar of the clips written.
    """
    if n < 1:
        raise InputError(f"n must be at least 1, got {n}")
    if workers is not None and workers < 1:
        raise InputError(f"workers must be at least 1, got {workers}")
    root = Path(out_dir)
    for folder in ("new_joint_vecs", "new_joints", "texts"):
        (root / folder).mkdir(parents=True, exist_ok=True)
    workers = min(workers or 2, os.cpu_count() or 1, n)
    tasks = [(str(root), int(seed), index) for index in range(n)]
    bar = progress_bar(n, "synthesizing", enabled=progress, unit="clip")
    if workers == 1:
        summaries = [_write_clip(task) for task in bar_over(tasks, bar)]
    else:
        # fork where there is one (fast start, as torch's DataLoader does; the workers run torch on one
        # thread, so no OpenMP pool is entered after the fork); spawn elsewhere.
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        with multiprocessing.get_context(method).Pool(workers, initializer=_worker_init) as pool:
            chunks = max(1, min(16, n // (4 * workers)))
            summaries = list(bar_over(pool.imap(_write_clip, tasks, chunksize=chunks), bar))
    bar.close()
    names = [f"{index:06d}" for index in range(n)]
    splits = split_names(names, seed)
    for split, members in splits.items():
        (root / f"{split}.txt").write_text("".join(name + "\n" for name in members), encoding="utf-8")
    train = set(splits["train"])
    mean, std = _merge_moments([s for s in summaries if f"{s.index:06d}" in train])
    # Normalizer.fit averages the std within each feature group; two rows mean -+ std have exactly this
    # mean/std.
    normalizer = Normalizer.fit(np.stack([mean - std, mean + std]))
    np.save(root / "Mean.npy", normalizer.mean)
    np.save(root / "Std.npy", normalizer.std)
    kinds = Counter(kind for s in summaries for kind in s.kinds)
    info = {
        "generator": "maskcontrol.data.synth",
        "generator_version": GENERATOR_VERSION,
        "seed": int(seed),
        "n": int(n),
        "fps": FPS,
        "splits": {split: len(members) for split, members in splits.items()},
        "frames_total": int(sum(s.frames for s in summaries)),
        "segments_per_clip": {str(k): v for k, v in sorted(Counter(s.segments for s in summaries).items())},
        "motion_types": dict(sorted(kinds.items())),
    }
    (root / "synth_info.json").write_text(json.dumps(info, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return info
