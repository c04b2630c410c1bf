"""Exactly once, in order, under load, for minutes: ``tests/daemon/test_stress.py`` made long.

Usage: ``.venv/bin/python bench/daemon_stress.py [--seconds 110] [--rate 1000] [--stations 4]
[--busy 2] [--seed 5]``

The device is ``tests/daemon/stresskit.py``'s player (the emulator's LIBERTY model: 2 % of
frames dropped, records dropped and cut short, garbage, 30 % of frames split across two
writes, the second up to 20 ms late); ``--busy`` processes spin at the daemon's priority the
whole time. At ``--rate 1000`` (more frames a second than a LIBERTY gives, so that 100,000
frames fit in two minutes) it prints one JSON line: frames, gaps, duplicate and missing
``seq``, false ``lost``, measured entries that differ from what was sent, the entries' states.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from daemon_rig import Broker, mocapd, stop, workdir

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "daemon"))
import stresskit

from mocapd.pipeline.wire import decode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=110.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--stations", type=int, default=4)
    ap.add_argument("--busy", type=int, default=2, help="spinning processes (2)")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--max-gap", type=int, default=30)
    ap.add_argument("--keep", type=Path, help="copy the truth and the frames here if any fail")
    args = ap.parse_args()
    with workdir() as d:
        broker = Broker(d)
        broker.start()
        # mosquitto_sub, not paho in this process: on a machine this busy a Python subscriber
        # falls behind, and the broker drops what it cannot deliver.
        got = d / "frames.jsonl"
        sub = subprocess.Popen(["mosquitto_sub", "-p", str(broker.port), "-k", "60",
                                "-t", "mocap/stress/frames"], stdout=got.open("wb"))  # fmt: skip
        time.sleep(0.5)
        link, truth = d / "tracker", d / "truth.jsonl"
        player = subprocess.Popen(
            [sys.executable, stresskit.__file__, str(link), str(truth), f"{args.seconds:g}",
             f"{args.rate:g}", str(args.stations), str(args.seed)],
            stdout=subprocess.PIPE, stdin=subprocess.DEVNULL,
        )  # fmt: skip
        assert player.stdout is not None
        player.stdout.readline()
        cfg = d / "stress.yaml"
        cfg.write_text(
            stresskit.config_text(link, broker.port, args.rate, args.stations, args.max_gap)
        )
        load = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
                for _ in range(args.busy)]  # fmt: skip
        t0 = time.monotonic()
        daemon = mocapd("run", "-c", str(cfg), stdin=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL)  # fmt: skip
        try:
            player.wait()
        finally:
            for p in load:
                p.send_signal(signal.SIGKILL)
                p.wait()
        status = stop(daemon)  # after the daemon's clean stop, the broker has every frame
        time.sleep(1.0)
        sub.terminate()
        sub.wait()
        broker.stop()
        frames = [decode(line) for line in got.read_bytes().splitlines()]
        verdict = stresskit.check(frames, truth, args.rate, args.stations, args.seed,
                                  args.max_gap)  # fmt: skip
        sent = len(truth.read_text().splitlines())
        if args.keep is not None and not verdict.ok:
            args.keep.mkdir(parents=True, exist_ok=True)
            for f in (truth, got):
                (args.keep / f.name).write_bytes(f.read_bytes())
    report = {"exit": status, "seconds": round(time.monotonic() - t0, 1), "sent_frames": sent,
              "busy": args.busy, "rate": args.rate, "stations": args.stations,
              **verdict.summary()}  # fmt: skip
    print(json.dumps(report))


if __name__ == "__main__":
    main()
