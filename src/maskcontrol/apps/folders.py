"""Output folders of the command line and the web app, and the generate / timeline / edit commands that
validate everything, generate and write them.

A folder holds one motion, every file the same motion:
  joints.npy    (T, 22, 3) metres, Y up: forward kinematics of motion.bvh (the rig's motion when it was
                solved)
  features.npy  the HumanML3D features of those joints (dataset placement: start at the origin facing +Z)
  motion.bvh    the rig, one rotation per joint (or an IK fit of the joints without the rig solve)
  motion.npz    fps, joint names, parents, rest offsets, root translation, local rotations (quaternions),
                global positions, foot contacts, the prompt and the targets (with the rig solve)
  motion.mp4, top_view.png, report.json (settings, timings, control errors of the files and before the rig
                solve, targets the rig could not meet, objective values before and after optimisation)
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maskcontrol.errors import InputError
from maskcontrol.files import atomic_write, save_npy
from maskcontrol.generation.control import ControlSignal, load_control
from maskcontrol.generation.objectives import Objective, load_objective_for_cli, objective_values
from maskcontrol.generation.pipeline import MaskControlPipeline, MotionSample, validate_texts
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
from maskcontrol.motion.bvh import UNIT_SCALE, Units, format_bvh, resample_joints
from maskcontrol.motion.features import joints_to_features
from maskcontrol.motion.gltf import write_rig_glb
from maskcontrol.motion.io import load_motion
from maskcontrol.motion.quality import bone_length_deviation
from maskcontrol.motion.render import plot_top_view, render_animation
from maskcontrol.motion.rig import Rig, load_rig, rig_bvh_text, write_rig_npz

UNMET_TARGET_CM = 2.0  # report.json lists the targets the files miss by more than this
MAX_LISTED_TARGETS = 50  # ... at most this many of them


@dataclass(frozen=True)
class BvhOptions:
    """How motion.bvh is written: frame rate (resampled), length unit and rotation order."""

    fps: float = float(sk.FPS)
    units: Units = "m"
    rotation_order: str = "ZYX"

    def __post_init__(self) -> None:
        if isinstance(self.fps, bool) or not isinstance(self.fps, int | float) or not 1 <= self.fps <= 1000:
            raise InputError(f"the BVH frame rate must be between 1 and 1000 fps, got {self.fps!r}")
        if self.units not in UNIT_SCALE:
            raise InputError(f"BVH units must be one of {', '.join(UNIT_SCALE)}, got {self.units!r}")


def control_report(joints: np.ndarray, signal: ControlSignal | None) -> dict:
    """Per-joint errors of a motion (T, 22, 3) against its control targets: mean/max (cm), share over
    50/20 cm."""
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


def motion_report(
    joints: np.ndarray,
    sample: MotionSample,
    signal: ControlSignal | None,
    objective: Objective | None,
    before: np.ndarray | None = None,
) -> dict:
    """The report entries of the motion a user gets, `joints` (T, 22, 3) (the files' motion) of `sample`:
    frames, whether the rig solve ran, bone-length deviation, control errors (and before the rig solve),
    unmet targets, objective values (and, given the motion `before` optimisation, before)."""
    report: dict = {
        "frames": len(joints),
        "rig_solve": sample.rig_motion is not None,
        "bone_length_deviation_m": round(bone_length_deviation(joints[None]), 6),
        "control_error": control_report(joints, signal),
    }
    if signal is not None:
        report["unmet_targets"] = unmet_targets(joints, signal)
        if sample.rig_motion is not None:
            report["control_error_before_rig_solve"] = control_report(sample.decoded_joints, signal)
    if objective is not None:
        report["objective"] = {"after": objective_values(objective, joints)}
        if before is not None:
            report["objective"]["before_optimisation"] = objective_values(objective, before)
    return report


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


def unmet_targets(joints: np.ndarray, signal: ControlSignal | None) -> dict:
    """The targets a motion (T, 22, 3) misses by more than UNMET_TARGET_CM, the worst first (at most
    MAX_LISTED_TARGETS of them), and how many there are."""
    if signal is None or signal.num_targets == 0:
        return {"count": 0, "targets": []}
    length = min(len(joints), signal.length)
    distance = np.linalg.norm(joints[:length] - signal.targets[:length], axis=-1) * 100  # (T, 22) cm
    frames, ids = np.nonzero(signal.mask[:length] & (distance > UNMET_TARGET_CM))
    order = np.argsort(-distance[frames, ids])
    listed = [
        {
            "joint": sk.JOINT_NAMES[ids[k]],
            "frame": int(frames[k]),
            "error_cm": round(float(distance[frames[k], ids[k]]), 2),
        }
        for k in order[:MAX_LISTED_TARGETS]
    ]
    return {"count": int(len(frames)), "threshold_cm": UNMET_TARGET_CM, "targets": listed}


def write_motion_folder(
    out_dir: Path,
    sample: MotionSample,
    *,
    report: dict,
    signal: ControlSignal | None = None,
    objective: Objective | None = None,
    before: np.ndarray | None = None,
    obstacles: list[dict] | None = None,
    regions: list[list[list[float]]] | None = None,
    title: str | None = None,
    video: bool = True,
    bvh: BvhOptions | None = None,
    prefix: str = "",
) -> list[Path]:
    """Write one motion's files into out_dir and return their paths (the report last).

    `before`: the motion (T, 22, 3) before Logits Optimization, for the objective's before/after values.
    """
    bvh = bvh or BvhOptions()
    check_out_dir(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rig_motion = sample.rig_motion
    if rig_motion is not None:
        joints = rig_motion.joints()  # (T, 22, 3): exactly what the BVH gives
        features = joints_to_features(joints)[0]  # (T-1, 263)
        bvh_text = rig_bvh_text(rig_motion, fps=bvh.fps, units=bvh.units, rotation_order=bvh.rotation_order)
    else:
        joints, features = np.asarray(sample.joints, dtype=np.float64), sample.features
        resampled = resample_joints(joints, sk.FPS, bvh.fps)
        bvh_text = format_bvh(resampled, bvh.fps, units=bvh.units, rotation_order=bvh.rotation_order)
    targets = signal.as_dense(len(joints)) if signal is not None else None
    written = []

    def path_of(name: str) -> Path:
        written.append(out_dir / f"{prefix}{name}")
        return written[-1]

    save_npy(path_of("joints.npy"), joints.astype(np.float32))
    save_npy(path_of("features.npy"), features.astype(np.float32))
    atomic_write(path_of("motion.bvh"), bvh_text)
    if rig_motion is not None:
        extra = {"text": np.array(sample.text)}
        if targets is not None:
            extra["targets"] = targets.astype(np.float32)  # (T, 22, 3), NaN where free
        write_rig_npz(path_of("motion.npz"), rig_motion, contacts=sample.contacts, extra=extra)
        write_rig_glb(path_of("motion.glb"), rig_motion)
    if video:
        render_animation(
            joints, path_of("motion.mp4"), title=title, targets=targets, obstacles=obstacles, regions=regions
        )
    plot_top_view(
        joints, path_of("top_view.png"), targets=targets, obstacles=obstacles, regions=regions, title=title
    )
    report = {
        **report,
        "skeleton": None if rig_motion is None else list(rig_motion.rig.names),
        "bvh": {"fps": bvh.fps, "units": bvh.units, "rotation_order": bvh.rotation_order},
        **motion_report(joints, sample, signal, objective, before),
    }
    atomic_write(path_of("report.json"), json.dumps(report, indent=2) + "\n")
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
    finish: bool = True,
    skeleton: str | Path | None = None,
    bvh: BvhOptions | None = None,
    device: str = "cpu",
    progress: bool = False,
) -> list[Path]:
    """Generate `num_samples` motions for one prompt (optionally controlled) and write their files.

    Everything is validated before anything is generated or written, so bad input leaves no files behind.
    `finish=False` skips the rig solve (the ablation); `skeleton`: a BVH whose rig the motion is solved on.
    """
    validate_texts([text])
    check_out_dir(out_dir)
    if isinstance(num_samples, bool) or not 1 <= int(num_samples) <= 64:
        raise InputError("num-samples must be between 1 and 64")
    if skeleton is not None and not finish:
        raise InputError("--skeleton needs the rig solve; it cannot be combined with --no-finish")
    rig: Rig | None = load_rig(skeleton) if skeleton is not None else None
    signal = load_control(control, length=length) if control is not None else None
    if length is None:
        length = signal.length if signal is not None else 120
    length = sk.validate_length(length)
    objective_fn, obstacles, regions = None, None, None
    if objective is not None:
        objective_fn, obstacles, regions = load_objective_for_cli(objective, length)
    pipe = MaskControlPipeline.from_pretrained(model_dir, device=device)
    started = time.perf_counter()
    out = pipe(
        [text] * num_samples,
        [length] * num_samples,
        control=signal,
        objective=objective_fn,
        schedule=schedule,
        use_control_branch=use_control_branch,
        finish=finish,
        rig=rig,
        seed=seed,
        progress=progress,
    )
    seconds = time.perf_counter() - started
    before = (
        pipe.decode_codes(out.sampled_codes, out.lengths) * out.scale if objective_fn is not None else None
    )
    written = []
    for i in range(num_samples):
        sample = out.sample(i)
        report = {
            "text": text,
            "length": out.lengths[i],
            "seed": seed,
            "sample": i,
            "schedule": schedule,
            "control_branch": use_control_branch and pipe.control_branch is not None,
            "model": model_label(model_dir),
            "seconds_for_batch": round(seconds, 3),
            "control": str(control) if control else None,
            "objective_spec": objective,
            "skeleton_file": str(skeleton) if skeleton else None,
        }
        prefix = f"sample{i}_" if num_samples > 1 else ""
        written += write_motion_folder(
            Path(out_dir),
            sample,
            report=report,
            signal=signal,
            objective=objective_fn,
            before=None if before is None else before[i, : out.lengths[i]],
            obstacles=obstacles,
            regions=regions,
            title=text,
            video=video,
            bvh=bvh,
            prefix=prefix,
        )
    return written


def model_label(model_dir: str | Path | None) -> str:
    """How a report names the model: "bundled", or the folder given."""
    return "bundled" if model_dir is None else str(model_dir)


def timeline_to_folder(
    spec_path: str | Path,
    out_dir: Path,
    *,
    model_dir: str | Path | None = None,
    seed: int = 0,
    schedule: str = "fast",
    video: bool = True,
    finish: bool = True,
    skeleton: str | Path | None = None,
    bvh: BvhOptions | None = None,
    device: str = "cpu",
    progress: bool = False,
) -> list[Path]:
    """Validate, generate and write a timeline: the motion files plus timeline.json. Everything is checked
    before anything is generated or written."""
    spec = load_timeline(spec_path)
    schedule_from_name(schedule)
    check_out_dir(out_dir)
    if skeleton is not None and not finish:
        raise InputError("--skeleton needs the rig solve; it cannot be combined with --no-finish")
    rig = load_rig(skeleton) if skeleton is not None else None
    pipe = MaskControlPipeline.from_pretrained(model_dir, device=device)
    result = generate_timeline(
        pipe, spec, seed=seed, schedule=schedule, finish=finish, rig=rig, progress=progress
    )
    report = {
        "kind": "timeline",
        "spec": str(spec_path),
        "length": spec.length,
        "seed": seed,
        "schedule": schedule,
        "model": model_label(model_dir),
        "seconds": round(result.seconds, 3),
        "entries": [
            {"text": e.text, "part": e.part, "start": e.start / sk.FPS, "end": e.end / sk.FPS}
            for e in spec.entries
        ],
    }
    title = " | ".join(f"{e.part}: {e.text}" for e in spec.entries)[:120]
    out_dir = Path(out_dir)
    written = write_motion_folder(
        out_dir, result.sample(title), report=report, title=title, video=video, bvh=bvh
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
    finish: bool = True,
    bvh: BvhOptions | None = None,
    device: str = "cpu",
    progress: bool = False,
) -> list[Path]:
    """Validate, edit and write: the motion files (report.json holds the edit report, measured against the
    input file)."""
    text = validate_prompt(text, "the edit text")
    parse_part(part)
    check_out_dir(out_dir)
    motion = load_motion(motion_path)
    joints = validate_edit_motion(motion.joints)
    validate_span(span, len(joints))
    schedule_from_name(schedule)
    pipe = MaskControlPipeline.from_pretrained(model_dir, device=device)
    result = edit_motion(
        pipe, joints, part, text, span=span, seed=seed, schedule=schedule, finish=finish, progress=progress
    )
    report = {"kind": "edit", "input": str(motion_path), "model": model_label(model_dir), **result.report}
    title = f"edit {result.report['part']}: {text}"[:120]
    return write_motion_folder(
        Path(out_dir), result.sample(text), report=report, title=title, video=video, bvh=bvh
    )
