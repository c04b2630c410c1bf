"""An emulated Ascension Flock of Birds (one bird per station; bird 1 is the master).

Power-up state: point mode (nothing is sent until POINT or STREAM), POSITION/ANGLES, position
scaling 36 in (144 in, fixed, with ``--model fob-ert``), group mode off, and, for a flock of
more than one bird, not yet auto-configured: STREAM and POINT then answer nothing and the
error code (EXAMINE 0x0A) becomes 9, "not initialised", until ``P 0x32 n``. Commands are the
binary ones of the reference (3.2, 3.3); a command prefixed with ``0xF0 + address`` goes to
that bird, otherwise to the master. Parameters the emulator has no use for (hemisphere,
filters, reference frames...) are read and ignored so the command stream stays in step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocapd.drivers.base import DeviceSettings, Record, StationControls
from mocapd.drivers.flock import (
    FLOCK_ACCESSIBLE,
    FLOCK_ERT,
    FLOCK_RUNNING,
    FLOCK_SENSOR,
    FLOCK_STATUS_SIZE,
    HEMISPHERE_BYTES,
    MODE_POS_ANG,
    MODE_POS_QUAT,
    MODEL_IDS,
    PARAM_AUTOCONFIG,
    PARAM_BIRD_STATUS,
    PARAM_ERROR_CODE,
    PARAM_FLOCK_STATUS,
    PARAM_GROUP_MODE,
    PARAM_HEMISPHERE,
    PARAM_MODEL_ID,
    PARAM_POSITION_SCALING,
    FlockEncoder,
)
from mocapd.emulator.device import Frame, MotionSamples, StreamingDevice

RATE_HZ = 100.0
ERR_NOT_INITIALISED = 9
ERR_INVALID_COMMAND = 6
ARGS: dict[int, int] = {
    **dict.fromkeys(b"@BFG?VWXYZ\\]QRST/N", 0),
    ord("A"): 1,
    ord("M"): 1,
    ord("O"): 1,
    ord("0"): 1,
    ord("L"): 2,
    ord("r"): 6,
    ord("q"): 6,
    ord("H"): 12,
    ord("J"): 12,
}
"""Argument bytes of each command (``P`` is variable: see :data:`CHANGE_ARGS`)."""
CHANGE_ARGS: dict[int, int] = {PARAM_GROUP_MODE: 1, PARAM_AUTOCONFIG: 1}
"""Value bytes of CHANGE VALUE parameters; the others take 2 (a word)."""
MODE_OUTPUT_BITS = {"pos_ang": 4, "pos_quat": 8}


HEMISPHERE_VECTORS = {
    arg: np.array([1.0 if name[1] == a else 0.0 for a in "xyz"]) * (1 if name[0] == "+" else -1)
    for name, arg in HEMISPHERE_BYTES.items()
}


@dataclass
class Bird:
    record: str = "pos_ang"
    scaling: int = 0
    """Position scaling parameter: 0 = 36 in, 1 = 72 in."""
    hemisphere: bytes = HEMISPHERE_BYTES["+x"]
    button_mode: bool = False


class FlockDevice(StreamingDevice):
    """A flock of ``len(stations)`` birds at FBB addresses ``stations``."""

    def __init__(
        self,
        model: str,
        stations: tuple[int, ...],
        samples: MotionSamples,
        now: float,
        rate_hz: float | None = None,
    ) -> None:
        super().__init__(stations, samples, rate_hz or RATE_HZ, now)
        self.model = model
        self.ert = model == "fob-ert"
        self._pending = b""
        self._encoders: dict[tuple[bool, str, int, bool], FlockEncoder] = {}
        self.power_up(now)

    def power_up(self, now: float) -> None:
        self.birds = {s: Bird() for s in self.stations}
        self.group = False
        self.configured = len(self.stations) == 1
        self.error_code = 0
        self.streaming = False
        self.units = "in"
        self.reset_clock(now)
        self.reset_controls()

    def full_scale(self, bird: Bird) -> int:
        if self.ert:
            return 144
        return 72 if bird.scaling == 1 else 36

    # -- commands -------------------------------------------------------------------------

    def receive(self, data: bytes, now: float) -> bytes:
        self._pending += data
        out: list[bytes] = []
        while self._pending:
            buf = self._pending
            target = self.stations[0]
            at = 0
            if 0xF0 <= buf[0] <= 0xFF:
                target, at = buf[0] - 0xF0, 1
            if len(buf) <= at:
                break
            cmd = buf[at]
            if cmd == ord("P"):
                if len(buf) < at + 2:
                    break
                n = 2 + CHANGE_ARGS.get(buf[at + 1], 2)
            elif cmd in ARGS:
                n = 1 + ARGS[cmd]
            else:
                self.error_code = ERR_INVALID_COMMAND
                self._pending = buf[at + 1 :]
                continue
            if len(buf) < at + n:
                break
            self._pending = buf[at + n :]
            out.append(self._command(target, cmd, buf[at + 1 : at + n], now))
        return b"".join(out)

    def _command(self, target: int, cmd: int, args: bytes, now: float) -> bytes:
        bird = self.birds.get(target)
        if cmd in (ord("@"), ord("B")):
            if not self.configured:
                self.error_code = ERR_NOT_INITIALISED
                return b""
            if cmd == ord("@"):
                self.start_streaming(now)
                return b""
            self.streaming = False
            return self.single_frame(now)
        if cmd == ord("?"):
            self.streaming = False
        elif cmd in (MODE_POS_ANG[0], MODE_POS_QUAT[0]) and bird is not None:
            bird.record = "pos_ang" if cmd == MODE_POS_ANG[0] else "pos_quat"
        elif cmd == ord("P"):
            self._change(bird, args)
        elif cmd == ord("L") and bird is not None:
            vector = HEMISPHERE_VECTORS.get(args)
            if vector is None:
                self.error_code = ERR_INVALID_COMMAND
            else:
                bird.hemisphere = args
                self.sensors[target].set_hemisphere(vector, self.current_pose(target, now)[0])
        elif cmd == ord("r") and bird is not None:
            words = [int.from_bytes(args[i : i + 2], "little", signed=True) for i in (0, 2, 4)]
            self.sensors[target].set_reference_angles(np.array(words) * 180.0 / 32768.0)
        elif cmd == ord("M") and bird is not None:
            bird.button_mode = args[0] == 1
        elif cmd == ord("O"):
            return self._examine(bird, args[0])
        return b""

    def _change(self, bird: Bird | None, args: bytes) -> None:
        param = args[0]
        if param == PARAM_AUTOCONFIG:
            self.configured = args[1] >= max(self.stations)
            self.error_code = 0 if self.configured else ERR_NOT_INITIALISED
        elif param == PARAM_GROUP_MODE:
            self.group = args[1] == 1
        elif param == PARAM_POSITION_SCALING and bird is not None:
            bird.scaling = args[1] & 1

    def _examine(self, bird: Bird | None, param: int) -> bytes:
        if param == PARAM_FLOCK_STATUS:
            status = bytearray(FLOCK_STATUS_SIZE)
            for s in self.stations:
                status[s - 1] = FLOCK_ACCESSIBLE | FLOCK_RUNNING | FLOCK_SENSOR
            if self.ert:
                status[self.stations[0] - 1] |= FLOCK_ERT
            return bytes(status) if self.configured else bytes(FLOCK_STATUS_SIZE)
        if param == PARAM_ERROR_CODE:
            code, self.error_code = self.error_code, 0
            return bytes([code])
        if param == PARAM_MODEL_ID:
            return MODEL_IDS[self.model]
        if bird is None:
            return b"\x00\x00"
        if param == PARAM_POSITION_SCALING:
            return bytes([bird.scaling, 0])
        if param == PARAM_BIRD_STATUS:
            word = MODE_OUTPUT_BITS[bird.record] << 1
            word |= 0x1000 | (0x4000 if self.configured else 0)
            # Bit 0: FreeVR reads it as "stream", VRJuggler names it PointModeBit; the
            # emulator takes FreeVR's reading, which also fits the reference's example A4.
            word |= 1 if self.streaming else 0
            if bird is self.birds[self.stations[0]]:
                word |= 0x8000
            return bytes([word & 0xFF, word >> 8])
        if param == PARAM_GROUP_MODE:
            return bytes([1 if self.group else 0])
        if param == PARAM_HEMISPHERE:
            return bird.hemisphere
        return b"\x00\x00"

    # -- records --------------------------------------------------------------------------

    def out_of_range_error(self, record: Record) -> Record:
        assert record.position is not None
        _, y, z = record.position
        return record._replace(position=(1e6, y, z))  # beyond any scale: the word saturates

    def encode(self, record: Record, single: bool) -> bytes:
        bird = self.birds[record.station]
        key = (self.group, bird.record, self.full_scale(bird), bird.button_mode)
        encoder = self._encoders.get(key)
        if encoder is None:
            stations = self.stations if self.group else (record.station,)
            button = tuple((s, StationControls(stylus=True)) for s in stations)
            settings = DeviceSettings(
                stations=stations,
                record="pos_quat" if bird.record == "pos_quat" else "pos_ang",
                full_scale_in=144 if key[2] == 144 else 72 if key[2] == 72 else 36,
                controls=button if bird.button_mode else (),
            )
            encoder = self._encoders[key] = FlockEncoder(settings)
        return encoder.encode(record)

    def build_frame(self, cycle: int, out_of_range: frozenset[int], single: bool) -> Frame | None:
        """Without group mode only the master's record goes out."""
        frame = super().build_frame(cycle, out_of_range, single)
        if frame is not None and not self.group:
            frame.records = frame.records[:1]
        return frame
