"""Masked transformers over motion tokens (MoMask), their training helpers and their samplers.

Two models, both batch-first:
- `MaskedTransformer` predicts quantizer layer 0. Input ids (B, N) over K real codes plus MASK = K and
  PAD = K + 1; the sequence is [text token, motion tokens] (B, N + 1, D); logits are (B, N, K).
- `ResidualTransformer` predicts layer q in 1..Q-1 from the sum of learned embeddings of layers < q; the
  sequence is [text token, layer token, motion tokens] (B, N + 2, D); logits are (B, N, K).

The forward pass is split into `embed` -> `run_layers` -> `head`, so a ControlNet-style branch can add an
offset to the embedded sequence and one offset after every layer (out_i = layer_i(out_{i-1}) + offset_i)
without touching this file. Code ids of -1 mean padding in every tensor that leaves this module.

Sampling (`generate_base`, `generate_residual`) is plain functions over the models; training and sampling
share the schedule and masking helpers defined here, so they cannot drift apart.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from maskcontrol.models.config import ResidualTransformerConfig, TransformerConfig

PAD_SCORE = 1e5  # confidence given to tokens that must never be re-masked (pads, already revealed tokens)

LogitsHook = Callable[[int, Tensor, Tensor, Tensor], Tensor]


# ================================================================================ building blocks


class PositionalEncoding(nn.Module):
    """Sinusoidal encoding (MDM/MoMask style) added to the motion tokens, then dropout."""

    def __init__(self, dim: int, max_len: int, dropout: float):
        super().__init__()
        position = torch.arange(max_len, dtype=torch.float32)[:, None]
        div = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
        pe = torch.zeros(max_len, dim)
        pe[:, 0::2] = torch.sin(position * div)
        pe[:, 1::2] = torch.cos(position * div)
        self.register_buffer("pe", pe, persistent=False)  # (max_len, D), derived, not saved
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:  # (B, N, D)
        n = x.shape[1]
        if n > self.pe.shape[0]:
            raise ValueError(f"{n} tokens exceed max_tokens={self.pe.shape[0]}; raise max_tokens")
        return self.dropout(x + self.pe[:n].to(x.dtype))


def _head(latent_dim: int, out_dim: int) -> nn.Sequential:
    """Linear -> GELU -> LayerNorm -> Linear (MoMask `OutputProcess_Bert` / `OutputProcess`)."""
    return nn.Sequential(
        nn.Linear(latent_dim, latent_dim),
        nn.GELU(),
        nn.LayerNorm(latent_dim, eps=1e-12),
        nn.Linear(latent_dim, out_dim),
    )


def _init_weights(module: nn.Module) -> None:
    if isinstance(module, nn.Linear | nn.Embedding):
        nn.init.normal_(module.weight, mean=0.0, std=0.02)
        if isinstance(module, nn.Linear) and module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.LayerNorm):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)


def lengths_to_valid(lengths: Tensor, num_tokens: int) -> Tensor:
    """(B, N) bool, True at real tokens (position < length)."""
    return torch.arange(num_tokens, device=lengths.device)[None] < lengths[:, None]


def _as_lengths(lengths: Tensor | Sequence[int], device: torch.device) -> Tensor:
    return torch.as_tensor(lengths, dtype=torch.long, device=device).reshape(-1)


class _Backbone(nn.Module):
    """Text token, positional encoding and post-LN encoder layers shared by both transformers."""

    num_prefix: int  # tokens before the motion tokens in the sequence

    def __init__(self, config: TransformerConfig):
        super().__init__()
        self.config = config
        d = config.latent_dim
        self.cond_proj = nn.Linear(config.cond_dim, d)
        self.pos_enc = PositionalEncoding(d, config.max_tokens, config.dropout)
        self.layers = nn.ModuleList(
            nn.TransformerEncoderLayer(
                d, config.num_heads, config.ff_size, config.dropout, activation="gelu", batch_first=True
            )
            for _ in range(config.num_layers)
        )

    @property
    def num_codes(self) -> int:
        return self.config.num_codes

    def condition(self, cond: Tensor, force_uncond: bool = False) -> Tensor:
        """Text token (B, 1, D) from text vectors (B, cond_dim).

        The null condition is the zero vector (so the token is the projection's bias). In training mode each
        sample's vector is zeroed with probability `cond_drop_prob`; `force_uncond` zeroes all of them.
        """
        if cond.dim() != 2 or cond.shape[-1] != self.config.cond_dim:
            raise ValueError(f"cond must be (B, {self.config.cond_dim}), got {tuple(cond.shape)}")
        if force_uncond:
            cond = torch.zeros_like(cond)
        elif self.training and self.config.cond_drop_prob > 0:
            keep = torch.rand(cond.shape[0], device=cond.device) >= self.config.cond_drop_prob
            cond = cond * keep[:, None].to(cond.dtype)
        return self.cond_proj(cond)[:, None]

    def run_layers(
        self, x: Tensor, key_padding_mask: Tensor, layer_offsets: Sequence[Tensor | None] | None = None
    ) -> Tensor:
        """Run the encoder layers on the sequence x (B, S, D); out_i = layer_i(out_{i-1}) + layer_offsets[i].

        Args:
            x: (B, S, D) embedded sequence (prefix tokens first).
            key_padding_mask: (B, S) bool, True at padding (prefix slots are never padding).
            layer_offsets: None, or one (B, S, D) tensor (or None) per layer, added after that layer.
        Returns:
            (B, S, D) hidden states of the last layer.
        """
        if layer_offsets is not None and len(layer_offsets) != len(self.layers):
            raise ValueError(
                f"layer_offsets needs one entry per layer ({len(self.layers)}), got {len(layer_offsets)}"
            )
        for i, layer in enumerate(self.layers):
            x = layer(x, src_key_padding_mask=key_padding_mask)
            if layer_offsets is not None and layer_offsets[i] is not None:
                x = x + layer_offsets[i]
        return x

    def _sequence_mask(self, valid: Tensor) -> Tensor:
        prefix = torch.zeros(valid.shape[0], self.num_prefix, dtype=torch.bool, device=valid.device)
        return torch.cat([prefix, ~valid], dim=1)  # (B, P + N)

    def _add_input_offset(self, x: Tensor, input_offset: Tensor | None) -> Tensor:
        if input_offset is None:
            return x
        return torch.cat([x[:, : self.num_prefix], x[:, self.num_prefix :] + input_offset], dim=1)


# ================================================================================ base model


class MaskedTransformer(_Backbone):
    """MoMask base-layer transformer (BERT/MaskGIT style, bidirectional, post-LN).

    Ids (B, N): 0..K-1 real codes, `mask_id` = K, `pad_id` = K + 1 (negative ids are read as padding).
    `forward` returns logits (B, N, K) over the real codes.
    """

    config_class = TransformerConfig
    num_prefix = 1

    def __init__(self, config: TransformerConfig):
        super().__init__(config)
        k = config.num_codes
        self.mask_id = k
        self.pad_id = k + 1
        self.token_emb = nn.Embedding(k + 2, config.code_dim)  # learned, not the tokenizer codebook
        self.input_proj = nn.Linear(config.code_dim, config.latent_dim)
        self.output_head = _head(config.latent_dim, k)
        self.apply(_init_weights)

    def token_embedding(self, ids: Tensor) -> Tensor:
        """(B, N, code_dim) learned embeddings of ids (B, N); negative ids embed as PAD."""
        return self.token_emb(ids.masked_fill(ids < 0, self.pad_id))

    def soft_token_embedding(self, probs: Tensor) -> Tensor:
        """(B, N, code_dim) expected embedding probs (B, N, K) @ token_emb[:K] (soft tokens)."""
        return probs @ self.token_emb.weight[: self.num_codes]

    def embed(
        self, ids: Tensor, cond: Tensor, *, force_uncond: bool = False, token_embeddings: Tensor | None = None
    ) -> Tensor:
        """The input sequence (B, N + 1, D): [text token, projected token embeddings + positional encoding].

        `token_embeddings` (B, N, code_dim), when given, replaces the embedding of `ids` (e.g. soft tokens).
        """
        tokens = self.token_embedding(ids) if token_embeddings is None else token_embeddings
        if tokens.shape[:2] != ids.shape:
            raise ValueError(f"token_embeddings {tuple(tokens.shape)} do not match ids {tuple(ids.shape)}")
        x = self.pos_enc(self.input_proj(tokens))  # (B, N, D)
        return torch.cat([self.condition(cond, force_uncond), x], dim=1)  # (B, N + 1, D)

    def padding_mask(self, ids: Tensor, lengths: Tensor | Sequence[int] | None = None) -> Tensor:
        """Key-padding mask (B, N + 1) of the sequence, True at pads; from lengths (tokens), else from ids."""
        if lengths is None:
            valid = (ids >= 0) & (ids != self.pad_id)
        else:
            valid = lengths_to_valid(_as_lengths(lengths, ids.device), ids.shape[1])
        return self._sequence_mask(valid)

    def head(self, hidden: Tensor) -> Tensor:
        """Logits (B, N, K) from the last hidden states (B, N + 1, D); the text position is dropped."""
        return self.output_head(hidden[:, 1:])

    def forward(
        self,
        ids: Tensor,
        cond: Tensor,
        lengths: Tensor | Sequence[int] | None = None,
        *,
        input_offset: Tensor | None = None,
        layer_offsets: Sequence[Tensor | None] | None = None,
        force_uncond: bool = False,
        token_embeddings: Tensor | None = None,
    ) -> Tensor:
        """Logits (B, N, K).

        Args:
            ids: (B, N) token ids (MASK = K, PAD = K + 1 or -1).
            cond: (B, cond_dim) text vectors.
            lengths: (B,) real tokens per sample; None: padding is read from the ids.
            input_offset: (B, N, D) added to the motion positions of the embedded sequence (not the text).
            layer_offsets: one (B, N + 1, D) tensor per layer, added after that layer.
            force_uncond: use the null text for every sample (the unconditional pass of CFG).
            token_embeddings: (B, N, code_dim) used instead of the embedding of `ids`.
        """
        x = self.embed(ids, cond, force_uncond=force_uncond, token_embeddings=token_embeddings)
        x = self._add_input_offset(x, input_offset)
        return self.head(self.run_layers(x, self.padding_mask(ids, lengths), layer_offsets))


# ================================================================================ residual model


class ResidualTransformer(_Backbone):
    """MoMask residual transformer: one model predicts every residual layer q = 1..Q-1 in one parallel pass.

    Input: codes (B, N, Q') with Q' >= q (only layers < q are read; -1 = padding) and the layer q (B,).
    The motion tokens are the sum of per-layer learned embeddings of layers 0..q-1 (the "history").
    With `share_weight`, the classifier of layer q is the input embedding of layer q (q = 1..Q-2).
    Logits are (B, N, K) over the real codes.
    """

    config_class = ResidualTransformerConfig
    num_prefix = 2

    def __init__(self, config: ResidualTransformerConfig):
        super().__init__(config)
        k, c, q = config.num_codes, config.code_dim, config.num_quantizers
        self.pad_id = k
        self.num_quantizers = q
        self.input_proj = nn.Linear(c, config.latent_dim)
        self.quant_emb = nn.Linear(q, config.latent_dim)  # layer token from one-hot(q)
        self.output_head = _head(config.latent_dim, c)
        self.apply(_init_weights)
        # Per-layer (K + 1, code_dim) matrices; row K embeds PAD.
        if config.share_weight:
            self.first_embed = nn.Parameter(torch.randn(1, k + 1, c) * 0.02)  # input embedding of layer 0
            self.shared_weight = nn.Parameter(torch.randn(q - 2, k + 1, c) * 0.02)  # layers 1..Q-2, 2 roles
            self.last_output = nn.Parameter(torch.randn(1, k + 1, c) * 0.02)  # classifier of layer Q-1
        else:
            self.embed_weight = nn.Parameter(torch.randn(q - 1, k + 1, c) * 0.02)  # inputs of layers 0..Q-2
            self.output_weight = nn.Parameter(torch.randn(q - 1, k + 1, c) * 0.02)  # classifiers of 1..Q-1
            self.output_bias = nn.Parameter(torch.zeros(q - 1, k + 1))

    def input_embeddings(self) -> Tensor:
        """(Q - 1, K + 1, code_dim): entry j embeds the ids of layer j (j = 0..Q-2)."""
        if self.config.share_weight:
            return torch.cat([self.first_embed, self.shared_weight], dim=0)
        return self.embed_weight

    def output_weights(self) -> Tensor:
        """(Q - 1, K + 1, code_dim): entry q - 1 classifies layer q (q = 1..Q-1)."""
        if self.config.share_weight:
            return torch.cat([self.shared_weight, self.last_output], dim=0)
        return self.output_weight

    def _check_q(self, q: Tensor, batch: int) -> None:
        if q.shape != (batch,) or int(q.min()) < 1 or int(q.max()) >= self.num_quantizers:
            raise ValueError(
                f"q must be (B,) layer indices in 1..{self.num_quantizers - 1}, got {q.tolist()}"
            )

    def history(self, codes: Tensor, q: Tensor) -> Tensor:
        """(B, N, code_dim): sum over layers j < q[b] of the layer-j embedding of codes[b, :, j]."""
        weights = self.input_embeddings()
        ids = codes.masked_fill(codes < 0, self.pad_id)
        out = torch.zeros(*codes.shape[:2], weights.shape[-1], device=codes.device, dtype=weights.dtype)
        for j in range(min(codes.shape[-1], self.num_quantizers - 1)):
            used = (j < q).to(weights.dtype)[:, None, None]  # (B, 1, 1)
            out = out + F.embedding(ids[..., j], weights[j]) * used
        return out

    def embed(self, history: Tensor, q: Tensor, cond: Tensor, *, force_uncond: bool = False) -> Tensor:
        """The input sequence (B, N + 2, D): [text token, layer token, projected history + position code]."""
        x = self.pos_enc(self.input_proj(history))  # (B, N, D)
        layer_token = self.quant_emb(F.one_hot(q, self.num_quantizers).to(x.dtype))[:, None]  # (B, 1, D)
        return torch.cat([self.condition(cond, force_uncond), layer_token, x], dim=1)

    def padding_mask(self, codes: Tensor, lengths: Tensor | Sequence[int] | None = None) -> Tensor:
        """Key-padding mask (B, N + 2), True at pads; from lengths (tokens), else from codes[..., 0] == -1."""
        if lengths is None:
            valid = codes[..., 0] >= 0
        else:
            valid = lengths_to_valid(_as_lengths(lengths, codes.device), codes.shape[1])
        return self._sequence_mask(valid)

    def head(self, hidden: Tensor, q: Tensor) -> Tensor:
        """Logits (B, N, K) for layer q (B,) from the hidden states (B, N + 2, D)."""
        out = self.output_head(hidden[:, 2:])  # (B, N, code_dim)
        weight = self.output_weights()[q - 1, : self.num_codes]  # (B, K, code_dim)
        logits = torch.einsum("bnc,bkc->bnk", out, weight)
        if not self.config.share_weight:
            logits = logits + self.output_bias[q - 1, None, : self.num_codes]
        return logits

    def forward(
        self,
        codes: Tensor,
        q: Tensor,
        cond: Tensor,
        lengths: Tensor | Sequence[int] | None = None,
        *,
        input_offset: Tensor | None = None,
        layer_offsets: Sequence[Tensor | None] | None = None,
        force_uncond: bool = False,
    ) -> Tensor:
        """Logits (B, N, K) of layer q.

        Args:
            codes: (B, N, Q') code ids with Q' >= max(q); layers >= q are ignored; -1 = padding.
            q: (B,) long, the layer to predict per sample, in 1..Q-1.
            cond: (B, cond_dim) text vectors.
            lengths: (B,) real tokens; None: padding is read from codes[..., 0] == -1.
            input_offset: (B, N, D) added to the motion positions of the embedded sequence.
            layer_offsets: one (B, N + 2, D) tensor per layer, added after that layer.
            force_uncond: use the null text for every sample.
        """
        self._check_q(q, codes.shape[0])
        x = self.embed(self.history(codes, q), q, cond, force_uncond=force_uncond)
        x = self._add_input_offset(x, input_offset)
        return self.head(self.run_layers(x, self.padding_mask(codes, lengths), layer_offsets), q)


# ================================================================================ training helpers


def cosine_schedule(t: Tensor) -> Tensor:
    """Mask ratio gamma(t) = cos(pi t / 2): 1 at t = 0 (all masked), 0 at t = 1."""
    return torch.cos(t * math.pi / 2)


def mask_lowest_confidence(scores: Tensor, counts: Tensor) -> Tensor:
    """(B, N) bool: per row, the counts[b] positions of lowest score (ties: leftmost first)."""
    ranks = scores.argsort(dim=1, stable=True).argsort(dim=1)
    return ranks < counts[:, None]


def random_mask(lengths: Tensor, num_tokens: int, *, generator: torch.Generator | None = None) -> Tensor:
    """Training mask (B, N): per sample t ~ U(0, 1), then round(cos(pi t / 2) * length) >= 1 random real
    positions of that sample."""
    b, device = lengths.shape[0], lengths.device
    t = torch.rand(b, generator=generator, device=device)
    counts = (cosine_schedule(t) * lengths).round().clamp(min=1)
    scores = torch.rand(b, num_tokens, generator=generator, device=device)
    scores = scores.masked_fill(~lengths_to_valid(lengths, num_tokens), 2.0)  # pads are never chosen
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
    valid = lengths_to_valid(lengths, ids.shape[1])
    targets = torch.where(valid, ids, model.pad_id)
    is_masked = random_mask(lengths, ids.shape[1], generator=generator)
    corrupted = bert_corrupt(targets, is_masked, num_codes=model.num_codes, mask_id=model.mask_id,
                             generator=generator)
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


def base_training_loss(
    model: MaskedTransformer,
    ids: Tensor,
    cond: Tensor,
    lengths: Tensor,
    *,
    loss_on: Literal["masked", "all"] = "masked",
    generator: torch.Generator | None = None,
) -> LossOutput:
    """One masked-LM training loss of the base transformer on layer-0 ids (B, N) with (B,) token lengths."""
    inputs = prepare_masked_inputs(model, ids, lengths, generator=generator)
    logits = model(inputs.input_ids, cond, lengths)
    return masked_lm_loss(
        logits, inputs.targets, is_masked=inputs.is_masked, valid=inputs.valid, loss_on=loss_on
    )


def q_schedule(
    batch: int, num_quantizers: int, *, device: torch.device, generator: torch.Generator | None = None
) -> Tensor:
    """Residual layer per sample (B,) in 1..Q-1, biased to low q: round((1 - cos(pi u / 2)) (Q - 2)) + 1."""
    u = torch.rand(batch, generator=generator, device=device)
    return ((1 - cosine_schedule(u)) * (num_quantizers - 2)).round().long() + 1


def residual_training_loss(
    model: ResidualTransformer,
    codes: Tensor,
    cond: Tensor,
    lengths: Tensor,
    *,
    generator: torch.Generator | None = None,
) -> LossOutput:
    """One training loss of the residual transformer on all-layer codes (B, N, Q): a random layer q per
    sample, cross-entropy on every real position of that layer."""
    b, n, _ = codes.shape
    q = q_schedule(b, model.num_quantizers, device=codes.device, generator=generator)
    valid = lengths_to_valid(lengths, n)
    codes = codes.masked_fill(~valid[..., None], -1)
    logits = model(codes, q, cond, lengths)
    targets = codes[torch.arange(b, device=codes.device), :, q]  # (B, N)
    return masked_lm_loss(logits, targets, is_masked=valid, valid=valid, loss_on="all")


# ================================================================================ sampling


def top_k_filter(logits: Tensor, ratio: float) -> Tensor:
    """Keep the top ceil((1 - ratio) K) logits per position, the rest become -inf (MoMask `top_k`)."""
    if not 0.0 <= ratio < 1.0:
        raise ValueError(f"topk_ratio must be in [0, 1) (0 keeps all codes), got {ratio}")
    k = max(1, math.ceil((1.0 - ratio) * logits.shape[-1]))
    if k >= logits.shape[-1]:
        return logits
    kth = logits.topk(k, dim=-1).values[..., -1:]
    return logits.masked_fill(logits < kth, float("-inf"))


def gumbel_noise(like: Tensor, generator: torch.Generator | None = None) -> Tensor:
    u = torch.rand(like.shape, generator=generator, device=like.device, dtype=like.dtype)
    return -torch.log((-torch.log(u.clamp(1e-20, 1.0))).clamp(min=1e-20))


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
    forward: Callable[[Tensor, Tensor, Tensor], Tensor], inputs: Tensor, cond: Tensor, lengths: Tensor,
    cond_scale: float,
) -> Tensor:
    """u + s (c - u) with c = forward(inputs, cond, lengths) and u the same with the null text; s = 1 skips u.

    Both passes run as one forward of the doubled batch [conditional; unconditional] (half the calls, which is
    what costs at small batch sizes on a CPU). The null text is the zero vector, exactly what `force_uncond`
    feeds the condition projection, so this equals two separate passes in eval mode.
    """
    if cond_scale == 1:
        return forward(inputs, cond, lengths)
    both = forward(torch.cat([inputs, inputs]), torch.cat([cond, torch.zeros_like(cond)]),
                   torch.cat([lengths, lengths]))  # (2B, N, K)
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
def generate_base(
    model: MaskedTransformer,
    cond: Tensor,
    lengths_tokens: Tensor | Sequence[int],
    *,
    steps: int = 10,
    cond_scale: float = 4.0,
    temperature: float = 1.0,
    topk_ratio: float = 0.9,
    gumbel: bool = False,
    generator: torch.Generator | None = None,
    logits_hook: LogitsHook | None = None,
) -> Tensor:
    """Layer-0 ids by confidence-based iterative unmasking (MaskGIT / MoMask `generate`).

    At step k of `steps` (t = k / (steps - 1)) the round(cos(pi t / 2) * length) >= 1 least confident of the
    tokens predicted at the previous step are masked again, per sample and over its own length; tokens that
    survive a step are never masked again. Logits are guided by CFG, u + s (c - u).

    Args:
        model: a `MaskedTransformer`, or anything with its forward signature, `config.max_tokens`,
            `mask_id` and `pad_id`.
        cond: (B, cond_dim) text vectors.
        lengths_tokens: (B,) real tokens per sample, 1..max_tokens.
        steps: unmasking steps.
        cond_scale: CFG scale s (1: no unconditional pass).
        temperature: sampling temperature (the confidence ignores it).
        topk_ratio: keep the top ceil((1 - ratio) K) codes before sampling.
        gumbel: Gumbel-argmax instead of a categorical draw.
        generator: a torch.Generator on cond's device, for reproducible draws.
        logits_hook: `hook(step, logits (B, N, K), ids (B, N), is_masked (B, N)) -> logits`, applied to the
            guided logits of each step before filtering, sampling and confidence (e.g. Logits Optimization).
            The sampler runs under no_grad: a hook that needs autograd wraps its body in torch.enable_grad().
    Returns:
        (B, N) long ids with N = max(lengths); real positions in [0, K), pads -1.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    device = cond.device
    lengths = _as_lengths(lengths_tokens, device)
    _check_lengths(lengths, cond.shape[0], model.config.max_tokens)
    n = int(lengths.max())
    valid = lengths_to_valid(lengths, n)
    ids = torch.where(valid, model.mask_id, model.pad_id)
    scores = torch.where(valid, 0.0, PAD_SCORE)
    with _eval_mode(model):
        for step, t in enumerate(torch.linspace(0, 1, steps, device=device)):
            counts = (cosine_schedule(t) * lengths).round().clamp(min=1)
            is_masked = mask_lowest_confidence(scores, counts)
            ids = torch.where(is_masked, model.mask_id, ids)
            current = ids
            logits = classifier_free_guidance(model, current, cond, lengths, cond_scale)  # (B, N, K)
            if logits_hook is not None:
                logits = logits_hook(step, logits, ids, is_masked)
            predicted = sample_ids(top_k_filter(logits, topk_ratio), temperature=temperature, gumbel=gumbel,
                                   generator=generator)
            ids = torch.where(is_masked, predicted, ids)
            confidence = F.softmax(logits, dim=-1).gather(-1, predicted[..., None])[..., 0]
            scores = confidence.masked_fill(~is_masked, PAD_SCORE)
    return ids.masked_fill(~valid, -1)


@torch.no_grad()
def generate_residual(
    res_model: ResidualTransformer,
    base_ids: Tensor,
    cond: Tensor,
    lengths_tokens: Tensor | Sequence[int],
    *,
    cond_scale: float = 5.0,
    temperature: float = 1.0,
    topk_ratio: float = 0.9,
    generator: torch.Generator | None = None,
) -> Tensor:
    """All quantizer layers (B, N, Q): layer 0 = base_ids, layers 1..Q-1 predicted one after another, each in
    one CFG-guided pass, top-k filtered and Gumbel-argmax sampled (MoMask `ResidualTransformer.generate`).

    Args:
        res_model: a `ResidualTransformer`.
        base_ids: (B, N) layer-0 ids (pads may be -1), N >= max(lengths).
        cond: (B, cond_dim) text vectors.
        lengths_tokens: (B,) real tokens per sample.
        generator: a torch.Generator on cond's device, for reproducible draws.
    Returns:
        (B, N, Q) long codes, pads -1.
    """
    device = cond.device
    lengths = _as_lengths(lengths_tokens, device)
    b, n = base_ids.shape
    _check_lengths(lengths, b, min(n, res_model.config.max_tokens))
    valid = lengths_to_valid(lengths, n)
    codes = torch.full((b, n, res_model.num_quantizers), -1, dtype=torch.long, device=device)
    codes[..., 0] = base_ids.masked_fill(~valid, -1)
    with _eval_mode(res_model):
        for layer in range(1, res_model.num_quantizers):
            q = torch.full((b,), layer, dtype=torch.long, device=device)
            current = codes.clone()
            logits = classifier_free_guidance(
                lambda x, c, n, q=q: res_model(x, q.repeat(len(x) // b), c, n), current, cond, lengths,
                cond_scale,
            )
            predicted = sample_ids(top_k_filter(logits, topk_ratio), temperature=temperature, gumbel=True,
                                   generator=generator)
            codes[..., layer] = predicted.masked_fill(~valid, -1)
    return codes
