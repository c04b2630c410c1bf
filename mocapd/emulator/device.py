"""What every emulated device shares: the motion it plays, its measurement clock, its frames.

A device model is sans-I/O, like the drivers: :meth:`DeviceModel.receive` takes the command
bytes the host wrote and the time, and returns the bytes the device answers; while streaming,
:meth:`DeviceModel.frame` is called at each measurement cycle and returns that cycle's station
records. Faults are applied to those records afterwards (``faults.py``), and only the pty
runner touches a file descriptor or a clock.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from mocapd.drivers.base import Record, SetupStep
from mocapd.emulator.controls import SensorControls, pressed
from mocapd.emulator.motion import Motion
from mocapd.interp import matrix_to_euler, matrix_to_quat

FloatArray = NDArray[np.float64]

MAX_COMMAND_LINE = 256
"""Bytes of an unterminated command line kept before they are taken as noise and dropped."""


def run_ascii_commands(
    pending: bytes,
    immediate: Callable[[int], bytes | None],
    command: Callable[[bytes], bytes],
) -> tuple[bytes, bytes]:
    """Answer the Polhemus-style commands in ``pending``: single-byte ones at once, the rest
    when their CR arrives. ``immediate(byte)`` answers a single-byte command or returns None
    for the first byte of a line; ``command(line)`` gets the line without CR, LF or spaces.
    Returns the answers and the bytes still waiting for their CR."""
    out: list[bytes] = []
    while pending:
        answer = immediate(pending[0])
        if answer is not None:
            pending = pending[1:]
            out.append(answer)
            continue
        end = pending.find(b"\r")
        if end < 0:
            if len(pending) > MAX_COMMAND_LINE:
                pending = b""
            break
        line, pending = pending[:end], pending[end + 1 :]
        out.append(command(line.strip(b"\n ")))
    return b"".join(out), pending


@dataclass
class StationRecord:
    """One station's record bytes in a frame, kept apart so faults can hit one station."""

    station: int
    data: bytes


@dataclass
class Frame:
    """One measurement cycle's output.

    ``index`` counts the frames sent since streaming started (what ``drop_frames=100-104``
    refers to), ``device_frame`` is the device's own frame counter (Polhemus item 9),
    ``motion_frame`` the sample of the motion source played.
    """

    index: int
    device_frame: int
    motion_frame: int
    t: float
    records: list[StationRecord] = field(default_factory=list)


class DeviceModel(Protocol):
    """A sans-I/O tracker: commands in, replies out; frames on the measurement clock."""

    rate_hz: float
    streaming: bool
    stations: tuple[int, ...]
    stream_index: int
    """The index the next streamed frame will have."""
    presses: dict[int, list[tuple[int, int]]]
    """Streamed frames (first, last) in which a station's stylus button is down."""

    def receive(self, data: bytes, now: float) -> bytes:
        """Bytes the host wrote; returns the device's immediate answer (may be empty)."""
        ...

    def frame(self, now: float, out_of_range: frozenset[int]) -> Frame | None:
        """The frame of the cycle due at ``now`` (``None`` when the motion has ended).

        Stations in ``out_of_range`` carry the device's out-of-range indication.
        """
        ...

    def next_due(self) -> float | None:
        """When the next streamed frame is due (``None`` while not streaming)."""
        ...

    def skip(self, now: float) -> int:
        """Let the cycles due by ``now`` pass unsent; return how many."""
        ...

    def reset_clock(self, now: float) -> None:
        """Restart the frame counter and clock from ``now`` (a device reset), still streaming."""
        ...


def set_up(device: DeviceModel, steps: Iterable[SetupStep], now: float = 0.0) -> float:
    """Play a driver's set-up conversation to ``device`` as the daemon plays it on a port, each
    reply checked by its step and each step's settle time waited; returns the time it ends. A
    reply its step does not accept raises :class:`AssertionError` naming the step: the device
    model and the driver disagree about the protocol."""
    for step in steps:
        reply = device.receive(step.send, now)
        if step.expect is not None and step.expect(reply) is None:
            raise AssertionError(f"{step.description}: the device answered {reply[:80]!r}")
        now += step.settle_s
    return now


class MotionSamples:
    """The motion, resampled on the device clock, for the emulated stations.

    Device station ``stations[i]`` plays motion station ``i``. Euler angles and quaternions
    are computed once for the whole motion, so a frame costs only an index.
    """

    def __init__(self, motion: Motion, stations: tuple[int, ...], loop: bool) -> None:
        n = len(stations)
        if n > len(motion.stations):
            raise ValueError(
                f"{len(stations)} stations asked for, the motion {motion.source or ''} has "
                f"{len(motion.stations)}"
            )
        self.rate_hz = motion.rate_hz
        self.loop = loop
        self.n_frames = motion.n_frames
        self.positions_cm: FloatArray = np.ascontiguousarray(motion.positions[:, :n])
        self.euler_deg: FloatArray = np.ascontiguousarray(motion.euler_deg()[:, :n])
        self.quaternions: FloatArray = np.ascontiguousarray(matrix_to_quat(motion.rotations[:, :n]))
        self.rotations: FloatArray = np.ascontiguousarray(motion.rotations[:, :n])

    def index_at(self, t: float) -> int | None:
        """The motion sample shown at device time ``t`` (s), or ``None`` past the end."""
        i = math.floor(t * self.rate_hz + 1e-9)
        if self.loop:
            return i % self.n_frames
        return i if i < self.n_frames else None


class MeasurementClock:
    """A device's cycle counter: cycle ``k`` is due at ``t0 + k / rate``.

    Streaming starts with the next cycle after the command, so frame timing is that of the
    device's own clock, not of when the host asked.
    """

    def __init__(self, rate_hz: float, t0: float) -> None:
        self.rate_hz = rate_hz
        self.t0 = t0
        self.next_cycle = 0

    def cycle_after(self, now: float) -> int:
        return math.floor((now - self.t0) * self.rate_hz) + 1

    def due(self, cycle: int) -> float:
        return self.t0 + cycle / self.rate_hz


CM_PER_IN = 2.54


class StreamingDevice(ABC):
    """What every emulated tracker does the same way: a measurement clock, a stream of
    frames of one record per station, the motion played in the device's units.

    Families implement :meth:`receive` (their command set), :meth:`encode` (their record
    bytes) and :meth:`out_of_range_error` (their error indication).
    """

    def __init__(
        self, stations: tuple[int, ...], samples: MotionSamples, rate_hz: float, now: float
    ) -> None:
        self.stations = stations
        self.rate_hz = rate_hz
        self._samples = samples
        self.units: Literal["cm", "in"] = "in"
        self.streaming = False
        self.stream_index = 0
        self.clock = MeasurementClock(rate_hz, now)
        self.presses: dict[int, list[tuple[int, int]]] = {}
        """Streamed frames in which a station's button is pressed (``--press``)."""
        self.reset_controls()

    def reset_controls(self) -> None:
        """The controls as at power-up (see ``controls.py``)."""
        self.sensors = {s: SensorControls() for s in self.stations}

    def current_pose(self, station: int, now: float) -> tuple[FloatArray, FloatArray]:
        """The station's true position (cm) and rotation in the cycle shown at ``now``."""
        m = self._samples.index_at(max(0, self.clock.cycle_after(now) - 1) / self.rate_hz)
        i = self.stations.index(station)
        if m is None:
            m = self._samples.n_frames - 1
        return self._samples.positions_cm[m, i], self._samples.rotations[m, i]

    @abstractmethod
    def receive(self, data: bytes, now: float) -> bytes: ...

    @abstractmethod
    def encode(self, record: Record, single: bool) -> bytes:
        """The bytes of one record in the current output format (``single``: polled)."""

    @abstractmethod
    def out_of_range_error(self, record: Record) -> Record:
        """``record`` as the device sends it for a sensor out of range."""

    def start_streaming(self, now: float) -> None:
        self.streaming = True
        self.stream_index = 0
        self.clock.next_cycle = self.clock.cycle_after(now)

    def reset_clock(self, now: float) -> None:
        self.clock = MeasurementClock(self.rate_hz, now)
        if self.streaming:
            self.clock.next_cycle = self.clock.cycle_after(now)

    def next_due(self) -> float | None:
        return self.clock.due(self.clock.next_cycle) if self.streaming else None

    def frame(self, now: float, out_of_range: frozenset[int] = frozenset()) -> Frame | None:
        cycle = self.clock.next_cycle
        self.clock.next_cycle = cycle + 1
        frame = self.build_frame(cycle, out_of_range, single=False)
        if frame is not None:
            frame.index = self.stream_index
            self.stream_index += 1
        return frame

    def skip(self, now: float) -> int:
        if not self.streaming:
            return 0
        n = max(0, self.clock.cycle_after(now) - self.clock.next_cycle)
        self.clock.next_cycle += n
        self.stream_index += n
        return n

    def single_frame(self, now: float) -> bytes:
        """The answer to a poll: the records of the latest cycle."""
        frame = self.build_frame(self.clock.cycle_after(now) - 1, frozenset(), single=True)
        return b"".join(r.data for r in frame.records) if frame else b""

    def build_frame(self, cycle: int, out_of_range: frozenset[int], single: bool) -> Frame | None:
        t = cycle / self.rate_hz
        m = self._samples.index_at(t)
        if m is None:
            return None
        scale = 1.0 if self.units == "cm" else 1.0 / CM_PER_IN
        pos = (self._samples.positions_cm[m] * scale).tolist()
        eul = self._samples.euler_deg[m].tolist()
        quat = self._samples.quaternions[m].tolist()
        frame = Frame(0, cycle, m, self.clock.due(cycle))
        stamp = round(t * 1000.0) & 0xFFFFFFFF
        count = cycle & 0xFFFFFFFF
        for i, station in enumerate(self.stations):
            sensor = self.sensors[station]
            position, euler, quaternion = pos[i], eul[i], quat[i]
            if sensor.active:
                p, r = sensor.apply(self._samples.positions_cm[m, i], self._samples.rotations[m, i])
                position = (p * scale).tolist()
                euler = matrix_to_euler(r).tolist()
                quaternion = matrix_to_quat(r).tolist()
            spans = self.presses.get(station)
            button = pressed(spans, self.stream_index) if spans and not single else 0
            record = Record(
                station,
                position=tuple(position),
                euler=tuple(euler),
                quaternion=tuple(quaternion),
                timestamp_ms=stamp,
                frame_count=count,
                distortion=0,
                button=button,
            )
            if station in out_of_range:
                record = self.out_of_range_error(record)
            frame.records.append(StationRecord(station, self.encode(record, single)))
        return frame
