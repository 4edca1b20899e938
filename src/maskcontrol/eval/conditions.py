"""What each batch of an evaluation asks the generator for: the protocol's joint control, or its HSI task.

Joint control: `protocol_mask` draws which ground-truth joints of which frames are targets (the protocol's
selection of joints and its density, `data.control_masks`), `control_signals` turns them into one
`ControlSignal` per sample. HSI: `hsi_tasks` builds one `objectives.hsi_preset` per sample (head height: at
the sample's own GT heights), `PerSampleObjective` makes them one batch objective, and `hsi_measure` scores
any motions (generated or GT) against them.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from maskcontrol.data.control_masks import cross_combinations, sample_eval_mask
from maskcontrol.eval.protocols import Protocol
from maskcontrol.eval.sources import SourceBatch
from maskcontrol.generation.control import ControlSignal
from maskcontrol.generation.objectives import HSITask, hsi_preset
from maskcontrol.generation.objectives.base import for_rig_solve
from maskcontrol.motion import skeleton as sk

__all__ = ["PerSampleObjective", "control_signals", "hsi_measure", "hsi_tasks", "protocol_mask"]


def protocol_mask(
    protocol: Protocol, lengths: list[int], frames: int, generator: torch.Generator
) -> np.ndarray:
    """(B, frames, 22) bool: which GT joints are targets, drawn by the protocol's selection and density."""
    density = protocol.density
    if protocol.selection == "fixed":
        mask = sample_eval_mask(lengths, frames, joints=protocol.joints, density=density, generator=generator)
    elif protocol.selection == "one_of":
        rows = []
        for length in lengths:
            joint = protocol.joints[int(torch.randint(len(protocol.joints), (1,), generator=generator))]
            rows.append(
                sample_eval_mask([length], frames, joints=(joint,), density=density, generator=generator)
            )
        mask = torch.cat(rows)
    else:  # cross: one combination for the whole generation batch
        combos = cross_combinations(protocol.joints)
        combo = combos[int(torch.randint(len(combos), (1,), generator=generator))]
        mask = sample_eval_mask(lengths, frames, joints=combo, density=density, generator=generator)
    return mask.numpy()


def control_signals(batch: SourceBatch, mask: np.ndarray) -> list[ControlSignal]:
    """One signal per sample: the GT joints of `batch` (B, 196, 22, 3) where `mask` (B, 196, 22) is set, each
    cut to the sample's length (all weights 1)."""
    return [
        ControlSignal(batch.joints[i, :n], mask[i, :n], mask[i, :n].astype(np.float32))
        for i, n in enumerate(batch.lengths)
    ]


class PerSampleObjective:
    """A batch objective made of one objective per sample (HSI presets are built for one length)."""

    def __init__(self, objectives: list[Callable]) -> None:
        self.objectives = objectives

    def __call__(self, joints: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        losses = [obj(joints[i : i + 1], lengths[i : i + 1]) for i, obj in enumerate(self.objectives)]
        return torch.cat(losses)

    def for_rig_solve(self) -> PerSampleObjective:
        """The same per sample, each objective as the rig solve weighs it (`objectives.for_rig_solve`)."""
        return PerSampleObjective([for_rig_solve(objective) for objective in self.objectives])


def hsi_tasks(protocol: Protocol, batch: SourceBatch) -> list[HSITask]:
    """The protocol's HSI preset for each sample of the batch, at its length and with its caption."""
    tasks = []
    for b, (text, length) in enumerate(zip(batch.texts, batch.lengths, strict=True)):
        kwargs = {}
        if protocol.hsi_task == "head_height":  # the targets are the GT head heights at 0, L//2, L-1
            keyframes = [0, length // 2, length - 1]
            kwargs["head_heights"] = tuple(float(h) for h in batch.joints[b, keyframes, sk.HEAD, 1])
        tasks.append(hsi_preset(protocol.hsi_task, length, text=text, **kwargs))
    return tasks


def hsi_measure(
    tasks: list[HSITask], joints: np.ndarray, lengths: list[int]
) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample constraint error (B,) metres and unsuccessful (B,) bool (head height: any keyframe >= 5 cm
    off, ProgMoGen; other tasks: any violation, error > 0)."""
    errors, failed = [], []
    for b, (task, length) in enumerate(zip(tasks, lengths, strict=True)):
        x = torch.as_tensor(joints[b : b + 1, :length], dtype=torch.float32)
        out = task.measure(x, torch.tensor([length]))
        error = float(out["constraint_error"].reshape(-1)[0])
        errors.append(error)
        failed.append(bool(out["unsuccessful"].reshape(-1)[0]) if "unsuccessful" in out else error > 0)
    return np.array(errors), np.array(failed)
