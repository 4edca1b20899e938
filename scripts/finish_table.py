"""The with/without-rig-solve table of EVALUATION.md, from the JSON files of `scripts/run_density_tables.sh`.

usage: python scripts/finish_table.py OUT_DIR   (the folder holding pelvis_1.json ... all_all.json)
One line per protocol and density: the finished motion ("with") and the same generations before their rig
solve ("without", `evaluate --compare-finish`), mean ± 95 % interval over the repeats.
"""

import json
import sys
from pathlib import Path

# (header, metric, scale, decimals)
COLUMNS = [
    ("avg err (cm)", "avg_err", 100, 2),
    ("> 50 cm (%)", "traj_fail_50cm", 100, 1),
    ("foot skating", "foot_skating", 1, 3),
    ("FID", "fid", 1, 2),
    ("R-prec top-3", "r_precision_top3", 1, 3),
    ("bone dev (cm)", "bone_length_deviation", 100, 2),
]
PROTOCOLS = {"pelvis": "pelvis", "random": "random joint", "all": "all six"}
DENSITIES = {"1": "1 frame", "2": "2 frames", "5": "5 frames", "25": "25 %", "all": "all frames"}


def cell(row: dict, metric: str, scale: float, decimals: int) -> str:
    value = row["metrics"][metric]
    return f"{value['mean'] * scale:.{decimals}f} ± {value['ci95'] * scale:.{decimals}f}"


def main(folder: Path) -> None:
    header = ["control", "density", "rig solve"] + [c[0] for c in COLUMNS] + ["s / motion"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for protocol, label in PROTOCOLS.items():
        for density, density_label in DENSITIES.items():
            path = folder / f"{protocol}_{density}.json"
            if not path.is_file():
                continue
            result = json.loads(path.read_text())
            rows = {r["name"]: r for r in result["rows"]}
            seconds = result["timings"]["generation_s_per_sample"]
            for name, finished in (("MaskControl", "with"), ("MaskControl (no rig solve)", "without")):
                cells = [label, density_label, finished]
                cells += [cell(rows[name], *column[1:]) for column in COLUMNS]
                cells.append(f"{seconds[name]:.2f}")
                print("| " + " | ".join(cells) + " |")
    print()
    print(f"{result['settings']['samples']} samples x {result['settings']['repeats']} repeats per line")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
