"""The types every tracker driver shares: records, decoder events, set-up steps, settings.

Drivers are sans-I/O (as h11 and wsproto are): a :class:`Decoder` takes bytes and returns
records and events; an encoder turns records into the exact bytes the device sends; the set-up
conversation is a list of :class:`SetupStep` that the daemon plays on the real port. No driver
opens a port, reads a clock or touches asyncio, so the same code runs live, in replay and in the
fuzzer.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Literal, NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class Record(NamedTuple):
    """One station's measurement, exactly as the device sent it.

    Values are not converted: ``position`` is in the unit on the wire (Polhemus: the unit the
    device was set to, see :attr:`DeviceSettings.units`; Flock: inches), angles in degrees,
    the quaternion ``(w, x, y, z)`` as the device orders it. Fields the output list did not
    carry are ``None``, so the daemon can tell "not sent" from zero.

    A ``NamedTuple`` rather than a frozen dataclass: it is just as immutable, but a frozen
    dataclass costs about 2.4 us to build (``object.__setattr__`` per field) against 0.4 us for
    a tuple, and the decoders must build over a million of these per second. Use
    ``record._replace(...)`` where ``dataclasses.replace`` would have been used.

    Fields: ``station`` (as the device numbers it, 1-based; Flock: the FBB address),
    ``position``, ``euler`` (azimuth, elevation, roll in degrees, R = Rz(az) Ry(el) Rx(roll)),
    ``quaternion`` (sensor-to-transmitter, w first), ``timestamp_ms`` (device clock, Polhemus
    item 8, wraps at 2**32), ``frame_count`` (Polhemus item 9, wraps at 2**32), ``error``
    (the device's error / status code for this record, 0 means none; the driver's
    ``record_fault`` says what other values mean), ``distortion`` (Polhemus item 11).
    """

    station: int
    position: Vec3 | None = None
    euler: Vec3 | None = None
    quaternion: Quat | None = None
    timestamp_ms: int | None = None
    frame_count: int | None = None
    error: int = 0
    distortion: int | None = None
    button: int | None = None
    """Stylus / mouse buttons pressed, bit 0 = the first (LIBERTY item 10, FASTRAK item 16,
    Flock button mode); ``None`` when the record does not carry them."""


@dataclass(frozen=True, slots=True)
class Resync:
    """The decoder lost framing and skipped ``skipped`` bytes to find the next record start."""

    skipped: int
    reason: str


@dataclass(frozen=True, slots=True)
class Rejected:
    """A candidate record of ``nbytes`` bytes failed a check (terminator, phase bit, range...)."""

    nbytes: int
    reason: str
    station: int | None = None
    """The station the bytes claimed to be, when the header was readable (a corrupt record)."""


@dataclass(frozen=True, slots=True)
class Reply:
    """A non-measurement message from the device (status, WhoAmI, active-station map...)."""

    kind: str
    data: bytes


IntColumn = NDArray[np.integer[Any]]


class RecordArrays(NamedTuple):
    """The fields of a :class:`PackedRecords` as arrays, one row per record: integer fields as
    views of the bytes in the wire's own types (no copy), values as float64."""

    station: IntColumn
    error: IntColumn
    values: NDArray[np.float64]
    """(n, width): the fields of ``present`` among position, Euler, quaternion, in that order,
    exactly the floats the records hold."""
    present: tuple[bool, bool, bool]
    """Whether position, Euler and quaternion are in the output list."""
    timestamp_ms: IntColumn | None
    frame_count: IntColumn | None
    button: IntColumn | None = None
    """The stylus buttons (:attr:`Record.button`), where the output list carries them."""


class PackedLayout(Protocol):
    """Reads the bytes of a :class:`PackedRecords` (one per output list)."""

    def records(self, data: bytes) -> list[Record]: ...

    def arrays(self, data: bytes) -> RecordArrays: ...


class PackedRecords(NamedTuple):
    """Whole records back to back, each of which passed every check that makes a
    :class:`Record`, kept as their bytes.

    Decoders of fixed-size binary records built with ``packed=True`` emit these for such spans,
    so that the daemon reads a frame's records as a few arrays rather than as one Python
    object per record (which is most of the cost of a live frame). :meth:`records` gives
    exactly the records a decoder without ``packed`` emits for the same bytes.
    """

    data: bytes
    n: int
    layout: PackedLayout

    def records(self) -> list[Record]:
        return self.layout.records(self.data)

    def arrays(self) -> RecordArrays:
        return self.layout.arrays(self.data)


Event = Record | Resync | Rejected | Reply | PackedRecords


class Decoder(Protocol):
    """Bytes in, records and events out, in stream order. Never raises on any input."""

    def feed(self, data: bytes) -> list[Event]: ...

    def flush(self) -> list[Event]:
        """End of input (a capture ended): decide on the bytes held back, so that every byte
        comes out as a record or as rejected or skipped bytes."""
        ...

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a record."""
        ...


class Encoder(Protocol):
    """Records in, the exact bytes the device would put on the wire out."""

    def encode(self, record: Record) -> bytes: ...


@dataclass(frozen=True, slots=True)
class SetupStep:
    """One command of the set-up conversation, played by the daemon on the port.

    ``expect`` is the reply check: ``None`` when the device sends nothing back; otherwise a
    :class:`ReplyCheck` that the daemon feeds the bytes received after ``send`` until it
    answers. ``settle_s`` is how long the device needs before the next command (e.g. after a
    reset).
    """

    send: bytes
    description: str
    expect: ReplyCheck | None = None
    timeout_s: float = 1.0
    settle_s: float = 0.0
    once: bool = False
    """Played by the first set-up of a run only, not after a reconnect: an action that takes
    the sensor's pose at that moment (boresight), which a reconnect would redo at another."""


class ReplyCheck(Protocol):
    """Decides whether the bytes received so far are the expected reply.

    Returns the number of bytes the reply used once it is complete and valid, ``None`` while
    more bytes are needed, and raises :class:`UnexpectedReply` when the bytes cannot be it.
    """

    description: str

    def __call__(self, received: bytes) -> int | None: ...


class UnexpectedReply(Exception):  # noqa: N818 (the contract names it so)
    """The device answered a set-up command with something else than expected."""


Hemisphere = Literal["+x", "-x", "+y", "-y", "+z", "-z", "track"]
HEMISPHERES: dict[str, Vec3] = {
    "+x": (1.0, 0.0, 0.0),
    "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0),
    "-y": (0.0, -1.0, 0.0),
    "+z": (0.0, 0.0, 1.0),
    "-z": (0.0, 0.0, -1.0),
}
"""The fixed hemispheres as the unit vector pointing into them (``track``: the device follows
the sensor across hemispheres by itself, where it can)."""


@dataclass(frozen=True, slots=True)
class Alignment:
    """A reference frame for the output: its origin (device units) and the azimuth,
    elevation and roll of its axes, both in the transmitter's frame."""

    origin: Vec3 = (0.0, 0.0, 0.0)
    angles: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class StationControls:
    """The device controls of one station, as configured (``None``: left as the device has
    it). Lengths are in the device's unit (:attr:`DeviceSettings.units`; Flock: inches)."""

    hemisphere: Hemisphere | None = None
    boresight: Vec3 | None = None
    """Reference angles: at the (first) set-up, the sensor's orientation becomes these."""
    alignment: Alignment | None = None
    stylus: bool = False
    tip_offset: Vec3 | None = None
    """The stylus tip in the sensor's frame: positions are the tip's."""

    def set_names(self) -> list[str]:
        """The configuration keys of the controls that are set."""
        return [
            name
            for name in ("hemisphere", "boresight", "alignment", "stylus", "tip_offset")
            if getattr(self, name) not in (None, False)
        ]

    def scaled(self, k: float) -> StationControls:
        """The same controls with their lengths (the tip offset, the alignment's origin) times
        ``k``: from the configured unit to the device's."""

        def times(v: Vec3) -> Vec3:
            return v[0] * k, v[1] * k, v[2] * k

        a = self.alignment
        return replace(self, tip_offset=self.tip_offset and times(self.tip_offset),
                       alignment=a and Alignment(times(a.origin), a.angles))  # fmt: skip


NO_CONTROLS = StationControls()


@dataclass(frozen=True, slots=True)
class ValueCode:
    """How a record's values travel on the line, so that the pipeline can tell the values one
    flipped bit away from the one received (the formats carry no checksum:
    :mod:`mocapd.pipeline.flips`).

    ``float32``: each value is an IEEE single (Polhemus binary). Otherwise each value is a
    signed 16-bit word times ``scales[column] / 32768`` of which bits ``low_bit`` to 15 travel
    (Ascension's words: two low bits dropped); ``scales`` holds one entry per raw column
    (position 3, Euler 3, quaternion 4), negative where the record negates what came."""

    float32: bool
    scales: tuple[float, ...] = ()
    low_bit: int = 0


FLOAT32 = ValueCode(float32=True)


@dataclass(frozen=True, slots=True)
class DeviceSettings:
    """What the daemon's configuration tells a driver about the device.

    One type for all families: each driver reads the fields that apply to it and ignores the
    rest (``output`` is Polhemus-only, ``record`` / ``full_scale_in`` Flock-only).
    """

    stations: tuple[int, ...] = (1,)
    units: Literal["cm", "in"] = "cm"
    output: tuple[int, ...] = (2, 4, 1)
    record: Literal["pos_ang", "pos_quat"] = "pos_ang"
    full_scale_in: Literal[36, 72, 144] = 36
    model: str | None = None
    """Device model within the family (``liberty``, ``latus``, ``patriot``...), where it matters."""
    controls: tuple[tuple[int, StationControls], ...] = ()
    """Per station, the device controls set in the configuration (stations not listed: none)."""

    def station_controls(self, station: int) -> StationControls:
        return dict(self.controls).get(station, NO_CONTROLS)


def station_problems(stations: tuple[int, ...], first: int, last: int, device: str) -> list[str]:
    """What is wrong with a station list for a device numbering its stations first..last."""
    problems = [] if stations else ["stations: none given"]
    problems += [
        f"stations: {s} is outside {first}..{last} ({device})"
        for s in stations
        if not first <= s <= last
    ]
    if len(set(stations)) != len(stations):
        problems.append("stations: a station is listed twice")
    return problems


def control_problems(
    settings: DeviceSettings, supported: frozenset[str], device: str, track: bool
) -> list[str]:
    """What the configured controls ask of a device that has only ``supported`` (``track``:
    it can follow the hemisphere by itself); each problem names the key."""
    problems = []
    for station, c in settings.controls:
        key = f"controls.{station}"
        if station not in settings.stations:
            problems.append(f"{key}: station {station} is not in tracker.stations")
        for name in c.set_names():
            if name not in supported:
                problems.append(f"{key}.{name}: the {device} has no such control")
        if c.hemisphere == "track" and not track and "hemisphere" in supported:
            problems.append(
                f"{key}.hemisphere: the {device} cannot track the hemisphere; give one of "
                + ", ".join(HEMISPHERES)
            )
    return problems
