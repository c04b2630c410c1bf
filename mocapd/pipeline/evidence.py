"""Which frame each record belongs to, judged from the evidence of the records around it.

The Polhemus formats carry a frame counter (item 9) and a timestamp (item 8, ms) but no
checksum, so a flipped bit in either field is invisible to the decoder. Records come in frame
order, and inside a frame in station order; drops only remove records. So a record is where it
claims to be when it *continues* the last accepted record: the same frame and a later station,
or the next frame (counter one on, timestamp one period on) and the station order starting
again. That is the steady state and is accepted at once. Any other record is an anomaly and is
judged by the next record:

* the next record continues it, and it is a plausible step forward from the last accepted one
  (frames lost in between): accepted;
* the next record continues it, and it jumps back or further ahead than ``max_jump`` frames:
  a device restart, confirmed, accepted (the frame numbering starts afresh there);
* the next record continues it, and it claims the frame (and a station not after) of the last
  accepted record: the device re-sent a record it had sent (a counter or timestamp that did
  not advance): a *repeat*, dropped from the stream (that sample went out already);
* otherwise (the next record continues from before it): the record is *corrupt*; it costs its
  own entry and nothing around it.

Without a next record yet the anomalous record waits (its frame is held back, which only ever
happens on an anomaly); at the end of the input a plausible step forward is taken and anything
else is corrupt.

Where the records carry a counter it numbers the frames and the timestamp must agree with it
(``dt / period`` within :func:`timestamp_grid` of the counter step, the steady lane's own
test); with a timestamp only, the timestamp numbers them, and a frame's timestamp further off
a whole number of periods from the frame before is an anomaly. Inside a frame only the first
record's timestamp is read (that is the frame's time), as the steady lane does.

Values are judged the same way (:func:`spikes`): a record further from each of its station's
neighbours than they are from each other, and from their midpoint further than a body moves in
two periods, left the path and came back: a flipped bit in a value, which no framing sees.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

WRAP = 2**32
"""Frame counters and timestamps are 32-bit on the wire."""

TS_GRID = 1.0 / 3.0
"""How far, in periods, a frame's timestamp may be from a whole number of periods after the
frame before it (:func:`timestamp_grid`). A step half a period off is numbered one way
against the frame before and the other way against the frame after: one flipped bit there
(8 ms at 60 Hz) would number a frame twice over, invent a frame between, and shift every
frame after it. A third of a period keeps real steps, which miss by at most the clock's
resolution, and that half apart."""
TS_RESOLUTION_MS = 1.0
"""The devices' clock counts whole milliseconds: a real step misses a whole number of
periods by up to 1 ms (a quarter of a period at 240 Hz, half of one at 500 Hz)."""


def timestamp_grid(period_s: float) -> float:
    """How far, in periods, a real timestamp step may miss a whole number of periods:
    :data:`TS_GRID`, or the clock's resolution where that is more (faster than 333 Hz), and
    always under half a period (from 500 Hz every step but one of exactly half a period off
    rounds to a frame count, as it would without the grid: the clock cannot tell a flip of
    half a period from its own rounding; one exactly half a period off is an anomaly, for
    the judge and the steady paths alike)."""
    return min(0.5 - 1e-9, max(TS_GRID, TS_RESOLUTION_MS / (period_s * 1000.0)))


ACCEPT, CORRUPT, REPEAT = 0, 1, 2
"""Outcome of each intact record."""
_BOTH = 3
"""Internal outcome: the record names a station the frame has already (a flipped station
number): it and the record it collides with are corrupt, since nothing tells which is right."""

_NORMAL, _FORWARD, _DUP, _BAD = 0, 1, 2, 3
"""How a record relates to the one before it: continues it, steps forward past lost records,
claims its frame again, jumps back or too far ahead."""


@dataclass
class Anchor:
    """The last accepted record: its frame counter (-1: none), the timestamp of its frame's
    first record (-1: none), its station, and whether its frame is closed (published: a record
    of that frame can only be a repeat)."""

    fc: int
    fts: int
    st: int
    closed: bool


@dataclass
class Verdict:
    """The judgement of a call's intact records (indices into the arrays given)."""

    outcome: NDArray[np.int8]
    """ACCEPT, CORRUPT or REPEAT per record."""
    new_frame: BoolArray
    """An accepted record that starts a frame (it is not in the frame of the accepted record
    before it)."""
    hold: int | None
    """The first record that waits for its confirmation (it and what follows are not judged)."""


class Judge:
    """Judges records by counter and/or timestamp (see the module docstring)."""

    def __init__(self, period_s: float, max_jump: int) -> None:
        self.p_ms = period_s * 1000.0
        self.max_jump = max_jump
        self.grid = timestamp_grid(period_s)
        """How far (periods) a timestamp step may miss a whole number of periods."""

    def _rel(
        self, a: Anchor, fc: int, ts: int, st: int, has_fc: bool, has_ts: bool
    ) -> tuple[int, int, bool]:
        """How record (fc, ts, st) relates to anchor ``a``, its step in frames, and whether its
        timestamp agrees with its counter (always, without either)."""
        if has_fc:
            if a.fc < 0:
                return _FORWARD, 1, True
            d = (fc - a.fc) % WRAP
        else:
            if a.fts < 0:
                return _FORWARD, 1, True
            x = _signed(ts - a.fts) / self.p_ms
            d = round(x)
            if d < 0 or (d > 0 and abs(x - d) > self.grid):  # back, or off the period's grid
                return _BAD, max(d, 0), True
        if d == 0:
            return (_NORMAL if st > a.st and not a.closed else _DUP), 0, True
        if d > self.max_jump:
            return _BAD, d, True
        agrees = not (has_fc and has_ts and a.fts >= 0) or (
            abs(((ts - a.fts) % WRAP) / self.p_ms - d) <= self.grid
        )
        return (_NORMAL if d == 1 and st <= a.st else _FORWARD), d, agrees

    def _pairs(
        self, st: IntArray, fc: IntArray | None, ts: IntArray | None
    ) -> tuple[BoolArray, BoolArray]:
        """For records k >= 1: does k continue k - 1 (``ok``), does it start a frame (``nf``).
        A filter only: every record it does not pass is judged one by one."""
        n = st.shape[0]
        ok = np.zeros(n, dtype=bool)
        nf = np.zeros(n, dtype=bool)
        if n < 2:
            return ok, nf
        if fc is not None:
            d = (fc[1:] - fc[:-1]) % WRAP
        else:
            assert ts is not None
            x = _signed(ts[1:] - ts[:-1]) / self.p_ms
            d = np.rint(x).astype(np.int64)
        inc = st[1:] > st[:-1]
        one = (d == 1) & ~inc
        if fc is None:
            one &= np.abs(x - 1.0) <= self.grid
        elif ts is not None:
            # The frame's time is its first record's: compare first records.
            begins = np.concatenate([[True], d != 0])
            first_ts = ts[begins.nonzero()[0]][begins.cumsum() - 1]
            one &= np.abs(((ts[1:] - first_ts[:-1]) % WRAP) / self.p_ms - 1.0) <= self.grid
        ok[1:] = ((d == 0) & inc) | one
        nf[1:] = d != 0
        return ok, nf

    def judge(
        self,
        st: IntArray,
        fc: IntArray | None,
        ts: IntArray | None,
        anchor: Anchor | None,
        final: bool,
        resent: BoolArray | None = None,
    ) -> tuple[Verdict, Anchor | None]:
        """Judge intact records ``st`` / ``fc`` / ``ts`` (counter or timestamp may be None)
        after ``anchor`` (None: the stream starts here); ``resent``: a record's values are
        bit for bit those of the record before it. Returns the verdict and the anchor after
        the last judged record."""
        n = st.shape[0]
        has_fc, has_ts = fc is not None, ts is not None
        outcome = np.zeros(n, dtype=np.int8)
        new_frame = np.zeros(n, dtype=bool)
        if n == 0:
            return Verdict(outcome, new_frame, None), anchor
        ok, nf = self._pairs(st, fc, ts)
        new_frame[:] = nf
        fcl = fc.tolist() if fc is not None else [-1] * n
        tsl = ts.tolist() if ts is not None else [-1] * n
        stl = st.tolist()
        # Records the filter does not pass, in order; record 0 is always judged.
        todo = (~ok).nonzero()[0].tolist()
        if not todo or todo[0] != 0:
            todo.insert(0, 0)
        a = anchor
        a_at = -1  # index of the anchor's record in this call (-1: before it)
        carry = False  # a frame's first record turned out corrupt: the next accepted starts it
        hold: int | None = None
        ti = 0
        i = 0  # next record to judge
        while i < n:
            # Records up to the next one to judge continue each other: accept them.
            while ti < len(todo) and todo[ti] < i:
                ti += 1
            nxt = todo[ti] if ti < len(todo) else n
            if nxt > i:
                assert a is not None
                last_nf = nf[i:nxt].nonzero()[0]
                fts = tsl[i + int(last_nf[-1])] if last_nf.size else a.fts
                a = Anchor(fcl[nxt - 1], fts, stl[nxt - 1], False)
                a_at = nxt - 1
                if carry:
                    new_frame[i], carry = True, False
                i = nxt
                if i >= n:
                    break
            collides = 0 <= a_at == i - 1 and not (resent is not None and resent[i])
            got = self._decide(a, i, fcl, tsl, stl, has_fc, has_ts, final, collides)
            if got is None:
                hold = i
                break
            result, a_new, starts = got
            if result == _BOTH:
                result = CORRUPT
                if a_at >= 0:
                    outcome[a_at] = CORRUPT
                    carry = carry or bool(new_frame[a_at])
            outcome[i] = result
            if result == ACCEPT:
                a, a_at = a_new, i
                new_frame[i] = starts or carry
                carry = False
            i += 1
            if (
                result != ACCEPT
                and i < n
                and (not todo or ti + 1 >= len(todo) or todo[ti + 1] != i)
            ):
                todo.insert(ti + 1, i)  # judged against the anchor, not the dropped record
            ti += 1
        return Verdict(outcome, new_frame, hold), a

    def _decide(
        self,
        a: Anchor | None,
        i: int,
        fcl: list[int],
        tsl: list[int],
        stl: list[int],
        has_fc: bool,
        has_ts: bool,
        final: bool,
        collides: bool,
    ) -> tuple[int, Anchor, bool] | None:
        """Record ``i`` against anchor ``a`` and the next record: (outcome, anchor if accepted,
        starts a frame), or None if it must wait for the next record. ``collides``: the
        anchor is the record just before ``i``, with other values (so a station named twice
        in a row is not the same record sent again)."""
        fc, ts, st = fcl[i], tsl[i], stl[i]
        n = len(stl)
        if a is None:  # the stream's first record: the next one must continue it
            a_i = Anchor(fc, ts, st, False)
            if i + 1 >= n:
                return (ACCEPT, a_i, True) if final else None
            kind, _, agrees = self._rel(a_i, fcl[i + 1], tsl[i + 1], stl[i + 1], has_fc, has_ts)
            good = kind in (_NORMAL, _FORWARD) and agrees
            return (ACCEPT, a_i, True) if good else (CORRUPT, a_i, False)
        kind, d, agrees = self._rel(a, fc, ts, st, has_fc, has_ts)
        a_i = Anchor(fc, ts if d >= 1 or kind == _BAD else a.fts, st, False)
        plausible = kind in (_NORMAL, _FORWARD) and agrees
        if kind == _NORMAL and agrees:
            return ACCEPT, a_i, d >= 1
        if kind == _DUP and collides and st == a.st:
            return _BOTH, a_i, False  # one frame, one station named twice
        if kind == _NORMAL:  # (and the timestamp disagrees)
            # Only the timestamp is odd: the next frame's first record tells whether the
            # device clock was set anew (it agrees with this one) or this one is corrupt.
            k = i + 1
            while k < n and fcl[k] == fc:
                k += 1
            if k >= n:
                return None if not final else (CORRUPT, a_i, False)
            _, _, agrees_ik = self._rel(a_i, fcl[k], tsl[k], stl[k], has_fc, has_ts)
            return (ACCEPT, a_i, True) if agrees_ik else (CORRUPT, a_i, False)
        if i + 1 >= n:
            if not final:
                return None
            return (ACCEPT, a_i, True) if plausible else (CORRUPT, a_i, False)
        j = (fcl[i + 1], tsl[i + 1], stl[i + 1])
        k_ij, _, agrees_ij = self._rel(a_i, *j, has_fc, has_ts)
        k_aj, _, agrees_aj = self._rel(a, *j, has_fc, has_ts)
        follows_a = k_aj in (_NORMAL, _FORWARD) and agrees_aj
        if k_ij == _NORMAL and agrees_ij:  # the next record continues this one
            if kind in (_NORMAL, _FORWARD):
                return ACCEPT, a_i, True  # records lost before it, or the clock re-set
            if kind == _DUP:
                return REPEAT, a_i, False
            return (CORRUPT, a_i, False) if follows_a else (ACCEPT, a_i, True)  # a restart
        if follows_a:
            return CORRUPT, a_i, False
        return (ACCEPT, a_i, True) if plausible else (CORRUPT, a_i, False)


def _signed(dt: Any) -> Any:
    """A difference of 32-bit values as the nearest signed step (int or array)."""
    return (dt + WRAP // 2) % WRAP - WRAP // 2


# --- spikes: a record that leaves both its neighbours and comes back --------------------------

SPIKE_ACCEL_M_S2 = 1000.0
"""The largest acceleration a tracked body segment is taken to reach (about 100 g, above what
throwing and striking reach): a record further from its neighbours' midpoint than this over
its two periods allows (``a dt^2 / 2``) left a path no body follows."""
SPIKE_TURN_ACCEL_DEG_S2 = 1.0e6
"""The same for turns (deg/s^2); ``a dt^2 / 2`` exceeds 180 degrees below 53 Hz, so at such
rates no turn is judged a spike."""
SPIKE_NOISE_CM = 2.0
SPIKE_NOISE_DEG = 2.0
"""Added to both bounds, for the noise of the three records: about four times a magnetic
tracker's position noise at the far end of its range (it grows with the fourth power of the
distance from the source: 0.1-0.2 cm RMS near it, about 0.5 cm far out) and four times the
noisiest supported device's orientation noise (Flock of Birds, 0.5 degrees RMS)."""
SPIKE_STEP = 2.0 / 3.0
"""A spike beyond bound B has a step from its previous record beyond this part of B (the
midpoint is at most that step plus half the neighbours' distance, which is less than it): the
least step whose record waits for the next one."""
SPIKE_PAST = 0.5
"""A record within this part of the bound B of where its two previous records put it
(``2 prev - before``, the same step again; for turns the same turn again) is no spike, so it
waits for nothing: smooth motion, however fast, is not suspected. The extrapolation misses the
midpoint of the neighbours by 1.5 times the second difference of the motion, so a record damaged
by more than B is still beyond B/2 from it unless the true motion accelerates by more than
(B/2) / (1.5 dt^2) in that frame: at least SPIKE_ACCEL_M_S2 / 6 plus the noise allowance's
share (550 m/s^2 at 240 Hz, 230 at 100 Hz, 190 at 60 Hz)."""


def spike_bounds(rate_hz: float, cm_per_unit: float) -> tuple[float, float]:
    """The spike bounds at ``rate_hz``: position (device units, ``cm_per_unit`` cm each) and
    turn (degrees) by which a record may leave its neighbours' midpoint."""
    dt2 = 1.0 / (rate_hz * rate_hz)
    pos_cm = 100.0 * SPIKE_ACCEL_M_S2 * dt2 / 2.0 + SPIKE_NOISE_CM
    return pos_cm / cm_per_unit, SPIKE_TURN_ACCEL_DEG_S2 * dt2 / 2.0 + SPIKE_NOISE_DEG


def spike_reach(rate_hz: float, cm_per_unit: float) -> tuple[float, float]:
    """How far a record may be from where its two previous records put it (``2 p - b``; for
    turns the same turn again), position (device units) and turn (degrees): ``A dt^2`` plus
    the noise, the extrapolation's miss at constant acceleration. What judges a suspect whose
    next record never came (dropped, damaged, or not by the deadline)."""
    dt2 = 1.0 / (rate_hz * rate_hz)
    pos_cm = 100.0 * SPIKE_ACCEL_M_S2 * dt2 + SPIKE_NOISE_CM
    return pos_cm / cm_per_unit, SPIKE_TURN_ACCEL_DEG_S2 * dt2 + SPIKE_NOISE_DEG


class Departure(NamedTuple):
    """How far records left both their neighbours (:func:`departures`): ``mid`` (..., 3) and
    ``mid_dist`` the neighbours' midpoint and the distance from it, ``left`` whether the record
    is further from each neighbour than they are from each other, ``way`` how far it is from
    the way from one neighbour to the other (the segment between them); ``qm`` (..., 4),
    ``cos_mid``, ``left_turn`` and ``way_half`` the same for turns (the midpoint turn, the
    cosine of half the turn from it, and ``way_half`` the largest half angle from the midpoint
    turn of a turn on the way)."""

    mid: FloatArray
    mid_dist: FloatArray
    left: BoolArray
    way: FloatArray
    qm: FloatArray | None
    cos_mid: FloatArray | None
    left_turn: BoolArray | None
    way_half: FloatArray | None


def departures(
    pos: tuple[FloatArray, FloatArray, FloatArray],
    quat: tuple[FloatArray, FloatArray, FloatArray] | None,
    across: BoolArray | None = None,
) -> Departure:
    """The departures of records from their neighbours: ``pos`` / ``quat`` the previous,
    current and next records' (..., 3) positions and (..., 4) quaternions (None: turns not
    judged), one frame apart, or with ``across`` two frames before and one after (the record
    between lost): the path's point is then two thirds of the way. A record not on the way
    from one neighbour to the other (a repeat and its catch-up, a stop against a surface and
    a fast move are) left both."""
    p, c, n = pos
    mid = (p + n) / 2.0
    share = np.full(mid.shape[:-1], 0.5)  # the farthest point of the way: the first neighbour
    if across is not None:
        mid[across] = p[across] + (n[across] - p[across]) * (2.0 / 3.0)
        share[across] = 2.0 / 3.0
    mid_dist = np.linalg.norm(c - mid, axis=-1)
    span = np.linalg.norm(n - p, axis=-1)
    away = np.minimum(np.linalg.norm(c - p, axis=-1), np.linalg.norm(c - n, axis=-1))
    left = away > span
    # the distance from the way itself: the segment between the neighbours
    pn = n - p
    along = ((c - p) * pn).sum(axis=-1) / np.maximum((pn * pn).sum(axis=-1), 1e-300)
    off = np.linalg.norm(c - (p + np.clip(along, 0.0, 1.0)[..., None] * pn), axis=-1)
    if quat is None:
        return Departure(mid, mid_dist, left, off, None, None, None, None)
    qp, qc, qn = quat
    # The neighbours' midpoint turn: the normalised sum of their quaternions, same sign.
    span_cos = (qp * qn).sum(axis=-1)
    sign = np.where(span_cos < 0.0, -1.0, 1.0)[..., None]
    span_cos = np.abs(span_cos)
    qm = qp + sign * qn
    if across is not None:  # (the normalised weighted sum: two thirds of the way)
        qm[across] = qp[across] + 2.0 * sign[across] * qn[across]
    qm = qm / np.linalg.norm(qm, axis=-1, keepdims=True)
    cos_mid = np.abs((qc * qm).sum(axis=-1))
    # Angles compared as |cos| of half angles: further means a smaller cosine.
    near = np.maximum(np.abs((qc * qp).sum(axis=-1)), np.abs((qc * qn).sum(axis=-1)))
    way_half = share * np.arccos(np.minimum(span_cos, 1.0))
    return Departure(mid, mid_dist, left, off, qm, cos_mid, near < span_cos, way_half)


def off_the_way(
    d: Departure, pos_noise: float, turn_noise_deg: float
) -> tuple[BoolArray, BoolArray | None]:
    """Which records (``d``, :func:`departures`) are off the way between their neighbours, by
    position and by turn: they left both, or they are further from the way than the noise
    (positions: from the segment between the neighbours; turns, in half angles: from the
    midpoint turn by more than any turn on the way is). A record on the way but off the
    midpoint is one measured early or late (a repeat and its catch-up, a logger's uneven
    timing), and one flipped bit of it may land near the midpoint by chance; a flipped bit
    that keeps a fast move's record between its neighbours (their step larger than the flip)
    takes it off the way all the same."""
    pos = d.left | (d.way > pos_noise)
    if d.cos_mid is None or d.left_turn is None or d.way_half is None:
        return pos, None
    half = np.arccos(np.minimum(d.cos_mid, 1.0))
    return pos, d.left_turn | (half > d.way_half + np.radians(turn_noise_deg) / 2.0)


def spikes(
    d: Departure, pos_bound: float | FloatArray, turn_bound_deg: float | FloatArray
) -> BoolArray:
    """Which records left both neighbours (``d``, :func:`departures`) and came back further
    from their midpoint than the bound (``a dt^2 / 2`` for constant acceleration ``a``: a
    real reversal stays within it). Position and turn are judged apart: a flipped bit changes
    one of them. NaN: not judged."""
    out: BoolArray = (d.mid_dist > pos_bound) & d.left
    if d.cos_mid is not None and d.left_turn is not None:
        turn = np.asarray(turn_bound_deg, dtype=np.float64)  # (180 or more: not judged)
        judged = turn < 180.0
        bound = np.cos(np.radians(np.where(judged, turn, 0.0)) / 2.0)
        out |= judged & (d.cos_mid < bound) & d.left_turn
    return out
