"""Model configs: one frozen dataclass per component, plus named size presets.

A config is the full constructor argument of its component (`MotionTokenizer(TokenizerConfig(...))`).
Every field is validated in `__post_init__`, so a bad value fails when the config is built, with a message
that says how to fix it. Configs round-trip through JSON with `to_dict` / `from_dict`.

Presets (`preset("tiny" | "small" | "paper")`) build all three model configs from one size table, so the
tokenizer and the transformers always agree on the vocabulary and the number of quantizer layers.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Self

from maskcontrol.models.text_encoders import MINILM_DIM
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.feature_layout import FEATURE_DIM, RIC

MAX_TOKENS = sk.MAX_FRAMES // sk.UNIT_LENGTH  # 49 tokens for the 196-frame window


def require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


def require_positive_int(name: str, value: Any) -> None:
    require(
        isinstance(value, int) and not isinstance(value, bool) and value > 0,
        f"{name} must be a positive integer, got {value!r}",
    )


def require_probability(name: str, value: Any, *, allow_one: bool = False) -> None:
    bound = "[0, 1]" if allow_one else "[0, 1)"
    is_number = isinstance(value, int | float) and not isinstance(value, bool)
    require(
        is_number and 0.0 <= value and (value <= 1.0 if allow_one else value < 1.0),
        f"{name} must be a probability in {bound}, got {value!r}",
    )


def require_non_negative(name: str, value: Any) -> None:
    require(
        isinstance(value, int | float) and not isinstance(value, bool) and value >= 0.0,
        f"{name} must be a non-negative number, got {value!r}",
    )


class Config:
    """JSON round trip shared by the config dataclasses."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Self:
        if not isinstance(data, dict):
            raise ValueError(f"{cls.__name__}.from_dict needs a dict, got {type(data).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"{cls.__name__} has no field(s) {unknown}; known fields are {sorted(names)}")
        return cls(**data)


@dataclass(frozen=True)
class TokenizerConfig(Config):
    """Residual VQ-VAE (MoMask `RVQVAE`): conv encoder, Q residual EMA quantizers, conv decoder."""

    feature_dim: int = FEATURE_DIM  # channels of a motion frame (HumanML3D 263-d features)
    width: int = 512  # conv channels of encoder and decoder
    depth: int = 3  # dilated ResNet blocks per resolution level (dilations growth^(depth-1) .. 1)
    dilation_growth: int = 3  # dilation ratio between consecutive ResNet blocks
    down_t: int = 2  # stride-2 down/up-sampling stages: 2^down_t frames per token
    dropout: float = 0.2  # dropout inside every ResNet block
    code_dim: int = 512  # dimension D of a code vector (= encoder output channels)
    num_codes: int = 512  # codebook size K of every quantizer layer
    num_quantizers: int = 6  # residual quantizer layers Q (layer 0 is the "base" layer)
    quantize_dropout_prob: float = 0.2  # per training batch: chance to run only layers 0..s, s ~ U{0..Q-1}
    ema_decay: float = 0.99  # EMA decay mu of the codebook statistics
    sample_temperature: float = 0.5  # Gumbel temperature of the training code assignment (0: argmin)
    commit_weight: float = 0.02  # weight beta of the commitment loss
    pos_loss_weight: float = 0.5  # weight of the extra SmoothL1 on root-relative joint positions (ric)

    def __post_init__(self) -> None:
        for name in ("feature_dim", "width", "depth", "dilation_growth", "down_t", "code_dim", "num_codes"):
            require_positive_int(name, getattr(self, name))
        require_positive_int("num_quantizers", self.num_quantizers)
        require(
            2**self.down_t == sk.UNIT_LENGTH,
            f"down_t={self.down_t} gives {2**self.down_t} frames per token, but the library uses "
            f"UNIT_LENGTH={sk.UNIT_LENGTH}; use down_t=2",
        )
        require_probability("dropout", self.dropout)
        require_probability("quantize_dropout_prob", self.quantize_dropout_prob)
        require(
            0.0 < self.ema_decay < 1.0,
            f"ema_decay must be in (0, 1) (MoMask uses 0.99), got {self.ema_decay}",
        )
        require_non_negative("sample_temperature", self.sample_temperature)
        require_non_negative("commit_weight", self.commit_weight)
        require_non_negative("pos_loss_weight", self.pos_loss_weight)
        require(
            self.pos_loss_weight == 0.0 or self.feature_dim >= RIC.stop,
            f"pos_loss_weight > 0 needs the HumanML3D layout (ric at [{RIC.start}:{RIC.stop}]) but "
            f"feature_dim is {self.feature_dim}; set pos_loss_weight=0",
        )

    @property
    def frames_per_token(self) -> int:
        return 2**self.down_t


@dataclass(frozen=True)
class TransformerConfig(Config):
    """Masked (base-layer) transformer: a bidirectional post-LN encoder over layer-0 token ids."""

    num_codes: int = 512  # vocabulary K of real codes (the tokenizer's num_codes); MASK = K, PAD = K + 1
    code_dim: int = 512  # size of the learned token embedding, projected to latent_dim
    latent_dim: int = 384  # transformer width d
    num_layers: int = 8  # encoder layers
    num_heads: int = 6  # attention heads (latent_dim must divide evenly)
    ff_size: int = 1024  # hidden size of each feed-forward block
    dropout: float = 0.2  # dropout of the layers and of the positional encoding
    cond_dim: int = MINILM_DIM  # text vector size: 384 for MiniLM (our default), 512 for CLIP
    cond_drop_prob: float = 0.1  # training: chance to zero a sample's text vector (classifier-free guidance)
    max_tokens: int = MAX_TOKENS  # longest token sequence (196 frames / 4)

    def __post_init__(self) -> None:
        for name in ("num_codes", "code_dim", "latent_dim", "num_layers", "num_heads", "ff_size", "cond_dim"):
            require_positive_int(name, getattr(self, name))
        require_positive_int("max_tokens", self.max_tokens)
        require(
            self.latent_dim % self.num_heads == 0,
            f"latent_dim={self.latent_dim} must be divisible by num_heads={self.num_heads}",
        )
        require(self.latent_dim % 2 == 0, f"latent_dim must be even (sinusoidal code), got {self.latent_dim}")
        require_probability("dropout", self.dropout)
        require_probability("cond_drop_prob", self.cond_drop_prob, allow_one=True)


@dataclass(frozen=True)
class ResidualTransformerConfig(TransformerConfig):
    """Residual transformer: predicts quantizer layers 1..Q-1, one whole layer per pass."""

    cond_drop_prob: float = 0.2  # training: probability to zero a sample's text vector (MoMask uses 0.2 here)
    num_quantizers: int = 6  # Q of the tokenizer; this model predicts layers 1..Q-1
    share_weight: bool = True  # tie the classifier of layer q to the input embedding of layer q (MoMask "sw")

    def __post_init__(self) -> None:
        super().__post_init__()
        require(
            isinstance(self.num_quantizers, int) and self.num_quantizers >= 2,
            f"num_quantizers must be >= 2 for a residual transformer, got {self.num_quantizers!r}",
        )
        require(
            isinstance(self.share_weight, bool), f"share_weight must be a bool, got {self.share_weight!r}"
        )


@dataclass(frozen=True)
class ModelConfig(Config):
    """The three model configs of one MoMask stack, checked to agree with each other."""

    tokenizer: TokenizerConfig  # residual VQ-VAE
    transformer: TransformerConfig  # base-layer masked transformer
    residual: ResidualTransformerConfig  # residual-layer transformer

    def __post_init__(self) -> None:
        tok = self.tokenizer
        for name, cfg in (("transformer", self.transformer), ("residual", self.residual)):
            require(
                cfg.num_codes == tok.num_codes,
                f"{name}.num_codes={cfg.num_codes} must equal tokenizer.num_codes={tok.num_codes}",
            )
        require(
            self.residual.num_quantizers == tok.num_quantizers,
            f"residual.num_quantizers={self.residual.num_quantizers} must equal "
            f"tokenizer.num_quantizers={tok.num_quantizers}",
        )
        require(
            self.transformer.cond_dim == self.residual.cond_dim,
            f"transformer.cond_dim={self.transformer.cond_dim} and residual.cond_dim="
            f"{self.residual.cond_dim} must match (both read the same text vector)",
        )

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Self:
        if not isinstance(data, dict) or set(data) != {"tokenizer", "transformer", "residual"}:
            keys = sorted(data) if isinstance(data, dict) else type(data).__name__
            raise ValueError(f"ModelConfig.from_dict needs keys tokenizer, transformer, residual; got {keys}")
        return cls(
            tokenizer=TokenizerConfig.from_dict(data["tokenizer"]),
            transformer=TransformerConfig.from_dict(data["transformer"]),
            residual=ResidualTransformerConfig.from_dict(data["residual"]),
        )


@dataclass(frozen=True)
class _Sizes:
    width: int
    depth: int
    vq_dropout: float
    code_dim: int
    num_codes: int
    num_quantizers: int
    latent_dim: int
    num_layers: int
    num_heads: int
    ff_size: int
    dropout: float


_PRESETS: dict[str, _Sizes] = {
    # Unit tests: a forward+backward of every component takes milliseconds on one CPU core.
    "tiny": _Sizes(
        width=32,
        depth=2,
        vq_dropout=0.0,
        code_dim=16,
        num_codes=32,
        num_quantizers=3,
        latent_dim=32,
        num_layers=2,
        num_heads=2,
        ff_size=64,
        dropout=0.1,
    ),
    # Trainable from scratch on 2 CPU cores on a synthetic data set, each stage in about an hour.
    # 256 codes (not 512) so a 64-window batch still gives every code several vectors per EMA update.
    "small": _Sizes(
        width=256,
        depth=3,
        vq_dropout=0.2,
        code_dim=256,
        num_codes=256,
        num_quantizers=6,
        latent_dim=256,
        num_layers=4,
        num_heads=4,
        ff_size=1024,
        dropout=0.1,
    ),
    # The published MoMask / MaskControl sizes (rvq_nq6_dc512_nc512, t2m_nlayer8_nhead6_ld384_ff1024).
    "paper": _Sizes(
        width=512,
        depth=3,
        vq_dropout=0.2,
        code_dim=512,
        num_codes=512,
        num_quantizers=6,
        latent_dim=384,
        num_layers=8,
        num_heads=6,
        ff_size=1024,
        dropout=0.2,
    ),
}

PRESET_NAMES: tuple[str, ...] = tuple(_PRESETS)


def preset(name: str, *, cond_dim: int = MINILM_DIM) -> ModelConfig:
    """The configs of a named size preset.

    Args:
        name: "tiny" (tests), "small" (CPU training) or "paper" (the published sizes).
        cond_dim: size of the text vector; 384 for MiniLM (default), 512 for CLIP as in the paper's release.
    """
    if name not in _PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESET_NAMES)}")
    s = _PRESETS[name]
    tokenizer = TokenizerConfig(
        width=s.width,
        depth=s.depth,
        dropout=s.vq_dropout,
        code_dim=s.code_dim,
        num_codes=s.num_codes,
        num_quantizers=s.num_quantizers,
    )
    shared = dict(
        num_codes=s.num_codes,
        code_dim=s.code_dim,
        latent_dim=s.latent_dim,
        num_layers=s.num_layers,
        num_heads=s.num_heads,
        ff_size=s.ff_size,
        dropout=s.dropout,
        cond_dim=cond_dim,
    )
    return ModelConfig(
        tokenizer=tokenizer,
        transformer=TransformerConfig(**shared),
        residual=ResidualTransformerConfig(**shared, num_quantizers=s.num_quantizers),
    )
