"""The paper's curves: eq. 1-3 (quadratic on the great circle, with gamma) and eq. 4 (cubic)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mocapd.interp.bezier import (
    arc_control_point,
    arc_weights,
    great_circle,
    rational_cubic,
    rational_quadratic,
)
from mocapd.interp.segment import cubic_curve
from mocapd.interp.settings import FillSettings

coord = st.floats(-1.0, 1.0, allow_nan=False)
vec3 = st.tuples(coord, coord, coord).map(np.array).filter(lambda v: np.linalg.norm(v) > 1e-3)
gammas = st.floats(0.05, 20.0)
T = np.linspace(0.0, 1.0, 41)[None]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _hint(p0: np.ndarray) -> np.ndarray:
    h = np.cross(p0, [0.36, -0.48, 0.8])
    return (h / np.linalg.norm(h))[None]


def _closed_form_angle(psi: float, gamma: float, t: np.ndarray) -> np.ndarray:
    """Angle from P0 of the eq.-1 arc: the gamma-curve at t is the gamma = 1 curve at
    s = gamma t / (1 - t + gamma t), where tan(angle - psi/2)/2 ... = (2s - 1) tan(psi/4)."""
    s = gamma * t / (1 - t + gamma * t)
    return psi / 2 + 2 * np.arctan((2 * s - 1) * np.tan(psi / 4))


@settings(max_examples=300)
@given(p0=vec3, p2=vec3, gamma=gammas, r=st.floats(0.1, 100.0))
def test_quadratic_stays_on_the_sphere(
    p0: np.ndarray, p2: np.ndarray, gamma: float, r: float
) -> None:
    P0, P2 = _unit(p0)[None], _unit(p2)[None]
    R = r * great_circle(P0, P2, np.array([gamma]), T, _hint(P0[0]))
    assert np.isfinite(R).all()
    np.testing.assert_allclose(np.linalg.norm(R, axis=-1), r, rtol=1e-12)
    np.testing.assert_allclose(R[0, 0], r * P0[0], atol=1e-12 * r)
    np.testing.assert_allclose(R[0, -1], r * P2[0], atol=1e-12 * r)


@settings(max_examples=200)
@given(p0=vec3, p2=vec3, gamma=gammas)
def test_quadratic_is_eq1_and_moves_as_gamma_says(
    p0: np.ndarray, p2: np.ndarray, gamma: float
) -> None:
    P0, P2 = _unit(p0)[None], _unit(p2)[None]
    psi = float(np.arccos(np.clip(P0[0] @ P2[0], -1, 1)))
    R = great_circle(P0, P2, np.array([gamma]), T, _hint(P0[0]))
    travelled = np.arccos(np.clip(R[0] @ P0[0], -1, 1))
    np.testing.assert_allclose(travelled, _closed_form_angle(psi, gamma, T[0]), atol=1e-7)
    if psi < np.radians(170):
        # the split evaluation is exactly eq. 1 with eq. 2-3's P1, alpha, beta
        alpha, beta = arc_weights(np.array([psi]), np.array([gamma]))
        direct = rational_quadratic(P0, arc_control_point(P0, P2), P2, alpha, beta, T)
        np.testing.assert_allclose(R, direct, atol=1e-9)
    # gamma < 1 accelerates (less than half the angle by t = 0.5), gamma > 1 decelerates
    if psi > 1e-3:
        half = float(
            np.arccos(
                np.clip(
                    great_circle(P0, P2, np.array([gamma]), np.array([[0.5]]), _hint(P0[0]))[0, 0]
                    @ P0[0],
                    -1,
                    1,
                )
            )
        )
        if gamma < 0.99:
            assert half < psi / 2
        elif gamma > 1.01:
            assert half > psi / 2


def test_quadratic_speed_ratio_is_one_over_gamma_squared() -> None:
    P0, P2 = np.array([[1.0, 0, 0]]), _unit(np.array([0.2, 1.0, 0]))[None]
    h = 1e-6
    for gamma in (0.5, 1.0, 2.0):
        g = np.array([gamma])
        ends = great_circle(P0, P2, g, np.array([[0, h, 1 - h, 1]]), np.array([[0, 0, 1.0]]))
        v0 = np.linalg.norm(ends[0, 1] - ends[0, 0])
        v1 = np.linalg.norm(ends[0, 3] - ends[0, 2])
        assert abs(v1 / v0 - 1 / gamma**2) < 1e-4


@settings(max_examples=100)
@given(p0=vec3, gamma=gammas, eps=st.sampled_from([0.0, 1e-12, 1e-8, 1e-5]), flip=st.booleans())
def test_no_nan_near_zero_and_half_turn(
    p0: np.ndarray, gamma: float, eps: float, flip: bool
) -> None:
    P0 = _unit(p0)
    off = _unit(np.cross(P0, [0.36, -0.48, 0.8]))
    P2 = _unit((-P0 if flip else P0) + eps * off)
    R = great_circle(P0[None], P2[None], np.array([gamma]), T, _hint(P0))
    assert np.isfinite(R).all()
    np.testing.assert_allclose(np.linalg.norm(R, axis=-1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(R[0, -1], P2, atol=1e-9)
    if flip and gamma == 1.0:
        # a half turn at even speed is a quarter turn from both ends half way
        assert abs(R[0, 20] @ P0) < 1e-3


def test_cubic_endpoints_and_polynomial_case() -> None:
    rng = np.random.default_rng(3)
    P = rng.normal(size=(4, 5, 2))
    t = np.linspace(0, 1, 11)[None].repeat(5, 0)
    B = rational_cubic(*P, np.ones((5, 4)), t)
    np.testing.assert_allclose(B[:, 0], P[0], atol=1e-14)
    np.testing.assert_allclose(B[:, -1], P[3], atol=1e-14)
    tt = t[..., None]
    bern = (
        (1 - tt) ** 3 * P[0][:, None]
        + 3 * tt * (1 - tt) ** 2 * P[1][:, None]
        + 3 * tt**2 * (1 - tt) * P[2][:, None]
        + tt**3 * P[3][:, None]
    )
    np.testing.assert_allclose(B, bern, atol=1e-12)


def test_cubic_weights_set_the_speed() -> None:
    # straight line, control points evenly spaced: equal weights give uniform speed;
    # weights growing towards the end decelerate (the paper's reading of w0..w3)
    P = [np.array([[float(i)]]) for i in range(4)]
    t = np.array([[0.0, 0.1, 0.9, 1.0]])
    even = rational_cubic(*P, np.ones((1, 4)), t)[0, :, 0]
    np.testing.assert_allclose(even, [0, 0.3, 2.7, 3.0], atol=1e-12)
    growing = rational_cubic(*P, np.array([[1.0, 2.0, 4.0, 8.0]]), t)[0, :, 0]
    assert growing[1] - growing[0] > growing[3] - growing[2]


@settings(max_examples=100)
@given(
    steps=st.integers(2, 60),
    v0=st.floats(-5, 5),
    v3=st.floats(-5, 5),
    w=st.tuples(*[st.floats(0.2, 5.0)] * 4),
)
def test_auto_a_matches_the_end_velocities(
    steps: int, v0: float, v3: float, w: tuple[float, float, float, float]
) -> None:
    # per frame, the curve leaves P0 at v0 and reaches P3 at v3, whatever the weights
    s = FillSettings(weights=w)
    h = 1e-7
    t = np.array([[0.0, h, 1 - h, 1.0]])
    B = cubic_curve(
        np.array([[0.0]]),
        np.array([[v0]]),
        np.array([[1.0]]),
        np.array([[v3]]),
        np.array([float(steps)]),
        t,
        s,
    )[0, :, 0]
    assert abs((B[1] - B[0]) / h / steps - v0) < 1e-4 * (1 + abs(v0))
    assert abs((B[3] - B[2]) / h / steps - v3) < 1e-4 * (1 + abs(v3))
