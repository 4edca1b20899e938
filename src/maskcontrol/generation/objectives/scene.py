"""What an objective draws in a scene: its spheres and boxes as obstacles and its floor regions, in the
renderer's overlay format."""

from __future__ import annotations

from maskcontrol.generation.objectives.base import WeightedSum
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
