"""Loading an evaluator from files: the official T2M checkpoint or our component folder, and its word vectors.

`load_official_evaluator` reads T2M's `finest.tar` (`checkpoints/t2m/text_mot_match/model/`) with
`torch.load(weights_only=True)`, so no pickled object is ever built, and loads its three state dicts strictly
into an `Evaluator` whose sizes are read from the weights. `load_evaluator` is what `maskcontrol evaluate`
uses: the model folder's `evaluator/` component by default, an official checkpoint when given one (with
GloVe word vectors from a local folder), else MiniLM word vectors.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import Tensor

from maskcontrol.data.dataset import load_normalizer
from maskcontrol.errors import InputError, one_line
from maskcontrol.eval.evaluator import MOTION_INPUT_DIM, Evaluator, EvaluatorConfig
from maskcontrol.eval.word_vectors import GloveVectorizer, MiniLMWordVectorizer, WordVectorizer
from maskcontrol.models.checkpoint import load_component
from maskcontrol.motion.features import Normalizer

__all__ = ["OFFICIAL_PARTS", "load_evaluator", "load_official_evaluator"]

OFFICIAL_PARTS = ("movement_encoder", "text_encoder", "motion_encoder")  # the state dicts of finest.tar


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
    if not isinstance(state, dict) or not all(isinstance(state.get(k), dict) for k in OFFICIAL_PARTS):
        raise InputError(f"{path} lacks the state dicts {', '.join(OFFICIAL_PARTS)}")
    parts = {k: {n.removeprefix("module."): t for n, t in state[k].items()} for k in OFFICIAL_PARTS}
    model = Evaluator(_config_from_official(parts))
    for name in OFFICIAL_PARTS:
        try:
            getattr(model, name).load_state_dict(parts[name], strict=True)
        except RuntimeError as e:
            first = one_line(e, 300)
            raise InputError(f"{path}: {name} does not match the T2M architecture: {first}") from None
    if normalizer is not None:
        model.set_normalizer(normalizer)
    return model.to(device).eval()


def load_evaluator(
    model_dir: str | os.PathLike | None = None,
    *,
    path: str | os.PathLike | None = None,
    data_dir: str | os.PathLike | None = None,
    glove: str | os.PathLike | None = None,
    device: str = "cpu",
) -> tuple[Evaluator, WordVectorizer] | tuple[None, None]:
    """(evaluator, vectorizer), or (None, None) when the model has no evaluator/ and no path is given.

    path: an evaluator component folder (config.json + model.safetensors), or the official T2M `finest.tar`
    (then `glove` is the folder of GloVe `our_vab_*` files and the data folder's Mean/Std its normaliser).
    Default: `model_dir/evaluator`.
    """
    if path is None:
        if model_dir is None or not (Path(model_dir) / "evaluator").is_dir():
            return None, None
        path = Path(model_dir) / "evaluator"
    path = Path(path)
    if path.is_file():
        normalizer = load_normalizer(Path(data_dir)) if data_dir is not None else None
        evaluator = load_official_evaluator(path, normalizer=normalizer, device=device)
    elif path.is_dir():
        evaluator = load_component(Evaluator, path, device=device).eval()
    else:
        raise InputError(f"evaluator not found: {path}")
    vectorizer = GloveVectorizer(glove) if glove is not None else MiniLMWordVectorizer()
    return evaluator, vectorizer
