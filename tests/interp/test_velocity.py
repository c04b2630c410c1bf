"""End-velocity estimation from several context frames, and its automatic choice of fit."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mocapd.interp.velocity import candidates, end_velocities


def _side(values: np.ndarray, direction: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples of one gap end: index i = i frames away from the gap."""
    Y = values[None, :, None]
    return Y, np.ones(Y.shape[:2], bool), np.array([direction])


@settings(max_examples=100)
@given(
    a=st.floats(-10, 10),
    b=st.floats(-10, 10),
    c=st.floats(-1, 1),
    direction=st.sampled_from([-1.0, 1.0]),
    window=st.integers(2, 10),
)
def test_degree_two_fit_is_exact_on_a_parabola(
    a: float, b: float, c: float, direction: float, window: int
) -> None:
    # y(time) = a + b time + c time^2 with the gap end at time 0
    time = direction * np.arange(11)
    Y, valid, d = _side(a + b * time + c * time**2, direction)
    v, known, *_ = end_velocities(Y, valid, d, ((window, 2),), (1,), select=False)
    assert known[0]
    assert abs(v[0, 0] - b) < 1e-8 * (1 + abs(b) + abs(c) * 100)


def test_one_frame_degree_one_is_the_papers_difference() -> None:
    y = np.array([5.0, 3.0, 2.0, 7.0])  # end sample then frames further from the gap
    for direction in (-1.0, 1.0):
        Y, valid, d = _side(y, direction)
        v, *_ = end_velocities(Y, valid, d, candidates(1, 1), (1,), select=False)
        # before a gap: P0 - P0' (forward time); after it: P3' - P3
        assert v[0, 0] == (y[0] - y[1]) * -direction


def test_no_neighbour_is_reported_unknown() -> None:
    Y = np.array([[[1.0], [2.0], [3.0]]])
    valid = np.array([[True, False, False]])
    v, known, *_ = end_velocities(Y, valid, np.array([1.0]), candidates(2, "auto"), (1,), True)
    assert not known[0] and v[0, 0] == 0.0


def test_invalid_samples_are_not_used() -> None:
    time = -np.arange(11.0)
    y = 2.0 * time
    y[4:] = 1e6  # beyond a missing frame: must not count
    Y = y[None, :, None]
    valid = np.ones((1, 11), bool)
    valid[0, 4:] = False
    v, *_ = end_velocities(Y, valid, np.array([-1.0]), candidates(10, 1), (1,), select=False)
    assert abs(v[0, 0] - 2.0) < 1e-12


def test_auto_prefers_a_short_parabola_on_smooth_curved_motion() -> None:
    time = -np.arange(11.0) / 120
    y = np.sin(2 * np.pi * 3.0 * time + 0.4)  # fast, noise-free, strongly curved
    Y, valid, d = _side(y, -1.0)
    v, *_ = end_velocities(Y, valid, d, candidates(10, "auto"), (1,), select=True)
    exact = 2 * np.pi * 3.0 * np.cos(0.4) / 120
    fits = [end_velocities(Y, valid, d, (f,), (1,), False)[0][0, 0] for f in candidates(10, "auto")]
    errors = np.abs(np.array(fits) - exact)
    assert abs(v[0, 0] - exact) == errors.min()


def test_auto_prefers_a_long_line_on_jittery_motion() -> None:
    rng = np.random.default_rng(5)
    time = -np.arange(11.0)
    truth = 0.3 * time
    exact_slope = 0.3
    wins = 0
    for _ in range(50):
        Y, valid, d = _side(truth + rng.normal(scale=0.5, size=11), -1.0)
        v, *_ = end_velocities(Y, valid, d, candidates(10, "auto"), (1,), select=True)
        short, *_ = end_velocities(Y, valid, d, ((2, 2),), (1,), select=False)
        wins += abs(v[0, 0] - exact_slope) < abs(short[0, 0] - exact_slope)
    assert wins > 35


def test_groups_choose_together_and_channels_are_independent_otherwise() -> None:
    rng = np.random.default_rng(1)
    time = -np.arange(11.0)
    smooth = np.sin(time / 3)
    noisy = time + rng.normal(scale=0.5, size=11)
    Y = np.stack([smooth, noisy], -1)[None]
    valid = np.ones((1, 11), bool)
    fits = candidates(10, "auto")
    apart, *_ = end_velocities(Y, valid, np.array([-1.0]), fits, (1, 1), True)
    alone = [
        end_velocities(Y[..., k : k + 1], valid, np.array([-1.0]), fits, (1,), True)[0]
        for k in range(2)
    ]
    np.testing.assert_allclose(apart[0], [alone[0][0, 0], alone[1][0, 0]])
    together, *_ = end_velocities(Y, valid, np.array([-1.0]), fits, (2,), True)
    per_fit = np.stack(
        [end_velocities(Y, valid, np.array([-1.0]), (f,), (2,), False)[0][0] for f in fits]
    )
    assert any(np.allclose(together[0], row) for row in per_fit)


def test_jitter_is_the_noise_variance_of_white_noise_and_zero_on_a_parabola() -> None:
    rng = np.random.default_rng(3)
    time = -np.arange(11.0)
    rows = 4000
    parabola = 2.0 + 0.5 * time + 0.03 * time**2
    Y = (parabola + rng.normal(scale=0.2, size=(rows, 11)))[..., None]
    valid = np.ones((rows, 11), bool)
    d = -np.ones(rows)
    got = end_velocities(Y, valid, d, candidates(10, "auto"), (1,), True)
    assert abs(got.jitter.mean() / 0.2**2 - 1) < 0.05
    clean = end_velocities(
        parabola[None, :, None], valid[:1], d[:1], candidates(10, "auto"), (1,), True
    )
    assert clean.jitter[0, 0] < 1e-20
    # a fixed fit gives no noise estimate
    fixed = end_velocities(Y[:5], valid[:5], d[:5], candidates(10, 1), (1,), False)
    assert (fixed.jitter == 0).all()


def test_gain_gives_the_noise_variance_of_the_velocity() -> None:
    rng = np.random.default_rng(4)
    rows = 20000
    Y = rng.normal(size=(rows, 11, 1))
    valid = np.ones((rows, 11), bool)
    d = -np.ones(rows)  # the frames before a gap
    for fit in ((2, 2), (4, 1), (8, 1)):
        got = end_velocities(Y, valid, d, (fit,), (1,), False)
        assert abs(got.v[:, 0].var() / got.gain[0, 0, 0] - 1) < 0.05
        # gain_1: the end sample's coefficient in the velocity before a gap
        assert abs(np.mean(got.v[:, 0] * Y[:, 0, 0]) - got.gain[0, 0, 1]) < 0.05


def test_serial_tells_white_noise_from_smooth_motion() -> None:
    # third differences of white noise: lag-1 correlation -15/20 = -0.75 (a row's estimate
    # from four anchors is biased towards 0: about -0.65 on average); of smooth motion (here a
    # slow sine, whose jerk changes little from frame to frame): near +1
    rng = np.random.default_rng(5)
    rows = 4000
    valid = np.ones((rows, 11), bool)
    d = -np.ones(rows)
    fits = candidates(10, "auto")
    noise = end_velocities(rng.normal(size=(rows, 11, 2)), valid, d, fits, (2,), True)
    assert -0.75 < noise.serial.mean() < -0.6
    pooled = end_velocities(rng.normal(size=(rows, 11, 200)), valid, d, fits, (200,), True)
    assert abs(pooled.serial.mean() + 0.75) < 0.01  # many channels: the limit
    assert ((noise.serial >= -1) & (noise.serial <= 1)).all()
    time = -np.arange(11.0)
    phase = rng.uniform(0, 2 * np.pi, size=(rows, 1))
    wave = np.sin(0.2 * time + phase)[..., None]
    smooth = end_velocities(wave, valid, d, fits, (1,), True)
    assert smooth.serial.min() > 0 and smooth.serial.mean() > 0.9  # low where the jerk is 0
    # two samples beyond the end: no anchor pair, no evidence of noise; a fixed fit likewise
    few = valid.copy()
    few[:, 3:] = False
    short = end_velocities(rng.normal(size=(rows, 11, 1)), few, d, fits, (1,), True)
    assert (short.serial == 1).all()
    Y = rng.normal(size=(5, 11, 1))
    fixed = end_velocities(Y, valid[:5], d[:5], candidates(10, 1), (1,), False)
    assert (fixed.serial == 1).all()
