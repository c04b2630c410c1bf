"""The service's poll timer: armed only while the pipeline holds something a timer settles."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable, Sequence
from typing import Any

import pytest
from test_pipeline import frame_bytes  # the same generated arm, as the device sends it

from mocapd.config import parse_config
from mocapd.live.service import Service, ServiceSettings
from mocapd.pipeline.chain import Pipeline

# -- the service's poll timer ------------------------------------------------------------------
#
# A real Service and Pipeline on this loop, chunks handed to it the way the serial reader does
# (with their receive times), messages caught by a sink that notes when each came.

POLL_CONFIG = """\
tracker: {driver: liberty, rate_hz: 240, output: [2, 4, 8, 9, 1], stations: [1, 2], port: /dev/null}
skeleton: {2: 1}
fill: {mode: hold, max_gap_frames: 10, lookahead_frames: 3, max_delay_s: 0.05}
"""
PERIOD = 1 / 240


class _Catch:
    """A sink that keeps (monotonic time, payload) of every frame it is given."""

    name = "catch"

    def __init__(self) -> None:
        self.got: list[tuple[float, dict[str, Any]]] = []

    def publish_frames(self, payloads: Sequence[bytes], t_received: float | None = None) -> None:
        now = time.monotonic()
        self.got += [(now, json.loads(p)) for p in payloads]

    def publish_stats(self, payload: bytes) -> None: ...
    def publish_device_state(self, payload: bytes) -> None: ...
    def stats(self) -> dict[str, int | float | bool]:
        return {}

    def take_latencies(self) -> list[float]:
        return []

    async def run(self) -> None: ...
    def stop(self) -> None: ...


def _service(config: str) -> tuple[Service, _Catch]:
    cfg = parse_config(config)
    sink = _Catch()
    return Service(ServiceSettings.from_config(cfg), Pipeline(cfg), [sink]), sink


async def _stream(svc: Service, frames: range, skip: Callable[[int], tuple[int, ...]]) -> None:
    """Frames at 240 Hz, each in one chunk stamped with its receive time."""
    for f in frames:
        svc._chunk(frame_bytes(svc.pipeline, f, skip(f)), time.monotonic())
        await asyncio.sleep(PERIOD)


def test_no_poll_timer_while_nothing_is_held_and_a_partial_frame_goes_out_overdue() -> None:
    async def scenario() -> tuple[_Catch, float, float]:
        svc, sink = _service(POLL_CONFIG)
        await _stream(svc, range(10), lambda f: ())
        assert svc._poll_timer is None  # every frame out, nothing a timer could settle
        # The first station of frame 10, then silence: its second station is overdue after
        # a period plus the jitter allowance, and nothing but the timer can say so; then
        # the frame is held for the gap (hold mode) until its deadline, and goes out.
        t = time.monotonic()
        svc._chunk(frame_bytes(svc.pipeline, 10, skip=(2,)), t)
        assert svc._poll_at == pytest.approx(t + 1.5 * PERIOD)
        overdue = t + PERIOD + svc.pipeline.config.tracker.jitter_s
        await asyncio.sleep(overdue + PERIOD + 0.005 - time.monotonic())
        assert not svc.pipeline.assembler.pending  # taken as a frame with station 2 lost
        assert svc._poll_timer is not None  # ... and held: the timer goes on
        await asyncio.sleep(0.15)
        assert svc._poll_timer is None  # settled: the timer stopped by itself
        return sink, overdue, svc.pipeline.config.fill.max_delay_s

    sink, overdue, max_delay = asyncio.run(scenario())
    assert [f["seq"] for _, f in sink.got] == list(range(11))
    at, last = sink.got[-1]
    assert [e["state"] for e in last["stations"]] == ["measured", "lost"]
    assert overdue + max_delay <= at < overdue + max_delay + 2 * PERIOD + 0.02


def test_held_frames_go_out_at_the_hold_deadline_when_the_device_stops() -> None:
    async def scenario() -> tuple[_Catch, float]:
        svc, sink = _service(POLL_CONFIG)
        await _stream(svc, range(10), lambda f: (2,) if f >= 6 else ())
        assert svc._poll_timer is not None  # frames held for a gap that may close
        t_last = time.monotonic()
        await asyncio.sleep(0.2)
        assert svc._poll_timer is None
        return sink, t_last

    sink, t_last = asyncio.run(scenario())
    assert [f["seq"] for _, f in sink.got] == list(range(10))
    held = [(at, f) for at, f in sink.got if f["seq"] >= 6]
    assert all(f["stations"][1]["state"] == "lost" for _, f in held)
    # The first held frame came ~4 periods before the last one; its deadline is 50 ms after.
    assert all(at < t_last + 0.05 + 2 * PERIOD + 0.02 for at, _ in held)


def test_predict_mode_polls_at_the_next_frames_due_time() -> None:
    async def scenario() -> tuple[_Catch, dict[int, float]]:
        svc, sink = _service(POLL_CONFIG.replace("mode: hold", "mode: predict"))
        await _stream(svc, range(20), lambda f: ())
        p = svc.pipeline
        assert p.due is not None
        # Nothing changes the clock once frames stop coming (a loaded machine may have let
        # frame 20 fall due during the last sleep already: store.end tells which is next).
        dues = {seq: p.due.due(seq) for seq in range(20, 23)}
        assert svc._poll_at == dues[p.store.end]  # armed for it, not for "a frame of silence"
        await asyncio.sleep(dues[22] - time.monotonic() + 0.5 * PERIOD)
        return sink, dues

    sink, dues = asyncio.run(scenario())
    predicted = [(at, f) for at, f in sink.got if f["seq"] >= 20]
    assert [f["seq"] for _, f in predicted[:3]] == [20, 21, 22]
    for at, f in predicted[:3]:
        assert {e["state"] for e in f["stations"]} == {"predicted"}
        due = dues[f["seq"]]
        # at its due time, give or take a loaded machine's delay of the loop (tens of ms):
        # not at the silence check (a second) that a missing timer would leave it to
        assert due <= at < due + 0.25, (f["seq"], at - due)
