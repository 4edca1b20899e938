"""Fast-schedule variants on one bench case: per-sample errors, decoder passes, L-BFGS iterations."""
import dataclasses, sys, time
import numpy as np, torch
from maskcontrol import bench as B
from maskcontrol.guidance import SCHEDULES
from maskcontrol.pipeline import MaskControlPipeline

torch.set_num_threads(int(sys.argv[1]))
case = sys.argv[2]
names = sys.argv[4].split(",")
pipe = MaskControlPipeline.from_pretrained()
samples = B.data_samples(sys.argv[3], 5, seed=0)
cases = B.parse_cases(None)
cond, _ = B.encode_prompts(pipe, [s.text for s in samples], seed=0)
g = torch.Generator().manual_seed(0)
masks = {c.name: [B.case_mask(c, s.length, s.length, g) for s in samples] for c in cases}
models = pipe.models
calls = {"n": 0, "it": 0}
orig = models.tokenizer.decode_embedding
def counted(x):
    calls["n"] += 1
    return orig(x)
models.tokenizer.decode_embedding = counted
orig_st = torch.linalg.solve_triangular
def st(*a, **k):
    calls["it"] += 0.5
    return orig_st(*a, **k)
torch.linalg.solve_triangular = st
fast = dataclasses.replace(SCHEDULES["fast"], iterations_per_extra_joint=0)  # 50 evaluations for any joints
R = dataclasses.replace
variants = {
    "fast": fast,
    "f70": R(fast, final_iterations=70),
    "f100": R(fast, final_iterations=100),
    "f100h60": R(fast, final_iterations=100, lbfgs_history=60),
    "f100h15": R(fast, final_iterations=100, lbfgs_history=15),
    "f150": R(fast, final_iterations=150),
    "acc": SCHEDULES["accurate"],
}
for name in names:
    schedule = variants[name]
    items = B._batches(samples, cond, masks[case], 1, 1, 0, torch.device("cpu"))
    outs, t0 = [], time.perf_counter()
    calls["n"] = calls["it"] = 0
    per = []
    for item in items:
        out = B._generate(models, item, schedule, torch.device("cpu"))[2]
        outs.append(out)
        per.append(B._errors([out], [item])["avg_err_cm"])
    dt = (time.perf_counter() - t0) / len(items)
    e = B._errors(outs, items)
    print(f"{case} {name}: avg {e['avg_err_cm']:.2f} cm max {e['max_err_cm']:.1f} >20 {e['over_20cm_pct']:.1f}% "
          f"per-sample {np.round(per, 2).tolist()} decodes/motion {calls['n']/len(items):.0f} "
          f"lbfgs-iters/motion {calls['it']/len(items):.0f} {dt:.2f} s/motion", flush=True)
