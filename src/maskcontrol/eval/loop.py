"""The one evaluation loop, `evaluate`, that every protocol runs through, and `run_evaluation`, its command.

    pipe = MaskControlPipeline.from_pretrained(model_dir)
    evaluator, vectorizer = load_evaluator(model_dir)
    result = evaluate(pipe, "pelvis", data_dir, repeats=10, evaluator=evaluator, vectorizer=vectorizer)
    result.to_markdown()          # Tab. 2 layout; result.to_dict() holds every number

The loop is the same for every protocol (`protocols.PROTOCOLS`):

  for each repeat r (fixed seeds: dataset crops/captions = epoch r; masks, generation from (seed, r, batch)):
      for each batch of the (shuffled, optionally `limit`-ed) split (`sources`):
          build the control mask of the protocol; targets are the GT joints (crop-relative world frame), or
          the HSI tasks of the batch (`conditions`)
          the "Real" row: the ground truth itself goes through the same metric code
          for each variant: generate with the variant's switches (the generator is a parameter, `generators`)
      per row: FID, R-precision top-1/2/3, MM-Dist, Diversity (+ Multimodality when asked), foot skating,
      max acceleration, control errors (traj / loc at 50 and 20 cm, avg), HSI constraint error / unsuccessful
      (`row_metrics`)
  mean +- 1.96 std / sqrt(R) over the repeats (`tables`)

Seeds: every draw derives from the base seed through `derive_seed` (numpy SeedSequence of its parts), so the
variants of a protocol see the same data, masks and generation seed (they are paired), and a run repeats
exactly. The result records the seeds, the settings, the timings and the machine.
"""

from __future__ import annotations

import logging
import os
import platform
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from maskcontrol.errors import InputError
from maskcontrol.eval.conditions import (
    PerSampleObjective,
    control_signals,
    hsi_measure,
    hsi_tasks,
    protocol_mask,
)
from maskcontrol.eval.evaluator import Evaluator
from maskcontrol.eval.evaluator_loading import load_evaluator
from maskcontrol.eval.generators import GenerationRequest, MotionGenerator, PipelineGenerator
from maskcontrol.eval.protocols import REAL_ROW, Protocol, get_protocol, unfinished_row_name
from maskcontrol.eval.row_metrics import (
    R_PRECISION_BATCH,
    RowSamples,
    TextMotionEmbedder,
    pad_frames,
    row_metrics,
)
from maskcontrol.eval.sources import protocol_source
from maskcontrol.eval.tables import EvaluationResult, RowResult
from maskcontrol.eval.word_vectors import MiniLMWordVectorizer, WordVectorizer
from maskcontrol.files import atomic_write
from maskcontrol.generation.pipeline import MaskControlPipeline, default_model_dir
from maskcontrol.generation.schedule import schedule_from_name
from maskcontrol.motion import skeleton as sk

logger = logging.getLogger("maskcontrol")

__all__ = ["MULTIMODALITY_SAMPLES", "MULTIMODALITY_TEXTS", "derive_seed", "evaluate", "run_evaluation"]

MULTIMODALITY_TEXTS = 96  # first 3 batches of 32 (MoMask num_mm_batch = 3)
MULTIMODALITY_SAMPLES = 30  # generations per text


def derive_seed(*parts: int) -> int:
    """A 32-bit seed made of integer parts such as (seed, repeat, batch, purpose), by numpy SeedSequence."""
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0])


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
    finish: bool = True,
    compare_finish: bool = False,
    evaluator: Evaluator | None = None,
    vectorizer: WordVectorizer | None = None,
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
        finish: the rig solve of every generated motion (the default path); False measures the decoder's.
        compare_finish: also a row "<variant> (no rig solve)" per variant, from the same generations before
            their rig solve (paired samples; its seconds leave the rig solve out). Needs `finish`.
        evaluator: an `evaluator.Evaluator` (its own normaliser); None skips FID / R-precision / MM-Dist /
            Diversity. vectorizer: its word vectors (default `MiniLMWordVectorizer`).
        generator: request -> (features, joints); default `PipelineGenerator(pipeline)`.
        multimodality: also generate 30 motions for each of the first 96 texts (expensive).
        progress: tqdm progress bars on stderr.
    """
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
    if compare_finish and not finish:
        raise InputError("comparing with and without the rig solve needs the rig solve (finish)")
    for variant in protocol.variants:
        if variant.schedule is not None:
            schedule_from_name(variant.schedule)
    if generator is None:
        if pipeline is None:
            raise InputError("evaluate needs a pipeline or a generator")
        generator = PipelineGenerator(pipeline)
    groups = set(protocol.metrics) | ({"multimodality"} if multimodality else set())

    source = protocol_source(protocol, data_dir, split, limit, seed)
    has_gt = protocol.source == "dataset"

    text = None
    notes: set[str] = set()
    if "text" in groups and has_gt:
        if evaluator is None:
            notes.add("text-motion metrics (FID, R-precision, MM-Dist, Diversity) skipped: no evaluator")
        else:
            if vectorizer is None:
                vectorizer = MiniLMWordVectorizer()
            if vectorizer.dim != evaluator.config.word_dim:
                raise InputError(
                    f"the evaluator reads {evaluator.config.word_dim}-d words, the vectorizer "
                    f"gives {vectorizer.dim}-d (the official evaluator needs GloVe vectors)"
                )
            text = TextMotionEmbedder(evaluator, vectorizer)
    if "multimodality" in groups and text is None:
        notes.add("multimodality skipped: needs an evaluator and a dataset source")

    frames = sk.MAX_FRAMES
    unfinished_rows = (
        {v.name: unfinished_row_name(v.name) for v in protocol.variants} if compare_finish else {}
    )
    generated_rows = [n for v in protocol.variants for n in (v.name, unfinished_rows.get(v.name)) if n]
    row_names = ([REAL_ROW] if has_gt else []) + generated_rows
    values: dict[str, dict[str, list[float]]] = {name: {} for name in row_names}
    generation_seconds = dict.fromkeys(generated_rows, 0.0)
    generated_samples = dict.fromkeys(generated_rows, 0)
    seeds_used: list[list[int]] = []
    dropped = 0
    repeat_seconds = []
    metric_seconds = 0.0

    for repeat in range(repeats):
        repeat_start = time.perf_counter()
        rows = {name: RowSamples() for name in row_names}
        lengths_all, masks_all, gt_joints_all, tokens_all = [], [], [], []
        repeat_seeds = []
        batches = source.batches(repeat, batch_size)
        bar = tqdm(
            batches,
            desc=f"{protocol.name} {repeat + 1}/{repeats}",
            unit="batch",
            disable=not progress,
            file=sys.stderr,
            leave=False,
        )
        for batch_index, indices in enumerate(bar):
            batch = source.load(indices, repeat)
            if batch is None:
                dropped += len(indices)
                continue
            dropped += len(indices) - len(batch.indices)
            b = len(batch.lengths)
            mask = None
            if protocol.controlled:
                mask_generator = torch.Generator().manual_seed(derive_seed(seed, repeat, batch_index, 1))
                mask = protocol_mask(protocol, batch.lengths, frames, mask_generator)  # (B, 196, 22)
            tasks = hsi_tasks(protocol, batch) if protocol.hsi_task else None
            lengths_all += batch.lengths
            if mask is not None:
                masks_all.append(mask)
            if has_gt:
                gt_joints_all.append(batch.joints)
                tokens_all += batch.tokens
                real = rows[REAL_ROW]
                real.joints.append(batch.joints)
                real.features.append(batch.features)
                if tasks is not None:
                    error, failed = hsi_measure(tasks, batch.joints, batch.lengths)
                    real.hsi_error.append(error)
                    real.hsi_failed.append(failed)
            generation_seed = derive_seed(seed, repeat, batch_index, 2)
            repeat_seeds.append(generation_seed)
            for variant in protocol.variants:
                control = control_signals(batch, mask) if variant.control and mask is not None else None
                objective = None
                if variant.control and tasks is not None:
                    objective = PerSampleObjective([t.objective for t in tasks])
                request = GenerationRequest(
                    texts=list(batch.texts if tasks is None else [t.text for t in tasks]),
                    lengths=list(batch.lengths),
                    control=control,
                    objective=objective,
                    schedule=variant.schedule or schedule,
                    use_control_branch=variant.use_control_branch,
                    seed=generation_seed,
                    finish=finish,
                    reference_features=batch.features,
                    reference_joints=batch.joints,
                )
                t0 = time.perf_counter()
                out = generator(request)
                seconds = time.perf_counter() - t0
                outputs = [(variant.name, out, seconds)]
                if compare_finish:
                    if getattr(out, "unfinished", None) is None:
                        raise InputError("the generator gives no motion before its rig solve to compare with")
                    outputs.append(
                        (unfinished_rows[variant.name], out.unfinished, seconds - out.finish_seconds)
                    )
                for name, motion, motion_seconds in outputs:
                    generation_seconds[name] += motion_seconds
                    generated_samples[name] += b
                    joints = pad_frames(motion.joints, frames, batch.lengths)  # (B, 196, 22, 3)
                    features = pad_frames(motion.features, frames, batch.lengths)  # (B, 196, 263)
                    row = rows[name]
                    row.joints.append(joints)
                    row.features.append(features)
                    if tasks is not None:
                        error, failed = hsi_measure(tasks, joints, batch.lengths)
                        row.hsi_error.append(error)
                        row.hsi_failed.append(failed)
                row = rows[variant.name]
                first = len(lengths_all) - b  # index of the batch's first sample in this repeat
                if "multimodality" in groups and text is not None and first < MULTIMODALITY_TEXTS:
                    row.mm_embeddings.append(_multimodality_embeddings(generator, request, text, frames))
        bar.close()
        seeds_used.append(repeat_seeds)
        if not lengths_all:
            raise InputError("no sample to evaluate (every sample is shorter than the protocol needs)")

        t0 = time.perf_counter()
        lengths = np.asarray(lengths_all)  # (N,)
        masks = np.concatenate(masks_all) if masks_all else None  # (N, 196, 22)
        gt_joints = np.concatenate(gt_joints_all) if gt_joints_all else None  # (N, 196, 22, 3)
        text_embeddings = gt_embeddings = None
        if text is not None:
            text_embeddings = text.texts(tokens_all)  # (N, coemb)
            gt_embeddings = text.motions(np.concatenate(rows[REAL_ROW].features), lengths)  # (N, coemb)
        diversity_seed = derive_seed(seed, repeat, 3)
        for name in row_names:
            result = row_metrics(
                rows[name],
                lengths,
                masks,
                gt_joints,
                text,
                text_embeddings,
                gt_embeddings,
                diversity_seed,
                groups,
                notes,
            )
            for metric, value in result.items():
                values[name].setdefault(metric, []).append(value)
        metric_seconds += time.perf_counter() - t0
        repeat_seconds.append(time.perf_counter() - repeat_start)
        logger.info("%s repeat %d/%d done in %.1f s", protocol.name, repeat + 1, repeats, repeat_seconds[-1])

    if dropped:
        notes.add(
            f"{dropped // repeats} sample(s) per repeat dropped: shorter than {sk.MIN_FRAMES} frames "
            "(the HSI presets need at least that)"
        )
    device = str(getattr(pipeline, "device", "cpu")) if pipeline is not None else "cpu"
    settings = {
        "protocol": protocol.name,
        "data_dir": str(data_dir) if data_dir is not None else None,
        "split": split,
        "repeats": repeats,
        "limit": limit,
        "samples": len(lengths_all),
        "batch_size": batch_size,
        "seed": seed,
        "density": protocol.density,
        "schedule": schedule,
        "finish": finish,
        "compare_finish": compare_finish,
        "variants": [asdict(v) for v in protocol.variants],
        "r_precision_batch": min(R_PRECISION_BATCH, len(lengths_all)),
        "foot_skating": "trimmed to each length (ProgMoGen), 0.05 m height, 0.5 m/s, 5-frame window",
        "control_error": "per-frame mean over the controlled joints (GMD compute_kps_error), strict",
        "real_row": "the ground truth through the same metric code; its FID is against itself (0)",
        "evaluator": None
        if text is None
        else {"config": text.evaluator.config.to_dict(), "vectorizer": type(text.vectorizer).__name__},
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
        "dataset": {
            "seed": seed,
            "epoch_per_repeat": list(range(repeats)),
            "order": "numpy default_rng([seed, repeat, 11]).permutation",
        },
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
            k: generation_seconds[k] / max(1, generated_samples[k]) for k in generation_seconds
        },
    }
    return EvaluationResult(
        protocol,
        [RowResult(n, values[n]) for n in row_names],
        settings,
        seeds,
        timings,
        _machine(device),
        sorted(notes),
    )


def _multimodality_embeddings(
    generator: MotionGenerator, request: GenerationRequest, text: TextMotionEmbedder, frames: int
) -> np.ndarray:
    """(B, S, D) evaluator embeddings of S = 30 more generations per text of a request (other seeds)."""
    out = []
    for k in range(MULTIMODALITY_SAMPLES):
        again = replace(request, seed=derive_seed(request.seed, k, 4))
        generated = generator(again)
        features = pad_frames(generated.features, frames, request.lengths)  # (B, 196, 263)
        out.append(text.motions(features, np.asarray(request.lengths)))  # (B, D)
    return np.stack(out, axis=1)


def _machine(device: str) -> dict:
    """Where the evaluation ran: platform, library versions, threads, device (and the GPU's name)."""
    info = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "device": device,
    }
    if device.startswith("cuda") and torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(torch.device(device))
    return info


# ------------------------------------------------------------------------------------------------------------
# The command: `maskcontrol evaluate`
# ------------------------------------------------------------------------------------------------------------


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
    finish: bool = True,
    compare_finish: bool = False,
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
    evaluator, vectorizer = load_evaluator(
        model_dir, path=evaluator_path, data_dir=data_dir, glove=glove, device=device
    )
    result = evaluate(
        pipeline,
        protocol_obj,
        data_dir,
        split=split,
        repeats=repeats,
        limit=limit,
        batch_size=batch_size,
        seed=seed,
        schedule=schedule,
        finish=finish,
        compare_finish=compare_finish,
        evaluator=evaluator,
        vectorizer=vectorizer,
        multimodality=multimodality,
        progress=progress,
    )
    result.settings["model_dir"] = str(model_dir)
    if out is not None:
        result.to_json(out)
    if markdown is not None:
        path = Path(markdown)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, result.to_markdown())
    return result
