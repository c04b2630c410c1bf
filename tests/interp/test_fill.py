"""fill_gaps / extrapolate on whole skeletons: what they fill, what they keep, and that a
filled segment keeps its length."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mocapd.emulator.motion import Motion, generated_arm, load_motion
from mocapd.interp import (
    FillResult,
    FillSettings,
    Skeleton,
    euler_to_matrix,
    extrapolate,
    fill_gaps,
)
from mocapd.interp.rotations import axis_angle_matrix

ARM = generated_arm(seconds=4.0, rate_hz=120.0, n_stations=6, seed=3)
SKELETON = Skeleton.from_parents(ARM.stations, ARM.parents)
CURVES = [
    FillSettings(),
    FillSettings(curve="quadratic", twist_curve="quadratic", anchor_frame="parent"),
    FillSettings(context_frames=1, velocity_degree=1, a=10.0),
]


def _bones(m: Motion) -> list[tuple[int, int]]:
    return [(m.stations.index(c), m.stations.index(p)) for c, p in m.parents.items()]


def _lengths(P: np.ndarray, child: int, parent: int) -> np.ndarray:
    return np.linalg.norm(P[:, child] - P[:, parent], axis=-1)


gaps = st.lists(
    st.tuples(st.integers(1, 440), st.integers(1, 40), st.sets(st.integers(0, 5), min_size=1)),
    min_size=1,
    max_size=6,
)


def _mask(spec: list[tuple[int, int, set[int]]]) -> np.ndarray:
    miss = np.zeros(ARM.positions.shape[:2], bool)
    for start, length, stations in spec:
        miss[start : start + length, sorted(stations)] = True
    return miss


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spec=gaps, which=st.integers(0, len(CURVES) - 1))
def test_fills_exactly_the_closed_gaps_and_keeps_measured(
    spec: list[tuple[int, int, set[int]]], which: int
) -> None:
    miss = _mask(spec)
    r = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON, CURVES[which])
    # measured entries unchanged, bit for bit
    np.testing.assert_array_equal(r.positions[~miss], ARM.positions[~miss])
    np.testing.assert_array_equal(r.rotations[~miss], ARM.rotations[~miss])
    # every missing entry with a measured frame before and after it (same station) is filled
    for s in range(miss.shape[1]):
        measured = np.flatnonzero(~miss[:, s])
        for f in np.flatnonzero(miss[:, s]):
            closed = measured.size and measured[0] < f < measured[-1]
            assert r.filled[f, s] == bool(closed), (f, s)
    assert not (r.filled & ~miss).any()
    assert np.isfinite(r.positions[r.filled]).all() and np.isfinite(r.rotations[r.filled]).all()
    assert np.isnan(r.positions[miss & ~r.filled]).all()
    # rotations orthonormal with determinant 1
    R = r.rotations[r.filled]
    np.testing.assert_allclose(
        np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-9
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spec=gaps, which=st.integers(0, len(CURVES) - 1))
def test_filled_child_keeps_its_segment_length(
    spec: list[tuple[int, int, set[int]]], which: int
) -> None:
    miss = _mask(spec)
    r = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON, CURVES[which])
    for child, parent in _bones(ARM):
        L = _lengths(ARM.positions[:1], child, parent)[0]
        # the guarantee: a filled child whose gap starts and ends where its parent is measured
        measured_ends = ~miss[:, parent]
        for f in np.flatnonzero(r.filled[:, child]):
            before = np.flatnonzero(~miss[:f, child])[-1]
            after = f + np.flatnonzero(~miss[f:, child])[0]
            if measured_ends[before] and measured_ends[after]:
                got = np.linalg.norm(r.positions[f, child] - r.positions[f, parent])
                assert abs(got / L - 1) < 1e-9, (f, child)


def test_child_missing_with_parent_measured_is_connected_to_the_measured_parent() -> None:
    miss = np.zeros(ARM.positions.shape[:2], bool)
    miss[100:130, 2] = True  # the wrist; the elbow (1) is measured throughout
    r = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON)
    f = np.arange(100, 130)
    # the local pose of the fill, seen from the measured parent, has the segment's length and the
    # sensor axis along the segment, as generated_arm straps it
    local = np.einsum("fji,fj->fi", ARM.rotations[f, 1], r.positions[f, 2] - ARM.positions[f, 1])
    L = np.linalg.norm(ARM.positions[0, 2] - ARM.positions[0, 1])
    np.testing.assert_allclose(np.linalg.norm(local, axis=-1), L, rtol=1e-12)
    along = np.einsum("fi,fi->f", r.rotations[f, 2, :, 0], r.positions[f, 2] - ARM.positions[f, 1])
    np.testing.assert_allclose(along, L, rtol=1e-9)
    # and the fill is close to the truth (a smooth 240 Hz motion, 30 frames)
    err = np.linalg.norm(r.positions[f, 2] - ARM.positions[f, 2], axis=-1)
    assert err.max() < 1.0  # cm


def test_child_only_gap_beats_filling_the_child_on_its_own() -> None:
    rng = np.random.default_rng(0)
    local_err, alone_err = [], []
    roots = Skeleton.from_parents(ARM.stations, {})
    for start in rng.integers(20, 400, size=10):
        miss = np.zeros(ARM.positions.shape[:2], bool)
        miss[start : start + 20, 2] = True
        for sk, out in ((SKELETON, local_err), (roots, alone_err)):
            r = fill_gaps(ARM.positions, ARM.rotations, miss, sk)
            out.append(np.linalg.norm(r.positions[miss] - ARM.positions[miss], axis=-1))
    assert np.sqrt(np.mean(np.square(local_err))) < np.sqrt(np.mean(np.square(alone_err)))


def test_parent_and_child_missing_parent_first() -> None:
    miss = np.zeros(ARM.positions.shape[:2], bool)
    assert ARM.parents[3] == 2 and ARM.parents[6] == 2  # stations 3 and 6 hang on station 2
    miss[200:225, 1:3] = True  # elbow (station 2) and wrist (3) together
    miss[195:230, 2] = (
        True  # the wrist's gap is longer: starts and ends where the elbow is measured
    )
    miss[210:240, 5] = True  # station 6 on the elbow, overlapping the elbow's gap
    r = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON)
    assert r.filled[miss].all()
    for child in (2, 5):
        L = _lengths(ARM.positions[:1], child, 1)[0]
        filled = r.filled[:, child]
        np.testing.assert_allclose(_lengths(r.positions[filled], child, 1), L, rtol=1e-9)


def test_gap_starting_inside_the_parents_gap_waits_for_the_parent() -> None:
    miss = np.zeros(ARM.positions.shape[:2], bool)
    miss[300:320, 1] = True
    miss[310:335, 2] = True  # starts where its parent is missing
    r = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON)
    assert r.filled[miss].all()
    # connected to the parent's fill, with the length measured at the end frame (at the start
    # frame the parent is itself a fill, so the length seen there is only an estimate)
    L = _lengths(ARM.positions[:1], 2, 1)[0]
    np.testing.assert_allclose(_lengths(r.positions, 2, 1)[310:335], L, rtol=1e-9)


def test_open_and_leading_gaps_are_not_invented() -> None:
    miss = np.zeros(ARM.positions.shape[:2], bool)
    miss[:10, 0] = True
    miss[-15:, 3] = True
    r = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON)
    assert not r.filled.any()
    assert np.isnan(r.positions[miss]).all() and np.isnan(r.rotations[miss]).all()


def test_max_gap_frames_leaves_long_gaps_alone() -> None:
    miss = np.zeros(ARM.positions.shape[:2], bool)
    miss[50:60, 0] = True
    miss[100:131, 0] = True
    r = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON, FillSettings(max_gap_frames=30))
    assert r.filled[50:60, 0].all()
    assert not r.filled[100:131, 0].any()


def test_values_of_missing_entries_are_ignored() -> None:
    miss = np.zeros(ARM.positions.shape[:2], bool)
    miss[40:55, [0, 2]] = True
    P, R = ARM.positions.copy(), ARM.rotations.copy()
    a = fill_gaps(P, R, miss, SKELETON)
    P[miss], R[miss] = np.nan, 1e9
    b = fill_gaps(P, R, miss, SKELETON)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.rotations, b.rotations)


def _rigid_motion(n: int, psi_total: float, axis: np.ndarray, offset: np.ndarray) -> Motion:
    """Root fixed; the child turns about ``axis`` at constant speed (psi_total over n frames)
    in the root's frame, its sensor Ax along the segment."""
    root_R = euler_to_matrix(np.array([20.0, -30.0, 40.0]))
    turn = axis_angle_matrix(np.broadcast_to(axis, (n, 3)), np.linspace(0, psi_total, n))
    local_R = turn @ euler_to_matrix(offset)
    P = np.zeros((n, 2, 3))
    R = np.zeros((n, 2, 3, 3))
    P[:, 0] = [10.0, 20.0, 30.0]
    R[:, 0] = root_R
    R[:, 1] = root_R @ local_R
    P[:, 1] = P[:, 0] + R[:, 1, :, 0] * 28.0
    return Motion(100.0, (1, 2), {2: 1}, P, R)


@pytest.mark.parametrize("fill_settings", CURVES)
@pytest.mark.parametrize(
    ("psi_total", "axis", "offset"),
    [
        (1e-9, [0, 0, 1.0], [0, 0, 0]),  # no motion at all
        (0.0, [0, 0, 1.0], [10, 20, 30]),  # exactly still
        (np.pi * 40 / 30, [0, 0, 1.0], [0, 0, 0]),  # the gap spans exactly 180 degrees
        (np.pi * 40 / 30 * 0.9999, [0, 0, 1.0], [0, 0, 0]),  # just under
        (2.0, [1.0, 0, 0], [0, 89.9999, 0]),  # segment at the parent's pole, twisting about it
        (2.0, [0, 1.0, 0], [0, 0, 0]),  # segment sweeping over the parent's poles
        (1.0, [0.6, 0, 0.8], [170, 0, 0]),  # phi crossing +-180 degrees
    ],
)
def test_no_nan_in_degenerate_geometry(
    fill_settings: FillSettings, psi_total: float, axis: list[float], offset: list[float]
) -> None:
    m = _rigid_motion(40, psi_total, np.asarray(axis), np.asarray(offset))
    miss = np.zeros((40, 2), bool)
    miss[5:35, 1] = True  # 30 frames missing: ends 31 steps apart
    sk = Skeleton.from_parents(m.stations, m.parents)
    r = fill_gaps(m.positions, m.rotations, miss, sk, fill_settings)
    assert r.filled[miss].all()
    assert np.isfinite(r.positions).all() and np.isfinite(r.rotations).all()
    np.testing.assert_allclose(_lengths(r.positions, 1, 0), 28.0, rtol=1e-9)
    Rf = r.rotations[miss]
    np.testing.assert_allclose(
        np.swapaxes(Rf, -1, -2) @ Rf, np.broadcast_to(np.eye(3), Rf.shape), atol=1e-9
    )
    if fill_settings.curve == "cubic":
        # uniform rotation about a fixed axis is followed, the half turn included (the
        # quadratic keeps to the great circle, and to the short way round: not asserted here)
        err = np.linalg.norm(r.positions[miss] - m.positions[miss], axis=-1)
        assert err.max() < 0.5, err.max()


@pytest.mark.parametrize("gap", [2, 5, 20])
def test_cubic_root_reproduces_quadratic_motion_exactly(gap: int) -> None:
    # with exact end velocities (degree-2 fits of a parabola, or on short gaps the joint cubic
    # through both sides) and a = (n+1)/3 the root's cubic is the parabola itself, so the
    # velocity at both gap edges is the measured one; a parabola shows no noise (its third
    # differences are 0), so nothing is shrunk
    n = 60
    f = np.arange(n, dtype=np.float64)[:, None]
    P = (np.array([1.0, 2.0, 3.0]) + f * [0.5, -0.2, 0.1] + f**2 * [0.01, 0.003, -0.02])[:, None]
    R = np.broadcast_to(np.eye(3), (n, 1, 3, 3)).copy()
    miss = np.zeros((n, 1), bool)
    miss[20 : 20 + gap] = True
    sk = Skeleton.from_parents((1,), {})
    for s in (FillSettings(), FillSettings(velocity_degree=2)):
        r = fill_gaps(P, R, miss, sk, s)
        np.testing.assert_allclose(r.positions, P, atol=1e-9)


@pytest.mark.parametrize("gap", [5, 20])
def test_steady_turn_about_a_tilted_axis_keeps_its_twist_against_the_transport(gap: int) -> None:
    # a root turning at a constant rate about an axis 50 degrees from its own Ax: Ax sweeps a
    # cone, and its twist rate against the parallel transport along that path is constant
    # (omega . Ax), while against the shortest rotation from the start it is not (the enclosed
    # solid angle grows with the path), so only the transported twist is a good cubic
    n, tilt = 80, np.radians(50)
    axis = np.broadcast_to([np.cos(tilt), np.sin(tilt), 0.0], (n, 3))
    R = axis_angle_matrix(axis, 0.04 * np.arange(n))[:, None]
    P = np.zeros((n, 1, 3))
    miss = np.zeros((n, 1), bool)
    miss[20 : 20 + gap] = True
    sk = Skeleton.from_parents((1,), {})
    r = fill_gaps(P, R, miss, sk, FillSettings())
    assert _angle_errors(r.rotations[miss], R[miss]).max() < 0.05


def _jittery_line(seed: int, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """A root moving at constant velocity, measured with white noise (sigma 0.1 per axis):
    the truth and the samples (F, 1, 3)."""
    rng = np.random.default_rng(seed)
    f = np.arange(frames, dtype=np.float64)[:, None]
    truth = (np.array([10.0, -5.0, 3.0]) + f * [0.3, 0.1, -0.2])[:, None]
    return truth, truth + rng.normal(scale=0.1, size=truth.shape)


@pytest.mark.parametrize("gap", [2, 5])
def test_short_root_gaps_on_jittery_motion_come_close_to_a_straight_line(gap: int) -> None:
    # the velocity fitted to a few noisy samples brings their noise into the gap; a straight
    # line between the (noisy) end samples is the best any curve through them can do here.
    # The noise-aware defaults must come within 3 % of it, and beat the plain fits.
    # (The orientation jitters too, as a tracker's does: the window's noise is judged over
    # all its quantities.)
    truth, P, _, R = _jittery_turn(4, 4000)
    miss = np.zeros((len(P), 1), bool)
    starts = np.arange(30, len(P) - 30, 25)
    for s in starts:
        miss[s : s + gap] = True
    sk = Skeleton.from_parents((1,), {})

    def rmse(settings: FillSettings) -> float:
        r = fill_gaps(P, R, miss, sk, settings)
        return float(np.sqrt(np.mean((r.positions[miss] - truth[miss]) ** 2)))

    line = P.copy()
    for s in starts:
        t = (np.arange(1, gap + 1) / (gap + 1))[:, None, None]
        line[s : s + gap] = (1 - t) * P[s - 1] + t * P[s + gap]
    linear = float(np.sqrt(np.mean((line[miss] - truth[miss]) ** 2)))
    plain = rmse(FillSettings(noise_shrink=None))
    default = rmse(FillSettings())
    assert default < 1.03 * linear
    assert default < 0.95 * plain


def _angle_errors(r_rot: np.ndarray, truth: np.ndarray) -> np.ndarray:
    rel = np.einsum("nji,njk->nik", r_rot, truth)
    return np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))


def _jittery_turn(seed: int, frames: int) -> tuple[np.ndarray, ...]:
    """A root moving at constant velocity and turning steadily, its position and orientation
    measured with white noise (as a FASTRAK's): true and measured positions (F, 1, 3), true
    and measured rotations (F, 1, 3, 3)."""
    truth_P, P = _jittery_line(seed, frames)
    rng = np.random.default_rng(seed + 1)
    f = np.arange(frames, dtype=np.float64)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    truth_R = axis_angle_matrix(np.broadcast_to(axis, (frames, 3)), 0.01 * f)[:, None]
    jolt = rng.normal(scale=0.004, size=(frames, 3))
    angle = np.linalg.norm(jolt, axis=1)
    R = axis_angle_matrix(jolt / angle[:, None], angle)[:, None] @ truth_R
    return truth_P, P, truth_R, R


@pytest.mark.parametrize("gap", [2, 3, 5])
def test_short_root_gaps_on_jittery_turns_are_filled_by_the_noise(gap: int) -> None:
    # the window is found noisy: the angles' end velocities adjusted to the noise must bring
    # the orientation error clearly below the plain fits' (noise_gate null); positions run
    # from and to the end samples (a fill meets the measurements), within 2 % of the straight
    # line between them, the best curve through them on this constant-velocity motion (the
    # samples left out beside a gap pick the quadratic on nearly every gap; one where the
    # noise happens to favour the spline costs a little)
    truth_P, P, truth_R, R = _jittery_turn(6, 3000)
    miss = np.zeros((len(P), 1), bool)
    starts = np.arange(30, len(P) - 30, 25)
    for s in starts:
        miss[s : s + gap] = True
    sk = Skeleton.from_parents((1,), {})
    plain = fill_gaps(P, R, miss, sk, FillSettings(noise_gate=None))
    default = fill_gaps(P, R, miss, sk, FillSettings())

    def angle(r: FillResult) -> float:
        return float(_angle_errors(r.rotations[miss], truth_R[miss]).mean())

    def rmse(Q: np.ndarray) -> float:
        return float(np.sqrt(np.mean((Q[miss] - truth_P[miss]) ** 2)))

    assert angle(default) < 0.93 * angle(plain)
    line = P.copy()
    for s in starts:
        t = (np.arange(1, gap + 1) / (gap + 1))[:, None, None]
        line[s : s + gap] = (1 - t) * P[s - 1] + t * P[s + gap]
    assert rmse(default.positions) < 1.02 * rmse(line)
    assert rmse(default.positions) <= 1.02 * rmse(plain.positions)


@pytest.mark.parametrize("gap", [2, 5, 10, 11])
def test_short_root_gaps_on_jittery_motion_fill_positions_on_the_quadratic(gap: int) -> None:
    # on windows found noisy, gaps of up to short_gap_frames run positions on a quadratic in
    # the frame through both end samples (third differences zero from end sample to end
    # sample) wherever it predicts the samples left out beside the gap better than the
    # spline: under white noise, on nearly every gap, no worse than the cubic on this
    # constant-velocity motion (within 1 %: the rare gap the spline takes); longer gaps keep
    # the cubic
    truth_P, P, _, R = _jittery_turn(6, 3000)
    miss = np.zeros((len(P), 1), bool)
    starts = np.arange(30, len(P) - 30, 25 + gap)
    for s in starts:
        miss[s : s + gap] = True
    sk = Skeleton.from_parents((1,), {})
    on = fill_gaps(P, R, miss, sk, FillSettings())
    off = fill_gaps(P, R, miss, sk, FillSettings(short_gap_frames=None))

    def straight(r: FillResult) -> float:
        """The share of the gaps on the quadratic."""
        runs = [r.positions[s - 1 : s + gap + 1, 0] for s in starts]
        return float(np.mean([np.abs(np.diff(q, 3, axis=0)).max() < 1e-9 for q in runs]))

    def rmse(r: FillResult) -> float:
        return float(np.sqrt(np.mean((r.positions[miss] - truth_P[miss]) ** 2)))

    if gap > (FillSettings().short_gap_frames or 0):
        np.testing.assert_array_equal(on.positions, off.positions)
        return
    assert straight(on) > 0.95
    assert not np.array_equal(on.positions, off.positions)
    assert rmse(on) <= 1.01 * rmse(off)


def test_noise_gate_leaves_smooth_motion_untouched_but_its_short_gaps() -> None:
    # noise-free motion: no window looks like white noise, so the angles are never shrunk; with
    # short_gap_frames off, the gate changes no orientation (positions: test_spline.py)
    miss = np.zeros(ARM.positions.shape[:2], bool)
    miss[40:42, 1:3] = True
    for start, gap in ((90, 5), (150, 3), (300, 20)):
        miss[start : start + gap, :3] = True
    off = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON, FillSettings(noise_gate=None))
    smooth_off = FillSettings(short_gap_frames=None)
    on = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON, smooth_off)
    np.testing.assert_array_equal(on.rotations, off.rotations)


@pytest.mark.parametrize("stations", [[0], [1, 2]], ids=["root", "parent+child"])
@pytest.mark.parametrize("gap", [2, 5, 10, 20])
def test_short_gaps_on_smooth_motion_take_the_angles_through_both_sides(
    gap: int, stations: list[int]
) -> None:
    # the polynomial through 3 (4) samples each side is far closer to smooth motion inside a
    # gap of up to short_gap_frames than the cubic from one-sided end rates (measured
    # 0.08-0.48x; children keep their lengths); longer gaps are untouched
    miss = np.zeros(ARM.positions.shape[:2], bool)
    for start in range(20, len(miss) - 40, gap + 25):
        miss[start : start + gap, stations] = True
    plain = FillSettings(short_gap_frames=None)
    off = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON, plain)
    on = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON, FillSettings())
    if gap > (FillSettings().short_gap_frames or 0):
        np.testing.assert_array_equal(on.rotations, off.rotations)
        np.testing.assert_array_equal(on.positions, off.positions)
        return
    err_off = _angle_errors(off.rotations[miss], ARM.rotations[miss]).mean()
    err_on = _angle_errors(on.rotations[miss], ARM.rotations[miss]).mean()
    assert err_on < 0.6 * err_off
    if 0 not in stations:  # (a root's positions: on the spline either way, test_spline.py)
        np.testing.assert_array_equal(on.positions[:, 0], off.positions[:, 0])
    for child, parent in _bones(ARM):  # filled children's lengths: the same either way
        filled = miss[:, child]
        L = _lengths(off.positions[filled], child, parent)
        np.testing.assert_allclose(_lengths(on.positions[filled], child, parent), L, rtol=1e-12)


def test_auto_a_keeps_velocity_at_the_edges() -> None:
    miss = np.zeros(ARM.positions.shape[:2], bool)
    miss[150:180, 0] = True
    P = ARM.positions[:, 0]
    for s, bound in (
        (FillSettings(velocity_degree=2, context_frames=4), 0.002),
        (FillSettings(velocity_degree=2, context_frames=4, a=3.0), None),
        (FillSettings(velocity_degree=2, context_frames=4, a=30.0), None),
    ):
        r = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON, s)
        Q = r.positions[:, 0]
        for edge, step in ((149, 1), (180, -1)):
            # the fill's first step into the gap against the motion's own step there
            filled_step = Q[edge + step] - Q[edge]
            true_step = P[edge + step] - P[edge]
            rel = np.linalg.norm(filled_step - true_step) / np.linalg.norm(true_step)
            if bound is not None:
                assert rel < bound  # continuous velocity
            else:
                assert rel > 0.3  # a fixed a far from (n+1)/3 = 31/3 breaks it


def test_extrapolate_predicts_open_runs_only_and_keeps_lengths() -> None:
    miss = np.zeros(ARM.positions.shape[:2], bool)
    miss[-12:, [0, 1, 2]] = True  # open: the last 12 frames of the root and a chain
    miss[100:110, 3] = True  # closed: for fill_gaps, not extrapolate
    r = extrapolate(ARM.positions, ARM.rotations, miss, SKELETON)
    assert r.filled[-12:, :3].all() and not r.filled[100:110].any()
    assert np.isnan(r.positions[100:110, 3]).all()
    np.testing.assert_array_equal(r.positions[~miss], ARM.positions[~miss])
    for child, parent in _bones(ARM):
        L = _lengths(ARM.positions[:1], child, parent)[0]
        ok = r.filled[:, child] & np.isfinite(r.positions[:, parent, 0])
        np.testing.assert_allclose(_lengths(r.positions[ok], child, parent), L, rtol=1e-9)
    err = np.linalg.norm(r.positions[-12:, 0] - ARM.positions[-12:, 0], axis=-1)
    assert err[0] < 0.05 and err.max() < 2.0  # cm, 12 frames at 120 Hz


def test_extrapolate_continues_constant_motion_exactly() -> None:
    m = _rigid_motion(40, 1.5, np.array([0.0, 0.6, 0.8]), np.array([0.0, 0.0, 0.0]))
    miss = np.zeros((40, 2), bool)
    miss[30:, 1] = True
    r = extrapolate(m.positions, m.rotations, miss, Skeleton.from_parents(m.stations, m.parents))
    np.testing.assert_allclose(r.positions[30:], m.positions[30:], atol=1e-9)
    np.testing.assert_allclose(r.rotations[30:], m.rotations[30:], atol=1e-9)


def test_shape_errors_are_reported() -> None:
    with pytest.raises(ValueError, match="shapes"):
        fill_gaps(ARM.positions[:, :2], ARM.rotations, np.zeros((ARM.n_frames, 6), bool), SKELETON)
    with pytest.raises(ValueError, match="skeleton has 6 stations"):
        fill_gaps(
            ARM.positions[:, :2], ARM.rotations[:, :2], np.zeros((ARM.n_frames, 2), bool), SKELETON
        )


def test_anchor_frame_only_matters_when_the_parent_is_filled_too() -> None:
    miss = np.zeros(ARM.positions.shape[:2], bool)
    miss[60:80, 2] = True  # wrist alone: the elbow is measured, its frame is used either way
    miss[200:220, 1:3] = True  # elbow and wrist together
    world = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON)
    parent = fill_gaps(
        ARM.positions, ARM.rotations, miss, SKELETON, FillSettings(anchor_frame="parent")
    )
    np.testing.assert_allclose(world.positions[60:80], parent.positions[60:80], atol=1e-12)
    assert np.abs(world.positions[200:220, 2] - parent.positions[200:220, 2]).max() > 1e-6
    L = _lengths(ARM.positions[:1], 2, 1)[0]
    for r in (world, parent):
        np.testing.assert_allclose(_lengths(r.positions[200:220], 2, 1), L, rtol=1e-9)


def test_cmu_arm_child_gaps_keep_bones_and_beat_per_station_fills(shared_data: Path) -> None:
    m = load_motion(shared_data / "cmu-bvh" / "131_01.bvh")
    sk = Skeleton.from_parents(m.stations, m.parents)
    rng = np.random.default_rng(7)
    miss = np.zeros(m.positions.shape[:2], bool)
    for start in rng.choice(np.arange(20, 950, 45), size=12, replace=False):
        miss[start : start + 20, 2] = True  # the wrist, the elbow measured
    r = fill_gaps(m.positions, m.rotations, miss, sk)
    alone = fill_gaps(m.positions, m.rotations, miss, Skeleton.from_parents(m.stations, {}))
    assert r.filled[miss].all()
    L = _lengths(m.positions[:1], 2, 1)[0]
    np.testing.assert_allclose(_lengths(r.positions[miss[:, 2]], 2, 1), L, rtol=1e-9)
    err = np.linalg.norm(r.positions[miss] - m.positions[miss], axis=-1)
    err_alone = np.linalg.norm(alone.positions[miss] - m.positions[miss], axis=-1)
    assert np.sqrt(np.mean(err**2)) < np.sqrt(np.mean(err_alone**2))


@pytest.mark.parametrize("anchor", ["world", "parent"])
def test_whole_deep_tree_missing_at_once_is_connected_down_every_chain(
    anchor: Literal["parent", "world"],
) -> None:
    # every station of a 4-level tree missing over the same frames: each child is connected to
    # its parent's fill of the same batch, along chains of up to three links
    m = generated_arm(seconds=1.0, rate_hz=120.0, n_stations=16, seed=2)
    sk = Skeleton.from_parents(m.stations, m.parents)
    miss = np.zeros(m.positions.shape[:2], bool)
    miss[20:50] = True
    r = fill_gaps(m.positions, m.rotations, miss, sk, FillSettings(anchor_frame=anchor))
    assert r.filled[20:50].all() and int(sk.depth.max()) == 3
    for child, parent in _bones(m):
        L = _lengths(m.positions[:1], child, parent)[0]
        np.testing.assert_allclose(_lengths(r.positions[20:50], child, parent), L, rtol=1e-9)


@pytest.mark.parametrize("n", [12, 18])
def test_aimed_children_keep_length_and_sensor_on_the_segment(n: int) -> None:
    # elbow and wrist missing together for a gap between aim_frames / 2 and aim_frames: the
    # wrist is world-anchored and partly aims at its own position curve; its length stays exact
    # and, as it does not follow its parent's frame yet, its sensor axis Ax (along the segment
    # in this motion) turns with the segment
    miss = np.zeros(ARM.positions.shape[:2], bool)
    miss[100 : 100 + n, 1:3] = True
    r = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON, FillSettings())
    plain = fill_gaps(
        ARM.positions,
        ARM.rotations,
        miss,
        SKELETON,
        FillSettings(aim_frames=None),
    )
    gap = slice(100, 100 + n)
    assert r.filled[gap, 1:3].all()
    assert np.abs(r.positions[gap, 2] - plain.positions[gap, 2]).max() > 1e-6  # aimed
    np.testing.assert_allclose(r.positions[gap, 1], plain.positions[gap, 1], atol=1e-12)
    L = _lengths(ARM.positions[:1], 2, 1)[0]
    np.testing.assert_allclose(_lengths(r.positions[gap], 2, 1), L, rtol=1e-9)
    segment = (r.positions[gap, 2] - r.positions[gap, 1]) / L
    np.testing.assert_allclose(r.rotations[gap, 2, :, 0], segment, atol=1e-9)
    Rg = r.rotations[gap, 2]
    np.testing.assert_allclose(
        Rg @ np.swapaxes(Rg, -1, -2), np.broadcast_to(np.eye(3), Rg.shape), atol=1e-12
    )


def _relative(r: FillResult, child: int, parent: int) -> np.ndarray:
    """(F, 3, 3) the child's rotations in its parent's frame."""
    return np.swapaxes(r.rotations[:, parent], -1, -2) @ r.rotations[:, child]


def test_long_gaps_follow_the_parent_frame() -> None:
    # elbow and wrist missing together for 30 frames: the wrist's rotation is interpolated in
    # the elbow's frame and follows the elbow's fill, as the paper's parent frame makes it,
    # while its position is aimed (its length still exact)
    miss = np.zeros(ARM.positions.shape[:2], bool)
    miss[100:130, 1:3] = True
    r = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON)
    paper = fill_gaps(
        ARM.positions, ARM.rotations, miss, SKELETON, FillSettings(anchor_frame="parent")
    )
    own = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON, FillSettings(aim_frames=None))
    gap = slice(100, 130)
    np.testing.assert_allclose(r.rotations[gap], paper.rotations[gap], atol=1e-12)
    assert np.abs(r.positions[gap, 2] - own.positions[gap, 2]).max() > 1e-4
    L = _lengths(ARM.positions[:1], 2, 1)[0]
    np.testing.assert_allclose(_lengths(r.positions[gap], 2, 1), L, rtol=1e-9)
    assert np.abs(r.rotations[gap, 2] - own.rotations[gap, 2]).max() > 1e-4
    assert np.abs(r.positions[gap, 2] - paper.positions[gap, 2]).max() > 1e-4


def test_followed_chains_take_the_paper_rotations_down_the_tree() -> None:
    # every station of a 4-level tree missing for 30 frames: each child follows a parent
    # filled in the same batch, depth by depth
    m = generated_arm(seconds=1.0, rate_hz=120.0, n_stations=16, seed=2)
    sk = Skeleton.from_parents(m.stations, m.parents)
    miss = np.zeros(m.positions.shape[:2], bool)
    miss[20:50] = True
    r = fill_gaps(m.positions, m.rotations, miss, sk)
    paper = fill_gaps(m.positions, m.rotations, miss, sk, FillSettings(anchor_frame="parent"))
    assert r.filled[20:50].all() and int(sk.depth.max()) == 3
    np.testing.assert_allclose(r.rotations, paper.rotations, atol=1e-12)


def test_followed_children_follow_filled_parents_of_any_kind() -> None:
    # one batch (each child's parent is measured at the child's end frames): the upper arm's
    # 16-frame gap is half aimed (its rotation made along the turned segment), the forearm's
    # 30-frame gap is followed, so its rotation in the upper arm's frame is the paper's, on
    # top of the upper arm's fill as it is
    miss = np.zeros(ARM.positions.shape[:2], bool)
    miss[100:110, 0] = True
    miss[100:116, 1] = True
    miss[100:130, 2] = True
    r = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON)
    paper = fill_gaps(
        ARM.positions, ARM.rotations, miss, SKELETON, FillSettings(anchor_frame="parent")
    )
    assert r.filled[100:130, 2].all()
    np.testing.assert_allclose(_relative(r, 2, 1), _relative(paper, 2, 1), atol=1e-12)
    assert np.abs(r.rotations[100:116, 1] - paper.rotations[100:116, 1]).max() > 1e-6


def test_short_gaps_of_a_rigid_chain_are_not_aimed() -> None:
    # 10 frames: half of aim_frames, weight 0; on the rigid arm the construction predicts the
    # samples left out beside the gap better than the children's own curves (decision 018)
    miss = np.zeros(ARM.positions.shape[:2], bool)
    miss[100:110, 1:3] = True
    r = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON)
    plain = fill_gaps(ARM.positions, ARM.rotations, miss, SKELETON, FillSettings(aim_frames=None))
    np.testing.assert_array_equal(r.positions, plain.positions)
    np.testing.assert_array_equal(r.rotations, plain.rotations)


@pytest.mark.parametrize("context", [1, 2, 3])
def test_short_contexts_fill_short_root_gaps(context: int) -> None:
    # fewer context frames than the joint fit reads: the one-sided fits are used
    miss = np.zeros(ARM.positions.shape[:2], bool)
    miss[100:102, 0] = True
    r = fill_gaps(
        ARM.positions, ARM.rotations, miss, SKELETON, FillSettings(context_frames=context)
    )
    assert r.filled[100:102, 0].all()
    assert np.abs(r.positions[100:102, 0] - ARM.positions[100:102, 0]).max() < 0.05


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    which=st.integers(0, len(CURVES) - 1),
    gaps=st.lists(
        st.tuples(st.integers(0, 5), st.integers(8, 80), st.integers(1, 12)),
        min_size=1,
        max_size=5,
    ),
    wanted=st.sets(st.integers(0, 5), min_size=1, max_size=3),
)
def test_a_fill_given_only_the_stations_it_reads_is_the_same(
    which: int, gaps: list[tuple[int, int, int]], wanted: set[int]
) -> None:
    """The stations ``Skeleton.read_by`` names are all a fill of the wanted ones reads: given
    only those (``Skeleton.part``), the wanted stations' fills are the same, to the rounding of
    a batch of another size (1e-15 relative)."""
    F = 100
    P, R = ARM.positions[:F], ARM.rotations[:F]
    miss = np.zeros((F, len(ARM.stations)), bool)
    for j, lo, n in gaps:
        miss[lo : lo + n, j] = True
    want = np.array(sorted(j for j in wanted if miss[:, j].any()), dtype=np.intp)
    if not want.size:
        return
    cols = SKELETON.read_by(want, miss)
    assert set(want) <= set(cols.tolist())
    full = fill_gaps(P, R, miss, SKELETON, CURVES[which])
    part = fill_gaps(P[:, cols], R[:, cols], miss[:, cols], SKELETON.part(cols.tolist()),
                     CURVES[which])  # fmt: skip
    at = np.searchsorted(cols, want)
    np.testing.assert_array_equal(part.filled[:, at], full.filled[:, want])
    np.testing.assert_allclose(part.positions[:, at], full.positions[:, want], rtol=1e-12,
                               atol=1e-12)  # fmt: skip
    np.testing.assert_allclose(part.rotations[:, at], full.rotations[:, want], rtol=1e-12,
                               atol=1e-12)  # fmt: skip


def test_read_by_takes_parents_only_of_stations_with_entries_missing() -> None:
    """Station 3 hangs on 2, 2 on 1 (indexes 2, 1, 0). Station 3 missing, 2 measured: 2 and 3
    (2's parent is not read). With 2 missing too: 1 as well."""
    miss = np.zeros((10, 6), bool)
    miss[3, 2] = True
    assert SKELETON.read_by(np.array([2]), miss).tolist() == [1, 2]
    miss[2:5, 1] = True
    assert SKELETON.read_by(np.array([2]), miss).tolist() == [0, 1, 2]
    part = SKELETON.part([0, 1, 2])
    assert part.stations == (1, 2, 3) and part.parent_index.tolist() == [-1, 0, 1]


def _rigid_chain(stations: int) -> tuple[np.ndarray, np.ndarray, Skeleton]:
    """A chain of ``stations`` segments, each 10 cm along its parent sensor's -Y axis, turning
    as the generated arm's sensors do: every segment's length and direction in its parent's
    frame are constant."""
    m = generated_arm(seconds=1.0, rate_hz=240.0, n_stations=stations, seed=5)
    R = m.rotations
    P = np.empty_like(m.positions)
    P[:, 0] = m.positions[:, 0]
    for i in range(1, stations):
        P[:, i] = P[:, i - 1] + R[:, i - 1] @ np.array([0.0, -10.0, 0.0])
    ids = list(range(1, stations + 1))
    return P, R, Skeleton.from_parents(ids, {i: i - 1 for i in ids[1:]})


def test_a_chain_with_a_dropped_frame_and_a_cut_record_is_filled_in_two_waves() -> None:
    """A frame dropped on a 16-deep chain, and a record of station 4 cut just before it: only
    what hangs below station 4 waits for its fill (two batches, where one per depth took 16),
    the ancestors' fills are those without the cut, and every segment keeps its length."""
    from mocapd.interp.fill import _waves, _Work

    P, R, sk = _rigid_chain(16)
    miss = np.zeros(P.shape[:2], bool)
    miss[120] = True  # the whole frame
    clean = fill_gaps(P, R, miss, sk)
    miss[119, 3] = True  # station 4's record of the frame before
    work = _Work.start(P, R, miss, sk)
    waves = _waves(work.runs(FillSettings(), closed=True), closed=True)
    assert [sorted(w.j.tolist()) for w in waves] == [[0, 1, 2, 3], list(range(4, 16))]
    r = fill_gaps(P, R, miss, sk)
    assert r.filled[miss].all()
    np.testing.assert_allclose(r.positions[120, :3], clean.positions[120, :3], atol=1e-9)
    np.testing.assert_allclose(r.rotations[120, :3], clean.rotations[120, :3], atol=1e-12)
    for i in range(1, 16):
        np.testing.assert_allclose(_lengths(r.positions[118:122], i, i - 1), 10.0, rtol=1e-9)
    assert np.abs(r.positions[119:121] - P[119:121]).max() < 0.05  # cm, on smooth motion
