"""What an objective shows of a motion: its spheres and boxes as obstacles and its floor regions, in the
renderer's overlay format, and its values on a motion for the report."""

from __future__ import annotations

import numpy as np
import torch

from maskcontrol.generation.objectives.base import Objective, WeightedSum
from maskcontrol.generation.objectives.obstacles import AvoidBoxes, AvoidSpheres
from maskcontrol.generation.objectives.regions import StayInRegion


def scene_overlays(objective) -> tuple[list[dict], list[list[list[float]]]]:
    """Obstacles and floor regions of an objective, in the renderer's overlay format."""
    obstacles: list[dict] = []
    regions: list[list[list[float]]] = []
    terms = objective.terms if isinstance(objective, WeightedSum) else ((1.0, objective),)
    for _, term in terms:
        if isinstance(term, AvoidSpheres):
            obstacles += [
                {"type": "sphere", "center": list(c), "radius": r}
                for c, r in zip(term.centers, term.radii, strict=True)
            ]
        elif isinstance(term, AvoidBoxes):
            obstacles += [
                {"type": "box", "min": list(lo), "max": list(hi)}
                for lo, hi in zip(term.mins, term.maxs, strict=True)
            ]
        elif isinstance(term, StayInRegion):
            regions.append([list(v) for v in term.vertices])
    return obstacles, regions


def objective_values(objective: Objective, joints: np.ndarray) -> dict:
    """The objective's value on one motion (T, 22, 3), and each term's (type, weight, value) for a sum."""
    with torch.no_grad():
        batch = torch.as_tensor(np.asarray(joints), dtype=torch.float32)[None]  # (1, T, 22, 3)
        lengths = torch.tensor([batch.shape[1]])
        report: dict = {"total": round(float(objective(batch, lengths)[0]), 6)}
        if isinstance(objective, WeightedSum):
            report["terms"] = [
                {
                    "type": getattr(term, "type_name", type(term).__name__),
                    "weight": weight,
                    "value": round(float(term(batch, lengths)[0]), 6),
                }
                for weight, term in objective.terms
            ]
    return report
