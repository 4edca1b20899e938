"""What produces the motions of an evaluation: one `GenerationRequest` per batch and variant, answered by a
`MotionGenerator` (the model through `PipelineGenerator`, or an oracle such as `ground_truth_generator`).

A generator is any callable request -> object with `.features` (B, T, 263) and `.joints` (B, T, 22, 3), T at
least the longest length; the loop pads or cuts the result to 196 frames. Tests pass stubs that read the
batch's ground truth from the request; the pipeline never reads it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from maskcontrol.errors import InputError
from maskcontrol.generation.control import ControlSignal, stack_controls
from maskcontrol.generation.generate import generate_motion
from maskcontrol.generation.targets import ControlTensors
from maskcontrol.motion.features import joints_to_features
from maskcontrol.motion.rig import canonical_rig

__all__ = [
    "GeneratedBatch",
    "GenerationRequest",
    "MotionGenerator",
    "PipelineGenerator",
    "ground_truth_generator",
]


@dataclass
class GenerationRequest:
    """One generation call of the loop."""

    texts: list[str]
    lengths: list[int]  # frames, multiples of 4
    control: list[ControlSignal] | None  # one per sample (length frames each); None: no joint control
    objective: Callable | None  # (joints (B, T, 22, 3), lengths (B,)) -> (B,) loss; None: none
    schedule: str
    use_control_branch: bool
    seed: int
    finish: bool = True  # the rig solve (the pipeline's default); False: the decoder's motion
    # Ground truth of the batch: (B, 196, 263) raw features, (B, 196, 22, 3) joints (None for prompt sources).
    # Only oracle generators (tests, `ground_truth_generator`) may read it; the pipeline ignores it.
    reference_features: np.ndarray | None = None
    reference_joints: np.ndarray | None = None


@dataclass
class GeneratedBatch:
    """What a generator returns for a request."""

    features: np.ndarray  # (B, T, 263) de-normalised, T >= max(lengths)
    joints: np.ndarray  # (B, T, 22, 3) metres
    # The same generation before its rig solve (the decoder's motion), when one ran; and that solve's seconds.
    unfinished: GeneratedBatch | None = None
    finish_seconds: float = 0.0


MotionGenerator = Callable[[GenerationRequest], Any]  # returns anything with .features and .joints


class PipelineGenerator:
    """Generation with a `MaskControlPipeline` through `generate.generate_motion` (the pipeline's own path;
    called directly because evaluation lengths may be as short as 36 frames, which `__call__` refuses), with
    the rig solve on the canonical rig when the request asks (then the features are the finished joints')."""

    def __init__(self, pipeline, sampling=None) -> None:
        self.pipeline = pipeline
        self.sampling = sampling

    def __call__(self, request: GenerationRequest) -> GeneratedBatch:
        pipe = self.pipeline
        lengths = torch.tensor(request.lengths, device=pipe.device)
        control = None
        if request.control is not None:
            targets, mask, weights = stack_controls(list(request.control), int(max(request.lengths)))
            control = ControlTensors(targets, mask, weights)
        generator = torch.Generator(device=pipe.device)
        generator.manual_seed(int(request.seed))
        result = generate_motion(
            pipe.models,
            pipe.encode_text(list(request.texts)),
            lengths,
            control=control,
            objective=request.objective,
            sampling=self.sampling,
            schedule=request.schedule,
            use_control_branch=request.use_control_branch,
            rig=canonical_rig() if request.finish else None,
            generator=generator,
        )
        decoded = GeneratedBatch(result.features.cpu().numpy(), result.decoded_joints.cpu().numpy())
        if not request.finish:
            return decoded
        # The evaluator reads features: those of the finished joints, as the files hold them.
        joints = result.joints.cpu().numpy()
        features = np.zeros_like(decoded.features)
        for i, length in enumerate(request.lengths):
            computed = joints_to_features(joints[i, :length])[0]  # (length - 1, 263)
            features[i, : length - 1], features[i, length - 1] = computed, computed[-1]
        return GeneratedBatch(features, joints, decoded, result.rig_solve_seconds)


def ground_truth_generator(request: GenerationRequest) -> GeneratedBatch:
    """An oracle that returns the batch's ground truth (for tests and sanity checks)."""
    if request.reference_features is None or request.reference_joints is None:
        raise InputError("the ground-truth generator needs a dataset source")
    return GeneratedBatch(request.reference_features, request.reference_joints)
