"""Write the golden replay cases: captures made by the project itself, and their expected output.

As gpsd's ``.chk`` files: each case is a capture (``<case>.mocap`` in the project's own format,
or ``<case>.raw`` bytes alone), the configuration it is replayed with (``<case>.yaml``) and what
``mocapd replay`` publishes for it (``<case>.jsonl``). ``tests/daemon/test_replay.py`` replays
every case and compares the output with the ``.jsonl`` semantically (states exactly, numbers to
a tolerance). Run this script only on purpose, when a change of the output is intended, and
say in the commit why the goldens changed. It writes a case only when the replay's output passes
the independent check of ``test_goldens_truth.py`` (the motion played, the faults written):

    .venv/bin/python tests/golden/make_goldens.py

Motion: ``mocapd.emulator.motion.generated_arm``; bytes: the drivers' encoders. Faults are put
into the bytes here, so each case says exactly what it contains (see ``CASES``).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mocapd.commands.replay import ReplayRun
from mocapd.config import parse_config
from mocapd.drivers.base import Record
from mocapd.drivers.capture import CaptureWriter
from mocapd.drivers.registry import get_driver
from mocapd.emulator.motion import generated_arm

HERE = Path(__file__).resolve().parent
SEED = 11
"""The seed of the motion every case plays (``generated_arm``): the truth its goldens are checked
against (``test_goldens_truth.py``)."""


@dataclass(frozen=True)
class Faults:
    """What a case's capture contains beside clean records (frame indices)."""

    drop: frozenset[tuple[int, int]] = frozenset()
    """(frame, station) records never sent."""
    corrupt: frozenset[tuple[int, int]] = frozenset()
    """(frame, station) records sent with a broken terminator."""
    garbage_before: frozenset[int] = frozenset()
    """Frames preceded by a burst of line noise."""
    stale: frozenset[tuple[int, int]] = frozenset()
    """(frame, station) records that repeat the previous frame's values."""
    device_error: frozenset[tuple[int, int]] = frozenset()
    """(frame, station) records with the device's out-of-range error code (LIBERTY: 49)."""


@dataclass(frozen=True)
class Case:
    name: str
    config: str
    seconds: float
    stations: int
    faults: Faults
    raw: bool = False
    """Write bytes alone (a raw capture: time from the nominal rate)."""
    chunking: Callable[[int], int] = field(default=lambda k: 1)
    """Frames in the k-th chunk (bursts of a USB-serial adapter)."""
    jitter_s: float = 0.0
    notes: str = ""


def _frames(*spans: tuple[int, int, tuple[int, ...]]) -> frozenset[tuple[int, int]]:
    return frozenset((f, s) for lo, hi, sts in spans for f in range(lo, hi) for s in sts)


LIBERTY = Faults(
    drop=_frames((60, 63, (2,)), (120, 122, (1, 2, 3)), (150, 151, (3,)), (320, 356, (3,))),
    corrupt=_frames((200, 201, (1,))),
    garbage_before=frozenset({201}),
    stale=_frames((250, 251, (3,))),
    device_error=_frames((300, 302, (2,))),
)
LIBERTY_CONFIG = """\
tracker: {name: golden, driver: liberty, rate_hz: 240, units: cm, output: [2, 4, 8, 9, 1],
          stations: [1, 2, 3]}
skeleton: {2: 1, 3: 2}
fill: {mode: MODE, max_gap_frames: 30, stale: true}
"""
CASES = [
    Case(
        "liberty-3st-hold",
        LIBERTY_CONFIG.replace("MODE", "hold"),
        1.6,
        3,
        LIBERTY,
        chunking=lambda k: (1, 3, 2, 4)[k % 4],
        jitter_s=0.002,
        notes="LIBERTY, frame count + timestamp; bursts of 1-4 frames; dropped records and "
        "frames, a corrupt record after line noise, a stale repeat, device errors, a gap "
        "longer than max_gap_frames (lost)",
    ),
    Case(
        "liberty-3st-predict",
        LIBERTY_CONFIG.replace("MODE", "predict"),
        1.6,
        3,
        LIBERTY,
        chunking=lambda k: (1, 3, 2, 4)[k % 4],
        jitter_s=0.002,
        notes="the same bytes as liberty-3st-hold, predict mode: predictions, then corrections",
    ),
    Case(
        "fastrak-2st-raw",
        """\
tracker: {driver: fastrak, rate_hz: 120, units: mm, output: [2, 4, 1], stations: [1, 2]}
skeleton: {2: 1}
fill: {max_gap_frames: 20, stale: true}
""",
        1.5,
        2,
        Faults(
            drop=_frames((50, 53, (2,)), (100, 101, (1,))),
            corrupt=_frames((80, 81, (2,))),
            stale=_frames((130, 132, (1,))),
        ),
        raw=True,
        notes="FASTRAK raw bytes (no times: nominal rate), published in mm from cm on the wire; "
        "dropped station records (station order), a corrupt record, stale repeats",
    ),
    Case(
        "fastrak-2st-timing",
        """\
tracker: {driver: fastrak, rate_hz: 120, units: cm, output: [2, 4, 1], stations: [1, 2],
          jitter_s: 0.004}
skeleton: {2: 1}
fill: {mode: hold, max_gap_frames: 20, stale: false}
""",
        1.5,
        2,
        Faults(drop=_frames((40, 42, (1, 2)), (90, 91, (1, 2)), (140, 141, (2,)))),
        jitter_s=0.003,
        notes="FASTRAK with host times, no counter: whole frames lost found by the timing "
        "model, a record lost by station order; stale detection off",
    ),
]


def capture_bytes(
    case: Case, config_stations: tuple[int, ...], driver_name: str, settings: object
) -> list[tuple[float, bytes]]:
    """The chunks ``(t, data)`` of a case."""
    driver = get_driver(driver_name)
    enc = driver.encoder(settings)  # type: ignore[arg-type]
    rate = parse_config(case.config).tracker.rate_hz
    motion = generated_arm(seconds=case.seconds, rate_hz=rate, n_stations=case.stations, seed=SEED)
    euler = motion.euler_deg()
    rng = np.random.default_rng(5)
    polhemus_counters = driver.has_frame_count
    f_total = motion.n_frames
    frames: list[bytes] = []
    previous: dict[int, tuple[tuple[float, ...], tuple[float, ...]]] = {}
    for f in range(f_total):
        out = b""
        if f in case.faults.garbage_before:
            out += bytes(rng.integers(0, 256, 23, dtype=np.uint8))
        for j, st in enumerate(config_stations):
            pos = tuple(float(v) for v in motion.positions[f, j])
            eul = tuple(float(v) for v in euler[f, j])
            if (f, st) in case.faults.stale and st in previous:
                pos, eul = previous[st]
            previous[st] = (pos, eul)
            if (f, st) in case.faults.drop:
                continue
            rec = Record(
                station=st,
                position=pos,  # type: ignore[arg-type]
                euler=eul,  # type: ignore[arg-type]
                timestamp_ms=round(f * 1000 / rate) if polhemus_counters else None,
                frame_count=f if polhemus_counters else None,
                error=49 if (f, st) in case.faults.device_error else 0,
            )
            data = bytearray(enc.encode(rec))
            if (f, st) in case.faults.corrupt:
                data[-1] ^= 0x55  # the record's terminator
            out += bytes(data)
        frames.append(out)
    chunks: list[tuple[float, bytes]] = []
    f = k = 0
    while f < f_total:
        n = case.chunking(k)
        last = min(f + n, f_total) - 1
        t = 100.0 + last / rate + 0.001 + float(rng.uniform(0, case.jitter_s))
        chunks.append((t, b"".join(frames[f : last + 1])))
        f, k = last + 1, k + 1
    return chunks


def capture_path(case: Case) -> Path:
    return HERE / f"{case.name}.{'raw' if case.raw else 'mocap'}"


def make(case: Case) -> None:
    config = parse_config(case.config, f"{case.name}.yaml")
    (HERE / f"{case.name}.yaml").write_text(case.config)
    t = config.tracker
    chunks = capture_bytes(case, t.stations, t.driver, t.device_settings())
    path = capture_path(case)
    if case.raw:
        path.write_bytes(b"".join(d for _, d in chunks))
    else:
        header = {
            "source": "tests/golden/make_goldens.py",
            "case": case.name,
            "driver": t.driver,
            "notes": case.notes,
        }
        with CaptureWriter(path, header) as w:
            for tc, data in chunks:
                w.write(tc, data)
    lines = expected_output(path, config_text=case.config)
    # The replay is not its own oracle: what it printed must be the truth of the case (the
    # motion played, the faults written), or no golden is written.
    from test_goldens_truth import Truth

    Truth(case).check(lines)
    (HERE / f"{case.name}.jsonl").write_bytes(b"".join(p + b"\n" for p in lines))
    print(f"{case.name}: {len(chunks)} chunks, {len(lines)} messages", file=sys.stderr)


def expected_output(capture: Path, config_text: str) -> list[bytes]:
    """What ``mocapd replay`` publishes for ``capture`` (the same code path, in process)."""
    run = ReplayRun.open(str(capture), parse_config(config_text))
    out = [m.payload for _, msgs in run.batches() for m in msgs]
    out += [m.payload for m in run.finish()]
    return out


if __name__ == "__main__":
    sys.path.insert(0, str(HERE.parent))  # tests/truth.py, the check's references
    for c in CASES:
        make(c)
