"""The MaskControl core: zero-initialised control branch, DES gradients, logits optimisation, generation."""

import dataclasses

import numpy as np
import pytest
import torch

from maskcontrol.generation.control import ControlSignal
from maskcontrol.generation.generate import decode_latent
from maskcontrol.generation.logits_optimization import des_embedding, optimize_latent, optimize_logits
from maskcontrol.generation.schedule import LatentOptimization
from maskcontrol.generation.targets import ControlTensors, joint_target_loss
from maskcontrol.models.control_branch import (
    ControlBranch,
    ControlConfig,
    control_input,
    with_velocity_channels,
)
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.features import features_to_joints


def random_control(batch: int, frames: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    targets = torch.randn(batch, frames, 22, 3, generator=g)
    mask = torch.rand(batch, frames, 22, generator=g) < 0.1
    return targets, mask


def test_zero_initialised_branch_reproduces_base_logits_exactly(tiny_pipeline):
    base = tiny_pipeline.transformer
    branch = ControlBranch(ControlConfig(transformer=base.config), base=base).eval()
    ids = torch.randint(0, base.num_codes, (3, 12))
    ids[2, 9:] = -1
    cond = torch.randn(3, base.config.cond_dim)
    lengths = torch.tensor([12, 12, 9])
    targets, mask = random_control(3, 48)
    signal = control_input(targets, mask, torch.zeros_like(targets), branch.config.joints)
    with torch.no_grad():
        plain = base(ids, cond, lengths)
        offsets = branch(base, ids, cond, lengths, signal)
        controlled = base(ids, cond, lengths, layer_offsets=offsets)
    assert torch.equal(plain, controlled)
    # ...and the branch is not dead: its zero linears receive gradients, so training moves it.
    offsets = branch(base, ids, cond, lengths, signal)
    base(ids, cond, lengths, layer_offsets=offsets).logsumexp(-1).sum().backward()
    assert branch.layer_zero[-1].weight.grad.abs().sum() > 0


def test_control_input_has_explicit_mask_channel():
    targets = torch.zeros(1, 8, 22, 3)  # a target exactly at the origin
    mask = torch.zeros(1, 8, 22, dtype=torch.bool)
    mask[0, 3, sk.PELVIS] = True
    current = torch.zeros_like(targets)  # already reached: target and residual channels are all zero
    signal = control_input(targets, mask, current, sk.ALL_JOINTS)
    assert signal.shape == (1, 8, 22 * 7)
    per_joint = signal.reshape(1, 8, 22, 7)
    assert per_joint[0, 3, sk.PELVIS, 6] == 1 and per_joint[..., 6].sum() == 1
    assert not torch.equal(signal, control_input(targets, torch.zeros_like(mask), current, sk.ALL_JOINTS))


def test_des_gradients_reach_logits_and_latent(tiny_pipeline):
    models = tiny_pipeline.models
    lengths = torch.tensor([48, 40])
    logits = torch.randn(2, 12, models.tokenizer.num_codes, requires_grad=True)
    embedding = des_embedding(logits, models.tokenizer.codebook(0), gumbel=True)
    joints = decode_latent(models, embedding, lengths)[1]
    targets, mask = random_control(2, 48)
    control = ControlTensors(targets, mask, torch.ones(2, 48, 22))
    joint_target_loss(joints, control).sum().backward()
    assert logits.grad is not None and logits.grad.abs().sum() > 0
    latent = torch.randn(2, 12, models.tokenizer.config.code_dim, requires_grad=True)
    joint_target_loss(decode_latent(models, latent, lengths)[1], control).sum().backward()
    assert latent.grad.abs().sum() > 0


def test_optimisation_lowers_the_control_error(tiny_pipeline, real_features):
    models = tiny_pipeline.models
    lengths = torch.tensor([48])
    # Reachable targets: a real motion, placed as the decoder places motions (crop-relative world frame).
    targets = features_to_joints(torch.as_tensor(real_features[60:108], dtype=torch.float32))[None]
    mask = random_control(1, 48, seed=3)[1]
    control = ControlTensors(targets, mask, torch.ones(1, 48, 22))

    def decode(latent):
        return decode_latent(models, latent, lengths)[1]

    def loss(joints):
        return joint_target_loss(joints, control)

    logits = torch.zeros(1, 12, models.tokenizer.num_codes)
    codebook = models.tokenizer.codebook(0)
    before = loss(decode(des_embedding(logits, codebook)))
    after_logits = loss(decode(des_embedding(optimize_logits(logits, codebook, decode, loss, 100), codebook)))
    assert after_logits < 0.5 * before
    latent = torch.zeros(1, 12, models.tokenizer.config.code_dim)
    after_latent = loss(decode(optimize_latent(latent, decode, loss, LatentOptimization(150))))
    assert after_latent < 0.1 * loss(decode(latent))


def test_generation_respects_lengths_and_seed(tiny_pipeline):
    out = tiny_pipeline(["a person walks", "a person jumps"], [80, 44], seed=5)
    again = tiny_pipeline(["a person walks", "a person jumps"], [80, 44], seed=5)
    assert out.joints.shape == (2, 80, 22, 3) and out.lengths == [80, 44]
    assert np.array_equal(out.joints, again.joints)
    assert (out.joints[1, 44:] == 0).all() and np.abs(out.joints[1, :44]).sum() > 0
    assert (out.sampled_codes[1, 11:] == -1).all() and (out.sampled_codes[1, :11] >= 0).all()


@pytest.mark.parametrize("use_branch", [True, False])
def test_controlled_generation_reaches_targets(tiny_pipeline, use_branch):
    """Even with random weights, logits optimisation + latent optimisation pull the pelvis onto its path."""
    length = 48
    dense = np.full((length, 22, 3), np.nan)
    dense[:, sk.PELVIS] = np.stack([np.zeros(length), np.full(length, 0.9), np.linspace(0, 1.5, length)], -1)
    signal = ControlSignal.from_dense(dense)
    free = tiny_pipeline(["a person walks"], [length], seed=1, schedule="none", use_control_branch=False)
    guided = tiny_pipeline(
        ["a person walks"],
        [length],
        control=[signal],
        seed=1,
        schedule="paper",
        use_control_branch=use_branch,
    )

    def error(out):
        return np.linalg.norm(out.joints[0, :, sk.PELVIS] - dense[:, sk.PELVIS], axis=-1).mean()

    assert error(guided) < 0.1 and error(guided) < 0.3 * error(free)


def test_velocity_channels_are_the_controlled_targets_and_residuals_velocities():
    """`velocities=True` appends, per joint, the forward differences (m/s) of the masked target and residual
    where the next frame is controlled too, and that mask; the first 7 channels are unchanged."""
    targets, mask = random_control(2, 10, seed=1)
    mask[0, 2:5, sk.PELVIS] = True  # frames 2, 3, 4: two consecutive pairs
    mask[0, 5, sk.PELVIS] = False
    current = torch.randn_like(targets)
    plain = control_input(targets, mask, current, sk.ALL_JOINTS)
    signal = control_input(targets, mask, current, sk.ALL_JOINTS, velocities=True)
    assert signal.shape == (2, 10, 22 * 14)
    per_joint = signal.reshape(2, 10, 22, 14)
    assert torch.equal(per_joint[..., :7].flatten(2), plain)
    pelvis = per_joint[0, :, sk.PELVIS]
    assert pelvis[2, 13] == 1 and pelvis[3, 13] == 1 and pelvis[4, 13] == 0  # frame 5 is not controlled
    expected = (targets[0, 3, sk.PELVIS] - targets[0, 2, sk.PELVIS]) * sk.FPS
    assert torch.allclose(pelvis[2, 7:10], expected)
    residual = targets[0, :, sk.PELVIS] - current[0, :, sk.PELVIS]
    assert torch.allclose(pelvis[3, 10:13], (residual[4] - residual[3]) * sk.FPS)
    assert per_joint[..., 13].sum() == (mask[:, :-1] & mask[:, 1:]).sum()  # nowhere else
    assert (per_joint[:, -1, :, 7:] == 0).all()  # the last frame has no next frame


def test_a_branch_widened_to_velocity_channels_computes_what_it_did(tiny_pipeline):
    """`with_velocity_channels`: the new inputs get zero weights, so the widened branch's encoding (and so its
    logits) equals the original's on the same control, whatever the velocities are; a config round trip
    keeps the flag, and an old config without it reads as no velocity channels."""
    base = tiny_pipeline.transformer
    branch = ControlBranch(ControlConfig(transformer=base.config), base=base).eval()
    with torch.no_grad():  # a trained-looking branch: nothing zero any more
        for parameter in branch.parameters():
            parameter.add_(0.05 * torch.randn_like(parameter))
    widened = with_velocity_channels(branch).eval()
    assert widened.config.velocity_channels and not branch.config.velocity_channels
    targets, mask = random_control(2, 48, seed=2)
    mask[:, 10:30, sk.PELVIS] = True
    current = torch.randn_like(targets)
    with torch.no_grad():
        before = branch.encode(control_input(targets, mask, current, sk.ALL_JOINTS))
        after = widened.encode(control_input(targets, mask, current, sk.ALL_JOINTS, velocities=True))
    assert before.abs().sum() > 0 and torch.allclose(before, after, rtol=1e-4, atol=1e-5)  # summation order
    with pytest.raises(ValueError, match="already"):
        with_velocity_channels(widened)
    data = widened.config.to_dict()
    assert ControlConfig.from_dict(data) == widened.config
    del data["velocity_channels"]
    assert ControlConfig.from_dict(data) == dataclasses.replace(widened.config, velocity_channels=False)
