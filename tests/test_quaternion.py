import math

import pytest
import torch

from maskcontrol.motion.quaternion import (
    cont6d_to_quat,
    euler_to_quat,
    matrix_to_quat,
    qbetween,
    qinv,
    qmul,
    qnormalize,
    qrot,
    quat_to_cont6d,
    quat_to_euler,
    quat_to_matrix,
    yaw_quaternion,
)


def random_quats(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    q = qnormalize(torch.randn(n, 4, generator=g, dtype=torch.float64))
    return torch.where(q[:, :1] < 0, -q, q)


def test_qrot_matches_matrix():
    q = random_quats(64)
    v = torch.randn(64, 3, dtype=torch.float64)
    expected = (quat_to_matrix(q) @ v[..., None])[..., 0]
    assert torch.allclose(qrot(q, v), expected, atol=1e-12)


def test_qmul_composes_rotations_and_inverse():
    q, r = random_quats(32, 1), random_quats(32, 2)
    v = torch.randn(32, 3, dtype=torch.float64)
    assert torch.allclose(qrot(qmul(q, r), v), qrot(q, qrot(r, v)), atol=1e-12)
    assert torch.allclose(qrot(qinv(q), qrot(q, v)), v, atol=1e-12)


def test_yaw_is_right_handed_about_y():
    # +90 degrees about +Y turns +Z onto +X.
    q = yaw_quaternion(torch.tensor(math.pi / 2, dtype=torch.float64))
    out = qrot(q, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    assert torch.allclose(out, torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64), atol=1e-12)


def test_matrix_quat_and_cont6d_round_trips():
    q = random_quats(128, 3)
    assert torch.allclose(matrix_to_quat(quat_to_matrix(q)), q, atol=1e-10)
    assert torch.allclose(cont6d_to_quat(quat_to_cont6d(q)), q, atol=1e-10)
    # HumanML3D layout: column 0 then column 1 of the rotation matrix.
    m = quat_to_matrix(q)
    assert torch.allclose(quat_to_cont6d(q)[:, :3], m[:, :, 0])
    assert torch.allclose(quat_to_cont6d(q)[:, 3:], m[:, :, 1])


def test_qbetween_maps_directions_including_antiparallel():
    g = torch.Generator().manual_seed(4)
    a = torch.randn(50, 3, generator=g, dtype=torch.float64)
    b = torch.randn(50, 3, generator=g, dtype=torch.float64)
    b[0] = -a[0]
    q = qbetween(a, b)
    out = qrot(q, a / a.norm(dim=-1, keepdim=True))
    assert torch.allclose(out, b / b.norm(dim=-1, keepdim=True), atol=1e-9)


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_euler_round_trip(order):
    g = torch.Generator().manual_seed(5)
    angles = (torch.rand(100, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([6.0, 3.0, 6.0])
    q = euler_to_quat(angles, order)
    back = euler_to_quat(quat_to_euler(q, order), order)
    # Same rotation (quaternions equal up to sign).
    assert torch.allclose(quat_to_matrix(back), quat_to_matrix(q), atol=1e-9)
    # Intrinsic order: the first axis is applied outermost.
    first = euler_to_quat(angles * torch.tensor([1.0, 0.0, 0.0]), order)
    axis = {"X": 1, "Y": 2, "Z": 3}[order[0]]
    assert torch.allclose(
        first[:, [c for c in (1, 2, 3) if c != axis]], torch.zeros(100, 2, dtype=torch.float64)
    )
