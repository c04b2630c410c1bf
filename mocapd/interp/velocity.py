"""End velocities of gaps, estimated from several measured frames beyond each end.

The paper takes each end tangent from one neighbouring frame (P0 - P0'), which is noisy on
short gaps and wrong on jittery devices. Here a polynomial anchored at the gap's end sample,
y - y_end = c1 u + ... + c_d u^d (u = frames away from the gap), is fitted by least squares to
the measured frames beyond the end; c1 (with the sign of time) is the velocity. With one frame
and degree 1 this is the paper's difference. Which window and degree suit depends on the device
(a noise-free 120 Hz capture wants two frames and a parabola, a jittery 100 Hz FASTRAK eight
frames and a line), so ``auto`` picks them per gap end and per quantity by how well each
candidate predicts the next measured frame towards the gap from the frames behind it (one-step
predictions anchored one to four frames out, averaged).

The fits are linear in the samples, and the usable samples are always a contiguous run from the
end, so each (window, degree, number of usable samples) has a fixed filter: the filters are
computed once and a batch of fits is a few small matrix products.

Shapes: R rows (gap ends), K+1 samples per row (index 0 = the end frame, index i = i frames
away from the gap), D channels, with channel groups choosing their fit together.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

AUTO_CANDIDATES = ((2, 2), (4, 1), (8, 1))
"""(window, degree) candidates of ``velocity_degree="auto"``, in order of preference on ties."""
_SCORE_SHIFTS = (1, 2, 3, 4)


def candidates(context_frames: int, degree: int | str) -> tuple[tuple[int, int], ...]:
    """The (window, degree) fits to try. Fixed degree: the whole context, degree lowered where
    there are too few frames."""
    if degree == "auto":
        return tuple((min(k, context_frames), d) for k, d in AUTO_CANDIDATES)
    return tuple((context_frames, d) for d in range(int(degree), 0, -1))


@lru_cache(maxsize=64)
def _filters(fits: tuple[tuple[int, int], ...], K: int) -> tuple[FloatArray, FloatArray]:
    """For each fit (C of them) and m = 0..K usable samples (u = 1..min(m, window)): the filter
    giving c1 (slope in u) and the one giving the prediction at u = -1, both (C, K+1, K),
    applied to y_u - y_0. Rows with too few samples for the degree are zero (the caller marks
    those fits infeasible)."""
    slope = np.zeros((len(fits), K + 1, K))
    predict = np.zeros((len(fits), K + 1, K))
    for c, (window, degree) in enumerate(fits):
        for m in range(K + 1):
            n = min(m, window)
            if n < degree:
                continue
            u = np.arange(1, n + 1, dtype=np.float64)
            pinv = np.linalg.pinv(u[:, None] ** np.arange(1, degree + 1))  # (degree, n)
            slope[c, m, :n] = pinv[0]
            predict[c, m, :n] = ((-1.0) ** np.arange(1, degree + 1)) @ pinv
    slope.setflags(write=False)
    predict.setflags(write=False)
    return slope, predict


def end_velocities(
    Y: FloatArray,
    valid: BoolArray,
    direction: FloatArray,
    fits: tuple[tuple[int, int], ...],
    groups: tuple[int, ...],
    select: bool,
) -> tuple[FloatArray, BoolArray]:
    """Velocity per frame (R, D) at each row's end sample (forward time), and whether any
    neighbour existed (where not, the velocity is 0 and the caller falls back).

    ``Y`` (R, K+1, D) samples, ``valid`` (R, K+1) usable, contiguous from index 0;
    ``direction`` (R,) -1 for frames before a gap, +1 after. ``groups`` splits D into channel
    groups (sizes) that share one choice of fit. With ``select`` the fit with the smallest
    one-step prediction error wins; without, the first fit with enough samples.
    """
    R, K1, _ = Y.shape
    K = K1 - 1
    slope, predict = _filters(fits, K)
    windows = np.array([w for w, _ in fits])[:, None]
    degrees = np.array([d for _, d in fits])[:, None]
    count = valid[:, 1:].sum(axis=1)
    ok_all = np.minimum(count, windows) >= degrees  # (C, R)
    # one (C, K) @ (K, D) product per row: the C fits' filters against the row's differences
    per_row = slope[:, count].transpose(1, 0, 2) @ (Y[:, 1:] - Y[:, :1])  # (R, C, D)
    vel_all = direction[None, :, None] * per_row.transpose(1, 0, 2)  # (C, R, D)
    known = ok_all.any(axis=0)
    first_ok = np.argmax(ok_all, axis=0)
    if not select:
        v = vel_all[first_ok, np.arange(R)]
        return np.where(known[:, None], v, 0.0), known
    shifts = np.array(_SCORE_SHIFTS)
    S = len(shifts)
    pad = np.concatenate([Y, np.repeat(Y[:, -1:], S, axis=1)], axis=1)
    ahead = shifts[:, None] + np.arange(1, K + 1)  # (S, K): the samples behind each anchor
    dY = (pad[:, ahead] - pad[:, shifts][:, :, None]).transpose(1, 0, 2, 3)  # (S, R, K, D)
    target = (pad[:, shifts - 1] - pad[:, shifts]).transpose(1, 0, 2)  # (S, R, D)
    m = np.maximum(count[None] - shifts[:, None], 0)  # (S, R)
    usable = (count[None, None] >= shifts[None, :, None]) & (
        np.minimum(m[None], windows[:, :, None]) >= degrees[:, :, None]
    )  # (C, S, R)
    pred = predict[:, m].transpose(1, 2, 0, 3) @ dY  # (S, R, C, D)
    miss = np.where(usable.transpose(1, 2, 0)[..., None], target[:, :, None] - pred, 0.0)
    sq = (miss * miss).sum(axis=0)  # (R, C, D)
    member = np.repeat(np.eye(len(groups)), groups, axis=0)  # (D, n_groups)
    n = usable.sum(axis=1).T  # (R, C)
    gsq = (sq @ member).transpose(1, 0, 2)  # (C, R, n_groups)
    gerr = np.where((ok_all & (n.T > 0))[..., None], gsq / np.maximum(n.T, 1)[..., None], np.inf)
    scorable = np.isfinite(gerr).any(axis=0)  # (R, n_groups)
    best = np.where(scorable, np.argmin(gerr, axis=0), first_ok[:, None])
    choice = np.repeat(best, groups, axis=1)  # (R, D)
    v = np.take_along_axis(vel_all, choice[None], axis=0)[0]
    return np.where(known[:, None], v, 0.0), known
