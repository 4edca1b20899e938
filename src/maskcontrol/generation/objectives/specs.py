"""Objective spec files: the registry of spec types (`OBJECTIVE_TYPES`), a parsed spec to a `WeightedSum`
(`objective_from_spec`), a .json file or dict to one (`load_objective`) and the CLI's `--objective` value
(`load_objective_for_cli`: a spec file, an HSI preset or a "module:function")."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from maskcontrol.errors import InputError
from maskcontrol.files import read_json
from maskcontrol.generation.control import MAX_SPEC_BYTES
from maskcontrol.generation.objectives.base import BaseObjective, Objective, WeightedSum
from maskcontrol.generation.objectives.goals import HandContact, ReachGoal
from maskcontrol.generation.objectives.ground import FeetOnGround, NoSkating
from maskcontrol.generation.objectives.hsi import HSI_TASKS, hsi_preset
from maskcontrol.generation.objectives.joint_targets import JointTargets
from maskcontrol.generation.objectives.limits import AccelerationLimit, HeightLimit, SpeedLimit
from maskcontrol.generation.objectives.obstacles import AvoidBoxes, AvoidSpheres, OverheadBar
from maskcontrol.generation.objectives.regions import StayInRegion
from maskcontrol.generation.objectives.scene import scene_overlays
from maskcontrol.generation.objectives.user import PythonObjective, resolve_objective
from maskcontrol.generation.objectives.values import field_names, parse_length, parse_number, show_value

OBJECTIVE_TYPES: dict[str, type[BaseObjective]] = {
    cls.type_name: cls
    for cls in (
        JointTargets,
        HeightLimit,
        AvoidSpheres,
        AvoidBoxes,
        OverheadBar,
        StayInRegion,
        ReachGoal,
        FeetOnGround,
        NoSkating,
        HandContact,
        SpeedLimit,
        AccelerationLimit,
        PythonObjective,
    )
}


def objective_from_spec(
    spec: Mapping, *, length: int | None = None, allow_python: bool = False
) -> WeightedSum:
    """Build a WeightedSum from a parsed spec {"objectives": [...], "length"?, "text"?, "description"?}."""
    if not isinstance(spec, Mapping):
        raise InputError("an objective spec must be a JSON object with 'objectives'")
    unknown = set(spec) - {"objectives", "length", "text", "description"}
    if unknown:
        raise InputError(f"unknown objective spec field(s): {field_names(unknown)}"[:200])
    if spec.get("length") is not None:
        own_length = parse_length(spec["length"], min_frames=1)
        length = own_length if length is None else length
    if length is not None:
        length = parse_length(length, min_frames=1)
    entries = spec.get("objectives")
    if not isinstance(entries, list) or not entries:
        raise InputError("objective spec 'objectives' must be a non-empty list")
    terms = []
    for i, entry in enumerate(entries):
        where = f"objectives[{i}]"
        if not isinstance(entry, Mapping):
            raise InputError(f"{where} must be an object with a 'type'")
        kind = entry.get("type")
        if not isinstance(kind, str) or kind not in OBJECTIVE_TYPES:
            known = ", ".join(OBJECTIVE_TYPES)
            raise InputError(f"{where}: unknown objective type {show_value(kind)}; known: {known}")
        if kind == PythonObjective.type_name and not allow_python:
            raise InputError(f"{where}: 'python' objectives run user code and are disabled here")
        fields_ = {k: v for k, v in entry.items() if k != "weight"}
        try:
            weight = parse_number(entry.get("weight", 1.0), "weight")
            if weight < 0:
                raise InputError("weight must be >= 0")
            terms.append((weight, OBJECTIVE_TYPES[kind].from_spec(fields_, length=length)))
        except InputError as error:
            raise InputError(f"{where} ({kind}): {error}"[:300]) from None
    return WeightedSum(tuple(terms))


def load_objective(
    source: str | Path | Mapping, *, length: int | None = None, allow_python: bool = False
) -> WeightedSum:
    """Read an objective spec (a .json path or a parsed dict) and validate it; frames are checked against
    `length` (or the spec's "length") when given. `allow_python=True` admits "python" entries, which import
    and run user modules: never set it for specs from an untrusted source.
    """
    if isinstance(source, Mapping):
        return objective_from_spec(source, length=length, allow_python=allow_python)
    if not isinstance(source, str | Path):
        raise InputError(
            "an objective spec must be a JSON object with 'objectives' or a path to one, "
            f"got {type(source).__name__}"
        )
    path = Path(source)
    if path.suffix.lower() != ".json":
        raise InputError(f"objective spec must be a .json file, got {path.name!r}")
    spec = read_json(path, "objective spec", max_bytes=MAX_SPEC_BYTES)
    return objective_from_spec(spec, length=length, allow_python=allow_python)


def load_objective_for_cli(spec: str, length: int) -> tuple[Objective, list[dict], list[list[list[float]]]]:
    """`--objective` of the CLI: a .json spec, `hsi:head_height|barrier|square`, or `module:function` (runs
    the user's own code, which is what a command-line user asks for): (objective, obstacles, regions)."""
    if spec.startswith("hsi:"):
        objective = hsi_preset(spec[4:], length).objective
    elif spec.lower().endswith(".json"):
        objective = load_objective(spec, length=length, allow_python=True)
    elif ":" in spec:
        objective = resolve_objective(spec)
    else:
        raise InputError(
            f"--objective must be a .json spec, hsi:NAME ({', '.join(HSI_TASKS)}) or module:function"
        )
    obstacles, regions = scene_overlays(objective)
    return objective, obstacles, regions
