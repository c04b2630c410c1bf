"""Instructions per live frame, by stage: a measure the load of a shared machine does not move.

Usage: ``.venv/bin/python bench/live_instructions.py [--frames 1000] [--stations 16]``

CPU time per frame on a busy 2-core machine varies by a factor of two from one run to the next
(``bench/daemon_cpu.py`` reports it as it is). Instruction counts under valgrind's callgrind do
not: this script runs the live pipeline on generated LIBERTY frames, one frame's bytes per
``Pipeline.feed`` as the daemon reads a pty, under callgrind, once without and once with the
measured loop, and prints the difference per frame for each stage:

- ``decode``: the decoder alone (``Pipeline.decoder``);
- ``feed``: all of ``Pipeline.feed``: decode, then the steady lane (``mocapd/fastpath/lane.py``,
  where the extension is built), which checks, stores and prints the frame in C;
- ``feed-python``: the same on the Python path (``Pipeline(..., steady_lane=False)``):
  decode, assemble, store, gap policy, encode;
- ``decode+assemble`` and ``encode``: two parts of ``feed-python``, the decoder and the frame
  assembler, and the wire encoder on one stored frame.

What a frame costs in the running daemon is more (its asyncio loop, the MQTT publish, the
caches it finds cold after 4 ms of idling): ``bench/daemon_floor.py`` measures the first two.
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
    from mocapd.pipeline.chain import Pipeline
    from mocapd.drivers.base import Record
    from mocapd.emulator.motion import generated_arm
    from mocapd.drivers.registry import get_driver

    stage, n, stations, made = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    ids = list(range(1, stations + 1))
    cfg = parse_config(
        f"tracker: {{driver: liberty, rate_hz: 240, units: cm, output: [2, 4, 8, 9, 1],"
        f" stations: {ids}}}\\nfill: {{mode: hold}}\\n"
    )
    enc = get_driver("liberty").encoder(cfg.tracker.device_settings())
    warm = 300
    # The same frames are made whatever ``n``, so the runs differ only by the measured loop.
    m = generated_arm(seconds=(warm + made + 1) / 240, rate_hz=240, n_stations=stations, seed=1)
    pos, eul = m.positions.tolist(), m.euler_deg().tolist()
    frames = [
        b"".join(
            enc.encode(Record(station=s + 1, position=tuple(pos[f][s]), euler=tuple(eul[f][s]),
                              frame_count=f, timestamp_ms=round(f * 1000 / 240)))
            for s in range(stations)
        )
        for f in range(warm + made)
    ]
    p = Pipeline(cfg, steady_lane=stage == "feed")
    for i in range(warm):
        p.feed(frames[i], i / 240)
    if stage in ("feed", "feed-python"):
        for i in range(warm, warm + n):
            p.feed(frames[i], i / 240)
    elif stage == "decode":
        for i in range(warm, warm + n):
            p.decoder.feed(frames[i])
    elif stage == "decode+assemble":
        for i in range(warm, warm + n):
            p.assembler.feed(p.decoder.feed(frames[i]), i / 240)
    elif stage == "encode":
        b = p.store.batch(p.store.end - 1, p.store.end)
        for _ in range(n):
            p.encoder.encode(b)
    """
)


def instructions(stage: str, n: int, stations: int, made: int) -> int:
    return callgrind.instructions(DRIVER, [stage, str(n), str(stations), str(made)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--stations", type=int, default=16)
    args = ap.parse_args()
    callgrind.require_valgrind()
    result = {}
    for stage in ("decode", "feed", "feed-python", "decode+assemble", "encode"):
        base = instructions(stage, 0, args.stations, args.frames)
        full = instructions(stage, args.frames, args.stations, args.frames)
        result[stage] = round((full - base) / args.frames)
    print(json.dumps({"instructions_per_frame": result, "stations": args.stations,
                      "frames": args.frames}, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
