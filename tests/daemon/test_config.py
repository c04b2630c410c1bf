"""Configuration: defaults that hold, and errors that name the file, the key and the problem."""

from __future__ import annotations

import textwrap
from pathlib import Path

import msgspec
import pytest

from mocapd import config as cfgmod
from mocapd.config import ConfigError, load_config, parse_config
from mocapd.live.mqtt_sink import MqttOptions

BASE = """\
tracker: {name: lab1, driver: liberty, port: /dev/ttyUSB0, baud: 115200, rate_hz: 240,
          units: cm, output: [2, 4, 8, 9, 1], stations: [1, 2, 3]}
skeleton: {2: 1, 3: 2}
fill: {mode: hold, max_gap_frames: 30}
mqtt: {host: 127.0.0.1, port: 1883, base_topic: mocap}
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "mocapd.yaml"
    p.write_text(textwrap.dedent(text))
    return p


def default(section: type, key: str) -> object:
    """The schema's default of ``key`` (the one place defaults are written)."""
    return next(f.default for f in msgspec.structs.fields(section) if f.name == key)


def error_of(text: str, tmp_path: Path) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_config(write(tmp_path, text))
    return info.value


def test_the_issue_example_loads_with_its_values_and_named_defaults(tmp_path: Path) -> None:
    c = load_config(write(tmp_path, BASE))
    t = c.tracker
    assert (t.name, t.driver, t.port, t.baud, t.rate_hz) == (
        "lab1",
        "liberty",
        "/dev/ttyUSB0",
        115200,
        240.0,
    )
    assert t.stations == (1, 2, 3) and t.output == (2, 4, 8, 9, 1) and t.units == "cm"
    assert c.skeleton == {2: 1, 3: 2}
    assert c.fill.mode == "hold" and c.fill.max_gap_frames == 30 and c.fill.stale is False
    assert t.silence_timeout_s == default(cfgmod.TrackerConfig, "silence_timeout_s") == 1.0
    assert t.reopen_backoff_s == default(cfgmod.TrackerConfig, "reopen_backoff_s") == (0.5, 30)
    assert c.mqtt is not None
    assert c.mqtt.qos == 0 and c.mqtt.client_id == "mocapd-lab1"
    assert c.mqtt.queue_size == default(cfgmod.MqttConfig, "queue_size") == 2400
    # The default hold bound covers the longest fillable gap and its look-ahead at 240 Hz.
    need = (c.fill.max_gap_frames + c.fill.lookahead_frames + 1) / 240
    assert c.fill.max_delay_s > need
    assert c.jsonl is None


def test_minimal_config_takes_rate_and_name_from_the_driver(tmp_path: Path) -> None:
    from mocapd.drivers.registry import get_driver

    c = load_config(write(tmp_path, "tracker: {driver: liberty}\n"))
    assert c.tracker.rate_hz == get_driver("liberty").default_rate_hz
    assert c.tracker.name == "liberty" and c.tracker.stations == (1,)
    assert c.mqtt is None and c.skeleton == {}


@pytest.mark.parametrize(
    ("text", "key", "words"),
    [
        (BASE + "extra: 1\n", "extra", "unknown key"),
        (BASE.replace("max_gap_frames", "max_gap_frame"), "fill.max_gap_frame", "unknown key"),
        (BASE.replace("rate_hz: 240", "rate_hz: -5"), "tracker.rate_hz", "positive"),
        (BASE.replace("rate_hz: 240", "rate_hz: fast"), "tracker.rate_hz", "number"),
        (BASE.replace("units: cm", "units: km"), "tracker.units", "one of cm, in, m, mm"),
        (BASE.replace("driver: liberty", "driver: nope"), "tracker.driver", "known:"),
        (BASE.replace("mode: hold", "mode: wait"), "fill.mode", "hold, predict"),
        (BASE.replace("max_gap_frames: 30", "max_gap_frames: 0"), "fill.max_gap_frames", "least 1"),
        (BASE.replace("stations: [1, 2, 3]", "stations: [1, 1]"), "tracker.stations", "twice"),
        (BASE.replace("stations: [1, 2, 3]", "stations: [1, 2]"), "skeleton.3", "station 3"),
        (BASE.replace("{2: 1, 3: 2}", "{2: 3, 3: 2}"), "skeleton", ""),
        (BASE.replace("port: 1883", "port: 70000"), "mqtt.port", "at most 65535"),
        (BASE.replace("base_topic: mocap", "base_topic: 'a/#'"), "mqtt.base_topic", "wildcards"),
        (BASE.replace("name: lab1", "name: 'a/b'"), "tracker.name", "MQTT topic level"),
        (BASE + "jsonl: {}\n", "jsonl.path", "required"),
        (BASE.replace("output: [2, 4, 8, 9, 1]", "output: [2, 4, 99]"), "tracker.output", "99"),
        (BASE.replace("baud: 115200", "baud: true"), "tracker.baud", "integer"),
    ],
)
def test_errors_name_file_key_and_problem(tmp_path: Path, text: str, key: str, words: str) -> None:
    e = error_of(text, tmp_path)
    path = str(tmp_path / "mocapd.yaml")
    assert e.file == path and e.key == key, str(e)
    assert str(e).startswith(f"{path}: {key}: ")
    assert words in e.problem


def test_a_password_in_the_yaml_is_refused_with_the_way_to_do_it(tmp_path: Path) -> None:
    e = error_of(
        BASE.replace("base_topic: mocap", "base_topic: mocap, password: hunter2"), tmp_path
    )
    assert e.key == "mqtt.password"
    assert "password_file" in e.problem and "password_env" in e.problem


def test_password_from_file_or_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    secret = tmp_path / "secret"
    secret.write_text("s3cret\n")
    c = load_config(
        write(
            tmp_path,
            BASE.replace(
                "base_topic: mocap", f"base_topic: mocap, username: u, password_file: {secret}"
            ),
        )
    )
    assert c.mqtt is not None and MqttOptions.from_config(c.mqtt).password == "s3cret"
    monkeypatch.setenv("MOCAPD_TEST_PW", "envpw")
    c = load_config(
        write(
            tmp_path,
            BASE.replace(
                "base_topic: mocap", "base_topic: mocap, username: u, password_env: MOCAPD_TEST_PW"
            ),
        )
    )
    assert c.mqtt is not None and MqttOptions.from_config(c.mqtt).password == "envpw"
    e = error_of(BASE.replace("base_topic: mocap", "base_topic: mocap, password_env: X"), tmp_path)
    assert e.key == "mqtt.username"


def test_tls_needs_cert_and_key_together_and_moves_the_default_port(tmp_path: Path) -> None:
    text = BASE.replace("port: 1883, ", "") + ""
    c = load_config(
        write(
            tmp_path,
            text.replace("base_topic: mocap", "base_topic: mocap, tls: {ca_file: /etc/ca.pem}"),
        )
    )
    assert c.mqtt is not None and c.mqtt.tls is not None and c.mqtt.port == 8883
    e = error_of(
        text.replace("base_topic: mocap", "base_topic: mocap, tls: {cert_file: c.pem}"), tmp_path
    )
    assert e.key == "mqtt.tls.key_file"
    e = error_of(
        text.replace("base_topic: mocap", "base_topic: mocap, tls: {verify: no}"), tmp_path
    )
    assert e.key == "mqtt.tls.verify"


def test_interp_settings_pass_through_and_their_errors_name_the_fill_key(tmp_path: Path) -> None:
    c = load_config(
        write(
            tmp_path,
            BASE.replace(
                "max_gap_frames: 30",
                "max_gap_frames: 30, gamma: 1.5, curve: quadratic, twist_curve: quadratic,"
                " anchor_frame: parent, aim_frames: null, noise_shrink: 2.5, twist_gamma: 0.5,"
                " noise_gate: -0.6, short_gap_frames: 5, preset: paper,"
                " segment_curve: {3: cubic}",
            ),
        )
    )
    assert dict(c.fill.interp) == {
        "gamma": 1.5,
        "curve": "quadratic",
        "twist_curve": "quadratic",
        "anchor_frame": "parent",
        "aim_frames": None,
        "noise_shrink": 2.5,
        "twist_gamma": 0.5,
        "noise_gate": -0.6,
        "short_gap_frames": 5,
        "preset": "paper",
        "segment_curve": {3: "cubic"},
    }
    e = error_of(BASE.replace("max_gap_frames: 30", "max_gap_frames: 30, curve: spline"), tmp_path)
    assert e.key == "fill.curve"
    bad = BASE.replace("max_gap_frames: 30", "max_gap_frames: 30, anchor_frame: up")
    e = error_of(bad, tmp_path)
    assert e.key == "fill.anchor_frame"
    e = error_of(BASE.replace("max_gap_frames: 30", "max_gap_frames: 30, aim_frames: -3"), tmp_path)
    assert e.key == "fill.aim_frames"
    for key, bad in (
        ("noise_shrink", "-1"),
        ("noise_gate", "2"),
        ("short_gap_frames", "0"),
        ("twist_gamma", "0"),
        ("preset", "papers"),
        ("segment_curve", "{3: linear}"),
    ):
        e = error_of(
            BASE.replace("max_gap_frames: 30", f"max_gap_frames: 30, {key}: {bad}"), tmp_path
        )
        assert e.key == f"fill.{key}"


def test_the_jump_gate_is_on_by_default_and_the_glitch_section_names_it(tmp_path: Path) -> None:
    c = load_config(write(tmp_path, BASE))
    assert (c.fill.gate_speed_m_s, c.fill.gate_turn_deg_s) == (40.0, 20000.0)
    for value in ("{max_speed_m_s: 5}", "false", "true"):
        e = error_of(BASE.replace("max_gap_frames: 30", f"max_gap_frames: 30, glitch: {value}"),
                     tmp_path)  # fmt: skip
        assert e.key == "fill.glitch" and "fill.gate_speed_m_s" in e.problem, value


def test_backoff_pairs_are_checked(tmp_path: Path) -> None:
    e = error_of(BASE.replace("rate_hz: 240", "rate_hz: 240, reopen_backoff_s: [5, 1]"), tmp_path)
    assert e.key == "tracker.reopen_backoff_s" and "below min" in e.problem
    e = error_of(BASE.replace("rate_hz: 240", "rate_hz: 240, reopen_backoff_s: 3"), tmp_path)
    assert e.key == "tracker.reopen_backoff_s"


def test_yaml_syntax_errors_give_the_line(tmp_path: Path) -> None:
    e = error_of("tracker: {driver: liberty\nfill: [\n", tmp_path)
    assert e.key == "" and "line" in e.problem and "YAML" in e.problem


def test_a_file_that_is_not_a_mapping_or_missing(tmp_path: Path) -> None:
    e = error_of("- just\n- a list\n", tmp_path)
    assert "mapping" in e.problem
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "absent.yaml")
    e = error_of("fill: {mode: hold}\n", tmp_path)
    assert e.key == "tracker.driver" and "required" in e.problem


def test_units_other_than_the_device_ones_are_converted(tmp_path: Path) -> None:
    for units, device in (("mm", "cm"), ("m", "cm"), ("in", "in"), ("cm", "cm")):
        c = parse_config(BASE.replace("units: cm", f"units: {units}"))
        assert c.tracker.device_units == device
        assert c.tracker.device_settings().units == device


def test_anchors_and_merge_keys_work_and_may_override(tmp_path: Path) -> None:
    text = "fill: &f {mode: hold, max_gap_frames: 10}\ntracker: {driver: liberty}\n"
    assert load_config(write(tmp_path, text)).fill.max_gap_frames == 10
    e = error_of("x: &d {driver: liberty}\ntracker: {<<: *d, rate_hz: 120}\n", tmp_path)
    assert e.key == "x" and e.problem == "unknown key"  # the merge is fine, the stray key is not
    e = error_of("tracker: {driver: liberty, rate_hz: 240, rate_hz: 120}\n", tmp_path)
    assert e.key == "" and "line 1" in e.problem and "'rate_hz' is given twice" in e.problem


def test_empty_keys_mean_their_defaults_and_an_empty_file_says_what_it_needs(
    tmp_path: Path,
) -> None:
    c = load_config(write(tmp_path, "tracker: {driver: liberty, baud: null}\nfill:\nmqtt:\n"))
    assert c.tracker.baud is None and c.fill.max_gap_frames == 30
    assert c.mqtt is not None and c.mqtt.port == 1883  # an empty mqtt section: the defaults
    assert load_config(write(tmp_path, BASE + "jsonl: {path: x}\n")).jsonl is not None
    e = error_of("", tmp_path)
    assert e.key == "tracker.driver" and "empty" in e.problem
    p = tmp_path / "bom.yaml"
    p.write_bytes(b"\xef\xbb\xbf" + b"tracker: {driver: liberty}\n")
    assert load_config(p).tracker.driver == "liberty"


def test_names_are_printable_and_messages_stay_on_one_line(tmp_path: Path) -> None:
    for bad in ('"lab\\u0007"', '"a\\u2028b"', '"a+b"', "'#'", '""'):
        e = error_of(BASE.replace("name: lab1", f"name: {bad}"), tmp_path)
        assert e.key == "tracker.name" and "\n" not in str(e), str(e)
    e = error_of(BASE.replace("base_topic: mocap", "base_topic: mocap, client_id: 'a/b'"), tmp_path)
    assert e.key == "mqtt.client_id"
    assert parse_config(BASE.replace("name: lab1", "name: Labor 1 (Raum 2.07)")).tracker.name
