"""``mocapd check-config -c CONFIG``: validate a configuration without touching any device.

Beyond the schema it checks what ``run`` would find before it opens the device: the files the
broker settings name (password, CA, client certificate and key, and that they load), the
environment variable of ``mqtt.password_env``, and the folder of ``jsonl.path``. So "ok" here
means ``run`` fails only for the device or the broker themselves.
"""

from __future__ import annotations

import argparse
import os
import ssl
import sys
from pathlib import Path

from mocapd.config import Config, ConfigError, load_config

HELP = "validate a configuration file and print what it sets up"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-c", "--config", required=True, metavar="CONFIG", help="YAML file")


def preflight(config: Config, jsonl: str | None = None) -> None:
    """Raise :class:`ConfigError` for what the configuration names but the machine lacks;
    ``jsonl``: a JSONL target given on the command line instead of ``jsonl.path``."""
    m, src = config.mqtt, config.source
    if m is not None:
        files = {"password_file": m.password_file}
        if m.tls is not None:
            files |= {f"tls.{k}": getattr(m.tls, k) for k in ("ca_file", "cert_file", "key_file")}
        for key, name in files.items():
            if name is not None and not (os.path.isfile(name) and os.access(name, os.R_OK)):
                what = "does not exist" if not os.path.exists(name) else "is not a readable file"
                raise ConfigError(src, f"mqtt.{key}", f"{name} {what}")
        if m.password_env is not None and m.password_env not in os.environ:
            raise ConfigError(src, "mqtt.password_env", f"environment variable {m.password_env}"
                              " is not set")  # fmt: skip
        from mocapd.live.mqtt_sink import MqttOptions

        try:
            MqttOptions.from_config(m)  # reads the secret, loads the certificates
        except (OSError, KeyError, ssl.SSLError) as exc:
            detail = exc.args[0] if isinstance(exc, KeyError) else str(exc)
            raise ConfigError(src, "mqtt", f"cannot use the broker settings: {detail}") from None
    target = jsonl or (config.jsonl.path if config.jsonl else None)
    if target not in (None, "-"):
        key = "jsonl.path" if jsonl is None else "--jsonl"
        path = Path(target)
        folder = path.parent
        if not folder.is_dir():
            raise ConfigError(src, key, f"folder {folder} does not exist")
        if path.exists() and not (path.is_file() and os.access(path, os.W_OK)):
            raise ConfigError(src, key, f"{path} is not a writable file")
        if not path.exists() and not os.access(folder, os.W_OK | os.X_OK):
            raise ConfigError(src, key, f"folder {folder} is not writable")


def describe(config: Config) -> str:
    """A few human lines on what ``config`` sets up, for ``check-config`` and the start-up log."""
    t, f = config.tracker, config.fill
    parents = ", ".join(f"{c}->{p}" for c, p in sorted(config.skeleton.items()))
    lines = [
        f"tracker {t.name}: driver {t.driver}" + (f" ({t.model})" if t.model else "")
        + f", port {t.port or '(none)'}, {t.rate_hz:g} Hz, stations "
        + ",".join(map(str, t.stations)) + f", units {t.units}",
        f"skeleton: {parents or '(no parents)'}",
        f"fill: {f.mode}, max gap {f.max_gap_frames} frames, look-ahead {f.lookahead_frames},"
        f" max delay {f.max_delay_s * 1000:.0f} ms, stale {'on' if f.stale else 'off'},"
        " gate " + (f"{f.gate_speed_m_s:g} m/s, {f.gate_turn_deg_s:g} deg/s"
                    if f.gate_speed_m_s or f.gate_turn_deg_s else "off"),
    ]  # fmt: skip
    if (m := config.mqtt) is not None:
        lines.append(
            f"mqtt: {m.host}:{m.port} topic {m.base_topic}/{t.name}/frames qos {m.qos}"
            + (" tls" if m.tls else "")
        )
    if config.jsonl is not None:
        lines.append(f"jsonl: {config.jsonl.path}")
    if (s := config.lsl) is not None:
        lines.append(f"lsl: stream {s.name!r} type {s.type!r} source id {s.source_id!r}")
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
        preflight(config)
    except ConfigError as e:
        print(f"mocapd check-config: {e}", file=sys.stderr)
        return 2
    print(f"{config.source}: ok")
    print(describe(config))
    return 0
