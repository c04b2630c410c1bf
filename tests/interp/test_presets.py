"""``preset: paper`` and ``preset: paper-cubic`` against the paper's equations, written out here
from ``../shared/method.md`` (eq. 1-4, section 4, step 4) without the product's functions, on
rigid chains whose sensors' Ax lies along their segment (the paper's assumption)."""

from __future__ import annotations

import numpy as np
import pytest

from mocapd.interp import FillSettings, Skeleton, fill_gaps

Array = np.ndarray
STATIONS = (1, 2, 3)
PARENTS = {2: 1, 3: 2}
LENGTHS = {2: 31.0, 3: 27.0}  # cm


def _rot(v: Array) -> Array:
    """Rodrigues: rotation vectors (..., 3) -> matrices (..., 3, 3)."""
    a = np.linalg.norm(v, axis=-1)[..., None, None]
    k = v / np.where(a[..., 0] > 0, a[..., 0], 1.0)
    K = np.zeros((*v.shape[:-1], 3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    return np.asarray(np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K)


def _chain(F: int, seed: int) -> tuple[Array, Array]:
    """A rigid three-sensor arm: positions (F, 3, 3) in cm, rotations (F, 3, 3, 3); each child
    at its parent's position plus its length along its own Ax."""
    rng = np.random.default_rng(seed)
    k = np.arange(F)[:, None]

    def smooth() -> Array:
        w, ph, amp = rng.uniform(0.02, 0.06, 3), rng.uniform(0, 6, 3), rng.uniform(0.3, 0.9, 3)
        return np.asarray(amp * np.sin(w * k + ph) + rng.uniform(-1, 1, 3))

    R = np.empty((F, 3, 3, 3))
    P = np.empty((F, 3, 3))
    R[:, 0] = _rot(smooth())
    P[:, 0] = 10 * np.sin(0.03 * k + rng.uniform(0, 6, 3)) + 50
    for i, s in ((1, 2), (2, 3)):
        R[:, i] = R[:, i - 1] @ _rot(smooth())  # parent's rotation times the joint's
        P[:, i] = P[:, i - 1] + LENGTHS[s] * R[:, i, :, 0]
    return P, R


def _turn(a: Array, b: Array) -> Array:
    """The smallest rotation taking unit a to unit b."""
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    if s < 1e-15:
        return np.eye(3)
    return _rot(axis / s * np.arctan2(s, np.dot(a, b)))


def _arc(P0: Array, P2: Array, gamma: float, t: Array) -> Array:
    """Eq. 1-3: the quadratic rational Bezier from unit P0 to unit P2 (O the origin)."""
    cos_psi = np.dot(P0, P2)
    P1 = (P0 + P2) / (1 + cos_psi)  # eq. 3: on O + s (OP0 + OP2), P1 . P0 = 1
    alpha = gamma * np.sqrt((1 + cos_psi) / 2)  # eq. 2: gamma cos(psi / 2)
    beta = gamma**2
    b0, b1, b2 = (1 - t) ** 2, 2 * t * (1 - t) * alpha, t**2 * beta
    return np.asarray(
        (b0[:, None] * P0 + b1[:, None] * P1 + b2[:, None] * P2) / (b0 + b1 + b2)[:, None]
    )


def _cubic(P: list[Array], w: Array, t: Array) -> Array:
    """Eq. 4."""
    tau = 1 - t
    b = np.stack([tau**3, 3 * t * tau**2, 3 * t**2 * tau, t**3], axis=1) * w
    return np.asarray(b @ np.stack(P) / b.sum(axis=1)[:, None])


def _angles(v: Array, e1: Array, e2: Array, pole: Array) -> Array:
    """(theta, phi) of unit v in the gap's frame (pole normal to both end directions)."""
    return np.array([np.arccos(np.dot(v, pole)), np.arctan2(np.dot(v, e2), np.dot(v, e1))])


def _direction(u: dict[int, Array], s: int, e: int, t: Array, preset: str, a_cubic: float) -> Array:
    """Step 2: the unit direction at the gap parameters t from the unit directions u[frame]."""
    u0, u2 = u[s], u[e]
    if preset == "paper":
        return _arc(u0, u2, 1.0, t)
    # the cubic in (theta, phi); the frame: pole normal to both ends, phi = 0 at the start
    pole = np.cross(u0, u2) / np.linalg.norm(np.cross(u0, u2))
    e1, e2 = u0, np.cross(pole, u0)
    A = {f: _angles(v, e1, e2, pole) for f, v in u.items()}
    P0, P3 = A[s], A[e]
    P1 = P0 + a_cubic * (P0 - A[s - 1])  # P0' one frame before the start frame
    P2 = P3 + a_cubic * (P3 - A[e + 1])  # P3' one frame after the end frame
    th, ph = _cubic([P0, P1, P2, P3], np.ones(4), t).T
    return np.asarray(
        (np.sin(th) * np.cos(ph))[:, None] * e1
        + (np.sin(th) * np.sin(ph))[:, None] * e2
        + np.cos(th)[:, None] * pole
    )


def _pose(A: dict[int, Array], s: int, e: int, d: Array, t: Array) -> Array:
    """Section 4: the sensor's axes along the directions d (T, 3), from its rotations A[frame]
    (Ax along the segment): the end frame's axes turned so that its Ax is the start's, Ay on
    the quadratic arc (gamma 1) between the two, each turned so that Ax is d; Az = Ax x Ay."""
    Ax0, Ax2 = A[s][:, 0], A[e][:, 0]
    Ay0, Ay2 = A[s][:, 1], _turn(Ax2, Ax0) @ A[e][:, 1]
    Ay = _arc(Ay0, Ay2, 1.0, t)
    out = np.empty((len(t), 3, 3))
    for k in range(len(t)):
        y = _turn(Ax0, d[k]) @ Ay[k]
        out[k] = np.stack([d[k], y, np.cross(d[k], y)], axis=1)
    return out


def reference(
    P: Array, R: Array, s: int, e: int, which: list[int], preset: str
) -> tuple[Array, Array]:
    """The paper's fill of the stations ``which`` (indices, parents first) over frames s+1..e-1,
    each child in its parent's frame (measured or filled), connected down the chain (step 4).
    Roots (the rule beyond the paper): orientation by the same direction + twist on their own
    Ax, position on the Cartesian cubic with one-frame tangents (a = (n+1)/3 for paper, 10 for
    paper-cubic)."""
    P, R = P.copy(), R.copy()
    gap = np.arange(s + 1, e)
    t = (gap - s) / (e - s)
    a_cubic = 10.0
    frames = [s - 1, s, e, e + 1]
    for i in which:
        if i == 0:
            u = {f: R[f, 0][:, 0] for f in frames}
            d = _direction(u, s, e, t, preset, a_cubic)
            R[gap, 0] = _pose({f: R[f, 0] for f in frames}, s, e, d, t)
            a = (e - s) / 3 if preset == "paper" else a_cubic
            p0, p3 = P[s, 0], P[e, 0]
            c = [p0, p0 + a * (p0 - P[s - 1, 0]), p3 + a * (p3 - P[e + 1, 0]), p3]
            P[gap, 0] = _cubic(c, np.ones(4), t)
            continue
        # step 1: the segment vector and the sensor's rotation in the parent sensor's frame
        V = {f: R[f, i - 1].T @ (P[f, i] - P[f, i - 1]) for f in frames}
        A = {f: R[f, i - 1].T @ R[f, i] for f in frames}
        L = np.linalg.norm(V[s])
        d = _direction({f: v / np.linalg.norm(v) for f, v in V.items()}, s, e, t, preset, a_cubic)
        local = _pose(A, s, e, d, t)
        # step 4: p = p_parent + R_parent Vs, R = R_parent As
        P[gap, i] = P[gap, i - 1] + np.einsum("kij,kj->ki", R[gap, i - 1], L * d)
        R[gap, i] = R[gap, i - 1] @ local
    return P, R


CASES = {"root": [0], "child": [2], "parent+child": [1, 2], "whole arm": [0, 1, 2]}


@pytest.mark.parametrize("preset", ["paper", "paper-cubic"])
@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("n_gap", [2, 5, 20])
@pytest.mark.parametrize("seed", [1, 2])
def test_preset_is_the_papers_method(preset: str, case: str, n_gap: int, seed: int) -> None:
    F = 60
    P, R = _chain(F, seed)
    s = 20
    e = s + n_gap + 1
    which = CASES[case]
    miss = np.zeros((F, 3), bool)
    miss[s + 1 : e, which] = True
    settings = FillSettings.from_mapping({"preset": preset})
    got = fill_gaps(P, R, miss, Skeleton.from_parents(STATIONS, PARENTS), settings)
    want_P, want_R = reference(P, R, s, e, which, preset)
    gap = slice(s + 1, e)
    assert got.filled[gap, which].all()
    dp = np.abs(got.positions[gap] - want_P[gap]).max() * 10  # mm
    dr = np.degrees(
        np.linalg.norm(got.rotations[gap] - want_R[gap], axis=(-2, -1)).max() / np.sqrt(2)
    )
    assert dp <= 1e-9, f"position differs by {dp:.3g} mm"
    assert dr <= 1e-9, f"orientation differs by {dr:.3g} deg"
    # and the reference is not the measured motion (the test could fail)
    assert np.abs(want_P[gap] - P[gap]).max() > 1e-3


def test_per_segment_curve_is_the_papers_example_arm() -> None:
    """The paper's example: upper arm on the cubic (a = 10), forearm on the quadratic."""
    F, s, e = 60, 20, 31
    P, R = _chain(F, 3)
    miss = np.zeros((F, 3), bool)
    miss[s + 1 : e, 1:] = True
    settings = FillSettings.from_mapping(
        {"preset": "paper-cubic", "segment_curve": {3: "quadratic"}}
    )
    got = fill_gaps(P, R, miss, Skeleton.from_parents(STATIONS, PARENTS), settings)
    cubic_P, cubic_R = reference(P, R, s, e, [1], "paper-cubic")
    want_P, want_R = reference(cubic_P, cubic_R, s, e, [2], "paper")
    gap = slice(s + 1, e)
    assert np.abs(got.positions[gap] - want_P[gap]).max() * 10 <= 1e-9
    assert np.abs(got.rotations[gap] - want_R[gap]).max() <= 1e-11
    all_cubic = reference(P, R, s, e, [1, 2], "paper-cubic")[0]
    assert np.abs(all_cubic[gap, 2] - want_P[gap, 2]).max() > 1e-3  # the choice matters


def test_preset_keys_can_be_overridden_and_unknown_presets_named() -> None:
    s = FillSettings.from_mapping({"preset": "paper", "gamma": 1.5})
    assert (s.curve, s.anchor_frame, s.gamma, s.twist_gamma) == ("quadratic", "parent", 1.5, 1.0)
    with pytest.raises(ValueError, match="preset: 'papers' is not one of paper, paper-cubic"):
        FillSettings.from_mapping({"preset": "papers"})
    with pytest.raises(ValueError, match="segment_curve: "):
        FillSettings.from_mapping({"segment_curve": {3: "linear"}})
