"""Writes the example control files in examples/ (run from the repository root)."""

import json
from pathlib import Path

import numpy as np

from maskcontrol.generation.control import ControlSignal, control_to_spec
from maskcontrol.motion import skeleton as sk

OUT = Path("examples")
PELVIS_HEIGHT = 0.92  # metres, standing pelvis height of the canonical skeleton


def save(name: str, spec: dict, text: str) -> None:
    spec = {"text": text, **spec}
    (OUT / name).write_text(json.dumps(spec, indent=1) + "\n")


# Paper Fig. 3: a zigzag pelvis path (every 4th frame) with the right wrist waving overhead mid-way.
length = 160
frames = np.arange(0, length, 4)
z = frames / (length - 1) * 3.2
x = 0.45 * np.sign(np.sin(2 * np.pi * z / 1.6)) * np.abs(np.sin(2 * np.pi * z / 1.6)) ** 0.5
dense = np.full((length, sk.NUM_JOINTS, 3), np.nan)
dense[frames, sk.PELVIS] = np.stack([x, np.full_like(z, PELVIS_HEIGHT), z], -1)
wave = np.arange(60, 120, 6)
zw = wave / (length - 1) * 3.2
xw = 0.45 * np.sign(np.sin(2 * np.pi * zw / 1.6)) * np.abs(np.sin(2 * np.pi * zw / 1.6)) ** 0.5
dense[wave, sk.RIGHT_WRIST] = np.stack([xw - 0.25 + 0.12 * np.sin(wave / 3), np.full_like(zw, 1.7), zw], -1)
save(
    "zigzag_wave.json",
    control_to_spec(ControlSignal.from_dense(dense)),
    "a person walks in a zigzag and waves with the right hand",
)

# A circle of radius 1 m with a wavy left wrist (the authors' control_joint.py example).
length = 196
t = np.linspace(0, 2 * np.pi, length)
dense = np.full((length, sk.NUM_JOINTS, 3), np.nan)
dense[:, sk.PELVIS] = np.stack([1 - np.cos(t), PELVIS_HEIGHT + 0.03 * np.sin(5 * t), np.sin(t)], -1)
dense[::2, sk.LEFT_WRIST] = np.stack([1 - 1.3 * np.cos(t), 1.3 + 0.1 * np.sin(5 * t), 1.3 * np.sin(t)], -1)[
    ::2
]
save(
    "circle_wavy_wrist.json",
    control_to_spec(ControlSignal.from_dense(dense)),
    "a person walks in a circle counter-clockwise",
)
np.save(OUT / "circle_wavy_wrist.npy", dense.astype(np.float32))  # the .npy format: NaN where free

# A single keyframe: the right hand at a point in front of the chest at frame 60.
save(
    "hand_keyframe.json",
    {"length": 120, "targets": [{"joint": "right_wrist", "frame": 60, "position": [-0.15, 1.35, 0.45]}]},
    "a person reaches forward with the right hand",
)

# Stepping stones: alternate feet placed on stones along +Z.
targets = []
for i, frame in enumerate(range(20, 180, 20)):
    foot = "left_foot" if i % 2 == 0 else "right_foot"
    x = 0.12 if foot == "left_foot" else -0.12
    targets.append({"joint": foot, "frame": frame, "position": [x, 0.04, 0.35 + 0.35 * i]})
save("stepping_stones.json", {"length": 196, "targets": targets}, "a person walks forward carefully")
