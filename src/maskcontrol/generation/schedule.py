"""How much Logits Optimization a controlled generation runs: the schedule and its named presets.

Two stages (paper §3.3): Adam on the logits of unmasking steps, through Differentiable Expectation Sampling
(`LogitsOptimization`), and the optimisation of the final continuous latent (`LatentOptimization`). A sample
stops early once every joint target is within `tolerance`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from maskcontrol.errors import InputError
from maskcontrol.models.config import Config

LATENT_OPTIMIZERS = ("adam", "lbfgs")


@dataclass(frozen=True)
class LogitsOptimization(Config):
    """Adam on the logits of each unmasking step through DES (the authors' per-step Logits Optimization)."""

    iterations: tuple[int, ...] = ()  # iterations at unmasking step k (the last entry repeats); () for none

    def __post_init__(self) -> None:
        object.__setattr__(self, "iterations", tuple(int(i) for i in self.iterations))
        if any(i < 0 for i in self.iterations):
            raise ValueError("logits iterations must be non-negative")

    def at(self, step: int) -> int:
        """Iterations at unmasking step `step`."""
        if not self.iterations:
            return 0
        return self.iterations[min(step, len(self.iterations) - 1)]


@dataclass(frozen=True)
class LatentOptimization(Config):
    """Optimisation of the final continuous latent (the sum of all quantizer layers' code embeddings)."""

    # Adam iterations, or L-BFGS objective evaluations (decoder forward + backward passes,
    # the same cost unit).
    iterations: int = 0
    optimizer: str = "adam"  # "adam" (AdamW, the authors') or "lbfgs" (batched, a line search per sample)
    # Start from the sampled latent moved by an exact feature-space edit toward the joint targets, as the
    # tokenizer's encoder sees it (`warm_start.py`).
    warm_start: bool = False
    # Loss on joint targets with residuals differenced along each joint's controlled frames
    # (`targets.differenced_target_loss`): the same minimisers, better conditioned.
    differenced_residuals: bool = False
    # The budget when the guidance has an objective (regions, heights, ...; None: `iterations`). Joint targets
    # are finished by the rig solve's target term; an objective's hinge-like losses are met mostly here.
    objective_iterations: int | None = None

    def __post_init__(self) -> None:
        if self.iterations < 0 or (self.objective_iterations is not None and self.objective_iterations < 0):
            raise ValueError("latent iterations must be non-negative")
        if self.optimizer not in LATENT_OPTIMIZERS:
            raise ValueError(
                f"latent optimizer must be one of {', '.join(LATENT_OPTIMIZERS)}, got {self.optimizer!r}"
            )

    def for_guidance(self, *, has_objective: bool) -> LatentOptimization:
        """This stage with the budget of a guidance with or without an objective."""
        if not has_objective or self.objective_iterations is None:
            return self
        return replace(self, iterations=self.objective_iterations)


@dataclass(frozen=True)
class OptimizationSchedule(Config):
    """The two stages of Logits Optimization and the early stop they share."""

    logits: LogitsOptimization = field(default_factory=LogitsOptimization)
    latent: LatentOptimization = field(default_factory=LatentOptimization)
    tolerance: float = 0.0  # metres: a sample stops once every target is this close (0: never stop early)

    def __post_init__(self) -> None:
        if self.tolerance < 0:
            raise ValueError("tolerance must be >= 0")

    @classmethod
    def from_dict(cls, data: dict) -> OptimizationSchedule:
        data = dict(data)
        data["logits"] = LogitsOptimization.from_dict(data.get("logits", {}))
        data["latent"] = LatentOptimization.from_dict(data.get("latent", {}))
        return super().from_dict(data)


SCHEDULES: dict[str, OptimizationSchedule] = {
    # The authors' setting: 10 steps x 100 Adam iterations + 600 on the latent (~1600 decoder
    # passes per motion).
    "paper": OptimizationSchedule(LogitsOptimization((100,) * 10), LatentOptimization(600)),
    # Our default: no per-step logits optimisation; the final latent by batched L-BFGS from the exact warm
    # start, on differenced residuals, at most 20 decoder passes (80x fewer than "paper"), each sample
    # stopping once every target is within 1 cm. The rig solve after it finishes the targets: 20 passes then
    # 45 rig-solve evaluations from the planted reference give the FID and control error of 30 then 60 in
    # three quarters of the time (session 10, BENCHMARKS.md "What was tried"). With an objective, 40 passes:
    # the 2 m square of HSI-3 was left by 6.2 % of the finished motions at 30 (round 5's decoder; 60 or 80
    # rig-solve evaluations alike) and by none at 40 (64 x 2; round 4's decoder: 12.5 % at 20, none at 30).
    "fast": OptimizationSchedule(
        LogitsOptimization(),
        LatentOptimization(20, "lbfgs", warm_start=True, differenced_residuals=True, objective_iterations=40),
        0.01,
    ),
    # "fast" with a 15x larger L-BFGS budget, for dense or many-joint control where 20 passes run out before
    # every target is within 1 cm (sparse control stops as early as with "fast").
    "accurate": OptimizationSchedule(
        LogitsOptimization(),
        LatentOptimization(300, "lbfgs", warm_start=True, differenced_residuals=True),
        0.01,
    ),
    # Control branch only (the ablation "without logits optimization").
    "none": OptimizationSchedule(),
}


def schedule_from_name(name: str | OptimizationSchedule) -> OptimizationSchedule:
    if isinstance(name, OptimizationSchedule):
        return name
    if name not in SCHEDULES:
        raise InputError(f"unknown schedule {name!r}; expected one of {', '.join(SCHEDULES)}")
    return SCHEDULES[name]
