"""Latency of ``mocapd run``: last byte of a frame written to the pty -> frame at a subscriber.

Usage: ``.venv/bin/python bench/daemon_latency.py [--seconds 30] [--stations 16] [--rate 240]``

This script is the device (``daemon_rig.play``): it holds the master side of a pty and answers
the daemon's set-up with the emulator's LIBERTY model (sans-I/O, in this process), then writes
each frame with one ``os.write`` at its due time and notes ``time.monotonic()`` right after it.
The daemon reads the slave side, as it would a USB-serial adapter, and publishes to a Mosquitto
of the benchmark's own; a subscriber in another process notes ``time.monotonic()`` (the same
system clock) when each frame arrives. Nothing is missing, so nothing is held. Goal: p50 under
0.3 ms, p99 under 1 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import time
import tty

import numpy as np
from daemon_rig import (
    SUBSCRIBER,
    Broker,
    mocapd,
    play,
    read_subscriber,
    start_subscriber,
    stop,
    workdir,
    write_config,
)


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
            frames = play(master, stations, args.rate, args.seconds)
            time.sleep(0.5)
        finally:
            status = stop(daemon)
            sub.send_signal(2)
            lines, _ = sub.communicate(timeout=10)
            broker.stop()
        if status != 0:
            raise SystemExit(f"mocapd run exited {status}: {daemon.stderr.read().decode()}")  # type: ignore[union-attr]
    written = {w.device_frame: w.t for w in frames}
    arrived, stats = read_subscriber(lines)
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
