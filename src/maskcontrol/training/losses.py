"""The training losses of the token models, called by the training stages and checked by the tests.

- Base transformer (MoMask): a cosine-scheduled share of the real tokens is masked (`random_mask`),
  BERT-corrupted (`bert_corrupt`: 10 % random codes, then 88 % of the rest [MASK]), and predicted;
  cross-entropy on the masked positions (`masked_lm_loss`, loss_on="masked"), or on all real positions (the
  Logits Regularizer's logits consistency, loss_on="all").
- Residual transformer: one residual layer q per sample, biased to low q (`q_schedule`), predicted in one pass
  from the sum of the embeddings of layers < q.
- Decoder stage: `contact_slip_loss`, the horizontal speed of grounded feet (`quality.foot_contact_pairs`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from maskcontrol.models.masking import cosine_schedule, mask_lowest_confidence
from maskcontrol.models.transformer import MaskedTransformer, ResidualTransformer
from maskcontrol.motion import skeleton as sk
from maskcontrol.padding import valid_mask


def random_mask(lengths: Tensor, num_tokens: int, *, generator: torch.Generator | None = None) -> Tensor:
    """Training mask (B, N): per sample t ~ U(0, 1), then round(cos(pi t / 2) * length) >= 1 random real
    positions of that sample."""
    b, device = lengths.shape[0], lengths.device
    t = torch.rand(b, generator=generator, device=device)
    counts = (cosine_schedule(t) * lengths).round().clamp(min=1)
    scores = torch.rand(b, num_tokens, generator=generator, device=device)
    scores = scores.masked_fill(~valid_mask(lengths, num_tokens), 2.0)  # pads are never chosen
    return mask_lowest_confidence(scores, counts)


def bert_corrupt(
    ids: Tensor,
    is_masked: Tensor,
    *,
    num_codes: int,
    mask_id: int,
    random_prob: float = 0.1,
    mask_prob: float = 0.88,
    generator: torch.Generator | None = None,
) -> Tensor:
    """BERT corruption of the masked positions: `random_prob` get a random code, `mask_prob` of the rest get
    MASK, the others keep their token (MoMask: 10 %, then 88 %)."""
    device = ids.device
    to_random = is_masked & (torch.rand(ids.shape, generator=generator, device=device) < random_prob)
    to_mask = is_masked & ~to_random & (torch.rand(ids.shape, generator=generator, device=device) < mask_prob)
    random_ids = torch.randint(0, num_codes, ids.shape, generator=generator, device=device)
    return torch.where(to_mask, mask_id, torch.where(to_random, random_ids, ids))


@dataclass
class MaskedInputs:
    input_ids: Tensor  # (B, N) corrupted ids fed to the model (PAD at pads)
    targets: Tensor  # (B, N) true ids (PAD at pads)
    is_masked: Tensor  # (B, N) bool, positions chosen by the mask schedule
    valid: Tensor  # (B, N) bool, real (non-pad) positions


def prepare_masked_inputs(
    model: MaskedTransformer, ids: Tensor, lengths: Tensor, *, generator: torch.Generator | None = None
) -> MaskedInputs:
    """Mask and corrupt layer-0 ids (B, N) of samples with `lengths` (B,) real tokens, for a training step."""
    valid = valid_mask(lengths, ids.shape[1])
    targets = torch.where(valid, ids, model.pad_id)
    is_masked = random_mask(lengths, ids.shape[1], generator=generator)
    corrupted = bert_corrupt(
        targets, is_masked, num_codes=model.num_codes, mask_id=model.mask_id, generator=generator
    )
    return MaskedInputs(input_ids=corrupted, targets=targets, is_masked=is_masked, valid=valid)


@dataclass
class LossOutput:
    loss: Tensor  # () mean cross-entropy over the selected positions
    accuracy: Tensor  # () top-1 accuracy over the same positions


def masked_lm_loss(
    logits: Tensor,
    targets: Tensor,
    *,
    is_masked: Tensor,
    valid: Tensor,
    loss_on: Literal["masked", "all"] = "masked",
) -> LossOutput:
    """Cross-entropy of logits (B, N, K) against targets (B, N).

    loss_on="masked": masked real positions only (MoMask). loss_on="all": every real position (MaskControl's
    Logits Consistency loss).
    """
    if loss_on == "masked":
        select = is_masked & valid
    elif loss_on == "all":
        select = valid
    else:
        raise ValueError(f'loss_on must be "masked" or "all", got {loss_on!r}')
    chosen, labels = logits[select], targets[select]  # (M, K), (M,)
    loss = F.cross_entropy(chosen, labels)
    accuracy = (chosen.detach().argmax(-1) == labels).float().mean()
    return LossOutput(loss=loss, accuracy=accuracy)


def masked_transformer_loss(
    model: MaskedTransformer,
    ids: Tensor,
    cond: Tensor,
    lengths: Tensor,
    *,
    loss_on: Literal["masked", "all"] = "masked",
    generator: torch.Generator | None = None,
    network: nn.Module | None = None,
) -> LossOutput:
    """The training loss of the base transformer on layer-0 ids (B, N) with (B,) token lengths: mask and
    corrupt (`prepare_masked_inputs`), predict, cross-entropy (`masked_lm_loss`). `network` runs the forward
    pass (the model itself, or the model wrapped for data parallelism)."""
    inputs = prepare_masked_inputs(model, ids, lengths, generator=generator)
    logits = (network or model)(inputs.input_ids, cond, lengths)  # (B, N, K)
    return masked_lm_loss(
        logits, inputs.targets, is_masked=inputs.is_masked, valid=inputs.valid, loss_on=loss_on
    )


def q_schedule(
    batch: int, num_quantizers: int, *, device: torch.device, generator: torch.Generator | None = None
) -> Tensor:
    """Residual layer per sample (B,) in 1..Q-1, biased to low q: round((1 - cos(pi u / 2)) (Q - 2)) + 1."""
    u = torch.rand(batch, generator=generator, device=device)
    return ((1 - cosine_schedule(u)) * (num_quantizers - 2)).round().long() + 1


def residual_transformer_loss(
    model: ResidualTransformer,
    codes: Tensor,
    cond: Tensor,
    lengths: Tensor,
    *,
    generator: torch.Generator | None = None,
    network: nn.Module | None = None,
) -> LossOutput:
    """The training loss of the residual transformer on all-layer codes (B, N, Q): a random layer q per
    sample (`q_schedule`), cross-entropy on every real position of that layer. `network` as in
    `masked_transformer_loss`."""
    b, n, _ = codes.shape
    q = q_schedule(b, model.num_quantizers, device=codes.device, generator=generator)
    valid = valid_mask(lengths, n)
    codes = codes.masked_fill(~valid[..., None], -1)
    logits = (network or model)(codes, cond, lengths, q=q)  # (B, N, K)
    targets = codes[torch.arange(b, device=codes.device), :, q]  # (B, N)
    return masked_lm_loss(logits, targets, is_masked=valid, valid=valid, loss_on="all")


def contact_slip_loss(joints: Tensor, contacts: Tensor) -> Tensor:
    """Mean horizontal speed (m/s) of the foot joints of joints (B, T, 22, 3) over the frame pairs of
    `contacts` (B, T-1, 2) (`motion.quality.foot_contact_pairs`); 0 without contacts."""
    feet = joints[..., list(sk.FEET), :][..., [0, 2]]  # (B, T, 2, 2) horizontal positions
    speed = (feet[:, 1:] - feet[:, :-1]).norm(dim=-1) * sk.FPS  # (B, T-1, 2)
    weights = contacts.to(speed.dtype)
    return (speed * weights).sum() / weights.sum().clamp_min(1.0)
