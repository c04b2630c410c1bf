"""Polhemus FASTRAK (and ISOTRAK II in FASTRAK mode): IEEE-float binary records (``f`` mode).

A record is ``'0'``, the station as an ASCII digit, a status byte (space when all is well, a
letter otherwise), then the items of the output list (``O<st>,...``): no length field and no
checksum, so framing rests on the header, the fixed length, the terminator item the list must
end with (space or CR LF) and plausible values (see
:class:`~mocapd.drivers.polhemus.FixedRecordFraming`).

Readings chosen where the sources disagree (``tracker-protocols.md`` 1.4, 1.5, 6):

* Items 5, 6, 7 (direction cosines): Gobbi reads 12 bytes per item, VESS 36 for item 5. Not
  supported: the daemon has no use for them, and either reading would be a guess.
* Items 18-20 (16-bit): the factor-2 scale conflict between VESS and Gobbi is unresolved, so
  they are not supported either; lists use the IEEE items 2, 4, 11.
* Status letters: VRPN's comment says 'A'-'F' "indicate weak signals and so forth" and are
  not hard errors; :meth:`FastrakDriver.record_fault` reports any letter, and the emulator
  sends 'A' for a sensor out of range (an inference: no source names the letter).
"""

from __future__ import annotations

import re
from typing import Literal

from mocapd.drivers.base import (
    FLOAT32,
    DeviceSettings,
    Record,
    SetupStep,
    UnexpectedReply,
    ValueCode,
    control_problems,
    station_problems,
)
from mocapd.drivers.controls import fastrak_boresight, fastrak_query, polhemus_control_steps
from mocapd.drivers.framing import Examined, Failed, FramedDecoder, byte_class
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
    resolve_items,
    space,
    vector,
)
from mocapd.drivers.replies import ExactReply, SingleFrameCheck

RECORD_START = b"0"
STATUS_OK = 0x20
STATUS_BYTES = frozenset(
    {STATUS_OK, *range(ord("A"), ord("Z") + 1), *range(ord("a"), ord("z") + 1)}
)
OUT_OF_RANGE_STATUS = ord("A")
CONTROLS = frozenset({"hemisphere", "boresight", "alignment", "stylus", "tip_offset"})
STYLUS_ITEM = 16
MAX_STATIONS = 4
RATE_HZ = 120.0
"""Records per second, shared by the active stations (120/4 = 30 Hz each with four)."""

ITEMS: dict[int, Item] = {
    0: space(),
    1: crlf(),
    2: vector(2, "position", "position", 3, POSITION_LIMIT_EXP),
    4: vector(4, "Euler angles", "euler", 3, ANGLE_LIMIT_EXP),
    11: vector(11, "quaternion", "quaternion", 4, UNIT_LIMIT_EXP),
    # Two ASCII characters; the second is the switch, '0' or '1' (VRPN and Vrui skip the first).
    16: Item(16, "stylus switch", 1, "xB", "button", bias=ord("0")),
}

FASTRAK_HEADER = Header(
    unpack_fmt="xBB",
    pack_fmt="BBB",
    station_expr="h0 - 48",
    error_expr=f"h1 * (h1 != {STATUS_OK})",  # 0 for "no error"; works on columns too
)
HEADER_SIZE = 3


def output_problems(output: tuple[int, ...]) -> list[str]:
    """What is wrong with a FASTRAK output list.

    The list must end with item 0 (space) or 1 (CR LF), as VRPN, Vrui and Gobbi force: with no
    length field and a 3-byte header, the terminator is what tells a whole record from one cut
    short whose successor's bytes happen to look like a record.
    """
    problems = resolve_items(output, ITEMS)[1]
    if output and output[-1] not in (0, 1):
        problems.append("output: a FASTRAK list must end with item 0 (space) or 1 (CR LF)")
    return problems


def layout_for(settings: DeviceSettings) -> Layout:
    """The compiled record layout of ``settings.output`` (raises ValueError on a bad list)."""
    problems = output_problems(settings.output)
    if problems:
        raise ValueError("; ".join(problems))
    return compile_layout(FASTRAK_HEADER, resolve_items(settings.output, ITEMS)[0])


class FastrakFraming(FixedRecordFraming):
    """``'0'``, a configured station digit, a status byte, then the output list."""

    def __init__(self, settings: DeviceSettings) -> None:
        self._digits = frozenset(0x30 + s for s in settings.stations)
        header = RECORD_START + byte_class(self._digits) + byte_class(STATUS_BYTES)
        super().__init__(layout_for(settings), RECORD_START, header)

    def check_header(self, buf: bytes, pos: int, final: bool) -> Examined | int:
        digit, status = buf[pos + 1], buf[pos + 2]
        if digit not in self._digits:
            return Failed(f"station byte {bytes([digit])!r} not a configured station", True)
        if status not in STATUS_BYTES:
            return Failed(f"status byte 0x{status:02x} is not a space or a letter", True)
        return digit - 0x30

    def header_ok(self, buf: bytes, pos: int) -> bool | None:
        if len(buf) - pos < HEADER_SIZE:
            return None
        return buf[pos + 1] in self._digits and buf[pos + 2] in STATUS_BYTES


class FastrakEncoder:
    """Records to the bytes of a FASTRAK in binary mode."""

    def __init__(self, settings: DeviceSettings) -> None:
        self._layout = layout_for(settings)

    def encode(self, record: Record) -> bytes:
        status = record.error or STATUS_OK
        return self._layout.pack.pack(
            RECORD_START[0], 0x30 + record.station, status, *self._layout.item_values(record)
        )


class ActiveStationsReply:
    """The ``l1`` reply: ``'2'``, ``'1'``, ``'l'``, four ``'0'``/``'1'`` flags, CR LF."""

    SIZE = 9

    def __init__(self, stations: tuple[int, ...]) -> None:
        self._stations = stations
        self.description = "the active-station record of l1 (21l + 4 flags + CR LF)"

    def verify(self, data: bytes) -> None:
        if not re.fullmatch(rb"21l[01]{4}\r\n", data):
            raise UnexpectedReply(f"not an l1 reply: {data!r}")
        for s in self._stations:
            if data[2 + s] != ord("1"):
                raise UnexpectedReply(f"station {s} is not active")


class FastrakDriver:
    """The FASTRAK driver (registry name ``fastrak``)."""

    name = "fastrak"
    models: tuple[str, ...] = ("fastrak",)
    default_baud = 115200
    """The DIP-switch factory default is 9600, too slow for four stations in binary at
    120 Hz; labs set 115200 (VRPN configs, FreeVR, SSR), so that is the default here."""
    default_rate_hz = RATE_HZ
    has_frame_count = False

    def decoder(self, settings: DeviceSettings, *, packed: bool = False) -> FramedDecoder:
        framing = FastrakFraming(settings)
        framing.emit_packed = packed
        return FramedDecoder(framing)

    def encoder(self, settings: DeviceSettings) -> FastrakEncoder:
        return FastrakEncoder(settings)

    def rate_hz(self, settings: DeviceSettings) -> float:
        """The FASTRAK's 120 Hz is shared by its active stations (40 Hz each with three)."""
        return RATE_HZ / max(1, len(settings.stations))

    def setup(self, settings: DeviceSettings) -> list[SetupStep]:
        """Power-up (ASCII, inches, list 2,4,1, polled) to binary continuous output.

        ``l1`` and a ``P`` poll close the conversation, since set-up commands get no reply:
        they prove that the stations are active and that the format and list took.
        """
        stations = tuple(settings.stations)
        items = b",".join(str(i).encode() for i in settings.output)
        lists = [
            SetupStep(b"O%d,%s\r" % (s, items), f"output list of station {s}") for s in stations
        ]
        active = ActiveStationsReply(stations)
        stylus = [
            # Function 0 puts the switch state in the output record (VRPN and Vrui send e1,0).
            SetupStep(b"e%d,0\r" % st, f"station {st}: stylus switch in the record")
            for st, c in settings.controls
            if c.stylus
        ]
        return [
            SetupStep(b"c", "stop continuous output left on by an earlier run", settle_s=0.2),
            SetupStep(b"u" if settings.units == "cm" else b"U", f"units {settings.units}"),
            *lists,
            *stylus,
            *polhemus_control_steps(settings, fastrak_query, fastrak_boresight),
            SetupStep(
                b"l1\r",
                "active stations (l1)",
                ExactReply(ActiveStationsReply.SIZE, active.verify, active.description),
            ),
            SetupStep(b"f", "binary output"),
            SetupStep(
                b"P",
                "one record per station in the configured format",
                SingleFrameCheck(lambda: self.decoder(settings), stations, "single FASTRAK poll"),
            ),
            SetupStep(b"C", "continuous output"),
        ]

    def stop(self, settings: DeviceSettings) -> list[SetupStep]:
        return [SetupStep(b"c", "stop continuous output", settle_s=0.1)]

    def position_unit(self, settings: DeviceSettings) -> Literal["cm", "in"]:
        return settings.units

    def value_code(self, settings: DeviceSettings) -> ValueCode:
        return FLOAT32

    def record_fault(self, record: Record) -> str | None:
        if record.error == 0:
            return None
        letter = chr(record.error)
        if "A" <= letter <= "F":
            return f"weak signal, sensor out of range? (status {letter!r})"
        return f"status {letter!r}"

    def validate(self, settings: DeviceSettings) -> list[str]:
        problems = output_problems(settings.output)
        if settings.model not in (None, *self.models):
            problems.append(f"model: {settings.model!r} is not one of {', '.join(self.models)}")
        problems += control_problems(settings, CONTROLS, "FASTRAK", track=True)
        problems += [
            f"controls.{st}.stylus: needs output item {STYLUS_ITEM} (stylus switch) in "
            "tracker.output"
            for st, c in settings.controls
            if c.stylus and STYLUS_ITEM not in settings.output
        ]
        return problems + station_problems(settings.stations, 1, MAX_STATIONS, self.name)
