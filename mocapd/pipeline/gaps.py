"""When frames go out and what their missing entries become: the ``hold`` and ``predict`` modes.

Both keep recent frames in a :class:`FrameStore` (a ring of numpy arrays indexed by ``seq``, so
no array is rebuilt per frame) and ask the interpolator for fills on a window of measured
context around each gap: ``context`` frames before it, ``lookahead`` after its closing frame.

``hold`` (default): frames go out in ``seq`` order as soon as they are complete while nothing is
missing. A missing entry holds its frame and every later one until its gap closes and the
look-ahead frames have arrived; then the fill and the held frames go out. A gap longer than
``max_gap_frames`` is never filled in part: its entries go out ``lost``. No frame is held longer
than ``max_delay_s`` (checked on every call, including :meth:`poll`): at the deadline a closed gap
is filled with the context there is and an open one goes out ``lost`` to its end.

``predict``: no frame waits. A missing entry goes out at once as ``predicted`` (extrapolated from
the frames before); when its gap closes, the fill of the same entries goes out as a correction
(the whole frame again, marked ``correction``). A gap that outgrows ``max_gap_frames`` goes on
``lost``, and its predicted frames are corrected to ``lost``. A frame of which nothing came is
published predicted when it is overdue (:class:`DueClock`, driven by ``Pipeline.poll``), not
one period later when the next frame shows it missing; if its records then come after all, they
go out as that frame's correction (``measured`` entries), so no ``seq`` is published twice.

The rest of a frame closed before its last stations came (a read later than its deadline) is
that frame's measurements in both modes (:meth:`GapPolicy.absorb`): ``hold`` takes it into the
frame still held (a frame out already stays as it went), ``predict`` corrects the frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mocapd.interp import (
    FillResult,
    FillSettings,
    Skeleton,
    extrapolate,
    fill_gaps,
    matrix_to_euler,
    matrix_to_quat,
    quat_to_matrix,
)
from mocapd.pipeline.frames import TIMING_CREEP, Batch, Block, Reason, State

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

Interp = Callable[[FloatArray, FloatArray, NDArray[np.bool_], Skeleton, FillSettings], FillResult]


_PREDICTED = int(State.PREDICTED)
"""As a plain integer: an enum member in a comparison costs an attribute lookup each time."""
_MEASURED, _FILLED, _LOST = int(State.MEASURED), int(State.FILLED), int(State.LOST)
_FAR = 1 << 62
"""Beyond any ``seq``: the bound of a window that reads nothing."""


def missing(state: NDArray[np.int8]) -> NDArray[np.bool_]:
    """Entries without a measurement (or fill) to use: lost, or only predicted so far."""
    return state >= _PREDICTED


class FrameStore:
    """The last ``capacity`` frames, by ``seq``, as preallocated arrays (a ring)."""

    def __init__(self, n_stations: int, capacity: int) -> None:
        self.cap = capacity
        c, s = capacity, n_stations
        self.seq = np.zeros(c, dtype=np.int64)
        self.time = np.zeros(c)
        self.arrival = np.zeros(c)
        self.state = np.zeros((c, s), dtype=np.int8)
        self.reason = np.zeros((c, s), dtype=np.int8)
        self.pos = np.zeros((c, s, 3))
        self.euler = np.zeros((c, s, 3))
        self.quat = np.zeros((c, s, 4))
        self.error = np.zeros((c, s), dtype=np.int64)
        self.button = np.full((c, s), -1, dtype=np.int64)
        """Stylus buttons of measured entries (-1: none)."""
        self.buttons = False
        """Whether any frame stored carried buttons (the encoder prints them then)."""
        self.decided = np.zeros((c, s), dtype=bool)
        """Missing entries whose fate is settled (lost for good, or filled / predicted)."""
        self.start = 0
        """Oldest seq a fill may use: the first frame after the last restart."""
        self.end = 0
        """Next seq to be written."""

    def restart(self, seq: int) -> None:
        self.start = self.end = seq

    def rows(self, a: int, b: int) -> IntArray:
        return np.arange(a, b, dtype=np.int64) % self.cap

    def span(self, a: int, b: int) -> slice | IntArray:
        """Rows of frames ``a..b-1``: a slice (cheap views and copies) unless the ring wraps."""
        i, j = a % self.cap, (b - 1) % self.cap + 1
        return slice(i, j) if i < j else self.rows(a, b)

    def append(self, blk: Block) -> None:
        assert blk.n <= self.cap and int(blk.seq[0]) == self.end
        r = self.span(self.end, self.end + blk.n)
        self.seq[r], self.time[r], self.arrival[r] = blk.seq, blk.time, blk.arrival
        self.state[r], self.reason[r], self.error[r] = blk.state, blk.reason, blk.error
        self.pos[r], self.euler[r], self.quat[r] = blk.pos, blk.euler, blk.quat
        if blk.button is not None:
            self.button[r] = blk.button
            self.buttons = True
        elif self.buttons:
            self.button[r] = -1
        self.decided[r] = False
        self.end += blk.n

    def batch(self, a: int, b: int) -> Batch:
        """Frames ``a..b-1`` for the encoder (contiguous slices when the ring does not wrap)."""
        return self.at(self.span(a, b))

    def at(self, rows: slice | IntArray) -> Batch:
        """The frames of ``rows`` of the ring, in that order, for the encoder."""
        return Batch(
            seq=self.seq[rows],
            time=self.time[rows],
            state=self.state[rows],
            reason=self.reason[rows],
            pos=self.pos[rows],
            euler=self.euler[rows],
            quat=self.quat[rows],
            error=self.error[rows],
            button=self.button[rows] if self.buttons else None,
        )


class DueClock:
    """When a frame that has not come is overdue (predict mode's timer).

    Frame ``k`` is expected by ``lead + k P``, the lower envelope of ``arrival - k P`` over the
    received frames (as :class:`mocapd.pipeline.frames.TimingModel` keeps it, creeping up by
    ``TIMING_CREEP`` to follow clock drift), plus the largest extra latency a received frame
    had in the last second or two (a USB-serial adapter that delivers four frames per read
    makes the first of them three periods late, every time: that is no drop) plus the jitter
    allowance. So a frame is predicted only when it is later than any recent frame was.
    """

    WINDOW_S = 1.0
    """The slack is the largest extra latency of the current and the previous window."""

    def __init__(self, period_s: float, jitter_s: float) -> None:
        self.period, self.jitter = period_s, jitter_s
        self.restart()

    def restart(self) -> None:
        self.base: int | None = None
        """A seq of the current numbering, so that ``seq - base`` is small."""
        self.lead = 0.0
        self.last_t = 0.0
        self.slack = [0.0, 0.0]
        self.window_end = 0.0

    def observe(self, seq: IntArray, arrival: FloatArray) -> None:
        """Frames ``seq`` (received, at least in part) completed at host times ``arrival``."""
        if seq.size == 0:
            return
        if self.base is None:
            self.base = int(seq[0])
            self.lead = float(arrival[0])
            self.last_t = self.window_end = float(arrival[0])
        k = (seq - self.base).astype(np.float64) * self.period
        t = float(arrival[-1])
        self.lead = min(
            self.lead + TIMING_CREEP * max(0.0, t - self.last_t), float(np.min(arrival - k))
        )
        self.last_t = t
        if t > self.window_end:
            self.slack = [self.slack[1], 0.0] if t < self.window_end + self.WINDOW_S else [0.0, 0.0]
            self.window_end = t + self.WINDOW_S
        self.slack[1] = max(self.slack[1], float(np.max(arrival - k)) - self.lead)

    def due(self, seq: int) -> float:
        """Host time after which frame ``seq`` is overdue (inf before any frame was seen)."""
        if self.base is None:
            return math.inf
        late = self.jitter + max(self.slack)
        return self.lead + (seq - self.base) * self.period + late


@dataclass(frozen=True)
class Gap:
    """Missing entries ``lo..hi-1`` of station column ``j``; ``closed``: seq ``hi`` is measured."""

    j: int
    lo: int
    hi: int
    closed: bool


@dataclass(frozen=True)
class GapSettings:
    skeleton: Skeleton
    interp: FillSettings
    max_gap_frames: int
    lookahead_frames: int
    context_frames: int
    max_delay_s: float


@dataclass(frozen=True)
class Release:
    """Frames ``a..b-1`` are due to go out (``correction``: again, corrected)."""

    a: int
    b: int
    correction: bool = False


class GapPolicy:
    """What the two modes share: finding runs of missing entries and filling them."""

    def __init__(self, store: FrameStore, settings: GapSettings) -> None:
        self.store = store
        self.s = settings
        self._parts: dict[tuple[int, ...], Skeleton] = {}
        """The skeletons of the station sets fills have read (:meth:`_part`)."""
        self.sent = store.end
        """Next seq to publish."""
        self.lost_open = np.zeros(store.state.shape[1], dtype=bool)
        """Per station: a run declared lost is still open; its later entries are lost too."""
        self.stats: dict[str, float] = {
            "filled": 0,
            "predicted": 0,
            "lost": 0,
            "corrections": 0,
            "held_frames": 0,
            "deadline_releases": 0,
            "max_hold_s": 0.0,
            "late_measured": 0,
        }

    def restart(self) -> None:
        self.sent = self.store.end
        self.lost_open[:] = False

    # --- runs --------------------------------------------------------------------------------

    def open_gaps(self, a: int, b: int) -> list[Gap]:
        """Undecided missing runs that touch frames ``a..b-1``, each extended to its full extent
        in the store (back to its first missing frame, forward to its closing frame).

        This runs at every feed and poll while frames are held, for every station with a gap:
        the store's states from ``a`` on are read once, as integers, not per run."""
        st = self.store
        miss = st.state[st.span(a, st.end)] >= _PREDICTED
        undecided = miss[: b - a] & ~st.decided[st.span(a, b)]
        gaps: list[Gap] = []
        for j in np.flatnonzero(undecided.any(axis=0)).tolist():
            seqs = a + undecided[:, j].nonzero()[0]
            present = (~miss[:, j]).nonzero()[0]
            k = 0
            while k < seqs.size:
                lo = int(seqs[k])
                after = present[present.searchsorted(lo - a) :]
                hi, closed = (a + int(after[0]), True) if after.size else (st.end, False)
                gaps.append(Gap(j, self._gap_start(j, lo), hi, closed))
                k = int(seqs.searchsorted(hi))
        return gaps

    def _gap_start(self, j: int, lo: int) -> int:
        st = self.store
        while lo > st.start and st.state[(lo - 1) % st.cap, j] >= _PREDICTED:
            lo -= 1
        return lo

    def _run_end(self, j: int, lo: int) -> tuple[int, bool]:
        st = self.store
        measured = (st.state[st.rows(lo, st.end), j] < _PREDICTED).nonzero()[0]
        if measured.size:
            return lo + int(measured[0]), True
        return st.end, False

    def fillable(self, gap: Gap) -> bool:
        """Not too long, and a measured frame before it to start from."""
        return gap.hi - gap.lo <= self.s.max_gap_frames and gap.lo > self.store.start

    def settle_lost(self, gap: Gap) -> None:
        """Every entry of ``gap`` goes out lost; if it is still open, so do its later entries."""
        st = self.store
        r = st.rows(gap.lo, gap.hi)
        st.decided[r, gap.j] = True
        if not gap.closed:
            self.lost_open[gap.j] = True

    def apply_lost_open(self, a: int, b: int) -> None:
        """New frames ``a..b-1`` continue runs declared lost: settle their entries."""
        st = self.store
        for j in self.lost_open.nonzero()[0]:
            rows = st.rows(a, b)
            measured = (~missing(st.state[rows, j])).nonzero()[0]
            upto = b if measured.size == 0 else a + int(measured[0])
            st.decided[st.rows(a, upto), j] = True
            if measured.size:
                self.lost_open[j] = False

    def ready_end(self, gap: Gap) -> int:
        """End (exclusive) of the frames a closed run's fill reads (:meth:`reads`), so a
        window reaching this far gives the same fill however many later frames a burst
        brought with it; beyond ``store.end`` while a gap it depends on is still open."""
        return self.reads(gap)[1]

    def reads(self, gap: Gap) -> tuple[int, int]:
        """Frames ``lo..end-1`` the fill of ``gap`` reads: ``context_frames`` before its last
        measured frame (``lo - 1``, which the interpolator counts back from) to
        ``lookahead_frames`` after its closing frame ``hi``; and for a child, what the fills
        of its ancestors' gaps read where the child uses their pose (its two end frames and
        its gap: a pose the same call fills), since those fills are made with it."""
        memo = self._reads
        if memo is not None and (got := memo.get(gap)) is not None:
            return got
        got = self._reads_of(gap)
        if memo is not None:
            memo[gap] = got
        return got

    _reads: dict[Gap, tuple[int, int]] | None = None
    """Within one hold step, :meth:`reads` of each run: it depends only on which entries are
    measured, which a step does not change (a fill is not a measurement), and a step asks for
    each run's several times (its look-ahead, the release's end, the fill's window)."""

    def _reads_of(self, gap: Gap) -> tuple[int, int]:
        st = self.store
        c, la = self.s.context_frames, self.s.lookahead_frames
        up_lo, up_end = self._ancestors(gap.j, max(gap.lo - 1, st.start), min(gap.hi, st.end - 1))
        return min(gap.lo - 1 - c, up_lo), max(gap.hi + 1 + la, up_end)

    def _ancestors(self, j: int, a: int, b: int) -> tuple[int, int]:
        """Frames ``lo..end-1`` that the fills of the gaps of ``j``'s ancestors read where
        ``j`` uses their pose in frames ``a..b`` (:meth:`reads`): the parent's run of
        entries that are not measured there, from its first to its closing frame, and what
        the parent's ancestors read over that run in turn. ``(_FAR, -_FAR)``: nothing.

        A dropped frame is a gap of every station of a chain, and each station's walk up the
        chain meets the same runs as its child's: one step's walks share them
        (:attr:`_walks`), so a chain of ``S`` stations costs ``S`` walks, not ``S²/2``."""
        memo = self._walks
        key = (j, a, b)
        if memo is not None and (got := memo.get(key)) is not None:
            return got
        got = self._ancestors_of(j, a, b)
        if memo is not None:
            memo[key] = got
        return got

    def _ancestors_of(self, j: int, a: int, b: int) -> tuple[int, int]:
        st = self.store
        p = int(self.s.skeleton.parent_index[j])
        if p < 0 or a > b:
            return _FAR, -_FAR
        absent = (st.state[st.span(a, b + 1), p] != _MEASURED).nonzero()[0]
        if absent.size == 0:
            return _FAR, -_FAR
        c, la = self.s.context_frames, self.s.lookahead_frames
        first, last = a + int(absent[0]), a + int(absent[-1])
        while first > st.start and st.state[(first - 1) % st.cap, p] != _MEASURED:
            first -= 1
        after = (st.state[st.span(last, st.end), p] == _MEASURED).nonzero()[0]
        hi = last + int(after[0]) if after.size else st.end
        if hi - first > self.s.max_gap_frames:  # never filled (lost): nothing to wait for
            return _FAR, -_FAR
        if after.size == 0:  # the ancestor's gap is still open: not ready
            return first - 1 - c, st.end + 1
        up_lo, up_end = self._ancestors(p, max(first - 1, st.start), hi)
        return min(first - 1 - c, up_lo), max(hi + 1 + la, up_end)

    _walks: dict[tuple[int, int, int], tuple[int, int]] | None = None
    """Within one hold step, :meth:`_ancestors` by station and frames (as :attr:`_reads`)."""

    def window(self, gaps: list[Gap], upto: int) -> IntArray:
        """Frames a fill of ``gaps`` reads (:meth:`reads`), up to ``upto``, in order: each run's,
        merged where they meet. One frame less before a gap, or an ancestor's gap cut short, and
        a fill alone in its call (live) would see less than the same fill in a larger call (a
        replay's batch) does. The frames between runs that are apart are left out (a replay's
        batch has a few gaps in a thousand frames, and the interpolator's cost is per frame):
        the interpolator then sees the last frame of one part and the first of the next as
        consecutive, which changes no fill: a run's part holds all that its fill reads, its
        gap's measured neighbours included, so the join is outside every gap it fills."""
        st, c = self.store, self.s.context_frames
        first = max(st.start, st.end - st.cap)
        spans = sorted(
            (max(first, lo), min(upto, end))
            for lo, end in (self.reads(r) if r.closed else (r.lo - 1 - c, upto) for r in gaps)
        )
        parts: list[IntArray] = []
        a, b = spans[0]
        for lo, end in spans[1:]:
            if lo > b:
                parts.append(np.arange(a, b, dtype=np.int64))
                a = lo
            b = max(b, end)
        parts.append(np.arange(a, b, dtype=np.int64))
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def _part(self, cols: IntArray) -> Skeleton:
        key = tuple(cols.tolist())
        got = self._parts.get(key)
        if got is None:
            got = self._parts[key] = self.s.skeleton.part(key)
        return got

    def interpolate(self, gaps: list[Gap], upto: int, fn: Interp, state: State) -> None:
        """Fill (or predict) exactly the entries of ``gaps`` from one window around them all.

        The interpolator reads only the context and look-ahead frames next to each gap, so one
        call for many gaps gives each the values its own window would; and only the stations
        their fills read (:meth:`Skeleton.read_by`), so a record lost in a chain of 16 costs
        a fill of two stations, not of sixteen.
        """
        st = self.store
        seqs = self.window(gaps, upto)
        rows = seqs % st.cap
        # Only measured entries are data: an entry filled by an earlier call is missing here
        # too, so a gap reads the same context whether its neighbour gap was filled before it
        # (live, one gap at a time) or in the same call (a replay's batch).
        gap = st.state[rows] != _MEASURED
        sk = self.s.skeleton
        # the entries to fill, station and seq, as Python lists (a gap or two per call, live:
        # an array per gap costs more)
        js: list[int] = []
        fs: list[int] = []
        for r in gaps:
            hi = min(r.hi, upto)
            js += [r.j] * (hi - r.lo)
            fs += range(r.lo, hi)
        j = np.array(js, dtype=np.intp)
        # (not np.unique: its first call imports a numpy module, 66 ms, on the live path)
        cols = sk.read_by(np.array(sorted({r.j for r in gaps}), dtype=np.intp), gap)
        part = sk if cols.size == len(sk.stations) else self._part(cols)
        gap, rows_c = gap[:, cols], rows[:, None]
        rot = quat_to_matrix(np.where(~gap[..., None], st.quat[rows_c, cols], 1.0))
        # (the interpolator ignores the positions of missing entries: no need to blank them)
        res = fn(st.pos[rows_c, cols], rot, gap, part, self.s.interp)
        k = seqs.searchsorted(np.array(fs, dtype=np.int64))
        c = cols.searchsorted(j)  # the stations' columns in the call
        st.decided[rows[k], j] = True
        ok = res.filled[k, c] & np.logical_and.reduce(np.isfinite(res.positions[k, c]), axis=1)
        k, j, c = k[ok], j[ok], c[ok]
        r = rows[k]
        st.state[r, j] = state
        st.pos[r, j] = res.positions[k, c]
        R = res.rotations[k, c]  # converted once for all runs: the conversions cost per call
        st.euler[r, j] = matrix_to_euler(R)
        st.quat[r, j] = matrix_to_quat(R)

    def count(self, a: int, b: int) -> None:
        """Count what frames ``a..b-1`` carry as they go out."""
        s = self.store.state[self.store.span(a, b)]
        self.stats["filled"] += int(np.count_nonzero(s == _FILLED))
        self.stats["predicted"] += int(np.count_nonzero(s == _PREDICTED))
        self.stats["lost"] += int(np.count_nonzero(s == _LOST))

    # --- records that come after their frame was stored ---------------------------------------

    def absorb(self, blk: Block) -> Block | None:
        """``blk`` begins with frames the store has already: the rest of a frame closed before
        its last stations came (``FrameAssembler.flush``), or in predict mode frames published
        predicted at their due time before anything of them came. Its measured entries replace
        what the store has for them, in the frames that may still change (:meth:`open_from`),
        and count as ``late_measured``; the reasons and device errors its records gave replace
        the store's, an entry no record of ``blk`` named keeps its own. Returns the part of
        ``blk`` not yet stored."""
        st = self.store
        a = int(blk.seq[0])
        k = min(blk.n, st.end - a)
        lo = min(k, max(0, self.open_from() - a, st.start - a, st.end - st.cap - a))
        if lo < k:
            rows = st.rows(a + lo, a + k)
            state, reason = blk.state[lo:k], blk.reason[lo:k]
            came = state == State.MEASURED
            said = came | (reason != Reason.DROPPED)  # a record came, intact or not
            f, j = np.nonzero(came)
            r, fb = rows[f], f + lo
            st.state[r, j] = State.MEASURED
            st.pos[r, j], st.euler[r, j] = blk.pos[fb, j], blk.euler[fb, j]
            st.quat[r, j] = blk.quat[fb, j]
            if blk.button is not None:
                st.button[r, j] = blk.button[fb, j]
                st.buttons = True
            st.reason[rows] = np.where(said, np.where(came, Reason.NONE, reason), st.reason[rows])
            st.error[rows] = np.where(said, blk.error[lo:k], st.error[rows])
            st.time[rows] = blk.time[lo:k]  # the device's, or interpolated between frames
            self.stats["late_measured"] += int(f.size)
            self.taken(rows, came)
        return blk.slice(k, blk.n) if k < blk.n else None

    def open_from(self) -> int:
        """The first ``seq`` whose stored entries a late measurement may still change."""
        raise NotImplementedError

    def taken(self, rows: IntArray, came: NDArray[np.bool_]) -> None:
        """The store's frames ``rows`` took the measured entries ``came`` (:meth:`absorb`)."""

    # --- the interface both modes implement ---------------------------------------------------

    def idle(self) -> bool:
        """Nothing held and nothing to correct: timers have nothing to do."""
        return self.sent == self.store.end

    def idle_after(self, blk: Block) -> bool:
        """``blk``, just appended, can go out as it is: the policy was idle before it and every
        entry is measured (so :meth:`step` would release it unchanged, counting nothing)."""
        return (  # cheapest test first; MEASURED is 0, so any nonzero state is not measured
            self.sent == self.store.end - blk.n
            and not blk.state.any()
            and not self.lost_open.any()
            and self.idle_before()
        )

    def idle_before(self) -> bool:
        """Mode-specific part of :meth:`idle_after` (predict: no correction pending)."""
        return True

    def step(self, t: float, final: bool = False) -> list[Release]:
        """Settle what can be settled at host time ``t`` (``final``: end of input) and say
        which frames go out."""
        raise NotImplementedError

    def corrections(self, final: bool = False) -> list[Release]:
        """Frames to send again, corrected; called after the frames of :meth:`step` were
        encoded, since correcting changes the stored entries."""
        return []


class HoldPolicy(GapPolicy):
    """Hold later frames until a gap is filled (see the module docstring).

    Decisions depend on arrival times, not on when :meth:`step` runs: a gap is filled when its
    look-ahead frames arrived within ``max_delay_s`` of its first frame; otherwise, once that
    deadline has passed, it is filled from the frames that had arrived by then (if its closing
    frame had) or goes out lost. So a replay fed in large batches decides as the live daemon
    fed chunk by chunk did.
    """

    waits: tuple[int, float] = (-1, -math.inf)
    """After a step that left frames held: the store's end at which a gap it waits for may
    first be settled, and the soonest hold deadline of those gaps. Until that many frames have
    come or that deadline passes, another step would decide nothing (decisions go by arrival
    times and deadlines only), so it returns at once: the poll timer runs every period while
    frames are held, frames come every period, and a step walks every gap."""

    _soonest = math.inf
    """The soonest hold deadline met in the step under way (:meth:`_resolve`)."""
    _need = _FAR
    """The least store end at which a gap met in the step under way may be settled: a closed
    gap when the frames its fill reads have come (:meth:`reads`), an open one when its
    closing frame and look-ahead may have, or when it grows too long to fill."""

    def restart(self) -> None:
        super().restart()
        self.waits = (-1, -math.inf)

    def step(self, t: float, final: bool = False) -> list[Release]:
        st = self.store
        if not final and st.end < self.waits[0] and t <= self.waits[1]:
            return []
        self._soonest, self._need = math.inf, _FAR
        self._reads, self._walks = {}, {}
        try:
            out = self._step(t, final)
        finally:
            self._reads = self._walks = None
        self.waits = (self._need, self._soonest) if self.sent < st.end else (-1, -math.inf)
        return out

    def _step(self, t: float, final: bool) -> list[Release]:
        st = self.store
        out: list[Release] = []
        self.apply_lost_open(self.sent, st.end)
        while self.sent < st.end:
            a = self.sent
            rows = st.span(a, st.end)
            blocked = (missing(st.state[rows]) & ~st.decided[rows]).any(axis=1)
            if not np.count_nonzero(blocked):
                out.append(self._release(a, st.end, t))
                break
            first = a + int(blocked.argmax())
            if first > a:
                out.append(self._release(a, first, t))
            self._resolve(first, t, final)
            row = first % st.cap
            if np.count_nonzero(missing(st.state[row]) & ~st.decided[row]):
                break  # its gap must wait
        return out

    def _resolve(self, f: int, t: float, final: bool) -> None:
        """Settle every run from frame ``f`` on that can be settled now."""
        st, la = self.store, self.s.lookahead_frames
        full: list[Gap] = []
        """Gaps whose look-ahead came in time: filled together, in one call."""
        cut: dict[int, list[Gap]] = {}
        """Gaps filled at a deadline or at the end, by the end of what they may read."""
        for gap in self.open_gaps(f, st.end):
            if not self.fillable(gap):
                self.settle_lost(gap)
                continue
            deadline = float(st.arrival[gap.lo % st.cap]) + self.s.max_delay_s
            late = final or t > deadline
            if not late:
                self._soonest = min(self._soonest, deadline)
            if gap.closed:
                # ready_end walks the run's ancestors (a chain of 16 stations: 16 runs each
                # walking up to 15 ancestors, 9 ms a call): not before its own look-ahead came,
                # which is the least it can be.
                soon = gap.hi + 1 + la <= st.end
                ready = self.ready_end(gap) if soon else st.end + 1
                if ready <= st.end and st.arrival[(ready - 1) % st.cap] <= deadline:
                    full.append(gap)
                elif final:
                    cut.setdefault(st.end, []).append(gap)
                elif late and st.arrival[gap.hi % st.cap] <= deadline:
                    # At the deadline the gap had closed: fill from what had arrived by then.
                    came = st.arrival[st.rows(gap.hi, st.end)] <= deadline
                    upto = gap.hi + int(np.argmin(came)) if not came.all() else st.end
                    cut.setdefault(upto, []).append(gap)
                    self.stats["deadline_releases"] += 1
                elif late:
                    self.settle_lost(gap)
                    self.stats["deadline_releases"] += 1
                elif ready > st.end:  # else it waits for its deadline only
                    self._need = min(self._need, ready if soon else gap.hi + 1 + la)
            elif late:
                self.settle_lost(gap)
                self.stats["deadline_releases"] += int(not final)
            else:  # it may close with the next frame, or grow too long to fill
                self._need = min(self._need, st.end + 1 + la, gap.lo + self.s.max_gap_frames + 1)
        if full:
            upto = max(self.ready_end(r) for r in full)
            self.interpolate(full, upto, fill_gaps, State.FILLED)
        for upto, gaps in cut.items():
            self.interpolate(gaps, upto, fill_gaps, State.FILLED)

    def open_from(self) -> int:
        return self.sent  # a frame out already keeps what it had: no seq goes out twice

    def taken(self, rows: IntArray, came: NDArray[np.bool_]) -> None:
        self.waits = (-1, -math.inf)  # a gap closed or shrank: the next step decides anew

    def _release(self, a: int, b: int, t: float) -> Release:
        st = self.store
        held = t - st.arrival[st.span(a, b)]
        self.stats["max_hold_s"] = max(self.stats["max_hold_s"], float(held.max()))
        self.stats["held_frames"] += int(np.count_nonzero(held > 0))
        self.count(a, b)
        self.sent = b
        return Release(a, b)


class PredictPolicy(GapPolicy):
    """Never hold; predict missing entries, correct them when the gap closes."""

    def __init__(self, store: FrameStore, settings: GapSettings) -> None:
        super().__init__(store, settings)
        self.predicted = np.zeros_like(store.decided)
        """Entries published as predicted whose correction is still to come."""
        self.late: list[Release] = []
        """Frames published before (some of) their records came: corrections due."""
        self.stats["late_frames"] = 0
        self.stats["due_predicted_frames"] = 0

    def open_from(self) -> int:
        return self.store.start  # every stored frame may be corrected

    def taken(self, rows: IntArray, came: NDArray[np.bool_]) -> None:
        """The frames of ``rows`` went out before the measured entries ``came`` came: those are
        no longer predictions to correct, and the frames go out again as corrections."""
        f, j = np.nonzero(came)
        self.predicted[rows[f], j] = False
        arrived = np.asarray(came.any(axis=1), dtype=bool)
        if arrived.any():
            a = int(self.store.seq[rows[0]])
            lo, hi = a + int(np.argmax(arrived)), a + arrived.size - int(np.argmax(arrived[::-1]))
            self.late.append(Release(lo, hi, correction=True))
            self.stats["late_frames"] += int(np.count_nonzero(arrived))

    def step(self, t: float, final: bool = False) -> list[Release]:
        st = self.store
        out: list[Release] = []
        self.apply_lost_open(self.sent, st.end)
        a, b = self.sent, st.end
        if a < b:
            todo: list[Gap] = []
            for gap in self.open_gaps(a, b):
                if self.fillable(gap):
                    todo.append(gap)
                    continue
                if gap.lo > st.start and gap.lo + self.s.max_gap_frames > a:
                    # Live, its first max_gap_frames entries went out predicted before it was
                    # known to be too long (corrected to lost below): the same here.
                    todo.append(Gap(gap.j, gap.lo, gap.lo + self.s.max_gap_frames, False))
                self.settle_lost(gap)
            # Each run predicted from its own past only: its window ends where the run does (so
            # it is open there), as it was when its frames went out one by one.
            for gap in todo:
                self.interpolate([gap], min(gap.hi, b), extrapolate, State.PREDICTED)
                r = st.rows(gap.lo, min(gap.hi, b))
                self.predicted[r, gap.j] = st.state[r, gap.j] == State.PREDICTED
            self.count(a, b)
            self.sent = b
            out.append(Release(a, b))
        return out

    def corrections(self, final: bool = False) -> list[Release]:
        out = self._correct(final) if self.open_predictions else []
        merged = _merge(out + self.late)
        self.late = []
        self.stats["corrections"] += sum(m.b - m.a for m in merged)
        return merged

    def idle(self) -> bool:
        return self.sent == self.store.end and not self.open_predictions and not self.late

    def idle_before(self) -> bool:
        return not self.open_predictions and not self.late

    @property
    def open_predictions(self) -> bool:
        st = self.store
        lo = max(st.start, st.end - st.cap + 1)
        return bool(self.predicted[st.rows(lo, self.sent)].any())

    def _correct(self, final: bool) -> list[Release]:
        """Corrections for predicted runs that closed (with their look-ahead) or outgrew the
        limit; at the end of input, for all of them."""
        st = self.store
        lo = max(st.start, st.end - st.cap + 1)
        rows = st.rows(lo, self.sent)
        gaps: list[Gap] = []
        for j in np.flatnonzero(self.predicted[rows].any(axis=0)):
            seqs = lo + self.predicted[rows, j].nonzero()[0]
            k = 0
            while k < seqs.size:
                hi, closed = self._run_end(int(j), int(seqs[k]))
                gaps.append(Gap(int(j), self._gap_start(int(j), int(seqs[k])), hi, closed))
                k = int(np.searchsorted(seqs, hi))
        lost: list[Gap] = []
        fills: list[Gap] = []
        for gap in gaps:
            if gap.hi - gap.lo > self.s.max_gap_frames or (final and not gap.closed):
                lost.append(gap)
            elif gap.closed and (final or self.ready_end(gap) <= st.end):
                fills.append(gap)
        for gap in lost + fills:  # predictions are never context for the fill
            st.state[st.rows(gap.lo, gap.hi), gap.j] = State.LOST
        for gap in lost:
            self.settle_lost(gap)
        if fills:
            upto = min(st.end, max(self.ready_end(r) for r in fills))
            self.interpolate(fills, upto, fill_gaps, State.FILLED)
        out: list[Release] = []
        for gap in lost + fills:
            r = st.rows(gap.lo, min(gap.hi, self.sent))
            self.predicted[r, gap.j] = False
            self.stats["filled"] += int(np.count_nonzero(st.state[r, gap.j] == State.FILLED))
            out.append(Release(gap.lo, min(gap.hi, self.sent), correction=True))
        return out


def _merge(releases: list[Release]) -> list[Release]:
    """One correction per frame: overlapping ranges of several stations merged."""
    if not releases:
        return []
    spans = sorted((r.a, r.b) for r in releases)
    merged = [list(spans[0])]
    for a, b in spans[1:]:
        if a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    return [Release(a, b, correction=True) for a, b in merged]


def store_capacity(settings: GapSettings, rate_hz: float, call_frames: int) -> int:
    """Room for the longest hold, the context a fill reads on both sides and the frames one
    call can append (``call_frames``: a live read's, a replay batch's), and at least four
    calls' frames (a replay's batches then keep the steady lane while a gap is held: 1.2 % more
    of a replay's frames than with one), as a power of two (16 stations at 240 Hz, live: 1024
    frames, 1.6 MB)."""
    held = math.ceil(settings.max_delay_s * rate_hz) + settings.max_gap_frames
    need = held + 2 * (settings.context_frames + settings.lookahead_frames) + 64 + call_frames
    need = max(need, 4 * call_frames)
    return 1 << (need * 2 - 1).bit_length()


__all__ = ["FrameStore", "GapPolicy", "HoldPolicy", "PredictPolicy", "Reason", "Release"]
