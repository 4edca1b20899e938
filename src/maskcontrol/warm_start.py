"""Warm start of the final-latent optimisation: edit the decoded motion in feature space, then encode it.

The joints are read from a few feature channels only (root velocity and height, and the root-relative joint
positions `ric`), so a smooth edit of those channels that brings the controlled joints to their targets is found
with the kinematics alone, without the decoder: L-BFGS over the weights of Gaussian bumps centred at the token
rate (one bump per token, `width` frames wide), about 5x cheaper per evaluation than a decoder pass. The edited
motion's local-velocity channels are made to agree with its joints, and the tokenizer's encoder maps it to a
continuous latent near the motion manifold. The edit is not kept as such (the encoder does not reproduce it
exactly: the root path drifts), but the final-latent L-BFGS starting there reaches a lower error in the same
number of decoder passes than from the sampled tokens (BENCHMARKS.md, "What was tried").
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from . import features as F
from .features import Normalizer
from .guidance import OptimizationSchedule, minimize_lbfgs
from .tokenizer import MotionTokenizer

# Channels the kinematics (`features_to_joints`) read besides the root's yaw rate, which the edit leaves alone.
EDITABLE_CHANNELS = torch.cat([torch.arange(group.start, group.stop)
                               for group in (F.ROOT_LIN_VEL, F.ROOT_HEIGHT, F.RIC)])


def bump_basis(frames: int, centres: int, width: float) -> Tensor:
    """(frames, centres) Gaussian bumps of std `width` frames, centres evenly spread over the frames."""
    t = torch.arange(frames, dtype=torch.float32)[:, None]
    centre = torch.linspace(0, frames - 1, centres)[None]
    return torch.exp(-0.5 * ((t - centre) / width) ** 2)


def edit_features(
    features: Tensor,
    loss_fn: Callable[[Tensor], Tensor],
    lengths: Tensor,
    schedule: OptimizationSchedule,
    *,
    centres: int,
    error_fn: Callable[[Tensor], Tensor] | None = None,
) -> Tensor:
    """Features (B, T, 263) plus the smooth edit of the root and ric channels that minimises
    loss_fn(joints (B, T, 22, 3)) -> (B,), found by `schedule.warm_start_evaluations` L-BFGS evaluations."""
    basis = bump_basis(features.shape[1], centres, schedule.warm_start_width).to(features)  # (T, M)
    channels = EDITABLE_CHANNELS.to(features.device)

    def edited(weights: Tensor) -> Tensor:  # weights (B, M, C) -> features (B, T, 263)
        return features.index_add(2, channels, torch.einsum("tm,bmc->btc", basis, weights))

    def objective(weights: Tensor) -> tuple[Tensor, Tensor | None]:
        joints = F.features_to_joints(edited(weights), lengths)
        return loss_fn(joints), error_fn(joints.detach()) if error_fn is not None else None

    start = features.new_zeros(features.shape[0], centres, len(channels))
    weights = minimize_lbfgs(start, objective, schedule.warm_start_evaluations, schedule)
    return edited(weights).detach()


def warm_start_latent(
    tokenizer: MotionTokenizer,
    normalizer: Normalizer,
    latent: Tensor,
    lengths: Tensor,
    loss_fn: Callable[[Tensor], Tensor],
    schedule: OptimizationSchedule,
    *,
    pad: Tensor | None = None,
    error_fn: Callable[[Tensor], Tensor] | None = None,
) -> Tensor:
    """A start (B, N, D) for the final-latent optimisation: `latent` (B, N, D) decoded, edited in feature space
    toward loss_fn's targets, and encoded again; zero at `pad` (B, N)."""
    with torch.no_grad():
        decoded = normalizer.denormalize(tokenizer.decode_embedding(latent))  # (B, T, 263)
    edited = F.with_consistent_velocities(
        edit_features(decoded, loss_fn, lengths, schedule, centres=latent.shape[1], error_fn=error_fn))
    with torch.no_grad():
        start = tokenizer.encode_latent(normalizer.normalize(edited))  # (B, N, D)
    return start if pad is None else start.masked_fill(pad[..., None], 0.0)
