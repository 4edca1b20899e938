"""Kinematic checks of a timeline or edit output folder (from `maskcontrol timeline` or `maskcontrol edit`).

    .venv/bin/python scripts/timeline_check.py DIR [--json checks.json]

For every entry (or the edit) it compares its part inside its span with the same part outside it:
  - part_speed: mean speed (m/s) of the part's joints relative to the pelvis, in the body's facing frame
    (how much the part itself moves, with the walk taken out);
  - for parts with a wrist: wrist height above the pelvis (m), its oscillation (std of the height minus its
    1 s moving average, m), its side-to-side oscillation (the same for the body-frame lateral coordinate), and
    the rate of side-to-side direction reversals (per second): a wave shows a raised wrist and 1-3
    reversals/s; "raises arms" shows in the wrist height;
  - for parts with the pelvis: pelvis horizontal speed (m/s) and pelvis height range (m) (walk, jog, jump,
    stand).
Seams: the largest frame-to-frame joint displacement (m/frame) at window borders (each later window's overlap
start and end) and at span borders, against the median and 99th percentile of every other frame; a ratio
(border / p99) near or below 1 means no visible seam.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from maskcontrol.generation.timeline import border_jumps, facing_yaw, parse_part, window_borders
from maskcontrol.motion import skeleton as sk

BORDER_GAP = 10  # frames next to a span border left out of the "outside" statistics


def body_frame(joints: np.ndarray) -> np.ndarray:
    """Joints (T, 22, 3) relative to the pelvis, turned so that each frame faces +Z (x: left, y: up)."""
    rel = joints - joints[:, sk.PELVIS : sk.PELVIS + 1] * np.array([1.0, 0.0, 1.0])
    out = np.empty_like(rel)
    for t, pose in enumerate(joints):
        yaw = facing_yaw(pose)
        c, s = np.cos(-yaw), np.sin(-yaw)
        x, z = rel[t, :, 0], rel[t, :, 2]
        out[t, :, 0] = c * x + s * z
        out[t, :, 1] = rel[t, :, 1]
        out[t, :, 2] = -s * x + c * z
    return out


def moving_average(x: np.ndarray, width: int = sk.FPS) -> np.ndarray:
    pad = width // 2
    padded = np.pad(x, (pad, width - 1 - pad), mode="edge")
    return np.convolve(padded, np.ones(width) / width, mode="valid")


def reversals_per_second(x: np.ndarray) -> float:
    v = np.diff(x)
    v = v[np.abs(v) > 1e-3]  # ignore standing still
    if len(v) < 2:
        return 0.0
    return float((np.sign(v[1:]) != np.sign(v[:-1])).sum() / (len(x) / sk.FPS))


def _stats(joints: np.ndarray, local: np.ndarray, part: tuple[int, ...], frames: np.ndarray) -> dict:
    if len(frames) < 4:
        return {}
    out = {}
    body = [j for j in part if j != sk.PELVIS]
    if body:
        velocity = np.linalg.norm(np.diff(local[:, body], axis=0), axis=-1) * sk.FPS  # (T-1, J)
        steps = frames[frames < len(velocity)]
        out["part_speed"] = float(velocity[steps].mean())
    for wrist in (sk.LEFT_WRIST, sk.RIGHT_WRIST):
        if wrist not in part:
            continue
        name = sk.JOINT_NAMES[wrist]
        height = local[:, wrist, 1] - local[:, sk.PELVIS, 1]
        lateral = local[:, wrist, 0]
        out[f"{name}_height"] = float(height[frames].mean())
        out[f"{name}_height_osc"] = float((height - moving_average(height))[frames].std())
        out[f"{name}_lateral_osc"] = float((lateral - moving_average(lateral))[frames].std())
        runs = np.split(frames, np.flatnonzero(np.diff(frames) > 1) + 1)
        rates = [reversals_per_second(lateral[r]) for r in runs if len(r) > 4]
        out[f"{name}_reversals_per_s"] = float(np.mean(rates)) if rates else 0.0
    if sk.PELVIS in part:
        pelvis = joints[:, sk.PELVIS]
        speed = np.linalg.norm(np.diff(pelvis[:, [0, 2]], axis=0), axis=-1) * sk.FPS
        steps = frames[frames < len(speed)]
        out["pelvis_speed"] = float(speed[steps].mean())
        out["pelvis_height_range"] = float(np.ptp(pelvis[frames, 1]))
    return out


def check_entry(joints: np.ndarray, local: np.ndarray, part: str, start: int, end: int) -> dict:
    _, part_joints = parse_part(part)
    frames = np.arange(len(joints))
    inside = frames[start:end]
    outside = frames[(frames < start - BORDER_GAP) | (frames >= end + BORDER_GAP)]
    return {
        "inside": _stats(joints, local, part_joints, inside),
        "outside": _stats(joints, local, part_joints, outside),
        "span_borders": border_jumps(
            joints, [b for b in (start, end) if 0 < b < len(joints)], joints_subset=part_joints
        )
        if 0 < start or end < len(joints)
        else None,
    }


def load_folder(folder: Path) -> tuple[np.ndarray, list[dict], list[dict]]:
    joints = np.load(folder / "joints.npy").astype(np.float64)
    timeline = folder / "timeline.json"
    if timeline.is_file():
        data = json.loads(timeline.read_text())
        entries = [
            {"text": e["text"], "part": e["part"], "start": e["start_frame"], "end": e["end_frame"]}
            for e in data["entries"]
        ]
        return joints, entries, data["windows"]
    report = json.loads((folder / "report.json").read_text())
    if report.get("kind") != "edit":
        raise SystemExit(
            f"{folder}: neither a timeline (timeline.json) nor an edit (report.json kind 'edit')"
        )
    start, end = report["span_frames"]
    return (
        joints,
        [{"text": report["text"], "part": report["part"], "start": start, "end": end}],
        report["windows"],
    )


def _fmt(value) -> str:
    return f"{value:.3f}" if isinstance(value, float) else str(value)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--json", type=Path, default=None, help="also write all numbers here")
    args = parser.parse_args(argv)
    joints, entries, windows = load_folder(args.folder)
    local = body_frame(joints)
    results = {"frames": len(joints), "seconds": len(joints) / sk.FPS, "entries": []}
    lines = [f"{args.folder}: {len(joints)} frames ({len(joints) / sk.FPS:g} s)"]
    for e in entries:
        check = check_entry(joints, local, e["part"], e["start"], e["end"])
        results["entries"].append({**e, **check})
        lines.append(f"\n[{e['part']}] {e['text']!r}  {e['start'] / sk.FPS:g}-{e['end'] / sk.FPS:g} s")
        for key in sorted(set(check["inside"]) | set(check["outside"])):
            lines.append(
                f"  {key:28s} inside {_fmt(check['inside'].get(key, '-')):>8s}   "
                f"outside {_fmt(check['outside'].get(key, '-')):>8s}"
            )
        if check["span_borders"]:
            b = check["span_borders"]
            lines.append(
                f"  span-border jump (part)      {b['max_at_borders']:.3f} m/frame  vs p99 "
                f"{b['p99_elsewhere']:.3f}, median {b['median_elsewhere']:.3f}"
            )
    borders = window_borders(windows)
    results["window_borders"] = border_jumps(joints, borders) if borders else None
    results["all_steps"] = border_jumps(joints, [])
    if borders:
        b = results["window_borders"]
        lines.append(
            f"\nwindow seams at frames {borders}: max jump {b['max_at_borders']:.3f} m/frame vs p99 "
            f"{b['p99_elsewhere']:.3f}, median {b['median_elsewhere']:.3f}, max elsewhere "
            f"{b['max_elsewhere']:.3f} (ratio to p99 {b['max_at_borders'] / b['p99_elsewhere']:.2f})"
        )
        mismatch = [w.get("overlap_mismatch") for w in windows if w.get("overlap_mismatch")]
        if mismatch:
            lines.append(
                "overlap mismatch before the cross-fade (cm, mean/max): "
                + ", ".join(f"{m['mean_cm']:.1f}/{m['max_cm']:.1f}" for m in mismatch)
            )
    else:
        lines.append("\none window: no window seams")
    sys.stdout.write("\n".join(lines) + "\n")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
