"""CPU use of ``mocapd run`` at a LIBERTY's full rate: 16 stations x 240 Hz, to MQTT.

Usage: ``.venv/bin/python bench/daemon_cpu.py [--seconds 60] [--stations 16] [--rate 240]
[--fault KIND=VALUE ...]`` (the emulator's faults, e.g. ``--fault drop_frame=0.01``)

The emulator streams on a pty, the daemon reads it, fills and publishes to a Mosquitto of its
own (nobody subscribed: the broker drops the frames, as for an idle deployment; the publish
work in the daemon is the same). After a warm-up, CPU time is read from /proc/<pid>/stat at
the start and end of the window; the result is per cent of one core. Goal: under 2 %.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time

from daemon_rig import Broker, cpu_seconds, mocapd, start_emulator, stop, workdir, write_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="measurement window (60)")
    ap.add_argument("--warmup", type=float, default=5.0, help="seconds before measuring (5)")
    ap.add_argument("--stations", type=int, default=16)
    ap.add_argument("--rate", type=float, default=240.0)
    ap.add_argument("--fault", action="append", default=[], help="emulator fault (repeatable)")
    args = ap.parse_args()
    with workdir() as d:
        broker = Broker(d)
        broker.start()
        emu, pty = start_emulator(args.stations, args.rate, faults=tuple(args.fault))
        cfg = write_config(d / "bench.yaml", pty, args.stations, args.rate, broker.port,
                           ", stats_interval_s: 5")  # fmt: skip
        daemon = mocapd("run", "-c", str(cfg), stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
        try:
            time.sleep(args.warmup)
            if daemon.poll() is not None:
                raise SystemExit(f"mocapd run exited: {daemon.stderr.read().decode()}")  # type: ignore[union-attr]
            c0, e0, t0 = cpu_seconds(daemon.pid), cpu_seconds(emu.pid), time.monotonic()
            time.sleep(args.seconds)
            c1, e1, t1 = cpu_seconds(daemon.pid), cpu_seconds(emu.pid), time.monotonic()
        finally:
            stop(daemon)
            stop(emu)
            broker.stop()
        wall = t1 - t0
        result = {
            "stations": args.stations,
            "rate_hz": args.rate,
            "records_per_s": args.stations * args.rate,
            "faults": args.fault,
            "window_s": round(wall, 1),
            "daemon_cpu_percent_of_one_core": round(100 * (c1 - c0) / wall, 2),
            "emulator_cpu_percent_of_one_core": round(100 * (e1 - e0) / wall, 2),
            "goal_percent": 2.0,
        }
        print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
