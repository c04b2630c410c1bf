"""A Lab Streaming Layer outlet of the published frames (the ``lsl:`` section).

One sample per frame, as MQTT subscribers get it: for each station its position, its
orientation as a quaternion and its state, then the frame's ``seq``; the stream's metadata
follows the XDF conventions for motion capture (a channel's label, object, type and unit, the
stations with their parents as the skeleton, the device). A lost entry's numbers are NaN. The
numbers are the payload's own (parsed from it, so equal to what MQTT and JSONL carry), in
double precision, which holds every published decimal.

The sample's time stamp is when the device measured the frame, on LSL's ``local_clock()``: the
frame's device time through :class:`~mocapd.live.clockmap.DeviceClock`, which learns the
mapping from the arrival times of the frames. So a frame that went out late (filled after a
gap, held behind one) carries the time it was measured, as an LSL recorder expects.

In ``predict`` mode a frame goes out once, as first published (predicted entries flagged
``predicted``); corrections are not sent, because an LSL sample cannot be replaced, and a
second sample with the same time would be a second measurement to every reader. The
``Frame`` channel keys a sample to the corrections on MQTT or in JSONL.

:class:`LslSink` is the daemon's sink (the queue-and-task pattern of ``sinks.py``: publishing
only enqueues); :class:`LslOutlet` does the work, and ``replay --realtime`` calls it directly.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mocapd.config import Config
from mocapd.live.clockmap import DeviceClock
from mocapd.live.outqueue import DropOldestQueue
from mocapd.pipeline import wire

log = logging.getLogger(__name__)

CHANNELS_PER_STATION = 8
"""X, Y, Z, the quaternion's W, X, Y, Z, and the state."""
STATE_CODES = wire.STATE_CODES
"""The state channel's values: 0 measured, 1 filled, 2 predicted, 3 lost."""
QUEUE_SIZE = 2400
"""Frames held while the outlet's task has not run (10 s at 240 Hz); oldest dropped, counted."""
MAX_BUFFERED_S = 60
"""Seconds of samples liblsl keeps for a slow inlet (its default is 6 minutes; a 16-station
stream is 250 kB/s, so a minute bounds the memory a stalled recorder can cost)."""
WARMUP_S = 0.25
"""Device time of the first frames held back and sent together, with times from the least
delay among them: the mapping starts on the envelope rather than on the first frame's delay,
which may be the largest (a set-up reply read with it, a USB burst) and which the mapping's
limited turn (``clockmap.MAX_SLEW``) would take a while to leave."""
LINGER_S = 0.5
"""At the end, how long the stream stays up after the last push while an inlet is connected:
liblsl sends from a thread of its own and drops what it has not sent when the outlet goes,
which would cut the last frames (``finish``'s) off every recording; the socket takes them in
microseconds."""

_UNIT_NAMES = {"cm": "centimeters", "mm": "millimeters", "m": "meters", "in": "inches"}
_MANUFACTURERS = {
    "liberty": "Polhemus",
    "patriot": "Polhemus",
    "fastrak": "Polhemus",
    "flock": "Ascension",
}
_CORRECTION = b',"correction":true,'
_HEADER_BYTES = 80
"""The header (``{"v":1,"seq":...,"time":...,"correction":true,``) is within this."""

FloatArray = NDArray[np.float64]


class LslUnavailableError(RuntimeError):
    """pylsl (or its liblsl) cannot be loaded; the message says how to install it."""


def _pylsl() -> Any:
    try:
        import pylsl
    except (ImportError, RuntimeError, OSError) as exc:
        raise LslUnavailableError(
            f"the lsl section needs pylsl ({exc}); install it with: pip install 'mocapd[lsl]'"
        ) from None
    return pylsl


@dataclass(frozen=True)
class StreamLayout:
    """What the stream announces, from the configuration: names, channels, skeleton, device."""

    name: str
    type: str
    source_id: str
    rate_hz: float
    stations: tuple[int, ...]
    parents: dict[int, int]
    units: str
    driver: str
    model: str

    @classmethod
    def from_config(cls, config: Config) -> StreamLayout:
        assert config.lsl is not None
        t = config.tracker
        return cls(
            name=config.lsl.name,
            type=config.lsl.type,
            source_id=config.lsl.source_id,
            rate_hz=t.rate_hz,
            stations=t.stations,
            parents=dict(config.skeleton),
            units=t.units,
            driver=t.driver,
            model=t.model or t.driver,
        )

    @property
    def channel_count(self) -> int:
        return CHANNELS_PER_STATION * len(self.stations) + 1

    def channels(self) -> list[tuple[str, str, str, str]]:
        """(label, object, type, unit) of every channel, in sample order."""
        unit = _UNIT_NAMES[self.units]
        out: list[tuple[str, str, str, str]] = []
        for s in self.stations:
            obj = station_label(s)
            out += [(f"{obj}_{axis}", obj, f"Position{axis}", unit) for axis in "XYZ"]
            out += [
                (f"{obj}_Q{part}", obj, f"Orientation{abcd}", "normalized")
                for part, abcd in zip("WXYZ", "ABCD", strict=True)
            ]
            out.append((f"{obj}_State", obj, "State", "code"))
        out.append(("Frame", "", "FrameNumber", "count"))
        return out

    def stream_info(self) -> Any:
        """The pylsl ``StreamInfo``, with the XDF motion-capture metadata in its description."""
        pylsl = _pylsl()
        info = pylsl.StreamInfo(
            self.name,
            self.type,
            self.channel_count,
            self.rate_hz,
            pylsl.cf_double64,
            self.source_id,
        )
        desc = info.desc()
        channels = desc.append_child("channels")
        for label, obj, kind, unit in self.channels():
            ch = channels.append_child("channel")
            ch.append_child_value("label", label)
            if obj:
                ch.append_child_value("object", obj)
            ch.append_child_value("type", kind)
            ch.append_child_value("unit", unit)
        objects = desc.append_child("setup").append_child("objects")
        for s in self.stations:
            o = objects.append_child("object")
            o.append_child_value("label", station_label(s))
            o.append_child_value("class", "Rigid")
            o.append_child_value("station", str(s))
            if s in self.parents:
                o.append_child_value("parent", station_label(self.parents[s]))
        states = desc.append_child("states")
        for name, code in STATE_CODES.items():
            states.append_child("state").append_child_value("code", str(code)).append_child_value(
                "label", name
            )
        acq = desc.append_child("acquisition")
        acq.append_child_value("manufacturer", _MANUFACTURERS.get(self.driver, self.driver))
        acq.append_child_value("model", self.model)
        acq.append_child_value("compensated_lag", "0")
        return info


def station_label(station: int) -> str:
    """The object name of a station in the stream's metadata: ``S1``, ``S2``, ..."""
    return f"S{station}"


class SampleBuilder:
    """Payloads -> rows of the stream (NaN for lost entries) and the frames' device times."""

    def __init__(self, stations: Sequence[int]) -> None:
        self.stations = list(stations)

    def parse(self, payload: bytes) -> tuple[float, list[float | None]] | None:
        """A frame's device time and its row (``None`` for NaN), or ``None`` when the payload
        is not a frame of the configured stations (never, from the pipeline)."""
        try:
            seq, t, ids, values = wire.decode_numbers(payload)
        except wire.WireError:
            return None
        if ids != self.stations:
            return None
        values.append(seq)
        return t, values

    @staticmethod
    def rows(values: Sequence[list[float | None]]) -> FloatArray:
        """The rows as one array (``None`` becomes NaN)."""
        return np.array(values, dtype=np.float64)


def is_correction(payload: bytes) -> bool:
    """A correction (predict mode) by its header, without parsing the payload."""
    return payload.find(_CORRECTION, 0, _HEADER_BYTES) >= 0


class LslOutlet:
    """The outlet and the clock mapping; :meth:`push` takes the payloads of one step.

    ``arrived`` times are ``time.monotonic()`` seconds (the daemon's receive times); the offset
    to LSL's ``local_clock()`` is measured once here (zero on Linux, where both are
    ``CLOCK_MONOTONIC``, but not promised elsewhere).
    """

    def __init__(self, layout: StreamLayout) -> None:
        pylsl = _pylsl()
        self.layout = layout
        self.builder = SampleBuilder(layout.stations)
        self.clock = DeviceClock()
        self._outlet: Any = pylsl.StreamOutlet(layout.stream_info(), 0, MAX_BUFFERED_S)
        self._to_lsl = _clock_offset(pylsl.local_clock)
        self._warmup: list[tuple[float, list[float | None], float | None]] | None = []
        """The first frames, until :data:`WARMUP_S` of them are there (then ``None``)."""
        self.samples = 0
        """Samples pushed."""
        self.skipped = 0
        """Corrections not sent, and payloads that were not frames (counted, never sent)."""

    def push(self, payloads: Sequence[bytes], arrived: float | None) -> None:
        """The messages of one read or timer, in order; ``arrived``: when their bytes came in
        (``None``: published by a timer, which says nothing about the device's clock)."""
        if self._outlet is None:
            return
        frames: list[tuple[float, list[float | None]]] = []
        for p in payloads:
            parsed = None if is_correction(p) else self.builder.parse(p)
            if parsed is None:
                self.skipped += 1
            else:
                frames.append(parsed)
        if not frames:
            return
        clock = self.clock
        if arrived is None and not clock.started:
            arrived = time.monotonic()  # the first frame came by timer: a late upper bound
        host = None if arrived is None else arrived + self._to_lsl
        if host is not None:
            for t, _ in frames:
                clock.observe(t, host)
        timed = [(t, row, host) for t, row in frames]
        if self._warmup is not None:
            self._warmup += timed
            if self._warmup[-1][0] - self._warmup[0][0] < WARMUP_S:
                return
            timed, self._warmup = self._warmup, None
        self._send(timed)

    def _send(self, timed: list[tuple[float, list[float | None], float | None]]) -> None:
        clock = self.clock
        stamps = [clock.map(t) for t, _, _ in timed]
        self._outlet.push_chunk(self.builder.rows([row for _, row, _ in timed]), stamps)
        self.samples += len(timed)

    def wait_for_consumer(self, timeout_s: float) -> bool:
        """Whether an inlet connected within ``timeout_s`` (replay waits for a recorder)."""
        return bool(self._outlet.wait_for_consumers(timeout_s))

    def stats(self) -> dict[str, int | float | bool]:
        return {
            "samples": self.samples,
            "skipped": self.skipped,
            "consumers": self._outlet is not None and bool(self._outlet.have_consumers()),
            "clock_drift_ppm": round(self.clock.drift * 1e6, 3),
            "clock_restarts": self.clock.restarts,
        }

    def flush(self) -> bool:
        """Send the warm-up's frames if the run ended within it; whether an inlet is there
        to get the last samples (then linger before :meth:`close`)."""
        if self._warmup and self._outlet is not None:
            self._send(self._warmup)
        self._warmup = None
        return self._outlet is not None and bool(self._outlet.have_consumers())

    def close(self, linger_s: float = LINGER_S) -> None:
        """Withdraw the stream (inlets see it end) once the last samples had ``linger_s`` to
        go out; later pushes are ignored."""
        if self.flush() and linger_s > 0:
            time.sleep(linger_s)
        self._outlet = None


def _clock_offset(local_clock: Any) -> float:
    """``local_clock() - time.monotonic()``, from the tightest of a few bracketing reads."""
    best = (math.inf, 0.0)
    for _ in range(5):
        a = time.monotonic()
        lsl = float(local_clock())
        b = time.monotonic()
        best = min(best, (b - a, lsl - (a + b) / 2))
    return best[1]


class LslSink:
    """The outlet as a daemon sink: :meth:`publish_frames` only enqueues (never waits, never
    raises into the reader); the :meth:`run` task decodes and pushes what is queued."""

    name = "lsl"

    def __init__(self, outlet: LslOutlet) -> None:
        self.outlet = outlet
        self._queue: DropOldestQueue[tuple[bytes, float | None]] = DropOldestQueue(QUEUE_SIZE)
        self._stopping = asyncio.Event()

    def publish_frames(self, payloads: Sequence[bytes], t_received: float | None = None) -> None:
        for p in payloads:
            self._queue.put((p, t_received))

    def publish_stats(self, payload: bytes) -> None:
        """Not part of the stream."""

    def publish_device_state(self, payload: bytes) -> None:
        """Not part of the stream."""

    def take_latencies(self) -> list[float]:
        """Not measured: the sample carries its measurement time, not its hand-over."""
        return []

    def stats(self) -> dict[str, int | float | bool]:
        return {
            **self.outlet.stats(),
            "queued": len(self._queue),
            "queue_dropped": self._queue.dropped,
        }

    def stop(self) -> None:
        self._stopping.set()
        self._queue.wake()

    async def run(self) -> None:
        try:
            await self._drain()
        except Exception:  # the stream ends; acquisition and the other sinks go on
            log.exception("the LSL outlet failed; no more samples are sent")
        finally:
            self.outlet.close(linger_s=0)

    async def _drain(self) -> None:
        while True:
            await self._queue.wait()
            batch = self._queue.take_all()
            # Consecutive payloads of one read share an arrival time: one push each.
            start = 0
            for i in range(1, len(batch) + 1):
                if i == len(batch) or batch[i][1] != batch[start][1]:
                    self.outlet.push([p for p, _ in batch[start:i]], batch[start][1])
                    start = i
            if self._stopping.is_set() and not len(self._queue):
                if self.outlet.flush():
                    await asyncio.sleep(LINGER_S)
                return


def open_lsl(config: Config) -> LslOutlet:
    """The outlet the configuration's ``lsl`` section describes (:class:`LslUnavailableError`
    when pylsl cannot be loaded)."""
    return LslOutlet(StreamLayout.from_config(config))
