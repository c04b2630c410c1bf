"""How far end velocities are trusted on noisy samples (mocapd.interp.noise)."""

from __future__ import annotations

import numpy as np
import pytest

from mocapd.interp.noise import (
    SMOOTH_WINDOWS,
    noise_aware_velocities,
    one_sided_variance,
    smooth_window,
    through_both_sides,
    toward_chord,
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


def test_noise_aware_velocities_shrink_by_the_one_sided_variance() -> None:
    # the shrink with the variance white noise of the given jitter brings through each fit's
    # filter (written out from the filter's coefficients); k = 0 keeps the velocities
    rng = np.random.default_rng(8)
    G, steps = 40, 4
    v = rng.normal(size=(G, 2, 3))
    chord = rng.normal(size=(G, 3))
    jitter = rng.uniform(0.01, 1.0, size=(G, 2))
    gain = np.stack([np.full((G, 2), 0.5), np.full((G, 2), -0.7)], axis=-1)
    s = np.full(G, float(steps))
    var = jitter * (0.5 + (-0.7 + 1 / steps) ** 2 - 0.49 + 1 / steps**2)
    np.testing.assert_allclose(one_sided_variance(jitter, gain, s), var)
    got = noise_aware_velocities(s, v, chord, jitter, gain, 5.0)
    np.testing.assert_allclose(got, toward_chord(v, chord[:, None], var, 5.0))
    np.testing.assert_array_equal(noise_aware_velocities(s, v, chord, jitter, gain, 0.0), v)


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
