"""Operator mistakes through the real ``mocapd`` command: each gets a clear answer (exit 2,
``FILE: key: problem``) and none costs a running daemon.

The bad-file cases run with the address space capped (``RLIMIT_AS``), so a loader that
expands an alias bomb or reads a huge file whole fails with a traceback instead of slowing
the machine; what is asserted is the exit status and the message, never a time.
"""

from __future__ import annotations

import configparser
import os
import resource
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from livekit import Broker, Emulator, Proc, Subscriber, mocapd_cmd, wait_for, write_config

ROOT = Path(__file__).resolve().parents[2]
MEMORY_CAP = 1 << 30
"""1 GiB of address space: room for numpy and the drivers, not for 9^9 expanded aliases."""
GOOD = "tracker: {driver: liberty, port: /dev/null}\n"


def _capped() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))


def check(
    path: Path, *args: str, command: str = "check-config"
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        mocapd_cmd(command, "-c", str(path), *args),
        capture_output=True,
        text=True,
        timeout=120,
        preexec_fn=_capped,
        env={k: v for k, v in os.environ.items() if k != "MOCAPD_TEST_UNSET_VARIABLE"},
    )


def refused(r: subprocess.CompletedProcess[str], path: Path, key: str, words: str) -> None:
    """Exit 2, one line ``<command>: FILE: key: problem`` containing ``words``, no traceback."""
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    where = f"{path}: {key}: " if key else f"{path}: "
    assert where in lines[0] and words in lines[0], lines[0]


@pytest.mark.parametrize("command", ["check-config", "run"])
def test_a_binary_file_is_a_clean_exit_2(tmp_path: Path, command: str) -> None:
    cfg = tmp_path / "mocapd.yaml"
    cfg.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(range(256)))
    refused(check(cfg, command=command), cfg, "", "is not UTF-8 text (byte 0x89 at offset 0)")


def test_a_key_given_twice_is_refused_with_its_line(tmp_path: Path) -> None:
    cfg = tmp_path / "mocapd.yaml"
    cfg.write_text(GOOD + "fill: {mode: hold}\ntracker: {driver: flock, port: /dev/null}\n")
    refused(check(cfg), cfg, "", "line 3: not valid YAML: key 'tracker' is given twice")


def test_an_alias_bomb_in_the_skeleton_is_refused(tmp_path: Path) -> None:
    levels = ["a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    for i in range(1, 9):
        levels.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    cfg = tmp_path / "mocapd.yaml"
    # The anchors live in skeleton's own value, so only the skeleton refers to them.
    cfg.write_text(GOOD + "skeleton: {2: {" + ", ".join(levels) + "}}\n")
    refused(check(cfg), cfg, "", "nodes with its aliases expanded")


def test_a_200_mb_file_is_refused_before_it_is_read(tmp_path: Path) -> None:
    cfg = tmp_path / "mocapd.yaml"
    with cfg.open("wb") as f:
        f.write(GOOD.encode() + b"#")
        f.truncate(200 * 1000 * 1000)  # sparse: costs the disk nothing
    refused(check(cfg), cfg, "", "is 200000000 bytes, more than a configuration")


@pytest.mark.parametrize(
    ("extra", "key", "words"),
    [
        ("mqtt: {tls: {ca_file: /nonexistent/ca.pem}}\n", "mqtt.tls.ca_file", "does not exist"),
        (
            "mqtt: {username: u, password_env: MOCAPD_TEST_UNSET_VARIABLE}\n",
            "mqtt.password_env",
            "MOCAPD_TEST_UNSET_VARIABLE is not set",
        ),
        ("jsonl: {path: /nonexistent/folder/run.jsonl}\n", "jsonl.path", "does not exist"),
        ("fill: {lookahead_frames: 1000000000}\n", "fill.lookahead_frames", "at most 65536"),
        ("fill: {max_delay_s: 500}\n", "fill", "the frame store holds"),
    ],
)
def test_check_config_finds_what_run_would(
    tmp_path: Path, extra: str, key: str, words: str
) -> None:
    cfg = tmp_path / "mocapd.yaml"
    cfg.write_text(GOOD + extra)
    refused(check(cfg), cfg, key, words)


def test_a_control_character_in_a_name_is_refused_and_not_echoed_raw(tmp_path: Path) -> None:
    cfg = tmp_path / "mocapd.yaml"
    cfg.write_text(
        'tracker: {driver: liberty, port: /dev/null, name: "lab1\\nERROR mocapd FAKE"}\n'
    )
    r = check(cfg)
    refused(r, cfg, "tracker.name", "printable characters without '+', '#' or '/'")
    assert "'lab1\\nERROR mocapd FAKE'" in r.stderr  # escaped: one line, no forged log line


def test_a_second_run_on_a_busy_port_leaves_the_first_on_the_broker(
    tmp_path: Path, broker: Broker, spawn: Callable[..., Proc]
) -> None:
    emu = Emulator(tmp_path, duration=30.0)
    cfg = write_config(tmp_path / "run.yaml", emu.link, broker_port=broker.port)
    sub = Subscriber(broker.port, ["mocap/e2e/#"]).start()
    first = spawn("run", "-c", str(cfg))
    wait_for(lambda: b"online" in sub.payloads("/status"), 20, "the first daemon online")
    wait_for(lambda: len(sub.on("/frames")) > 50, 20, "frames from the first daemon")

    second = spawn("run", "-c", str(cfg))
    assert second.wait() == 1
    assert f"{cfg}: port {emu.link} is in use by another mocapd (pid {first.proc.pid})" in (
        second.stderr
    ), second.stderr
    # The first never left the broker: no offline (its Last Will), frames go on after.
    seen = len(sub.on("/frames"))
    wait_for(lambda: len(sub.on("/frames")) > seen + 50, 20, "frames after the second one left")
    assert sub.payloads("/status") == [b"online"]
    first.signal(signal.SIGTERM)
    assert first.wait() == 0, first.stderr
    assert "Future exception" not in first.stderr and "Traceback" not in first.stderr
    sub.stop()
    emu.close()


def test_a_client_id_clash_is_reported_before_connecting(
    tmp_path: Path, broker: Broker, spawn: Callable[..., Proc]
) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    emu_a = Emulator(tmp_path / "a", duration=30.0)
    emu_b = Emulator(tmp_path / "b", duration=30.0)
    cfg_a = write_config(tmp_path / "a.yaml", emu_a.link, broker_port=broker.port, name="one")
    cfg_b = write_config(
        tmp_path / "b.yaml", emu_b.link, broker_port=broker.port, name="two",
        extra_mqtt="  client_id: mocapd-one\n",
    )  # fmt: skip
    sub = Subscriber(broker.port, ["mocap/+/status"]).start()
    first = spawn("run", "-c", str(cfg_a))
    wait_for(lambda: b"online" in sub.payloads("one/status"), 20, "the first daemon online")
    second = spawn("run", "-c", str(cfg_b))
    assert second.wait() == 1
    assert f"client id mocapd-one on broker 127.0.0.1:{broker.port} is in use" in second.stderr
    assert sub.payloads("two/status") == []  # it never connected
    assert sub.payloads("one/status") == [b"online"]
    first.signal(signal.SIGTERM)
    assert first.wait() == 0, first.stderr
    sub.stop()
    emu_a.close()
    emu_b.close()


@pytest.mark.parametrize("unit", ["mocapd.service", "mocapd@.service"])
def test_the_units_do_not_restart_a_configuration_error(tmp_path: Path, unit: str) -> None:
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read(ROOT / "systemd" / unit)
    service = parser["Service"]
    assert service["Restart"] == "on-failure"
    assert service["RestartPreventExitStatus"] == "2"
    assert service["DynamicUser"] == "yes" and service["CapabilityBoundingSet"] == ""
    # ... and 2 is what the ExecStart command gives for a configuration error.
    cfg = tmp_path / "mocapd.yaml"
    cfg.write_text("tracker: {driver: liberty, port: /dev/null, rate_hz: fast}\n")
    refused(check(cfg, command="run"), cfg, "tracker.rate_hz", "must be a number, not 'fast'")


def test_help_imports_no_command() -> None:
    """``mocapd --help`` lists the commands without importing them (it stays instant)."""
    code = (
        "import sys, contextlib, io\n"
        "from mocapd import cli\n"
        "with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()) as out:\n"
        "    cli.main(['--help'])\n"
        "print(sorted(m for m in sys.modules if m.startswith(('mocapd.commands.', 'numpy',"
        " 'aiomqtt', 'msgspec', 'yaml'))))\n"
        "print('run' in out.getvalue() and 'check-config' in out.getvalue())\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.splitlines() == ["[]", "True"], r.stdout
