"""Controlled motion generation: the one generation path of the library (text-only, joint control, objectives).

generate_motion
  1. base layer by confidence-based unmasking (`transformer.generate_base`, the one unmasking loop), through
     the control branch when one is given (the Logits Regularizer) and with a per-step hook that runs
     Logits Optimization and refreshes the control signal from the optimised logits;
  2. residual layers (`transformer.generate_residual`);
  3. optimisation of the final continuous latent (from a feature-space warm start, `warm_start.py`, when the
     schedule asks), then decoding to features and joints.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from maskcontrol.motion import skeleton as sk
from maskcontrol.models.config import _Config
from maskcontrol.models.control_branch import ControlBranch, ControlledTransformer, control_input
from maskcontrol.motion.features import Normalizer, features_to_joints
from maskcontrol.generation.guidance import (
    OptimizationSchedule,
    des_embedding,
    optimize_latent,
    optimize_logits,
    schedule_from_name,
)
from maskcontrol.models.tokenizer import MotionTokenizer
from maskcontrol.models.transformer import (
    MaskedTransformer,
    ResidualTransformer,
    generate_base,
    generate_residual,
    lengths_to_valid,
)
from maskcontrol.generation.warm_start import warm_start_latent

Objective = Callable[[Tensor, Tensor], Tensor]  # (joints (B, T, 22, 3), lengths (B,)) -> per-sample loss (B,)


@dataclass(frozen=True)
class SamplingConfig(_Config):
    """Sampling settings of the masked generative model (MoMask defaults)."""

    steps: int = 10  # unmasking steps of the base layer
    cond_scale: float = 4.0  # classifier-free guidance of the base layer
    residual_cond_scale: float = 5.0  # classifier-free guidance of the residual layers
    temperature: float = 1.0  # sampling temperature of the base layer
    topk_ratio: float = 0.9  # keep the top (1 - ratio) K codes when sampling
    gumbel: bool = False  # Gumbel-argmax instead of categorical sampling in the base layer

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError("steps must be >= 1")
        if self.temperature <= 0:
            raise ValueError("temperature must be positive")


@dataclass
class ControlTensors:
    """Batched joint control: targets (B, T, 22, 3) metres, mask (B, T, 22) bool, weights (B, T, 22)."""

    targets: Tensor
    mask: Tensor
    weights: Tensor

    def to(self, device: torch.device) -> ControlTensors:
        return ControlTensors(self.targets.to(device), self.mask.to(device), self.weights.to(device))


@dataclass
class MotionModels:
    """The frozen networks generation needs."""

    tokenizer: MotionTokenizer
    transformer: MaskedTransformer
    residual: ResidualTransformer | None
    normalizer: Normalizer
    control_branch: ControlBranch | None = None


@dataclass
class GeneratedMotion:
    features: Tensor  # (B, T, 263) de-normalised, zero after each length
    joints: Tensor  # (B, T, 22, 3) metres, zero after each length
    codes: Tensor  # (B, N, Q) token ids, -1 at pads
    lengths: Tensor  # (B,) frames


def joint_target_loss(joints: Tensor, control: ControlTensors) -> Tensor:
    """Per-sample weighted masked MSE (B,): sum w (pred - target)^2 / (3 sum w) (the authors' `get_loss`)."""
    w = (control.weights * control.mask.to(control.weights.dtype))[..., None]  # (B, T, 22, 1)
    squared = ((joints - control.targets) ** 2 * w).sum(dim=(1, 2, 3))
    return squared / (3 * w.sum(dim=(1, 2, 3))).clamp_min(1e-8)


def differenced_target_loss(joints: Tensor, control: ControlTensors, absolute_weight: float = 0.03) -> Tensor:
    """Per-sample loss (B,) on joint targets whose residuals are differenced along each joint's controlled frames.

    With r(t) = pred - target at a joint's controlled frames t_1 < t_2 < ..., the terms are r(t_1) and
    r(t_k) - r(t_{k-1}), plus `absolute_weight` x every r(t): zero exactly where `joint_target_loss` is, but a
    difference only depends on the frames between its two targets, while a position integrates the root
    velocities of every earlier frame, so the least-squares problem is much better conditioned. Weighted and
    normalised as `joint_target_loss`.
    """
    mask = control.mask  # (B, T, 22)
    w = (control.weights * mask.to(control.weights.dtype))[..., None]  # (B, T, 22, 1)
    residual = joints - control.targets  # (B, T, 22, 3)
    frames = torch.arange(mask.shape[1], device=mask.device)[None, :, None].expand_as(mask)
    last = torch.where(mask, frames, torch.full_like(frames, -1)).cummax(dim=1).values  # latest controlled <= t
    previous = torch.cat([torch.full_like(last[:, :1], -1), last[:, :-1]], dim=1)  # latest controlled < t
    earlier = torch.gather(residual, 1, previous.clamp_min(0)[..., None].expand_as(residual))
    difference = residual - earlier * (previous >= 0)[..., None].to(residual.dtype)
    squared = ((difference ** 2 + absolute_weight * residual ** 2) * w).sum(dim=(1, 2, 3))
    return squared / (3 * w.sum(dim=(1, 2, 3))).clamp_min(1e-8)


def max_target_error(joints: Tensor, control: ControlTensors) -> Tensor:
    """Largest distance (B,) in metres between a controlled joint and its target; 0 without targets."""
    distance = (joints - control.targets).norm(dim=-1)  # (B, T, 22)
    return distance.masked_fill(~control.mask, 0.0).flatten(1).max(dim=1).values


def decode_latent(models: MotionModels, latent: Tensor, lengths: Tensor) -> tuple[Tensor, Tensor]:
    """Features (B, T, 263) and joints (B, T, 22, 3) from a latent (B, N, D); zero after each length."""
    features = models.normalizer.denormalize(models.tokenizer.decode_embedding(latent))
    valid = (torch.arange(features.shape[1], device=features.device)[None] < lengths[:, None])[..., None]
    return features * valid, features_to_joints(features, lengths)


def generate_motion(
    models: MotionModels,
    cond: Tensor,
    lengths: Tensor,
    *,
    control: ControlTensors | None = None,
    objective: Objective | None = None,
    sampling: SamplingConfig | None = None,
    schedule: OptimizationSchedule | str = "fast",
    use_control_branch: bool = True,
    generator: torch.Generator | None = None,
) -> GeneratedMotion:
    """Generate motions for text vectors `cond` (B, C) and lengths (B,) in frames (multiples of 4, 4..196).

    control: joint targets (frames padded to 4 * max tokens); objective: an extra differentiable loss on the
    joints. Without either, this is plain text-to-motion. `use_control_branch=False` skips the Logits
    Regularizer (ablation); a schedule of "none" skips Logits Optimization.
    """
    sampling = sampling or SamplingConfig()
    schedule = schedule_from_name(schedule)
    device = cond.device
    lengths = torch.as_tensor(lengths, device=device)
    if bool((lengths % sk.UNIT_LENGTH != 0).any()) or int(lengths.min()) < sk.UNIT_LENGTH:
        raise ValueError(f"lengths must be positive multiples of {sk.UNIT_LENGTH} frames, got {lengths.tolist()}")
    tokens = lengths // sk.UNIT_LENGTH
    num_tokens = int(tokens.max())
    frames = num_tokens * sk.UNIT_LENGTH
    pad = ~lengths_to_valid(tokens, num_tokens)  # (B, N)
    if control is not None:
        control = control.to(device)
        if control.targets.shape[1] != frames:
            raise ValueError(f"control targets must have {frames} frames (4 x max tokens)")
        control = ControlTensors(control.targets, control.mask & _frame_valid(lengths, frames)[..., None],
                                 control.weights)
        if not bool(control.mask.any()):
            control = None

    def loss_on(target_loss: Callable[[Tensor, ControlTensors], Tensor]) -> Callable[[Tensor], Tensor]:
        def loss(joints: Tensor) -> Tensor:  # per-sample loss (B,) of joints (B, T, 22, 3)
            total = torch.zeros(joints.shape[0], device=device, dtype=joints.dtype)
            if control is not None:
                total = total + target_loss(joints, control)
            if objective is not None:
                total = total + objective(joints, lengths)
            return total
        return loss

    loss_fn = loss_on(joint_target_loss)
    final_loss_fn = loss_on(  # the final latent's loss
        functools.partial(differenced_target_loss, absolute_weight=schedule.absolute_weight)
        if schedule.differenced_residuals else joint_target_loss)

    error_fn = (lambda joints: max_target_error(joints, control)) if control is not None and objective is None else None
    guided = control is not None or objective is not None
    codebook = models.tokenizer.codebook(0)  # (K, D)

    def decode_joints(latent: Tensor) -> Tensor:
        return decode_latent(models, latent, lengths)[1]

    model: MaskedTransformer | ControlledTransformer = models.transformer
    controlled = control is not None and use_control_branch and models.control_branch is not None
    if controlled:
        model = ControlledTransformer(models.transformer, models.control_branch)
        with torch.no_grad():
            uniform = codebook.mean(0).expand(len(lengths), num_tokens, -1).masked_fill(pad[..., None], 0.0)
            model.set_signal(control_input(control.targets, control.mask, decode_joints(uniform),
                                           models.control_branch.config.joints))

    def hook(step: int, logits: Tensor, ids: Tensor, is_masked: Tensor) -> Tensor:
        if guided:
            logits = optimize_logits(
                logits, codebook, decode_joints, loss_fn, schedule.iterations_at(step), schedule,
                error_fn=error_fn, pad=pad, generator=generator,
            )
        if controlled:
            with torch.no_grad():
                current = des_embedding(logits, codebook, temperature=schedule.temperature).masked_fill(
                    pad[..., None], 0.0)
                model.set_signal(control_input(control.targets, control.mask, decode_joints(current),
                                               models.control_branch.config.joints))
        return logits

    with torch.no_grad():
        ids = generate_base(
            model, cond, tokens, steps=sampling.steps, cond_scale=sampling.cond_scale,
            temperature=sampling.temperature, topk_ratio=sampling.topk_ratio, gumbel=sampling.gumbel,
            generator=generator, logits_hook=hook if (guided or controlled) else None,
        )
        if models.residual is not None:
            codes = generate_residual(
                models.residual, ids, cond, tokens, cond_scale=sampling.residual_cond_scale,
                topk_ratio=sampling.topk_ratio, generator=generator,
            )
        else:
            codes = ids[..., None]
        latent = models.tokenizer.codes_to_embedding(codes)  # (B, N, D)
    if guided and schedule.final_iterations > 0:
        joint_counts = control.mask.any(dim=1).sum(-1) if control is not None else torch.ones_like(lengths)  # (B,)
        budgets = schedule.final_budgets(joint_counts)
        if control is not None and schedule.warm_start:
            latent = warm_start_latent(
                models.tokenizer, models.normalizer, latent, schedule, targets=control.targets,
                weights=control.weights * control.mask.to(control.weights.dtype), pad=pad)
        latent = optimize_latent(latent, decode_joints, final_loss_fn, int(budgets.max()), schedule,
                                 error_fn=error_fn, pad=pad, budgets=budgets)
    with torch.no_grad():
        features, joints = decode_latent(models, latent.masked_fill(pad[..., None], 0.0), lengths)
    return GeneratedMotion(features=features, joints=joints, codes=codes, lengths=lengths)


def _frame_valid(lengths: Tensor, frames: int) -> Tensor:
    return torch.arange(frames, device=lengths.device)[None] < lengths[:, None]  # (B, T)
