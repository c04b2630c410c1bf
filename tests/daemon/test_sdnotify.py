"""The notifier on a real unix datagram socket, as systemd binds it (path and abstract name)."""

from __future__ import annotations

import os
import socket
from pathlib import Path

from mocapd.live.sdnotify import Notifier


def _bound(address: str) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(address)
    s.settimeout(2)
    return s


def test_datagrams_to_a_path_socket(tmp_path: Path) -> None:
    path = str(tmp_path / "notify")
    with _bound(path) as s:
        n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"})
        assert n.enabled and n.watchdog_interval_s == 1.0
        n.ready("streaming")
        assert s.recv(4096) == b"READY=1\nSTATUS=streaming"
        n.watchdog(now=100.0)
        n.watchdog(now=100.5)  # within half the interval: no second ping
        n.watchdog(now=101.0)
        assert s.recv(4096) == b"WATCHDOG=1"
        assert s.recv(4096) == b"WATCHDOG=1"
        s.setblocking(False)
        assert _nothing_more(s)


def _nothing_more(s: socket.socket) -> bool:
    try:
        s.recv(4096)
    except BlockingIOError:
        return True
    return False


def test_abstract_socket_name() -> None:
    name = f"mocapd-test-{os.getpid()}"
    with _bound("\0" + name) as s:
        Notifier({"NOTIFY_SOCKET": "@" + name}).status("hello")
        assert s.recv(4096) == b"STATUS=hello"


def test_watchdog_for_another_pid_is_ignored() -> None:
    env = {"NOTIFY_SOCKET": "/nonexistent", "WATCHDOG_USEC": "1000", "WATCHDOG_PID": "1"}
    assert Notifier(env).watchdog_interval_s is None


def test_without_systemd_everything_is_a_no_op() -> None:
    n = Notifier({})
    assert not n.enabled
    n.ready("x")
    n.watchdog()
