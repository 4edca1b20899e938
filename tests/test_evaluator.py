"""The T2M text-motion evaluator: shapes, invariances, the official checkpoint, training, word vectors."""

from __future__ import annotations

import dataclasses
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from tokenizers import Tokenizer
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence
from torch.utils.data import default_collate

from maskcontrol.errors import InputError
from maskcontrol.eval.evaluator import Evaluator, EvaluatorConfig, contrastive_loss
from maskcontrol.eval.evaluator_loading import load_official_evaluator
from maskcontrol.eval.evaluator_training import EvaluatorTask, evaluator_stage
from maskcontrol.eval.metrics import r_precision
from maskcontrol.eval.word_vectors import (
    POS_ENUMERATOR,
    GloveVectorizer,
    MiniLMWordVectorizer,
    WordVectorizer,
    encode_captions,
    safe_unpickle,
)
from maskcontrol.models.checkpoint import load_component, save_component
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.feature_layout import FEATURE_DIM
from maskcontrol.training.loop import TrainConfig, fit

WORD_DIM = 16


def _tiny(seed: int = 0) -> Evaluator:
    torch.manual_seed(seed)
    return Evaluator(EvaluatorConfig.tiny(word_dim=WORD_DIM)).eval()


def _text_batch(lengths: list[int], size: int = 22, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    words = torch.randn(len(lengths), size, WORD_DIM, generator=g)
    pos = torch.nn.functional.one_hot(torch.randint(15, (len(lengths), size), generator=g), 15).float()
    return words, pos, torch.tensor(lengths)


def _motion_batch(lengths: list[int], frames: int = sk.MAX_FRAMES, seed: int = 0, pad: float = 0.0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(len(lengths), frames, FEATURE_DIM, generator=g)
    for i, n in enumerate(lengths):
        x[i, n:] = pad
    return x, torch.tensor(lengths)


# ----------------------------------------------------------------------------------------- shapes, invariance


def test_shapes_and_config_presets():
    model = _tiny()
    words, pos, sent = _text_batch([22, 5, 9])
    motions, m_len = _motion_batch([196, 40, 120])
    text, motion = model(words, pos, sent, motions, m_len)
    assert text.shape == (3, 16) and motion.shape == (3, 16)
    paper = EvaluatorConfig.paper()
    assert (paper.word_dim, paper.text_hidden, paper.motion_hidden, paper.coemb_dim) == (300, 512, 1024, 512)
    assert EvaluatorConfig.from_dict(paper.to_dict()) == paper
    with pytest.raises(ValueError):
        EvaluatorConfig(unit_length=2)
    with pytest.raises(InputError):
        model.embed_motions(motions, [196, 2, 120])  # shorter than one movement step
    with pytest.raises(InputError):
        model.embed_texts(words, pos, [23, 5, 9])


def test_embeddings_do_not_depend_on_padding_batch_or_order():
    model = _tiny()
    lengths = [196, 40, 121, 64]
    motions, m_len = _motion_batch(lengths, pad=7.0)  # garbage in the padding
    words, pos, sent = _text_batch([22, 3, 11, 7])
    words[1, 3:] = 100.0  # garbage past the caption's end
    with torch.no_grad():
        text, motion = model(words, pos, sent, motions, m_len)
        perm = torch.tensor([2, 0, 3, 1])
        text_p, motion_p = model(words[perm], pos[perm], sent[perm], motions[perm], m_len[perm])
        assert torch.allclose(text_p, text[perm], atol=1e-5)
        assert torch.allclose(motion_p, motion[perm], atol=1e-5)
        for i, n in enumerate(lengths):
            alone = model.embed_motions(motions[i : i + 1, :n], [n])  # unpadded, batch of one
            assert torch.allclose(alone[0], motion[i], atol=1e-5)
            k = int(sent[i])
            alone_t = model.embed_texts(words[i : i + 1, :k], pos[i : i + 1, :k], [k])
            assert torch.allclose(alone_t[0], text[i], atol=1e-5)


# ---------------------------------------------------------------------------------------- official checkpoint


class _RefMovementConvEncoder(nn.Module):
    """T2M `MovementConvEncoder`, transcribed."""

    def __init__(self, input_size, hidden_size, output_size):
        super().__init__()
        self.main = nn.Sequential(
            nn.Conv1d(input_size, hidden_size, 4, 2, 1),
            nn.Dropout(0.2, inplace=True),
            nn.LeakyReLU(0.2, inplace=True),
            nn.Conv1d(hidden_size, output_size, 4, 2, 1),
            nn.Dropout(0.2, inplace=True),
            nn.LeakyReLU(0.2, inplace=True),
        )
        self.out_net = nn.Linear(output_size, output_size)

    def forward(self, inputs):
        return self.out_net(self.main(inputs.permute(0, 2, 1)).permute(0, 2, 1))


class _RefBiGRUCo(nn.Module):
    """T2M `TextEncoderBiGRUCo` (with pos_size) / `MotionEncoderBiGRUCo` (without), transcribed."""

    def __init__(self, input_size, hidden_size, output_size, pos_size=None):
        super().__init__()
        if pos_size is not None:
            self.pos_emb = nn.Linear(pos_size, input_size)
        self.input_emb = nn.Linear(input_size, hidden_size)
        self.gru = nn.GRU(hidden_size, hidden_size, batch_first=True, bidirectional=True)
        self.output_net = nn.Sequential(
            nn.Linear(hidden_size * 2, hidden_size),
            nn.LayerNorm(hidden_size),
            nn.LeakyReLU(0.2, inplace=True),
            nn.Linear(hidden_size, output_size),
        )
        self.hidden = nn.Parameter(torch.randn((2, 1, hidden_size)))

    def forward(self, inputs, *rest):
        if len(rest) == 2:
            pos, lengths = rest
            inputs = inputs + self.pos_emb(pos)
        else:
            (lengths,) = rest
        hidden = self.hidden.repeat(1, inputs.shape[0], 1)
        emb = pack_padded_sequence(self.input_emb(inputs), lengths.data.tolist(), batch_first=True)
        _, last = self.gru(emb, hidden)
        return self.output_net(torch.cat([last[0], last[1]], dim=-1))


def _official_shapes(word=300, pos=15, text_h=512, motion_h=1024, move_h=512, latent=512, coemb=512):
    """Key -> shape of the three state dicts in T2M's `finest.tar` (Comp_v6_KLD005 sizes by default)."""

    def gru(h):
        out = {}
        for d in ("l0", "l0_reverse"):
            out[f"gru.weight_ih_{d}"] = (3 * h, h)
            out[f"gru.weight_hh_{d}"] = (3 * h, h)
            out[f"gru.bias_ih_{d}"] = (3 * h,)
            out[f"gru.bias_hh_{d}"] = (3 * h,)
        return out

    def head(h, o):
        return {
            "output_net.0.weight": (h, 2 * h),
            "output_net.0.bias": (h,),
            "output_net.1.weight": (h,),
            "output_net.1.bias": (h,),
            "output_net.3.weight": (o, h),
            "output_net.3.bias": (o,),
            "hidden": (2, 1, h),
        }

    movement = {
        "main.0.weight": (move_h, 259, 4),
        "main.0.bias": (move_h,),
        "main.3.weight": (latent, move_h, 4),
        "main.3.bias": (latent,),
        "out_net.weight": (latent, latent),
        "out_net.bias": (latent,),
    }
    text = {
        "pos_emb.weight": (word, pos),
        "pos_emb.bias": (word,),
        "input_emb.weight": (text_h, word),
        "input_emb.bias": (text_h,),
        **gru(text_h),
        **head(text_h, coemb),
    }
    motion = {
        "input_emb.weight": (motion_h, latent),
        "input_emb.bias": (motion_h,),
        **gru(motion_h),
        **head(motion_h, coemb),
    }
    return {"movement_encoder": movement, "text_encoder": text, "motion_encoder": motion}


def test_official_checkpoint_key_mapping_at_paper_size(tmp_path):
    g = torch.Generator().manual_seed(0)
    state = {
        part: {k: torch.randn(shape, generator=g) * 0.02 for k, shape in keys.items()}
        for part, keys in _official_shapes().items()
    }
    path = tmp_path / "finest.tar"
    optimizer_state = {"state": {}, "param_groups": [{"lr": 1e-4, "params": [0]}]}
    torch.save({**state, "epoch": 180, "iter": 12345, "text_enc_opt": optimizer_state}, path)
    model = load_official_evaluator(path)
    assert model.config == EvaluatorConfig.paper()
    assert not model.training
    for part, tensors in state.items():
        ours = getattr(model, part).state_dict()
        assert set(ours) == set(tensors)
        assert all(torch.equal(ours[k], v) for k, v in tensors.items())


def test_official_checkpoint_outputs_match_the_reference_modules(tmp_path):
    torch.manual_seed(1)
    move = _RefMovementConvEncoder(259, 24, 20).eval()
    text = _RefBiGRUCo(WORD_DIM, 18, 12, pos_size=15).eval()
    motion = _RefBiGRUCo(20, 28, 12).eval()
    path = tmp_path / "finest.tar"
    parts = {"movement_encoder": move, "text_encoder": text, "motion_encoder": motion}
    torch.save({name: module.state_dict() for name, module in parts.items()}, path)
    model = load_official_evaluator(path)
    c = model.config
    assert (c.movement_hidden, c.movement_latent, c.text_hidden, c.motion_hidden) == (24, 20, 18, 28)

    # The official collate sorts captions by length; the wrapper then sorts by motion length.
    words, pos, sent = _text_batch([22, 14, 9, 6, 3])
    motions, m_len = _motion_batch([64, 196, 40, 151, 100])  # zero-padded to 196, as the data loader does
    with torch.no_grad():
        align = torch.from_numpy(np.argsort(m_len.numpy())[::-1].copy())
        ref_motion = motion(move(motions[align][..., :-4]), m_len[align] // 4)
        ref_text = text(words, pos, sent)[align]
        ours_text, ours_motion = model(words, pos, sent, motions, m_len)  # input order
    assert torch.allclose(ours_motion[align], ref_motion, atol=1e-5)
    assert torch.allclose(ours_text[align], ref_text, atol=1e-5)


class _NotAllowed:
    pass


def test_official_checkpoint_refuses_pickled_objects_and_wrong_files(tmp_path):
    path = tmp_path / "evil.tar"
    torch.save({"movement_encoder": {}, "text_encoder": {}, "motion_encoder": {}, "x": _NotAllowed()}, path)
    with pytest.raises(InputError, match="weights-only"):
        load_official_evaluator(path)
    other = tmp_path / "other.tar"
    torch.save({"model": {"w": torch.zeros(1)}}, other)
    with pytest.raises(InputError, match="lacks"):
        load_official_evaluator(other)
    with pytest.raises(InputError):
        load_official_evaluator(tmp_path / "missing.tar")


# --------------------------------------------------------------------------------------------------- training


def _synthetic_pairs(
    n: int, g: torch.Generator, classes: int, table: torch.Tensor, patterns: torch.Tensor, frames: int
):
    """Captions naming one of `classes` actions (word ids < classes; fillers above) and motions whose features
    oscillate along that class's direction."""
    labels = torch.randint(classes, (n,), generator=g)
    sent = torch.randint(3, 9, (n,), generator=g)
    ids = torch.randint(classes, table.shape[0], (n, 22), generator=g)
    where = (torch.rand(n, generator=g) * (sent - 2).float()).long() + 1  # between sos and eos
    ids[torch.arange(n), where] = labels
    words = table[ids]
    pos = torch.nn.functional.one_hot(torch.randint(15, (n, 22), generator=g), 15).float()
    m_len = torch.randint(4, frames // 4 + 1, (n,), generator=g) * 4
    t = torch.arange(frames).float()
    phase = torch.rand(n, 1, generator=g) * 6.28
    wave = torch.sin(0.3 * t[None] + phase)[..., None]  # (n, T, 1)
    motions = patterns[labels][:, None, :] * wave + 0.3 * torch.randn(n, frames, FEATURE_DIM, generator=g)
    motions[torch.arange(frames)[None, :] >= m_len[:, None]] = 0.0
    return words, pos, sent, motions, m_len


def test_contrastive_training_raises_r_precision_well_above_chance():
    g = torch.Generator().manual_seed(0)
    classes, frames = 16, 64
    table = torch.randn(classes + 8, WORD_DIM, generator=g)
    patterns = torch.randn(classes, FEATURE_DIM, generator=g)
    torch.manual_seed(0)
    model = Evaluator(dataclasses.replace(EvaluatorConfig.tiny(word_dim=WORD_DIM), max_motion_len=frames))
    held_out = _synthetic_pairs(128, g, classes, table, patterns, frames)

    def score() -> float:
        model.eval()
        with torch.no_grad():
            t, m = model(*held_out)
        model.train()
        return float(r_precision(t.numpy(), m.numpy(), batch=32, top_k=3)[2])

    before = score()
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-3)
    for _ in range(150):
        text, motion = model(*_synthetic_pairs(32, g, classes, table, patterns, frames))
        shift = 1 + int(torch.randint(31, (1,), generator=g))
        loss, _, _ = contrastive_loss(text, motion, shift, margin=10.0)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    after = score()
    assert before < 0.25 and after > 0.5, (before, after)  # chance: 3/32 ~ 0.09


def test_contrastive_loss_values():
    t = torch.zeros(3, 2)
    m = torch.tensor([[3.0, 4.0], [0.0, 0.0], [0.0, 12.0]])
    loss, pos, neg = contrastive_loss(t, m, shift=1, margin=10.0)
    assert pos.item() == pytest.approx((25 + 0 + 144) / 3, rel=1e-5)
    # negatives: t_i vs m_{i+1}: distances 0, 12, 5 -> (10 - d)^+^2 = 100, 0, 25
    assert neg.item() == pytest.approx((100 + 0 + 25) / 3, rel=1e-5)
    assert loss.item() == pytest.approx(pos.item() + neg.item())
    with pytest.raises(InputError):
        contrastive_loss(t, m, shift=0)


def _write_dataset(root: Path, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    (root / "new_joint_vecs").mkdir(parents=True)
    (root / "texts").mkdir()
    captions = [
        ("a person walks forward", "a/DET person/NOUN walk/VERB forward/ADV"),
        ("a man kicks with his left leg", "a/DET man/NOUN kick/VERB with/ADP his/PRON left/ADJ leg/NOUN"),
        ("someone jumps", "someone/PRON jump/VERB"),
    ]
    ids = [f"{i:06d}" for i in range(10)]
    for i, clip in enumerate(ids):
        features = rng.normal(size=(40 + 12 * i, FEATURE_DIM)).astype(np.float32)
        np.save(root / "new_joint_vecs" / f"{clip}.npy", features)
        text, tokens = captions[i % 3]
        (root / "texts" / f"{clip}.txt").write_text(f"{text}#{tokens}#0.0#0.0\n")
    (root / "train.txt").write_text("\n".join(ids[:6]) + "\n")
    (root / "val.txt").write_text("\n".join(ids[6:]) + "\n")
    np.save(root / "Mean.npy", np.zeros(FEATURE_DIM, dtype=np.float32))
    np.save(root / "Std.npy", np.ones(FEATURE_DIM, dtype=np.float32))
    return root


@pytest.fixture(scope="module")
def minilm_words() -> MiniLMWordVectorizer:
    return MiniLMWordVectorizer()


def test_evaluator_task_step_validate_and_save(tmp_path, minilm_words):
    root = _write_dataset(tmp_path / "data")
    task = EvaluatorTask(root, EvaluatorConfig.tiny(), vectorizer=minilm_words)
    assert len(task.dataset) == 6 and len(task.val_dataset) == 4
    batch = default_collate([task.dataset[i] for i in range(4)])
    loss, logs = task.training_step(task.module.train(), batch, torch.Generator().manual_seed(0))
    assert torch.isfinite(loss) and set(logs) == {"loss_pos", "loss_neg"}
    loss.backward()
    assert all(p.grad is not None for p in task.parameters())
    metrics = task.validate()
    assert list(metrics)[0] == "r_precision_top3"
    assert set(metrics) == {"r_precision_top1", "r_precision_top2", "r_precision_top3", "matching_score"}
    assert all(0.0 <= metrics[f"r_precision_top{k}"] <= 1.0 for k in (1, 2, 3))
    assert metrics["r_precision_top3"] >= metrics["r_precision_top1"]
    assert task.module.training  # validate restores the mode
    # A saved evaluator reloads with identical embeddings (normaliser included).
    save_component(task.module, task.config, tmp_path / "evaluator")
    again = load_component(Evaluator, tmp_path / "evaluator")
    task.module.eval()
    with torch.no_grad():
        a = task.module.embed_motions(batch["features"], batch["length"])
        b = again.eval().embed_motions(batch["features"], batch["length"])
    assert torch.equal(a, b)
    assert np.array_equal(again.normalizer.std, task.dataset.normalizer.std)
    frozen = EvaluatorTask(root, EvaluatorConfig.tiny(), vectorizer=minilm_words, freeze_movement=True)
    trainable = [n for n, p in frozen.module.named_parameters() if p.requires_grad]
    assert trainable and not any(n.startswith("movement_encoder") for n in trainable)
    assert len(list(frozen.parameters())) < len(list(task.parameters()))
    with pytest.raises(InputError):
        EvaluatorTask(root, EvaluatorConfig.tiny(word_dim=300), vectorizer=minilm_words)


# ----------------------------------------------------------------------------------------------- word vectors


def test_minilm_word_vectors_and_caption_encoding(minilm_words):
    v = minilm_words
    assert v.dim == 384
    table, tok = v._table, v._tokenizer
    assert np.array_equal(v.vector("walk"), table[tok.token_to_id("walk")])
    pieces = tok.encode("counterclockwise", add_special_tokens=False).ids
    assert len(pieces) > 1 and np.allclose(v.vector("counterclockwise"), table[pieces].mean(0))
    assert isinstance(tok, Tokenizer)

    long = ["kick/VERB"] * 25
    words, pos, lengths = encode_captions(v, ["a/DET man/NOUN walk/VERB left/ADJ or/CCONJ", long])
    assert words.shape == (2, 22, 384) and pos.shape == (2, 22, 15) and lengths.tolist() == [7, 22]
    other, act, loc = POS_ENUMERATOR["OTHER"], POS_ENUMERATOR["Act_VIP"], POS_ENUMERATOR["Loc_VIP"]
    det, noun = POS_ENUMERATOR["DET"], POS_ENUMERATOR["NOUN"]
    assert pos[0].argmax(-1).tolist()[:7] == [other, det, noun, act, loc, other, other]
    assert np.array_equal(words[0, 0].numpy(), table[tok.token_to_id("[CLS]")])  # sos
    assert np.array_equal(words[0, 6].numpy(), table[tok.token_to_id("[SEP]")])  # eos
    assert np.array_equal(words[0, 7].numpy(), table[tok.token_to_id("[UNK]")])  # padding
    assert np.array_equal(words[1, 21].numpy(), table[tok.token_to_id("[SEP]")])  # cropped to 20 + sos/eos
    assert encode_captions(v, [""]).lengths.tolist() == [2]
    assert v.encode_captions([["walk/VERB"]]).word_embs.shape == (1, 22, 384)


def _write_glove(folder: Path, words_payload: bytes | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    words = ["unk", "sos", "eos", "walk", "left"]
    np.save(folder / "our_vab_data.npy", np.arange(20, dtype=np.float32).reshape(5, 4))
    (folder / "our_vab_words.pkl").write_bytes(words_payload or pickle.dumps(words))
    (folder / "our_vab_idx.pkl").write_bytes(pickle.dumps({w: i for i, w in enumerate(words)}))
    return folder


def test_glove_vectorizer_reads_plain_pickles(tmp_path):
    glove = GloveVectorizer(_write_glove(tmp_path / "glove"))
    assert isinstance(glove, WordVectorizer) and glove.dim == 4 and len(glove) == 5
    vec, pos = glove["walk/VERB"]
    assert np.array_equal(vec, [12, 13, 14, 15]) and pos.argmax() == POS_ENUMERATOR["Act_VIP"]
    vec, pos = glove["zebra/NOUN"]  # unknown: the unk vector, class OTHER
    assert np.array_equal(vec, [0, 1, 2, 3]) and pos.argmax() == POS_ENUMERATOR["OTHER"]
    words, _, lengths = glove.encode_captions(["walk/VERB left/ADV"])
    assert lengths.tolist() == [4] and np.array_equal(words[0, 0].numpy(), [4, 5, 6, 7])


class _Exploit:
    def __reduce__(self):
        return (os.getcwd, ())


def test_restricted_unpickler_refuses_globals(tmp_path):
    assert safe_unpickle(pickle.dumps({"a": [1, "b", 2.5, None, (3,)]})) == {"a": [1, "b", 2.5, None, (3,)]}
    with pytest.raises(InputError, match="refusing"):
        safe_unpickle(pickle.dumps(os.system))
    with pytest.raises(InputError):
        safe_unpickle(pickle.dumps(_Exploit()))
    with pytest.raises(InputError):
        safe_unpickle(pickle.dumps(np.int64(3)))
    with pytest.raises(InputError):
        GloveVectorizer(_write_glove(tmp_path / "evil", pickle.dumps(os.system)))
    with pytest.raises(InputError, match="lacks"):
        GloveVectorizer(tmp_path / "nowhere")


def test_evaluator_task_runs_in_the_training_loop(tmp_path, minilm_words):
    root = _write_dataset(tmp_path / "data")
    task = EvaluatorTask(root, EvaluatorConfig.tiny(), vectorizer=minilm_words)
    config = TrainConfig(steps=2, batch_size=3, warmup_steps=0, log_every=1, eval_every=0, save_every=2)
    metrics = fit(task, config, tmp_path / "out")
    assert list(metrics)[0] == "r_precision_top3"
    assert load_component(Evaluator, tmp_path / "out").config == task.config


def test_evaluator_stage_maps_the_preset_names(tmp_path):
    root = _write_dataset(tmp_path / "data")
    default_words = EvaluatorConfig().word_dim
    expected = {
        "tiny": EvaluatorConfig.tiny(),
        "small": EvaluatorConfig.small(),
        "paper": EvaluatorConfig.paper(word_dim=default_words),
    }
    for name, config in expected.items():
        task = evaluator_stage(root, name)
        assert isinstance(task, EvaluatorTask) and task.config == config
    assert evaluator_stage(root, "paper").config.word_dim == 384  # MiniLM words, the official sizes
    assert EvaluatorConfig.small().text_hidden == 256 and EvaluatorConfig.tiny().coemb_dim == 16
    with pytest.raises(InputError, match="preset"):
        evaluator_stage(root, "huge")
