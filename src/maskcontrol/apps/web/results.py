"""What a finished request shows: a `GenerationResult` (the video, the top view, the per-joint error table,
the downloads and a status line) made from the files written to its folder and its report."""

from dataclasses import dataclass
from pathlib import Path

from maskcontrol.motion import skeleton as sk

ERROR_COLUMNS = ["joint", "targets", "mean (cm)", "max (cm)", "share > 20 cm", "share > 50 cm"]
DOWNLOADS = (  # in this order
    "motion.bvh",
    "motion.glb",
    "motion.npz",
    "joints.npy",
    "report.json",
    "control.json",
    "timeline.json",
)


@dataclass
class GenerationResult:
    video: str | None
    top_view: str
    errors: list[list]
    files: list[str]
    status: str
    folder: Path
    preview: str | None = None  # motion.glb, for the 3D view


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


def status_line(report: dict) -> str:
    """The Markdown line under the Generate button: length, time, seed, schedule and what was achieved."""
    status = [
        f"Generated **{report['length']} frames** ({report['length'] / sk.FPS:.1f} s) in "
        f"{report.get('seconds_to_generate', 0):.1f} s, seed {report.get('seed')}, "
        f"schedule {report.get('schedule')}."
    ]
    if report.get("kind") == "timeline":
        status.append(f"Timeline of {len(report['entries'])} entries (the prompt and targets are not used).")
    elif report.get("control_error"):
        e = report["control_error"]
        status.append(f"{e['targets']} targets: mean error {e['mean_cm']:.1f} cm, max {e['max_cm']:.1f} cm.")
    else:
        status.append("No joint targets.")
    if "objective_loss" in report:
        status.append(f"Objective loss {report['objective_loss']:.4g}.")
    if "hsi_constraint_error" in report:
        status.append(f"HSI constraint error {report['hsi_constraint_error']:.4g} m.")
    return " ".join(status)


def generation_result(folder: Path, written: list[Path], report: dict) -> GenerationResult:
    """The result of a request from the files it wrote to `folder` and its final report."""
    by_name = {p.name: p for p in written}
    downloads = [str(by_name[name]) for name in DOWNLOADS if name in by_name]
    video = str(by_name["motion.mp4"]) if "motion.mp4" in by_name else None
    return GenerationResult(
        video,
        str(by_name["top_view.png"]),
        errors_table(report.get("control_error", {})),
        downloads,
        status_line(report),
        folder,
        str(by_name["motion.glb"]) if "motion.glb" in by_name else None,
    )
