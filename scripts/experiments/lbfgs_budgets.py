"""Fast-schedule variants on one bench case: L-BFGS budget and history, a logits warm start; per-sample errors,
decoder passes and L-BFGS iterations (counted from its two triangular solves per informed step)."""
import dataclasses

import torch
from common import Experiment, usage

from maskcontrol.generation.guidance import SCHEDULES

experiment = Experiment(usage(__doc__))
iterations = {"n": 0.0}
solve = torch.linalg.solve_triangular


def counted_solve(*args, **kwargs):
    iterations["n"] += 0.5
    return solve(*args, **kwargs)


torch.linalg.solve_triangular = counted_solve
R = dataclasses.replace
fast = R(SCHEDULES["fast"], iterations_per_extra_joint=0)  # 50 evaluations for any number of joints
variants = {
    "fast": fast,
    "f70": R(fast, final_iterations=70),
    "f100": R(fast, final_iterations=100),
    "f100h60": R(fast, final_iterations=100, lbfgs_history=60),
    "f100h15": R(fast, final_iterations=100, lbfgs_history=15),
    "f150": R(fast, final_iterations=150),
    "late10": R(fast, step_iterations=(0,) * 9 + (10,), final_iterations=40),
    "ls10": R(fast, lbfgs_history=10),
    "acc": SCHEDULES["accurate"],
    "default": SCHEDULES["fast"],
}
for name in experiment.variants:
    iterations["n"] = 0.0
    experiment.run(name, variants[name],
                   extra=lambda: f" lbfgs-iters/motion {iterations['n'] / len(experiment.samples):.0f}")
