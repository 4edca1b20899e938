"""Precondition the final-latent objective: residuals differenced along each joint's controlled frames.

A joint's global position is a running sum of root velocities plus a root-relative offset, so a target error at
frame t depends on every earlier frame and the least-squares problem in the latent is badly conditioned (an
integrator). The differences r(t_k) - r(t_{k-1}) between a joint's consecutive controlled frames (and r(t_1) at
its first) depend only on the frames in between, and are all zero exactly where every r is: the same solutions,
a better-conditioned path to them. loss = alpha |r|^2 + |D r|^2; the stop test still uses the true errors.
"""
import dataclasses

from common import Experiment, differenced_loss, usage

from maskcontrol import sampling
from maskcontrol.guidance import SCHEDULES

experiment = Experiment(usage(__doc__))
plain_loss = sampling.joint_target_loss


fast = SCHEDULES["fast"]
R = dataclasses.replace
variants = {
    "base": (plain_loss, fast),
    "base50": (plain_loss, R(fast, iterations_per_extra_joint=0)),
    "d0_50": (differenced_loss(0.0), R(fast, iterations_per_extra_joint=0)),
    "d01_50": (differenced_loss(0.1), R(fast, iterations_per_extra_joint=0)),
    "d1_50": (differenced_loss(1.0), R(fast, iterations_per_extra_joint=0)),
    "d01_70": (differenced_loss(0.1), R(fast, final_iterations=70, iterations_per_extra_joint=0)),
    "d01": (differenced_loss(0.1), fast),
}
for name in experiment.variants:
    loss, schedule = variants[name]
    sampling.joint_target_loss = loss
    experiment.run(name, schedule)
