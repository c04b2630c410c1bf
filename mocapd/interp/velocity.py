"""End velocities of gaps, estimated from several measured frames beyond each end.

The paper takes each end tangent from one neighbouring frame (P0 - P0'), which is noisy on
short gaps and wrong on jittery devices. Here a polynomial anchored at the gap's end sample,
y - y_end = c1 u + ... + c_d u^d (u = frames away from the gap), is fitted by least squares to
the measured frames beyond the end; c1 (with the sign of time) is the velocity. With one frame
and degree 1 this is the paper's difference. Which window and degree suit depends on the device
(a noise-free 120 Hz capture wants two frames and a parabola, a jittery 100 Hz FASTRAK eight
frames and a line), so ``auto`` picks them per gap end and per quantity by how well each
candidate predicts the next measured frame towards the gap from the frames behind it (one-step
predictions anchored one to four frames out, averaged). The same scores give the noise of the
samples (see :class:`EndFits`), from which :mod:`mocapd.interp.noise` decides how far to trust
the velocity.

The fits are linear in the samples, and the usable samples are always a contiguous run from the
end, so each (window, degree, number of usable samples) has a fixed filter, and so has each
one-step prediction miss used to score it: the filters are computed once, and a batch of fits
and their scores is one small matrix product per row (numpy's cost per call, not arithmetic,
is what a fill pays for).

Shapes: R rows (gap ends), K+1 samples per row (index 0 = the end frame, index i = i frames
away from the gap), D channels, with channel groups choosing their fit together.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

AUTO_CANDIDATES = ((2, 2), (4, 2), (4, 1), (8, 1))
"""(window, degree) candidates of ``velocity_degree="auto"``, in order of preference on ties."""
_SCORE_SHIFTS = (1, 2, 3, 4)


@lru_cache(maxsize=16)  # asked once per fill: building the tuples costs more than the lookup
def candidates(context_frames: int, degree: int | str) -> tuple[tuple[int, int], ...]:
    """The (window, degree) fits to try. Fixed degree: the whole context, degree lowered where
    there are too few frames."""
    if degree == "auto":
        return tuple((min(k, context_frames), d) for k, d in AUTO_CANDIDATES)
    return tuple((context_frames, d) for d in range(int(degree), 0, -1))


@dataclass(frozen=True)
class _Bank:
    """Everything about a set of fits that depends only on how many samples a row has
    (m = 0..K usable beyond the end sample), computed once per (fits, K).

    ``filters`` (K+1, C + C*S, K): applied to the differences y_u - y_0 (u = 1..K) of a row with
    m usable samples, the first C rows give each fit's slope c1, the next C*S its one-step
    prediction misses (target minus prediction) at the S score anchors, zero where that anchor
    is not usable. The other arrays are per m: ``scored`` (K+1, C) how many anchors a fit was
    scored at (at least 1, a divisor), ``scorable`` (K+1, C) whether the fit has enough samples
    and was scored at all, ``first_ok`` (K+1,) the first fit with enough samples (the choice
    without scores), ``any_scorable`` (K+1,) whether any fit was scored, ``known`` (K+1,)
    whether any fit has enough samples. ``gain`` (K+1, C, 2): how white noise of the samples
    reaches each fit's slope: the sum of its squared coefficients over all samples (the end
    sample's included), and the sum of its coefficients on the other samples (the end sample's
    coefficient is minus that)."""

    filters: FloatArray
    gain: FloatArray
    scored: FloatArray
    scorable: BoolArray
    first_ok: NDArray[np.intp]
    any_scorable: BoolArray
    known: BoolArray


@lru_cache(maxsize=64)
def _bank(fits: tuple[tuple[int, int], ...], K: int) -> _Bank:
    """The filters of :class:`_Bank`. Fit c with n = min(m, window) >= degree samples has the
    least-squares filter pinv of u^1..u^degree (u = 1..n); its slope filter is pinv's first row,
    its prediction at u = -1 is sum_k (-1)^k pinv_k. A miss at anchor s (samples s+1.. behind it,
    m - s of them) is y_{s-1} - y_s - sum_u p_u (y_{s+u} - y_s), written on y_u - y_0."""
    C, S = len(fits), len(_SCORE_SHIFTS)
    filters = np.zeros((K + 1, C * (1 + S), K + 1))  # over y_0..y_K; y_0's column dropped below
    usable = np.zeros((K + 1, C), bool)
    scored = np.zeros((K + 1, C))

    def fit(m: int, window: int, degree: int) -> tuple[FloatArray, FloatArray] | None:
        n = min(m, window)
        if n < degree:
            return None
        u = np.arange(1, n + 1, dtype=np.float64)
        pinv = np.linalg.pinv(u[:, None] ** np.arange(1, degree + 1))  # (degree, n)
        return pinv[0], ((-1.0) ** np.arange(1, degree + 1)) @ pinv

    for m in range(K + 1):
        for c, (window, degree) in enumerate(fits):
            own = fit(m, window, degree)
            if own is None:
                continue
            usable[m, c] = True
            filters[m, c, 1 : len(own[0]) + 1] = own[0]
            for k, s in enumerate(_SCORE_SHIFTS):
                behind = fit(m - s, window, degree) if m >= s else None
                if behind is None:
                    continue
                p = behind[1]
                row = filters[m, C + c * S + k]
                row[s - 1] += 1.0
                row[s] -= 1.0 - p.sum()
                row[s + 1 : s + 1 + len(p)] -= p
                scored[m, c] += 1
    scorable = usable & (scored > 0)
    slopes = filters[:, :C, 1:]
    gain = np.empty((K + 1, C, 2))
    gain[..., 1] = slopes.sum(axis=-1)
    gain[..., 0] = (slopes * slopes).sum(axis=-1) + gain[..., 1] ** 2
    bank = _Bank(
        filters[:, :, 1:].copy(),
        gain,
        np.maximum(scored, 1.0),
        scorable,
        np.argmax(usable, axis=1),
        np.asarray(scorable.any(axis=1), dtype=bool),
        np.asarray(usable.any(axis=1), dtype=bool),
    )
    for a in (
        bank.filters,
        bank.gain,
        bank.scored,
        bank.scorable,
        bank.first_ok,
        bank.any_scorable,
        bank.known,
    ):
        a.setflags(write=False)
    return bank


@lru_cache(maxsize=64)
def _row_starts(R: int, rows: int, D: int) -> NDArray[np.intp]:
    """(R, D): the flat index of entry [r, 0, d] of an (R, rows, D) array (made once per shape:
    the four index operations cost more than the lookup)."""
    starts = np.arange(R)[:, None] * (rows * D) + np.arange(D)
    starts.setflags(write=False)
    return starts


@lru_cache(maxsize=64)
def _members(groups: tuple[int, ...], shifts: int) -> FloatArray:
    """(shifts * D, n_groups): sums squared misses over the anchors and the channels of a group."""
    member = np.tile(np.repeat(np.eye(len(groups)), groups, axis=0), (shifts, 1))
    member.setflags(write=False)
    return member


class EndFits(NamedTuple):
    """What :func:`end_velocities` found at each row's end (R rows, n_groups channel groups).

    ``jitter`` is the variance of white noise of one sample, summed over a group's channels,
    estimated from third differences of the samples (0 where there are too few, or where the
    fit is fixed): the one-step miss of the 2-frame parabola, y_{s-1} - 3 y_s + 3 y_{s+1} -
    y_{s+2}, is a third difference, and on white noise its variance is 20 sigma^2, while smooth
    motion leaves it near zero. ``gain`` holds the chosen fit's noise gain (the velocity's noise
    variance is jitter * gain_0) and the end sample's coefficient in it before a gap (after a
    gap it is -gain_1). ``serial`` tells noise from motion: the lag-1 correlation of those
    third differences at consecutive anchors, sum m_s m_s+1 / sum (m_s^2 + m_s+1^2) / 2 over a
    group's channels (in [-1, 1]). On white noise it is -15/20 = -0.75 (the coefficients
    (1, -3, 3, -1) against themselves shifted by one) in the limit of many channels, about
    -0.65 on average from one channel's four anchors; on smooth motion the third differences
    follow the jerk, which changes little from frame to frame: near +1. It is 1 (no evidence of
    noise) where fewer than two anchors were scored or the fit is fixed."""

    v: FloatArray
    """(R, D) velocity per frame, forward time; 0 where ``known`` is False."""
    known: BoolArray
    """(R,) whether any neighbour existed (where not, the caller falls back)."""
    jitter: FloatArray
    """(R, n_groups)"""
    gain: FloatArray
    """(R, n_groups, 2)"""
    serial: FloatArray
    """(R, n_groups)"""


NOISE_FIT = (2, 2)
"""The candidate whose one-step misses are third differences (the noise estimate)."""


def end_velocities(
    Y: FloatArray,
    valid: BoolArray,
    direction: FloatArray,
    fits: tuple[tuple[int, int], ...],
    groups: tuple[int, ...],
    select: bool,
) -> EndFits:
    """Velocity per frame at each row's end sample and the noise found there (:class:`EndFits`).

    ``Y`` (R, K+1, D) samples, ``valid`` (R, K+1) usable, contiguous from index 0;
    ``direction`` (R,) -1 for frames before a gap, +1 after. ``groups`` splits D into channel
    groups (sizes) that share one choice of fit. With ``select`` the fit with the smallest
    one-step prediction error wins, and the noise is estimated when the first fit is
    ``NOISE_FIT``; without, the first fit with enough samples, and no noise estimate.
    """
    R, K1, _ = Y.shape
    bank = _bank(fits, K1 - 1)
    C = len(fits)
    count = np.add.reduce(valid[:, 1:], axis=1)  # (ndarray.sum without its Python wrapper)
    # one product per row: every fit's slope and every score anchor's miss at once
    out = bank.filters[count] @ (Y[:, 1:] - Y[:, :1])  # (R, C + C*S, D)
    known = bank.known[count]
    if not select:
        first = bank.first_ok[count]
        v = out[np.arange(R), first] * direction[:, None]
        gain = bank.gain[count, first][:, None].repeat(len(groups), axis=1)
        none = np.zeros(gain.shape[:2])
        return EndFits(np.where(known[:, None], v, 0.0), known, none, gain, none + 1.0)
    miss = out[:, C:].reshape(R * C, -1)  # (R C, S*D)
    # one 2-D product (on a stack, matmul makes one BLAS call per row)
    gerr = ((miss * miss) @ _members(groups, len(_SCORE_SHIFTS))).reshape(R, C, -1)
    gerr /= bank.scored[count][..., None]
    scorable = bank.scorable[count]
    jitter = np.where(scorable[:, :1], gerr[:, 0] / 20, 0.0)
    if fits[0] == NOISE_FIT:
        serial = _serial(out[:, C : C + len(_SCORE_SHIFTS)], groups)
    else:
        jitter[:] = 0.0
        serial = np.ones(jitter.shape)
    gerr = np.where(scorable[..., None], gerr, np.inf)  # (R, C, n_groups)
    best = np.where(
        bank.any_scorable[count][:, None], gerr.argmin(axis=1), bank.first_ok[count][:, None]
    )
    choice = best.repeat(groups, axis=1)  # (R, D) (the methods skip numpy's Python wrappers)
    # out[r, choice[r, d], d] as one flat gather (take_along_axis builds index grids in Python)
    D = out.shape[2]
    v = out.take(_row_starts(*out.shape) + choice * D) * direction[:, None]
    gain = bank.gain.reshape(-1, 2).take(count[:, None] * C + best, axis=0)  # (R, n_groups, 2)
    return EndFits(np.where(known[:, None], v, 0.0), known, jitter, gain, serial)


def _serial(miss: FloatArray, groups: tuple[int, ...]) -> FloatArray:
    """``EndFits.serial`` (R, n_groups) from the noise fit's misses (R, S, D) at the S anchors
    (zero where an anchor was not usable, so such pairs add nothing): sum m_s m_s+1 over
    sum (m_s^2 + m_s+1^2) / 2, each sum over the consecutive pairs and a group's channels (one
    product with the group matrix each: ``sum(axis=...)`` costs more on these small arrays)."""
    R = len(miss)
    members = _members(groups, miss.shape[1] - 1)
    lag = (miss[:, :-1] * miss[:, 1:]).reshape(R, -1) @ members
    sq = miss * miss
    pairs = (sq[:, :-1] + sq[:, 1:]).reshape(R, -1) @ members
    pairs *= 0.5
    return np.divide(lag, pairs, out=np.ones_like(lag), where=pairs > 0)
