"""The interpolating cubic spline through the measured frames on both sides of a gap (not-a-knot
ends, as ``scipy.interpolate.CubicSpline``), as a linear filter on the samples.

On smooth motion a spline through the neighbours is hard to beat over a short gap: its end
tangents and curvature come from all the neighbours together. Positions (a root's, and the
curve an aimed child points at) run along it on gaps of up to ``FillSettings.short_gap_frames``
frames whose position samples do not look like white noise (``FillSettings.noise_gate``, see
:func:`mocapd.interp.noise.window_serial`); on longer gaps the cubic with the fitted end rates
measured better. The spline is linear in the samples and its knots depend only on how many
samples each side has and on the gap's length, so each combination has one filter (cached): a
fill's cost is one small product per gap.

Rotations of children that do not sit rigidly on their segment (marker clusters on skin, a
loose strap: :class:`mocapd.interp.segment.Twist` finds a residual between the two aligned
ends) run along the same spline on these gaps (:func:`rotations_through`): the direction +
twist construction gains its lead from a sensor that turns with its segment, and without one
it has none over the spline through the neighbours.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from mocapd.interp.rotations import matrix_to_quat, rotation_exp

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

MIN_SIDE = 2
"""Samples each side (the end sample and one more) the spline needs: fewer and the fill keeps
its cubic from the fitted end rates."""


def spline_through(
    Y: FloatArray, valid: BoolArray, steps: FloatArray, T: int
) -> tuple[FloatArray, BoolArray]:
    """Values (G, T, D) at the T gap frames (padded as ``GapSamples.t``: the last real frame
    repeated) of the spline through the samples Y (G, 2, K+1, D) that are ``valid`` (G, 2, K+1,
    contiguous from the end sample), and which gaps (G,) had enough samples (the others' rows
    are zero)."""
    G, _, K1, D = Y.shape
    count = np.add.reduce(valid, axis=2)  # (G, 2) (ndarray.sum without its Python wrapper)
    ok = np.logical_and.reduce(count >= MIN_SIDE, axis=1)
    sides = zip(count.tolist(), steps.tolist(), strict=True)
    filt = np.array([_padded(m0, m1, st, T, K1) for (m0, m1), st in sides])
    return filt.reshape(G, T, 2 * K1) @ Y.reshape(G, 2 * K1, D), ok  # (reshape: G may be 0)


@lru_cache(maxsize=256)
def _padded(m0: int, m1: int, steps: float, T: int, K1: int) -> FloatArray:
    """The filter (T, 2 K1) of one gap of :func:`spline_through` on samples (2, K1, D) of which
    ``m0`` and ``m1`` are valid; zero where a side has too few. It depends only on the gap's
    shape, and the daemon's fills repeat a few (one-frame gaps with their full context): made
    once for each (read-only). Cached by gap, not by batch: a batch of variants rarely comes
    twice, and its filters would hold memory that a gap's are made again from."""
    filt = np.zeros((T, 2 * K1))
    if m0 >= MIN_SIDE and m1 >= MIN_SIDE:
        f = _filter(m0, m1, steps, T)
        filt[:, :m0] = f[:, :m0]
        filt[:, K1 : K1 + m1] = f[:, m0:]
    filt.setflags(write=False)
    return filt


@lru_cache(maxsize=256)
def _filter(m0: int, m1: int, steps: float, T: int) -> FloatArray:
    """(T, m0 + m1): the spline's values at gap frames 1..T (capped at the last, steps - 1) as
    weights of the samples ordered side 0 from the start frame back (m0), then side 1 from the
    end frame on (m1)."""
    before = -np.arange(m0, dtype=np.float64)
    after = steps + np.arange(m1, dtype=np.float64)
    x = np.concatenate([before[::-1], after])  # knots in time order
    n = len(x)
    h = np.diff(x)
    # second derivatives M = S y: interior continuity, not-a-knot at both ends
    A = np.zeros((n, n))
    B = np.zeros((n, n))
    for i in range(1, n - 1):
        A[i, i - 1], A[i, i], A[i, i + 1] = h[i - 1], 2 * (h[i - 1] + h[i]), h[i]
        B[i, i - 1], B[i, i], B[i, i + 1] = 6 / h[i - 1], -6 / h[i - 1] - 6 / h[i], 6 / h[i]
    A[0, :3] = h[1], -(h[0] + h[1]), h[0]
    A[-1, -3:] = h[-1], -(h[-2] + h[-1]), h[-2]
    S = np.linalg.solve(A, B)
    # every gap frame lies between the two end samples, knots m0 - 1 and m0
    i = m0 - 1
    u = np.minimum(np.arange(1, T + 1, dtype=np.float64), steps - 1)
    hi = h[i]
    a, b = (x[i + 1] - u) / hi, (u - x[i]) / hi
    W = np.zeros((T, n))
    W[:, i] += a
    W[:, i + 1] += b
    W += ((a**3 - a) * hi * hi / 6)[:, None] * S[i] + ((b**3 - b) * hi * hi / 6)[:, None] * S[i + 1]
    order = np.concatenate([np.arange(m0)[::-1], m0 + np.arange(m1)])  # samples as given
    out = np.ascontiguousarray(W[:, order])
    out.setflags(write=False)
    return out


def rotations_through(
    R: FloatArray, valid: BoolArray, steps: FloatArray, T: int
) -> tuple[FloatArray, BoolArray]:
    """Rotations (G, T, 3, 3) at the T gap frames on the spline through the rotation samples R
    (G, 2, K+1, 3, 3) (as :func:`spline_through`), and which gaps had enough samples.

    The spline runs on the rotation vectors since the start sample, ``log(R_k R_0^T)``, as
    scipy's RotationSpline does on its rotation vectors, in world axes. They are taken from
    quaternions whose sign is kept continuous outward from each end sample, so a vector's angle
    grows past 180 degrees without a jump when the window turns that far (a log of each matrix
    alone flips to the other side there)."""
    R0 = R[:, 0, 0]
    q = matrix_to_quat(R @ R0[:, None, None].swapaxes(-1, -2))  # w >= 0
    # (np.add.reduce: ndarray.sum without its Python wrapper)
    flips = np.add.reduce(q[:, :, 1:] * q[:, :, :-1], axis=-1) < 0
    odd = np.logical_xor.accumulate(flips, axis=2)
    q[:, :, 1:] = np.where(odd[..., None], -q[:, :, 1:], q[:, :, 1:])
    v = q[..., 1:]
    norm = np.sqrt(np.add.reduce(v * v, axis=-1))
    angle = 2 * np.arctan2(norm, q[..., 0])
    rotvec = v * (angle / np.where(norm > 1e-15, norm, 1.0))[..., None]
    values, ok = spline_through(rotvec, valid, steps, T)
    return rotation_exp(values) @ R0[:, None], ok
