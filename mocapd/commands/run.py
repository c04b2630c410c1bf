"""``mocapd run -c CONFIG``: the daemon.

Reads the tracker named in the configuration and publishes the repaired frames to the sinks it
names: MQTT (``mqtt:``), a JSONL file (``jsonl:``), or, with neither, JSONL on standard output,
so that a first try needs no broker. ``--jsonl`` adds (or replaces) the JSONL target.

Start-up order: the configuration and everything it names (``check-config``'s checks), then
the locks of the serial port and of the broker identity (host, port, client id), and only then
the broker and the device, so a second instance of a running configuration stops before the
running one can notice it.

Exit status: 0 after a clean stop (SIGTERM/SIGINT), 1 when the device cannot be opened or does
not answer its set-up, or another mocapd holds the port or the client id, 2 for a configuration
error (the message names file, key and problem), 70 for an internal error.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import socket
import ssl
import sys

from mocapd.commands.check_config import describe, preflight
from mocapd.config import Config, ConfigError, load_config
from mocapd.live import eventloop
from mocapd.live.instancelock import InUseError, hold
from mocapd.live.lsl import LslSink, LslUnavailableError, open_lsl
from mocapd.live.mqtt_sink import MqttOptions, MqttSink
from mocapd.live.sdnotify import Notifier
from mocapd.live.service import Service, ServiceSettings
from mocapd.live.sinks import Sink, open_jsonl
from mocapd.pipeline.chain import Pipeline

HELP = "run the daemon: read the tracker, fill gaps, publish to MQTT / JSONL"

EXIT_DEVICE = 1
EXIT_CONFIG = 2


def take_locks(config: Config) -> list[socket.socket]:
    """The port's lock and, with MQTT, the broker identity's (:class:`InUseError`: one is held)."""
    t, m = config.tracker, config.mqtt
    assert t.port is not None  # ServiceSettings.from_config checked it
    locks = [hold("port:" + os.path.realpath(t.port), f"port {t.port}")]
    if m is not None:
        try:
            locks.append(hold(f"mqtt:{m.host}:{m.port}:{m.client_id}",
                              f"client id {m.client_id} on broker {m.host}:{m.port}"))  # fmt: skip
        except InUseError:
            locks[0].close()
            raise
    return locks


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-c", "--config", required=True, metavar="CONFIG", help="YAML file")
    parser.add_argument(
        "--jsonl",
        metavar="PATH",
        help="also write frames as JSON lines to PATH ('-': standard output)",
    )
    parser.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="stop after S seconds (default: run until stopped)",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")


def setup_logging(verbose: bool) -> None:
    """Log lines to stderr; the journal adds its own time stamps, a terminal gets them here."""
    fmt = "%(levelname)s %(name)s: %(message)s"
    if sys.stderr.isatty():
        fmt = "%(asctime)s " + fmt
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, format=fmt)


def build_sinks(config: Config, jsonl: str | None) -> list[Sink]:
    """The configured sinks; raises :class:`ConfigError` when the MQTT secrets cannot be read."""
    sinks: list[Sink] = []
    if config.mqtt is not None:
        try:
            options = MqttOptions.from_config(config.mqtt)
        except (OSError, KeyError, ssl.SSLError) as exc:
            detail = exc.args[0] if isinstance(exc, KeyError) else str(exc)
            raise ConfigError(
                config.source, "mqtt", f"cannot use the broker settings: {detail}"
            ) from None
        sinks.append(MqttSink(options, config.tracker.name))
    if config.lsl is not None:  # an outlet is an output: no JSONL on stdout by default then
        try:
            sinks.append(LslSink(open_lsl(config)))
        except LslUnavailableError as exc:
            raise ConfigError(config.source, "lsl", str(exc)) from None
    target = jsonl or (config.jsonl.path if config.jsonl else None)
    if target is None and not sinks:
        target = "-"
    if target is not None:
        sinks.append(open_jsonl(target))
    return sinks


def main(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    log = logging.getLogger("mocapd.run")
    try:
        config = load_config(args.config)
        settings = ServiceSettings.from_config(config, args.duration)
        preflight(config, args.jsonl)
    except ConfigError as exc:
        print(f"mocapd run: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    try:
        locks = take_locks(config)
    except InUseError as exc:
        print(f"mocapd run: {config.source}: {exc}", file=sys.stderr)
        return EXIT_DEVICE
    with contextlib.ExitStack() as held:
        for lock in locks:
            held.callback(lock.close)
        try:
            sinks = build_sinks(config, args.jsonl)
        except ConfigError as exc:
            print(f"mocapd run: {exc}", file=sys.stderr)
            return EXIT_CONFIG
        except OSError as exc:
            print(f"mocapd run: {args.jsonl}: {exc.strerror or exc}", file=sys.stderr)
            return EXIT_CONFIG
        for line in describe(config).splitlines():
            log.info("%s", line)

        async def run() -> int:
            service = Service(settings, Pipeline(config), sinks, Notifier())
            return await service.run()

        return eventloop.run(run())
