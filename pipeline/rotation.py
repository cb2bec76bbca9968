"""Batched rotation utilities (float64, any leading batch shape).

Quaternions are scalar first ``(w, x, y, z)`` and rotate body-frame vectors into the world frame:
``v_world = R(q) v_body``. Euler angles are roll, pitch, yaw in the aerospace ZYX convention,
``R = Rz(yaw) Ry(pitch) Rx(roll)``, in radians.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def hat(w: Array) -> Array:
    """Skew-symmetric matrix of ``w`` (..., 3) -> (..., 3, 3), with ``hat(a) @ b = a x b``."""
    w = np.asarray(w, dtype=np.float64)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def vee(m: Array) -> Array:
    """Inverse of :func:`hat` for the skew part of ``m`` (..., 3, 3) -> (..., 3)."""
    m = np.asarray(m, dtype=np.float64)
    return 0.5 * np.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]],
        axis=-1,
    )


def quat_multiply(a: Array, b: Array) -> Array:
    """Hamilton product ``a ⊗ b`` of quaternions (..., 4)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q: Array) -> Array:
    """Conjugate (inverse for unit quaternions) of ``q`` (..., 4)."""
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_rotmat(q: Array) -> Array:
    """Rotation matrix (..., 3, 3) of unit quaternions ``q`` (..., 4)."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    out = np.empty(w.shape + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def rotmat_to_quat(r: Array) -> Array:
    """Unit quaternion (..., 4) with ``w >= 0`` of rotation matrices ``r`` (..., 3, 3).

    Shepperd's method: picks the largest of the four squared components for stability.
    """
    r = np.asarray(r, dtype=np.float64)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    trace = m00 + m11 + m22
    cands = np.stack([trace, m00, m11, m22], axis=-1)
    pick = np.argmax(cands, axis=-1)
    q = np.empty(r.shape[:-2] + (4,))
    # Each branch is evaluated everywhere (vectorised) and selected afterwards; clip keeps the
    # square roots of unused branches real.
    s0 = 2.0 * np.sqrt(np.clip(1.0 + trace, 1e-300, None))
    q0 = np.stack([0.25 * s0, (r[..., 2, 1] - r[..., 1, 2]) / s0,
                   (r[..., 0, 2] - r[..., 2, 0]) / s0, (r[..., 1, 0] - r[..., 0, 1]) / s0], -1)
    s1 = 2.0 * np.sqrt(np.clip(1.0 + m00 - m11 - m22, 1e-300, None))
    q1 = np.stack([(r[..., 2, 1] - r[..., 1, 2]) / s1, 0.25 * s1,
                   (r[..., 0, 1] + r[..., 1, 0]) / s1, (r[..., 0, 2] + r[..., 2, 0]) / s1], -1)
    s2 = 2.0 * np.sqrt(np.clip(1.0 - m00 + m11 - m22, 1e-300, None))
    q2 = np.stack([(r[..., 0, 2] - r[..., 2, 0]) / s2, (r[..., 0, 1] + r[..., 1, 0]) / s2,
                   0.25 * s2, (r[..., 1, 2] + r[..., 2, 1]) / s2], -1)
    s3 = 2.0 * np.sqrt(np.clip(1.0 - m00 - m11 + m22, 1e-300, None))
    q3 = np.stack([(r[..., 1, 0] - r[..., 0, 1]) / s3, (r[..., 0, 2] + r[..., 2, 0]) / s3,
                   (r[..., 1, 2] + r[..., 2, 1]) / s3, 0.25 * s3], -1)
    for k, qk in enumerate((q0, q1, q2, q3)):
        sel = pick == k
        q[sel] = qk[sel]
    q *= np.where(q[..., :1] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_to_euler(q: Array) -> Array:
    """Roll, pitch, yaw (..., 3) in rad (ZYX) of quaternions ``q`` (..., 4); normalises first."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def euler_to_quat(euler: Array) -> Array:
    """Quaternions (..., 4) of roll, pitch, yaw angles (..., 3) in rad (ZYX)."""
    e = np.asarray(euler, dtype=np.float64)
    cr, cp, cy = (np.cos(e[..., i] / 2) for i in range(3))
    sr, sp, sy = (np.sin(e[..., i] / 2) for i in range(3))
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def axis_angle_to_quat(axis: Array, angle: Array) -> Array:
    """Quaternions (..., 4) rotating by ``angle`` (...,) rad about unit ``axis`` (..., 3)."""
    axis = np.asarray(axis, dtype=np.float64)
    half = 0.5 * np.asarray(angle, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)
