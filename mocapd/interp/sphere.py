"""Spherical coordinates in a frame chosen per gap, for the (theta, phi) cubic of section 3.2.

In a fixed frame, theta degenerates at the poles and phi jumps at +-180 degrees. Each gap gets
its own frame instead: the pole is the normal of the great circle through the two end directions,
so both ends sit on the equator (theta = 90 degrees, as far from either pole as possible) with
phi = 0 at the start and phi = psi (0..180 degrees) at the end, and nearby frames never wrap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mocapd.interp.rotations import perpendicular, unit

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SphereFrame:
    """Per-gap orthonormal frame: ``e1`` (phi = 0), ``e2`` (phi = 90 deg), ``pole`` (theta = 0)."""

    e1: FloatArray
    e2: FloatArray
    pole: FloatArray


def gap_frame(d0: FloatArray, d1: FloatArray, motion_hint: FloatArray) -> SphereFrame:
    """Frame for unit end directions d0, d1 (G, 3). When they are (nearly) equal or opposite the
    great circle is undefined; ``motion_hint`` (the measured direction velocity) picks it, and
    failing that any circle through d0 does."""
    n = np.cross(d0, d1)
    hint = unit(np.cross(d0, motion_hint))
    fallback = np.where((np.linalg.norm(hint, axis=-1) > 0.5)[:, None], hint, perpendicular(d0))
    nn = np.linalg.norm(n, axis=-1)
    pole = np.where((nn > 1e-9)[:, None], n / np.where(nn > 1e-9, nn, 1.0)[:, None], fallback)
    e1 = unit(d0 - np.sum(d0 * pole, axis=-1)[:, None] * pole)
    return SphereFrame(e1, np.cross(pole, e1), pole)


def to_spherical(
    v: FloatArray, frame: SphereFrame, phi_ref: FloatArray | None = None
) -> FloatArray:
    """Directions (G, ..., 3) -> (theta, phi) (G, ..., 2) in radians. With ``phi_ref`` (G, ...)
    phi is unwrapped to lie within 180 degrees of it."""
    shape = (-1,) + (1,) * (v.ndim - 2) + (3,)
    x = np.sum(v * frame.e1.reshape(shape), axis=-1)
    y = np.sum(v * frame.e2.reshape(shape), axis=-1)
    z = np.sum(v * frame.pole.reshape(shape), axis=-1)
    theta = np.arctan2(np.hypot(x, y), z)
    phi = np.arctan2(y, x)
    if phi_ref is not None:
        phi = phi_ref + (phi - phi_ref + np.pi) % (2 * np.pi) - np.pi
    return np.stack([theta, phi], axis=-1)


def from_spherical(tp: FloatArray, frame: SphereFrame) -> FloatArray:
    """(theta, phi) (G, ..., 2) -> unit directions (G, ..., 3)."""
    shape = (-1,) + (1,) * (tp.ndim - 2) + (3,)
    st = np.sin(tp[..., 0])[..., None]
    return np.asarray(
        st * np.cos(tp[..., 1])[..., None] * frame.e1.reshape(shape)
        + st * np.sin(tp[..., 1])[..., None] * frame.e2.reshape(shape)
        + np.cos(tp[..., 0])[..., None] * frame.pole.reshape(shape),
        dtype=np.float64,
    )
