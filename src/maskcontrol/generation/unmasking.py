"""Sampling motion tokens: the one unmasking loop of the base layer and the residual-layer pass (MoMask).

- `unmask_base_layer`: confidence-based iterative unmasking (MaskGIT) of layer-0 ids, with classifier-free
  guidance, optionally through the control branch (`ControlledTransformer`, fed the encoding of the control
  signal) and with a per-step hook that may change the logits and the control encoding of the next step (the
  Logits Optimization and the refreshed control signal of MaskControl).
- `predict_residual_layers`: quantizer layers 1..Q-1, one CFG-guided pass each.

Everything runs under no_grad in eval mode; every submodule's train/eval flag is restored afterwards.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from maskcontrol.models.config import Config
from maskcontrol.models.control_branch import ControlledTransformer
from maskcontrol.models.gumbel import gumbel_noise
from maskcontrol.models.masking import cosine_schedule, mask_lowest_confidence
from maskcontrol.models.transformer import MaskedTransformer, ResidualTransformer, as_lengths
from maskcontrol.padding import valid_mask

PAD_SCORE = 1e5  # confidence given to tokens that must never be re-masked (pads, already revealed tokens)

# step_hook(step, logits (B, N, K), is_masked (B, N), control (B, N, D) or None) -> (logits, control): what
# the step samples from, and the control encoding the next step's forward passes see.
StepHook = Callable[[int, Tensor, Tensor, Tensor | None], tuple[Tensor, Tensor | None]]


@dataclass(frozen=True)
class SamplingConfig(Config):
    """Sampling settings of the masked generative model (MoMask defaults)."""

    steps: int = 10  # unmasking steps of the base layer
    cond_scale: float = 4.0  # classifier-free guidance of the base layer
    # ... of the base layer under joint control. Both guidance passes see the control, so the guidance scales
    # the text's pull and not the control branch's: at 4 the text overrides the branch (EVALUATION.md Tab. 5).
    control_cond_scale: float = 2.0
    residual_cond_scale: float = 5.0  # classifier-free guidance of the residual layers
    temperature: float = 1.0  # sampling temperature of the base layer (the confidence ignores it)
    topk_ratio: float = 0.9  # keep the top (1 - ratio) K codes when sampling

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError("steps must be >= 1")
        if self.temperature <= 0:
            raise ValueError("temperature must be positive")
        if not 0.0 <= self.topk_ratio < 1.0:
            raise ValueError(f"topk_ratio must be in [0, 1) (0 keeps all codes), got {self.topk_ratio}")

    def under_joint_control(self) -> SamplingConfig:
        """These settings with the base layer's guidance at `control_cond_scale`."""
        return dataclasses.replace(self, cond_scale=self.control_cond_scale)


def top_k_filter(logits: Tensor, ratio: float) -> Tensor:
    """Keep the top ceil((1 - ratio) K) logits per position, the rest become -inf (MoMask `top_k`)."""
    if not 0.0 <= ratio < 1.0:
        raise ValueError(f"topk_ratio must be in [0, 1) (0 keeps all codes), got {ratio}")
    k = max(1, math.ceil((1.0 - ratio) * logits.shape[-1]))
    if k >= logits.shape[-1]:
        return logits
    kth = logits.topk(k, dim=-1).values[..., -1:]
    return logits.masked_fill(logits < kth, float("-inf"))


def sample_ids(
    logits: Tensor,
    *,
    temperature: float = 1.0,
    gumbel: bool = False,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Ids (B, N) from logits (B, N, K): Gumbel-argmax of logits / temperature, or a categorical draw."""
    if gumbel:
        return (logits / max(temperature, 1e-10) + gumbel_noise(logits, generator)).argmax(-1)
    probs = F.softmax(logits / temperature, dim=-1)
    flat = torch.multinomial(probs.reshape(-1, probs.shape[-1]), 1, generator=generator)
    return flat.reshape(probs.shape[:-1])


def classifier_free_guidance(
    model: nn.Module, inputs: Tensor, cond: Tensor, lengths: Tensor, cond_scale: float, **batched: Tensor
) -> Tensor:
    """u + s (c - u) with c = model(inputs, cond, lengths, **batched) and u the same with the null text; s = 1
    skips u. `batched` are per-sample keyword inputs (B, ...) of the model (a control encoding,
    a layer index).

    Both passes run as one forward of the doubled batch [conditional; unconditional] (half the calls, which is
    what costs at small batch sizes on a CPU). The null text is the zero vector, exactly what `force_uncond`
    feeds the condition projection, so this equals two separate passes in eval mode.
    """
    if cond_scale == 1:
        return model(inputs, cond, lengths, **batched)
    doubled = {name: torch.cat([value, value]) for name, value in batched.items()}
    both = model(
        torch.cat([inputs, inputs]),
        torch.cat([cond, torch.zeros_like(cond)]),
        torch.cat([lengths, lengths]),
        **doubled,
    )  # (2B, N, K)
    cond_logits, uncond_logits = both.chunk(2)
    return uncond_logits + cond_scale * (cond_logits - uncond_logits)


@contextmanager
def _eval_mode(*modules: nn.Module) -> Iterator[None]:
    # Every submodule's flag is restored on its own: a wrapper built in training mode around modules in eval
    # mode (ControlledTransformer around a loaded base) must not switch them to training mode on exit.
    modes = [(sub, sub.training) for m in modules for sub in m.modules()]
    try:
        for m in modules:
            m.eval()
        yield
    finally:
        for sub, mode in modes:
            sub.training = mode


def _check_lengths(lengths: Tensor, batch: int, max_tokens: int) -> None:
    if lengths.shape != (batch,) or int(lengths.min()) < 1 or int(lengths.max()) > max_tokens:
        raise ValueError(
            f"lengths_tokens must be (B={batch},) values in 1..{max_tokens} (frames // 4), "
            f"got {lengths.tolist()}"
        )


@torch.no_grad()
def unmask_base_layer(
    model: MaskedTransformer | ControlledTransformer,
    cond: Tensor,
    lengths_tokens: Tensor | Sequence[int],
    config: SamplingConfig | None = None,
    *,
    control: Tensor | None = None,
    step_hook: StepHook | None = None,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Layer-0 ids by confidence-based iterative unmasking (MaskGIT / MoMask `generate`).

    At step k of `config.steps` (t = k / (steps - 1)) the round(cos(pi t / 2) * length) >= 1 least confident
    of the tokens predicted at the previous step are masked again, per sample and over its own length; tokens
    that survive a step are never masked again. Logits are guided by CFG, u + s (c - u).

    Args:
        model: a `MaskedTransformer`, or a `ControlledTransformer` when `control` is given.
        cond: (B, cond_dim) text vectors.
        lengths_tokens: (B,) real tokens per sample, 1..max_tokens.
        config: steps, CFG scale, temperature and top-k of the sampling.
        control: (B, N, D) control encoding of the first step (`ControlBranch.encode`), or None.
        step_hook: applied to the guided logits of each step before filtering, sampling and confidence; it
            returns the logits to use and the control encoding of the next step (`StepHook`). The loop runs
            under no_grad: a hook that needs autograd wraps its body in torch.enable_grad().
        generator: a torch.Generator on cond's device, for reproducible draws.
    Returns:
        (B, N) long ids with N = max(lengths); real positions in [0, K), pads -1.
    """
    config = config or SamplingConfig()
    device = cond.device
    lengths = as_lengths(lengths_tokens, device)
    _check_lengths(lengths, cond.shape[0], model.config.max_tokens)
    n = int(lengths.max())
    valid = valid_mask(lengths, n)
    ids = torch.where(valid, model.mask_id, model.pad_id)
    scores = torch.where(valid, 0.0, PAD_SCORE)
    with _eval_mode(model):
        for step, t in enumerate(torch.linspace(0, 1, config.steps, device=device)):
            counts = (cosine_schedule(t) * lengths).round().clamp(min=1)
            is_masked = mask_lowest_confidence(scores, counts)
            ids = torch.where(is_masked, model.mask_id, ids)
            controlled = {} if control is None else {"control": control}
            logits = classifier_free_guidance(model, ids, cond, lengths, config.cond_scale, **controlled)
            if step_hook is not None:
                logits, control = step_hook(step, logits, is_masked, control)  # (B, N, K), (B, N, D)
            predicted = sample_ids(
                top_k_filter(logits, config.topk_ratio), temperature=config.temperature, generator=generator
            )
            ids = torch.where(is_masked, predicted, ids)
            confidence = F.softmax(logits, dim=-1).gather(-1, predicted[..., None])[..., 0]
            scores = confidence.masked_fill(~is_masked, PAD_SCORE)
    return ids.masked_fill(~valid, -1)


@torch.no_grad()
def predict_residual_layers(
    model: ResidualTransformer,
    base_ids: Tensor,
    cond: Tensor,
    lengths_tokens: Tensor | Sequence[int],
    config: SamplingConfig | None = None,
    *,
    generator: torch.Generator | None = None,
) -> Tensor:
    """All quantizer layers (B, N, Q): layer 0 = base_ids, layers 1..Q-1 predicted one after another, each in
    one CFG-guided pass (`config.residual_cond_scale`), top-k filtered and Gumbel-argmax sampled (MoMask
    `ResidualTransformer.generate`).

    Args:
        model: a `ResidualTransformer`.
        base_ids: (B, N) layer-0 ids (pads may be -1), N >= max(lengths).
        cond: (B, cond_dim) text vectors.
        lengths_tokens: (B,) real tokens per sample.
        generator: a torch.Generator on cond's device, for reproducible draws.
    Returns:
        (B, N, Q) long codes, pads -1.
    """
    config = config or SamplingConfig()
    device = cond.device
    lengths = as_lengths(lengths_tokens, device)
    b, n = base_ids.shape
    _check_lengths(lengths, b, min(n, model.config.max_tokens))
    valid = valid_mask(lengths, n)
    codes = torch.full((b, n, model.num_quantizers), -1, dtype=torch.long, device=device)
    codes[..., 0] = base_ids.masked_fill(~valid, -1)
    with _eval_mode(model):
        for layer in range(1, model.num_quantizers):
            q = torch.full((b,), layer, dtype=torch.long, device=device)
            logits = classifier_free_guidance(
                model, codes.clone(), cond, lengths, config.residual_cond_scale, q=q
            )
            predicted = sample_ids(top_k_filter(logits, config.topk_ratio), gumbel=True, generator=generator)
            codes[..., layer] = predicted.masked_fill(~valid, -1)
    return codes
