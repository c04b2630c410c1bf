"""Bytes in, published messages out: decoder -> frames -> gaps -> wire, with no I/O of its own.

The live daemon, ``replay`` and the tests all drive the same :class:`Pipeline`, so what a test
checks is what the daemon does. Time is passed in (host receive time, monotonic seconds), never
read here, which keeps the pipeline deterministic and replayable.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mocapd.config import CM_PER_UNIT, Config
from mocapd.drivers.base import Decoder, Event, PackedRecords, Record
from mocapd.fastpath import lane
from mocapd.fastpath.lane import LaneState, SteadyLane
from mocapd.interp import FillSettings, Skeleton
from mocapd.pipeline.evidence import SPIKE_NOISE_CM, SPIKE_NOISE_DEG, spike_bounds, spike_reach
from mocapd.pipeline.frames import (
    STEADY_MAX_FRAMES,
    AssemblerSettings,
    Batch,
    Block,
    FrameAssembler,
    IntArray,
    Reason,
    empty_block,
)
from mocapd.pipeline.gaps import (
    DueClock,
    FrameStore,
    GapPolicy,
    GapSettings,
    HoldPolicy,
    PredictPolicy,
    Release,
    store_capacity,
)
from mocapd.pipeline.messages import Message, frames
from mocapd.pipeline.wire import Encoder

LANE_RUN_WORTH = 4
"""Chunks the lane must take in a row in :meth:`Pipeline.feed_many` to have paid for the Python
call after them: a chunk costs the Python path about 80 us in a large batch and the lane 15,
a Python call of one chunk 340. After a chunk the lane declines (a gap, a stale repeat) the
Python path takes that chunk alone, and the lane the next ones; after a shorter run the Python
batch doubles instead, so a stream the lane can take only now and then (1 % of the records
dropped, reads cut across records) goes the Python way in batches, nearly as fast as without
the lane."""
READ_MAX_BYTES = 65536
"""The most bytes one read of a live port brings (``mocapd.live.serial_input`` reads at most
this): with the frame's size it bounds the frames :meth:`Pipeline.feed` may store at once."""


class Pipeline:
    """One tracker's processing chain (see ``docs/architecture.md``)."""

    def __init__(
        self, config: Config, *, call_bytes: int = READ_MAX_BYTES, steady_lane: bool = True
    ) -> None:
        """``call_bytes``: bytes one :meth:`feed` or :meth:`feed_many` call brings at most (a
        live read; a replay's batch), so the frame store has room for their frames and a batch
        needs one fill call, not several.
        ``steady_lane``: :meth:`feed` may hand steady reads to the C lane (``lane.py``; hold
        mode only, and only where it was built), which gives the same messages."""
        from mocapd.drivers.registry import frame_bytes, get_driver

        self.config = config
        t = config.tracker
        self.driver = get_driver(t.driver)
        self.device_settings = t.device_settings()
        self.decoder: Decoder = self.driver.decoder(self.device_settings, packed=True)
        device_unit = self.driver.position_unit(self.device_settings)
        cm_per = CM_PER_UNIT[t.units]
        spike_pos, spike_turn = spike_bounds(t.rate_hz, CM_PER_UNIT[device_unit])
        reach_pos, reach_turn = spike_reach(t.rate_hz, CM_PER_UNIT[device_unit])
        # Spikes are judged where the jump gate is: its keys turn the value checks off.
        if not config.fill.gate_speed_m_s:
            spike_pos = reach_pos = float("inf")
        if not config.fill.gate_turn_deg_s:
            spike_turn = reach_turn = float("inf")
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
                jump_per_frame=config.fill.gate_speed_m_s
                * 100.0
                / CM_PER_UNIT[device_unit]
                / t.rate_hz
                or float("inf"),
                turn_per_frame_deg=config.fill.gate_turn_deg_s / t.rate_hz or float("inf"),
                spike_pos=spike_pos,
                spike_turn_deg=spike_turn,
                reach_pos=reach_pos,
                reach_turn_deg=reach_turn,
                value_code=self.driver.value_code(self.device_settings),
                flip_pos=SPIKE_NOISE_CM / CM_PER_UNIT[device_unit],
                flip_turn_deg=SPIKE_NOISE_DEG,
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
        self.frame_bytes = frame_bytes(self.driver, self.device_settings)
        """Bytes of one device frame (:func:`mocapd.drivers.registry.frame_bytes`)."""
        capacity = store_capacity(self.gap_settings, t.rate_hz, call_bytes // self.frame_bytes + 1)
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
        self._held: deque[tuple[int, list[bytes]]] = deque()
        """Payloads the lane made in :meth:`feed_many` for frames not yet published, in batches
        ``(first seq, payloads)`` in ``seq`` order: the policy releases those frames, and
        :meth:`_publish` sends these payloads for them rather than encoding them again."""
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
            st = self.store
            if self.policy.sent < st.end and (
                st.end - self.policy.sent + STEADY_MAX_FRAMES <= st.cap - st.cap // 4
            ):
                # Frames are held for a gap: the lane stores this read's frames as the
                # Python path would (_process: append, then a policy step) and keeps their
                # payloads until the policy releases them (_publish).
                got = steady.take(data, t)
                if got is not None:
                    self._steady = False
                    self._hold(*got)
                    return self._step(t)
        self._steady = False
        events = self.decoder.feed(data)
        if steady is not None and steady.learning and len(events) == 1:
            packed = events[0]
            if type(packed) is PackedRecords:
                steady.learn(packed)
        out = self._after_reset(t)
        out += self._process(self.assembler.feed(events, t), t)
        return out

    def feed_many(self, chunks: Sequence[tuple[float, bytes]]) -> list[Message]:
        """Several chunks ``(t, data)`` at once, for replay: the frames, their values and the
        hold decisions are those of feeding them one by one (decisions go by each frame's
        arrival time), for a fraction of the per-call cost. Corrections and held frames may
        come out later in the list than one-by-one feeding would give them.

        With the steady lane, each chunk is offered to it first (:meth:`_feed_lane`): the
        messages and counters are those of the Python path alone."""
        if not chunks:
            return []
        t = chunks[-1][0]
        out = self._after_reset(t)
        if self._lane is None:
            out += self._process(self._assemble(chunks), t)
        else:
            out += self._feed_lane(chunks, t)
        return out

    def _assemble(self, chunks: Sequence[tuple[float, bytes]]) -> list[Block]:
        """The frames of ``chunks``, decoded and assembled in one call, each record at its
        chunk's time. The lane learns header bytes from the first chunk, as :meth:`feed` from
        a read: it is the chunk the lane declined, if it declined for its headers."""
        events: list[Event] = []
        counts: list[int] = []
        for _, data in chunks:
            ev = self.decoder.feed(data)
            events += ev
            counts.append(len(ev))
        steady = self._lane
        if steady is not None and steady.learning and counts[0] == 1:
            packed = events[0]
            if type(packed) is PackedRecords:
                steady.learn(packed)
        times = np.repeat(np.array([c[0] for c in chunks], dtype=np.float64), counts)
        return self.assembler.feed(events, times)

    def _feed_lane(self, chunks: Sequence[tuple[float, bytes]], t: float) -> list[Message]:
        """:meth:`feed_many` with the steady lane (hold mode), ``t`` the last chunk's time.

        Each chunk the lane takes goes into the store as the Python path would have put its
        frames there, whether frames are held or not; the others go the Python way, in
        batches (:data:`LANE_RUN_WORTH`). What goes out is decided as :meth:`_process`
        decides for the Python path's block of the call (its frames up to a restart), once
        the block is complete (:meth:`_close`): straight out if all its frames are measured
        with nothing held before them, else through the policy at ``t``; the lane's payloads
        wait in :attr:`_held` meanwhile. So the messages, their order and the counters are
        the Python path's, and a replay's gaps are filled in one call per batch, not one
        each."""
        steady = self._lane
        assert steady is not None
        st, policy = self.store, self.policy
        piece = st.cap // 4
        block = _Block(st.end, policy.idle())
        out: list[Message] = []
        i, n, batch, run = 0, len(chunks), 1, LANE_RUN_WORTH
        while i < n:
            if (
                not self.decoder.pending
                and st.end - block.start + STEADY_MAX_FRAMES <= piece
                and st.end - policy.sent + STEADY_MAX_FRAMES <= st.cap - piece
            ):
                tc, data = chunks[i]
                got = steady.take(data, tc)
                if got is not None:
                    self._hold(*got)
                    i, run = i + 1, run + 1
                    continue
            batch, run = 1 if run >= LANE_RUN_WORTH else 2 * batch, 0
            j = min(n, i + batch)
            out += self._append(self._assemble(chunks[i:j]), block, t)
            i = j
        out += self._close(block, t)
        return out

    def _append(self, blocks: list[Block], block: _Block, t: float) -> list[Message]:
        """The Python path's frames into the store in :meth:`_feed_lane`, as :meth:`_process`
        stores the call's block: in pieces of a quarter of the store from its start, room
        made first by giving up held frames if need be. What goes out after each piece is
        left to :meth:`_close`, when the piece is complete (the lane's frames that follow may
        be part of it). Near a piece's end, and where held frames fill the store, the lane
        is not offered chunks, so the Python path's frames alone meet those limits."""
        out: list[Message] = []
        st = self.store
        piece = st.cap // 4
        for blk in blocks:
            if int(blk.seq[0]) < st.end:  # the late rest of a frame closed early (held, or
                self.policy.absorb(blk)  # out already); nothing after it in the block
                continue
            if blk.restart:
                out += self._close(block, t)
                out += self._step(t, final=True)
                self._begin_epoch(blk.epoch)
                st.restart(int(blk.seq[0]))
                self.policy.restart()
                block.open(st.end, True)
            a = 0
            while a < blk.n:
                if st.end - block.start == piece:
                    out += self._close(block, t)
                b = min(blk.n, a + piece - (st.end - block.start))
                part = blk if b - a == blk.n else blk.slice(a, b)
                if st.cap - piece - (st.end - self.policy.sent) < part.n:
                    out += self._close(block, t)  # never overwrite held frames: give up
                    out += self._step(t, final=True)  # holding them (see _process)
                    block.open(st.end, self.policy.idle())
                st.append(part)
                block.clean = block.clean and not part.state.any()
                a = b
        return out

    def _close(self, block: _Block, t: float) -> list[Message]:
        """The end of a block in :meth:`_feed_lane`: its frames go out as :meth:`_process`
        sends an appended block, straight out if all are measured with nothing held before
        them (:meth:`_encode_block`), else through the policy at ``t``. The next block starts
        after it."""
        st, policy = self.store, self.policy
        a, b = block.start, st.end
        out: list[Message] = []
        if b > a:
            if block.idle and block.clean and not policy.lost_open.any():
                policy.sent = b
                out = self._publish(a, b)
                self._out["frames_out"] += b - a
                self._out["messages"] += b - a
            else:
                out = self._step(t)
        block.open(b, policy.idle())
        return out

    def _hold(self, seq: int, payloads: list[bytes]) -> None:
        """Keep the lane's payloads of frames ``seq...`` until they are published."""
        held = self._held
        if held:
            first, last = held[-1]
            if first + len(last) == seq:
                last += payloads
                return
        held.append((seq, payloads))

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
            out += self._process(self.assembler.close_overdue(t), t)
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
        out += self._process(self.assembler.flush(t, ended=True), t)
        out += self._step(t, final=True)
        return out

    def device_reset(self) -> None:
        """The port was reopened: bytes of a partial record are dropped, numbering restarts.

        Frames held for a gap, and a frame missing only its last stations, go out (the gap as
        lost) with the next :meth:`feed` or :meth:`poll`, since this call returns nothing.
        """
        self.decoder = self.driver.decoder(self.device_settings, packed=True)
        a = self.assembler
        # A frame missing only its last stations is kept: they will not come after a reset.
        self._before_reset = a.flush(float(a.pending.t[-1]), ended=True) if a.pending else []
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
        a correction (:meth:`GapPolicy.absorb`)."""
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
                self._begin_epoch(blk.epoch)
                self.store.restart(int(blk.seq[0]))
                self.policy.restart()
                if self.due is not None:
                    self.due.restart()
            if self.due is not None:
                self._received_end = max(self._received_end, int(blk.seq[-1]) + 1)
                came = (blk.reason != Reason.DROPPED).any(axis=1)
                self.due.observe(blk.seq[came], blk.arrival[came])
            if int(blk.seq[0]) < self.store.end:  # stored already: published at their due
                rest = self.policy.absorb(blk)  # time, or the late rest of a frame closed early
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

    def _begin_epoch(self, epoch: int) -> None:
        """Frames from here on belong to numbering ``epoch`` (a restart or a reopen; all
        before it went out): the encoder prints it, and the lane's texts with it."""
        if epoch != self.encoder.epoch:
            self.encoder.set_epoch(epoch)
            if self._lane is not None:
                self._lane.retext(self.encoder)

    def _encode_block(self, b: Block) -> list[Message]:
        """Frames that need no policy (all measured, nothing held): encoded from the block."""
        self.policy.sent = self.store.end
        payloads = self.encoder.encode(
            Batch(b.seq, b.time, b.state, b.reason, b.pos, b.euler, b.quat, b.error, b.button)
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
            if r.correction:
                payloads = self.encoder.encode(self.store.batch(r.a, r.b), correction=True)
                out += [
                    Message(s, "correction", p)
                    for s, p in zip(range(r.a, r.b), payloads, strict=True)
                ]
                self._out["corrections_out"] += r.b - r.a
            else:
                out += self._publish(r.a, r.b)
                self._out["frames_out"] += r.b - r.a
        self._out["messages"] += len(out)
        return out

    def _publish(self, a: int, b: int) -> list[Message]:
        """Frames ``a..b-1`` as they go out: the payloads the lane made for them where it did
        (:attr:`_held`; a frame the lane takes is all measured, so nothing changes it while it
        is held), the encoder's for the rest, in one call (its cost is mostly per call)."""
        held, st = self._held, self.store
        if not held or held[0][0] >= b:
            return frames(a, self.encoder.encode(st.batch(a, b)))
        pieces: list[tuple[int, list[bytes] | int]] = []
        """In order, from a seq on: the lane's payloads, or how many frames to encode."""
        rows: list[IntArray] = []
        while a < b:
            assert not held or held[0][0] >= a, "held payloads of frames already published"
            if held and held[0][0] == a:
                payloads = held.popleft()[1]
                k = len(payloads)
                # A release ends before a frame with a gap or at the store's end, never
                # among the lane's frames (all measured).
                assert a + k <= b, "a release ends among the lane's frames"
                pieces.append((a, payloads))
            else:
                k = min(b, held[0][0]) - a if held else b - a
                pieces.append((a, k))
                rows.append(st.rows(a, a + k))
            a += k
        encoded = self.encoder.encode(st.at(np.concatenate(rows))) if rows else []
        out: list[Message] = []
        at = 0
        for first, got in pieces:
            if isinstance(got, int):
                out += frames(first, encoded[at : at + got])
                at += got
            else:
                out += frames(first, got)
        return out


@dataclass
class _Block:
    """The block of frames :meth:`Pipeline._feed_lane` is building: those of the call from
    ``seq`` ``start`` on (up to a restart), whether the policy held nothing before them, and
    whether all are measured."""

    start: int
    idle: bool
    clean: bool = True

    def open(self, start: int, idle: bool) -> None:
        self.start, self.idle, self.clean = start, idle, True


def fill_settings(config: Config) -> FillSettings:
    """The interpolator's settings: the file's interp keys, with the daemon's look-ahead and gap
    limit so the interpolator reads exactly the frames the daemon waits for."""
    return config.fill.settings()
