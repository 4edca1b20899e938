"""Save, or compare against, the joints of a fixed set of generations with the bundled model.

Used to show that a change that should not change behaviour (a refactor) does not: run it once before the
change (`save OUT.npz`), once after (`compare OUT.npz`). The generations go through the command line only, so
the script runs unchanged on both sides of a module move.

    python scripts/reference_outputs.py save /tmp/before.npz
    python scripts/reference_outputs.py compare /tmp/before.npz     # exit 1 if any joint moved > --tolerance

Cases (fixed seeds, `--no-video`): text only, joint control (examples/zigzag_wave.json), a zero-shot objective
(examples/objectives/obstacle_course.json) and a body-part timeline (examples/timeline_walk_wave.json).
Extra CLI flags for every case (e.g. `--no-finish`) can follow `--flags`.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "maskcontrol.apps.cli"]
CASES = {
    "text_only": ["generate", "a person walks forward and waves", "--length", "120", "--seed", "1"],
    "joint_control": [
        "generate",
        "a person walks in a zigzag and waves",
        "--control",
        str(ROOT / "examples/zigzag_wave.json"),
        "--seed",
        "2",
    ],
    "objective": [
        "generate",
        "a person walks forward",
        "--length",
        "196",
        "--objective",
        str(ROOT / "examples/objectives/obstacle_course.json"),
        "--seed",
        "3",
    ],
    "timeline": ["timeline", str(ROOT / "examples/timeline_walk_wave.json"), "--seed", "4"],
}


def generate_all(flags: list[str]) -> dict[str, np.ndarray]:
    joints = {}
    with tempfile.TemporaryDirectory() as scratch:
        for name, command in CASES.items():
            out = Path(scratch) / name
            subprocess.run(
                [*CLI, *command, "--out", str(out), "--no-video", *flags],
                check=True,
                cwd=ROOT,
                stdout=subprocess.DEVNULL,
            )
            joints[name] = np.load(out / "joints.npy")
    return joints


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=["save", "compare"])
    parser.add_argument("path", type=Path)
    parser.add_argument("--tolerance", type=float, default=1e-6, help="metres (compare)")
    parser.add_argument(
        "--flags", nargs=argparse.REMAINDER, default=[], help="extra CLI flags for every case"
    )
    args = parser.parse_args()
    joints = generate_all(args.flags)
    if args.action == "save":
        np.savez(args.path, **joints)
        print(f"saved {', '.join(f'{k} {v.shape}' for k, v in joints.items())} to {args.path}")
        return 0
    reference = np.load(args.path)
    worst = 0.0
    for name, current in joints.items():
        before = reference[name]
        if before.shape != current.shape:
            print(f"{name}: shape {before.shape} -> {current.shape}")
            worst = float("inf")
            continue
        difference = float(np.abs(before - current).max())
        worst = max(worst, difference)
        print(f"{name}: {current.shape}, max |difference| {difference:.3g} m")
    print(f"largest difference {worst:.3g} m (tolerance {args.tolerance:g} m)")
    return 0 if worst <= args.tolerance else 1


if __name__ == "__main__":
    sys.exit(main())
