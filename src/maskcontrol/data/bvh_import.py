"""Importing real motion (BVH clips with user-supplied captions) into the HumanML3D layout.

The captions file has one `name<TAB>caption` line per caption (several lines per clip allowed); `name` is the
BVH file's stem. Clips are converted to 20 fps joints, then to features by the HumanML3D process; tokens get a
simple `word/POS` tagging (the lexicon tagger of the synthesizer where it knows the word, OTHER elsewhere,
which the evaluator maps like GloVe's unknown words).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import torch

from maskcontrol.data.synth.writer import split_names
from maskcontrol.errors import InputError
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.bvh import read_bvh
from maskcontrol.motion.features import Normalizer, features_to_joints, joints_to_features

MAX_CLIP_FRAMES = 199  # HumanML3D keeps clips shorter than 200 frames; longer ones are cut into pieces


def read_captions(path: Path) -> dict[str, list[str]]:
    if not path.is_file():
        raise InputError(f"captions file not found: {path}")
    captions: dict[str, list[str]] = {}
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip() or line.startswith("#"):
            continue
        if "\t" not in line:
            raise InputError(f"{path}:{number}: expected `name<TAB>caption`")
        name, caption = line.split("\t", 1)
        caption = " ".join(caption.replace("#", " ").split())
        if not caption:
            raise InputError(f"{path}:{number}: empty caption")
        captions.setdefault(name.strip(), []).append(caption)
    if not captions:
        raise InputError(f"{path} holds no captions")
    return captions


def simple_tokens(caption: str) -> str:
    """`word/POS` tokens: lower-cased alphabetic words, tagged by a tiny closed-class lexicon."""
    closed = {
        "a": "DET",
        "an": "DET",
        "the": "DET",
        "his": "DET",
        "her": "DET",
        "their": "DET",
        "and": "CCONJ",
        "then": "ADV",
        "while": "SCONJ",
        "with": "ADP",
        "to": "ADP",
        "in": "ADP",
        "on": "ADP",
        "person": "NOUN",
        "man": "NOUN",
        "woman": "NOUN",
        "someone": "PRON",
        "he": "PRON",
        "she": "PRON",
        "left": "ADJ",
        "right": "ADJ",
        "hand": "NOUN",
        "arm": "NOUN",
        "leg": "NOUN",
        "foot": "NOUN",
    }
    words = re.findall(r"[a-zA-Z]+", caption.lower())
    return " ".join(f"{w}/{closed.get(w, 'OTHER')}" for w in words)


def import_bvh_dataset(bvh_dir: Path, captions_file: Path, out_dir: Path, *, seed: int = 0) -> int:
    """Write every captioned BVH clip of `bvh_dir` into a HumanML3D-layout `out_dir`;
    returns the clip count."""
    if not bvh_dir.is_dir():
        raise InputError(f"BVH folder not found: {bvh_dir}")
    captions = read_captions(captions_file)
    files = sorted(bvh_dir.glob("*.bvh"))
    missing = sorted(set(captions) - {f.stem for f in files})
    if missing:
        raise InputError(f"captions name clips with no .bvh file: {', '.join(missing[:5])}")
    clips: dict[str, tuple[np.ndarray, list[str]]] = {}
    for path in files:
        if path.stem not in captions:
            continue
        joints = read_bvh(path)  # (T, 22, 3) at 20 fps
        pieces = [joints[s : s + MAX_CLIP_FRAMES + 1] for s in range(0, len(joints), MAX_CLIP_FRAMES)]
        for i, piece in enumerate(pieces):
            if len(piece) <= sk.MIN_FRAMES:
                continue
            features, _ = joints_to_features(piece)
            clips[f"{path.stem}_{i:02d}" if len(pieces) > 1 else path.stem] = (features, captions[path.stem])
    if not clips:
        raise InputError(f"no captioned clip of {bvh_dir} is longer than {sk.MIN_FRAMES} frames")
    for sub in ("new_joint_vecs", "new_joints", "texts"):
        (out_dir / sub).mkdir(parents=True, exist_ok=True)
    for name, (features, lines) in clips.items():
        np.save(out_dir / "new_joint_vecs" / f"{name}.npy", features)
        np.save(out_dir / "new_joints" / f"{name}.npy", features_to_joints(torch.as_tensor(features)).numpy())
        text = "".join(f"{c}#{simple_tokens(c)}#0.0#0.0\n" for c in lines)
        (out_dir / "texts" / f"{name}.txt").write_text(text, encoding="utf-8")
    splits = split_names(sorted(clips), seed)
    if len(clips) < 10:  # too few to split: every clip in every split
        splits = {split: sorted(clips) for split in splits}
    for split, names in splits.items():
        (out_dir / f"{split}.txt").write_text("".join(f"{n}\n" for n in names))
    normalizer = Normalizer.fit(np.concatenate([clips[n][0] for n in splits["train"]]))
    np.save(out_dir / "Mean.npy", normalizer.mean)
    np.save(out_dir / "Std.npy", normalizer.std)
    return len(clips)
