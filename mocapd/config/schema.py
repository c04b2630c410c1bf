"""The configuration's schema: one :class:`msgspec.Struct` per section of the YAML file.

A key is one annotated field with its type, range, default, unit and meaning (``doc``), so the
schema reads as a table and the README's table and docs/config.schema.json are generated from
it. A section's ``__post_init__`` checks across its own keys and derives its defaults; what
spans sections is :mod:`mocapd.config.load`'s.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Annotated, Any, Literal

import msgspec
from msgspec import Meta
from msgspec.structs import asdict, force_setattr

from mocapd.config.types import (
    TOPIC_PATTERN,
    Backoff,
    Baud,
    Name,
    Seconds,
    Section,
    Station,
    Text,
    Vec3,
    doc,
    ordered,
)
from mocapd.drivers.base import Alignment, DeviceSettings, Hemisphere, StationControls
from mocapd.drivers.usb_ids import is_usb_port, usb_port_problem

if TYPE_CHECKING:
    from mocapd.interp import FillSettings

CM_PER_UNIT: dict[str, float] = {"cm": 1.0, "in": 2.54, "mm": 0.1, "m": 100.0}
"""Length of one published unit in centimetres (the inch is exactly 2.54 cm)."""

MAX_HELD_FRAMES = 1 << 16
"""Frames the frame store may have to keep (the hold bound at the nominal rate, the longest gap
and the fill's context and look-ahead on both sides): 65536 frames is 4.5 minutes at 240 Hz and
about 60 MB at 16 stations, far beyond any gap worth filling, far below the unit's MemoryMax."""
DEFAULT_MAX_DELAY_SLACK_S = 0.05
"""Added to the time a fillable gap takes at the nominal rate to give the default hold bound:
room for delivery jitter without letting a stalled stream hold frames for long."""


# The sections: fmt: off keeps one key to a line or two, so the schema reads as a table.
# fmt: off
class AlignmentConfig(Section, frozen=True):
    """The output's reference frame, in the transmitter's frame."""

    origin: Annotated[Vec3, doc("origin of the reference frame", "tracker.units")] = (0.0, 0.0,
                                                                                       0.0)
    angles: Annotated[Vec3, doc("azimuth, elevation, roll of its axes", "deg")] = (0.0, 0.0, 0.0)


class ControlsConfig(Section, frozen=True):
    """The device controls of one station (none given: left as the device has them). Which ones
    a device has is its driver's to say (docs/usb.md, docs/drivers.md)."""

    hemisphere: Annotated[Hemisphere | None, doc("the hemisphere the sensor is in (a magnetic"
                                                 " tracker cannot tell +x from -x), or `track`"
                                                 " where the device follows it")] = None
    boresight: Annotated[Vec3 | None, doc("at the first set-up the sensor's orientation becomes"
                                          " these azimuth, elevation, roll", "deg")] = None
    alignment: Annotated[AlignmentConfig | None, doc("the output's reference frame")] = None
    stylus: Annotated[bool, doc("publish the stylus button as `button` on measured entries")] = (
        False)
    tip_offset: Annotated[Vec3 | None, doc("the stylus tip in the sensor's frame: positions are"
                                           " the tip's", "tracker.units")] = None


class TrackerConfig(Section, frozen=True):
    """The device: which driver, where, how fast, and what it sends."""

    driver: Annotated[str, doc("`liberty`, `patriot`, `fastrak`, `flock`")]
    name: Annotated[Name, doc("MQTT topic level: BASE/NAME/frames", derived="the driver")] = ""
    model: Annotated[Text | None, doc("e.g. `latus` (liberty); `fob-ert`, `motionstar`, `pcbird`"
                                      " (flock)", derived="the driver's first")] = None
    port: Annotated[Text | None, doc("serial device, or a USB tracker: `usb`, `usb:VID:PID`,"
                                     " `usb:BUS/ADDRESS` (`run`, `record` only)")] = None
    baud: Annotated[Baud | None, doc("serial speed", derived="the driver's")] = None
    rate_hz: Annotated[float, doc("nominal frame rate: what the device is set to, or the rate of"
                                  " a recording", "Hz", "the device's for the stations (FASTRAK:"
                                  " 120 / stations)", gt=0, le=10_000)] = 0.0
    units: Annotated[Literal["cm", "in", "mm", "m"], doc("published unit (Polhemus is set to cm or"
                                                         " in, the daemon converts)")] = "cm"
    output: Annotated[tuple[Annotated[int, Meta(ge=0, le=255)], ...], doc(
        "Polhemus output list; add 8, 9 (time stamp, frame count) for exact drop detection",
        min_length=1, max_length=32)] = DeviceSettings().output
    stations: Annotated[tuple[Station, ...], doc("station numbers", min_length=1,
                                                  max_length=64)] = (1,)
    record: Annotated[Literal["pos_ang", "pos_quat"], doc("Flock only: record format")] = "pos_ang"
    full_scale_in: Annotated[Literal[36, 72, 144], doc("Flock only: range", "in")] = 36
    silence_timeout_s: Annotated[Seconds, doc("no record this long: the device is lost and"
                                              " reopened (ten frames at 10 Hz)", "s")] = 1.0
    setup_timeout_s: Annotated[Seconds, doc("longest wait for a set-up reply (Flock settles in"
                                            " 1.5 s)", "s")] = 2.0
    reopen_backoff_s: Annotated[Backoff, doc("reopen delay, doubling from min to max", "s")] = (
        0.5, 30.0)
    jitter_s: Annotated[float, doc("delivery jitter tolerated before a frame counts as dropped"
                                   " (devices without counter or time stamp): one USB-serial"
                                   " packet plus scheduling noise", "s", ge=0, le=1)] = 0.005
    controls: Annotated[dict[Station, ControlsConfig], doc(
        "device controls per station: `{1: {hemisphere: +x, stylus: true}}`")] = (
        msgspec.field(default_factory=dict))

    def __post_init__(self) -> None:
        from mocapd.drivers import registry

        if self.driver not in (names := list(registry.driver_names())):
            raise ValueError(f"driver: unknown driver {self.driver!r} (known: {', '.join(names)})")
        if self.port and is_usb_port(self.port) and (e := usb_port_problem(self.driver, self.port)):
            raise ValueError(f"port: {e}")
        ordered("reopen_backoff_s", self.reopen_backoff_s)
        driver = registry.get_driver(self.driver)
        model = self.model if self.model in driver.models else None
        rate = self.rate_hz or driver.rate_hz(DeviceSettings(stations=self.stations, model=model))
        for key, value in (("name", self.name or self.driver), ("rate_hz", rate),
                           ("stations", tuple(sorted(self.stations)))):  # derived defaults
            force_setattr(self, key, value)
        if problems := driver.validate(self.device_settings()):  # stations, controls, output...
            raise ValueError(problems[0])  # "output: item 13 unknown"

    @property
    def device_units(self) -> Literal["cm", "in"]:
        """What the Polhemus device is set to: inches when publishing inches, else centimetres."""
        return "in" if self.units == "in" else "cm"

    def device_settings(self) -> DeviceSettings:
        """The driver's view of this section, control lengths in the device's unit."""
        from mocapd.drivers.registry import get_driver

        settings = DeviceSettings(stations=self.stations, units=self.device_units,
                                  output=self.output, record=self.record,
                                  full_scale_in=self.full_scale_in, model=self.model)
        unit = get_driver(self.driver).position_unit(settings)
        scale = CM_PER_UNIT[self.units] / CM_PER_UNIT[unit]

        def controls(c: ControlsConfig) -> StationControls:
            a = c.alignment and Alignment(c.alignment.origin, c.alignment.angles)
            return StationControls(**{**asdict(c), "alignment": a}).scaled(scale)

        return dataclasses.replace(settings, controls=tuple(
            (st, controls(c)) for st, c in sorted(self.controls.items())))


class FillConfig(Section, frozen=True):
    """How gaps are filled and how long frames may wait for a fill. The interpolator's own keys
    (:class:`mocapd.interp.FillSettings`) sit in the same section and land in ``interp``."""

    mode: Annotated[Literal["hold", "predict"], doc("`hold` (wait for the fill, in order) or"
                                                    " `predict` (never wait; predictions, then"
                                                    " corrections)")] = "hold"
    max_gap_frames: Annotated[int, doc("longer gaps are never filled in part: their entries go"
                                       " out `lost`", "frames", ge=1, le=MAX_HELD_FRAMES)] = 30
    lookahead_frames: Annotated[int, doc("measured frames after a gap's closing frame that a fill"
                                         " waits for and reads", "frames", "fill.context_frames",
                                          ge=1, le=MAX_HELD_FRAMES)] = 0
    max_delay_s: Annotated[float, doc("hold bound: no frame waits longer", "s", "(max_gap_frames"
                                      " + lookahead_frames + 1) / rate_hz"
                                       f" + {DEFAULT_MAX_DELAY_SLACK_S:g}", gt=0, le=600)] = 0.0
    stale: Annotated[bool, doc("opt-in, for logs whose software repeats samples (no counter):"
                               " bit-identical repeats count as missed updates (`stale`) and are"
                               " filled; a repeat under a counter that did not advance is always"
                               " dropped")] = False
    gate_speed_m_s: Annotated[float, doc("a record further from its neighbours than this speed"
                                         " allows is `corrupt` (twice the fastest step in real"
                                         " recordings); 0: off, with the spike check of"
                                         " positions", "m/s", ge=0)] = 40.0
    gate_turn_deg_s: Annotated[float, doc("the same for turns (twice a tennis serve's 9,000"
                                          " deg/s); 0: off, with the spike check of turns",
                                          "deg/s", ge=0)] = 20000.0
    interp: dict[str, Any] = msgspec.field(default_factory=dict)
    """The interpolator's keys of the section, gathered by :func:`_prepared` (not a file key)."""

    def __post_init__(self) -> None:
        from mocapd.interp import FillSettings

        context = FillSettings.from_mapping(self.interp).context_frames
        force_setattr(self, "lookahead_frames", self.lookahead_frames or max(1, context))
        self.settings()  # the interpolator's own checks of its keys

    def settings(self) -> FillSettings:
        """The interpolator's settings: its keys with the look-ahead and gap limit, so it reads
        exactly the frames the daemon waits for. Raises ``ValueError("key: problem")``."""
        from mocapd.interp import FillSettings

        return FillSettings.from_mapping({**self.interp, "lookahead_frames": self.lookahead_frames,
                                          "max_gap_frames": self.max_gap_frames})


class TlsConfig(Section, frozen=True):
    """TLS towards the broker."""

    ca_file: Annotated[Text | None, doc("CA bundle", derived="the system's")] = None
    cert_file: Annotated[Text | None, doc("client certificate (with key_file)")] = None
    key_file: Annotated[Text | None, doc("client key (with cert_file)")] = None
    insecure: Annotated[bool, doc("skip the host-name check (test brokers only)")] = False

    def __post_init__(self) -> None:
        if (self.cert_file is None) != (self.key_file is None):
            missing = "key_file" if self.key_file is None else "cert_file"
            raise ValueError(f"{missing}: cert_file and key_file go together (client certificate)")


class MqttConfig(Section, frozen=True):
    """The broker and what goes to it."""

    host: Annotated[Text, doc("broker")] = "127.0.0.1"
    port: Annotated[int, doc("broker port", derived="1883, 8883 with tls", ge=1, le=65535)] = 0
    base_topic: Annotated[str, doc("topic prefix: BASE/NAME/frames", min_length=1,
                                    max_length=1024, pattern=TOPIC_PATTERN)] = "mocap"
    qos: Annotated[Literal[0, 1, 2], doc("QoS of frames (a late frame is worth nothing)")] = 0
    client_id: Annotated[Name, doc("stable client id, so the broker knows a restart",
                                    derived="mocapd-NAME")] = ""
    keepalive: Annotated[int, doc("MQTT keep-alive", "s", ge=1, le=65535)] = 30
    username: Annotated[Text | None, doc("broker user")] = None
    password_file: Annotated[Text | None, doc("file holding the password (not this one)")] = None
    password_env: Annotated[Text | None, doc("environment variable holding the password")] = None
    tls: Annotated[TlsConfig | None, doc("TLS settings (none: plain TCP)")] = None
    queue_size: Annotated[int, doc("frames kept while the broker is away (oldest dropped,"
                                   " counted)", ge=1, le=1_000_000)] = 2400
    stats_interval_s: Annotated[Seconds, doc("period of the stats topic (and of systemd's"
                                             " STATUS=)", "s")] = 5.0
    reconnect_backoff_s: Annotated[Backoff, doc("reconnect delay, doubling", "s")] = (0.5, 30.0)

    def __post_init__(self) -> None:
        if self.password_file is not None and self.password_env is not None:
            raise ValueError("password_env: give password_file or password_env, not both")
        if (self.password_file or self.password_env) and self.username is None:
            raise ValueError("username: is required when a password is given")
        ordered("reconnect_backoff_s", self.reconnect_backoff_s)
        force_setattr(self, "port", self.port or (8883 if self.tls else 1883))


class JsonlConfig(Section, frozen=True):
    """A JSON-lines file of the frames."""

    path: Annotated[Text, doc("append frames to this file (`-`: standard output)")]


class LslConfig(Section, frozen=True):
    """A Lab Streaming Layer outlet of the frames (mocapd/live/lsl.py): ``lsl: {}`` is enough."""

    name: Annotated[Name, doc("stream name", derived="tracker.name")] = ""
    type: Annotated[Name, doc("stream content type, what a recorder resolves it by (the one"
                              " LSL's motion-capture apps announce)")] = "Mocap"
    source_id: Annotated[Text, doc("stable across restarts, so an inlet reconnects by itself",
                                    derived="mocapd-NAME@HOST")] = ""


class Document(Section, frozen=True):
    """A configuration file, as written."""

    tracker: Annotated[TrackerConfig, doc("the device")]
    skeleton: Annotated[dict[int, int], doc("`{child: parent}` station map; roots omitted")] = (
        msgspec.field(default_factory=dict))
    fill: Annotated[FillConfig, doc("gap filling")] = msgspec.field(default_factory=FillConfig)
    mqtt: Annotated[MqttConfig | None, doc("the broker (no section: no MQTT)")] = None
    jsonl: Annotated[JsonlConfig | None, doc("also write frames as JSON lines")] = None
    lsl: Annotated[LslConfig | None, doc("a Lab Streaming Layer outlet (no section: none)")] = None
# fmt: on
