"""A broker that wants TLS and a password: the daemon's ``mqtt.tls`` and ``password_file``.

Mosquitto gets a self-signed certificate made here with ``openssl`` and a password file made
with ``mosquitto_passwd``; the daemon must verify the certificate against ``tls.ca_file`` and
log in with the password read from its file (never from the YAML).
"""

from __future__ import annotations

import signal
import ssl
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import paho.mqtt.client as mqtt
import pytest
from livekit import Broker, Emulator, Proc, wait_for, write_config

USER, PASSWORD = "tracker", "s3cret-for-tests"


@pytest.fixture
def tls_broker(tmp_path: Path) -> Iterator[tuple[Broker, Path]]:
    d = tmp_path / "tls"
    d.mkdir()
    cert, key = d / "cert.pem", d / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
         "-keyout", str(key), "-out", str(cert), "-subj", "/CN=127.0.0.1",
         "-addext", "subjectAltName=IP:127.0.0.1"],
        check=True, capture_output=True,
    )  # fmt: skip
    passwd = d / "passwd"
    subprocess.run(["mosquitto_passwd", "-c", "-b", str(passwd), USER, PASSWORD], check=True)
    key.chmod(0o644)
    broker = Broker(d, extra=(
        f"allow_anonymous false\npassword_file {passwd}\n"
        f"cafile {cert}\ncertfile {cert}\nkeyfile {key}"
    ))  # fmt: skip
    broker.start()
    yield broker, cert
    broker.stop()


def test_tls_and_password_from_file(
    tmp_path: Path, tls_broker: tuple[Broker, Path], spawn: Callable[..., Proc]
) -> None:
    broker, cert = tls_broker
    got: list[str] = []
    sub = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
    sub.tls_set(ca_certs=str(cert), cert_reqs=ssl.CERT_REQUIRED)
    sub.username_pw_set(USER, PASSWORD)
    sub.on_connect = lambda c, *_: c.subscribe("mocap/e2e/#")
    sub.on_message = lambda c, u, m: got.append(m.topic)
    sub.connect("127.0.0.1", broker.port)
    sub.loop_start()
    try:
        secret = tmp_path / "mqtt-password"
        secret.write_text(PASSWORD + "\n")
        emu = Emulator(tmp_path)
        cfg = write_config(tmp_path / "run.yaml", emu.link, broker_port=broker.port, extra_mqtt=(
            f"  username: {USER}\n  password_file: {secret}\n  tls: {{ca_file: {cert}}}\n"
        ))  # fmt: skip
        assert PASSWORD not in cfg.read_text()
        daemon = spawn("run", "-c", str(cfg))
        wait_for(lambda: got.count("mocap/e2e/frames") > 100, 20, "frames over TLS")
        daemon.signal(signal.SIGTERM)
        assert daemon.wait() == 0, daemon.stderr
        emu.close()
    finally:
        sub.loop_stop()
    assert "mocap/e2e/status" in got


def test_wrong_password_keeps_reading_and_says_why(
    tmp_path: Path, tls_broker: tuple[Broker, Path], spawn: Callable[..., Proc]
) -> None:
    broker, cert = tls_broker
    emu = Emulator(tmp_path)
    cfg = write_config(tmp_path / "run.yaml", emu.link, broker_port=broker.port, extra_mqtt=(
        f"  username: {USER}\n  password_env: MOCAPD_TEST_PW\n  tls: {{ca_file: {cert}}}\n"
    ))  # fmt: skip
    daemon = spawn("run", "-c", str(cfg), env={"MOCAPD_TEST_PW": "wrong"})
    wait_for(lambda: "Not authorized" in daemon.stderr, 20, "the broker's refusal in the log")
    assert daemon.proc.poll() is None, "a refusing broker must not stop acquisition"
    daemon.signal(signal.SIGTERM)
    assert daemon.wait() == 0, daemon.stderr
    emu.close()


def test_missing_password_file_is_a_config_error(
    tmp_path: Path, spawn: Callable[..., Proc]
) -> None:
    cfg = write_config(tmp_path / "run.yaml", "/dev/null", broker_port=1, extra_mqtt=(
        f"  username: {USER}\n  password_file: {tmp_path / 'absent'}\n"
    ))  # fmt: skip
    p = spawn("run", "-c", str(cfg))
    assert p.wait() == 2
    # The key itself is named (run checks the file before it builds the broker settings).
    assert f"{cfg}: mqtt.password_file: {tmp_path / 'absent'} does not exist" in p.stderr
