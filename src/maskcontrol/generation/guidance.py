"""Differentiable Expectation Sampling (DES) and inference-time Logits Optimization.

DES turns logits (B, N, K) over the base codebook into an expected code embedding
    e = softmax((logits + g) / tau) @ codebook_0,   g ~ Gumbel(0, 1) (relaxed; optional straight-through),
so a loss on joints decoded from e (decoder -> de-normalise -> recover_from_ric) has a gradient with respect to
the logits. Logits Optimization runs Adam on the logits of each unmasking step, and at the end on the continuous
latent (the sum of all quantizer layers' embeddings) directly: with AdamW as the authors do, or with a batched
L-BFGS (`final_optimizer="lbfgs"`, our default "fast" schedule), which reaches a lower error in ~40 decoder
passes than AdamW in 600 (the objective is a deterministic, smooth least-squares problem). Everything here is a
pure function of tensors and callables; no model state.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from maskcontrol.models.config import _Config
from maskcontrol.errors import InputError

# loss_fn(joints (B, T, 22, 3)) -> per-sample loss (B,)
LossFn = Callable[[Tensor], Tensor]
# decode_fn(latent (B, N, D)) -> joints (B, T, 22, 3)
DecodeFn = Callable[[Tensor], Tensor]


FINAL_OPTIMIZERS = ("adam", "lbfgs")


@dataclass(frozen=True)
class OptimizationSchedule(_Config):
    """How much Logits Optimization to run during controlled generation."""

    step_iterations: tuple[int, ...] = (100,) * 10  # Adam iterations on the logits at each unmasking step
    final_iterations: int = 600  # Adam iterations on the final continuous latent
    # Added to a sample's final_iterations for each controlled joint beyond its first: joints that must agree
    # (feet, wrists and head together) take more iterations to meet than one pelvis path.
    iterations_per_extra_joint: int = 0
    lr: float = 6e-2  # Adam learning rate (logits and latent)
    betas: tuple[float, float] = (0.5, 0.9)  # AdamW betas (the authors')
    weight_decay: float = 1e-6  # AdamW weight decay
    temperature: float = 1.0  # DES softmax temperature
    gumbel: bool = True  # add fresh Gumbel noise in DES at every iteration (the authors' relaxed sampling)
    straight_through: bool = False  # DES forward uses the hard argmax code, gradient of the soft one
    tolerance: float = 0.0  # metres: a sample stops once every target is this close (0: never stop early)
    check_every: int = 10  # iterations between tolerance checks (Adam; L-BFGS checks after every step)
    # Optimiser of the final latent: "adam" (AdamW, the authors') or "lbfgs" (batched L-BFGS with a per-sample
    # Armijo line search; final_iterations then counts objective evaluations, i.e. decoder forward+backward
    # passes, the same cost unit as an Adam iteration).
    final_optimizer: str = "adam"
    lbfgs_history: int = 10  # curvature pairs kept per sample by L-BFGS
    # Start the final latent from the sampled one moved by an exact feature-space edit toward the joint targets,
    # as the tokenizer's encoder sees it (`warm_start.py`); the edit's bump width in frames and ridge penalty.
    warm_start: bool = False
    warm_start_width: float = 3.0
    warm_start_ridge: float = 1e-2
    # Final-latent loss on joint targets: plain residuals, or residuals differenced along each joint's
    # controlled frames plus `absolute_weight` x the plain ones (`sampling.differenced_target_loss`): the same
    # solutions, better conditioned (a position integrates every earlier root velocity).
    differenced_residuals: bool = False
    absolute_weight: float = 0.03

    def __post_init__(self) -> None:
        object.__setattr__(self, "step_iterations", tuple(int(i) for i in self.step_iterations))
        object.__setattr__(self, "betas", tuple(self.betas))
        counts = (*self.step_iterations, self.final_iterations, self.iterations_per_extra_joint)
        if any(i < 0 for i in counts):
            raise ValueError("iterations must be non-negative")
        if self.lr <= 0 or self.temperature <= 0:
            raise ValueError("lr and temperature must be positive")
        if self.tolerance < 0 or self.check_every <= 0:
            raise ValueError("tolerance must be >= 0 and check_every positive")
        if self.final_optimizer not in FINAL_OPTIMIZERS:
            raise ValueError(f"final_optimizer must be one of {', '.join(FINAL_OPTIMIZERS)}, "
                             f"got {self.final_optimizer!r}")
        if self.lbfgs_history < 1:
            raise ValueError("lbfgs_history must be >= 1")
        if self.warm_start_width <= 0 or self.warm_start_ridge <= 0 or self.absolute_weight < 0:
            raise ValueError("warm_start_width and warm_start_ridge must be positive, absolute_weight >= 0")

    def iterations_at(self, step: int) -> int:
        if not self.step_iterations:
            return 0
        return self.step_iterations[min(step, len(self.step_iterations) - 1)]

    def final_budgets(self, controlled_joints: Tensor) -> Tensor:
        """Final-latent iterations per sample (B,) for the number of controlled joints of each sample (B,)."""
        extra = (controlled_joints - 1).clamp_min(0)
        return self.final_iterations + self.iterations_per_extra_joint * extra


SCHEDULES: dict[str, OptimizationSchedule] = {
    # The authors' setting: 10 steps x 100 iterations + 600 on the latent (~1600 decoder passes per motion).
    "paper": OptimizationSchedule(),
    # Our default: no per-step logits optimisation; the final latent by batched L-BFGS, at most 40 decoder
    # passes (40x fewer than "paper"), each sample stopping once every target is within 1 cm, on differenced
    # residuals, from a feature-space warm start (an exact linear solve, no decoder). Measured with
    # `maskcontrol bench` (BENCHMARKS.md): average control error lower than "paper"'s on every case.
    "fast": OptimizationSchedule(
        step_iterations=(0,), final_iterations=40, final_optimizer="lbfgs", lbfgs_history=30, tolerance=0.01,
        warm_start=True, differenced_residuals=True,
    ),
    # Like "fast" with a 7.5x larger L-BFGS budget: for dense or many-joint control where 40 passes run out before
    # every target is within 1 cm (sparse control stops as early as with "fast").
    "accurate": OptimizationSchedule(
        step_iterations=(0,), final_iterations=300, final_optimizer="lbfgs", lbfgs_history=30, tolerance=0.01,
        warm_start=True, differenced_residuals=True,
    ),
    # Control branch only (the ablation "without logits optimization").
    "none": OptimizationSchedule(step_iterations=(0,), final_iterations=0),
}


def schedule_from_name(name: str | OptimizationSchedule) -> OptimizationSchedule:
    if isinstance(name, OptimizationSchedule):
        return name
    if name not in SCHEDULES:
        raise InputError(f"unknown schedule {name!r}; expected one of {', '.join(SCHEDULES)}")
    return SCHEDULES[name]


def des_embedding(
    logits: Tensor,
    codebook: Tensor,
    *,
    temperature: float = 1.0,
    gumbel: bool = False,
    straight_through: bool = False,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Expected code embedding (B, N, D) of logits (B, N, K) over a (K, D) codebook."""
    scores = logits
    if gumbel:
        u = torch.rand(logits.shape, generator=generator, device=logits.device, dtype=logits.dtype)
        scores = logits - torch.log(-torch.log(u.clamp(1e-20, 1.0 - 1e-7)))
    probs = F.softmax(scores / temperature, dim=-1)
    if straight_through:
        hard = F.one_hot(probs.argmax(-1), probs.shape[-1]).to(probs.dtype)
        probs = hard + probs - probs.detach()
    return probs @ codebook


def _within_tolerance(errors: Tensor | None, tolerance: float) -> Tensor | None:
    if errors is None or tolerance <= 0:
        return None
    return errors <= tolerance


def _budgets(iterations: int, budgets: Tensor | None, batch: int, device: torch.device) -> Tensor:
    if budgets is None:
        return torch.full((batch,), iterations, dtype=torch.long, device=device)
    return torch.as_tensor(budgets, device=device).long().clamp(0, iterations)  # (B,)


def _adam(
    variable: Tensor,
    objective: Callable[[Tensor], tuple[Tensor, Tensor | None]],
    iterations: int,
    schedule: OptimizationSchedule,
    budgets: Tensor | None = None,
) -> Tensor:
    """Minimise objective(variable) -> (per-sample loss (B,), per-sample max error (B,) or None) with AdamW.

    Samples whose max error is within the schedule's tolerance, or whose own budget (B,) of iterations is
    spent, stop moving; all stop when every sample does.
    """
    variable = variable.detach().clone().requires_grad_(True)
    optimizer = torch.optim.AdamW([variable], lr=schedule.lr, betas=schedule.betas,
                                  weight_decay=schedule.weight_decay)
    budgets = _budgets(iterations, budgets, variable.shape[0], variable.device)
    active = torch.ones(variable.shape[0], dtype=torch.bool, device=variable.device)
    for iteration in range(int(budgets.max()) if len(budgets) else 0):
        active = active & (budgets > iteration)
        with torch.enable_grad():
            loss, errors = objective(variable)
            if iteration % schedule.check_every == 0:
                done = _within_tolerance(errors, schedule.tolerance)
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
    objective: Callable[[Tensor], tuple[Tensor, Tensor | None]],
    evaluations: int,
    schedule: OptimizationSchedule,
    budgets: Tensor | None = None,
    *,
    armijo: float = 1e-4,
    max_line_search: int = 6,
) -> Tensor:
    """Minimise objective(variable) -> (per-sample loss (B,), per-sample max error (B,) or None) with L-BFGS.

    Batched but per sample: every sample has its own curvature history, search direction and step length (the
    samples of a batch are independent problems; one shared L-BFGS on the summed loss would mix their
    curvatures). Each objective evaluation (one batched forward + backward) counts against `evaluations`, and
    a sample stops once its own budget (B,) of evaluations is spent (the batch runs to the largest budget).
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

    budgets = _budgets(evaluations, budgets, batch, x.device)
    evaluations = int(budgets.max()) if batch else 0
    if evaluations <= 0:
        return x
    f, g, errors = evaluate(x)
    used = 1
    x = x.reshape(batch, -1)
    size, memory = x.shape[1], schedule.lbfgs_history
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
        done = _within_tolerance(errors, schedule.tolerance)
        if done is not None:
            active = active & ~done
        active = active & torch.isfinite(f) & (budgets > used)
        if used >= evaluations or not bool(active.any()):
            break
        informed = stored > 0
        if bool(informed.any()):
            # Chronological order of the ring slots, oldest first; R = upper triangle of S^T Y in that order.
            order = (torch.arange(memory, device=x.device) + iteration) % memory
            sy_ordered = sy[:, order][:, :, order]
            diagonal = torch.diagonal(sy_ordered, dim1=1, dim2=2)
            r = torch.triu(sy_ordered, diagonal=1) + torch.diag_embed(torch.where(diagonal > 0, diagonal, 1.0))
            a = torch.bmm(pairs_s, g[:, :, None])[:, order]  # (B, m, 1) S^T g
            b = gamma[:, None, None] * torch.bmm(pairs_y, g[:, :, None])[:, order]  # gamma Y^T g
            p1 = torch.linalg.solve_triangular(r, a, upper=True)  # R^-1 a
            yy_ordered = yy[:, order][:, :, order]
            middle = diagonal[..., None] * p1 + gamma[:, None, None] * torch.bmm(yy_ordered, p1)
            u = torch.linalg.solve_triangular(r.transpose(1, 2), middle - b, upper=False)
            u_slots, v_slots = torch.empty_like(u), torch.empty_like(p1)
            u_slots[:, order], v_slots[:, order] = u, -p1
            hg = (gamma[:, None] * g + torch.bmm(u_slots.transpose(1, 2), pairs_s)[:, 0]
                  + gamma[:, None] * torch.bmm(v_slots.transpose(1, 2), pairs_y)[:, 0])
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
            interpolated = torch.where(curvature > 0, -slope * step * step / curvature.clamp_min(tiny),
                                       0.5 * step)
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


def optimize_logits(
    logits: Tensor,
    codebook: Tensor,
    decode_fn: DecodeFn,
    loss_fn: LossFn,
    iterations: int,
    schedule: OptimizationSchedule,
    *,
    error_fn: Callable[[Tensor], Tensor] | None = None,
    pad: Tensor | None = None,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Logits (B, N, K) after `iterations` Adam steps on loss_fn(decode_fn(DES(logits))).

    pad: (B, N) bool, positions whose embedding is forced to zero (padding). error_fn(joints) -> (B,) max target
    error in metres, for early stopping.
    """
    if iterations <= 0:
        return logits

    def objective(variable: Tensor) -> tuple[Tensor, Tensor | None]:
        embedding = des_embedding(
            variable, codebook, temperature=schedule.temperature, gumbel=schedule.gumbel,
            straight_through=schedule.straight_through, generator=generator,
        )
        if pad is not None:
            embedding = embedding.masked_fill(pad[..., None], 0.0)
        joints = decode_fn(embedding)
        errors = error_fn(joints.detach()) if error_fn is not None else None
        return loss_fn(joints), errors

    return _adam(logits, objective, iterations, schedule)


def optimize_latent(
    latent: Tensor,
    decode_fn: DecodeFn,
    loss_fn: LossFn,
    iterations: int,
    schedule: OptimizationSchedule,
    *,
    error_fn: Callable[[Tensor], Tensor] | None = None,
    pad: Tensor | None = None,
    budgets: Tensor | None = None,
) -> Tensor:
    """The continuous latent (B, N, D) after `iterations` steps of the schedule's final optimiser (AdamW
    iterations, or L-BFGS objective evaluations) on loss_fn(decode_fn(latent)); `budgets` (B,) caps each
    sample's own steps (at most `iterations`)."""
    if iterations <= 0:
        return latent

    def objective(variable: Tensor) -> tuple[Tensor, Tensor | None]:
        if pad is not None:
            variable = variable.masked_fill(pad[..., None], 0.0)
        joints = decode_fn(variable)
        errors = error_fn(joints.detach()) if error_fn is not None else None
        return loss_fn(joints), errors

    if schedule.final_optimizer == "lbfgs":
        return minimize_lbfgs(latent, objective, iterations, schedule, budgets)
    return _adam(latent, objective, iterations, schedule, budgets)
