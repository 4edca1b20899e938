"""Training curves of a `scripts/train_small.sh` log: one panel per stage, the training loss (and accuracy
where the stage logs one) every logged step, and the validation metrics at each evaluation (ratios such as
accuracy, R-precision and foot skating on the right-hand axis).

usage: python scripts/plot_training.py LOG OUT.png
The log is what train_small.sh writes: "== STAGE (...)" headers, then the CLI's "step N/M key=value ..." and
"validation: key=value ..." lines.
"""

import re
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

STAGE = re.compile(r"^== (\w+)")
STEP = re.compile(r"step (\d+)/\d+ (.*)")
VALIDATION = re.compile(r"validation: (.*)")
PAIR = re.compile(r"([\w/]+)=([-+0-9.eE]+)")


def parse(log: Path) -> dict[str, dict]:
    """stage -> {"train": [(step, {key: value})], "val": [(step, {key: value})]}"""
    stages: dict[str, dict] = {}
    current, last_step = None, 0
    for line in log.read_text().splitlines():
        if match := STAGE.match(line):
            current, last_step = match.group(1), 0
            stages.setdefault(current, {"train": [], "val": []})
        elif current and (match := STEP.search(line)):
            last_step = int(match.group(1))
            values = {k: float(v) for k, v in PAIR.findall(match.group(2))}
            stages[current]["train"].append((last_step, values))
        elif current and (match := VALIDATION.search(line)):
            values = {k: float(v) for k, v in PAIR.findall(match.group(1))}
            stages[current]["val"].append((last_step, values))
    return {name: data for name, data in stages.items() if data["train"]}


def main(log: Path, out: Path) -> None:
    stages = parse(log)
    figure, axes = plt.subplots(1, len(stages), figsize=(5 * len(stages), 3.6), squeeze=False)
    for axis, (name, data) in zip(axes[0], stages.items(), strict=True):
        steps = [s for s, _ in data["train"]]
        axis.plot(steps, [v["loss"] for _, v in data["train"]], color="tab:blue", lw=1, label="train loss")
        for key, values in _validation_series(data["val"]).items():
            if not _is_ratio(key):
                axis.plot(*values, "o-", color="tab:orange", label=key)
        axis.set_title(name)
        axis.set_xlabel("step")
        axis.set_ylabel("loss")
        accuracy = {"train acc": ([s for s, _ in data["train"]], [v.get("acc") for _, v in data["train"]])}
        accuracy = {k: v for k, v in accuracy.items() if None not in v[1]}
        accuracy.update({k: v for k, v in _validation_series(data["val"]).items() if _is_ratio(k)})
        if accuracy:
            twin = axis.twinx()
            for (key, values), colour in zip(
                accuracy.items(), ("tab:green", "tab:red", "tab:purple"), strict=False
            ):
                twin.plot(
                    *values, "o-" if key.startswith("val") else "-", color=colour, lw=1, ms=3, label=key
                )
            twin.set_ylabel("accuracy / R-precision / foot skating")
            twin.legend(loc="lower right", fontsize=7)
        axis.legend(loc="upper right", fontsize=7)
    figure.tight_layout()
    figure.savefig(out, dpi=110)


def _is_ratio(key: str) -> bool:
    """Metrics between 0 and 1, drawn on the right-hand axis."""
    return any(word in key for word in ("acc", "r_precision", "skating"))


def _validation_series(points: list[tuple[int, dict]]) -> dict[str, tuple[list, list]]:
    series: dict[str, tuple[list, list]] = {}
    for step, values in points:
        for key, value in values.items():
            series.setdefault(key, ([], []))
            series[key][0].append(step)
            series[key][1].append(value)
    return series


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
