"""One segment's pose across a gap, in its parent's frame (paper steps 2 and 3), batched over
gaps: the direction of the segment vector, its length, and the twist of the child sensor.

Inputs per side are the end sample plus the context frames beyond it: ``(G, K+1, ...)`` arrays
whose index 0 is the gap's start (before) or end (after) frame, with ``valid`` masks. The same
code turns a root sensor's Ax (and its twist about Ax) across a gap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mocapd.interp.bezier import arc_plane, great_circle, rational_cubic
from mocapd.interp.rotations import (
    matrix_to_quat,
    min_rotation,
    quat_to_matrix,
    rotation_log,
    unit,
)
from mocapd.interp.settings import FillSettings
from mocapd.interp.sphere import from_spherical, gap_frame, to_spherical
from mocapd.interp.velocity import end_velocity

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class Side:
    """One side of a batch of gaps: samples (G, K+1, ...) and which are usable (G, K+1)."""

    values: FloatArray
    valid: BoolArray
    direction: int
    """-1: the frames before the gap (index k = k frames earlier); +1: after it."""

    def velocity(self, settings: FillSettings) -> tuple[FloatArray, BoolArray]:
        flat = self.values.reshape(*self.values.shape[:2], -1)
        v, known = end_velocity(flat, self.valid, self.direction, settings.velocity_degree)
        return v.reshape(self.values.shape[:1] + self.values.shape[2:]), known


def cubic_curve(
    p0: FloatArray,
    v0: FloatArray,
    p3: FloatArray,
    v3: FloatArray,
    steps: FloatArray,
    t: FloatArray,
    settings: FillSettings,
) -> FloatArray:
    """Eq. 4 from end points and per-frame end velocities (G, D): P1 = P0 + a v0, P2 = P3 - a v3."""
    a0, a3 = settings.control_distances(steps)
    w = np.broadcast_to(settings.cubic_weights(), (p0.shape[0], 4))
    return rational_cubic(p0, p0 + a0[:, None] * v0, p3 - a3[:, None] * v3, p3, w, t)


def end_velocities(
    before: Side, after: Side, steps: FloatArray, settings: FillSettings
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Velocities at both ends; where a side has no measured neighbour, the secant
    (end - start) / (n+1) stands in, so the curve degrades to a straight, even fill."""
    v0, k0 = before.velocity(settings)
    v1, k1 = after.velocity(settings)
    secant = (after.values[:, 0] - before.values[:, 0]) / steps.reshape(
        (-1,) + (1,) * (v0.ndim - 1)
    )
    mask0 = k0.reshape((-1,) + (1,) * (v0.ndim - 1))
    mask1 = k1.reshape((-1,) + (1,) * (v0.ndim - 1))
    return np.where(mask0, v0, secant), np.where(mask1, v1, secant), k0 & k1


def interpolate_direction(
    before: Side, after: Side, steps: FloatArray, t: FloatArray, settings: FillSettings
) -> tuple[FloatArray, FloatArray]:
    """Unit directions (G, T, 3) across the gaps, and each gap's path normal (G, 3) (used to
    resolve the twist alignment when the direction turns by ~180 degrees)."""
    d0, d1 = before.values[:, 0], after.values[:, 0]
    v0, v1, known = end_velocities(before, after, steps, settings)
    if settings.curve == "quadratic":
        hint = unit(np.cross(d0, v0 + v1))
        psi, e2 = arc_plane(d0, d1, hint)
        tangent_end = np.cos(psi)[:, None] * e2 - np.sin(psi)[:, None] * d0
        gamma = settings.arc_gamma(
            np.sum(v0 * e2, axis=-1), np.sum(v1 * tangent_end, axis=-1), psi / steps, known
        )
        return great_circle(d0, d1, gamma, t, hint), np.cross(d0, e2)
    frame = gap_frame(d0, d1, v0 + v1)
    zero = np.zeros((d0.shape[0], 1))
    tp_before = to_spherical(before.values, frame, zero)
    psi = to_spherical(d1[:, None], frame, zero)[:, 0, 1]
    tp_after = to_spherical(after.values, frame, psi[:, None])
    w0, w1, _ = end_velocities(
        Side(tp_before, before.valid, -1), Side(tp_after, after.valid, 1), steps, settings
    )
    tp = cubic_curve(tp_before[:, 0], w0, tp_after[:, 0], w1, steps, t, settings)
    return from_spherical(tp, frame), frame.pole


def interpolate_twist(
    before: Side,
    after: Side,
    d0: FloatArray,
    d1: FloatArray,
    d: FloatArray,
    normal: FloatArray,
    steps: FloatArray,
    t: FloatArray,
    settings: FillSettings,
) -> FloatArray:
    """Rotations (G, T, 3, 3) whose axis along the segment follows ``d`` (paper section 4).

    ``before.values`` / ``after.values`` are rotations (G, K+1, 3, 3); d0 / d1 the directions at
    the ends (Ax for a root, the segment direction for a child). The end rotation is turned by
    the smallest rotation taking d1 to d0, so both ends share that axis; a sensor axis across it
    (the one least aligned with d0: Ay when Ax is the segment) is interpolated on the circle
    around d0 with the quadratic arc (gamma = twist speed); each frame is then turned by the
    smallest rotation from d0 to its d. A sensor not exactly along its segment (noise, a loose
    strap) leaves a small residual rotation between the two aligned ends: it is spread evenly
    (SLERP) so both end rotations are met exactly.
    """
    A0, A1 = before.values[:, 0], after.values[:, 0]
    A1a = min_rotation(d1, d0, normal) @ A1
    col = np.argmin(np.abs(np.einsum("gij,gi->gj", A0, d0)), axis=-1)
    pick = col[:, None, None]

    def across(A: FloatArray) -> FloatArray:
        y = np.take_along_axis(A, np.broadcast_to(pick, (A.shape[0], 3, 1)), axis=2)[..., 0]
        return unit(y - np.sum(y * d0, axis=-1)[:, None] * d0)

    y0, y1 = across(A0), across(A1a)
    # twist speeds: local angular velocity about the segment, measured on each side
    omega0, k0 = _angular_velocity(before, settings)
    omega1, k1 = _angular_velocity(after, settings)
    psi, e2 = arc_plane(y0, y1, d0)
    sense = np.sign(np.sum(np.cross(y0, e2) * d0, axis=-1))
    gamma = settings.arc_gamma(
        sense * np.sum(omega0 * d0, axis=-1),
        sense * np.sum(omega1 * d1, axis=-1),
        psi / steps,
        k0 & k1,
    )
    y = great_circle(y0, y1, gamma, t, d0)
    F = _frame(np.broadcast_to(d0[:, None], y.shape), y)
    F0, F1 = _frame(d0, y0), _frame(d0, y1)
    B0 = np.swapaxes(F0, -1, -2) @ A0
    B1 = np.swapaxes(F1, -1, -2) @ A1a
    B = _slerp(matrix_to_quat(B0), matrix_to_quat(B1), t)
    S = min_rotation(
        np.broadcast_to(d0[:, None], d.shape), d, np.broadcast_to(normal[:, None], d.shape)
    )
    return np.asarray(S @ F @ quat_to_matrix(B), dtype=np.float64)


def _frame(x: FloatArray, y: FloatArray) -> FloatArray:
    """Rotation with columns x, y, x cross y (x, y unit and perpendicular)."""
    return np.stack([x, y, np.cross(x, y)], axis=-1)


def _angular_velocity(side: Side, settings: FillSettings) -> tuple[FloatArray, BoolArray]:
    """Angular velocity (G, 3) per frame at the gap end, from rotation vectors relative to the
    end rotation (small over a few frames, so a polynomial fit of them is well posed)."""
    rel = side.values @ np.swapaxes(side.values[:, :1], -1, -2)
    return Side(rotation_log(rel), side.valid, side.direction).velocity(settings)


def _slerp(q0: FloatArray, q1: FloatArray, t: FloatArray) -> FloatArray:
    """Quaternion SLERP, (G, 4) x (G, T) -> (G, T, 4), along the shorter way."""
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where((dot < 0)[:, None], -q1, q1)
    angle = np.arccos(np.clip(np.abs(dot), -1.0, 1.0))[:, None]
    small = angle < 1e-9
    sa = np.where(small, 1.0, np.sin(angle))
    c0 = np.where(small, 1 - t, np.sin((1 - t) * angle) / sa)
    c1 = np.where(small, t, np.sin(t * angle) / sa)
    q = c0[..., None] * q0[:, None] + c1[..., None] * q1[:, None]
    return unit(q)
