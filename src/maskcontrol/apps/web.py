"""`maskcontrol app`: a local Gradio web app over `MaskControlPipeline`.

Layout: a prompt, a length (frames or seconds), a seed and an optimisation schedule; a joint picker and a
top-view *canvas* (a picture of the floor, 10 m x 10 m around the start) on which every click adds a target
for the chosen joint at the clicked (x, z) and the chosen height; an editable table of those points (joint,
x, z, height, frame); presets (the HSI objectives and the files in examples/); uploads of a control
(.json/.npy), an objective (.json; never Python objectives) and, when `maskcontrol.generation.timeline` is available, a
timeline spec. Generating shows the animation, the top view with the targets, the per-joint errors and
download links (BVH, joints .npy, the report and the control used).

Canvas: a plain `gr.Image` whose `.select` event reports the clicked pixel in the picture's own pixel grid
(Gradio corrects for the displayed size), turned into metres by `CanvasGeometry`. Two modes:
  keyframes  each point is one target; frames spread evenly over the motion (or taken from the table);
  path       the points of a joint are the vertices of a polyline, resampled by arc length over every frame
             (or, with table frames, interpolated in time between the vertices' frames).
Heights: each point has its own height (the "height" box sets it for new points, "apply height to all"
sets it for every point of the joint: a height per path).

Everything that turns UI values into library inputs is a pure function here (tested without a browser);
generation goes through `MaskControlPipeline` and `outputs.write_motion_folder`, one temporary folder per
request. Bad input raises `gr.Error` with one line; anything unexpected is logged and reported in one line.
Requests are queued (one generation at a time, `max_queue` waiting), so concurrent users wait.
"""

import os

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")  # offline: no telemetry calls

import functools
import html
import inspect
import json
import logging
import math
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from maskcontrol.motion import skeleton as sk
from maskcontrol.generation.control import ControlSignal, control_to_spec, load_control
from maskcontrol.errors import InputError

logger = logging.getLogger("maskcontrol.apps.web")

# ------------------------------------------------------------------------------------------------------------
# Limits

MIN_FRAMES, MAX_FRAMES = sk.MIN_FRAMES, sk.MAX_FRAMES  # 40..196 frames (2.0..9.8 s at 20 fps)
MAX_TEXT_CHARS = 300  # prompt length cap (the pipeline allows 2000; a web form needs less)
MAX_POINTS = 64  # canvas / table points
MAX_TARGETS = 2000  # (frame, joint) targets after merging canvas and uploads
MAX_UPLOAD_BYTES = 2 * 1024 * 1024  # per uploaded file (also the server's max_file_size)
MAX_SEED = 2**31 - 1
HEIGHT_RANGE = (-0.5, 3.0)  # metres
WEB_SCHEDULES = ("fast", "none")  # "paper" (~1,600 optimisation steps per motion) only with allow_paper
DEFAULT_LENGTH = 120
MAX_TIMELINE_SECONDS = 30.0  # web cap on an uploaded timeline (the library allows 60 s)
MAX_TIMELINE_ENTRIES = 12  # web cap: each entry costs one generation pass per window it is active in
DEFAULT_MAX_QUEUE = 32
KEEP_RESULTS_S = 3600  # request folders older than this are deleted

MODES = ("keyframes", "path")
FRAME_MODES = ("spread evenly", "from table")
UNITS = ("frames", "seconds")
COLUMNS = ["joint", "x (m)", "z (m)", "height (m)", "frame"]
ERROR_COLUMNS = ["joint", "targets", "mean (cm)", "max (cm)", "share > 20 cm", "share > 50 cm"]

# Typical standing heights (m) of each joint: the default height of a new point for that joint.
DEFAULT_HEIGHTS = {
    "pelvis": 0.92,
    "left_hip": 0.88,
    "right_hip": 0.88,
    "spine1": 1.0,
    "left_knee": 0.5,
    "right_knee": 0.5,
    "spine2": 1.12,
    "left_ankle": 0.08,
    "right_ankle": 0.08,
    "spine3": 1.18,
    "left_foot": 0.04,
    "right_foot": 0.04,
    "neck": 1.42,
    "left_collar": 1.36,
    "right_collar": 1.36,
    "head": 1.55,
    "left_shoulder": 1.38,
    "right_shoulder": 1.38,
    "left_elbow": 1.1,
    "right_elbow": 1.1,
    "left_wrist": 0.9,
    "right_wrist": 0.9,
}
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

HSI_LABELS = {
    "head_height": "HSI: head height (head at set heights at start, middle, end)",
    "barrier": "HSI: barrier (duck to 0.5 m mid-motion, feet on the floor)",
    "square": "HSI: square (every joint inside |x|, |z| <= 1 m)",
}
NO_PRESET = "(none)"


def _fail(message: str) -> Exception:
    """The one-line error the UI shows (gr.Error)."""
    import gradio as gr

    line = " ".join(str(message).split())[:300]
    return gr.Error(html.escape(line, quote=False), duration=None, print_exception=False)


def _reported_in_one_line(generate: Callable) -> Callable:
    """Wraps `generate` so that every failure reaches the UI as one line (gr.Error): bad input says what is
    wrong, anything unexpected is logged with its traceback and named by its type only."""

    @functools.wraps(generate)
    def reported(*args, **kwargs):
        try:
            return generate(*args, **kwargs)
        except InputError as error:
            raise _fail(str(error)) from None
        except Exception as error:
            import gradio as gr

            if isinstance(error, gr.Error):
                raise
            logger.exception("generation failed")
            raise _fail(
                f"generation failed ({type(error).__name__}); the server log has the details"
            ) from None

    return reported


def _as_generate_event(generate: Callable, progress_bar) -> Callable:
    """`generate` as the handler of the Generate button: it takes the UI values in generate's parameter
    order and returns the outputs (video, top view, errors, files, status).

    Gradio reads a handler's signature: the parameter names name the API's inputs (required, as the UI
    sends every value), and a parameter whose default is a `gr.Progress` gets the request's progress bar.
    So the handler wears generate's parameters, without their defaults and with `progress` defaulting to
    `progress_bar`, instead of a copy of the parameter list."""

    def on_generate(*values):
        r = generate(*values)
        return r.video, r.top_view, r.errors, r.files, r.status

    signature = inspect.signature(generate)
    parameters = [
        p.replace(default=progress_bar if p.name == "progress" else inspect.Parameter.empty)
        for p in signature.parameters.values()
    ]
    on_generate.__signature__ = signature.replace(
        parameters=parameters, return_annotation=inspect.Signature.empty
    )
    return on_generate


# ------------------------------------------------------------------------------------------------------------
# The canvas: pixels <-> metres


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


def click_to_point(index: Sequence[float], geometry: CanvasGeometry) -> tuple[float, float]:
    """A `gr.SelectData.index` ([u, v] pixels of the picture) -> (x, z) metres rounded to 1 cm."""
    if not isinstance(index, list | tuple) or len(index) != 2:
        raise InputError("click on the canvas picture")
    u, v = (float(i) for i in index)
    if not (0 <= u <= geometry.size and 0 <= v <= geometry.size):
        raise InputError("click inside the canvas")
    x, z = geometry.to_metres(u, v)
    return round(x, 2), round(z, 2)


# ------------------------------------------------------------------------------------------------------------
# Points (the table) -> ControlSignal


@dataclass(frozen=True)
class CanvasPoint:
    joint: int
    x: float
    z: float
    height: float
    frame: int | None = None

    @property
    def position(self) -> tuple[float, float, float]:
        return (self.x, self.height, self.z)  # world frame: Y up


def _cell_number(value: Any, what: str) -> float:
    if isinstance(value, bool):
        raise InputError(f"{what} must be a number")
    if isinstance(value, str):
        try:
            value = float(value.strip())
        except ValueError:
            raise InputError(f"{what} must be a number, got {value[:20]!r}") from None
    if not isinstance(value, int | float | np.integer | np.floating):
        raise InputError(f"{what} must be a number")
    value = float(value)
    if not math.isfinite(value):
        raise InputError(f"{what} must be finite")
    return value


def _blank(value: Any) -> bool:
    if value is None:
        return True
    if isinstance(value, float) and math.isnan(value):
        return True
    return isinstance(value, str) and not value.strip()


def table_rows(value: Any) -> list[list]:
    """The rows of a Dataframe value (list of lists, a {"data": ...} dict, a pandas frame or None)."""
    if value is None:
        return []
    if hasattr(value, "values") and hasattr(value, "columns"):  # pandas
        value = value.values.tolist()
    elif isinstance(value, dict):
        value = value.get("data") or []
    elif isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list):
        raise InputError("the points table is malformed")
    rows = []
    for row in value:
        row = list(row) if isinstance(row, list | tuple) else [row]
        if all(_blank(cell) for cell in row):
            continue
        rows.append(row)
    return rows


def parse_points(value: Any) -> list[CanvasPoint]:
    """Validate the points table: rows [joint, x, z, height, frame (blank: assigned)]."""
    rows = table_rows(value)
    if len(rows) > MAX_POINTS:
        raise InputError(f"at most {MAX_POINTS} points, got {len(rows)}")
    points = []
    for i, row in enumerate(rows, start=1):
        where = f"point {i}"
        row = row + [None] * (len(COLUMNS) - len(row))
        if len(row) > len(COLUMNS):
            raise InputError(f"{where}: expected {len(COLUMNS)} columns")
        joint_value = row[0].strip() if isinstance(row[0], str) else row[0]
        try:
            joint = sk.joint_id(joint_value if not isinstance(joint_value, float) else int(joint_value))
        except (ValueError, TypeError):
            raise InputError(f"{where}: unknown joint {str(row[0])[:30]!r}") from None
        x = _cell_number(row[1], f"{where}: x")
        z = _cell_number(row[2], f"{where}: z")
        if max(abs(x), abs(z)) > 100:
            raise InputError(f"{where}: x and z must be within +-100 m")
        height = _cell_number(row[3], f"{where}: height")
        if not HEIGHT_RANGE[0] <= height <= HEIGHT_RANGE[1]:
            raise InputError(
                f"{where}: height {height:g} m is outside {HEIGHT_RANGE[0]:g}..{HEIGHT_RANGE[1]:g} m"
            )
        frame = None
        if not _blank(row[4]):
            number = _cell_number(row[4], f"{where}: frame")
            if not number.is_integer():
                raise InputError(f"{where}: frame must be a whole number, got {number:g}")
            frame = int(number)
        points.append(CanvasPoint(joint, x, z, height, frame))
    return points


def even_frames(count: int, length: int) -> list[int]:
    """Frames of `count` keyframes spread evenly over a `length`-frame motion: first at 0, last at length-1
    (a single keyframe goes to the last frame: "get there")."""
    if count <= 0:
        return []
    if count == 1:
        return [length - 1]
    return [int(round(f)) for f in np.linspace(0, length - 1, count)]


def _by_joint(points: Sequence[CanvasPoint]) -> dict[int, list[int]]:
    groups: dict[int, list[int]] = {}
    for i, point in enumerate(points):
        groups.setdefault(point.joint, []).append(i)
    return groups


def assign_frames(points: Sequence[CanvasPoint], length: int) -> list[CanvasPoint]:
    """The points with their frames spread evenly per joint (the table's "spread evenly")."""
    out = list(points)
    for indices in _by_joint(points).values():
        for i, frame in zip(indices, even_frames(len(indices), length), strict=True):
            p = out[i]
            out[i] = CanvasPoint(p.joint, p.x, p.z, p.height, frame)
    return out


def points_to_rows(points: Sequence[CanvasPoint]) -> list[list]:
    return [
        [
            sk.JOINT_NAMES[p.joint],
            round(p.x, 3),
            round(p.z, 3),
            round(p.height, 3),
            "" if p.frame is None else int(p.frame),
        ]
        for p in points
    ]


def resample_polyline(vertices: np.ndarray, count: int) -> np.ndarray:
    """`count` points evenly spaced by arc length along a polyline (K, 3), first and last on its ends."""
    vertices = np.asarray(vertices, dtype=np.float64)
    if len(vertices) == 1 or count == 1:
        return np.repeat(vertices[-1:] if count == 1 and len(vertices) > 1 else vertices[:1], count, axis=0)
    steps = np.linalg.norm(np.diff(vertices, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(steps)])
    if arc[-1] <= 1e-9:
        return np.repeat(vertices[:1], count, axis=0)
    wanted = np.linspace(0.0, arc[-1], count)
    return np.stack([np.interp(wanted, arc, vertices[:, k]) for k in range(vertices.shape[1])], axis=1)


def points_to_control(
    points: Sequence[CanvasPoint], length: int, *, mode: str = "keyframes", frame_mode: str = "spread evenly"
) -> ControlSignal | None:
    """The canvas points as a ControlSignal of `length` frames (None without points).

    keyframes: one target per point, at its frame (spread evenly per joint, or the table's frame).
    path: per joint, the points are a polyline. Spread evenly: resampled by arc length over all frames
    0..length-1. From table: each vertex at its frame (strictly increasing), positions linearly
    interpolated between them; frames before the first / after the last vertex are free.
    """
    if mode not in MODES:
        raise InputError(f"canvas mode must be one of {', '.join(MODES)}")
    if frame_mode not in FRAME_MODES:
        raise InputError(f"frame assignment must be one of {', '.join(FRAME_MODES)}")
    if not points:
        return None
    if len(points) > MAX_POINTS:
        raise InputError(f"at most {MAX_POINTS} points, got {len(points)}")
    if frame_mode == "spread evenly":
        points = assign_frames(points, length)
    dense = np.full((length, sk.NUM_JOINTS, 3), np.nan)
    for joint, indices in _by_joint(points).items():
        name = sk.JOINT_NAMES[joint]
        group = [points[i] for i in indices]
        for i, p in zip(indices, group, strict=True):
            if p.frame is None:
                raise InputError(
                    f"point {i + 1} ({name}) has no frame: fill the table's frame column "
                    "or choose 'spread evenly'"
                )
            if not 0 <= p.frame < length:
                raise InputError(
                    f"point {i + 1} ({name}): frame {p.frame} is outside the motion (0..{length - 1})"
                )
        vertices = np.array([p.position for p in group])
        if mode == "keyframes":
            for i, p in zip(indices, group, strict=True):
                if np.isfinite(dense[p.frame, joint]).all():
                    raise InputError(f"point {i + 1} ({name}): two points on frame {p.frame}")
                dense[p.frame, joint] = p.position
        elif frame_mode == "spread evenly":
            dense[:, joint] = resample_polyline(vertices, length)
        else:
            frames = [p.frame for p in group]
            if any(b <= a for a, b in zip(frames, frames[1:], strict=False)):
                raise InputError(f"path of {name}: table frames must increase along the path")
            span = np.arange(frames[0], frames[-1] + 1)
            for k in range(3):
                dense[span, joint, k] = np.interp(span, frames, vertices[:, k])
    return ControlSignal.from_dense(dense)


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


# ------------------------------------------------------------------------------------------------------------
# Other inputs


def parse_length(value: Any, unit: str = "frames") -> int:
    """The motion length in frames from the UI's number and unit; 40..196 frames, rounded down to a
    multiple of 4 (the tokenizer's step: the length the pipeline generates)."""
    if unit not in UNITS:
        raise InputError(f"length unit must be one of {', '.join(UNITS)}")
    if _blank(value):
        raise InputError("enter a length")
    number = _cell_number(value, "length")
    frames = number * sk.FPS if unit == "seconds" else number
    if unit == "frames" and not float(frames).is_integer():
        raise InputError(f"length in frames must be a whole number, got {number:g}")
    frames = int(round(frames))
    if not MIN_FRAMES <= frames <= MAX_FRAMES:
        raise InputError(
            f"length must be {MIN_FRAMES}..{MAX_FRAMES} frames "
            f"({MIN_FRAMES / sk.FPS:g}..{MAX_FRAMES / sk.FPS:g} s), got {frames} frames"
        )
    return frames // sk.UNIT_LENGTH * sk.UNIT_LENGTH


def safe_length(value: Any, unit: str = "frames") -> int:
    """parse_length, or the default while the box holds something invalid (for live canvas updates)."""
    try:
        return parse_length(value, unit)
    except InputError:
        return DEFAULT_LENGTH


def check_text(text: Any) -> str:
    if not isinstance(text, str) or not text.strip():
        raise InputError("enter a text prompt")
    text = " ".join(text.split())
    if len(text) > MAX_TEXT_CHARS:
        raise InputError(f"the prompt must be at most {MAX_TEXT_CHARS} characters, got {len(text)}")
    return text


def check_seed(value: Any) -> int:
    if _blank(value):
        return 0
    number = _cell_number(value, "seed")
    if not number.is_integer() or not 0 <= number <= MAX_SEED:
        raise InputError(f"seed must be a whole number in 0..{MAX_SEED}")
    return int(number)


def check_schedule(schedule: Any, *, allow_paper: bool = False) -> str:
    allowed = WEB_SCHEDULES + (("paper",) if allow_paper else ())
    if schedule not in allowed:
        raise InputError(f"schedule must be one of {', '.join(allowed)}")
    return schedule


def upload_path(value: Any, suffixes: Sequence[str], what: str) -> Path | None:
    """The path of an uploaded file (None if none), with its size and suffix checked."""
    if value is None or value == "" or value == []:
        return None
    if isinstance(value, list | tuple):
        if len(value) != 1:
            raise InputError(f"upload one {what} file")
        value = value[0]
    if isinstance(value, dict):
        value = value.get("path") or value.get("name")
    path = Path(getattr(value, "name", value))
    if not path.is_file():
        raise InputError(f"the uploaded {what} file is missing; upload it again")
    if path.suffix.lower() not in suffixes:
        raise InputError(f"the {what} file must be {' or '.join(suffixes)}, got {path.name[:60]}")
    size = path.stat().st_size
    if size > MAX_UPLOAD_BYTES:
        raise InputError(f"the {what} file is {size / 1e6:.1f} MB; at most {MAX_UPLOAD_BYTES / 1e6:.1f} MB")
    return path


def load_uploaded_control(path: Path, length: int) -> ControlSignal:
    """An uploaded control (.json or .npy) at `length` frames (JSON frames beyond it are an error)."""
    signal = load_control(path, length=length)
    return signal


def load_uploaded_objective(path: Path, length: int):
    """An uploaded objective spec (.json): Python objectives are refused (allow_python=False)."""
    from maskcontrol.generation.objectives import load_objective

    return load_objective(path, length=length, allow_python=False)


def check_timeline(path: Path):
    """Load a timeline spec (maskcontrol.generation.timeline) within the web caps on length and entries."""
    timeline = _timeline_module()
    if timeline is None:
        raise InputError("timeline specs are not supported by this version")
    spec = timeline.load_timeline(path)
    if spec.length > MAX_TIMELINE_SECONDS * sk.FPS:
        raise InputError(
            f"timelines here are at most {MAX_TIMELINE_SECONDS:g} s, got {spec.length / sk.FPS:g} s"
        )
    if len(spec.entries) > MAX_TIMELINE_ENTRIES:
        raise InputError(
            f"timelines here have at most {MAX_TIMELINE_ENTRIES} entries, got {len(spec.entries)}"
        )
    return spec


def check_target_count(signal: ControlSignal | None) -> None:
    if signal is not None and signal.num_targets > MAX_TARGETS:
        raise InputError(f"at most {MAX_TARGETS} targets, got {signal.num_targets}")


def errors_table(control_error: dict) -> list[list]:
    """report["control_error"] -> rows of the per-joint error table (and an "all" row)."""
    if not control_error:
        return []

    def row(name: str, e: dict) -> list:
        return [name, e["targets"], e["mean_cm"], e["max_cm"], e.get("over_20cm", ""), e["over_50cm"]]

    per_joint = control_error.get("per_joint", {})
    rows = [row(name, e) for name, e in per_joint.items()]
    total = dict(control_error)
    if "over_20cm" not in total and per_joint:
        count = sum(e["targets"] for e in per_joint.values())
        total["over_20cm"] = round(sum(e["over_20cm"] * e["targets"] for e in per_joint.values()) / count, 4)
    rows.append(row("all", total))
    return rows


# ------------------------------------------------------------------------------------------------------------
# Presets


@dataclass(frozen=True)
class Preset:
    label: str
    kind: str  # "hsi", "control", "objective", "timeline"
    source: str  # HSI task name or a file path
    text: str | None = None
    length: int | None = None


def discover_presets(examples_dir: Path | None) -> dict[str, Preset]:
    """The HSI tasks, then example controls (examples/*.json, *.npy with a JSON twin skipped) and example
    objectives (examples/objectives/*.json) that load without Python objectives."""
    from maskcontrol.generation.objectives import HSI_TASKS, hsi_preset, load_objective

    presets = {NO_PRESET: Preset(NO_PRESET, "none", "")}
    for name in HSI_TASKS:
        presets[HSI_LABELS[name]] = Preset(
            HSI_LABELS[name], "hsi", name, hsi_preset(name, MAX_FRAMES).text, 196
        )
    if examples_dir is None or not Path(examples_dir).is_dir():
        return presets
    examples_dir = Path(examples_dir)
    for path in sorted(examples_dir.glob("*.json")):
        try:
            spec = json.loads(path.read_text(encoding="utf-8"))
            signal = load_control(path)
        except (InputError, OSError, ValueError):
            continue
        label = f"example control: {path.stem}"
        presets[label] = Preset(label, "control", str(path), spec.get("text"), signal.length)
    timeline = _timeline_module()
    for path in sorted(examples_dir.glob("timeline*.json")) if timeline is not None else []:
        try:
            check_timeline(path)
        except (InputError, OSError, ValueError):
            continue
        label = f"example timeline: {path.stem}"
        presets[label] = Preset(label, "timeline", str(path), None, None)
    for path in sorted((examples_dir / "objectives").glob("*.json")):
        try:
            spec = json.loads(path.read_text(encoding="utf-8"))
            load_objective(path, allow_python=False)
        except (InputError, OSError, ValueError):
            continue
        label = f"example objective: {path.stem}"
        length = spec.get("length") if isinstance(spec.get("length"), int) else None
        presets[label] = Preset(label, "objective", str(path), spec.get("text"), length)
    return presets


def default_examples_dir() -> Path | None:
    for candidate in (Path.cwd() / "examples", Path(__file__).resolve().parents[3] / "examples"):
        if candidate.is_dir():
            return candidate
    return None


@dataclass
class Scene:
    """What the chosen preset and uploads add: a control, an objective, overlays and descriptions."""

    control: ControlSignal | None = None
    objective: Any = None
    hsi: Any = None  # objectives.HSITask
    obstacles: list[dict] = field(default_factory=list)
    regions: list[list[list[float]]] = field(default_factory=list)
    sources: list[str] = field(default_factory=list)


def build_scene(
    preset: Preset | None, control_path: Path | None, objective_path: Path | None, length: int
) -> Scene:
    from maskcontrol.generation.objectives import WeightedSum, hsi_preset, scene_overlays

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


# ------------------------------------------------------------------------------------------------------------
# Drawing the canvas


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType sizes
        return ImageFont.load_default()


def draw_canvas(
    points: Sequence[CanvasPoint] = (),
    *,
    geometry: CanvasGeometry = CanvasGeometry(),
    mode: str = "keyframes",
    length: int = DEFAULT_LENGTH,
    background_targets: np.ndarray | None = None,
    obstacles: Sequence[dict] = (),
    regions: Sequence[Sequence[Sequence[float]]] = (),
) -> np.ndarray:
    """The floor seen from above (H, W, 3) uint8: 0.5 m grid, axes, the start pose, overlays, the
    background targets (T, 22, 3 or N, 3: faint crosses) and the points (numbered; joined in path mode)."""
    from PIL import Image, ImageDraw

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


# ------------------------------------------------------------------------------------------------------------
# The app


@dataclass
class GenerationResult:
    video: str | None
    top_view: str
    errors: list[list]
    files: list[str]
    status: str
    folder: Path


class MaskControlApp:
    """The web app's state (one loaded pipeline) and handlers; `build()` makes the gr.Blocks."""

    def __init__(
        self,
        pipe,
        *,
        model_label: str = "",
        allow_paper: bool = False,
        examples_dir: Path | None = None,
        work_dir: Path | None = None,
        video: bool = True,
        geometry: CanvasGeometry = CanvasGeometry(),
        max_queue: int = DEFAULT_MAX_QUEUE,
    ):
        self.pipe = pipe
        self.model_label = model_label
        self.allow_paper = allow_paper
        self.presets = discover_presets(examples_dir)
        self.work_dir = (
            Path(work_dir) if work_dir is not None else Path(tempfile.mkdtemp(prefix="maskcontrol-app-"))
        )
        self.work_dir.mkdir(parents=True, exist_ok=True)
        self.video = video
        self.geometry = geometry
        self.max_queue = int(max_queue)
        self._timeline = _timeline_module()
        self._lock = threading.Lock()  # the pipeline runs one request at a time, also outside the queue

    @property
    def schedules(self) -> tuple[str, ...]:
        return WEB_SCHEDULES + (("paper",) if self.allow_paper else ())

    # -------------------------------------------------------------------------------------------- inputs

    def preset(self, label: Any) -> Preset | None:
        if label in (None, "", NO_PRESET):
            return None
        if label not in self.presets:
            raise InputError(f"unknown preset {str(label)[:60]!r}")
        return self.presets[label]

    def _cleanup(self) -> None:
        cutoff = time.time() - KEEP_RESULTS_S
        for folder in self.work_dir.glob("request-*"):
            try:
                if folder.stat().st_mtime < cutoff:
                    shutil.rmtree(folder, ignore_errors=True)
            except OSError:
                pass

    # -------------------------------------------------------------------------------------------- generate

    @_reported_in_one_line
    def generate(
        self,
        text,
        length,
        unit="frames",
        seed=0,
        schedule="fast",
        preset=NO_PRESET,
        control_file=None,
        objective_file=None,
        timeline_file=None,
        points=None,
        mode="keyframes",
        frame_mode="spread evenly",
        progress=None,
    ) -> GenerationResult:
        """Validate everything, generate one motion and write its files; raises gr.Error (one line)."""

        def step(fraction: float, message: str) -> None:
            if progress is not None:
                progress(fraction, desc=message)

        step(0.0, "checking inputs")
        seed = check_seed(seed)
        schedule = check_schedule(schedule, allow_paper=self.allow_paper)
        chosen = self.preset(preset)
        timeline_path = upload_path(timeline_file, (".json",), "timeline")
        if timeline_path is None and chosen is not None and chosen.kind == "timeline":
            timeline_path = Path(chosen.source)
        if timeline_path is not None:  # a timeline spec carries its own prompts and length
            return self._generate_timeline(timeline_path, seed, schedule, step)
        text = check_text(text)
        frames = parse_length(length, unit)
        control_path = upload_path(control_file, (".json", ".npy"), "control")
        objective_path = upload_path(objective_file, (".json",), "objective")
        canvas = points_to_control(parse_points(points), frames, mode=mode, frame_mode=frame_mode)
        scene = build_scene(chosen, control_path, objective_path, frames)
        signal = merge_controls(scene.control, canvas)
        if canvas is not None:
            scene.sources.append(f"canvas ({mode})")
        check_target_count(signal)
        if signal is not None and scene.objective is None and signal.num_targets == 0:
            signal = None

        step(0.1, "generating the motion")
        self._cleanup()
        folder = Path(tempfile.mkdtemp(prefix="request-", dir=self.work_dir))
        started = time.perf_counter()
        with self._lock:
            out = self.pipe(
                [text], [frames], control=signal, objective=scene.objective, schedule=schedule, seed=seed
            )
        seconds = time.perf_counter() - started
        n = out.lengths[0]
        joints, features = out.joints[0, :n], out.features[0, :n]
        report: dict[str, Any] = {
            "text": text,
            "length": n,
            "seconds_of_motion": n / sk.FPS,
            "seed": seed,
            "schedule": schedule,
            "model": self.model_label,
            "preset": chosen.label if chosen else None,
            "sources": scene.sources,
            "control_branch": getattr(self.pipe, "control_branch", None) is not None,
            "seconds_to_generate": round(seconds, 3),
        }
        report.update(_objective_report(scene, joints))
        step(0.6, "rendering the video and the top view")
        written = self._write(folder, joints, features, report, signal, scene, text)
        if signal is not None:
            control_json = folder / "control.json"
            control_json.write_text(json.dumps({"text": text, **control_to_spec(signal)}, indent=1) + "\n")
            written.append(control_json)
        final = json.loads((folder / "report.json").read_text())
        step(1.0, "done")
        return self._result(folder, written, final)

    def _write(self, folder, joints, features, report, signal, scene, title):
        from maskcontrol.apps.folders import write_motion_folder

        return write_motion_folder(
            folder,
            joints,
            features,
            report=report,
            signal=signal,
            obstacles=scene.obstacles or None,
            regions=scene.regions or None,
            title=title[:80],
            video=self.video,
        )

    def _result(self, folder: Path, written: list[Path], report: dict) -> GenerationResult:
        by_name = {p.name: p for p in written}
        downloads = [
            str(by_name[n])
            for n in ("motion.bvh", "joints.npy", "report.json", "control.json", "timeline.json")
            if n in by_name
        ]
        errors = errors_table(report.get("control_error", {}))
        status = [
            f"Generated **{report['length']} frames** ({report['length'] / sk.FPS:.1f} s) in "
            f"{report.get('seconds_to_generate', 0):.1f} s, seed {report.get('seed')}, "
            f"schedule {report.get('schedule')}."
        ]
        if report.get("kind") == "timeline":
            status.append(
                f"Timeline of {len(report['entries'])} entries (the prompt and targets are not used)."
            )
        elif report.get("control_error"):
            e = report["control_error"]
            status.append(
                f"{e['targets']} targets: mean error {e['mean_cm']:.1f} cm, max {e['max_cm']:.1f} cm."
            )
        else:
            status.append("No joint targets.")
        if "objective_loss" in report:
            status.append(f"Objective loss {report['objective_loss']:.4g}.")
        if "hsi_constraint_error" in report:
            status.append(f"HSI constraint error {report['hsi_constraint_error']:.4g} m.")
        video = str(by_name["motion.mp4"]) if "motion.mp4" in by_name else None
        return GenerationResult(
            video, str(by_name["top_view.png"]), errors, downloads, " ".join(status), folder
        )

    def _generate_timeline(self, path: Path, seed: int, schedule: str, step) -> GenerationResult:
        spec = check_timeline(path)
        step(0.1, "generating the timeline")
        self._cleanup()
        folder = Path(tempfile.mkdtemp(prefix="request-", dir=self.work_dir))
        started = time.perf_counter()
        with self._lock:
            result = self._timeline.generate_timeline(self.pipe, spec, seed=seed, schedule=schedule)
        seconds = time.perf_counter() - started
        report = {
            "kind": "timeline",
            "timeline": path.name,
            "length": spec.length,
            "seed": seed,
            "schedule": schedule,
            "model": self.model_label,
            "seconds_to_generate": round(seconds, 3),
            "entries": [
                {"text": e.text, "part": e.part, "start": e.start / sk.FPS, "end": e.end / sk.FPS}
                for e in spec.entries
            ],
        }
        step(0.6, "rendering the video and the top view")
        title = " | ".join(f"{e.part}: {e.text}" for e in spec.entries)[:80]
        written = self._write(folder, result.joints, result.features, report, None, Scene(), title)
        timeline_json = folder / "timeline.json"
        timeline_json.write_text(json.dumps(result.report(), indent=1, default=str) + "\n")
        written.append(timeline_json)
        final = json.loads((folder / "report.json").read_text())
        step(1.0, "done")
        return self._result(folder, written, final)

    # -------------------------------------------------------------------------------------------- canvas

    def canvas_image(
        self,
        points_value=None,
        mode="keyframes",
        preset=NO_PRESET,
        control_file=None,
        objective_file=None,
        length=DEFAULT_LENGTH,
        unit="frames",
    ) -> np.ndarray:
        """The canvas with the current points and the preset's / uploads' targets and overlays; never fails
        (bad rows or files are left out: they are reported when generating)."""
        frames = safe_length(length, unit)
        try:
            points = parse_points(points_value)
        except InputError:
            points = []
        background, obstacles, regions = None, [], []
        try:
            scene = build_scene(
                self.preset(preset),
                upload_path(control_file, (".json", ".npy"), "control"),
                upload_path(objective_file, (".json",), "objective"),
                frames,
            )
            background = scene.control.as_dense() if scene.control is not None else None
            obstacles, regions = scene.obstacles, scene.regions
        except (InputError, OSError, ValueError):
            pass
        return draw_canvas(
            points,
            geometry=self.geometry,
            mode=mode,
            length=frames,
            background_targets=background,
            obstacles=obstacles,
            regions=regions,
        )

    def add_point(self, points_value, joint, height, length, unit, frame_mode, index) -> list[list]:
        """A click at pixel `index`: a new row for `joint` (frames re-spread when spreading evenly)."""
        points = parse_points(points_value)
        if len(points) >= MAX_POINTS:
            raise InputError(f"at most {MAX_POINTS} points")
        x, z = click_to_point(index, self.geometry)
        try:
            joint_index = sk.joint_id(joint)
        except ValueError:
            raise InputError(f"unknown joint {str(joint)[:30]!r}") from None
        h = DEFAULT_HEIGHTS[sk.JOINT_NAMES[joint_index]] if _blank(height) else _cell_number(height, "height")
        if not HEIGHT_RANGE[0] <= h <= HEIGHT_RANGE[1]:
            raise InputError(f"height must be within {HEIGHT_RANGE[0]:g}..{HEIGHT_RANGE[1]:g} m")
        points.append(CanvasPoint(joint_index, x, z, round(h, 3), None))
        return self.refresh_frames(points_to_rows(points), length, unit, frame_mode)

    @staticmethod
    def refresh_frames(points_value, length, unit, frame_mode) -> list[list]:
        points = parse_points(points_value)
        if frame_mode == "spread evenly":
            points = assign_frames(points, safe_length(length, unit))
        return points_to_rows(points)

    @staticmethod
    def set_heights(points_value, joint, height) -> list[list]:
        points = parse_points(points_value)
        h = _cell_number(height, "height")
        if not HEIGHT_RANGE[0] <= h <= HEIGHT_RANGE[1]:
            raise InputError(f"height must be within {HEIGHT_RANGE[0]:g}..{HEIGHT_RANGE[1]:g} m")
        joint_index = sk.joint_id(joint)
        points = [CanvasPoint(p.joint, p.x, p.z, h, p.frame) if p.joint == joint_index else p for p in points]
        return points_to_rows(points)

    # -------------------------------------------------------------------------------------------- UI

    def build(self):
        import gradio as gr

        def ui_errors(fn):
            def wrapped(*args):
                try:
                    return fn(*args)
                except InputError as error:
                    raise _fail(str(error)) from None

            wrapped.__name__ = fn.__name__
            return wrapped

        on_generate = _as_generate_event(self.generate, gr.Progress())

        def on_click(
            points,
            joint,
            height,
            length,
            unit,
            frame_mode,
            mode,
            preset,
            control_file,
            objective_file,
            evt: gr.SelectData,
        ):
            rows = ui_errors(self.add_point)(points, joint, height, length, unit, frame_mode, evt.index)
            return rows, self.canvas_image(rows, mode, preset, control_file, objective_file, length, unit)

        def on_undo(points, length, unit, frame_mode, *canvas_args):
            rows = table_rows(points)[:-1]
            rows = self.refresh_frames(rows, length, unit, frame_mode) if _safe_rows(rows) else rows
            return rows, self.canvas_image(rows, *canvas_args, length, unit)

        def on_clear(*canvas_args):
            return [], self.canvas_image([], *canvas_args)

        def on_frames(points, length, unit, frame_mode, *canvas_args):
            rows = ui_errors(self.refresh_frames)(points, length, unit, frame_mode)
            return rows, self.canvas_image(rows, *canvas_args, length, unit)

        def on_heights(points, joint, height, *canvas_args):
            rows = ui_errors(self.set_heights)(points, joint, height)
            return rows, self.canvas_image(rows, *canvas_args)

        def on_preset(label, points, mode, control_file, objective_file, length, unit):
            chosen = self.presets.get(label)
            text = gr.update() if chosen is None or not chosen.text else chosen.text
            new_length, new_unit = (
                (length, unit)
                if chosen is None or chosen.length is None
                else (max(MIN_FRAMES, min(MAX_FRAMES, chosen.length)), "frames")
            )
            image = self.canvas_image(points, mode, label, control_file, objective_file, new_length, new_unit)
            return text, new_length, new_unit, image

        def on_unit(length, unit):
            try:
                number = _cell_number(length, "length")
            except InputError:
                return gr.update()
            return round(number / sk.FPS, 2) if unit == "seconds" else int(round(number * sk.FPS))

        schedules_help = "fast: a little logits optimisation (default); none: the control branch only" + (
            "; paper: the authors' ~1,600 optimisation steps (slow)" if self.allow_paper else ""
        )
        with gr.Blocks(title="MaskControl", delete_cache=(1800, KEEP_RESULTS_S)) as demo:
            gr.Markdown(
                "## MaskControl: text-to-motion with joint control\n"
                "Describe a motion, optionally add joint targets on the floor plan (click to add points), "
                "pick a preset or upload a control / objective file, then **Generate**."
                + (f"  Model: `{self.model_label}`." if self.model_label else "")
            )
            with gr.Row():
                with gr.Column(scale=1, min_width=320):
                    text = gr.Textbox(
                        label="Prompt",
                        value="a person walks forward",
                        max_length=MAX_TEXT_CHARS,
                        lines=2,
                        elem_id="prompt",
                    )
                    with gr.Row():
                        length = gr.Number(
                            label=f"Length ({MIN_FRAMES}..{MAX_FRAMES} frames)",
                            value=DEFAULT_LENGTH,
                            elem_id="length",
                        )
                        unit = gr.Radio(list(UNITS), value="frames", label="Unit", elem_id="unit")
                    with gr.Row():
                        seed = gr.Number(label="Seed", value=0, precision=0, elem_id="seed")
                        schedule = gr.Radio(
                            list(self.schedules),
                            value="fast",
                            label="Optimisation",
                            info=schedules_help,
                            elem_id="schedule",
                        )
                    preset = gr.Dropdown(
                        list(self.presets),
                        value=NO_PRESET,
                        label="Preset",
                        info="HSI objectives and the files in examples/",
                        elem_id="preset",
                    )
                    with gr.Accordion(
                        "Upload a control, objective" + (" or timeline" if self._timeline else ""), open=False
                    ):
                        control_file = gr.File(
                            label="Control (.json or .npy)",
                            file_types=[".json", ".npy"],
                            type="filepath",
                            elem_id="control-file",
                        )
                        objective_file = gr.File(
                            label="Objective (.json; no Python objectives)",
                            file_types=[".json"],
                            type="filepath",
                            elem_id="objective-file",
                        )
                        timeline_file = gr.File(
                            label="Timeline spec (.json)",
                            file_types=[".json"],
                            type="filepath",
                            visible=self._timeline is not None,
                            elem_id="timeline-file",
                        )
                    generate = gr.Button("Generate", variant="primary", elem_id="generate")
                    status = gr.Markdown("", elem_id="status")
                with gr.Column(scale=1, min_width=420):
                    with gr.Row():
                        joint = gr.Dropdown(
                            list(sk.JOINT_NAMES), value="pelvis", label="Joint", elem_id="joint"
                        )
                        height = gr.Number(
                            label="Height (m) of new points",
                            value=DEFAULT_HEIGHTS["pelvis"],
                            elem_id="height",
                        )
                    with gr.Row():
                        mode = gr.Radio(
                            list(MODES),
                            value="keyframes",
                            label="Canvas",
                            info="keyframes: one target per click; path: clicks joined into a path "
                            "over all frames",
                            elem_id="mode",
                        )
                        frame_mode = gr.Radio(
                            list(FRAME_MODES), value="spread evenly", label="Frames", elem_id="frame-mode"
                        )
                    gr.Markdown(
                        "**Floor plan** (seen from above, the body starts at the origin facing up the "
                        "page): click to add a target for the chosen joint at that spot."
                    )
                    canvas = gr.Image(
                        value=self.canvas_image(),
                        label="Floor plan",
                        show_label=False,
                        interactive=False,
                        type="numpy",
                        format="png",
                        buttons=[],
                        elem_id="canvas",
                        height=self.geometry.size,
                        width=self.geometry.size,
                    )
                    with gr.Row():
                        undo = gr.Button("Undo last point", size="sm", elem_id="undo")
                        clear = gr.Button("Clear points", size="sm", elem_id="clear")
                        heights = gr.Button(
                            "Apply height to all points of the joint", size="sm", elem_id="apply-height"
                        )
                    points = gr.Dataframe(
                        value=[],
                        headers=COLUMNS,
                        type="array",
                        interactive=True,
                        column_count=len(COLUMNS),
                        label="Points (editable)",
                        datatype=["str", "number", "number", "number", "number"],
                        elem_id="points",
                    )
            with gr.Row():
                video = gr.Video(label="Animation", interactive=False, elem_id="video")
                top_view = gr.Image(
                    label="Top view with targets", interactive=False, type="filepath", elem_id="top-view"
                )
            with gr.Row():
                errors = gr.Dataframe(
                    headers=ERROR_COLUMNS,
                    value=[],
                    label="Per-joint control errors",
                    interactive=False,
                    elem_id="errors",
                )
                files = gr.File(
                    label="Downloads", file_count="multiple", interactive=False, elem_id="downloads"
                )

            canvas_inputs = [mode, preset, control_file, objective_file]
            # Canvas and points events run one at a time, in order, in their own queue lane (not behind a
            # generation): concurrent, unqueued events raced, e.g. a length change that re-spreads the (still
            # empty) points answered after the first click and wiped its point (seen in the browser test).
            light = dict(queue=True, concurrency_id="canvas", concurrency_limit=1, show_progress="hidden")
            canvas.select(
                on_click,
                [points, joint, height, length, unit, frame_mode, *canvas_inputs],
                [points, canvas],
                **light,
            )
            undo.click(on_undo, [points, length, unit, frame_mode, *canvas_inputs], [points, canvas], **light)
            clear.click(on_clear, [*canvas_inputs, length, unit], [points, canvas], **light)
            heights.click(
                on_heights, [points, joint, height, *canvas_inputs, length, unit], [points, canvas], **light
            )
            for trigger in (length.submit, length.blur, frame_mode.input):
                trigger(
                    on_frames, [points, length, unit, frame_mode, *canvas_inputs], [points, canvas], **light
                )
            unit.input(on_unit, [length, unit], [length], **light).then(
                on_frames, [points, length, unit, frame_mode, *canvas_inputs], [points, canvas], **light
            )
            points.input(
                lambda p, *a: self.canvas_image(p, *a),
                [points, *canvas_inputs, length, unit],
                [canvas],
                **light,
            )
            for trigger in (mode.input, control_file.change, objective_file.change):
                trigger(
                    lambda p, *a: self.canvas_image(p, *a),
                    [points, *canvas_inputs, length, unit],
                    [canvas],
                    **light,
                )
            preset.input(
                on_preset,
                [preset, points, mode, control_file, objective_file, length, unit],
                [text, length, unit, canvas],
                **light,
            ).then(on_frames, [points, length, unit, frame_mode, *canvas_inputs], [points, canvas], **light)
            joint.input(lambda j: DEFAULT_HEIGHTS.get(j, 0.9), [joint], [height], **light)
            generate.click(
                on_generate,
                [  # in generate()'s parameter order
                    text,
                    length,
                    unit,
                    seed,
                    schedule,
                    preset,
                    control_file,
                    objective_file,
                    timeline_file,
                    points,
                    mode,
                    frame_mode,
                ],
                [video, top_view, errors, files, status],
                api_name="generate",
                concurrency_id="generate",
            )
        demo.queue(default_concurrency_limit=1, max_size=self.max_queue)
        return demo


def _safe_rows(rows) -> bool:
    try:
        parse_points(rows)
    except InputError:
        return False
    return True


def _objective_report(scene: Scene, joints: np.ndarray) -> dict:
    """Objective loss and, for an HSI preset, its constraint measure on the generated joints."""
    if scene.objective is None:
        return {}
    import torch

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


def _timeline_module():
    """`maskcontrol.generation.timeline` when it exists and has `generate_timeline` (it is optional here)."""
    try:
        from maskcontrol.generation import timeline
    except ImportError:
        return None
    return timeline if callable(getattr(timeline, "generate_timeline", None)) else None


def create_app(
    model_dir: str | Path | None = None,
    *,
    allow_paper: bool = False,
    examples_dir: str | Path | None = None,
    max_queue: int = DEFAULT_MAX_QUEUE,
    video: bool = True,
    work_dir: str | Path | None = None,
) -> MaskControlApp:
    """Load the model (the bundled one by default) and set up the app (not yet built or served)."""
    from maskcontrol.generation.pipeline import MaskControlPipeline

    if isinstance(max_queue, bool) or not isinstance(max_queue, int) or not 1 <= max_queue <= 1000:
        raise InputError("max-queue must be an integer in 1..1000")
    pipe = MaskControlPipeline.from_pretrained(model_dir)
    examples = Path(examples_dir) if examples_dir is not None else default_examples_dir()
    return MaskControlApp(
        pipe,
        model_label=str(model_dir) if model_dir else "bundled",
        allow_paper=allow_paper,
        examples_dir=examples,
        max_queue=max_queue,
        video=video,
        work_dir=Path(work_dir) if work_dir else None,
    )


def launch_app(
    model_dir: str | Path | None = None,
    *,
    host: str = "127.0.0.1",
    port: int = 7860,
    max_queue: int = DEFAULT_MAX_QUEUE,
    allow_paper: bool = False,
    examples_dir: str | Path | None = None,
    block: bool = True,
):
    """Build and serve the app; returns the gr.Blocks (blocking until interrupted when `block`)."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise InputError("port must be an integer in 0..65535")
    app = create_app(model_dir, allow_paper=allow_paper, examples_dir=examples_dir, max_queue=max_queue)
    demo = app.build()
    demo.launch(
        server_name=host,
        server_port=port,
        share=False,
        inbrowser=False,
        ssr_mode=False,
        max_file_size=MAX_UPLOAD_BYTES,
        allowed_paths=[str(app.work_dir)],
        show_error=False,
        prevent_thread_lock=not block,
        quiet=False,
        footer_links=["api"],
        run_history=False,
        mcp_server=False,
    )
    return demo
