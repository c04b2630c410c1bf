"""The spline through both sides of a gap (mocapd/interp/spline.py) against scipy's
CubicSpline, and a root's filled position on smooth motion: the spline's, to rounding."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline
from truth import rotation_angle_deg

from mocapd.emulator.motion import generated_arm
from mocapd.interp import FillResult, FillSettings, Skeleton, fill_gaps
from mocapd.interp.spline import rotations_through, spline_through

FloatArray = NDArray[np.float64]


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
    c = FillSettings().context_frames
    known = np.r_[s - c : s, s + gap : s + gap + c]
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


def _turn(axis: list[float], degrees: FloatArray) -> FloatArray:
    """Rotations (N, 3, 3) by ``degrees`` (N,) about the fixed unit ``axis`` (Rodrigues)."""
    k = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = np.radians(degrees)[:, None, None]
    turns: FloatArray = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * (K @ K)
    return turns


F = 120
"""Frames of the swinging child's motion (:func:`_swinging_child`)."""
S = 60
"""Its gap's first frame."""


def _swinging_child(length: FloatArray, gap: int) -> tuple[FloatArray, FillResult]:
    """A child whose sensor turns on its own (a steady turn in world axes) while its segment,
    ``length`` (F,) long, swings smoothly under a turning parent; ``gap`` frames of the child
    from frame S missing. Returns the rotations played and the fill, which filled them all
    (asserted)."""
    k = np.arange(F, dtype=np.float64)
    swing = np.radians(30 * np.sin(k / 15))
    direction = np.stack([np.cos(swing), np.sin(swing), 0.4 * np.ones(F)], axis=-1)
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    positions = np.zeros((F, 2, 3))
    positions[:, 0] = [100.0, 50.0, 20.0]
    positions[:, 1] = positions[:, 0] + length[:, None] * direction
    rotations = np.empty((F, 2, 3, 3))
    rotations[:, 0] = _turn([0.0, 0.0, 1.0], 0.8 * k)
    rotations[:, 1] = _turn([0.2, 1.0, 0.7], 2.5 * k)
    miss = np.zeros((F, 2), bool)
    miss[S : S + gap, 1] = True
    got = fill_gaps(positions, rotations, miss, Skeleton.from_parents([1, 2], {2: 1}))
    assert got.filled[S : S + gap, 1].all()
    return rotations, got


def test_rotation_spline_follows_a_steady_turn_past_half_a_turn() -> None:
    # a steady turn's rotation vectors since the start sample are linear in time, so the
    # spline through them is the turn itself; the window turns 195 degrees past the start,
    # where the matrix log alone would flip to the other side
    K1, steps, rate = 11, 3.0, 15.0
    R0 = _turn([0.3, -1.0, 0.5], np.array([40.0]))[0]
    frames = np.stack([-np.arange(K1), steps + np.arange(K1)])  # (2, K1) frame offsets
    R = _turn([1.0, 2.0, -0.5], rate * frames.reshape(-1)).reshape(2, K1, 3, 3) @ R0
    got, ok = rotations_through(R[None], np.ones((1, 2, K1), bool), np.array([steps]), 2)
    assert ok.all()
    want = _turn([1.0, 2.0, -0.5], rate * np.arange(1.0, 3.0)) @ R0
    np.testing.assert_allclose(got[0], want, atol=1e-9)


@pytest.mark.parametrize("gap", [2, 5, 10])
def test_loose_sensor_turns_on_the_spline_and_keeps_its_segment(gap: int) -> None:
    # a child whose sensor turns on its own (a steady turn in world axes) while its segment
    # swings smoothly under a turning parent: on short gaps its rotation is the spline's (the
    # turn itself), its segment keeps its length
    length = 300.0
    rotations, got = _swinging_child(np.full(F, length), gap)
    np.testing.assert_allclose(got.rotations[S : S + gap, 1], rotations[S : S + gap, 1], atol=1e-9)
    lengths = np.linalg.norm(got.positions[S : S + gap, 1] - got.positions[S : S + gap, 0], axis=-1)
    np.testing.assert_allclose(lengths, length, atol=1e-9)


@pytest.mark.parametrize("gap", [2, 5, 10])
def test_a_stretching_segment_keeps_the_length_it_was_measured_to_follow(gap: int) -> None:
    # a segment that is not rigid (markers on skin): its length a cubic in time, which the
    # not-a-knot spline through the lengths on both sides reproduces exactly; a straight line
    # between the two end lengths misses the bend (0.1-1.3 mm here)
    k = np.arange(F, dtype=np.float64)
    length = 300.0 + 0.06 * (k - 50.0) ** 2 - 4e-4 * (k - 50.0) ** 3
    _, got = _swinging_child(length, gap)
    filled = np.linalg.norm(got.positions[S : S + gap, 1] - got.positions[S : S + gap, 0], axis=-1)
    np.testing.assert_allclose(filled, length[S : S + gap], atol=1e-6)


def _root_with_constant_orientation(kind: str) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A root's true and measured positions (F, 1, 3) and its rotations (F, 1, 3, 3), which do
    not change: ``smooth``, a Lissajous curve sampled at about 30 frames a cycle with 0.2 mm of
    noise; ``noisy``, a straight line at constant speed with 1 mm of white noise. Only the
    positions can tell the two apart."""
    rng = np.random.default_rng(3)
    k = np.arange(3000, dtype=np.float64)
    if kind == "smooth":
        w = 0.2
        truth = np.stack(
            [20 * np.sin(w * k), 15 * np.cos(0.77 * w * k + 1), 10 * np.sin(0.54 * w * k)], -1
        )
        noise = 0.02
    else:
        truth = np.array([10.0, -5.0, 3.0]) + k[:, None] * np.array([0.3, 0.1, -0.2])
        noise = 0.1
    truth = truth[:, None]
    R = np.broadcast_to(np.eye(3), (len(k), 1, 3, 3)).copy()
    return truth, truth + rng.normal(scale=noise, size=truth.shape), R


@pytest.mark.parametrize("kind", ["smooth", "noisy"])
@pytest.mark.parametrize("gap", [2, 5])
def test_short_root_gaps_take_the_curve_that_predicts_the_samples_left_out(
    kind: str, gap: int
) -> None:
    # the spline through the neighbours (scipy's, through the same context) wins on the smooth
    # curve, the cubic from the fitted end rates on the noisy line; leaving the samples beside
    # each gap out picks, gap by gap, the one that predicts them better: within 3 % of the
    # better of the two, on each
    truth, P, R = _root_with_constant_orientation(kind)
    miss = np.zeros((len(P), 1), bool)
    starts = np.arange(30, len(P) - 30, 25 + gap)
    for s in starts:
        miss[s : s + gap] = True
    sk = Skeleton.from_parents((1,), {})

    def rmse(Q: FloatArray) -> float:
        return float(np.sqrt(np.mean((Q[miss] - truth[miss]) ** 2)))

    chosen = rmse(fill_gaps(P, R, miss, sk, FillSettings()).positions)
    cubic = rmse(fill_gaps(P, R, miss, sk, FillSettings(short_gap_frames=None)).positions)
    c = FillSettings().context_frames
    spline = P.copy()
    for s in starts:
        known = np.r_[s - c : s, s + gap : s + gap + c]
        spline[s : s + gap, 0] = CubicSpline(known, P[known, 0])(np.arange(s, s + gap))
    assert chosen <= 1.03 * min(cubic, rmse(spline))


def _root_turning(kind: str) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A root's true and measured rotations (F, 1, 3, 3), and its measured positions (F, 1,
    3), which move as it turns: ``fast``, its rotation vector on a Lissajous curve at about 30
    frames a cycle (a turn fast for the rate, as a serve at 50 Hz) with 0.05 degrees of noise,
    its positions those of the smooth curve above; ``noisy``, a steady turn with 1 degree of
    white noise, its positions the noisy line."""
    rng = np.random.default_rng(5)
    k = np.arange(3000, dtype=np.float64)
    if kind == "fast":
        w = 0.2
        truth = Rotation.from_rotvec(
            np.stack(
                [1.2 * np.sin(w * k), 0.9 * np.cos(0.77 * w * k + 1), 0.7 * np.sin(0.54 * w * k)],
                -1,
            )
        )
        noise = np.radians(0.05)
    else:
        truth = Rotation.from_rotvec(np.outer(k, [0.02, -0.01, 0.015]))
        noise = np.radians(1.0)
    measured = Rotation.from_rotvec(rng.normal(scale=noise, size=(len(k), 3))) * truth
    _, P, _ = _root_with_constant_orientation("smooth" if kind == "fast" else "noisy")
    return truth.as_matrix()[:, None], measured.as_matrix()[:, None], P


@pytest.mark.parametrize("gap", [2, 5, 10])
def test_short_root_gaps_turn_on_the_curve_that_predicts_the_rotations_left_out(gap: int) -> None:
    # against scipy's RotationSpline through the same context: on the fast turn the fill is
    # within 10 % of it (the construction alone is 14-43 % behind), on the noisy steady turn,
    # whose samples the spline follows, it stays under 0.6 of the spline's error (0.28-0.57)
    errors = {}
    for kind in ("fast", "noisy"):
        truth, R, P = _root_turning(kind)
        miss = np.zeros((len(R), 1), bool)
        starts = np.arange(30, len(R) - 30, 25 + gap)
        for s in starts:
            miss[s : s + gap] = True
        got = fill_gaps(P, R, miss, Skeleton.from_parents((1,), {}), FillSettings()).rotations
        c = FillSettings().context_frames
        spline = R.copy()
        for s in starts:
            known = np.r_[s - c : s, s + gap : s + gap + c]
            rs = RotationSpline(known, Rotation.from_matrix(R[known, 0]))
            spline[s : s + gap, 0] = rs(np.arange(s, s + gap)).as_matrix()
        errors[kind] = (
            float(rotation_angle_deg(got[miss], truth[miss]).mean()),
            float(rotation_angle_deg(spline[miss], truth[miss]).mean()),
        )
    assert errors["fast"][0] <= 1.1 * errors["fast"][1]
    assert errors["noisy"][0] <= 0.6 * errors["noisy"][1]
