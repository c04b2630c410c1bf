"""mocapd beside VRPN's ``vrpn_server``: the same LIBERTY, read by one and then the other.

Usage: ``.venv/bin/python bench/vrpn_beside.py --vrpn-git DIR [--build DIR] [--pairs 3]
[--seconds 20] [--stations 16] [--rate 240] [--fault KIND=VALUE ...] [--client c|python]``

``DIR`` is a git directory of https://github.com/vrpn/vrpn (a clone, or the tool library's
``fetch`` of ``github:vrpn/vrpn``). Its HEAD is unpacked into ``--build`` (default: a temporary
folder, deleted afterwards; a kept one is reused), patched to 16 stations
(``vrpn_LIBERTY_MAX_STATIONS`` and the 8 that ``vrpn_Generic_server_object.C`` passes), and
``vrpn_server`` and the client library are built there with CMake; ``vrpn_latency_client.C``
(next to this script) is compiled with g++ against that build. Nothing of VRPN goes into this
repository.

The two daemons take turns, ``--pairs`` times: VRPN (``vrpn_server`` at its defaults, with
``vrpn_latency_client`` as its client) and ``mocapd run`` (to a Mosquitto of its own, one
subscriber: ``mqtt_latency_client.c``, compiled with gcc, so that both clients are C, or with
``--client python`` paho in a Python process). In each window this script is the device
(``daemon_rig.play``: the emulator's LIBERTY model on a fresh pty, the motion and ``--fault``
values the same for both), noting ``time.monotonic()`` right after the last byte of each frame
is written; its thread runs at SCHED_FIFO where allowed, so that no daemon woken by the write
runs before the note. Each window starts once the daemon streams (VRPN's reset sleeps about
15 s) and lasts ``--seconds``.

It prints, per window and per pair: daemon CPU (% of one core, from /proc/<pid>/stat) and RSS;
latency, from a frame's last byte written to the frame at the client (CLOCK_MONOTONIC on both
sides), p50 and p99 over the frames written in the window and not held; and mocapd's over
VRPN's. Then the latencies of all windows pooled. For mocapd a frame is at the client when the
subscriber has its message (matched by ``seq``, the device frame counter); for VRPN when the
client has the report of its last station (a report is of the frame nearest in time with its
sensor and position, which differs in every frame of the motion). Held: a frame a fault hit or
where the motion jumps back, the frame after it (the gap's closing frame) and the
``fill.lookahead_frames`` after that, which mocapd holds until the gap is filled; the last of
them completes the look-ahead and goes out after the fill (VRPN never has the whole of a frame
a fault hit).
"""

from __future__ import annotations

import argparse
import bisect
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
import tty
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from daemon_rig import (
    SUBSCRIBER,
    Broker,
    Written,
    c_subscriber,
    cpu_seconds,
    held_frames,
    mocapd,
    motion_samples,
    play,
    read_subscriber,
    rss_mb,
    start_subscriber,
    stop,
    write_config,
)

from mocapd.config import load_config

CLIENT_SOURCE = Path(__file__).with_name("vrpn_latency_client.C")
INCHES_TO_METERS = 2.54 / 100.0
"""As ``vrpn_Tracker_Liberty.C`` scales the float32 inches of a record."""

PATCHES = {
    "vrpn_Tracker_Liberty.h": ("vrpn_LIBERTY_MAX_STATIONS = 8;", "vrpn_LIBERTY_MAX_STATIONS = 16;"),
    "server_src/vrpn_Generic_server_object.C": (", 0, 8, rcmd", ", 0, 16, rcmd"),
}


def build(git_dir: Path, where: Path) -> tuple[Path, Path]:
    """Unpack, patch and build; returns the paths of vrpn_server and vrpn_latency_client."""
    src, out = where / "src", where / "build"
    if not (src / "CMakeLists.txt").exists():
        src.mkdir(parents=True, exist_ok=True)
        archive = where / "vrpn.tar"
        with archive.open("wb") as f:
            subprocess.run(["git", f"--git-dir={git_dir}", "archive", "HEAD"], stdout=f,
                           check=True)  # fmt: skip
        with tarfile.open(archive) as t:
            t.extractall(src, filter="data")
        for name, (old, new) in PATCHES.items():
            path = src / name
            text = path.read_text()
            if old not in text:
                raise SystemExit(f"{name}: {old!r} not found; VRPN changed, patch by hand")
            path.write_text(text.replace(old, new))
    subprocess.run(["cmake", "-S", str(src), "-B", str(out), "-DCMAKE_BUILD_TYPE=Release",
                    "-DVRPN_BUILD_JAVA=OFF", "-DVRPN_BUILD_PYTHON=OFF",
                    "-DVRPN_BUILD_PYTHON_HANDCODED_3X=OFF", "-DVRPN_USE_HID=OFF",
                    "-DVRPN_BUILD_SERVER_LIBRARY=ON", "-DVRPN_BUILD_CLIENT_LIBRARY=ON"],
                   check=True, stdout=subprocess.DEVNULL)  # fmt: skip
    subprocess.run(["nice", "cmake", "--build", str(out), "-j2", "--target", "vrpn_server",
                    "vrpn", "quat"], check=True, stdout=subprocess.DEVNULL)  # fmt: skip
    server = next(p for p in out.rglob("vrpn_server") if p.is_file())
    client = where / "vrpn_latency_client"
    if not client.exists() or client.stat().st_mtime < CLIENT_SOURCE.stat().st_mtime:
        subprocess.run(["g++", "-O2", "-std=c++11", f"-I{src}", f"-I{out}", "-o", str(client),
                        str(CLIENT_SOURCE), str(out / "libvrpn.a"),
                        str(next(out.rglob("libquat.a"))), "-lpthread"], check=True)  # fmt: skip
    return server, client


def wait_streaming(pid: int, settle_s: float) -> None:
    """Until the process has used CPU steadily for a second (it streams), at most ``settle_s``."""
    deadline = time.monotonic() + settle_s
    while time.monotonic() < deadline:
        c0 = cpu_seconds(pid)
        time.sleep(1.0)
        if cpu_seconds(pid) - c0 > 0.005:
            return


def window(pid: int, seconds: float) -> dict[str, Any]:
    c0, t0 = cpu_seconds(pid), time.monotonic()
    time.sleep(seconds)
    c1, t1 = cpu_seconds(pid), time.monotonic()
    return {"cpu_percent": round(100 * (c1 - c0) / (t1 - t0), 2), "rss_mb": round(rss_mb(pid), 1),
            "t": (t0, t1)}  # fmt: skip


class Device:
    """:func:`daemon_rig.play` on a fresh pty, in a thread, until :meth:`close`."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.written: list[Written] = []
        self.policy = ""
        self._until = threading.Event()
        stations = tuple(range(1, args.stations + 1))

        def run() -> None:
            # Real-time priority, so that no other process runs between a frame's write and
            # the note of its time (on a busy machine the daemon, woken by the write, could).
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
                self.policy = "SCHED_FIFO"
            except OSError:
                self.policy = "SCHED_OTHER"
            self.written = play(self.master, stations, args.rate, until=self._until,
                                faults=args.fault)  # fmt: skip

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def close(self) -> list[Written]:
        self._until.set()
        self._thread.join(10)
        os.close(self.master)
        os.close(self.slave)
        return self.written


def percentiles(lat: Sequence[float], missing: int) -> dict[str, Any]:
    a = np.array(lat) * 1e3
    if not len(a):
        return {"frames": 0, "frames_not_at_client": missing}
    return {"frames": len(a), "frames_not_at_client": missing,
            "p50_ms": round(float(np.percentile(a, 50)), 3),
            "p99_ms": round(float(np.percentile(a, 99)), 3),
            "max_ms": round(float(a.max()), 3)}  # fmt: skip


def measured(written: Sequence[Written], t: tuple[float, float], lookahead: int) -> list[Written]:
    """The frames written in the window ``t`` and not held."""
    held = held_frames(written, lookahead)
    return [w for w in written if t[0] <= w.t <= t[1] and w.index not in held]


Counts = dict[str, int]


def vrpn_latency(
    written: Sequence[Written],
    lines: str,
    args: argparse.Namespace,
    t: tuple[float, float],
    lookahead: int,
) -> tuple[list[float], int, Counts]:
    """Latencies (s) of the frames measured, how many of them VRPN's client never had whole,
    and the counts of reports. A report is of the frame nearest in time that has its sensor
    and position."""
    stations = tuple(range(1, args.stations + 1))
    samples = motion_samples(stations, args.rate)
    metres = np.float32(samples.positions_cm * (1.0 / 2.54)).astype(np.float64) * INCHES_TO_METERS
    frames: dict[tuple[int, float, float, float], list[tuple[float, int]]] = {}
    for k, w in enumerate(written):
        if not w.faulted:
            for s, p in enumerate(metres[w.motion_frame].tolist()):
                frames.setdefault((s, *p), []).append((w.t, k))
    arrived: dict[int, dict[int, float]] = {}  # frame -> sensor -> first arrival
    counts = {"reports": 0, "reports_of_a_frame": 0, "reports_before_the_write": 0}
    for line in lines.splitlines():
        if not line.startswith("R "):
            continue  # the library's own messages
        sensor, x, y, z, at = line[2:].split()
        counts["reports"] += 1
        sent = frames.get((int(sensor), float(x), float(y), float(z)))
        if not sent:
            continue
        i = bisect.bisect_right(sent, (float(at), len(written)))
        if i == len(sent) or (i > 0 and float(at) - sent[i - 1][0] < sent[i][0] - float(at)):
            i -= 1  # the nearest in time: each position comes once a loop of the motion
        counts["reports_of_a_frame"] += 1
        if float(at) < sent[i][0]:
            counts["reports_before_the_write"] += 1
        arrived.setdefault(sent[i][1], {}).setdefault(int(sensor), float(at))
    index = {id(w): k for k, w in enumerate(written)}
    lat, missing = [], 0
    for w in measured(written, t, lookahead):
        got = arrived.get(index[id(w)], {})
        if len(got) < args.stations:
            missing += 1
        else:
            lat.append(max(got.values()) - w.t)
    return lat, missing, counts


def mocapd_latency(written: Sequence[Written], lines: str, t: tuple[float, float],
                   lookahead: int) -> tuple[list[float], int]:  # fmt: skip
    arrived, _ = read_subscriber(lines)
    lat, missing = [], 0
    for w in measured(written, t, lookahead):
        if w.device_frame in arrived:
            lat.append(arrived[w.device_frame] - w.t)
        else:
            missing += 1
    return lat, missing


def run_vrpn(server: Path, client: Path, d: Path, args: argparse.Namespace,
             lookahead: int) -> tuple[dict[str, Any], list[float]]:  # fmt: skip
    device = Device(args)
    cfg = d / "vrpn.cfg"
    cfg.write_text(f"vrpn_Tracker_Liberty Tracker0 {device.path} 115200\n")
    port = str(3883 + os.getpid() % 1000)
    proc = subprocess.Popen([str(server), "-f", str(cfg), port], cwd=d,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    viewer = subprocess.Popen([str(client), f"Tracker0@localhost:{port}"], text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)  # fmt: skip
    lines = ""
    try:
        time.sleep(15.0)  # VRPN's reset: 2 s after each of its characters, then more
        wait_streaming(proc.pid, 30.0)
        result = window(proc.pid, args.seconds)
        time.sleep(0.5)  # the last frames of the window reach the client
    finally:
        viewer.terminate()
        lines, _ = viewer.communicate(timeout=30)
        proc.terminate()
        proc.wait()
        written = device.close()
    lat, missing, counts = vrpn_latency(written, lines, args, result.pop("t"), lookahead)
    result["latency"] = {**percentiles(lat, missing), **counts}
    result["device_thread"] = device.policy
    return result, lat


def run_mocapd(d: Path, broker: Broker, args: argparse.Namespace, lookahead: int,
               subscriber: str | Path) -> tuple[dict[str, Any], list[float]]:  # fmt: skip
    device = Device(args)
    cfg = write_config(d / "mocapd.yaml", device.path, args.stations, args.rate, broker.port)
    sub = start_subscriber(subscriber, broker.port)
    log = d / "mocapd.log"
    with log.open("wb") as err:
        proc = mocapd("run", "-c", str(cfg), stdin=subprocess.DEVNULL, stderr=err)
    try:
        time.sleep(2.0)
        wait_streaming(proc.pid, 20.0)
        result = window(proc.pid, args.seconds)
        time.sleep(0.5)
        if proc.poll() is not None:  # a window of a daemon that is gone measures nothing
            tail = log.read_text(errors="replace")[-2000:]
            raise SystemExit(f"mocapd run exited with {proc.returncode} in the window:\n{tail}")
    finally:
        stop(proc)
        sub.send_signal(2)
        lines, _ = sub.communicate(timeout=30)
        written = device.close()
    lat, missing = mocapd_latency(written, lines, result.pop("t"), lookahead)
    early = sum(1 for x in lat if x < 0)
    result["latency"] = {**percentiles(lat, missing), "frames_before_the_write": early}
    result["device_thread"] = device.policy
    return result, lat


def ratio(a: float | None, b: float | None) -> float | None:
    return round(a / b, 2) if a is not None and b else None


def ratios(m: dict[str, Any], v: dict[str, Any]) -> dict[str, float | None]:
    return {k: ratio(m.get(f"{k}_ms"), v.get(f"{k}_ms")) for k in ("p50", "p99")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vrpn-git", type=Path, required=True)
    ap.add_argument("--build", type=Path, help="keep the VRPN build here (default: temporary)")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--stations", type=int, default=16)
    ap.add_argument("--rate", type=float, default=240.0)
    ap.add_argument("--fault", action="append", default=[], help="emulator fault (repeatable)")
    ap.add_argument("--client", choices=("c", "python"), default="c",
                    help="mocapd's subscriber: C (mqtt_latency_client.c, as VRPN's client is"
                         " C++; default) or Python (paho)")  # fmt: skip
    args = ap.parse_args()
    started = {"nproc": os.cpu_count(), "loadavg": os.getloadavg()}
    lane = importlib.util.find_spec("mocapd.fastpath._lane") is not None
    if not lane:
        print("warning: mocapd's steady lane is not built (python setup.py build_ext --inplace):"
              " mocapd's figures are its pure-Python path's", file=sys.stderr)  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="mocapd-vrpn-") as tmp:
        d = Path(tmp)
        server, client = build(args.vrpn_git.resolve(), (args.build or d / "vrpn").resolve())
        subscriber = c_subscriber(client.parent) if args.client == "c" else SUBSCRIBER
        probe = write_config(d / "probe.yaml", "/dev/null", args.stations, args.rate, 1883)
        lookahead = load_config(probe).fill.lookahead_frames
        broker = Broker(d)
        broker.start()
        pairs = []
        pooled: dict[str, list[float]] = {"vrpn": [], "mocapd": []}
        try:
            for _ in range(args.pairs):
                v, v_lat = run_vrpn(server, client, d, args, lookahead)
                m, m_lat = run_mocapd(d, broker, args, lookahead, subscriber)
                pooled["vrpn"] += v_lat
                pooled["mocapd"] += m_lat
                pairs.append({"vrpn": v, "mocapd": m,
                              "cpu_ratio": ratio(m["cpu_percent"], v["cpu_percent"]),
                              "latency_ratio": ratios(m["latency"], v["latency"])})  # fmt: skip
        finally:
            broker.stop()
    cpu = [p["cpu_ratio"] for p in pairs if p["cpu_ratio"] is not None]
    lat = {k: percentiles(x, 0) for k, x in pooled.items()}
    for x in lat.values():
        del x["frames_not_at_client"]
    print(json.dumps({"stations": args.stations, "rate_hz": args.rate, "faults": args.fault,
                      "seconds": args.seconds, "lookahead_frames": lookahead, "machine": started,
                      "mocapd_steady_lane_built": lane,
                      "pairs": pairs,
                      "cpu_ratio_median": statistics.median(cpu) if cpu else None,
                      "latency_pooled": {**lat, "ratio": ratios(lat["mocapd"], lat["vrpn"])}},
                     indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
