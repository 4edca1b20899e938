"""Statistics of a HumanML3D-layout dataset (synthetic or real): `dataset_stats` and its text, `format_stats`.

Counts of clips, frames and captions, histograms of clip length and mean root speed, the caption vocabulary,
the motion types of synth_info.json, and the foot-skating ratio (`maskcontrol.motion.quality`).
"""

from __future__ import annotations

import json
import os
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from maskcontrol.errors import InputError
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.feature_layout import ROOT_LIN_VEL
from maskcontrol.motion.features import features_to_joints
from maskcontrol.motion.quality import foot_skating_ratio

LOCOMOTION_SPEED = 0.5  # m/s: clips whose mean root speed reaches this count as locomotion in the statistics
_LENGTH_BINS = (40, 60, 80, 100, 120, 140, 160, 180, 200)
_SPEED_BINS = (0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 100.0)


def _histogram(values: Sequence[float], edges: Sequence[float]) -> dict[str, int]:
    counts, _ = np.histogram(np.asarray(values, dtype=np.float64), bins=np.asarray(edges, dtype=np.float64))
    return {f"{edges[i]:g}-{edges[i + 1]:g}": int(c) for i, c in enumerate(counts)}


def dataset_stats(directory: str | os.PathLike[str]) -> dict:
    """Statistics of a HumanML3D-layout folder (synthetic or real).

    Returns counts (clips, frames, splits, captions), histograms of clip length (frames) and of mean root
    speed (m/s), the caption vocabulary, the motion types recorded in synth_info.json (if any), and the
    foot-skating ratio of the locomotion clips (mean root speed >= 0.5 m/s) and of all clips.
    """
    root = Path(directory)
    vectors = root / "new_joint_vecs"
    if not vectors.is_dir():
        raise InputError(f"{root} is not a HumanML3D-layout folder: missing new_joint_vecs/")
    names = sorted(path.stem for path in vectors.glob("*.npy"))
    if not names:
        raise InputError(f"{vectors} holds no .npy clips")
    splits = {}
    for split in ("train", "val", "test"):
        path = root / f"{split}.txt"
        splits[split] = len(path.read_text().split()) if path.is_file() else 0
    lengths, speeds, skating_all, skating_locomotion = [], [], [], []
    words: Counter[str] = Counter()
    tokens: set[str] = set()
    captions = timed = 0
    distinct: set[str] = set()
    for name in names:
        features = np.load(vectors / f"{name}.npy", allow_pickle=False)
        lengths.append(len(features))
        speed = float(np.linalg.norm(features[:, ROOT_LIN_VEL], axis=-1).mean() * sk.FPS)
        speeds.append(speed)
        joints = features_to_joints(torch.from_numpy(features.astype(np.float64))).numpy()
        ratio = foot_skating_ratio(joints[None])
        skating_all.append(ratio)
        if speed >= LOCOMOTION_SPEED:
            skating_locomotion.append(ratio)
        text_path = root / "texts" / f"{name}.txt"
        if text_path.is_file():
            for line in text_path.read_text(encoding="utf-8").splitlines():
                parts = line.strip().split("#")
                if len(parts) < 2 or not parts[0]:
                    continue
                captions += 1
                distinct.add(parts[0].strip().lower())
                for token in parts[1].split():
                    tokens.add(token)
                    words[token.rsplit("/", 1)[0].lower()] += 1
                if len(parts) >= 4 and parts[2:4] != ["0.0", "0.0"]:
                    try:
                        timed += (float(parts[2]), float(parts[3])) != (0.0, 0.0)
                    except ValueError:
                        pass
    info_path = root / "synth_info.json"
    info = json.loads(info_path.read_text()) if info_path.is_file() else {}

    def summary(values: list[float]) -> dict[str, float]:
        if not values:
            return {"clips": 0, "mean": 0.0, "max": 0.0, "over_0.02": 0}
        array = np.asarray(values)
        return {
            "clips": len(values),
            "mean": float(array.mean()),
            "max": float(array.max()),
            "over_0.02": int((array > 0.02).sum()),
        }

    return {
        "directory": str(root),
        "clips": len(names),
        "frames": int(sum(lengths)),
        "hours": float(sum(lengths) / sk.FPS / 3600.0),
        "splits": splits,
        "length_frames": {
            "min": int(min(lengths)),
            "mean": float(np.mean(lengths)),
            "max": int(max(lengths)),
            "histogram": _histogram(lengths, _LENGTH_BINS),
        },
        "root_speed_mps": {"mean": float(np.mean(speeds)), "histogram": _histogram(speeds, _SPEED_BINS)},
        "captions": {
            "lines": captions,
            "distinct": len(distinct),
            "timed_lines": timed,
            "vocabulary_words": len(words),
            "vocabulary_tokens": len(tokens),
            "top_words": dict(words.most_common(15)),
        },
        "motion_types": info.get("motion_types", {}),
        "generator": {
            key: info[key] for key in ("generator", "generator_version", "seed", "n") if key in info
        },
        "skating_ratio": {"locomotion": summary(skating_locomotion), "all": summary(skating_all)},
    }


def format_stats(stats: dict) -> str:
    """Human-readable text of `dataset_stats`."""
    lines = [f"dataset {stats['directory']}"]
    generator = stats.get("generator") or {}
    if generator:
        lines.append("  generator: " + ", ".join(f"{k}={v}" for k, v in generator.items()))
    splits = stats["splits"]
    lines.append(
        f"  clips {stats['clips']}  (train {splits['train']}, val {splits['val']}, "
        f"test {splits['test']})"
        f"  frames {stats['frames']}  ({stats['hours']:.2f} h at {sk.FPS} fps)"
    )

    def bars(histogram: dict[str, int], unit: str) -> list[str]:
        top = max(histogram.values()) or 1
        return [
            f"    {label:>10} {unit:<4} {count:7d} {'#' * round(40 * count / top)}"
            for label, count in histogram.items()
        ]

    length = stats["length_frames"]
    lines.append(f"  length: min {length['min']}, mean {length['mean']:.1f}, max {length['max']} frames")
    lines += bars(length["histogram"], "fr")
    speed = stats["root_speed_mps"]
    lines.append(f"  mean root speed per clip: {speed['mean']:.2f} m/s")
    lines += bars(speed["histogram"], "m/s")
    cap = stats["captions"]
    lines.append(
        f"  captions: {cap['lines']} lines ({cap['distinct']} distinct, "
        f"{cap['timed_lines']} timed), "
        f"vocabulary {cap['vocabulary_words']} words / {cap['vocabulary_tokens']} word/POS tokens"
    )
    lines.append("    most frequent: " + ", ".join(f"{w} {c}" for w, c in cap["top_words"].items()))
    if stats["motion_types"]:
        lines.append("  motion types (segments; body+arms for layered actions):")
        items = sorted(stats["motion_types"].items(), key=lambda item: -item[1])
        for i in range(0, len(items), 4):
            lines.append("    " + "  ".join(f"{k:<18} {v:6d}" for k, v in items[i : i + 4]))
    for group in ("locomotion", "all"):
        skate = stats["skating_ratio"][group]
        lines.append(
            f"  foot skating ({group}, {skate['clips']} clips): mean {skate['mean']:.4f}, "
            f"max {skate['max']:.4f}, clips over 0.02: {skate['over_0.02']}"
        )
    return "\n".join(lines)
