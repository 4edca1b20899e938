"""The fast schedule's conditioning pieces: differenced residuals and the feature-space warm start."""
import dataclasses

import numpy as np
import torch

from maskcontrol import features as F
from maskcontrol import skeleton as sk
from maskcontrol.guidance import SCHEDULES, OptimizationSchedule
from maskcontrol.sampling import (
    ControlTensors,
    differenced_target_loss,
    joint_target_loss,
    max_target_error,
)
from maskcontrol.warm_start import EDITABLE_CHANNELS, edit_features, warm_start_latent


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
    with_absolute = expected + 0.5 * (r ** 2).sum() / 9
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
    scrambled[:, F.LOCAL_VEL] = 0.0
    restored = F.with_consistent_velocities(scrambled)
    assert torch.allclose(restored[:-1], features[:-1], atol=1e-6)
    assert torch.equal(restored[-1], scrambled[-1])  # the last frame has no next frame to difference


def test_feature_edit_brings_reachable_targets_within_a_centimetre(real_features):
    features = torch.as_tensor(real_features[:48], dtype=torch.float32)[None]  # (1, 48, 263)
    joints = F.features_to_joints(features)
    ramp = torch.linspace(0.0, 0.4, 48)[:, None]  # the walk drifts 40 cm to the side, the wrists rise 20 cm
    targets = joints.clone()
    targets[0, :, :, 0] += ramp
    targets[0, :, [sk.LEFT_WRIST, sk.RIGHT_WRIST], 1] += 0.5 * ramp
    control = _control(list(range(2, 48, 5)), [sk.PELVIS, sk.LEFT_WRIST, sk.RIGHT_WRIST], targets)
    schedule = OptimizationSchedule(final_optimizer="lbfgs", lbfgs_history=30, warm_start_evaluations=150,
                                    tolerance=0.01)
    before = float(max_target_error(joints, control))
    edited = edit_features(features, lambda j: differenced_target_loss(j, control), torch.tensor([48]), schedule,
                           centres=12, error_fn=lambda j: max_target_error(j, control))
    after = float(max_target_error(F.features_to_joints(edited), control))
    assert before > 0.35 and after < 0.012
    untouched = torch.ones(F.FEATURE_DIM, dtype=torch.bool)
    untouched[EDITABLE_CHANNELS] = False
    assert torch.equal(edited[..., untouched], features[..., untouched])  # yaw, rotations, velocities, contacts


def test_warm_start_of_a_motion_on_its_own_targets_is_its_encoding(tiny_pipeline):
    models = tiny_pipeline.models
    g = torch.Generator().manual_seed(0)
    latent = torch.randn(2, 12, models.tokenizer.config.code_dim, generator=g)
    pad = torch.zeros(2, 12, dtype=torch.bool)
    pad[1, 9:] = True
    lengths = torch.tensor([48, 36])
    with torch.no_grad():
        decoded = models.normalizer.denormalize(models.tokenizer.decode_embedding(latent))
    control = _control(list(range(0, 36, 4)), [sk.PELVIS], F.features_to_joints(decoded), batch=2)
    schedule = dataclasses.replace(SCHEDULES["fast"], tolerance=0.0)
    start = warm_start_latent(models.tokenizer, models.normalizer, latent, lengths,
                              lambda j: differenced_target_loss(j, control), schedule, pad=pad)
    with torch.no_grad():
        expected = models.tokenizer.encode_latent(models.normalizer.normalize(F.with_consistent_velocities(decoded)))
    assert start.shape == latent.shape
    assert torch.equal(start[1, 9:], torch.zeros_like(start[1, 9:]))
    np.testing.assert_allclose(start[0].numpy(), expected[0].numpy(), atol=1e-4)
    np.testing.assert_allclose(start[1, :9].numpy(), expected[1, :9].numpy(), atol=1e-4)


def test_schedule_validates_the_new_fields():
    for bad in ({"warm_start_evaluations": -1}, {"warm_start_width": 0.0}, {"absolute_weight": -0.1}):
        try:
            OptimizationSchedule(**bad)
        except ValueError:
            continue
        raise AssertionError(f"{bad} accepted")
    fast = SCHEDULES["fast"]
    assert fast.warm_start_evaluations > 0 and fast.differenced_residuals
    assert not SCHEDULES["paper"].differenced_residuals and SCHEDULES["paper"].warm_start_evaluations == 0
