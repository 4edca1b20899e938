"""`make demo`: controlled generation with the bundled model on an example control file; without a bundled
model, the real HumanML3D clip in examples/ is converted and rendered instead."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from maskcontrol.apps.folders import generate_to_folder, write_motion_folder
from maskcontrol.errors import InputError
from maskcontrol.generation.pipeline import MotionSample, default_model_dir
from maskcontrol.motion.io import convert_motion, load_motion

DEMO_PROMPT = "a person walks in a zigzag and waves with the right hand"
DEMO_CONTROL = "zigzag_wave.json"
REAL_CLIP = "000612.npy"


def run_demo(
    out_dir: Path, *, example: str | Path = "examples", model_dir: str | Path | None = None
) -> list[Path]:
    example = Path(example)
    model = Path(model_dir) if model_dir is not None else default_model_dir()
    if (model / "pipeline.json").is_file():
        control = example / DEMO_CONTROL
        if not control.is_file():
            raise InputError(f"demo control file not found: {control}")
        return generate_to_folder(DEMO_PROMPT, out_dir, control=control, model_dir=model_dir, seed=0)
    return render_real_clip(example / REAL_CLIP, out_dir)


def render_real_clip(clip: Path, out_dir: Path) -> list[Path]:
    """Features -> joints -> BVH -> joints, a video and a top view of the real clip."""
    if not clip.is_file():
        raise InputError(f"example clip not found: {clip}")
    motion = load_motion(clip)
    out_dir.mkdir(parents=True, exist_ok=True)
    sample = MotionSample("HumanML3D clip 000612", motion.joints, motion.features, motion.joints)
    written = write_motion_folder(
        out_dir, sample, report={"source": str(clip), "kind": motion.kind}, title="HumanML3D clip 000612"
    )
    reimported = out_dir / "joints_from_bvh.npy"
    convert_motion(out_dir / "motion.bvh", "joints", reimported)
    error = float(np.linalg.norm(np.load(reimported) - motion.joints, axis=-1).max())
    if error > 1e-3:
        raise RuntimeError(f"BVH round trip error {error * 1000:.2f} mm exceeds 1 mm")
    return [*written, reimported]
