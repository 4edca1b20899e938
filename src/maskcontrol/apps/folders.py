"""Output folders of the command line and the web app: a generated motion's files (joints.npy, features.npy,
motion.bvh, motion.mp4, top_view.png and report.json with the prompt, settings, timings and per-joint control
errors), and the generate / timeline / edit commands that validate everything, generate and write them."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from maskcontrol.errors import InputError
from maskcontrol.files import atomic_write, save_npy
from maskcontrol.generation.control import ControlSignal, load_control, validate_length
from maskcontrol.generation.objectives import load_objective_for_cli
from maskcontrol.generation.pipeline import MaskControlPipeline, validate_texts
from maskcontrol.generation.schedule import schedule_from_name
from maskcontrol.generation.timeline import (
    edit_motion,
    generate_timeline,
    load_timeline,
    parse_part,
    validate_edit_motion,
    validate_prompt,
    validate_span,
)
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.bvh import write_bvh
from maskcontrol.motion.io import load_motion
from maskcontrol.motion.render import plot_top_view, render_animation


def control_report(joints: np.ndarray, signal: ControlSignal | None) -> dict:
    """Per-joint errors of a motion (T, 22, 3) against its control targets: mean/max (cm), share over 50/20 cm."""
    if signal is None or signal.num_targets == 0:
        return {}
    length = min(len(joints), signal.length)
    mask = signal.mask[:length]
    distance = np.linalg.norm(joints[:length] - signal.targets[:length], axis=-1)  # (T, 22)
    per_joint = {}
    for joint in signal.controlled_joints():
        d = distance[mask[:, joint], joint]
        if len(d) == 0:
            continue
        per_joint[sk.JOINT_NAMES[joint]] = {
            "targets": int(len(d)),
            "mean_cm": round(float(d.mean() * 100), 3),
            "max_cm": round(float(d.max() * 100), 3),
            "over_50cm": round(float((d > 0.5).mean()), 4),
            "over_20cm": round(float((d > 0.2).mean()), 4),
        }
    all_d = distance[mask]
    return {
        "targets": int(mask.sum()),
        "mean_cm": round(float(all_d.mean() * 100), 3),
        "max_cm": round(float(all_d.max() * 100), 3),
        "over_50cm": round(float((all_d > 0.5).mean()), 4),
        "per_joint": per_joint,
    }


def check_out_dir(out_dir: str | Path) -> Path:
    """InputError unless `out_dir` is a folder or can become one (checked before anything is generated)."""
    out_dir = Path(out_dir)
    for folder in (out_dir, *out_dir.parents):
        if folder.exists():
            if not folder.is_dir():
                raise InputError(f"output folder {out_dir}: {folder} exists and is not a folder")
            if not os.access(folder, os.W_OK | os.X_OK):
                raise InputError(f"output folder {out_dir}: {folder} is not writable")
            break
    return out_dir


def write_motion_folder(
    out_dir: Path,
    joints: np.ndarray,
    features: np.ndarray,
    *,
    report: dict,
    signal: ControlSignal | None = None,
    obstacles: list[dict] | None = None,
    regions: list[list[list[float]]] | None = None,
    title: str | None = None,
    video: bool = True,
    prefix: str = "",
) -> list[Path]:
    """Write one motion's files into out_dir and return their paths (the report last)."""
    check_out_dir(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    targets = signal.as_dense(len(joints)) if signal is not None else None
    written = []
    path = out_dir / f"{prefix}joints.npy"
    save_npy(path, joints.astype(np.float32))
    written.append(path)
    path = out_dir / f"{prefix}features.npy"
    save_npy(path, features.astype(np.float32))
    written.append(path)
    path = out_dir / f"{prefix}motion.bvh"
    write_bvh(path, joints)
    written.append(path)
    if video:
        path = out_dir / f"{prefix}motion.mp4"
        render_animation(joints, path, title=title, targets=targets, obstacles=obstacles, regions=regions)
        written.append(path)
    path = out_dir / f"{prefix}top_view.png"
    plot_top_view(joints, path, targets=targets, obstacles=obstacles, regions=regions, title=title)
    written.append(path)
    report = {**report, "control_error": control_report(joints, signal)}
    path = out_dir / f"{prefix}report.json"
    atomic_write(path, json.dumps(report, indent=2) + "\n")
    written.append(path)
    return written


def generate_to_folder(
    text: str,
    out_dir: Path,
    *,
    length: int | None = None,
    control: str | Path | None = None,
    objective: str | None = None,
    model_dir: str | Path | None = None,
    schedule: str = "fast",
    use_control_branch: bool = True,
    num_samples: int = 1,
    seed: int = 0,
    video: bool = True,
    device: str = "cpu",
) -> list[Path]:
    """Generate `num_samples` motions for one prompt (optionally controlled) and write their files.

    Everything is validated before anything is generated or written, so bad input leaves no files behind.
    """
    validate_texts([text])
    check_out_dir(out_dir)
    if isinstance(num_samples, bool) or not 1 <= int(num_samples) <= 64:
        raise InputError("num-samples must be between 1 and 64")
    signal = load_control(control, length=length) if control is not None else None
    if length is None:
        length = signal.length if signal is not None else 120
    length = validate_length(length)
    objective_fn, obstacles, regions = None, None, None
    if objective is not None:
        objective_fn, obstacles, regions = load_objective_for_cli(objective, length)
    pipe = MaskControlPipeline.from_pretrained(model_dir, device=device)
    started = time.perf_counter()
    out = pipe([text] * num_samples, [length] * num_samples, control=signal, objective=objective_fn,
               schedule=schedule, use_control_branch=use_control_branch, seed=seed)
    seconds = time.perf_counter() - started
    written = []
    for i in range(num_samples):
        n = out.lengths[i]
        report = {
            "text": text, "length": n, "seed": seed, "sample": i, "schedule": schedule,
            "control_branch": use_control_branch and pipe.control_branch is not None,
            "model": str(model_dir or "bundled"), "seconds_for_batch": round(seconds, 3),
            "control": str(control) if control else None, "objective": objective,
        }
        prefix = f"sample{i}_" if num_samples > 1 else ""
        written += write_motion_folder(
            Path(out_dir), out.joints[i, :n], out.features[i, :n], report=report, signal=signal,
            obstacles=obstacles, regions=regions, title=text, video=video, prefix=prefix,
        )
    return written


def timeline_to_folder(
    spec_path: str | Path,
    out_dir: Path,
    *,
    model_dir: str | Path | None = None,
    seed: int = 0,
    schedule: str = "fast",
    video: bool = True,
    device: str = "cpu",
) -> list[Path]:
    """Validate, generate and write a timeline: the motion files plus timeline.json. Everything is checked
    before anything is generated or written."""
    spec = load_timeline(spec_path)
    schedule_from_name(schedule)
    pipe = MaskControlPipeline.from_pretrained(model_dir, device=device)
    result = generate_timeline(pipe, spec, seed=seed, schedule=schedule)
    report = {
        "kind": "timeline",
        "spec": str(spec_path),
        "length": spec.length,
        "seed": seed,
        "schedule": schedule,
        "model": str(model_dir or "bundled"),
        "seconds": round(result.seconds, 3),
        "entries": [
            {"text": e.text, "part": e.part, "start": e.start / sk.FPS, "end": e.end / sk.FPS}
            for e in spec.entries
        ],
    }
    title = " | ".join(f"{e.part}: {e.text}" for e in spec.entries)[:120]
    out_dir = Path(out_dir)
    written = write_motion_folder(
        out_dir, result.joints, result.features, report=report, title=title, video=video
    )
    path = out_dir / "timeline.json"
    atomic_write(path, json.dumps(result.report(), indent=2) + "\n")
    return written + [path]


def edit_to_folder(
    motion_path: str | Path,
    part: str,
    text: str,
    out_dir: Path,
    *,
    span: tuple[float, float] | None = None,
    model_dir: str | Path | None = None,
    seed: int = 0,
    schedule: str = "fast",
    video: bool = True,
    device: str = "cpu",
) -> list[Path]:
    """Validate, edit and write: the motion files (report.json holds the edit report)."""
    text = validate_prompt(text, "the edit text")
    parse_part(part)
    motion = load_motion(motion_path)
    joints = validate_edit_motion(motion.joints)
    validate_span(span, len(joints))
    schedule_from_name(schedule)
    pipe = MaskControlPipeline.from_pretrained(model_dir, device=device)
    result = edit_motion(pipe, joints, part, text, span=span, seed=seed, schedule=schedule)
    report = {
        "kind": "edit",
        "input": str(motion_path),
        "model": str(model_dir or "bundled"),
        **result.report,
    }
    return write_motion_folder(
        Path(out_dir),
        result.joints,
        result.features,
        report=report,
        title=f"edit {result.report['part']}: {text}"[:120],
        video=video,
    )
