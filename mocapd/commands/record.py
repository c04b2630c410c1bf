"""``mocapd record -c CONFIG -o CAPTURE.mcap [--frames] [--duration S]``: a port's bytes, timed.

The device is set up exactly as ``run`` sets it up (same driver steps, same reply checks), and
everything on the line goes into an MCAP capture (:mod:`mocapd.drivers.mcap_capture`): each
read with its host receive time, the set-up commands and their replies, the moments a set-up
began and ended, a lost line, a reopen. So ``mocapd replay`` reproduces bursts and stalls, not
only the bytes, and the capture carries the configuration it was recorded with. The pipeline
runs only with ``--frames``, which adds its published frames as a channel Foxglove can plot;
what is recorded is always what the device sent.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import sys
import time
from pathlib import Path
from typing import Any, Literal

from mocapd import __version__
from mocapd.commands.replay import feed_chunk, recorded_settings
from mocapd.commands.run import EXIT_CONFIG, EXIT_DEVICE, setup_logging
from mocapd.config import Config, ConfigError, load_config
from mocapd.drivers.chunks import FROM_DEVICE, MARKER
from mocapd.drivers.mcap_capture import McapCaptureWriter
from mocapd.live import eventloop
from mocapd.live.sdnotify import Notifier
from mocapd.live.serial_input import DeviceState, SerialError, SerialInput
from mocapd.live.service import ServiceSettings, stop_event
from mocapd.pipeline.chain import Pipeline

HELP = "record a live tracker's bytes (set up as `run` does) into an MCAP capture, with its set-up"

log = logging.getLogger("mocapd.record")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-c", "--config", required=True, metavar="CONFIG", help="YAML file")
    parser.add_argument(
        "-o", "--output", required=True, metavar="CAPTURE", help="MCAP file to write (.mcap)"
    )
    parser.add_argument(
        "--frames",
        action="store_true",
        help="also run the pipeline and add its frames as a /frames channel (Foxglove plots it)",
    )
    parser.add_argument(
        "--duration", type=float, metavar="S", help="stop after S seconds (default: until ^C)"
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")


def capture_header(config: Config, settings: ServiceSettings) -> dict[str, Any]:
    """What a replay needs to decode the capture without the original configuration."""
    return {
        **recorded_settings(config.tracker),
        "port": settings.port.path,
        "baud": settings.port.baud,
        "recorder": f"mocapd {__version__} record",
    }


def main(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    try:
        config = load_config(args.config)
        settings = ServiceSettings.from_config(config, args.duration)
        config_text = Path(args.config).read_text(encoding="utf-8")
    except ConfigError as exc:
        print(f"mocapd record: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    if args.output.endswith(".gz"):
        print(
            f"mocapd record: {args.output}: MCAP compresses its own chunks; name it .mcap",
            file=sys.stderr,
        )
        return EXIT_CONFIG
    try:
        writer = McapCaptureWriter(
            args.output,
            capture_header(config, settings),
            config_text=config_text,
            t0_monotonic=time.monotonic(),
            t0_wall_ns=time.time_ns(),
            frames=args.frames,
        )
    except OSError as exc:
        print(f"mocapd record: {args.output}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_CONFIG
    pipeline = Pipeline(config) if args.frames else None
    with writer:
        return eventloop.run(_record(settings, writer, pipeline))


class _Recorder:
    """What the port's callbacks write: every read once, the set-up's I/O and its end.

    The serial input hands the stream's first bytes (those that came with the last set-up
    reply) to ``on_chunk`` after the set-up; they are already in the capture as set-up reads,
    so the set-up's end names how many of them are stream (``head_bytes``) instead of writing
    them twice."""

    def __init__(self, writer: McapCaptureWriter, pipeline: Pipeline | None) -> None:
        self.writer = writer
        self.pipeline = pipeline
        self.chunks = 0
        self.nbytes = 0
        self.in_setup = True
        self.streamed = False
        self.head: tuple[float, bytes] | None = None

    def chunk(self, data: bytes, t: float) -> None:
        if self.in_setup:
            self.head = (t, data)
            return
        self.writer.received(t, data)
        self.chunks += 1
        self.nbytes += len(data)
        self._frames(t, FROM_DEVICE, data)

    def setup_io(self, direction: Literal["sent", "received"], data: bytes, t: float) -> None:
        if direction == "sent":
            self.writer.sent(t, data)
        else:
            self.writer.received(t, data)

    def state(self, s: DeviceState, detail: str) -> None:
        now = time.monotonic()
        if s == "starting":
            self.writer.event(now, "setup")
            self.in_setup = True
        elif s == "reconnecting":
            self.writer.event(now, "lost", detail)
            self.writer.event(now, "setup")
            self.in_setup = True
        elif s == "streaming":
            t, head = self.head if self.head is not None else (now, b"")
            reopen = self.streamed
            self.writer.event(t, "reopen" if reopen else "streaming", head_bytes=len(head))
            self.in_setup, self.streamed, self.head = False, True, None
            if reopen:
                self._frames(t, MARKER, b"reopen")
            if head:
                self.chunks += 1
                self.nbytes += len(head)
                self._frames(t, FROM_DEVICE, head)

    def stopping(self) -> None:
        """The stop commands' replies that follow are not stream."""
        self.writer.event(time.monotonic(), "setup", "stop")
        self.in_setup = True

    def _frames(self, t: float, kind: int, data: bytes) -> None:
        if self.pipeline is not None:
            for m in feed_chunk(self.pipeline, t, kind, data):
                self.writer.frame(t, m.payload)

    def finish(self) -> None:
        if self.pipeline is not None:
            t = time.monotonic()
            for m in self.pipeline.finish(t):
                self.writer.frame(t, m.payload)


async def _record(
    settings: ServiceSettings, writer: McapCaptureWriter, pipeline: Pipeline | None
) -> int:
    rec = _Recorder(writer, pipeline)
    source = SerialInput(
        settings.port,
        settings.setup,
        settings.stop,
        on_chunk=rec.chunk,
        on_state=rec.state,
        on_reset=writer.flush,
        silence_timeout_s=settings.silence_timeout_s,
        backoff_s=settings.reopen_backoff_s,
        notifier=Notifier(),
        on_setup_io=rec.setup_io,
    )
    stop = stop_event()
    try:
        await source.start()
    except SerialError as exc:
        log.error("%s", exc)
        return EXIT_DEVICE
    log.info("recording %s to the capture file", settings.port.path)
    runner = asyncio.create_task(source.run())
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(stop.wait(), timeout=settings.duration_s)
    rec.stopping()
    await source.stop()
    await runner
    rec.finish()
    log.info("recorded %d bytes in %d chunks", rec.nbytes, rec.chunks)
    return 0
