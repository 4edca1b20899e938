"""An evaluation protocol (`maskcontrol evaluate`) with a schedule whose fields are changed (variants as in
common.py). usage: python evaluate_schedule.py THREADS PROTOCOL DENSITY DATA_DIR LIMIT VARIANT[,VARIANT...]
(DENSITY "-" for the protocol's own). Prints the MaskControl row of each variant."""

import sys
import time

from common import schedule_variant

from maskcontrol.eval.loop import run_evaluation
from maskcontrol.generation import schedule as schedules

if len(sys.argv) != 7:
    raise SystemExit(__doc__)
threads, protocol, density, data, limit, variants = sys.argv[1:]
for variant in variants.split(","):
    schedules.SCHEDULES["experiment"] = schedule_variant(variant)
    start = time.perf_counter()
    result = run_evaluation(
        protocol,
        data,
        density=None if density == "-" else density,
        limit=limit,
        repeats=1,
        schedule="experiment",
        threads=threads,
        progress=False,
    )
    rows = [
        line
        for line in result.to_markdown().splitlines()
        if line.startswith("| MaskControl") or line.startswith("| Full model")
    ]
    print(f"{protocol} {density} {variant} ({time.perf_counter() - start:.0f} s): {rows[0]}", flush=True)
