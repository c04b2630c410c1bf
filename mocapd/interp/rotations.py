"""Rotation conversions: tracker Euler angles, matrices, quaternions, and the few rotation tools
the fill needs (minimal rotation between directions, axis-angle, SLERP).

Trackers report azimuth, elevation, roll with R = Rz(az) Ry(el) Rx(roll); the columns of R are
the sensor axes in transmitter coordinates. Everything here is vectorised over leading axes so the
fill can work on every gap of a frame window at once.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_EPS = 1e-12


def euler_to_matrix(euler_deg: FloatArray) -> FloatArray:
    """(..., 3) azimuth, elevation, roll in degrees -> (..., 3, 3) sensor-to-transmitter matrix."""
    e = np.deg2rad(np.asarray(euler_deg, dtype=np.float64))
    ca, sa = np.cos(e[..., 0]), np.sin(e[..., 0])
    ce, se = np.cos(e[..., 1]), np.sin(e[..., 1])
    cr, sr = np.cos(e[..., 2]), np.sin(e[..., 2])
    R = np.empty((*e.shape[:-1], 3, 3))
    R[..., 0, 0] = ca * ce
    R[..., 0, 1] = ca * se * sr - sa * cr
    R[..., 0, 2] = ca * se * cr + sa * sr
    R[..., 1, 0] = sa * ce
    R[..., 1, 1] = sa * se * sr + ca * cr
    R[..., 1, 2] = sa * se * cr - ca * sr
    R[..., 2, 0] = -se
    R[..., 2, 1] = ce * sr
    R[..., 2, 2] = ce * cr
    return R


def matrix_to_euler(R: FloatArray) -> FloatArray:
    """(..., 3, 3) -> (..., 3) azimuth, elevation, roll in degrees, each in (-180, 180].

    Azimuth comes from the first column; roll and elevation are then read from
    Rz(az)^T R = Ry(el) Rx(roll), whose entries hold cos/sin of roll and elevation directly. That
    stays exact at elevation +-90 degrees (gimbal lock), where azimuth and roll only matter as a
    sum or difference: there azimuth is taken from the second column and roll comes out right.
    """
    R = np.asarray(R, dtype=np.float64)
    h = np.hypot(R[..., 0, 0], R[..., 1, 0])
    locked = h < 1e-9
    az = np.where(
        locked,
        np.arctan2(-R[..., 0, 1], R[..., 1, 1]),
        np.arctan2(R[..., 1, 0], R[..., 0, 0]),
    )
    ca, sa = np.cos(az), np.sin(az)
    # rows of Rz(az)^T R
    r0 = ca[..., None] * R[..., 0, :] + sa[..., None] * R[..., 1, :]
    r1 = -sa[..., None] * R[..., 0, :] + ca[..., None] * R[..., 1, :]
    r2 = R[..., 2, :]
    el = np.arctan2(-r2[..., 0], r0[..., 0])
    roll = np.arctan2(-r1[..., 2], r1[..., 1])
    out = np.rad2deg(np.stack([az, el, roll], axis=-1))
    return np.asarray(np.where(out <= -180.0, out + 360.0, out), dtype=np.float64)


def quat_to_matrix(q: FloatArray) -> FloatArray:
    """(..., 4) quaternion, w first (normalised here) -> (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty((*q.shape[:-1], 3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat(R: FloatArray) -> FloatArray:
    """(..., 3, 3) -> (..., 4) unit quaternion, w first, w >= 0.

    Shepperd's method: each entry picks the largest of the four squared components as its pivot,
    so no division by a small number happens for any rotation (180-degree turns included).
    """
    R = np.asarray(R, dtype=np.float64)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    t = np.stack([m00 + m11 + m22, m00 - m11 - m22, -m00 + m11 - m22, -m00 - m11 + m22], axis=-1)
    pivot = np.argmax(t, axis=-1)
    s = np.sqrt(np.maximum(1.0 + np.take_along_axis(t, pivot[..., None], -1)[..., 0], _EPS)) * 2
    d21, d02, d10 = (
        R[..., 2, 1] - R[..., 1, 2],
        R[..., 0, 2] - R[..., 2, 0],
        R[..., 1, 0] - R[..., 0, 1],
    )
    s21, s02, s10 = (
        R[..., 2, 1] + R[..., 1, 2],
        R[..., 0, 2] + R[..., 2, 0],
        R[..., 1, 0] + R[..., 0, 1],
    )
    cands = np.stack(
        [
            np.stack([s / 4, d21 / s, d02 / s, d10 / s], -1),
            np.stack([d21 / s, s / 4, s10 / s, s02 / s], -1),
            np.stack([d02 / s, s10 / s, s / 4, s21 / s], -1),
            np.stack([d10 / s, s02 / s, s21 / s, s / 4], -1),
        ],
        axis=-2,
    )
    q = np.take_along_axis(cands, pivot[..., None, None], -2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.asarray(np.where(q[..., :1] < 0, -q, q), dtype=np.float64)


def axis_angle_matrix(axis: FloatArray, angle: FloatArray) -> FloatArray:
    """Rodrigues: rotation by ``angle`` (rad, (...,)) about unit ``axis`` (..., 3)."""
    k = np.asarray(axis, dtype=np.float64)
    c, s = np.cos(angle)[..., None, None], np.sin(angle)[..., None, None]
    K = _skew(k)
    outer = k[..., :, None] * k[..., None, :]
    return c * np.eye(3) + s * K + (1 - c) * outer


def _skew(k: FloatArray) -> FloatArray:
    K = np.zeros((*k.shape[:-1], 3, 3))
    K[..., 0, 1], K[..., 0, 2] = -k[..., 2], k[..., 1]
    K[..., 1, 0], K[..., 1, 2] = k[..., 2], -k[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -k[..., 1], k[..., 0]
    return K


def unit(v: FloatArray) -> FloatArray:
    """v / |v| along the last axis; zero vectors stay zero (callers supply a fallback)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.asarray(v / np.where(n > _EPS, n, 1.0), dtype=np.float64)


def perpendicular(v: FloatArray) -> FloatArray:
    """Some unit vector perpendicular to unit ``v``: crossed with the axis least aligned with it."""
    ax = np.eye(3)[np.argmin(np.abs(v), axis=-1)]
    return unit(np.cross(v, ax))


def min_rotation(a: FloatArray, b: FloatArray, hint_axis: FloatArray) -> FloatArray:
    """The smallest rotation taking unit ``a`` to unit ``b`` (..., 3) -> (..., 3, 3).

    When ``b`` is (nearly) opposite to ``a`` the axis is undefined; ``hint_axis`` (perpendicular
    to ``a``, e.g. the normal of the path the direction moved on) decides it.
    """
    cross = np.cross(a, b)
    s = np.linalg.norm(cross, axis=-1)
    c = np.sum(a * b, axis=-1)
    axis = np.where((s > 1e-9)[..., None], cross / np.where(s > 1e-9, s, 1.0)[..., None], hint_axis)
    return axis_angle_matrix(axis, np.arctan2(s, c))


def rotation_log(R: FloatArray) -> FloatArray:
    """(..., 3, 3) -> (..., 3) rotation vector (axis * angle), via the quaternion (no branch cut
    trouble below 180 degrees, which is all the fill asks of it)."""
    q = matrix_to_quat(R)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2 * np.arctan2(s, q[..., 0])
    scale = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0)
    return np.asarray(v * scale[..., None], dtype=np.float64)


def rotation_exp(r: FloatArray) -> FloatArray:
    """(..., 3) rotation vector -> (..., 3, 3)."""
    angle = np.linalg.norm(r, axis=-1)
    axis = np.where(
        (angle > 1e-15)[..., None],
        r / np.where(angle > 1e-15, angle, 1.0)[..., None],
        np.array([1.0, 0.0, 0.0]),
    )
    return axis_angle_matrix(axis, angle)


def orthonormalize(R: FloatArray) -> FloatArray:
    """The nearest rotation matrix (polar decomposition via SVD), for rotations read from text
    with a few digits, so that the fill starts from exact rotations."""
    U, _, Vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return np.asarray(U @ Vt, dtype=np.float64)
