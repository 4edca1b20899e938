"""An HSI task (Tab. 4) with another rig-solve objective weight, and optionally a margin inside the
constraint.

The rig solve weighs the objective at `RigSolveConfig.objective_weight` (default 1) against 1,000 for joint
targets; its soft hinge leaves the barrier and square tasks a fraction of a millimetre outside their
constraint in some motions ("unsuccessful"). This runs `maskcontrol evaluate --protocol TASK --compare-finish`
with the weight replaced, and with MARGIN > 0 the generation objective's heights and square moved MARGIN
metres inside the task's (the measure stays ProgMoGen's).

usage: python scripts/experiments/rig_objective_weight.py WEIGHT MARGIN TASK LIMIT OUT_PREFIX
       e.g. 100 0 hsi_square 24 /tmp/square_w100     (writes OUT_PREFIX.json and OUT_PREFIX.md)
"""

import dataclasses
import sys

import maskcontrol.eval.conditions as conditions
import maskcontrol.generation.generate as generation
from maskcontrol.apps.cli import main
from maskcontrol.generation.objectives.hsi import hsi_preset
from maskcontrol.generation.rig_solve import RigSolveConfig


def with_margin(term, margin: float):
    """The objective term moved `margin` metres inside its constraint (HeightLimit or StayInRegion)."""
    if hasattr(term, "half_size"):
        return dataclasses.replace(term, half_size=term.half_size - margin)
    low = None if term.min_height is None else term.min_height + margin
    high = None if term.max_height is None else term.max_height - margin
    return dataclasses.replace(term, min_height=low, max_height=high)


def run() -> int:
    weight, margin, task, limit, out = sys.argv[1:6]
    weight, margin = float(weight), float(margin)
    solve = generation.solve_rig

    def weighted_solve(*args, config=None, **kwargs):
        config = dataclasses.replace(config or RigSolveConfig(), objective_weight=weight)
        return solve(*args, config=config, **kwargs)

    generation.solve_rig = weighted_solve
    if margin:

        def preset(name, length, **kwargs):
            built = hsi_preset(name, length, **kwargs)
            if name == "head_height":  # a target height, not a one-sided constraint
                return built
            terms = tuple((w, with_margin(term, margin)) for w, term in built.objective.terms)
            return built._replace(objective=dataclasses.replace(built.objective, terms=terms))

        conditions.hsi_preset = preset
    return main(
        ["evaluate", "--data", "runs/synth20k_v11", "--limit", limit, "--repeats", "1", "--compare-finish"]
        + ["--no-progress", "--protocol", task, "--threads", "1", "--out", f"{out}.json"]
        + ["--markdown", f"{out}.md"]
    )


if __name__ == "__main__":
    sys.exit(run())
