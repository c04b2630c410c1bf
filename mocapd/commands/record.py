"""``mocapd record -c CONFIG -o CAPTURE [--duration S]``: raw bytes from a live port, with times.

The device is set up exactly as ``run`` sets it up (same driver steps, same reply checks), then
every chunk read from the port goes into the drivers' capture format with its host receive
time, so that ``mocapd replay`` reproduces bursts and stalls, not only the bytes. A reopen
after a lost line is written as a marker. The pipeline does not run: what is recorded is what
the device sent.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import sys
import time
from typing import Any

from mocapd import __version__
from mocapd.commands.run import EXIT_CONFIG, EXIT_DEVICE, setup_logging
from mocapd.config import Config, ConfigError, load_config
from mocapd.drivers.capture import CaptureWriter
from mocapd.live import eventloop
from mocapd.live.sdnotify import Notifier
from mocapd.live.serial_input import DeviceState, SerialError, SerialInput
from mocapd.live.service import ServiceSettings, stop_event

HELP = "record the raw byte stream of a live tracker (set up as `run` does) into a capture file"

log = logging.getLogger("mocapd.record")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-c", "--config", required=True, metavar="CONFIG", help="YAML file")
    parser.add_argument(
        "-o", "--output", required=True, metavar="CAPTURE", help="capture file (.gz: gzipped)"
    )
    parser.add_argument(
        "--duration", type=float, metavar="S", help="stop after S seconds (default: until ^C)"
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")


def capture_header(config: Config, settings: ServiceSettings) -> dict[str, Any]:
    """What a replay needs to decode the capture without the original configuration."""
    t = config.tracker
    return {
        "driver": t.driver,
        "model": t.model,
        "stations": list(t.stations),
        "units": t.device_units,
        "output": list(t.output),
        "record": t.record,
        "full_scale_in": t.full_scale_in,
        "rate_hz": t.rate_hz,
        "port": settings.port.path,
        "baud": settings.port.baud,
        "t0_wall": time.time(),
        "t0_monotonic": time.monotonic(),
        "recorder": f"mocapd {__version__} record",
    }


def main(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    try:
        config = load_config(args.config)
        settings = ServiceSettings.from_config(config, args.duration)
    except ConfigError as exc:
        print(f"mocapd record: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    try:
        writer = CaptureWriter(args.output, capture_header(config, settings))
    except OSError as exc:
        print(f"mocapd record: {args.output}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_CONFIG
    with writer:
        return eventloop.run(_record(settings, writer))


async def _record(settings: ServiceSettings, writer: CaptureWriter) -> int:
    chunks = 0
    nbytes = 0

    def chunk(data: bytes, t: float) -> None:
        nonlocal chunks, nbytes
        writer.write(t, data)
        chunks += 1
        nbytes += len(data)

    def state(s: DeviceState, detail: str) -> None:
        if s == "reconnecting":
            writer.mark(time.monotonic(), f"lost: {detail}")
        elif s == "streaming" and chunks:
            writer.mark(time.monotonic(), "reopen")

    source = SerialInput(
        settings.port,
        settings.setup,
        settings.stop,
        on_chunk=chunk,
        on_state=state,
        on_reset=writer.flush,
        silence_timeout_s=settings.silence_timeout_s,
        backoff_s=settings.reopen_backoff_s,
        notifier=Notifier(),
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
    await source.stop()
    await runner
    log.info("recorded %d bytes in %d chunks", nbytes, chunks)
    return 0
