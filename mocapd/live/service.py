"""The running daemon: serial input into the pipeline, the pipeline's messages out to the sinks.

Everything happens on one asyncio loop. The port's read callback feeds the pipeline and hands
the resulting messages to every sink's queue in the same callback, so a frame is on its way out
as soon as the bytes that complete it have been read. Timers do the rest: ``pipeline.poll`` for
hold deadlines and predicted entries when no bytes arrive, statistics for the ``stats`` topic
and systemd's ``STATUS=``. SIGTERM and SIGINT end the run cleanly: the device is told to stop
streaming, the pipeline's open gaps go out (as ``lost``), the sinks flush and MQTT says
``offline``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import select
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

from mocapd.config import Config, ConfigError, MqttConfig
from mocapd.drivers.base import SetupStep
from mocapd.drivers.registry import get_driver
from mocapd.fastpath import stream
from mocapd.fastpath.stream import ReaderThread
from mocapd.live.eventloop import call_at_monotonic
from mocapd.live.mqtt_sink import MqttSink
from mocapd.live.sdnotify import Notifier
from mocapd.live.serial_input import DeviceState, PortSettings, SerialError, SerialInput
from mocapd.live.sinks import Sink
from mocapd.pipeline.chain import Pipeline
from mocapd.pipeline.messages import Message

log = logging.getLogger(__name__)

STATS_VERSION = 1
_IDLE_POLL_S = 0.1
"""Poll period while the device is silent for longer than the silence timeout."""


@dataclass(frozen=True, slots=True)
class ServiceSettings:
    """The live-I/O part of the configuration, resolved (see :mod:`mocapd.commands.run`)."""

    name: str
    port: PortSettings
    setup: Sequence[SetupStep]
    stop: Sequence[SetupStep]
    rate_hz: float
    silence_timeout_s: float
    reopen_backoff_s: tuple[float, float]
    stats_interval_s: float
    duration_s: float | None = None
    """Stop by itself after this long (the demo, benchmarks); ``None`` runs until a signal."""

    @classmethod
    def from_config(cls, config: Config, duration_s: float | None = None) -> ServiceSettings:
        """The live-I/O settings of ``config`` (whose ``tracker.port`` must be set)."""
        t = config.tracker
        driver = get_driver(t.driver)
        device = t.device_settings()
        if t.port is None:
            raise ConfigError(config.source, "tracker.port", "is required to read a device")

        def timed(steps: Sequence[SetupStep]) -> list[SetupStep]:
            # The configured set-up timeout applies to every step that waits for a reply.
            return [
                replace(s, timeout_s=max(s.timeout_s, t.setup_timeout_s)) if s.expect else s
                for s in steps
            ]

        return cls(
            name=t.name,
            port=PortSettings(t.port, t.baud or driver.default_baud, driver=t.driver),
            setup=timed(driver.setup(device)),
            stop=timed(driver.stop(device)),
            rate_hz=t.rate_hz,
            silence_timeout_s=t.silence_timeout_s,
            reopen_backoff_s=t.reopen_backoff_s,
            stats_interval_s=(config.mqtt or MqttConfig()).stats_interval_s,  # also systemd's
            duration_s=duration_s,
        )


def stop_event() -> asyncio.Event:
    """An event that SIGTERM and SIGINT set: the clean-stop request of every live command."""
    event = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, event.set)
    return event


class Service:
    """One tracker, one pipeline, any number of sinks."""

    def __init__(
        self,
        settings: ServiceSettings,
        pipeline: Pipeline,
        sinks: Sequence[Sink],
        notifier: Notifier | None = None,
        on_message: Callable[[Message], None] | None = None,
    ) -> None:
        self.settings = settings
        self.pipeline = pipeline
        self.sinks = list(sinks)
        self.notifier = notifier or Notifier()
        self._on_message = on_message
        self.device_state: DeviceState = "starting"
        self._stop: asyncio.Event | None = None
        self._started = time.monotonic()
        self._last_stats = (self._started, 0)
        # pipeline.poll matters only when bytes stop coming (a hold deadline, a predicted
        # frame's due time, a partial frame): while they flow, feed() does it all. So the poll
        # timer runs only while the pipeline has something a timer can settle (see
        # Pipeline.next_deadline): half a frame of silence after the newest chunk, then once a
        # frame period while the silence lasts, and in predict mode also at the next frame's
        # due time. A fixed 240 Hz timer would cost more CPU than reading the port; so would
        # moving one for every chunk (a cancel and a call_at, ~3 us) when nothing is held.
        self._poll_period = 1.0 / settings.rate_hz
        self._poll_after = 1.5 * self._poll_period
        self._poll_slack = 0.25 * self._poll_period
        """A timer armed up to this much before the time wanted is left alone (it polls a
        little early, which costs one call that finds nothing to do): a frame that comes in
        several reads then moves it once, not per read."""
        self._poll_timer: asyncio.TimerHandle | None = None
        self._poll_at = math.inf
        """When the armed poll timer fires (inf: none armed)."""
        self._last_chunk = 0.0
        self._reader: ReaderThread | None = None
        """The reader thread (``stream.py``), started once the device streams, where used."""
        self._stopping = False
        """Set once a stop began: the device is told to stop, so no frame is overdue any more
        and polling would only predict frames that will never come."""
        self.input = SerialInput(
            settings.port,
            settings.setup,
            settings.stop,
            on_chunk=self._chunk,
            on_state=self._device_state_changed,
            on_reset=self._device_reset,
            silence_timeout_s=settings.silence_timeout_s,
            backoff_s=settings.reopen_backoff_s,
            notifier=self.notifier,
        )

    # -- data path --------------------------------------------------------------------------

    def _chunk(self, data: bytes, t: float) -> None:
        self._dispatch(self.pipeline.feed(data, t), t)
        self._last_chunk = t
        when = self.pipeline.next_deadline(t, t + self._poll_after)
        if when is None:
            if self._poll_timer is not None:  # what it was armed for is settled
                self._arm_poll(math.inf)
            reader = self._reader
            if (
                reader is not None
                and not self._stopping
                and (state := self.pipeline.lane_state()) is not None
            ):
                link = self.input.link
                if link is not None:
                    reader.lend(link, state)  # steady: the reader thread goes on from here
        elif not when - self._poll_slack <= self._poll_at <= when:
            self._arm_poll(when)

    def _reclaim(self) -> None:
        """Before the pipeline's counters are read or anything else is published: the reader
        thread's results in, the port and the socket back (``stream.py``)."""
        if self._reader is not None:
            self._reader.reclaim()

    def _start_reader(self) -> None:
        """The reader thread, where it changes nothing a user sees (see ``stream.py``)."""
        lane = self.pipeline.steady_lane
        sinks = self.sinks
        if (
            stream.wanted()
            and lane is not None
            and self._on_message is None
            and len(sinks) == 1
            and isinstance(sinks[0], MqttSink)
            and sinks[0].options.qos == 0
        ):
            try:
                self._reader = ReaderThread(
                    lane, sinks[0], self.notifier, silence_timeout_s=self.settings.silence_timeout_s
                )
            except OSError as exc:  # no thread or eventfd to be had: the loop reads it all
                log.warning("no reader thread (%s); the event loop reads every frame", exc)

    def _arm_poll(self, when: float) -> None:
        """(Re)arm the poll timer for ``when``; ``inf`` (or a stop begun): none."""
        if self._poll_timer is not None:
            self._poll_timer.cancel()
            self._poll_timer = None
        self._poll_at = math.inf
        if self._stopping or when == math.inf:
            return
        self._poll_timer = call_at_monotonic(when, self._poll)
        self._poll_at = when

    def _poll(self) -> None:
        self._poll_timer, self._poll_at = None, math.inf
        now = time.monotonic()
        if self._port_has_bytes():
            # Late (a busy machine): the bytes that complete a frame or end a hold may be
            # waiting in the port. Judging before they are read would close the frame or the
            # hold without them, so they are read first (the loop polls its descriptors
            # before a timer that is not yet due), and the timer comes right after.
            self._arm_poll(now + self._poll_slack)
            return
        self._dispatch(self.pipeline.poll(now), None)
        # Past the silence timeout the link is being reopened: nothing is due at frame rate.
        quiet = now - self._last_chunk > self.settings.silence_timeout_s
        when = self.pipeline.next_deadline(
            now, now + (_IDLE_POLL_S if quiet else self._poll_period)
        )
        if when is not None:
            self._arm_poll(when)

    def _port_has_bytes(self) -> bool:
        """Whether bytes wait to be read from the port (the loop reads it; not while lent)."""
        link = self.input.link
        if link is None or link.closed:
            return False
        try:
            ready, _, _ = select.select([link.fd], [], [], 0)
        except (OSError, ValueError):  # closed meanwhile: its reader reports that
            return False
        return bool(ready)

    def _device_reset(self) -> None:
        # A reset makes what was held or partial go out with the next feed or poll, whatever
        # the pipeline looked like before: poll soon in case no bytes come.
        self.pipeline.device_reset()
        self._arm_poll(time.monotonic() + self._poll_after)

    def _dispatch(self, messages: list[Message], t: float | None) -> None:
        # Called for every read: a read that completed no frame costs one test, and the
        # messages of one read go to each sink in one call (MQTT writes them in one go).
        if not messages:
            return
        payloads = [m.payload for m in messages]
        for sink in self.sinks:
            sink.publish_frames(payloads, t)
        if self._on_message is not None:
            for m in messages:
                self._on_message(m)

    def _device_state_changed(self, state: DeviceState, detail: str) -> None:
        self._reclaim()
        self.device_state = state
        payload = json.dumps(
            {
                "state": state,
                "detail": detail,
                "port": self.settings.port.path,
                "reopens": self.input.reopens,
            },
            separators=(",", ":"),
        ).encode()
        for sink in self.sinks:
            sink.publish_device_state(payload)
        if state == "reconnecting":
            self.notifier.status(f"device lost, reconnecting: {detail}")

    # -- the run ----------------------------------------------------------------------------

    @property
    def frames(self) -> int:
        """Frames published so far (the pipeline counts them)."""
        return self.pipeline.published()[0]

    @property
    def corrections(self) -> int:
        return self.pipeline.published()[1]

    def request_stop(self) -> None:
        """End the run cleanly, as SIGTERM and SIGINT do."""
        if self._stop is not None:
            self._stop.set()

    async def run(self) -> int:
        """Run until a signal (or ``duration_s``); the exit status: 0 clean, 1 device failure."""
        self._stop = stop_event()
        sink_tasks = [
            asyncio.create_task(s.run(), name=f"sink-{i}") for i, s in enumerate(self.sinks)
        ]
        try:
            await self.input.start()
        except SerialError as exc:
            log.error("%s", exc)
            self.notifier.stopping(f"failed: {exc}")
            await self._stop_sinks(sink_tasks)
            return 1
        self._started = time.monotonic()
        self._start_reader()
        self.notifier.ready(f"streaming from {self.settings.port.path}")
        workers = [
            asyncio.create_task(self.input.run(), name="serial"),
            asyncio.create_task(self._stats_loop(), name="stats"),
        ]
        stopper = asyncio.create_task(self._wait_stop(), name="stop")
        done, _ = await asyncio.wait([*workers, stopper], return_when=asyncio.FIRST_COMPLETED)
        status = 0
        for task in done:
            if task is not stopper and task.exception() is not None:
                log.error("internal error in %s", task.get_name(), exc_info=task.exception())
                status = 70  # EX_SOFTWARE: a bug, which systemd's Restart=on-failure handles
        self.notifier.stopping("stopping")
        self._stopping = True
        if self._reader is not None:  # its counts stay, for the last statistics
            self._reader.close()
        self._arm_poll(0.0)  # cancels the pending poll
        await self.input.stop()
        for task in workers:
            task.cancel()
        await asyncio.gather(*workers, return_exceptions=True)
        stopper.cancel()
        self._dispatch(self.pipeline.finish(time.monotonic()), None)
        self._publish_stats()
        await self._stop_sinks(sink_tasks)
        return status

    async def _wait_stop(self) -> None:
        assert self._stop is not None
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._stop.wait(), timeout=self.settings.duration_s)

    async def _stop_sinks(self, tasks: list[asyncio.Task[None]]) -> None:
        for sink in self.sinks:
            sink.stop()
        _, pending = await asyncio.wait(tasks, timeout=5) if tasks else (set(), set())
        for task in pending:
            log.warning("%s did not finish in time; dropping what it still held", task.get_name())
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    async def _stats_loop(self) -> None:
        while True:
            await asyncio.sleep(self.settings.stats_interval_s)
            self._publish_stats()

    # -- statistics -------------------------------------------------------------------------

    def stats(self) -> dict[str, object]:
        """One ``stats`` message: rates, the pipeline's counters, the link, the sinks."""
        now = time.monotonic()
        t0, frames0 = self._last_stats
        self._last_stats = (now, self.frames)
        latencies = [x for sink in self.sinks for x in sink.take_latencies()]
        return {
            "v": STATS_VERSION,
            "tracker": self.settings.name,
            "uptime_s": round(now - self._started, 3),
            "device": {
                "state": self.device_state,
                "port": self.settings.port.path,
                "reopens": self.input.reopens,
                "losses": dict(self.input.losses),
                "bytes": self.input.total_bytes(),
            },
            "frames": self.frames,
            "corrections": self.corrections,
            "frame_rate_hz": round((self.frames - frames0) / (now - t0), 2) if now > t0 else 0.0,
            "pipeline": dict(self.pipeline.stats),
            "latency_ms": _percentiles_ms(latencies),
            "sinks": {s.name: s.stats() for s in self.sinks},
            "reader_thread": self._reader.stats() if self._reader is not None else None,
        }

    def _publish_stats(self) -> None:
        self._reclaim()
        stats = self.stats()
        payload = json.dumps(stats, separators=(",", ":")).encode()
        for sink in self.sinks:
            sink.publish_stats(payload)
        self.notifier.status(self.status_line(stats))

    def status_line(self, stats: dict[str, object]) -> str:
        """The ``STATUS=`` line: what an operator wants to see in ``systemctl status``."""
        pipe = stats["pipeline"]
        assert isinstance(pipe, dict)
        counters = " ".join(
            f"{k}={pipe[k]}" for k in ("filled", "predicted", "lost", "resyncs") if k in pipe
        )
        return (
            f"{self.device_state} {self.settings.port.path}: {self.frames} frames "
            f"({stats['frame_rate_hz']} Hz) {counters}".rstrip()
        )


def _percentiles_ms(samples: list[float]) -> dict[str, float | int]:
    if not samples:
        return {"n": 0}
    s = sorted(samples)

    def at(q: float) -> float:
        return round(s[min(len(s) - 1, int(q * len(s)))] * 1e3, 3)

    return {"n": len(s), "p50": at(0.5), "p99": at(0.99), "max": round(s[-1] * 1e3, 3)}
