"""Tab. 5's "w/o Logits Optimization" row (the control branch alone, no rig solve) beside "No Control", under
inference variants of the branch: `current` (what generation does: the residual channel from the previous
step's DES motion) or `holey` (from the step's input tokens, known ids decoded and [MASK] as the codebook
mean: the regime the branch is trained in) or `textcfg` (as `current`, but the unconditional pass of
classifier-free guidance runs the base without the branch, so the guidance amplifies the control as well as
the text),
each optionally under other sampling settings (`current@temperature=0.3+cond_scale=1`).

usage: python branch_alone_inference.py THREADS DATA_DIR LIMIT REPEATS MODEL VARIANT[,VARIANT...]
(MODEL: a model folder or `-` for the bundled one; SPLIT=val for the validation split)
"""

import dataclasses
import functools
import os
import sys
import time

import torch
import torch.nn.functional as F

from maskcontrol.eval import protocols
from maskcontrol.eval.loop import run_evaluation
from maskcontrol.generation import generate, unmasking
from maskcontrol.generation.unmasking import (
    PAD_SCORE,
    SamplingConfig,
    _check_lengths,
    _eval_mode,
    as_lengths,
    classifier_free_guidance,
    cosine_schedule,
    mask_lowest_confidence,
    sample_ids,
    top_k_filter,
    valid_mask,
)

original = unmasking.unmask_base_layer
original_guidance = unmasking.classifier_free_guidance


def control_guidance(model, inputs, cond, lengths, cond_scale, **batched):
    """u + s (c - u) with u the base alone on the null text and c the controlled model on the text."""
    if "control" not in batched or cond_scale == 1:
        return original_guidance(model, inputs, cond, lengths, cond_scale, **batched)
    conditional = model(inputs, cond, lengths, **batched)
    unconditional = model.base(inputs, torch.zeros_like(cond), lengths)
    return unconditional + cond_scale * (conditional - unconditional)


@torch.no_grad()
def holey_unmask(model, cond, lengths_tokens, config=None, *, control=None, step_hook=None, generator=None):
    hook = step_hook
    if control is None or hook is None or hook.control is None:
        return original(
            model, cond, lengths_tokens, config, control=control, step_hook=step_hook, generator=generator
        )
    config = config or SamplingConfig()
    device = cond.device
    lengths = as_lengths(lengths_tokens, device)
    _check_lengths(lengths, cond.shape[0], model.config.max_tokens)
    n = int(lengths.max())
    valid = valid_mask(lengths, n)
    ids = torch.where(valid, model.mask_id, model.pad_id)
    scores = torch.where(valid, 0.0, PAD_SCORE)
    codebook = hook.models.tokenizer.codebook(0)
    with _eval_mode(model):
        for t in torch.linspace(0, 1, config.steps, device=device):
            counts = (cosine_schedule(t) * lengths).round().clamp(min=1)
            is_masked = mask_lowest_confidence(scores, counts)
            ids = torch.where(is_masked, model.mask_id, ids)
            known = codebook[ids.clamp(min=0, max=codebook.shape[0] - 1)]
            latent = torch.where((ids == model.mask_id)[..., None], codebook.mean(0), known)
            current = hook.decode(latent.masked_fill(~valid[..., None], 0.0))
            control = generate.control_encoding(hook.models.control_branch, hook.control, current)
            logits = classifier_free_guidance(model, ids, cond, lengths, config.cond_scale, control=control)
            predicted = sample_ids(
                top_k_filter(logits, config.topk_ratio), temperature=config.temperature, generator=generator
            )
            ids = torch.where(is_masked, predicted, ids)
            confidence = F.softmax(logits, dim=-1).gather(-1, predicted[..., None])[..., 0]
            scores = confidence.masked_fill(~is_masked, PAD_SCORE)
    return ids.masked_fill(~valid, -1)


threads, data, limit, repeats, model, variants = sys.argv[1:]
tab5 = protocols.PROTOCOLS["tab5"]
rows = (protocols.Variant("No Control", control=False), protocols.Variant("Branch", schedule="none"))
branch_only = dataclasses.replace(tab5, variants=rows)
for variant in variants.split(","):
    name, _, fields = variant.partition("@")
    generate.unmask_base_layer = holey_unmask if name == "holey" else original
    unmasking.classifier_free_guidance = control_guidance if name == "textcfg" else original_guidance
    changes = {}
    for field in filter(None, fields.split("+")):
        key, value = field.split("=")
        changes[key] = float(value)
    generate.SamplingConfig = unmasking.SamplingConfig = functools.partial(SamplingConfig, **changes)
    start = time.perf_counter()
    result = run_evaluation(
        branch_only,
        data,
        model_dir=None if model == "-" else model,
        limit=int(limit),
        repeats=int(repeats),
        threads=int(threads),
        finish=False,
        split=os.environ.get("SPLIT", "test"),
        progress=False,
    )
    print(f"{variant} ({time.perf_counter() - start:.0f} s)", flush=True)
    for line in result.to_markdown().splitlines():
        if line.startswith("| No Control") or line.startswith("| Branch"):
            print("   ", line, flush=True)
