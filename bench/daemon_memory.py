"""Memory of ``mocapd run`` over a long run at full rate, with the broker down for a while.

Usage: ``.venv/bin/python bench/daemon_memory.py [--seconds 1800] [--outage 300] [--stations 16]
[--fault KIND=VALUE ...]``

The emulator streams 16 stations at 240 Hz; the daemon publishes to a Mosquitto of the
benchmark's own, which is stopped for ``--outage`` seconds in the middle of the run (the
daemon keeps reading and queues at most ``mqtt.queue_size`` frames). RSS is read from
/proc/<pid>/statm every ``--every`` seconds. Goals: peak under 100 MB, and flat: the RSS at the
end is not above the RSS after the warm-up by more than the queue can explain. ``--fault``: the
emulator's faults (repeatable), for the memory a damaged stream's fills keep; ``--outage 0``:
the broker stays up.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time

from daemon_rig import Broker, mocapd, rss_mb, start_emulator, stop, workdir, write_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=1800.0, help="length of the run (1800)")
    ap.add_argument("--outage", type=float, default=300.0, help="broker down this long (300)")
    ap.add_argument("--warmup", type=float, default=10.0, help="seconds before the baseline")
    ap.add_argument("--every", type=float, default=1.0, help="sampling period (1 s)")
    ap.add_argument("--stations", type=int, default=16)
    ap.add_argument("--rate", type=float, default=240.0)
    ap.add_argument("--fault", action="append", default=[], help="emulator fault (repeatable)")
    args = ap.parse_args()
    outage_from = (args.seconds - args.outage) / 2
    samples: list[tuple[float, float, str]] = []
    with workdir() as d:
        broker = Broker(d)
        broker.start()
        emu, pty = start_emulator(args.stations, args.rate, faults=tuple(args.fault))
        cfg = write_config(d / "bench.yaml", pty, args.stations, args.rate, broker.port,
                           ", reconnect_backoff_s: [0.5, 5]")  # fmt: skip
        daemon = mocapd("run", "-c", str(cfg), stdin=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL)  # fmt: skip
        t0 = time.monotonic()
        phase = "up"
        try:
            while (t := time.monotonic() - t0) < args.seconds:
                if phase == "up" and t >= outage_from and args.outage > 0:
                    broker.stop()
                    phase = "down"
                elif phase == "down" and t >= outage_from + args.outage:
                    broker.start()
                    phase = "up again"
                if daemon.poll() is not None:
                    raise SystemExit(f"mocapd run exited with {daemon.returncode}")
                samples.append((t, rss_mb(daemon.pid), phase))
                time.sleep(args.every)
        finally:
            status = stop(daemon)
            stop(emu)
            broker.stop()

    def mean(rows: list[tuple[float, float, str]]) -> float:
        return round(sum(r[1] for r in rows) / len(rows), 2) if rows else float("nan")

    steady = [s for s in samples if s[0] >= args.warmup]
    n = max(1, len(steady) // 10)
    print(json.dumps({
        "stations": args.stations,
        "rate_hz": args.rate,
        "run_s": args.seconds,
        "faults": args.fault,
        "broker_down_s": [round(outage_from, 1), round(outage_from + args.outage, 1)],
        "exit_status": status,
        "rss_mb": {
            "peak": round(max(s[1] for s in samples), 2),
            "first_tenth_mean": mean(steady[:n]),
            "before_outage_mean": mean([s for s in steady if s[2] == "up"][-n:]),
            "last_tenth_mean": mean(steady[-n:]),
            "broker_down_mean": mean([s for s in steady if s[2] == "down"]),
            "broker_down_max": round(max((s[1] for s in steady if s[2] == "down"), default=0), 2),
            "after_outage_max": round(
                max((s[1] for s in steady if s[2] == "up again"), default=0), 2
            ),
        },
        "goal": "peak < 100 MB, flat",
    }, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
