"""What the daemon's live tests share: a Mosquitto of our own, a subscriber, processes, ptys.

The system Mosquitto on 1883 belongs to the machine, so each test starts its own broker on a
free loopback port, with persistence on, so that a subscriber's session (and the QoS 1 frames
queued for it) survives the broker being stopped and started again, the way a real deployment
with ``persistence true`` behaves. The subscriber is paho in its own thread: the tests stay
plain synchronous pytest, and the daemon under test runs as a real ``mocapd`` subprocess.
"""

from __future__ import annotations

import contextlib
import getpass
import json
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import paho.mqtt.client as mqtt
import pytest
import truth
from numpy.typing import NDArray

from mocapd.pipeline.wire import Entry, Frame, decode

MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
REPO = Path(__file__).resolve().parents[2]


def free_port() -> int:
    """A TCP port nobody listens on right now (the kernel's choice)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


SLACK = float(os.environ.get("MOCAPD_TEST_SLACK", "3"))
"""Factor on every wait's ceiling. A ceiling only says when to give up on an event that
should come (a passing test waits for the event, not the ceiling), and on a loaded 2-core
machine starting Python, numpy and the daemon alone can take ten seconds."""


def wait_for(predicate: Callable[[], bool], timeout: float, what: str) -> None:
    """Poll ``predicate`` until true; fail the test naming ``what`` after ``timeout`` s
    (times :data:`SLACK`)."""
    timeout *= SLACK
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)


class Broker:
    """One Mosquitto process on a fixed port, which a test may kill and start again."""

    def __init__(self, workdir: Path, extra: str = "") -> None:
        self.port = free_port()
        self.workdir = workdir
        self.conf = workdir / "mosquitto.conf"
        self.conf.write_text(
            f"listener {self.port} 127.0.0.1\n"
            f"{extra or 'allow_anonymous true'}\n"
            "persistence true\n"
            f"persistence_location {workdir}/\n"
            "max_queued_messages 100000\n"
            "log_dest stderr\n"
            # Started as root, Mosquitto would switch to its own user, which cannot write here.
            f"user {getpass.getuser()}\n"
        )
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        log = (self.workdir / "mosquitto.log").open("ab")
        self.proc = subprocess.Popen(
            [MOSQUITTO, "-c", str(self.conf)], stdout=log, stderr=log, cwd=self.workdir
        )
        wait_for(self._accepts, 10, f"mosquitto on port {self.port}")

    def _accepts(self) -> bool:
        assert self.proc is not None
        if self.proc.poll() is not None:
            pytest.fail(f"mosquitto exited with {self.proc.returncode}: see {self.workdir}")
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", self.port)) == 0

    def stop(self, sig: int = signal.SIGTERM) -> None:
        """Stop the broker (SIGTERM: it saves its sessions first; SIGKILL: it does not)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
            self.proc.wait(10)
        self.proc = None


@dataclass
class Received:
    topic: str
    payload: bytes
    retain: bool
    t: float
    """``time.monotonic()`` when paho handed the message over."""
    qos: int = 0
    """The QoS it was delivered at: the lower of the publisher's and the subscription's."""

    def json(self) -> Any:
        return json.loads(self.payload)


@dataclass
class Subscriber:
    """A paho client in a thread that records every message it gets, in order."""

    port: int
    topics: list[str]
    qos: int = 0
    client_id: str | None = None
    messages: list[Received] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        persistent = self.client_id is not None
        self.client = mqtt.Client(
            mqtt.CallbackAPIVersion.VERSION2,
            client_id=self.client_id or "",
            clean_session=not persistent,
        )
        self.client.reconnect_delay_set(min_delay=1, max_delay=1)
        self.client.on_connect = self._on_connect
        self.client.on_subscribe = self._on_subscribe
        self.client.on_message = self._on_message
        self._subscribed = threading.Event()

    def _on_connect(self, client: mqtt.Client, _u: Any, _f: Any, rc: Any, _p: Any) -> None:
        # Subscribe on every connect: after a broker restart without the session, nothing is.
        client.subscribe([(t, self.qos) for t in self.topics])

    def _on_subscribe(self, _c: mqtt.Client, _u: Any, _mid: Any, _rc: Any, _p: Any) -> None:
        self._subscribed.set()  # the SUBACK: from now on the broker sends what is published

    def _on_message(self, _c: mqtt.Client, _u: Any, msg: mqtt.MQTTMessage) -> None:
        r = Received(msg.topic, bytes(msg.payload), bool(msg.retain), time.monotonic(), msg.qos)
        with self.lock:
            self.messages.append(r)

    def start(self) -> Subscriber:
        self.client.connect("127.0.0.1", self.port, keepalive=10)
        self.client.loop_start()
        if not self._subscribed.wait(10 * SLACK):
            pytest.fail("subscriber did not connect and subscribe")
        return self

    def stop(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()

    def on(self, suffix: str) -> list[Received]:
        """Messages whose topic ends with ``suffix``, in arrival order."""
        with self.lock:
            return [m for m in self.messages if m.topic.endswith(suffix)]

    def payloads(self, suffix: str) -> list[bytes]:
        return [m.payload for m in self.on(suffix)]


def mocapd_cmd(*args: str) -> list[str]:
    """The real command line, run with the test's interpreter (the venv's)."""
    return [sys.executable, "-m", "mocapd", *args]


class Proc:
    """A ``mocapd`` subprocess whose stdout lines and stderr are collected by a thread."""

    def __init__(self, args: list[str], env: dict[str, str] | None = None) -> None:
        self.args = args
        self.proc = subprocess.Popen(
            args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
        )
        self.lines: list[str] = []
        self.stderr_chunks: list[bytes] = []
        self._threads = [
            threading.Thread(target=self._read_stdout, daemon=True),
            threading.Thread(target=self._read_stderr, daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _read_stdout(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            self.lines.append(raw.decode(errors="replace").rstrip("\n"))

    def _read_stderr(self) -> None:
        assert self.proc.stderr is not None
        while chunk := self.proc.stderr.read1(65536):
            self.stderr_chunks.append(chunk)

    @property
    def stderr(self) -> str:
        return b"".join(self.stderr_chunks).decode(errors="replace")

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)

    def wait(self, timeout: float = 20) -> int:
        try:
            rc = self.proc.wait(timeout * SLACK)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            pytest.fail(f"{self.args[3:]} did not exit within {timeout} s; stderr:\n{self.stderr}")
        for t in self._threads:
            t.join(5)
        return rc

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        for t in self._threads:
            t.join(5)


@contextlib.contextmanager
def bare_pty() -> Iterator[tuple[int, str]]:
    """A pty pair with nothing behind it: the master fd and the slave's path."""
    master, slave = os.openpty()
    path = os.ttyname(slave)
    try:
        yield master, path
    finally:
        os.close(slave)
        os.close(master)


def drain(fd: int, timeout: float) -> bytes:
    """Everything readable on ``fd`` within ``timeout`` s (what a daemon sent to a device)."""
    out = b""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        r, _, _ = select.select([fd], [], [], left)
        if not r:
            break
        try:
            out += os.read(fd, 4096)
        except OSError:
            break
    return out


class Emulator:
    """``mocapd emulate`` as a subprocess, behind a stable ``--link`` path (survives unplug).

    It plays for ``duration`` seconds from its own start, whenever the daemon asks it to
    stream; so the default is long, and a test closes it once it has seen the frames it waits
    for: a daemon that starts slowly on a loaded machine must not find the motion over.
    """

    def __init__(
        self,
        workdir: Path,
        *args: str,
        stations: str = "1,2,3",
        seed: int = 3,
        duration: float = 60.0,
        rate: float = 240.0,
        driver: str = "liberty",
    ) -> None:
        self.link = workdir / "tracker"
        self.fault_log = workdir / "faults.jsonl"
        self.duration = duration
        self.rate = rate
        self.seed = seed
        self.stations = tuple(int(s) for s in stations.split(","))
        self.proc = Proc(
            mocapd_cmd(
                "emulate", "--driver", driver, "--motion", "generated",
                "--stations", stations, "--rate", f"{rate:g}", "--seed", str(seed),
                "--duration", f"{duration:g}", "--link", str(self.link),
                "--fault-log", str(self.fault_log), *args,
            )
        )  # fmt: skip
        wait_for(
            lambda: bool(self.proc.lines) or self.proc.proc.poll() is not None,
            20,
            "the emulator's pty path",
        )
        if not self.proc.lines:
            pytest.fail(f"emulator did not start: {self.proc.stderr}")
        self.path = self.proc.lines[0]

    def faults(self) -> list[dict[str, Any]]:
        if not self.fault_log.exists():
            return []
        return [json.loads(line) for line in self.fault_log.read_text().splitlines()]

    def close(self) -> None:
        self.proc.signal(signal.SIGTERM)
        self.proc.wait(10)


def write_config(
    path: Path,
    port: str | Path,
    *,
    broker_port: int | None = None,
    name: str = "e2e",
    mode: str = "hold",
    extra_tracker: str = "",
    extra_mqtt: str = "",
    stations: str = "[1, 2, 3]",
) -> Path:
    """A daemon configuration for the emulated LIBERTY (with frame counter: seq = its count)."""
    text = (
        "tracker:\n"
        f"  name: {name}\n  driver: liberty\n  port: {port}\n  rate_hz: 240\n"
        f"  units: cm\n  output: [2, 4, 8, 9, 1]\n  stations: {stations}\n"
        # Silence is judged by the daemon's own clock: a daemon starved of CPU for half a
        # second on a loaded machine must not take that for a mute device.
        "  silence_timeout_s: 1.5\n  reopen_backoff_s: [0.1, 0.5]\n"
        f"{extra_tracker}"
        "skeleton: {2: 1, 3: 2}\n"
        # A generous hold bound: on a loaded CI machine a late fill must not turn into "lost".
        f"fill: {{mode: {mode}, max_gap_frames: 30, max_delay_s: 5.0}}\n"
    )
    if broker_port is not None:
        text += (
            f"mqtt:\n  host: 127.0.0.1\n  port: {broker_port}\n  base_topic: mocap\n"
            f"  stats_interval_s: 0.5\n  reconnect_backoff_s: [0.1, 0.5]\n{extra_mqtt}"
        )
    path.write_text(text)
    return path


def frames_of(sub: Subscriber) -> list[Frame]:
    """The decoded messages on the frames topic, in arrival order."""
    return [decode(p) for p in sub.payloads("/frames")]


def dropped_entries(faults: list[dict[str, Any]]) -> set[tuple[int, int]]:
    """(device frame, station) of every record the emulator did not send."""
    return {
        (f["device_frame"], s)
        for f in faults
        if f["fault"] in ("drop_frame", "drop_record")
        for s in f["stations"]
    }


def gap_runs(entries: set[tuple[int, int]]) -> list[list[tuple[int, int]]]:
    """The missing entries as runs of consecutive frames of one station."""
    runs: list[list[tuple[int, int]]] = []
    for seq, station in sorted(entries, key=lambda k: (k[1], k[0])):
        if runs and runs[-1][-1] == (seq - 1, station):
            runs[-1].append((seq, station))
        else:
            runs.append([(seq, station)])
    return runs


class MotionTruth:
    """What the emulated device was told to send: the seeded motion it plays, by device frame.

    The emulator plays ``generated_arm`` with its seed (the input, not a product output), and
    its fault log says which motion sample each faulted frame was, which puts every device
    frame count on the motion's clock. Values here are the motion's own: true positions (cm)
    and rotation matrices, and the float32 values the LIBERTY binary format carries of them.
    """

    def __init__(self, emu: Emulator) -> None:
        faults = [f for f in emu.faults() if "device_frame" in f]
        offsets = {f["motion_frame"] - f["device_frame"] for f in faults}
        assert len(offsets) == 1, f"motion sample and device frame not in step: {offsets}"
        self.offset = offsets.pop()
        self.stations = emu.stations
        self.positions, self.rotations = truth.arm_truth(
            emu.duration + 1.0, emu.rate, len(emu.stations), emu.seed
        )

    def at(self, seq: int, station: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(true position cm, true rotation matrix) of ``station`` in device frame ``seq``."""
        i, j = seq + self.offset, self.stations.index(station)
        return self.positions[i, j], self.rotations[i, j]

    def assert_sent(self, seq: int, entry: Entry) -> None:
        """A measured entry is what the device sent (float32), to the wire's last decimal."""
        pos, rot = self.at(seq, entry.id)
        assert entry.pos is not None and entry.euler is not None and entry.quat is not None
        want = truth.float32(pos)
        tol = truth.wire_tolerance(want, truth.POSITION_DECIMALS["cm"])
        assert np.all(np.abs(np.subtract(entry.pos, want)) <= tol), (seq, entry, want)
        eul = truth.float32(truth.euler_from_matrix(rot))
        tol = truth.wire_tolerance(eul, truth.ANGLE_DECIMALS)
        assert np.all(np.abs(truth.angle_diff_deg(entry.euler, eul)) <= tol), (seq, entry, eul)
        q = truth.quat_from_euler(eul)
        assert np.abs(np.subtract(entry.quat, q)).max() <= QUAT_TOL, (seq, entry, q)

    def assert_near(self, seq: int, entry: Entry, cm: float, deg: float) -> None:
        """A fill or prediction: within ``cm`` and ``deg`` of the true motion, with a quaternion
        that is the rotation of its own Euler angles."""
        pos, rot = self.at(seq, entry.id)
        assert entry.pos is not None and entry.euler is not None and entry.quat is not None
        err_cm = float(np.abs(np.subtract(entry.pos, pos)).max())
        err_deg = float(truth.rotation_angle_deg(truth.matrix_from_euler(entry.euler), rot))
        assert err_cm <= cm and err_deg <= deg, (seq, entry, err_cm, err_deg)
        q = truth.quat_from_euler(np.array(entry.euler))
        assert np.abs(np.subtract(entry.quat, q)).max() <= QUAT_TOL, (seq, entry, q)


QUAT_TOL = 0.5e-6 + 1e-6
"""Half the quaternion's last decimal, plus what 4-decimal Euler angles change of it."""
