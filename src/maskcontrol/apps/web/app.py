"""The web app's state and handlers, without the layout: `MaskControlApp` holds one loaded pipeline, the
presets and the results folder, generates a motion (or a timeline) per request into its own folder, and
answers the canvas events (a click adds a point, frames re-spread, heights set, the picture redrawn).

Requests run one at a time (a lock around the pipeline, also outside Gradio's queue); request folders older
than KEEP_RESULTS_S are deleted when a new request starts.
"""

import json
import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from maskcontrol.apps.folders import write_motion_folder
from maskcontrol.apps.web.canvas import DEFAULT_GEOMETRY, CanvasGeometry, click_to_point, draw_canvas
from maskcontrol.apps.web.limits import (
    DEFAULT_LENGTH,
    DEFAULT_MAX_QUEUE,
    KEEP_RESULTS_S,
    MAX_POINTS,
    allowed_schedules,
    check_height,
    check_schedule,
    check_seed,
    check_target_count,
    check_text,
    check_timeline,
    is_blank,
    parse_length,
    safe_length,
    upload_path,
)
from maskcontrol.apps.web.points import (
    DEFAULT_HEIGHTS,
    CanvasPoint,
    assign_frames,
    parse_points,
    points_to_control,
    points_to_rows,
)
from maskcontrol.apps.web.presets import NO_PRESET, Preset, discover_presets
from maskcontrol.apps.web.reporting import reported_in_one_line
from maskcontrol.apps.web.results import GenerationResult, generation_result
from maskcontrol.apps.web.scene import Scene, build_scene, merge_controls, objective_report
from maskcontrol.errors import InputError
from maskcontrol.files import read_json
from maskcontrol.generation.control import control_to_spec
from maskcontrol.generation.timeline import generate_timeline
from maskcontrol.motion import skeleton as sk


class MaskControlApp:
    """The web app's state (one loaded pipeline) and handlers; `ui.build_app(app)` makes the gr.Blocks."""

    def __init__(
        self,
        pipe,
        *,
        model_label: str = "",
        allow_paper: bool = False,
        examples_dir: Path | None = None,
        work_dir: Path | None = None,
        video: bool = True,
        geometry: CanvasGeometry = DEFAULT_GEOMETRY,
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
        self._lock = threading.Lock()  # the pipeline runs one request at a time, also outside the queue

    @property
    def schedules(self) -> tuple[str, ...]:
        return allowed_schedules(allow_paper=self.allow_paper)

    # -------------------------------------------------------------------------------------------- inputs

    def preset(self, label: Any) -> Preset | None:
        if label in (None, "", NO_PRESET):
            return None
        if label not in self.presets:
            raise InputError(f"unknown preset {str(label)[:60]!r}")
        return self.presets[label]

    # -------------------------------------------------------------------------------------------- generate

    @reported_in_one_line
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
        folder = self._request_folder()
        out, seconds = self._run(
            lambda: self.pipe(
                [text], [frames], control=signal, objective=scene.objective, schedule=schedule, seed=seed
            )
        )
        n = out.lengths[0]
        sample = out.sample(0)
        joints = sample.joints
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
        report.update(objective_report(scene, joints))
        step(0.6, "rendering the video and the top view")
        written = self._write(folder, sample, report, signal, scene, text)
        if signal is not None:
            control_json = folder / "control.json"
            control_json.write_text(json.dumps({"text": text, **control_to_spec(signal)}, indent=1) + "\n")
            written.append(control_json)
        return self._finish(folder, written, step)

    def _generate_timeline(self, path: Path, seed: int, schedule: str, step) -> GenerationResult:
        spec = check_timeline(path)
        step(0.1, "generating the timeline")
        folder = self._request_folder()
        result, seconds = self._run(lambda: generate_timeline(self.pipe, spec, seed=seed, schedule=schedule))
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
        written = self._write(folder, result.sample(title), report, None, Scene(), title)
        timeline_json = folder / "timeline.json"
        timeline_json.write_text(json.dumps(result.report(), indent=1, default=str) + "\n")
        written.append(timeline_json)
        return self._finish(folder, written, step)

    def _request_folder(self) -> Path:
        """A new folder for one request's files, after deleting the folders older than KEEP_RESULTS_S."""
        cutoff = time.time() - KEEP_RESULTS_S
        for folder in self.work_dir.glob("request-*"):
            try:
                if folder.stat().st_mtime < cutoff:
                    shutil.rmtree(folder, ignore_errors=True)
            except OSError:
                pass
        return Path(tempfile.mkdtemp(prefix="request-", dir=self.work_dir))

    def _run(self, work: Callable[[], Any]) -> tuple[Any, float]:
        """`work()` (a pipeline call) under the lock, and the seconds it took (waiting included)."""
        started = time.perf_counter()
        with self._lock:
            out = work()
        return out, time.perf_counter() - started

    def _write(self, folder, sample, report, signal, scene, title):
        return write_motion_folder(
            folder,
            sample,
            report=report,
            signal=signal,
            obstacles=scene.obstacles or None,
            regions=scene.regions or None,
            title=title[:80],
            video=self.video,
        )

    @staticmethod
    def _finish(folder: Path, written: list[Path], step) -> GenerationResult:
        final = read_json(folder / "report.json", "report")
        step(1.0, "done")
        return generation_result(folder, written, final)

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
        h = DEFAULT_HEIGHTS[sk.JOINT_NAMES[joint_index]] if is_blank(height) else check_height(height)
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
        h = check_height(height)
        joint_index = sk.joint_id(joint)
        points = [CanvasPoint(p.joint, p.x, p.z, h, p.frame) if p.joint == joint_index else p for p in points]
        return points_to_rows(points)
