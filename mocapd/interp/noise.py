"""End velocities on noisy data: how far to trust them, and a joint fit for short gaps
(``FillSettings.noise_shrink``, ``FillSettings.joint_frames``, ``FillSettings.noise_gate``;
``docs/interp.md``). Positions always; the direction and twist angles only of windows whose
third differences look like white noise (:func:`window_serial`), as on the noise-free BVH arm
the third differences of the angles are the motion's own jerk, and treating them as noise made
short gaps worse; and the other way round, on windows clearly smooth, the angles on gaps of up
to ``FillSettings.smooth_frames`` frames from the polynomial through both sides
(:func:`through_both_sides`).

The cubic through both end samples with end velocities v0, v3 is the straight line (the chord
c = (y_end - y_start) / steps) plus terms in v0 - c and v3 - c. On a jittery device (FASTRAK) the
velocity fitted to a few samples carries their noise, and over a short gap the true departure
from the chord is smaller than that noise, so a straight line measured better. Both remedies
here are decided from the window alone, from the noise its samples show
(``EndFits.jitter``, third differences: near zero on smooth motion):

* each end's departure from the chord is shrunk by the positive-part James-Stein factor
  ``max(0, 1 - k var / |v - c|^2)``, ``var`` the noise variance of v - c (white noise through
  the fit's filter; ``k`` = ``noise_shrink``). Smooth motion keeps its velocities; noise that
  is as large as the departure makes the curve a line;
* on gaps of up to ``joint_frames`` missing frames the velocities come from one cubic fitted by
  least squares to ``JOINT_WINDOW`` + 1 samples on each side together, which averages the noise
  over both sides (its variance is known from its filter, and it is shrunk as above). On gaps of
  more than ``ALWAYS_JOINT`` frames only when the cubic fits the samples to within
  ``JOINT_FIT`` times the noise (otherwise the one-sided fits follow the motion better).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from mocapd.interp.rotations import anywhere, dot

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_TINY = float(np.finfo(np.float64).tiny)
JOINT_WINDOW = 3
"""Frames beyond each end sample the joint cubic reads."""
JOINT_DEGREE = 3
_JOINT_MIN_SAMPLES = JOINT_DEGREE + 3
"""Samples the joint cubic needs (two more than its coefficients)."""
ALWAYS_JOINT = 2
"""Gaps of at most this many missing frames take the joint fit whatever its residual."""
JOINT_FIT = 4.0
"""Longer gaps take it when its residual variance is below this many times the noise's."""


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
    W: FloatArray,
    valid: BoolArray,
    steps: FloatArray,
    v: FloatArray,
    chord: FloatArray,
    jitter: FloatArray,
    gain: FloatArray,
    known: BoolArray,
    k: float,
    joint_frames: int | None,
    among: BoolArray | None = None,
) -> FloatArray:
    """End velocities (G, 2, D) of the quantity sampled as W (G, 2, K+1, D) (samples
    ``valid``), from the one-sided ones ``v`` (G, 2, D) with their ``jitter`` and ``gain``
    (G, 2) and (G, 2, 2): joint fits on short gaps (of those ``among``, default all), then
    shrunk towards the ``chord`` (G, D) (see the module). The curve still runs from and to the
    end samples: a fill meets the measurements on both sides."""
    var = one_sided_variance(jitter, gain, steps)
    # (a context shorter than the joint window: no joint fits)
    if joint_frames is not None and W.shape[2] > JOINT_WINDOW and steps.min() <= joint_frames + 1:
        short = (steps <= joint_frames + 1) & known.all(axis=1)
        if among is not None:
            short &= among
        short &= valid[:, :, : JOINT_WINDOW + 1].sum(axis=(1, 2)) >= _JOINT_MIN_SAMPLES
        if anywhere(short):
            g = short.nonzero()[0]
            vj, varj, fits = _joint(W[g], valid[g], steps[g], jitter[g].mean(axis=1))
            g = g[fits]
            v, var = v.copy(), var.copy()
            v[g], var[g] = vj[fits], varj[fits]
    return toward_chord(v, chord[:, None], var, k) if k > 0 else v


def _joint(
    W: FloatArray, valid: BoolArray, steps: FloatArray, jitter: FloatArray
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """The joint cubic's end velocities (g, 2, D), their noise variance as v - c (g, 2) and
    whether each gap takes them (g,)."""
    n = JOINT_WINDOW + 1
    X, Y, w, sol, _ = _polynomial(W, valid, steps, JOINT_WINDOW, JOINT_DEGREE)
    D = Y.shape[-1]
    filt = (X @ sol[..., D:]) * w[..., None]  # (g, 2n, 2): each end's velocity filter
    vj = filt.swapaxes(-1, -2) @ Y
    filt[:, 0] += 1 / steps[:, None]  # minus the chord's filter: -1/steps at the start sample
    filt[:, n] -= 1 / steps[:, None]
    var = jitter[:, None] * (filt * filt).sum(axis=1)
    res = (Y - X @ sol[..., :D]) * np.sqrt(w)[..., None]
    rss = (res * res).sum(axis=(1, 2)) / (w.sum(axis=1) - (JOINT_DEGREE + 1))
    fits = (steps <= ALWAYS_JOINT + 1) | (rss < JOINT_FIT * jitter)
    return vj, var, np.asarray(fits, dtype=bool)


SMOOTH_WINDOWS = (2, 3)
"""Frames beyond each end sample the polynomial through both sides of a smooth window reads:
the first on gaps of up to ``ALWAYS_JOINT`` missing frames, the second on longer ones (its
degree 2 window + 1: through all those samples exactly)."""
SMOOTH_SERIAL = 0.0
"""Windows whose :func:`window_serial` is above this are smooth: their third differences are
positively correlated from frame to frame, the motion's more than any noise's (in a mixture
with white noise, under 4/7 of their variance is the noise's)."""


SMOOTH_POSITIONS = 0.5
"""Positions whose own :func:`window_serial` is above this keep their one-sided end fits on
gaps of up to ``FillSettings.joint_frames`` frames (their third differences are jerk: under a
third of their variance could be white noise's). 0.7 measured as well, 0.3 worse (whole arm
2-frame positions seed 2 0.2486 -> 0.2597 mm), 0 much worse (BVH root 0.1978 -> 0.2400)."""


def smooth_window(steps: FloatArray) -> NDArray[np.intp]:
    """The window (G,) of :func:`through_both_sides` for gaps of ``steps`` (G,) frame steps.
    Why two: on the BVH arm 2 frames beyond each end measured best on 2-frame gaps (3: roots'
    orientation 0.0066 -> 0.0072 deg), 3 on 5- and 10-frame gaps (2: child 0.034 -> 0.048,
    0.22 -> 0.32 deg), 4 worse on both (``docs/interp.md``)."""
    short, long = SMOOTH_WINDOWS
    return np.asarray(np.where(steps <= ALWAYS_JOINT + 1, short, long), dtype=np.intp)


def through_both_sides(W: FloatArray, steps: FloatArray, t: FloatArray, window: int) -> FloatArray:
    """Values (g, T, D) at the gap parameters ``t`` (g, T) of the polynomial of degree
    2 window + 1 through the end sample and ``window`` more on each side of the gaps
    (W (g, 2, K+1, D), all those samples measured). On smooth motion it is off by O(h^(2 window
    + 2)) (h the frame step) inside a gap a few frames long, against the O(h^4) of the cubic
    from end rates that a one-sided parabola gets O(h^2) wrong: the gap lies between its
    samples, where an interpolating polynomial is at its best."""
    g, _, _, D = W.shape
    n = 2 * (window + 1)
    # the coefficients' filters depend on the gap's length only (one per length, cached)
    solve = np.stack([_interpolant(st, window) for st in steps.tolist()])  # (g, n, n)
    coefficients = solve @ W[:, :, : window + 1].reshape(g, n, D)
    half = steps[:, None] / 2
    scaled = (t * steps[:, None] - half) / (half + window)
    return np.asarray((scaled[..., None] ** np.arange(n)) @ coefficients, dtype=np.float64)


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


def toward_end_accelerations(
    samples: FloatArray, ends: FloatArray, v: FloatArray, steps: FloatArray, T: int, weight: float
) -> FloatArray:
    """What to add (g, T, D) to the cubic Hermite curves (``a`` and ``weights`` auto) from the
    end values ``ends`` (g, 2, D) with the end velocities ``v`` (g, 2, D) over gaps of
    ``steps`` (g,), at their T gap frames (padded as ``GapSamples.t``), to move the curves' end
    accelerations by ``weight`` of the way from their own to the measured ones
    (``FillSettings.acceleration_weight``): the second differences of ``samples`` (g, 2, 3, D),
    the end sample and the two beyond it on each side (any constant offset of a side's samples
    cancels in them). With ``weight`` 1 the result is the quintic Hermite curve meeting the end
    values, velocities and measured accelerations (the minimum-jerk curve through them). The
    change is a sum of the quintic's two acceleration shapes, t^2 (1 - t)^3 / 2 and
    t^3 (1 - t)^2 / 2 (zero with their slopes at both ends: the ends and end rates stay), so
    it is linear in the samples, end values and rates: one filter per gap length (cached)."""
    g, _, _, D = samples.shape
    X = np.concatenate([samples.reshape(g, 6, D), ends, v], axis=1)  # (g, 10, D)
    filters = [_acceleration_filter(st, T, weight) for st in steps.tolist()]
    # (one gap, the usual case: its filter broadcasts, np.stack costs more than the product)
    out: FloatArray = (filters[0] if g == 1 else np.stack(filters)) @ X
    return out


@lru_cache(maxsize=64)
def _acceleration_filter(steps: float, T: int, weight: float) -> FloatArray:
    """(T, 10) :func:`toward_end_accelerations` on (y_00, y_01, y_02, y_10, y_11, y_12, e_0,
    e_1, v_0, v_1) (samples by side and frames from the end sample, end values, rates). In the
    gap's parameter t (L = ``steps`` frames), the cubic from e_0 to e_1 with rates L v_0, L v_1
    has second derivatives 6 (e_1 - e_0) - 4 L v_0 - 2 L v_1 at t = 0 and
    -6 (e_1 - e_0) + 2 L v_0 + 4 L v_1 at t = 1; the measured ones are
    L^2 (y_s0 - 2 y_s1 + y_s2). Their differences, times ``weight``, weight the two shapes."""
    L = steps
    t = np.minimum(np.arange(1, T + 1), L - 1) / L
    u = 1 - t
    shapes = (t * t * u * u / 2)[:, None] * np.stack([u, t], axis=1)  # (T, 2)
    L2 = L * L
    rows = np.array(
        [
            [L2, -2 * L2, L2, 0, 0, 0, 6, -6, 4 * L, 2 * L],
            [0, 0, 0, L2, -2 * L2, L2, -6, 6, -2 * L, -4 * L],
        ]
    )
    out = weight * shapes @ rows
    out.setflags(write=False)
    return np.asarray(out, dtype=np.float64)


def _polynomial(
    W: FloatArray, valid: BoolArray, steps: FloatArray, window: int, degree: int
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The least-squares polynomial of ``degree`` through the end sample and ``window`` more on
    each side (the ``valid`` ones): the design matrix X (g, 2n, degree + 1), the samples Y
    (g, 2n, D) and their weights w (g, 2n), the solution (g, degree + 1, D + 2) whose first D
    columns are the coefficients and the last two each end's velocity filter (in the
    coefficients' space: X @ them, times w, is the filter on the samples), and the powers of
    the scaled end times (g, 2, degree + 1). Time is centred on the gap and scaled to [-1, 1],
    so the normal equations stay well conditioned."""
    g, n, D = len(steps), window + 1, W.shape[-1]
    u = np.arange(n, dtype=np.float64)
    half = steps / 2
    scale = (half + window)[:, None, None]
    time = np.empty((g, 2, n))
    time[:, 0], time[:, 1] = -u - half[:, None], u + half[:, None]
    w = valid[:, :, :n].reshape(g, -1).astype(np.float64)
    X = ((time / scale).reshape(g, -1, 1)) ** np.arange(degree + 1)  # (g, 2n, degree + 1)
    Y = W[:, :, :n].reshape(g, -1, D)
    XtW = X.swapaxes(-1, -2) * w[:, None]
    # right-hand sides: the samples (coefficients) and d/dtime at both end frames (filters)
    powers = np.arange(1, degree + 1)
    rhs = np.zeros((g, degree + 1, D + 2))
    rhs[..., :D] = XtW @ Y
    for side, at in enumerate((-1.0, 1.0)):
        edge = at * half / scale[:, 0, 0]
        rhs[:, 1:, D + side] = powers * edge[:, None] ** (powers - 1) / scale[:, 0]
    sol = np.linalg.solve(XtW @ X, rhs)
    ends = np.empty((g, 2, degree + 1))  # powers of the scaled end times
    ends[:, 1] = (half / scale[:, 0, 0])[:, None] ** np.arange(degree + 1)
    ends[:, 0] = ends[:, 1] * (-1.0) ** np.arange(degree + 1)
    return np.asarray(X, dtype=np.float64), Y, w, np.asarray(sol, dtype=np.float64), ends
