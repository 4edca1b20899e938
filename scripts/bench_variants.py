"""Bench variants of the fast schedule on one case: error and decoder passes (same samples/masks as `maskcontrol bench`).

usage: .venv/bin/python scripts/bench_variants.py THREADS CASE DATA_DIR
"""
import dataclasses, sys, time
import torch
from maskcontrol import bench as B
from maskcontrol.guidance import SCHEDULES
from maskcontrol.pipeline import MaskControlPipeline
from maskcontrol.sampling import generate_motion

torch.set_num_threads(int(sys.argv[1]) if len(sys.argv) > 1 else 1)
pipe = MaskControlPipeline.from_pretrained()
samples = B.data_samples(sys.argv[3] if len(sys.argv) > 3 else "runs/synth20k_v11", 5, seed=0)
cases = B.parse_cases(None)
cond, _ = B.encode_prompts(pipe, [s.text for s in samples], seed=0)
g = torch.Generator().manual_seed(0)
masks = {c.name: [B.case_mask(c, s.length, s.length, g) for s in samples] for c in cases}
models = pipe.models
calls = {"n": 0}
orig = models.tokenizer.decode_embedding
def counted(x):
    calls["n"] += 1
    return orig(x)
models.tokenizer.decode_embedding = counted
fast = dataclasses.replace(SCHEDULES["fast"], iterations_per_extra_joint=0)  # 50 evaluations for any joints
variants = {
    "fast": fast,
    "f70": dataclasses.replace(fast, final_iterations=70),
    "f100": dataclasses.replace(fast, final_iterations=100),
    "late10": dataclasses.replace(fast, step_iterations=(0,) * 9 + (10,), final_iterations=40),
    "ls10": dataclasses.replace(fast, lbfgs_history=10),
}
case = sys.argv[2] if len(sys.argv) > 2 else "multi_joint"
for name, schedule in variants.items():
    items = B._batches(samples, cond, masks[case], 1, 1, 0, torch.device("cpu"))
    outs, t0 = [], time.perf_counter()
    calls["n"] = 0
    for item in items:
        outs.append(B._generate(models, item, schedule, torch.device("cpu"))[2])
    dt = (time.perf_counter() - t0) / len(items)
    e = B._errors(outs, items)
    print(f"{case} {name}: avg {e['avg_err_cm']:.2f} cm max {e['max_err_cm']:.1f} decodes/motion {calls['n']/len(items):.0f} "
          f"{dt:.2f} s/motion (contended)", flush=True)
