"""Rotation conversions: tracker Euler angles, matrices, quaternions, and the few rotation tools
the fill needs (minimal rotation between directions, axis-angle, SLERP).

Trackers report azimuth, elevation, roll with R = Rz(az) Ry(el) Rx(roll); the columns of R are
the sensor axes in transmitter coordinates. Everything here is vectorised over leading axes so the
fill can work on every gap of a frame window at once.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_EPS = 1e-12
IDENTITY = np.eye(3)
IDENTITY.setflags(write=False)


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
    # rows 1 and 2 of Rz(az)^T R (row 0 starts with cos(el) = h)
    r1 = -sa[..., None] * R[..., 0, :] + ca[..., None] * R[..., 1, :]
    r2 = R[..., 2, :]
    out = np.empty((*R.shape[:-2], 3))  # filled in place: np.stack costs more
    out[..., 0] = az
    out[..., 1] = np.arctan2(-r2[..., 0], h)  # h = r0[..., 0] >= 0 off the lock: within +-90
    out[..., 2] = np.arctan2(-r1[..., 2], r1[..., 1])
    np.rad2deg(out, out=out)
    return np.asarray(np.where(out <= -180.0, out + 360.0, out), dtype=np.float64)


def quat_to_matrix(q: FloatArray) -> FloatArray:
    """(..., 4) quaternion, w first (normalised here) -> (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    # (np.linalg.norm's own sum, without its Python wrapper)
    q = q / np.sqrt(np.add.reduce(q * q, axis=-1, keepdims=True))
    # the entries three at a time (gathers of the components, each product made once):
    # 1 - 2 (y y + z z), 1 - 2 (x x + z z), 1 - 2 (x x + y y) on the diagonal, and
    # 2 (x y -+ w z), 2 (x z -+ w y), 2 (y z -+ w x) off it; nine assignments into a strided
    # result and a product per entry cost three times as much
    flat = q.reshape(-1, 4)
    sq = flat * flat
    diagonal = 1 - 2 * (sq.take(_SUM_A, axis=1) + sq.take(_SUM_B, axis=1))
    pairs = flat.take(_PAIR_A, axis=1) * flat.take(_PAIR_B, axis=1)  # x y, x z, y z
    turns = flat[:, :1] * flat.take(_TURN, axis=1)  # w z, w y, w x
    entries = np.concatenate([diagonal, 2 * (pairs - turns), 2 * (pairs + turns)], axis=1)
    return entries.take(_ENTRY_ORDER, axis=1).reshape(*q.shape[:-1], 3, 3)


_SUM_A, _SUM_B = np.array([2, 1, 1]), np.array([3, 3, 2])
_PAIR_A, _PAIR_B, _TURN = np.array([1, 1, 2]), np.array([2, 3, 3]), np.array([3, 2, 1])
_ENTRY_ORDER = np.array([0, 3, 7, 6, 1, 5, 4, 8, 2])
"""Row-major entries of the rotation from :func:`quat_to_matrix`'s columns: R00, R11, R22,
then R01, R20, R12 (the differences), then R10, R02, R21 (the sums)."""


def _outer_table() -> tuple[FloatArray, FloatArray]:
    """``4 q q^T`` (16 entries) of the unit quaternion q of a rotation R is linear in R's nine
    entries: (16, 9) coefficients and (16,) constants, so one product gives all of it."""
    A, b = np.zeros((4, 4, 9)), np.zeros((4, 4))
    b[np.diag_indices(4)] = 1.0
    signs = ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1))  # of m00, m11, m22 on the diagonal
    for i, sg in enumerate(signs):
        A[i, i, [0, 4, 8]] = sg
    pairs = {(0, 1): (7, 5, -1), (0, 2): (2, 6, -1), (0, 3): (3, 1, -1),
             (1, 2): (3, 1, 1), (1, 3): (2, 6, 1), (2, 3): (7, 5, 1)}  # fmt: skip
    for (i, j), (u, v, sign) in pairs.items():  # m_u -/+ m_v
        A[i, j, u] = A[j, i, u] = 1.0
        A[i, j, v] = A[j, i, v] = sign
    return A.reshape(16, 9).T.copy(), b.reshape(16)


_OUTER, _OUTER_ONE = _outer_table()
_DIAGONAL = np.arange(0, 16, 5)
"""The diagonal of a flat 4 x 4 matrix."""


def matrix_to_quat(R: FloatArray) -> FloatArray:
    """(..., 3, 3) -> (..., 4) unit quaternion, w first, w >= 0.

    Shepperd's method: ``4 q q^T`` is linear in R's entries; its row of the largest diagonal
    entry (the largest squared component, at least 1/4) is q times 4 q_p, so no division by a
    small number happens for any rotation (180-degree turns included).
    """
    R = np.asarray(R, dtype=np.float64)
    K = (R.reshape(-1, 9) @ _OUTER + _OUTER_ONE).reshape(-1, 4)  # the rows of each 4 q q^T
    # each rotation's row of its largest diagonal entry, as one flat gather (take_along_axis
    # builds index grids in Python)
    n = len(K) // 4
    pivot = K.reshape(n, 16).take(_DIAGONAL, axis=1).argmax(axis=1)
    q = K.take(pivot + np.arange(0, 4 * n, 4), axis=0)
    q = q / np.sqrt(np.add.reduce(q * q, axis=-1, keepdims=True))
    q = np.where(q[..., :1] < 0, -q, q)
    return np.asarray(q.reshape(*R.shape[:-2], 4), dtype=np.float64)


def axis_angle_matrix(axis: FloatArray, angle: FloatArray) -> FloatArray:
    """Rodrigues: rotation by ``angle`` (rad, (...,)) about unit ``axis`` (..., 3)."""
    k = np.asarray(axis, dtype=np.float64)
    c, s = np.cos(angle)[..., None, None], np.sin(angle)[..., None, None]
    outer = k[..., :, None] * k[..., None, :]
    out: FloatArray = c * IDENTITY + s * cross_matrix(k) + (1 - c) * outer
    return out


# [k]x as one gather and one product: entry (i, j) is _SKEW_SIGN[i, j] * k[_SKEW_INDEX[i, j]]
_SKEW_INDEX = np.array([[0, 2, 1], [2, 0, 0], [1, 0, 0]])
_SKEW_SIGN = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]])


def cross_matrix(k: FloatArray) -> FloatArray:
    """(..., 3) -> (..., 3, 3) cross-product matrix (two numpy calls, not nine assignments)."""
    return cast(FloatArray, k[..., _SKEW_INDEX] * _SKEW_SIGN)


def cross(a: FloatArray, b: FloatArray, axis: int = -1) -> FloatArray:
    """a x b with the components along ``axis`` (broadcasting): four gathers of the components
    in turn and three operations on whole vectors (np.cross costs six times as much on small
    arrays, a product per component twice). On the last axis each gather copies one number at
    a time; with the components along an earlier axis (planes of per-frame values) it copies
    whole rows, and a cross product of 480 vectors costs a third as much."""
    out = a.take(_NEXT, axis=axis) * b.take(_PREV, axis=axis)
    out -= a.take(_PREV, axis=axis) * b.take(_NEXT, axis=axis)
    return out


# component i of a x b is a[i+1] b[i+2] - a[i+2] b[i+1] (indexes mod 3)
_NEXT = np.array([1, 2, 0])
_PREV = np.array([2, 0, 1])


def times_shared(A: FloatArray, B: FloatArray) -> FloatArray:
    """A @ B for stacks A (N, ..., 3, 3) that share one right factor B (N, 3, 3) per leading
    index: one (rows x 3) @ (3 x 3) product per N, not one per 3 x 3 matrix (numpy hands every
    stacked matrix product to BLAS separately, which costs far more than its arithmetic)."""
    return (A.reshape(A.shape[0], -1, 3) @ B).reshape(A.shape)


# numpy >= 2 has the dot product along the last axis as a ufunc (half the call cost of einsum's
# Python wrapper, which a fill pays a dozen times); numpy 1.26 falls back to einsum
_vecdot: Callable[[FloatArray, FloatArray], FloatArray] | None = getattr(np, "vecdot", None)


_ONES = np.ones(3)
_ONES.setflags(write=False)
_GEMV_SIZE = 3 * 48
"""From this many entries (48 3-vectors) on, :func:`dot` sums the products by one
matrix-vector product: vecdot (and einsum) make one BLAS call per vector (~150 instructions
each), the product one for all (the crossover measured under callgrind)."""


def dot(a: FloatArray, b: FloatArray, axis: int = -1) -> FloatArray:
    """a . b with the components along ``axis`` (broadcasting). (No np.asarray for the type
    checker here, nor a max() of the sizes: a fill asks this three dozen times, and each costs
    a fifth of a small call.)"""
    if axis != -1:  # (components as the rows of planes: the products summed plane by plane)
        return cast(FloatArray, np.add.reduce(a * b, axis=axis))
    if (a.size > _GEMV_SIZE or b.size > _GEMV_SIZE) and a.shape[-1] == 3:
        p = a * b
        return (p.reshape(-1, 3) @ _ONES).reshape(p.shape[:-1])
    if _vecdot is not None:
        return _vecdot(a, b)
    return cast(FloatArray, np.einsum("...i,...i->...", a, b))


def unit(v: FloatArray) -> FloatArray:
    """v / |v| along the last axis; zero vectors stay zero (callers supply a fallback)."""
    n = np.sqrt(dot(v, v))
    if v.size > _GEMV_SIZE and not anywhere(n <= _EPS):  # (the test costs less than where)
        return v / per_vector(n)
    return v / np.where(n > _EPS, n, 1.0)[..., None]


def per_vector(s: FloatArray) -> FloatArray:
    """Scalars s (...) of 3-vectors as an operand against them (..., 3): ``s[..., None]`` for a
    few vectors; from 48 on, s copied along the vectors. An elementwise operation against
    ``s[..., None]`` runs numpy's inner loop once per 3-vector: on 480 vectors it costs twice
    as much as the three copies and an operation on equal shapes."""
    if s.size <= _GEMV_SIZE // 3:
        return s[..., None]
    out = np.empty((*s.shape, 3))
    out[..., 0] = out[..., 1] = out[..., 2] = s
    return out


def perpendicular(v: FloatArray) -> FloatArray:
    """Some unit vector perpendicular to unit ``v``: crossed with the axis least aligned with it."""
    ax = IDENTITY[np.argmin(np.abs(v), axis=-1)]
    return unit(cross(v, ax))


def _c_count_nonzero() -> Callable[[NDArray[np.bool_]], int]:
    """The C function behind ``np.count_nonzero``: its Python wrapper (for ``axis`` and
    ``keepdims``) doubles the cost of a call, and a fill asks two dozen (numpy < 2, where it
    lives elsewhere, keeps the wrapper)."""
    multiarray = getattr(getattr(np, "_core", None), "multiarray", None)
    return cast(
        Callable[[NDArray[np.bool_]], int],
        getattr(multiarray, "count_nonzero", np.count_nonzero),
    )


count_nonzero = _c_count_nonzero()


def anywhere(mask: NDArray[np.bool_]) -> bool:
    """``mask.any()`` at a sixth of its cost: ndarray.any goes through a Python wrapper
    (numpy/_core/_methods.py), :func:`count_nonzero` does not."""
    return bool(count_nonzero(mask))


def fallback(
    ok: NDArray[np.bool_], value: FloatArray, make: Callable[[], FloatArray]
) -> FloatArray:
    """``value`` where ``ok``, else ``make()``; ``make`` runs only when some entry needs it (the
    degenerate cases are rare and their remedies cost as much as the main path)."""
    if count_nonzero(ok) == ok.size:  # ok.all(), as in :func:`anywhere`
        return value
    return np.where(ok[..., None], value, make())


def min_rotation(a: FloatArray, b: FloatArray, hint_axis: FloatArray) -> FloatArray:
    """The smallest rotation taking unit ``a`` to unit ``b`` (..., 3) -> (..., 3, 3).

    No trigonometry (Rodrigues in terms of a x b and a . b). When ``b`` is within ~0.08 degrees
    of -a the axis is (numerically) undefined: then the hint (perpendicular to ``a``, e.g. the
    normal of the path the direction moved on) decides it, as a half turn about it followed by
    the tiny rotation from -a to b.
    """
    c = dot(a, b)
    R = _rodrigues_between(a, b, c)
    opposite = c < -1 + 1e-6
    if anywhere(opposite):
        # half turn about the hint (a -> -a), then the small rotation from -a to b
        n = unit(hint_axis - dot(hint_axis, a)[..., None] * a)
        half = 2 * n[..., :, None] * n[..., None, :] - IDENTITY
        R = np.where(opposite[..., None, None], _rodrigues_between(-a, b, -c) @ half, R)
    return R


def _rodrigues_between(a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """c I + [v]x + v v^T / (1 + c), v = a x b, c = a . b (given) (= I + [v]x + [v]x^2 / (1 + c),
    as [v]x^2 = v v^T - |v|^2 I and |v|^2 = 1 - c^2): exact for c > -1; callers keep 1 + c above
    1e-6, where rounding costs at most ~1e-10."""
    v = cross(a, b)
    c = c[..., None, None]
    outer = v[..., :, None] * v[..., None, :]
    return c * IDENTITY + cross_matrix(v) + outer / np.maximum(1 + c, 1e-300)


def rotation_log(R: FloatArray) -> FloatArray:
    """(..., 3, 3) -> (..., 3) rotation vector (axis * angle) of rotations below ~170 degrees,
    from the skew part (no quaternion round trip: this runs on every context frame). The fill
    asks it only for rotations over a few frames, or the small residual of a loose strap."""
    w, scale = _skew_and_scale(R)
    return (w * per_vector(scale)).reshape(*R.shape[:-2], 3)


def rotation_about(R: FloatArray, axis: FloatArray) -> FloatArray:
    """The components (N, M) along unit ``axis`` (N, 3) of the rotation vectors of R
    (N, M, 3, 3) (:func:`rotation_log`): the skew parts' components (one matrix-vector product
    per N) times their scales, without making the vectors (a third of the cost)."""
    w, scale = _skew_and_scale(R)
    return (w.reshape(*R.shape[:2], 3) @ axis[:, :, None])[..., 0] * scale.reshape(R.shape[:2])


def _skew_and_scale(R: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The skew parts w (n, 3) of the n rotations R (..., 3, 3) and the factors (n,) that make
    them the rotation vectors."""
    # the skew part w and half the trace as one 2-D product: half the cost of gathering the
    # entries and combining them (exact: the other terms are products with zero)
    parts = R.reshape(-1, 9) @ _LOG_PARTS
    w = parts[:, :3]
    s = np.sqrt(dot(w, w))
    c = parts[:, 3] - 0.5
    small = s <= 1e-12
    scale = np.arctan2(s, c) / np.where(small, 1.0, s)
    if anywhere(small):
        scale = np.where(small, 1.0, scale)
    return w, scale


def _log_parts() -> FloatArray:
    """(9, 4): flat rotation entries (row * 3 + column) -> (R21 - R12, R02 - R20, R10 - R01) / 2
    and (R00 + R11 + R22) / 2."""
    m = np.zeros((9, 4))
    for k, (plus, minus) in enumerate(((7, 5), (2, 6), (3, 1))):
        m[plus, k], m[minus, k] = 0.5, -0.5
    m[[0, 4, 8], 3] = 0.5
    m.setflags(write=False)
    return m


_LOG_PARTS = _log_parts()


def rotation_exp(r: FloatArray) -> FloatArray:
    """(..., 3) rotation vector -> (..., 3, 3)."""
    angle = np.sqrt(dot(r, r))
    turns = angle > 1e-15
    axis = np.where(turns[..., None], r / np.where(turns, angle, 1.0)[..., None], _E1)
    return axis_angle_matrix(axis, angle)


_E1 = np.array([1.0, 0.0, 0.0])
_E1.setflags(write=False)


def orthonormalize(R: FloatArray) -> FloatArray:
    """The nearest rotation matrix (polar decomposition via SVD), for rotations read from text
    with a few digits, so that the fill starts from exact rotations."""
    U, _, Vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return np.asarray(U @ Vt, dtype=np.float64)
