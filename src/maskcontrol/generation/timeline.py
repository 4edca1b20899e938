"""Body-part timeline control, long motions by window chaining, body-part editing (paper §4, A.12, Tab. 3).

Timeline spec (JSON)
    {"length_seconds": 8.0,                       # or "length": 160 (frames); then start/end are frames too
     "base_text": "a person walks forward",       # optional: the prompt of windows no pelvis entry covers
     "entries": [
        {"text": "a person walks forward", "part": "lower_body", "start": 0.0, "end": 8.0},
        {"text": "a person waves with the right hand", "part": "right_arm", "start": 2.0, "end": 5.0},
        {"text": "a person raises both arms", "part": ["left_arm", "right_arm"], "start": 6.0, "end": 8.0}]}
  part: a `skeleton.BODY_PARTS` name, or a list of names (their union). Spans are [start, end), at most
  60 s in all. Entries on disjoint joints may overlap freely in time. Two entries whose joints intersect may
  overlap in time only when one part is strictly inside the other ("lower_body" and "right_leg"): the
  smaller part then refines the larger one over its span. Any other overlap is an InputError.

Algorithm (per window of at most 196 frames; a timeline of up to 196 frames is one window)
  1. Base pass, without body-part control: the text of the largest entry that holds the pelvis and covers
     the whole window (that entry is then done, unless another entry comes before it in the order), else
     `base_text` when given, else the window's pelvis entries' texts (or, without any, all its entries'
     texts) joined in time order ("A, then B"; "A while B" when they overlap), else an idle prompt.
     Later windows also control their overlap (see below) in this pass.
  2. Refinement, entry by entry in the order: entries holding the pelvis first, then larger freed joint sets
     first, then larger parts, then earlier starts. For entry i the window is generated again with entry i's
     text while every (frame, joint) outside "entry i's joints x entry i's span" is controlled to the current
     result (all 22 joints, full weight). Joint positions are global, so an entry frees its part together with
     the joints below it in the kinematic tree (`TimelineConfig.free = "subtree"`): a lower-body entry moves
     the pelvis and so carries the whole body in its span; the arm entries processed after it re-decide the
     arms. (So under a nested pelvis entry, e.g. lower_body inside whole_body, the larger entry's upper body
     does not survive; declare an upper_body entry there to keep one.) The generated window becomes the
     current result (a whole, consistent skeleton). The tail of an entry that runs less than `margin` frames
     past a window's overlap gets no pass of its own there: the overlap and the base pass carry it.
  3. Soft borders: inside each span border that touches controlled frames, the freed joints stay controlled
     with a cosine weight falling from 1 at the border to 0 over `margin` frames (at most a quarter of the
     span), so a part enters and leaves its span from the prior motion without a jump.

Long motions (> 196 frames, up to 1200): windows of equal length L <= 196 (a multiple of 4) advance by
  L - overlap frames. Window k is generated in its own canonical frame (pelvis above the origin facing +Z, as
  the generator places every window): the planar transform (yaw about +Y, x/z translation) is read from the
  stitched result at the window's first frame (`window_frame`), the previous result's overlap frames are
  expressed in that frame and controlled on all joints in every pass of the window, and the generated window
  is mapped back to the world and cross-faded (raised cosine) with the previous result over the overlap.

Editing (`edit_motion`): the given motion is the current result; one refinement pass regenerates `part` from
  text over a span (default: the whole motion) while all other joints, and all frames outside the span, are
  controlled to the input (paper Tab. 3). Here `free = "part"` by default: the kept joints stay where they
  were. Windows with nothing to edit keep the input as it is.

Python:
    result = generate_timeline(pipe, "examples/timeline_walk_wave.json", seed=0)
    result.joints  # (T, 22, 3) metres;  result.entries: per-entry reports;  result.report(): timeline.json
    edited = edit_motion(pipe, joints, "upper_body", "a person waves with both hands", span=(2.0, 4.0))
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from maskcontrol.errors import InputError
from maskcontrol.files import read_json
from maskcontrol.generation.control import ControlSignal
from maskcontrol.generation.pipeline import MotionSample, validate_text
from maskcontrol.generation.rig_solve import solve_rig_motion
from maskcontrol.generation.schedule import OptimizationSchedule, schedule_from_name
from maskcontrol.models.config import Config
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.features import joints_to_features
from maskcontrol.motion.kinematics import facing_forward, retarget_to_canonical
from maskcontrol.motion.rig import Rig, RigMotion, canonical_rig, rig_with_bone_lengths
from maskcontrol.progress import progress_bar

logger = logging.getLogger(__name__)

MAX_TIMELINE_SECONDS = 60.0  # longest timeline / edited motion
MAX_TIMELINE_FRAMES = int(MAX_TIMELINE_SECONDS * sk.FPS)  # 1200
MAX_ENTRIES = 32  # entries per timeline (each costs one generation pass per window it is active in)
MIN_SPAN_FRAMES = sk.UNIT_LENGTH  # 4 frames (0.2 s): the shortest span, one motion token
MAX_SPEC_BYTES = 1024 * 1024  # refuse larger timeline files
IDLE_TEXT = "a person stands still"  # base prompt of a window no entry and no base_text speaks for
FREE_MODES = ("subtree", "part")
_SPEC_FIELDS = {"length_seconds", "length", "entries", "base_text", "description"}
_ENTRY_FIELDS = {"text", "part", "start", "end"}
_SUBJECTS = ("a person ", "the person ", "a man ", "a woman ", "someone ")  # said once in a joined prompt


# ------------------------------------------------------------------------------------------------------ spec


@dataclass(frozen=True)
class TimelineEntry:
    """One prompt on one body part over the frames [start, end)."""

    index: int  # position in the spec's entry list
    text: str
    part: str  # display name: a BODY_PARTS name or names joined by "+"
    joints: tuple[int, ...]  # sorted joint ids of the part
    start: int  # first frame
    end: int  # one past the last frame

    def seconds(self) -> tuple[float, float]:
        return self.start / sk.FPS, self.end / sk.FPS


@dataclass(frozen=True)
class TimelineSpec:
    length: int  # frames
    entries: tuple[TimelineEntry, ...]
    base_text: str | None = None

    def to_dict(self) -> dict:
        return {
            "length": self.length,
            "length_seconds": self.length / sk.FPS,
            "base_text": self.base_text,
            "entries": [
                {
                    "text": e.text,
                    "part": e.part,
                    "start_frame": e.start,
                    "end_frame": e.end,
                    "start": e.start / sk.FPS,
                    "end": e.end / sk.FPS,
                }
                for e in self.entries
            ],
        }


def _short(value) -> str:
    return " ".join(repr(value).split())[:60]


def _finite_number(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{what} must be a number, got {_short(value)}")
    try:
        number = float(value)
    except OverflowError:  # an integer beyond the float range
        raise InputError(f"{what} must be a finite number, got a number too large") from None
    if not math.isfinite(number):
        raise InputError(f"{what} must be a finite number, got {_short(value)}")
    return number


def validate_prompt(value, what: str) -> str:
    """A prompt of an entry or an edit, whitespace folded, checked as the pipeline checks prompts."""
    return validate_text(" ".join(value.split()) if isinstance(value, str) else value, what)


def parse_part(value, what: str = "part") -> tuple[str, tuple[int, ...]]:
    """A body part (a BODY_PARTS name, names joined by '+' or ',', or a list of names) -> (label, joints)."""
    if isinstance(value, str):
        names = [n for n in value.replace(",", "+").split("+")]
    elif isinstance(value, list | tuple) and value:
        names = list(value)
    else:
        raise InputError(f"{what} must be a body part name or a non-empty list of names, got {_short(value)}")
    keys, joints = [], set()
    for name in names:
        if not isinstance(name, str):
            raise InputError(f"{what} must name body parts, got {_short(name)}")
        key = name.strip().lower().replace("-", "_").replace(" ", "_")
        if key not in sk.BODY_PARTS:
            raise InputError(
                f"unknown body part {_short(name)} in {what}; known parts: {', '.join(sk.BODY_PARTS)}"
            )
        if key not in keys:
            keys.append(key)
            joints.update(sk.BODY_PARTS[key])
    return "+".join(keys), tuple(sorted(joints))


def _to_frames(value: float, unit: str) -> int:
    return round(value * sk.FPS) if unit == "s" else int(value)


def parse_timeline(spec: dict) -> TimelineSpec:
    """Validate a parsed JSON timeline spec (see the module docstring); raises a one-line InputError."""
    if not isinstance(spec, dict):
        raise InputError(
            "a timeline spec must be a JSON object with 'length_seconds' (or 'length') and 'entries'"
        )
    unknown = set(spec) - _SPEC_FIELDS
    if unknown:
        raise InputError(f"unknown timeline field(s): {', '.join(sorted(map(_short, unknown)))}"[:200])
    if ("length_seconds" in spec) == ("length" in spec):
        raise InputError("a timeline needs exactly one of 'length_seconds' (seconds) or 'length' (frames)")
    if "length_seconds" in spec:
        unit = "s"
        seconds = _finite_number(spec["length_seconds"], "length_seconds")
        length = round(
            min(max(seconds, -1.0), 2 * MAX_TIMELINE_SECONDS) * sk.FPS
        )  # huge seconds: no OverflowError
        if not sk.MIN_FRAMES <= length <= MAX_TIMELINE_FRAMES:
            raise InputError(
                f"length_seconds {seconds:g} is outside {sk.MIN_FRAMES / sk.FPS:g}.."
                f"{MAX_TIMELINE_SECONDS:g} s"
            )
        limit = seconds
    else:
        unit = "frames"
        value = spec["length"]
        if not (isinstance(value, int) and not isinstance(value, bool)):
            _finite_number(value, "length")
            if not float(value).is_integer():
                raise InputError(f"length must be an integer number of frames, got {_short(value)}")
        length = int(value)
        if not sk.MIN_FRAMES <= length <= MAX_TIMELINE_FRAMES:
            raise InputError(
                f"length {_short(length)} is outside {sk.MIN_FRAMES}..{MAX_TIMELINE_FRAMES} frames"
            )
        limit = length
    base_text = validate_prompt(spec["base_text"], "base_text") if spec.get("base_text") is not None else None
    raw = spec.get("entries")
    if not isinstance(raw, list):
        raise InputError("timeline 'entries' must be a list of {text, part, start, end} objects")
    if not raw:
        raise InputError("a timeline needs at least one entry")
    if len(raw) > MAX_ENTRIES:
        raise InputError(f"a timeline has at most {MAX_ENTRIES} entries, got {len(raw)}")
    entries = []
    span_unit = "s" if unit == "s" else "frames"
    for i, item in enumerate(raw):
        where = f"entries[{i}]"
        if not isinstance(item, dict):
            raise InputError(f"{where} must be an object with text, part, start and end")
        extra = set(item) - _ENTRY_FIELDS
        if extra:
            raise InputError(f"{where} has unknown field(s): {', '.join(sorted(map(_short, extra)))}"[:200])
        for key in ("text", "part", "start", "end"):
            if key not in item:
                raise InputError(f"{where} needs a '{key}'")
        text = validate_prompt(item["text"], f"{where}.text")
        label, joints = parse_part(item["part"], f"{where}.part")
        start = _finite_number(item["start"], f"{where}.start")
        end = _finite_number(item["end"], f"{where}.end")
        if unit == "frames":
            for key, number in (("start", start), ("end", end)):
                if not number.is_integer():
                    raise InputError(
                        f"{where}.{key} must be an integer frame (the timeline length is in frames)"
                    )
        if start < 0:
            raise InputError(f"{where}.start must be >= 0, got {start:g}")
        if end <= start:
            raise InputError(f"{where} ends ({end:g}) before it starts ({start:g})")
        if end > limit + 1e-9:
            raise InputError(
                f"{where} ends at {end:g} {span_unit}, beyond the timeline's {limit:g} {span_unit}"
            )
        first, stop = _to_frames(start, unit), min(_to_frames(end, unit), length)
        if stop - first < MIN_SPAN_FRAMES:
            raise InputError(
                f"{where} spans {stop - first} frames; the shortest span is {MIN_SPAN_FRAMES} frames "
                f"({MIN_SPAN_FRAMES / sk.FPS:g} s)"
            )
        entries.append(TimelineEntry(i, text, label, joints, first, stop))
    _check_overlaps(entries)
    return TimelineSpec(length, tuple(entries), base_text)


def _check_overlaps(entries: Sequence[TimelineEntry]) -> None:
    for a_index, a in enumerate(entries):
        for b in entries[a_index + 1 :]:
            shared = set(a.joints) & set(b.joints)
            first, stop = max(a.start, b.start), min(a.end, b.end)
            if not shared or first >= stop:
                continue
            if set(a.joints) < set(b.joints) or set(b.joints) < set(a.joints):
                continue  # nested parts: the smaller one refines the larger one
            raise InputError(
                f"entries[{a.index}] ({a.part}) and entries[{b.index}] ({b.part}) both control "
                f"{sk.JOINT_NAMES[min(shared)]} over {first / sk.FPS:g}-{stop / sk.FPS:g} s; split the "
                "spans, or nest the parts (a smaller part inside a larger one refines it)"
            )


def load_timeline(path: str | Path) -> TimelineSpec:
    """Read and validate a timeline .json file."""
    path = Path(path)
    if path.suffix.lower() != ".json":
        raise InputError(f"a timeline spec must be a .json file, got {path.name}")
    return parse_timeline(read_json(path, "timeline file", max_bytes=MAX_SPEC_BYTES))


def as_timeline(spec: TimelineSpec | dict | str | Path) -> TimelineSpec:
    if isinstance(spec, TimelineSpec):
        return spec
    if isinstance(spec, dict):
        return parse_timeline(spec)
    return load_timeline(spec)


# ---------------------------------------------------------------------------------------------------- config


@dataclass(frozen=True)
class TimelineConfig(Config):
    """How timelines and edits are generated (windows, borders)."""

    window: int = sk.MAX_FRAMES  # frames: longest generated window (a multiple of 4, 40..196)
    overlap: int = 32  # frames each window shares with the previous one (all joints controlled, cross-faded)
    margin: int = 8  # frames of soft control inside a span border (at most a quarter of the span)
    min_weight: float = 0.05  # border weights below this leave the joint free
    free: str = "subtree"  # timeline entries free their part and the joints below it ("subtree") or the part

    def __post_init__(self) -> None:
        if not (
            isinstance(self.window, int)
            and sk.MIN_FRAMES <= self.window <= sk.MAX_FRAMES
            and self.window % sk.UNIT_LENGTH == 0
        ):
            raise ValueError(
                f"window must be a multiple of {sk.UNIT_LENGTH} in {sk.MIN_FRAMES}..{sk.MAX_FRAMES}, "
                f"got {self.window!r}"
            )
        if not (isinstance(self.overlap, int) and 1 <= self.overlap <= self.window // 2):
            raise ValueError(f"overlap must be 1..window/2 frames, got {self.overlap!r}")
        if not (isinstance(self.margin, int) and self.margin >= 0):
            raise ValueError(f"margin must be a non-negative number of frames, got {self.margin!r}")
        if not 0.0 <= self.min_weight < 1.0:
            raise ValueError(f"min_weight must be in [0, 1), got {self.min_weight!r}")
        if self.free not in FREE_MODES:
            raise ValueError(f"free must be one of {', '.join(FREE_MODES)}, got {self.free!r}")


def freed_joints(joints: Sequence[int], free: str = "subtree") -> tuple[int, ...]:
    """The joints an entry on `joints` regenerates: the part itself, or the part and every joint below it."""
    if free not in FREE_MODES:
        raise ValueError(f"free must be one of {', '.join(FREE_MODES)}, got {free!r}")
    out = set(joints)
    if free == "subtree":
        changed = True
        while changed:
            changed = False
            for joint, parent in enumerate(sk.PARENTS):
                if parent in out and joint not in out:
                    out.add(joint)
                    changed = True
    return tuple(sorted(out))


def processing_order(entries: Sequence[TimelineEntry], free: str = "subtree") -> list[TimelineEntry]:
    """Entries holding the pelvis first, then larger freed sets, then larger parts, then earlier starts."""
    return sorted(
        entries,
        key=lambda e: (
            sk.PELVIS not in e.joints,
            -len(freed_joints(e.joints, free)),
            -len(e.joints),
            e.start,
            e.index,
        ),
    )


# ------------------------------------------------------------------------------------------------- windowing


@dataclass(frozen=True)
class Window:
    index: int
    start: int  # first frame in the motion
    length: int  # frames generated (a multiple of 4)
    valid: int  # frames of the motion it covers (< length only for a last window running past the end)
    overlap: int  # leading frames shared with the previous window (0 for the first)

    @property
    def stop(self) -> int:
        return self.start + self.valid


def plan_windows(total: int, window: int = sk.MAX_FRAMES, overlap: int = 32) -> list[Window]:
    """Equal windows of L <= `window` frames (a multiple of 4) covering `total` frames, each overlapping the
    previous one by `overlap` frames."""
    if total <= window:
        length = -(-total // sk.UNIT_LENGTH) * sk.UNIT_LENGTH
        return [Window(0, 0, length, total, 0)]
    count = -(-(total - overlap) // (window - overlap))
    length = -(-(-(-(total - overlap) // count) + overlap) // sk.UNIT_LENGTH) * sk.UNIT_LENGTH
    stride = length - overlap
    windows = []
    for k in range(count):
        start = k * stride
        windows.append(Window(k, start, length, min(length, total - start), overlap if k else 0))
    assert windows[-1].stop == total and all(w.valid > w.overlap for w in windows)
    return windows


@dataclass(frozen=True)
class PlanarTransform:
    """A rigid motion of the ground plane: window frame -> world is "turn by `yaw` about +Y, then shift by
    (x, 0, z)". The window frame of a pose has its pelvis above the origin and faces +Z."""

    yaw: float  # radians: the window's +Z axis points along (sin yaw, 0, cos yaw) in the world
    x: float  # metres
    z: float  # metres

    @staticmethod
    def _rotate(points: np.ndarray, angle: float) -> np.ndarray:
        c, s = math.cos(angle), math.sin(angle)
        out = np.array(points, dtype=np.float64, copy=True)
        x, z = out[..., 0].copy(), out[..., 2].copy()
        out[..., 0] = c * x + s * z
        out[..., 2] = -s * x + c * z
        return out

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) window-frame positions -> world positions."""
        out = self._rotate(points, self.yaw)
        out[..., 0] += self.x
        out[..., 2] += self.z
        return out

    def to_window(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) world positions -> window-frame positions (the inverse of `to_world`)."""
        out = np.array(points, dtype=np.float64, copy=True)
        out[..., 0] -= self.x
        out[..., 2] -= self.z
        return self._rotate(out, -self.yaw)


IDENTITY = PlanarTransform(0.0, 0.0, 0.0)


def facing_yaw(pose: np.ndarray) -> float:
    """Heading (radians from +Z towards +X) of a pose (22, 3), as HumanML3D's canonicalisation measures it."""
    forward = facing_forward(torch.as_tensor(np.asarray(pose, dtype=np.float64))).numpy()
    return math.atan2(float(forward[0]), float(forward[2]))


def window_frame(pose: np.ndarray) -> PlanarTransform:
    """The transform whose window frame puts this pose (22, 3) where the generator starts a window: pelvis
    above the origin, facing +Z. `to_window(pose)` has its pelvis at x = z = 0."""
    pose = np.asarray(pose, dtype=np.float64)
    return PlanarTransform(facing_yaw(pose), float(pose[sk.PELVIS, 0]), float(pose[sk.PELVIS, 2]))


def crossfade_weights(frames: int) -> np.ndarray:
    """Raised-cosine weights (frames,) of the new window, rising from near 0 to near 1."""
    t = (np.arange(frames) + 1.0) / (frames + 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * t)


# ------------------------------------------------------------------------------------------- control masks


def lock_weights(
    length: int,
    free: Sequence[int],
    start: int,
    end: int,
    *,
    margin: int = 8,
    soft_start: bool = True,
    soft_end: bool = True,
    min_weight: float = 0.05,
) -> np.ndarray:
    """Control weights (length, 22): 1 where the motion is kept, 0 on the `free` joints over [start, end),
    with a cosine ramp from 1 to 0 over `margin` frames inside a soft border (at most a quarter of the
    span)."""
    weights = np.ones((length, sk.NUM_JOINTS), dtype=np.float32)
    start, end = max(0, start), min(length, end)
    if end <= start:
        return weights
    m = min(margin, (end - start) // 4)
    t = np.arange(start, end)
    ramp = np.zeros(len(t))
    if m > 0:

        def cosine(distance: np.ndarray) -> np.ndarray:
            return np.where(distance < m, 0.5 + 0.5 * np.cos(np.pi * (distance + 1) / (m + 1)), 0.0)

        if soft_start:
            ramp = np.maximum(ramp, cosine(t - start))
        if soft_end:
            ramp = np.maximum(ramp, cosine(end - 1 - t))
    ramp = np.where(ramp >= min_weight, ramp, 0.0)
    cols = list(free)
    weights[start:end, cols] = ramp[:, None]
    return weights


# ---------------------------------------------------------------------------------------------------- passes


@dataclass
class _Pass:
    """One generation of one window: its text, targets (L, 22, 3) and weights (L, 22) (0: free)."""

    text: str
    targets: np.ndarray | None
    weights: np.ndarray | None


def _run_pass(pipe, window: Window, step: _Pass, *, seed: int, schedule) -> tuple[np.ndarray, np.ndarray]:
    control = None
    if step.weights is not None and (step.weights > 0).any():
        weights = step.weights.copy()
        weights[window.valid :] = 0.0
        control = [ControlSignal(step.targets, weights > 0, weights)]
    out = pipe([step.text], [window.length], control=control, schedule=schedule, seed=seed, finish=False)
    return out.joints[0, : window.length].astype(np.float64), out.features[0, : window.length]


def _cm(values: np.ndarray) -> dict:
    if values.size == 0:
        return {"mean_cm": None, "max_cm": None}
    return {"mean_cm": round(float(values.mean() * 100), 3), "max_cm": round(float(values.max() * 100), 3)}


def _pass_report(
    new: np.ndarray, step: _Pass, previous: np.ndarray | None, free_mask: np.ndarray | None, valid: int
) -> dict:
    report: dict = {}
    if step.weights is not None and (step.weights > 0).any():
        locked = step.weights[:valid] >= 0.999
        error = np.linalg.norm(new[:valid] - step.targets[:valid], axis=-1)
        report["locked"] = {"targets": int(locked.sum()), **_cm(error[locked])}
    if previous is not None and free_mask is not None:
        change = np.linalg.norm(new[:valid] - previous[:valid], axis=-1)
        report["changed"] = _cm(change[free_mask[:valid]])
    return report


# ---------------------------------------------------------------------------------------------- the chain


@dataclass
class _WindowResult:
    joints: np.ndarray  # (L, 22, 3) window frame
    features: np.ndarray | None  # (L, 263) of the last pass, None when nothing was generated
    report: dict
    fade: np.ndarray | None = (
        None  # (overlap,) weights of this window in the cross-fade (default: raised cosine)
    )


WindowFn = Callable[[Window, PlanarTransform, np.ndarray | None], _WindowResult]


def _chain(
    total: int,
    config: TimelineConfig,
    window_fn: WindowFn,
    *,
    first_pose: np.ndarray | None = None,
    progress: bool = False,
) -> tuple[np.ndarray, np.ndarray | None, list[dict], list[Window]]:
    """Run `window_fn` window by window and stitch: -> joints (total, 22, 3) world, features of a single
    window (else None), window reports, windows."""
    windows = plan_windows(total, config.window, config.overlap)
    result = np.zeros((total, sk.NUM_JOINTS, 3))
    reports, features = [], None
    bar = progress_bar(len(windows), "timeline windows", enabled=progress, unit="window")
    for window in windows:
        if window.index == 0:
            transform = IDENTITY if first_pose is None else window_frame(first_pose)
            anchor = None
        else:
            transform = window_frame(result[window.start])
            anchor = transform.to_window(result[window.start : window.start + window.overlap])
        out = window_fn(window, transform, anchor)
        world = transform.to_world(out.joints[: window.valid])
        s, o = window.start, window.overlap
        if o:
            alpha = (crossfade_weights(o) if out.fade is None else out.fade)[:, None, None]
            seam = np.linalg.norm(world[:o] - result[s : s + o], axis=-1)
            result[s : s + o] = (1 - alpha) * result[s : s + o] + alpha * world[:o]
            out.report["overlap_mismatch"] = _cm(seam)
        result[s + o : window.stop] = world[o:]
        out.report.update(
            {
                "window": window.index,
                "start_frame": window.start,
                "frames": window.valid,
                "generated_frames": window.length,
                "overlap_frames": o,
                "transform": {
                    "yaw_deg": round(math.degrees(transform.yaw), 3),
                    "x": round(transform.x, 4),
                    "z": round(transform.z, 4),
                },
            }
        )
        reports.append(out.report)
        features = out.features if len(windows) == 1 else None
        bar.update(1)
    bar.close()
    return result, features, reports, windows


def _with_anchor(targets: np.ndarray, weights: np.ndarray, anchor: np.ndarray | None) -> None:
    if anchor is not None:
        targets[: len(anchor)] = anchor
        weights[: len(anchor)] = 1.0


def _span_pass(
    window: Window,
    config: TimelineConfig,
    text: str,
    current: np.ndarray,
    free: Sequence[int],
    start: int,
    end: int,
    anchor: np.ndarray | None,
) -> tuple[_Pass, np.ndarray]:
    """The pass that regenerates the `free` joints over the window's frames [start, end) from `text`,
    keeping the rest of `current` (and the anchor) as joint control; and the mask (L, 22) of what it frees."""
    weights = lock_weights(
        window.length,
        free,
        start,
        end,
        margin=config.margin,
        soft_start=start > 0,
        soft_end=end < window.valid,
        min_weight=config.min_weight,
    )
    targets = current.copy()
    _with_anchor(targets, weights, anchor)
    free_mask = np.zeros((window.length, sk.NUM_JOINTS), dtype=bool)
    free_mask[start:end, list(free)] = True
    return _Pass(text, targets, weights), free_mask


def _base_text(
    spec: TimelineSpec, active: list[TimelineEntry], window: Window, free_start: int
) -> tuple[str, TimelineEntry | None]:
    """The base prompt of a window, and the entry it completes (if any)."""
    lo, hi = window.start + free_start, window.stop
    covering = [e for e in active if sk.PELVIS in e.joints and e.start <= lo and e.end >= hi]
    if covering:
        best = min(covering, key=lambda e: (-len(e.joints), e.index))
        return best.text, best if best is active[0] else None  # done, unless an entry goes before it
    if spec.base_text is not None:
        return spec.base_text, None
    sources = [e for e in active if sk.PELVIS in e.joints] or list(active)
    if not sources:
        return IDLE_TEXT, None
    sources.sort(key=lambda e: (e.start, e.index))
    text, previous = sources[0].text.rstrip("."), sources[0]
    subject = next((s for s in _SUBJECTS if text.lower().startswith(s)), None)
    for entry in sources[1:]:
        if entry.text.rstrip(".") == previous.text.rstrip("."):
            continue
        clause = entry.text.rstrip(".")
        if subject is not None and clause.lower().startswith(subject):  # "a person walks, then jogs"
            clause = clause[len(subject) :]
        joiner = ", then " if entry.start >= previous.end else " while "
        text += joiner + clause
        previous = entry
    return text, None


def _finished_sample(result: TimelineResult | EditResult, text: str) -> MotionSample:
    """A timeline's or an edit's motion as a `MotionSample`: the (finished) joints, their features, the
    stitched windows before the rig solve (the joints themselves without one), the rig motion and
    its contacts."""
    stitched = result.stitched if result.stitched is not None else result.joints
    return MotionSample(text, result.joints, result.features, stitched, result.rig_motion, result.contacts)


@dataclass
class TimelineResult:
    joints: np.ndarray  # (T, 22, 3) metres, world frame (the first window's canonical frame): the rig's
    features: np.ndarray  # (T, 263) of a single window, else (T-1, 263) computed from the stitched joints
    spec: TimelineSpec
    entries: list[dict]  # per-entry reports (spec order)
    windows: list[dict]  # per-window reports
    order: list[int]  # entry indices in processing order
    seconds: float = 0.0
    settings: dict = field(default_factory=dict)
    stitched: np.ndarray | None = None  # (T, 22, 3) the stitched windows before the rig solve
    rig_motion: RigMotion | None = None  # the rig solve of the stitched motion (None with finish=False)
    contacts: np.ndarray | None = None  # (T, 4) foot contacts the rig solve kept planted

    def sample(self, text: str) -> MotionSample:
        """The motion as the pipeline's `MotionSample` (for writing its files)."""
        return _finished_sample(self, text)

    def report(self) -> dict:
        """The content of timeline.json."""
        return {
            "spec": self.spec.to_dict(),
            "order": self.order,
            "settings": self.settings,
            "entries": self.entries,
            "windows": self.windows,
            "seconds": round(self.seconds, 3),
        }


def _features_of(joints: np.ndarray) -> np.ndarray:
    return joints_to_features(joints)[0]


def generate_timeline(
    pipe,
    spec: TimelineSpec | dict | str | Path,
    *,
    seed: int = 0,
    schedule: OptimizationSchedule | str = "fast",
    config: TimelineConfig | None = None,
    finish: bool = True,
    rig: Rig | None = None,
    progress: bool = False,
) -> TimelineResult:
    """Generate a body-part timeline (see the module docstring). pipe: a `MaskControlPipeline`.

    The windows are generated without the rig solve; with `finish` the stitched motion is solved on `rig`
    (default: the canonical skeleton) as a whole. Returns a TimelineResult: joints (T, 22, 3), features,
    per-entry and per-window reports.
    """
    spec = as_timeline(spec)
    schedule_from_name(schedule)
    config = config or TimelineConfig()
    order = processing_order(spec.entries, config.free)
    entry_reports = {
        e.index: {
            "index": e.index,
            "text": e.text,
            "part": e.part,
            "joints": [sk.JOINT_NAMES[j] for j in e.joints],
            "freed": [sk.JOINT_NAMES[j] for j in freed_joints(e.joints, config.free)],
            "start": e.start / sk.FPS,
            "end": e.end / sk.FPS,
            "start_frame": e.start,
            "end_frame": e.end,
            "order": order.index(e),
            "passes": [],
        }
        for e in spec.entries
    }
    started = time.perf_counter()

    def window_fn(window: Window, transform: PlanarTransform, anchor: np.ndarray | None) -> _WindowResult:
        free_start = window.overlap
        lo, hi = window.start + free_start, window.stop
        active = [e for e in order if e.start < hi and e.end > lo]
        text, consumed = _base_text(spec, active, window, free_start)
        seed0 = int(seed) + 7919 * window.index
        targets = np.zeros((window.length, sk.NUM_JOINTS, 3))
        weights = np.zeros((window.length, sk.NUM_JOINTS), dtype=np.float32)
        _with_anchor(targets, weights, anchor)
        base = _Pass(text, targets, weights)
        current, features = _run_pass(pipe, window, base, seed=seed0, schedule=schedule)
        passes = [
            {
                "text": text,
                "mode": "base",
                "entry": consumed.index if consumed else None,
                **_pass_report(current, base, None, None, window.valid),
            }
        ]
        if consumed is not None:
            entry_reports[consumed.index]["passes"].append(
                {"window": window.index, "mode": "base", "frames": [lo, hi]}
            )
        for p, entry in enumerate(active, start=1):
            if entry is consumed:
                continue
            a, b = max(entry.start, lo) - window.start, min(entry.end, hi) - window.start
            if entry.start < lo and b - a < config.margin:
                continue  # a short tail of an entry the previous window did: its overlap carries it
            free = freed_joints(entry.joints, config.free)
            step, free_mask = _span_pass(window, config, entry.text, current, free, a, b, anchor)
            new, features = _run_pass(pipe, window, step, seed=seed0 + p, schedule=schedule)
            report = _pass_report(new, step, current, free_mask, window.valid)
            passes.append({"text": entry.text, "mode": "refine", "entry": entry.index, **report})
            entry_reports[entry.index]["passes"].append(
                {
                    "window": window.index,
                    "mode": "refine",
                    "frames": [a + window.start, b + window.start],
                    **report,
                }
            )
            current = new
            logger.info(
                "window %d: refined entries[%d] %r over frames %d-%d",
                window.index,
                entry.index,
                entry.text,
                a + window.start,
                b + window.start,
            )
        return _WindowResult(current, features, {"base_text": text, "passes": passes})

    joints, features, windows_report, windows = _chain(spec.length, config, window_fn, progress=progress)
    if features is None:
        features = _features_of(joints)
    else:
        features = features[: spec.length]
    name = schedule if isinstance(schedule, str) else "custom"
    stitched, rig_motion, contacts = joints.astype(np.float32), None, None
    if finish:
        rig = rig or canonical_rig()
        rig_motion, contacts = solve_rig_motion(rig, stitched * rig.scale)
        joints = rig_motion.joints()
    return TimelineResult(
        joints.astype(np.float32),
        np.asarray(features, dtype=np.float32),
        spec,
        [entry_reports[e.index] for e in spec.entries],
        windows_report,
        [e.index for e in order],
        time.perf_counter() - started,
        {"seed": int(seed), "schedule": name, "finish": finish, **config.to_dict()},
        stitched * (rig.scale if rig is not None else 1.0),
        rig_motion,
        contacts,
    )


# ------------------------------------------------------------------------------------------------------ edit


def validate_span(span, frames: int) -> tuple[int, int]:
    """A (start, end) span in seconds inside a motion of `frames` frames -> frames [start, end)."""
    if span is None:
        return 0, frames
    if not isinstance(span, list | tuple) or len(span) != 2:
        raise InputError("span must be two numbers: START END in seconds")
    start = _finite_number(span[0], "span start")
    end = _finite_number(span[1], "span end")
    duration = frames / sk.FPS
    if start < 0:
        raise InputError(f"span start must be >= 0 s, got {start:g}")
    if end <= start:
        raise InputError(f"span ends ({end:g} s) before it starts ({start:g} s)")
    if end > duration + 1e-9:
        raise InputError(f"span ends at {end:g} s, beyond the motion's {duration:g} s")
    first, stop = round(start * sk.FPS), min(round(end * sk.FPS), frames)
    if stop - first < MIN_SPAN_FRAMES:
        raise InputError(f"span covers {stop - first} frames; the shortest span is {MIN_SPAN_FRAMES} frames")
    return first, stop


def validate_edit_motion(joints: np.ndarray) -> np.ndarray:
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (sk.NUM_JOINTS, 3):
        raise InputError(f"a motion to edit must have shape (T, 22, 3), got {joints.shape}")
    if not np.isfinite(joints).all():
        raise InputError("the motion to edit contains NaN or infinite values")
    if not sk.MIN_FRAMES <= len(joints) <= MAX_TIMELINE_FRAMES:
        raise InputError(
            f"a motion to edit must have {sk.MIN_FRAMES}..{MAX_TIMELINE_FRAMES} frames "
            f"({sk.MIN_FRAMES / sk.FPS:g}..{MAX_TIMELINE_SECONDS:g} s), got {len(joints)}"
        )
    return joints


@dataclass
class EditResult:
    joints: (
        np.ndarray
    )  # (T, 22, 3) metres, in the input's world frame (on the input's own bones when finished)
    features: np.ndarray  # (T, 263) of a single window, else (T-1, 263) from the stitched joints
    source: (
        np.ndarray
    )  # (T, 22, 3) the input on the canonical skeleton (what the generation's control follows)
    report: dict
    stitched: np.ndarray | None = None  # (T, 22, 3) the stitched windows before the rig solve
    rig_motion: RigMotion | None = None  # the rig solve on the input's bone lengths (None with finish=False)
    contacts: np.ndarray | None = None  # (T, 4)

    def sample(self, text: str) -> MotionSample:
        """The edited motion as the pipeline's `MotionSample` (for writing its files)."""
        return _finished_sample(self, text)


def edit_motion(
    pipe,
    joints: np.ndarray,
    part: str | Sequence[str],
    text: str,
    *,
    span: tuple[float, float] | None = None,
    seed: int = 0,
    schedule: OptimizationSchedule | str = "fast",
    free: str = "part",
    config: TimelineConfig | None = None,
    finish: bool = True,
    progress: bool = False,
) -> EditResult:
    """Regenerate one body part of a motion (T, 22, 3) from text, optionally over a span (seconds), keeping
    every other joint (and all frames outside the span) as joint control from the input. Motions longer than
    one window are edited window by window (see the module docstring). With `finish`, the result is solved on
    a rig with the input's own (mean) bone lengths, the kept joints held at the input's positions, so the
    kept parts stay where the user's file has them; the report measures against that input."""
    text = validate_prompt(text, "the edit text")
    label, part_joints = parse_part(part)
    joints = validate_edit_motion(joints)
    first, stop = validate_span(span, len(joints))
    if len(part_joints) == sk.NUM_JOINTS and (first, stop) == (0, len(joints)):
        raise InputError(
            "editing the whole body over the whole motion keeps nothing; give a part or a --span "
            "(or use `maskcontrol generate`)"
        )
    schedule_from_name(schedule)
    config = config or TimelineConfig()
    free_joints = freed_joints(part_joints, free)
    source = retarget_to_canonical(torch.as_tensor(joints)).numpy()  # the model's skeleton, same placement
    started = time.perf_counter()

    def window_fn(window: Window, transform: PlanarTransform, anchor: np.ndarray | None) -> _WindowResult:
        local = np.zeros((window.length, sk.NUM_JOINTS, 3))
        local[: window.valid] = transform.to_window(source[window.start : window.stop])
        lo, hi = max(first, window.start + window.overlap), min(stop, window.stop)
        if hi <= lo:  # nothing to edit here: the window keeps the input ...
            fade = None
            if anchor is not None and first < window.start + window.overlap and stop > window.start:
                # ... except where the edit runs into its overlap:
                kept = (
                    min(stop, window.start + window.overlap) - window.start
                )  # that stays the previous window's
                fade = np.zeros(window.overlap)
                fade[kept:] = crossfade_weights(window.overlap - kept)
            return _WindowResult(local, None, {"passes": []}, fade)
        a, b = lo - window.start, hi - window.start
        step, free_mask = _span_pass(window, config, text, local, free_joints, a, b, anchor)
        new, features = _run_pass(pipe, window, step, seed=int(seed) + 7919 * window.index, schedule=schedule)
        report = _pass_report(new, step, local, free_mask, window.valid)
        return _WindowResult(
            new, features, {"passes": [{"text": text, "mode": "edit", "frames": [lo, hi], **report}]}
        )

    out, features, windows_report, windows = _chain(
        len(joints), config, window_fn, first_pose=source[0], progress=progress
    )
    if features is None or not windows_report[0]["passes"]:
        features = _features_of(out)
    else:
        features = features[: len(joints)]
    kept = np.ones((len(joints), sk.NUM_JOINTS), dtype=bool)
    kept[first:stop, list(free_joints)] = False
    stitched, rig_motion, contacts = out.astype(np.float32), None, None
    if finish:
        rig = rig_with_bone_lengths(sk.bone_lengths(joints).mean(0))
        signal = ControlSignal(
            joints, kept, kept.astype(np.float32)
        )  # the user's own positions of kept joints
        # The stitched motion keeps the input's placement (not scaled): its kept joints are pulled
        # onto the input.
        rig_motion, contacts = solve_rig_motion(rig, stitched, signal=signal)
        out = rig_motion.joints()
    distance = np.linalg.norm(out - (joints if finish else source), axis=-1)
    name = schedule if isinstance(schedule, str) else "custom"
    report = {
        "text": text,
        "part": label,
        "freed": [sk.JOINT_NAMES[j] for j in free_joints],
        "span": [first / sk.FPS, stop / sk.FPS],
        "span_frames": [first, stop],
        "frames": len(joints),
        "kept_error": _cm(distance[kept]),  # against the input file (finish) or its canonical retarget
        "kept_error_against": "input" if finish else "input retargeted to the canonical skeleton",
        "changed": _cm(distance[~kept]),
        "windows": windows_report,
        "seconds": round(time.perf_counter() - started, 3),
        "settings": {"seed": int(seed), "schedule": name, "free": free, **config.to_dict()},
    }
    return EditResult(
        out.astype(np.float32),
        np.asarray(features, dtype=np.float32),
        source.astype(np.float32),
        report,
        stitched,
        rig_motion,
        contacts,
    )


# ------------------------------------------------------------------------------------------------- measuring


def frame_displacement(joints: np.ndarray, joints_subset: Sequence[int] | None = None) -> np.ndarray:
    """Largest per-joint displacement (T-1,) in metres between consecutive frames of joints (T, 22, 3)."""
    joints = np.asarray(joints, dtype=np.float64)
    if joints_subset is not None:
        joints = joints[:, list(joints_subset)]
    return np.linalg.norm(np.diff(joints, axis=0), axis=-1).max(axis=-1)


def border_jumps(
    joints: np.ndarray, borders: Sequence[int], *, radius: int = 1, joints_subset: Sequence[int] | None = None
) -> dict:
    """Frame-to-frame displacement at `borders` (frame b: the steps b-1-radius..b+radius) against the rest
    of the motion: max at the borders, median and 99th percentile elsewhere (metres per frame)."""
    step = frame_displacement(joints, joints_subset)  # step[t]: frame t -> t+1
    near = np.zeros(len(step), dtype=bool)
    for b in borders:
        near[max(0, b - 1 - radius) : min(len(step), b + radius)] = True
    elsewhere = step[~near] if (~near).any() else step
    return {
        "borders": [int(b) for b in borders],
        "max_at_borders": float(step[near].max()) if near.any() else 0.0,
        "median_elsewhere": float(np.median(elsewhere)),
        "p99_elsewhere": float(np.percentile(elsewhere, 99)),
        "max_elsewhere": float(elsewhere.max()),
    }


def window_borders(windows: Sequence[dict | Window]) -> list[int]:
    """Frames where stitching changes source: each later window's overlap start and end."""
    out = []
    for w in windows:
        start = w.start if isinstance(w, Window) else w["start_frame"]
        overlap = w.overlap if isinstance(w, Window) else w["overlap_frames"]
        if overlap:
            out += [start, start + overlap]
    return out
