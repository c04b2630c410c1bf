"""Capture formats side by side: size, write and read time of the same capture as the project's
own format (plain and gzip) and as MCAP (zstd chunks of 64 KiB, as ``mocapd record`` writes, and
of 1 MiB, the mcap library's default), and what a recorder killed mid-write loses.

    .venv/bin/python bench/capture_formats.py [--seconds 120] [--stations 16]

The capture is the one of ``bench/replay_speed.py`` (16-station LIBERTY at 240 Hz, four frames
per read). "replay" is ``mocapd replay -o /dev/null`` (wall time of the command).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from replay_speed import RATE, config_text, make_capture

from mocapd.drivers.capture import FROM_DEVICE, CaptureWriter, open_capture
from mocapd.drivers.mcap_capture import McapCaptureWriter


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--stations", type=int, default=16)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    cfg = tmp / "bench.yaml"
    cfg.write_text(config_text(args.stations))
    own = tmp / "capture.mocap"
    make_capture(own, args.seconds, args.stations)
    chunks = open_capture(own, raw_rate_hz=RATE, raw_frame_bytes=1).chunks
    data = sum(len(d) for _, _, d in chunks)
    print(f"{args.seconds:g} s, {args.stations} stations: {len(chunks)} reads, {data / 1e6:.1f} MB")
    files: dict[str, Path] = {"own format": own}
    writes: dict[str, float] = {}
    t = time.perf_counter()
    with CaptureWriter(tmp / "capture.mocap.gz", {"driver": "liberty"}) as w:
        for tc, kind, d in chunks:
            w.write(tc, d, kind)
    writes["own format, gzip"] = time.perf_counter() - t
    files["own format, gzip"] = tmp / "capture.mocap.gz"
    for label, chunk_bytes in (("MCAP, 64 KiB chunks", 1 << 16), ("MCAP, 1 MiB chunks", 1 << 20)):
        path = tmp / f"capture-{chunk_bytes}.mcap"
        t = time.perf_counter()
        with McapCaptureWriter(
            path,
            {"driver": "liberty"},
            config_text=cfg.read_text(),
            t0_monotonic=0.0,
            t0_wall_ns=time.time_ns(),
            chunk_bytes=chunk_bytes,
        ) as w:
            w.event(0.0, "setup")
            w.event(0.0, "streaming")
            for tc, kind, d in chunks:
                if kind == FROM_DEVICE:
                    w.received(tc, d)
        writes[label] = time.perf_counter() - t
        files[label] = path
        loss_s = chunk_bytes / (data / args.seconds)
        print(f"{label}: a recorder killed mid-write loses at most {loss_s:.2f} s of stream")
    for label, path in files.items():
        t = time.perf_counter()
        n = sum(1 for _ in open_capture(path, raw_rate_hz=RATE, raw_frame_bytes=1))
        read_s = time.perf_counter() - t
        t = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "mocapd", "replay", str(path), "-c", str(cfg), "-o", os.devnull,
             "-q"],
            check=True,
        )  # fmt: skip
        replay_s = time.perf_counter() - t
        write = f", write {writes[label]:.2f} s" if label in writes else ""
        print(
            f"{label:22s} {path.stat().st_size / 1e6:7.1f} MB{write}, read {read_s:.2f} s"
            f" ({n} reads), replay {replay_s:.1f} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
