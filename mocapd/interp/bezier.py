"""Rational Bézier evaluators of the paper (eq. 1-4), vectorised over gaps and parameters.

Shapes: G gaps (segments) at once, T parameter values per gap, D dimensions. Control points
are (G, D), weights (G,) or (G, 4) (or (1, 4), shared by all gaps), parameters ``t`` (G, T) in
[0, 1]; results (G, T, D).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mocapd.interp.rotations import cross, dot, fallback, perpendicular, unit

FloatArray = NDArray[np.float64]


def rational_quadratic(
    P0: FloatArray,
    P1: FloatArray,
    P2: FloatArray,
    alpha: FloatArray,
    beta: FloatArray,
    t: FloatArray,
) -> FloatArray:
    """Eq. 1: R(t) = ((1-t)^2 P0 + 2t(1-t) alpha P1 + t^2 beta P2)
    / ((1-t)^2 + 2t(1-t) alpha + t^2 beta)."""
    b0 = (1 - t) ** 2
    b1 = 2 * t * (1 - t) * alpha[:, None]
    b2 = t**2 * beta[:, None]
    num = b0[..., None] * P0[:, None] + b1[..., None] * P1[:, None] + b2[..., None] * P2[:, None]
    return np.asarray(num / (b0 + b1 + b2)[..., None], dtype=np.float64)


def arc_weights(psi: FloatArray, gamma: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Eq. 2: alpha = gamma cos(psi/2), beta = gamma^2."""
    return gamma * np.cos(psi / 2), gamma**2


def arc_control_point(P0: FloatArray, P2: FloatArray) -> FloatArray:
    """Eq. 3's P1 for |OP0| = |OP2| (O the origin): on the line along OP0 + OP2, where the planes
    through P0 and P2 normal to OP0 and OP2 meet. x = lam (P0 + P2) with x.P0 = |P0|^2 gives
    lam = |P0|^2 / (|P0|^2 + P0.P2) = 1 / (1 + cos psi): finite only below psi = 180 degrees,
    which is why :func:`great_circle` splits the arc."""
    r2 = np.sum(P0 * P0, axis=-1)
    lam = r2 / (r2 + np.sum(P0 * P2, axis=-1))
    return np.asarray(lam[:, None] * (P0 + P2), dtype=np.float64)


def arc_plane(
    P0: FloatArray, P2: FloatArray, normal_hint: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Angle psi (G,) between unit P0 and P2 and the unit vector e2 (G, 3) perpendicular to P0 in
    the arc's plane, towards P2. ``normal_hint`` picks the plane when P2 = +-P0."""
    cos_psi = np.clip(dot(P0, P2), -1.0, 1.0)
    e2 = P2 - cos_psi[:, None] * P0
    e2n = np.sqrt(dot(e2, e2))
    psi = np.arctan2(e2n, cos_psi)
    # the plane is P2's own (near -P0 it is set by P2's last digits, but it does reach P2)
    # unless P2 = P0 exactly or P2 = -P0 to rounding: then the hint gives it
    ok = (e2n > 1e-14) | ((cos_psi > 0) & (e2n > 0))

    def plane_from_hint() -> FloatArray:
        hinted = unit(cross(normal_hint, P0))
        good = np.sqrt(dot(hinted, hinted)) > 0.5
        return fallback(good, hinted, lambda: perpendicular(P0))

    e2 = fallback(ok, e2 / np.where(ok, e2n, 1.0)[:, None], plane_from_hint)
    # second Gram-Schmidt pass: near psi = 180 degrees P2 - cos(psi) P0 cancels to a few digits
    return psi, unit(e2 - dot(e2, P0)[:, None] * P0)


def great_circle(
    P0: FloatArray, P2: FloatArray, gamma: FloatArray, t: FloatArray, normal_hint: FloatArray
) -> FloatArray:
    """The quadratic rational Bézier arc (eq. 1-3) from unit P0 to unit P2 on the unit sphere.

    The arc is evaluated as two half-arcs so that no control point goes to infinity near
    psi = 180 degrees: the gamma-curve at t is the gamma = 1 curve at
    s = gamma t / (1 - t + gamma t), and the gamma = 1 curve halves exactly at s = 1/2 into two
    eq.-1 arcs of angle psi/2 with gamma' = cos(psi/4) (first half) and 1/cos(psi/4) (second
    half). The result is the paper's curve, not an approximation of it.

    ``normal_hint`` (G, 3) picks the plane when P0 and P2 are (nearly) opposite or equal: the arc
    then turns about it (it need not be exactly perpendicular to P0).
    """
    psi, e2 = arc_plane(P0, P2, normal_hint)
    cos_psi = np.cos(psi)
    s = gamma[:, None] * t / (1 - t + gamma[:, None] * t)
    first = s <= 0.5
    u = np.where(first, 2 * s, 2 * s - 1)
    half = psi / 2
    c4 = np.cos(psi / 4)
    # both half-arcs in the plane (e1 = P0, e2), as 2D points
    Q0 = np.stack([np.ones_like(psi), np.zeros_like(psi)], axis=-1)
    M = np.stack([np.cos(half), np.sin(half)], axis=-1)
    Q2 = np.stack([cos_psi, np.sin(psi)], axis=-1)
    a1, b1 = arc_weights(half, c4)
    a2, b2 = arc_weights(half, 1 / c4)
    arc1 = rational_quadratic(Q0, arc_control_point(Q0, M), M, a1, b1, u)
    arc2 = rational_quadratic(M, arc_control_point(M, Q2), Q2, a2, b2, u)
    xy = np.where(first[..., None], arc1, arc2)
    return np.asarray(xy[..., :1] * P0[:, None] + xy[..., 1:] * e2[:, None], dtype=np.float64)


def rational_cubic(
    P0: FloatArray, P1: FloatArray, P2: FloatArray, P3: FloatArray, w: FloatArray, t: FloatArray
) -> FloatArray:
    """Eq. 4: B(t) = sum_i w_i b_i(t) P_i / sum_i w_i b_i(t), b_i the cubic Bernstein basis."""
    tau = 1 - t
    tt, ttau = t * t, tau * tau
    b = np.empty((*t.shape, 4))  # (G, T, 4), filled in place (np.stack costs more)
    b[..., 0], b[..., 1] = ttau * tau, 3 * t * ttau
    b[..., 2], b[..., 3] = 3 * tt * tau, tt * t
    P = np.empty((P0.shape[0], 4, P0.shape[-1]))
    P[:, 0], P[:, 1], P[:, 2], P[:, 3] = P0, P1, P2, P3
    if len(set(w.ravel().tolist())) == 1:  # (a Python test: numpy's costs more than it saves)
        # equal weights cancel, and the basis sums to 1: the polynomial cubic (the weighted
        # sums and the division would move only the last digit, and cost 1 % of a fill)
        return b @ P
    num = b @ (w[:, :, None] * P)  # (G, T, D)
    return num / (b @ w[:, :, None])


def cubic_rise(w: FloatArray, t: FloatArray) -> FloatArray:
    """Eq. 4 from 0 to 1 with zero end velocities (control values 0, 0, 1, 1), weights ``w``
    (4,), at ``t`` (G, T): what a unit change of the end value adds to a curve. Equal weights
    cancel: then it is the cubic Hermite basis 3 t^2 - 2 t^3."""
    if len(set(w.tolist())) == 1:  # (a Python test: numpy's costs more than the formula)
        rise = t * t
        rise *= 3 - 2 * t
        return rise
    zero, one = np.zeros((t.shape[0], 1)), np.ones((t.shape[0], 1))
    return rational_cubic(zero, zero, one, one, w[None], t)[..., 0]
