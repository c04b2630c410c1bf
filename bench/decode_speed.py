"""Decode speed of the LIBERTY driver: station records per second on one core.

A clean 16-station capture (output list 2,7,8,9,0: position, quaternion, timestamp, frame
count, space; 45 bytes a record) and the same stream with 1 % of the records corrupted (a
garbage burst, a record cut short or a framing bit flipped, as ``fuzzing``
makes them), fed in 4096-byte reads as a serial port delivers them, and in 64 KiB pieces as
a replay does.
Targets: 1,000,000 records/s clean, 300,000 records/s with 1 % corrupted.

    .venv/bin/python bench/decode_speed.py [--frames N] [--repeat R]
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from pathlib import Path as _Path

sys.path.insert(0, str(_Path(__file__).resolve().parent.parent / "tests"))  # tests/fuzzing.py

from fuzzing import build_stream, check_decode, liberty_target

from mocapd.drivers.base import DeviceSettings, Record

SETTINGS = DeviceSettings(stations=tuple(range(1, 17)), output=(2, 7, 8, 9, 0))


def speed(data: bytes, chunk: int, repeat: int, target_records: int) -> float:
    target = liberty_target(SETTINGS)
    best = float("inf")
    for _ in range(repeat):
        decoder = target.driver.decoder(SETTINGS)
        pieces = [data[i : i + chunk] for i in range(0, len(data), chunk)]
        feed = decoder.feed
        # Events are dropped as they come, as a consumer that keeps up would; the records are
        # counted in a separate, untimed pass below.
        t0 = time.perf_counter()
        for piece in pieces:
            feed(piece)
        best = min(best, time.perf_counter() - t0)
    decoder = target.driver.decoder(SETTINGS)
    n = sum(
        type(e) is Record
        for i in range(0, len(data), chunk)
        for e in decoder.feed(data[i : i + chunk])
    )
    assert n == target_records, (n, target_records)
    return target_records / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    n = args.frames * len(SETTINGS.stations)
    target = liberty_target(SETTINGS)
    print(f"command: {' '.join(sys.argv)}  (best of {args.repeat} runs each)")
    for label, p in (("clean", 0.0), ("1% corrupted", 0.01)):
        stream = build_stream(target, random.Random(1), n, p)
        assert not check_decode(target, stream, range(0, len(stream.data), 4096))
        for chunk in (4096, 65536):
            rate = speed(stream.data, chunk, args.repeat, len(stream.intact))
            print(
                f"{label:>13}: {len(stream.intact):,} records ({stream.corruptions:,} corruptions, "
                f"{len(stream.data):,} bytes) in {chunk:,}-byte reads: {rate:,.0f} records/s"
            )


if __name__ == "__main__":
    main()
