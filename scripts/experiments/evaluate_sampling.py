"""An evaluation protocol (`maskcontrol evaluate`) with other sampling settings of the masked transformers.

usage: python evaluate_sampling.py THREADS PROTOCOL SPLIT DATA_DIR LIMIT REPEATS MODEL VARIANT[,VARIANT...]

A variant is `default` or `+`-joined `field=value` changes of `SamplingConfig`
(`cond_scale=3+temperature=0.8`). MODEL is a model folder or `-` for the bundled one. Prints the MaskControl
row(s) of each variant, finished and before the rig solve. Pick settings on the validation split; report
them on the test split.
"""

import ast
import dataclasses
import functools
import sys
import time

from maskcontrol.eval.loop import run_evaluation
from maskcontrol.generation import generate, unmasking

if len(sys.argv) != 9:
    raise SystemExit(__doc__)
threads, protocol, split, data, limit, repeats, model, variants = sys.argv[1:]
default = unmasking.SamplingConfig
ROW_STARTS = ("| MaskControl", "| No Control", "| w/o", "| Full model")
for variant in variants.split(","):
    changes = {}
    if variant != "default":
        for change in variant.split("+"):
            name, value = change.split("=", 1)
            changes[name] = ast.literal_eval(value)
    config = dataclasses.replace(default(), **changes)  # validates the fields
    # Every caller that passes no sampling config builds the module's default: make that the variant.
    generate.SamplingConfig = unmasking.SamplingConfig = functools.partial(default, **changes)
    start = time.perf_counter()
    result = run_evaluation(
        protocol,
        data,
        model_dir=None if model == "-" else model,
        limit=int(limit),
        repeats=int(repeats),
        split=split,
        threads=int(threads),
        compare_finish=True,
        progress=False,
    )
    rows = [line for line in result.to_markdown().splitlines() if line.startswith(ROW_STARTS)]
    print(f"{protocol} {split} {variant} ({time.perf_counter() - start:.0f} s):", flush=True)
    for row in rows:
        print("   ", row, flush=True)
