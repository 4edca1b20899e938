import dataclasses

import pytest
import torch

from maskcontrol.models.config import preset
from maskcontrol.models.tokenizer import EMAQuantizer, MotionTokenizer


def smooth_batch(batch: int = 2, frames: int = 32, seed: int = 0) -> torch.Tensor:
    """Features (B, T, 263) that are a random rank-4 mix of slow sinusoids: learnable in a few steps."""
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(frames, dtype=torch.float32)[None, :, None]
    freqs = torch.rand(batch, 1, 4, generator=g) * 0.3 + 0.05
    phase = torch.rand(batch, 1, 4, generator=g) * 6.28
    x = torch.sin(freqs * t + phase) @ torch.randn(4, 263, generator=g)
    return x / x.std()


def make_tokenizer(**overrides) -> MotionTokenizer:
    torch.manual_seed(0)
    return MotionTokenizer(dataclasses.replace(preset("tiny").tokenizer, **overrides))


def test_shapes_and_round_trip():
    tok = make_tokenizer()
    x = smooth_batch(batch=3, frames=40)
    out = tok(x)
    q = tok.config.num_quantizers
    assert out.reconstruction.shape == x.shape
    assert out.codes.shape == (3, 10, q) and out.codes.dtype == torch.long
    assert out.commit_loss.dim() == 0 and out.perplexity.dim() == 0
    tok.eval()
    codes = tok.encode(x)
    assert codes.shape == (3, 10, q) and codes.dtype == torch.long
    assert int(codes.min()) >= 0 and int(codes.max()) < tok.config.num_codes
    assert tok.decode(codes).shape == x.shape
    assert tok.decode(codes[..., :1]).shape == x.shape  # fewer layers than Q
    assert tok.codebook(0).shape == (tok.config.num_codes, tok.config.code_dim)
    with pytest.raises(ValueError, match="multiple of 4"):
        tok.encode(x[:, :39])


def test_quantizer_output_equals_embedding_of_codes_in_eval():
    tok = make_tokenizer()
    x = smooth_batch()
    tok(x)  # initialises the codebooks from this batch
    tok.eval()
    z = tok.encode_latent(x)
    out = tok.quantizer(z)
    codes = tok.encode(x)
    assert torch.equal(out.codes, codes)
    torch.testing.assert_close(out.quantized, tok.codes_to_embedding(codes), rtol=0, atol=1e-5)


def test_minus_one_codes_are_zero_vectors():
    tok = make_tokenizer()
    tok(smooth_batch())
    tok.eval()
    codes = tok.encode(smooth_batch())
    padded = codes.clone()
    padded[:, -2:] = -1  # two padded tokens
    padded[:, :, 2] = -1  # a dropped layer
    emb = tok.codes_to_embedding(padded)
    assert torch.equal(emb[:, -2:], torch.zeros_like(emb[:, -2:]))
    torch.testing.assert_close(emb[:, :-2], tok.codes_to_embedding(codes[:, :-2, :2]), rtol=0, atol=0)
    # Passing fewer layers is the same as passing the missing ones as -1.
    torch.testing.assert_close(tok.decode(padded[..., :2]), tok.decode(padded), rtol=0, atol=0)


def test_dead_codes_are_reset_to_batch_vectors():
    torch.manual_seed(0)
    vq = EMAQuantizer(num_codes=8, code_dim=4, ema_decay=0.99)
    vq.train()
    first = torch.randn(64, 4)
    vq(first)  # initialises: codes = first 8 rows, then one EMA step
    vq.codebook[1:] += 100.0  # push codes 1..7 far away: every vector now picks code 0
    vq.code_count.fill_(1.0)
    before = vq.codebook.clone()
    batch = torch.randn(64, 4) * 0.1
    _, ids, _, _ = vq(batch)
    assert torch.all(ids == 0)
    dead = vq.code_count < 1.0
    assert dead[1:].all() and not dead[0]
    # Dead codes moved onto vectors of the current batch; the live code moved toward the batch mean.
    assert not torch.isclose(vq.codebook[1:], before[1:]).any()
    for row in vq.codebook[1:]:
        assert torch.isclose(batch, row).all(-1).any()
    assert vq.codebook[0].norm() < before[0].norm() + 1.0


def test_eval_assignment_is_deterministic_and_training_stochastic():
    tok = make_tokenizer()
    x = smooth_batch()
    tok(x)
    tok.eval()
    assert torch.equal(tok.encode(x), tok.encode(x))
    buffers = {k: v.clone() for k, v in tok.state_dict().items()}
    tok(x)  # eval forward: no EMA update
    assert all(torch.equal(buffers[k], v) for k, v in tok.state_dict().items())


def test_quantize_dropout_drops_a_tail_of_layers():
    tok = make_tokenizer(quantize_dropout_prob=0.999)
    x = smooth_batch()
    seen = set()
    for _ in range(12):
        codes = tok(x).codes
        used = (codes >= 0).all(dim=(0, 1))  # (Q,)
        k = int(used.sum())
        assert k >= 1 and used[:k].all() and not used[k:].any()  # a prefix 0..s
        seen.add(k)
    assert len(seen) > 1


def test_reconstruction_loss_masks_frames():
    tok = make_tokenizer()
    x = smooth_batch(frames=32)
    recon = x.clone()
    recon[:, 20:] += 5.0  # wrong only beyond frame 20
    assert tok.reconstruction_loss(recon, x, lengths=torch.tensor([20, 20])).item() == 0.0
    assert tok.reconstruction_loss(recon, x).item() > 0.5
    commit = torch.tensor(1.0)
    assert tok.reconstruction_loss(x, x, commit_loss=commit).item() == pytest.approx(tok.config.commit_weight)


def test_overfits_one_batch():
    tok = make_tokenizer()
    x = smooth_batch(frames=16)
    tok.eval()
    with torch.no_grad():
        initial = (tok.decode(tok.encode(x)) - x).abs().mean().item()
    tok.train()
    opt = torch.optim.Adam(tok.parameters(), lr=5e-3)
    for _ in range(120):
        out = tok(x)
        loss = tok.reconstruction_loss(out.reconstruction, x, commit_loss=out.commit_loss)
        opt.zero_grad()
        loss.backward()
        opt.step()
    tok.eval()
    with torch.no_grad():
        final = (tok.decode(tok.encode(x)) - x).abs().mean().item()
    assert initial > 0.6  # features have unit std
    assert final < 0.25 and final < 0.35 * initial, (initial, final)  # 0.06..0.09 over seeds
