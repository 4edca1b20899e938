"""Gauss-Newton / Levenberg-Marquardt with CG (jvp + vjp) on the final latent, joint-target residuals."""
import dataclasses

import torch
from common import Experiment, usage
from torch.func import linearize, vjp

from maskcontrol.eval import bench as B
from maskcontrol.generation import generate as sampling
from maskcontrol.generation.guidance import SCHEDULES

experiment = Experiment(usage(__doc__))
current = {}
real_gm = sampling.generate_motion

def make(outer, cg_iters, lam0):
    def opt(latent, decode_fn, loss_fn, iterations, schedule, *, error_fn=None, pad=None, budgets=None):
        control = current["control"]
        w = (control.weights * control.mask.to(control.weights.dtype))  # (B,T,22)
        norm = (3 * w.sum((1, 2))).clamp_min(1e-8)  # (B,)
        sw = (w / norm[:, None, None]).sqrt()[..., None]  # (B,T,22,1)
        keep = (~pad)[..., None].to(latent.dtype)
        def resid(x):
            return (decode_fn(x * keep) - control.targets) * sw  # (B,T,22,3)
        x = latent.detach().clone()
        lam = torch.full((x.shape[0],), lam0)
        with torch.enable_grad():
            for _ in range(outer):
                r, jvp_fn = linearize(resid, x)
                _, vjp_fn = vjp(resid, x)
                f = (r ** 2).sum((1, 2, 3))
                if error_fn is not None and bool((error_fn(decode_fn(x * keep).detach()) <= schedule.tolerance).all()):
                    break
                (b,) = vjp_fn(-r)  # -J^T r
                A = lambda v: vjp_fn(jvp_fn(v))[0] + lam[:, None, None] * v
                d = torch.zeros_like(x); res = b.clone(); p = res.clone(); rs = (res * res).sum((1, 2))
                for _ in range(cg_iters):
                    Ap = A(p)
                    alpha = rs / (p * Ap).sum((1, 2)).clamp_min(1e-30)
                    d = d + alpha[:, None, None] * p
                    res = res - alpha[:, None, None] * Ap
                    rs_new = (res * res).sum((1, 2))
                    p = res + (rs_new / rs.clamp_min(1e-30))[:, None, None] * p
                    rs = rs_new
                with torch.no_grad():
                    f_new = (resid(x + d) ** 2).sum((1, 2, 3))
                ok = f_new < f
                x = torch.where(ok[:, None, None], x + d, x)
                lam = torch.where(ok, lam / 3, lam * 4)
        return x.detach()
    return opt

def gm(models, cond, lengths, *, control=None, **kw):
    current["control"] = control
    return real_gm(models, cond, lengths, control=control, **kw)
B.generate_motion = gm

fast = dataclasses.replace(SCHEDULES["fast"], iterations_per_extra_joint=0)  # 50 evaluations for any joints
variants = {"base": None, "gn4x10": make(4, 10, 1e-4), "gn5x8": make(5, 8, 1e-4), "gn3x15": make(3, 15, 1e-4), "gn6x10": make(6, 10, 1e-5)}
for name in experiment.variants:
    experiment.run(name, fast, variants[name])
