"""Records one flipped bit away from their path: what tells a damaged value below the spike
bounds.

The formats carry no checksum, so a flipped bit in a value is seen only by what it does to the
motion. Beyond the spike bounds (:func:`mocapd.pipeline.evidence.spikes`) no body moves; below
them, at low rates, a damaged value and a fast move look alike by distance alone: at 40 Hz a
body may leave its neighbours' midpoint by 31 cm, and a flipped sign bit moves a coordinate of
13 cm by 26. But a flipped bit leaves a trace that a move does not: the record one bit away
from the one received lies on the station's path. A record further than the noise from its
path whose value one bit away is :data:`FLIP_RATIO` times closer to it, and back on it to
within the noise, is taken as damaged.

A real move rarely passes: it would have to leave the path along one axis (or by one angle of
three) and by a step that matches, to within a quarter, one of the few changes a flipped bit
can make to that value: its sign, a power of two of its exponent, the weight of one mantissa
bit, or for Ascension's words the weight of one word bit, and land within the noise of the
path. A real reversal that does (a tennis serve's marker triad turning 80 degrees about one
axis for one frame, a sign flip away from its path by chance) still leaves the value one bit
away further from the path than the noise. Which bits travel is the driver's
:class:`~mocapd.drivers.base.ValueCode`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mocapd.drivers.base import ValueCode

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

FLIP_RATIO = 8.0
"""How many times closer to its path the record one bit away must be than the record as it
came, for the flip to explain the record's distance from its path."""
EXTRAPOLATED = 3.0
"""Where a record's two previous records put it misses its true place by three times as much
as its neighbours' midpoint does (1.5 against 0.5 times the motion's second difference): the
noise allowance of a record judged by its past alone, in units of the midpoint's."""

_FLOAT_BITS = np.left_shift(np.uint32(1), np.arange(32, dtype=np.uint32))
_LIMITS = np.array([np.inf] * 3 + [180.0, 90.0, 180.0] + [1.0] * 4)
"""The largest magnitude a device sends in each raw column (azimuth, elevation, roll in
degrees; quaternion components): a value one bit away beyond it was never sent. Angles wrap,
so without this an exponent bit would turn any angle into one that lands anywhere on the
circle, close to the path by chance."""


def variants(raw: FloatArray, code: ValueCode, lo: int, hi: int) -> FloatArray:
    """(N, K, 10): each raw record of ``raw`` (N, 10) once for every value in columns
    ``lo:hi`` and every bit of it that travels, that bit flipped (K = values x bits; NaN
    where the flipped bits make no finite number, or one beyond what a device sends)."""
    values = raw[:, lo:hi]
    if code.float32:
        bits = values.astype(np.float32).view(np.uint32)  # exact: the values are singles
        with np.errstate(invalid="ignore", over="ignore"):
            flipped = (bits[..., None] ^ _FLOAT_BITS).view(np.float32).astype(np.float64)
        flipped[~np.isfinite(flipped)] = np.nan
    else:
        scale = np.asarray(code.scales[lo:hi]) / 32768.0
        words = np.rint(values / scale).astype(np.int64) & 0xFFFF  # (NaN: not judged)
        masks = np.left_shift(1, np.arange(code.low_bit, 16))
        w = words[..., None] ^ masks
        w = np.where(w >= 0x8000, w - 0x10000, w)
        flipped = np.where(np.isnan(values)[..., None], np.nan, w * scale[:, None])
    flipped[np.abs(flipped) > _LIMITS[lo:hi, None]] = np.nan
    n, c, b = flipped.shape
    out = np.repeat(raw[:, None, :], c * b, axis=1).reshape(n, c, b, raw.shape[1])
    for i in range(c):
        out[:, i, :, lo + i] = flipped[:, i]
    return out.reshape(n, c * b, raw.shape[1])


def closer(
    distance: FloatArray,
    flipped: FloatArray,
    ratio: float | FloatArray,
    within: float | FloatArray,
) -> BoolArray:
    """(N,) whether the nearest of each record's variants is ``ratio`` times closer to the
    path than the record, and ``within`` of it (each one for all, or (N,)): ``distance`` (N,)
    the record's, ``flipped`` (N, K) the variants' (NaN: no such variant)."""
    best = np.where(np.isnan(flipped), np.inf, flipped).min(axis=1)
    out: BoolArray = (best * ratio <= distance) & (best <= within)
    return out
