"""Batched optimisers of per-sample objectives: AdamW (the authors') and L-BFGS, both with a
per-sample early stop.

An objective maps a variable (B, ...) to (per-sample loss (B,), per-sample max target error (B,) or None): the
B samples are independent problems that share one batched forward and backward pass per evaluation. Pure
functions of tensors and callables; no model state.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

# objective(variable (B, ...)) -> (per-sample loss (B,), per-sample max target error (B,) in metres or None)
Objective = Callable[[Tensor], tuple[Tensor, Tensor | None]]

ADAM_LR = 6e-2  # the authors' learning rate of Logits Optimization (logits and latent)
ADAM_BETAS = (0.5, 0.9)  # the authors' AdamW betas
ADAM_WEIGHT_DECAY = 1e-6  # the authors' AdamW weight decay
TOLERANCE_CHECK_EVERY = 10  # Adam iterations between early-stop checks (L-BFGS checks after every step)
LBFGS_HISTORY = 30  # curvature pairs kept per sample by L-BFGS


def _within_tolerance(errors: Tensor | None, tolerance: float) -> Tensor | None:
    if errors is None or tolerance <= 0:
        return None
    return errors <= tolerance


def minimize_adam(
    variable: Tensor,
    objective: Objective,
    iterations: int,
    *,
    tolerance: float = 0.0,
) -> Tensor:
    """Minimise objective(variable) -> (per-sample loss (B,), per-sample max error (B,) or None) with AdamW
    (the authors' settings, `ADAM_*`), every sample of the batch an independent problem.

    A sample whose max error is within `tolerance` (checked every `TOLERANCE_CHECK_EVERY` iterations) stops
    moving; all stop when every sample does.
    """
    variable = variable.detach().clone().requires_grad_(True)
    optimizer = torch.optim.AdamW([variable], lr=ADAM_LR, betas=ADAM_BETAS, weight_decay=ADAM_WEIGHT_DECAY)
    active = torch.ones(variable.shape[0], dtype=torch.bool, device=variable.device)
    for iteration in range(iterations if variable.shape[0] else 0):
        with torch.enable_grad():
            loss, errors = objective(variable)
            if iteration % TOLERANCE_CHECK_EVERY == 0:
                done = _within_tolerance(errors, tolerance)
                if done is not None:
                    active = active & ~done
                    if not bool(active.any()):
                        break
            optimizer.zero_grad(set_to_none=True)
            (loss * active.to(loss.dtype)).sum().backward()
        if not bool(active.all()):
            variable.grad[~active] = 0.0
            frozen = variable.detach()[~active].clone()
            optimizer.step()
            with torch.no_grad():
                variable[~active] = frozen  # AdamW's decay/momentum must not move finished samples
        else:
            optimizer.step()
    return variable.detach()


def minimize_lbfgs(
    variable: Tensor,
    objective: Objective,
    evaluations: int,
    *,
    tolerance: float = 0.0,
    history: int = LBFGS_HISTORY,
    armijo: float = 1e-4,
    max_line_search: int = 6,
) -> Tensor:
    """Minimise objective(variable) -> (per-sample loss (B,), per-sample max error (B,) or None) with L-BFGS.

    Batched but per sample: every sample has its own curvature history, search direction and step length (the
    samples of a batch are independent problems; one shared L-BFGS on the summed loss would mix their
    curvatures). Each objective evaluation (one batched forward + backward) counts against `evaluations`.
    Without curvature information (the first step, or after a reset) a sample takes a steepest-descent step of
    Polyak length f / |g|^2 (the targets are reachable, f* ~ 0). Step lengths start at 1 and are backtracked
    by safeguarded quadratic interpolation until the Armijo condition holds. A sample stops once its max
    error is within the tolerance, or when even a steepest-descent step fails to decrease its loss.

    The inverse-Hessian product uses the compact representation of Byrd, Nocedal and Schnabel (1994),
        H = gamma I + [S  gamma Y] W [S^T; gamma Y^T],
    with the small matrices S^T Y and Y^T Y updated as pairs arrive, so a step costs a few batched matrix
    products over the history instead of ~8 vector operations per stored pair. A sample's missing or
    discarded pairs are zero columns, which decouple from the others.
    """
    x = variable.detach().clone()
    batch, shape = x.shape[0], x.shape

    def evaluate(point: Tensor) -> tuple[Tensor, Tensor, Tensor | None]:
        with torch.enable_grad():
            leaf = point.detach().requires_grad_(True)
            loss, errors = objective(leaf)
            (grad,) = torch.autograd.grad(loss.sum(), leaf)
        return loss.detach(), grad.reshape(batch, -1), errors

    if evaluations <= 0 or batch == 0:
        return x
    f, g, errors = evaluate(x)
    used = 1
    x = x.reshape(batch, -1)
    size, memory = x.shape[1], history
    options = dict(dtype=x.dtype, device=x.device)
    pairs_s = torch.zeros(batch, memory, size, **options)  # ring buffer of steps s (zero: no pair)
    pairs_y = torch.zeros(batch, memory, size, **options)  # ... and of gradient changes y
    sy = torch.zeros(batch, memory, memory, **options)  # sy[b, i, j] = s_i . y_j (slot order)
    yy = torch.zeros(batch, memory, memory, **options)  # yy[b, i, j] = y_i . y_j
    gamma = torch.ones(batch, **options)  # H0 = gamma I, from the newest pair
    stored = torch.zeros(batch, dtype=torch.long, device=x.device)  # valid pairs per sample
    active = torch.ones(batch, dtype=torch.bool, device=x.device)
    tiny = torch.finfo(x.dtype).tiny
    iteration = 0
    while True:
        done = _within_tolerance(errors, tolerance)
        if done is not None:
            active = active & ~done
        active = active & torch.isfinite(f)
        if used >= evaluations or not bool(active.any()):
            break
        informed = stored > 0
        if bool(informed.any()):
            # Chronological order of the ring slots, oldest first; R = upper triangle of S^T Y in that order.
            order = (torch.arange(memory, device=x.device) + iteration) % memory
            sy_ordered = sy[:, order][:, :, order]
            diagonal = torch.diagonal(sy_ordered, dim1=1, dim2=2)
            r = torch.triu(sy_ordered, diagonal=1) + torch.diag_embed(
                torch.where(diagonal > 0, diagonal, 1.0)
            )
            a = torch.bmm(pairs_s, g[:, :, None])[:, order]  # (B, m, 1) S^T g
            b = gamma[:, None, None] * torch.bmm(pairs_y, g[:, :, None])[:, order]  # gamma Y^T g
            p1 = torch.linalg.solve_triangular(r, a, upper=True)  # R^-1 a
            yy_ordered = yy[:, order][:, :, order]
            middle = diagonal[..., None] * p1 + gamma[:, None, None] * torch.bmm(yy_ordered, p1)
            u = torch.linalg.solve_triangular(r.transpose(1, 2), middle - b, upper=False)
            u_slots, v_slots = torch.empty_like(u), torch.empty_like(p1)
            u_slots[:, order], v_slots[:, order] = u, -p1
            hg = (
                gamma[:, None] * g
                + torch.bmm(u_slots.transpose(1, 2), pairs_s)[:, 0]
                + gamma[:, None] * torch.bmm(v_slots.transpose(1, 2), pairs_y)[:, 0]
            )
            direction = -hg
        else:
            direction = -g
        slope = (g * direction).sum(1)
        steepest = ~informed | ~(slope < 0)
        polyak = (f / (g * g).sum(1).clamp_min(tiny))[:, None]
        direction = torch.where(steepest[:, None], -g * polyak, direction)
        direction = direction * active[:, None].to(x.dtype)
        slope = (g * direction).sum(1)

        # Backtracking line search on the Armijo condition, every sample with its own step.
        step = torch.ones(batch, **options)
        accepted = ~active
        x_new, f_new, g_new, errors_new = x.clone(), f.clone(), g.clone(), errors
        for _ in range(max_line_search):
            trial = x + step[:, None] * direction
            f_trial, g_trial, errors_trial = evaluate(trial.reshape(shape))
            used += 1
            ok = ~accepted & (f_trial <= f + armijo * step * slope)
            x_new = torch.where(ok[:, None], trial, x_new)
            f_new = torch.where(ok, f_trial, f_new)
            g_new = torch.where(ok[:, None], g_trial, g_new)
            if errors_trial is not None and errors_new is not None:
                errors_new = torch.where(ok, errors_trial, errors_new)
            accepted = accepted | ok
            if bool(accepted.all()) or used >= evaluations:
                break
            # Minimiser of the quadratic through f, the slope and f_trial, kept within [0.1, 0.5] x the step.
            curvature = 2 * (f_trial - f - slope * step)
            interpolated = torch.where(
                curvature > 0, -slope * step * step / curvature.clamp_min(tiny), 0.5 * step
            )
            interpolated = torch.nan_to_num(interpolated, nan=0.1, posinf=0.5, neginf=0.1)
            interpolated = torch.minimum(torch.maximum(interpolated, 0.1 * step), 0.5 * step)
            step = torch.where(accepted, step, interpolated)
        moved = accepted & active
        # A failed steepest-descent search means no progress is possible at this resolution: stop the sample.
        active = active & ~(~moved & steepest)

        # Store the new pair; a failed or curvature-free step restarts that sample's history instead.
        s_new, y_new = x_new - x, g_new - g
        curvature = (s_new * y_new).sum(1)
        good = moved & (curvature > 1e-10 * s_new.norm(dim=1) * y_new.norm(dim=1))
        if not bool(good.all()):
            reset = ~good & (stored > 0)  # (a sample with no stored pair has all-zero slots already)
            if bool(reset.any()):
                pairs_s[reset], pairs_y[reset], sy[reset], yy[reset] = 0.0, 0.0, 0.0, 0.0
                stored = stored.masked_fill(reset, 0)
            keep = good[:, None].to(x.dtype)
            s_new, y_new = s_new * keep, y_new * keep
        slot = iteration % memory
        pairs_s[:, slot], pairs_y[:, slot] = s_new, y_new
        sy[:, :, slot] = torch.bmm(pairs_s, y_new[:, :, None])[..., 0]  # s_i . y_new
        sy[:, slot, :] = torch.bmm(pairs_y, s_new[:, :, None])[..., 0]  # s_new . y_j
        yy_new = torch.bmm(pairs_y, y_new[:, :, None])[..., 0]
        yy[:, :, slot], yy[:, slot, :] = yy_new, yy_new
        gamma = torch.where(good, curvature / (y_new * y_new).sum(1).clamp_min(tiny), gamma)
        stored = torch.where(good, (stored + 1).clamp(max=memory), stored)
        iteration += 1
        x, f, g, errors = x_new, f_new, g_new, errors_new
    return x.reshape(shape).detach()
