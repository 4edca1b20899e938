"""The results of an evaluation: per-row values over the repeats, and the tables and JSON they are shown as.

`EvaluationResult` holds, for each row ("Real" first when the source has ground truth), one value per repeat
of every metric (`RowResult.values`), and reports mean ± 1.96 std / sqrt(R) over the R repeats
(`metrics.confidence_interval`). `to_markdown` prints the paper's table layout of the protocol (Tab. 2, 3, 4
or 5) and then every metric; `to_json` writes every number with the settings, seeds, timings and machine.

Units: the result holds metres and fractions (`METRIC_UNITS`); the markdown tables show the papers' units
(Traj. / Loc. err in %, Avg. err in cm).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maskcontrol.eval import metrics as M
from maskcontrol.eval.protocols import REAL_BY_CONSTRUCTION, REAL_ROW, Protocol
from maskcontrol.files import atomic_write

__all__ = ["COLUMNS", "METRIC_UNITS", "EvaluationResult", "RowResult"]


@dataclass
class RowResult:
    """One row of a table: its name and every metric's value in each repeat."""

    name: str
    values: dict[str, list[float]]  # metric -> one value per repeat

    def mean(self, metric: str) -> float:
        return self.summary()[metric][0]

    def summary(self) -> dict[str, tuple[float, float]]:
        """metric -> (mean, 95% CI half width) over the repeats."""
        return {k: M.confidence_interval(np.asarray(v, dtype=np.float64)) for k, v in self.values.items()}


# fmt: off
# Columns of each table: (header, metric, scale, decimals). Scale 100: a fraction shown in %, or m in cm.
COLUMNS: dict[str, list[tuple[str, str, float, int]]] = {
    "tab2": [
        ("R-prec top-3 ↑", "r_precision_top3", 1, 3), ("FID ↓", "fid", 1, 3),
        ("Diversity →", "diversity", 1, 3),
        ("Foot skating ↓", "foot_skating", 1, 4), ("Traj err (50cm) % ↓", "traj_fail_50cm", 100, 2),
        ("Loc err (50cm) % ↓", "loc_fail_50cm", 100, 2), ("Avg err (cm) ↓", "avg_err", 100, 2),
        ("Bone len dev (cm) ↓", "bone_length_deviation", 100, 2),
    ],
    "tab3": [
        ("R-prec top-1 ↑", "r_precision_top1", 1, 3), ("R-prec top-2 ↑", "r_precision_top2", 1, 3),
        ("R-prec top-3 ↑", "r_precision_top3", 1, 3), ("FID ↓", "fid", 1, 3),
        ("MM-Dist ↓", "matching_score", 1, 3), ("Diversity →", "diversity", 1, 3),
        ("Lower-body avg err (cm) ↓", "avg_err", 100, 2),
    ],
    "tab4": [
        ("Foot skate ↓", "foot_skating", 1, 3), ("Max acc ↓", "max_acceleration", 1, 3),
        ("Constraint err ↓", "constraint_error", 1, 3), ("Unsuccessful ↓", "unsuccessful_rate", 1, 3),
        ("FID ↓", "fid", 1, 3), ("Diversity →", "diversity", 1, 3),
        ("R-prec top-3 ↑", "r_precision_top3", 1, 3),
    ],
    "tab5": [
        ("R-prec top-3 ↑", "r_precision_top3", 1, 3), ("FID ↓", "fid", 1, 3),
        ("Foot skat. ↓", "foot_skating", 1, 4), ("Traj err ↓", "traj_fail_50cm", 100, 2),
        ("Loc err ↓", "loc_fail_50cm", 100, 2), ("Avg err ↓", "avg_err", 100, 2),
        ("Bone len dev (cm) ↓", "bone_length_deviation", 100, 2),
    ],
}
# Every metric, for the detail table and the JSON's units.
METRIC_UNITS: dict[str, str] = {
    "r_precision_top1": "fraction", "r_precision_top2": "fraction", "r_precision_top3": "fraction",
    "matching_score": "evaluator units", "fid": "evaluator units", "diversity": "evaluator units",
    "multimodality": "evaluator units", "foot_skating": "fraction of frame pairs",
    "max_acceleration": "m/frame^2", "traj_fail_50cm": "fraction", "loc_fail_50cm": "fraction",
    "avg_err": "m", "traj_fail_20cm": "fraction", "loc_fail_20cm": "fraction", "constraint_error": "m",
    "unsuccessful_rate": "fraction", "bone_length_deviation": "m",
}
# fmt: on


def _cell(
    summary: dict[str, tuple[float, float]],
    metric: str,
    scale: float,
    decimals: int,
    ci: bool,
    by_construction: bool = False,
) -> str:
    if metric not in summary:
        return "-"
    mean, half = summary[metric]
    if not math.isfinite(mean):
        return "n/a"
    text = f"{round(mean * scale, decimals) + 0.0:.{decimals}f}"  # + 0.0: no "-0.000"
    if by_construction:  # a value that holds by definition (Real row FID, control errors): no interval
        return f"({text})"
    return f"{text} ± {half * scale:.{decimals}f}" if ci and math.isfinite(half) else text


@dataclass
class EvaluationResult:
    """Everything an evaluation measured, and how (settings, seeds, timings, machine, notes)."""

    protocol: Protocol
    rows: list[RowResult]  # "Real" first when the source has ground truth
    settings: dict
    seeds: dict
    timings: dict
    machine: dict
    notes: list[str]

    def row(self, name: str) -> RowResult:
        for row in self.rows:
            if row.name == name:
                return row
        raise KeyError(f"no row {name!r}; rows: {[r.name for r in self.rows]}")

    @property
    def repeats(self) -> int:
        return int(self.settings["repeats"])

    def to_dict(self) -> dict:
        return {
            "protocol": self.protocol.to_dict(),
            "rows": [
                {
                    "name": r.name,
                    "metrics": {k: {"mean": m, "ci95": c} for k, (m, c) in r.summary().items()},
                    "per_repeat": r.values,
                }
                for r in self.rows
            ],
            "units": {k: v for k, v in METRIC_UNITS.items() if any(k in r.values for r in self.rows)},
            "settings": self.settings,
            "seeds": self.seeds,
            "timings": self.timings,
            "machine": self.machine,
            "notes": self.notes,
        }

    def to_json(self, path: str | os.PathLike) -> Path:
        """Write `to_dict()` as JSON (NaN and infinities as null); the folder is created if needed."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, json.dumps(_jsonable(self.to_dict()), indent=2) + "\n")
        return path

    def to_markdown(self, *, details: bool = True) -> str:
        """The table in the paper's layout (mean ± 95% CI when repeats > 1), then every metric."""
        p = self.protocol
        ci = self.repeats > 1
        columns = COLUMNS[p.table]
        columns = [c for c in columns if any(c[1] in r.values for r in self.rows)]
        per_sample = self.timings.get("generation_s_per_sample", {})
        header = ["Method"] + (["Joint"] if p.table == "tab2" else []) + [c[0] for c in columns]
        header += ["s / motion"] if per_sample else []
        s = self.settings
        lines = [
            f"### {p.title}",
            "",
            f"protocol `{p.name}`, {s['samples']} samples x {s['repeats']} repeats, "
            + (f"density {s['density']}, " if s.get("density") else "")
            + f"schedule {s['schedule']}, seed {s['seed']}"
            + (", mean ± 95% CI" if ci else ""),
            "",
            "| " + " | ".join(header) + " |",
            "|" + "|".join("---" for _ in header) + "|",
        ]
        for row in self.rows:
            summary = row.summary()
            cells = [row.name]
            if p.table == "tab2":
                cells.append("-" if row.name == REAL_ROW else p.joint_label)
            real = row.name == REAL_ROW
            cells += [
                _cell(summary, metric, scale, dec, ci, real and metric in REAL_BY_CONSTRUCTION)
                for _, metric, scale, dec in columns
            ]
            if per_sample:
                seconds = per_sample.get(row.name)
                cells.append("-" if seconds is None else f"{seconds:.2f}")
            lines.append("| " + " | ".join(cells) + " |")
        footnotes = []
        if any(row.name == REAL_ROW for row in self.rows):
            footnotes.append(
                "Real row: values in parentheses are 0 by construction (FID against itself, control errors "
                "against its own joints)."
            )
        if per_sample:
            footnotes.append("s / motion: generation seconds per motion (batched), metrics not included.")
        if footnotes:
            lines += ["", " ".join(footnotes)]
        if details:
            metrics = [m for m in METRIC_UNITS if any(m in r.values for r in self.rows)]
            units = ", ".join(f"{m} {METRIC_UNITS[m]}" for m in metrics)
            lines += [
                "",
                f"All metrics (raw units: {units})",
                "",
                "| Method | " + " | ".join(metrics) + " |",
                "|---" * (len(metrics) + 1) + "|",
            ]
            for row in self.rows:
                summary = row.summary()
                real = row.name == REAL_ROW
                cells = [row.name] + [
                    _cell(summary, m, 1, 4, ci, real and m in REAL_BY_CONSTRUCTION) for m in metrics
                ]
                lines.append("| " + " | ".join(cells) + " |")
        if self.notes:
            lines += [""] + [f"- {note}" for note in self.notes]
        return "\n".join(lines) + "\n"


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
