"""The rig solve: the last stage of generation, a rigid skeleton fitted to the generated motion
under the constraints.

The generated joints come from the model's root-relative positions, whose bone lengths change from frame to
frame. The rig solve finds the root translation (B, T, 3) and the local joint rotations (B, T, 22, 6D) of a
rigid skeleton (`motion.rig.Rig`) by batched L-BFGS on
  - staying close to the generated joints (positions and frame-to-frame velocities), with each foot held
    still over each of its contact runs (`planted_reference`),
  - the joint targets (the same loss as Logits Optimization) and the objective,
  - feet planted where they are in contact (the model's foot-contact channels, with the foot near the floor
    and not plainly stepping): no horizontal foot motion between two contact frames,
  - no joint below the floor,
  - smoothness (joint accelerations),
starting from an inverse-kinematics fit of the rig to that planted copy, in variables scaled by the
skeleton's levers (`variable_scales`). It is the constraint-aware cleanup production motion tools run after
sampling, done with our differentiable kinematics: every file written from its result (BVH, npz, joints,
features) is one rigid, planted, on-target motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from maskcontrol.generation.control import ControlSignal, stack_controls
from maskcontrol.generation.optimizers import minimize_lbfgs
from maskcontrol.generation.targets import ControlTensors, joint_target_loss, max_target_error
from maskcontrol.models.config import Config
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.feature_layout import FOOT_CONTACT
from maskcontrol.motion.features import joints_to_features
from maskcontrol.motion.quaternion import cont6d_to_matrix, matrix_to_cont6d
from maskcontrol.motion.rig import Rig, RigMotion, fit_rig, forward_kinematics
from maskcontrol.padding import valid_mask

# The joints of the foot-contact channels, in their order [left ankle, left foot, right ankle, right foot].
CONTACT_JOINTS = (*sk.FOOT_CONTACT_JOINTS_LEFT, *sk.FOOT_CONTACT_JOINTS_RIGHT)
# A contact joint counts as on the ground below these heights (m; ankle, foot, ankle, foot) on a
# canonical-size rig: the 95th percentile of the real clip 000612's contact frames is 0.08 m for the ankles,
# 0.04 m for the toes.
CONTACT_HEIGHTS = (0.10, 0.06, 0.10, 0.06)
# ... and moves slower than this (m/s, horizontal, on a canonical-size rig): a foot the model moves faster is
# stepping, whatever its contact channel says.
CONTACT_SPEED = 2.5
# Added to every joint's lever (m^2 on a canonical-size rig) in `variable_scales`, so that joints that move
# no other joint (hands, toes, head) get a finite scale (a floor of 1.0 moves them less: on the bench's
# inputs, 45 evaluations, 0.030 / 0.088 / 0.32 cm instead of 0.008 / 0.081 / 0.27, foot skating about the
# same).
LEVER_FLOOR = 0.1
# The target polish's damping (scaled variables, m^2) and the longest step it takes at a frame (in the scaled
# variables, about metres of skeleton motion): a target the rig cannot reach gets a bounded step, not a limb
# thrown out of the motion.
POLISH_DAMPING = 1e-4
POLISH_MAX_STEP = 0.3
# A motion's polish stops once each of its targeted coordinates is this close to its target (m): most
# motions are there after 3 steps, a few (a wrist target against planted feet) need more. At 1e-5 / 1e-6 the
# bench's six joints were 1.1e-4 / 9.6e-5 cm off on average (`paper` 6.1e-5 / 5.3e-5 in the same runs), the
# largest error the same (0.039 cm: one target that 10 steps do not close); 1e-6 costs 5 % more solve time.
POLISH_TOLERANCE = 1e-6


@dataclass(frozen=True)
class RigSolveConfig(Config):
    """Weights of the rig solve's terms (squared metres per frame unless said) and its budget."""

    # L-BFGS objective evaluations. From the planted reference, on 8 motions per case after `fast`'s 20
    # latent passes (pelvis at 1-5 frames / every frame / six joints at 25 % / one of the six at 1-5 frames):
    # average error 0.018 / 0.101 / 0.418 / 0.051 cm, foot skating 0.031 / 0.046 / 0.039 / 0.047 at 45
    # evaluations; 60 reach 0.009 / 0.091 / 0.306 / 0.059 cm, skating 0.024 / 0.046 / 0.037 / 0.046, in a
    # third more time (scripts/experiments/rig_solve_budget.py; session 9's 60 from the sliding reference
    # left the random joint's feet skating 0.090).
    iterations: int = 45
    # ... and when there is an objective: its hinge-like terms converge slower (HSI-2 barrier, 64 x 2,
    # unsuccessful 27.3 % +- 3.2 % at 45 evaluations, 20.3 % +- 2.2 % at 60).
    objective_iterations: int = 60
    # L-BFGS curvature pairs per motion. The step's cost is memory-bound in history x (T x 135) variables: 10
    # pairs reach the targets, contacts and skating of 30 (zigzag demo, 8 seeds: 0.17 vs 0.19 cm, skating
    # 0.020) in 60 % of the time.
    history: int = 10
    position_weight: float = 1.0  # mean squared distance to the generated joints
    velocity_weight: float = 4.0  # mean squared difference of the joints' frame-to-frame motion
    target_weight: float = 1000.0  # the joint-target loss (weighted mean squared distance to the targets)
    objective_weight: float = 1.0  # the objective's own value
    contact_weight: float = 200.0  # squared horizontal motion of a foot joint between two contact frames
    floor_weight: float = 1000.0  # squared depth of any joint below the floor
    smooth_weight: float = 0.5  # mean squared joint acceleration (m / frame^2)
    rotation_weight: float = 0.01  # squared change of the local rotations from the fit (keeps twists still)
    # L-BFGS in variables scaled by the skeleton's levers (`variable_scales`): False is the ablation.
    preconditioned: bool = True
    # Start from, and stay close to, a planted copy of the generated motion (`planted_reference`) instead of
    # the sliding one; False is the ablation (one of the six joints at 1-5 frames, 16 motions, 60 evaluations:
    # foot skating 0.082 -> 0.038, average error 0.081 -> 0.063 cm).
    planted_reference: bool = True
    # Gauss-Newton steps of the target polish after L-BFGS (`polish_targets`; 0 is the ablation). On round 5's
    # bundle, 8 motions per case as above (`CASES=sparse_pelvis,dense_pelvis,multi_joint,random_sparse
    # SAMPLES=8 scripts/experiments/rig_solve_budget.py DATA polish_iterations=0 polish_iterations=3`):
    # average error 0.022 / 0.110 / 0.372 / 0.071 cm without, 0.000 / 0.000 / 0.010 / 0.001 cm with 3 steps
    # (largest 0.14 / 1.25 / 4.01 / 0.42 -> 0.00 / 0.00 / 2.50 / 0.01), foot skating 0.021 / 0.033 / 0.028 /
    # 0.054 without, 0.021 / 0.033 / 0.030 / 0.054 with; the whole solve 0.28 -> 0.35 s per motion. Since
    # session 13 a budget: a motion's polish stops once its targets are within `polish_tolerance`. On round
    # 6's bundle (5 motions per case, CASES=sparse_pelvis,dense_pelvis,multi_joint,random_sparse) 3 steps left
    # one six-joint motion 1.86 cm off at one target (average 0.008 cm), 10 reach 0.01 cm at most (0.000
    # average); the solve 0.269 -> 0.311 s per motion.
    polish_iterations: int = 10
    # ... stopping, motion by motion, once every target is this close (m, per coordinate).
    polish_tolerance: float = POLISH_TOLERANCE
    # Frames on each side of a targeted frame that its polish step is blended into (a cos^2 fall-off). When
    # every frame in reach took the blend, targeted ones included, dense and six-joint targets converged to
    # 0.020 and 0.060 cm only (the blend averages neighbouring corrections; 0.029 / 0.109 cm at radius 4).
    polish_radius: int = 2

    def __post_init__(self) -> None:
        if self.iterations < 0 or self.objective_iterations < 0 or self.polish_iterations < 0:
            raise ValueError("iterations must be non-negative")
        if self.polish_radius < 0 or self.polish_tolerance < 0:
            raise ValueError("polish_radius and polish_tolerance must be non-negative")
        if self.history < 1:
            raise ValueError("history must be at least 1")
        weights = [getattr(self, name) for name in self.__dataclass_fields__ if name.endswith("_weight")]
        if any(w < 0 for w in weights):
            raise ValueError("rig-solve weights must be non-negative")


@dataclass
class RigSolution:
    """The solved rig motions of a batch."""

    root: Tensor  # (B, T, 3) root translations, metres
    rotations: Tensor  # (B, T, 22, 3, 3) local rotations
    joints: Tensor  # (B, T, 22, 3) forward kinematics of the two, zero after each length
    contacts: Tensor  # (B, T, 4) bool, foot contacts [left ankle, left foot, right ankle, right foot]


def _low_enough_for_contact(heights: Tensor, scale: float) -> Tensor:
    """(..., 4) bool: contact-joint heights (..., 4) (in `CONTACT_JOINTS` order) below `CONTACT_HEIGHTS` on a
    rig `scale` times the canonical size."""
    return heights < torch.as_tensor(CONTACT_HEIGHTS, dtype=heights.dtype, device=heights.device) * scale


def foot_contacts(features: Tensor, joints: Tensor, lengths: Tensor, *, scale: float = 1.0) -> Tensor:
    """(B, T, 4) bool: the model's foot-contact channels of `features` (B, T, 263) where the joint is also
    near the floor in `joints` (B, T, 22, 3) (heights `CONTACT_HEIGHTS` x `scale`, the rig's size) and slower
    than CONTACT_SPEED x `scale`; False after each length."""
    channels = features[..., FOOT_CONTACT] > 0.5  # (B, T, 4)
    feet = joints[..., list(CONTACT_JOINTS), :]  # (B, T, 4, 3)
    low = _low_enough_for_contact(feet[..., 1], scale)
    step = (feet[:, 1:, :, [0, 2]] - feet[:, :-1, :, [0, 2]]).norm(dim=-1) * sk.FPS  # (B, T-1, 4) m/s
    speed = torch.cat(
        [step, step[:, -1:]], dim=1
    )  # (B, T, 4): frame t's speed toward t+1 (last: the previous)
    slow = speed < CONTACT_SPEED * scale
    return channels & low & slow & valid_mask(lengths, joints.shape[1])[..., None]


def variable_scales(rig: Rig) -> Tensor:
    """(3 + 22 * 6,) scale of each rig-solve variable (root translation, then each joint's 6D rotation): the
    inverse square root of how far a unit change moves the skeleton. A root coordinate moves all 22 joints
    one for one; a joint's rotation moves each descendant by its lever, the distance between the two in the
    rest pose (summed squared, plus `LEVER_FLOOR`). L-BFGS in the scaled variables sees a far better
    conditioned loss: a pelvis rotation and a wrist rotation need the same step size."""
    rest = torch.as_tensor(rig.rest_positions(), dtype=torch.float32)  # (22, 3)
    levers = torch.zeros(sk.NUM_JOINTS)
    for joint in range(1, sk.NUM_JOINTS):  # each joint adds its lever to every ancestor's
        for ancestor in sk.ancestors(joint):
            levers[ancestor] += ((rest[joint] - rest[ancestor]) ** 2).sum()
    curvature = torch.cat(
        [
            torch.full((3,), float(sk.NUM_JOINTS)),
            (levers + LEVER_FLOOR * rig.scale**2).repeat_interleave(6),
        ]
    )
    return curvature.rsqrt()


def planted_reference(joints: Tensor, contacts: Tensor) -> Tensor:
    """A copy of `joints` (B, T, 22, 3) with each contact joint held still over each of its contact runs:
    over a run of consecutive contact frames of `contacts` (B, T, 4) (`CONTACT_JOINTS` order), the joint's
    horizontal position is its mean over the run (its height is kept). The rig solve's closeness terms then
    pull a planted foot toward where it stands instead of along the model's slide."""
    batch, frames = contacts.shape[:2]
    feet = joints[:, :, list(CONTACT_JOINTS)][..., [0, 2]]  # (B, T, 4, 2)
    on = contacts.permute(0, 2, 1).reshape(-1, frames)  # (B*4, T)
    starts = on & ~torch.nn.functional.pad(on[:, :-1], (1, 0))  # first frame of each run
    run = starts.cumsum(1) * on  # (B*4, T) run number from 1, 0 off contact
    runs = int(run.max()) + 1
    flat = feet.permute(0, 2, 1, 3).reshape(-1, frames, 2)  # (B*4, T, 2)
    options = dict(dtype=flat.dtype, device=flat.device)
    index = run[..., None].expand(-1, -1, 2)  # (B*4, T, 2)
    sums = torch.zeros(flat.shape[0], runs, 2, **options).scatter_add_(1, index, flat)
    counts = torch.zeros(flat.shape[0], runs, **options).scatter_add_(1, run, on.to(flat.dtype))
    means = sums / counts.clamp_min(1)[..., None]  # (B*4, runs, 2)
    held = torch.where(on[..., None], means.gather(1, index), flat)
    held = held.reshape(batch, 4, frames, 2).permute(0, 2, 1, 3)  # (B, T, 4, 2)
    reference = joints.clone()
    reference[:, :, list(CONTACT_JOINTS), 0] = held[..., 0]
    reference[:, :, list(CONTACT_JOINTS), 2] = held[..., 1]
    return reference


def _pose(offsets: Tensor, variable: Tensor) -> tuple[Tensor, Tensor]:
    """Joint positions (B, T, 22, 3) and 6D rotations (B, T, 22, 6) of rig-solve variables
    (B, T, 3 + 22 * 6)."""
    six = variable[..., 3:].unflatten(-1, (sk.NUM_JOINTS, 6))
    return forward_kinematics(offsets, variable[..., :3], cont6d_to_matrix(six)), six


def polish_targets(
    rig: Rig,
    variable: Tensor,
    control: ControlTensors,
    contacts: Tensor,
    lengths: Tensor,
    *,
    iterations: int = 3,
    radius: int = 2,
    tolerance: float = POLISH_TOLERANCE,
) -> Tensor:
    """Rig-solve variables (B, T, 3 + 22 * 6) moved onto the control targets by at most `iterations`
    Gauss-Newton steps that hold the contact joints still; a motion stops once each of its targets is within
    `tolerance` (m, per coordinate).

    L-BFGS balances the targets against every other term and stops a few millimetres short (most on the
    pelvis, whose targets pull against planted feet). Each step here linearises, frame by frame, the targeted
    joints' positions and those of the contact joints in contact (`contacts` (B, T, 4), not targeted) in the
    lever-scaled variables, and takes the damped least-squares step (the smallest change of the skeleton)
    that moves the targeted joints onto their targets while the contact joints stay where they are. A targeted
    frame takes its own step, and each frame without a target within `radius` frames of targeted ones takes
    the blend of their steps (a cos^2 fall-off; a weighted average where several reach it), so a sparse
    keyframe does not pop out of the motion. A frame's step is at most `POLISH_MAX_STEP` long (unreachable
    targets are met as far as the rig goes).
    """
    batch, frames = variable.shape[:2]
    offsets = torch.as_tensor(rig.offsets, dtype=variable.dtype)
    # The same rotations with unit, orthogonal 6D columns: the lever scales assume them.
    six = matrix_to_cont6d(cont6d_to_matrix(variable[..., 3:].unflatten(-1, (sk.NUM_JOINTS, 6))))
    variable = torch.cat([variable[..., :3], six.flatten(2)], dim=-1)
    scales = variable_scales(rig).to(variable.dtype)  # (135,)
    mask = control.mask[:, :frames]  # (B, T, 22)
    joints = sorted(set(torch.nonzero(mask.any((0, 1))).flatten().tolist()) | set(CONTACT_JOINTS))
    targeted = mask[:, :, joints]  # (B, T, J)
    held = torch.zeros_like(targeted)
    for column, joint in enumerate(joints):
        if joint in CONTACT_JOINTS:
            held[..., column] = contacts[..., CONTACT_JOINTS.index(joint)] & ~targeted[..., column]
    rows = 3 * len(joints)
    active = (targeted | held).repeat_interleave(3, dim=-1).to(variable.dtype)  # (B, T, R)
    wanted = targeted.repeat_interleave(3, dim=-1).to(variable.dtype)  # (B, T, R): rows with a residual
    has_target = targeted.any(-1)  # (B, T)
    targets = control.targets[:, :frames, joints].flatten(2)  # (B, T, R)
    offsets_in_time = torch.arange(-radius, radius + 1, dtype=variable.dtype)
    kernel = (torch.cos(0.5 * torch.pi * offsets_in_time / (radius + 1)) ** 2)[None, None]  # (1, 1, K)
    coverage = torch.nn.functional.conv1d(has_target[:, None].to(variable.dtype), kernel, padding=radius)[
        :, 0
    ]
    valid = valid_mask(lengths, frames).to(variable.dtype)[..., None]  # (B, T, 1)
    basis = torch.eye(rows, dtype=variable.dtype).unflatten(1, (len(joints), 3))  # (R, J, 3)
    basis = basis[:, None, None].expand(rows, batch, frames, len(joints), 3)
    for _ in range(iterations):
        with torch.no_grad():
            positions = _pose(offsets, variable)[0][:, :, joints]  # (B, T, J, 3)
        residual = (targets - positions.flatten(2)) * wanted * valid  # (B, T, R)
        # Only the motions still off their targets take a step (a batch's last ones cost a step each).
        todo = torch.nonzero(residual.abs().flatten(1).amax(1) > tolerance).flatten()  # (b,)
        if len(todo) == 0:
            break
        part = variable[todo]  # (b, T, 135)
        step = torch.zeros_like(part, requires_grad=True)
        with torch.enable_grad():
            moved = _pose(offsets, part + step * scales)[0][:, :, joints]  # (b, T, J, 3)
            (jacobian,) = torch.autograd.grad(
                moved, step, basis[:, : len(todo)], is_grads_batched=True
            )  # (R, b, T, 135)
        jacobian = jacobian.permute(1, 2, 0, 3) * active[todo][..., None]  # (b, T, R, 135)
        normal = jacobian @ jacobian.transpose(-1, -2)  # (b, T, R, R)
        normal = normal + POLISH_DAMPING * torch.eye(rows, dtype=variable.dtype)
        frame_step = (jacobian.transpose(-1, -2) @ torch.linalg.solve(normal, residual[todo][..., None]))[
            ..., 0
        ]
        length = frame_step.norm(dim=-1, keepdim=True)  # (b, T, 1)
        frame_step = frame_step * (POLISH_MAX_STEP / length.clamp_min(POLISH_MAX_STEP))
        frame_step = frame_step * has_target[todo][..., None]  # (b, T, 135), zero at untargeted frames
        blended = (
            torch.nn.functional.conv1d(
                frame_step.transpose(1, 2).flatten(0, 1)[:, None], kernel, padding=radius
            )[:, 0]
            .unflatten(0, (len(todo), -1))
            .transpose(1, 2)
        )  # (b, T, 135)
        # A targeted frame takes its own step; the frames around it the blend of their targeted neighbours'.
        spread = torch.where(
            has_target[todo][..., None], frame_step, blended / coverage[todo].clamp_min(1.0)[..., None]
        )
        variable = variable.index_add(0, todo, spread * scales * valid[todo])
    return variable


def _per_frame_mean(values: Tensor, valid: Tensor) -> Tensor:
    """Mean (B,) of values (B, T, ...) over the frames where valid (B, T) is True and the trailing axes."""
    per_frame = values.flatten(2).mean(-1) if values.dim() > 2 else values  # (B, T)
    return (per_frame * valid).sum(1) / valid.sum(1).clamp_min(1)


def solve_rig(
    rig: Rig,
    joints: Tensor,
    features: Tensor,
    lengths: Tensor,
    *,
    control: ControlTensors | None = None,
    objective=None,
    config: RigSolveConfig | None = None,
) -> RigSolution:
    """Fit `rig` to generated `joints` (B, T, 22, 3) (on the rig's scale) under the control targets and the
    objective (see the module docstring). `features` (B, T, 263) give the model's foot contacts."""
    config = config or RigSolveConfig()
    batch, frames = joints.shape[:2]
    dtype = torch.float32
    generated = joints.to(dtype)
    valid = valid_mask(lengths, frames).to(dtype)  # (B, T)
    pairs = valid[:, 1:] * valid[:, :-1]  # (B, T-1) frame pairs inside the length
    triples = pairs[:, 1:] * pairs[:, :-1]  # (B, T-2)
    contacts = foot_contacts(features, generated, lengths, scale=rig.scale)  # (B, T, 4)
    planted = contacts[:, 1:] & contacts[:, :-1]  # (B, T-1, 4) frame pairs both in contact
    if control is not None:
        # A foot joint targeted off the ground follows its targets, not its contact; so does one targeted at
        # both frames of a pair (the targets say how it moves). A foot targeted on the ground at one frame
        # of a pair stays planted toward the other (six-joint control on the bench's inputs, lever-scaled, 45
        # evaluations: foot skating 0.035 instead of 0.104 when every targeted frame dropped its contact).
        targeted = control.mask[:, :frames, list(CONTACT_JOINTS)]  # (B, T, 4)
        raised = ~_low_enough_for_contact(control.targets[:, :frames, list(CONTACT_JOINTS), 1], rig.scale)
        contacts = contacts & ~(targeted & raised)
        planted = contacts[:, 1:] & contacts[:, :-1] & ~(targeted[:, 1:] & targeted[:, :-1])
    planted = planted.to(dtype)
    offsets = torch.as_tensor(rig.offsets, dtype=dtype)
    if config.planted_reference:
        generated = planted_reference(generated, contacts)
    root0, rotations0 = fit_rig(rig, generated)
    start_6d = matrix_to_cont6d(rotations0).to(dtype)  # (B, T, 22, 6)
    start = torch.cat([root0.to(dtype), start_6d.flatten(2)], dim=-1)  # (B, T, 3 + 22 * 6)
    generated_motion = generated[:, 1:] - generated[:, :-1]  # (B, T-1, 22, 3)

    def objective_fn(variable: Tensor) -> tuple[Tensor, Tensor | None]:
        positions, six = _pose(offsets, variable)
        motion = positions[:, 1:] - positions[:, :-1]  # (B, T-1, 22, 3)
        loss = config.position_weight * _per_frame_mean(((positions - generated) ** 2).sum(-1), valid)
        loss = loss + config.velocity_weight * _per_frame_mean(
            ((motion - generated_motion) ** 2).sum(-1), pairs
        )
        acceleration = motion[:, 1:] - motion[:, :-1]
        loss = loss + config.smooth_weight * _per_frame_mean((acceleration**2).sum(-1), triples)
        slip = motion[:, :, list(CONTACT_JOINTS)][..., [0, 2]]  # (B, T-1, 4, 2) horizontal foot motion
        loss = loss + config.contact_weight * ((slip**2).sum(-1) * planted).sum((1, 2)) / pairs.sum(
            1
        ).clamp_min(1)
        below = torch.relu(-positions[..., 1]) * valid[..., None]  # (B, T, 22)
        loss = loss + config.floor_weight * (below**2).sum((1, 2)) / valid.sum(1).clamp_min(1)
        loss = loss + config.rotation_weight * _per_frame_mean(((six - start_6d) ** 2).sum(-1), valid)
        errors = None
        if control is not None:
            loss = loss + config.target_weight * joint_target_loss(positions, control)
            errors = max_target_error(positions.detach(), control)
        if objective is not None:
            loss = loss + config.objective_weight * objective(positions, lengths)
        return loss, errors

    evaluations = config.objective_iterations if objective is not None else config.iterations
    if config.preconditioned:
        scales = variable_scales(rig)  # (135,)
        step = minimize_lbfgs(
            torch.zeros_like(start),
            lambda scaled: objective_fn(start + scaled * scales),
            evaluations,
            history=config.history,
        )
        solved = start + step * scales
    else:
        solved = minimize_lbfgs(start, objective_fn, evaluations, history=config.history)
    if control is not None and config.polish_iterations > 0:
        solved = polish_targets(
            rig,
            solved.detach(),
            control,
            contacts,
            lengths,
            iterations=config.polish_iterations,
            radius=config.polish_radius,
            tolerance=config.polish_tolerance,
        )
    with torch.no_grad():
        positions, six = _pose(offsets, solved)
    rotations = cont6d_to_matrix(six)
    positions = positions * valid[..., None, None]
    return RigSolution(solved[..., :3], rotations, positions, contacts)


def solve_rig_motion(
    rig: Rig,
    joints: np.ndarray,
    *,
    signal: ControlSignal | None = None,
    objective=None,
    features: np.ndarray | None = None,
    config: RigSolveConfig | None = None,
) -> tuple[RigMotion, np.ndarray]:
    """The rig solve of one motion (T, 22, 3) already at the rig's size: its rig motion and foot
    contacts (T, 4).

    `features` (T, 263) give the foot-contact channels (default: the HumanML3D contacts of `joints`
    themselves); `signal`: joint targets over the T frames; `objective` as in `solve_rig`.
    """
    joints = np.asarray(joints, dtype=np.float32)
    frames = len(joints)
    if features is None:
        computed = joints_to_features(joints)[0]  # (T-1, 263)
        features = np.concatenate([computed, computed[-1:]])  # the last frame keeps its contacts
    control = None
    if signal is not None and signal.num_targets:
        control = ControlTensors(*stack_controls([signal], frames))
    solution = solve_rig(
        rig,
        torch.as_tensor(joints)[None],
        torch.as_tensor(features[:frames])[None],
        torch.tensor([frames]),
        control=control,
        objective=objective,
        config=config,
    )
    motion = RigMotion(
        rig, solution.root[0].numpy().astype(np.float64), solution.rotations[0].numpy().astype(np.float64)
    )
    return motion, solution.contacts[0].numpy()
