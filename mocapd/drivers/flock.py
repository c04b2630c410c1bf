"""Ascension Flock of Birds, MotionStar (serial) and pcBIRD: 7-bit word records.

Each 16-bit word goes out as two bytes, LS byte first, seven data bits each; bit 7 is set on
the first byte of a bird's record (the phasing bit) and clear on every other byte, which makes
the framing self-synchronising: a record is a phasing byte and ``2 * words - 1`` bytes without
bit 7, then, in group mode (more than one station), the bird's FBB address. Decoding follows
the sources that agree (reference 0.1): ``word = int16(((b1 & 0x7F) << 9) | ((b0 & 0x7F) << 2))``,
so the two low bits are always 0.

Readings chosen where the sources disagree (reference 3.4, 3.8, 6):

* Position scale: word x full scale / 32768 (VESS, VRPN, Gobbi), not Vrui's 32767; angles
  word x 180 / 32768; quaternion word / 32768.
* Quaternion: the Flock sends the conjugate of the sensor-to-transmitter rotation (VRJuggler
  flips the vector part, VESS conjugates). The decoder conjugates, so
  :attr:`Record.quaternion` means the same for every family; the encoder undoes it.
* Out of range: the stream carries no error byte. A position word at the end of the scale
  (the value saturated) is the one sign in the stream, so the decoder sets
  :attr:`Record.error` to :data:`SATURATED` for it (an inference; EXAMINE error 32,
  "receiver saturated", is the device's own word for it, but it is not in the stream).
* Addressing-mode reply: a raw byte (VRJuggler, FreeVR), not VESS's ASCII digit.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from mocapd.drivers.base import (
    DeviceSettings,
    Event,
    Record,
    SetupStep,
    UnexpectedReply,
    ValueCode,
    control_problems,
    station_problems,
)
from mocapd.drivers.framing import Accepted, Examined, Failed, FramedDecoder, byte_class
from mocapd.drivers.replies import ExactReply, SingleFrameCheck

STREAM = b"@"
POINT = b"B"
EXAMINE = b"O"
CHANGE = b"P"
MODE_POS_ANG = b"Y"
MODE_POS_QUAT = b"]"
PARAM_BIRD_STATUS = 0x00
PARAM_POSITION_SCALING = 0x03
PARAM_ERROR_CODE = 0x0A
PARAM_MODEL_ID = 0x0F
PARAM_GROUP_MODE = 0x23
PARAM_FLOCK_STATUS = 0x24
PARAM_AUTOCONFIG = 0x32
PARAM_HEMISPHERE = 0x16
HEMISPHERE = b"L"
BUTTON_MODE = b"M"
REFERENCE_FRAME2 = b"r"
HEMISPHERE_BYTES: dict[str, bytes] = {
    "+x": b"\x00\x00",
    "-x": b"\x00\x01",
    "+y": b"\x06\x00",
    "-y": b"\x06\x01",
    "+z": b"\x0c\x00",
    "-z": b"\x0c\x01",
}
"""``L``'s argument bytes (reference 3.6): forward, aft, right, left, lower, upper."""
CONTROLS = frozenset({"hemisphere", "alignment", "stylus"})
"""No boresight and no tip offset: the Flock's ANGLE ALIGN is a fixed sensor rotation, not a
boresight of the pose at set-up, and it has no stylus tip."""
FLOCK_STATUS_SIZE = 14
"""EXAMINE 0x24 in normal addressing: one status byte per FBB address 1..14."""
FLOCK_ACCESSIBLE, FLOCK_RUNNING, FLOCK_SENSOR, FLOCK_ERT = 0x80, 0x40, 0x20, 0x10
MAX_ADDRESS = 14
"""Normal addressing mode: at most 14 units (VRPN allows 13 receivers)."""
SATURATED = 1
""":attr:`Record.error`: a position word is at the end of the scale (sensor out of range)."""
WORD_MAX = 0x7FFC
WORD_MIN = -0x8000
QUAT_NORM_TOLERANCE = 0.05
"""A decoded quaternion must have a norm within 5 % of 1 (14-bit words give far better)."""
MODEL_IDS: dict[str, bytes] = {
    "fob": b"6DFOB     ",
    "fob-ert": b"6DFOB     ",
    "motionstar": b"MOTIONSTAR",
    "pcbird": b"PCBIRD    ",
}


def rs232_to_fbb(address: int) -> bytes:
    """The prefix that sends the next command to bird ``address`` (normal addressing)."""
    return bytes([0xF0 + address])


@dataclass(frozen=True)
class RecordShape:
    """What a record holds: its words, their scales, and the group address byte."""

    kind: Literal["pos_ang", "pos_quat"]
    full_scale_in: float
    group: bool
    button: bool = False
    """Button mode: a button byte (0x00, 0x10, 0x30, 0x70) follows the words."""

    @property
    def words(self) -> int:
        return 6 if self.kind == "pos_ang" else 7

    @property
    def size(self) -> int:
        return 2 * self.words + (1 if self.button else 0) + (1 if self.group else 0)

    @property
    def scales(self) -> tuple[float, ...]:
        pos = (self.full_scale_in,) * 3
        rest = (180.0,) * 3 if self.kind == "pos_ang" else (1.0,) * 4
        return pos + rest


def shape_for(settings: DeviceSettings) -> RecordShape:
    button = any(c.stylus for _, c in settings.controls)
    return RecordShape(
        settings.record, float(settings.full_scale_in), len(settings.stations) > 1, button
    )


def words_to_bytes(words: list[int]) -> bytes:
    """Pack 16-bit words (low 2 bits dropped) 7 bits per byte, LS byte first, phasing bit on."""
    out = bytearray()
    for w in words:
        w &= 0xFFFF
        out += bytes(((w >> 2) & 0x7F, (w >> 9) & 0x7F))
    out[0] |= 0x80
    return bytes(out)


def bytes_to_words(data: bytes | memoryview) -> list[int]:
    """The signed 16-bit words of a record's data bytes (bit 7 of each byte ignored)."""
    words = []
    for i in range(0, len(data) - 1, 2):
        w = ((data[i + 1] & 0x7F) << 9) | ((data[i] & 0x7F) << 2)
        words.append(w - 0x10000 if w & 0x8000 else w)
    return words


def to_word(value: float, scale: float) -> int:
    """The 16-bit word for ``value`` on a ``scale`` full scale (rounded, then clamped).

    Packing drops its two low bits (:func:`words_to_bytes`), as the reference's examples do:
    10 in at 36 in gives word 9102 and bytes ``E3 11``, which decode to 9100 (9.998 in).
    """
    return max(WORD_MIN, min(0x7FFF, round(value * 32768.0 / scale)))


class FlockFraming:
    """Phasing-bit framing (see :class:`~mocapd.drivers.framing.Framing`)."""

    def __init__(self, settings: DeviceSettings) -> None:
        self._shape = shape = shape_for(settings)
        self._stations = frozenset(settings.stations)
        self._standalone_station = settings.stations[0]
        tail = byte_class(self._stations) if shape.group else b""
        body = b"[\\x80-\\xff][\\x00-\\x7f]{%d}" % (2 * shape.words - 1 + shape.button) + tail
        self._one = re.compile(body, re.DOTALL)
        self._run = re.compile(b"(?:" + body + b")+", re.DOTALL)
        self._phase = re.compile(b"[\\x80-\\xff]")

    def _record(self, data: bytes | memoryview) -> Record | str:
        """The record of one sub-record's bytes, or why its values are implausible."""
        shape = self._shape
        words = bytes_to_words(data[: 2 * shape.words])
        values = [w * s / 32768.0 for w, s in zip(words, shape.scales, strict=True)]
        station = data[-1] if shape.group else self._standalone_station
        saturated = any(w in (WORD_MAX, WORD_MIN) for w in words[:3])
        position = (values[0], values[1], values[2])
        button = data[2 * shape.words] >> 4 if shape.button else None
        if shape.kind == "pos_ang":
            if abs(values[4]) > 90.0 + 180.0 / 8192:
                return f"elevation {values[4]:.2f} is beyond 90 degrees"
            return Record(
                station,
                position=position,
                euler=(values[3], values[4], values[5]),
                error=SATURATED if saturated else 0,
                button=button,
            )
        w, x, y, z = values[3:]
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
            return f"quaternion norm {norm:.3f} is not 1"
        return Record(
            station,
            position=position,
            quaternion=(w, -x, -y, -z),
            error=SATURATED if saturated else 0,
            button=button,
        )

    def run(self, buf: bytes, pos: int, out: list[Event]) -> int:
        m = self._run.match(buf, pos)
        if m is None:
            return pos
        size = self._shape.size
        view = memoryview(buf)
        while pos < m.end():
            record = self._record(view[pos : pos + size])
            if isinstance(record, str):
                break
            out.append(record)
            pos += size
        return pos

    def examine(self, buf: bytes, pos: int, final: bool = False) -> Examined:
        if buf[pos] < 0x80:
            return Failed("no phasing bit")
        size = self._shape.size
        stray = self._phase.search(buf, pos + 1, pos + size)
        if stray is not None:
            return Failed(f"phasing bit inside the record at +{stray.start() - pos}", True)
        if len(buf) - pos < size:
            return Failed("input ended inside a record", True) if final else None
        if self._shape.group and buf[pos + size - 1] not in self._stations:
            return Failed(f"group address {buf[pos + size - 1]} not configured", True)
        record = self._record(buf[pos : pos + size])
        if isinstance(record, str):
            station = buf[pos + size - 1] if self._shape.group else None
            return Failed(record, True, station)
        return Accepted(record, size)

    def next_start(self, buf: bytes, pos: int) -> int:
        m = self._phase.search(buf, pos)
        return m.start() if m else len(buf)


class FlockEncoder:
    """Records to the bytes a bird sends (group mode adds the address byte)."""

    def __init__(self, settings: DeviceSettings) -> None:
        self._shape = shape_for(settings)

    def encode(self, record: Record) -> bytes:
        shape = self._shape
        if record.position is None:
            raise ValueError("Flock record: no position")
        values: list[float] = list(record.position)
        if shape.kind == "pos_ang":
            if record.euler is None:
                raise ValueError("Flock POSITION/ANGLES record: no euler")
            values += record.euler
        else:
            if record.quaternion is None:
                raise ValueError("Flock POSITION/QUATERNION record: no quaternion")
            w, x, y, z = record.quaternion
            values += (w, -x, -y, -z)
        data = words_to_bytes([to_word(v, s) for v, s in zip(values, shape.scales, strict=True)])
        if shape.button:
            data += bytes([(record.button or 0) << 4])
        return data + bytes([record.station]) if shape.group else data


def _control_steps(settings: DeviceSettings, station: int, prefix: bytes) -> list[SetupStep]:
    """Hemisphere (read back by EXAMINE 0x16), reference frame and button mode of a bird."""
    c = settings.station_controls(station)
    steps = []
    if c.hemisphere is not None:
        arg = HEMISPHERE_BYTES[c.hemisphere]
        steps.append(
            SetupStep(prefix + HEMISPHERE + arg, f"bird {station}: hemisphere {c.hemisphere}")
        )

        def verify(data: bytes, want: bytes = arg) -> None:
            if data != want:
                raise UnexpectedReply(f"hemisphere reads {data.hex(' ')}, sent {want.hex(' ')}")

        steps.append(
            SetupStep(
                prefix + EXAMINE + bytes([PARAM_HEMISPHERE]),
                f"bird {station}: hemisphere (EXAMINE 0x16)",
                ExactReply(2, verify, "2 bytes"),
            )
        )
    if c.alignment is not None:
        words = b"".join(
            (to_word(a, 180.0) & 0xFFFF).to_bytes(2, "little") for a in c.alignment.angles
        )
        steps.append(
            SetupStep(prefix + REFERENCE_FRAME2 + words, f"bird {station}: reference frame")
        )
    if c.stylus:
        steps.append(SetupStep(prefix + BUTTON_MODE + b"\x01", f"bird {station}: button mode on"))
    return steps


def _flock_status_check(stations: tuple[int, ...]) -> Callable[[bytes], None]:
    def verify(data: bytes) -> None:
        for s in stations:
            status = data[s - 1]
            for bit, what in (
                (FLOCK_ACCESSIBLE, "accessible"),
                (FLOCK_RUNNING, "running"),
                (FLOCK_SENSOR, "fitted with a sensor"),
            ):
                if not status & bit:
                    raise UnexpectedReply(f"bird {s} is not {what} (status 0x{status:02x})")

    return verify


def _scaling_check(full_scale_in: int) -> Callable[[bytes], None]:
    def verify(data: bytes) -> None:
        got = 72 if data[0] == 1 else 36
        if got != full_scale_in:
            raise UnexpectedReply(f"position scaling is {got} in, want {full_scale_in} in")

    return verify


class FlockDriver:
    """The Flock of Birds driver (registry name ``flock``)."""

    name = "flock"
    models: tuple[str, ...] = ("fob", "fob-ert", "motionstar", "pcbird")
    default_baud = 38400
    """VRPN's and FreeVR's default; vrpn.cfg advises 38400 before trying higher."""
    default_rate_hz = 100.0
    has_frame_count = False

    def decoder(self, settings: DeviceSettings, *, packed: bool = False) -> FramedDecoder:
        """``packed`` is accepted and has no effect: Flock words are decoded record by record
        (their phasing bits make no fixed-size packed records)."""
        del packed
        return FramedDecoder(FlockFraming(settings))

    def rate_hz(self, settings: DeviceSettings) -> float:
        """Every bird of a group measures in each cycle of the bird rate (about 100 Hz), and
        the group's frame carries all of them."""
        del settings
        return self.default_rate_hz

    def encoder(self, settings: DeviceSettings) -> FlockEncoder:
        return FlockEncoder(settings)

    def setup(self, settings: DeviceSettings) -> list[SetupStep]:
        """Power-up (point mode, POSITION/ANGLES, 36 in) to group-mode streaming.

        With more than one station: FBB auto-configuration for the highest address (the
        sources wait 0.3 to 10 s after it; 1 s here), the record type and scaling of each bird
        through the RS232-to-FBB prefix, group mode on, and two questions before STREAM: the
        flock status (is each bird accessible, running and fitted with a sensor?) and a POINT
        that must come back as one record per bird in the configured format.
        """
        stations = tuple(settings.stations)
        group = len(stations) > 1
        mode = MODE_POS_ANG if settings.record == "pos_ang" else MODE_POS_QUAT
        steps = [SetupStep(POINT, "leave stream mode left on by an earlier run", settle_s=0.2)]
        if group:
            steps.append(
                SetupStep(
                    CHANGE + bytes([PARAM_AUTOCONFIG, max(stations)]),
                    f"FBB auto-configuration of {max(stations)} units",
                    settle_s=1.0,
                )
            )
        for s in stations:
            prefix = rs232_to_fbb(s) if group else b""
            steps.append(SetupStep(prefix + mode, f"bird {s}: record {settings.record}"))
            if settings.full_scale_in != 144:
                scale = 1 if settings.full_scale_in == 72 else 0
                steps.append(
                    SetupStep(
                        prefix + CHANGE + bytes([PARAM_POSITION_SCALING, scale, 0]),
                        f"bird {s}: position scaling {settings.full_scale_in} in",
                    )
                )
                steps.append(
                    SetupStep(
                        prefix + EXAMINE + bytes([PARAM_POSITION_SCALING]),
                        f"bird {s}: position scaling (EXAMINE 0x03)",
                        ExactReply(2, _scaling_check(settings.full_scale_in), "2 bytes"),
                    )
                )
            steps += _control_steps(settings, s, prefix)
        if group:
            steps.append(SetupStep(CHANGE + bytes([PARAM_GROUP_MODE, 1]), "group mode on"))
            steps.append(
                SetupStep(
                    EXAMINE + bytes([PARAM_FLOCK_STATUS]),
                    "flock status (EXAMINE 0x24)",
                    ExactReply(
                        FLOCK_STATUS_SIZE,
                        _flock_status_check(stations),
                        f"{FLOCK_STATUS_SIZE} status bytes",
                    ),
                )
            )
        steps.append(
            SetupStep(
                POINT,
                "one record per bird in the configured format",
                SingleFrameCheck(lambda: self.decoder(settings), stations, "POINT reply"),
            )
        )
        steps.append(SetupStep(STREAM, "stream"))
        return steps

    def stop(self, settings: DeviceSettings) -> list[SetupStep]:
        """POINT leaves stream mode (its one reply is dropped)."""
        return [SetupStep(POINT, "leave stream mode", settle_s=0.1)]

    def position_unit(self, settings: DeviceSettings) -> Literal["cm", "in"]:
        return "in"

    def value_code(self, settings: DeviceSettings) -> ValueCode:
        """Words of which the two low bits are dropped (:func:`words_to_bytes`); the record
        negates the quaternion's vector part (:meth:`FlockFraming._record`)."""
        pos = (float(settings.full_scale_in),) * 3
        return ValueCode(float32=False, scales=(*pos, 180.0, 180.0, 180.0, 1.0, -1.0, -1.0, -1.0),
                         low_bit=2)  # fmt: skip

    def record_fault(self, record: Record) -> str | None:
        if record.error & SATURATED:
            return "position at the end of the scale (sensor out of range)"
        return None

    def validate(self, settings: DeviceSettings) -> list[str]:
        problems: list[str] = []
        if settings.model not in (None, *self.models):
            problems.append(f"model: {settings.model!r} is not one of {', '.join(self.models)}")
        if settings.full_scale_in == 144 and settings.model not in (None, "fob-ert"):
            problems.append("full_scale_in: 144 needs the extended range transmitter (fob-ert)")
        problems += control_problems(settings, CONTROLS, "Flock", track=False)
        for st, c in settings.controls:
            if c.alignment is not None and any(c.alignment.origin):
                problems.append(
                    f"controls.{st}.alignment.origin: the Flock's reference frame turns the "
                    "orientation only; give no origin (or 0, 0, 0)"
                )
        stylus = {st for st, c in settings.controls if c.stylus}
        if stylus and stylus != set(settings.stations):
            st = min(set(settings.stations) - stylus)
            problems.append(
                f"controls.{st}.stylus: a flock in button mode sends the button byte of every "
                "bird: set stylus on all stations or none"
            )
        return problems + station_problems(settings.stations, 1, MAX_ADDRESS, "flock")
