"""The Guo et al. (2022) text-motion matching model behind FID, R-precision, MM-Dist and Diversity.

Architecture (T2M `t2m_eval_modules.py`; module and parameter names are kept, so the official checkpoint
loads as is):
- text: word vectors (B, 22, D) + `pos_emb` Linear(15 -> D) of the POS one-hots, `input_emb` Linear(D -> 512),
  a BiGRU (512, learned initial state `hidden` (2, 1, 512)) over the real tokens, the two last states
  concatenated, `output_net` Linear(1024 -> 512) -> LayerNorm -> LeakyReLU(0.2) -> Linear(512 -> 512);
- motion: `MovementConvEncoder` on the 259 non-contact features (Conv1d k4 s2 p1, Dropout 0.2, LeakyReLU 0.2,
  twice, then `out_net` Linear; time / 4), then a BiGRU co-encoder (Linear 512 -> 1024, BiGRU 1024 over
  length // 4 steps, Linear(2048 -> 1024) -> LN -> LeakyReLU -> Linear(1024 -> 512)).

Word vectors. The official evaluator reads 300-d GloVe vectors (`glove/our_vab_*`), which cannot be downloaded
here. `GloveVectorizer` reads them from a local folder when they are available (that is the only way to
reproduce the published numbers, together with `load_official_evaluator`). The default,
`MiniLMWordVectorizer`, uses the *input* word-piece embedding table of our default text encoder
(all-MiniLM-L6-v2, 384-d, read from its `model.safetensors`), a static lookup per word that averages the
word's pieces. We chose the static table over MiniLM's contextual token states because (1) GloVe is a static
per-word lookup and the evaluator's BiGRU is the part meant to model context, so the static table keeps the
evaluator's design and makes GloVe a drop-in swap; (2) the evaluator reads HumanML3D's lemmatised `word/POS`
tokens, not the sentence, and a transformer run on a lemma sequence is out of distribution, whereas a per-word
lookup is not; (3) it costs a dictionary lookup per word instead of a BERT forward per caption and step, and
is cacheable and deterministic. The cost: a word-piece table is a weaker semantic space than GloVe, and
averaging pieces is a crude composition for rare words. A model trained with one vectorizer must be used with
the same one (the config records `word_dim`, not the vectorizer).

Official data files are never unpickled freely: the two GloVe `.pkl` files (a list of words, a word -> row
dict) go through `safe_unpickle`, whose `find_class` refuses every global, so only plain containers and
scalars can be built; anything else raises InputError. The official checkpoint is read with
`torch.load(weights_only=True)`.

Differences from the official wrapper (`get_co_embeddings`), all deliberate:
- embeddings come back in the *input* order (the wrapper returns them sorted by motion length);
- motion frames at and after each sample's length are zeroed and every batch is padded to `max_motion_len`
  (196) frames, so an embedding depends only on the sample's own valid frames, never on its padding or on the
  other samples of the batch. For ground-truth motions (zero-padded to 196 by the data loader) this is exactly
  what the official evaluator computes; for generated motions the official code also reads up to 3 padded
  frames past the length through the convolutions;
- the GRUs run in float32 even under autocast.

Training (T2M `TextMotionMatchTrainer`): the contrastive loss of the co-embeddings, positive pairs pulled
together (d^2) and negatives (the motions of the batch shifted by a random offset) pushed beyond a margin of
10 ((max(0, 10 - d))^2), summed. The official shift can be 0 (negatives equal to positives); ours is drawn in
[1, B-1]. The official movement encoder was pre-trained in a motion autoencoder (T2M "Decomp") and frozen;
that pre-training is skipped here: by default the movement encoder is trained jointly by the contrastive loss,
and `freeze_movement=True` keeps it fixed (e.g. when it was initialised from the official checkpoint).
"""

from __future__ import annotations

import io
import os
import pickle
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.utils.rnn import pack_padded_sequence
from torch.utils.data import default_collate

from maskcontrol.motion import skeleton as sk
from maskcontrol.models.config import MINILM_DIM, Config, require, require_positive_int, require_probability
from maskcontrol.errors import InputError
from maskcontrol.motion.features import Normalizer
from maskcontrol.motion.feature_layout import FEATURE_DIM, FOOT_CONTACT
from maskcontrol.eval.metrics import matching_score, r_precision

__all__ = [
    "POS_ENUMERATOR",
    "VIP_WORDS",
    "EncodedCaptions",
    "Evaluator",
    "EvaluatorConfig",
    "EvaluatorTask",
    "GloveVectorizer",
    "MiniLMWordVectorizer",
    "WordVectorizer",
    "contrastive_loss",
    "embed_pairs",
    "encode_captions",
    "load_official_evaluator",
    "safe_unpickle",
]

MOTION_INPUT_DIM = FOOT_CONTACT.start  # 259: the evaluator never sees the 4 foot-contact features

# ------------------------------------------------------------------------------------------------------------
# Part-of-speech classes (T2M `utils/word_vectorizer.py`)
# ------------------------------------------------------------------------------------------------------------

POS_ENUMERATOR: dict[str, int] = {
    "VERB": 0, "NOUN": 1, "DET": 2, "ADP": 3, "NUM": 4, "AUX": 5, "PRON": 6, "ADJ": 7, "ADV": 8,
    "Loc_VIP": 9, "Body_VIP": 10, "Obj_VIP": 11, "Act_VIP": 12, "Desc_VIP": 13, "OTHER": 14,
}  # fmt: skip
# Words whose class overrides the tagger's POS (first matching list wins, in this order), reproduced from
# T2M's Loc_list, Body_list, Obj_List, Act_list, Desc_list ("dance", listed twice in Act_list, appears once).
VIP_WORDS: dict[str, tuple[str, ...]] = {
    "Loc_VIP": (
        "left", "right", "clockwise", "counterclockwise", "anticlockwise", "forward", "back", "backward",
        "up", "down", "straight", "curve",
    ),
    "Body_VIP": (
        "arm", "chin", "foot", "feet", "face", "hand", "mouth", "leg", "waist", "eye", "knee", "shoulder",
        "thigh",
    ),
    "Obj_VIP": (
        "stair", "dumbbell", "chair", "window", "floor", "car", "ball", "handrail", "baseball", "basketball",
    ),
    "Act_VIP": (
        "walk", "run", "swing", "pick", "bring", "kick", "put", "squat", "throw", "hop", "dance", "jump",
        "turn", "stumble", "stop", "sit", "lift", "lower", "raise", "wash", "stand", "kneel", "stroll", "rub",
        "bend", "balance", "flap", "jog", "shuffle", "lean", "rotate", "spin", "spread", "climb",
    ),
    "Desc_VIP": (
        "slowly", "carefully", "fast", "careful", "slow", "quickly", "happy", "angry", "sad", "happily",
        "angrily", "sadly",
    ),
}  # fmt: skip
_VIP_OF: dict[str, str] = {w: c for c, words in reversed(VIP_WORDS.items()) for w in words}  # first list wins
NUM_POS = len(POS_ENUMERATOR)
SOS, EOS, UNK = "sos", "eos", "unk"  # the caption delimiters and padding word of the official data loader


def pos_onehot(pos: str) -> np.ndarray:
    """(15,) float32 one-hot of a POS class; unknown tags are OTHER."""
    out = np.zeros(NUM_POS, dtype=np.float32)
    out[POS_ENUMERATOR.get(pos, POS_ENUMERATOR["OTHER"])] = 1.0
    return out


# ------------------------------------------------------------------------------------------------------------
# Word vectorizers
# ------------------------------------------------------------------------------------------------------------


class EncodedCaptions(NamedTuple):
    """Evaluator text input (unpacks as ``word_embs, pos_onehot, lengths``)."""

    word_embs: Tensor  # (B, max_text_len + 2, D) float32
    pos_onehot: Tensor  # (B, max_text_len + 2, 15) float32
    lengths: Tensor  # (B,) int64 real tokens, sos and eos included


class WordVectorizer:
    """word/POS tokens -> (word vector, POS one-hot), as T2M's `WordVectorizer.__getitem__`.

    Subclasses set `dim` and implement `vector(word)`, returning None for a word they do not know. A known
    word takes its VIP class if it is in `VIP_WORDS`, else its tagged POS; an unknown word takes the vector of
    "unk" and the class OTHER.
    """

    dim: int

    def vector(self, word: str) -> np.ndarray | None:
        raise NotImplementedError

    def __getitem__(self, token: str) -> tuple[np.ndarray, np.ndarray]:
        word, _, pos = token.rpartition("/")
        if not word:  # "walk" without a tag
            word, pos = pos, "OTHER"
        vec = self.vector(word)
        if vec is None:
            unk = self.vector(UNK)
            if unk is None:
                raise InputError(f"word vectors know neither {word!r} nor the fallback {UNK!r}")
            return unk, pos_onehot("OTHER")
        return vec, pos_onehot(_VIP_OF.get(word, pos))

    def encode_captions(
        self, tokens_lists: Sequence[str | Sequence[str]], max_text_len: int = 20
    ) -> EncodedCaptions:
        """See `encode_captions`."""
        return encode_captions(self, tokens_lists, max_text_len)


def encode_captions(
    vectorizer: WordVectorizer, tokens_lists: Sequence[str | Sequence[str]], max_text_len: int = 20
) -> EncodedCaptions:
    """Captions as `word/POS` tokens -> evaluator text input, as T2M's `Text2MotionDatasetV2`.

    Each caption (a space-separated string, e.g. a `TextMotionDataset` item's "tokens", or a list of tokens)
    is cut to its first `max_text_len` tokens and wrapped as `sos/OTHER ... eos/OTHER`; its length counts
    these two; it is padded with `unk/OTHER` to max_text_len + 2 (22) entries.

    Returns:
        word_embs (B, 22, D), pos_onehot (B, 22, 15) float32 and lengths (B,) int64, on the CPU.
    """
    if isinstance(tokens_lists, str):
        raise InputError("encode_captions expects a list of captions; wrap the one caption in [ ]")
    size = max_text_len + 2
    words = np.zeros((len(tokens_lists), size, vectorizer.dim), dtype=np.float32)
    pos = np.zeros((len(tokens_lists), size, NUM_POS), dtype=np.float32)
    lengths = np.zeros(len(tokens_lists), dtype=np.int64)
    for i, caption in enumerate(tokens_lists):
        tokens = caption.split() if isinstance(caption, str) else list(caption)
        tokens = [f"{SOS}/OTHER", *tokens[:max_text_len], f"{EOS}/OTHER"]
        lengths[i] = len(tokens)
        tokens += [f"{UNK}/OTHER"] * (size - len(tokens))
        for k, token in enumerate(tokens):
            words[i, k], pos[i, k] = vectorizer[token]
    return EncodedCaptions(torch.from_numpy(words), torch.from_numpy(pos), torch.from_numpy(lengths))


class _NoGlobalsUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        raise pickle.UnpicklingError(f"refusing to load the global {module}.{name}")


def safe_unpickle(data: bytes, source: str = "pickle") -> Any:
    """Unpickle plain data only: lists, dicts, strings, numbers (and tuples, bools, None, bytes).

    `find_class` refuses every global, so no class or function can be referenced, called or instantiated;
    a pickle that needs one raises InputError instead of running anything.
    """
    try:
        return _NoGlobalsUnpickler(io.BytesIO(data)).load()
    except Exception as e:  # UnpicklingError, EOFError, ... from a refused or damaged file
        raise InputError(f"{source}: not a plain-data pickle ({e}); refusing to load it") from None


class GloveVectorizer(WordVectorizer):
    """The official GloVe vectors: `<prefix>_data.npy` (V, 300), `<prefix>_words.pkl` (list of words) and
    `<prefix>_idx.pkl` (word -> row) from a local folder (T2M's `glove/`, prefix "our_vab").

    The .npy is read with allow_pickle=False and the .pkl files with `safe_unpickle`.
    """

    def __init__(self, folder: str | os.PathLike, prefix: str = "our_vab") -> None:
        folder = Path(folder)
        paths = {kind: folder / f"{prefix}_{kind}" for kind in ("data.npy", "words.pkl", "idx.pkl")}
        missing = [p.name for p in paths.values() if not p.is_file()]
        if missing:
            raise InputError(f"GloVe folder {folder} lacks {', '.join(missing)}")
        try:
            vectors = np.load(paths["data.npy"], allow_pickle=False)
        except (OSError, ValueError) as e:
            raise InputError(f"{paths['data.npy']}: not a plain numpy array ({e})") from None
        words = safe_unpickle(paths["words.pkl"].read_bytes(), str(paths["words.pkl"]))
        index = safe_unpickle(paths["idx.pkl"].read_bytes(), str(paths["idx.pkl"]))
        if vectors.ndim != 2:
            raise InputError(f"{paths['data.npy']} must be a (V, D) matrix, got shape {vectors.shape}")
        if not isinstance(words, list) or not all(isinstance(w, str) for w in words):
            raise InputError(f"{paths['words.pkl']} must hold a list of words")
        if not isinstance(index, dict) or not all(
            isinstance(k, str) and isinstance(v, int) and 0 <= v < len(vectors) for k, v in index.items()
        ):
            raise InputError(f"{paths['idx.pkl']} must map words to row numbers below {len(vectors)}")
        absent = [w for w in words if w not in index]
        if absent:
            raise InputError(f"{paths['idx.pkl']} has no row for {absent[0]!r}")
        if UNK not in index:
            raise InputError(f"the GloVe vocabulary lacks {UNK!r}, the fallback for unknown words")
        self.dim = int(vectors.shape[1])
        table = vectors.astype(np.float32)
        self._word2vec = {w: table[index[w]] for w in words}

    def __len__(self) -> int:
        return len(self._word2vec)

    def vector(self, word: str) -> np.ndarray | None:
        return self._word2vec.get(word)


class MiniLMWordVectorizer(WordVectorizer):
    """Static word vectors from all-MiniLM-L6-v2's input word-piece table (384-d): the mean of the rows of the
    word's pieces (tokenised without [CLS]/[SEP]). The caption markers map to special rows: sos -> [CLS],
    eos -> [SEP], unk -> [UNK]. See the module docstring for why this table and not contextual states.

    Args:
        path: a MiniLM folder with `tokenizer.json` and `model.safetensors` (default: the bundled copy).
    """

    _SPECIAL = {SOS: "[CLS]", EOS: "[SEP]", UNK: "[UNK]"}

    def __init__(self, path: str | os.PathLike | None = None) -> None:
        from safetensors import safe_open
        from tokenizers import Tokenizer

        from maskcontrol.models.text_encoders import _default_minilm_path

        folder = _default_minilm_path() if path is None else Path(path)
        for name in ("tokenizer.json", "model.safetensors"):
            if not (folder / name).is_file():
                raise InputError(f"MiniLM folder {folder} lacks {name}")
        tokenizer = Tokenizer.from_file(str(folder / "tokenizer.json"))
        tokenizer.no_padding()
        tokenizer.no_truncation()
        self._tokenizer = tokenizer
        with safe_open(str(folder / "model.safetensors"), framework="pt") as f:
            names = [k for k in f.keys() if k.endswith("embeddings.word_embeddings.weight")]
            if not names:
                raise InputError(f"{folder / 'model.safetensors'} has no word_embeddings table")
            self._table = f.get_tensor(names[0]).float().numpy()  # (vocab, 384)
        self.dim = int(self._table.shape[1])
        self._cache: dict[str, np.ndarray] = {}

    def vector(self, word: str) -> np.ndarray | None:
        cached = self._cache.get(word)
        if cached is not None:
            return cached
        special = self._SPECIAL.get(word)
        if special is not None:
            ids = [self._tokenizer.token_to_id(special)]
        else:
            ids = self._tokenizer.encode(word, add_special_tokens=False).ids
        if not ids or ids[0] is None:
            return None
        vec = self._table[ids].mean(axis=0)
        self._cache[word] = vec
        return vec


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
    def tiny(cls, word_dim: int = MINILM_DIM) -> EvaluatorConfig:
        """A few-thousand-parameter evaluator for tests."""
        return cls(
            word_dim=word_dim, text_hidden=32, motion_hidden=32, movement_hidden=32, movement_latent=32,
            coemb_dim=16,
        )  # fmt: skip

    @classmethod
    def small(cls, word_dim: int = MINILM_DIM) -> EvaluatorConfig:
        """A quarter-width evaluator (about 2.5 M parameters) for the CPU-trained bundled model."""
        return cls(
            word_dim=word_dim, text_hidden=256, motion_hidden=256, movement_hidden=256, movement_latent=256,
            coemb_dim=256,
        )  # fmt: skip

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
    return torch.cat([last[0], last[1]], dim=-1)


def _head(hidden: int, out: int) -> nn.Sequential:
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
        return self.out_net(self.main(inputs.transpose(1, 2)).transpose(1, 2))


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
        return self.output_net(_last_states(self.gru, inputs, lengths, self.hidden))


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
        return self.output_net(_last_states(self.gru, self.input_emb(movements), lengths, self.hidden))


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
# The official checkpoint
# ------------------------------------------------------------------------------------------------------------

_OFFICIAL_PARTS = ("movement_encoder", "text_encoder", "motion_encoder")


def _config_from_official(parts: dict[str, dict[str, Tensor]]) -> EvaluatorConfig:
    try:
        text, motion, movement = parts["text_encoder"], parts["motion_encoder"], parts["movement_encoder"]
        word_dim, pos_dim = text["pos_emb.weight"].shape
        in_dim = movement["main.0.weight"].shape[1]
        config = EvaluatorConfig(
            word_dim=int(word_dim),
            pos_dim=int(pos_dim),
            text_hidden=int(text["input_emb.weight"].shape[0]),
            motion_hidden=int(motion["input_emb.weight"].shape[0]),
            movement_hidden=int(movement["main.0.weight"].shape[0]),
            movement_latent=int(movement["main.3.weight"].shape[0]),
            coemb_dim=int(text["output_net.3.weight"].shape[0]),
        )
    except (KeyError, AttributeError, ValueError, TypeError) as e:
        raise InputError(f"not a T2M evaluator checkpoint ({type(e).__name__}: {e})") from None
    if in_dim != MOTION_INPUT_DIM:
        raise InputError(
            f"the checkpoint's movement encoder reads {in_dim} features, HumanML3D's evaluator reads "
            f"{MOTION_INPUT_DIM} (is it a KIT-ML checkpoint?)"
        )
    return config


def load_official_evaluator(
    path: str | os.PathLike,
    *,
    normalizer: Normalizer | None = None,
    device: str | torch.device = "cpu",
) -> Evaluator:
    """The official T2M evaluator (`checkpoints/t2m/text_mot_match/model/finest.tar`) as an `Evaluator`.

    The file is read with `torch.load(map_location="cpu", weights_only=True)`; its `movement_encoder`,
    `text_encoder` and `motion_encoder` state dicts load strictly into the modules of the same names (sizes
    are read from the weights). Pass the evaluator's normaliser (HumanML3D Mean.npy / Std.npy) to store it
    with the model. The result is in eval mode; use it with `GloveVectorizer` (300-d words).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"evaluator checkpoint {path} not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # damaged zip, or a pickle of a type weights_only refuses
        raise InputError(f"{path} is not a weights-only torch checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(state, dict) or not all(isinstance(state.get(k), dict) for k in _OFFICIAL_PARTS):
        raise InputError(f"{path} lacks the state dicts {', '.join(_OFFICIAL_PARTS)}")
    parts = {k: {n.removeprefix("module."): t for n, t in state[k].items()} for k in _OFFICIAL_PARTS}
    model = Evaluator(_config_from_official(parts))
    for name in _OFFICIAL_PARTS:
        try:
            getattr(model, name).load_state_dict(parts[name], strict=True)
        except RuntimeError as e:
            first = " ".join(str(e).split())[:300]
            raise InputError(f"{path}: {name} does not match the T2M architecture: {first}") from None
    if normalizer is not None:
        model.set_normalizer(normalizer)
    return model.to(device).eval()


# ------------------------------------------------------------------------------------------------------------
# Training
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


@torch.no_grad()
def embed_pairs(
    evaluator: Evaluator,
    vectorizer: WordVectorizer,
    dataset: Any,
    *,
    batch_size: int = 32,
    order: Sequence[int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Text and motion embeddings (N, coemb) of a `TextMotionDataset`'s items (features, tokens, length),
    in `order` (default: the dataset order), computed in eval mode (the module's mode is restored)."""
    indices = list(range(len(dataset))) if order is None else list(order)
    was_training = evaluator.training
    evaluator.eval()
    texts, motions = [], []
    try:
        for start in range(0, len(indices), batch_size):
            batch = default_collate([dataset[i] for i in indices[start : start + batch_size]])
            words, pos, sent_len = encode_captions(vectorizer, batch["tokens"], evaluator.config.max_text_len)
            t, m = evaluator(words, pos, sent_len, batch["features"], batch["length"])
            texts.append(t.float().cpu().numpy())
            motions.append(m.float().cpu().numpy())
    finally:
        evaluator.train(was_training)
    return np.concatenate(texts), np.concatenate(motions)


class EvaluatorTask:
    """Training the evaluator with `training.fit`: a `TrainingTask` over a HumanML3D-layout folder.

    Batches are `TextMotionDataset` items (normalised features, caption tokens, length); the loss is
    `contrastive_loss` with a shift drawn from the step's generator. Validation embeds the validation split in
    a fixed shuffled order and reports R-precision (top-3 first, the metric to watch) and the matching score.

    Args:
        dataset_dir: the dataset folder (its Mean.npy / Std.npy become the evaluator's normaliser).
        config: model sizes; `word_dim` must match the vectorizer.
        vectorizer: word vectors (default: `MiniLMWordVectorizer()`).
        margin: negative margin of the contrastive loss (T2M: 10).
        freeze_movement: keep the movement encoder fixed and in eval mode (T2M trains it beforehand).
        train_split, val_split: split names.
        val_batch_size: R-precision batch (32 in every paper; smaller validation sets use one batch of all).
        seed: the datasets' crop/caption seed and the validation order.
    """

    def __init__(
        self,
        dataset_dir: str | os.PathLike,
        config: EvaluatorConfig | None = None,
        *,
        vectorizer: WordVectorizer | None = None,
        margin: float = 10.0,
        freeze_movement: bool = False,
        train_split: str = "train",
        val_split: str = "val",
        val_batch_size: int = 32,
        seed: int = 0,
    ) -> None:
        from maskcontrol.data.dataset import TextMotionDataset

        self.config = config or EvaluatorConfig()
        self.vectorizer = vectorizer or MiniLMWordVectorizer()
        if self.vectorizer.dim != self.config.word_dim:
            raise InputError(
                f"the vectorizer gives {self.vectorizer.dim}-d words, config.word_dim is "
                f"{self.config.word_dim}"
            )
        if margin <= 0:
            raise InputError(f"margin must be positive, got {margin}")
        self.margin = float(margin)
        self.freeze_movement = freeze_movement
        self.val_batch_size = val_batch_size
        self.seed = seed
        frames = self.config.max_motion_len
        self.dataset = TextMotionDataset(dataset_dir, train_split, max_frames=frames, seed=seed)
        self.val_dataset = TextMotionDataset(
            dataset_dir,
            val_split,
            normalizer=self.dataset.normalizer,
            max_frames=self.config.max_motion_len,
            seed=seed + 1,
        )
        self.module = Evaluator(self.config)
        self.module.set_normalizer(self.dataset.normalizer)
        if freeze_movement:
            self.module.movement_encoder.requires_grad_(False)

    def parameters(self) -> Iterator[nn.Parameter]:
        return (p for p in self.module.parameters() if p.requires_grad)

    def training_step(
        self, module: nn.Module, batch: dict, generator: torch.Generator
    ) -> tuple[Tensor, dict]:
        if self.freeze_movement:
            self.module.movement_encoder.eval()
        words, pos, sent_len = encode_captions(self.vectorizer, batch["tokens"], self.config.max_text_len)
        text_embs, motion_embs = module(words, pos, sent_len, batch["features"], batch["length"])
        b = text_embs.shape[0]
        shift = 1 + int(torch.randint(b - 1, (1,), generator=generator)) if b > 1 else 0
        loss, positive, negative = contrastive_loss(text_embs, motion_embs, shift, self.margin)
        return loss, {"loss_pos": positive.detach(), "loss_neg": negative.detach()}

    def validate(self) -> dict[str, float]:
        order = np.random.default_rng(self.seed).permutation(len(self.val_dataset)).tolist()
        text, motion = embed_pairs(self.module, self.vectorizer, self.val_dataset, order=order)
        batch = min(self.val_batch_size, len(text))
        r = r_precision(text, motion, batch=batch, top_k=min(3, batch))
        metrics = {f"r_precision_top{k + 1}": float(v) for k, v in enumerate(r)}
        metrics = {"r_precision_top3": metrics.pop("r_precision_top3", float("nan")), **metrics}
        metrics["matching_score"] = matching_score(text, motion, batch=batch)
        return metrics
