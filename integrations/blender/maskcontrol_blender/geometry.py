"""Plain-Python vectors, 3x3 matrices and quaternions, and the change of axes between our world and Blender's.

No bpy, no NumPy (Debian's Blender has none): everything is tuples of floats. Quaternions are (w, x, y, z),
matrices tuples of three rows, vectors 3-tuples.

Our world: metres, Y up, the motion starting at the origin facing +Z, the body's left +X. Blender: Z up,
its BVH and glTF importers map our (x, y, z) to Blender (x, -z, y), a rotation of +90 degrees about X
(`OURS_TO_BLENDER`); a Blender point (x_b, y_b, z_b) is ours (x_b, z_b, -y_b).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Vec = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Mat3 = tuple[Vec, Vec, Vec]

IDENTITY_QUAT: Quat = (1.0, 0.0, 0.0, 0.0)
IDENTITY3: Mat3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
# Blender = OURS_TO_BLENDER @ ours: (x, y, z) -> (x, -z, y)
OURS_TO_BLENDER: Mat3 = ((1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0))


# ------------------------------------------------------------------------------------------- axes


def blender_to_ours(v: Sequence[float]) -> Vec:
    """A Blender (Z up) point or direction in our Y-up world: (x_b, y_b, z_b) -> (x_b, z_b, -y_b)."""
    return (float(v[0]), float(v[2]), -float(v[1]))


def ours_to_blender(v: Sequence[float]) -> Vec:
    """A point or direction of our Y-up world in Blender's Z-up one: (x, y, z) -> (x, -z, y)."""
    return (float(v[0]), -float(v[2]), float(v[1]))


def quat_ours_to_blender(q: Sequence[float]) -> Quat:
    """A rotation of our world expressed in Blender's axes (C r C^T, C = OURS_TO_BLENDER)."""
    w, x, y, z = (float(c) for c in q)
    return (w, x, -z, y)


def quat_blender_to_ours(q: Sequence[float]) -> Quat:
    w, x, y, z = (float(c) for c in q)
    return (w, x, z, -y)


# ----------------------------------------------------------------------------------------- vectors


def add(a: Sequence[float], b: Sequence[float]) -> Vec:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a: Sequence[float], b: Sequence[float]) -> Vec:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(a: Sequence[float], s: float) -> Vec:
    return (a[0] * s, a[1] * s, a[2] * s)


def dot(a: Sequence[float], b: Sequence[float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: Sequence[float], b: Sequence[float]) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def norm(a: Sequence[float]) -> float:
    return math.sqrt(dot(a, a))


def normalized(a: Sequence[float]) -> Vec:
    length = norm(a)
    if length < 1e-12:
        raise ValueError("cannot normalise a zero vector")
    return scale(a, 1.0 / length)


def distance(a: Sequence[float], b: Sequence[float]) -> float:
    return norm(sub(a, b))


def angle_between(a: Sequence[float], b: Sequence[float]) -> float:
    """Angle in radians between two non-zero vectors."""
    return math.atan2(norm(cross(a, b)), dot(a, b))


# ---------------------------------------------------------------------------------------- matrices


def mat3_mul(a: Mat3, b: Mat3) -> Mat3:
    return tuple(
        tuple(a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j] for j in range(3)) for i in range(3)
    )  # type: ignore[return-value]


def mat3_vec(m: Mat3, v: Sequence[float]) -> Vec:
    return (dot(m[0], v), dot(m[1], v), dot(m[2], v))


def transpose(m: Mat3) -> Mat3:
    return ((m[0][0], m[1][0], m[2][0]), (m[0][1], m[1][1], m[2][1]), (m[0][2], m[1][2], m[2][2]))


def mat3_inverse(m: Mat3) -> Mat3:
    """The inverse of an invertible 3x3 matrix (cofactors)."""
    (a, b, c), (d, e, f), (g, h, i) = m
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if abs(det) < 1e-15:
        raise ValueError("the matrix is singular (an object scaled to zero?)")
    inv = (
        (e * i - f * h, c * h - b * i, b * f - c * e),
        (f * g - d * i, a * i - c * g, c * d - a * f),
        (d * h - e * g, b * g - a * h, a * e - b * d),
    )
    return tuple(tuple(v / det for v in row) for row in inv)  # type: ignore[return-value]


def columns(x: Sequence[float], y: Sequence[float], z: Sequence[float]) -> Mat3:
    """The matrix whose columns are x, y, z."""
    return ((x[0], y[0], z[0]), (x[1], y[1], z[1]), (x[2], y[2], z[2]))


def orthonormal(m: Mat3) -> Mat3:
    """The rotation of a rotation-and-scale matrix (its columns normalised, then Gram-Schmidt)."""
    t = transpose(m)
    x = normalized(t[0])
    y = normalized(sub(t[1], scale(x, dot(x, t[1]))))
    z = cross(x, y)
    return columns(x, y, z)


def frame_from(primary: Sequence[float], secondary: Sequence[float]) -> Mat3:
    """A rotation whose Y column is `primary` and whose X column is `secondary` made orthogonal to it."""
    y = normalized(primary)
    x = normalized(sub(secondary, scale(y, dot(y, secondary))))
    return columns(x, y, cross(x, y))


# -------------------------------------------------------------------------------------- quaternions


def quat_mul(a: Sequence[float], b: Sequence[float]) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj(q: Sequence[float]) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def quat_normalized(q: Sequence[float]) -> Quat:
    length = math.sqrt(sum(c * c for c in q))
    if length < 1e-12:
        raise ValueError("a zero quaternion is not a rotation")
    return (q[0] / length, q[1] / length, q[2] / length, q[3] / length)


def quat_rotate(q: Sequence[float], v: Sequence[float]) -> Vec:
    """v rotated by the unit quaternion q."""
    w, x, y, z = q
    u = (x, y, z)
    t = scale(cross(u, v), 2.0)
    return add(add(v, scale(t, w)), cross(u, t))


def quat_to_mat3(q: Sequence[float]) -> Mat3:
    w, x, y, z = quat_normalized(q)
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def mat3_to_quat(m: Mat3) -> Quat:
    """The unit quaternion (w >= 0) of a rotation matrix."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m
    trace = m00 + m11 + m22
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    q = quat_normalized(q)
    return q if q[0] >= 0 else (-q[0], -q[1], -q[2], -q[3])


def quat_between(a: Sequence[float], b: Sequence[float]) -> Quat:
    """The shortest-arc rotation taking direction a onto direction b."""
    a, b = normalized(a), normalized(b)
    c = dot(a, b)
    if c < -1.0 + 1e-9:  # opposite: half a turn about any axis perpendicular to a
        axis = cross(a, (1.0, 0.0, 0.0))
        if norm(axis) < 1e-6:
            axis = cross(a, (0.0, 1.0, 0.0))
        axis = normalized(axis)
        return (0.0, axis[0], axis[1], axis[2])
    axis = cross(a, b)
    return quat_normalized((1.0 + c, axis[0], axis[1], axis[2]))


def quat_angle(a: Sequence[float], b: Sequence[float]) -> float:
    """The angle in radians of the rotation between two unit quaternions."""
    d = abs(sum(x * y for x, y in zip(a, b, strict=True)))
    return 2.0 * math.acos(min(1.0, d))


def continuous(quats: Sequence[Sequence[float]]) -> list[Quat]:
    """The quaternions with signs flipped so that each is in the same hemisphere as the one before (a key
    curve interpolated component by component then turns the short way)."""
    out: list[Quat] = []
    for q in quats:
        q = tuple(float(c) for c in q)
        if out and sum(x * y for x, y in zip(out[-1], q, strict=True)) < 0:
            q = (-q[0], -q[1], -q[2], -q[3])
        out.append(q)  # type: ignore[arg-type]
    return out


def is_finite(values: Sequence[float]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values)
