"""Any schedule with fields changed, on one bench case. A variant is a named schedule with `+field=value`
changes, e.g. `fast+warm_start_evaluations=0+differenced_residuals=False` (values are Python literals)."""
import ast
import dataclasses

from common import Experiment, usage

from maskcontrol.generation.guidance import SCHEDULES

experiment = Experiment(usage(__doc__))
for variant in experiment.variants:
    base, *changes = variant.split("+")
    fields = {key: ast.literal_eval(value) for key, value in (change.split("=", 1) for change in changes)}
    experiment.run(variant, dataclasses.replace(SCHEDULES[base], **fields))
