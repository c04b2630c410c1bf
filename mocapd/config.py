"""The daemon's YAML configuration: read once, validated at start, every default named here.

Every error names the file, the key as a dotted path (``tracker.rate_hz``) and the problem, and
unknown keys are errors, so a typo (``max_gap_frame``) stops the daemon instead of silently
leaving a default in force. Each default below carries the reason it was chosen; nothing else in
the daemon invents a setting.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

import yaml

from mocapd.drivers.base import DeviceSettings

PublishedUnit = Literal["cm", "in", "mm", "m"]
FillMode = Literal["hold", "predict"]

CM_PER_UNIT: dict[str, float] = {"cm": 1.0, "in": 2.54, "mm": 0.1, "m": 100.0}
"""Length of one published unit in centimetres (the inch is exactly 2.54 cm)."""

# --- named defaults, each with its reason -----------------------------------------------------

DEFAULT_STATIONS: tuple[int, ...] = (1,)
"""One sensor on station 1: the smallest set-up every tracker supports."""
DEFAULT_UNITS: PublishedUnit = "cm"
"""Centimetres: the unit the Polhemus devices report natively besides inches, and metric."""
DEFAULT_SILENCE_TIMEOUT_S = 1.0
"""A tracker streams at 10 Hz or more, so one second without a record is ten missed frames at
the slowest rate: long enough not to fire on a scheduling hiccup, short enough that an unplugged
cable is noticed before a user does."""
DEFAULT_SETUP_TIMEOUT_S = 2.0
"""The devices answer a set-up command within milliseconds; the slowest step in the protocols
(Flock auto-configuration) needs up to 1.5 s of settling, so 2 s is never too short."""
DEFAULT_REOPEN_BACKOFF_S = (0.5, 30.0)
"""Reopen the port quickly after a glitch, but back off to 30 s so that a tracker left unplugged
does not flood the journal."""
DEFAULT_JITTER_S = 0.005
"""Delivery jitter the timing model tolerates before it calls a frame dropped (devices without
frame counter or timestamp only): one full-speed USB packet of a USB-serial adapter at 115200
baud plus scheduling noise. Frames that arrive in a burst are not counted against it."""
DEFAULT_MAX_GAP_FRAMES = 30
"""Longest gap filled: the interpolator's accuracy was measured on gaps up to 40 frames; 30 frames
is 125 ms at 240 Hz, a distortion spike or a short occlusion, not a lost sensor."""
DEFAULT_MAX_DELAY_SLACK_S = 0.05
"""Added to the time a fillable gap takes at the nominal rate to give the default hold bound:
room for delivery jitter without letting a stalled stream hold frames for long."""
DEFAULT_STALE = False
# --- implausible jumps: the gate's bounds (see docs/decisions/022-jump-gate.md) -----------
DEFAULT_GATE_SPEED_M_S = 40.0
"""Fastest a sensor may move between two frames: twice the fastest step in the real
recordings (18.5 m/s in a FASTRAK recording, a tennis serve's hand 13 m/s)."""
DEFAULT_GATE_TURN_DEG_S = 20000.0
"""Fastest a sensor may turn between two frames: twice the 9,000 deg/s of the tennis serve
(179 degrees in one frame at 50 Hz), so it bounds a turn only from 111 Hz up (83 degrees a
frame at 240 Hz)."""
"""Bit-identical repeats are the device re-sending old values (about 15 % of the FASTRAK wrist
recordings); a magnetic sensor's noise never repeats a float32 triple exactly."""
DEFAULT_MQTT_HOST = "127.0.0.1"
"""A broker on the lab PC itself is the common set-up; anything else must be named."""
DEFAULT_MQTT_PORT = 1883
"""The IANA port for MQTT without TLS."""
DEFAULT_MQTT_TLS_PORT = 8883
"""The IANA port for MQTT over TLS, used when a ``tls`` section is given and no port."""
DEFAULT_BASE_TOPIC = "mocap"
"""Short and descriptive; topics are ``<base>/<tracker name>/frames``."""
DEFAULT_QOS: Literal[0, 1, 2] = 0
"""Telemetry at 240 Hz: a late frame is worth nothing, so no broker round trip per message (the
convention of zigbee2mqtt, rtl_433 and ESPHome)."""
DEFAULT_KEEPALIVE_S = 30
"""A dead broker connection is noticed within 1.5 keep-alives: 45 s at most."""
DEFAULT_QUEUE_SIZE = 2400
"""Ten seconds of frames at 240 Hz (a few MB) kept while the broker is away; older ones are dropped
and counted, so memory stays bounded."""
DEFAULT_STATS_INTERVAL_S = 5.0
"""Often enough for a live view of drops and fills, rare enough to be free."""
DEFAULT_RECONNECT_BACKOFF_S = (0.5, 30.0)
"""Reconnect to the broker at once after a blip, at most every 30 s during a long outage."""

_UNITS = ("cm", "in", "mm", "m")
_MODES = ("hold", "predict")
_INTERP_KEYS = (
    "a",
    "gamma",
    "weights",
    "curve",
    "twist_curve",
    "twist_reference",
    "anchor_frame",
    "context_frames",
    "velocity_degree",
    "aim_frames",
    "follow_frames",
    "quadratic_frames",
    "acceleration_weight",
    "noise_shrink",
    "joint_frames",
    "noise_gate",
    "smooth_frames",
)


class ConfigError(ValueError):
    """A configuration problem, formatted ``<file>: <key>: <problem>``."""

    def __init__(self, file: str, key: str, problem: str) -> None:
        self.file = file
        self.key = key
        self.problem = problem
        super().__init__(f"{file}: {key}: {problem}" if key else f"{file}: {problem}")


@dataclass(frozen=True)
class TrackerConfig:
    """The device: which driver, where, how fast, and what it sends."""

    driver: str
    name: str
    model: str | None = None
    port: str | None = None
    """Serial device path; only ``run`` and ``record`` need it (``replay`` never opens it)."""
    baud: int | None = None
    """``None``: the driver's default baud rate."""
    rate_hz: float = 0.0
    """Nominal frame rate; filled from the driver's default when the file has none."""
    units: PublishedUnit = DEFAULT_UNITS
    output: tuple[int, ...] = DeviceSettings().output
    stations: tuple[int, ...] = DEFAULT_STATIONS
    record: Literal["pos_ang", "pos_quat"] = "pos_ang"
    full_scale_in: Literal[36, 72, 144] = 36
    silence_timeout_s: float = DEFAULT_SILENCE_TIMEOUT_S
    setup_timeout_s: float = DEFAULT_SETUP_TIMEOUT_S
    reopen_backoff_s: tuple[float, float] = DEFAULT_REOPEN_BACKOFF_S
    jitter_s: float = DEFAULT_JITTER_S

    @property
    def device_units(self) -> Literal["cm", "in"]:
        """What the Polhemus device is set to: inches when publishing inches, else centimetres."""
        return "in" if self.units == "in" else "cm"

    def device_settings(self) -> DeviceSettings:
        """The driver's view of this section."""
        return DeviceSettings(
            stations=self.stations,
            units=self.device_units,
            output=self.output,
            record=self.record,
            full_scale_in=self.full_scale_in,
            model=self.model,
        )


@dataclass(frozen=True)
class GlitchConfig:
    """Thresholds above which a jump is implausible (a distortion spike, a hemisphere flip)."""

    max_speed_m_s: float = math.inf
    max_angular_speed_deg_s: float = math.inf


@dataclass(frozen=True)
class FillConfig:
    """How gaps are filled and how long frames may wait for a fill."""

    mode: FillMode = "hold"
    max_gap_frames: int = DEFAULT_MAX_GAP_FRAMES
    lookahead_frames: int = 1
    """Measured frames needed after a gap before it is filled (at least the cubic's one)."""
    max_delay_s: float = 0.0
    """Hold bound: no frame waits longer than this for a fill (computed when not given)."""
    interp: Mapping[str, object] = field(default_factory=dict)
    """The keys passed to :meth:`mocapd.interp.FillSettings.from_mapping`."""
    stale: bool = DEFAULT_STALE
    glitch: GlitchConfig | None = None
    """``None``: glitch detection off (the default: a real fast movement must never be erased)."""
    # --- implausible jumps (the gate, on by default; 0 turns a bound off) ---------------
    gate_speed_m_s: float = 0.0
    gate_turn_deg_s: float = 0.0


@dataclass(frozen=True)
class TlsConfig:
    ca_file: str | None = None
    cert_file: str | None = None
    key_file: str | None = None
    insecure: bool = False
    """Skip the broker certificate's host-name check (test brokers with self-signed certs only)."""


@dataclass(frozen=True)
class MqttConfig:
    host: str = DEFAULT_MQTT_HOST
    port: int = DEFAULT_MQTT_PORT
    base_topic: str = DEFAULT_BASE_TOPIC
    qos: Literal[0, 1, 2] = DEFAULT_QOS
    client_id: str = ""
    """Stable per tracker (``mocapd-<name>``) unless given, so the broker recognises a restart."""
    keepalive: int = DEFAULT_KEEPALIVE_S
    username: str | None = None
    password_file: str | None = None
    password_env: str | None = None
    tls: TlsConfig | None = None
    queue_size: int = DEFAULT_QUEUE_SIZE
    stats_interval_s: float = DEFAULT_STATS_INTERVAL_S
    reconnect_backoff_s: tuple[float, float] = DEFAULT_RECONNECT_BACKOFF_S

    def password(self) -> str | None:
        """Read the password from its file or environment variable (never stored in YAML).

        Read at connect time rather than at load, so a rotated secret file is picked up on the
        next reconnect. Raises :class:`OSError` / :class:`KeyError` naming what is missing.
        """
        if self.password_file is not None:
            return Path(self.password_file).read_text(encoding="utf-8").rstrip("\r\n")
        if self.password_env is not None:
            try:
                return os.environ[self.password_env]
            except KeyError:
                raise KeyError(
                    f"environment variable {self.password_env} (mqtt.password_env) is not set"
                ) from None
        return None


@dataclass(frozen=True)
class JsonlConfig:
    path: str
    """File to append frames to, one JSON object per line; ``-`` for standard output."""


@dataclass(frozen=True)
class Config:
    """The whole configuration, validated."""

    source: str
    """The file it was read from (for messages)."""
    tracker: TrackerConfig
    skeleton: Mapping[int, int]
    fill: FillConfig
    mqtt: MqttConfig | None = None
    jsonl: JsonlConfig | None = None

    def summary(self) -> str:
        """A few human lines for ``check-config`` and the start-up log."""
        t, f = self.tracker, self.fill
        lines = [
            f"tracker {t.name}: driver {t.driver}"
            + (f" ({t.model})" if t.model else "")
            + f", port {t.port or '(none)'}, {t.rate_hz:g} Hz, stations "
            + ",".join(map(str, t.stations))
            + f", units {t.units}",
            "skeleton: "
            + (", ".join(f"{c}->{p}" for c, p in sorted(self.skeleton.items())) or "(no parents)"),
            f"fill: {f.mode}, max gap {f.max_gap_frames} frames, look-ahead {f.lookahead_frames},"
            f" max delay {f.max_delay_s * 1000:.0f} ms, stale {'on' if f.stale else 'off'},"
            f" glitch {'on' if f.glitch else 'off'}",
        ]
        if self.mqtt is not None:
            m = self.mqtt
            lines.append(
                f"mqtt: {m.host}:{m.port} topic {m.base_topic}/{t.name}/frames qos {m.qos}"
                + (" tls" if m.tls else "")
            )
        if self.jsonl is not None:
            lines.append(f"jsonl: {self.jsonl.path}")
        return "\n".join(lines)


# --- reading ------------------------------------------------------------------------------------

T = TypeVar("T")


class _Reader:
    """Typed access to one mapping of the YAML tree, remembering the dotted path for messages."""

    def __init__(self, file: str, path: str, data: object) -> None:
        self.file = file
        self.path = path
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise ConfigError(file, path, f"must be a mapping, not {_kind(data)}")
        self.data: Mapping[object, object] = data
        self.used: set[object] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str, problem: str) -> ConfigError:
        return ConfigError(self.file, self.key(name), problem)

    def has(self, name: str) -> bool:
        return name in self.data

    def get(self, name: str, conv: Callable[[str, object], T], default: T) -> T:
        self.used.add(name)
        if name not in self.data or self.data[name] is None:
            return default
        return conv(self.key(name), self.data[name])

    def need(self, name: str, conv: Callable[[str, object], T]) -> T:
        self.used.add(name)
        if name not in self.data or self.data[name] is None:
            raise self.error(name, "is required")
        return conv(self.key(name), self.data[name])

    def sub(self, name: str) -> _Reader:
        self.used.add(name)
        return _Reader(self.file, self.key(name), self.data.get(name))

    def finish(self) -> None:
        """Reject keys nobody read: they are typos or settings this version does not have."""
        for k in self.data:
            if k not in self.used:
                raise ConfigError(self.file, self.key(str(k)), "unknown key")


def _kind(v: object) -> str:
    if v is None:
        return "empty"
    return {dict: "a mapping", list: "a list", str: "a string", bool: "a boolean"}.get(
        type(v), type(v).__name__
    )


def load_config(path: str | os.PathLike[str]) -> Config:
    """Read and validate ``path``; raise :class:`ConfigError` on the first problem found."""
    file = os.fspath(path)
    try:
        text = Path(file).read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(file, "", f"cannot read: {e.strerror or e}") from None
    return parse_config(text, file)


def parse_config(text: str, file: str = "<config>") -> Config:
    """Validate YAML ``text`` (``file`` names it in messages)."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e)
        raise ConfigError(file, "", f"{where}not valid YAML: {problem}") from None
    root = _Reader(file, "", data)
    tracker = _tracker(root.sub("tracker"))
    skeleton = _skeleton(root, tracker.stations)
    fill = _fill(root.sub("fill"), tracker.rate_hz)
    mqtt = _mqtt(root.sub("mqtt"), tracker.name) if root.has("mqtt") else None
    jsonl = _jsonl(root.sub("jsonl")) if root.has("jsonl") else None
    root.used.update({"mqtt", "jsonl"})
    root.finish()
    return Config(
        source=file, tracker=tracker, skeleton=skeleton, fill=fill, mqtt=mqtt, jsonl=jsonl
    )


# --- converters: (dotted key, value) -> typed value, raising ConfigError ----------------------


class _Conv:
    """Scalar converters bound to a file name, so messages can name it."""

    def __init__(self, file: str) -> None:
        self.file = file

    def err(self, key: str, problem: str) -> ConfigError:
        return ConfigError(self.file, key, problem)

    def string(self, key: str, v: object) -> str:
        if not isinstance(v, str) or not v.strip():
            raise self.err(key, f"must be a non-empty string, not {_kind(v)}")
        return v

    def boolean(self, key: str, v: object) -> bool:
        if not isinstance(v, bool):
            raise self.err(key, f"must be true or false, not {v!r}")
        return v

    def integer(self, key: str, v: object, lo: int | None = None, hi: int | None = None) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.err(key, f"must be an integer, not {v!r}")
        if lo is not None and v < lo:
            raise self.err(key, f"must be at least {lo}, not {v}")
        if hi is not None and v > hi:
            raise self.err(key, f"must be at most {hi}, not {v}")
        return v

    def positive(self, key: str, v: object) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise self.err(key, f"must be a number, not {v!r}")
        if v <= 0:
            raise self.err(key, f"must be positive, not {v}")
        return float(v)

    def non_negative(self, key: str, v: object) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise self.err(key, f"must be a number, not {v!r}")
        if v < 0:
            raise self.err(key, f"must not be negative, not {v}")
        return float(v)

    def choice(self, key: str, v: object, options: tuple[object, ...]) -> Any:
        if v not in options or isinstance(v, bool):
            raise self.err(key, f"must be one of {', '.join(map(str, options))}, not {v!r}")
        return v

    def backoff(self, key: str, v: object) -> tuple[float, float]:
        if not isinstance(v, list) or len(v) != 2:
            raise self.err(key, f"must be a list [min, max] of seconds, not {v!r}")
        lo = self.positive(f"{key}[0]", v[0])
        hi = self.positive(f"{key}[1]", v[1])
        if hi < lo:
            raise self.err(key, f"max ({hi:g}) is below min ({lo:g})")
        return lo, hi

    def int_list(self, key: str, v: object, lo: int) -> tuple[int, ...]:
        if not isinstance(v, list) or not v:
            raise self.err(key, f"must be a non-empty list of integers, not {v!r}")
        return tuple(self.integer(f"{key}[{i}]", x, lo) for i, x in enumerate(v))

    def topic_level(self, key: str, v: object) -> str:
        s = self.string(key, v)
        bad = [c for c in "+#/\0" if c in s]
        if bad:
            raise self.err(key, f"must not contain {' or '.join(map(repr, bad))} (an MQTT level)")
        return s

    def topic(self, key: str, v: object) -> str:
        s = self.string(key, v)
        if any(c in s for c in "+#\0") or s.startswith("/") or s.endswith("/"):
            raise self.err(key, "must be an MQTT topic without wildcards or leading/trailing '/'")
        return s


def _tracker(r: _Reader) -> TrackerConfig:
    c = _Conv(r.file)
    driver_name = r.need("driver", c.string)
    driver = _get_driver(r, driver_name)
    name = r.get("name", c.topic_level, driver_name)
    stations = r.get("stations", lambda k, v: c.int_list(k, v, 1), DEFAULT_STATIONS)
    if len(set(stations)) != len(stations):
        raise r.error("stations", f"lists a station twice: {list(stations)}")
    stations = tuple(sorted(stations))
    # The device's own frame rate for these stations (a FASTRAK shares 120 Hz among them).
    default_rate = 0.0
    if driver:
        model = r.data.get("model")
        model = model if isinstance(model, str) and model in driver.models else None
        default_rate = driver.rate_hz(DeviceSettings(stations=stations, model=model))
    rate = r.get("rate_hz", c.positive, default_rate)
    if rate <= 0:
        raise r.error("rate_hz", "is required (the driver has no default rate)")
    backoff = r.get("reopen_backoff_s", c.backoff, DEFAULT_REOPEN_BACKOFF_S)
    t = TrackerConfig(
        driver=driver_name,
        name=name,
        model=r.get("model", c.string, None),
        port=r.get("port", c.string, None),
        baud=r.get("baud", lambda k, v: c.integer(k, v, 1), None),
        rate_hz=rate,
        units=r.get("units", lambda k, v: c.choice(k, v, _UNITS), DEFAULT_UNITS),
        output=r.get("output", lambda k, v: c.int_list(k, v, 0), DeviceSettings().output),
        stations=stations,
        record=r.get("record", lambda k, v: c.choice(k, v, ("pos_ang", "pos_quat")), "pos_ang"),
        full_scale_in=r.get("full_scale_in", lambda k, v: c.choice(k, v, (36, 72, 144)), 36),
        silence_timeout_s=r.get("silence_timeout_s", c.positive, DEFAULT_SILENCE_TIMEOUT_S),
        setup_timeout_s=r.get("setup_timeout_s", c.positive, DEFAULT_SETUP_TIMEOUT_S),
        reopen_backoff_s=backoff,
        jitter_s=r.get("jitter_s", c.non_negative, DEFAULT_JITTER_S),
    )
    r.finish()
    if driver is not None:
        problems = driver.validate(t.device_settings())
        if problems:
            # Driver problems read "output: item 13 unknown": the first word is the key.
            first = problems[0]
            key, _, rest = first.partition(": ")
            if rest and key.replace("_", "").isalnum():
                raise r.error(key, rest)
            raise ConfigError(r.file, r.path, first)
    return t


def _get_driver(r: _Reader, name: str) -> Any:
    """The registered driver, or a ConfigError listing the names there are."""
    from mocapd.drivers import registry

    names = list(registry.driver_names())
    if name not in names:
        raise r.error("driver", f"unknown driver {name!r} (known: {', '.join(names)})")
    return registry.get_driver(name)


def _skeleton(root: _Reader, stations: tuple[int, ...]) -> dict[int, int]:
    root.used.add("skeleton")
    raw = root.data.get("skeleton")
    if raw is None:
        return {}
    if not isinstance(raw, Mapping):
        raise root.error("skeleton", f"must be a mapping station: parent, not {_kind(raw)}")
    c = _Conv(root.file)
    parents: dict[int, int] = {}
    for k, v in raw.items():
        key = f"skeleton.{k}"
        child = c.integer(key, int(k) if isinstance(k, str) and k.isdigit() else k, 1)
        parents[child] = c.integer(key, v, 1)
    for child, parent in parents.items():
        for s, what in ((child, "station"), (parent, "parent")):
            if s not in stations:
                raise root.error(
                    f"skeleton.{child}",
                    f"{what} {s} is not in tracker.stations {list(stations)}",
                )
    from mocapd.interp import Skeleton

    try:
        Skeleton.from_parents(stations, parents)
    except ValueError as e:
        raise root.error("skeleton", str(e)) from None
    return parents


def _fill(r: _Reader, rate_hz: float) -> FillConfig:
    c = _Conv(r.file)
    interp: dict[str, object] = {}
    for k in _INTERP_KEYS:
        if r.has(k):
            r.used.add(k)
            interp[k] = r.data[k]
    settings = _interp_settings(r, interp)
    context = int(getattr(settings, "context_frames", 1))
    mode: FillMode = r.get("mode", lambda k, v: c.choice(k, v, _MODES), "hold")
    max_gap = r.get("max_gap_frames", lambda k, v: c.integer(k, v, 1), DEFAULT_MAX_GAP_FRAMES)
    # The interpolator's own look-ahead (its context) is what a fill needs after the gap.
    lookahead = r.get("lookahead_frames", lambda k, v: c.integer(k, v, 1), max(1, context))
    # Default hold bound: the longest fillable gap plus its look-ahead at the nominal rate, plus
    # slack for delivery jitter, so the bound never cuts a fillable gap short by itself.
    default_delay = (max_gap + lookahead + 1) / rate_hz + DEFAULT_MAX_DELAY_SLACK_S
    max_delay = r.get("max_delay_s", c.positive, default_delay)
    # The interpolator reads exactly the frames the daemon waits for (see pipeline.fill_settings).
    _interp_settings(r, {**interp, "lookahead_frames": lookahead, "max_gap_frames": max_gap})
    stale = r.get("stale", c.boolean, DEFAULT_STALE)
    glitch = _glitch(r)
    # --- implausible jumps (the gate) ---
    gate_speed = r.get("gate_speed_m_s", c.non_negative, DEFAULT_GATE_SPEED_M_S)
    gate_turn = r.get("gate_turn_deg_s", c.non_negative, DEFAULT_GATE_TURN_DEG_S)
    r.finish()
    return FillConfig(
        mode=mode,
        max_gap_frames=max_gap,
        lookahead_frames=lookahead,
        max_delay_s=max_delay,
        interp=interp,
        stale=stale,
        glitch=glitch,
        gate_speed_m_s=gate_speed,
        gate_turn_deg_s=gate_turn,
    )


def _interp_settings(r: _Reader, interp: Mapping[str, object]) -> Any:
    from mocapd.interp import FillSettings

    try:
        return FillSettings.from_mapping(interp)
    except ValueError as e:
        key, _, problem = str(e).partition(": ")
        if problem and key in _INTERP_KEYS:
            raise r.error(key, problem) from None
        raise ConfigError(r.file, r.path, str(e)) from None


def _glitch(r: _Reader) -> GlitchConfig | None:
    r.used.add("glitch")
    raw = r.data.get("glitch")
    if raw is None or raw is False:
        return None
    if raw is True:
        raise r.error(
            "glitch", "needs thresholds: {max_speed_m_s: ..., max_angular_speed_deg_s: ...}"
        )
    g = _Reader(r.file, r.key("glitch"), raw)
    c = _Conv(r.file)
    cfg = GlitchConfig(
        max_speed_m_s=g.get("max_speed_m_s", c.positive, math.inf),
        max_angular_speed_deg_s=g.get("max_angular_speed_deg_s", c.positive, math.inf),
    )
    g.finish()
    if math.isinf(cfg.max_speed_m_s) and math.isinf(cfg.max_angular_speed_deg_s):
        raise r.error("glitch", "give max_speed_m_s, max_angular_speed_deg_s or both")
    return cfg


def _mqtt(r: _Reader, tracker_name: str) -> MqttConfig:
    c = _Conv(r.file)
    if r.has("password"):
        raise r.error(
            "password",
            "a password never goes in the YAML file: put it in a file readable only by the "
            "daemon (mqtt.password_file) or in an environment variable (mqtt.password_env)",
        )
    tls = _tls(r) if r.has("tls") and r.data["tls"] is not None else None
    r.used.add("tls")
    m = MqttConfig(
        host=r.get("host", c.string, DEFAULT_MQTT_HOST),
        port=r.get(
            "port",
            lambda k, v: c.integer(k, v, 1, 65535),
            DEFAULT_MQTT_TLS_PORT if tls else DEFAULT_MQTT_PORT,
        ),
        base_topic=r.get("base_topic", c.topic, DEFAULT_BASE_TOPIC),
        qos=r.get("qos", lambda k, v: c.choice(k, v, (0, 1, 2)), DEFAULT_QOS),
        client_id=r.get("client_id", c.string, f"mocapd-{tracker_name}"),
        keepalive=r.get("keepalive", lambda k, v: c.integer(k, v, 1, 65535), DEFAULT_KEEPALIVE_S),
        username=r.get("username", c.string, None),
        password_file=r.get("password_file", c.string, None),
        password_env=r.get("password_env", c.string, None),
        tls=tls,
        queue_size=r.get("queue_size", lambda k, v: c.integer(k, v, 1), DEFAULT_QUEUE_SIZE),
        stats_interval_s=r.get("stats_interval_s", c.positive, DEFAULT_STATS_INTERVAL_S),
        reconnect_backoff_s=r.get("reconnect_backoff_s", c.backoff, DEFAULT_RECONNECT_BACKOFF_S),
    )
    r.finish()
    if m.password_file is not None and m.password_env is not None:
        raise r.error("password_env", "give password_file or password_env, not both")
    if (m.password_file or m.password_env) and m.username is None:
        raise r.error("username", "is required when a password is given")
    return m


def _tls(parent: _Reader) -> TlsConfig:
    r = parent.sub("tls")
    c = _Conv(r.file)
    t = TlsConfig(
        ca_file=r.get("ca_file", c.string, None),
        cert_file=r.get("cert_file", c.string, None),
        key_file=r.get("key_file", c.string, None),
        insecure=r.get("insecure", c.boolean, False),
    )
    r.finish()
    if (t.cert_file is None) != (t.key_file is None):
        raise r.error(
            "key_file" if t.key_file is None else "cert_file",
            "cert_file and key_file go together (client certificate)",
        )
    return t


def _jsonl(r: _Reader) -> JsonlConfig:
    c = _Conv(r.file)
    j = JsonlConfig(path=r.need("path", c.string))
    r.finish()
    return j
