"""maskcontrol: controllable text-to-human-motion generation (MaskControl, ICCV 2025).

The public API, imported on first use (so `import maskcontrol` and `maskcontrol --help` stay fast):

    from maskcontrol import MaskControlPipeline, load_control
    pipe = MaskControlPipeline.from_pretrained()
    out = pipe(["a person walks in a circle"], [120], control=[load_control("examples/zigzag_wave.json")])

Layers (subpackages): motion (skeleton, kinematics, features, files), data (datasets, synthesizer), models
(networks, checkpoints), generation (control, objectives, the generation path, the rig solve, timelines),
training, eval (metrics, evaluator, protocols, bench), apps (CLI, web app, output folders).
"""

from importlib import import_module

_PUBLIC = {
    "MaskControlPipeline": "maskcontrol.generation.pipeline",
    "MotionOutput": "maskcontrol.generation.pipeline",
    "ControlSignal": "maskcontrol.generation.control",
    "load_control": "maskcontrol.generation.control",
    "control_from_spec": "maskcontrol.generation.control",
    "load_objective": "maskcontrol.generation.objectives",
    "objective_from_spec": "maskcontrol.generation.objectives",
    "WeightedSum": "maskcontrol.generation.objectives",
    "generate_timeline": "maskcontrol.generation.timeline",
    "edit_motion": "maskcontrol.generation.timeline",
    "Rig": "maskcontrol.motion.rig",
    "canonical_rig": "maskcontrol.motion.rig",
    "load_rig": "maskcontrol.motion.rig",
    "InputError": "maskcontrol.errors",
}
__all__ = sorted(_PUBLIC)


def __getattr__(name: str):
    if name in _PUBLIC:
        return getattr(import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'maskcontrol' has no attribute {name!r}")
