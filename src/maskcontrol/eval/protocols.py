"""Benchmark evaluation: ONE loop (`evaluate`) for every protocol of the MaskControl paper, and its tables.

    pipe = MaskControlPipeline.from_pretrained(model_dir)
    result = evaluate(pipe, "pelvis", data_dir, repeats=10, evaluator=load_evaluator(model_dir))
    print(result.to_markdown())          # Tab. 2 layout; result.to_dict() holds every number

A `Protocol` says which joints are controlled and how densely (shared/design/maskcontrol-reference.md §4.2),
which rows (`Variant`s: ablation switches) are generated, whether an HSI objective applies (ProgMoGen, §2 of
peers-and-protocols.md), which metric groups are computed and which paper table the result is printed as.
The loop is the same for all of them:

  for each repeat r (fixed seeds: dataset crops/captions = epoch r; masks, generation from (seed, r, batch)):
      for each batch of the (shuffled, optionally `limit`-ed) split:
          build the control mask of the protocol; targets are the GT joints (crop-relative world frame)
          the "Real" row: the ground truth itself goes through the same metric code
          for each variant: generate with the variant's switches (the generator is a parameter)
      per row: FID, R-precision top-1/2/3, MM-Dist, Diversity (+ Multimodality when asked), foot skating,
      max acceleration, control errors (traj / loc at 50 and 20 cm, avg), HSI constraint error / unsuccessful
  mean +- 1.96 std / sqrt(R) over the repeats (`metrics.confidence_interval`)

Protocols (`PROTOCOLS`; joints by name from `skeleton`):
  t2m              text only, no control (Tab. 2 quality columns)
  pelvis           pelvis (GMD / OmniControl pelvis-only, Tab. 2 first section)
  left_foot, right_foot, head, left_wrist, right_wrist    that one joint
  random           one of the 6 standard joints per sample
  all              the 6 standard joints together, on the same frames
  cross            one of the 63 non-empty subsets of the 6 per generation batch (the authors draw one per
                   256-sample call; ours per `batch_size` call)
  all22            all 22 joints together (ours)
  tab5             Tab. 5 component analysis on the pelvis: No Control / w/o Logits Regularizer (logits
                   optimisation only) / w/o Logits Optimization (control branch only) / Full model
  upper_body_edit  Tab. 3: pelvis and both feet from GT on every frame, the upper body from the text
  upper_body_edit_lower9   the same with all 9 lower-body joints (pelvis, hips, knees, ankles, feet)
  hsi_head_height, hsi_barrier, hsi_square   Tab. 4 (objective presets of `objectives.hsi_preset`),
                   rows Unconstrained / MaskControl
Density (control protocols; `--density`): "1", "2", "5" frames, "25%" of the length, "all" frames, or "mixed"
(one of these five per sample, the authors' --density -1, which "-1" also names). Frames are drawn uniformly
without replacement inside the GT length; all controlled joints of a sample share them.

Units: the result holds metres and fractions; the markdown tables show the papers' units (Traj. / Loc. err in
%, Avg. err in cm). Foot skating is trimmed to each length (ProgMoGen; the authors' code divides by 195).
"""

from __future__ import annotations

import json
import logging
import math
import os
import platform
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.linalg import LinAlgWarning

from maskcontrol.eval import metrics as M
from maskcontrol.motion.quality import foot_skating_ratio
from maskcontrol.motion import skeleton as sk
from maskcontrol.generation.control import ControlSignal
from maskcontrol.data.control_masks import cross_combinations, sample_eval_mask
from maskcontrol.errors import InputError

logger = logging.getLogger("maskcontrol")

__all__ = [
    "DENSITIES",
    "PROTOCOLS",
    "EvaluationResult",
    "GeneratedBatch",
    "GenerationRequest",
    "PipelineGenerator",
    "Protocol",
    "RowResult",
    "Variant",
    "evaluate",
    "get_protocol",
    "ground_truth_generator",
    "load_evaluator",
    "run_evaluation",
    "validate_density",
]

DENSITIES = ("1", "2", "5", "25%", "all", "mixed")  # the named densities (--density); "-1" = mixed
SELECTIONS = ("none", "fixed", "one_of", "cross")
TABLES = ("tab2", "tab3", "tab4", "tab5")
METRIC_GROUPS = ("text", "control", "quality", "hsi", "multimodality")
SOURCES = ("dataset", "prompts")
R_PRECISION_BATCH = 32  # texts ranked against each other (every paper)
MULTIMODALITY_TEXTS = 96  # first 3 batches of 32 (MoMask num_mm_batch = 3)
MULTIMODALITY_SAMPLES = 30  # generations per text
MULTIMODALITY_PAIRS = 10


# ============================================================================================================
# Protocols
# ============================================================================================================


@dataclass(frozen=True)
class Variant:
    """One generated row of a table: the ablation switches of the generation."""

    name: str  # row label
    control: bool = True  # pass the protocol's joint control / HSI objective (False: text only)
    use_control_branch: bool = True  # the Logits Regularizer (control branch); False: logits optim. only
    schedule: str | None = None  # logits-optimisation schedule; None: the one given to `evaluate`


@dataclass(frozen=True)
class Protocol:
    """What to measure: controlled joints and density, the rows, an HSI task, the metrics and the table."""

    name: str
    title: str  # table caption
    table: str  # paper layout of the markdown table: tab2 | tab3 | tab4 | tab5
    selection: str = "none"  # none | fixed (all `joints` together) | one_of (one per sample) | cross
    joints: tuple[int, ...] = ()  # the joints the selection draws from
    density: str | None = None  # default density of control protocols (see DENSITIES); None without control
    variants: tuple[Variant, ...] = (Variant("MaskControl"),)
    hsi_task: str | None = None  # objectives.HSI_TASKS name: head_height | barrier | square
    source: str = "dataset"  # dataset: the split's GT clips | prompts: HSI prompts of `frames` frames
    frames: int = sk.MAX_FRAMES  # motion length of a prompt source
    num_prompts: int = 32  # samples of a prompt source (ProgMoGen num_samples_limit=32)
    repeats: int = 10  # default repeats (MaskControl: 10, hard-coded)
    metrics: tuple[str, ...] = ("text", "control", "quality")  # METRIC_GROUPS computed
    joint_label: str = "-"  # the "Joint" column of Tab. 2

    def __post_init__(self) -> None:
        if self.table not in TABLES:
            raise ValueError(f"table must be one of {TABLES}, got {self.table!r}")
        if self.selection not in SELECTIONS:
            raise ValueError(f"selection must be one of {SELECTIONS}, got {self.selection!r}")
        free = self.selection == "none"
        if free != (not self.joints) or free != (self.density is None):
            raise ValueError("a joint selection needs joints and a density; 'none' takes neither")
        if self.density is not None:
            validate_density(self.density)
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {self.source!r}")
        if not self.variants or len({v.name for v in self.variants}) != len(self.variants):
            raise ValueError("a protocol needs variants with distinct names")
        if "Real" in {v.name for v in self.variants}:
            raise ValueError("'Real' is the ground-truth row; name the variants otherwise")
        unknown = set(self.metrics) - set(METRIC_GROUPS)
        if unknown:
            raise ValueError(f"unknown metric groups {sorted(unknown)}; expected {METRIC_GROUPS}")
        if self.repeats < 1 or self.num_prompts < 1 or not sk.MIN_FRAMES <= self.frames <= sk.MAX_FRAMES:
            raise ValueError("repeats and num_prompts must be >= 1 and frames within 40..196")
        if self.source == "prompts" and (self.hsi_task is None or self.selection != "none"):
            raise ValueError("a prompt source is for HSI tasks without joint control")

    @property
    def controlled(self) -> bool:
        return self.selection != "none"

    def with_density(self, density: str) -> Protocol:
        """The protocol at another density (control protocols only)."""
        if not self.controlled:
            raise InputError(f"--density applies to joint-control protocols; {self.name!r} controls no joint")
        return replace(self, density=validate_density(density))

    def to_dict(self) -> dict:
        out = asdict(self)
        out["joints"] = [sk.JOINT_NAMES[j] for j in self.joints]
        return out


def validate_density(density: str | int) -> str:
    """A density name: N frames (1, 2, 5, ...), "25%", "all" or "mixed" ("-1" = mixed, "100%" = all)."""
    text = str(density).strip().lower()
    if text in ("-1", "mixed"):
        return "mixed"
    if text in ("all", "100%"):
        return "all"
    if text.isdigit() and int(text) >= 1:
        return str(int(text))
    if text == "25%":
        return text
    raise InputError(f"unknown density {density!r}; expected one of {', '.join(DENSITIES)} or N frames")


def _control_protocol(
    name: str, title: str, selection: str, joints: Sequence[int], label: str, **kw
) -> Protocol:
    return Protocol(name, title, kw.pop("table", "tab2"), selection=selection, joints=tuple(joints),
                    density=kw.pop("density", "mixed"), joint_label=label, **kw)


def _build_registry() -> dict[str, Protocol]:
    protocols = [Protocol("t2m", "Text-to-motion, no control", "tab2")]
    protocols.append(_control_protocol(
        "pelvis", "Pelvis control (GMD / OmniControl pelvis-only protocol)", "fixed", (sk.PELVIS,), "Pelvis"))
    for joint in (sk.LEFT_FOOT, sk.RIGHT_FOOT, sk.HEAD, sk.LEFT_WRIST, sk.RIGHT_WRIST):
        name = sk.JOINT_NAMES[joint]
        label = name.replace("_", " ").capitalize()
        protocols.append(_control_protocol(name, f"{label} control", "fixed", (joint,), label))
    standard = sk.STANDARD_CONTROL_JOINTS
    protocols += [
        _control_protocol("random", "One random joint of the 6 per sample", "one_of", standard,
                          "Random (1 of 6)"),
        _control_protocol("all", "The 6 standard joints together", "fixed", standard, "All 6"),
        _control_protocol("cross", "Cross combinations: one of the 63 subsets of the 6 per generation batch",
                          "cross", standard, "Cross (63)"),
        _control_protocol("all22", "All 22 joints together (ours)", "fixed", sk.ALL_JOINTS, "All 22"),
        _control_protocol(
            "tab5", "Component analysis on pelvis control (Tab. 5)", "fixed", (sk.PELVIS,), "Pelvis",
            table="tab5",
            variants=(
                Variant("No Control", control=False),
                Variant("w/o Logits Regularizer", use_control_branch=False),
                Variant("w/o Logits Optimization", schedule="none"),
                Variant("Full model"),
            ),
        ),
        _control_protocol(
            "upper_body_edit", "Upper-body editing: pelvis and feet from GT on all frames (Tab. 3)", "fixed",
            (sk.PELVIS, sk.LEFT_FOOT, sk.RIGHT_FOOT), "Pelvis, feet", table="tab3", density="all"),
        _control_protocol(
            "upper_body_edit_lower9", "Upper-body editing: all 9 lower-body joints from GT on all frames",
            "fixed", sk.LOWER_BODY, "Lower body (9)", table="tab3", density="all"),
    ]
    hsi_rows = (Variant("Unconstrained", control=False), Variant("MaskControl"))
    protocols += [
        Protocol("hsi_head_height", "HSI-1 head height constraint (ProgMoGen; GT heights at 0, L//2, L-1)",
                 "tab4", hsi_task="head_height", variants=hsi_rows, repeats=1,
                 metrics=("text", "quality", "hsi")),
        Protocol("hsi_barrier", "HSI-2 avoiding an overhead barrier (ProgMoGen)", "tab4", hsi_task="barrier",
                 variants=hsi_rows, source="prompts", repeats=1, metrics=("quality", "hsi")),
        Protocol("hsi_square", "HSI-3 walking inside a 2 m square (ProgMoGen)", "tab4", hsi_task="square",
                 variants=hsi_rows, source="prompts", repeats=1, metrics=("quality", "hsi")),
    ]
    return {p.name: p for p in protocols}


PROTOCOLS: dict[str, Protocol] = _build_registry()


def get_protocol(protocol: str | Protocol) -> Protocol:
    if isinstance(protocol, Protocol):
        return protocol
    key = str(protocol).strip().lower().replace("-", "_")
    if key not in PROTOCOLS:
        raise InputError(f"unknown protocol {protocol!r}; choose one of {', '.join(PROTOCOLS)}")
    return PROTOCOLS[key]


# ============================================================================================================
# Generators: what produces the motions (the pipeline, or a stub in tests)
# ============================================================================================================


@dataclass
class GenerationRequest:
    """One generation call of the loop."""

    texts: list[str]
    lengths: list[int]  # frames, multiples of 4
    control: list[ControlSignal] | None  # one per sample (length frames each); None: no joint control
    objective: Callable | None  # (joints (B, T, 22, 3), lengths (B,)) -> (B,) loss; None: none
    schedule: str
    use_control_branch: bool
    seed: int
    # Ground truth of the batch: (B, 196, 263) raw features, (B, 196, 22, 3) joints (None for prompt sources).
    # Only oracle generators (tests, `ground_truth_generator`) may read it; the pipeline ignores it.
    reference_features: np.ndarray | None = None
    reference_joints: np.ndarray | None = None


@dataclass
class GeneratedBatch:
    features: np.ndarray  # (B, T, 263) de-normalised, T >= max(lengths)
    joints: np.ndarray  # (B, T, 22, 3) metres


MotionGenerator = Callable[[GenerationRequest], Any]  # returns anything with .features and .joints


class PipelineGenerator:
    """Generation with a `MaskControlPipeline` through `sampling.generate_motion` (the pipeline's own path;
    called directly because evaluation lengths may be as short as 36 frames, which `__call__` refuses)."""

    def __init__(self, pipeline, sampling=None) -> None:
        self.pipeline = pipeline
        self.sampling = sampling

    def __call__(self, request: GenerationRequest) -> GeneratedBatch:
        from maskcontrol.generation.control import stack_controls
        from maskcontrol.generation.generate import generate_motion
        from maskcontrol.generation.targets import ControlTensors

        pipe = self.pipeline
        lengths = torch.tensor(request.lengths, device=pipe.device)
        control = None
        if request.control is not None:
            targets, mask, weights = stack_controls(list(request.control), int(max(request.lengths)))
            control = ControlTensors(targets, mask, weights)
        generator = torch.Generator(device=pipe.device)
        generator.manual_seed(int(request.seed))
        result = generate_motion(
            pipe.models, pipe.encode_text(list(request.texts)), lengths, control=control,
            objective=request.objective, sampling=self.sampling, schedule=request.schedule,
            use_control_branch=request.use_control_branch, generator=generator,
        )
        return GeneratedBatch(result.features.cpu().numpy(), result.joints.cpu().numpy())


def ground_truth_generator(request: GenerationRequest) -> GeneratedBatch:
    """An oracle that returns the batch's ground truth (for tests and sanity checks)."""
    if request.reference_features is None or request.reference_joints is None:
        raise InputError("the ground-truth generator needs a dataset source")
    return GeneratedBatch(request.reference_features, request.reference_joints)


# ============================================================================================================
# Data sources
# ============================================================================================================


@dataclass
class _Batch:
    indices: list[int]
    texts: list[str]
    tokens: list[str] | None  # `word/POS` captions for the evaluator; None for prompt sources
    lengths: list[int]
    features: np.ndarray | None  # (B, 196, 263) raw GT, zero after each length
    joints: np.ndarray | None  # (B, 196, 22, 3) GT metres, zero after each length


class _DatasetSource:
    """The split's clips: (caption, crop, length) of each record, re-drawn each repeat (dataset epoch)."""

    def __init__(self, data_dir: Path, split: str, limit: int | None, seed: int, min_length: int) -> None:
        from maskcontrol.data.dataset import TextMotionDataset

        self.dataset = TextMotionDataset(data_dir, split, with_joints=True, seed=seed)
        self.size = len(self.dataset) if limit is None else min(limit, len(self.dataset))
        self.seed = seed
        self.min_length = min_length

    def batches(self, repeat: int, batch_size: int) -> list[list[int]]:
        order = np.random.default_rng([self.seed, repeat, 11]).permutation(self.size).tolist()
        return [order[i : i + batch_size] for i in range(0, len(order), batch_size)]

    def load(self, indices: list[int], repeat: int) -> _Batch | None:
        self.dataset.set_epoch(repeat)
        items = [self.dataset[i] for i in indices]
        keep = [k for k, it in enumerate(items) if int(it["length"]) >= self.min_length]
        if not keep:
            return None
        items = [items[k] for k in keep]
        frames = self.dataset.max_frames
        lengths = [int(it["length"]) for it in items]
        valid = (np.arange(frames)[None] < np.array(lengths)[:, None])[..., None]  # (B, T, 1)
        features = self.dataset.normalizer.denormalize(np.stack([it["features"].numpy() for it in items]))
        return _Batch(
            [indices[k] for k in keep], [it["caption"] for it in items], [it["tokens"] for it in items],
            lengths,
            (features * valid).astype(np.float32), np.stack([it["joints"].numpy() for it in items]),
        )

    @property
    def settings(self) -> dict:
        return {"source": "dataset", "records": len(self.dataset), "samples": self.size}


class _PromptSource:
    """HSI prompts (objectives.HSI_PROMPTS, ProgMoGen's locomotion captions) cycled, all `frames` long."""

    def __init__(self, count: int, frames: int) -> None:
        from maskcontrol.generation.objectives import HSI_PROMPTS

        self.prompts = HSI_PROMPTS
        self.size = count
        self.frames = frames

    def batches(self, repeat: int, batch_size: int) -> list[list[int]]:
        return [list(range(i, min(i + batch_size, self.size))) for i in range(0, self.size, batch_size)]

    def load(self, indices: list[int], repeat: int) -> _Batch:
        texts = [self.prompts[i % len(self.prompts)] for i in indices]
        return _Batch(indices, texts, None, [self.frames] * len(indices), None, None)

    @property
    def settings(self) -> dict:
        return {"source": "prompts", "samples": self.size, "frames": self.frames,
                "prompts": list(self.prompts)}


# ============================================================================================================
# Per-batch control and HSI objectives
# ============================================================================================================


def _seed(*parts: int) -> int:
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0])


def _protocol_mask(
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
            rows.append(sample_eval_mask([length], frames, joints=(joint,), density=density,
                                         generator=generator))
        mask = torch.cat(rows)
    else:  # cross: one combination for the whole generation batch
        combos = cross_combinations(protocol.joints)
        combo = combos[int(torch.randint(len(combos), (1,), generator=generator))]
        mask = sample_eval_mask(lengths, frames, joints=combo, density=density, generator=generator)
    return mask.numpy()


class _PerSampleObjective:
    """A batch objective made of one objective per sample (HSI presets are built for one length)."""

    def __init__(self, objectives: list[Callable]) -> None:
        self.objectives = objectives

    def __call__(self, joints: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        losses = [obj(joints[i : i + 1], lengths[i : i + 1]) for i, obj in enumerate(self.objectives)]
        return torch.cat(losses)


def _hsi_tasks(protocol: Protocol, batch: _Batch) -> list:
    from maskcontrol.generation.objectives import hsi_preset

    tasks = []
    for b, (text, length) in enumerate(zip(batch.texts, batch.lengths, strict=True)):
        kwargs = {}
        if protocol.hsi_task == "head_height":  # the targets are the GT head heights at 0, L//2, L-1
            keyframes = [0, length // 2, length - 1]
            kwargs["head_heights"] = tuple(float(h) for h in batch.joints[b, keyframes, sk.HEAD, 1])
        tasks.append(hsi_preset(protocol.hsi_task, length, text=text, **kwargs))
    return tasks


def _hsi_measure(tasks: list, joints: np.ndarray, lengths: list[int]) -> tuple[np.ndarray, np.ndarray]:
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


# ============================================================================================================
# Metrics of one row in one repeat (the same code for the ground truth and for every variant)
# ============================================================================================================


@dataclass
class _Rows:
    """Per-row accumulation over the batches of one repeat."""

    joints: list[np.ndarray] = field(default_factory=list)  # (B, 196, 22, 3)
    features: list[np.ndarray] = field(default_factory=list)  # (B, 196, 263) raw
    hsi_error: list[np.ndarray] = field(default_factory=list)
    hsi_failed: list[np.ndarray] = field(default_factory=list)
    mm_embeddings: list[np.ndarray] = field(default_factory=list)  # (B, S, D)
    seconds: float = 0.0


def _pad_frames(x: np.ndarray, frames: int, lengths: list[int]) -> np.ndarray:
    """(B, T, ...) -> (B, frames, ...), zero at and after each length."""
    x = np.asarray(x, dtype=np.float32)
    if x.shape[1] < frames:
        x = np.concatenate([x, np.zeros((x.shape[0], frames - x.shape[1], *x.shape[2:]), np.float32)], axis=1)
    x = x[:, :frames].copy()
    for b, length in enumerate(lengths):
        x[b, length:] = 0.0
    return x


class _TextMetrics:
    """Evaluator embeddings and the Guo et al. metrics."""

    def __init__(self, evaluator, vectorizer) -> None:
        self.evaluator = evaluator.eval()
        self.vectorizer = vectorizer
        self.normalizer = evaluator.normalizer
        self.device = evaluator.feature_mean.device

    @torch.no_grad()
    def texts(self, tokens: list[str]) -> np.ndarray:
        from maskcontrol.eval.evaluator import encode_captions

        out = []
        for i in range(0, len(tokens), 64):
            words, pos, n = encode_captions(
                self.vectorizer, tokens[i : i + 64], self.evaluator.config.max_text_len)
            out.append(self.evaluator.embed_texts(words, pos, n).float().cpu().numpy())
        return np.concatenate(out)

    @torch.no_grad()
    def motions(self, features: np.ndarray, lengths: np.ndarray) -> np.ndarray:
        out = []
        for i in range(0, len(features), 64):
            x = torch.as_tensor(self.normalizer.normalize(features[i : i + 64]), dtype=torch.float32)
            embedded = self.evaluator.embed_motions(x.to(self.device), lengths[i : i + 64])
            out.append(embedded.float().cpu().numpy())
        return np.concatenate(out)


def _safe(fn: Callable[[], float], notes: set[str], what: str) -> float:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", LinAlgWarning)  # singular covariances: noted by the caller
            return float(fn())
    except (InputError, ValueError, np.linalg.LinAlgError) as error:
        notes.add(f"{what}: not computed ({' '.join(str(error).split())[:160]})")
        return float("nan")


def _row_metrics(
    protocol: Protocol,
    rows: _Rows,
    lengths: np.ndarray,
    masks: np.ndarray | None,
    gt_joints: np.ndarray | None,
    text: _TextMetrics | None,
    text_embeddings: np.ndarray | None,
    gt_embeddings: np.ndarray | None,
    rng_seed: int,
    groups: set[str],
    notes: set[str],
) -> dict[str, float]:
    joints = np.concatenate(rows.joints)
    out: dict[str, float] = {}
    n = len(joints)
    if "text" in groups and text is not None and text_embeddings is not None:
        motion = text.motions(np.concatenate(rows.features), lengths)
        batch = min(R_PRECISION_BATCH, n)
        top = min(3, batch)
        r = M.r_precision(text_embeddings, motion, batch=batch, top_k=top)
        for k in range(3):
            out[f"r_precision_top{k + 1}"] = float(r[k]) if k < top else float("nan")
        out["matching_score"] = M.matching_score(text_embeddings, motion, batch=batch)
        out["fid"] = _safe(lambda: M.fid(gt_embeddings, motion), notes, "fid")
        if n <= motion.shape[1]:
            notes.add(f"fid: {n} samples for {motion.shape[1]}-d embeddings (singular covariances)")
        pairs = min(100, n)
        out["diversity"] = _safe(
            lambda: M.diversity(motion, pairs=300, small_set_pairs=pairs, rng=rng_seed), notes, "diversity")
        if n <= 300 and pairs < 100:
            notes.add(f"diversity: {pairs} pairs (fewer than 100 samples)")
        if rows.mm_embeddings:
            out["multimodality"] = M.multimodality(np.concatenate(rows.mm_embeddings), MULTIMODALITY_PAIRS,
                                                   rng=rng_seed)
    if "quality" in groups:
        out["foot_skating"] = foot_skating_ratio(joints, lengths)
        out["max_acceleration"] = M.max_acceleration(joints, lengths)
    if "control" in groups and masks is not None:
        out.update(M.control_errors(joints, gt_joints, masks, lengths))
    if "hsi" in groups and rows.hsi_error:
        errors, failed = np.concatenate(rows.hsi_error), np.concatenate(rows.hsi_failed)
        out["constraint_error"] = float(errors.mean())
        out["unsuccessful_rate"] = float(failed.mean())
    return out


# ============================================================================================================
# Results
# ============================================================================================================


@dataclass
class RowResult:
    name: str
    values: dict[str, list[float]]  # metric -> one value per repeat

    def mean(self, metric: str) -> float:
        return self.summary()[metric][0]

    def summary(self) -> dict[str, tuple[float, float]]:
        """metric -> (mean, 95% CI half width) over the repeats."""
        return {k: M.confidence_interval(np.asarray(v, dtype=np.float64)) for k, v in self.values.items()}


# Columns of each table: (header, metric, scale, decimals). Scale 100: a fraction shown in %, or m in cm.
_REAL = "Real"
_COLUMNS: dict[str, list[tuple[str, str, float, int]]] = {
    "tab2": [
        ("R-prec top-3 ↑", "r_precision_top3", 1, 3), ("FID ↓", "fid", 1, 3),
        ("Diversity →", "diversity", 1, 3),
        ("Foot skating ↓", "foot_skating", 1, 4), ("Traj err (50cm) % ↓", "traj_fail_50cm", 100, 2),
        ("Loc err (50cm) % ↓", "loc_fail_50cm", 100, 2), ("Avg err (cm) ↓", "avg_err", 100, 2),
    ],
    "tab3": [
        ("R-prec top-1 ↑", "r_precision_top1", 1, 3), ("R-prec top-2 ↑", "r_precision_top2", 1, 3),
        ("R-prec top-3 ↑", "r_precision_top3", 1, 3), ("FID ↓", "fid", 1, 3),
        ("MM-Dist ↓", "matching_score", 1, 3), ("Diversity →", "diversity", 1, 3),
        ("Lower-body avg err (cm) ↓", "avg_err", 100, 2),
    ],
    "tab4": [
        ("Foot skate ↓", "foot_skating", 1, 3), ("Max acc ↓", "max_acceleration", 1, 3),
        ("Constraint err ↓", "constraint_error", 1, 3), ("Unsuccessful ↓", "unsuccessful_rate", 1, 3),
        ("FID ↓", "fid", 1, 3), ("Diversity →", "diversity", 1, 3),
        ("R-prec top-3 ↑", "r_precision_top3", 1, 3),
    ],
    "tab5": [
        ("R-prec top-3 ↑", "r_precision_top3", 1, 3), ("FID ↓", "fid", 1, 3),
        ("Foot skat. ↓", "foot_skating", 1, 4), ("Traj err ↓", "traj_fail_50cm", 100, 2),
        ("Loc err ↓", "loc_fail_50cm", 100, 2), ("Avg err ↓", "avg_err", 100, 2),
    ],
}
# Every metric, for the detail table and the JSON's units.
METRIC_UNITS: dict[str, str] = {
    "r_precision_top1": "fraction", "r_precision_top2": "fraction", "r_precision_top3": "fraction",
    "matching_score": "evaluator units", "fid": "evaluator units", "diversity": "evaluator units",
    "multimodality": "evaluator units", "foot_skating": "fraction of frame pairs",
    "max_acceleration": "m/frame^2", "traj_fail_50cm": "fraction", "loc_fail_50cm": "fraction",
    "avg_err": "m",
    "traj_fail_20cm": "fraction", "loc_fail_20cm": "fraction", "constraint_error": "m",
    "unsuccessful_rate": "fraction",
}


def _cell(summary: dict[str, tuple[float, float]], metric: str, scale: float, decimals: int, ci: bool) -> str:
    if metric not in summary:
        return "-"
    mean, half = summary[metric]
    if not math.isfinite(mean):
        return "n/a"
    text = f"{round(mean * scale, decimals) + 0.0:.{decimals}f}"  # + 0.0: no "-0.000"
    return f"{text} ± {half * scale:.{decimals}f}" if ci and math.isfinite(half) else text


@dataclass
class EvaluationResult:
    protocol: Protocol
    rows: list[RowResult]  # "Real" first when the source has ground truth
    settings: dict
    seeds: dict
    timings: dict
    machine: dict
    notes: list[str]

    def row(self, name: str) -> RowResult:
        for row in self.rows:
            if row.name == name:
                return row
        raise KeyError(f"no row {name!r}; rows: {[r.name for r in self.rows]}")

    @property
    def repeats(self) -> int:
        return int(self.settings["repeats"])

    def to_dict(self) -> dict:
        return {
            "protocol": self.protocol.to_dict(),
            "rows": [
                {"name": r.name,
                 "metrics": {k: {"mean": m, "ci95": c} for k, (m, c) in r.summary().items()},
                 "per_repeat": r.values}
                for r in self.rows
            ],
            "units": {k: v for k, v in METRIC_UNITS.items() if any(k in r.values for r in self.rows)},
            "settings": self.settings,
            "seeds": self.seeds,
            "timings": self.timings,
            "machine": self.machine,
            "notes": self.notes,
        }

    def to_json(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(_jsonable(self.to_dict()), indent=2) + "\n")
        return path

    def to_markdown(self, *, details: bool = True) -> str:
        """The table in the paper's layout (mean ± 95% CI when repeats > 1), then every metric."""
        p = self.protocol
        ci = self.repeats > 1
        columns = _COLUMNS[p.table]
        if p.table == "tab4":  # HSI-2/3 (prompt sources) have no text-motion columns
            columns = [c for c in columns if any(c[1] in r.values for r in self.rows)]
        if p.table == "tab2":
            header = ["Method", "Joint"] + [c[0] for c in columns]
        else:
            header = ["Method"] + [c[0] for c in columns]
        s = self.settings
        lines = [
            f"### {p.title}",
            "",
            f"protocol `{p.name}`, {s['samples']} samples x {s['repeats']} repeats, "
            + (f"density {s['density']}, " if s.get("density") else "")
            + f"schedule {s['schedule']}, seed {s['seed']}"
            + (", mean ± 95% CI" if ci else ""),
            "",
            "| " + " | ".join(header) + " |",
            "|" + "|".join("---" for _ in header) + "|",
        ]
        for row in self.rows:
            summary = row.summary()
            cells = [row.name]
            if p.table == "tab2":
                cells.append("-" if row.name == _REAL else p.joint_label)
            cells += [_cell(summary, metric, scale, dec, ci) for _, metric, scale, dec in columns]
            lines.append("| " + " | ".join(cells) + " |")
        if details:
            metrics = [m for m in METRIC_UNITS if any(m in r.values for r in self.rows)]
            units = ", ".join(f"{m} {METRIC_UNITS[m]}" for m in metrics)
            lines += ["", f"All metrics (raw units: {units})",
                      "", "| Method | " + " | ".join(metrics) + " |", "|---" * (len(metrics) + 1) + "|"]
            for row in self.rows:
                summary = row.summary()
                cells = [row.name] + [_cell(summary, m, 1, 4, ci) for m in metrics]
                lines.append("| " + " | ".join(cells) + " |")
        if self.notes:
            lines += [""] + [f"- {note}" for note in self.notes]
        return "\n".join(lines) + "\n"


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _machine(device: str) -> dict:
    info = {
        "platform": platform.platform(), "python": platform.python_version(), "torch": torch.__version__,
        "numpy": np.__version__, "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
        "device": device,
    }
    if device.startswith("cuda") and torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(torch.device(device))
    return info


# ============================================================================================================
# The loop
# ============================================================================================================


def _positive(value, name: str, *, allow_none: bool = False) -> int | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or int(value) < 1:
        raise InputError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def evaluate(
    pipeline,
    protocol: str | Protocol,
    data_dir: str | os.PathLike | None = None,
    *,
    split: str = "test",
    repeats: int | None = None,
    limit: int | None = None,
    batch_size: int = 32,
    seed: int = 0,
    density: str | None = None,
    schedule: str = "fast",
    evaluator=None,
    vectorizer=None,
    generator: MotionGenerator | None = None,
    multimodality: bool = False,
    progress: bool = True,
) -> EvaluationResult:
    """Evaluate a model on one protocol; every protocol runs through this one loop.

    Args:
        pipeline: a `MaskControlPipeline` (ignored when `generator` is given; may then be None).
        protocol: a `PROTOCOLS` name or a `Protocol`.
        data_dir: a HumanML3D-layout folder (needed unless the protocol's source is prompts).
        split: the split to evaluate (test).
        repeats: passes over the data (default: the protocol's, 10 for control protocols); mean +- 95% CI.
        limit: only the first N samples of the split (smoke runs); prompt sources: N prompts.
        batch_size: samples per generation call (R-precision always ranks 32 texts, or all of a smaller set).
        seed: base seed: dataset crops/captions, masks, generation and diversity draws derive from it.
        density: override the protocol's density (control protocols only).
        schedule: logits-optimisation schedule "fast" | "paper" | "none" (variants may fix their own).
        evaluator: an `evaluator.Evaluator` (its own normaliser); None skips FID / R-precision / MM-Dist /
            Diversity. vectorizer: its word vectors (default `MiniLMWordVectorizer`).
        generator: request -> (features, joints); default `PipelineGenerator(pipeline)`.
        multimodality: also generate 30 motions for each of the first 96 texts (expensive).
        progress: tqdm progress bars on stderr.
    """
    from tqdm.auto import tqdm

    from maskcontrol.generation.schedule import schedule_from_name

    started = time.perf_counter()
    protocol = get_protocol(protocol)
    if density is not None:
        protocol = protocol.with_density(density)
    repeats = _positive(protocol.repeats if repeats is None else repeats, "repeats")
    limit = _positive(limit, "limit", allow_none=True)
    batch_size = _positive(batch_size, "batch_size")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed!r}")
    schedule_from_name(schedule)
    for variant in protocol.variants:
        if variant.schedule is not None:
            schedule_from_name(variant.schedule)
    if generator is None:
        if pipeline is None:
            raise InputError("evaluate needs a pipeline or a generator")
        generator = PipelineGenerator(pipeline)
    groups = set(protocol.metrics) | ({"multimodality"} if multimodality else set())

    if protocol.source == "dataset":
        if data_dir is None:
            raise InputError(f"protocol {protocol.name!r} needs a dataset folder (--data)")
        min_length = sk.MIN_FRAMES if protocol.hsi_task else sk.UNIT_LENGTH  # HSI presets need >= 40 frames
        source: _DatasetSource | _PromptSource = _DatasetSource(Path(data_dir), split, limit, seed,
                                                                min_length)
    else:
        source = _PromptSource(limit or protocol.num_prompts, protocol.frames)
    has_gt = protocol.source == "dataset"

    text = None
    notes: set[str] = set()
    if "text" in groups and has_gt:
        if evaluator is None:
            notes.add("text-motion metrics (FID, R-precision, MM-Dist, Diversity) skipped: no evaluator")
        else:
            if vectorizer is None:
                from maskcontrol.eval.evaluator import MiniLMWordVectorizer

                vectorizer = MiniLMWordVectorizer()
            if vectorizer.dim != evaluator.config.word_dim:
                raise InputError(f"the evaluator reads {evaluator.config.word_dim}-d words, the vectorizer "
                                 f"gives {vectorizer.dim}-d (the official evaluator needs GloVe vectors)")
            text = _TextMetrics(evaluator, vectorizer)
    if "multimodality" in groups and text is None:
        notes.add("multimodality skipped: needs an evaluator and a dataset source")

    frames = sk.MAX_FRAMES
    row_names = ([_REAL] if has_gt else []) + [v.name for v in protocol.variants]
    values: dict[str, dict[str, list[float]]] = {name: {} for name in row_names}
    generation_seconds = {v.name: 0.0 for v in protocol.variants}
    generated_samples = {v.name: 0 for v in protocol.variants}
    seeds_used: list[list[int]] = []
    dropped = 0
    repeat_seconds = []
    metric_seconds = 0.0

    for repeat in range(repeats):
        repeat_start = time.perf_counter()
        rows = {name: _Rows() for name in row_names}
        lengths_all, masks_all, gt_joints_all, tokens_all = [], [], [], []
        repeat_seeds = []
        batches = source.batches(repeat, batch_size)
        bar = tqdm(batches, desc=f"{protocol.name} {repeat + 1}/{repeats}", unit="batch",
                   disable=not progress, file=sys.stderr, leave=False)
        for batch_index, indices in enumerate(bar):
            batch = source.load(indices, repeat)
            if batch is None:
                dropped += len(indices)
                continue
            dropped += len(indices) - len(batch.indices)
            b = len(batch.lengths)
            mask = None
            if protocol.controlled:
                mask_generator = torch.Generator().manual_seed(_seed(seed, repeat, batch_index, 1))
                mask = _protocol_mask(protocol, batch.lengths, frames, mask_generator)
            tasks = _hsi_tasks(protocol, batch) if protocol.hsi_task else None
            lengths_all += batch.lengths
            if mask is not None:
                masks_all.append(mask)
            if has_gt:
                gt_joints_all.append(batch.joints)
                tokens_all += batch.tokens
                real = rows[_REAL]
                real.joints.append(batch.joints)
                real.features.append(batch.features)
                if tasks is not None:
                    error, failed = _hsi_measure(tasks, batch.joints, batch.lengths)
                    real.hsi_error.append(error)
                    real.hsi_failed.append(failed)
            generation_seed = _seed(seed, repeat, batch_index, 2)
            repeat_seeds.append(generation_seed)
            for variant in protocol.variants:
                control = None
                objective = None
                if variant.control and mask is not None:
                    control = [
                        ControlSignal(batch.joints[i, :n], mask[i, :n], mask[i, :n].astype(np.float32))
                        for i, n in enumerate(batch.lengths)
                    ]
                if variant.control and tasks is not None:
                    objective = _PerSampleObjective([t.objective for t in tasks])
                request = GenerationRequest(
                    texts=list(batch.texts if tasks is None else [t.text for t in tasks]),
                    lengths=list(batch.lengths), control=control, objective=objective,
                    schedule=variant.schedule or schedule, use_control_branch=variant.use_control_branch,
                    seed=generation_seed, reference_features=batch.features, reference_joints=batch.joints,
                )
                t0 = time.perf_counter()
                out = generator(request)
                generation_seconds[variant.name] += time.perf_counter() - t0
                generated_samples[variant.name] += b
                joints = _pad_frames(out.joints, frames, batch.lengths)
                features = _pad_frames(out.features, frames, batch.lengths)
                row = rows[variant.name]
                row.joints.append(joints)
                row.features.append(features)
                if tasks is not None:
                    error, failed = _hsi_measure(tasks, joints, batch.lengths)
                    row.hsi_error.append(error)
                    row.hsi_failed.append(failed)
                first = len(lengths_all) - b  # index of the batch's first sample in this repeat
                if "multimodality" in groups and text is not None and first < MULTIMODALITY_TEXTS:
                    row.mm_embeddings.append(_multimodality_embeddings(generator, request, text, frames))
        bar.close()
        seeds_used.append(repeat_seeds)
        if not lengths_all:
            raise InputError("no sample to evaluate (every sample is shorter than the protocol needs)")

        t0 = time.perf_counter()
        lengths = np.asarray(lengths_all)
        masks = np.concatenate(masks_all) if masks_all else None
        gt_joints = np.concatenate(gt_joints_all) if gt_joints_all else None
        text_embeddings = gt_embeddings = None
        if text is not None:
            text_embeddings = text.texts(tokens_all)
            gt_embeddings = text.motions(np.concatenate(rows[_REAL].features), lengths)
        diversity_seed = _seed(seed, repeat, 3)
        for name in row_names:
            result = _row_metrics(protocol, rows[name], lengths, masks, gt_joints, text, text_embeddings,
                                  gt_embeddings, diversity_seed, groups, notes)
            for metric, value in result.items():
                values[name].setdefault(metric, []).append(value)
        metric_seconds += time.perf_counter() - t0
        repeat_seconds.append(time.perf_counter() - repeat_start)
        logger.info("%s repeat %d/%d done in %.1f s", protocol.name, repeat + 1, repeats, repeat_seconds[-1])

    if dropped:
        notes.add(f"{dropped // repeats} sample(s) per repeat dropped: shorter than {sk.MIN_FRAMES} frames "
                  "(the HSI presets need at least that)")
    device = str(getattr(pipeline, "device", "cpu")) if pipeline is not None else "cpu"
    settings = {
        "protocol": protocol.name, "data_dir": str(data_dir) if data_dir is not None else None,
        "split": split, "repeats": repeats, "limit": limit, "samples": len(lengths_all),
        "batch_size": batch_size, "seed": seed,
        "density": protocol.density, "schedule": schedule,
        "variants": [asdict(v) for v in protocol.variants],
        "r_precision_batch": min(R_PRECISION_BATCH, len(lengths_all)),
        "foot_skating": "trimmed to each length (ProgMoGen), 0.05 m height, 0.5 m/s, 5-frame window",
        "control_error": "per-frame mean over the controlled joints (GMD compute_kps_error), strict",
        "real_row": "the ground truth through the same metric code; its FID is against itself (0)",
        "evaluator": None if text is None else {
            "config": text.evaluator.config.to_dict(), "vectorizer": type(text.vectorizer).__name__},
        "generator": type(generator).__name__ if not hasattr(generator, "__name__") else generator.__name__,
        "multimodality": "multimodality" in groups and text is not None,
        **source.settings,
    }
    if pipeline is not None:
        settings["pipeline"] = {
            "control_branch": getattr(pipeline, "control_branch", None) is not None,
            "residual": getattr(pipeline, "residual", None) is not None,
            "text_encoder": getattr(pipeline, "text_encoder_spec", None),
        }
        if getattr(pipeline, "control_branch", None) is None and protocol.controlled:
            notes.add("the pipeline has no control branch: rows run logits optimisation only")
    seeds = {
        "base": seed,
        "dataset": {"seed": seed, "epoch_per_repeat": list(range(repeats)),
                    "order": "numpy default_rng([seed, repeat, 11]).permutation"},
        "mask": "numpy SeedSequence([seed, repeat, batch, 1]) -> torch.Generator",
        "generation": "numpy SeedSequence([seed, repeat, batch, 2]); the same for every variant",
        "diversity": "numpy SeedSequence([seed, repeat, 3])",
        "generation_per_repeat": seeds_used,
    }
    timings = {
        "total_s": time.perf_counter() - started,
        "per_repeat_s": repeat_seconds,
        "metrics_s": metric_seconds,
        "generation_s": generation_seconds,
        "generation_s_per_sample": {
            k: generation_seconds[k] / max(1, generated_samples[k]) for k in generation_seconds},
    }
    return EvaluationResult(protocol, [RowResult(n, values[n]) for n in row_names], settings, seeds, timings,
                            _machine(device), sorted(notes))


def _multimodality_embeddings(
    generator, request: GenerationRequest, text: _TextMetrics, frames: int
) -> np.ndarray:
    """(B, S, D) evaluator embeddings of S = 30 more generations per text of a request (other seeds)."""
    out = []
    for k in range(MULTIMODALITY_SAMPLES):
        again = replace(request, seed=_seed(request.seed, k, 4))
        generated = generator(again)
        features = _pad_frames(generated.features, frames, request.lengths)
        out.append(text.motions(features, np.asarray(request.lengths)))
    return np.stack(out, axis=1)


# ============================================================================================================
# Loading and the command line
# ============================================================================================================


def load_evaluator(
    model_dir: str | os.PathLike | None = None,
    *,
    path: str | os.PathLike | None = None,
    data_dir: str | os.PathLike | None = None,
    glove: str | os.PathLike | None = None,
    device: str = "cpu",
):
    """(evaluator, vectorizer), or (None, None) when the model has no evaluator/ and no path is given.

    path: an evaluator component folder (config.json + model.safetensors), or the official T2M `finest.tar`
    (then `glove` is the folder of GloVe `our_vab_*` files and the data folder's Mean/Std its normaliser).
    Default: `model_dir/evaluator`.
    """
    from maskcontrol.models.checkpoint import load_component
    from maskcontrol.eval.evaluator import Evaluator, GloveVectorizer, MiniLMWordVectorizer, load_official_evaluator

    if path is None:
        if model_dir is None or not (Path(model_dir) / "evaluator").is_dir():
            return None, None
        path = Path(model_dir) / "evaluator"
    path = Path(path)
    if path.is_file():
        from maskcontrol.data.dataset import load_normalizer

        normalizer = load_normalizer(Path(data_dir)) if data_dir is not None else None
        evaluator = load_official_evaluator(path, normalizer=normalizer, device=device)
    elif path.is_dir():
        evaluator = load_component(Evaluator, path, device=device).eval()
    else:
        raise InputError(f"evaluator not found: {path}")
    vectorizer = GloveVectorizer(glove) if glove is not None else MiniLMWordVectorizer()
    return evaluator, vectorizer


def _parse_int(value, name: str, *, minimum: int = 1) -> int | None:
    if value is None:
        return None
    try:
        number = int(str(value).strip())
    except ValueError:
        raise InputError(f"--{name} must be an integer, got {value!r}") from None
    if number < minimum:
        raise InputError(f"--{name} must be >= {minimum}, got {number}")
    return number


def run_evaluation(
    protocol: str,
    data_dir: str | os.PathLike,
    *,
    model_dir: str | os.PathLike | None = None,
    repeats=None,
    density: str | None = None,
    limit=None,
    batch_size=32,
    schedule: str = "fast",
    seed=0,
    split: str = "test",
    out: str | os.PathLike | None = None,
    markdown: str | os.PathLike | None = None,
    evaluator_path: str | os.PathLike | None = None,
    glove: str | os.PathLike | None = None,
    device: str = "cpu",
    threads=None,
    multimodality: bool = False,
    progress: bool = True,
) -> EvaluationResult:
    """`maskcontrol evaluate`: validate the arguments, load the model and evaluator, evaluate, write files.
    Numeric arguments may be strings (from the command line); bad ones raise a one-line InputError."""
    from maskcontrol.generation.schedule import schedule_from_name
    from maskcontrol.generation.pipeline import MaskControlPipeline, default_model_dir

    protocol_obj = get_protocol(protocol)
    if density is not None:
        protocol_obj = protocol_obj.with_density(density)
    repeats = _parse_int(repeats, "repeats")
    limit = _parse_int(limit, "limit")
    batch_size = _parse_int(batch_size, "batch-size")
    seed = _parse_int(seed, "seed", minimum=0)
    threads = _parse_int(threads, "threads")
    schedule_from_name(schedule)
    if threads is not None:
        torch.set_num_threads(threads)
    if protocol_obj.source == "dataset" and not Path(data_dir).is_dir():
        raise InputError(f"dataset folder not found: {data_dir}")
    model_dir = Path(model_dir) if model_dir is not None else default_model_dir()
    pipeline = MaskControlPipeline.from_pretrained(model_dir, device=device)
    evaluator, vectorizer = load_evaluator(model_dir, path=evaluator_path, data_dir=data_dir, glove=glove,
                                           device=device)
    result = evaluate(
        pipeline, protocol_obj, data_dir, split=split, repeats=repeats, limit=limit, batch_size=batch_size,
        seed=seed, schedule=schedule, evaluator=evaluator, vectorizer=vectorizer, multimodality=multimodality,
        progress=progress,
    )
    result.settings["model_dir"] = str(model_dir)
    if out is not None:
        result.to_json(out)
    if markdown is not None:
        path = Path(markdown)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(result.to_markdown())
    return result
