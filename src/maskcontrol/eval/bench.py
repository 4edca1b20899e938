"""Speed and precision benchmark of controlled generation (`maskcontrol bench`).

One run compares optimisation schedules (the authors' "paper" schedule against our default "fast") on the same
model, the same prompts, the same control targets and the same random seeds:

  cases         sparse_pelvis  the pelvis at 1 to 5 random frames
                dense_pelvis   the pelvis at every frame
                multi_joint    the six standard joints (pelvis, feet, head, wrists) at 25 % of the frames
                wrists         pelvis and both wrists at 25 % of the frames (optional)
  measured      seconds per motion at batch 1 (every sample once) and at larger batches (`batch_repeats`
                calls), peak memory growth, control errors (average cm, % of locations over 50 cm / 20 cm),
                and the share of the time spent in the transformers, the motion decoder and the kinematics
                (`features_to_joints`), forward and backward, and the rig solve (on by default, as in the
                pipeline; `finish=False` leaves it out); plus uncontrolled generation speed.

Targets come from the ground-truth joints of the data's test split (the first `length` frames of clips at
least that long), or, without a data folder, from procedurally synthesized clips (`maskcontrol.data.synth`). A
model folder is loaded as trained; a preset name builds a randomly initialised model of that size, which is
only good for timing (its control errors are meaningless).

Timing: wall clock of `generate_motion` (text vectors are encoded once beforehand; the text encoder's time per
prompt is reported on its own). The component split wraps the modules' forward calls with timers, and marks
the backward pass of the decoder and of the kinematics with identity autograd nodes whose backward records the
time (autograd runs a chain graph in order on the CPU, so the time between the marks at a component's output
and input is its backward).

Memory: before each measured run the C heap is trimmed (`malloc_trim`) and the kernel's peak-RSS counter is
reset (`/proc/self/clear_refs` = 5, Linux >= 4.0); the reported value is the peak RSS during the run minus the
RSS before it, in MiB (torch allocates CPU tensors with malloc, so tracemalloc does not see them). Where the
counter cannot be reset, the growth of the process-wide peak is reported and `memory_method` says so. On CUDA,
`torch.cuda.max_memory_allocated` growth is reported instead.
"""

from __future__ import annotations

import ctypes
import dataclasses
import json
import math
import os
import platform
import re
import time
from collections import defaultdict
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from maskcontrol.data.dataset import load_normalizer, read_split
from maskcontrol.data.synth.writer import synthesize_clip
from maskcontrol.errors import InputError
from maskcontrol.eval.metrics import control_errors
from maskcontrol.files import atomic_write
from maskcontrol.generation import generate as generation
from maskcontrol.generation.generate import MotionModels, generate_motion
from maskcontrol.generation.pipeline import MaskControlPipeline, default_model_dir
from maskcontrol.generation.schedule import (
    SCHEDULES,
    LatentOptimization,
    LogitsOptimization,
    OptimizationSchedule,
)
from maskcontrol.generation.targets import ControlTensors
from maskcontrol.generation.unmasking import SamplingConfig
from maskcontrol.models.config import preset
from maskcontrol.models.control_branch import ControlBranch, ControlConfig
from maskcontrol.models.tokenizer import MotionTokenizer
from maskcontrol.models.transformer import MaskedTransformer, ResidualTransformer
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.features import features_to_joints, humanml3d_normalizer
from maskcontrol.motion.rig import Rig, canonical_rig

BENCH_FORMAT = 1
DEFAULT_CASES = ("sparse_pelvis", "dense_pelvis", "multi_joint")
DEFAULT_SCHEDULES = ("paper", "fast")
DEFAULT_BATCH_SIZES = (1, 32)
COMPONENTS = (
    "transformer",
    "control_branch",
    "residual",
    "decoder_forward",
    "decoder_backward",
    "kinematics_forward",
    "kinematics_backward",
    "rig_solve",
)
SHARE_GROUPS = ("transformer", "decoder", "kinematics", "rig_solve", "other")


# ---------------------------------------------------------------------------------------------------- cases


@dataclass(frozen=True)
class BenchCase:
    """Which joints are controlled, and at how many frames ("1-5": 1 to 5 random frames, "all", "25%")."""

    name: str
    joints: tuple[int, ...]
    density: str
    description: str


CASES: dict[str, BenchCase] = {
    "sparse_pelvis": BenchCase("sparse_pelvis", (sk.PELVIS,), "1-5", "pelvis at 1 to 5 random frames"),
    "dense_pelvis": BenchCase("dense_pelvis", (sk.PELVIS,), "all", "pelvis at every frame"),
    "multi_joint": BenchCase(
        "multi_joint", sk.STANDARD_CONTROL_JOINTS, "25%", "the 6 standard joints at 25 % of the frames"
    ),
    "wrists": BenchCase(
        "wrists",
        (sk.PELVIS, sk.LEFT_WRIST, sk.RIGHT_WRIST),
        "25%",
        "pelvis and both wrists at 25 % of the frames",
    ),
}


def case_mask(case: BenchCase, length: int, frames: int, generator: torch.Generator) -> Tensor:
    """A control mask (frames, 22) bool: the case's joints at its frames, among the first `length`."""
    if case.density == "all":
        count = length
    elif case.density.endswith("%"):
        count = max(1, int(length * float(case.density[:-1]) / 100))
    elif "-" in case.density:
        low, high = (int(v) for v in case.density.split("-"))
        count = int(torch.randint(low, high + 1, (1,), generator=generator))
    else:
        count = int(case.density)
    chosen = torch.randperm(length, generator=generator)[: max(1, min(count, length))]
    mask = torch.zeros(frames, sk.NUM_JOINTS, dtype=torch.bool)
    for joint in case.joints:
        mask[chosen, joint] = True
    return mask


def _known_names(
    names: str | Sequence[str] | None, default: Sequence[str], known: Sequence[str] | dict, what: str
) -> list[str]:
    """`names` (a comma-separated string or a list; None: `default`), each one of `known`; InputError naming
    `what` for an unknown name or an empty list."""
    if names is None:
        names = default
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        raise InputError(f"unknown {what} {unknown or names}; choose from {', '.join(known)}")
    return list(names)


def parse_cases(names: str | Sequence[str] | None) -> list[BenchCase]:
    return [CASES[n] for n in _known_names(names, DEFAULT_CASES, CASES, "bench case(s)")]


def parse_schedules(names: str | Sequence[str] | None) -> list[str]:
    return list(dict.fromkeys(_known_names(names, DEFAULT_SCHEDULES, SCHEDULES, "schedule(s)")))


def parse_batch_sizes(text: str | Sequence[int] | None) -> list[int]:
    if text is None:
        return list(DEFAULT_BATCH_SIZES)
    if isinstance(text, str):
        try:
            sizes = [int(v) for v in text.split(",") if v.strip()]
        except ValueError:
            raise InputError(f"batch sizes must be integers separated by commas, got {text!r}") from None
    else:
        sizes = [int(v) for v in text]
    if not sizes or any(s < 1 for s in sizes):
        raise InputError(f"batch sizes must be positive, got {text!r}")
    return list(dict.fromkeys(sizes))


# ---------------------------------------------------------------------------------------------------- samples


@dataclass
class BenchSample:
    """A prompt and the ground-truth joints (length, 22, 3) that its control targets are taken from."""

    name: str
    text: str
    joints: np.ndarray

    @property
    def length(self) -> int:
        return int(self.joints.shape[0])


def _crop_length(frames: int, length: int | None) -> int:
    usable = min(frames, sk.MAX_FRAMES) if length is None else length
    return usable // sk.UNIT_LENGTH * sk.UNIT_LENGTH


def _pick(candidates: list[BenchSample], count: int, seed: int) -> list[BenchSample]:
    order = np.random.default_rng(seed).permutation(len(candidates))
    picked = [candidates[i] for i in order[:count]]
    while len(picked) < count:  # fewer clips than samples: reuse them (the masks differ per sample)
        picked.append(picked[len(picked) % len(order)])
    return picked


def data_samples(
    data_dir: str | Path,
    count: int,
    *,
    length: int | None = sk.MAX_FRAMES,
    split: str = "test",
    seed: int = 0,
) -> list[BenchSample]:
    """`count` samples from a HumanML3D-layout folder's split: clips of at least `length` frames, cropped to
    their first `length` frames (length None: each clip's own length, up to 196, rounded down to a multiple
    of 4)."""

    records = [r for r in read_split(Path(data_dir), split) if "@" not in r.name]  # whole clips
    long_enough = [r for r in records if length is None or len(r.features) >= length]
    if not long_enough:
        raise InputError(f"no {split} clip of {data_dir} has {length} frames; use a shorter --length")
    candidates = []
    for record in long_enough:
        frames = _crop_length(len(record.features), length)
        joints = features_to_joints(torch.as_tensor(record.features[:frames], dtype=torch.float32)).numpy()
        candidates.append(BenchSample(record.name, record.captions[0].text, joints))
    return _pick(candidates, count, seed)


def synthetic_samples(
    count: int, *, length: int | None = sk.MAX_FRAMES, seed: int = 0, max_tries: int | None = None
) -> list[BenchSample]:
    """Plausible targets without a data set: procedurally synthesized clips (`maskcontrol.data.synth`)."""
    max_tries = max_tries or 40 * count
    found: list[BenchSample] = []
    for index in range(max_tries):
        clip = synthesize_clip(seed, index)
        text = clip.captions[0].text if clip.captions else "a person moves"
        if length is None or len(clip.joints) >= length:
            frames = _crop_length(len(clip.joints), length)
            found.append(BenchSample(clip.name, text, clip.joints[:frames].astype(np.float32)))
            if len(found) >= count:
                break
    if not found:
        raise InputError(
            f"no synthesized clip reached {length} frames in {max_tries} tries; use a shorter --length"
        )
    return _pick(found, count, seed)


# ---------------------------------------------------------------------------------------------------- models


def random_pipeline(preset_name: str, *, seed: int = 0, normalizer=None, device: str | torch.device = "cpu"):
    """A randomly initialised pipeline of a size preset (with a control branch), for timing only."""

    try:
        config = preset(preset_name)
    except ValueError as error:
        raise InputError(str(error)) from None
    torch.manual_seed(seed)
    tokenizer = MotionTokenizer(config.tokenizer)
    transformer = MaskedTransformer(config.transformer)
    branch = ControlBranch(ControlConfig(transformer=config.transformer), base=transformer)
    return MaskControlPipeline(
        tokenizer,
        transformer,
        ResidualTransformer(config.residual),
        normalizer or humanml3d_normalizer(),
        control_branch=branch,
        device=device,
    )


def _parameters(module) -> int:
    return int(sum(p.numel() for p in module.parameters())) if module is not None else 0


def model_info(pipe) -> dict:
    return {
        "tokenizer_width": pipe.tokenizer.config.width,
        "code_dim": pipe.tokenizer.config.code_dim,
        "num_quantizers": pipe.tokenizer.config.num_quantizers,
        "transformer_layers": pipe.transformer.config.num_layers,
        "transformer_width": pipe.transformer.config.latent_dim,
        "parameters": {
            "tokenizer": _parameters(pipe.tokenizer),
            "decoder": _parameters(pipe.tokenizer.decoder),
            "transformer": _parameters(pipe.transformer),
            "residual": _parameters(pipe.residual),
            "control_branch": _parameters(pipe.control_branch),
        },
        "has_residual": pipe.residual is not None,
        "has_control_branch": pipe.control_branch is not None,
    }


def encode_prompts(pipe, texts: list[str], *, seed: int = 0) -> tuple[Tensor, dict]:
    """Text vectors (B, C) of the prompts, and how they were made (and the encoder's time per prompt)."""
    unique = list(dict.fromkeys(texts))
    try:
        encoder = pipe.text_encoder
        encoder.encode(unique[:1])  # load and warm up
        start = time.perf_counter()
        vectors = encoder.encode(unique).to(pipe.device)
        seconds = (time.perf_counter() - start) / len(unique)
        info = {"text_encoder": pipe.text_encoder_spec, "seconds_per_prompt": seconds}
    except (InputError, ImportError, OSError, RuntimeError) as error:
        g = torch.Generator().manual_seed(seed)
        vectors = torch.randn(len(unique), pipe.transformer.config.cond_dim, generator=g)
        vectors = (vectors / vectors.norm(dim=-1, keepdim=True)).to(pipe.device)
        info = {
            "text_encoder": None,
            "seconds_per_prompt": None,
            "note": f"text encoder unavailable ({str(error)[:200]}); random unit text vectors",
        }
    by_text = dict(zip(unique, vectors, strict=True))
    return torch.stack([by_text[t] for t in texts]), info


# ---------------------------------------------------------------------------------------------------- timing


class _Clock:
    def __init__(self, device: torch.device):
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._open: dict[str, list[float]] = defaultdict(list)
        self._cuda = device.type == "cuda"

    def now(self) -> float:
        if self._cuda:
            torch.cuda.synchronize()
        return time.perf_counter()

    def add(self, key: str, seconds: float) -> None:
        self.seconds[key] += seconds
        self.calls[key] += 1

    def open(self, key: str) -> None:
        self._open[key].append(self.now())

    def close(self, key: str) -> None:
        if self._open[key]:
            self.add(key, self.now() - self._open[key].pop())


class _Mark(torch.autograd.Function):
    """Identity whose backward opens or closes a timed interval."""

    @staticmethod
    def forward(ctx, x, clock, key, opening):  # noqa: ANN001
        ctx.clock, ctx.key, ctx.opening = clock, key, opening
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad):  # noqa: ANN001
        (ctx.clock.open if ctx.opening else ctx.clock.close)(ctx.key)
        return grad, None, None, None


def _timed(fn: Callable, clock: _Clock, key: str, *, backward: bool = False) -> Callable:
    def wrapped(x, *args, **kwargs):
        track = backward and torch.is_grad_enabled() and isinstance(x, Tensor) and x.requires_grad
        if track:
            x = _Mark.apply(x, clock, f"{key}_backward", False)  # its backward runs last: closes
        start = clock.now()
        y = fn(x, *args, **kwargs)
        clock.add(f"{key}_forward" if backward else key, clock.now() - start)
        if track and isinstance(y, Tensor) and y.requires_grad:
            y = _Mark.apply(y, clock, f"{key}_backward", True)  # its backward runs first: opens
        return y

    return wrapped


@contextmanager
def instrument(models: MotionModels, device: torch.device) -> Iterator[_Clock]:
    """Time the transformers, the decoder and the kinematics of generation while the context is open."""
    clock = _Clock(device)
    patched = []
    for key, module in (
        ("transformer", models.transformer),
        ("control_branch", models.control_branch),
        ("residual", models.residual),
    ):
        if module is not None:
            module.forward = _timed(module.forward, clock, key)
            patched.append(module)
    decoder = models.tokenizer.decoder
    decoder.forward = _timed(decoder.forward, clock, "decoder", backward=True)
    patched.append(decoder)
    original_kinematics = generation.features_to_joints
    generation.features_to_joints = _timed(original_kinematics, clock, "kinematics", backward=True)
    try:
        yield clock
    finally:
        generation.features_to_joints = original_kinematics
        for module in patched:
            del module.forward


# ---------------------------------------------------------------------------------------------------- memory


_STATUS = Path("/proc/self/status")


def _status_kib(field: str) -> int | None:
    try:
        match = re.search(rf"^{field}:\s+(\d+)\s+kB", _STATUS.read_text(), re.MULTILINE)
    except OSError:
        return None
    return int(match.group(1)) if match else None


def _trim_heap() -> None:
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def _reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


@contextmanager
def peak_memory(device: torch.device) -> Iterator[dict]:
    """Yields a dict that holds, after the block, `peak_mb` (growth of the peak over the start) and
    `method`."""
    out: dict = {}
    if device.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats(device)
        before = torch.cuda.memory_allocated(device)
        yield out
        torch.cuda.synchronize()
        out["peak_mb"] = (torch.cuda.max_memory_allocated(device) - before) / 2**20
        out["method"] = "cuda max_memory_allocated growth"
        return
    _trim_heap()
    reset = _reset_peak()
    before = _status_kib("VmRSS")
    peak_before = _status_kib("VmHWM")
    yield out
    peak = _status_kib("VmHWM")
    if before is None or peak is None:
        out["peak_mb"], out["method"] = None, "unavailable (no /proc/self/status)"
    elif reset:
        out["peak_mb"], out["method"] = (peak - before) / 1024, "VmHWM after reset minus VmRSS before"
    else:
        out["peak_mb"] = (peak - max(before, peak_before or 0)) / 1024
        out["method"] = "growth of the process-wide VmHWM (peak could not be reset)"


# ---------------------------------------------------------------------------------------------------- runs


@dataclass
class _Batch:
    indices: list[int]
    cond: Tensor
    lengths: Tensor
    control: ControlTensors | None
    seed: int


def _control(
    samples: list[BenchSample], masks: list[Tensor], indices: list[int], frames: int
) -> ControlTensors:
    targets = torch.zeros(len(indices), frames, sk.NUM_JOINTS, 3)
    mask = torch.zeros(len(indices), frames, sk.NUM_JOINTS, dtype=torch.bool)
    for row, i in enumerate(indices):
        n = samples[i].length
        targets[row, :n] = torch.as_tensor(samples[i].joints)
        mask[row, :n] = masks[i][:n]
    return ControlTensors(targets, mask, mask.to(targets.dtype))


def _batches(
    samples: list[BenchSample],
    cond: Tensor,
    masks: list[Tensor] | None,
    batch: int,
    calls: int,
    seed: int,
    device: torch.device,
) -> list[_Batch]:
    """Batch 1: every sample once. Larger batches: `calls` batches cycling through the samples."""
    if batch == 1:
        groups = [[i] for i in range(len(samples))]
    else:
        groups = [[(c * batch + k) % len(samples) for k in range(batch)] for c in range(calls)]
    out = []
    for number, indices in enumerate(groups):
        lengths = torch.tensor([samples[i].length for i in indices])
        frames = int(lengths.max())
        control = _control(samples, masks, indices, frames).to(device) if masks is not None else None
        out.append(_Batch(indices, cond[indices], lengths.to(device), control, seed + 1000 * batch + number))
    return out


def _generate(
    models: MotionModels,
    item: _Batch,
    schedule: OptimizationSchedule | str,
    device: torch.device,
    rig: Rig | None,
):
    generator = torch.Generator(device=device).manual_seed(item.seed)
    if device.type == "cuda":
        torch.cuda.synchronize()
    start, cpu_start = time.perf_counter(), time.process_time()
    out = generate_motion(
        models, item.cond, item.lengths, control=item.control, schedule=schedule, rig=rig, generator=generator
    )
    if device.type == "cuda":
        torch.cuda.synchronize()
    return time.perf_counter() - start, time.process_time() - cpu_start, out


def _errors(outputs: list, items: list[_Batch]) -> dict:
    pred, target, mask, lengths = [], [], [], []
    frames = max(int(item.control.targets.shape[1]) for item in items)
    for out, item in zip(outputs, items, strict=True):
        pad = frames - out.joints.shape[1]
        pred.append(np.pad(out.joints.cpu().numpy(), ((0, 0), (0, pad), (0, 0), (0, 0))))
        target.append(np.pad(item.control.targets.cpu().numpy(), ((0, 0), (0, pad), (0, 0), (0, 0))))
        mask.append(np.pad(item.control.mask.cpu().numpy(), ((0, 0), (0, pad), (0, 0))))
        lengths.append(item.lengths.cpu().numpy())
    pred, target, mask = np.concatenate(pred), np.concatenate(target), np.concatenate(mask)
    errors = control_errors(pred, target, mask, np.concatenate(lengths))
    distance = np.linalg.norm(pred - target, axis=-1)[mask]
    return {
        "avg_err_cm": errors["avg_err"] * 100,
        "max_err_cm": float(distance.max() * 100) if distance.size else 0.0,
        "over_50cm_pct": errors["loc_fail_50cm"] * 100,
        "over_20cm_pct": errors["loc_fail_20cm"] * 100,
        "traj_fail_50cm_pct": errors["traj_fail_50cm"] * 100,
        "traj_fail_20cm_pct": errors["traj_fail_20cm"] * 100,
        "targets": int(mask.sum()),
        "finite": bool(np.isfinite(pred).all()),
    }


def _measure(
    models: MotionModels,
    items: list[_Batch],
    schedule: OptimizationSchedule | str,
    device: torch.device,
    rig: Rig | None,
    *,
    with_errors: bool,
) -> dict:
    """Run every batch once; seconds per motion, per-call times, peak memory, component split, errors."""
    motions = sum(len(item.indices) for item in items)
    times, cpu_times, outputs = [], [], []
    with peak_memory(device) as memory, instrument(models, device) as clock:
        for item in items:
            seconds, cpu_seconds, out = _generate(models, item, schedule, device, rig)
            times.append(seconds)
            cpu_times.append(cpu_seconds)
            outputs.append(out)
            if out.rig_solution is not None:
                clock.add("rig_solve", out.rig_solve_seconds)
    total = float(sum(times))
    result = {
        "motions": motions,
        "calls": len(items),
        "seconds_per_motion": total / motions,
        "cpu_seconds_per_motion": float(sum(cpu_times)) / motions,
        "seconds_per_call": times,
        "seconds_per_call_median": float(np.median(times)),
        "peak_mb": memory.get("peak_mb"),
        "memory_method": memory.get("method"),
        "breakdown": _component_split(clock, total, motions),
    }
    if with_errors:
        result["errors"] = _errors(outputs, items)
    return result


def _shares_of(seconds: dict[str, float], total: float) -> dict[str, float]:
    """Share of the total time per SHARE_GROUPS entry, from the COMPONENTS' seconds."""
    groups = {
        "transformer": seconds["transformer"] + seconds["control_branch"] + seconds["residual"],
        "decoder": seconds["decoder_forward"] + seconds["decoder_backward"],
        "kinematics": seconds["kinematics_forward"] + seconds["kinematics_backward"],
        "rig_solve": seconds["rig_solve"],
    }
    groups["other"] = max(0.0, total - sum(groups.values()))
    return {k: (v / total if total > 0 else 0.0) for k, v in groups.items()}


def _component_split(clock: _Clock, total: float, motions: int) -> dict:
    seconds = {k: clock.seconds.get(k, 0.0) for k in COMPONENTS}
    return {
        "seconds_per_motion": {k: v / motions for k, v in seconds.items()},
        "share": _shares_of(seconds, total),
        "decoder_calls_forward": int(clock.calls.get("decoder_forward", 0)),
        "decoder_calls_backward": int(clock.calls.get("decoder_backward", 0)),
    }


def scaled_schedule(schedule: OptimizationSchedule, scale: float) -> OptimizationSchedule:
    """The schedule with every iteration count multiplied by `scale` (rounded; 0 keeps 0)."""
    logits = LogitsOptimization(tuple(int(round(i * scale)) for i in schedule.logits.iterations))
    stage = schedule.latent
    objective = None if stage.objective_iterations is None else int(round(stage.objective_iterations * scale))
    latent = dataclasses.replace(
        stage, iterations=int(round(stage.iterations * scale)), objective_iterations=objective
    )
    return dataclasses.replace(schedule, logits=logits, latent=latent)


def _iterations(schedule: OptimizationSchedule, steps: int) -> int:
    return sum(schedule.logits.at(s) for s in range(steps)) + schedule.latent.iterations


def _extrapolated(
    models: MotionModels,
    items: list[_Batch],
    schedule: OptimizationSchedule,
    scale: float,
    device: torch.device,
    steps: int,
    rig: Rig | None,
) -> dict:
    """Time of a fixed-length schedule (no early stop) from runs at `scale` and at 0 iterations, extrapolated
    linearly in the iteration count (errors are not measured)."""
    small = scaled_schedule(schedule, scale)
    zero = scaled_schedule(schedule, 0.0)
    effective = _iterations(small, steps) / max(1, _iterations(schedule, steps))
    at_zero = _measure(models, items, zero, device, rig, with_errors=False)
    at_scale = _measure(models, items, small, device, rig, with_errors=False)

    def line(a: float, b: float) -> float:
        # Never below the run at `scale`, which the full schedule contains (on a loaded machine the run at 0
        # iterations can take longer than it, and the line would fall below zero).
        return max(b, a + (b - a) / effective)

    out = dict(at_scale)
    out["seconds_per_motion"] = line(at_zero["seconds_per_motion"], at_scale["seconds_per_motion"])
    out["seconds_per_call"] = [
        line(a, b) for a, b in zip(at_zero["seconds_per_call"], at_scale["seconds_per_call"], strict=True)
    ]
    out["seconds_per_call_median"] = float(np.median(out["seconds_per_call"]))
    out["cpu_seconds_per_motion"] = line(
        at_zero["cpu_seconds_per_motion"], at_scale["cpu_seconds_per_motion"]
    )
    before, after = at_zero["breakdown"]["seconds_per_motion"], at_scale["breakdown"]["seconds_per_motion"]
    split = {k: line(before[k], after[k]) for k in COMPONENTS}
    out["breakdown"] = {"seconds_per_motion": split, "share": _shares_of(split, out["seconds_per_motion"])}
    out["extrapolated"] = {
        "scale": effective,
        "from_seconds_per_motion": [at_zero["seconds_per_motion"], at_scale["seconds_per_motion"]],
    }
    return out


def _warm_up(
    models: MotionModels,
    samples: list[BenchSample],
    cond: Tensor,
    batch: int,
    seed: int,
    device: torch.device,
    rig: Rig | None,
) -> None:
    """One untimed uncontrolled and one briefly optimised controlled call (allocator and kernel caches)."""
    masks = [torch.zeros(s.length, sk.NUM_JOINTS, dtype=torch.bool) for s in samples]
    for mask in masks:
        mask[:, sk.PELVIS] = True
    items = _batches(samples, cond, masks, batch, 1, seed, device)[:1]
    brief = OptimizationSchedule(LogitsOptimization((1,)), LatentOptimization(3, "lbfgs"))
    _generate(models, dataclasses.replace(items[0], control=None), "none", device, rig)
    _generate(models, items[0], brief, device, rig)


# ---------------------------------------------------------------------------------------------------- bench


def machine_info() -> dict:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count()
    return {
        "cpu": cpu,
        "cores_available": cores,
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


def run_bench(
    pipe,
    samples: list[BenchSample],
    *,
    cases: Sequence[BenchCase] | None = None,
    schedules: Sequence[str] = DEFAULT_SCHEDULES,
    batch_sizes: Sequence[int] = DEFAULT_BATCH_SIZES,
    batch_repeats: int = 1,
    paper_batch_scale: float = 1.0,
    uncontrolled: bool = True,
    finish: bool = True,
    seed: int = 0,
    info: dict | None = None,
    out: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Benchmark `pipe` (a `MaskControlPipeline`) on `samples`; returns (and writes to `out` after every run)
    the JSON-ready result (see the module docstring and `format_markdown`). `finish`: every generation ends
    with the rig solve on the canonical rig, as the pipeline's does (False: the decoder's motion)."""
    cases = list(cases) if cases is not None else parse_cases(None)
    schedules = parse_schedules(list(schedules))
    batch_sizes = parse_batch_sizes(list(batch_sizes))
    if not samples:
        raise InputError("the benchmark needs at least one sample")
    if not 0 < paper_batch_scale <= 1:
        raise InputError(f"paper_batch_scale must be in (0, 1], got {paper_batch_scale}")
    device = pipe.device
    models = pipe.models
    rig = canonical_rig() if finish else None
    say = progress or (lambda message: None)
    cond, text_info = encode_prompts(pipe, [s.text for s in samples], seed=seed)
    generator = torch.Generator().manual_seed(seed)
    masks = {case.name: [case_mask(case, s.length, s.length, generator) for s in samples] for case in cases}
    steps = SamplingConfig().steps
    result: dict = {
        "format": BENCH_FORMAT,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": machine_info(),
        "model": {**(info or {}), **model_info(pipe)},
        "data": {
            "samples": len(samples),
            "lengths": sorted({s.length for s in samples}),
            "sample_lengths": [s.length for s in samples],
            "prompts": [s.text for s in samples],
            "clips": [s.name for s in samples],
            **text_info,
        },
        "settings": {
            "cases": [c.name for c in cases],
            "schedules": schedules,
            "batch_sizes": batch_sizes,
            "batch_repeats": batch_repeats,
            "paper_batch_scale": paper_batch_scale,
            "finish": finish,
            "seed": seed,
            "device": str(device),
        },
        "schedules": {name: SCHEDULES[name].to_dict() for name in schedules},
        "cases": {
            c.name: {
                "description": c.description,
                "joints": [sk.JOINT_NAMES[j] for j in c.joints],
                "density": c.density,
                "targets_per_sample": float(np.mean([int(m.sum()) for m in masks[c.name]])),
            }
            for c in cases
        },
        "uncontrolled": {},
        "results": {c.name: {name: {} for name in schedules} for c in cases},
        "notes": [
            "seconds_per_motion = wall time of generate_motion / motions (text vectors encoded beforehand); "
            "cpu_seconds_per_motion = process CPU time (all threads) / motions",
            "errors: metrics.control_errors (frame reduction); over_*_pct = share of controlled locations",
            "summary: the smallest speed-up of fast over paper, the largest error ratio fast / paper, the "
            "slowest controlled and the uncontrolled seconds per motion at batch 1",
        ],
    }
    if (info or {}).get("random_weights"):
        result["notes"].append("random weights: timings are valid, control errors are meaningless")

    def save() -> None:
        summarize(result)
        if out is not None:
            Path(out).parent.mkdir(parents=True, exist_ok=True)
            atomic_write(out, json.dumps(result, indent=2) + "\n")

    for batch in batch_sizes:
        say(f"batch {batch}: warming up")
        _warm_up(models, samples, cond, batch, seed, device, rig)
        if uncontrolled:
            items = [
                dataclasses.replace(item, control=None)
                for item in _batches(samples, cond, None, batch, batch_repeats, seed, device)
            ]
            entry = _measure(models, items, "none", device, rig, with_errors=False)
            result["uncontrolled"][f"batch_{batch}"] = entry
            say(f"uncontrolled batch {batch}: {entry['seconds_per_motion']:.3f} s/motion")
            save()
        for case in cases:
            items = _batches(samples, cond, masks[case.name], batch, batch_repeats, seed, device)
            for name in schedules:
                schedule = SCHEDULES[name]
                if name == "paper" and batch > 1 and paper_batch_scale < 1 and schedule.tolerance == 0:
                    entry = _extrapolated(models, items, schedule, paper_batch_scale, device, steps, rig)
                else:
                    entry = _measure(models, items, schedule, device, rig, with_errors=True)
                result["results"][case.name][name][f"batch_{batch}"] = entry
                errors = entry.get("errors")
                error_text = f", avg err {errors['avg_err_cm']:.2f} cm" if errors else " (extrapolated)"
                seconds = entry["seconds_per_motion"]
                say(f"{case.name} {name} batch {batch}: {seconds:.3f} s/motion{error_text}")
                save()
    save()
    return result


def summarize(result: dict) -> None:
    """Add speed-ups and error ratios against the paper schedule, and their extremes, to `result`."""
    comparisons: dict = {}
    for case, by_schedule in result["results"].items():
        paper = by_schedule.get("paper", {})
        for name, runs in by_schedule.items():
            if name == "paper":
                continue
            row = {}
            for key, run in runs.items():
                base = paper.get(key)
                if not base:
                    continue
                row[f"speedup_{key}"] = base["seconds_per_motion"] / run["seconds_per_motion"]
                if run.get("errors") and base.get("errors"):
                    row[f"avg_err_ratio_{key}"] = run["errors"]["avg_err_cm"] / max(
                        base["errors"]["avg_err_cm"], 1e-9
                    )
            comparisons.setdefault(case, {})[name] = row
    result["vs_paper"] = comparisons
    summary: dict = {}
    rows = [by.get("fast") for by in comparisons.values() if by.get("fast")]
    for key in (f"batch_{b}" for b in result["settings"]["batch_sizes"]):
        speedups = [row.get(f"speedup_{key}") for row in rows]
        if rows and None not in speedups:
            summary[f"min_speedup_{key}"] = min(speedups)
    ratios = [row.get("avg_err_ratio_batch_1") for row in rows]
    if rows and None not in ratios:
        summary["max_avg_err_ratio_batch_1"] = max(ratios)
    fast_times = [
        by["fast"]["batch_1"]["seconds_per_motion"]
        for by in result["results"].values()
        if "batch_1" in by.get("fast", {})
    ]
    if fast_times:
        summary["fast_controlled_max_seconds_batch_1"] = max(fast_times)
    free = result.get("uncontrolled", {}).get("batch_1")
    if free:
        summary["uncontrolled_seconds_batch_1"] = free["seconds_per_motion"]
    result["summary"] = summary


# ---------------------------------------------------------------------------------------------------- report


def _fmt(value, spec: str = ".3g", missing: str = "–") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return missing
    if isinstance(value, bool):
        return str(value)
    return format(value, spec)


def _shares(run: dict | None) -> str:
    share = ((run or {}).get("breakdown") or {}).get("share")
    if not share:
        return "–"
    return " / ".join(f"{100 * share.get(k, 0.0):.0f}" for k in SHARE_GROUPS)


def _seconds(run: dict | None) -> str:
    run = run or {}
    return _fmt(run.get("seconds_per_motion")) + ("*" if run.get("extrapolated") else "")


def format_markdown(result: dict) -> str:
    """The result as Markdown: a header, one table row per (case, schedule), the uncontrolled row,
    a summary."""
    batches = [f"batch_{b}" for b in result["settings"]["batch_sizes"]]
    model, machine = result["model"], result["machine"]
    weights = " — random weights, errors meaningless" if model.get("random_weights") else ""
    lines = [
        f"Model: {model.get('source', '?')} (decoder width {model['tokenizer_width']}, transformer "
        f"{model['transformer_layers']}x{model['transformer_width']}){weights}; {result['data']['samples']} "
        f"samples, lengths {result['data']['lengths']}; {machine['cpu'] or 'cpu ?'}, "
        f"{machine['torch_threads']} threads, torch {machine['torch']}; "
        + ("rig solve included." if result["settings"].get("finish", True) else "no rig solve."),
        "",
    ]
    tags = [b.replace("batch_", "b") for b in batches]
    head = [
        "case",
        "schedule",
        *(f"s/motion {t}" for t in tags),
        *(f"× vs paper {t}" for t in tags),
        "avg err cm",
        "max err cm",
        "> 50 cm %",
        "> 20 cm %",
        *(f"peak MiB {t}" for t in tags),
        f"transformer / decoder / kinematics / rig solve / other % ({tags[0]})",
    ]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    first = batches[0]
    for case, by_schedule in result["results"].items():
        for name, runs in by_schedule.items():
            vs = result.get("vs_paper", {}).get(case, {}).get(name, {})
            errors = (runs.get(first) or {}).get("errors") or {}
            row = [case, name, *(_seconds(runs.get(b)) for b in batches)]
            row += ["1" if name == "paper" else _fmt(vs.get(f"speedup_{b}"), ".1f") for b in batches]
            row += [
                _fmt(errors.get("avg_err_cm"), ".2f"),
                _fmt(errors.get("max_err_cm"), ".1f"),
                _fmt(errors.get("over_50cm_pct"), ".1f"),
                _fmt(errors.get("over_20cm_pct"), ".1f"),
            ]
            row += [_fmt((runs.get(b) or {}).get("peak_mb"), ".0f") for b in batches]
            row.append(_shares(runs.get(first)))
            lines.append("| " + " | ".join(row) + " |")
    free = result.get("uncontrolled") or {}
    if free:
        row = ["uncontrolled", "–", *(_seconds(free.get(b)) for b in batches), *(["–"] * (len(batches) + 4))]
        row += [_fmt((free.get(b) or {}).get("peak_mb"), ".0f") for b in batches]
        row.append(_shares(free.get(first)))
        lines.append("| " + " | ".join(row) + " |")
    extrapolated = any(
        (runs.get(b) or {}).get("extrapolated")
        for by in result["results"].values()
        for runs in by.values()
        for b in batches
    )
    if extrapolated:
        lines += [
            "",
            "\\* extrapolated linearly in the iteration count from a run with a fraction of the "
            "iterations (errors are from the first batch size).",
        ]
    if result.get("summary"):
        lines += ["", "Summary: " + ", ".join(f"{k} = {_fmt(v)}" for k, v in result["summary"].items())]
    return "\n".join(lines) + "\n"


def bench(
    *,
    model_dir: str | Path | None = None,
    preset_name: str | None = None,
    data_dir: str | Path | None = None,
    samples: int = 10,
    length: int | None = sk.MAX_FRAMES,
    cases: str | Sequence[str] | None = None,
    schedules: str | Sequence[str] | None = None,
    batch_sizes: str | Sequence[int] | None = None,
    batch_repeats: int = 1,
    paper_batch_scale: float = 1.0,
    threads: int | None = None,
    device: str = "cpu",
    seed: int = 0,
    finish: bool = True,
    out: str | Path | None = None,
    markdown: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Load (or build) the model and the samples, run the benchmark, write JSON and Markdown; return the
    result."""

    if samples < 1 or batch_repeats < 1:
        raise InputError("samples and batch repeats must be positive")
    if length is not None and not (sk.MIN_FRAMES <= length <= sk.MAX_FRAMES and length % sk.UNIT_LENGTH == 0):
        raise InputError(f"length must be a multiple of {sk.UNIT_LENGTH} in {sk.MIN_FRAMES}..{sk.MAX_FRAMES}")
    if model_dir is not None and preset_name is not None:
        raise InputError("give either a model folder or a preset, not both")
    if threads is not None:
        if threads < 1:
            raise InputError("threads must be positive")
        torch.set_num_threads(threads)
    case_list = parse_cases(cases)
    schedule_list = parse_schedules(schedules)
    sizes = parse_batch_sizes(batch_sizes)
    if preset_name is not None:
        normalizer = None
        if data_dir is not None:
            normalizer = load_normalizer(Path(data_dir))
        pipe = random_pipeline(preset_name, seed=seed, normalizer=normalizer, device=device)
        info = {"source": f"preset {preset_name}", "preset": preset_name, "random_weights": True}
    else:
        folder = Path(model_dir) if model_dir is not None else default_model_dir()
        pipe = MaskControlPipeline.from_pretrained(folder, device=device)
        info = {"source": str(folder), "dir": str(folder), "random_weights": False}
    if data_dir is not None:
        sample_list = data_samples(data_dir, samples, length=length, seed=seed)
        info["targets"] = f"ground-truth joints of the test split of {data_dir}"
    else:
        sample_list = synthetic_samples(samples, length=length, seed=seed)
        info["targets"] = "procedurally synthesized clips (maskcontrol.data.synth)"
    result = run_bench(
        pipe,
        sample_list,
        cases=case_list,
        schedules=schedule_list,
        batch_sizes=sizes,
        batch_repeats=batch_repeats,
        paper_batch_scale=paper_batch_scale,
        finish=finish,
        seed=seed,
        info=info,
        out=out,
        progress=progress,
    )
    if markdown is not None:
        Path(markdown).parent.mkdir(parents=True, exist_ok=True)
        atomic_write(markdown, format_markdown(result))
    return result
