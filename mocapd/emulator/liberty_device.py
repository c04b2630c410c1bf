"""An emulated Liberty-class tracker (LIBERTY, LATUS, PATRIOT) as a sans-I/O state machine.

Power-up state, as the devices ship: ASCII output, inches, output list ``2,4,1`` for every
station, polled (no output until ``P`` or ``C``). Commands are the ASCII ones of the reference
(2.4): ``F0``/``F1``, ``U0``/``U1``, ``O*,...``/``O<n>,...``, ``C``, ``P`` (no CR needed; also
ends continuous mode), ``Q0`` (reset counters), ^U0 (active station state), ^V (WhoAmI), ^Y
(re-initialise). Letters are taken in either case. Configuration commands get no reply; a
command the device does not know gets an error record (binary: header with error 1,
"invalid command", and no payload; ASCII: a text line), which is an inference: no consulted
source shows the error reply's bytes.

The ASCII record layout is an approximation (no source gives the exact spacing): it exists so
that a daemon which forgets ``F1`` sees what it would see, text instead of ``LY`` frames.
"""

from __future__ import annotations

import struct
from dataclasses import replace

from mocapd.drivers.base import DeviceSettings, Record
from mocapd.drivers.liberty import (
    CMD_CONTINUOUS,
    CMD_SINGLE,
    HEADER,
    ITEMS,
    OUT_OF_MAP,
    LibertyEncoder,
    Model,
    encode_active_stations,
    layout_for,
    station_mask,
)
from mocapd.emulator.controls import PolhemusControlCommands
from mocapd.emulator.device import MotionSamples, StreamingDevice, run_ascii_commands

POWER_UP = DeviceSettings(stations=(1,), units="in", output=(2, 4, 1))
ERR_INVALID_COMMAND = 1
ERR_INVALID_PARAMETER = 3


class LibertyDevice(StreamingDevice):
    """A Liberty-class device with ``stations`` plugged in, playing ``samples``."""

    def __init__(
        self,
        model: Model,
        stations: tuple[int, ...],
        samples: MotionSamples,
        now: float,
        rate_hz: float | None = None,
    ) -> None:
        super().__init__(stations, samples, rate_hz or model.rate_hz, now)
        self.model = model
        self._pending = b""
        self._controls = PolhemusControlCommands(self, reference_command=False)
        self.power_up(now)

    def power_up(self, now: float) -> None:
        """The state after power-on or ^Y: ASCII, inches, list 2,4,1, not streaming."""
        self.binary = False
        self.units = POWER_UP.units
        self.output = POWER_UP.output
        self.streaming = False
        self.reset_clock(now)
        self.reset_controls()
        self._controls.reset()
        self._encoder = self._make_encoder()

    def _make_encoder(self) -> LibertyEncoder:
        settings = DeviceSettings(stations=self.stations, output=self.output)
        return LibertyEncoder(self.model, settings)

    # -- commands -------------------------------------------------------------------------

    def receive(self, data: bytes, now: float) -> bytes:
        out, self._pending = run_ascii_commands(
            self._pending + data,
            lambda b: self._immediate(b, now),
            lambda line: self._command(line, now),
        )
        return out

    def _immediate(self, cmd: int, now: float) -> bytes | None:
        """The single-byte commands (``P`` needs no CR); None for the start of a line."""
        if cmd in b"Pp":
            self.streaming = False
            return self.single_frame(now)
        if cmd == 0x16:  # ^V WhoAmI
            return self._whoami()
        if cmd == 0x19:  # ^Y re-initialise
            self.power_up(now)
            return self.model.banner
        return None

    def _command(self, line: bytes, now: float) -> bytes:
        if not line:
            return b""
        letter, arg = line[:1].upper(), line[1:]
        if letter == b"F" and arg in (b"0", b"1"):
            self.binary = arg == b"1"
        elif letter == b"U" and arg in (b"0", b"1"):
            self.units = "cm" if arg == b"1" else "in"
        elif letter == b"C" and not arg:
            self.start_streaming(now)
        elif letter == b"Q":
            self.reset_clock(now)
        elif letter == b"O":
            return self._set_output(arg)
        elif letter in (b"X", b"Y") and _filter_parameters(arg):
            pass  # position / attitude filter (F, FLow, FHigh, Factor): no effect on the motion
        elif letter == b"\x15":
            return self._active_stations()
        elif letter[0] in PolhemusControlCommands.LETTERS:
            answer = self._controls(letter[0], arg, now, self._query_reply)
            return self._error(letter[0], ERR_INVALID_PARAMETER) if answer is None else answer
        else:
            return self._error(letter[0], ERR_INVALID_COMMAND)
        return b""

    def _set_output(self, arg: bytes) -> bytes:
        parts = arg.split(b",")
        try:
            codes = tuple(int(p) for p in parts[1:])
        except ValueError:
            return self._error(ord("O"), ERR_INVALID_PARAMETER)
        if parts[0] not in (b"*", *(str(s).encode() for s in self.stations)) or not codes:
            return self._error(ord("O"), ERR_INVALID_PARAMETER)
        try:
            layout_for(replace(POWER_UP, output=codes))
        except ValueError:
            return self._error(ord("O"), ERR_INVALID_PARAMETER)
        # One list for all stations: the emulator keeps the simple case the daemon configures.
        self.output = codes
        self._encoder = self._make_encoder()
        return b""

    def _active_stations(self) -> bytes:
        mask = station_mask(self.stations)
        if self.binary:
            return encode_active_stations(self.model, mask, mask)
        return b"%04X%04X\r\n" % (mask, mask)

    def _query_reply(self, station: int, letter: bytes, values: tuple[float, ...]) -> bytes:
        """A query's answer: binary, the header with the query's letter and the values as
        float32 (a reading: see ``drivers/controls.py``); ASCII, a text line."""
        if self.binary:
            head = HEADER.pack(self.model.preamble, station, letter[0], 0, 0, 4 * len(values))
            return head + struct.pack(f"<{len(values)}f", *values)
        return b"%2d%s%s\r\n" % (station, letter, b"".join(b"%10.4f" % v for v in values))

    def _whoami(self) -> bytes:
        return (
            f"0  {self.model.name.upper()} emulated by mocapd, {len(self.stations)} sensors, "
            f"{self.rate_hz:g} Hz\r\n"
        ).encode()

    def _error(self, cmd: int, code: int) -> bytes:
        if self.binary:
            return HEADER.pack(self.model.preamble, 1, cmd, code, 0, 0)
        return b"\r\n%c error %d\r\n" % (cmd, code)

    # -- records --------------------------------------------------------------------------

    def out_of_range_error(self, record: Record) -> Record:
        return record._replace(error=OUT_OF_MAP)

    def encode(self, record: Record, single: bool) -> bytes:
        cmd = CMD_SINGLE if single else CMD_CONTINUOUS
        if self.binary:
            return self._encoder.encode(record, cmd)
        err = b"u" if record.error == OUT_OF_MAP else b" "
        parts = [b"%2d%c%s" % (record.station, cmd, err)]
        for code in self.output:
            item = ITEMS[code]
            if item.literal:
                parts.append(item.literal)
                continue
            assert item.field is not None
            value = getattr(record, item.field)
            if item.count == 1:
                parts.append(b"%11d" % value)
            else:
                parts.append(b"".join(b"%9.4f" % v for v in value))
        return b"".join(parts)


def _filter_parameters(arg: bytes) -> bool:
    """``X`` / ``Y`` (position / attitude filter): four numbers, as VRPN's reset sends them
    (``X0,1,0,0``)."""
    parts = arg.split(b",")
    try:
        return len(parts) == 4 and all(0.0 <= float(p) <= 1.0 for p in parts)
    except ValueError:
        return False
