"""Wire encoding speed: ``Encoder.encode`` live (one frame a call) and in a replay (4096 a call).

Goals: live, one 16-station all-measured frame in at most 20 us a call; replay, at most 10 us a
frame (an hour at 16 x 240 Hz, 864,000 frames, well under 20 s). CPU time
(``time.process_time``), the best of ``--repeat`` runs: the machine is shared, and the minimum
is the figure that load does not inflate.

    .venv/bin/python bench/wire_speed.py [--repeat R] [--stations S]

Cases: the live steady state (all measured), a live frame with one filled and one lost entry,
a USB read of four frames, and 4096-frame replay batches all measured and with 1 % of the
entries filled, predicted or lost (some with device error codes).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from mocapd.pipeline.frames import Batch, Reason, State
from mocapd.pipeline.wire import Encoder

RATE = 240.0


def make_batch(n: int, stations: int, missing: float, seed: int) -> Batch:
    """Plausible values: positions within 1 m (cm), any angles, unit quaternions with w >= 0."""
    rng = np.random.default_rng(seed)
    quat = rng.normal(size=(n, stations, 4))
    quat /= np.linalg.norm(quat, axis=2, keepdims=True)
    quat[..., 0] = np.abs(quat[..., 0])
    state = np.full((n, stations), State.MEASURED, dtype=np.int8)
    reason = np.full((n, stations), Reason.NONE, dtype=np.int8)
    error = np.zeros((n, stations), dtype=np.int64)
    miss = rng.random((n, stations)) < missing
    state[miss] = rng.choice([State.FILLED, State.PREDICTED, State.LOST], size=int(miss.sum()))
    reason[miss] = rng.integers(Reason.DROPPED, len(Reason), size=int(miss.sum()))
    error[miss & (reason == Reason.DEVICE_ERROR)] = 17
    return Batch(
        seq=np.arange(5000, 5000 + n, dtype=np.int64),
        time=1000.0 + np.arange(n) / RATE,
        state=state,
        reason=reason,
        pos=rng.uniform(-100, 100, size=(n, stations, 3)),
        euler=rng.uniform(-180, 180, size=(n, stations, 3)),
        quat=quat,
        error=error,
    )


def cpu_per_call(enc: Encoder, b: Batch, calls: int, repeat: int) -> float:
    """Best CPU seconds per ``encode`` call over ``repeat`` runs of ``calls`` calls."""
    encode = enc.encode
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        for _ in range(calls):
            encode(b)
        best = min(best, (time.process_time() - t0) / calls)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--stations", type=int, default=16)
    args = parser.parse_args()
    s = args.stations
    enc = Encoder(range(1, s + 1), "cm")
    b1 = make_batch(1, s, 0.0, 1)
    mixed = make_batch(1, s, 0.0, 2)
    mixed.state[0, 3], mixed.reason[0, 3] = State.FILLED, Reason.DROPPED
    mixed.state[0, 9], mixed.reason[0, 9] = State.LOST, Reason.CORRUPT
    cases = [
        ("live, 1 frame, all measured", b1, 5000, "goal <= 20 us a call"),
        ("live, 1 frame, 1 filled + 1 lost", mixed, 5000, ""),
        ("live, 4 frames, all measured", make_batch(4, s, 0.0, 3), 2000, ""),
        ("replay, 4096 frames, all measured", make_batch(4096, s, 0.0, 4), 3, "goal <= 10 us"),
        ("replay, 4096 frames, 1 % missing", make_batch(4096, s, 0.01, 5), 3, ""),
    ]
    print(f"command: {' '.join(sys.argv)}  ({s} stations, CPU time, best of {args.repeat} runs)")
    print(f"{'case':<36} {'us/call':>10} {'us/frame':>10} {'s/hour':>8}  note")
    for label, b, calls, note in cases:
        per_call = cpu_per_call(enc, b, calls, args.repeat)
        n = b.state.shape[0]
        per_frame = per_call / n
        hour = per_frame * 3600 * RATE
        print(f"{label:<36} {per_call * 1e6:>10.1f} {per_frame * 1e6:>10.2f} {hour:>8.2f}  {note}")


if __name__ == "__main__":
    main()
