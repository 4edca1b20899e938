"""Frames of generated motions for held-out captions (README picture): 5 frames per motion folder.

usage: .venv/bin/python scripts/t2m_pictures.py OUT.png DIR [DIR ...]   (DIRs from `maskcontrol generate`)
"""

import json
import sys
import tempfile
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from maskcontrol.motion.render import render_animation

rows = []
for folder in map(Path, sys.argv[2:]):
    joints = np.load(folder / "joints.npy")
    joints = joints[0] if joints.ndim == 4 else joints
    text = json.loads((folder / "report.json").read_text()).get("text", folder.name)
    text = text[0] if isinstance(text, list) else text
    with tempfile.TemporaryDirectory() as tmp:
        video = Path(tmp) / "m.mp4"
        render_animation(joints, video, title=str(text)[:60], size=320)
        movie = iio.imread(video, index=None)
    rows.append(np.concatenate([movie[i] for i in np.linspace(0, len(movie) - 1, 5).astype(int)], axis=1))
iio.imwrite(sys.argv[1], np.concatenate(rows, axis=0))
print("wrote", sys.argv[1])
