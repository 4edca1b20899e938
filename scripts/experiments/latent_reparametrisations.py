"""Try reparametrisations of the final-latent L-BFGS: low-frequency subspace first, per-channel scaling."""
import dataclasses
import math

import torch
from common import Experiment, usage

from maskcontrol.generation.guidance import SCHEDULES, minimize_lbfgs

experiment = Experiment(usage(__doc__))
scale = experiment.models.tokenizer.codebook(0).std(0)  # (D,)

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
            c = minimize_lbfgs(torch.zeros(latent.shape[0], k, latent.shape[2]), objective_of(lambda c: x0 + torch.einsum("nk,bkd->bnd", basis, c) * s), e1, schedule)
            x0 = x0 + torch.einsum("nk,bkd->bnd", basis, c) * s
            rest = iterations - e1
        else:
            rest = iterations
        u = minimize_lbfgs(torch.zeros_like(x0), objective_of(lambda u: x0 + u * s), rest, schedule)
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
for name in experiment.variants:
    optimize_latent, schedule = variants[name]
    experiment.run(name, schedule, optimize_latent)
