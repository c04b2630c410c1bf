"""Latency of ``mocapd run``: last byte of a frame written to the pty -> frame at a subscriber.

Usage: ``.venv/bin/python bench/daemon_latency.py [--seconds 30] [--stations 16] [--rate 240]``

This script is the device: it holds the master side of a pty and answers the daemon's set-up
with the emulator's LIBERTY model (sans-I/O, in this process), then writes each frame with one
``os.write`` at its due time and notes ``time.monotonic()`` right after it. The daemon reads
the slave side, as it would a USB-serial adapter, and publishes to a Mosquitto of the
benchmark's own; a subscriber in another process notes ``time.monotonic()`` (the same system
clock) when each frame arrives. Nothing is missing, so nothing is held. Goal: p50 under
0.3 ms, p99 under 1 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import subprocess
import time
import tty

import numpy as np
from daemon_rig import Broker, mocapd, start_subscriber, stop, workdir, write_config

from mocapd.emulator.device import MotionSamples
from mocapd.emulator.models import make_device
from mocapd.emulator.motion import generated_arm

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


def play(master: int, stations: tuple[int, ...], rate: float, seconds: float) -> dict[int, float]:
    """Be the device for ``seconds`` of streaming; returns device frame -> write time."""
    motion = generated_arm(seconds=20.0, rate_hz=rate, n_stations=len(stations), seed=0)
    samples = MotionSamples(motion, stations, loop=True)
    device = make_device("liberty", None, stations, samples, time.monotonic(), rate)
    written: dict[int, float] = {}
    end: float | None = None
    while end is None or time.monotonic() < end:
        due = device.next_due()
        now = time.monotonic()
        timeout = 0.05 if due is None else max(0.0, due - now)
        ready, _, _ = select.select([master], [], [], timeout)
        now = time.monotonic()
        if ready:
            reply = device.receive(os.read(master, 4096), now)
            if reply:
                os.write(master, reply)
        due = device.next_due()
        if due is not None and now >= due:
            frame = device.frame(now, frozenset())
            if frame is None:
                break
            os.write(master, b"".join(r.data for r in frame.records))
            written[frame.device_frame] = time.monotonic()
            if end is None:
                end = now + seconds
    return written


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="seconds of streaming (30)")
    ap.add_argument("--stations", type=int, default=16)
    ap.add_argument("--rate", type=float, default=240.0)
    args = ap.parse_args()
    stations = tuple(range(1, args.stations + 1))
    master, slave = os.openpty()
    tty.setraw(slave)
    with workdir() as d:
        broker = Broker(d)
        broker.start()
        sub = start_subscriber(SUBSCRIBER, broker.port)
        assert sub.stdout is not None
        cfg = write_config(d / "bench.yaml", os.ttyname(slave), args.stations, args.rate,
                           broker.port, ", stats_interval_s: 1")  # fmt: skip
        daemon = mocapd("run", "-c", str(cfg), stdin=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            written = play(master, stations, args.rate, args.seconds)
            time.sleep(0.5)
        finally:
            status = stop(daemon)
            sub.send_signal(2)
            lines, _ = sub.communicate(timeout=10)
            broker.stop()
        if status != 0:
            raise SystemExit(f"mocapd run exited {status}: {daemon.stderr.read().decode()}")  # type: ignore[union-attr]
    arrived: dict[int, float] = {}
    stats = []
    for line in lines.splitlines():
        if line.startswith("STATS "):
            stats.append(json.loads(line[6:]))
        elif line:
            seq, t = line.split()
            arrived.setdefault(int(seq), float(t))
    skip = int(args.rate)  # the first second: start-up
    keys = sorted(k for k in written if k in arrived)[skip:]
    lat = np.array([arrived[k] - written[k] for k in keys]) * 1e3
    internal = [s["latency_ms"] for s in stats if s["latency_ms"].get("n")]
    print(json.dumps({
        "stations": args.stations,
        "rate_hz": args.rate,
        "frames_written": len(written),
        "frames_measured": len(lat),
        "frames_missing_at_subscriber": len([k for k in written if k not in arrived]),
        "pty_to_subscriber_ms": {
            "p50": round(float(np.percentile(lat, 50)), 3),
            "p90": round(float(np.percentile(lat, 90)), 3),
            "p99": round(float(np.percentile(lat, 99)), 3),
            "max": round(float(lat.max()), 3),
        },
        "daemon_receive_to_publish_ms_last_interval": internal[-1] if internal else None,
        "goal_ms": {"p50": 0.3, "p99": 1.0},
    }, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
