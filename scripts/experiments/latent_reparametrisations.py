"""Try reparametrisations of the final-latent L-BFGS: low-frequency subspace first, per-channel scaling."""
import dataclasses, math, sys, time
import numpy as np, torch
from maskcontrol import bench as B, sampling
from maskcontrol.guidance import SCHEDULES, _lbfgs
from maskcontrol.pipeline import MaskControlPipeline

torch.set_num_threads(int(sys.argv[1]))
case = sys.argv[2]
pipe = MaskControlPipeline.from_pretrained()
samples = B.data_samples(sys.argv[3], 5, seed=0)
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
codebook = models.tokenizer.codebook(0)
scale = codebook.std(0)  # (D,)

def dct_basis(n, k):
    t = torch.arange(n, dtype=torch.float32)
    cols = [torch.full((n,), 1 / math.sqrt(n))] + [math.sqrt(2 / n) * torch.cos(math.pi * (t + 0.5) * j / n) for j in range(1, k)]
    return torch.stack(cols, 1)  # (N, K)

def make(k, e1, scaled):
    def opt(latent, decode_fn, loss_fn, iterations, schedule, *, error_fn=None, pad=None, budgets=None):
        def objective_of(param):
            def objective(v):
                x = param(v)
                if pad is not None:
                    x = x.masked_fill(pad[..., None], 0.0)
                joints = decode_fn(x)
                errors = error_fn(joints.detach()) if error_fn is not None else None
                return loss_fn(joints), errors
            return objective
        s = scale if scaled else torch.ones_like(scale)
        x0 = latent
        if k:
            basis = dct_basis(latent.shape[1], k)
            c = _lbfgs(torch.zeros(latent.shape[0], k, latent.shape[2]), objective_of(lambda c: x0 + torch.einsum("nk,bkd->bnd", basis, c) * s), e1, schedule)
            x0 = x0 + torch.einsum("nk,bkd->bnd", basis, c) * s
            rest = iterations - e1
        else:
            rest = iterations
        u = _lbfgs(torch.zeros_like(x0), objective_of(lambda u: x0 + u * s), rest, schedule)
        return (x0 + u * s).detach()
    return opt

fast = dataclasses.replace(SCHEDULES["fast"], iterations_per_extra_joint=0)  # 50 evaluations for any joints
R = dataclasses.replace
variants = {
    "base": (None, fast),
    "scaled": (make(0, 0, True), fast),
    "k4e20": (make(4, 20, False), fast),
    "k8e20": (make(8, 20, False), fast),
    "k8e20s": (make(8, 20, True), fast),
    "k12e25": (make(12, 25, False), fast),
    "base100": (None, R(fast, final_iterations=100)),
    "k8e30_100": (make(8, 30, False), R(fast, final_iterations=100)),
}
real = sampling.optimize_latent
for name in sys.argv[4].split(","):
    fn, schedule = variants[name]
    sampling.optimize_latent = fn or real
    items = B._batches(samples, cond, masks[case], 1, 1, 0, torch.device("cpu"))
    outs, per, t0 = [], [], time.perf_counter()
    calls["n"] = 0
    for item in items:
        out = B._generate(models, item, schedule, torch.device("cpu"))[2]
        outs.append(out); per.append(B._errors([out], [item])["avg_err_cm"])
    dt = (time.perf_counter() - t0) / len(items)
    e = B._errors(outs, items)
    print(f"{case} {name}: avg {e['avg_err_cm']:.2f} cm max {e['max_err_cm']:.1f} >20 {e['over_20cm_pct']:.1f}% "
          f"per-sample {np.round(per, 2).tolist()} decodes/motion {calls['n']/len(items):.0f} {dt:.2f} s/motion", flush=True)
