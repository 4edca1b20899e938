"""What a request adds beyond the canvas: the chosen preset's and the uploads' control and objective
(`build_scene`, merged with `merge_controls`), the overlays they draw, and the objective's measures on the
generated joints (`objective_report`)."""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from maskcontrol.apps.web.presets import Preset
from maskcontrol.errors import InputError
from maskcontrol.generation.control import ControlSignal, load_control
from maskcontrol.generation.objectives import WeightedSum, hsi_preset, load_objective, scene_overlays
from maskcontrol.motion import skeleton as sk


@dataclass
class Scene:
    """What the chosen preset and uploads add: a control, an objective, overlays and descriptions."""

    control: ControlSignal | None = None
    objective: Any = None
    hsi: Any = None  # objectives.HSITask
    obstacles: list[dict] = field(default_factory=list)
    regions: list[list[list[float]]] = field(default_factory=list)
    sources: list[str] = field(default_factory=list)


def merge_controls(*signals: ControlSignal | None) -> ControlSignal | None:
    """One signal from several of the same length; later ones win where they overlap."""
    present = [s for s in signals if s is not None]
    if not present:
        return None
    length = present[0].length
    targets = np.zeros((length, sk.NUM_JOINTS, 3), np.float32)
    mask = np.zeros((length, sk.NUM_JOINTS), bool)
    weights = np.zeros((length, sk.NUM_JOINTS), np.float32)
    for s in present:
        if s.length != length:
            raise InputError(f"controls of {s.length} and {length} frames cannot be combined")
        targets = np.where(s.mask[..., None], s.targets, targets)
        weights = np.where(s.mask, s.weights, weights)
        mask |= s.mask
    return ControlSignal(targets, mask, weights)


def load_uploaded_control(path: Path, length: int) -> ControlSignal:
    """An uploaded control (.json or .npy) at `length` frames (JSON frames beyond it are an error)."""
    return load_control(path, length=length)


def load_uploaded_objective(path: Path, length: int):
    """An uploaded objective spec (.json): Python objectives are refused (allow_python=False)."""
    return load_objective(path, length=length, allow_python=False)


def build_scene(
    preset: Preset | None, control_path: Path | None, objective_path: Path | None, length: int
) -> Scene:
    scene = Scene()
    objectives = []
    if preset is not None and preset.kind == "hsi":
        scene.hsi = hsi_preset(preset.source, length)
        objectives.append(scene.hsi.objective)
        scene.sources.append(f"preset {preset.source}")
    elif preset is not None and preset.kind == "control":
        scene.control = load_control(preset.source, length=length)
        scene.sources.append(f"example {Path(preset.source).name}")
    elif preset is not None and preset.kind == "objective":
        objectives.append(load_uploaded_objective(Path(preset.source), length))
        scene.sources.append(f"example objective {Path(preset.source).name}")
    if control_path is not None:
        uploaded = load_uploaded_control(control_path, length)
        scene.control = merge_controls(scene.control, uploaded)
        scene.sources.append("uploaded control")
    if objective_path is not None:
        objectives.append(load_uploaded_objective(objective_path, length))
        scene.sources.append("uploaded objective")
    if objectives:
        scene.objective = (
            objectives[0]
            if len(objectives) == 1
            else WeightedSum(tuple((1.0, term) for objective in objectives for _, term in objective.terms))
        )
        scene.obstacles, scene.regions = scene_overlays(scene.objective)
    return scene


def objective_report(scene: Scene, joints: np.ndarray) -> dict:
    """Objective loss and, for an HSI preset, its constraint measure on the generated joints."""
    if scene.objective is None:
        return {}
    with torch.no_grad():
        batch = torch.as_tensor(joints, dtype=torch.float32)[None]
        lengths = torch.tensor([len(joints)])
        report = {"objective_loss": round(float(scene.objective(batch, lengths)[0]), 6)}
        if scene.hsi is not None:
            for key, value in scene.hsi.measure(batch, lengths).items():
                report[f"hsi_{key}"] = (
                    value[0].item() if value.dtype == torch.bool else round(float(value[0]), 6)
                )
    return report
