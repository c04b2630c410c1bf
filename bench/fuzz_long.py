"""The long seeded fuzz run: corrupted streams for every driver configuration.

Each stream mixes intact records with garbage bursts, records cut short and records with a
flipped framing bit (``fuzzing``), is fed to a fresh decoder in randomly cut
pieces, then flushed; the checker asserts every intact record comes out bit for bit and in
order, nothing else comes out as a record, and the bytes reported as skipped or rejected are
exactly the corrupted ones. Every ``--pure-every``-th stream is pure random bytes instead
(never raises, every byte accounted for). Any failure prints its seed, so it replays.

    .venv/bin/python bench/fuzz_long.py --seed 1 --seconds 600
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from pathlib import Path as _Path

sys.path.insert(0, str(_Path(__file__).resolve().parent.parent / "tests"))  # tests/fuzzing.py

from fuzzing import build_stream, check_decode, standard_targets

from mocapd.drivers.base import Record, Rejected, Reply, Resync
from mocapd.drivers.framing import FramedDecoder

TARGETS = standard_targets()


def _pure_garbage(target_name: str, rng: random.Random) -> tuple[int, list[str]]:
    target = TARGETS[target_name]
    data = rng.randbytes(rng.randint(1, 4096))
    decoder = target.driver.decoder(target.settings)
    assert isinstance(decoder, FramedDecoder)
    cut = rng.randrange(len(data) + 1)
    events = decoder.feed(data[:cut]) + decoder.feed(data[cut:]) + decoder.flush()
    encoder = target.driver.encoder(target.settings)
    used = sum(
        len(encoder.encode(e))
        if isinstance(e, Record)
        else e.skipped
        if isinstance(e, Resync)
        else e.nbytes
        if isinstance(e, Rejected)
        else len(e.data)
        if isinstance(e, Reply)
        else 0
        for e in events
    )
    return len(data), [] if used == len(data) else [f"{used} of {len(data)} bytes accounted"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--seconds", type=float, default=600.0)
    parser.add_argument("--records", type=int, default=400, help="intact records per stream")
    parser.add_argument("--p-corrupt", type=float, default=0.2)
    parser.add_argument("--pure-every", type=int, default=10)
    args = parser.parse_args()
    names = sorted(TARGETS)
    master = random.Random(args.seed)
    t0 = time.monotonic()
    streams = records = corruptions = nbytes = failures = 0
    per_target = dict.fromkeys(names, 0)
    while time.monotonic() - t0 < args.seconds:
        seed = master.getrandbits(64)
        name = names[streams % len(names)]
        rng = random.Random(seed)
        streams += 1
        if streams % args.pure_every == 0:
            n, problems = _pure_garbage(name, rng)
            nbytes += n
        else:
            target = TARGETS[name]
            stream = build_stream(target, rng, args.records, args.p_corrupt)
            cuts = [rng.randrange(len(stream.data)) for _ in range(rng.randrange(0, 40))]
            problems = check_decode(target, stream, cuts)
            records += len(stream.intact)
            corruptions += stream.corruptions
            nbytes += len(stream.data)
            per_target[name] += len(stream.intact)
        if problems:
            failures += 1
            print(f"FAIL {name} stream seed {seed}: {problems}", file=sys.stderr)
    dt = time.monotonic() - t0
    print(f"command: {' '.join(sys.argv)}")
    print(
        f"{dt:.0f} s: {streams:,} streams, {nbytes:,} bytes, {records:,} intact records, "
        f"{corruptions:,} corruptions, {failures} failures"
    )
    for name in names:
        print(f"  {name:>22}: {per_target[name]:,} intact records")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
