"""Pictures of joint motions: an animated 3D stick figure (mp4 or gif) and a top-view plot (png or pdf).

Neither needs a display. The animation projects the 3D points through its own perspective camera and draws
each frame straight into pixels with PIL: twice as large as it is written, then averaged down (antialiased
edges), with the sizes, colours and drawing order the frames had when they were matplotlib figures. It
streams the frames to the writer; in "fixed" mode what never changes is drawn once into a background. A
196-frame clip at 480 x 480 takes about 0.8 s of CPU to draw and 1 s in ffmpeg to encode, which runs
alongside (matplotlib, re-drawing a figure per frame, took 1.8 s to draw). The top view, one picture, is
drawn the same way in about 0.04 s (its matplotlib figure took 0.3 s to draw and 0.45 s to import, more than
a fifth of what `maskcontrol generate` spent outside the generation); it keeps matplotlib's DejaVu fonts.

Coordinates are the HumanML3D world frame: metres, Y up, floor at y = 0, the body starting at the origin
facing +Z with its left side towards +X. Overlays use the same frame:

- targets: a (T, 22, 3) array in the control-signal format, NaN where a joint is free. A point counts as a
  target where all three of its coordinates are finite.
- obstacles: dicts ``{"type": "sphere", "center": [x, y, z], "radius": r}`` or
  ``{"type": "box", "min": [x, y, z], "max": [x, y, z]}``.
- regions: polygons on the floor, each a list of at least three ``[x, z]`` points.
"""

from __future__ import annotations

import importlib.util
import numbers
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import imageio.v2 as imageio
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from maskcontrol.errors import InputError
from maskcontrol.files import atomic_output
from maskcontrol.motion import skeleton

# One colour per kinematic chain, in the order of skeleton.KINEMATIC_CHAINS: the body's left in blues, its
# right in reds and oranges, so a mirrored motion is easy to spot.
CHAIN_NAMES: tuple[str, ...] = ("right_leg", "left_leg", "spine", "right_arm", "left_arm")
CHAIN_COLOURS: dict[str, str] = {
    "right_leg": "#d62728",
    "left_leg": "#1f77b4",
    "spine": "#333333",
    "right_arm": "#ff7f0e",
    "left_arm": "#17becf",
}
FLOOR_COLOUR = "#cfcfcf"
TRAIL_COLOUR = "#8c564b"
TARGET_COLOUR = "#9467bd"
OBSTACLE_COLOUR = "#7f7f7f"
REGION_COLOUR = "#2ca02c"
TEXT_COLOUR = "#333333"
# Joint colours of the top view, assigned in the order the joints are plotted.
TRAJECTORY_COLOURS: tuple[str, ...] = (
    "#1f77b4",
    "#d62728",
    "#2ca02c",
    "#ff7f0e",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#17becf",
    "#bcbd22",
    "#7f7f7f",
)

ANIMATION_SUFFIXES = (".mp4", ".gif")
CAMERA_MODES = ("follow", "fixed")
TOP_VIEW_SUFFIXES = (".png", ".pdf")
TOP_VIEW_SIZE = 800  # pixels, width and height: 6.4 inches at TOP_VIEW_DPI
TOP_VIEW_DPI = 125  # the top view's sizes below are in points at this many pixels an inch
TOP_VIEW_MARGINS_PT = (50.0, 12.0, 12.0, 38.0)  # left, right, top, bottom of the plot area: room for labels
TOP_VIEW_TITLE_PT = 24.0  # extra top margin when there is a title
TOP_VIEW_DATA_MARGIN = 0.05  # fraction of the data's extent left free on each side
TOP_VIEW_MIN_EXTENT = 1.0  # metres; a motion in place is shown on at least 1 m x 1 m
TOP_VIEW_TICKS = 7  # about this many labelled grid lines along the longer axis

GRID_SPACING = 0.5  # metres between floor grid lines
FLOOR_MARGIN = 0.5  # metres of floor shown beyond the motion and its overlays
MIN_FLOOR_HALF_SIZE = 1.0  # metres; a motion in place still stands on a 2 m x 2 m floor
CAMERA_AZIMUTH_DEG = 40.0  # from +Z (the body's front) towards +X (its left): a front-left view
CAMERA_ELEVATION_DEG = 22.0  # above the horizon
CAMERA_DISTANCE_FACTOR = 2.5  # "fixed" camera distance in scene radii: the larger, the weaker the perspective
FOLLOW_CAMERA_DISTANCE = 6.0  # metres from the "follow" camera to the point it looks at
FOLLOW_LOOK_AT_HEIGHT = 0.9  # metres above the floor, about the pelvis
FOLLOW_FLOOR_HALF_SIZE = 3.0  # metres of floor drawn around the look-at point in "follow" mode
FOLLOW_FRAMED_HALF_SIZE = 1.1  # metres; "follow" frames a box this wide around the look-at point, 2.1 m high
FOLLOW_SMOOTHING_S = 0.5  # seconds; Gaussian sigma of the pelvis path the "follow" camera tracks
NEAR_PLANE = 0.2  # metres; geometry closer to the camera than this is cut off
MACRO_BLOCK = 16  # video frames are a multiple of this many pixels (H.264 block size)
MP4_QUALITY = 6  # imageio-ffmpeg quality, 0..10 (6 is x264 crf 20)
MP4_PRESET = "veryfast"  # x264 speed preset: about twice as fast as the default, files a little larger
# and on top of it the cheapest motion search: ffmpeg takes about a quarter less CPU (it is about half of
# what an mp4 costs), for files about a tenth larger
MP4_X264_PARAMS = "me=dia:subme=1"
SUPERSAMPLE = 2  # frames are drawn this many times larger and averaged down: antialiased edges
MAX_DRAWING_SIZE = 4096  # pixels; a frame larger than this over SUPERSAMPLE is drawn at its own size
DRAWING_DPI = 100  # sizes below are in points at this many pixels an inch, for a 480-pixel frame
FLOOR_PT = 1.0  # line widths, points (the floor: matplotlib drew 0.8, which Agg shows about as heavy)
REGION_EDGE_PT = 1.5
OBSTACLE_PT = 1.0
TRAIL_PT = 1.5
BONE_PT = 3.0
TARGET_LINK_PT = 1.0
TARGET_RING_EDGE_PT = 1.5
MARKER_EDGE_PT = 1.0  # markers' outline in their own colour, as matplotlib draws them
JOINT_MARKER_PT = 3.0  # marker diameters, points
HEAD_MARKER_PT = 9.0
FAINT_TARGET_PT = 2.5
TARGET_RING_PT = 10.0
TITLE_PT = 12.0  # font sizes, points
CLOCK_PT = 10.0
DASH_PATTERN = (3.7, 1.6)  # target links: dash and gap, in line widths
REGION_ALPHA = 0.3  # opacities
OBSTACLE_FILL_ALPHA = 0.2
TRAIL_ALPHA = 0.8
FAINT_TARGET_ALPHA = 0.4
DISC_VERTICES = 64  # a sphere's projected disc is filled as a polygon of this many vertices


@dataclass(frozen=True)
class _Sphere:
    center: np.ndarray  # (3,) metres
    radius: float  # metres


@dataclass(frozen=True)
class _Box:
    low: np.ndarray  # (3,) minimum corner, metres
    high: np.ndarray  # (3,) maximum corner, metres


@dataclass(frozen=True)
class _Camera:
    """A pinhole camera; `project` maps world points to image-plane coordinates (x right, y up)."""

    eye: np.ndarray  # (3,) camera position, metres
    axes: np.ndarray  # (3, 3) rows: image right, image up, viewing direction, in world coordinates

    @classmethod
    def looking_at(
        cls,
        centre: np.ndarray,
        distance: float,
        azimuth_deg: float = CAMERA_AZIMUTH_DEG,
        elevation_deg: float = CAMERA_ELEVATION_DEG,
    ) -> _Camera:
        """A camera `distance` metres from `centre`, looking at it from the given direction."""
        azimuth, elevation = np.radians(azimuth_deg), np.radians(elevation_deg)
        towards_eye = np.array(
            [np.sin(azimuth) * np.cos(elevation), np.sin(elevation), np.cos(azimuth) * np.cos(elevation)]
        )
        forward = -towards_eye
        right = np.cross(forward, [0.0, 1.0, 0.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        return cls(eye=centre + distance * towards_eye, axes=np.stack([right, up, forward]))

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 3) world points -> (..., 2) image coordinates and (...) depths along the view direction."""
        local = (np.asarray(points, dtype=np.float64) - self.eye) @ self.axes.T  # (..., 3)
        depth = local[..., 2]
        return local[..., :2] / depth[..., None], depth


# ------------------------------------------------------------------------------------------------------------
# Input validation


def _as_float_array(values: Any) -> np.ndarray:
    """A float64 copy of an array-like; torch tensors (with grad, on any device) are detached first."""
    if hasattr(values, "detach"):
        values = values.detach().cpu().numpy()
    return np.array(values, dtype=np.float64)


def _as_joints(joints: Any) -> np.ndarray:
    try:
        array = _as_float_array(joints)
    except (TypeError, ValueError) as error:
        raise InputError(f"joints must be a numeric array of shape (T, 22, 3): {error}") from None
    if array.ndim != 3 or array.shape[1:] != (skeleton.NUM_JOINTS, 3):
        raise InputError(f"joints must have shape (T, {skeleton.NUM_JOINTS}, 3), got {array.shape}")
    if array.shape[0] < 1:
        raise InputError("joints must hold at least one frame, got 0")
    finite = np.isfinite(array).all(axis=(1, 2))
    if not finite.all():
        raise InputError(f"joints must be finite; frame {int(np.argmin(finite))} holds NaN or inf")
    return array


def _as_targets(targets: Any, num_frames: int) -> np.ndarray | None:
    """Validated targets (T, 22, 3) with every coordinate of a free point set to NaN, or None."""
    if targets is None:
        return None
    try:
        array = _as_float_array(targets)
    except (TypeError, ValueError) as error:
        raise InputError(f"targets must be a numeric array of shape (T, 22, 3): {error}") from None
    expected = (num_frames, skeleton.NUM_JOINTS, 3)
    if array.shape != expected:
        raise InputError(f"targets must have the shape of the joints {expected}, got {array.shape}")
    if np.isinf(array).any():
        raise InputError("targets must be finite or NaN (NaN marks a free joint); they hold inf")
    array[~np.isfinite(array).all(axis=-1)] = np.nan
    return array


def _is_positive_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and 0 < value < np.inf


def _as_point(value: Any, what: str, size: int) -> np.ndarray:
    try:
        point = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        point = None
    if point is None or point.shape != (size,) or not np.isfinite(point).all():
        raise InputError(f"{what} must be {size} finite numbers, got {value!r}")
    return point


def _as_obstacles(obstacles: Sequence[dict[str, Any]] | None) -> list[_Sphere | _Box]:
    parsed: list[_Sphere | _Box] = []
    for i, obstacle in enumerate(obstacles or ()):
        kind = obstacle.get("type") if isinstance(obstacle, dict) else None
        if kind == "sphere":
            center = _as_point(obstacle.get("center"), f"obstacle {i}: the sphere's center", 3)
            radius = obstacle.get("radius")
            if not _is_positive_number(radius):
                raise InputError(f"obstacle {i}: the sphere's radius must be positive, got {radius!r}")
            parsed.append(_Sphere(center=center, radius=float(radius)))
        elif kind == "box":
            low = _as_point(obstacle.get("min"), f"obstacle {i}: the box's min corner", 3)
            high = _as_point(obstacle.get("max"), f"obstacle {i}: the box's max corner", 3)
            if (low > high).any():
                raise InputError(
                    f"obstacle {i}: the box's min corner {low.tolist()} exceeds its max {high.tolist()}"
                )
            parsed.append(_Box(low=low, high=high))
        else:
            raise InputError(
                f"obstacle {i} must be a dict of type 'sphere' (center, radius) or 'box' (min, max), "
                f"got {obstacle!r}"
            )
    return parsed


def _as_regions(regions: Sequence[Sequence[Sequence[float]]] | None) -> list[np.ndarray]:
    """Validated floor polygons, each (N, 2) as [x, z] with N >= 3."""
    parsed = []
    for i, region in enumerate(regions or ()):
        try:
            polygon = np.asarray(region, dtype=np.float64)
        except (TypeError, ValueError):
            polygon = None
        if polygon is None or polygon.ndim != 2 or polygon.shape[1] != 2 or len(polygon) < 3:
            raise InputError(f"region {i} must be a list of at least three [x, z] points")
        if not np.isfinite(polygon).all():
            raise InputError(f"region {i} must hold finite coordinates")
        parsed.append(polygon)
    return parsed


def _as_output_path(path: str | os.PathLike[str], suffixes: tuple[str, ...]) -> Path:
    output = Path(path)
    if output.suffix.lower() not in suffixes:
        raise InputError(f"output file {str(output)!r} must end in one of {', '.join(suffixes)}")
    if output.is_dir():
        raise InputError(f"output path {str(output)!r} is a folder")
    return output


# ------------------------------------------------------------------------------------------------------------
# Geometry: overlays as 3D points and segments, the floor, the camera path


def _sphere_segments(sphere: _Sphere, points_per_circle: int = 49) -> np.ndarray:
    """Three great circles (one horizontal, two vertical) of a sphere as segments, (3 * (P - 1), 2, 3)."""
    angle = np.linspace(0.0, 2.0 * np.pi, points_per_circle)
    cos, sin, zero = np.cos(angle), np.sin(angle), np.zeros_like(angle)
    unit = np.stack(
        [np.stack([cos, zero, sin], -1), np.stack([cos, sin, zero], -1), np.stack([zero, sin, cos], -1)]
    )
    circles = sphere.center + sphere.radius * unit  # (3, P, 3)
    return np.stack([circles[:, :-1], circles[:, 1:]], 2).reshape(-1, 2, 3)


def _box_segments(box: _Box) -> np.ndarray:
    """The 12 edges of a box, (12, 2, 3)."""
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=np.float64)
    corners = box.low + corners * (box.high - box.low)  # (8, 3), corner index = 4x + 2y + z
    pairs = [(a, a | bit) for a in range(8) for bit in (1, 2, 4) if not a & bit]
    return np.stack([corners[[a, b]] for a, b in pairs])


def _on_floor(xz: np.ndarray) -> np.ndarray:
    """(..., 2) floor points [x, z] -> (..., 3) world points at y = 0."""
    return np.stack([xz[..., 0], np.zeros(xz.shape[:-1]), xz[..., 1]], -1)


def _overlay_points(
    targets: np.ndarray | None, obstacles: list[_Sphere | _Box], regions: list[np.ndarray]
) -> np.ndarray:
    """Every 3D point the overlays reach, (N, 3), for framing the view."""
    points = [np.zeros((0, 3))]
    if targets is not None:
        points.append(targets[np.isfinite(targets).all(-1)])
    for obstacle in obstacles:
        if isinstance(obstacle, _Sphere):
            points.append(obstacle.center + obstacle.radius * np.vstack([np.eye(3), -np.eye(3)]))
        else:
            points.append(_box_segments(obstacle).reshape(-1, 3))
    points.extend(_on_floor(polygon) for polygon in regions)
    return np.concatenate(points)


def _floor_extent(points: np.ndarray) -> np.ndarray:
    """[x_min, x_max, z_min, z_max] of a floor covering the (N, 3) points' footprint, snapped to the grid."""
    low = points[:, [0, 2]].min(0) - FLOOR_MARGIN
    high = points[:, [0, 2]].max(0) + FLOOR_MARGIN
    centre, half = (low + high) / 2, np.maximum((high - low) / 2, MIN_FLOOR_HALF_SIZE)
    low = np.floor((centre - half) / GRID_SPACING) * GRID_SPACING
    high = np.ceil((centre + half) / GRID_SPACING) * GRID_SPACING
    return np.array([low[0], high[0], low[1], high[1]])


def _floor_grid(window: np.ndarray) -> np.ndarray:
    """World-aligned grid lines on the floor y = 0 within [x_min, x_max, z_min, z_max], (L, 2, 3)."""
    x_min, x_max, z_min, z_max = window

    def grid_values(low: float, high: float) -> np.ndarray:
        first, last = np.ceil(low / GRID_SPACING - 1e-9), np.floor(high / GRID_SPACING + 1e-9)
        return np.arange(first, last + 1) * GRID_SPACING

    xs, zs = grid_values(x_min, x_max), grid_values(z_min, z_max)
    along_z = [[[x, z_min], [x, z_max]] for x in xs]
    along_x = [[[x_min, z], [x_max, z]] for z in zs]
    return _on_floor(np.array(along_z + along_x, dtype=np.float64).reshape(-1, 2, 2))


def _smooth(values: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Gaussian smoothing along axis 0; (T, ...) -> (T, ...).

    The ends are padded by point reflection (2 * v[0] - v[k]), which keeps a steady walk exactly on its line
    up to the last frame, where padding with the end value would hold the camera back.
    """
    radius = min(int(np.ceil(3 * sigma_frames)), len(values) - 1)
    if radius < 1:
        return values.copy()
    kernel = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma_frames) ** 2)
    kernel /= kernel.sum()
    before = 2 * values[:1] - values[radius:0:-1]
    after = 2 * values[-1:] - values[-2 : -radius - 2 : -1]
    padded = np.concatenate([before, values, after])  # (T + 2 * radius, ...)
    windows = np.lib.stride_tricks.sliding_window_view(padded, len(kernel), axis=0)  # (T, ..., K)
    return windows @ kernel


def _square_limits(
    points_2d: np.ndarray, margin: float = 0.04
) -> tuple[tuple[float, float], tuple[float, float]]:
    """Square (xlim, ylim) that hold the finite (N, 2) points with a relative margin."""
    points_2d = points_2d[np.isfinite(points_2d).all(-1)]
    low, high = points_2d.min(0), points_2d.max(0)
    centre, half = (low + high) / 2, (high - low).max() / 2 * (1 + 2 * margin) + 1e-9
    return (centre[0] - half, centre[0] + half), (centre[1] - half, centre[1] + half)


@dataclass(frozen=True)
class _CameraPath:
    cameras: list[_Camera]  # one per frame
    floor_windows: np.ndarray  # (T, 4) [x_min, x_max, z_min, z_max] of the floor drawn in each frame
    x_limits: tuple[float, float]  # image-plane extent shown, the same in every frame
    y_limits: tuple[float, float]


def _camera_path(joints: np.ndarray, overlay_points: np.ndarray, camera: str, fps: float) -> _CameraPath:
    """Where the camera looks in each frame and how much of the image plane is shown."""
    num_frames = len(joints)
    if camera == "fixed":
        scene_points = np.concatenate([joints.reshape(-1, 3), overlay_points])
        extent = _floor_extent(scene_points)
        low = np.array([extent[0], 0.0, extent[2]])
        high = np.array([extent[1], max(scene_points[:, 1].max(), 1.0), extent[3]])
        distance = CAMERA_DISTANCE_FACTOR * float(np.linalg.norm(high - low) / 2)
        fixed = _Camera.looking_at((low + high) / 2, distance)
        corners = _on_floor(
            np.array(
                [
                    [extent[0], extent[2]],
                    [extent[0], extent[3]],
                    [extent[1], extent[2]],
                    [extent[1], extent[3]],
                ]
            )
        )
        x_limits, y_limits = _square_limits(fixed.project(np.concatenate([corners, scene_points]))[0])
        return _CameraPath([fixed] * num_frames, np.repeat(extent[None], num_frames, 0), x_limits, y_limits)

    # "follow": look at the smoothed pelvis from a constant offset, so the body keeps its size and place in
    # the picture while the world-aligned floor grid slides under it.
    pelvis_xz = _smooth(joints[:, skeleton.PELVIS][:, [0, 2]], FOLLOW_SMOOTHING_S * fps)  # (T, 2)
    centres = np.stack([pelvis_xz[:, 0], np.full(num_frames, FOLLOW_LOOK_AT_HEIGHT), pelvis_xz[:, 1]], -1)
    cameras = [_Camera.looking_at(centre, FOLLOW_CAMERA_DISTANCE) for centre in centres]
    half = FOLLOW_FLOOR_HALF_SIZE
    x, z = centres[:, 0], centres[:, 2]
    windows = np.stack([x - half, x + half, z - half, z + half], -1)  # (T, 4)
    # The image-plane extent that holds a box around the look-at point, from the floor to 2.1 m up.
    reference = _Camera.looking_at(np.zeros(3), FOLLOW_CAMERA_DISTANCE)
    framed, bottom, top = FOLLOW_FRAMED_HALF_SIZE, -FOLLOW_LOOK_AT_HEIGHT, 2.1 - FOLLOW_LOOK_AT_HEIGHT
    box = np.array([[x, y, z] for x in (-framed, framed) for y in (bottom, top) for z in (-framed, framed)])
    x_limits, y_limits = _square_limits(reference.project(box)[0], margin=0.0)
    return _CameraPath(cameras, windows, x_limits, y_limits)


def _project_points(camera: _Camera, points: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 2) image coordinates, NaN for points behind the near plane (matplotlib skips NaN)."""
    image, depth = camera.project(points)
    image[depth < NEAR_PLANE] = np.nan
    return image


def _project_segments(camera: _Camera, segments: np.ndarray) -> np.ndarray:
    """(N, 2, 3) segments -> (M, 2, 2), cut at the near plane; segments wholly behind it are dropped."""
    depth = (segments - camera.eye) @ camera.axes[2]  # (N, 2)
    keep = (depth > NEAR_PLANE).any(1)
    segments, depth = segments[keep].copy(), depth[keep]
    for end in (0, 1):
        behind = depth[:, end] <= NEAR_PLANE  # then the other end is in front
        other = 1 - end
        t = (NEAR_PLANE - depth[behind, end]) / (depth[behind, other] - depth[behind, end])
        segments[behind, end] += t[:, None] * (segments[behind, other] - segments[behind, end])
    return camera.project(segments)[0]


def _project_polygon(camera: _Camera, vertices: np.ndarray) -> np.ndarray:
    """(N, 3) polygon -> (M, 2) image polygon, cut at the near plane (M may be 0)."""
    depth = (vertices - camera.eye) @ camera.axes[2]  # (N,)
    kept = []
    for i in range(len(vertices)):
        j = (i + 1) % len(vertices)
        if depth[i] > NEAR_PLANE:
            kept.append(vertices[i])
        if (depth[i] > NEAR_PLANE) != (depth[j] > NEAR_PLANE):
            t = (NEAR_PLANE - depth[i]) / (depth[j] - depth[i])
            kept.append(vertices[i] + t * (vertices[j] - vertices[i]))
    return camera.project(np.array(kept))[0] if kept else np.zeros((0, 2))


# ------------------------------------------------------------------------------------------------------------
# The animation: frames drawn straight into pixels


def _frame_size(size: int) -> int:
    if isinstance(size, bool) or not isinstance(size, int | np.integer) or not 64 <= size <= 4096:
        raise InputError(f"size must be a whole number of pixels in 64..4096, got {size!r}")
    return -(-int(size) // MACRO_BLOCK) * MACRO_BLOCK


def _rgb(colour: str) -> tuple[int, int, int]:
    """'#rrggbb' -> (r, g, b)."""
    return int(colour[1:3], 16), int(colour[3:5], 16), int(colour[5:7], 16)


def _matplotlib_fonts() -> Path:
    """matplotlib's folder of TrueType fonts, found without importing matplotlib (which takes 0.1-0.5 s)."""
    spec = importlib.util.find_spec("matplotlib")
    if spec is None or not spec.submodule_search_locations:
        raise OSError("matplotlib is not installed")
    return Path(next(iter(spec.submodule_search_locations))) / "mpl-data" / "fonts" / "ttf"


@lru_cache(maxsize=8)
def _font(file_name: str, pixels: float) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """One of matplotlib's DejaVu fonts (the look of the old matplotlib frames) at an em size in pixels."""
    try:
        return ImageFont.truetype(str(_matplotlib_fonts() / file_name), pixels)
    except OSError:  # a matplotlib without its fonts, or a Pillow without FreeType
        return ImageFont.load_default(pixels)


@dataclass(frozen=True)
class _Raster:
    """Maps the image plane onto the pixels of a frame drawn `factor` times larger than it is written."""

    x_limits: tuple[float, float]
    y_limits: tuple[float, float]
    size: int  # pixels of the written frame, width and height
    factor: int  # supersampling: the frame is drawn at size * factor and averaged down

    @property
    def pixels_per_point(self) -> float:
        """Drawing pixels per typographic point: sizes are in points at 100 dpi for a 480-pixel frame."""
        return DRAWING_DPI / 72 * self.size / 480 * self.factor

    def width(self, points: float) -> int:
        """A line width in whole drawing pixels."""
        return max(1, round(points * self.pixels_per_point))

    def radius(self, points: float) -> float:
        """Drawing pixels from the centre to the edge of a marker `points` across."""
        return points * self.pixels_per_point / 2

    def to_pixels(self, points_2d: np.ndarray) -> np.ndarray:
        """(..., 2) image-plane points -> (..., 2) drawing pixel coordinates (x right, y down)."""
        (x0, x1), (y0, y1) = self.x_limits, self.y_limits
        drawn = self.size * self.factor
        x = (points_2d[..., 0] - x0) / (x1 - x0) * drawn - 0.5  # PIL puts pixel centres on whole numbers
        y = (y1 - points_2d[..., 1]) / (y1 - y0) * drawn - 0.5
        return np.stack([x, y], -1)

    @property
    def clip_box(self) -> tuple[float, float]:
        """(low, high) of the square that drawing is cut to: the frame and a margin wider than any line."""
        margin = 4 * self.radius(TARGET_RING_PT + TARGET_RING_EDGE_PT) + 4
        return -margin, self.size * self.factor + margin


def _clip_segments(segments: np.ndarray, low: float, high: float) -> np.ndarray:
    """(N, 2, 2) segments -> (M, 2, 2) their parts inside the square [low, high]^2 (Liang-Barsky).

    Segments with a NaN end are dropped. Cutting keeps the pixel coordinates small, which PIL needs: a point
    just in front of the near plane projects thousands of frames away.
    """
    segments = segments[np.isfinite(segments).all((1, 2))]
    start, direction = segments[:, 0], segments[:, 1] - segments[:, 0]
    t_in, t_out = np.zeros(len(segments)), np.ones(len(segments))
    for axis in (0, 1):
        p, v = start[:, axis], direction[:, axis]
        with np.errstate(divide="ignore", invalid="ignore"):
            a, b = (low - p) / v, (high - p) / v
        parallel = v == 0
        inside = (p >= low) & (p <= high)
        t_in = np.maximum(t_in, np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(a, b)))
        t_out = np.minimum(t_out, np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(a, b)))
    keep = t_in <= t_out
    return np.stack([start + t_in[:, None] * direction, start + t_out[:, None] * direction], 1)[keep]


def _clip_polygon(polygon: np.ndarray, low: float, high: float) -> np.ndarray:
    """(N, 2) polygon -> (M, 2) its part inside the square [low, high]^2 (Sutherland-Hodgman; M may be 0)."""
    for axis in (0, 1):
        for bound, keep_below in ((low, False), (high, True)):
            if len(polygon) == 0:
                return polygon
            inside = polygon[:, axis] <= bound if keep_below else polygon[:, axis] >= bound
            kept = []
            for i in range(len(polygon)):
                j = (i + 1) % len(polygon)
                if inside[i]:
                    kept.append(polygon[i])
                if inside[i] != inside[j]:
                    t = (bound - polygon[i, axis]) / (polygon[j, axis] - polygon[i, axis])
                    kept.append(polygon[i] + t * (polygon[j] - polygon[i]))
            polygon = np.array(kept).reshape(-1, 2)
    return polygon


def _dashes(segments: np.ndarray, on: float, off: float) -> np.ndarray:
    """(N, 2, 2) segments -> (M, 2, 2) dashes `on` pixels long with `off`-pixel gaps, from each start."""
    dashes = [np.zeros((0, 2, 2))]
    for start, end in segments:
        length = float(np.hypot(*(end - start)))
        if length == 0:
            continue
        along = np.arange(0.0, length, on + off)
        unit = (end - start) / length
        dashes.append(
            np.stack(
                [start + along[:, None] * unit, start + np.minimum(along + on, length)[:, None] * unit], 1
            )
        )
    return np.concatenate(dashes)


def _draw_segments(draw: ImageDraw.ImageDraw, segments: np.ndarray, fill: Any, width: int) -> None:
    """Draw (N, 2, 2) clipped pixel segments."""
    for (x0, y0), (x1, y1) in segments.tolist():
        draw.line((x0, y0, x1, y1), fill=fill, width=width)


def _draw_polyline(
    draw: ImageDraw.ImageDraw, points: np.ndarray, clip_box: tuple[float, float], fill: Any, width: int
) -> None:
    """Draw an (N, 2) pixel polyline with round joins; NaN points break it, parts outside the square
    `clip_box` (low, high) are cut away.

    Repeated points are dropped (NaN ones kept): a line that goes nowhere draws nothing, as in matplotlib.
    """
    points = points[np.concatenate([[True], ~(np.abs(np.diff(points, axis=0)) <= 1e-6).all(1)])]
    low, high = clip_box
    if np.isfinite(points).all() and ((points >= low) & (points <= high)).all():
        if len(points) > 1:
            draw.line(points.ravel().tolist(), fill=fill, width=width, joint="curve")
    else:
        _draw_segments(draw, _clip_segments(np.stack([points[:-1], points[1:]], 1), low, high), fill, width)


def _draw_discs(draw: ImageDraw.ImageDraw, centres: np.ndarray, radius: float, fill: Any) -> None:
    """Draw a filled circle of `radius` pixels around each finite (N, 2) pixel centre."""
    for x, y in centres[np.isfinite(centres).all(-1)].tolist():
        draw.ellipse((x - radius, y - radius, x + radius, y + radius), fill=fill)


def _on_white(colour: str, alpha: float) -> tuple[int, int, int]:
    """The colour drawn with the given opacity over white.

    Thin translucent marks (the trail, the faint targets) are drawn opaque in this colour: they lie on a white
    frame but for the light floor lines, and blending pixel by pixel costs more than drawing the whole frame.
    """
    red, green, blue = (round(255 * (1 - alpha) + value * alpha) for value in _rgb(colour))
    return red, green, blue


def _blend_polygon(
    image: Image.Image,
    polygon: np.ndarray,
    colour: str,
    alpha: float,
    edge_alpha: float | None = None,
    edge_width: int = 1,
) -> None:
    """Blend a filled (N, 2) pixel polygon, cut to the clip box, into the image with the given opacity.

    The coverage mask spans only the polygon's bounding box, so a small polygon costs little.
    """
    if len(polygon) < 3:
        return
    pad = edge_width + 2
    left, top = np.maximum(np.floor(polygon.min(0)) - pad, 0).astype(int)
    right, bottom = np.minimum(np.ceil(polygon.max(0)) + pad, image.size).astype(int)
    if right <= left or bottom <= top:
        return
    mask = Image.new("L", (int(right - left), int(bottom - top)), 0)
    ImageDraw.Draw(mask).polygon(
        (polygon - [left, top]).ravel().tolist(),
        fill=round(255 * alpha),
        outline=None if edge_alpha is None else round(255 * edge_alpha),
        width=edge_width,
    )
    image.paste(_rgb(colour), (int(left), int(top), int(right), int(bottom)), mask)


def _animation_frames(
    joints: np.ndarray,
    *,
    fps: float,
    size: int,
    title: str | None,
    targets: np.ndarray | None,
    obstacles: list[_Sphere | _Box],
    regions: list[np.ndarray],
    trail: bool,
    camera: str,
) -> Iterator[np.ndarray]:
    """Yield the animation's frames, each (size, size, 3) uint8 RGB; inputs already validated.

    Each frame is drawn with PIL at SUPERSAMPLE times its size, in the order of the old matplotlib zorders
    (floor, regions, faint targets, obstacles behind the body, trail, bones far to near, obstacles in front,
    target links and rings), averaged down to its size, and labelled. In "fixed" mode the floor, regions and
    faint targets look the same in every frame and are drawn once into a background each frame starts from.
    """
    num_frames = len(joints)
    path = _camera_path(joints, _overlay_points(targets, obstacles, regions), camera, fps)
    factor = SUPERSAMPLE if size * SUPERSAMPLE <= MAX_DRAWING_SIZE else 1
    raster = _Raster(path.x_limits, path.y_limits, size, factor)
    low, high = raster.clip_box
    drawing_size = (size * factor, size * factor)

    colours = {name: _rgb(colour) for name, colour in CHAIN_COLOURS.items()}
    obstacle_segments = [
        _sphere_segments(o) if isinstance(o, _Sphere) else _box_segments(o) for o in obstacles
    ]
    obstacle_centres = [o.center if isinstance(o, _Sphere) else (o.low + o.high) / 2 for o in obstacles]
    unit_circle = np.exp(2j * np.pi * np.arange(DISC_VERTICES) / DISC_VERTICES)
    unit_circle = np.stack([unit_circle.real, unit_circle.imag], -1)  # (V, 2)
    has_target = np.zeros((num_frames, skeleton.NUM_JOINTS), dtype=bool)
    all_targets = np.zeros((0, 3))
    if targets is not None:
        has_target = np.isfinite(targets).all(-1)  # (T, 22)
        all_targets = targets[has_target]  # (N, 3)

    def draw_scene(image: Image.Image, view: _Camera, floor_window: np.ndarray) -> None:
        """The floor, the regions and every frame's targets, which do not move in the world."""
        draw = ImageDraw.Draw(image)
        floor = raster.to_pixels(_project_segments(view, _floor_grid(floor_window)))
        _draw_segments(draw, _clip_segments(floor, low, high), _rgb(FLOOR_COLOUR), raster.width(FLOOR_PT))
        for polygon in regions:
            _blend_polygon(
                image,
                _clip_polygon(raster.to_pixels(_project_polygon(view, _on_floor(polygon))), low, high),
                REGION_COLOUR,
                REGION_ALPHA,
                edge_alpha=1 - (1 - REGION_ALPHA) ** 2,  # matplotlib drew the edge over the face
                edge_width=raster.width(REGION_EDGE_PT),
            )
        faint = raster.to_pixels(_project_points(view, all_targets))
        _draw_discs(draw, np.clip(faint, low, high), faint_radius, faint_colour)

    def draw_obstacle(image: Image.Image, draw: ImageDraw.ImageDraw, view: _Camera, i: int) -> None:
        obstacle = obstacles[i]
        if isinstance(obstacle, _Sphere):
            centre_2d, centre_depth = view.project(obstacle.center)
            if centre_depth > obstacle.radius + NEAR_PLANE:
                disc = raster.to_pixels(centre_2d + obstacle.radius / centre_depth * unit_circle)
                _blend_polygon(image, _clip_polygon(disc, low, high), OBSTACLE_COLOUR, OBSTACLE_FILL_ALPHA)
        edges = raster.to_pixels(_project_segments(view, obstacle_segments[i]))
        _draw_segments(
            draw, _clip_segments(edges, low, high), _rgb(OBSTACLE_COLOUR), raster.width(OBSTACLE_PT)
        )

    faint_radius = raster.radius(FAINT_TARGET_PT + MARKER_EDGE_PT)
    faint_colour = _on_white(TARGET_COLOUR, FAINT_TARGET_ALPHA)
    trail_colour = _on_white(TRAIL_COLOUR, TRAIL_ALPHA)
    trail_width = raster.width(TRAIL_PT)
    background = None
    if camera == "fixed":
        background = Image.new("RGB", drawing_size, "white")
        draw_scene(background, path.cameras[0], path.floor_windows[0])
    # The title is the same in every frame: its coverage mask is drawn once and pasted in colour each frame.
    title_mask, title_box = None, None
    if title:
        title_mask = Image.new("L", (size, size), 0)
        title_font = _font("DejaVuSans.ttf", TITLE_PT * DRAWING_DPI / 72 * size / 480)
        ImageDraw.Draw(title_mask).text(
            (size / 2, 0.015 * size), title, fill=255, font=title_font, anchor="ma"
        )
        title_box = title_mask.getbbox()
        if title_box is not None:
            title_mask = title_mask.crop(title_box)
    clock_font = _font("DejaVuSansMono.ttf", CLOCK_PT * DRAWING_DPI / 72 * size / 480)
    text_colour = _rgb(TEXT_COLOUR)
    bone_width = raster.width(BONE_PT)
    joint_radius = raster.radius(JOINT_MARKER_PT + MARKER_EDGE_PT)
    head_radius = raster.radius(HEAD_MARKER_PT + MARKER_EDGE_PT)
    ring_radius = raster.radius(TARGET_RING_PT + TARGET_RING_EDGE_PT)  # to the ring's outer edge
    link_width = raster.width(TARGET_LINK_PT)
    dash_on, dash_off = (length * link_width for length in DASH_PATTERN)

    image = Image.new("RGB", drawing_size, "white")  # one drawing, cleared for each frame
    draw = ImageDraw.Draw(image)
    chains = [np.array(chain) for chain in skeleton.KINEMATIC_CHAINS]
    pelvis_on_floor = _on_floor(joints[:, skeleton.PELVIS][:, [0, 2]])  # (T, 3)
    for frame in range(num_frames):
        view = path.cameras[frame]
        if background is None:
            image.paste((255, 255, 255), (0, 0, *drawing_size))
            draw_scene(image, view, path.floor_windows[frame])
        else:
            image.paste(background, (0, 0))

        joints_2d, depth = view.project(joints[frame])  # (22, 2), (22,)
        in_front = [bool(view.project(centre)[1] < depth[skeleton.PELVIS]) for centre in obstacle_centres]
        for i in range(len(obstacles)):
            if not in_front[i]:
                draw_obstacle(image, draw, view, i)
        if trail:
            trail_px = raster.to_pixels(_project_points(view, pelvis_on_floor[: frame + 1]))
            _draw_polyline(draw, trail_px, raster.clip_box, trail_colour, trail_width)

        # Far chains behind near ones; the head's disc goes on with its chain.
        joints_px = raster.to_pixels(joints_2d)
        for index in np.argsort([-depth[chain].mean() for chain in chains]):
            colour = colours[CHAIN_NAMES[index]]
            points = joints_px[chains[index]]
            _draw_polyline(draw, points, raster.clip_box, colour, bone_width)
            _draw_discs(draw, np.clip(points, low, high), joint_radius, colour)
            if skeleton.HEAD in skeleton.KINEMATIC_CHAINS[index]:
                _draw_discs(
                    draw,
                    np.clip(joints_px[skeleton.HEAD : skeleton.HEAD + 1], low, high),
                    head_radius,
                    colour,
                )

        for i in range(len(obstacles)):
            if in_front[i]:
                draw_obstacle(image, draw, view, i)

        targeted = np.flatnonzero(has_target[frame])
        if len(targeted):
            targets_px = raster.to_pixels(_project_points(view, targets[frame, targeted]))
            links = _clip_segments(np.stack([joints_px[targeted], targets_px], 1), low, high)
            _draw_segments(draw, _dashes(links, dash_on, dash_off), _rgb(TARGET_COLOUR), link_width)
            for x, y in np.clip(targets_px[np.isfinite(targets_px).all(-1)], low, high).tolist():
                draw.ellipse(
                    (x - ring_radius, y - ring_radius, x + ring_radius, y + ring_radius),
                    outline=_rgb(TARGET_COLOUR),
                    width=raster.width(TARGET_RING_EDGE_PT),
                )

        picture = image.reduce(factor) if factor > 1 else image
        if title_box is not None:
            picture.paste(text_colour, title_box, title_mask)
        text = ImageDraw.Draw(picture)
        clock = f"frame {frame + 1}/{num_frames}  {frame / fps:5.2f} s"
        text.text((0.015 * size, 0.985 * size), clock, fill=text_colour, font=clock_font, anchor="ld")
        yield np.asarray(picture)


def _gif_palette() -> Image.Image:
    """A fixed GIF palette: every drawing colour blended with the white background at evenly spaced strengths.

    Antialiased edges (supersampled and averaged down) and translucency produce almost only such blends, so
    nearest-colour mapping to this palette is faithful, needs no look at the frames (they are streamed) and
    is fast.
    """
    colours = [
        *CHAIN_COLOURS.values(),
        FLOOR_COLOUR,
        TRAIL_COLOUR,
        TARGET_COLOUR,
        OBSTACLE_COLOUR,
        REGION_COLOUR,
        TEXT_COLOUR,
    ]
    levels = (255 - 1) // len(colours)  # white itself is entry 0
    strength = np.linspace(0.0, 1.0, levels + 1)[1:, None]  # (levels, 1)
    entries = [np.full((1, 3), 255.0)]
    for colour in colours:
        rgb = np.array([int(colour[i : i + 2], 16) for i in (1, 3, 5)], dtype=np.float64)
        entries.append(255.0 * (1 - strength) + rgb * strength)
    table = np.concatenate(entries).round().astype(np.uint8)  # (<= 256, 3)
    palette = Image.new("P", (1, 1))
    palette.putpalette(table.ravel().tolist())
    return palette


def render_animation(
    joints: np.ndarray,
    path: str | os.PathLike[str],
    *,
    fps: float = skeleton.FPS,
    title: str | None = None,
    targets: np.ndarray | None = None,
    obstacles: Sequence[dict[str, Any]] | None = None,
    regions: Sequence[Sequence[Sequence[float]]] | None = None,
    trail: bool = True,
    size: int = 480,
    camera: str = "follow",
) -> Path:
    """Render a motion as an animated stick figure seen from the front-left, to an mp4 or a gif.

    The file appears only once complete: it is written beside `path` under a temporary name and then moved
    into place, and the temporary file is deleted if anything fails.

    Parameters
    ----------
    joints : np.ndarray
        (T, 22, 3) joint positions in metres, HumanML3D world frame (Y up, floor at y = 0), T >= 1.
    path : str or os.PathLike
        Output file; ``.mp4`` (H.264, yuv420p) or ``.gif``. Missing parent folders are created.
    fps : float
        Frames per second of the output, and the clock shown on each frame.
    title : str, optional
        Text shown at the top of every frame.
    targets : np.ndarray, optional
        (T, 22, 3) control targets, NaN where a joint is free. All of them are drawn faintly; the current
        frame's are ringed and linked to their joint by a dashed line.
    obstacles : list of dict, optional
        Spheres ``{"type": "sphere", "center": [x, y, z], "radius": r}`` and boxes
        ``{"type": "box", "min": [x, y, z], "max": [x, y, z]}``, drawn as wireframes (a sphere also as a
        translucent disc), in front of the body or behind it by the depth of their centre.
    regions : list of polygons, optional
        Floor polygons, each a list of at least three ``[x, z]`` points, drawn filled at y = 0.
    trail : bool
        Draw the path of the pelvis on the floor up to the current frame.
    size : int
        Width and height of the frames in pixels, 64..4096, rounded up to a multiple of 16.
    camera : {"follow", "fixed"}
        "follow" keeps the body centred (the camera tracks the smoothed pelvis and the floor grid slides
        under it); "fixed" frames the whole motion and its overlays from one place for the whole clip.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        If an input has the wrong shape or type, joints are not finite, or the suffix is not .mp4 / .gif.
    """
    joints = _as_joints(joints)
    output = _as_output_path(path, ANIMATION_SUFFIXES)
    if not _is_positive_number(fps):
        raise InputError(f"fps must be a positive number, got {fps!r}")
    if camera not in CAMERA_MODES:
        raise InputError(f"camera must be one of {', '.join(CAMERA_MODES)}, got {camera!r}")
    frames = _animation_frames(
        joints,
        fps=float(fps),
        size=_frame_size(size),
        title=title,
        targets=_as_targets(targets, len(joints)),
        obstacles=_as_obstacles(obstacles),
        regions=_as_regions(regions),
        trail=bool(trail),
        camera=camera,
    )
    output.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(output) as partial:
        if output.suffix.lower() == ".mp4":
            writer = imageio.get_writer(
                partial,
                format="FFMPEG",
                mode="I",
                fps=float(fps),
                codec="libx264",
                pixelformat="yuv420p",
                quality=MP4_QUALITY,
                macro_block_size=MACRO_BLOCK,
                ffmpeg_log_level="error",
                output_params=["-preset", MP4_PRESET, "-x264-params", MP4_X264_PARAMS],
            )
            try:  # not `with writer`: its __exit__ leaves ffmpeg running (and writing) after an error
                for frame in frames:
                    writer.append_data(frame)
            finally:
                writer.close()
        else:
            palette = _gif_palette()
            images = [
                Image.fromarray(frame).convert("RGB").quantize(palette=palette, dither=Image.Dither.NONE)
                for frame in frames
            ]
            images[0].save(
                partial,
                format="GIF",
                save_all=True,
                append_images=images[1:],
                duration=round(1000 / fps),
                loop=0,
                optimize=False,
            )
    return output


# ------------------------------------------------------------------------------------------------------------
# The top view


@dataclass(frozen=True)
class _FloorAxes:
    """Maps floor points [x, z] to drawing pixels of the top view's plot area (+x to the left, +z up)."""

    x_limits: tuple[float, float]  # metres shown across the plot area
    z_limits: tuple[float, float]
    box: tuple[float, float, float, float]  # left, top, right, bottom of the plot area, drawing pixels

    def to_pixels(self, xz: np.ndarray) -> np.ndarray:
        """(..., 2) floor points -> (..., 2) drawing pixels (x right, y down)."""
        left, top, right, bottom = self.box
        (x0, x1), (z0, z1) = self.x_limits, self.z_limits
        u = left + (x1 - xz[..., 0]) / (x1 - x0) * (right - left)
        v = top + (z1 - xz[..., 1]) / (z1 - z0) * (bottom - top)
        return np.stack([u, v], -1)


def _floor_axes(points_xz: np.ndarray, box: tuple[float, float, float, float]) -> _FloorAxes:
    """Limits that show every (N, 2) floor point inside the plot area, at the same scale along x and z."""
    low, high = points_xz.min(0), points_xz.max(0)
    centre = (low + high) / 2
    extent = np.maximum((high - low) * (1 + 2 * TOP_VIEW_DATA_MARGIN), TOP_VIEW_MIN_EXTENT)
    left, top, right, bottom = box
    metres_per_pixel = max(extent[0] / (right - left), extent[1] / (bottom - top))
    half_x, half_z = metres_per_pixel * (right - left) / 2, metres_per_pixel * (bottom - top) / 2
    return _FloorAxes(
        x_limits=(centre[0] - half_x, centre[0] + half_x),
        z_limits=(centre[1] - half_z, centre[1] + half_z),
        box=box,
    )


def _ticks(low: float, high: float, step: float) -> np.ndarray:
    """Multiples of `step` within [low, high]."""
    return np.arange(np.ceil(low / step - 1e-9), np.floor(high / step + 1e-9) + 1) * step


def _tick_step(extent: float) -> float:
    """A round grid spacing (1, 2, 2.5 or 5 times a power of ten) giving about TOP_VIEW_TICKS lines."""
    rough = extent / TOP_VIEW_TICKS
    power = 10.0 ** np.floor(np.log10(rough))
    return float(next(m * power for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * power >= rough))


def _draw_marker(
    draw: ImageDraw.ImageDraw,
    centre: np.ndarray,
    kind: str,
    size: float,
    fill: Any,
    edge: Any,
    edge_width: int,
) -> None:
    """A marker `size` drawing pixels across: "o" a disc, "s" a square (both outlined), "x" a cross."""
    x, y = (float(v) for v in centre)
    half = size / 2
    corners = (x - half, y - half, x + half, y + half)
    if kind == "x":
        draw.line((x - half, y - half, x + half, y + half), fill=fill, width=edge_width)
        draw.line((x - half, y + half, x + half, y - half), fill=fill, width=edge_width)
    elif kind == "o":
        draw.ellipse(corners, fill=fill, outline=edge, width=edge_width)
    else:
        draw.rectangle(corners, fill=fill, outline=edge, width=edge_width)


def _draw_text(
    image: Image.Image,
    position: tuple[float, float],
    text: str,
    font: ImageFont.FreeTypeFont | ImageFont.ImageFont,
    anchor: str,
    vertical: bool = False,
) -> None:
    """Text at a drawing-pixel position (a PIL anchor: "mt" is middle, top); `vertical` reads upwards."""
    if not vertical:
        ImageDraw.Draw(image).text(position, text, fill=_rgb(TEXT_COLOUR), font=font, anchor=anchor)
        return
    left, top, right, bottom = font.getbbox(text, anchor="lt")
    label = Image.new("L", (int(right) + 2, int(bottom) + 2), 0)
    ImageDraw.Draw(label).text((0, 0), text, fill=255, font=font, anchor="lt")
    label = label.rotate(90, expand=True)
    x, y = position  # the rotated label's right edge at x, centred on y
    box = (round(x - label.width), round(y - label.height / 2))
    image.paste(_rgb(TEXT_COLOUR), box + (box[0] + label.width, box[1] + label.height), label)


def _legend_corner(
    occupied: np.ndarray, box: tuple[float, float, float, float], size: tuple[float, float], pad: float
) -> tuple[float, float]:
    """Top-left pixel of the legend in the corner of the plot area that covers the fewest (N, 2) points."""
    left, top, right, bottom = box
    width, height = size
    corners = [
        (right - pad - width, top + pad),
        (left + pad, top + pad),
        (left + pad, bottom - pad - height),
        (right - pad - width, bottom - pad - height),
    ]

    def covered(corner: tuple[float, float]) -> int:
        x, y = corner
        inside = (occupied[:, 0] >= x) & (occupied[:, 0] <= x + width)
        return int((inside & (occupied[:, 1] >= y) & (occupied[:, 1] <= y + height)).sum())

    return min(corners, key=covered)


def _draw_top_view(
    joints: np.ndarray,
    targets: np.ndarray | None,
    joint_ids: list[int],
    obstacles: list[_Sphere | _Box],
    regions: list[np.ndarray],
    title: str | None,
) -> Image.Image:
    """The top view, a TOP_VIEW_SIZE square RGB picture, drawn SUPERSAMPLE times larger and averaged down."""
    factor = SUPERSAMPLE
    pixels_per_point = TOP_VIEW_DPI / 72 * factor

    def px(points: float) -> float:
        return points * pixels_per_point

    def width(points: float) -> int:
        return max(1, round(px(points)))

    drawn = TOP_VIEW_SIZE * factor
    margin_left, margin_right, margin_top, margin_bottom = TOP_VIEW_MARGINS_PT
    if title:
        margin_top += TOP_VIEW_TITLE_PT
    box = (px(margin_left), px(margin_top), drawn - px(margin_right), drawn - px(margin_bottom))

    colour_of = {joint: TRAJECTORY_COLOURS[i % len(TRAJECTORY_COLOURS)] for i, joint in enumerate(joint_ids)}
    has_target = np.zeros(joints.shape[:2], dtype=bool) if targets is None else np.isfinite(targets).all(-1)
    for joint in np.flatnonzero(has_target.any(0)):  # (T, 22) -> the targeted joints
        colour_of.setdefault(int(joint), TRAJECTORY_COLOURS[len(colour_of) % len(TRAJECTORY_COLOURS)])
    pose_frames = np.unique(np.linspace(0, len(joints) - 1, 5).round().astype(int))
    obstacle_outlines = []
    for obstacle in obstacles:
        if isinstance(obstacle, _Sphere):
            angle = np.linspace(0.0, 2.0 * np.pi, DISC_VERTICES, endpoint=False)
            outline = obstacle.center[[0, 2]] + obstacle.radius * np.stack([np.cos(angle), np.sin(angle)], -1)
        else:
            (x0, z0), (x1, z1) = obstacle.low[[0, 2]], obstacle.high[[0, 2]]
            outline = np.array([[x0, z0], [x1, z0], [x1, z1], [x0, z1]])
        obstacle_outlines.append(outline)  # (V, 2) floor polygon
    shown = [
        joints[:, joint_ids][..., [0, 2]].reshape(-1, 2),
        joints[pose_frames][..., [0, 2]].reshape(-1, 2),
        *obstacle_outlines,
        *regions,
    ]
    if targets is not None:
        shown.append(targets[has_target][:, [0, 2]])
    axes = _floor_axes(np.concatenate(shown), box)

    image = Image.new("RGB", (drawn, drawn), "white")
    draw = ImageDraw.Draw(image)
    left, top, right, bottom = box
    step = _tick_step(max(np.ptp(axes.x_limits), np.ptp(axes.z_limits)))
    x_ticks, z_ticks = _ticks(*axes.x_limits, step), _ticks(*axes.z_limits, step)
    grid = _on_white("#b0b0b0", 0.3)
    x_pixels = axes.to_pixels(np.stack([x_ticks, 0 * x_ticks], -1))[:, 0]  # (X,) columns of the grid
    z_pixels = axes.to_pixels(np.stack([0 * z_ticks, z_ticks], -1))[:, 1]  # (Z,) rows
    for x in x_pixels.tolist():
        draw.line((x, top, x, bottom), fill=grid, width=width(0.8))
    for y in z_pixels.tolist():
        draw.line((left, y, right, y), fill=grid, width=width(0.8))
    for polygon in regions:
        _blend_polygon(
            image, axes.to_pixels(polygon), REGION_COLOUR, 0.25, edge_alpha=0.25, edge_width=width(1)
        )
    for outline in obstacle_outlines:
        _blend_polygon(
            image, axes.to_pixels(outline), OBSTACLE_COLOUR, 0.3, edge_alpha=0.3, edge_width=width(1)
        )

    # A few faint poses along the way (every bone's footprint on the floor).
    parents = np.array(skeleton.PARENTS[1:])
    for frame in pose_frames:
        pose = axes.to_pixels(joints[frame][:, [0, 2]])  # (22, 2) pixels
        _draw_segments(draw, np.stack([pose[parents], pose[1:]], 1), _on_white("#000000", 0.15), width(1.5))
    for joint in np.flatnonzero(has_target.any(0)):
        for point in axes.to_pixels(targets[has_target[:, joint], joint][:, [0, 2]]):
            _draw_marker(draw, point, "x", px(5), _rgb(colour_of[int(joint)]), None, width(1.0))
    paths = {joint: axes.to_pixels(joints[:, joint][:, [0, 2]]) for joint in joint_ids}  # (T, 2) pixels each
    for joint, path in paths.items():
        _draw_polyline(draw, path, (0.0, float(drawn)), _rgb(colour_of[joint]), width(1.8))
    for joint, path in paths.items():
        for end, kind, size in ((0, "o", 8.0), (-1, "s", 7.0)):
            _draw_marker(draw, path[end], kind, px(size), _rgb(colour_of[joint]), "white", width(1.0))

    # The frame, the tick labels, the axis names and the title.
    tick_font = _font("DejaVuSans.ttf", px(10))
    draw.rectangle(box, outline="black", width=width(0.8))
    for tick, x in zip(x_ticks.tolist(), x_pixels.tolist(), strict=True):
        draw.line((x, bottom, x, bottom + px(3.5)), fill="black", width=width(0.8))
        _draw_text(image, (x, bottom + px(5)), f"{round(tick, 6) + 0.0:g}", tick_font, "mt")
    for tick, y in zip(z_ticks.tolist(), z_pixels.tolist(), strict=True):
        draw.line((left - px(3.5), y, left, y), fill="black", width=width(0.8))
        _draw_text(image, (left - px(5), y), f"{round(tick, 6) + 0.0:g}", tick_font, "rm")
    _draw_text(image, ((left + right) / 2, bottom + px(20)), "x (m)", tick_font, "mt")
    _draw_text(image, (left - px(30), (top + bottom) / 2), "z (m)", tick_font, "rm", vertical=True)
    if title:
        _draw_text(image, ((left + right) / 2, top - px(8)), title, _font("DejaVuSans.ttf", px(12)), "md")

    # The legend: one entry per plotted joint, then what the markers mean, in the emptiest corner.
    entries = [(skeleton.JOINT_NAMES[joint], colour_of[joint], "-") for joint in joint_ids]
    entries += [("start", "#555555", "o"), ("end", "#555555", "s")]
    if has_target.any():
        entries.append(("target", "#555555", "x"))
    legend_font = _font("DejaVuSans.ttf", px(8))
    row, handle, pad = px(12), px(20), px(4)
    text_width = max(legend_font.getlength(name) for name, _, _ in entries)
    legend_size = (pad * 3 + handle + text_width, pad * 2 + row * len(entries))
    occupied = np.concatenate([axes.to_pixels(points) for points in shown])
    x0, y0 = _legend_corner(occupied, box, legend_size, px(6))
    _blend_polygon(
        image,
        np.array(
            [
                [x0, y0],
                [x0 + legend_size[0], y0],
                [x0 + legend_size[0], y0 + legend_size[1]],
                [x0, y0 + legend_size[1]],
            ]
        ),
        "#ffffff",
        0.8,
        edge_alpha=None,
    )
    draw.rectangle((x0, y0, x0 + legend_size[0], y0 + legend_size[1]), outline="#cccccc", width=width(0.8))
    for i, (name, colour, kind) in enumerate(entries):
        y = y0 + pad + row * (i + 0.5)
        if kind == "-":
            draw.line((x0 + pad, y, x0 + pad + handle, y), fill=_rgb(colour), width=width(1.8))
        else:
            centre = np.array([x0 + pad + handle / 2, y])
            _draw_marker(
                draw, centre, kind, px(6), _rgb(colour), None if kind == "x" else _rgb(colour), width(1.0)
            )
        _draw_text(image, (x0 + pad * 2 + handle, y), name, legend_font, "lm")
    return image.reduce(factor)


def check_top_view_path(path: str | os.PathLike[str]) -> Path:
    """The top view's output path, checked (a supported suffix, not a folder) before anything is drawn, so a
    caller writing several pictures can refuse a bad one before writing the others."""
    return _as_output_path(path, TOP_VIEW_SUFFIXES)


def _as_joint_ids(joints_to_plot: Sequence[int | str] | None, targets: np.ndarray | None) -> list[int]:
    if joints_to_plot is None:
        targeted = [] if targets is None else np.flatnonzero(np.isfinite(targets).all(-1).any(0)).tolist()
        return [skeleton.PELVIS] + [j for j in targeted if j != skeleton.PELVIS]
    if isinstance(joints_to_plot, str | int):
        joints_to_plot = [joints_to_plot]
    ids: list[int] = []
    for joint in joints_to_plot:
        try:
            resolved = skeleton.joint_id(joint)
        except ValueError as error:
            raise InputError(f"joints_to_plot: {error}") from None
        if resolved not in ids:
            ids.append(resolved)
    return ids


def plot_top_view(
    joints: np.ndarray,
    path: str | os.PathLike[str],
    *,
    targets: np.ndarray | None = None,
    joints_to_plot: Sequence[int | str] | None = None,
    obstacles: Sequence[dict[str, Any]] | None = None,
    regions: Sequence[Sequence[Sequence[float]]] | None = None,
    title: str | None = None,
) -> Path:
    """Plot a motion seen from above: joint trajectories, control targets, a few faint poses and the overlays.

    x runs horizontally and z vertically, at equal scale. The picture is seen from above, so +z points up the
    page and +x to the left (a body walking up the page has its left side on the left). Each plotted joint has
    its own colour, named in the legend; a circle marks where it starts and a square where it ends; its
    targets are crosses of the same colour. The file appears only once complete.

    Parameters
    ----------
    joints : np.ndarray
        (T, 22, 3) joint positions in metres, HumanML3D world frame, T >= 1.
    path : str or os.PathLike
        Output file: ``.png`` (or ``.pdf``, the same picture in a PDF page). Missing parent folders are
        created.
    targets : np.ndarray, optional
        (T, 22, 3) control targets, NaN where a joint is free.
    joints_to_plot : list of int or str, optional
        Joints (ids or names) whose trajectories are drawn; default the pelvis and every joint with a target.
    obstacles, regions :
        As for `render_animation`; spheres are drawn as their footprint circle, boxes as their footprint.
    title : str, optional
        Title of the plot.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        If an input has the wrong shape or type, joints are not finite, a joint name is unknown, or the suffix
        is not supported.
    """
    joints = _as_joints(joints)
    output = check_top_view_path(path)
    targets = _as_targets(targets, len(joints))
    joint_ids = _as_joint_ids(joints_to_plot, targets)
    parsed_obstacles = _as_obstacles(obstacles)
    parsed_regions = _as_regions(regions)

    picture = _draw_top_view(joints, targets, joint_ids, parsed_obstacles, parsed_regions, title)
    output.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(output) as partial:
        picture.save(partial, format=output.suffix.lower().lstrip("."), resolution=TOP_VIEW_DPI)
    return output
