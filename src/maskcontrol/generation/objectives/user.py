"""User objectives ("module:function"): `PythonObjective` and `resolve_objective`.

Importing a module runs its code: that is the point, and it is why such references must only ever come from
the user's own trusted files and command line, never from an untrusted source (a web form, an uploaded spec, a
shared link). Spec loading refuses them unless asked (`load_objective(..., allow_python=True)`).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from torch import Tensor

from maskcontrol.errors import InputError, describe_error
from maskcontrol.generation.objectives.base import BaseObjective, Objective
from maskcontrol.generation.objectives.values import REFERENCE_PATTERN, required_field, show_value


@dataclass(frozen=True, eq=True)
class PythonObjective(BaseObjective):
    """A user objective `function="module:attr"`: importing the module runs its code (trusted input only).

    The callable gets joints (B, T, 22, 3) with frames beyond each length zeroed and lengths (B,), and must
    return a loss tensor (B,).
    """

    type_name: ClassVar[str] = "python"
    function: str = required_field("function")
    fn: Callable[[Tensor, Tensor], Tensor] = field(init=False, repr=False, compare=False, default=None)

    def _validate(self) -> None:
        object.__setattr__(self, "fn", _import_callable(self.function))

    def _loss(self, joints: Tensor, lengths: Tensor) -> Tensor:
        try:
            loss = self.fn(joints, lengths)
        except Exception as error:  # the user's function failed: one line, not a traceback deep in sampling
            raise InputError(f"user objective {self.function} failed: {describe_error(error)}") from None
        if not isinstance(loss, Tensor) or loss.shape != (joints.shape[0],):
            shape = tuple(loss.shape) if isinstance(loss, Tensor) else type(loss).__name__
            expected = (joints.shape[0],)
            message = f"user objective {self.function} must return a loss of shape {expected}, got {shape}"
            raise InputError(message)
        return loss


def resolve_objective(objective: Objective | str) -> Objective:
    """A callable objective as is, or "module:function" imported: this RUNS the module, trusted input only."""
    if isinstance(objective, str):
        if not REFERENCE_PATTERN.fullmatch(objective):
            raise InputError(
                f"an objective reference looks like 'module:function', got {show_value(objective)}"
            )
        return PythonObjective(objective)
    if not callable(objective):
        kind = type(objective).__name__
        raise InputError(f"an objective must be callable or 'module:function', got {kind}")
    return objective


def _import_module(name: str):
    """Import `name` from sys.path, or else from the current directory (without changing sys.path)."""
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as error:
        top = name.split(".")[0]
        if error.name != top:
            raise
        package = Path.cwd() / top
        path = package / "__init__.py" if (package / "__init__.py").is_file() else Path.cwd() / f"{top}.py"
        if not path.is_file():
            raise
        spec = importlib.util.spec_from_file_location(
            top, path, submodule_search_locations=[str(package)] if path.name == "__init__.py" else None
        )
        module = importlib.util.module_from_spec(spec)
        sys.modules[top] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            sys.modules.pop(top, None)
            raise
        return importlib.import_module(name)


def _import_callable(reference: str) -> Callable:
    """The callable that "module:attr.sub" names, its module imported (InputError on any failure)."""
    module_name, _, attribute = reference.partition(":")
    try:
        target = _import_module(module_name)
    except ModuleNotFoundError as error:
        raise InputError(
            f"cannot import {module_name!r} for objective {reference!r}: no module {error.name!r} on "
            "sys.path or in the current directory"
        ) from None
    except Exception as error:  # the user's module failed while running
        message = f"importing {module_name!r} for objective {reference!r} failed: {describe_error(error)}"
        raise InputError(message) from None
    for part in attribute.split("."):
        if not hasattr(target, part):
            raise InputError(f"module {module_name!r} has no attribute {attribute!r}")
        target = getattr(target, part)
    if not callable(target):
        raise InputError(f"objective {reference!r} is a {type(target).__name__}, not a callable")
    return target
