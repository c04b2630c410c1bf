"""What the daemon benchmarks share: a Mosquitto of their own, the emulator, a config, /proc.

The benchmarks run the real ``mocapd run`` as a subprocess, as a user would, and measure it
from the outside: CPU time and RSS from ``/proc/<pid>``, latency at a subscriber. The system
Mosquitto on 1883 is never used.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Broker:
    """Mosquitto on a free loopback port; ``stop`` and ``start`` keep the port."""

    def __init__(self, workdir: Path) -> None:
        self.port = free_port()
        self.conf = workdir / "mosquitto.conf"
        # Without set_tcp_nodelay, Nagle on the broker side meets the subscriber's delayed ACKs
        # and frames wait tens of milliseconds: the setting a low-latency deployment wants.
        self.conf.write_text(
            f"listener {self.port} 127.0.0.1\nallow_anonymous true\nset_tcp_nodelay true\n"
        )
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen(
            [MOSQUITTO, "-c", str(self.conf)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.port)) == 0:
                    return
            time.sleep(0.02)
        raise RuntimeError("mosquitto did not start")

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(10)
            self.proc = None


def mocapd(*args: str, **kw: object) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "mocapd", *args], **kw)  # type: ignore[call-overload,no-any-return]


def start_subscriber(script: str, broker_port: int) -> subprocess.Popen[str]:
    """A subscriber process running ``script`` (given the broker's port), once it has printed
    READY (subscribed): its stdout is a text pipe for the script's report."""
    sub = subprocess.Popen(
        [sys.executable, "-c", script, str(broker_port)],
        stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    assert sub.stdout is not None
    if sub.stdout.readline().strip() != "READY":
        sub.kill()
        raise RuntimeError("the subscriber did not start")
    return sub


def start_emulator(
    stations: int, rate: float, seed: int = 0, faults: tuple[str, ...] = ()
) -> tuple[subprocess.Popen[bytes], str]:
    """A looping emulated LIBERTY with ``stations`` sensors (``faults``: ``--fault`` values);
    returns it and its pty path."""
    proc = mocapd(
        "emulate", "--driver", "liberty", "--motion", "generated", "--loop",
        "--stations", ",".join(str(i) for i in range(1, stations + 1)),
        "--rate", f"{rate:g}", "--seed", str(seed),
        *(a for f in faults for a in ("--fault", f)),
        stdout=subprocess.PIPE, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert proc.stdout is not None
    path = proc.stdout.readline().decode().strip()
    if not path:
        raise RuntimeError("the emulator did not start")
    return proc, path


def write_config(path: Path, port: str, stations: int, rate: float, broker_port: int,
                 extra_mqtt: str = "") -> Path:  # fmt: skip
    """A LIBERTY config with ``stations`` stations in a chain, publishing to ``broker_port``."""
    ids = list(range(1, stations + 1))
    skeleton = ", ".join(f"{s}: {s - 1}" for s in ids[1:])
    path.write_text(
        f"tracker: {{name: bench, driver: liberty, port: {port}, rate_hz: {rate:g},"
        f" output: [2, 4, 8, 9, 1], stations: {ids}}}\n"
        f"skeleton: {{{skeleton}}}\n"
        "fill: {mode: hold}\n"
        f"mqtt: {{host: 127.0.0.1, port: {broker_port}, base_topic: mocap{extra_mqtt}}}\n"
    )
    return path


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of ``pid`` so far (fields 14 and 15 of /proc/<pid>/stat)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def rss_mb(pid: int) -> float:
    """Resident set size of ``pid`` in MB (/proc/<pid>/statm)."""
    with open(f"/proc/{pid}/statm") as f:
        return int(f.read().split()[1]) * PAGE / 1e6


@contextmanager
def workdir() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="mocapd-bench-") as d:
        yield Path(d)


def stop(proc: subprocess.Popen[bytes]) -> int:
    """SIGTERM, then wait; returns the exit status."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(15)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()
