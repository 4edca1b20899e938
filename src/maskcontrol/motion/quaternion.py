"""Quaternion and rotation maths in torch, (w, x, y, z) order, broadcasting over leading dims.

One implementation serves both the data pipeline (float64, no grad) and the differentiable
recovery used by logits optimization (float32, with grad). Every function is out-of-place.
"""

from __future__ import annotations

import torch
from torch import Tensor


def qmul(q: Tensor, r: Tensor) -> Tensor:
    """Hamilton product q * r; (..., 4) x (..., 4) -> (..., 4)."""
    w1, x1, y1, z1 = q.unbind(-1)
    w2, x2, y2, z2 = r.unbind(-1)
    return torch.stack(
        (
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ),
        dim=-1,
    )


def qinv(q: Tensor) -> Tensor:
    """Inverse of a unit quaternion (its conjugate)."""
    return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


def qrot(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    w = q[..., :1]
    u = q[..., 1:]
    uv = torch.cross(u, v, dim=-1)
    uuv = torch.cross(u, uv, dim=-1)
    return v + 2.0 * (w * uv + uuv)


def qnormalize(q: Tensor, eps: float = 1e-12) -> Tensor:
    return q / q.norm(dim=-1, keepdim=True).clamp_min(eps)


def qbetween(v0: Tensor, v1: Tensor) -> Tensor:
    """The shortest-arc rotation taking direction v0 to direction v1; (..., 3) -> (..., 4), w >= 0.

    Antiparallel inputs get a 180-degree turn about an axis perpendicular to v0.
    """
    v0 = v0 / v0.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    v1 = v1 / v1.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    axis = torch.cross(v0, v1, dim=-1)
    w = 1.0 + (v0 * v1).sum(-1, keepdim=True)
    q = torch.cat((w, axis), dim=-1)
    # Antiparallel: w ~ 0 and axis ~ 0; pick any axis perpendicular to v0.
    degenerate = q.norm(dim=-1, keepdim=True) < 1e-6
    if bool(degenerate.any()):
        helper = torch.where(
            v0[..., :1].abs() < 0.9, v0.new_tensor([1.0, 0.0, 0.0]), v0.new_tensor([0.0, 1.0, 0.0])
        ).expand_as(v0)
        perp = torch.cross(v0, helper, dim=-1)
        q = torch.where(degenerate, torch.cat((torch.zeros_like(w), perp), dim=-1), q)
    return qnormalize(q)


def yaw_quaternion(angle: Tensor) -> Tensor:
    """Rotation by `angle` radians about +Y (right-handed); (...) -> (..., 4)."""
    half = angle / 2
    zeros = torch.zeros_like(half)
    return torch.stack((half.cos(), zeros, half.sin(), zeros), dim=-1)


def quat_to_matrix(q: Tensor) -> Tensor:
    """(..., 4) -> (..., 3, 3)."""
    q = qnormalize(q)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        (
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ),
        dim=-1,
    ).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(m: Tensor) -> Tensor:
    """(..., 3, 3) -> (..., 4) with w >= 0 (numerically stable branch selection)."""
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    candidates = torch.stack(
        (
            torch.stack((1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01), -1),
            torch.stack((m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20), -1),
            torch.stack((m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21), -1),
            torch.stack((m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22), -1),
        ),
        dim=-2,
    )  # (..., 4 candidates, 4)
    diag = torch.stack((m00 + m11 + m22, m00, m11, m22), -1)
    best = diag.argmax(-1, keepdim=True)  # (..., 1)
    q = torch.gather(candidates, -2, best[..., None].expand(best.shape[:-1] + (1, 4))).squeeze(-2)
    q = qnormalize(q)
    return torch.where(q[..., :1] < 0, -q, q)


def quat_to_cont6d(q: Tensor) -> Tensor:
    """Continuous 6D representation: the first two columns of the rotation matrix, (..., 4) -> (..., 6).

    Same layout as HumanML3D's `quaternion_to_cont6d`: column 0 (3 values), then column 1 (3 values).
    """
    return matrix_to_cont6d(quat_to_matrix(q))


def matrix_to_cont6d(m: Tensor) -> Tensor:
    """(..., 3, 3) -> (..., 6): column 0, then column 1 (the layout of `quat_to_cont6d`)."""
    return torch.cat((m[..., :, 0], m[..., :, 1]), dim=-1)


def cont6d_to_matrix(d6: Tensor) -> Tensor:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt, inverse of `quat_to_cont6d`: the columns are x = a / |a|,
    z = x × b / |x × b| and y = z × x for d6 = (a, b).

    Written on the six component planes (..., ) rather than on 3-vectors: the same matrices, and forward +
    backward about 3x faster on the rig solve's large batches (cross products and norms over a last dimension
    of 3 are slow kernels)."""
    ax, ay, az, bx, by, bz = d6.unbind(-1)
    inverse_norm = torch.rsqrt((ax * ax + ay * ay + az * az).clamp_min(1e-16))
    xx, xy, xz = ax * inverse_norm, ay * inverse_norm, az * inverse_norm
    zx, zy, zz = xy * bz - xz * by, xz * bx - xx * bz, xx * by - xy * bx
    inverse_norm = torch.rsqrt((zx * zx + zy * zy + zz * zz).clamp_min(1e-16))
    zx, zy, zz = zx * inverse_norm, zy * inverse_norm, zz * inverse_norm
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    rows = (xx, yx, zx, xy, yy, zy, xz, yz, zz)  # row-major: row i is (x_i, y_i, z_i)
    return torch.stack(rows, dim=-1).reshape(*d6.shape[:-1], 3, 3)


def cont6d_to_quat(d6: Tensor) -> Tensor:
    return matrix_to_quat(cont6d_to_matrix(d6))


def euler_to_quat(angles: Tensor, order: str) -> Tensor:
    """Intrinsic Euler angles in radians (..., 3), applied in `order` (e.g. "ZXY" as written in BVH)."""
    axes = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}
    q = None
    for i, axis_name in enumerate(order.upper()):
        half = angles[..., i] / 2
        axis = angles.new_tensor(axes[axis_name])
        qi = torch.cat((half.cos()[..., None], half.sin()[..., None] * axis), dim=-1)
        q = qi if q is None else qmul(q, qi)
    return q


def quat_to_euler(q: Tensor, order: str) -> Tensor:
    """Inverse of `euler_to_quat` for Tait-Bryan orders (three distinct axes); (..., 4) -> (..., 3) radians.

    The middle angle is in [-pi/2, pi/2]. At gimbal lock (middle angle +-pi/2, where only the sum or
    difference of the outer angles is defined) the third angle is 0 and the first carries the outer rotation.
    """
    order = order.upper()
    idx = ["XYZ".index(c) for c in order]
    m = quat_to_matrix(q)
    i, j, k = idx
    # Sign of the permutation decides the signs of the decomposition.
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    cos_second = torch.hypot(m[..., i, i], m[..., i, j])
    second = torch.atan2(sign * m[..., i, k], cos_second)
    first = torch.atan2(-sign * m[..., j, k], m[..., k, k])
    third = torch.atan2(-sign * m[..., i, j], m[..., i, i])
    # Gimbal lock: with third = 0, column j of the matrix is R_first(first) e_j.
    locked = cos_second < 1e-9
    first = torch.where(locked, torch.atan2(sign * m[..., k, j], m[..., j, j]), first)
    third = torch.where(locked, torch.zeros_like(third), third)
    return torch.stack((first, second, third), dim=-1)
