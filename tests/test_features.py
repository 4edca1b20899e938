import numpy as np
import pytest
import torch

from maskcontrol.errors import InputError
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.features import (
    FEATURE_DIM,
    FOOT_CONTACT,
    RIC,
    ROOT_LIN_VEL,
    ROOT_ROT_VEL,
    ROT6D,
    Normalizer,
    features_to_joints,
    features_to_joints_fk,
    humanml3d_normalizer,
    joints_to_features,
)
from maskcontrol.motion.quaternion import qrot, yaw_quaternion


def test_real_clip_round_trip_within_1mm(real_features, real_joints):
    features, canonical = joints_to_features(real_joints)
    assert features.shape == (real_features.shape[0] - 1, FEATURE_DIM)
    # Canonical placement leaves an already-canonical clip where it is.
    assert np.abs(canonical - real_joints).max() < 1e-4
    again = features_to_joints(torch.as_tensor(features)).numpy()
    error = np.linalg.norm(again - real_joints[:-1], axis=-1)
    assert error.max() < 1e-3


def test_recomputed_features_match_the_dataset(real_features, real_joints):
    """Our HumanML3D process reproduces the dataset's own features (frames before the clip's yaw wrap at 142,
    where the original script's arcsin sign bug makes its root velocity disagree with its own joints)."""
    features, _ = joints_to_features(real_joints)
    diff = np.abs(features[:100] - real_features[:100])
    assert diff[:, RIC].max() < 2e-3
    assert diff[:, ROT6D].max() < 5e-3
    assert diff[:, ROOT_ROT_VEL].max() < 2e-3
    assert diff[:, ROOT_LIN_VEL].max() < 5e-4
    assert (features[:, FOOT_CONTACT] != real_features[:-1, FOOT_CONTACT]).mean() < 0.01


def test_bone_lengths_constant_on_real_clip(real_joints):
    lengths = sk.bone_lengths(real_joints)
    assert (lengths.max(0) - lengths.min(0)).max() < 1e-3
    assert np.abs(lengths.mean(0) - sk.BONE_LENGTHS).max() < 1e-5


def test_fk_recovery_agrees_with_ric_recovery(real_joints):
    features, _ = joints_to_features(real_joints)
    ric = features_to_joints(torch.as_tensor(features))
    fk = features_to_joints_fk(torch.as_tensor(features))
    assert (ric - fk).norm(dim=-1).max() < 1e-3


def test_rotated_translated_copy_gives_same_features(real_joints):
    joints = torch.as_tensor(real_joints)
    turn = yaw_quaternion(torch.tensor(1.1, dtype=torch.float64)).expand(joints.shape[:-1] + (4,))
    moved = qrot(turn, joints) + torch.tensor([3.0, 0.7, -2.0], dtype=torch.float64)
    base, _ = joints_to_features(real_joints)
    other, _ = joints_to_features(moved.numpy())
    assert np.abs(base - other).max() < 1e-4


def test_retargeting_restores_canonical_bone_lengths(real_joints):
    scaled = real_joints * 1.25  # a taller subject, same pose
    features, canonical = joints_to_features(scaled)
    assert np.abs(sk.bone_lengths(canonical) - sk.BONE_LENGTHS).max() < 1e-6
    base, _ = joints_to_features(real_joints)
    assert np.abs(features - base).max() < 1e-4


def test_recovery_is_differentiable(real_features):
    clip = torch.as_tensor(real_features[:6], dtype=torch.float64).requires_grad_(True)
    assert torch.autograd.gradcheck(features_to_joints, (clip,), eps=1e-6, atol=1e-5)
    joints = features_to_joints(clip)
    joints.sum().backward()
    # Every feature that affects positions gets a gradient: root velocities/height and ric.
    grad = clip.grad.abs().sum(0)
    assert (grad[:4] > 0).all() and (grad[RIC] > 0).all()


def test_batched_recovery_with_padding(real_features):
    a = torch.as_tensor(real_features[:120], dtype=torch.float32)
    b = torch.as_tensor(real_features[50:130], dtype=torch.float32)
    batch = torch.zeros(2, 120, FEATURE_DIM)
    batch[0] = a
    batch[1, :80] = b
    batch[1, 80:] = 123.0  # garbage padding must not leak into valid frames
    joints = features_to_joints(batch, lengths=[120, 80])
    assert torch.allclose(joints[0], features_to_joints(a), atol=1e-6)
    assert torch.allclose(joints[1, :80], features_to_joints(b), atol=1e-6)
    assert (joints[1, 80:] == 0).all()


def test_foot_contacts_flag_planted_feet():
    t = 30
    joints = np.tile(sk.CANONICAL_OFFSETS[None], (t, 1, 1)).astype(np.float64)
    # Build rest positions by summing offsets along parents.
    rest = np.zeros((sk.NUM_JOINTS, 3))
    for j in range(1, sk.NUM_JOINTS):
        rest[j] = rest[sk.PARENTS[j]] + sk.CANONICAL_OFFSETS[j]
    joints = np.tile(rest[None], (t, 1, 1))
    joints[:, sk.RIGHT_ANKLE, 2] += np.linspace(0, 3, t)  # right ankle slides fast
    features, _ = joints_to_features(joints, retarget=False)
    contacts = features[:, FOOT_CONTACT]
    assert (contacts[:, 0] == 1).all() and (contacts[:, 1] == 1).all()  # left ankle, left foot planted
    assert (contacts[:, 2] == 0).all()  # right ankle moves 0.1 m per frame


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.zeros((10, 21, 3)), "shape"),
        (np.zeros((1, 22, 3)), "at least 2 frames"),
        (np.full((5, 22, 3), np.nan), "NaN"),
    ],
)
def test_bad_joints_raise_input_error(bad, message):
    with pytest.raises(InputError, match=message):
        joints_to_features(bad)


def test_normalizer_round_trip_and_humanml3d_stats(tmp_path, real_features):
    norm = Normalizer.fit(real_features)
    x = torch.as_tensor(real_features, dtype=torch.float32)
    assert torch.allclose(norm.denormalize(norm.normalize(x)), x, atol=1e-5)
    norm.save(tmp_path / "n.npy")
    loaded = Normalizer.load(tmp_path / "n.npy")
    assert np.array_equal(loaded.mean, norm.mean) and np.array_equal(loaded.std, norm.std)
    biased = norm.with_feature_bias(5.0)
    assert np.isclose(biased.std[0], norm.std[0] / 5) and np.isclose(biased.std[10], norm.std[10])
    hml = humanml3d_normalizer()
    assert hml.mean.shape == (FEATURE_DIM,) and (hml.std > 0).all()
    (tmp_path / "bad.npy").write_bytes(b"not an npy")
    with pytest.raises(InputError):
        Normalizer.load(tmp_path / "bad.npy")
