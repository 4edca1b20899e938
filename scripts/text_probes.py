"""The text-following probe suite (maskcontrol.eval.probes): every probe's prompt for several seeds, checked
kinematically; prints each result and the pass rate.

    python scripts/text_probes.py [--model DIR] [--seeds 0,1,2] [--no-finish] [--out probes.json]
"""

import argparse
import json
from collections import defaultdict

import torch

from maskcontrol.eval.probes import PROBES, run_probes
from maskcontrol.generation.pipeline import MaskControlPipeline

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--model", default=None)
parser.add_argument("--seeds", default="0,1,2")
parser.add_argument("--no-finish", action="store_true", help="check the decoder's motion (no rig solve)")
parser.add_argument("--threads", type=int, default=2)
parser.add_argument("--out", default=None)
args = parser.parse_args()
torch.set_num_threads(args.threads)
pipe = MaskControlPipeline.from_pretrained(args.model)
seeds = tuple(int(s) for s in args.seeds.split(","))
results = run_probes(pipe, seeds, finish=not args.no_finish)
by_probe = defaultdict(list)
for r in results:
    by_probe[r.name].append(r)
for probe in PROBES:
    runs = by_probe[probe.name]
    marks = " ".join("pass" if r.passed else "FAIL" for r in runs)
    print(f"{probe.name:>16}: {marks}   ({'; '.join(r.measured for r in runs)})")
passed = sum(r.passed for r in results)
rate = passed / len(results)
print(f"pass rate {rate:.1%} ({passed} of {len(results)}; {len(PROBES)} probes x seeds {seeds})")
if args.out:
    with open(args.out, "w") as stream:
        json.dump({"pass_rate": rate, "results": [r.__dict__ for r in results]}, stream, indent=2)
