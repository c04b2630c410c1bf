"""What the device controls do to an emulated sensor's output, as the devices do it.

* Hemisphere: a magnetic tracker measures the dipole field, which is the same at ``p`` and
  ``-p``, so it reports the one of the two in its hemisphere (``p . h >= 0``): with the wrong
  hemisphere every position comes out mirrored through the transmitter, orientations
  unchanged. Hemisphere tracking keeps the sign it had when tracking began and follows the
  sensor across. Until a hemisphere command arrives the emulator reports the true position
  (its power-up hemisphere is taken to be the one the motion is in), so that an emulator whose
  controls were never set plays the motion as it is.
* Tip offset: the position reported is that of the point ``R @ offset`` from the sensor.
* Alignment: positions and orientations are given in a frame with origin ``O`` and axes
  ``A`` (columns): ``A.T @ (p - O)`` and ``A.T @ R``. The Flock's reference frame turns the
  orientation only.
* Boresight: at the command, a sensor-side rotation ``C`` is fixed so that the output
  orientation is the reference angles: ``A.T @ R0 @ C = Ref``; afterwards ``A.T @ R @ C``.
* Buttons: pressed in the streamed frames the emulator is told (``--press``), as a bitmask.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from mocapd.interp import euler_to_matrix

FloatArray = NDArray[np.float64]


@dataclass
class SensorControls:
    """One station's control state (lengths in cm, in the transmitter's frame)."""

    hemisphere: FloatArray | None = None
    """The fixed hemisphere's vector; ``None``: report the true position."""
    tracking: bool = False
    track_sign: float | None = None
    """Hemisphere tracking: the sign taken at the first frame after it began."""
    tip_cm: FloatArray = field(default_factory=lambda: np.zeros(3))
    origin_cm: FloatArray = field(default_factory=lambda: np.zeros(3))
    axes: FloatArray = field(default_factory=lambda: np.eye(3))
    align_positions: bool = True
    boresight: FloatArray | None = None
    """The sensor-side rotation ``C`` a boresight fixed; ``None``: none."""
    button_mode: bool = True
    """Whether the button state goes into the records (Flock button mode; Polhemus: always,
    where the output list carries it)."""

    active: bool = False
    """Whether a command changed anything: only then is the output transformed (a frame of
    a device whose controls were never set costs nothing more)."""

    def set_hemisphere(self, vector: FloatArray, position_cm: FloatArray) -> None:
        """``vector`` 0,0,0 turns on tracking, which starts from the current hemisphere."""
        self.active = True
        if not vector.any():
            current = self.hemisphere if self.hemisphere is not None else position_cm
            self.tracking = True
            self.track_sign = 1.0 if float(position_cm @ current) >= 0 else -1.0
            self.hemisphere = None
            return
        self.tracking = False
        self.hemisphere = vector / np.linalg.norm(vector)

    def set_alignment(
        self, origin_cm: FloatArray, x_point: FloatArray, y_point: FloatArray
    ) -> bool:
        """The Polhemus alignment from its three points; False when they make no frame."""
        x = x_point - origin_cm
        y = y_point - origin_cm
        nx = np.linalg.norm(x)
        z = np.cross(x, y)
        nz = np.linalg.norm(z)
        if nx == 0 or nz == 0:
            return False
        x, z = x / nx, z / nz
        self.active = True
        self.origin_cm = origin_cm
        self.axes = np.column_stack([x, np.cross(z, x), z])
        return True

    def set_reference_angles(self, angles_deg: FloatArray) -> None:
        """The Flock's reference frame: orientation only."""
        self.axes = euler_to_matrix(angles_deg)
        self.align_positions = False
        self.active = True

    def set_boresight(self, reference_deg: FloatArray, rotation: FloatArray) -> None:
        """Fix ``C`` so that the sensor's orientation now (``rotation``) reads as the
        reference angles."""
        ref = euler_to_matrix(reference_deg)
        self.boresight = rotation.T @ self.axes @ ref
        self.active = True

    def set_tip(self, tip_cm: FloatArray) -> None:
        self.tip_cm = tip_cm
        self.active = True

    def apply(self, position_cm: FloatArray, rotation: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The position (cm) and sensor-to-output rotation the device reports."""
        p = position_cm
        if self.tracking:
            p = p * (self.track_sign or 1.0)
        elif self.hemisphere is not None and float(p @ self.hemisphere) < 0:
            p = -p
        p = p + rotation @ self.tip_cm
        r = rotation if self.boresight is None else rotation @ self.boresight
        if self.align_positions:
            p = self.axes.T @ (p - self.origin_cm)
        return p, self.axes.T @ r


def parse_presses(options: list[str]) -> dict[int, list[tuple[int, int]]]:
    """``STATION=LO-HI[,LO-HI...]`` (streamed-frame indices, HI included) per option."""
    presses: dict[int, list[tuple[int, int]]] = {}
    for option in options:
        station, sep, frames = option.partition("=")
        try:
            spans = []
            for part in frames.split(","):
                lo, _, hi = part.partition("-")
                spans.append((int(lo), int(hi or lo)))
            presses.setdefault(int(station), []).extend(spans)
        except ValueError:
            raise ValueError(f"--press: {option!r} is not STATION=LO-HI[,LO-HI]") from None
        if not sep:
            raise ValueError(f"--press: {option!r} is not STATION=LO-HI[,LO-HI]")
    return presses


def pressed(spans: list[tuple[int, int]], index: int) -> int:
    """The button bitmask at streamed frame ``index``: the first button during the spans."""
    return 1 if any(lo <= index <= hi for lo, hi in spans) else 0


class PoseSource(Protocol):
    """What the Polhemus control commands need of a device."""

    stations: tuple[int, ...]
    sensors: dict[int, SensorControls]
    units: Literal["cm", "in"]

    def current_pose(self, station: int, now: float) -> tuple[FloatArray, FloatArray]: ...


ReplyFormat = Callable[[int, bytes, tuple[float, ...]], bytes]
"""The answer to a query: station, the command letter, the values (binary or text)."""


class PolhemusControlCommands:
    """``H``, ``A``, ``N`` and the boresight (LIBERTY ``B<st>,az,el,roll,reset``; FASTRAK
    ``G<st>,az,el,roll`` then ``B<st>``) with values to set, without to ask for them."""

    LETTERS = frozenset(b"HANBG")

    def __init__(self, device: PoseSource, reference_command: bool) -> None:
        self._device = device
        self._fastrak = reference_command
        self._reference: dict[int, FloatArray] = {}
        self._values: dict[tuple[int, bytes], tuple[float, ...]] = {}
        """What was set, in the units given, for the queries."""

    def reset(self) -> None:
        self._reference.clear()
        self._values.clear()

    def __call__(self, letter: int, arg: bytes, now: float, reply: ReplyFormat) -> bytes | None:
        """The answer (may be empty) to a control command; ``None`` for a malformed one."""
        dev = self._device
        head, _, rest = arg.partition(b",")
        if head == b"*":
            stations = dev.stations
        else:
            try:
                stations = (int(head),)
            except ValueError:
                return None
            if stations[0] not in dev.stations:
                return None
        try:
            values = tuple(float(v) for v in rest.split(b",")) if rest else ()
        except ValueError:
            return None
        key = bytes([letter])
        if not values and not (letter == ord("B") and self._fastrak):
            if letter == ord("B") or len(stations) != 1:
                return None
            return reply(stations[0], key, self._values.get((stations[0], key), ()))
        cm = 2.54 if dev.units == "in" else 1.0
        for st in stations:
            sensor = dev.sensors[st]
            p, r = dev.current_pose(st, now)
            v = np.array(values, dtype=np.float64)
            if letter == ord("H") and len(v) == 3:
                sensor.set_hemisphere(v, p)
            elif letter == ord("N") and len(v) == 3:
                sensor.set_tip(v * cm)
            elif letter == ord("A") and len(v) == 9:
                if not sensor.set_alignment(v[0:3] * cm, v[3:6] * cm, v[6:9] * cm):
                    return None
            elif letter == ord("G") and len(v) == 3:
                self._reference[st] = v
            elif letter == ord("B") and self._fastrak and not len(v):
                sensor.set_boresight(self._reference.get(st, np.zeros(3)), r)
            elif letter == ord("B") and not self._fastrak and len(v) in (3, 4):
                sensor.set_boresight(v[:3], r)
            else:
                return None
            self._values[(st, key)] = values
        return b""
