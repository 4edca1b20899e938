"""Differentiable Expectation Sampling (DES) and the two stages of inference-time Logits Optimization.

DES turns logits (B, N, K) over the base codebook into an expected code embedding
    e = softmax((logits + g) / tau) @ codebook_0,   g ~ Gumbel(0, 1) (the authors' relaxed sampling),
so a loss on joints decoded from e (decoder -> de-normalise -> recover_from_ric) has a gradient with respect
to the logits. `optimize_logits` runs Adam on the logits of one unmasking step; `optimize_latent` optimises
the final continuous latent (the sum of all quantizer layers' embeddings) directly, with AdamW as the authors
do or with the batched L-BFGS (the objective is a deterministic, smooth least-squares problem there).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor

from maskcontrol.generation.optimizers import minimize_adam, minimize_lbfgs
from maskcontrol.generation.schedule import LatentOptimization
from maskcontrol.models.gumbel import gumbel_noise

DES_TEMPERATURE = 1.0  # softmax temperature of DES (the authors')

# loss_fn(joints (B, T, 22, 3)) -> per-sample loss (B,)
LossFn = Callable[[Tensor], Tensor]
# decode_fn(latent (B, N, D)) -> joints (B, T, 22, 3)
DecodeFn = Callable[[Tensor], Tensor]
# error_fn(joints (B, T, 22, 3)) -> per-sample max target error (B,) in metres, for the early stop
ErrorFn = Callable[[Tensor], Tensor]


def des_embedding(
    logits: Tensor,
    codebook: Tensor,
    *,
    temperature: float = DES_TEMPERATURE,
    gumbel: bool = False,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Expected code embedding (B, N, D) of logits (B, N, K) over a (K, D) codebook; fresh Gumbel noise on
    the logits first when `gumbel`."""
    scores = logits + gumbel_noise(logits, generator) if gumbel else logits
    return F.softmax(scores / temperature, dim=-1) @ codebook


def _objective(
    decode_fn: DecodeFn, loss_fn: LossFn, error_fn: ErrorFn | None, embed: Callable[[Tensor], Tensor]
):
    def objective(variable: Tensor) -> tuple[Tensor, Tensor | None]:
        joints = decode_fn(embed(variable))  # (B, T, 22, 3)
        errors = error_fn(joints.detach()) if error_fn is not None else None
        return loss_fn(joints), errors

    return objective


def optimize_logits(
    logits: Tensor,
    codebook: Tensor,
    decode_fn: DecodeFn,
    loss_fn: LossFn,
    iterations: int,
    *,
    tolerance: float = 0.0,
    error_fn: ErrorFn | None = None,
    pad: Tensor | None = None,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Logits (B, N, K) after `iterations` Adam steps on loss_fn(decode_fn(DES(logits))), with fresh Gumbel
    noise at every iteration. pad: (B, N) bool, positions whose embedding is forced to zero (padding)."""
    if iterations <= 0:
        return logits

    def embed(variable: Tensor) -> Tensor:
        embedding = des_embedding(variable, codebook, gumbel=True, generator=generator)  # (B, N, D)
        return embedding if pad is None else embedding.masked_fill(pad[..., None], 0.0)

    objective = _objective(decode_fn, loss_fn, error_fn, embed)
    return minimize_adam(logits, objective, iterations, tolerance=tolerance)


def optimize_latent(
    latent: Tensor,
    decode_fn: DecodeFn,
    loss_fn: LossFn,
    stage: LatentOptimization,
    *,
    tolerance: float = 0.0,
    error_fn: ErrorFn | None = None,
    pad: Tensor | None = None,
) -> Tensor:
    """The continuous latent (B, N, D) after the stage's optimiser (`stage.iterations` AdamW iterations, or
    L-BFGS objective evaluations) on loss_fn(decode_fn(latent)); zero at `pad` (B, N) throughout."""
    if stage.iterations <= 0:
        return latent

    def embed(variable: Tensor) -> Tensor:
        return variable if pad is None else variable.masked_fill(pad[..., None], 0.0)

    objective = _objective(decode_fn, loss_fn, error_fn, embed)
    minimize = minimize_lbfgs if stage.optimizer == "lbfgs" else minimize_adam
    return minimize(latent, objective, stage.iterations, tolerance=tolerance)
