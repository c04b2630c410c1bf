"""What the daemon benchmarks share: a Mosquitto of their own, the emulator, a config, /proc,
the device played in-process, a frame subscriber.

The benchmarks run the real ``mocapd run`` as a subprocess, as a user would, and measure it
from the outside: CPU time and RSS from ``/proc/<pid>``, latency at a subscriber. The system
Mosquitto on 1883 is never used.

For latency the benchmark is the device itself (:func:`play`): it holds the master side of a
pty, answers the host's set-up with the emulator's LIBERTY model (sans-I/O, in this process),
writes each frame with one ``os.write`` at its due time and notes ``time.monotonic()`` right
after it. A reader in another process notes the same clock (CLOCK_MONOTONIC) on arrival.
"""

from __future__ import annotations

import json
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mocapd.emulator.device import MotionSamples
from mocapd.emulator.faults import FaultInjector, parse_faults
from mocapd.emulator.models import make_device
from mocapd.emulator.motion import generated_arm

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


SUBSCRIBER = r"""
import re, sys, time
import paho.mqtt.client as mqtt
seq = re.compile(rb'"seq":(\d+)')
got = []  # kept in memory: writing to the pipe now could block and delay the reads
def on_message(c, u, m):
    t = time.monotonic()
    if m.topic.endswith("/frames"):
        got.append(f"{seq.search(m.payload).group(1).decode()} {t!r}")
    else:
        got.append("STATS " + m.payload.decode())
def on_connect(c, u, f, rc, p):
    c.subscribe([("mocap/bench/frames", 0), ("mocap/bench/stats", 0)])
    print("READY", flush=True)
c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
c.on_message, c.on_connect = on_message, on_connect
c.connect("127.0.0.1", int(sys.argv[1]))
try:
    c.loop_forever()
except KeyboardInterrupt:
    print("\n".join(got), flush=True)
"""
"""A subscriber of ``mocap/bench/frames`` and ``/stats`` (for :func:`start_subscriber`): on
SIGINT it prints ``SEQ T_MONOTONIC`` per frame and ``STATS {json}`` per statistics message."""


def read_subscriber(lines: str) -> tuple[dict[int, float], list[dict[str, Any]]]:
    """The subscriber's report: ``seq`` -> first arrival, and the statistics messages."""
    arrived: dict[int, float] = {}
    stats = []
    for line in lines.splitlines():
        if line.startswith("STATS "):
            stats.append(json.loads(line[6:]))
        elif line:
            seq, t = line.split()
            arrived.setdefault(int(seq), float(t))
    return arrived, stats


C_SUBSCRIBER_SOURCE = Path(__file__).with_name("mqtt_latency_client.c")
"""The same subscriber in C (what :data:`SUBSCRIBER` prints), for a client that costs no
more than VRPN's C++ one."""


def c_subscriber(where: Path) -> Path:
    """:data:`C_SUBSCRIBER_SOURCE` compiled into ``where`` (again only when the source is newer)."""
    exe = where / "mqtt_latency_client"
    if not exe.exists() or exe.stat().st_mtime < C_SUBSCRIBER_SOURCE.stat().st_mtime:
        subprocess.run(["gcc", "-O2", "-o", str(exe), str(C_SUBSCRIBER_SOURCE)], check=True)
    return exe


def start_subscriber(script: str | Path, broker_port: int) -> subprocess.Popen[str]:
    """A subscriber process running ``script`` (Python source, or the path of an executable
    such as :func:`c_subscriber`'s; given the broker's port), once it has printed READY
    (subscribed): its stdout is a text pipe for the script's report."""
    cmd = [str(script)] if isinstance(script, Path) else [sys.executable, "-c", script]
    sub = subprocess.Popen(
        [*cmd, str(broker_port)],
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


MOTION_SECONDS = 60.0
"""The played motion loops after this; each station's position differs in every frame of it.
Longer than a benchmark's window, so that no window holds the loop's seam: the jump back to the
first pose, which the daemon takes as a glitch on some stations and holds frames to fill."""


def motion_samples(stations: tuple[int, ...], rate: float) -> MotionSamples:
    """What :func:`play` plays: the generated arm, looping, one motion station per station."""
    motion = generated_arm(seconds=MOTION_SECONDS, rate_hz=rate, n_stations=len(stations), seed=0)
    return MotionSamples(motion, stations, loop=True)


@dataclass
class Written:
    """One frame the device streamed."""

    index: int
    """Frames streamed since ``C`` (what fault schedules count)."""
    device_frame: int
    """The device's frame counter (item 9; the daemon's ``seq``)."""
    motion_frame: int
    """The sample of :func:`motion_samples` it shows."""
    t: float
    """``time.monotonic()`` right after its last byte was written."""
    faulted: bool
    """A fault hit it (dropped, cut short, ...): the bytes written are not the frame."""


def play(
    master: int,
    stations: tuple[int, ...],
    rate: float,
    seconds: float | None = None,
    until: threading.Event | None = None,
    faults: Sequence[str] = (),
    seed: int = 0,
) -> list[Written]:
    """Be the device on the pty ``master`` until ``seconds`` of streaming have passed or
    ``until`` is set; returns the frames streamed, in order.

    ``faults`` are the emulator's ``--fault`` values (``unplug`` excepted); a stall stops
    everything, command answers too, for its length, then the frames due come in a burst.
    """
    samples = motion_samples(stations, rate)
    log: list[dict[str, Any]] = []
    device = make_device("liberty", None, stations, samples, time.monotonic(), rate)
    injector = FaultInjector(parse_faults(faults), seed, log.append)
    written: list[Written] = []
    end: float | None = None
    while (end is None or time.monotonic() < end) and not (until and until.is_set()):
        due = device.next_due()
        now = time.monotonic()
        timeout = 0.05 if due is None else min(0.05, max(0.0, due - now))
        ready, _, _ = select.select([master], [], [], timeout)
        now = time.monotonic()
        if ready:
            reply = device.receive(os.read(master, 4096), now)
            if reply:
                os.write(master, reply)
        due = device.next_due()
        if due is None or now < due:
            continue
        n = len(log)
        out_of_range = injector.out_of_range(device.stream_index, device.stations)
        frame = device.frame(now, out_of_range)
        if frame is None:
            break
        out = injector.apply(frame)
        if out.data:
            os.write(master, out.data)
        t = time.monotonic()
        hit = len(log) > n or bool(out_of_range)
        written.append(Written(frame.index, frame.device_frame, frame.motion_frame, t, hit))
        if out.unplug:
            raise SystemExit("play: the unplug fault is not supported")
        if out.reset:
            device.reset_clock(now)
        if out.stall_s > 0:
            time.sleep(out.stall_s)
        if end is None and seconds is not None:
            end = now + seconds
    return written


def held_frames(written: Sequence[Written], lookahead: int) -> set[int]:
    """Stream indices of the frames a daemon in hold mode holds: each faulted frame and each
    frame where the motion jumps back (its loop's seam, or a clock reset: a glitch), the frame
    after it (the gap's closing frame) and the ``lookahead`` after that. A gap is filled when
    the last of these comes, and that frame goes out after the fill, with the gap's frames."""
    held: set[int] = set()
    previous = -1
    for w in written:
        if w.faulted or w.motion_frame < previous:
            held.update(range(w.index, w.index + lookahead + 2))
        previous = w.motion_frame
    return held
