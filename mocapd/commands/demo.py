"""``mocapd demo``: the whole chain on an emulated tracker, no hardware and no broker needed.

It starts ``mocapd emulate`` (a LIBERTY on a pseudo-terminal playing the project's own generated
arm motion, so it runs in a fresh clone) with faults scheduled in it: dropped frames, one gap
too long to fill, dropped single-station records, garbage bursts and a bit flip. The daemon's
own service then sets the emulated device up over the pty, as ``run`` would a real one, fills
what is missing and prints the repaired frames: every frame that has a repaired entry and one
plain frame in every 120 (``--all``: every frame; ``--jsonl``: the JSON lines subscribers get),
or publishes them with ``--mqtt HOST:PORT``. At the end: what the emulator injected and what
the daemon made of it.
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path
from typing import IO

from mocapd.commands.run import setup_logging
from mocapd.config import parse_config
from mocapd.live import eventloop
from mocapd.live.mqtt_sink import MqttOptions, MqttSink
from mocapd.live.sdnotify import Notifier
from mocapd.live.service import Service, ServiceSettings
from mocapd.live.sinks import LineSink, Sink
from mocapd.pipeline import wire
from mocapd.pipeline.chain import Pipeline
from mocapd.pipeline.messages import Message

HELP = "run the daemon on an emulated LIBERTY with dropped frames and show what it repairs"

RATE_HZ = 240.0
STATIONS = (1, 2, 3)
FAULTS = (
    # Frame indices count from the start of streaming (240 per second).
    "drop_frames=480-482,1300-1309,2300",
    "drop_frames=1700-1739",  # 40 frames: longer than max_gap_frames, goes out as lost
    "drop_records=900",
    "drop_records=1000-1001:2",
    "drop_records=2000:3",
    "garbage=@600,1900",
    "bitflip=@1500",
)
CONFIG = """\
tracker:
  name: demo
  driver: liberty
  port: {port}
  rate_hz: {rate}
  units: cm
  output: [2, 4, 8, 9, 1]
  stations: [1, 2, 3]
skeleton: {{2: 1, 3: 2}}
fill: {{mode: {mode}, max_gap_frames: 30}}
"""

log = logging.getLogger("mocapd.demo")


def configure(parser: argparse.ArgumentParser) -> None:
    out = parser.add_mutually_exclusive_group()
    out.add_argument("--jsonl", action="store_true", help="print the frames as JSON lines")
    out.add_argument("--mqtt", metavar="HOST:PORT", help="publish to this broker instead")
    parser.add_argument("--all", action="store_true", help="print every frame, not a sample")
    parser.add_argument(
        "--duration", type=float, default=10.0, metavar="S", help="seconds to stream (10)"
    )
    parser.add_argument(
        "--mode", choices=("hold", "predict"), default="hold", help="gap filling mode (hold)"
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")


class FrameView(LineSink):
    """The demo's readable lines: one per frame, ``seq``, time and each station's state."""

    name = "view"

    def __init__(self, out: IO[bytes], every: int) -> None:
        super().__init__(out)  # type: ignore[arg-type]
        self._every = every
        self._plain = 0
        self._last_lost: tuple[int, ...] = ()
        self._repeats = 0

    def render(self, payload: bytes) -> bytes:
        frame = wire.decode(payload)
        repaired = any(e.state != "measured" for e in frame.stations)
        if not repaired and not frame.correction:
            self._plain += 1
            if (self._plain - 1) % self._every:
                return self._end_repeats()
        # A long run of frames with the same stations lost prints as its first line and a count.
        lost = tuple(e.id for e in frame.stations if e.state == "lost")
        if lost and lost == self._last_lost:
            self._repeats += 1
            return b""
        text = self._end_repeats()
        self._last_lost = lost
        kind = "correction" if frame.correction else "frame"
        head = f"{kind:>10} {frame.seq:6d} {frame.time:7.3f}s"
        return text + (head + "  " + "  ".join(_entry(e) for e in frame.stations) + "\n").encode()

    def _end_repeats(self) -> bytes:
        n, self._repeats, self._last_lost = self._repeats, 0, ()
        return f"{'':>10} ... and {n} more frames like this\n".encode() if n else b""


_MARK = {"measured": " ", "filled": "F", "predicted": "P"}
LEGEND = (
    "station: x y z in cm; F filled, P predicted, lost: a gap too long to fill"
    " (the reasons are in the summary and in --jsonl)"
)


def _entry(e: wire.Entry) -> str:
    if e.pos is None:
        return f"{e.id}  {'------ lost ------':^21}"
    x, y, z = e.pos
    return f"{e.id}{_MARK.get(e.state, '?')} {x:7.2f}{y:7.2f}{z:7.2f}"


class Tally:
    """What the daemon published, counted by entry state and reason."""

    def __init__(self) -> None:
        self.frames = 0
        self.corrections = 0
        self.entries: Counter[str] = Counter()
        self.seqs: list[int] = []

    def __call__(self, message: Message) -> None:
        frame = wire.decode(message.payload)
        if frame.correction:
            self.corrections += 1
            return
        self.frames += 1
        self.seqs.append(frame.seq)
        for e in frame.stations:
            self.entries[e.state if e.state == "measured" else f"{e.state} ({e.reason})"] += 1


def main(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    with tempfile.TemporaryDirectory(prefix="mocapd-demo-") as tmp:
        fault_log = Path(tmp) / "faults.jsonl"
        emulator = subprocess.Popen(
            [
                sys.executable, "-m", "mocapd", "emulate",
                "--driver", "liberty", "--motion", "generated",
                "--stations", ",".join(map(str, STATIONS)), "--rate", f"{RATE_HZ:g}",
                "--seed", "1", "--fault-log", str(fault_log),
                *(arg for f in FAULTS for arg in ("--fault", f)),
            ],
            stdout=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            assert emulator.stdout is not None
            port = emulator.stdout.readline().decode().strip()
            if not port:
                print("mocapd demo: the emulator did not start", file=sys.stderr)
                return 1
            print(
                f"emulated LIBERTY on {port}: {len(STATIONS)} stations at {RATE_HZ:g} Hz, "
                f"generated arm motion, faults: {'; '.join(FAULTS)}",
                file=sys.stderr,
            )
            status, tally, pipeline = eventloop.run(_run(args, port))
        finally:
            emulator.terminate()
            emulator.wait(10)
        faults = _faults(fault_log)
    _summary(tally, pipeline, faults, sys.stderr if args.jsonl else sys.stdout)
    return status


async def _run(args: argparse.Namespace, port: str) -> tuple[int, Tally, Pipeline]:
    config = parse_config(CONFIG.format(port=port, rate=RATE_HZ, mode=args.mode), "<demo>")
    settings = ServiceSettings.from_config(config, duration_s=args.duration)
    sink: Sink
    if args.mqtt:
        host, _, mqtt_port = args.mqtt.rpartition(":")
        sink = MqttSink(MqttOptions(host or "127.0.0.1", int(mqtt_port or 1883)), "demo")
        print(f"publishing to mqtt://{args.mqtt}/mocap/demo/frames", file=sys.stderr)
    elif args.jsonl:
        sink = LineSink(sys.stdout.buffer)
    else:
        sink = FrameView(sys.stdout.buffer, 1 if args.all else 120)
        print(LEGEND, flush=True)
    tally = Tally()
    pipeline = Pipeline(config)
    service = Service(settings, pipeline, [sink], Notifier({}), on_message=tally)
    return await service.run(), tally, pipeline


def _faults(path: Path) -> list[dict[str, object]]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines()]


def _injected(faults: list[dict[str, object]], last_seq: int) -> str:
    """What the emulator did while the daemon read it, in words."""
    faults = [f for f in faults if int(str(f.get("device_frame", 0))) <= last_seq]
    kinds: Counter[str] = Counter(str(f["fault"]) for f in faults)
    entries: Counter[str] = Counter()
    for f in faults:
        stations = f.get("stations")
        entries[str(f["fault"])] += len(stations) if isinstance(stations, list) else 0
    garbage = sum(int(str(f.get("bytes", 0))) for f in faults if f["fault"] == "garbage")
    words = {
        "drop_frame": f"{kinds['drop_frame']} dropped frames ({entries['drop_frame']} entries)",
        "drop_record": f"{entries['drop_record']} dropped station records",
        "garbage": f"{kinds['garbage']} garbage bursts ({garbage} bytes)",
        "bitflip": f"{kinds['bitflip']} bit flip(s)",
    }
    parts = [words.get(k, f"{n} {k}") for k, n in kinds.items() if k in words or n]
    return ", ".join(dict.fromkeys(parts))


def _summary(
    tally: Tally, pipeline: Pipeline, faults: list[dict[str, object]], out: IO[str]
) -> None:
    st = pipeline.stats
    seqs = tally.seqs
    in_order = seqs == list(range(seqs[0], seqs[0] + len(seqs))) if seqs else True
    entries = ", ".join(f"{v} {k}" for k, v in sorted(tally.entries.items(), key=lambda kv: -kv[1]))
    lines = [
        "",
        "summary",
        f"  emulator injected: {_injected(faults, seqs[-1] if seqs else 0) or 'nothing'}",
        f"  daemon published:  {tally.frames} frames"
        + (f", seq {seqs[0]}..{seqs[-1]}" if seqs else "")
        + (", each once and in order" if in_order else ", NOT each once in order")
        + (f", {tally.corrections} corrections" if tally.corrections else ""),
        f"  entries:           {entries}",
        f"  missing entries:   {st['dropped']} dropped + {st['corrupt']} corrupt"
        f" -> {st['filled']} filled, {st['predicted']} predicted, {st['lost']} lost"
        f" (gaps over {pipeline.gap_settings.max_gap_frames} frames are never filled in part)",
        f"  line noise:        {st['resyncs']} resyncs ({st['resync_bytes']} bytes skipped),"
        f" {st['rejected_records']} records rejected",
        f"  longest hold:      {float(st['max_hold_s']) * 1e3:.1f} ms",
    ]
    print("\n".join(lines), file=out)
