"""End-to-end seconds of `maskcontrol generate` against the generation time in its report.

Runs the command as a user would (a fresh process each time, the bundled model unless --model), with and
without the video, for three requests of the time-to-result issue: text only, five pelvis keyframes, and
examples/zigzag_wave.json (50 targets). Prints, per case, the median over --repeats runs of the wall time, the
report's `seconds_for_batch` (generation, rig solve included) and the rest (start-up, loading, writing).

usage: python scripts/generate_timing.py [--repeats 3] [--model DIR] [--out timing.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
KEYFRAMES = {  # five pelvis keyframes along a 3 m walk
    "length": 120,
    "targets": [
        {"joint": "pelvis", "frame": f, "position": [0.0, 0.92, round(3.0 * f / 119, 3)]}
        for f in (0, 30, 60, 90, 119)
    ],
}
CASES = {
    "text only (120 frames)": ["a person walks forward and waves", "--length", "120"],
    "5 pelvis keyframes (120 frames)": ["a person walks forward", "--control", "{keyframes}"],
    "zigzag_wave.json (50 targets)": [
        "a person walks in a zigzag and waves",
        "--control",
        str(ROOT / "examples" / "zigzag_wave.json"),
    ],
}


def run(arguments: list[str], out: Path, env: dict) -> tuple[float, float]:
    started = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "maskcontrol", "-q", "generate", *arguments, "--out", str(out)],
        check=True,
        env=env,
        stdout=subprocess.DEVNULL,
    )
    wall = time.perf_counter() - started
    report = json.loads((out / "report.json").read_text())
    return wall, float(report["seconds_for_batch"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--model", default=None)
    parser.add_argument("--out", default=None, help="write the numbers as JSON here")
    args = parser.parse_args()
    env = dict(os.environ)
    if args.model:
        env["MASKCONTROL_MODEL"] = args.model
    results = {}
    with tempfile.TemporaryDirectory() as scratch:
        keyframes = Path(scratch) / "keyframes.json"
        keyframes.write_text(json.dumps(KEYFRAMES))
        for name, template in CASES.items():
            arguments = [a.replace("{keyframes}", str(keyframes)) for a in template]
            for video in (False, True):
                runs = [
                    run(arguments + ([] if video else ["--no-video"]), Path(scratch) / f"out{i}", env)
                    for i in range(args.repeats)
                ]
                wall = statistics.median(w for w, _ in runs)
                generation = statistics.median(g for _, g in runs)
                label = f"{name}, {'with' if video else 'no'} video"
                results[label] = {"wall_s": wall, "generation_s": generation, "runs": runs}
                print(
                    f"{label}: {wall:.2f} s end to end, {generation:.2f} s generation, "
                    f"{wall - generation:.2f} s rest"
                )
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
