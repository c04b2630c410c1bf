"""Spherical coordinates in a frame chosen per gap, for the (theta, phi) cubic of section 3.2.

In a fixed frame, theta degenerates at the poles and phi jumps at +-180 degrees. Each gap gets
its own frame instead: the pole is the normal of the great circle through the two end directions,
so both ends sit on the equator (theta = 90 degrees, as far from either pole as possible) with
phi = 0 at the start and phi = psi (0..180 degrees) at the end, and nearby frames never wrap.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mocapd.interp.rotations import cross, dot, fallback, perpendicular, unit

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SphereFrame:
    """Per-gap orthonormal frame, ``basis`` (G, 3, 3) with columns e1 (phi = 0), e2
    (phi = 90 deg) and the pole (theta = 0): kept as one array because both conversions are
    a product with it."""

    basis: FloatArray

    @property
    def pole(self) -> FloatArray:
        return self.basis[..., 2]


def gap_frame(d0: FloatArray, d1: FloatArray, motion_hint: Callable[[], FloatArray]) -> SphereFrame:
    """Frame for unit end directions d0, d1 (G, 3). When they are (nearly) equal or opposite the
    great circle is undefined; ``motion_hint()`` (the measured direction velocity, made only
    then) picks it, and failing that any circle through d0 does."""
    n = cross(d0, d1)
    nn = np.sqrt(dot(n, n))
    ok = nn > 1e-9

    def from_hint() -> FloatArray:
        hint = unit(cross(d0, motion_hint()))
        return fallback(np.sqrt(dot(hint, hint)) > 0.5, hint, lambda: perpendicular(d0))

    pole = fallback(ok, n / np.where(ok, nn, 1.0)[:, None], from_hint)
    basis = np.empty((d0.shape[0], 3, 3))
    basis[..., 0] = e1 = unit(d0 - dot(d0, pole)[:, None] * pole)
    basis[..., 1] = cross(pole, e1)
    basis[..., 2] = pole
    return SphereFrame(basis)


def to_spherical(v: FloatArray, frame: SphereFrame) -> FloatArray:
    """Directions (G, ..., 3) -> (theta, phi) (G, ..., 2) in radians, phi in [-180, 180] degrees
    (:func:`unwrap_phi` moves it next to a reference)."""
    xyz = (v.reshape(v.shape[0], -1, 3) @ frame.basis).reshape(v.shape)
    tp = np.empty((*v.shape[:-1], 2))  # filled in place: np.stack costs more than the arithmetic
    tp[..., 0] = np.arctan2(np.hypot(xyz[..., 0], xyz[..., 1]), xyz[..., 2])
    tp[..., 1] = np.arctan2(xyz[..., 1], xyz[..., 0])
    return tp


def unwrap_phi(tp: FloatArray, phi_ref: FloatArray) -> None:
    """Move phi of (theta, phi) angles (G, ..., 2), in place, to within 180 degrees of
    ``phi_ref`` (broadcasting against (G, ...))."""
    off = tp[..., 1] - phi_ref
    # all within already (usual): the remainder costs five times this test, and would only round
    # them (np.maximum.reduce: ndarray.max without its Python wrapper)
    if np.maximum.reduce(np.abs(off), axis=None, initial=0.0) < np.pi:
        return
    tp[..., 1] = phi_ref + (off + np.pi) % (2 * np.pi) - np.pi


def from_spherical(tp: FloatArray, frame: SphereFrame) -> FloatArray:
    """(theta, phi) (G, ..., 2) -> unit directions (G, ..., 3)."""
    return to_world(on_sphere(tp), frame)


def on_sphere(tp: FloatArray) -> FloatArray:
    """(theta, phi) (G, ..., 2) -> the unit directions in the gap frame as planes (3, G, ...), a
    row of values per coordinate (so that sums over them run on whole rows)."""
    st = np.sin(tp[..., 0])
    xyz = np.empty((3, *tp.shape[:-1]))  # filled in place: np.stack costs more
    xyz[0] = st * np.cos(tp[..., 1])
    xyz[1] = st * np.sin(tp[..., 1])
    xyz[2] = np.cos(tp[..., 0])
    return xyz


def to_world(xyz: FloatArray, frame: SphereFrame) -> FloatArray:
    """Gap-frame coordinates as planes (3, G, ...) -> world directions (G, ..., 3) (one product
    per gap, on a transposed view: no copy)."""
    G = xyz.shape[1]
    flat = xyz.reshape(3, G, -1).transpose(1, 2, 0) @ frame.basis.swapaxes(-1, -2)
    return flat.reshape(*xyz.shape[1:], 3)
