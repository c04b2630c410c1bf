"""Independent references the tests check mocapd against: nothing here calls mocapd's own
rotation, unit, fill or wire code.

What is true about a published value comes from three places only:

* the motion the emulator (or a golden's capture) was told to play, ``generated_arm`` with its
  seed: its positions (cm) and rotation matrices are the input, never the product's output;
* exact constants (1 in = 2.54 cm by definition, 1 cm = 10 mm, 1 m = 100 cm) and the wire
  format's documented decimals (``docs/wire-format.md``);
* rotations written here from the equations: R = Rz(az) Ry(el) Rx(roll), and the unit
  quaternion of the same rotation.

So a mutant that changes a constant, a conversion or a rounding in mocapd changes what it
publishes and no longer matches these.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

CM_PER_UNIT_EXACT = {"cm": 1.0, "in": 2.54, "mm": 0.1, "m": 100.0}
"""Length of one unit in centimetres: the inch is 2.54 cm exactly (1959 international yard)."""
POSITION_DECIMALS = {"cm": 4, "in": 4, "mm": 3, "m": 6}
"""docs/wire-format.md: 4 decimals in cm and in, 3 in mm, 6 in m."""
ANGLE_DECIMALS = 4
QUAT_DECIMALS = 6
TIME_DECIMALS = 6
FLOAT32_REL = 2.0**-24
"""Relative rounding of a float32 (half an ulp): the Polhemus binary formats carry float32."""


def _matrices(rows: list[list[FloatArray]]) -> FloatArray:
    return np.stack([np.stack(row, -1) for row in rows], -2)


def rz(a: FloatArray) -> FloatArray:
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return _matrices([[c, -s, z], [s, c, z], [z, z, o]])


def ry(a: FloatArray) -> FloatArray:
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return _matrices([[c, z, s], [z, o, z], [-s, z, c]])


def rx(a: FloatArray) -> FloatArray:
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return _matrices([[o, z, z], [z, c, -s], [z, s, c]])


def matrix_from_euler(euler_deg: FloatArray) -> FloatArray:
    """(..., 3) azimuth, elevation, roll (degrees) -> (..., 3, 3) = Rz(az) Ry(el) Rx(roll)."""
    e = np.deg2rad(np.asarray(euler_deg, dtype=np.float64))
    return rz(e[..., 0]) @ ry(e[..., 1]) @ rx(e[..., 2])


def euler_from_matrix(R: FloatArray) -> FloatArray:
    """(..., 3, 3) -> (..., 3) degrees, the textbook Z-Y-X reading (away from gimbal lock):
    az = atan2(R10, R00), el = -asin(R20), roll = atan2(R21, R22)."""
    R = np.asarray(R, dtype=np.float64)
    az = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    el = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    return np.rad2deg(np.stack([az, el, roll], axis=-1))


def quat_from_euler(euler_deg: FloatArray) -> FloatArray:
    """(..., 3) degrees -> (..., 4) w, x, y, z of Rz(az) Ry(el) Rx(roll), w >= 0: the product of
    the three half-angle quaternions qz * qy * qx, multiplied out."""
    h = np.deg2rad(np.asarray(euler_deg, dtype=np.float64)) / 2
    cz, sz = np.cos(h[..., 0]), np.sin(h[..., 0])
    cy, sy = np.cos(h[..., 1]), np.sin(h[..., 1])
    cx, sx = np.cos(h[..., 2]), np.sin(h[..., 2])
    q = np.stack(
        [
            cz * cy * cx + sz * sy * sx,
            cz * cy * sx - sz * sy * cx,
            cz * sy * cx + sz * cy * sx,
            sz * cy * cx - cz * sy * sx,
        ],
        axis=-1,
    )
    return np.where(q[..., :1] < 0, -q, q)


def rotation_angle_deg(a: FloatArray, b: FloatArray) -> FloatArray:
    """Angle of the rotation between two rotation matrices (degrees): acos((tr(A^T B) - 1) / 2)."""
    tr = np.einsum("...ij,...ij->...", np.asarray(a), np.asarray(b))
    return np.rad2deg(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))


def angle_diff_deg(a: Sequence[float] | FloatArray, b: Sequence[float] | FloatArray) -> FloatArray:
    """Per component a - b folded into [-180, 180): Euler angles wrap at +-180."""
    return (np.subtract(a, b) + 180.0) % 360.0 - 180.0


def float32(x: FloatArray) -> FloatArray:
    """What a float32 field carries of ``x``."""
    return np.asarray(x, dtype=np.float64).astype(np.float32).astype(np.float64)


def wire_tolerance(value: FloatArray, decimals: int, rel: float = FLOAT32_REL) -> FloatArray:
    """How far a published number may be from the true value when only the wire's rounding
    (half its last decimal) and the device format's own rounding (``rel`` of the value) stand
    between them, plus float noise."""
    return 0.5 * 10.0**-decimals + rel * np.abs(value) + 1e-9


def arm_truth(
    seconds: float, rate_hz: float, n_stations: int, seed: int
) -> tuple[FloatArray, FloatArray]:
    """(positions cm (F, S, 3), rotation matrices (F, S, 3, 3)) of the seeded motion the
    emulator and the golden captures play: the input, not a product output."""
    from mocapd.emulator.motion import generated_arm

    m = generated_arm(seconds=seconds, rate_hz=rate_hz, n_stations=n_stations, seed=seed)
    return np.asarray(m.positions), np.asarray(m.rotations)
