"""A filled run meets the measured samples at both ends: its first and last step are the steps
the motion beside the gap shows, on smooth and on noisy motion, synthetic and real."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from recordings import recordings

from mocapd.emulator.motion import Motion, generated_arm
from mocapd.interp import FillSettings, Skeleton, fill_gaps

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
NEAR = 3
"""Measured frames beyond each gap end whose steps the edge step is held to."""


def _edge_steps(P: np.ndarray, s: int, e: int) -> tuple[np.ndarray, np.ndarray]:
    """The fill's first and last step (2,) of a gap s+1..e-1 of one station's positions (F, 3),
    and the largest measured step (2,) within NEAR frames beyond each end."""
    steps = np.linalg.norm(np.diff(P, axis=0), axis=-1)
    edge = np.array([steps[s], steps[e - 1]])
    near = np.array([steps[s - NEAR : s].max(), steps[e : e + NEAR].max()])
    return edge, near


def _root_line(F: int, noise: float, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One sensor moving at 2.2 mm/frame along a line (cm), with white noise of ``noise`` cm
    on each axis, and its orientation with white noise of ``noise`` rad about each axis."""
    rng = np.random.default_rng(seed)
    truth = np.zeros((F, 1, 3))
    truth[:, 0, 0] = 0.2 * np.arange(F)
    truth[:, 0, 1] = 0.1 * np.arange(F)
    P = truth + rng.normal(scale=noise, size=truth.shape)
    w = rng.normal(scale=noise, size=(F, 3))
    K = np.zeros((F, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K = K - K.swapaxes(-1, -2)
    R = np.linalg.qr(np.eye(3) + K)[0]  # a small turn (Q of I + K: orthonormal, near I + K)
    R *= np.sign(np.einsum("fii->fi", R))[:, None, :]  # columns kept near the identity's
    return truth, P, R[:, None]


@pytest.mark.parametrize(("gap", "median_mm"), [(2, 0.35), (5, 0.2), (10, 0.2)])
def test_noisy_fill_starts_and_ends_at_the_samples_with_the_motions_step(
    gap: int, median_mm: float
) -> None:
    # white noise of 1 mm on a steady 2.2 mm/frame: a curve that leaves the end sample for a
    # fit's value jumps by the sample's noise at the edge (5-frame gaps: median 0.33 mm off the
    # true step, up to 2.4 mm); through the sample, with the velocity the fits estimate, the
    # first and last steps stay close to the true step (a 2-frame fill is nearly the chord
    # between two noisy samples: its steps carry their noise)
    F = 4000
    truth, P, R = _root_line(F, 0.1, 5)
    miss = np.zeros((F, 1), bool)
    starts = np.arange(20, F - 40, 30 + gap)
    for s in starts:
        miss[s : s + gap] = True
    got = fill_gaps(P, R, miss, Skeleton.from_parents((1,), {}), FillSettings())
    true_step = float(np.linalg.norm(truth[1, 0] - truth[0, 0]))
    off = []
    for s in starts:
        edge, _ = _edge_steps(got.positions[:, 0], s - 1, s + gap)
        off.extend(np.abs(edge - true_step).tolist())
    assert np.median(off) * 10 < median_mm
    assert max(off) * 10 < 1.2


def test_smooth_fill_edge_steps_are_the_motions_own() -> None:
    # noise-free smooth motion of a chain: every first and last step of a fill within 5 % of
    # the true step there (and every station, child or root)
    m = generated_arm(seconds=4.0, rate_hz=120.0, n_stations=3, seed=2)
    F = m.positions.shape[0]
    sk = Skeleton.from_parents(m.stations, m.parents)
    for gap, stations in ((2, [0]), (5, [2]), (10, [1, 2]), (20, [0, 1, 2])):
        miss = np.zeros((F, 3), bool)
        starts = np.arange(30, F - 60, 50)
        for s in starts:
            miss[s : s + gap, stations] = True
        got = fill_gaps(m.positions, m.rotations, miss, sk, FillSettings())
        for j in stations:
            for s in starts:
                edge, _ = _edge_steps(got.positions[:, j], s - 1, s + gap)
                true, _ = _edge_steps(m.positions[:, j], s - 1, s + gap)
                np.testing.assert_allclose(edge, true, rtol=0.05, atol=1e-4)


def _real(name: str) -> list[Motion]:
    return recordings(DATA, name)


@pytest.mark.parametrize("name", ["cmu-bvh", "fastrak-wrist", "ktk"])
def test_real_fill_edge_steps_are_no_larger_than_the_measured_ones_beside(name: str) -> None:
    # gaps of 2-20 frames of every station: the fill's first and last steps against the largest
    # measured step within 3 frames beyond either end (FASTRAK drops samples, so its steps
    # beside one end vary by whole frames). Motion speeds up and slows down, so a fill may step
    # somewhat more, but not jump: at most 2x anywhere, and the median below
    rng = np.random.default_rng(7)
    ratios = []
    for m in _real(name):
        F, S = m.positions.shape[:2]
        sk = Skeleton.from_parents(m.stations, m.parents)
        # the device's stale repeats are missing, as the daemon treats them
        stale = np.zeros((F, S), bool)
        stale[1:] = np.all(m.positions[1:] == m.positions[:-1], axis=-1)
        for gap in (2, 5, 10, 20):
            for _ in range(6):
                j = int(rng.integers(S))
                s = int(rng.integers(NEAR + 2, F - gap - NEAR - 2))
                e = s + gap + 1
                if stale[s - NEAR : s + 1, j].any() or stale[e : e + NEAR + 1, j].any():
                    continue
                miss = stale.copy()
                miss[s + 1 : e, j] = True
                got = fill_gaps(m.positions, m.rotations, miss, sk, FillSettings())
                edge, near = _edge_steps(got.positions[:, j], s, e)
                ratios.extend((edge / max(near.max(), 1e-6)).tolist())
    assert len(ratios) > 30
    assert max(ratios) < 2.0, f"largest edge step {max(ratios):.2f}x the measured ones beside"
    assert np.median(ratios) < 1.0
