"""Polhemus Liberty-class binary: LIBERTY, LIBERTY LATUS and PATRIOT.

Each station record is an 8-byte header (preamble ``LY`` / ``LU`` / ``PA``, binary 1-based
station, initiating command ``C`` continuous or ``P`` single, error byte, reserved byte,
uint16 LE payload size) and the items of the output list (``O*,...``), floats as float32 LE.

Readings chosen where the sources disagree (see ``tracker-protocols.md`` 2.1 and 6):

* Error byte: PDI defines 0 as "no error", VRPN compares with ``' '``. The decoder keeps the raw
  byte in :attr:`Record.error` and :meth:`LibertyDriver.record_fault` treats both 0x00 and 0x20
  as no error; the encoder and emulator send 0x00 (PDI is Polhemus' own host library).
* Size field: taken as the number of payload bytes after the header (the only reading that
  fits every frame the drivers show, e.g. 33 for ``2,7,8,0``), and checked: a record whose size
  field disagrees with the configured list is rejected, which catches a device that did not
  take the ``O`` command.
* Out of range: PDI's real-time error ``PI_DEVERR_RT_OUT_OF_MAP_u`` = 49 (ASCII ``u`` in
  ASCII mode) is what the emulator sends for a sensor out of range; the other real-time codes
  (source failure 37-43 / 50-56, bit error 57) are recognised too.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from typing import Literal

from mocapd.drivers.base import (
    FLOAT32,
    DeviceSettings,
    Record,
    Reply,
    SetupStep,
    UnexpectedReply,
    ValueCode,
    control_problems,
    station_problems,
)
from mocapd.drivers.controls import liberty_boresight, liberty_query, polhemus_control_steps
from mocapd.drivers.framing import Accepted, Examined, Failed, FramedDecoder, byte_class
from mocapd.drivers.polhemus import (
    ANGLE_LIMIT_EXP,
    POSITION_LIMIT_EXP,
    UNIT_LIMIT_EXP,
    FixedRecordFraming,
    Header,
    Item,
    Layout,
    compile_layout,
    crlf,
    integer,
    resolve_items,
    space,
    vector,
)
from mocapd.drivers.replies import ReplyEventCheck, SingleFrameCheck

CMD_CONTINUOUS = 0x43
"""``C``: the initiating command of records sent in continuous mode."""
CMD_SINGLE = 0x50
"""``P``: the initiating command of a single record (by analogy with ``C``; an inference)."""
CMD_ACTIVE_STATIONS = 0x15
"""^U: the active-station-state reply (detected and active station bitmaps)."""

HEADER = struct.Struct("<2sBBBBH")
HEADER_SIZE = HEADER.size
ACTIVE_STATIONS = struct.Struct("<HH")

ITEMS: dict[int, Item] = {
    0: space(),
    1: crlf(),
    2: vector(2, "position", "position", 3, POSITION_LIMIT_EXP),
    3: vector(3, "position, extended precision", "position", 3, POSITION_LIMIT_EXP),
    4: vector(4, "Euler angles", "euler", 3, ANGLE_LIMIT_EXP),
    5: vector(5, "Euler angles, extended precision", "euler", 3, ANGLE_LIMIT_EXP),
    7: vector(7, "quaternion", "quaternion", 4, UNIT_LIMIT_EXP),
    8: integer(8, "timestamp", "timestamp_ms", "I"),
    9: integer(9, "frame count", "frame_count", "I"),
    10: integer(10, "stylus flag", "button", "I"),
    11: integer(11, "distortion level", "distortion", "i"),
}

CONTROLS = frozenset({"hemisphere", "boresight", "alignment", "stylus", "tip_offset"})
"""The device controls of every Liberty-class model (``controls.py`` sends them)."""
STYLUS_ITEM = 10

NO_ERROR = frozenset({0x00, 0x20})
OUT_OF_MAP = 49
REALTIME_ERRORS: dict[int, str] = {
    **{
        37 + i: f"source failure ({axes})"
        for i, axes in enumerate(["X", "Y", "XY", "Z", "XZ", "YZ", "XYZ"])
    },
    **{
        50 + i: f"source failure ({axes})"
        for i, axes in enumerate(["X", "Y", "XY", "Z", "XZ", "YZ", "XYZ"])
    },
    OUT_OF_MAP: "sensor out of range (out of map)",
    ord("u"): "sensor out of range (out of map)",
    57: "bit error",
}

LIBERTY_HEADER = Header(
    unpack_fmt="2xBxBxxx",
    pack_fmt="2sBBBBH",
    station_expr="h0",
    error_expr="h1",
)


@dataclass(frozen=True)
class Model:
    """What differs between the Liberty-class trackers."""

    name: str
    preamble: bytes
    max_stations: int
    rate_hz: float
    banner: bytes
    """What the device prints at power-up (the emulator sends it)."""


MODELS: dict[str, Model] = {
    "liberty": Model("liberty", b"LY", 16, 240.0, b""),
    # LATUS per-marker rate: 188 Hz is an inference, not in the consulted sources.
    "latus": Model("latus", b"LU", 12, 188.0, b""),
    # PATRIOT 60 Hz per sensor: weakly supported (PDI PI_FRATE_60, T-PLAY/hub maxFps = 60).
    "patriot": Model("patriot", b"PA", 2, 60.0, b"Patriot Ready!\n\n"),
}


def layout_for(settings: DeviceSettings) -> Layout:
    """The compiled record layout of ``settings.output`` (raises ValueError on a bad list)."""
    items, problems = resolve_items(settings.output, ITEMS)
    if problems:
        raise ValueError("; ".join(problems))
    return compile_layout(LIBERTY_HEADER, items)


class LibertyFraming(FixedRecordFraming):
    """Liberty-class framing: preamble, configured station, command ``C``/``P``, reserved 0,
    the size the output list gives, then the list (see :class:`FixedRecordFraming`).

    The ^U active-station reply is recognised too (command 0x15, size 4) and comes out as a
    :class:`Reply`.
    """

    def __init__(self, model: Model, settings: DeviceSettings) -> None:
        layout = layout_for(settings)
        self._stations = frozenset(settings.stations)
        self._payload = layout.payload_size
        header = (
            re.escape(model.preamble)
            + byte_class(self._stations)
            + b"[CP].\\x00"
            + re.escape(struct.pack("<H", self._payload))
        )
        super().__init__(layout, model.preamble, header)

    def check_header(self, buf: bytes, pos: int, final: bool) -> Examined | int:
        _, station, cmd, _err, reserved, size = HEADER.unpack_from(buf, pos)
        if cmd == CMD_ACTIVE_STATIONS:
            if size != ACTIVE_STATIONS.size or reserved != 0:
                return Failed(f"active-station reply with size {size}", True)
            if len(buf) - pos < HEADER_SIZE + size:
                return Failed("input ended inside a reply", True) if final else None
            n = HEADER_SIZE + size
            return Accepted(Reply("active_stations", bytes(buf[pos : pos + n])), n)
        if cmd not in (CMD_CONTINUOUS, CMD_SINGLE):
            return Failed(f"initiating command 0x{cmd:02x} unknown", True)
        if station not in self._stations:
            return Failed(f"station {station} not configured", True)
        if reserved != 0:
            return Failed(f"reserved byte is 0x{reserved:02x}, not 0", True, station)
        if size != self._payload:
            return Failed(
                f"size field {size}, the output list gives {self._payload}", True, station
            )
        return int(station)

    def header_ok(self, buf: bytes, pos: int) -> bool | None:
        if len(buf) - pos < HEADER_SIZE:
            return None
        _, station, cmd, _err, reserved, size = HEADER.unpack_from(buf, pos)
        return (
            station in self._stations
            and cmd in (CMD_CONTINUOUS, CMD_SINGLE)
            and reserved == 0
            and size == self._payload
        )


class LibertyEncoder:
    """Records to the exact bytes a Liberty-class device sends for them."""

    def __init__(self, model: Model, settings: DeviceSettings) -> None:
        self._pre = model.preamble
        self._layout = layout_for(settings)

    def encode(self, record: Record, command: int = CMD_CONTINUOUS) -> bytes:
        """One station record; ``command`` is ``CMD_CONTINUOUS`` or ``CMD_SINGLE``."""
        layout = self._layout
        return layout.pack.pack(
            self._pre,
            record.station,
            command,
            record.error,
            0,
            layout.payload_size,
            *layout.item_values(record),
        )


def encode_active_stations(model: Model, detected: int, active: int) -> bytes:
    """The ^U0 reply: bitmaps of detected and active stations (bit 0 = station 1).

    The header's station byte is 1 (the reference's assumption, example L4).
    """
    return HEADER.pack(
        model.preamble, 1, CMD_ACTIVE_STATIONS, 0, 0, ACTIVE_STATIONS.size
    ) + ACTIVE_STATIONS.pack(detected, active)


def station_mask(stations: tuple[int, ...] | frozenset[int]) -> int:
    return sum(1 << (s - 1) for s in stations)


class LibertyDriver:
    """The :class:`~mocapd.drivers.registry.Driver` of one Liberty-class family name.

    ``liberty`` covers the LIBERTY and (``model: latus``) the LATUS; ``patriot`` the PATRIOT.
    """

    default_baud = 115200
    has_frame_count = True

    def __init__(self, name: str, models: tuple[str, ...]) -> None:
        self.name = name
        self.models = models
        self.default_rate_hz = MODELS[models[0]].rate_hz

    def model(self, settings: DeviceSettings) -> Model:
        """The model ``settings`` names (the family's first model by default)."""
        name = settings.model or self.models[0]
        if name not in self.models:
            raise ValueError(f"model: {name!r} is not one of {', '.join(self.models)}")
        return MODELS[name]

    def rate_hz(self, settings: DeviceSettings) -> float:
        """The model's rate (LIBERTY 240 Hz, PATRIOT 60 Hz): every sensor in every frame."""
        return self.model(settings).rate_hz

    def decoder(self, settings: DeviceSettings, *, packed: bool = False) -> FramedDecoder:
        framing = LibertyFraming(self.model(settings), settings)
        framing.emit_packed = packed
        return FramedDecoder(framing)

    def encoder(self, settings: DeviceSettings) -> LibertyEncoder:
        return LibertyEncoder(self.model(settings), settings)

    def setup(self, settings: DeviceSettings) -> list[SetupStep]:
        """Power-up state (ASCII, inches, list 2,4,1, polled) to binary continuous output.

        Configuration commands get no reply from a Polhemus device, so the conversation ends
        with two questions whose answers prove the set-up took: ^U0 (are the configured
        stations detected and active?) and ``P`` (does one record per station come back in
        binary with the configured list?).
        """
        model = self.model(settings)
        stations = tuple(settings.stations)
        units = b"U1\r" if settings.units == "cm" else b"U0\r"
        output = b"O*," + b",".join(str(i).encode() for i in settings.output) + b"\r"

        def make_decoder() -> FramedDecoder:
            return self.decoder(settings)

        def verify_stations(data: bytes) -> None:
            detected, active = ACTIVE_STATIONS.unpack_from(data, HEADER_SIZE)
            for s in stations:
                bit = 1 << (s - 1)
                if not detected & bit:
                    raise UnexpectedReply(f"station {s} not detected (no sensor plugged in)")
                if not active & bit:
                    raise UnexpectedReply(f"station {s} detected but not active")

        return [
            SetupStep(
                b"P",
                "stop continuous output left on by an earlier run (bytes that follow are dropped)",
                settle_s=0.2,
            ),
            SetupStep(b"F1\r", "binary output"),
            SetupStep(units, f"units {settings.units}"),
            SetupStep(output, "output list for all stations"),
            *polhemus_control_steps(settings, liberty_query(model.preamble), liberty_boresight),
            SetupStep(
                b"\x150\r",
                "active station state (^U0)",
                ReplyEventCheck(
                    make_decoder, "active_stations", verify_stations, "^U0 station map"
                ),
            ),
            SetupStep(
                b"P",
                "one record per station in the configured format",
                SingleFrameCheck(make_decoder, stations, f"single {model.name} frame"),
            ),
            SetupStep(b"C\r", "continuous output"),
        ]

    def stop(self, settings: DeviceSettings) -> list[SetupStep]:
        """``P`` ends continuous output (and prints one last record, which is dropped)."""
        return [SetupStep(b"P", "stop continuous output", settle_s=0.1)]

    def position_unit(self, settings: DeviceSettings) -> Literal["cm", "in"]:
        return settings.units

    def value_code(self, settings: DeviceSettings) -> ValueCode:
        return FLOAT32

    def record_fault(self, record: Record) -> str | None:
        if record.error in NO_ERROR:
            return None
        return REALTIME_ERRORS.get(record.error, f"device error code {record.error}")

    def validate(self, settings: DeviceSettings) -> list[str]:
        problems: list[str] = []
        try:
            model = self.model(settings)
        except ValueError as exc:
            return [str(exc)]
        problems.extend(resolve_items(settings.output, ITEMS)[1])
        problems += control_problems(settings, CONTROLS, model.name.upper(), track=True)
        problems += [
            f"controls.{st}.stylus: needs output item {STYLUS_ITEM} (stylus flag) in tracker.output"
            for st, c in settings.controls
            if c.stylus and STYLUS_ITEM not in settings.output
        ]
        return problems + station_problems(settings.stations, 1, model.max_stations, model.name)
