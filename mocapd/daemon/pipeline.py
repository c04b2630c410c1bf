"""Bytes in, published messages out: decoder -> frames -> gaps -> wire, with no I/O of its own.

The live daemon, ``replay`` and the tests all drive the same :class:`Pipeline`, so what a test
checks is what the daemon does. Time is passed in (host receive time, monotonic seconds), never
read here, which keeps the pipeline deterministic and replayable.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np

from mocapd.daemon import lane
from mocapd.daemon.config import CM_PER_UNIT, Config
from mocapd.daemon.frames import AssemblerSettings, Block, FrameAssembler, Reason, empty_block
from mocapd.daemon.gaps import (
    DueClock,
    FrameStore,
    GapPolicy,
    GapSettings,
    HoldPolicy,
    PredictPolicy,
    Release,
    store_capacity,
)
from mocapd.daemon.lane import LaneState, SteadyLane
from mocapd.daemon.messages import Message
from mocapd.daemon.wire import Batch, Encoder
from mocapd.drivers.base import Decoder, Event, Record, RecordRun
from mocapd.interp import FillSettings, Skeleton


class Pipeline:
    """One tracker's processing chain (see ``docs/architecture.md``)."""

    def __init__(self, config: Config, *, batch_frames: int = 0, steady_lane: bool = True) -> None:
        """``batch_frames``: frames one :meth:`feed_many` call brings at most (replay), so the
        frame store has room for them and a batch needs one fill call, not several.
        ``steady_lane``: :meth:`feed` may hand steady reads to the C lane (``lane.py``; hold
        mode only, and only where it was built), which gives the same messages."""
        from mocapd.drivers.registry import get_driver

        self.config = config
        t = config.tracker
        self.driver = get_driver(t.driver)
        self.device_settings = t.device_settings()
        self.decoder: Decoder = self.driver.decoder(self.device_settings, runs=True)
        device_unit = self.driver.position_unit(self.device_settings)
        cm_per = CM_PER_UNIT[t.units]
        glitch = config.fill.glitch
        self.assembler = FrameAssembler(
            AssemblerSettings(
                stations=t.stations,
                rate_hz=t.rate_hz,
                position_scale=CM_PER_UNIT[device_unit] / cm_per,
                jitter_s=t.jitter_s,
                stale=config.fill.stale,
                max_jump_frames=max(
                    config.fill.max_gap_frames + 1, round(t.silence_timeout_s * t.rate_hz)
                ),
                max_speed=(glitch.max_speed_m_s * 100.0 / cm_per) if glitch else float("inf"),
                max_angular_speed_deg_s=glitch.max_angular_speed_deg_s if glitch else float("inf"),
            ),
            record_fault=self._record_fault,
        )
        interp = fill_settings(config)
        self.gap_settings = GapSettings(
            skeleton=Skeleton.from_parents(t.stations, config.skeleton),
            interp=interp,
            max_gap_frames=config.fill.max_gap_frames,
            lookahead_frames=config.fill.lookahead_frames,
            context_frames=interp.context_frames,
            max_delay_s=config.fill.max_delay_s,
        )
        capacity = store_capacity(self.gap_settings, t.rate_hz, batch_frames)
        self.store = FrameStore(len(t.stations), capacity)
        self.policy: GapPolicy
        self.due: DueClock | None = None
        """Predict mode: when a frame that has not come is overdue (published predicted)."""
        if config.fill.mode == "hold":
            self.policy = HoldPolicy(self.store, self.gap_settings)
        else:
            self.policy = PredictPolicy(self.store, self.gap_settings)
            self.due = DueClock(1.0 / t.rate_hz, t.jitter_s)
        self._received_end = 0
        """seq after the newest frame that came (frames from there on were only predicted)."""
        self._next_due = float("inf")
        """Host time at which the next frame not yet stored is overdue (predict mode)."""
        self.encoder = Encoder(t.stations, t.units)
        self._reset_pending = False
        self._before_reset: list[Block] = []
        self._out = {
            "messages": 0,
            "frames_out": 0,
            "corrections_out": 0,
            "device_resets": 0,
            "steady_lane_frames": 0,
        }
        self._steady = False
        """The steady lane took the last read (hold mode: nothing is then held or partial)."""
        self._lane = (
            SteadyLane.build(
                self.decoder, self.assembler, self.store, self.policy, self.encoder, self._out
            )
            if steady_lane and self.due is None and lane.wanted()
            else None
        )

    def _record_fault(self, record: Record) -> str | None:
        return self.driver.record_fault(record)

    # --- the contract ------------------------------------------------------------------------

    def feed(self, data: bytes, t: float) -> list[Message]:
        """Bytes received at host time ``t``: the messages now due."""
        steady = self._lane
        if steady is not None and not self._reset_pending and not self.decoder.pending:
            taken = steady.feed(data, t)
            if taken is not None:
                self._steady = True
                return taken
        self._steady = False
        events = self.decoder.feed(data)
        if steady is not None and steady.learning and len(events) == 1:
            run = events[0]
            if type(run) is RecordRun:
                steady.learn(run)
        out = self._after_reset(t)
        out += self._process(self.assembler.feed(events, t), t)
        return out

    def feed_many(self, chunks: Sequence[tuple[float, bytes]]) -> list[Message]:
        """Several chunks ``(t, data)`` at once, for replay: the frames, their values and the
        hold decisions are those of feeding them one by one (decisions go by each frame's
        arrival time), for a fraction of the per-call cost. Corrections and held frames may
        come out later in the list than one-by-one feeding would give them."""
        if not chunks:
            return []
        events: list[Event] = []
        counts: list[int] = []
        for _, data in chunks:
            ev = self.decoder.feed(data)
            events += ev
            counts.append(len(ev))
        t = chunks[-1][0]
        times = np.repeat(np.array([c[0] for c in chunks], dtype=np.float64), counts)
        out = self._after_reset(t)
        out += self._process(self.assembler.feed(events, times), t)
        return out

    def poll(self, t: float) -> list[Message]:
        """Timers: a partial frame whose last stations are overdue, the hold deadline, and in
        predict mode frames that are overdue with nothing of them come (published predicted)."""
        if (
            not self._reset_pending
            and not self.assembler.pending
            and self.policy.idle()
            and t < self._next_due
        ):
            return []
        out = self._after_reset(t)
        if self.assembler.overdue(t):
            out += self._process(self.assembler.flush(t), t)
        elif not self.assembler.pending and t >= self._next_due:
            out += self._predict_overdue(t)
        out += self._step(t)
        return out

    def next_deadline(self, now: float, fallback: float) -> float | None:
        """When :meth:`poll` may next have something to do, for a caller that polls only
        then; ``None``: nothing before more bytes come (whose :meth:`feed` settles it).

        ``fallback`` is the caller's cadence while a frame is partial or frames are held (the
        hold deadline, a partial frame's last stations overdue). In predict mode the next
        frame is overdue at a known time, which may come sooner: a predicted frame then goes
        out at its due time, not at the next poll after it. A due time already past (the
        prediction limit reached, the device silent) is no reason to poll at once again.
        """
        if self._steady and not self._reset_pending:  # the lane took the last read: idle
            return None
        busy = self._reset_pending or self.assembler.pending or not self.policy.idle()
        when = fallback if busy else math.inf
        if now < self._next_due < when:
            when = self._next_due
        return when if when < math.inf else None

    def finish(self, t: float) -> list[Message]:
        """End of input: everything still held goes out (open gaps as lost).

        The decoder decides first on the bytes it held back, so a record cut short at the end
        of a capture is counted as rejected rather than silently forgotten."""
        out = self._process(self.assembler.feed(self.decoder.flush(), t), t)
        out += self._process(self.assembler.flush(t), t)
        out += self._step(t, final=True)
        return out

    def device_reset(self) -> None:
        """The port was reopened: bytes of a partial record are dropped, numbering restarts.

        Frames held for a gap, and a frame missing only its last stations, go out (the gap as
        lost) with the next :meth:`feed` or :meth:`poll`, since this call returns nothing.
        """
        self.decoder = self.driver.decoder(self.device_settings, runs=True)
        a = self.assembler
        # A frame missing only its last stations is kept: they will not come after a reset.
        self._before_reset = a.flush(float(a.pending.t[-1])) if a.pending else []
        a.reset()
        self._reset_pending = True
        self._out["device_resets"] += 1

    @property
    def steady_lane(self) -> SteadyLane | None:
        """The steady lane, where this pipeline has one (hold mode, the extension built)."""
        return self._lane

    def lane_state(self) -> LaneState | None:
        """The steady lane's reading of the assembler if the next read may be the lane's (what
        :meth:`feed` checks, and the reader thread's grant needs); ``None``: it may not."""
        lane = self._lane
        if lane is None or self._reset_pending or self.decoder.pending:
            return None
        return lane.ready()

    def published(self) -> tuple[int, int]:
        """Frames and corrections published so far."""
        return self._out["frames_out"], self._out["corrections_out"]

    @property
    def stats(self) -> dict[str, int | float]:
        """Counters for ``.../stats`` and systemd's STATUS= (monotonic since start)."""
        s: dict[str, int | float] = {}
        s.update(self.assembler.stats)
        s.update(self.policy.stats)
        s.update(self._out)
        s["held_now"] = self.store.end - self.policy.sent
        s["decoder_pending_bytes"] = self.decoder.pending
        return s

    # --- internals ---------------------------------------------------------------------------

    def _after_reset(self, t: float) -> list[Message]:
        if not self._reset_pending:
            return []
        self._reset_pending = False
        out = self._process(self._before_reset, t)
        self._before_reset = []
        out += self._step(t, final=True)
        self.store.restart(self.store.end)
        self.policy.restart()
        if self.due is not None:  # nothing is due until frames come again
            self.due.restart()
            self._next_due = float("inf")
        return out

    def _predict_overdue(self, t: float) -> list[Message]:
        """Frames overdue at ``t`` of which nothing came go out now, predicted (as frames
        all of whose entries were dropped), at most ``max_gap_frames`` after the newest frame
        that came: past that a gap is lost anyway, and a silent device gets no invented
        frames. Records of such a frame that come later replace the prediction, published as
        a correction (:meth:`PredictPolicy.absorb`)."""
        assert self.due is not None
        st = self.store
        limit = self._received_end + self.gap_settings.max_gap_frames
        n = 0
        while st.end + n < limit and self.due.due(st.end + n) <= t:
            n += 1
        if n == 0:
            return []
        blk = empty_block(st.end, n, len(self.config.tracker.stations))
        last = (self._received_end - 1) % st.cap
        blk.time[:] = (
            st.time[last] + (blk.seq - (self._received_end - 1)) / self.config.tracker.rate_hz
        )
        blk.arrival[:] = t
        st.append(blk)
        self.policy.stats["due_predicted_frames"] += n
        self._arm_due()
        return self._step(t)

    def _arm_due(self) -> None:
        if self.due is None:
            return
        if self.store.end < self._received_end + self.gap_settings.max_gap_frames:
            self._next_due = self.due.due(self.store.end)
        else:
            self._next_due = float("inf")

    def _process(self, blocks: list[Block], t: float) -> list[Message]:
        out: list[Message] = []
        piece = self.store.cap // 4
        for blk in blocks:
            if blk.restart:
                out += self._step(t, final=True)
                self.store.restart(int(blk.seq[0]))
                self.policy.restart()
                if self.due is not None:
                    self.due.restart()
            if self.due is not None:
                self._received_end = int(blk.seq[-1]) + 1
                came = (blk.reason != Reason.DROPPED).any(axis=1)
                self.due.observe(blk.seq[came], blk.arrival[came])
            if int(blk.seq[0]) < self.store.end:  # frames published at their due time
                assert isinstance(self.policy, PredictPolicy)
                rest = self.policy.absorb(blk)
                if rest is None:
                    out += self._step(t)
                    continue
                blk = rest
            for a in range(0, blk.n, piece):
                part = blk.slice(a, a + piece) if blk.n > piece else blk
                room = self.store.cap - piece - (self.store.end - self.policy.sent)
                if room < part.n:  # never overwrite held frames: give up holding them
                    out += self._step(t, final=True)
                self.store.append(part)
                if self.policy.idle_after(part):
                    out += self._encode_block(part)  # the steady state: straight out
                else:
                    out += self._step(t)
        self._arm_due()
        return out

    def _encode_block(self, b: Block) -> list[Message]:
        """Frames that need no policy (all measured, nothing held): encoded from the block."""
        self.policy.sent = self.store.end
        payloads = self.encoder.encode(
            Batch(b.seq, b.time, b.state, b.reason, b.pos, b.euler, b.quat, b.error)
        )
        self._out["frames_out"] += b.n
        self._out["messages"] += b.n
        return [Message(s, "frame", p) for s, p in zip(b.seq.tolist(), payloads, strict=True)]

    def _step(self, t: float, final: bool = False) -> list[Message]:
        out = self._encode(self.policy.step(t, final))
        out += self._encode(self.policy.corrections(final))
        return out

    def _encode(self, releases: list[Release]) -> list[Message]:
        out: list[Message] = []
        for r in releases:
            payloads = self.encoder.encode(self.store.batch(r.a, r.b), correction=r.correction)
            kind: Literal["frame", "correction"] = "correction" if r.correction else "frame"
            out += [Message(s, kind, p) for s, p in zip(range(r.a, r.b), payloads, strict=True)]
            self._out["corrections_out" if r.correction else "frames_out"] += r.b - r.a
        self._out["messages"] += len(out)
        return out


def fill_settings(config: Config) -> FillSettings:
    """The interpolator's settings: the file's interp keys, with the daemon's look-ahead and gap
    limit so the interpolator reads exactly the frames the daemon waits for."""
    m = dict(config.fill.interp)
    m.setdefault("lookahead_frames", config.fill.lookahead_frames)
    m.setdefault("max_gap_frames", config.fill.max_gap_frames)
    return FillSettings.from_mapping(m)
