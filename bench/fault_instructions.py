"""Instructions the live pipeline spends per second of a damaged stream: a measure the load of
a shared machine does not move.

Usage: ``.venv/bin/python bench/fault_instructions.py [--seconds 10] [--fault KIND=VALUE ...]``
(default faults: ``truncate=0.01``, 1 % of records cut short)

The emulator's LIBERTY (16 stations in a chain, 240 Hz, set up by the driver's own
conversation) plays ``--seconds`` of generated motion with the faults, one frame's bytes a read
at its due time, into a hold-mode ``Pipeline`` polled before each read as the service does;
under valgrind's callgrind, once without and once with that loop, and the difference per
second of stream is printed: the pipeline's work on a damaged line (decode, assemble, gap
policy, fills, encode), without the event loop, the reader thread and the socket, which
``bench/daemon_cpu.py`` adds.
"""

from __future__ import annotations

import argparse
import json
import textwrap

import callgrind

DRIVER = textwrap.dedent(
    """
    import sys
    from mocapd.config import parse_config
    from mocapd.drivers.registry import get_driver
    from mocapd.emulator.device import MotionSamples, set_up
    from mocapd.emulator.faults import FaultInjector, parse_faults
    from mocapd.emulator.models import make_device
    from mocapd.emulator.motion import generated_arm
    from mocapd.emulator.runner import Emulation
    from mocapd.pipeline.chain import Pipeline

    run, frames, faults = sys.argv[1] == "1", int(sys.argv[2]), sys.argv[3:]
    ids = list(range(1, 17))
    chain = ", ".join(f"{i}: {i - 1}" for i in ids[1:])
    cfg = parse_config(f"tracker: {{driver: liberty, rate_hz: 240, output: [2, 4, 8, 9, 1],"
                       f" stations: {ids}}}\\nskeleton: {{{chain}}}\\nfill: {{mode: hold}}\\n")
    t = cfg.tracker
    motion = generated_arm(seconds=frames / 240 + 1, rate_hz=240.0, n_stations=16, seed=1)
    device = make_device("liberty", None, t.stations, MotionSamples(motion, t.stations, True),
                         0.0, 240.0)
    emu = Emulation(device, FaultInjector(parse_faults(faults), 1, lambda _: None))
    set_up(device, get_driver("liberty").setup(t.device_settings()))
    reads = []
    for _ in range(frames):
        due = emu.next_due()
        reads.append((due + 0.0005, emu.tick(due).data))
    pipe = Pipeline(cfg)
    for at, data in reads[:240]:  # warm-up: caches, first calls
        pipe.poll(at), pipe.feed(data, at)
    if run:
        for at, data in reads[240:]:
            pipe.poll(at), pipe.feed(data, at)
    """
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--fault", action="append", default=[], help="emulator fault (repeatable)")
    args = ap.parse_args()
    callgrind.require_valgrind()
    faults = args.fault or ["truncate=0.01"]
    frames = 240 + round(args.seconds * 240)
    base, full = (callgrind.instructions(DRIVER, [run, str(frames), *faults]) for run in "01")
    print(json.dumps({"faults": faults, "seconds": args.seconds,
                      "instructions_per_second_of_stream": round((full - base) / args.seconds)},
                     indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
