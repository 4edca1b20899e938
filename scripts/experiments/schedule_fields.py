"""Any schedule with fields changed, on one bench case: each variant (see common.py) is generated at batch 1
for the bench's five samples, printing errors, decoder passes and seconds per motion."""

from common import Experiment, schedule_variant, usage

experiment = Experiment(usage(__doc__))
for variant in experiment.variants:
    experiment.run(variant, schedule_variant(variant))
