"""``mocapd replay CAPTURE [-c CONFIG] [-o OUT.jsonl|-] [--realtime]``: the daemon's pipeline on a
recorded capture (MCAP or the project's own format, with host receive times) or a raw byte file.

The capture is checked against the configuration first: a capture recorded with another
driver or other device settings is refused (exit 2, naming both), since its bytes would decode
as noise. An MCAP capture carries the configuration it was recorded with, used when ``-c`` is
not given. A file in which no valid record is found is an error (exit 1), not an empty success.

As fast as possible by default, with the capture's own times driving the pipeline's clock, so a
replay makes the same decisions (hold deadlines, timing-model drops) as the live daemon did;
``--realtime`` also waits for them. Output: JSONL to ``-o`` (``-``: stdout), else MQTT when the
configuration has an ``mqtt`` section, else stdout; with ``--realtime`` and an ``lsl`` section
also an LSL outlet (then stdout only when asked for). ``replay`` never opens ``tracker.port``.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from collections.abc import Iterator
from typing import Any, NamedTuple, TextIO

from mocapd.config import Config, ConfigError, TrackerConfig, load_config, parse_config
from mocapd.drivers.capture import (
    FROM_DEVICE,
    MARKER,
    Capture,
    CaptureError,
    ChunkReader,
    open_capture,
)
from mocapd.live import eventloop
from mocapd.live.jsonl import JsonlWriter
from mocapd.live.lsl import LslOutlet, LslUnavailableError, open_lsl
from mocapd.pipeline.chain import Pipeline
from mocapd.pipeline.messages import Message

HELP = "run the pipeline on a recorded capture or raw byte file"

BATCH_BYTES = 1 << 20
"""Bytes fed to the pipeline per call when not pacing: large enough that per-call costs
vanish, small enough for smooth progress and bounded memory."""
PROGRESS_INTERVAL_S = 0.5
"""Wall time between progress lines: readable, and no cost to speak of."""
MQTT_CONNECT_TIMEOUT_S = 10.0
"""How long a replay to MQTT waits for the broker's answer before giving up (exit 1)."""
LSL_WAIT_S = 0.5
"""Wait for an LSL inlet in steps this long (a Ctrl-C gets through between them)."""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("capture", metavar="CAPTURE", help="capture file (or raw bytes)")
    parser.add_argument(
        "-c",
        "--config",
        metavar="CONFIG",
        help="YAML file (default: the configuration an MCAP capture was recorded with)",
    )
    parser.add_argument(
        "-o", "--output", metavar="OUT", help="JSONL file to write, '-' for standard output"
    )
    parser.add_argument("--realtime", action="store_true", help="pace the replay at capture time")
    parser.add_argument(
        "--progress", action="store_true", help="show progress on stderr even if not a terminal"
    )
    parser.add_argument("-q", "--quiet", action="store_true", help="no summary on stderr")


EXIT_CONFIG = 2
"""A configuration that cannot be used, or one that does not fit the capture."""
EXIT_INPUT = 1
"""A capture that cannot be read, is damaged, or holds no valid record; an output that fails."""


def main(args: argparse.Namespace) -> int:
    try:
        config = replay_config(args.capture, args.config)
    except ConfigError as e:
        return _fail(f"{e}", EXIT_CONFIG)
    except (OSError, ValueError) as e:
        return _fail(_naming(args.capture, e), EXIT_INPUT)
    try:
        run = ReplayRun.open(args.capture, config)
    except (OSError, ValueError) as e:
        return _fail(_naming(args.capture, e), EXIT_INPUT)
    mismatch = check_recorded(run.capture, config)
    if mismatch:
        return _fail(mismatch, EXIT_CONFIG)
    progress = Progress(sys.stderr, enabled=args.progress or sys.stderr.isatty())
    try:
        lsl = _lsl_outlet(config, args.realtime, args.quiet)
    except LslUnavailableError as e:
        return _fail(f"{config.source}: lsl: {e}", 2)
    output = args.output
    if output is None and config.mqtt is None and lsl is None:
        output = "-"
    try:
        if output is not None or config.mqtt is None:
            _to_jsonl(run, output, args.realtime, progress, lsl)
        else:
            status = eventloop.run(_to_mqtt(run, config, args.realtime, progress, lsl))
            if status:
                return status
    except CaptureError as e:  # damage found halfway: the output has the frames before it
        progress.done()
        if not args.quiet:
            print(run.summary(), file=sys.stderr)
        return _fail(str(e), EXIT_INPUT)
    except OSError as e:
        if isinstance(e, BrokenPipeError):
            raise
        return _fail(f"{output or 'mqtt'}: {e.strerror or e}", EXIT_INPUT)
    progress.done()
    if not args.quiet:
        print(run.summary(), file=sys.stderr)
    if not run.pipeline.stats["records"]:
        return _fail(
            f"{args.capture}: no valid {config.tracker.driver} record in the"
            f" {run.bytes_fed} bytes of the capture (is it a capture of this tracker?)",
            EXIT_INPUT,
        )
    return 0


def _naming(path: str, error: Exception) -> str:
    """The error's text, led by the file's name unless it names it already."""
    return str(error) if str(path) in str(error) else f"{path}: {error}"


def replay_config(capture: str, config_path: str | None) -> Config:
    """The configuration to replay ``capture`` with: ``config_path``, else the one an MCAP
    capture was recorded with. Raises :class:`ConfigError` (a capture that carries none names
    itself), or :class:`CaptureError` for a file that cannot be read."""
    if config_path is not None:
        return load_config(config_path)
    header = open_capture(capture, raw_rate_hz=1.0, raw_frame_bytes=1).header
    text = header.get("config")
    if not isinstance(text, str):
        raise ConfigError(capture, "", "carries no configuration: give one with -c CONFIG")
    return parse_config(text, f"{capture} (its recorded configuration)")


def recorded_settings(tracker: TrackerConfig) -> dict[str, Any]:
    """The settings a capture's bytes depend on, as a capture's header stores them (``mocapd
    record`` writes them): what a replay checks its configuration against."""
    return {
        "driver": tracker.driver,
        "model": tracker.model,
        "stations": list(tracker.stations),
        "units": tracker.device_units,
        "output": list(tracker.output),
        "record": tracker.record,
        "full_scale_in": tracker.full_scale_in,
        "rate_hz": tracker.rate_hz,
    }


def check_recorded(capture: Capture, config: Config) -> str | None:
    """What in ``config`` differs from the settings ``capture`` was recorded with (those its
    header has; a raw file has none), naming both files; None when all agree."""
    wanted = recorded_settings(config.tracker)
    differ = [
        f"tracker.{key}: {capture.header[key]!r} in the capture, {value!r} in the configuration"
        for key, value in wanted.items()
        if key in capture.header and capture.header[key] != value
    ]
    if not differ:
        return None
    return (
        f"{capture.path} was recorded with other settings than {config.source} has: "
        + "; ".join(differ)
    )


def _lsl_outlet(config: Config, realtime: bool, quiet: bool) -> LslOutlet | None:
    """The LSL outlet ``replay --realtime`` feeds, once an inlet is there: a recorder started
    for a replay gets it from its first frame. Without ``--realtime`` the stream's times would
    be meaningless, so the section is left out (and said so)."""
    if config.lsl is None:
        return None
    if not realtime:
        if not quiet:
            print("mocapd replay: lsl: fed only with --realtime; not used", file=sys.stderr)
        return None
    outlet = open_lsl(config)
    if not quiet:
        print(
            f"mocapd replay: waiting for an LSL inlet of stream {config.lsl.name!r}"
            f" (type {config.lsl.type!r})",
            file=sys.stderr,
        )
    while not outlet.wait_for_consumer(LSL_WAIT_S):
        pass
    return outlet


def _fail(message: str, status: int) -> int:
    print(f"mocapd replay: {message}", file=sys.stderr)
    return status


class ReplayRun:
    """A capture and a pipeline, stepped by whoever writes the output: one pass over the
    capture's chunks, read from the file as they are fed (memory does not grow with the
    capture's length). :attr:`t0`, :attr:`t_last`, :attr:`done` and :attr:`fraction` follow
    the pass."""

    def __init__(self, pipeline: Pipeline, capture: Capture) -> None:
        self.pipeline = pipeline
        self.capture = capture
        self.t0 = 0.0
        """Time of the capture's first chunk (0 until it is read)."""
        self.t_last = 0.0
        """Time of the last chunk read."""
        self.done = 0
        """Chunks read so far."""
        self.bytes_fed = 0
        """Bytes from the device fed to the pipeline so far."""
        self._reader: ChunkReader | None = None

    @classmethod
    def open(cls, path: str, config: Config) -> ReplayRun:
        """The header is read and checked now (:class:`CaptureError`), the chunks later."""
        pipeline = Pipeline(config, call_bytes=BATCH_BYTES)
        capture = open_capture(path, raw_rate_hz=config.tracker.rate_hz,
                               raw_frame_bytes=pipeline.frame_bytes)  # fmt: skip
        return cls(pipeline, capture)

    @property
    def fraction(self) -> float:
        """How much of the capture file is read, 0 to 1 (bytes read out of the file size)."""
        r = self._reader
        if r is None:
            return 0.0
        if r.finished or r.size <= 0:
            return 1.0 if r.finished else 0.0
        return min(1.0, r.position / r.size)

    def chunks(self) -> Iterator[tuple[float, int, bytes]]:
        """The capture's chunks ``(t, kind, data)`` in file order, read as consumed (one pass:
        a second call starts at the first chunk again, for a pipeline already fed). A damaged
        chunk raises :class:`CaptureError` after the chunks before it."""
        with self.capture.read() as reader:
            self._reader = reader
            first = True
            for chunk in reader:
                t = chunk[0]
                if first:
                    self.t0 = t
                    first = False
                self.t_last = t
                self.done += 1
                yield chunk

    def step(self, t: float, kind: int, data: bytes) -> list[Message]:
        """Feed one chunk (:func:`feed_chunk`)."""
        if kind == FROM_DEVICE:
            self.bytes_fed += len(data)
        return feed_chunk(self.pipeline, t, kind, data)

    def batches(self) -> Iterator[tuple[int, list[Message]]]:
        """Feed everything in batches of about :data:`BATCH_BYTES`; yields (chunks done,
        messages). A port-reopen marker ends a batch, as the reset it stands for. A capture
        damaged halfway raises :class:`CaptureError` after the batch of the chunks before the
        damage has been yielded (:meth:`finish` still gives the frames held back)."""
        batch: list[tuple[float, bytes]] = []
        size = 0
        try:
            for t, kind, data in self.chunks():
                if kind == FROM_DEVICE:
                    batch.append((t, data))
                    size += len(data)
                    self.bytes_fed += len(data)
                    if size < BATCH_BYTES:
                        continue
                elif not (kind == MARKER and data.startswith(b"reopen")):
                    continue
                out = self.pipeline.feed_many(batch)
                batch, size = [], 0
                if kind == MARKER:
                    out += self.pipeline.poll(t)
                    self.pipeline.device_reset()
                yield self.done, out
        except CaptureError:
            yield self.done, self.pipeline.feed_many(batch)  # the chunks before the damage
            raise
        yield self.done, self.pipeline.feed_many(batch)

    def finish(self) -> list[Message]:
        return self.pipeline.finish(self.t_last + self.pipeline.config.fill.max_delay_s)

    @property
    def truncated(self) -> bool:
        """The pass found the file ending inside a chunk (the recorder stopped mid-write)."""
        return self._reader is not None and self._reader.truncated

    def summary(self) -> str:
        """What the pass did, on one line, with the frames the compiled steady lane took (the
        others took the Python path, which costs several times as much a frame): what a slow
        replay is asked first."""
        s = self.pipeline.stats
        return (
            f"replay: {s['frames_out']} frames ({s['steady_lane_frames']} by the steady lane),"
            f" {s['records']} records, "
            f"{s['filled']} entries filled, {s['predicted']} predicted, {s['lost']} lost "
            f"(dropped {s['dropped']}, corrupt {s['corrupt']}, stale {s['stale']}, "
            f"glitch {s['glitch']}, device error {s['device_error']}), "
            f"{s['corrections_out']} corrections, {s['resyncs']} resyncs, "
            f"{s['rejected_bytes'] + s['resync_bytes']} bytes rejected"
        )


def feed_chunk(pipeline: Pipeline, t: float, kind: int, data: bytes) -> list[Message]:
    """One capture chunk into ``pipeline``: first the timers up to its time, as the live loop
    would fire them, then the device's bytes, or the reset a port reopen stands for. Set-up
    commands, their replies and other markers are not stream: nothing to feed."""
    out = pipeline.poll(t)
    if kind == FROM_DEVICE:
        out += pipeline.feed(data, t)
    elif kind == MARKER and data.startswith(b"reopen"):
        pipeline.device_reset()
    return out


class Progress:
    """``replay: 42% ...`` on one line of stderr, rewritten at most every half second; the
    share is of the capture file's bytes read."""

    def __init__(self, stream: TextIO, enabled: bool) -> None:
        self.stream = stream
        self.enabled = enabled
        self.start = time.monotonic()
        self.last = self.start
        self.shown = False

    def update(self, fraction: float, t_capture: float) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self.last < PROGRESS_INTERVAL_S:
            return
        self.last = now
        speed = t_capture / max(now - self.start, 1e-9)
        self.stream.write(
            f"\rreplay: {100 * fraction:5.1f}%  capture {t_capture:8.1f} s  {speed:6.1f}x real time"
        )
        self.stream.flush()
        self.shown = True

    def done(self) -> None:
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()


class _Step(NamedTuple):
    """One step of a replay: wait ``wait`` seconds, publish ``messages``, then report progress
    at capture time ``t_rel`` (None: the end of input, which has none to report)."""

    wait: float
    messages: list[Message]
    t_rel: float | None


def _steps(run: ReplayRun, realtime: bool) -> Iterator[_Step]:
    """What a replay publishes, in order, for either output: chunk by chunk at capture pace
    with ``realtime``, else in batches. A capture damaged halfway gives the steps before the
    damage and the end of input, then raises its :class:`CaptureError`."""
    start = time.monotonic()
    damage: CaptureError | None = None
    try:
        if realtime:
            for t, kind, data in run.chunks():
                t_rel = t - run.t0
                wait = max(0.0, t_rel - (time.monotonic() - start))
                yield _Step(wait, run.step(t, kind, data), t_rel)
        else:
            for _, msgs in run.batches():
                yield _Step(0.0, msgs, run.t_last - run.t0)
    except CaptureError as e:  # damaged halfway: the frames before it go out, then the error
        damage = e
    yield _Step(0.0, run.finish(), None)
    if damage is not None:
        raise damage


def _to_jsonl(
    run: ReplayRun,
    target: str | None,
    realtime: bool,
    progress: Progress,
    lsl: LslOutlet | None = None,
) -> None:
    """To a JSONL file (``target``), to the LSL outlet, or both."""
    out = JsonlWriter(target) if target is not None else None
    try:
        for step in _steps(run, realtime):
            if step.wait:
                if out is not None:
                    out.flush()
                time.sleep(step.wait)
            payloads = [m.payload for m in step.messages]
            if out is not None:
                out.write(payloads)
            if lsl is not None:  # replayed now: the arrival time is now
                lsl.push(payloads, time.monotonic())
            if step.t_rel is not None:
                progress.update(run.fraction, step.t_rel)
    finally:
        if out is not None:
            out.close()
        if lsl is not None:
            lsl.close()


async def _to_mqtt(
    run: ReplayRun,
    config: Config,
    realtime: bool,
    progress: Progress,
    lsl: LslOutlet | None = None,
) -> int:
    """Publish through the daemon's MQTT sink, never faster than the broker takes it."""
    from mocapd.live.mqtt_sink import MqttOptions, MqttSink

    assert config.mqtt is not None
    try:
        options = MqttOptions.from_config(config.mqtt)
    except (OSError, KeyError, ValueError) as e:
        return _fail(f"{config.source}: mqtt: {e}", 2)
    sink = MqttSink(options, config.tracker.name)
    task = asyncio.create_task(sink.run())
    deadline = time.monotonic() + MQTT_CONNECT_TIMEOUT_S
    while not sink.connected:
        # A replay is a batch job: a broker that refuses the first connection is an error.
        if time.monotonic() > deadline or task.done() or sink.last_error is not None:
            sink.stop()
            await asyncio.wait_for(task, timeout=5.0)
            return _fail(
                f"cannot reach the MQTT broker {options.host}:{options.port}"
                f" ({sink.last_error or 'no answer'})",
                1,
            )
        await asyncio.sleep(0.05)
    high_water = max(1, options.queue_size // 2)
    try:
        for step in _steps(run, realtime):
            if step.wait:
                await asyncio.sleep(step.wait)
            for m in step.messages:
                while sink.queued >= high_water:  # a replay must not outrun the broker and drop
                    await asyncio.sleep(0.001)
                sink.publish_frame(m.payload)
            if lsl is not None:
                lsl.push([m.payload for m in step.messages], time.monotonic())
            await asyncio.sleep(0)
            if step.t_rel is not None:
                progress.update(run.fraction, step.t_rel)
    finally:  # a damaged capture's error comes out of _steps after its frames went
        sink.stop()
        await task
        if lsl is not None:
            lsl.close()
    return 0
