"""Euler angles as trackers report them, matrices and quaternions, including gimbal lock; the
fill's vector tools in both layouts (components last, or as planes)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mocapd.interp import euler_to_matrix, matrix_to_euler, matrix_to_quat, quat_to_matrix
from mocapd.interp.rotations import (
    cross,
    dot,
    min_rotation,
    per_vector,
    rotation_about,
    rotation_exp,
    rotation_log,
    unit,
)
from mocapd.interp.sphere import SphereFrame, from_spherical, on_sphere

angle = st.floats(-180.0, 180.0, allow_nan=False)
elevation = st.one_of(st.floats(-90.0, 90.0), st.sampled_from([-90.0, 90.0, -89.9999, 89.9999]))
wrapped = st.floats(-720.0, 720.0, allow_nan=False)


def test_axes_follow_tracker_convention() -> None:
    # azimuth turns about z (x -> y), elevation about y (x -> -z), roll about x (y -> z)
    np.testing.assert_allclose(
        euler_to_matrix(np.array([90.0, 0, 0])) @ [1, 0, 0], [0, 1, 0], atol=1e-15
    )
    np.testing.assert_allclose(
        euler_to_matrix(np.array([0, 90.0, 0])) @ [1, 0, 0], [0, 0, -1], atol=1e-15
    )
    np.testing.assert_allclose(
        euler_to_matrix(np.array([0, 0, 90.0])) @ [0, 1, 0], [0, 0, 1], atol=1e-15
    )
    # R = Rz(az) Ry(el) Rx(roll): composition order
    az, el, roll = 30.0, 20.0, 10.0
    Rz, Ry, Rx = (euler_to_matrix(np.array(e)) for e in ([az, 0, 0], [0, el, 0], [0, 0, roll]))
    np.testing.assert_allclose(euler_to_matrix(np.array([az, el, roll])), Rz @ Ry @ Rx, atol=1e-15)


@settings(max_examples=300)
@given(az=angle, el=elevation, roll=angle)
def test_euler_round_trip_matrix(az: float, el: float, roll: float) -> None:
    R = euler_to_matrix(np.array([az, el, roll]))
    back = matrix_to_euler(R)
    np.testing.assert_allclose(euler_to_matrix(back), R, atol=1e-12)
    assert -180.0 < back[0] <= 180.0 and -90.0 <= back[1] <= 90.0 and -180.0 < back[2] <= 180.0


@settings(max_examples=200)
@given(az=angle, el=st.floats(-89.0, 89.0), roll=angle)
def test_euler_round_trip_angles_away_from_lock(az: float, el: float, roll: float) -> None:
    back = matrix_to_euler(euler_to_matrix(np.array([az, el, roll])))
    diff = (back - [az, el, roll] + 180.0) % 360.0 - 180.0
    np.testing.assert_allclose(diff, 0.0, atol=1e-9)


@settings(max_examples=100)
@given(az=wrapped, el=st.floats(-89.0, 89.0), roll=wrapped)
def test_wrapped_input_angles_give_same_rotation(az: float, el: float, roll: float) -> None:
    back = matrix_to_euler(euler_to_matrix(np.array([az, el, roll])))
    diff = (back - [az, el, roll] + 180.0) % 360.0 - 180.0
    np.testing.assert_allclose(diff, 0.0, atol=1e-9)


@given(az=angle, roll=angle, sign=st.sampled_from([-1.0, 1.0]))
def test_gimbal_lock_keeps_elevation_and_the_rotation(az: float, roll: float, sign: float) -> None:
    R = euler_to_matrix(np.array([az, 90.0 * sign, roll]))
    back = matrix_to_euler(R)
    assert abs(back[1] - 90.0 * sign) < 1e-6
    assert np.isfinite(back).all()
    np.testing.assert_allclose(euler_to_matrix(back), R, atol=1e-12)


@settings(max_examples=200)
@given(az=angle, el=elevation, roll=angle)
def test_quaternion_round_trip(az: float, el: float, roll: float) -> None:
    R = euler_to_matrix(np.array([az, el, roll]))
    q = matrix_to_quat(R)
    assert q[0] >= 0
    assert abs(np.linalg.norm(q) - 1) < 1e-12
    np.testing.assert_allclose(quat_to_matrix(q), R, atol=1e-12)


def test_quaternion_of_half_turns_and_known_values() -> None:
    for axis in np.eye(3):
        R = 2 * np.outer(axis, axis) - np.eye(3)  # 180 degrees about axis
        q = matrix_to_quat(R)
        np.testing.assert_allclose(np.abs(q), [0, *axis], atol=1e-12)
    q = matrix_to_quat(euler_to_matrix(np.array([90.0, 0, 0])))
    np.testing.assert_allclose(q, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)


def test_vectorised_shapes() -> None:
    e = np.random.default_rng(0).uniform(-80, 80, size=(4, 5, 3))
    R = euler_to_matrix(e)
    assert R.shape == (4, 5, 3, 3)
    assert matrix_to_euler(R).shape == (4, 5, 3)
    assert matrix_to_quat(R).shape == (4, 5, 4)
    np.testing.assert_allclose(matrix_to_euler(R), e, atol=1e-9)


@settings(max_examples=100)
@given(st.lists(st.floats(-1, 1), min_size=6, max_size=6))
def test_min_rotation_takes_a_to_b(v: list[float]) -> None:
    a, b = np.array(v[:3]), np.array(v[3:])
    if np.linalg.norm(a) < 1e-3 or np.linalg.norm(b) < 1e-3:
        return
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    hint = np.cross(a, [0.3, -0.5, 0.8])
    R = min_rotation(a, b, hint / np.linalg.norm(hint))
    np.testing.assert_allclose(R @ a, b, atol=1e-9)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    if np.linalg.norm(np.cross(a, b)) > 1e-3:
        # smallest: turns about the axis perpendicular to both
        np.testing.assert_allclose(R @ np.cross(a, b), np.cross(a, b), atol=1e-9)


def test_min_rotation_opposite_uses_hint() -> None:
    a = np.array([1.0, 0, 0])
    R = min_rotation(a, -a, np.array([0, 0, 1.0]))
    np.testing.assert_allclose(R @ a, -a, atol=1e-12)
    np.testing.assert_allclose(R @ [0, 0, 1.0], [0, 0, 1.0], atol=1e-12)


@given(st.lists(st.floats(-1.65, 1.65), min_size=3, max_size=3))  # |r| < 170 degrees
def test_rotation_log_inverts_exp(v: list[float]) -> None:
    r = np.array(v)
    np.testing.assert_allclose(rotation_log(rotation_exp(r)), r, atol=1e-9)


def test_plane_layouts_agree_with_the_vector_layout() -> None:
    # the components along a leading axis (planes) give what the last axis gives
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(2, 7, 5, 3))
    np.testing.assert_allclose(cross(a.T, b.T, axis=0).T, np.cross(a, b), atol=1e-14)
    np.testing.assert_allclose(dot(a.T, b.T, axis=0).T, (a * b).sum(axis=-1), atol=1e-14)
    # per_vector on few and on many vectors (the copied operand) scales each vector alike
    for n in (4, 200):
        v, s = rng.normal(size=(n, 3)), rng.normal(size=n)
        np.testing.assert_array_equal(v * per_vector(s), v * s[:, None])
        np.testing.assert_allclose(np.linalg.norm(unit(v), axis=-1), 1.0, atol=1e-15)


def test_rotation_about_is_the_rotation_vector_along_the_axis() -> None:
    rng = np.random.default_rng(4)
    R = rotation_exp(rng.normal(size=(6, 9, 3)))
    axis = unit(rng.normal(size=(6, 3)))
    expected = (rotation_log(R) * axis[:, None]).sum(axis=-1)
    np.testing.assert_allclose(rotation_about(R, axis), expected, atol=1e-14)


def test_on_sphere_gives_the_gap_frame_coordinates() -> None:
    rng = np.random.default_rng(5)
    tp = rng.uniform(0, 3, size=(4, 6, 2))
    frame = SphereFrame(np.linalg.qr(rng.normal(size=(4, 3, 3)))[0])
    world = from_spherical(tp, frame)
    np.testing.assert_allclose(np.moveaxis(on_sphere(tp), 0, -1), world @ frame.basis, atol=1e-14)
