"""Floor regions to stay in: `StayInRegion` (a simple polygon or a square on the x-z plane), the
differentiable point-to-polygon distance and the check that a polygon is simple."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import torch
from torch import Tensor

from maskcontrol.errors import InputError
from maskcontrol.generation.objectives.base import BaseObjective
from maskcontrol.generation.objectives.tensors import constant_like, penalized_mean, safe_norm
from maskcontrol.generation.objectives.values import spec_field
from maskcontrol.motion import skeleton as sk

MAX_POLYGON_VERTICES = 1000


@dataclass(frozen=True, eq=True)
class StayInRegion(BaseObjective):
    """Keep joints inside a simple polygon on the floor plane: violation = distance (m, in x-z) to the
    polygon for joints outside it, 0 inside (even-odd crossing test for the sign, point-to-segment distances
    for the size).

    Give `polygon` [[x, z], ...] (>= 3 vertices, convex or not, not self-intersecting) or a square `half_size`
    around `center` (ProgMoGen's "walking inside a square" is half_size=1: |x|, |z| <= 1 m).
    """

    type_name: ClassVar[str] = "stay_in_region"
    # The rig solve holds regions 100x harder than its default objective weight: ProgMoGen's square (Tab. 4)
    # goes from 20 % of motions a fraction of a millimetre outside to none, at the same foot skating.
    rig_solve_weight: ClassVar[float] = 100.0
    polygon: tuple[tuple[float, float], ...] | None = spec_field("polygon")
    half_size: float | None = spec_field("optional_number")
    center: tuple[float, float] = spec_field("vec2", (0.0, 0.0))
    joints: tuple[int, ...] = spec_field("joints", sk.ALL_JOINTS)
    frames: tuple[int, int | None] | None = spec_field("frames")
    penalty: str = spec_field("penalty", "squared")
    vertices: tuple[tuple[float, float], ...] = field(init=False, repr=False, default=())

    def _validate(self) -> None:
        if (self.polygon is None) == (self.half_size is None):
            raise InputError("stay_in_region needs exactly one of polygon or half_size")
        if self.half_size is not None:
            if self.half_size <= 0:
                raise InputError("half_size must be positive")
            cx, cz, h = *self.center, self.half_size
            vertices = ((cx - h, cz - h), (cx + h, cz - h), (cx + h, cz + h), (cx - h, cz + h))
        else:
            if self.center != (0.0, 0.0):
                raise InputError("center goes with half_size; a polygon gives its vertices directly")
            vertices = self.polygon
            check_polygon(np.asarray(vertices, dtype=np.float64))
        object.__setattr__(self, "vertices", vertices)

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        points = joints[:, :, list(self.joints)][..., [0, 2]]  # (B, T, J, 2) floor-plane x, z
        distance = polygon_distance(points, constant_like(self.vertices, joints))  # (B, T, J)
        return penalized_mean(distance, lengths, self.frames, self.penalty)


def polygon_distance(points: Tensor, vertices: Tensor) -> Tensor:
    """Distance (...,) from points (..., 2) to a simple polygon vertices (V, 2): 0 inside, > 0 outside."""
    a, b = vertices, vertices.roll(-1, dims=0)  # (V, 2) edge starts and ends
    edge = b - a
    rel = points[..., None, :] - a  # (..., V, 2)
    t = ((rel * edge).sum(-1) / (edge * edge).sum(-1)).clamp(0, 1)  # (..., V)
    distance = safe_norm(rel - t[..., None] * edge).amin(-1)  # (...,)
    px, pz = points[..., None, 0], points[..., None, 1]  # (..., 1)
    straddles = (a[:, 1] > pz) != (b[:, 1] > pz)  # (..., V) the edge crosses the horizontal line through p
    dz = torch.where(edge[:, 1] == 0, torch.ones_like(edge[:, 1]), edge[:, 1])
    crossing_x = a[:, 0] + (pz - a[:, 1]) * edge[:, 0] / dz
    inside = (straddles & (px < crossing_x)).sum(-1) % 2 == 1
    return torch.where(inside, torch.zeros_like(distance), distance)


def _cross2(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def check_polygon(vertices: np.ndarray) -> None:
    """InputError unless vertices (V, 2) form a simple polygon with non-zero area."""
    count = len(vertices)
    if count < 3:
        raise InputError(f"a polygon needs at least 3 vertices, got {count}")
    if count > MAX_POLYGON_VERTICES:
        raise InputError(f"a polygon may have at most {MAX_POLYGON_VERTICES} vertices, got {count}")
    a, b = vertices, np.roll(vertices, -1, axis=0)
    edges = b - a
    lengths = np.linalg.norm(edges, axis=1)
    if (lengths < 1e-9).any():
        raise InputError("polygon has repeated consecutive vertices")
    scale = max(float(np.abs(vertices).max()), 1.0)
    if abs(float(_cross2(a, b).sum())) / 2 < 1e-9 * scale * scale:
        raise InputError("polygon has zero area")

    def orient(p, q, r):  # sign of the turn p -> q -> r, broadcast
        value = _cross2(q - p, r - p)
        return np.sign(np.where(np.abs(value) < 1e-12 * scale * scale, 0.0, value))

    def on_segment(p, q, r):  # r on the bounding box of p-q (used when collinear)
        return ((np.minimum(p, q) <= r) & (r <= np.maximum(p, q))).all(-1)

    i, j = np.triu_indices(count, k=2)
    keep = ~((i == 0) & (j == count - 1))  # the first and last edges share a vertex
    i, j = i[keep], j[keep]
    p1, p2, p3, p4 = a[i], b[i], a[j], b[j]
    o1, o2, o3, o4 = orient(p1, p2, p3), orient(p1, p2, p4), orient(p3, p4, p1), orient(p3, p4, p2)
    crossing = (o1 != o2) & (o3 != o4) & (o1 != 0) & (o2 != 0) & (o3 != 0) & (o4 != 0)
    touching = (
        (o1 == 0) & on_segment(p1, p2, p3)
        | (o2 == 0) & on_segment(p1, p2, p4)
        | (o3 == 0) & on_segment(p3, p4, p1)
        | (o4 == 0) & on_segment(p3, p4, p2)
    )
    # adjacent edges that fold back onto each other
    folds = (np.abs(_cross2(edges, np.roll(edges, -1, axis=0))) < 1e-12 * scale * scale) & (
        (edges * np.roll(edges, -1, axis=0)).sum(1) < 0
    )
    if (crossing | touching).any() or folds.any():
        raise InputError("polygon edges intersect; give the vertices of a simple polygon in order")
