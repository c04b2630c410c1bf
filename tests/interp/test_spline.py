"""The spline through both sides of a gap (mocapd/interp/spline.py) against scipy's
CubicSpline, and a root's filled position on smooth motion: the spline's, to rounding."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from mocapd.emulator.motion import generated_arm
from mocapd.interp import FillSettings, Skeleton, fill_gaps
from mocapd.interp.spline import spline_through


def test_filter_is_scipys_not_a_knot_spline() -> None:
    rng = np.random.default_rng(1)
    K1, G, D, T = 11, 4, 2, 10
    Y = rng.normal(size=(G, 2, K1, D))
    valid = np.ones((G, 2, K1), bool)
    valid[1, 0, 5:] = False
    valid[2, 1, 2:] = False
    valid[3, 1, 1:] = False  # one sample after the gap: too few
    steps = np.array([3.0, 6.0, 11.0, 4.0])
    got, ok = spline_through(Y, valid, steps, T)
    np.testing.assert_array_equal(ok, [True, True, True, False])
    for g in range(3):
        m0, m1 = valid[g].sum(axis=1)
        x = np.concatenate([-np.arange(m0)[::-1], steps[g] + np.arange(m1)])
        y = np.concatenate([Y[g, 0, :m0][::-1], Y[g, 1, :m1]])
        u = np.minimum(np.arange(1, T + 1), steps[g] - 1)
        np.testing.assert_allclose(got[g], CubicSpline(x, y)(u), atol=1e-12)


@pytest.mark.parametrize("gap", [2, 5, 10])
def test_root_position_on_smooth_motion_is_the_spline_through_its_neighbours(gap: int) -> None:
    # gaps of up to short_gap_frames; longer ones keep the cubic from the fitted end rates
    m = generated_arm(seconds=3.0, rate_hz=120.0, n_stations=3, seed=4)
    F = m.positions.shape[0]
    miss = np.zeros((F, 3), bool)
    s = 100
    miss[s : s + gap, 0] = True
    got = fill_gaps(
        m.positions, m.rotations, miss, Skeleton.from_parents(m.stations, m.parents), FillSettings()
    )
    known = np.r_[s - 10 : s, s + gap : s + gap + 10]
    want = CubicSpline(known, m.positions[known, 0])(np.arange(s, s + gap))
    np.testing.assert_allclose(got.positions[s : s + gap, 0], want, atol=1e-9)


def test_longer_root_gaps_keep_the_cubic() -> None:
    m = generated_arm(seconds=3.0, rate_hz=120.0, n_stations=3, seed=4)
    F, s, gap = m.positions.shape[0], 100, 20
    miss = np.zeros((F, 3), bool)
    miss[s : s + gap, 0] = True
    sk = Skeleton.from_parents(m.stations, m.parents)
    got = fill_gaps(m.positions, m.rotations, miss, sk, FillSettings())
    plain = fill_gaps(m.positions, m.rotations, miss, sk, FillSettings(short_gap_frames=None))
    np.testing.assert_array_equal(got.positions[:, 0], plain.positions[:, 0])
