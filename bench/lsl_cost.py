"""CPU cost of the LSL outlet per frame: 16 stations at 240 Hz, one frame per read (live).

What the daemon's ``lsl`` sink spends on each frame: parsing the payload (``wire.decode``),
the row, the clock mapping, and liblsl's ``push_chunk`` (with its sending thread, when an
inlet is connected). CPU time of the whole process (``time.process_time``, so liblsl's threads
count), the best of ``--repeat`` runs of ``--frames`` frames; the machine is shared, and the
minimum is the figure load does not inflate.

    .venv/bin/python bench/lsl_cost.py [--frames N] [--repeat R] [--stations S]

LSL announces and answers discovery on every network it sees, so the script runs itself again
in a private network namespace (``unshare -n``, as root) with only loopback, as the tests do;
where that is not permitted it says so and stops. The inlet of the "one inlet" case is a child
process in the same namespace (its CPU is not counted).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

NETNS_ENV = "MOCAPD_BENCH_NETNS"
LSL_CFG = "[multicast]\nResolveScope = machine\n[ports]\nIPv6 = disable\n"
RATE = 240.0
INLET = """
import sys, pylsl
info = pylsl.resolve_byprop("type", "Mocap", 1, 30)[0]
inlet = pylsl.StreamInlet(info)
inlet.open_stream(30)
print("connected", flush=True)
while True:
    inlet.pull_chunk(timeout=0.5, max_samples=4096)
"""


def reexec_in_namespace() -> int:
    setup = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo"
    cmd = ["unshare", "-n", "sh", "-c", f'{setup} && exec "$0" "$@"', sys.executable, *sys.argv]
    probe = subprocess.run(["unshare", "-n", "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        print(f"needs a private network namespace (unshare -n, as root): {probe.stderr.strip()}")
        return 1
    return subprocess.run(cmd, env={**os.environ, NETNS_ENV: "1"}).returncode


def payloads(n: int, stations: int) -> list[bytes]:
    """``n`` all-measured frames as the daemon publishes them (the real encoder)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from wire_speed import make_batch

    from mocapd.pipeline.wire import Encoder

    enc = Encoder(tuple(range(1, stations + 1)), "cm")
    return enc.encode(make_batch(n, stations, 0.0, seed=1))


def best_us(run: object, n: int, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        run()  # type: ignore[operator]
        best = min(best, time.process_time() - t0)
    return best / n * 1e6


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--frames", type=int, default=4800)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--stations", type=int, default=16)
    args = p.parse_args()
    if os.environ.get(NETNS_ENV) != "1":
        return reexec_in_namespace()
    cfg = Path(f"/tmp/mocapd-bench-lsl-{os.getpid()}.cfg")
    cfg.write_text(LSL_CFG)
    os.environ["LSLAPICFG"] = str(cfg)

    from mocapd.config import parse_config
    from mocapd.live.lsl import SampleBuilder, open_lsl
    from mocapd.pipeline.wire import decode

    n, s = args.frames, args.stations
    stations = ", ".join(str(i) for i in range(1, s + 1))
    config = parse_config(
        f"tracker: {{driver: liberty, rate_hz: 240, stations: [{stations}]}}\nlsl: {{}}\n"
    )
    frames = payloads(n, s)
    t0 = 5000.0

    def push_all(outlet: object) -> None:
        push = outlet.push  # type: ignore[attr-defined]
        for i, payload in enumerate(frames):
            push([payload], t0 + i / RATE + 3e-4)

    builder = SampleBuilder(tuple(range(1, s + 1)))
    parsed = [builder.parse(f) for f in frames]
    rows = [p[1] for p in parsed if p is not None]
    parts = {
        "wire.decode (unused)": best_us(lambda: [decode(f) for f in frames], n, args.repeat),
        "parse": best_us(lambda: [builder.parse(f) for f in frames], n, args.repeat),
        "rows": best_us(lambda: [builder.rows([r]) for r in rows], n, args.repeat),
    }
    outlet = open_lsl(config)
    alone = best_us(lambda: push_all(outlet), n, args.repeat)
    inlet = subprocess.Popen(
        [sys.executable, "-c", INLET], stdout=subprocess.PIPE, text=True, env=os.environ
    )
    try:
        assert inlet.stdout is not None and inlet.stdout.readline().strip() == "connected"
        with_inlet = best_us(lambda: push_all(outlet), n, args.repeat)
    finally:
        inlet.kill()
        inlet.wait()
        outlet.close(linger_s=0)
        cfg.unlink()
    print(f"LSL outlet, {s} stations, one frame per push, CPU per frame (best of {args.repeat}):")
    for name, us in parts.items():
        print(f"  {name:<22} {us:7.1f} us")
    for name, us in (("push, no inlet", alone), ("push, one inlet", with_inlet)):
        print(f"  {name:<22} {us:7.1f} us  = {us * RATE / 1e4:5.2f} % of a core at 240 Hz")
    print(f"  clock drift fitted: {outlet.clock.drift * 1e6:.2f} ppm (0 simulated)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
