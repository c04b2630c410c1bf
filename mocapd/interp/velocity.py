"""End velocities of a gap, estimated from several measured frames on each side.

The paper takes each end tangent from one neighbouring frame (P0 - P0'), which is noisy on
short gaps. Here a polynomial through the gap's end sample is fitted by least squares to up to K
contiguous measured frames beyond it; its slope at the end is the velocity. With K = 1 and
degree 1 this is exactly the paper's one-frame difference.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def end_velocity(
    samples: FloatArray, valid: BoolArray, direction: int, degree: int
) -> tuple[FloatArray, BoolArray]:
    """Slope per frame at the end sample.

    ``samples`` (G, K+1, D): index 0 is the gap's end frame, index k the frame k steps away from
    the gap (``direction`` = -1 before the gap, +1 after it). ``valid`` (G, K+1) marks usable
    samples (index 0 always). The fit is y - y_0 = c1 x + ... + c_d x^d over the valid samples
    (x = direction * k, in frames), so the end value itself is honoured exactly; the degree drops
    where fewer samples exist. Returns the velocity (G, D), d y / d frame in forward time, and
    whether any neighbour existed (where not, the velocity is 0 and the caller falls back).
    """
    G, K1, D = samples.shape
    x = direction * np.arange(K1, dtype=np.float64)
    y = samples - samples[:, :1]
    w = valid.astype(np.float64)
    w[:, 0] = 0.0  # the end sample carries no information beyond the constraint
    count = w.sum(axis=1)
    vel = np.zeros((G, D))
    eff = np.minimum(count, degree).astype(np.intp)
    for deg in range(1, degree + 1):
        use = eff == deg
        if not use.any():
            continue
        X = x[:, None] ** np.arange(1, deg + 1)[None, :]  # (K+1, deg)
        Wu = w[use]
        XtWX = np.einsum("gk,ki,kj->gij", Wu, X, X)
        XtWy = np.einsum("gk,ki,gkd->gid", Wu, X, y[use])
        vel[use] = np.linalg.solve(XtWX, XtWy)[:, 0, :]
    return vel, count > 0
