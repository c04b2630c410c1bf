"""How far end velocities are trusted on noisy samples (mocapd.interp.noise)."""

from __future__ import annotations

import numpy as np
import pytest

from mocapd.interp.noise import (
    JOINT_WINDOW,
    SMOOTH_WINDOWS,
    noise_aware_velocities,
    smooth_window,
    through_both_sides,
    toward_chord,
    toward_end_accelerations,
    window_serial,
)


def test_toward_chord_keeps_clean_velocities_and_removes_departures_within_the_noise() -> None:
    chord = np.array([[1.0, 0.0, 0.0]])
    v = np.array([[1.0, 2.0, 0.0]])  # departure |v - c|^2 = 4
    np.testing.assert_allclose(toward_chord(v, chord, np.array([0.0]), 5.0), v)
    np.testing.assert_allclose(toward_chord(v, chord, np.array([0.8]), 5.0), chord)
    np.testing.assert_allclose(toward_chord(v, chord, np.array([0.4]), 5.0), [[1.0, 1.0, 0.0]])
    # no departure: the chord, whatever the noise
    np.testing.assert_allclose(toward_chord(chord, chord, np.array([0.0]), 5.0), chord)


def _gaps(values: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Samples W (G, 2, K+1, 3) of gaps whose start frame is time 0 and end frame ``steps``,
    from ``values(time)`` (G, times, 3) given at times -10 .. steps + 10."""
    K = 10
    before = values[:, K::-1]  # index u = u frames before the start frame
    after = values[:, K + steps :]
    W = np.stack([before, after], axis=1)
    return W, np.ones(W.shape[:3], bool)


def test_joint_fit_averages_the_noise_of_both_sides_on_short_gaps() -> None:
    # constant velocity under white noise: the joint cubic's velocities scatter less about the
    # truth than the one-sided ones they replace (k = 0: nothing shrunk, only the joint fit)
    rng = np.random.default_rng(8)
    G, steps = 3000, 3
    time = np.arange(-10, steps + 11, dtype=np.float64)
    truth = 0.5 * time[None, :, None] * np.ones((G, 1, 3))
    W, valid = _gaps(truth + rng.normal(scale=0.1, size=truth.shape), steps)
    one_sided = 0.5 + rng.normal(scale=0.3, size=(G, 2, 3))  # stand-ins: only replaced
    jitter = np.full((G, 2), 3 * 0.1**2)
    gain = np.zeros((G, 2, 2))
    known = np.ones((G, 2), bool)
    s = np.full(G, float(steps))
    chord = (W[:, 1, 0] - W[:, 0, 0]) / s[:, None]
    v = noise_aware_velocities(W, valid, s, one_sided, chord, jitter, gain, known, 0.0, 5)
    assert abs(v.mean() - 0.5) < 0.01
    assert v.std() < 0.1  # the stand-ins scatter by 0.3
    # without joint fits the one-sided velocities are kept
    kept = noise_aware_velocities(W, valid, s, one_sided, chord, jitter, gain, known, 0.0, None)
    np.testing.assert_array_equal(kept, one_sided)
    # too few samples for the cubic: kept too
    short = valid.copy()
    short[:, :, 2:] = False
    assert JOINT_WINDOW >= 2
    few = noise_aware_velocities(W, short, s, one_sided, chord, jitter, gain, known, 0.0, 5)
    np.testing.assert_array_equal(few, one_sided)


def test_joint_fit_on_longer_gaps_only_where_a_cubic_fits_within_the_noise() -> None:
    # 4 missing frames (over ALWAYS_JOINT): fast oscillation that no cubic follows, with tiny
    # noise, keeps the one-sided velocities; the same with noise as large as the misfit takes
    # the joint fit
    rng = np.random.default_rng(9)
    G, steps = 50, 5
    time = np.arange(-10, steps + 11, dtype=np.float64)
    wave = np.sin(time / 1.5)[None, :, None] * np.ones((G, 1, 3))
    W, valid = _gaps(wave, steps)
    one_sided = rng.normal(size=(G, 2, 3))
    gain = np.zeros((G, 2, 2))
    known = np.ones((G, 2), bool)
    s = np.full(G, float(steps))
    chord = (W[:, 1, 0] - W[:, 0, 0]) / s[:, None]
    args = (gain, known, 0.0, 5)
    quiet = noise_aware_velocities(W, valid, s, one_sided, chord, np.full((G, 2), 1e-8), *args)
    np.testing.assert_array_equal(quiet, one_sided)
    loud = noise_aware_velocities(W, valid, s, one_sided, chord, np.full((G, 2), 10.0), *args)
    assert not np.isclose(loud, one_sided).any()


def test_window_serial_is_the_mean_over_both_ends_and_all_groups() -> None:
    serial = np.array(
        [
            [[-0.75, -0.75, -0.75], [-0.75, -0.75, -0.75]],  # white noise everywhere
            [[-0.75, -0.75, 1.0], [-0.75, -0.75, -0.75]],  # one quantity smooth
            [[0.9, 0.8, 1.0], [0.9, 0.95, 1.0]],  # smooth motion
        ]
    )
    np.testing.assert_allclose(window_serial(serial), [-0.75, -0.75 + 1.75 / 6, 0.925])


@pytest.mark.parametrize("window", [2, 3])
def test_through_both_sides_is_exact_on_its_polynomial(window: int) -> None:
    # window + 1 samples each side determine the polynomial of degree 2 window + 1: its values
    # inside the gap are the polynomial's own
    rng = np.random.default_rng(11)
    G, steps, degree = 20, 6, 2 * window + 1
    c = rng.normal(size=(G, degree + 1, 1))
    time = np.arange(-10, steps + 11, dtype=np.float64)[None, :, None] / 8
    poly = sum(c[:, k : k + 1] * time**k for k in range(degree + 1))
    W, _ = _gaps(np.repeat(poly, 2, axis=2), steps)
    t = np.broadcast_to(np.arange(1, steps) / steps, (G, steps - 1))
    want = poly[:, 11 : 10 + steps].repeat(2, axis=2)
    got = through_both_sides(W, np.full(G, float(steps)), t, window)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_smooth_window_is_the_short_one_on_gaps_of_up_to_two_frames() -> None:
    short, long = SMOOTH_WINDOWS
    got = smooth_window(np.array([2.0, 3.0, 4.0, 11.0]))
    np.testing.assert_array_equal(got, [short, short, long, long])


def _hermite(
    y0: np.ndarray, y1: np.ndarray, v0: np.ndarray, v1: np.ndarray, L: float, t: np.ndarray
) -> np.ndarray:
    """The cubic Hermite curve (T, D) from y0 to y1 with rates v0, v1 per frame over L steps."""
    t = t[:, None]
    return (
        (2 * t**3 - 3 * t**2 + 1) * y0
        + (t**3 - 2 * t**2 + t) * L * v0
        + (-2 * t**3 + 3 * t**2) * y1
        + (t**3 - t**2) * L * v1
    )


@pytest.mark.parametrize("steps", [12, 31, 41])
def test_toward_end_accelerations_is_the_quintic_hermite_at_full_weight(steps: int) -> None:
    # end samples, rates and samples beyond whose second differences are given accelerations:
    # at full weight the cubic plus the change is the quintic Hermite curve meeting them
    rng = np.random.default_rng(4)
    y = rng.normal(size=(2, 3))
    v = rng.normal(scale=0.05, size=(2, 3))
    acc = rng.normal(scale=0.01, size=(2, 3))
    W = np.zeros((1, 2, 3, 3))
    W[0, :, 0] = y
    W[0, :, 1] = y  # y_s0 - 2 y_s1 + y_s2 = acc_s with y_s1 = y_s0, y_s2 = y_s0 + acc_s
    W[0, :, 2] = y + acc
    T = steps - 1
    t = np.arange(1, T + 1) / steps
    cubic = _hermite(y[0], y[1], v[0], v[1], steps, t)
    L = float(steps)
    bent = (
        cubic + toward_end_accelerations(W[:, :, :3], W[:, :, 0], v[None], np.array([L]), T, 1.0)[0]
    )
    tt = t[:, None]
    quintic = (
        (1 - 10 * tt**3 + 15 * tt**4 - 6 * tt**5) * y[0]
        + (tt - 6 * tt**3 + 8 * tt**4 - 3 * tt**5) * L * v[0]
        + (tt**2 - 3 * tt**3 + 3 * tt**4 - tt**5) / 2 * L**2 * acc[0]
        + (tt**3 - 2 * tt**4 + tt**5) / 2 * L**2 * acc[1]
        + (-4 * tt**3 + 7 * tt**4 - 3 * tt**5) * L * v[1]
        + (10 * tt**3 - 15 * tt**4 + 6 * tt**5) * y[1]
    )
    np.testing.assert_allclose(bent, quintic, atol=1e-10)
    # a part of the way: the same fraction of the change; none at all on a parabola, which
    # the cubic already follows with its own accelerations
    half = toward_end_accelerations(W[:, :, :3], W[:, :, 0], v[None], np.array([L]), T, 0.5)[0]
    np.testing.assert_allclose(cubic + half, (cubic + quintic) / 2, atol=1e-10)
    c = np.array([1.0, -2.0, 0.5])
    u = np.arange(-3.0, steps + 4)[:, None]  # frames from the start frame
    p = 0.3 + 0.02 * u - 0.004 * c * u**2
    Wq = np.stack([p[3:0:-1], p[3 + steps : 6 + steps]])[None]  # (1, 2, 3, 3)
    rates = np.stack([0.02 - 0.008 * c * 0, 0.02 - 0.008 * c * steps])[None]
    np.testing.assert_allclose(
        toward_end_accelerations(Wq[:, :, :3], Wq[:, :, 0], rates, np.array([L]), T, 1.0),
        0.0,
        atol=1e-12,
    )
