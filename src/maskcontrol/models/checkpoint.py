"""Saving and loading: the only module that touches checkpoint files and model folders.

A model folder (what `MaskControlPipeline.from_pretrained` reads and the training stages write):
  model_dir/pipeline.json         {"format": 1, "text_encoder": "minilm" | "clip:/path"}
  model_dir/normalizer.npy        feature mean/std (the dataset's, with MoMask's x5 root/contact weighting)
  model_dir/tokenizer/ transformer/ residual/ control/ evaluator/    one component folder each
  model_dir/training_state/<component>.pt                              optimizer/scheduler/step, for --resume

A component is an `nn.Module` class with a `config_class` attribute and a constructor that takes that
config. It is saved as a folder with two files:
  config.json        {"format": 1, "component": <class name>, "config": <config.to_dict()>}
  model.safetensors  the full state dict (parameters and persistent buffers, e.g. EMA codebooks)
Weights are read only through safetensors, never unpickled. Training state (optimizer, scheduler, step, RNG
states) goes to one `torch.save` file that `torch.load(weights_only=True)` can read.

Every write is atomic: files are written to temporary names in the same parent folder, fsynced and renamed
over the old ones, so a crash or an error during a save leaves the previous checkpoint as it was.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import safetensors.torch
import torch
from torch import nn

from maskcontrol.errors import InputError
from maskcontrol.files import atomic_write, normal_permissions, read_json
from maskcontrol.motion.features import Normalizer

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
FORMAT_VERSION = 1
NORMALIZER_FILE = "normalizer.npy"
PIPELINE_FILE = "pipeline.json"
MAX_CONFIG_BYTES = 1024 * 1024  # a config.json or pipeline.json larger than this is not one of ours

M = TypeVar("M", bound=nn.Module)


# ----------------------------------------------------------------------------------------- atomic helpers


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    with open(path, "rb+") as f:
        os.fsync(f.fileno())


def _write_component_files(
    folder: Path, module: nn.Module, config: Any, dtype: torch.dtype | None = None
) -> None:
    meta = {"format": FORMAT_VERSION, "component": type(module).__name__, "config": config.to_dict()}
    (folder / CONFIG_NAME).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    state = {name: tensor.detach().contiguous().cpu() for name, tensor in module.state_dict().items()}
    if dtype is not None:  # e.g. float16 storage; loading casts back to the module's dtype
        state = {name: t.to(dtype) if t.is_floating_point() else t for name, t in state.items()}
    metadata = {"component": type(module).__name__}
    safetensors.torch.save_file(state, str(folder / WEIGHTS_NAME), metadata=metadata)
    for name in (CONFIG_NAME, WEIGHTS_NAME):
        normal_permissions(folder / name)
        _fsync_file(folder / name)
    normal_permissions(folder)
    _fsync_dir(folder)


# ----------------------------------------------------------------------------------------- components


def save_component(
    module: nn.Module, config: Any, folder: str | os.PathLike, *, dtype: torch.dtype | None = None
) -> Path:
    """Write `config.json` and `model.safetensors` of a component into `folder`, atomically.

    The files are written into a fresh temporary folder next to `folder`, which then replaces it. A folder
    that holds anything besides those two files is refused rather than replaced.
    """
    folder = Path(folder)
    if folder.exists():
        if not folder.is_dir():
            raise InputError(f"{folder} exists and is not a folder; choose another checkpoint path")
        extra = sorted(p.name for p in folder.iterdir() if p.name not in (CONFIG_NAME, WEIGHTS_NAME))
        if extra:
            raise InputError(
                f"{folder} holds other files ({', '.join(extra)}); save the component to its own folder"
            )
    parent = folder.parent
    parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{folder.name}.tmp-", dir=parent))
    try:
        _write_component_files(staging, module, config, dtype)
        if folder.exists():
            # Directories cannot be renamed over a non-empty one: move the old one aside, then swap.
            old = Path(tempfile.mkdtemp(prefix=f".{folder.name}.old-", dir=parent))
            os.replace(folder, old / folder.name)
            os.replace(staging, folder)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(staging, folder)
        _fsync_dir(parent)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    return folder


def read_component_config(folder: str | os.PathLike) -> tuple[str, dict[str, Any]]:
    """(component class name, config dict) from a component folder's config.json."""
    path = Path(folder) / CONFIG_NAME
    if not path.is_file():
        raise InputError(f"{path} not found; a component folder needs {CONFIG_NAME} and {WEIGHTS_NAME}")
    meta = read_json(path, "component config", max_bytes=MAX_CONFIG_BYTES)
    if not isinstance(meta, dict) or not {"component", "config"} <= set(meta):
        raise InputError(f"{path} lacks the 'component' and 'config' entries; re-save the component")
    if meta.get("format") != FORMAT_VERSION:
        raise InputError(f"{path} has format {meta.get('format')!r}, this version reads {FORMAT_VERSION}")
    return meta["component"], meta["config"]


def load_component(cls: type[M], folder: str | os.PathLike, *, device: str | torch.device = "cpu") -> M:
    """Rebuild `cls` from `folder/config.json` and load `folder/model.safetensors` strictly."""
    folder = Path(folder)
    name, config_dict = read_component_config(folder)
    if name != cls.__name__:
        raise InputError(f"{folder / CONFIG_NAME} holds a {name}, not a {cls.__name__}")
    try:
        config = cls.config_class.from_dict(config_dict)  # type: ignore[attr-defined]
    except (TypeError, ValueError) as e:
        raise InputError(f"{folder / CONFIG_NAME}: bad config ({e})") from None
    weights = folder / WEIGHTS_NAME
    if not weights.is_file():
        raise InputError(f"{weights} not found; a component folder needs {CONFIG_NAME} and {WEIGHTS_NAME}")
    try:
        state = safetensors.torch.load_file(str(weights), device="cpu")
    except Exception as e:  # safetensors raises its own error types for truncated or garbled files
        raise InputError(
            f"{weights} is not a readable safetensors file ({type(e).__name__}); re-save it"
        ) from None
    bad = [name for name, t in state.items() if t.is_floating_point() and not t.isfinite().all()]
    if bad:
        raise InputError(f"{weights} holds NaN or infinite values (in {bad[0]}); re-train or re-save it")
    try:
        module = cls(config)
    except (RuntimeError, MemoryError) as e:  # a config far larger than any real model (allocation failed)
        raise InputError(
            f"{folder / CONFIG_NAME}: the config does not fit in memory ({type(e).__name__}); "
            "re-save the component"
        ) from None
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as e:
        first = " ".join(str(e).split())[:300]
        raise InputError(f"{weights} does not match {cls.__name__}({config_dict}): {first}") from None
    return module.to(device)


def init_weights_from(
    module: nn.Module,
    config: Any,
    folder: str | os.PathLike,
    *,
    adapt: Callable[[nn.Module], nn.Module] | None = None,
) -> nn.Module:
    """Load the weights of the component in `folder` into `module` (fine-tuning from an earlier model).

    The component must be of the same class and config (e.g. a bundled fp16 model: weights are cast to the
    module's dtypes), after `adapt` (e.g. a control branch widened to more input channels) when given. Only
    the weights are taken; the optimizer starts fresh.
    """
    source = load_component(type(module), folder)
    if adapt is not None:
        source = adapt(source)
    theirs, ours = source.config.to_dict(), config.to_dict()  # type: ignore[attr-defined]
    if theirs != ours:
        diff = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
        raise InputError(
            f"{folder} has another {type(module).__name__} config (differs in {', '.join(diff)}); "
            "initialise from a component of the same size"
        )
    own = module.state_dict()
    module.load_state_dict({k: v.to(own[k].dtype) for k, v in source.state_dict().items()}, strict=True)
    return module


# ----------------------------------------------------------------------------------------- training state


def _rng_state() -> dict[str, Any]:
    np_name, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "name": str(np_name),
            "keys": torch.from_numpy(np.asarray(np_keys, dtype=np.int64)),
            "pos": int(np_pos),
            "has_gauss": int(np_has_gauss),
            "cached_gaussian": float(np_gauss),
        },
        "python": random.getstate(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(
        (n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
    )
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


@dataclass
class TrainingState:
    step: int  # optimizer steps taken
    extra: dict[str, Any] = field(default_factory=dict)  # whatever the caller saved (tensors and primitives)


def save_training_state(
    path: str | os.PathLike,
    *,
    optimizer: torch.optim.Optimizer,
    step: int,
    scheduler: Any | None = None,
    extra: dict[str, Any] | None = None,
    save_rng: bool = True,
) -> Path:
    """Write optimizer / scheduler state, the step, the global RNG states and `extra` to `path`, atomically.

    `extra` may hold only tensors, numbers, strings, None and lists/tuples/dicts of them (e.g. a data
    generator's `get_state()`), so the file loads with `torch.load(weights_only=True)`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload: dict[str, Any] = {
        "format": FORMAT_VERSION,
        "step": int(step),
        "optimizer": optimizer.state_dict(),
        "scheduler": None if scheduler is None else scheduler.state_dict(),
        "rng": _rng_state() if save_rng else None,
        "extra": extra or {},
    }
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        normal_permissions(tmp)
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def load_training_state(
    path: str | os.PathLike,
    *,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler: Any | None = None,
    restore_rng: bool = True,
) -> TrainingState:
    """Read a `save_training_state` file (weights_only, no arbitrary unpickling) and restore what is given."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path} not found; pass a file written by save_training_state")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated zip, pickle of a disallowed type, ...
        raise InputError(
            f"{path} is not a readable training-state file ({type(e).__name__}); re-save it"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT_VERSION:
        raise InputError(f"{path} is not a training-state file of format {FORMAT_VERSION}")
    if optimizer is not None:
        optimizer.load_state_dict(payload["optimizer"])
    if scheduler is not None:
        if payload["scheduler"] is None:
            raise InputError(f"{path} holds no scheduler state, but a scheduler was given to restore")
        scheduler.load_state_dict(payload["scheduler"])
    if restore_rng and payload["rng"] is not None:
        _set_rng_state(payload["rng"])
    return TrainingState(step=payload["step"], extra=payload["extra"])


# ----------------------------------------------------------------------------------------- model folders


def read_pipeline_info(model_dir: Path) -> dict:
    """The model folder's pipeline.json (an object: the text-encoder choice and the format)."""
    path = Path(model_dir) / PIPELINE_FILE
    if not path.is_file():
        raise InputError(f"{path} not found; train the tokenizer first (maskcontrol train tokenizer)")
    info = read_json(path, "model description", max_bytes=MAX_CONFIG_BYTES)
    if not isinstance(info, dict) or not isinstance(info.get("text_encoder", "minilm"), str):
        raise InputError(f"{path} must hold a JSON object with a text_encoder name")
    return info


def write_pipeline_info(model_dir: Path, info: dict) -> None:
    model_dir = Path(model_dir)
    model_dir.mkdir(parents=True, exist_ok=True)
    atomic_write(model_dir / PIPELINE_FILE, json.dumps(info, indent=2, sort_keys=True) + "\n")


def load_model_normalizer(model_dir: Path) -> Normalizer:
    path = Path(model_dir) / NORMALIZER_FILE
    if not path.is_file():
        raise InputError(f"{path} not found; train the tokenizer first (maskcontrol train tokenizer)")
    return Normalizer.load(path)
