"""Warm-start the final-latent L-BFGS from a motion edited in feature space and projected by the encoder.

1. decode the generated latent to features x0;
2. edit x0 where the kinematics read it (root velocity/height, ric) by a smooth delta (Gaussian bumps at the
   token rate) that brings the controlled joints to their targets: L-BFGS on the kinematics alone, no decoder;
3. make the local-velocity channels agree with the edited joints, normalise, and encode: the tokenizer's
   encoder maps the edit back to a continuous latent near the motion manifold;
4. L-BFGS on that latent with the decoder, with what is left of the budget.
"""
import dataclasses

import torch
from common import Experiment, differenced_loss, usage

from maskcontrol import sampling

from maskcontrol import features as F
from maskcontrol import skeleton as sk
from maskcontrol.guidance import SCHEDULES, minimize_lbfgs

experiment = Experiment(usage(__doc__))
plain_loss = sampling.joint_target_loss
models = experiment.models


def bump_basis(frames: int, centres: int, width: float) -> torch.Tensor:
    t = torch.arange(frames, dtype=torch.float32)[:, None]
    c = torch.linspace(0, frames - 1, centres)[None]
    return torch.exp(-0.5 * ((t - c) / width) ** 2)  # (T, M)


EDITABLE = torch.zeros(F.FEATURE_DIM, dtype=torch.bool)
for group in (F.ROOT_LIN_VEL, F.ROOT_HEIGHT, F.RIC):
    EDITABLE[group] = True


def consistent_velocities(features: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """Local-velocity channels recomputed from the joints the features give (root facing frame)."""
    joints = F.features_to_joints(features)  # (B, T, 22, 3)
    root_quat, _ = F.recover_root(features)
    from maskcontrol.quaternion import qrot
    velocity = qrot(root_quat[:, :-1, None].expand(-1, -1, sk.NUM_JOINTS, -1), joints[:, 1:] - joints[:, :-1])
    out = features.clone()
    out[:, :-1, F.LOCAL_VEL] = velocity.reshape(velocity.shape[0], velocity.shape[1], -1)
    return out


def make(feature_evals: int, width: float, fix_velocity: bool, latent_share: float | None = None):
    def opt(latent, decode_fn, loss_fn, iterations, schedule, *, error_fn=None, pad=None, budgets=None):
        lengths = (~pad).sum(1) * sk.UNIT_LENGTH if pad is not None else torch.full(
            (latent.shape[0],), latent.shape[1] * sk.UNIT_LENGTH)
        with torch.no_grad():
            x0 = models.normalizer.denormalize(models.tokenizer.decode_embedding(latent))  # (B, T, 263)
        basis = bump_basis(x0.shape[1], latent.shape[1], width)  # (T, M)
        mask = EDITABLE.to(x0.dtype)

        def feature_objective(c):  # c (B, M, 263)
            x = x0 + torch.einsum("tm,bmf->btf", basis, c) * mask
            joints = F.features_to_joints(x, lengths)
            errors = error_fn(joints.detach()) if error_fn is not None else None
            return loss_fn(joints), errors

        c = minimize_lbfgs(torch.zeros(latent.shape[0], latent.shape[1], F.FEATURE_DIM), feature_objective, feature_evals,
                   schedule)
        with torch.no_grad():
            edited = x0 + torch.einsum("tm,bmf->btf", basis, c) * mask
            if fix_velocity:
                edited = consistent_velocities(edited, lengths)
            start = models.tokenizer.encode_latent(models.normalizer.normalize(edited))
            if pad is not None:
                start = start.masked_fill(pad[..., None], 0.0)
            if error_fn is not None:
                rec0 = models.normalizer.denormalize(models.tokenizer.decode_embedding(
                    models.tokenizer.encode_latent(models.normalizer.normalize(x0))))
                rec1 = models.normalizer.denormalize(models.tokenizer.decode_embedding(start))
                j = lambda x: F.features_to_joints(x, lengths)
                DIAG.append([float(loss_fn(j(x)).sqrt().mean()) for x in (x0, edited, rec0, rec1)])
                jr = j(rec1); je = j(edited)
                DIAG[-1].append(float((jr - je).norm(dim=-1).mean()))
                DIAG[-1].append(float(((jr - jr[:, :, :1]) - (je - je[:, :, :1])).norm(dim=-1).mean()))

        def objective(v):
            x = v.masked_fill(pad[..., None], 0.0) if pad is not None else v
            joints = decode_fn(x)
            errors = error_fn(joints.detach()) if error_fn is not None else None
            return loss_fn(joints), errors

        return minimize_lbfgs(start, objective, iterations, schedule, budgets)
    return opt


fast = SCHEDULES["fast"]
R = dataclasses.replace
variants = {
    "base": (None, fast),
    "base50": (None, R(fast, iterations_per_extra_joint=0)),
    "w0": (make(100, 6.0, True), R(fast, final_iterations=1, iterations_per_extra_joint=0)),  # projection alone
    "w50": (make(100, 6.0, True), R(fast, iterations_per_extra_joint=0)),
    "w50nv": (make(100, 6.0, False), R(fast, iterations_per_extra_joint=0)),
    "w50s3": (make(100, 3.0, True), R(fast, iterations_per_extra_joint=0)),
    "w50s12": (make(100, 12.0, True), R(fast, iterations_per_extra_joint=0)),
    "w70": (make(100, 6.0, True), R(fast, final_iterations=70, iterations_per_extra_joint=0)),
    "w100": (make(100, 6.0, True), fast),
    "w50s3d": (make(100, 3.0, True), R(fast, iterations_per_extra_joint=0), differenced_loss(0.0)),
    "w50s3d01": (make(100, 3.0, True), R(fast, iterations_per_extra_joint=0), differenced_loss(0.1)),
    "w30s3d": (make(30, 3.0, True), R(fast, iterations_per_extra_joint=0), differenced_loss(0.0)),
    "w70s3d": (make(100, 3.0, True), R(fast, final_iterations=70, iterations_per_extra_joint=0), differenced_loss(0.0)),
}
for fe in (30, 50):
    for le in (40, 50):
        for a in (0.1, 0.3):
            variants[f"g{fe}_{le}_{a}"] = (make(fe, 3.0, True), R(fast, final_iterations=le, iterations_per_extra_joint=0),
                                           differenced_loss(a))
variants["none"] = (None, R(fast, final_iterations=0))
DIAG = []
for name in experiment.variants:
    optimize_latent, schedule, *loss = variants[name]
    sampling.joint_target_loss = loss[0] if loss else plain_loss
    experiment.run(name, schedule, optimize_latent)
    if DIAG:
        import numpy as np; print('rms x0/edited/rec(x0)/rec(edited), drift all, drift root-rel:', np.round(np.array(DIAG), 3).tolist()); DIAG.clear()
