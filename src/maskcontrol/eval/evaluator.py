"""The Guo et al. (2022) text-motion matching model behind FID, R-precision, MM-Dist and Diversity.

Architecture (T2M `t2m_eval_modules.py`; module and parameter names are kept, so the official checkpoint
loads as is, see `evaluator_loading`):
- text: word vectors (B, 22, D) + `pos_emb` Linear(15 -> D) of the POS one-hots, `input_emb` Linear(D -> 512),
  a BiGRU (512, learned initial state `hidden` (2, 1, 512)) over the real tokens, the two last states
  concatenated, `output_net` Linear(1024 -> 512) -> LayerNorm -> LeakyReLU(0.2) -> Linear(512 -> 512);
- motion: `MovementConvEncoder` on the 259 non-contact features (Conv1d k4 s2 p1, Dropout 0.2, LeakyReLU 0.2,
  twice, then `out_net` Linear; time / 4), then a BiGRU co-encoder (Linear 512 -> 1024, BiGRU 1024 over
  length // 4 steps, Linear(2048 -> 1024) -> LN -> LeakyReLU -> Linear(1024 -> 512)).
The word vectors and the caption encoding are `word_vectors`'; training the model is `evaluator_training`'.

Differences from the official wrapper (`get_co_embeddings`), all deliberate:
- embeddings come back in the *input* order (the wrapper returns them sorted by motion length);
- motion frames at and after each sample's length are zeroed and every batch is padded to `max_motion_len`
  (196) frames, so an embedding depends only on the sample's own valid frames, never on its padding or on the
  other samples of the batch. For ground-truth motions (zero-padded to 196 by the data loader) this is exactly
  what the official evaluator computes; for generated motions the official code also reads up to 3 padded
  frames past the length through the convolutions;
- the GRUs run in float32 even under autocast.

The training objective (T2M `TextMotionMatchTrainer`), `contrastive_loss`: positive pairs pulled together
(d^2) and negatives (the motions of the batch shifted by an offset) pushed beyond a margin of 10
((max(0, 10 - d))^2).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.utils.rnn import pack_padded_sequence

from maskcontrol.errors import InputError
from maskcontrol.eval.word_vectors import NUM_POS
from maskcontrol.models.config import Config, require, require_positive_int, require_probability
from maskcontrol.models.text_encoders import MINILM_DIM
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.feature_layout import FEATURE_DIM, FOOT_CONTACT
from maskcontrol.motion.features import Normalizer

__all__ = [
    "MOTION_INPUT_DIM",
    "Evaluator",
    "EvaluatorConfig",
    "MotionEncoderBiGRUCo",
    "MovementConvEncoder",
    "TextEncoderBiGRUCo",
    "contrastive_loss",
]

MOTION_INPUT_DIM = FOOT_CONTACT.start  # 259: the evaluator never sees the 4 foot-contact features

# ------------------------------------------------------------------------------------------------------------
# Config and modules
# ------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EvaluatorConfig(Config):
    """Sizes of the text-motion matching model (defaults: the official sizes, with MiniLM's 384-d words)."""

    word_dim: int = MINILM_DIM  # word-vector size D: 384 for MiniLMWordVectorizer, 300 for the official GloVe
    pos_dim: int = NUM_POS  # POS one-hot classes (15)
    max_text_len: int = 20  # words kept per caption (sos/eos added on top)
    text_hidden: int = 512  # text BiGRU width (dim_text_hidden)
    motion_hidden: int = 1024  # motion BiGRU width (dim_motion_hidden)
    movement_hidden: int = 512  # conv channels of the movement encoder (dim_movement_enc_hidden)
    movement_latent: int = 512  # movement-encoder output per 4 frames (dim_movement_latent)
    coemb_dim: int = 512  # shared text/motion embedding size (dim_coemb_hidden)
    unit_length: int = sk.UNIT_LENGTH  # frames per movement step (two stride-2 convolutions: 4)
    max_motion_len: int = sk.MAX_FRAMES  # every motion batch is padded to this many frames (196)
    dropout: float = 0.2  # dropout of the movement encoder

    def __post_init__(self) -> None:
        for name in (
            "word_dim", "max_text_len", "text_hidden", "motion_hidden", "movement_hidden", "movement_latent",
            "coemb_dim", "max_motion_len",
        ):  # fmt: skip
            require_positive_int(name, getattr(self, name))
        require(self.pos_dim == NUM_POS, f"pos_dim must be {NUM_POS} (the POS classes), got {self.pos_dim}")
        require(self.unit_length == 4, f"unit_length must be 4 (two stride-2 convs), got {self.unit_length}")
        require(
            self.max_motion_len % self.unit_length == 0,
            f"max_motion_len={self.max_motion_len} must be a multiple of unit_length={self.unit_length}",
        )
        require_probability("dropout", self.dropout)

    @classmethod
    def uniform(cls, width: int, coemb_dim: int, word_dim: int = MINILM_DIM) -> EvaluatorConfig:
        """One `width` for all four hidden sizes (text, motion, movement channels and latent)."""
        return cls(
            word_dim=word_dim, text_hidden=width, motion_hidden=width, movement_hidden=width,
            movement_latent=width, coemb_dim=coemb_dim,
        )  # fmt: skip

    @classmethod
    def tiny(cls, word_dim: int = MINILM_DIM) -> EvaluatorConfig:
        """A few-thousand-parameter evaluator for tests."""
        return cls.uniform(32, coemb_dim=16, word_dim=word_dim)

    @classmethod
    def small(cls, word_dim: int = MINILM_DIM) -> EvaluatorConfig:
        """A quarter-width evaluator (about 2.5 M parameters) for the CPU-trained bundled model."""
        return cls.uniform(256, coemb_dim=256, word_dim=word_dim)

    @classmethod
    def paper(cls, word_dim: int = 300) -> EvaluatorConfig:
        """The official T2M evaluator (Comp_v6_KLD005 options), with GloVe's 300-d words by default."""
        return cls(word_dim=word_dim)


def _init_weight(module: nn.Module) -> None:
    """T2M `init_weight`: Xavier-normal weights and zero biases for Conv1d and Linear."""
    if isinstance(module, nn.Conv1d | nn.Linear):
        nn.init.xavier_normal_(module.weight)
        if module.bias is not None:
            nn.init.zeros_(module.bias)


def _last_states(gru: nn.GRU, inputs: Tensor, lengths: Tensor, hidden: Tensor) -> Tensor:
    """Final states of both directions (B, 2H) of a BiGRU over the first `lengths` steps of inputs (B, L, C),
    in the input order, in float32."""
    with torch.autocast(inputs.device.type, enabled=False):
        packed = pack_padded_sequence(inputs.float(), lengths.cpu(), batch_first=True, enforce_sorted=False)
        h0 = hidden.float().expand(-1, inputs.shape[0], -1).contiguous()  # (2, B, H)
        _, last = gru(packed, h0)  # (2, B, H), unsorted back to the input order
    return torch.cat([last[0], last[1]], dim=-1)  # (B, 2H)


def _head(hidden: int, out: int) -> nn.Sequential:
    """The co-embedding head: (B, 2H) final GRU states -> (B, out)."""
    return nn.Sequential(
        nn.Linear(hidden * 2, hidden), nn.LayerNorm(hidden), nn.LeakyReLU(0.2), nn.Linear(hidden, out)
    )


class MovementConvEncoder(nn.Module):
    """(B, T, 259) normalised features -> (B, T/4, latent) movement codes."""

    def __init__(self, input_size: int, hidden_size: int, output_size: int, dropout: float = 0.2) -> None:
        super().__init__()
        self.main = nn.Sequential(
            nn.Conv1d(input_size, hidden_size, 4, 2, 1),
            nn.Dropout(dropout),
            nn.LeakyReLU(0.2),
            nn.Conv1d(hidden_size, output_size, 4, 2, 1),
            nn.Dropout(dropout),
            nn.LeakyReLU(0.2),
        )
        self.out_net = nn.Linear(output_size, output_size)
        self.apply(_init_weight)

    def forward(self, inputs: Tensor) -> Tensor:
        codes = self.main(inputs.transpose(1, 2))  # (B, 259, T) -> (B, latent, T/4)
        return self.out_net(codes.transpose(1, 2))  # (B, T/4, latent)


class TextEncoderBiGRUCo(nn.Module):
    """Word vectors (B, L, D) + POS one-hots (B, L, 15), lengths (B,) -> (B, coemb) text embeddings."""

    def __init__(self, word_size: int, pos_size: int, hidden_size: int, output_size: int) -> None:
        super().__init__()
        self.pos_emb = nn.Linear(pos_size, word_size)
        self.input_emb = nn.Linear(word_size, hidden_size)
        self.gru = nn.GRU(hidden_size, hidden_size, batch_first=True, bidirectional=True)
        self.output_net = _head(hidden_size, output_size)
        self.apply(_init_weight)
        self.hidden = nn.Parameter(torch.randn(2, 1, hidden_size))

    def forward(self, word_embs: Tensor, pos_onehot: Tensor, lengths: Tensor) -> Tensor:
        inputs = self.input_emb(word_embs + self.pos_emb(pos_onehot))  # (B, L, H)
        return self.output_net(_last_states(self.gru, inputs, lengths, self.hidden))  # (B, coemb)


class MotionEncoderBiGRUCo(nn.Module):
    """Movement codes (B, T/4, latent), lengths in movement steps (B,) -> (B, coemb) motion embeddings."""

    def __init__(self, input_size: int, hidden_size: int, output_size: int) -> None:
        super().__init__()
        self.input_emb = nn.Linear(input_size, hidden_size)
        self.gru = nn.GRU(hidden_size, hidden_size, batch_first=True, bidirectional=True)
        self.output_net = _head(hidden_size, output_size)
        self.apply(_init_weight)
        self.hidden = nn.Parameter(torch.randn(2, 1, hidden_size))

    def forward(self, movements: Tensor, lengths: Tensor) -> Tensor:
        inputs = self.input_emb(movements)  # (B, T/4, H)
        return self.output_net(_last_states(self.gru, inputs, lengths, self.hidden))  # (B, coemb)


def _as_lengths(lengths: Tensor | Sequence[int] | np.ndarray, batch: int, name: str) -> Tensor:
    values = lengths.cpu() if isinstance(lengths, Tensor) else lengths
    out = torch.as_tensor(np.asarray(values), dtype=torch.long).reshape(-1)
    if out.shape != (batch,):
        raise InputError(f"{name} must hold one length per sample ({batch}), got shape {tuple(out.shape)}")
    return out


class Evaluator(nn.Module):
    """The T2M text-motion matching model: `movement_encoder`, `text_encoder`, `motion_encoder`.

    It also holds the feature normalisation its motion side expects (`feature_mean` / `feature_std` buffers,
    identity until `set_normalizer`): `embed_motions` takes features normalised with `self.normalizer`
    (for the official evaluator: HumanML3D's Mean.npy / Std.npy without MoMask's feature bias).
    """

    config_class = EvaluatorConfig

    def __init__(self, config: EvaluatorConfig) -> None:
        super().__init__()
        self.config = config
        self.movement_encoder = MovementConvEncoder(
            MOTION_INPUT_DIM, config.movement_hidden, config.movement_latent, config.dropout
        )
        self.text_encoder = TextEncoderBiGRUCo(
            config.word_dim, config.pos_dim, config.text_hidden, config.coemb_dim
        )
        self.motion_encoder = MotionEncoderBiGRUCo(
            config.movement_latent, config.motion_hidden, config.coemb_dim
        )
        self.register_buffer("feature_mean", torch.zeros(FEATURE_DIM))
        self.register_buffer("feature_std", torch.ones(FEATURE_DIM))

    # ------------------------------------------------------------------------------------------ normalisation

    def set_normalizer(self, normalizer: Normalizer) -> None:
        self.feature_mean.copy_(torch.from_numpy(normalizer.mean))
        self.feature_std.copy_(torch.from_numpy(normalizer.std))

    @property
    def normalizer(self) -> Normalizer:
        return Normalizer(self.feature_mean.cpu().numpy(), self.feature_std.cpu().numpy())

    # --------------------------------------------------------------------------------------------- embeddings

    def embed_texts(
        self, word_embs: Tensor, pos_onehot: Tensor, lengths: Tensor | Sequence[int] | np.ndarray
    ) -> Tensor:
        """Text embeddings (B, coemb) in the input order.

        Args:
            word_embs: (B, L, word_dim) word vectors (from `encode_captions`).
            pos_onehot: (B, L, 15) POS one-hots.
            lengths: (B,) real tokens per caption (sos/eos included), 1 <= length <= L.
        """
        if word_embs.ndim != 3 or word_embs.shape[-1] != self.config.word_dim:
            raise InputError(
                f"word_embs must be (B, L, {self.config.word_dim}), got {tuple(word_embs.shape)}"
            )
        if pos_onehot.shape != word_embs.shape[:2] + (self.config.pos_dim,):
            raise InputError(f"pos_onehot must be {tuple(word_embs.shape[:2]) + (self.config.pos_dim,)}")
        n = _as_lengths(lengths, word_embs.shape[0], "lengths")
        if (n < 1).any() or (n > word_embs.shape[1]).any():
            raise InputError(f"caption lengths must be in [1, {word_embs.shape[1]}]")
        device = self.feature_mean.device
        return self.text_encoder(word_embs.to(device).float(), pos_onehot.to(device).float(), n)

    def embed_motions(self, features: Tensor, lengths: Tensor | Sequence[int] | np.ndarray) -> Tensor:
        """Motion embeddings (B, coemb) in the input order.

        Args:
            features: (B, T, 263) features normalised with `self.normalizer`; frames >= length are ignored.
            lengths: (B,) frames per motion, unit_length (4) <= length <= max_motion_len (196); the motion
                encoder reads length // 4 movement steps.
        """
        c = self.config
        if features.ndim != 3 or features.shape[-1] != FEATURE_DIM:
            raise InputError(f"features must be (B, T, {FEATURE_DIM}), got {tuple(features.shape)}")
        n = _as_lengths(lengths, features.shape[0], "lengths")
        if (n < c.unit_length).any() or (n > c.max_motion_len).any() or (n > features.shape[1]).any():
            raise InputError(
                f"motion lengths must be in [{c.unit_length}, {min(c.max_motion_len, features.shape[1])}], "
                f"got {n.tolist()}"
            )
        x = features.to(self.feature_mean.device).float()[:, : c.max_motion_len, :MOTION_INPUT_DIM]
        valid = torch.arange(x.shape[1], device=x.device)[None, :] < n.to(x.device)[:, None]  # (B, T)
        x = torch.where(valid[..., None], x, torch.zeros((), device=x.device))
        x = F.pad(x, (0, 0, 0, c.max_motion_len - x.shape[1]))  # (B, 196, 259), zeros past every length
        movements = self.movement_encoder(x)  # (B, 49, latent)
        return self.motion_encoder(movements, n // c.unit_length)

    def forward(
        self,
        word_embs: Tensor,
        pos_onehot: Tensor,
        text_lengths: Tensor,
        features: Tensor,
        motion_lengths: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """(text embeddings (B, coemb), motion embeddings (B, coemb)) of matched pairs, input order."""
        text = self.embed_texts(word_embs, pos_onehot, text_lengths)
        return text, self.embed_motions(features, motion_lengths)


# ------------------------------------------------------------------------------------------------------------
# The training objective
# ------------------------------------------------------------------------------------------------------------


def contrastive_loss(
    text_embs: Tensor, motion_embs: Tensor, shift: int, margin: float = 10.0
) -> tuple[Tensor, Tensor, Tensor]:
    """T2M's margin contrastive loss of co-embeddings (B, D): (total, positive, negative).

    positive = mean_i d(t_i, m_i)^2; negative = mean_i max(0, margin - d(t_i, m_{(i + shift) mod B}))^2;
    total = positive + negative. d is `F.pairwise_distance` (with its eps = 1e-6), as in the reference.
    """
    b = text_embs.shape[0]
    if b < 2 or not 1 <= shift < b:
        raise InputError(f"contrastive loss: need B >= 2 and a shift in [1, B-1]; got B={b}, shift={shift}")
    text_embs, motion_embs = text_embs.float(), motion_embs.float()
    positive = F.pairwise_distance(text_embs, motion_embs).pow(2).mean()
    shuffled = torch.roll(motion_embs, -shift, dims=0)  # row i holds m_{(i + shift) mod B}
    negative = (margin - F.pairwise_distance(text_embs, shuffled)).clamp_min(0.0).pow(2).mean()
    return positive + negative, positive, negative
