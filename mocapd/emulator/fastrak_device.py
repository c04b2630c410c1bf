"""An emulated Polhemus FASTRAK as a sans-I/O state machine.

Power-up state: ASCII output, inches, output list ``2,4,1`` on every station, polled. Commands
as in the reference (1.2): single letters ``f``/``F`` (binary / ASCII), ``C``/``c``
(continuous on / off), ``P`` (poll), ``U``/``u`` (inches / cm), ``S`` (status record); with
parameters, ended by CR: ``O<st>,i1,i2,...`` (output list of a station), ``l<st>`` (active
station flags); ^Y re-initialises. One frame holds one record per station; the 120 Hz record
rate is shared by the stations (30 Hz each with four), as the reference infers.

The ASCII record uses 7-character fields with 2 decimals (47 bytes for ``2,4,1``, as the
reference shows); the status record (55 characters starting ``'2'``, ending LF) is filled
with the emulator's name, since its contents are not documented in the sources.
"""

from __future__ import annotations

from mocapd.drivers.base import DeviceSettings, Record
from mocapd.drivers.fastrak import (
    ITEMS,
    OUT_OF_RANGE_STATUS,
    RATE_HZ,
    STATUS_OK,
    FastrakEncoder,
    layout_for,
)
from mocapd.emulator.controls import PolhemusControlCommands
from mocapd.emulator.device import MotionSamples, StreamingDevice, run_ascii_commands

POWER_UP_OUTPUT = (2, 4, 1)
POWER_UP_STYLUS_FUNCTION = 1
"""Point mode (a press sends a record), an inference: VRPN and Vrui set 0 (the switch state
in every record) rather than rely on the power-up function."""
IMMEDIATE = frozenset(b"fFCcPUuS")
"""Commands without parameters: they act at once, with no CR."""


class FastrakDevice(StreamingDevice):
    """A FASTRAK with receivers on ``stations`` (1..4), playing ``samples``."""

    def __init__(
        self,
        stations: tuple[int, ...],
        samples: MotionSamples,
        now: float,
        rate_hz: float | None = None,
    ) -> None:
        super().__init__(stations, samples, rate_hz or RATE_HZ / len(stations), now)
        self._pending = b""
        self._controls = PolhemusControlCommands(self, reference_command=True)
        self.power_up(now)

    def power_up(self, now: float) -> None:
        self.binary = False
        self.units = "in"
        self.streaming = False
        self.outputs: dict[int, tuple[int, ...]] = dict.fromkeys(self.stations, POWER_UP_OUTPUT)
        self._encoders = {s: self._encoder(s) for s in self.stations}
        self.stylus_function: dict[int, int] = {}
        self.reset_clock(now)
        self.reset_controls()
        self._controls.reset()

    def _encoder(self, station: int) -> FastrakEncoder:
        return FastrakEncoder(DeviceSettings(stations=(station,), output=self.outputs[station]))

    def receive(self, data: bytes, now: float) -> bytes:
        out, self._pending = run_ascii_commands(
            self._pending + data,
            lambda b: self._immediate(b, now) if b in IMMEDIATE or b == 0x19 else None,
            lambda line: self._command(line, now),
        )
        return out

    def _immediate(self, cmd: int, now: float) -> bytes:
        if cmd == 0x19:
            self.power_up(now)
        elif cmd in b"fF":
            self.binary = cmd == ord("f")
        elif cmd == ord("C"):
            self.start_streaming(now)
        elif cmd == ord("c"):
            self.streaming = False
        elif cmd in b"Uu":
            self.units = "cm" if cmd == ord("u") else "in"
        elif cmd == ord("P"):
            return self.single_frame(now)
        elif cmd == ord("S"):
            body = b"2  S FASTRAK emulated by mocapd".ljust(53)
            return body + b"\r\n"
        return b""

    def _command(self, line: bytes, now: float) -> bytes:
        if not line:
            return b""
        letter, args = line[:1], line[1:].split(b",")
        if letter[0] in PolhemusControlCommands.LETTERS:
            return self._controls(letter[0], line[1:], now, self._query_reply) or b""
        try:
            station = int(args[0])
        except ValueError:
            return b""
        if letter == b"O" and station in self.outputs and len(args) > 1:
            try:
                codes = tuple(int(a) for a in args[1:])
                layout_for(DeviceSettings(output=codes))
            except ValueError:
                return b""
            self.outputs[station] = codes
            self._encoders[station] = self._encoder(station)
        elif letter == b"e" and station in self.outputs and len(args) == 2:
            self.stylus_function[station] = int(args[1]) if args[1].isdigit() else 0
        elif letter == b"l" and len(args) == 1:
            flags = b"".join(b"1" if s in self.stations else b"0" for s in range(1, 5))
            return b"2%dl%s\r\n" % (station, flags)
        return b""

    def _query_reply(self, station: int, letter: bytes, values: tuple[float, ...]) -> bytes:
        """``2<st><letter>`` and the values as text (a reading: see ``drivers/controls.py``)."""
        return b"2%d%s%s\r\n" % (station, letter, b"".join(b"%9.3f" % v for v in values))

    def out_of_range_error(self, record: Record) -> Record:
        return record._replace(error=OUT_OF_RANGE_STATUS)

    def encode(self, record: Record, single: bool) -> bytes:
        if self.stylus_function.get(record.station, POWER_UP_STYLUS_FUNCTION) != 0:
            record = record._replace(button=0)  # the switch state is in records in mode 0 only
        if self.binary:
            return self._encoders[record.station].encode(record)
        status = record.error or STATUS_OK
        parts = [b"0%d%c" % (record.station, status)]
        for code in self.outputs[record.station]:
            item = ITEMS[code]
            if item.literal:
                parts.append(item.literal)
                continue
            assert item.field is not None
            parts.append(b"".join(b"%7.2f" % v for v in getattr(record, item.field)))
        return b"".join(parts)
