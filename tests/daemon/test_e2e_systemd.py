"""The systemd notification protocol for real: ``mocapd run`` with ``$NOTIFY_SOCKET`` and
``$WATCHDOG_USEC`` pointing at a datagram socket this test bound, as systemd would set them."""

from __future__ import annotations

import signal
import socket
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from livekit import Broker, Emulator, Proc, wait_for, write_config


@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    path = str(tmp_path / "notify.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.setblocking(False)
    yield s, path
    s.close()


def _drain(s: socket.socket, into: list[str]) -> None:
    while True:
        try:
            into.append(s.recv(4096).decode())
        except BlockingIOError:
            return


def test_ready_watchdog_status_stopping(
    tmp_path: Path, broker: Broker, spawn: Callable[..., Proc],
    notify_socket: tuple[socket.socket, str],
) -> None:  # fmt: skip
    sock, path = notify_socket
    emu = Emulator(tmp_path)
    cfg = write_config(tmp_path / "run.yaml", emu.link, broker_port=broker.port)
    # A 0.4 s watchdog: pings are due every 0.2 s from the reading path.
    daemon = spawn("run", "-c", str(cfg), env={"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "400000"})
    got: list[str] = []

    def seen(predicate: Callable[[str], bool], count: int = 1) -> bool:
        _drain(sock, got)
        return sum(map(predicate, got)) >= count

    wait_for(lambda: seen(lambda m: "READY=1" in m.splitlines()), 20, "READY=1")
    wait_for(lambda: seen(lambda m: m == "WATCHDOG=1", 5), 10, "five watchdog pings")
    wait_for(lambda: seen(lambda m: m.startswith("STATUS=streaming") and " frames " in m), 10,
             "a STATUS= line with counters")  # fmt: skip
    daemon.signal(signal.SIGTERM)
    assert daemon.wait() == 0, daemon.stderr
    _drain(sock, got)
    emu.close()

    ready = next(i for i, m in enumerate(got) if "READY=1" in m.splitlines())
    assert got[ready] == f"READY=1\nSTATUS=streaming from {emu.link}"
    # Only after READY: nothing pings before the port streams.
    assert all(m != "WATCHDOG=1" for m in got[:ready])
    assert any(m.startswith("STOPPING=1") for m in got[ready:])
    status = [m for m in got if m.startswith("STATUS=streaming ")]
    assert status and "frames (" in status[-1] and "filled=" in status[-1]


def test_no_ready_when_the_device_is_mute(
    tmp_path: Path, spawn: Callable[..., Proc], notify_socket: tuple[socket.socket, str]
) -> None:
    sock, path = notify_socket
    from livekit import bare_pty

    with bare_pty() as (_m, tty):
        cfg = write_config(tmp_path / "run.yaml", tty, extra_tracker="  setup_timeout_s: 0.3\n")
        daemon = spawn("run", "-c", str(cfg), env={"NOTIFY_SOCKET": path})
        assert daemon.wait() == 1
    got: list[str] = []
    _drain(sock, got)
    assert not any("READY=1" in m for m in got)
    assert any(m.startswith("STOPPING=1\nSTATUS=failed: ") and tty in m for m in got), got
