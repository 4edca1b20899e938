"""Word vectors for the evaluator's text side: `word/POS` caption tokens -> (word vector, POS one-hot).

The Guo et al. evaluator reads each caption as HumanML3D's lemmatised `word/POS` tokens, wrapped in
`sos ... eos` and padded with `unk` (`encode_captions`, as T2M's `Text2MotionDatasetV2`). A `WordVectorizer`
gives each token its word vector and its POS class (T2M's `utils/word_vectorizer.py`: the tagger's POS, or a
"VIP" class for the words of `VIP_WORDS`).

Two vectorizers:
- `GloveVectorizer`: the official 300-d GloVe vectors (`glove/our_vab_*`), read from a local folder when they
  are available (they cannot be downloaded here). With `evaluator_loading.load_official_evaluator` it is the
  only way to reproduce the published numbers.
- `MiniLMWordVectorizer` (the default): the *input* word-piece embedding table of our default text encoder
  (all-MiniLM-L6-v2, 384-d, read from its `model.safetensors`), a static lookup per word that averages the
  word's pieces. We chose the static table over MiniLM's contextual token states because (1) GloVe is a
  static per-word lookup and the evaluator's BiGRU is the part meant to model context, so the static table
  keeps the evaluator's design and makes GloVe a drop-in swap; (2) the evaluator reads lemmatised tokens, not
  the sentence, and a transformer run on a lemma sequence is out of distribution, whereas a per-word lookup is
  not; (3) it costs a dictionary lookup per word instead of a BERT forward per caption and step, and is
  cacheable and deterministic. The cost: a word-piece table is a weaker semantic space than GloVe, and
  averaging pieces is a crude composition for rare words. A model trained with one vectorizer must be used
  with the same one (the evaluator's config records `word_dim`, not the vectorizer).

Official data files are never unpickled freely: the two GloVe `.pkl` files (a list of words, a word -> row
dict) go through `safe_unpickle`, whose `find_class` refuses every global, so only plain containers and
scalars can be built; anything else raises InputError. The `.npy` table is read with allow_pickle=False.
"""

from __future__ import annotations

import io
import os
import pickle
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from safetensors import safe_open
from tokenizers import Tokenizer
from torch import Tensor

from maskcontrol.errors import InputError
from maskcontrol.models.text_encoders import default_minilm_path

__all__ = [
    "NUM_POS",
    "POS_ENUMERATOR",
    "VIP_WORDS",
    "EncodedCaptions",
    "GloveVectorizer",
    "MiniLMWordVectorizer",
    "WordVectorizer",
    "encode_captions",
    "pos_onehot",
    "safe_unpickle",
]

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
        folder = default_minilm_path() if path is None else Path(path)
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
