"""Controlled motion generation: the one generation path of the library (text only,
joint control, objectives).

`generate_motion`, top to bottom:
  1. the base layer by confidence-based unmasking (`unmasking.unmask_base_layer`), through the control branch
     (the Logits Regularizer) when there are joint targets, with a per-step hook (`StepSteering`) that runs
     the per-step Logits Optimization and returns the control encoding of the next step;
  2. the residual layers (`unmasking.predict_residual_layers`);
  3. the optimisation of the final continuous latent, from the feature-space warm start when the schedule asks
     (`warm_start.py`);
  4. decoding to features and joints;
  5. the rig solve (`rig_solve.py`), when a rig is given: a rigid skeleton fitted to the decoded joints under
     the targets, the objective, foot contacts and the floor. The motion is generated at the canonical size
     and scaled to the rig's (targets and objective are the rig's, in metres).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor
from tqdm import tqdm

from maskcontrol.generation.logits_optimization import (
    DES_TEMPERATURE,
    des_embedding,
    optimize_latent,
    optimize_logits,
)
from maskcontrol.generation.objectives.base import for_rig_solve
from maskcontrol.generation.rig_solve import RigSolution, RigSolveConfig, solve_rig
from maskcontrol.generation.schedule import OptimizationSchedule, schedule_from_name
from maskcontrol.generation.targets import (
    ControlTensors,
    differenced_target_loss,
    joint_target_loss,
    max_target_error,
)
from maskcontrol.generation.unmasking import SamplingConfig, predict_residual_layers, unmask_base_layer
from maskcontrol.generation.warm_start import warm_start_latent
from maskcontrol.models.control_branch import ControlBranch, ControlledTransformer
from maskcontrol.models.tokenizer import MotionTokenizer
from maskcontrol.models.transformer import MaskedTransformer, ResidualTransformer
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.features import Normalizer, features_to_joints
from maskcontrol.motion.rig import Rig
from maskcontrol.padding import valid_mask
from maskcontrol.progress import progress_bar

Objective = Callable[[Tensor, Tensor], Tensor]  # (joints (B, T, 22, 3), lengths (B,)) -> per-sample loss (B,)
TargetLoss = Callable[[Tensor, ControlTensors], Tensor]  # (joints, control) -> per-sample loss (B,)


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
    features: Tensor  # (B, T, 263) de-normalised decoder output, zero after each length
    joints: (
        Tensor  # (B, T, 22, 3) metres, zero after each length: the rig's when solved, else `decoded_joints`
    )
    decoded_joints: Tensor  # (B, T, 22, 3) the decoder's joints (before the rig solve), canonical size
    # (B, N, Q) token ids sampled before the final-latent optimisation (-1 at pads): decoding them gives the
    # motion before that optimisation, not `joints` (which come from the optimised continuous latent).
    sampled_codes: Tensor
    lengths: Tensor  # (B,) frames
    rig_solution: RigSolution | None = None  # root, local rotations and contacts of the rig, when solved
    rig_solve_seconds: float = 0.0  # wall time of step 5 (0 without a rig), e.g. for with/without timings


def decode_latent(models: MotionModels, latent: Tensor, lengths: Tensor) -> tuple[Tensor, Tensor]:
    """Features (B, T, 263) and joints (B, T, 22, 3) from a latent (B, N, D); zero after each length."""
    features = models.normalizer.denormalize(models.tokenizer.decode_embedding(latent))
    features = features * valid_mask(lengths, features.shape[1])[..., None]
    return features, features_to_joints(features, lengths)


def decode_joints(models: MotionModels, lengths: Tensor, latent: Tensor) -> Tensor:
    """Joints (B, T, 22, 3) of a latent (B, N, D), for the optimisers' decode functions."""
    return decode_latent(models, latent, lengths)[1]


def guidance_loss(
    joints: Tensor,
    *,
    control: ControlTensors | None,
    objective: Objective | None,
    lengths: Tensor,
    target_loss: TargetLoss = joint_target_loss,
) -> Tensor:
    """Per-sample loss (B,) that Logits Optimization minimises: the joint-target loss plus the objective."""
    total = torch.zeros(joints.shape[0], device=joints.device, dtype=joints.dtype)
    if control is not None:
        total = total + target_loss(joints, control)
    if objective is not None:
        total = total + objective(joints, lengths)
    return total


@dataclass
class StepSteering:
    """The per-step hook of the unmasking loop (`unmasking.StepHook`): Logits Optimization of the step's
    logits (when the schedule asks), then the control encoding of the next step from the motion of the
    (optimised) logits (the Logits Regularizer reads the residual to the current motion)."""

    models: MotionModels
    schedule: OptimizationSchedule
    decode: Callable[[Tensor], Tensor]  # latent (B, N, D) -> joints (B, T, 22, 3)
    loss: Callable[[Tensor], Tensor] | None  # joints -> per-sample loss (B,), None: no optimisation
    error: Callable[[Tensor], Tensor] | None  # joints -> per-sample max target error (B,), for the early stop
    control: ControlTensors | None  # targets the control branch reads, None: no branch
    pad: Tensor  # (B, N) bool, padding tokens
    generator: torch.Generator | None
    bar: tqdm | None = None  # advanced by one per unmasking step

    def __call__(
        self, step: int, logits: Tensor, is_masked: Tensor, encoding: Tensor | None
    ) -> tuple[Tensor, Tensor | None]:
        codebook = self.models.tokenizer.codebook(0)  # (K, D)
        if self.loss is not None:
            logits = optimize_logits(
                logits,
                codebook,
                self.decode,
                self.loss,
                self.schedule.logits.at(step),
                tolerance=self.schedule.tolerance,
                error_fn=self.error,
                pad=self.pad,
                generator=self.generator,
            )
        if self.control is not None:
            with torch.no_grad():
                expected = des_embedding(logits, codebook, temperature=DES_TEMPERATURE)  # (B, N, D)
                encoding = control_encoding(
                    self.models.control_branch,
                    self.control,
                    self.decode(expected.masked_fill(self.pad[..., None], 0.0)),
                )
        if self.bar is not None:
            self.bar.update(1)
        return logits, encoding


def control_encoding(branch: ControlBranch, control: ControlTensors, current: Tensor) -> Tensor:
    """The control branch's encoding (B, N, D) of the targets against the current motion's
    joints (B, T, 22, 3)."""
    return branch.encode(branch.signal(control.targets, control.mask, current))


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
    rig: Rig | None = None,
    rig_solve: RigSolveConfig | None = None,
    generator: torch.Generator | None = None,
    progress: bool = False,
) -> GeneratedMotion:
    """Generate motions for text vectors `cond` (B, C) and lengths (B,) in frames (1..196; the tokens cover
    ceil(length / 4) x 4 frames, the motion is cut to its length).

    control: joint targets (frames padded to 4 * max tokens); objective: an extra differentiable loss on the
    joints. Without either, this is plain text-to-motion. `use_control_branch=False` skips the Logits
    Regularizer (ablation); a schedule of "none" skips Logits Optimization. `rig`: the skeleton of the rig
    solve (None: no rig solve, the decoder's joints are the result); `rig_solve`: its weights and budget.
    `progress`: a progress bar over the unmasking steps and the later stages (see `maskcontrol.progress`).
    """
    schedule = schedule_from_name(schedule)
    device = cond.device
    lengths = torch.as_tensor(lengths, device=device)
    if int(lengths.min()) < 1:
        raise ValueError(f"lengths must be positive, got {lengths.tolist()}")
    tokens = (lengths + sk.UNIT_LENGTH - 1) // sk.UNIT_LENGTH  # (B,) ceil(length / 4)
    num_tokens = int(tokens.max())
    frames = num_tokens * sk.UNIT_LENGTH
    pad = ~valid_mask(tokens, num_tokens)  # (B, N)
    if control is not None:
        if control.targets.shape[1] != frames:
            raise ValueError(f"control targets must have {frames} frames (4 x max tokens)")
        control = control.to(device).within(valid_mask(lengths, frames))
        if not bool(control.mask.any()):
            control = None
    # The model moves a canonical-size body: the rig's targets and objective are brought to that size.
    scale = rig.scale if rig is not None else 1.0
    # The rig solve's objective: library terms weighted by their `rig_solve_weight` (regions held harder).
    rig_control, rig_objective = control, (for_rig_solve(objective) if objective is not None else None)
    if scale != 1.0:
        if control is not None:
            control = ControlTensors(control.targets / scale, control.mask, control.weights)
        if objective is not None:
            objective = functools.partial(_scaled_objective, objective, scale)
    guided = control is not None or objective is not None
    decode = functools.partial(decode_joints, models, lengths)
    loss = functools.partial(guidance_loss, control=control, objective=objective, lengths=lengths)
    error = (
        functools.partial(max_target_error, control=control)
        if control is not None and objective is None
        else None
    )
    branch = models.control_branch if control is not None and use_control_branch else None

    sampling = sampling or SamplingConfig()
    if control is not None:
        sampling = sampling.under_joint_control()
    steps = sampling.steps
    bar = progress_bar(steps + 3, "generating", enabled=progress)  # + residual, latent, rig solve

    # 1. The base layer, through the control branch, with the per-step Logits Optimization.
    model: MaskedTransformer | ControlledTransformer = models.transformer
    encoding = None
    if branch is not None:
        model = ControlledTransformer(models.transformer, branch)
        with torch.no_grad():  # the first step sees the motion of the uniform (codebook mean) latent
            uniform = models.tokenizer.codebook(0).mean(0).expand(len(lengths), num_tokens, -1)
            encoding = control_encoding(branch, control, decode(uniform.masked_fill(pad[..., None], 0.0)))
    steering = None
    if guided or branch is not None:
        steering = StepSteering(
            models,
            schedule,
            decode,
            loss if guided else None,
            error,
            control if branch is not None else None,
            pad,
            generator,
            bar,
        )
    ids = unmask_base_layer(
        model, cond, tokens, sampling, control=encoding, step_hook=steering, generator=generator
    )  # (B, N)
    bar.update(steps if steering is None else 0)

    # 2. The residual layers.
    if models.residual is not None:
        codes = predict_residual_layers(models.residual, ids, cond, tokens, sampling, generator=generator)
    else:
        codes = ids[..., None]  # (B, N, 1)
    with torch.no_grad():
        latent = models.tokenizer.codes_to_embedding(codes)  # (B, N, D)
    bar.update(1)

    # 3. The final continuous latent.
    stage = schedule.latent.for_guidance(has_objective=objective is not None)
    if guided and stage.iterations > 0:
        if control is not None and stage.warm_start:
            latent = warm_start_latent(
                models.tokenizer,
                models.normalizer,
                latent,
                targets=control.targets,
                weights=control.masked_weights,
                pad=pad,
            )
        target_loss = differenced_target_loss if stage.differenced_residuals else joint_target_loss
        final_loss = functools.partial(
            guidance_loss, control=control, objective=objective, lengths=lengths, target_loss=target_loss
        )
        latent = optimize_latent(
            latent, decode, final_loss, stage, tolerance=schedule.tolerance, error_fn=error, pad=pad
        )

    bar.update(1)

    # 4. Decoding.
    with torch.no_grad():
        features, joints = decode_latent(models, latent.masked_fill(pad[..., None], 0.0), lengths)
    if rig is None:
        bar.close()
        return GeneratedMotion(features, joints, joints, codes, lengths)

    # 5. The rig solve, at the rig's size.
    started = time.perf_counter()
    solution = solve_rig(
        rig, joints * scale, features, lengths, control=rig_control, objective=rig_objective, config=rig_solve
    )
    seconds = time.perf_counter() - started
    bar.close()
    return GeneratedMotion(features, solution.joints, joints, codes, lengths, solution, seconds)


def _scaled_objective(objective: Objective, scale: float, joints: Tensor, lengths: Tensor) -> Tensor:
    """`objective` of canonical-size joints (B, T, 22, 3) as it reads them on a rig `scale` times larger."""
    return objective(joints * scale, lengths)
