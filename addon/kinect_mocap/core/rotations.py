"""Vectorised rotation helpers: quaternions (w, x, y, z, Blender's order), 3x3 matrices, Euler angles.

Every function takes arrays with any leading shape ``(...)`` and never loops in Python, so the solver
can run a whole take at once. Matrices act on column vectors (``v' = R @ v``), as Blender's do.

Euler angles follow Blender's naming: order ``"XYZ"`` means X is applied first, then Y, then Z, so
``R = Rz @ Ry @ Rx`` (this is also how an ASF/AMC ``dof rx ry rz`` line is composed). Order ``"YXZ"``
is ``R = Rz @ Rx @ Ry``.
"""
from __future__ import annotations

import numpy as np

EPS = 1e-12


_I1 = np.array([1, 2, 0])
_I2 = np.array([2, 0, 1])


def cross(a, b) -> np.ndarray:
    """``np.cross`` for (..., 3) arrays, without its axis juggling (4x faster on small arrays,
    which is what the live one-frame path is made of)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    return a.take(_I1, -1) * b.take(_I2, -1) - a.take(_I2, -1) * b.take(_I1, -1)


def dot(a, b) -> np.ndarray:
    return (a * b).sum(-1)


def normalize(v):
    """Unit vectors (..., 3) and their norms; zero vectors stay zero (callers test the norm)."""
    v = np.asarray(v, float)
    n = np.sqrt((v * v).sum(-1))
    return v / np.maximum(n, EPS)[..., None], n


def quat_to_matrix(q) -> np.ndarray:
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    m = np.stack([
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    ], axis=-1)
    return m.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(m) -> np.ndarray:
    """Rotation matrices -> unit quaternions (w >= 0), Shepperd's method vectorised: the symmetric
    matrix K = 4 q q^T is built from m, and q is its column with the largest diagonal entry (the
    largest |component|), so no precision is lost near 180 degrees or near the identity."""
    m = np.asarray(m, float)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    a, b, c = m21 - m12, m02 - m20, m10 - m01
    d, e, f = m01 + m10, m02 + m20, m12 + m21
    k = np.empty(m.shape[:-2] + (16,))
    for i, v in enumerate((1 + m00 + m11 + m22, a, b, c,
                           a, 1 + m00 - m11 - m22, d, e,
                           b, d, 1 - m00 + m11 - m22, f,
                           c, e, f, 1 - m00 - m11 + m22)):
        k[..., i] = v
    k = k.reshape(m.shape[:-2] + (4, 4))
    best = np.argmax(np.diagonal(k, axis1=-2, axis2=-1), axis=-1)
    q = np.take_along_axis(k, best[..., None, None], axis=-1)[..., 0]
    q = q / np.sqrt((q * q).sum(-1, keepdims=True))
    return np.where(q[..., :1] < 0, -q, q)


def quat_mul(a, b) -> np.ndarray:
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_conj(q) -> np.ndarray:
    q = np.asarray(q, float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_angle(a, b) -> np.ndarray:
    """Angle in radians of the rotation taking a to b (sign of either quaternion irrelevant).
    As 4 atan2(|a - b|, |a + b|) after aligning hemispheres: exact near 0, where arccos is not."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    b = np.where((a * b).sum(-1, keepdims=True) < 0, -b, b)
    return 4 * np.arctan2(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))


def matrix_angle(a, b) -> np.ndarray:
    """Angle in radians of the rotation a^T b."""
    r = np.swapaxes(a, -1, -2) @ b
    c = (np.trace(r, axis1=-2, axis2=-1) - 1) * 0.5
    return np.arccos(np.clip(c, -1.0, 1.0))


def axis_angle_to_matrix(axis, angle) -> np.ndarray:
    """Rodrigues. ``axis`` (..., 3) need not be unit; a zero axis gives the identity."""
    u, n = normalize(axis)
    angle = np.asarray(angle, float)
    c, s = np.cos(angle)[..., None, None], np.sin(angle)[..., None, None]
    x, y, z = np.moveaxis(u, -1, 0)
    zero = np.zeros_like(x)
    k = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(u.shape[:-1] + (3, 3))
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + s * k + (1 - c) * (k @ k)


def rot_x(a) -> np.ndarray:
    a = np.asarray(a, float)
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    m[..., 0, 0] = 1.0
    m[..., 1, 1] = c
    m[..., 1, 2] = -s
    m[..., 2, 1] = s
    m[..., 2, 2] = c
    return m


def rotate_about(v, axis_unit, angle) -> np.ndarray:
    """Rotate vectors ``v`` perpendicular to the unit ``axis_unit`` by ``angle`` (Rodrigues, v . axis = 0)."""
    a = np.asarray(angle, float)[..., None]
    return v * np.cos(a) + cross(axis_unit, v) * np.sin(a)


def signed_angle(a, b, axis_unit) -> np.ndarray:
    """Angle about ``axis_unit`` from ``a`` to ``b`` (both perpendicular to the axis), in (-pi, pi]."""
    return np.arctan2(np.sum(cross(a, b) * axis_unit, -1), np.sum(a * b, -1))


def swing_vector(v, a_unit, b_unit) -> np.ndarray:
    """Apply to ``v`` the minimal rotation taking unit ``a`` to unit ``b`` (the thesis's
    cross/dot axis-angle). Written as two reflections, R = I - s s^T / (1 + a.b) + 2 b a^T with
    s = a + b, which needs no cross product or trigonometry. Undefined when b = -a: callers
    check ``a . b`` and pick their own fallback there."""
    s = a_unit + b_unit
    k = 1.0 / np.maximum(1.0 + (a_unit * b_unit).sum(-1), 1e-9)
    return v - s * ((v * s).sum(-1) * k)[..., None] + 2.0 * b_unit * (v * a_unit).sum(-1)[..., None]


_ORDERS = ("XYZ", "YXZ", "ZYX")


def euler_to_matrix(angles, order: str = "XYZ") -> np.ndarray:
    """(..., 3) angles (rx, ry, rz) in radians -> matrices, ``order`` as Blender names it."""
    a = np.asarray(angles, float)
    if order == "ZYX":  # Rx Ry Rz, the transpose of XYZ with the angles negated
        return np.swapaxes(euler_to_matrix(-a, "XYZ"), -1, -2)
    cx, cy, cz = np.cos(a[..., 0]), np.cos(a[..., 1]), np.cos(a[..., 2])
    sx, sy, sz = np.sin(a[..., 0]), np.sin(a[..., 1]), np.sin(a[..., 2])
    if order == "XYZ":  # Rz Ry Rx
        m = [cy * cz, sx * sy * cz - cx * sz, cx * sy * cz + sx * sz,
             cy * sz, sx * sy * sz + cx * cz, cx * sy * sz - sx * cz,
             -sy, sx * cy, cx * cy]
    elif order == "YXZ":  # Rz Rx Ry
        m = [cz * cy - sz * sx * sy, -sz * cx, cz * sy + sz * sx * cy,
             sz * cy + cz * sx * sy, cz * cx, sz * sy - cz * sx * cy,
             -cx * sy, sx, cx * cy]
    else:
        raise ValueError(f"euler order {order!r}: expected one of {_ORDERS}")
    # Filled in place: np.stack of nine small arrays costs twice as much on the live one-frame path.
    out = np.empty(a.shape[:-1] + (9,))
    for i, v in enumerate(m):
        out[..., i] = v
    return out.reshape(a.shape[:-1] + (3, 3))


def matrix_to_euler(m, order: str = "XYZ") -> np.ndarray:
    """Inverse of :func:`euler_to_matrix`; the middle angle is in [-pi/2, pi/2]. At gimbal lock
    (middle angle +-90 degrees) the last angle is set to 0 and the first absorbs the rotation."""
    m = np.asarray(m, float)
    if order == "ZYX":
        return -matrix_to_euler(np.swapaxes(m, -1, -2), "XYZ")
    if order == "XYZ":
        cy = np.hypot(m[..., 0, 0], m[..., 1, 0])
        ry = np.arctan2(-m[..., 2, 0], cy)
        rx = np.arctan2(m[..., 2, 1], m[..., 2, 2])
        rz = np.arctan2(m[..., 1, 0], m[..., 0, 0])
        lock = cy < 1e-9
        if lock.any():
            rx = np.where(lock, np.arctan2(-m[..., 1, 2], m[..., 1, 1]), rx)
            rz = np.where(lock, 0.0, rz)
    elif order == "YXZ":
        cx = np.hypot(m[..., 0, 1], m[..., 1, 1])
        rx = np.arctan2(m[..., 2, 1], cx)
        ry = np.arctan2(-m[..., 2, 0], m[..., 2, 2])
        rz = np.arctan2(-m[..., 0, 1], m[..., 1, 1])
        lock = cx < 1e-9
        if lock.any():
            ry = np.where(lock, np.arctan2(m[..., 0, 2], m[..., 0, 0]), ry)
            rz = np.where(lock, 0.0, rz)
    else:
        raise ValueError(f"euler order {order!r}: expected one of {_ORDERS}")
    out = np.empty(np.shape(rx) + (3,))
    out[..., 0], out[..., 1], out[..., 2] = rx, ry, rz
    return out


def make_sign_continuous(q, previous=None) -> np.ndarray:
    """Flip quaternions (F, ..., 4) along axis 0 so consecutive ones lie in the same hemisphere:
    q and -q are the same rotation, but Blender interpolates F-curve components, so a sign flip
    between keys would swing the bone the long way round. ``previous`` (..., 4) seeds frame 0."""
    q = np.asarray(q, float)
    if len(q) == 1 and previous is not None:   # the live path: one frame
        return np.where((q[0] * previous).sum(-1, keepdims=True) < 0, -q, q)
    q = q.copy()
    if len(q) == 0:
        return q
    d = np.sum(q[1:] * q[:-1], -1)
    flips = np.concatenate([np.zeros((1,) + d.shape[1:], bool), d < 0])
    if previous is not None:
        flips[0] = np.sum(q[0] * previous, -1) < 0
    sign = np.where(np.cumsum(flips, axis=0) % 2 == 1, -1.0, 1.0)
    return q * sign[..., None]
