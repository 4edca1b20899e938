"""Differentiable objectives on decoded joints: the zero-shot targets of MaskControl's logits optimization.

An objective is any callable `(joints (B, T, 22, 3), lengths (B,) long) -> loss (B,)`, differentiable in the
joints. Logits optimization decodes the current logits to joints and descends on the sum of the objective's
per-sample losses, so any constraint a user can write as a function of joints steers generation without
retraining. World frame: metres, Y up, floor at y = 0, the motion starts above the origin facing +Z, 20 fps.

Conventions of the library objectives:
  * a constraint is 0 where it is satisfied and positive where it is violated; its violation v >= 0 (metres,
    m/s or m/s^2) becomes v^2 (`penalty="squared"`, the default: smooth, in the same units as the target MSE)
    or v (`penalty="linear"`, the hinge of the MaskControl and ProgMoGen scripts);
  * the per-sample loss is the mean penalty over the selected (frame, joint[, obstacle]) entries;
  * frames at or beyond each sample's length are ignored (their values, even NaN, get zero gradient);
  * `frames=[start, end]` selects the half-open range start <= t < end; `end` may be None (to the end of the
    motion) and negative values count from each sample's end, as in Python slicing (`frame=-1` is the last
    valid frame of each sample).

Spec files (JSON), read by `load_objective`:
  {"length": 196,                                   optional: validates frame ranges
   "text": "the man walks zigzag.",                 optional, ignored here (a prompt for the user)
   "objectives": [
     {"type": "avoid_spheres", "weight": 1.0, "centers": [[0.5, 0.95, 1.5]], "radii": [1.0],
      "joints": "pelvis", "penalty": "linear"},
     {"type": "reach_goal", "joint": "pelvis", "position": [0.5, 1.02, 6.5], "frame": -1}]}
  One entry per objective: "type" (see `OBJECTIVE_TYPES`), an optional "weight" (>= 0, default 1) and the
  constructor fields of that class. Joints are given by name or id, as a list, or as a body part
  ("upper_body", "feet", "all", ...). See examples/objectives/ for one file per use case.

User code: `resolve_objective("mymodule:my_loss")` imports `mymodule` (from sys.path or the current
directory) and returns an objective calling `my_loss`; a spec entry {"type": "python", "function":
"mymodule:my_loss"} does the same when `load_objective(..., allow_python=True)`. Importing a module runs its
code: such references must only ever come from the user's own trusted files and command line, never from an
untrusted source (a web form, an uploaded spec, a shared link). `load_objective` refuses them by default.

Modules: `base` (the protocol, BaseObjective, WeightedSum), `tensors` (the losses' tensor helpers), `values`
(spec value parsers), `joint_targets`, `limits`, `goals`, `ground`, `obstacles`, `regions` (the library
objectives by kind), `user` ("module:function"), `specs` (spec files), `scene` (render overlays), `hsi`
(ProgMoGen's HSI tasks).
"""

from maskcontrol.generation.objectives.base import BaseObjective, Objective, WeightedSum
from maskcontrol.generation.objectives.goals import HandContact, ReachGoal
from maskcontrol.generation.objectives.ground import FeetOnGround, NoSkating
from maskcontrol.generation.objectives.hsi import HSI_PROMPTS, HSI_TASKS, HSITask, hsi_preset, measure_hsi
from maskcontrol.generation.objectives.joint_targets import JointTargets
from maskcontrol.generation.objectives.limits import AccelerationLimit, HeightLimit, SpeedLimit
from maskcontrol.generation.objectives.obstacles import AvoidBoxes, AvoidSpheres, OverheadBar
from maskcontrol.generation.objectives.regions import StayInRegion, polygon_distance
from maskcontrol.generation.objectives.scene import objective_values, scene_overlays
from maskcontrol.generation.objectives.specs import (
    OBJECTIVE_TYPES,
    load_objective,
    load_objective_for_cli,
    objective_from_spec,
)
from maskcontrol.generation.objectives.user import PythonObjective, resolve_objective

__all__ = [
    "HSI_PROMPTS",
    "HSI_TASKS",
    "OBJECTIVE_TYPES",
    "AccelerationLimit",
    "AvoidBoxes",
    "AvoidSpheres",
    "BaseObjective",
    "FeetOnGround",
    "HSITask",
    "HandContact",
    "HeightLimit",
    "JointTargets",
    "NoSkating",
    "Objective",
    "OverheadBar",
    "PythonObjective",
    "ReachGoal",
    "SpeedLimit",
    "StayInRegion",
    "WeightedSum",
    "hsi_preset",
    "load_objective",
    "load_objective_for_cli",
    "measure_hsi",
    "objective_from_spec",
    "polygon_distance",
    "resolve_objective",
    "objective_values",
    "scene_overlays",
]
