"""The steady lane: a live read of whole, all-measured frames, handled in C from bytes to payload.

At a LIBERTY's full rate (16 stations, 240 Hz) nearly every read of the port is one such
frame, and nothing is held. The Python path for it, decoder run -> frame assembler -> frame
store -> encoder, costs about 0.7 M instructions a frame, mostly numpy's fixed cost per call on
arrays of 16 rows; at 240 reads a second that alone was several times the goal of 2 % of a core
for the whole daemon. The lane does the same work in one C call (``_lane.c``), on the read's
bytes before the decoder sees them: it judges the records as the decoder would (the decoder
then holds nothing back, and its state does not change), checks them as
``FrameAssembler._steady_packed`` does, writes the frames into the :class:`FrameStore` as
``FrameStore.append`` does, and prints the payloads as ``Encoder.encode`` does, every float
operation as numpy does it, so its frames, stored values and payloads are the Python path's to
the bit (``tests/daemon/test_lane.py`` feeds both the same streams and compares everything).

It takes a read only when the Python path would take it the same way with nothing to decide:
a hold-mode pipeline with nothing held, no frame partly assembled, no gap declared lost
still open; whole frames (1 to ``STEADY_MAX_FRAMES``) of the configured stations in order,
each record's header bytes those of a frame the Python path accepted (station and error are
functions of the header alone) and its other bytes in the sets the decoder's own pattern
allows (:meth:`FixedRecordFraming.allowed_bytes`), each frame's counter one after the last,
timestamps one period apart (to within ``Judge.grid``), no stale repeat, every number
printable, and no record start inside the last record that could begin a header (the decoder
would hold that record back; the framing judges the starts, and the C half remembers those
it judged no header). Anything else it declines without changing anything, and the read goes
the Python way, which remains the reference: it handles every case, and it is what runs
where the extension could not be built.
"""

from __future__ import annotations

import math
import os
from typing import NamedTuple

from mocapd.drivers.base import Decoder, PackedRecords
from mocapd.drivers.framing import FramedDecoder
from mocapd.drivers.polhemus import FixedRecordFraming, RecordOffsets
from mocapd.pipeline.evidence import SPIKE_PAST
from mocapd.pipeline.flips import EXTRAPOLATED, FLIP_RATIO
from mocapd.pipeline.frames import GATE_MARGIN, RAW_SPANS, FrameAssembler
from mocapd.pipeline.gaps import FrameStore, GapPolicy
from mocapd.pipeline.messages import Message
from mocapd.pipeline.wire import Encoder

try:
    from mocapd.fastpath._lane import Lane
except ImportError:  # not built (no C compiler at install): the Python path does it all
    Lane = None  # type: ignore[assignment,misc]


class LaneState(NamedTuple):
    """What the C half reads of the assembler (``FrameAssembler``'s attributes)."""

    next_seq: int
    last_fc: int
    last_ts: int
    """-1: none yet."""
    ts_epoch: int
    anchor_time: float
    anchor_seq: int


_new = tuple.__new__
"""Messages made as tuples of their type: a NamedTuple's own ``__new__`` is a Python call."""


ENV = "MOCAPD_STEADY_LANE"
"""``MOCAPD_STEADY_LANE=off`` in the environment runs the Python path only (to compare them)."""


def wanted() -> bool:
    """Whether pipelines use the lane: the extension was built, and the environment does not
    turn it off."""
    return Lane is not None and os.environ.get(ENV, "").strip().lower() != "off"


class SteadyLane:
    """The lane of one pipeline: its C half and the Python bookkeeping around it."""

    def __init__(
        self,
        c: Lane,
        framing: FixedRecordFraming,
        assembler: FrameAssembler,
        store: FrameStore,
        policy: GapPolicy,
        counts: dict[str, int],
    ) -> None:
        self.c = c
        """The C half (the reader thread, ``stream.py``, runs it too)."""
        self._framing = framing
        self._allowed: bytes | None = None
        """:meth:`FixedRecordFraming.allowed_bytes`, probed at the first :meth:`learn`."""
        self._asm = assembler
        self._store = store
        self._policy = policy
        self._counts = counts
        """The pipeline's message counters, which the frames taken here count in."""
        self._n_st = assembler.n_st
        self.learning = False
        """The last read was declined for its header bytes: :meth:`learn` may learn them from
        that read, decoded."""

    @classmethod
    def build(
        cls,
        decoder: Decoder,
        assembler: FrameAssembler,
        store: FrameStore,
        policy: GapPolicy,
        encoder: Encoder,
        counts: dict[str, int],
    ) -> SteadyLane | None:
        """The lane for ``decoder``'s records, or ``None`` where it cannot serve: the
        extension missing, or records it cannot read (Polhemus binary
        records with a frame counter, a position and Euler angles: every LIBERTY and PATRIOT
        output list with items 2, 4 and 9)."""
        if Lane is None or not isinstance(decoder, FramedDecoder):
            return None
        framing = decoder.framing
        if not isinstance(framing, FixedRecordFraming) or any(
            item.field == "button" for item in framing.layout.items
        ):  # stylus buttons are published by the Python path only
            return None
        o: RecordOffsets = framing.layout.packed.offsets
        has_pos, has_euler, has_quat = o.present
        if o.frame_count is None or not (has_pos and has_euler):
            return None
        columns = tuple(c for (lo, hi), p in zip(RAW_SPANS, o.present, strict=True) if p
                        for c in range(lo, hi))  # fmt: skip
        texts = encoder.steady_texts()
        pos_dec, euler_dec, quat_dec = encoder.decimals
        ts_off, ts_width = o.timestamp or (0, 0)
        # Spikes off: infinite steps and -1 cosines, which nothing exceeds.
        gate = assembler.gate
        suspect_jump2, suspect_past2, suspect_cos, suspect_past_cos = gate.suspects[GATE_MARGIN]
        spike_jump2, spike_past2, spike_cos, spike_past_cos = gate.spike_suspects[GATE_MARGIN]
        # Gate._flipped_only at the steady paths' margin: floors, caps (in the flips' noise
        # bounds) and the turn's as half angles
        floor, cap = SPIKE_PAST * GATE_MARGIN, EXTRAPOLATED / GATE_MARGIN
        turns = math.isfinite(gate.flip_turn_deg)
        flip_turn, flip_turn_cap = (
            (math.radians(gate.flip_turn_deg * k) / 2 for k in (floor, cap)) if turns
            else (0.0, 0.0))  # fmt: skip
        c = Lane(
            size=o.size,
            header_size=o.header_size,
            stations=assembler.n_st,
            spans=o.spans,
            columns=columns,
            euler_at=3,
            quat_at=6 if has_quat else -1,
            timestamp=ts_off,
            timestamp_width=ts_width,
            frame_count=o.frame_count[0],
            frame_count_width=o.frame_count[1],
            stale=assembler.s.stale,
            scale=assembler.s.position_scale,
            period=assembler.period,
            position_decimals=pos_dec,
            euler_decimals=euler_dec,
            quat_decimals=quat_dec,
            texts=texts,
            arrays=(store.seq, store.time, store.arrival, store.state, store.reason, store.pos,
                    store.euler, store.quat, store.error, store.decided, policy.lost_open,
                    assembler.last_raw, assembler.prev_raw, assembler.third_raw),
            start=framing.start,
            gate_jump2=assembler.gate.wide_jump2,
            gate_cos=assembler.gate.wide_turn_cos,
            suspect_jump2=suspect_jump2,
            suspect_past2=suspect_past2,
            suspect_cos=suspect_cos,
            suspect_past_cos=suspect_past_cos,
            spike_jump2=spike_jump2,
            spike_past2=spike_past2,
            spike_cos=spike_cos,
            spike_past_cos=spike_past_cos,
            flip_floor2=(gate.flip_pos * floor) ** 2,
            flip_turn_floor=flip_turn,
            flip_cap2=(gate.flip_pos * cap) ** 2,
            flip_turn_cap=flip_turn_cap,
            flip_ratio=FLIP_RATIO * GATE_MARGIN if gate.code is not None else 0.0,
            flip_euler_sd=gate.flip_values[GATE_MARGIN][0] if turns else 0.0,
            flip_quat_sd=gate.flip_values[GATE_MARGIN][1] if turns else 0.0,
            timestamp_grid=assembler.judge.grid,
        )  # fmt: skip
        return cls(c, framing, assembler, store, policy, counts)

    def retext(self, encoder: Encoder) -> None:
        """Print the encoder's header texts from now on (the frames' epoch changed)."""
        self.c.retext(encoder.steady_texts())

    def ready(self, held: bool = False) -> LaneState | None:
        """The assembler's state as the C half reads it, if the lane may take the next read:
        the assembler :attr:`~mocapd.pipeline.frames.FrameAssembler.steady` and nothing held
        (the store's newest frame published), or frames held if ``held`` (:meth:`take`).
        ``None``: the next read is the Python path's."""
        asm = self._asm
        seq = asm.next_seq
        if not asm.steady or seq != self._store.end or (self._policy.sent != seq and not held):
            return None
        assert seq is not None and asm.last_fc is not None  # steady: numbering started
        last_ts = asm.last_ts
        return LaneState(
            seq,
            asm.last_fc,
            -1 if last_ts is None else last_ts,
            asm.ts_epoch,
            asm.anchor_time,
            asm.anchor_seq,
        )

    def feed(self, data: bytes, t: float) -> list[Message] | None:
        """The messages of ``data``, read at ``t`` with nothing held back by the decoder, if
        the lane takes it (its frames are then stored, numbered and counted); ``None``: the
        read is the Python path's.

        This runs for nearly every read of a live port, so it is kept flat."""
        got = self.take(data, t, held=False)
        if got is None:
            return None
        seq, payloads = got
        if len(payloads) == 1:
            return [_new(Message, (seq, "frame", payloads[0]))]
        return [_new(Message, (seq + i, "frame", p)) for i, p in enumerate(payloads)]

    def take(self, data: bytes, t: float, held: bool = True) -> tuple[int, list[bytes]] | None:
        """``data`` (as for :meth:`feed`) into the store, if the lane takes it; with ``held``,
        whatever the policy holds: its frames are stored and numbered, and ``(first seq,
        payloads)`` is returned for the caller to publish when the policy releases them
        (``feed_many``: a replay's frames after a gap, held until it is filled, are the lane's
        too; of the counters, only ``steady_lane_frames`` counts them here); ``None``: the read
        is the Python path's."""
        state = self.ready(held=held)
        if state is None:
            return None
        got = self.c.feed(data, t, state)
        if got is True:
            if not self._holds_nothing_back(data):
                return None
            self.c.no_header(data)
            got = self.c.feed(data, t, state)
        if got is None or isinstance(got, bool):  # True again: more starts than it remembers
            self.learning = got is False
            return None
        self.advance(len(got.payloads), got.last_ts, got.ts_epoch, got.last_time,
                     published=not held)  # fmt: skip
        return state.next_seq, got.payloads

    def _holds_nothing_back(self, data: bytes) -> bool:
        """Whether the decoder, given ``data`` (a read the C half took but for the record
        starts inside its last record), would emit it all: those starts are no header
        (:meth:`FixedRecordFraming.inner_records` finds none there, its own test in ``run``).
        The C half is then told of them, and takes reads with the same header bytes at the
        same places from then on without asking again: a sensor at rest whose values hold
        the start bytes sends them in every record."""
        framing = self._framing
        return next(framing.inner_records(data, len(data) - framing.layout.size), None) is None

    def advance(
        self, k: int, last_ts: int, ts_epoch: int, last_time: float, published: bool = True
    ) -> None:
        """Number, store and count ``k`` frames the C half took (here or in the reader thread,
        ``stream.py``), with the timestamp state it left (``last_ts`` -1: none); ``published``:
        they go out now (else the caller publishes them later, :meth:`take`)."""
        asm = self._asm
        asm.steady_advance(k, None if last_ts < 0 else last_ts, ts_epoch, last_time)
        assert asm.next_seq is not None
        self._store.end = asm.next_seq
        counts = self._counts
        counts["steady_lane_frames"] += k
        if published:
            self._policy.sent = asm.next_seq
            counts["frames_out"] += k
            counts["messages"] += k

    def learn(self, packed: PackedRecords) -> None:
        """Learn the header bytes from ``packed`` (the decoded read the lane last declined for
        its headers) if its first frame is one the steady path takes: the configured
        stations in order, no device error; and, the first time, the values each record
        byte may take."""
        self.learning = False
        n_st = self._n_st
        if packed.n < n_st:
            return
        a = packed.arrays()
        if (a.station[:n_st] == self._asm.pattern[:n_st]).all() and not a.error[:n_st].any():
            if self._allowed is None:
                first = packed.data[: self._framing.layout.size]
                self._allowed = self._framing.allowed_bytes(first)
            self.c.learn(packed.data, self._allowed)
