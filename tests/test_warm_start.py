"""The fast schedule's conditioning pieces: differenced residuals and the feature-space warm start."""

import numpy as np
import torch

from maskcontrol.generation.schedule import SCHEDULES
from maskcontrol.generation.targets import ControlTensors, differenced_target_loss, joint_target_loss
from maskcontrol.generation.warm_start import EDITABLE_CHANNELS, solve_edit, warm_start_latent
from maskcontrol.motion import feature_layout as layout
from maskcontrol.motion import features as F
from maskcontrol.motion import skeleton as sk


def _control(frames, joints, targets, batch=1):
    mask = torch.zeros(batch, targets.shape[1], sk.NUM_JOINTS, dtype=torch.bool)
    for joint in joints:
        mask[:, frames, joint] = True
    return ControlTensors(targets, mask, torch.ones(mask.shape))


def test_differenced_loss_telescopes_along_the_controlled_frames():
    g = torch.Generator().manual_seed(0)
    targets, joints = torch.randn(2, 1, 20, 22, 3, generator=g)
    control = _control([3, 9, 15], [sk.LEFT_WRIST], targets)
    r = (joints - targets)[0, [3, 9, 15], sk.LEFT_WRIST]  # (3, 3)
    expected = ((r[0] ** 2).sum() + ((r[1] - r[0]) ** 2).sum() + ((r[2] - r[1]) ** 2).sum()) / 9
    assert torch.allclose(differenced_target_loss(joints, control, 0.0), expected[None])
    with_absolute = expected + 0.5 * (r**2).sum() / 9
    assert torch.allclose(differenced_target_loss(joints, control, 0.5), with_absolute[None])


def test_differenced_loss_vanishes_exactly_where_the_plain_loss_does():
    g = torch.Generator().manual_seed(1)
    targets = torch.randn(3, 16, 22, 3, generator=g)
    control = _control(list(range(0, 16, 3)), [sk.PELVIS, sk.HEAD], targets, batch=3)
    assert torch.allclose(differenced_target_loss(targets, control), torch.zeros(3))
    joints = targets.clone()
    joints[1, 6, sk.HEAD] += 0.1  # one controlled location off in sample 1 only
    joints[2, 7, sk.HEAD] += 5.0  # an uncontrolled frame: no loss
    loss = differenced_target_loss(joints, control)
    assert loss[0] == 0 and loss[1] > 0 and loss[2] == 0
    # One controlled frame per joint and no absolute term: the same as the plain loss.
    single = _control([5], [sk.PELVIS, sk.RIGHT_FOOT], targets, batch=3)
    noisy = targets + torch.randn(targets.shape, generator=g)
    assert torch.allclose(differenced_target_loss(noisy, single, 0.0), joint_target_loss(noisy, single))


def test_consistent_velocities_restore_the_datasets_velocity_channels(real_joints):
    features, _ = F.joints_to_features(real_joints[:60], retarget=False)
    features = torch.as_tensor(features, dtype=torch.float64)
    scrambled = features.clone()
    scrambled[:, layout.LOCAL_VEL] = 0.0
    restored = F.with_consistent_velocities(scrambled)
    assert torch.allclose(restored[:-1], features[:-1], atol=1e-6)
    assert torch.equal(restored[-1], scrambled[-1])  # the last frame has no next frame to difference


def test_exact_edit_meets_reachable_targets_to_a_tenth_of_a_millimetre(real_features):
    """Batch of two with other joints and frames each: the linear solve is exact up to the tiny ridge."""
    features = torch.as_tensor(np.stack([real_features[:48], real_features[40:88]]), dtype=torch.float32)
    joints = F.features_to_joints(features)  # (2, 48, 22, 3)
    ramp = torch.linspace(0.0, 0.4, 48)[:, None]
    targets = joints.clone()
    targets[0, :, :, 0] += ramp  # sample 0 drifts sideways, sample 1 walks 30 cm further, lifts a hand
    targets[1, :, :, 2] += 0.75 * ramp
    targets[1, :, sk.RIGHT_WRIST, 1] += 0.3 * torch.sin(torch.linspace(0, 3.1, 48))
    weights = torch.zeros(2, 48, 22)
    weights[0, 2::5, [sk.PELVIS, sk.LEFT_WRIST, sk.RIGHT_FOOT]] = 1.0
    weights[1, 1::6, sk.PELVIS] = 1.0
    weights[1, 3::7, sk.RIGHT_WRIST] = 2.0
    edited = solve_edit(features, targets, weights, centres=12, width=3.0, ridge=1e-8)
    reached = F.features_to_joints(edited)
    controlled = weights > 0
    error = (reached - targets).norm(dim=-1)[controlled]
    assert float((joints - targets).norm(dim=-1)[controlled].max()) > 0.25 and float(error.max()) < 1e-4
    untouched = torch.ones(layout.FEATURE_DIM, dtype=torch.bool)
    untouched[EDITABLE_CHANNELS] = False
    assert torch.equal(edited[..., untouched], features[..., untouched])
    same = solve_edit(features, joints, weights, centres=12, width=3.0, ridge=1e-8)  # targets already met
    assert torch.allclose(same, features, atol=1e-6)


def test_warm_start_keeps_a_latent_that_meets_its_targets_and_moves_one_that_does_not(tiny_pipeline):
    models = tiny_pipeline.models
    g = torch.Generator().manual_seed(0)
    latent = torch.randn(2, 12, models.tokenizer.config.code_dim, generator=g)
    pad = torch.zeros(2, 12, dtype=torch.bool)
    pad[1, 9:] = True
    latent = latent.masked_fill(pad[..., None], 0.0)
    with torch.no_grad():
        decoded = models.normalizer.denormalize(models.tokenizer.decode_embedding(latent))
    own = F.features_to_joints(decoded)
    control = _control(list(range(0, 36, 4)), [sk.PELVIS, sk.LEFT_WRIST], own, batch=2)

    def start_for(targets):
        return warm_start_latent(
            models.tokenizer,
            models.normalizer,
            latent,
            targets=targets,
            weights=control.mask.float(),
            pad=pad,
        )

    kept = start_for(own)  # every target already met: a zero edit, the latent itself
    np.testing.assert_allclose(kept.numpy(), latent.numpy(), atol=1e-5)
    moved_targets = own.clone()
    moved_targets[0, :, :, 0] += torch.linspace(0.0, 0.5, own.shape[1])[
        :, None
    ]  # sample 0 only: drift sideways
    moved = start_for(moved_targets)
    assert float((moved[0] - latent[0]).abs().max()) > 1e-3
    np.testing.assert_allclose(moved[1].numpy(), latent[1].numpy(), atol=1e-5)  # sample 1's targets are met
    assert torch.equal(moved[1, 9:], torch.zeros_like(moved[1, 9:]))


def test_fast_and_accurate_use_the_warm_start_and_differenced_residuals():
    for name in ("fast", "accurate"):
        latent = SCHEDULES[name].latent
        assert latent.warm_start and latent.differenced_residuals and latent.optimizer == "lbfgs"
    assert not SCHEDULES["paper"].latent.differenced_residuals and not SCHEDULES["paper"].latent.warm_start
