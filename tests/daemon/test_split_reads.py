"""A frame whose records come in two reads far apart (a loaded host, a USB-serial adapter's
latency timer): the rest of the frame is still that frame.

The reads are fed to the pipeline at the host times a live daemon would see them, and its
timer is polled in between as the service does; the truth is the bytes fed: 100 frames of
3 stations, each record sent exactly once and intact.
"""

from __future__ import annotations

import json

import pytest

from mocapd.config import parse_config
from mocapd.drivers.base import Record
from mocapd.drivers.registry import get_driver
from mocapd.pipeline.chain import Pipeline

RATE = 240.0
STATIONS = (1, 2, 3)
SPLIT = 50
"""Frame whose station 1 comes alone; stations 2 and 3 come 12 ms later, with frames 51-52."""


def config(mode: str) -> str:
    return (
        "tracker: {name: split, driver: liberty, rate_hz: 240, units: cm,"
        " output: [2, 4, 8, 9, 1], stations: [1, 2, 3]}\n"
        f"skeleton: {{2: 1, 3: 2}}\nfill: {{mode: {mode}, max_gap_frames: 30}}\n"
    )


@pytest.mark.parametrize("mode", ["hold", "predict"])
def test_a_frame_split_across_late_reads_is_one_frame_all_measured(mode: str) -> None:
    cfg = parse_config(config(mode))
    enc = get_driver("liberty").encoder(cfg.tracker.device_settings())

    def records(f: int, stations: tuple[int, ...] = STATIONS) -> bytes:
        return b"".join(
            enc.encode(
                Record(
                    station=s,
                    position=(10 + f / 100, float(s), 5.0),
                    euler=(f / 10, 2.0, 3.0),
                    timestamp_ms=round(f * 1000 / RATE),
                    frame_count=f,
                )
            )
            for s in stations
        )

    pipe = Pipeline(cfg)
    out = []
    for f in range(100):
        if SPLIT < f <= SPLIT + 2:
            continue
        t = f / RATE + 0.001
        if f == SPLIT:
            out += pipe.feed(records(f, (1,)), t)
            out += pipe.poll(t + 0.011)  # the service's timer while the frame is partial
            t = (SPLIT + 2) / RATE + 0.001
            data = records(f, (2, 3)) + records(f + 1) + records(f + 2)
        else:
            data = records(f)
        out += pipe.feed(data, t)
        out += pipe.poll(t + 0.001)
    out += pipe.finish(1.0)
    messages = [json.loads(m.payload) for m in out]
    frames = [m for m in messages if not m.get("correction")]
    assert [m["seq"] for m in frames] == list(range(100)), "every frame once, in order"
    final = {(m["seq"], e["id"]): e["state"] for m in messages for e in m["stations"]}
    assert set(final.values()) == {"measured"}, {k: v for k, v in final.items() if v != "measured"}
    assert pipe.stats["restarts"] == 0


@pytest.mark.parametrize("cut", [10, 50, 70])
def test_the_rest_of_a_late_frame_ending_in_a_record_cut_short_is_still_that_frame(
    cut: int,
) -> None:
    """Frame 50's station 3 record is cut short (the device sent 30 of its bytes); the frame is
    split at byte ``cut`` (inside station 1 or 2) and its rest comes after the frame's
    deadline, alone in its read: the cut-short record is known only when frame 51's bytes come,
    in the next read. Then station 3 of frame 50 is corrupt, and every frame after it keeps its
    own ``seq`` and values."""
    cfg = parse_config(config("hold"))
    enc = get_driver("liberty").encoder(cfg.tracker.device_settings())

    def position(f: int, s: int) -> tuple[float, float, float]:
        return (10 + f / 100, float(s), 5.0)

    def frame(f: int) -> bytes:
        recs = [
            enc.encode(Record(station=s, position=position(f, s), euler=(f / 10, 2.0, 3.0),
                              timestamp_ms=round(f * 1000 / RATE), frame_count=f))
            for s in STATIONS
        ]  # fmt: skip
        if f == SPLIT:
            recs[-1] = recs[-1][:30]
        return b"".join(recs)

    pipe = Pipeline(cfg)
    out = []
    for f in range(100):
        t = f / RATE + 0.001
        data = frame(f)
        if f == SPLIT:
            out += pipe.feed(data[:cut], t)
            out += pipe.poll(t + 0.011)  # past the deadline: the frame is closed without 2, 3
            out += pipe.feed(data[cut:], t + 0.012)
            continue
        out += pipe.feed(data, t)
        out += pipe.poll(t + 0.001)
    out += pipe.finish(1.0)
    messages = [json.loads(m.payload) for m in out]
    frames = [m for m in messages if not m.get("correction")]
    assert [m["seq"] for m in frames] == list(range(100)), "every frame once, in order"
    assert pipe.stats["restarts"] == 0
    for m in messages:
        for e in m["stations"]:
            if (m["seq"], e["id"]) == (SPLIT, 3):
                assert e["state"] == "filled"
                continue
            assert e["state"] == "measured", (m["seq"], e)
            assert e["pos"] == pytest.approx(position(m["seq"], e["id"]), abs=1e-4)
