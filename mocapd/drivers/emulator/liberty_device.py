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

from dataclasses import replace

from mocapd.drivers.base import DeviceSettings, Record
from mocapd.drivers.emulator.device import Frame, MeasurementClock, MotionSamples, StationRecord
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

POWER_UP = DeviceSettings(stations=(1,), units="in", output=(2, 4, 1))
CM_PER_IN = 2.54
ERR_INVALID_COMMAND = 1
ERR_INVALID_PARAMETER = 3


class LibertyDevice:
    """A Liberty-class device with ``stations`` plugged in, playing ``samples``."""

    def __init__(
        self,
        model: Model,
        stations: tuple[int, ...],
        samples: MotionSamples,
        now: float,
        rate_hz: float | None = None,
    ) -> None:
        self.model = model
        self.stations = stations
        self.rate_hz = rate_hz or model.rate_hz
        self._samples = samples
        self._pending = b""
        self.power_up(now)

    def power_up(self, now: float) -> None:
        """The state after power-on or ^Y: ASCII, inches, list 2,4,1, not streaming."""
        self.binary = False
        self.units = POWER_UP.units
        self.output = POWER_UP.output
        self.streaming = False
        self.clock = MeasurementClock(self.rate_hz, now)
        self.stream_index = 0
        self._encoder = self._make_encoder()

    def _make_encoder(self) -> LibertyEncoder:
        settings = DeviceSettings(stations=self.stations, output=self.output)
        return LibertyEncoder(self.model, settings)

    # -- commands -------------------------------------------------------------------------

    def receive(self, data: bytes, now: float) -> bytes:
        self._pending += data
        out: list[bytes] = []
        while self._pending:
            first = self._pending[0]
            if first in b"Pp":
                self._pending = self._pending[1:]
                self.streaming = False
                out.append(self._frame_bytes(now, CMD_SINGLE))
                continue
            if first == 0x16:  # ^V WhoAmI
                self._pending = self._pending[1:]
                out.append(self._whoami())
                continue
            if first == 0x19:  # ^Y re-initialise
                self._pending = self._pending[1:]
                self.power_up(now)
                out.append(self.model.banner)
                continue
            end = self._pending.find(b"\r")
            if end < 0:
                if len(self._pending) > 256:
                    self._pending = b""
                break
            line, self._pending = self._pending[:end], self._pending[end + 1 :]
            out.append(self._command(line, now))
        return b"".join(out)

    def _command(self, line: bytes, now: float) -> bytes:
        line = line.strip(b"\n ")
        if not line:
            return b""
        letter, arg = line[:1].upper(), line[1:]
        if letter == b"F" and arg in (b"0", b"1"):
            self.binary = arg == b"1"
        elif letter == b"U" and arg in (b"0", b"1"):
            self.units = "cm" if arg == b"1" else "in"
        elif letter == b"C" and not arg:
            self.streaming = True
            self.stream_index = 0
            self.clock.next_cycle = self.clock.cycle_after(now)
        elif letter == b"Q":
            self.clock = MeasurementClock(self.rate_hz, now)
        elif letter == b"O":
            return self._set_output(arg)
        elif letter == b"\x15":
            return self._active_stations()
        else:
            return self._error(letter[0] if letter else 0, ERR_INVALID_COMMAND)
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

    def _whoami(self) -> bytes:
        return (
            f"0  {self.model.name.upper()} emulated by mocapd, {len(self.stations)} sensors, "
            f"{self.rate_hz:g} Hz\r\n"
        ).encode()

    def _error(self, cmd: int, code: int) -> bytes:
        if self.binary:
            return HEADER.pack(self.model.preamble, 1, cmd, code, 0, 0)
        return b"\r\n%c error %d\r\n" % (cmd, code)

    # -- frames ---------------------------------------------------------------------------

    def next_due(self) -> float | None:
        return self.clock.due(self.clock.next_cycle) if self.streaming else None

    def frame(self, now: float, out_of_range: frozenset[int] = frozenset()) -> Frame | None:
        cycle = self.clock.next_cycle
        self.clock.next_cycle = cycle + 1
        frame = self._build(cycle, CMD_CONTINUOUS, out_of_range)
        if frame is not None:
            frame.index = self.stream_index
            self.stream_index += 1
        return frame

    def skip(self, now: float) -> int:
        """Advance past the cycles due by ``now`` without output (the port was unplugged);
        returns how many frames went into the void."""
        if not self.streaming:
            return 0
        n = max(0, self.clock.cycle_after(now) - self.clock.next_cycle)
        self.clock.next_cycle += n
        self.stream_index += n
        return n

    def _frame_bytes(self, now: float, cmd: int) -> bytes:
        frame = self._build(self.clock.cycle_after(now) - 1, cmd, frozenset())
        return b"".join(r.data for r in frame.records) if frame else b""

    def _build(self, cycle: int, cmd: int, out_of_range: frozenset[int]) -> Frame | None:
        t = cycle / self.rate_hz
        m = self._samples.index_at(t)
        if m is None:
            return None
        scale = 1.0 if self.units == "cm" else 1.0 / CM_PER_IN
        pos = self._samples.positions_cm[m] * scale
        eul = self._samples.euler_deg[m]
        quat = self._samples.quaternions[m]
        frame = Frame(0, cycle, m, self.clock.due(cycle))
        for i, station in enumerate(self.stations):
            record = Record(
                station,
                position=(float(pos[i, 0]), float(pos[i, 1]), float(pos[i, 2])),
                euler=(float(eul[i, 0]), float(eul[i, 1]), float(eul[i, 2])),
                quaternion=(
                    float(quat[i, 0]),
                    float(quat[i, 1]),
                    float(quat[i, 2]),
                    float(quat[i, 3]),
                ),
                timestamp_ms=round(t * 1000.0) & 0xFFFFFFFF,
                frame_count=cycle & 0xFFFFFFFF,
                error=OUT_OF_MAP if station in out_of_range else 0,
                distortion=0,
            )
            data = self._encoder.encode(record, cmd) if self.binary else self._ascii(record, cmd)
            frame.records.append(StationRecord(station, data))
        return frame

    def _ascii(self, record: Record, cmd: int) -> bytes:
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
