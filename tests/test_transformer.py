import dataclasses
import math

import pytest
import torch

from maskcontrol.generation import generate as generation
from maskcontrol.generation import unmasking
from maskcontrol.generation.targets import ControlTensors
from maskcontrol.generation.unmasking import (
    SamplingConfig,
    predict_residual_layers,
    top_k_filter,
    unmask_base_layer,
)
from maskcontrol.models.config import preset
from maskcontrol.models.transformer import MaskedTransformer, ResidualTransformer
from maskcontrol.motion import skeleton as sk
from maskcontrol.training.losses import (
    bert_corrupt,
    masked_lm_loss,
    masked_transformer_loss,
    prepare_masked_inputs,
    q_schedule,
    random_mask,
    residual_transformer_loss,
)

K = preset("tiny").transformer.num_codes
COND_DIM = preset("tiny").transformer.cond_dim


def base_model(**overrides) -> MaskedTransformer:
    torch.manual_seed(0)
    return MaskedTransformer(dataclasses.replace(preset("tiny").transformer, **overrides))


def residual_model(**overrides) -> ResidualTransformer:
    torch.manual_seed(0)
    return ResidualTransformer(dataclasses.replace(preset("tiny").residual, **overrides))


def batch(b: int = 3, n: int = 12, q: int = 3, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    codes = torch.randint(0, K, (b, n, q), generator=g)
    cond = torch.randn(b, COND_DIM, generator=g)
    lengths = torch.tensor([n, n - 5, n - 2][:b])
    return codes, cond, lengths


# -------------------------------------------------------------------------------- training helpers


def test_random_mask_uses_each_samples_length():
    lengths = torch.tensor([10, 3, 49, 1])
    g = torch.Generator().manual_seed(0)
    fractions = []
    for _ in range(200):
        mask = random_mask(lengths, 49, generator=g)
        counts = mask.sum(1)
        assert (counts >= 1).all() and (counts <= lengths).all()
        assert not (mask & (torch.arange(49)[None] >= lengths[:, None])).any()  # never on pads
        fractions.append(counts[2].item() / 49)
    # E[cos(pi t / 2)] for t ~ U(0, 1) is 2 / pi.
    assert abs(sum(fractions) / len(fractions) - 2 / math.pi) < 0.08


def test_bert_corruption_proportions():
    g = torch.Generator().manual_seed(0)
    ids = torch.randint(0, K, (200, 49), generator=g)
    is_masked = torch.rand(200, 49, generator=g) < 0.5
    out = bert_corrupt(ids, is_masked, num_codes=K, mask_id=K, generator=g)
    assert torch.equal(out[~is_masked], ids[~is_masked])
    masked = out[is_masked]
    as_mask = (masked == K).float().mean().item()
    kept = (masked == ids[is_masked]).float().mean().item()
    assert abs(as_mask - 0.9 * 0.88) < 0.03
    assert abs(kept - (0.9 * 0.12 + 0.1 / K)) < 0.03
    assert int(masked.max()) <= K


def test_masking_really_changes_the_model_input():
    # The muse-maskgit bug: the masked copy of the ids never reached the network.
    model = base_model()
    codes, cond, lengths = batch()
    ids = codes[..., 0]
    seen = []
    model.register_forward_pre_hook(lambda m, args: seen.append(args[0].clone()))
    masked_transformer_loss(model, ids, cond, lengths, generator=torch.Generator().manual_seed(1))
    expected = prepare_masked_inputs(model, ids, lengths, generator=torch.Generator().manual_seed(1))
    fed = seen[0]
    assert torch.equal(fed, expected.input_ids)
    assert (fed == model.mask_id).any(1).all()  # every sample has MASK tokens
    assert (fed[~expected.is_masked & expected.valid] == ids[~expected.is_masked & expected.valid]).all()
    assert (fed[~expected.valid] == model.pad_id).all()
    model.eval()
    assert not torch.allclose(model.embed(fed, cond), model.embed(expected.targets, cond))


def test_masked_lm_loss_selects_positions():
    logits = torch.zeros(1, 4, K)
    logits[0, :, 0] = 20.0  # predicts code 0 everywhere
    targets = torch.tensor([[0, 1, 0, 1]])
    is_masked = torch.tensor([[True, False, True, False]])
    valid = torch.tensor([[True, True, True, False]])
    masked = masked_lm_loss(logits, targets, is_masked=is_masked, valid=valid, loss_on="masked")
    everything = masked_lm_loss(logits, targets, is_masked=is_masked, valid=valid, loss_on="all")
    assert masked.accuracy.item() == 1.0 and masked.loss.item() < 1e-3
    assert everything.accuracy.item() == pytest.approx(2 / 3) and everything.loss.item() > 1.0
    with pytest.raises(ValueError, match="loss_on"):
        masked_lm_loss(logits, targets, is_masked=is_masked, valid=valid, loss_on="some")


def test_q_schedule_range():
    q = q_schedule(4000, 6, device=torch.device("cpu"), generator=torch.Generator().manual_seed(0))
    assert int(q.min()) == 1 and int(q.max()) == 5
    counts = torch.bincount(q, minlength=6)[1:]
    assert counts[0] > counts[-1]  # biased toward low layers


# -------------------------------------------------------------------------------- model invariants


def test_shapes_and_batch_first_logits():
    model = base_model()
    codes, cond, lengths = batch()
    assert model(codes[..., 0], cond, lengths).shape == (3, 12, K)
    res = residual_model()
    assert res(codes, cond, lengths, q=torch.tensor([1, 2, 1])).shape == (3, 12, K)
    with pytest.raises(ValueError, match="cond"):
        model(codes[..., 0], cond[:, :5], lengths)
    with pytest.raises(ValueError, match="q must be"):
        res(codes, cond, lengths, q=torch.tensor([0, 1, 1]))


def test_padding_is_ignored():
    model = base_model().eval()
    res = residual_model().eval()
    codes, cond, lengths = batch()
    other = codes.clone()
    pads = torch.arange(12)[None] >= lengths[:, None]
    other[pads] = (other[pads] + 7) % K  # different real codes at pad positions
    real = ~pads
    with torch.no_grad():
        a = model(codes[..., 0], cond, lengths)
        b = model(other[..., 0], cond, lengths)
        torch.testing.assert_close(a[real], b[real], rtol=0, atol=1e-6)
        q = torch.tensor([2, 1, 2])
        torch.testing.assert_close(
            res(codes, cond, lengths, q=q)[real], res(other, cond, lengths, q=q)[real], rtol=0, atol=1e-6
        )
        # Without lengths, padding comes from the ids: -1 (or PAD) at pads gives the same logits.
        ids = codes[..., 0].masked_fill(pads, -1)
        torch.testing.assert_close(model(ids, cond)[real], a[real], rtol=0, atol=1e-6)


def test_residual_reads_only_layers_below_q():
    res = residual_model().eval()
    codes, cond, lengths = batch()
    q = torch.tensor([1, 1, 1])
    changed = codes.clone()
    changed[..., 1:] = (changed[..., 1:] + 3) % K
    with torch.no_grad():
        same = res(codes, cond, lengths, q=q), res(changed, cond, lengths, q=q)
        torch.testing.assert_close(*same, rtol=0, atol=0)
        assert not torch.allclose(res(codes, cond, lengths, q=q + 1), res(changed, cond, lengths, q=q + 1))


def test_residual_weight_sharing():
    res = residual_model(share_weight=True)
    q = res.num_quantizers
    # The classifier of layer j is the input embedding of layer j, for j = 1..Q-2.
    assert torch.equal(res.output_weights()[: q - 2], res.input_embeddings()[1:])
    unshared = residual_model(share_weight=False)
    assert not torch.equal(unshared.output_weights()[: q - 2], unshared.input_embeddings()[1:])
    codes, cond, lengths = batch()
    assert unshared(codes, cond, lengths, q=torch.tensor([1, 2, 2])).shape == (3, 12, K)


def test_cond_drop_and_force_uncond():
    model = base_model(cond_drop_prob=0.5)
    cond = torch.randn(400, COND_DIM)
    null = model.cond_proj.bias
    model.train()
    torch.manual_seed(0)
    tokens = model.condition(cond)[:, 0]
    dropped = torch.isclose(tokens, null.expand_as(tokens)).all(-1)
    assert 0.4 < dropped.float().mean().item() < 0.6
    model.eval()
    assert not torch.isclose(model.condition(cond)[:, 0], null.expand_as(tokens)).all(-1).any()
    forced = model.condition(cond, force_uncond=True)
    assert torch.equal(forced, model.condition(torch.zeros_like(cond)))
    torch.testing.assert_close(forced[:, 0], null.expand_as(tokens))
    codes, c, lengths = batch()
    ids = codes[..., 0]
    assert not torch.allclose(model(ids, c, lengths), model(ids, c, lengths, force_uncond=True))


def test_offsets_hook_into_every_layer():
    model = base_model().eval()
    codes, cond, lengths = batch()
    ids = codes[..., 0]
    d = model.config.latent_dim
    zeros = [torch.zeros(3, 13, d) for _ in model.layers]
    with torch.no_grad():
        plain = model(ids, cond, lengths)
        torch.testing.assert_close(model(ids, cond, lengths, layer_offsets=zeros), plain, rtol=0, atol=0)
        # The split API composes to forward.
        x = model.embed(ids, cond)
        torch.testing.assert_close(model.head(model.run_layers(x, model.padding_mask(ids, lengths))), plain)
        offsets = [None] * (len(model.layers) - 1) + [torch.randn(3, 13, d)]
        manual = x
        for layer in model.layers:
            manual = layer(manual, src_key_padding_mask=model.padding_mask(ids, lengths))
        manual = manual + offsets[-1]
        torch.testing.assert_close(model(ids, cond, lengths, layer_offsets=offsets), model.head(manual))
        assert not torch.allclose(model(ids, cond, lengths, layer_offsets=offsets), plain)


def test_masked_transformer_overfits_one_batch():
    model = base_model(dropout=0.0, cond_drop_prob=0.0)
    codes, cond, lengths = batch(b=4, n=12, seed=3)
    lengths = torch.tensor([12, 7, 10, 12])
    ids = codes[..., 0]
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(150):
        out = masked_transformer_loss(model, ids, cond, lengths, loss_on="all", generator=g)
        opt.zero_grad()
        out.loss.backward()
        opt.step()
        losses.append(out.loss.item())
    assert losses[0] > 3.0  # ln(32) = 3.47 at initialisation
    assert sum(losses[-10:]) / 10 < 0.3, losses[-10:]  # 0.02..0.05 over seeds


def test_residual_transformer_learns():
    res = residual_model(dropout=0.0, cond_drop_prob=0.0)
    codes, cond, lengths = batch(b=3, n=12, seed=4)
    opt = torch.optim.AdamW(res.parameters(), lr=1e-2)
    g = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(100):
        out = residual_transformer_loss(res, codes, cond, lengths, generator=g)
        opt.zero_grad()
        out.loss.backward()
        opt.step()
        losses.append(out.loss.item())
    assert losses[0] > 3.0
    assert sum(losses[-10:]) / 10 < 1.0, losses[-10:]  # 0.05..0.3 over seeds


# -------------------------------------------------------------------------------- sampling


def test_top_k_filter():
    logits = torch.arange(10.0).repeat(2, 1, 1)  # (2, 1, 10)
    kept = top_k_filter(logits, 0.75)  # ceil(0.25 * 10) = 3 codes
    assert torch.isfinite(kept).sum().item() == 2 * 3
    assert torch.isfinite(kept[..., -3:]).all()
    # MoMask's count for K = 512 and ratio 0.9: ceil((1 - 0.9) * 512) = 52.
    assert torch.isfinite(top_k_filter(torch.randn(1, 1, 512), 0.9)).sum().item() == 52
    assert torch.equal(top_k_filter(logits, 0.0), logits)


def test_generate_base_ids_lengths_and_reproducibility():
    model = base_model()
    _, cond, _ = batch()
    lengths = torch.tensor([10, 4, 7])
    five = SamplingConfig(steps=5)
    ids = unmask_base_layer(model, cond, lengths, five, generator=torch.Generator().manual_seed(0))
    assert ids.shape == (3, 10) and ids.dtype == torch.long
    valid = torch.arange(10)[None] < lengths[:, None]
    assert (ids[valid] >= 0).all() and (ids[valid] < K).all()
    assert (ids[~valid] == -1).all()
    again = unmask_base_layer(model, cond, lengths, five, generator=torch.Generator().manual_seed(0))
    assert torch.equal(ids, again)
    other = unmask_base_layer(model, cond, lengths, five, generator=torch.Generator().manual_seed(1))
    assert not torch.equal(ids, other)
    one_step = unmask_base_layer(
        model,
        cond,
        [10, 4, 7],
        SamplingConfig(steps=1, cond_scale=1.0),
        generator=torch.Generator().manual_seed(0),
    )
    assert (one_step[valid] >= 0).all() and (one_step[~valid] == -1).all()
    assert model.training  # the sampler restores the mode it found
    with pytest.raises(ValueError, match="lengths_tokens"):
        unmask_base_layer(model, cond, [10, 0, 7])


def test_generate_base_unmasking_schedule_and_hook():
    from maskcontrol.models.control_branch import ControlBranch, ControlConfig, ControlledTransformer

    base = base_model()
    # A zero-initialised branch leaves the logits as they are, whatever control encoding it is given.
    model = ControlledTransformer(base, ControlBranch(ControlConfig(transformer=base.config), base=base))
    _, cond, _ = batch()
    lengths = torch.tensor([12, 6, 9])
    steps = 6
    record = []

    def hook(step, logits, is_masked, control):
        record.append((step, is_masked.clone(), float(control[0, 0, 0])))
        forced = torch.full_like(logits, -10.0)
        forced[..., 5] = 10.0
        return forced, torch.full_like(control, step + 1.0)

    first = torch.zeros(3, 12, base.config.latent_dim)
    ids = unmask_base_layer(model, cond, lengths, SamplingConfig(steps=steps), control=first, step_hook=hook)
    assert [r[0] for r in record] == list(range(steps))
    # The hook's second return value is what the next step sees: state is passed on, not hidden in a model.
    assert [r[2] for r in record] == [float(k) for k in range(steps)]
    valid = torch.arange(12)[None] < lengths[:, None]
    assert (ids[valid] == 5).all()  # the hook's logits are the ones sampled from
    for k, (_, is_masked, _) in enumerate(record):
        t = torch.tensor(k / (steps - 1))
        expected = (torch.cos(t * math.pi / 2) * lengths).round().clamp(min=1)
        assert torch.equal(is_masked.sum(1).float(), expected)
        assert not (is_masked & ~valid).any()
        if k > 0:  # only tokens masked at the previous step can be masked again
            assert not (is_masked & ~record[k - 1][1]).any()


def test_generate_residual():
    res = residual_model()
    _, cond, _ = batch()
    lengths = torch.tensor([10, 4, 7])
    base = torch.randint(0, K, (3, 10))
    codes = predict_residual_layers(res, base, cond, lengths, generator=torch.Generator().manual_seed(0))
    q = res.num_quantizers
    valid = torch.arange(10)[None] < lengths[:, None]
    assert codes.shape == (3, 10, q)
    assert torch.equal(codes[..., 0][valid], base[valid])
    assert (codes[valid] >= 0).all() and (codes[valid] < K).all()
    assert (codes[~valid] == -1).all()
    again = predict_residual_layers(res, base, cond, lengths, generator=torch.Generator().manual_seed(0))
    assert torch.equal(codes, again)


def test_generation_restores_every_submodules_mode():
    """A wrapper in training mode around a base in eval mode: generation must not leave the base training."""
    from maskcontrol.models.control_branch import ControlBranch, ControlConfig, ControlledTransformer

    base = base_model().eval()
    branch = ControlBranch(ControlConfig(transformer=base.config), base=base).eval()
    wrapper = ControlledTransformer(base, branch)  # nn.Module starts in training mode
    assert wrapper.training and not base.training
    control = torch.zeros(2, 4, base.config.latent_dim)  # the encoding of an empty control signal
    unmask_base_layer(
        wrapper,
        torch.randn(2, COND_DIM),
        [4, 3],
        SamplingConfig(steps=2),
        control=control,
        generator=torch.Generator().manual_seed(0),
    )
    assert wrapper.training and not any(m.training for m in [*base.modules(), *branch.modules()])


def test_a_network_that_copies_its_input_gets_no_credit():
    """The training loss feeds corrupted ids and scores the true ones: a network that echoes its input (the
    bug of feeding unmasked ids, which lets a model learn to copy) scores badly, one that knows the ids
    scores ~0."""
    model = base_model()
    codes, cond, _ = batch(b=4, n=12, seed=5)
    lengths = torch.tensor([12, 7, 10, 12])
    ids = codes[..., 0]
    seen = []

    def echo(input_ids, cond, lengths):
        seen.append(input_ids)
        return 50.0 * torch.nn.functional.one_hot(input_ids.clamp(max=K - 1), K).float()

    def oracle(input_ids, cond, lengths):
        return 50.0 * torch.nn.functional.one_hot(ids, K).float()

    g = torch.Generator().manual_seed(0)
    echoed = masked_transformer_loss(model, ids, cond, lengths, generator=g, network=echo)
    known = masked_transformer_loss(
        model, ids, cond, lengths, generator=torch.Generator().manual_seed(0), network=oracle
    )
    assert known.loss < 1e-6 and known.accuracy == 1.0
    assert echoed.loss > 5.0 and echoed.accuracy < 0.5
    valid = torch.arange(12)[None] < lengths[:, None]
    corrupted = (seen[0] != ids) & valid
    assert corrupted.any() and (seen[0][corrupted & (seen[0] >= K)] == model.mask_id).all()
    assert (seen[0][~valid] == model.pad_id).all()


def test_residual_loss_reads_only_the_layers_below_the_predicted_one():
    res = residual_model().eval()
    codes, cond, lengths = batch(b=3, n=12, seed=6)
    calls = []

    def spy(codes_in, cond, lengths, *, q):
        calls.append((codes_in.clone(), q.clone()))
        return res(codes_in, cond, lengths, q=q)

    residual_transformer_loss(
        res, codes, cond, lengths, generator=torch.Generator().manual_seed(0), network=spy
    )
    ((seen, q),) = calls
    assert ((q >= 1) & (q < res.num_quantizers)).all()
    changed = codes.clone()
    for b in range(3):
        changed[b, :, q[b] :] = (changed[b, :, q[b] :] + 1) % K  # the target layer and above
    with torch.no_grad():
        torch.testing.assert_close(res(changed, cond, lengths, q=q), res(codes, cond, lengths, q=q))


def test_joint_control_samples_the_base_layer_at_the_control_guidance_scale(tiny_pipeline, monkeypatch):
    """Text-to-motion guides the base layer at `cond_scale`, joint control at `control_cond_scale` (the text's
    pull would override the control branch's); the residual layers keep their own scale either way."""
    scales = []
    guidance = unmasking.classifier_free_guidance
    monkeypatch.setattr(
        unmasking,
        "classifier_free_guidance",
        lambda model, ids, cond, lengths, scale, **kw: (
            scales.append(scale) or guidance(model, ids, cond, lengths, scale, **kw)
        ),
    )
    sampling = SamplingConfig(steps=2, cond_scale=4.0, control_cond_scale=1.5, residual_cond_scale=5.0)
    cond = torch.zeros(1, tiny_pipeline.transformer.config.cond_dim)
    lengths = torch.tensor([16])
    generation.generate_motion(tiny_pipeline.models, cond, lengths, sampling=sampling, schedule="none")
    text_only = list(scales)
    scales.clear()
    mask = torch.zeros(1, 16, 22, dtype=torch.bool)
    mask[0, 5, sk.PELVIS] = True
    control = ControlTensors(torch.zeros(1, 16, 22, 3), mask, mask.float())
    generation.generate_motion(
        tiny_pipeline.models, cond, lengths, control=control, sampling=sampling, schedule="none"
    )
    base_steps = sampling.steps
    assert text_only[:base_steps] == [4.0, 4.0] and scales[:base_steps] == [1.5, 1.5]
    assert set(text_only[base_steps:]) == set(scales[base_steps:]) == {5.0}  # the residual layers
    assert sampling.under_joint_control() == dataclasses.replace(sampling, cond_scale=1.5)
