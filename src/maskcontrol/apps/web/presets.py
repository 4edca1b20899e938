"""The presets of the "Preset" menu: the HSI objectives, then the example controls, timelines and objectives
found in the examples folder (files that do not load, and objectives that name Python code, are left out)."""

from dataclasses import dataclass
from pathlib import Path

from maskcontrol.apps.web.limits import MAX_FRAMES, check_timeline
from maskcontrol.errors import InputError
from maskcontrol.files import read_json
from maskcontrol.generation.control import MAX_SPEC_BYTES, load_control
from maskcontrol.generation.objectives import HSI_TASKS, hsi_preset, load_objective

HSI_LABELS = {
    "head_height": "HSI: head height (head at set heights at start, middle, end)",
    "barrier": "HSI: barrier (duck to 0.5 m mid-motion, feet on the floor)",
    "square": "HSI: square (every joint inside |x|, |z| <= 1 m)",
}
NO_PRESET = "(none)"


@dataclass(frozen=True)
class Preset:
    label: str
    kind: str  # "hsi", "control", "objective", "timeline"
    source: str  # HSI task name or a file path
    text: str | None = None
    length: int | None = None


def discover_presets(examples_dir: Path | None) -> dict[str, Preset]:
    """The HSI tasks, then example controls (examples/*.json, *.npy with a JSON twin skipped), example
    timelines (examples/timeline*.json within the web caps) and example objectives
    (examples/objectives/*.json) that load without Python objectives."""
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
            spec = read_json(path, "example control", max_bytes=MAX_SPEC_BYTES)
            signal = load_control(path)
        except (InputError, OSError, ValueError):
            continue
        label = f"example control: {path.stem}"
        presets[label] = Preset(label, "control", str(path), spec.get("text"), signal.length)
    for path in sorted(examples_dir.glob("timeline*.json")):
        try:
            check_timeline(path)
        except (InputError, OSError, ValueError):
            continue
        label = f"example timeline: {path.stem}"
        presets[label] = Preset(label, "timeline", str(path), None, None)
    for path in sorted((examples_dir / "objectives").glob("*.json")):
        try:
            spec = read_json(path, "example objective", max_bytes=MAX_SPEC_BYTES)
            load_objective(path, allow_python=False)
        except (InputError, OSError, ValueError):
            continue
        label = f"example objective: {path.stem}"
        length = spec.get("length") if isinstance(spec.get("length"), int) else None
        presets[label] = Preset(label, "objective", str(path), spec.get("text"), length)
    return presets


def default_examples_dir() -> Path | None:
    """examples/ in the working folder, else the repository's (src/maskcontrol/apps/web/ -> the root)."""
    for candidate in (Path.cwd() / "examples", Path(__file__).resolve().parents[4] / "examples"):
        if candidate.is_dir():
            return candidate
    return None
