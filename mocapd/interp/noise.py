"""End velocities on noisy data, and the polynomial through both sides on smooth data
(``FillSettings.noise_shrink``, ``FillSettings.noise_gate``, ``FillSettings.short_gap_frames``;
``docs/interp.md``). Positions always; the direction and twist angles only of windows whose
third differences look like white noise (:func:`window_serial`), as on the noise-free BVH arm
the third differences of the angles are the motion's own jerk, and treating them as noise made
short gaps worse; and the other way round, on windows clearly smooth, the angles on gaps of up
to ``FillSettings.short_gap_frames`` frames from the polynomial through both sides
(:func:`through_both_sides`).

The cubic through both end samples with end velocities v0, v3 is the straight line (the chord
c = (y_end - y_start) / steps) plus terms in v0 - c and v3 - c. On a jittery device (FASTRAK) the
velocity fitted to a few samples carries their noise, and over a short gap the true departure
from the chord is smaller than that noise, so a straight line measured better. Each end's
departure from the chord is therefore shrunk by the positive-part James-Stein factor
``max(0, 1 - k var / |v - c|^2)``, ``var`` the noise variance of v - c (white noise of the
variance the samples' third differences show, through the fit's filter; ``k`` =
``noise_shrink``). Smooth motion keeps its velocities; noise as large as the departure makes
the curve a line.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from mocapd.interp.rotations import dot

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_TINY = float(np.finfo(np.float64).tiny)
SHORT_GAP = 2
"""Gaps of at most this many missing frames take the shorter of the ``SMOOTH_WINDOWS``."""


def toward_chord(v: FloatArray, chord: FloatArray, var: FloatArray, k: float) -> FloatArray:
    """Velocities (..., D) shrunk towards ``chord`` (..., D) by max(0, 1 - k var / |v - c|^2),
    ``var`` (...) the noise variance of v - c summed over the D channels."""
    dv = v - chord
    # where dv = 0 the factor multiplies nothing: the floor only keeps it finite
    keep = np.maximum(1 - k * var / np.maximum(dot(dv, dv), _TINY), 0.0)
    return chord + keep[..., None] * dv


def one_sided_variance(jitter: FloatArray, gain: FloatArray, steps: FloatArray) -> FloatArray:
    """Noise variance (G, 2) of v - c at both ends, for one-sided fits with ``gain`` (G, 2, 2)
    (``EndFits.gain``) on samples of noise ``jitter`` (G, 2). The end sample enters v with the
    coefficient gain_1 and c with 1/steps in the same sense, the other end sample enters c only
    (its noise taken to be this end's): var = jitter (gain_0 + 2 (gain_1 + 1/steps) / steps),
    which is jitter (sum of v's other coefficients^2 + (gain_1 + 1/steps)^2 + 1/steps^2)."""
    inv = 1 / steps[:, None]
    return jitter * (gain[..., 0] + 2 * inv * (gain[..., 1] + inv))


def window_serial(serial: FloatArray) -> FloatArray:
    """How the third differences of each gap's window correlate (G,): the mean over both ends
    and all channel groups of ``serial`` (G, 2, n_groups) (``EndFits.serial``: -0.75 on white
    noise, near +1 on smooth motion). One end's four third differences of one quantity give a
    loose estimate (on the noise-free BVH arm a tenth of them fall below -0.5); the mean over
    six pools them, and the motion's noise is the device's, the same in every channel. Below
    ``FillSettings.noise_gate``: noisy; above ``SMOOTH_SERIAL``: smooth."""
    # (np.add.reduce: ndarray.sum without its Python wrapper)
    mean: FloatArray = np.add.reduce(serial.reshape(serial.shape[0], -1), axis=1)
    mean /= serial[0].size
    return mean


def noise_aware_velocities(
    steps: FloatArray,
    v: FloatArray,
    chord: FloatArray,
    jitter: FloatArray,
    gain: FloatArray,
    k: float,
) -> FloatArray:
    """End velocities (G, 2, D) from the one-sided ones ``v`` (G, 2, D), with their samples'
    ``jitter`` and the fits' ``gain`` (G, 2) and (G, 2, 2), shrunk towards the ``chord`` (G, D)
    (see the module). The curve still runs from and to the end samples: a fill meets the
    measurements on both sides."""
    if k <= 0:
        return v
    return toward_chord(v, chord[:, None], one_sided_variance(jitter, gain, steps), k)


SMOOTH_WINDOWS = (2, 3)
"""Frames beyond each end sample the polynomial through both sides of a smooth window reads:
the first on gaps of up to ``SHORT_GAP`` missing frames, the second on longer ones (its
degree 2 window + 1: through all those samples exactly)."""
SMOOTH_SERIAL = 0.0
"""Windows whose :func:`window_serial` is above this are smooth: their third differences are
positively correlated from frame to frame, the motion's more than any noise's (in a mixture
with white noise, under 4/7 of their variance is the noise's)."""


def smooth_window(steps: FloatArray) -> NDArray[np.intp]:
    """The window (G,) of :func:`through_both_sides` for gaps of ``steps`` (G,) frame steps.
    Why two: on the BVH arm 2 frames beyond each end measured best on 2-frame gaps (3: roots'
    orientation 0.0066 -> 0.0072 deg), 3 on 5- and 10-frame gaps (2: child 0.034 -> 0.048,
    0.22 -> 0.32 deg), 4 worse on both (``docs/interp.md``)."""
    short, long = SMOOTH_WINDOWS
    return np.asarray(np.where(steps <= SHORT_GAP + 1, short, long), dtype=np.intp)


def through_both_sides(W: FloatArray, steps: FloatArray, t: FloatArray, window: int) -> FloatArray:
    """Values (g, T, D) at the gap parameters ``t`` (g, T) of the polynomial of degree
    2 window + 1 through the end sample and ``window`` more on each side of the gaps
    (W (g, 2, K+1, D), all those samples measured). On smooth motion it is off by O(h^(2 window
    + 2)) (h the frame step) inside a gap a few frames long, against the O(h^4) of the cubic
    from end rates that a one-sided parabola gets O(h^2) wrong: the gap lies between its
    samples, where an interpolating polynomial is at its best."""
    g, _, _, D = W.shape
    n = 2 * (window + 1)
    gaps = zip(steps.tolist(), t, strict=True)
    parts = [_through_filter(st, row.tobytes(), window) for st, row in gaps]
    solve = np.array([p[0] for p in parts]).reshape(g, n, n)  # (reshape: g may be 0)
    powers = np.array([p[1] for p in parts]).reshape(g, t.shape[1], n)
    coefficients = solve @ W[:, :, : window + 1].reshape(g, n, D)
    return np.asarray(powers @ coefficients, dtype=np.float64)


@lru_cache(maxsize=256)
def _through_filter(steps: float, t: bytes, window: int) -> tuple[FloatArray, FloatArray]:
    """For one gap of :func:`through_both_sides`, of ``steps`` at the parameters ``t`` (the
    bytes of its (T,) row): the coefficients' filter (n, n) (:func:`_interpolant`) and the
    powers (T, n) of the scaled times the polynomial is evaluated at. Both depend only on the
    gap's shape, which the daemon's fills repeat: made once for each (read-only). Cached by
    gap, not by batch: a batch of variants rarely comes twice."""
    n = 2 * (window + 1)
    half = steps / 2
    scaled = (np.frombuffer(t) * steps - half) / (half + window)
    powers = scaled[:, None] ** np.arange(n)
    powers.setflags(write=False)
    return _interpolant(steps, window), powers


@lru_cache(maxsize=64)
def _interpolant(steps: float, window: int) -> FloatArray:
    """(n, n), n = 2 (window + 1): the coefficients of the polynomial through the samples
    (ordered as ``W[:, :, :window + 1]``: side 0 from the start frame back, then side 1 from the
    end frame on) in time centred on the gap and scaled to [-1, 1], as filters on them: the
    inverse of their Vandermonde matrix (well conditioned at these degrees in that scale)."""
    u = np.arange(window + 1, dtype=np.float64)
    half = steps / 2
    time = np.concatenate([-u - half, u + half]) / (half + window)
    inverse = np.linalg.inv(time[:, None] ** np.arange(len(time)))
    inverse.setflags(write=False)
    return np.asarray(inverse, dtype=np.float64)
