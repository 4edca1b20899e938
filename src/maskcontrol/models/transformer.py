"""Masked transformers over motion tokens (MoMask): the networks.

Two models, both batch-first:
- `MaskedTransformer` predicts quantizer layer 0. Input ids (B, N) over K real codes plus MASK = K and
  PAD = K + 1; the sequence is [text token, motion tokens] (B, N + 1, D); logits are (B, N, K).
- `ResidualTransformer` predicts layer q in 1..Q-1 from the sum of learned embeddings of layers < q; the
  sequence is [text token, layer token, motion tokens] (B, N + 2, D); logits are (B, N, K).

The forward pass is split into `embed` -> `run_layers` -> `head`, so a ControlNet-style branch
(`control_branch.py`) can add one offset after every layer (out_i = layer_i(out_{i-1}) + offset_i) without
touching this file. Code ids of -1 mean padding in every tensor that leaves this module.

The masking schedule shared by training and sampling is `masking.py`; the training losses are in
`maskcontrol.training.losses`, the unmasking loop in `maskcontrol.generation.unmasking`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from maskcontrol.models.config import ResidualTransformerConfig, TransformerConfig
from maskcontrol.padding import valid_mask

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


def as_lengths(lengths: Tensor | Sequence[int], device: torch.device) -> Tensor:
    """(B,) long token lengths on `device` from a tensor or a list."""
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

    def embed(self, ids: Tensor, cond: Tensor, *, force_uncond: bool = False) -> Tensor:
        """The input sequence (B, N + 1, D): [text token,
        projected token embeddings + positional encoding]."""
        x = self.pos_enc(self.input_proj(self.token_embedding(ids)))  # (B, N, D)
        return torch.cat([self.condition(cond, force_uncond), x], dim=1)  # (B, N + 1, D)

    def padding_mask(self, ids: Tensor, lengths: Tensor | Sequence[int] | None = None) -> Tensor:
        """Key-padding mask (B, N + 1) of the sequence, True at pads; from lengths (tokens), else from ids."""
        if lengths is None:
            valid = (ids >= 0) & (ids != self.pad_id)
        else:
            valid = valid_mask(as_lengths(lengths, ids.device), ids.shape[1])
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
        layer_offsets: Sequence[Tensor | None] | None = None,
        force_uncond: bool = False,
    ) -> Tensor:
        """Logits (B, N, K).

        Args:
            ids: (B, N) token ids (MASK = K, PAD = K + 1 or -1).
            cond: (B, cond_dim) text vectors.
            lengths: (B,) real tokens per sample; None: padding is read from the ids.
            layer_offsets: one (B, N + 1, D) tensor per layer, added after that layer (the control branch's).
            force_uncond: use the null text for every sample (the unconditional pass of CFG).
        """
        x = self.embed(ids, cond, force_uncond=force_uncond)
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
            valid = valid_mask(as_lengths(lengths, codes.device), codes.shape[1])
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
        cond: Tensor,
        lengths: Tensor | Sequence[int] | None = None,
        *,
        q: Tensor,
        force_uncond: bool = False,
    ) -> Tensor:
        """Logits (B, N, K) of layer q.

        Args:
            codes: (B, N, Q') code ids with Q' >= max(q); layers >= q are ignored; -1 = padding.
            cond: (B, cond_dim) text vectors.
            lengths: (B,) real tokens; None: padding is read from codes[..., 0] == -1.
            q: (B,) long, the layer to predict per sample, in 1..Q-1.
            force_uncond: use the null text for every sample.
        """
        self._check_q(q, codes.shape[0])
        x = self.embed(self.history(codes, q), q, cond, force_uncond=force_uncond)
        return self.head(self.run_layers(x, self.padding_mask(codes, lengths)), q)
