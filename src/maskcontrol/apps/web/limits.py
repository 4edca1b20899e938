"""The web app's caps and the checks of the form's values against them.

Caps: the motion length, the prompt, the number of canvas points and of targets, the size of an upload, the
seed, a point's height, an uploaded timeline's length and entries, the queue and how long results are kept.
Checks: the number cells of the form, the length (frames or seconds), the prompt, the seed, the schedule,
an uploaded file, a timeline spec and the target count. Each failure is one `InputError` line.
"""

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from maskcontrol.errors import InputError
from maskcontrol.generation.control import ControlSignal
from maskcontrol.generation.timeline import TimelineSpec, load_timeline
from maskcontrol.motion import skeleton as sk

MIN_FRAMES, MAX_FRAMES = sk.MIN_FRAMES, sk.MAX_FRAMES  # 40..196 frames (2.0..9.8 s at 20 fps)
MAX_TEXT_CHARS = 300  # prompt length cap (the pipeline allows 2000; a web form needs less)
MAX_POINTS = 64  # canvas / table points
MAX_TARGETS = 2000  # (frame, joint) targets after merging canvas and uploads
MAX_UPLOAD_BYTES = 2 * 1024 * 1024  # per uploaded file (also the server's max_file_size)
MAX_SEED = 2**31 - 1
HEIGHT_RANGE = (-0.5, 3.0)  # metres
# "accurate" is at most 300 decoder passes per motion (seconds); "paper" (~1,600 optimisation steps per
# motion) only with allow_paper.
WEB_SCHEDULES = ("fast", "accurate", "none")
DEFAULT_LENGTH = 120
MAX_TIMELINE_SECONDS = 30.0  # web cap on an uploaded timeline (the library allows 60 s)
MAX_TIMELINE_ENTRIES = 12  # web cap: each entry costs one generation pass per window it is active in
DEFAULT_MAX_QUEUE = 32
KEEP_RESULTS_S = 3600  # request folders older than this are deleted

UNITS = ("frames", "seconds")


def is_blank(value: Any) -> bool:
    """Whether a form cell is empty: None, NaN or only whitespace."""
    if value is None:
        return True
    if isinstance(value, float) and math.isnan(value):
        return True
    return isinstance(value, str) and not value.strip()


def cell_number(value: Any, what: str) -> float:
    """A form cell (a number or the text of one) as a finite float; `what` names it in the error."""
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


def check_height(height: Any) -> float:
    """The height box (m) of new points or of "apply height to all", within HEIGHT_RANGE."""
    value = cell_number(height, "height")
    if not HEIGHT_RANGE[0] <= value <= HEIGHT_RANGE[1]:
        raise InputError(f"height must be within {HEIGHT_RANGE[0]:g}..{HEIGHT_RANGE[1]:g} m")
    return value


def parse_length(value: Any, unit: str = "frames") -> int:
    """The motion length in frames from the UI's number and unit; 40..196 frames, rounded down to a
    multiple of 4 (the tokenizer's step: the length the pipeline generates)."""
    if unit not in UNITS:
        raise InputError(f"length unit must be one of {', '.join(UNITS)}")
    if is_blank(value):
        raise InputError("enter a length")
    number = cell_number(value, "length")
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
    """The prompt with its whitespace folded, at most MAX_TEXT_CHARS characters."""
    if not isinstance(text, str) or not text.strip():
        raise InputError("enter a text prompt")
    text = " ".join(text.split())
    if len(text) > MAX_TEXT_CHARS:
        raise InputError(f"the prompt must be at most {MAX_TEXT_CHARS} characters, got {len(text)}")
    return text


def check_seed(value: Any) -> int:
    """The seed box: blank is 0, otherwise a whole number in 0..MAX_SEED."""
    if is_blank(value):
        return 0
    number = cell_number(value, "seed")
    if not number.is_integer() or not 0 <= number <= MAX_SEED:
        raise InputError(f"seed must be a whole number in 0..{MAX_SEED}")
    return int(number)


def allowed_schedules(*, allow_paper: bool = False) -> tuple[str, ...]:
    """The optimisation schedules the app offers: "paper" only when the server allows it."""
    return WEB_SCHEDULES + (("paper",) if allow_paper else ())


def check_schedule(schedule: Any, *, allow_paper: bool = False) -> str:
    allowed = allowed_schedules(allow_paper=allow_paper)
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


def check_timeline(path: Path) -> TimelineSpec:
    """Load a timeline spec (maskcontrol.generation.timeline) within the web caps on length and entries."""
    spec = load_timeline(path)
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
