"""The `fast` schedule on one bench case under other guidance scales of the base layer under joint control
(`SamplingConfig.control_cond_scale`): errors, decoder passes and seconds per motion at batch 1, for the
bench's five samples (see common.py).

usage: python bench_guidance.py THREADS CASE DATA_DIR SCALE[,SCALE...]   (e.g. 2,4)
"""

import functools

from common import Experiment, usage

from maskcontrol.generation import generate as generation
from maskcontrol.generation.schedule import SCHEDULES
from maskcontrol.generation.unmasking import SamplingConfig

experiment = Experiment(usage(__doc__))
for scale in experiment.variants:
    generation.SamplingConfig = functools.partial(SamplingConfig, control_cond_scale=float(scale))
    experiment.run(f"fast at control_cond_scale {scale}", SCHEDULES["fast"])
