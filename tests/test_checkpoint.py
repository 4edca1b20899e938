import dataclasses
import json
import os
import random

import numpy as np
import pytest
import safetensors.torch
import torch

from maskcontrol.errors import InputError
from maskcontrol.generation.unmasking import SamplingConfig, predict_residual_layers, unmask_base_layer
from maskcontrol.models import checkpoint
from maskcontrol.models.checkpoint import (
    load_component,
    load_training_state,
    save_component,
    save_training_state,
)
from maskcontrol.models.config import ModelConfig, preset
from maskcontrol.models.tokenizer import MotionTokenizer
from maskcontrol.models.transformer import MaskedTransformer, ResidualTransformer

CFG = preset("tiny")


def trained_tokenizer() -> MotionTokenizer:
    torch.manual_seed(0)
    tok = MotionTokenizer(CFG.tokenizer)
    tok(torch.randn(2, 16, 263))  # fills the EMA buffers
    return tok


def assert_same_state(a: torch.nn.Module, b: torch.nn.Module) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert sa[k].dtype == sb[k].dtype and torch.equal(sa[k], sb[k]), k


def folder_bytes(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_config_json_round_trip():
    for name in ("tiny", "small", "paper"):
        c = preset(name)
        assert ModelConfig.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    with pytest.raises(ValueError, match="no field"):
        type(CFG.tokenizer).from_dict({**CFG.tokenizer.to_dict(), "colour": 1})
    with pytest.raises(ValueError, match="unknown preset"):
        preset("huge")
    with pytest.raises(ValueError, match="num_codes"):
        ModelConfig(CFG.tokenizer, dataclasses.replace(CFG.transformer, num_codes=64), CFG.residual)
    with pytest.raises(ValueError, match="divisible by num_heads"):
        dataclasses.replace(CFG.transformer, num_heads=5)
    with pytest.raises(ValueError, match="probability"):
        dataclasses.replace(CFG.tokenizer, quantize_dropout_prob=1.5)


def test_tokenizer_save_load_identical(tmp_path):
    tok = trained_tokenizer()
    save_component(tok, tok.config, tmp_path / "tok")
    assert sorted(p.name for p in (tmp_path / "tok").iterdir()) == ["config.json", "model.safetensors"]
    loaded = load_component(MotionTokenizer, tmp_path / "tok")
    assert loaded.config == tok.config
    assert_same_state(tok, loaded)
    assert bool(loaded.quantizer.layers[0].initialized)
    x = torch.randn(2, 16, 263)
    outs = []
    for model in (tok, loaded):
        torch.manual_seed(7)
        outs.append(model(x))  # training mode: Gumbel assignment, quantizer dropout, EMA update
    assert torch.equal(outs[0].reconstruction, outs[1].reconstruction)
    assert torch.equal(outs[0].codes, outs[1].codes)
    assert_same_state(tok, loaded)  # the EMA updates agree too


def test_transformers_save_load_identical_generation(tmp_path):
    torch.manual_seed(0)
    base = MaskedTransformer(CFG.transformer)
    res = ResidualTransformer(CFG.residual)
    save_component(base, base.config, tmp_path / "base")
    save_component(res, res.config, tmp_path / "res")
    base2 = load_component(MaskedTransformer, tmp_path / "base")
    res2 = load_component(ResidualTransformer, tmp_path / "res")
    assert_same_state(base, base2)
    assert_same_state(res, res2)
    cond = torch.randn(2, CFG.transformer.cond_dim)
    lengths = [10, 6]
    runs = []
    for b, r in ((base, res), (base2, res2)):
        g = torch.Generator().manual_seed(3)
        ids = unmask_base_layer(b, cond, lengths, SamplingConfig(steps=3), generator=g)
        runs.append(predict_residual_layers(r, ids, cond, lengths, generator=g))
    assert torch.equal(runs[0], runs[1])


def test_failed_save_leaves_previous_checkpoint(tmp_path, monkeypatch):
    tok = trained_tokenizer()
    folder = tmp_path / "tok"
    save_component(tok, tok.config, folder)
    before = folder_bytes(folder)

    def broken_writer(tensors, filename, metadata=None):
        with open(filename, "wb") as f:
            f.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(safetensors.torch, "save_file", broken_writer)
    with torch.no_grad():
        tok.decoder.net[0].weight.add_(1.0)
    with pytest.raises(OSError, match="disk full"):
        save_component(tok, tok.config, folder)
    assert folder_bytes(folder) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tok"]  # no temporary leftovers
    monkeypatch.undo()
    save_component(tok, tok.config, folder)  # a later save replaces it
    assert_same_state(load_component(MotionTokenizer, folder), tok)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tok"]


def test_bad_component_folders_raise_input_error(tmp_path):
    tok = trained_tokenizer()
    folder = tmp_path / "tok"
    with pytest.raises(InputError, match="config.json not found"):
        load_component(MotionTokenizer, folder)
    save_component(tok, tok.config, folder)
    with pytest.raises(InputError, match="holds a MotionTokenizer, not a MaskedTransformer"):
        load_component(MaskedTransformer, folder)
    weights = folder / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])  # truncated
    with pytest.raises(InputError, match="model.safetensors") as info:
        load_component(MotionTokenizer, folder)
    assert "\n" not in str(info.value)
    weights.write_bytes(b"\x00garbage" * 50)
    with pytest.raises(InputError, match="model.safetensors"):
        load_component(MotionTokenizer, folder)
    (folder / "config.json").write_text("{not json")
    with pytest.raises(InputError, match="config.json"):
        load_component(MotionTokenizer, folder)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="other files"):
        save_component(tok, tok.config, tmp_path / "busy")


def test_mismatched_weights_raise_input_error(tmp_path):
    tok = trained_tokenizer()
    save_component(tok, tok.config, tmp_path / "tok")
    meta = json.loads((tmp_path / "tok" / "config.json").read_text())
    meta["config"]["width"] = 48
    (tmp_path / "tok" / "config.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="does not match"):
        load_component(MotionTokenizer, tmp_path / "tok")


def make_optimizer():
    model = torch.nn.Linear(4, 3)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    warmup = torch.optim.lr_scheduler.LambdaLR(opt, lambda it: min(1.0, (it + 1) / 10))
    decay = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=[5, 8], gamma=0.1)
    sched = torch.optim.lr_scheduler.SequentialLR(opt, [warmup, decay], milestones=[3])
    return model, opt, sched


def test_training_state_round_trip(tmp_path):
    model, opt, sched = make_optimizer()
    for _ in range(4):
        model(torch.randn(2, 4)).sum().backward()
        opt.step()
        sched.step()
    generator = torch.Generator().manual_seed(5)
    path = save_training_state(
        tmp_path / "state.pt",
        optimizer=opt,
        scheduler=sched,
        step=4,
        extra={"data_rng": generator.get_state(), "epoch": 1},
    )
    torch.load(path, weights_only=True)  # only tensors and primitive containers inside
    expected = (torch.rand(3), np.random.rand(3), random.random())

    model2, opt2, sched2 = make_optimizer()
    state = load_training_state(path, optimizer=opt2, scheduler=sched2)
    assert state.step == 4 and state.extra["epoch"] == 1
    assert torch.equal(state.extra["data_rng"], generator.get_state())
    assert torch.equal(torch.rand(3), expected[0])
    assert np.array_equal(np.random.rand(3), expected[1])
    assert random.random() == expected[2]
    assert sched2.state_dict()["last_epoch"] == sched.state_dict()["last_epoch"]
    assert opt2.param_groups[0]["lr"] == opt.param_groups[0]["lr"]
    for a, b in zip(opt.state.values(), opt2.state.values(), strict=True):
        assert torch.equal(a["exp_avg"], b["exp_avg"]) and torch.equal(a["exp_avg_sq"], b["exp_avg_sq"])


def test_training_state_atomic_and_errors(tmp_path, monkeypatch):
    _, opt, sched = make_optimizer()
    path = save_training_state(tmp_path / "state.pt", optimizer=opt, scheduler=sched, step=1)
    before = path.read_bytes()

    def broken_save(obj, f):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(checkpoint.torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        save_training_state(path, optimizer=opt, scheduler=sched, step=2)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.pt"]
    assert load_training_state(path, restore_rng=False).step == 1

    path.write_bytes(before[: len(before) // 2])
    with pytest.raises(InputError, match="state.pt"):
        load_training_state(path)
    with pytest.raises(InputError, match="not found"):
        load_training_state(tmp_path / "missing.pt")


def test_init_weights_from_fp16_component(tmp_path):
    tok = trained_tokenizer()
    save_component(tok, tok.config, tmp_path / "tok", dtype=torch.float16)
    torch.manual_seed(1)
    fresh = MotionTokenizer(CFG.tokenizer)
    checkpoint.init_weights_from(fresh, fresh.config, tmp_path / "tok")
    for name, value in tok.state_dict().items():
        got = fresh.state_dict()[name]
        assert got.dtype == value.dtype, name
        if value.is_floating_point():  # fp16 storage: equal to half precision
            assert torch.allclose(got, value.half().to(value.dtype)), name
        else:
            assert torch.equal(got, value), name
    other = dataclasses.replace(CFG.tokenizer, num_codes=CFG.tokenizer.num_codes * 2)
    with pytest.raises(InputError, match="differs in num_codes"):
        checkpoint.init_weights_from(MotionTokenizer(other), other, tmp_path / "tok")


def test_saved_files_get_normal_permissions(tmp_path):
    """Staging folders and safetensors' own files are private (0700/0600); what lands must read like any
    other file the user writes (0666/0777 less the umask), e.g. so a bundled model is readable by others."""
    old = os.umask(0o022)
    try:
        tok = trained_tokenizer()
        folder = save_component(tok, tok.config, tmp_path / "tok")
        save_component(tok, tok.config, folder)  # replacing an existing folder too
        _, opt, sched = make_optimizer()
        state = save_training_state(tmp_path / "state.pt", optimizer=opt, scheduler=sched, step=1)
    finally:
        os.umask(old)
    assert folder.stat().st_mode & 0o777 == 0o755
    assert {p.name: p.stat().st_mode & 0o777 for p in folder.iterdir()} == {
        "config.json": 0o644,
        "model.safetensors": 0o644,
    }
    assert state.stat().st_mode & 0o777 == 0o644
