"""The floor plan: a square top view of the floor (10 m x 10 m around the start) as a picture.

`CanvasGeometry` maps the picture's pixels to floor metres and back, `click_to_point` turns a click (a
`gr.SelectData.index`, in the picture's own pixel grid: Gradio corrects for the displayed size) into (x, z),
and `draw_canvas` paints the grid, the start pose, the scene's overlays, background targets and the points.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from maskcontrol.apps.web.limits import DEFAULT_LENGTH
from maskcontrol.apps.web.points import CanvasPoint
from maskcontrol.errors import InputError
from maskcontrol.motion import skeleton as sk

JOINT_COLOURS = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#17becf",
    "#bcbd22",
    "#7f7f7f",
)


@dataclass(frozen=True)
class CanvasGeometry:
    """A square top view of the floor. +z (the body's forward at the start) points up the picture and +x to
    the left, as in `render.plot_top_view` (seen from above, a body walking up the page has its left on the
    left). Pixel (u, v): u to the right, v down, (0, 0) the top-left corner."""

    size: int = 500  # pixels per side
    x_range: tuple[float, float] = (-5.0, 5.0)  # metres; shown right to left
    z_range: tuple[float, float] = (-2.0, 8.0)  # metres; shown bottom to top

    def __post_init__(self) -> None:
        width = self.x_range[1] - self.x_range[0]
        height = self.z_range[1] - self.z_range[0]
        if width <= 0 or not math.isclose(width, height):
            raise ValueError("the canvas must show a square of floor")

    @property
    def scale(self) -> float:
        """Pixels per metre."""
        return self.size / (self.x_range[1] - self.x_range[0])

    def to_metres(self, u: float, v: float) -> tuple[float, float]:
        """Pixel (u, v) -> floor (x, z) in metres."""
        return self.x_range[1] - u / self.scale, self.z_range[1] - v / self.scale

    def to_pixels(self, x: float, z: float) -> tuple[float, float]:
        """Floor (x, z) in metres -> pixel (u, v)."""
        return (self.x_range[1] - x) * self.scale, (self.z_range[1] - z) * self.scale

    def contains(self, x: float, z: float) -> bool:
        return self.x_range[0] <= x <= self.x_range[1] and self.z_range[0] <= z <= self.z_range[1]


DEFAULT_GEOMETRY = CanvasGeometry()  # the 500 px picture of x -5..5 m, z -2..8 m


def click_to_point(index: Sequence[float], geometry: CanvasGeometry) -> tuple[float, float]:
    """A `gr.SelectData.index` ([u, v] pixels of the picture) -> (x, z) metres rounded to 1 cm."""
    if not isinstance(index, list | tuple) or len(index) != 2:
        raise InputError("click on the canvas picture")
    u, v = (float(i) for i in index)
    if not (0 <= u <= geometry.size and 0 <= v <= geometry.size):
        raise InputError("click inside the canvas")
    x, z = geometry.to_metres(u, v)
    return round(x, 2), round(z, 2)


def _font(size: int):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType sizes
        return ImageFont.load_default()


def draw_canvas(
    points: Sequence[CanvasPoint] = (),
    *,
    geometry: CanvasGeometry = DEFAULT_GEOMETRY,
    mode: str = "keyframes",
    length: int = DEFAULT_LENGTH,
    background_targets: np.ndarray | None = None,
    obstacles: Sequence[dict] = (),
    regions: Sequence[Sequence[Sequence[float]]] = (),
) -> np.ndarray:
    """The floor seen from above (H, W, 3) uint8: 0.5 m grid, axes, the start pose, overlays, the
    background targets (T, 22, 3 or N, 3: faint crosses) and the points (numbered; joined in path mode)."""
    size = geometry.size
    image = Image.new("RGB", (size, size), "#fbfbf8")
    draw = ImageDraw.Draw(image)
    px = geometry.to_pixels
    small, medium = _font(11), _font(13)

    x0, x1 = geometry.x_range
    z0, z1 = geometry.z_range
    for k in range(int(math.floor(x0 * 2)), int(math.ceil(x1 * 2)) + 1):
        u, _ = px(k / 2, 0)
        draw.line([(u, 0), (u, size)], fill="#c8c8c8" if k % 2 == 0 else "#e6e6e6", width=1)
    for k in range(int(math.floor(z0 * 2)), int(math.ceil(z1 * 2)) + 1):
        _, v = px(0, k / 2)
        draw.line([(0, v), (size, v)], fill="#c8c8c8" if k % 2 == 0 else "#e6e6e6", width=1)
    ou, ov = px(0, 0)
    draw.line([(ou, 0), (ou, size)], fill="#8a8a8a", width=1)
    draw.line([(0, ov), (size, ov)], fill="#8a8a8a", width=1)
    for k in range(int(math.ceil(x0)), int(math.floor(x1)) + 1):
        if k:
            u, _ = px(k, 0)
            draw.text((u + 2, ov + 2), f"{k}", fill="#777777", font=small)
    for k in range(int(math.ceil(z0)), int(math.floor(z1)) + 1):
        if k:
            _, v = px(0, k)
            draw.text((ou + 3, v + 1), f"{k}", fill="#777777", font=small)
    draw.text((ou + 6, 4), "+z forward (m)", fill="#555555", font=medium)
    draw.text((4, ov - 17), "+x (left)", fill="#555555", font=medium)
    draw.text((size - 60, ov - 17), "-x (right)", fill="#555555", font=small)

    for polygon in regions:
        pts = [px(float(p[0]), float(p[1])) for p in polygon]
        if len(pts) >= 3:
            draw.polygon(pts, fill="#d5ecd5", outline="#2ca02c")
    for obstacle in obstacles:
        if obstacle.get("type") == "sphere":
            (u, v), r = px(obstacle["center"][0], obstacle["center"][2]), obstacle["radius"] * geometry.scale
            draw.ellipse([u - r, v - r, u + r, v + r], fill="#d9d9d9", outline="#7f7f7f")
        elif obstacle.get("type") == "box":
            ua, va = px(obstacle["min"][0], obstacle["min"][2])
            ub, vb = px(obstacle["max"][0], obstacle["max"][2])
            draw.rectangle(
                [min(ua, ub), min(va, vb), max(ua, ub), max(va, vb)], fill="#d9d9d9", outline="#7f7f7f"
            )

    if background_targets is not None:
        flat = np.asarray(background_targets, dtype=float).reshape(-1, 3)
        flat = flat[np.isfinite(flat).all(-1)]
        for x, _, z in flat[:: max(1, len(flat) // 400)]:
            u, v = px(x, z)
            draw.line([(u - 3, v - 3), (u + 3, v + 3)], fill="#a0a0a0")
            draw.line([(u - 3, v + 3), (u + 3, v - 3)], fill="#a0a0a0")

    # The start pose: the pelvis above the origin, facing +z.
    draw.ellipse([ou - 6, ov - 6, ou + 6, ov + 6], outline="#333333", width=2)
    draw.line([(ou, ov), (ou, ov - 22)], fill="#333333", width=2)
    draw.polygon([(ou - 5, ov - 18), (ou + 5, ov - 18), (ou, ov - 27)], fill="#333333")
    draw.text((ou + 8, ov + 4), "start", fill="#333333", font=small)

    joints = list(dict.fromkeys(p.joint for p in points))
    colour = {j: JOINT_COLOURS[i % len(JOINT_COLOURS)] for i, j in enumerate(joints)}
    if mode == "path":
        for joint in joints:
            line = [px(p.x, p.z) for p in points if p.joint == joint]
            if len(line) >= 2:
                draw.line(line, fill=colour[joint], width=3)
    for i, p in enumerate(points, start=1):
        u, v = px(p.x, p.z)
        draw.ellipse([u - 6, v - 6, u + 6, v + 6], fill=colour[p.joint], outline="white", width=2)
        label = f"{i}" + (f" @{p.frame}" if p.frame is not None else "")
        draw.text((u + 8, v - 7), label, fill=colour[p.joint], font=medium)
    y = size - 16 * len(joints) - 6
    for joint in joints:
        draw.rectangle([6, y + 3, 16, y + 13], fill=colour[joint])
        draw.text((20, y), sk.JOINT_NAMES[joint], fill="#333333", font=medium)
        y += 16
    draw.text((size - 150, size - 18), f"{length} frames, grid 0.5 m", fill="#777777", font=small)
    return np.asarray(image)
