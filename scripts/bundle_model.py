"""Copies a trained model folder into the package as the bundled default model, in float16 storage.

usage: python scripts/bundle_model.py runs/small [src/maskcontrol/pretrained/default] [--no-residual]
Prints the folder size and the largest joint difference between fp32 and fp16 weights on a few generations.
"""

import shutil
import sys
from pathlib import Path

import numpy as np
import torch

from maskcontrol.eval.evaluator import Evaluator
from maskcontrol.generation.control import load_control
from maskcontrol.generation.pipeline import MaskControlPipeline
from maskcontrol.models.checkpoint import load_component, save_component

args = [a for a in sys.argv[1:] if not a.startswith("--")]
source = Path(args[0])
target = Path(args[1]) if len(args) > 1 else Path("src/maskcontrol/pretrained/default")
pipe = MaskControlPipeline.from_pretrained(source)
if "--no-residual" in sys.argv:  # base layer only (the residual transformer is optional in generation)
    pipe.residual = None
if target.exists():
    shutil.rmtree(target)
pipe.save_pretrained(target, dtype=torch.float16)
if (source / "evaluator").is_dir():
    evaluator = load_component(Evaluator, source / "evaluator")
    save_component(evaluator, evaluator.config, target / "evaluator", dtype=torch.float16)
size = sum(p.stat().st_size for p in target.rglob("*") if p.is_file())
print(f"bundled {target}: {size / 2**20:.2f} MiB")

half = MaskControlPipeline.from_pretrained(target)
signal = load_control("examples/zigzag_wave.json")
texts = ["a person walks forward", "a person jumps in place", "a person walks in a zigzag and waves"]
for schedule, control in (("none", None), ("fast", signal)):
    lengths = [signal.length] * len(texts)
    a = pipe(texts, lengths, control=control, seed=0, schedule=schedule).joints
    b = half(texts, lengths, control=control, seed=0, schedule=schedule).joints
    print(f"{schedule}: max |fp32 - fp16| joint difference {np.abs(a - b).max() * 1000:.3f} mm")
    if control is not None:  # sampling may branch differently: compare the control error instead
        for name, joints in (("fp32", a), ("fp16", b)):
            error = np.linalg.norm(joints[:, : signal.length] - signal.targets, axis=-1)[:, signal.mask]
            print(f"  {name}: mean control error {error.mean() * 100:.2f} cm, max {error.max() * 100:.2f} cm")
