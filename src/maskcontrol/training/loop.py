"""One training loop for every stage (tokenizer, transformer, residual, control, evaluator).

A stage is a `TrainingTask`: the module to train and save, its dataset, one step's loss and a validation
metric. `fit` runs it with warm-up + step decay, periodic validation, atomic checkpoints (component folder +
`training_state.pt`), exact resume, and data parallelism across processes started by
`torchrun --nproc_per_node N` (gloo on CPU, NCCL on GPU; bf16 autocast on GPU).

Determinism: the data order of an epoch depends only on (seed, epoch), the randomness of a step only on
(seed, step, rank), so a run resumed from a checkpoint ends with the same weights as an uninterrupted one.

Debugging data parallelism: with the environment variable `MASKCONTROL_DUMP_RANK_STATE=<folder>`, every
process writes its final state dict (parameters and buffers) to `<folder>/rank<r>.safetensors` at the end of
`fit`, so the ranks can be compared (they must be identical).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import safetensors.torch
import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.utils.data import Dataset, default_collate

from maskcontrol.errors import InputError
from maskcontrol.models.checkpoint import load_training_state, save_component, save_training_state
from maskcontrol.models.config import Config
from maskcontrol.progress import progress_bar

logger = logging.getLogger(__name__)

DUMP_RANK_STATE_ENV = "MASKCONTROL_DUMP_RANK_STATE"  # folder for each rank's final state dict (debugging)


def training_state_path(component_dir: Path, stage: str | None = None) -> Path:
    """Where the training state of a component folder lives: `<parent>/training_state/<stage>.pt`, the
    stage defaulting to the component's name (the decoder stage trains the tokenizer's folder)."""
    return component_dir.parent / "training_state" / f"{stage or component_dir.name}.pt"


@dataclass(frozen=True)
class TrainConfig(Config):
    steps: int = 10_000  # optimisation steps in total (across resumes)
    batch_size: int = 64  # global batch (split across processes)
    lr: float = 2e-4  # peak learning rate (AdamW)
    warmup_steps: int = 500  # linear warm-up from lr/warmup to lr
    milestones: tuple[int, ...] = ()  # steps at which the lr is multiplied by gamma
    gamma: float = 0.1  # lr decay factor at each milestone
    weight_decay: float = 0.0  # AdamW weight decay
    betas: tuple[float, float] = (0.9, 0.99)  # AdamW betas
    grad_clip: float = 0.0  # max gradient norm (0 = off)
    log_every: int = 50  # steps between progress logs
    eval_every: int = 1000  # steps between validations (0 = only at the end)
    save_every: int = 500  # steps between checkpoints
    seed: int = 3407  # seed of the data order and of every step's randomness
    num_workers: int = 0  # DataLoader workers per process
    precision: str = "auto"  # "fp32", "bf16" or "auto" (bf16 autocast on CUDA, fp32 on CPU)

    def __post_init__(self) -> None:
        if self.steps <= 0 or self.batch_size <= 0:
            raise ValueError("steps and batch_size must be positive")
        if self.lr <= 0 or self.warmup_steps < 0:
            raise ValueError("lr must be positive and warmup_steps non-negative")
        if self.precision not in ("fp32", "bf16", "auto"):
            raise ValueError("precision must be fp32, bf16 or auto")
        object.__setattr__(self, "milestones", tuple(self.milestones))
        object.__setattr__(self, "betas", tuple(self.betas))


class TrainingTask(Protocol):
    """What `fit` needs from a stage."""

    module: nn.Module  # the trainable component (saved as the checkpoint)
    config: Config  # its architecture config (saved as config.json)
    dataset: Dataset

    def parameters(self) -> Iterator[nn.Parameter]: ...

    def training_step(self, module: nn.Module, batch: Any, generator: torch.Generator) -> tuple[Tensor, dict]:
        """Loss of one batch; `module` is `self.module`, possibly wrapped for data parallelism: call it for
        the forward pass so gradients synchronise."""

    def validate(self) -> dict[str, float]:
        """Validation metrics (run on rank 0 only), the first key being the one to watch."""


@dataclass
class Distributed:
    rank: int = 0
    world_size: int = 1
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(device: str | None = None) -> Distributed:
    """Join the process group that torchrun describes in the environment (or run alone)."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if world_size <= 1:
        return Distributed(device=torch.device(device))
    rank = int(os.environ["RANK"])
    local_rank = int(os.environ.get("LOCAL_RANK", rank))
    if device == "cuda":
        torch.cuda.set_device(local_rank)
        target = torch.device("cuda", local_rank)
    else:
        target = torch.device("cpu")
    if not dist.is_initialized():
        dist.init_process_group("nccl" if target.type == "cuda" else "gloo")
    return Distributed(rank=rank, world_size=world_size, device=target)


def lr_factor(step: int, config: TrainConfig) -> float:
    """Linear warm-up then multiply by gamma at each milestone."""
    warm = min(1.0, (step + 1) / (config.warmup_steps + 1)) if config.warmup_steps else 1.0
    decay = config.gamma ** sum(step >= m for m in config.milestones)
    return warm * decay


def _epoch_order(size: int, seed: int, epoch: int) -> list[int]:
    generator = torch.Generator().manual_seed(seed * 1_000_003 + epoch)
    return torch.randperm(size, generator=generator).tolist()


def _rank_batch(order: list[int], batch_index: int, batch_size: int, rank: int, world_size: int) -> list[int]:
    """The sample indices of one rank in global batch `batch_index`: its contiguous batch_size / world_size
    share of the epoch order, so the ranks together see the global batch, each sample once."""
    per_rank = batch_size // world_size
    start = batch_index * batch_size + rank * per_rank
    return order[start : start + per_rank]


def _step_seed(seed: int, step: int, rank: int) -> int:
    return (seed * 1_000_003 + step * 7919 + rank * 104_729) % (2**63 - 1)


def fit(
    task: TrainingTask,
    config: TrainConfig,
    out_dir: str | Path,
    *,
    resume: bool = False,
    collate: Callable = default_collate,
    distributed: Distributed | None = None,
    on_log: Callable[[int, int, dict], None] | None = None,
    progress: bool = False,
    stage: str | None = None,
) -> dict[str, float]:
    """Train `task` for `config.steps` steps, checkpointing into `out_dir` (a component folder).

    Returns the last validation metrics. With `resume=True`, continues from `out_dir`'s checkpoint.
    `on_log(step, total, metrics)` is called at every log step (rank 0); `progress` shows a bar of the steps.
    `stage` names the training state when it is not the component's (`training_state_path`).
    """
    out_dir = Path(out_dir)
    env = distributed or init_distributed()
    module = task.module.to(env.device)
    params = [p for p in task.parameters() if p.requires_grad]
    if not params:
        raise InputError("the training task has no trainable parameters")
    optimizer = torch.optim.AdamW(params, lr=config.lr, betas=config.betas, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, config))
    step, epoch, batch_in_epoch = 0, 0, 0
    if resume:
        state_path = training_state_path(out_dir, stage)
        if not state_path.is_file():
            raise InputError(f"nothing to resume: {state_path} not found")
        state = load_training_state(state_path, optimizer=optimizer, scheduler=scheduler, restore_rng=False)
        # The weights come from the training state, which is written in one atomic step with the optimizer
        # state: the component folder beside it may be one checkpoint newer if a run died between the two.
        module.load_state_dict(state.extra["model"], strict=True)
        step = state.step
        epoch, batch_in_epoch = int(state.extra["epoch"]), int(state.extra["batch_in_epoch"])
        logger.info("resumed at step %d (epoch %d, batch %d)", step, epoch, batch_in_epoch)

    wrapped: nn.Module = module
    if env.world_size > 1:
        wrapped = nn.parallel.DistributedDataParallel(
            module, device_ids=[env.device.index] if env.device.type == "cuda" else None
        )
    per_rank = config.batch_size // env.world_size
    if per_rank < 1 or config.batch_size % env.world_size:
        raise InputError(
            f"batch size {config.batch_size} must be a multiple of the {env.world_size} processes"
        )
    batches_per_epoch = len(task.dataset) // config.batch_size
    if batches_per_epoch < 1:
        raise InputError(
            f"the dataset has {len(task.dataset)} samples, fewer than one batch of {config.batch_size}"
        )
    use_bf16 = config.precision == "bf16" or (config.precision == "auto" and env.device.type == "cuda")
    autocast = torch.autocast(env.device.type, dtype=torch.bfloat16) if use_bf16 else contextlib.nullcontext()

    metrics: dict[str, float] = {}
    interval_started, interval_steps = time.perf_counter(), 0  # the log interval so far (also after a resume)
    running: dict[str, float] = {}
    module.train()
    bar = progress_bar(config.steps, f"training {out_dir.name}", enabled=progress and env.is_main)
    bar.update(step)
    while step < config.steps:
        if hasattr(task.dataset, "set_epoch"):
            task.dataset.set_epoch(epoch)
        order = _epoch_order(len(task.dataset), config.seed, epoch)
        for batch_index in range(batch_in_epoch, batches_per_epoch):
            if step >= config.steps:
                break
            indices = _rank_batch(order, batch_index, config.batch_size, env.rank, env.world_size)
            batch = collate([task.dataset[i] for i in indices])
            torch.manual_seed(_step_seed(config.seed, step, env.rank))  # dropout and other global-RNG users
            generator = torch.Generator().manual_seed(_step_seed(config.seed + 1, step, env.rank))
            with autocast:
                loss, step_metrics = task.training_step(wrapped, batch, generator)
            if not torch.isfinite(loss):
                raise RuntimeError(f"loss became {loss.item()} at step {step}; lower the learning rate")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if config.grad_clip > 0:
                nn.utils.clip_grad_norm_(params, config.grad_clip)
            optimizer.step()
            scheduler.step()
            step += 1
            bar.update(1)
            bar.set_postfix(loss=f"{loss.item():.4g}", refresh=False)
            batch_in_epoch = batch_index + 1
            interval_steps += 1
            for key, value in {"loss": loss.item(), **step_metrics}.items():
                running[key] = running.get(key, 0.0) + float(value)
            if env.is_main and (step % config.log_every == 0 or step == config.steps):
                averaged = {k: v / interval_steps for k, v in running.items()}
                averaged["lr"] = scheduler.get_last_lr()[0]
                averaged["s/step"] = (time.perf_counter() - interval_started) / interval_steps
                logger.info("step %d/%d %s", step, config.steps, _format(averaged))
                if on_log:
                    on_log(step, config.steps, averaged)
            if step % config.log_every == 0:
                running, interval_started, interval_steps = {}, time.perf_counter(), 0
            if config.eval_every and step % config.eval_every == 0 and step < config.steps and env.is_main:
                metrics = _validate(task, module)
            if step % config.save_every == 0 or step == config.steps:
                _save(task, module, optimizer, scheduler, out_dir, step, epoch, batch_in_epoch, env, stage)
        else:
            epoch += 1
            batch_in_epoch = 0
    bar.close()
    if env.is_main:
        metrics = _validate(task, module)
    dump_dir = os.environ.get(DUMP_RANK_STATE_ENV)
    if dump_dir:
        _dump_rank_state(module, Path(dump_dir), env.rank)
    if env.world_size > 1:
        dist.barrier()
    return metrics


def _dump_rank_state(module: nn.Module, folder: Path, rank: int) -> None:
    """Write this process's state dict to `folder/rank<rank>.safetensors` (debugging data parallelism)."""
    folder.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    safetensors.torch.save_file(state, str(folder / f"rank{rank}.safetensors"))


def _validate(task: TrainingTask, module: nn.Module) -> dict[str, float]:
    module.eval()
    with torch.no_grad():
        metrics = task.validate()
    module.train()
    logger.info("validation: %s", _format(metrics))
    return metrics


def _save(
    task, module, optimizer, scheduler, out_dir, step, epoch, batch_in_epoch, env: Distributed, stage
) -> None:
    if env.is_main:
        save_training_state(
            training_state_path(out_dir, stage),
            optimizer=optimizer,
            scheduler=scheduler,
            step=step,
            extra={
                "epoch": epoch,
                "batch_in_epoch": batch_in_epoch,
                "model": {k: v.detach().cpu().clone() for k, v in module.state_dict().items()},
            },
            save_rng=False,  # every step reseeds from (seed, step, rank)
        )
        save_component(module, task.config, out_dir)
    if env.world_size > 1:
        dist.barrier()


def _format(metrics: dict[str, float]) -> str:
    return " ".join(
        f"{k}={v:.4g}" if isinstance(v, float) and math.isfinite(v) else f"{k}={v}"
        for k, v in metrics.items()
    )
