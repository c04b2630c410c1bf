"""From decoder events to frames: grouping station records, numbering frames, noticing drops.

A frame is one record per configured station. Records of one frame arrive in increasing station
order, so a frame ends when its last configured station arrives, when the station sequence wraps
(a station not above the previous one) or when the device frame counter changes. What the
device never sent is found in this order of trust:

1. the device frame counter (Polhemus item 9, wraps at 2**32): a jump of k means k-1 frames
   lost; a jump beyond ``max_jump_frames`` (or back) is a restart only when the next record
   continues from it, else the jumping record is corrupt (a line error in the counter, which
   no LIBERTY check sees; timestamps are judged the same way);
2. the device timestamp (item 8, ms): a step of k nominal periods means k-1 frames lost;
3. otherwise a timing model of the nominal rate (:class:`TimingModel`).

Each entry is then ``measured`` or missing (:attr:`State.LOST` until the gap policy fills it)
with a :class:`Reason`: ``dropped`` (never arrived), ``corrupt`` (the decoder rejected a record
that named this station, or its values left both neighbours and came back: a spike),
``stale`` (bit-identical to the station's record in the previous frame: the device re-sent old
values), ``glitch`` (a jump beyond the gate that the next record does not continue) or
``device_error`` (the driver's ``record_fault``).

Work is done per call on numpy arrays over all the records of the call, not per record, because
a replay pushes an hour of a 16-station LIBERTY (14 million records) through here and the live
daemon does it 240 times a second: packed records (:class:`~mocapd.drivers.base.PackedRecords`)
are read as columns, and Python runs per record only for decoders that emit records (Flock).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from enum import IntEnum
from itertools import chain
from operator import attrgetter
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from mocapd.drivers.base import (
    Event,
    PackedRecords,
    Record,
    RecordArrays,
    Rejected,
    Reply,
    Resync,
    ValueCode,
)
from mocapd.interp import matrix_to_euler, quat_to_matrix
from mocapd.pipeline.evidence import (
    ACCEPT,
    CORRUPT,
    REPEAT,
    SPIKE_PAST,
    SPIKE_STEP,
    Anchor,
    Departure,
    Judge,
    departures,
    off_the_way,
    spikes,
)
from mocapd.pipeline.flips import EXTRAPOLATED, FLIP_RATIO, closer, variants
from mocapd.pipeline.ratewatch import RateWatch

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

WRAP = 2**32
"""Frame counters and timestamps are 32-bit on the wire."""
STEADY_MAX_FRAMES = 8
"""Largest read the steady-state path takes (a few frames, as a live port delivers them);
replays feed thousands of frames per call and gain nothing from it."""
TIMING_CREEP = 1e-3
"""How fast (s per s) the timing model's minimum-latency estimate may rise: above the clock
mismatch of a tracker and a PC (tens of ppm), far below the growth of a queue of delayed
frames, which therefore never pushes the estimate up and hides a drop."""


class State(IntEnum):
    """What a published entry is."""

    MEASURED = 0
    FILLED = 1
    PREDICTED = 2
    LOST = 3


class Reason(IntEnum):
    """Why an entry is not measured."""

    NONE = 0
    DROPPED = 1
    CORRUPT = 2
    STALE = 3
    GLITCH = 4
    DEVICE_ERROR = 5


@dataclass
class Block:
    """Consecutive frames (``seq`` increasing by one), as arrays over frames and stations.

    ``restart`` says the block does not continue the previous one (the device counter jumped
    back or far ahead): no fill may use frames across that boundary.
    """

    seq: IntArray  # (N,)
    time: FloatArray  # (N,)
    arrival: FloatArray  # (N,) host time the frame was complete
    state: NDArray[np.int8]  # (N, S)
    reason: NDArray[np.int8]  # (N, S)
    pos: FloatArray  # (N, S, 3)
    euler: FloatArray  # (N, S, 3)
    quat: FloatArray  # (N, S, 4)
    error: IntArray  # (N, S)
    restart: bool = False
    button: IntArray | None = None
    """(N, S) stylus buttons of measured entries, -1 where none came; ``None``: the records
    carry none."""
    epoch: int = 0
    """The numbering the frames belong to: 0 from the start, one more after each restart of
    the device counter or reopen of the port (``seq`` never goes back across one)."""

    @property
    def n(self) -> int:
        return int(self.seq.shape[0])

    def slice(self, lo: int, hi: int) -> Block:
        """Frames ``lo..hi-1`` (views); only a slice from 0 keeps ``restart``."""
        return Block(
            seq=self.seq[lo:hi],
            time=self.time[lo:hi],
            arrival=self.arrival[lo:hi],
            state=self.state[lo:hi],
            reason=self.reason[lo:hi],
            pos=self.pos[lo:hi],
            euler=self.euler[lo:hi],
            quat=self.quat[lo:hi],
            error=self.error[lo:hi],
            restart=self.restart and lo == 0,
            button=None if self.button is None else self.button[lo:hi],
            epoch=self.epoch,
        )


@dataclass(frozen=True)
class AssemblerSettings:
    """What the assembler needs to know of the configuration (kept small for tests)."""

    stations: tuple[int, ...]
    rate_hz: float
    position_scale: float = 1.0
    """Published unit per device unit (e.g. 10 for cm on the wire, mm published)."""
    jitter_s: float = 0.005
    stale: bool = False
    """Bit-identical repeats of a station's values are `stale` (opt-in: for recordings whose
    logging software re-inserted old samples; a sensor at rest repeats its values too)."""
    max_jump_frames: int = 1 << 20
    """A counter jump beyond this is a restart, not a gap to publish as lost frames."""
    jump_per_frame: float = math.inf
    """The gate: the furthest a station's position may move from one frame to the next, in
    device units (inf: no bound); a record beyond it is ``glitch``, filled."""
    turn_per_frame_deg: float = math.inf
    """The gate's bound on the turn from one frame to the next."""
    spike_pos: float = math.inf
    """How far a record may leave its neighbours' midpoint, in device units (inf: no bound;
    :func:`mocapd.pipeline.evidence.spike_bounds`); a spike beyond it is ``corrupt``."""
    spike_turn_deg: float = math.inf
    """The same for turns (180 or more: not judged)."""
    reach_pos: float = math.inf
    """How far a suspect whose next record never came may be from where its two previous
    records put it (:func:`mocapd.pipeline.evidence.spike_reach`; inf: not judged)."""
    reach_turn_deg: float = math.inf
    """The same for turns (180 or more: not judged)."""
    value_code: ValueCode | None = None
    """How the records' values travel (the driver's); None: no record is judged by what a
    flipped bit would make of it (:mod:`mocapd.pipeline.flips`)."""
    flip_pos: float = math.inf
    """The least distance from its path at which a record one flipped bit from it is a spike,
    in device units (the noise bound, :data:`~mocapd.pipeline.evidence.SPIKE_NOISE_CM`)."""
    flip_turn_deg: float = math.inf
    """The same for turns."""


class TimingModel:
    """Counts frames the device sent but the host never got, from arrival times alone.

    The device sends a frame every period P; the host receives it after a latency that is never
    below some minimum and often above it (a USB-serial adapter delivers several frames in one
    chunk). With frames numbered k, ``arrival - k P`` is that latency plus a constant; its lower
    envelope ``lead`` (allowed to creep up by :data:`TIMING_CREEP` to follow clock drift) is
    the minimum. At each delivered chunk, the excess of the newest frame's arrival over
    ``lead + k P`` is its extra latency if nothing was lost; beyond the jitter allowance J each
    further period is a frame that never came. Only the newest frame of a chunk is judged: the
    earlier ones in a burst are late by construction.

    The frames are counted exactly, but where they fell within a burst cannot be seen from
    timing: they are placed before the chunk's first frame (exact when frames arrive one by one,
    as from the emulator). A drop shorter than J above the latency is absorbed silently; devices
    with a frame counter or timestamp do not need this model.
    """

    def __init__(self, period_s: float, jitter_s: float) -> None:
        self.period = period_s
        self.jitter = jitter_s
        self.lead: float | None = None
        self.last_t = 0.0
        self.index = -1
        """Index of the newest frame seen."""

    def missing_before(self, t: float, n_new: int) -> int:
        """``n_new`` frames completed at host time ``t``: how many were lost before them."""
        p = self.period
        if self.lead is None:
            self.lead = t - (n_new - 1) * p
            self.index = n_new - 1
            self.last_t = t
            return 0
        lead = self.lead + TIMING_CREEP * max(0.0, t - self.last_t)
        newest = self.index + n_new
        excess = t - lead - newest * p
        lost = 0 if excess <= self.jitter else int((excess - self.jitter) // p) + 1
        newest += lost
        self.lead = min(lead, t - newest * p)
        self.index = newest
        self.last_t = t
        return lost


_ERROR = attrgetter("error")
_STATION = attrgetter("station")
_REASON_STAT = {
    int(Reason.DROPPED): "dropped",
    int(Reason.CORRUPT): "corrupt",
    int(Reason.STALE): "stale",
    int(Reason.GLITCH): "glitch",
    int(Reason.DEVICE_ERROR): "device_error",
}
# Plain ints for the per-batch code: an enum member lookup costs microseconds in 3.11.
_MEASURED, _LOST = int(State.MEASURED), int(State.LOST)
_NONE, _DROPPED, _CORRUPT = int(Reason.NONE), int(Reason.DROPPED), int(Reason.CORRUPT)
_STALE, _DEVICE_ERROR = int(Reason.STALE), int(Reason.DEVICE_ERROR)
_GLITCH = int(Reason.GLITCH)
GATE_MARGIN = 0.9
"""The steady paths decline a record beyond this part of a gate bound, and leave it to the
general path, which alone judges (the lane's float operations may differ in the last bit)."""


class Gate:
    """Bounds on the step between a station's consecutive records: squared distance of the
    positions, and the cosine of half the turn (|q . q'|); computed alike on the steady lane.

    With the spike bounds (:func:`mocapd.pipeline.evidence.spikes`), a record whose step is
    beyond ``SPIKE_STEP`` of them and which is beyond ``SPIKE_PAST`` of them from where its two
    previous records put it is a *suspect*: it may be a spike, which only the next record
    tells, so the steady paths decline it too (:meth:`declines`).

    With ``flips`` (the noise bounds, position and turn, and the driver's
    :class:`~mocapd.drivers.base.ValueCode`), a record further than the noise from its path
    that one flipped bit puts back on it is a spike too (:mod:`mocapd.pipeline.flips`): the
    suspects' position bound is then the smaller of the two, a record whose orientation value
    is off the line through its two previous values is a suspect too, and a suspect below the
    spike bounds must be one flipped bit from where its two previous records put it. A record
    whose previous record was lost is judged against the one before it (:meth:`_across`)."""

    def __init__(
        self, jump2: float, turn_cos: float, spike_pos: float = math.inf,
        spike_turn_deg: float = math.inf, reach: tuple[float, float] = (math.inf, math.inf),
        flips: tuple[float, float, ValueCode] | None = None,
    ) -> None:  # fmt: skip
        self.jump2 = jump2
        self.turn_cos = turn_cos
        self.reach = reach
        self.reach2 = reach[0] ** 2
        self.reach_cos = math.cos(math.radians(reach[1]) / 2) if reach[1] < 180.0 else -1.0
        """Squared distance and cosine of half the turn from the extrapolation beyond which a
        suspect without a next record is a spike."""
        self.spike_pos, self.spike_turn_deg = spike_pos, spike_turn_deg
        self.spiky = math.isfinite(spike_pos) or spike_turn_deg < 180.0
        """Spikes are judged."""
        self.on = math.isfinite(jump2) or turn_cos > -1.0 or self.spiky
        half = math.acos(turn_cos) if turn_cos > -1.0 else math.pi / 2
        self.half_turn = half
        """Half the turn bound per frame (radians)."""
        self.wide_jump2 = jump2 * GATE_MARGIN**2
        self.wide_turn_cos = math.cos(half * GATE_MARGIN) if turn_cos > -1.0 else -1.0
        self.code: ValueCode | None = None
        self.flip_pos = self.flip_turn_deg = math.inf
        """The least distance from its path (position, turn) at which a record one flipped
        bit from it is a spike (inf: not judged)."""
        if flips is not None and self.spiky:
            self.flip_pos = flips[0] if math.isfinite(spike_pos) else math.inf
            self.flip_turn_deg = flips[1] if math.isfinite(spike_turn_deg) else math.inf
            self.code = flips[2]
        self.spike_suspects = {
            margin: _suspect_bounds(spike_pos, spike_turn_deg, margin)
            for margin in (1.0, GATE_MARGIN)
        }
        """:attr:`suspects` of the spike bounds alone."""
        self.suspects = {
            margin: _suspect_bounds(min(spike_pos, self.flip_pos), spike_turn_deg, margin)
            for margin in (1.0, GATE_MARGIN)
        }
        """Per margin (1: the judge's; GATE_MARGIN: what the steady paths decline): squared
        step, squared distance from the extrapolation, and the cosines of half the same two
        turns, beyond which a record is a suspect (positions: of the spike bounds or, smaller,
        of the flips' noise bound)."""
        self.flip_values = {
            margin: (self.flip_turn_deg * SPIKE_PAST * margin,
                     math.radians(self.flip_turn_deg * SPIKE_PAST * margin) / 2)
            for margin in (1.0, GATE_MARGIN)
        }  # fmt: skip
        """Per margin: the second difference of an Euler angle (degrees) or of a quaternion
        component beyond which a record may be a turn one flipped bit from its path: a flip
        changes one value, and shows in that value's second difference; the turns'
        quaternions are then made only for those (a fast turn steps past the noise bound
        in every frame)."""

    def suspect(
        self, cur: FloatArray, prev: FloatArray, before: FloatArray, third: FloatArray,
        margin: float = 1.0,
    ) -> BoolArray:  # fmt: skip
        """(..., 10) raw records against the station's records one frame (``prev``), two
        (``before``) and three (``third``) frames before them: which may be spikes. NaN in
        ``prev``: not by the step; NaN in ``before`` only: by the step alone (nothing to
        extrapolate from); a flip by the line through the two of the three that came."""
        return self._flags(cur, prev, before, third, margin, gate=False)

    def beyond_reach(self, cur: FloatArray, prev: FloatArray, before: FloatArray) -> BoolArray:
        """(N, 10) records further from where the station's two previous records put them
        than a body reaches in a frame (NaN anywhere: not)."""
        e = cur[:, 0:3] - 2.0 * prev[:, 0:3] + before[:, 0:3]
        out: BoolArray = (e * e).sum(axis=-1) > self.reach2
        if self.reach_cos > -1.0:
            qe = _turn_again(_quat_of(prev), _quat_of(before))
            out |= np.abs((_quat_of(cur) * qe).sum(axis=-1)) < self.reach_cos
        return out

    def declines(
        self, cur: FloatArray, prev: FloatArray, before: FloatArray, third: FloatArray
    ) -> BoolArray:
        """What the steady paths leave to the general path, which alone judges: a step near a
        gate bound (``beyond(wide=True)``), or a record near being a suspect (``GATE_MARGIN``
        of the bounds)."""
        return self._flags(cur, prev, before, third, GATE_MARGIN, gate=True)

    def _flags(
        self, cur: FloatArray, prev: FloatArray, before: FloatArray, third: FloatArray,
        margin: float, gate: bool,
    ) -> BoolArray:  # fmt: skip
        """Suspects at ``margin`` of the spike bounds (if spikes are judged) and, with
        ``gate``, steps beyond the wide gate: one pass, the quaternions only where the Euler
        angles leave a turn possible (each angle's change is a turn about one axis, so the
        turn is at most their sum): on most records of a steady stream, none."""
        step2, past2, step_cos, past_cos = (
            self.suspects[margin] if self.spiky else (math.inf, math.inf, -1.0, -1.0)
        )
        gate_cos = self.wide_turn_cos if gate else -1.0
        d = cur[..., 0:3] - prev[..., 0:3]
        d2 = (d * d).sum(axis=-1)
        hits: BoolArray = d2 > (self.wide_jump2 if gate else math.inf)
        sus = d2 > step2
        # Off the line through the two of the three records before that came, where one of
        # the previous two was lost (the flips' path).
        off = self._moved_off(cur, prev, before, third, past2)
        if np.count_nonzero(sus):
            e = cur[..., 0:3] - 2.0 * prev[..., 0:3] + before[..., 0:3]
            e2 = (e * e).sum(axis=-1)
            # With nothing to extrapolate from, the step alone decides, by the spike bound's
            # threshold (the flips' needs a path to be one bit from).
            sus &= (e2 > past2) | (np.isnan(e2) & ((d2 > self.spike_suspects[margin][0]) | off))
        sus |= off & np.isnan(d2)  # the record before lost: no step to judge
        least = max(gate_cos, step_cos)  # the smaller of the turns that matter
        if least > -1.0:
            turn = cur[..., 3:6] - prev[..., 3:6]
            if np.count_nonzero(np.isnan(turn)) == turn.size:  # quaternions only
                near = np.ones(hits.shape, dtype=bool)
            else:
                near = np.abs((turn + 180.0) % 360.0 - 180.0).sum(axis=-1)
                near = near > 2.0 * math.degrees(math.acos(least))
            if np.count_nonzero(near):
                qc, qp = _quat_of(cur[near]), _quat_of(prev[near])
                dot = np.abs((qc * qp).sum(axis=-1))
                hits[near] |= dot < gate_cos
                turned = dot < step_cos
                if np.count_nonzero(turned):
                    qe = _turn_again(qp[turned], _quat_of(before[near][turned]))
                    turned[turned] = ~(np.abs((qc[turned] * qe).sum(axis=-1)) >= past_cos)
                    sus[near] |= turned
        if self.flip_turn_deg < math.inf:
            sus |= self._values_off(cur, prev, before, third, margin)
        if self.code is not None and np.count_nonzero(sus):
            sus = self._flipped_only(sus, cur, prev, before, third, margin)
        out: BoolArray = hits | sus
        if self.spiky:
            out |= self._across(cur, prev, before, margin)
        return out

    def _across(
        self, cur: FloatArray, prev: FloatArray, before: FloatArray, margin: float
    ) -> BoolArray:
        """Records whose station's record one frame before was lost (dropped, cut short,
        corrupt) judged against the one two frames before: a suspect when their step from it
        is beyond twice the spike bounds' suspect step (then judged across the lost record,
        :meth:`FrameAssembler._mark_spikes`)."""
        out = np.isnan(prev[..., 0]) & ~np.isnan(before[..., 0])
        if not np.count_nonzero(out):
            return out
        step2, _, step_cos, _ = self.spike_suspects[margin]
        c, b = cur[out], before[out]
        d = c[:, 0:3] - b[:, 0:3]
        far = (d * d).sum(axis=-1) > 4.0 * step2
        if step_cos > -1.0:  # twice the turn: cos(2x) = 2 cos(x)^2 - 1
            far |= np.abs((_quat_of(c) * _quat_of(b)).sum(axis=-1)) < 2.0 * step_cos**2 - 1.0
        out[out] = far
        return out

    def _values_off(
        self, cur: FloatArray, prev: FloatArray, before: FloatArray, third: FloatArray,
        margin: float,
    ) -> BoolArray:  # fmt: skip
        """Records an orientation value of which is off the line through its two previous
        values by more than :attr:`flip_values` (the quaternion if sent, else the Euler
        angles, wrapped); with one of those two lost, off the line through the other and the
        value three frames back by as many times that as the line misses more
        (:func:`_line`): a flip next to a lost record is as likely as anywhere."""
        deg, comp = self.flip_values[margin]
        q = cur[..., 6:10]
        sent = np.count_nonzero(np.isnan(q[..., 0])) != q[..., 0].size
        cols = slice(6, 10) if sent else slice(3, 6)
        path, misses = _line(prev[..., cols], before[..., cols], third[..., cols])
        e = cur[..., cols] - path
        if not sent:
            e = (e + 180.0) % 360.0 - 180.0
        off: BoolArray = np.logical_or.reduce(
            np.abs(e) > (comp if sent else deg) * misses[..., None], axis=-1
        )
        return off

    def _moved_off(
        self, cur: FloatArray, prev: FloatArray, before: FloatArray, third: FloatArray,
        past2: float,
    ) -> BoolArray:  # fmt: skip
        """With flips judged: records one of whose station's previous two records was lost,
        further from the line through the other and the one three frames back
        (:func:`_line`) than a suspect's ``past2`` (squared) from its extrapolation, times
        as much as that line misses more: a record next to a lost one is judged as one next
        to records that came, and a flipped bit there is as likely as anywhere (the same for
        orientation values: :meth:`_values_off`)."""
        out = (np.isnan(prev[..., 0]) | np.isnan(before[..., 0])) & ~np.isnan(third[..., 0])
        if self.code is None or not math.isfinite(self.flip_pos) or not np.count_nonzero(out):
            return np.zeros(out.shape, dtype=bool)
        path, misses = _line(prev[out][:, 0:3], before[out][:, 0:3], third[out][:, 0:3])
        e = cur[out][:, 0:3] - path
        out[out] = (e * e).sum(axis=-1) > past2 * misses**2
        return out

    def _flipped_only(
        self, sus: BoolArray, cur: FloatArray, prev: FloatArray, before: FloatArray,
        third: FloatArray, margin: float,
    ) -> BoolArray:  # fmt: skip
        """The suspects ``sus`` at ``margin`` of the bounds: those below the spike bounds'
        own thresholds only where one flipped bit puts them back on the path their previous
        records put them on (:func:`_line`, :func:`_turn_line`: with a noise cap and a ratio
        scaled by how much more a line past a lost record misses; with only the previous
        record: back at it). At
        GATE_MARGIN (the steady paths' declines) the flip is given that margin too: the
        lane's float operations may differ in the last bit."""
        i = np.flatnonzero(sus)
        c = cur.reshape(-1, 10)[i]
        p, b = prev.reshape(-1, 10)[i], before.reshape(-1, 10)[i]
        step2, past2, step_cos, past_cos = self.spike_suspects[margin]
        d = c[:, 0:3] - p[:, 0:3]
        e = c[:, 0:3] - 2.0 * p[:, 0:3] + b[:, 0:3]
        keep = ((d * d).sum(axis=-1) > step2) & ~((e * e).sum(axis=-1) <= past2)
        qc, qp, qb = _quat_of(c), _quat_of(p), _quat_of(b)
        if step_cos > -1.0:
            keep |= (np.abs((qc * qp).sum(axis=-1)) < step_cos) & ~(
                np.abs((qc * _turn_again(qp, qb)).sum(axis=-1)) >= past_cos)  # fmt: skip
        rest = ~keep
        if np.count_nonzero(rest):
            p, b, qp = p[rest], b[rest], qp[rest]
            t = third.reshape(-1, 10)[i[rest]]
            ref, m = _line(p[:, 0:3], b[:, 0:3], t[:, 0:3])
            qe = _turn_line(qp, qb[rest], _quat_of(t))
            alone = np.isnan(b[:, 0]) & np.isnan(ref[:, 0])  # only the previous record: at it
            ref[alone], qe[alone] = p[alone, 0:3], qp[alone]
            moved, turned = self.one_flip_from(c[rest], ref, qe, SPIKE_PAST * margin, margin,
                                               EXTRAPOLATED / margin * m,
                                               FLIP_RATIO / m)  # fmt: skip
            keep[rest] = moved | turned
        out = sus.copy()
        out.reshape(-1)[i] = keep
        return out

    def one_flip_from(
        self, cur: FloatArray, pos: FloatArray, quat: FloatArray, floor: float,
        margin: float = 1.0, noise: float | FloatArray = 1.0,
        ratio: float | FloatArray = FLIP_RATIO,
    ) -> tuple[BoolArray, BoolArray]:  # fmt: skip
        """(N,) which records (N, 10) are further from their path (``pos`` (N, 3), ``quat``
        (N, 4) unit) than ``floor`` times the flips' noise bounds, and one flipped bit of one
        value puts ``margin`` times ``ratio`` times closer to it, within ``noise`` times those
        bounds (each one for all, or one per record): by position, and by turn
        (:mod:`mocapd.pipeline.flips`)."""
        code = self.code
        assert code is not None
        n = cur.shape[:1]
        times = np.broadcast_to(np.asarray(ratio, dtype=np.float64) * margin, n)
        cap = np.broadcast_to(np.asarray(noise, dtype=np.float64), n)
        dist = np.linalg.norm(cur[:, 0:3] - pos, axis=-1)
        moved = dist > self.flip_pos * floor  # (the variants only of records that far off)
        if np.count_nonzero(moved):
            c, p, d = cur[moved], pos[moved], dist[moved]
            v = variants(c, code, 0, 3)
            moved[moved] = closer(d, np.linalg.norm(v[..., 0:3] - p[:, None], axis=-1),
                                  times[moved], self.flip_pos * cap[moved])  # fmt: skip
        if self.flip_turn_deg == math.inf:
            return moved, np.zeros(moved.shape, dtype=bool)
        half = _half_turn(_quat_of(cur), quat)
        turned = half > math.radians(self.flip_turn_deg * floor) / 2
        if np.count_nonzero(turned):
            c, qr, h = cur[turned], quat[turned], half[turned]
            sent = not np.isnan(c[0, 6])
            v = variants(c, code, 6, 10) if sent else variants(c, code, 3, 6)
            q = _quat_of(v)
            if sent:
                q = q / np.linalg.norm(q, axis=-1, keepdims=True)
            turned[turned] = closer(h, _half_turn(q, qr[:, None]), times[turned],
                                    np.radians(self.flip_turn_deg * cap[turned]) / 2)  # fmt: skip
        return moved, turned

    def beyond(
        self, cur: FloatArray, prev: FloatArray, wide: bool, steps: IntArray | None = None
    ) -> BoolArray:
        """(F, S, 10) or (F, 10) raw records against the ones before them, ``steps`` (F,)
        frames apart (None: one; 0: not judged): which step too far (NaN on either side:
        not judged)."""
        margin = GATE_MARGIN if wide else 1.0
        d = cur[..., 0:3] - prev[..., 0:3]
        d2 = (d * d).sum(axis=-1)
        if steps is None:
            out: BoolArray = d2 > (self.wide_jump2 if wide else self.jump2)
            k = None
        else:
            k = steps.astype(np.float64).reshape(-1, *([1] * (d2.ndim - 1)))
            out = (d2 > self.jump2 * (margin * k) ** 2) & (k > 0)
        if self.turn_cos > -1.0:
            dot = np.abs((_quat_of(cur) * _quat_of(prev)).sum(axis=-1))
            if k is None:
                out |= dot < (self.wide_turn_cos if wide else self.turn_cos)
            else:
                half = np.minimum(np.pi / 2, self.half_turn * margin * k)
                out |= (dot < np.cos(half)) & (k > 0)
        return out


def _out_of_place(c: list[int], n_st: int) -> tuple[int, int] | None:
    """For the columns ``c`` of ``n_st`` records that hold every column once but one named
    twice where another is missing, in the order the missing one would complete: the
    position of the record out of place and the missing column it stands for (None for any
    other ``c``)."""
    want = list(range(n_st))
    lacking = set(want) - set(c)
    if len(lacking) != 1:
        return None
    (m,) = lacking
    fits = [i for i in range(n_st) if [*c[:i], m, *c[i + 1 :]] == want]
    return (fits[0], m) if len(fits) == 1 else None


def _line(prev: FloatArray, before: FloatArray, third: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Where a station's values one (``prev``), two (``before``) and three (``third``) frames
    back put its next (..., C), the path a flip is judged by, and how many times the
    two-record extrapolation's miss that misses (...,): with all three, on the parabola through
    them (``3 p - 3 b + t``: a steady acceleration goes on, as a fast turn's does; 1); with the
    previous two only, on their line (``2 p - b``, 1); with one of them lost, on the line
    through the other and the third (``1.5 p - 0.5 t``, 1.5; ``3 b - 2 t``, 3: a line through
    frames k1 and k2 misses a steady acceleration's k-th by (k - k1)(k - k2) / 2 of its second
    difference); NaN where fewer than two of the three came (the first: both after it)."""
    out = 2.0 * prev - before
    misses = np.ones(out.shape[:-1])
    curve = ~np.isnan(out[..., 0]) & ~np.isnan(third[..., 0])
    if np.count_nonzero(curve):
        out[curve] = 3.0 * prev[curve] - 3.0 * before[curve] + third[curve]
    gap = np.isnan(out[..., 0])
    if np.count_nonzero(gap):
        no_b = np.isnan(before[..., 0])
        by_p, by_b = gap & no_b, gap & ~no_b
        out[by_p] = 1.5 * prev[by_p] - 0.5 * third[by_p]
        out[by_b] = 3.0 * before[by_b] - 2.0 * third[by_b]
        misses[by_p], misses[by_b] = 1.5, 3.0
        misses[np.isnan(out[..., 0])] = 1.0
    return out, misses


def _turn_line(prev: FloatArray, before: FloatArray, third: FloatArray) -> FloatArray:
    """(N, 4) the turns of :func:`_line` from the (N, 4) quaternions of the records one, two
    and three frames back (NaN: lost): the last turn once more, changed as it changed since the
    turn before; the turn from ``before`` to ``prev`` once more; half the turn from ``third``
    to ``prev``; the turn from ``third`` to ``before`` twice; NaN with fewer than two."""
    p, b, t = ~np.isnan(prev[:, 0]), ~np.isnan(before[:, 0]), ~np.isnan(third[:, 0])
    out = np.full(prev.shape, np.nan)
    both = p & b
    if np.count_nonzero(both):
        last = _qmul(prev[both], before[both] * _CONJ)
        nxt = last
        curve = t[both]
        if np.count_nonzero(curve):  # the turn's own change, once more
            since = _qmul(before[both][curve], third[both][curve] * _CONJ)
            change = _qmul(last[curve], since * _CONJ)
            nxt = last.copy()
            nxt[curve] = _qmul(change, last[curve])
        out[both] = _qmul(nxt, prev[both])
    by_p = p & ~b & t
    if np.count_nonzero(by_p):  # the square root of the two frames' turn, scalar part >= 0
        step = _qmul(prev[by_p], third[by_p] * _CONJ)
        step *= np.where(step[:, :1] < 0.0, -1.0, 1.0)
        step[:, 0] += 1.0
        step /= np.linalg.norm(step, axis=-1, keepdims=True)
        out[by_p] = _qmul(step, prev[by_p])
    by_b = ~p & b & t
    if np.count_nonzero(by_b):
        step = _qmul(before[by_b], third[by_b] * _CONJ)
        out[by_b] = _qmul(step, _qmul(step, before[by_b]))
    return out


def _quat_of(raw: FloatArray) -> FloatArray:
    """The quaternion of raw records: as sent, else from the Euler angles (as the lane)."""
    w = raw[..., 6]
    if np.count_nonzero(np.isnan(w)) != w.size:
        return raw[..., 6:10]
    return euler_to_quat(raw[..., 3:6])


_CONJ = np.array([1.0, -1.0, -1.0, -1.0])


def _turn_again(prev: FloatArray, before: FloatArray) -> FloatArray:
    """(..., 4) quaternions of the turn from ``before`` to ``prev`` applied once more to
    ``prev``: R_prev R_before^T R_prev, the same whatever the product's convention."""
    return _qmul(_qmul(prev, before * _CONJ), prev)


def _half_turn(q: FloatArray, ref: FloatArray) -> FloatArray:
    """Half the angles (radians) of the turns from (..., 4) unit quaternions to ``ref``."""
    out: FloatArray = np.arccos(np.minimum(1.0, np.abs((q * ref).sum(axis=-1))))
    return out


def _suspect_bounds(
    pos: float, turn_deg: float, margin: float
) -> tuple[float, float, float, float]:
    """A suspect's thresholds for the bounds ``pos`` and ``turn_deg`` at ``margin`` (see
    :attr:`Gate.suspects`)."""
    turns = turn_deg < 180.0
    return (
        (pos * SPIKE_STEP * margin) ** 2,
        (pos * SPIKE_PAST * margin) ** 2,
        math.cos(math.radians(turn_deg * SPIKE_STEP * margin) / 2) if turns else -1.0,
        math.cos(math.radians(turn_deg * SPIKE_PAST * margin) / 2) if turns else -1.0,
    )


def _qmul(a: FloatArray, b: FloatArray) -> FloatArray:
    """Products of (..., 4) quaternions, scalar first."""
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2],
                    axis=-1)  # fmt: skip


@dataclass(frozen=True)
class ClosedEarly:
    """A frame :meth:`FrameAssembler.flush` closed before its last stations came."""

    last_st: int
    """Its last station that came."""
    fc: int
    """Its frame counter (-1: not sent)."""
    ts: int
    """Its device timestamp (-1: not sent)."""
    seq: int
    time: float


class FrameAssembler:
    """Decoder events in, :class:`Block` s of complete frames out (see the module docstring)."""

    def __init__(
        self,
        settings: AssemblerSettings,
        record_fault: Callable[[Record], str | None] = lambda r: None,
    ) -> None:
        self.s = settings
        self.record_fault = record_fault
        self.n_st = len(settings.stations)
        self.col = np.full(max(settings.stations) + 2, -1, dtype=np.int64)
        self.col[list(settings.stations)] = np.arange(self.n_st)
        self.last_station = max(settings.stations)
        self.pattern = np.array(list(settings.stations) * STEADY_MAX_FRAMES, dtype=np.int64)
        """Station numbers of whole frames in order, for the steady-state check."""
        self.steps = np.repeat(np.arange(1, STEADY_MAX_FRAMES + 1), self.n_st)
        """Each record's frame-counter step from the last frame, in whole frames in order."""
        self.period = 1.0 / settings.rate_hz
        self.judge = Judge(self.period, settings.max_jump_frames)
        jump, turn = settings.jump_per_frame, math.radians(settings.turn_per_frame_deg)
        flips = None
        if settings.value_code is not None:
            flips = (settings.flip_pos, settings.flip_turn_deg, settings.value_code)
        self.gate = Gate(jump * jump, math.cos(turn / 2) if turn < math.pi else -1.0,
                         settings.spike_pos, settings.spike_turn_deg,
                         (settings.reach_pos, settings.reach_turn_deg), flips)  # fmt: skip
        """The gate's bounds, and (``wide``) GATE_MARGIN of them: what the steady paths
        decline (the lane too), so that they never take a record the gate would judge."""
        self.started = False
        """A stream was seen before: a later restart is counted."""
        self.stats: dict[str, int | float] = {
            "records": 0,
            "frames": 0,
            "rejected_records": 0,
            "rejected_bytes": 0,
            "resyncs": 0,
            "resync_bytes": 0,
            "replies": 0,
            "unexpected_station": 0,
            "restarts": 0,
            "stale": 0,
            "glitch": 0,
            "device_error": 0,
            "corrupt": 0,
            "dropped": 0,
            "implausible_counter": 0,
            "spikes": 0,
            "repeats": 0,
            "rate_seen_hz": 0.0,
            "rate_contradicted": 0,
            "late_records": 0,
            "implausible_station": 0,
        }
        self.last_raw = np.full((self.n_st, 10), np.nan)
        """Each station's record in the previous frame (pos, euler, quat as sent; NaN: none);
        updated in place, never replaced (the steady lane holds it)."""
        self.prev_raw = np.full((self.n_st, 10), np.nan)
        """The same for the frame before it (NaN: none, or not the frame before): what a
        record's motion is extrapolated from (:meth:`Gate.suspect`); held alike."""
        self.third_raw = np.full((self.n_st, 10), np.nan)
        """The same for the frame before that: the line a flip is judged by where one of the
        two after it was lost (:func:`_line`); held alike."""
        self.next_seq: int | None = None
        self.seq_floor = 0
        """The lowest ``seq`` a new numbering may start at: past every frame numbered."""
        self.seq_offset = 0
        """``seq`` minus the device counter (unwrapped), changed only where the counter
        restarts below what went out already."""
        self.epoch = 0
        self.reset()

    def reset(self) -> None:
        """Forget the stream (the port was reopened): the next frame starts afresh (in a new
        epoch, its ``seq`` after the last one)."""
        if self.next_seq is not None:
            self.seq_floor = self.next_seq
        self.pending = _Items.empty()
        """Items of the frame not yet complete."""
        self.awaiting = 0
        """Items at the start of ``pending`` that are whole frames waiting for the next
        records of a station whose step may be a spike (:meth:`_held`)."""
        self.awaiting_periods = 1
        """How many periods after its first record the first of them waits."""
        self.closed_early: ClosedEarly | None = None
        """The frame :meth:`flush` closed before its last stations came, to know those
        stations if they still come (:meth:`_take_late`)."""
        self.next_seq = None
        self.last_time: float | None = None
        self.last_fc: int | None = None
        self.last_ts: int | None = None
        self.last_st = self.last_station
        """Station of the last intact record of the last frame out (for :mod:`evidence`)."""
        self.ts_epoch = 0
        """Multiples of 2**32 ms the device clock has wrapped."""
        self.anchor_time = 0.0
        self.anchor_seq = 0
        self.timing = TimingModel(self.period, self.s.jitter_s)
        self.rate = RateWatch(self.s.rate_hz)
        self.last_raw.fill(np.nan)
        self.prev_raw.fill(np.nan)
        self.third_raw.fill(np.nan)
        self.gated = np.full((self.n_st, 10), np.nan)
        """Each station's last record if the gate took it for a jump (the next record may
        confirm it), else NaN."""
        self.gated_any = False

    # --- events ----------------------------------------------------------------------------

    def feed(self, events: Sequence[Event], t: float | FloatArray) -> list[Block]:
        """Add decoder events received at host time ``t`` (one time, or one per event)."""
        if not events:
            return []
        if not isinstance(t, np.ndarray) and len(events) == 1 and type(events[0]) is PackedRecords:
            steady = self._steady_packed(events[0], t)  # a live read of whole frames
            if steady is not None:
                return steady
        items = self._items(events, t)
        if self.closed_early is not None and len(items):
            closed, self.closed_early = self.closed_early, None
            items, late = self._take_late(items, closed)
            if late is not None:
                return [late, *self._group(items)]
        return self._group(items)

    def _take_late(self, it: _Items, closed: ClosedEarly) -> tuple[_Items, Block | None]:
        """``it`` split into its leading records that belong to the frame :meth:`flush`
        closed early (a read delayed past the frame's deadline: stations after that frame's
        last, in order, with its counter or, without counters, its timestamp) and the rest.

        Those records are that frame's measurements: they come back as a one-frame block of
        that frame's ``seq`` (its other entries ``dropped``: nothing said of them), which the
        gap policy takes into the frame it holds or corrects (:meth:`GapPolicy.absorb`);
        taken as a frame of their own they would start a second frame of the same ``seq``.
        They are counted as ``late_records``."""
        key, value = (it.fc, closed.fc) if closed.fc >= 0 else (it.ts, closed.ts)
        if value < 0:
            return it, None
        n, prev, top = 0, closed.last_st, self.col.shape[0]
        for st, bad, k in zip(it.st.tolist(), it.bad.tolist(), key.tolist(), strict=True):
            # A corrupt record among them (cut short, its counter unreadable) is late too.
            if st <= prev or st >= top or self.col[st] < 0 or (k != value and not bad):
                break
            n, prev = n + 1, st
        if n == 0:
            return it, None
        self.stats["late_records"] += n
        rest = it.take(slice(n, None))
        if not len(rest) and prev != self.last_station:
            # The read ended among the frame's stations: the next may still bring some (a
            # record cut short is known only by the bytes after it).
            self.closed_early = replace(closed, last_st=prev)
        return rest, self._late_block(it.take(slice(0, n)), closed)

    def _late_block(self, it: _Items, closed: ClosedEarly) -> Block:
        """The late records ``it`` of frame ``closed`` as a block of that one frame: entries
        measured (or corrupt, or a device error), converted as :meth:`_blocks` does. They
        are not judged stale or against the gate: the record before them (the frame before
        the closed one) is gone; the next frame is judged against them, as it would have been
        had they come in time."""
        blk = empty_block(closed.seq, 1, self.n_st)
        blk.time[:], blk.arrival[:], blk.epoch = closed.time, it.t[-1], self.epoch
        cols = self._cols(it.st)
        good = (~it.bad).nonzero()[0]
        g_c = cols[good]
        blk.state[0, g_c], blk.reason[0, g_c] = _MEASURED, _NONE
        blk.reason[0, cols[it.bad]] = _CORRUPT
        for i in good[it.err[good] != 0].tolist():
            if self.record_fault(it.record(i)) is not None:
                c = cols[i]
                blk.error[0, c], blk.state[0, c], blk.reason[0, c] = it.err[i], _LOST, _DEVICE_ERROR
        rawf = np.full((1, self.n_st, 10), np.nan)
        rawf[0, g_c] = it.raw[good]
        self.last_raw[g_c] = it.raw[good]
        blk.pos[:], blk.euler[:], blk.quat[:] = self._convert(rawf)
        if good.size and (it.btn[good] >= 0).any():
            blk.button = np.full((1, self.n_st), -1, dtype=np.int64)
            blk.button[0, g_c] = it.btn[good]
        return blk

    def _items(self, events: Sequence[Event], t: float | FloatArray) -> _Items:
        """The events' records and corrupt records as columns; the rest counted. Consecutive
        packed records are read as one (a replay's batch is mostly such), consecutive records
        too."""
        times = t if isinstance(t, np.ndarray) else np.full(len(events), t)
        parts: list[_Items] = []
        packs: list[PackedRecords] = []
        recs: list[Record] = []
        at: list[int] = []  # event index of each pack or record waiting in ``packs`` / ``recs``

        def take_waiting() -> None:
            if packs:
                counts = [r.n for r in packs]
                data = packs[0].data if len(packs) == 1 else b"".join(r.data for r in packs)
                arrays = packs[0].layout.arrays(data)
                parts.append(_Items.of_packed(arrays, np.repeat(times[at], counts)))
                packs.clear()
            elif recs:
                parts.append(_Items.of_records(recs, times[at]))
                recs.clear()
            at.clear()

        stats = self.stats
        for i, ev in enumerate(events):
            kind = type(ev)
            if kind is PackedRecords:
                if recs:
                    take_waiting()
                packs.append(ev)  # type: ignore[arg-type]
                at.append(i)
            elif kind is Record:
                if packs:
                    take_waiting()
                recs.append(ev)  # type: ignore[arg-type]
                at.append(i)
            elif isinstance(ev, Rejected):
                stats["rejected_records"] += 1
                stats["rejected_bytes"] += ev.nbytes
                if ev.station is not None:
                    take_waiting()
                    parts.append(_Items.corrupt(ev.station, float(times[i])))
            elif isinstance(ev, Resync):
                stats["resyncs"] += 1
                stats["resync_bytes"] += ev.skipped
            else:
                assert isinstance(ev, Reply)
                stats["replies"] += 1
        take_waiting()
        return _Items.concat(parts)

    @property
    def steady(self) -> bool:
        """Whether the next read may be taken as steady frames, by this path or the compiled
        lane: no frame partly assembled, none closed before its last stations came (the read
        may end it, :meth:`_take_late`), numbering started and a counter to follow."""
        return (
            not self.pending
            and self.closed_early is None
            and self.next_seq is not None
            and self.last_fc is not None
        )

    def _steady_ready(self, n: int) -> int:
        """Frames in ``n`` records if the steady path may take them (:attr:`steady`, whole
        frames, not too many), else 0."""
        k = n // self.n_st
        return k if self.steady and k * self.n_st == n and k <= STEADY_MAX_FRAMES else 0

    def _steady_packed(self, packed: PackedRecords, t: float) -> list[Block] | None:
        """The live steady state from a :class:`PackedRecords` read at host time ``t``: the same
        frames as :meth:`_steady` gives for its records, from a few array operations."""
        n_st = self.n_st
        k = self._steady_ready(packed.n)
        if not k:
            return None
        a = packed.arrays()
        fc = self.last_fc
        assert fc is not None
        counts = a.frame_count
        if (
            counts is None
            or a.error.any()
            or not (a.station == self.pattern[: packed.n]).all()
            or not (
                (counts == (fc + 1) % WRAP).all()  # one frame: a read of a pty
                if k == 1
                else (counts == (fc + self.steps[: packed.n]) % WRAP).all()
            )
        ):
            return None
        fields = _Fields.known(a.present)
        if fields.width == 0 or a.button is not None:  # buttons: the general path carries them
            return None
        ts = a.timestamp_ms
        stamps: list[int | None] = [None] * k if ts is None else ts[::n_st].tolist()
        return self._steady_block(a.values, fields, stamps, np.full(k, t))

    def _steady_block(
        self,
        flat: FloatArray,
        fields: _Fields,
        stamps: list[int | None],
        arrival: FloatArray,
    ) -> list[Block] | None:
        """The steady frames from their records' values and timestamps (the counters are
        checked): stale entries marked, orientation completed, numbering advanced."""
        k, n_st = arrival.shape[0], self.n_st
        times_of = self._steady_times(stamps, k)
        if times_of is None:
            return None
        time, last_ts, ts_epoch = times_of
        cur = flat.reshape(k, n_st, fields.width)
        if self.gate.on:  # a step near a gate bound or a suspect: the general path's to judge
            full = np.full((k + 3, n_st, 10), np.nan)
            full[0], full[1], full[2] = self.third_raw, self.prev_raw, self.last_raw
            full[3:, :, fields.columns] = cur
            if self.gate.declines(full[3:], full[2:-1], full[1:-2], full[:-3]).any():
                return None
        # Stale: bit-identical to the station's previous record. The decoder passes only
        # finite values, so a NaN (station not seen) in the previous record never matches.
        prev = self.last_raw[:, fields.columns]
        if k > 1:
            prev = np.concatenate([prev[None], cur[:-1]])
        same = (cur.view(np.int64) == prev.view(np.int64)).all(axis=-1)
        c = fields.columns
        older = self.last_raw if k > 1 else self.prev_raw
        self.third_raw[:, c] = cur[-3] if k > 2 else older[:, c]
        self.prev_raw[:, c] = cur[-2] if k > 1 else self.last_raw[:, c]
        self.last_raw[:, c] = cur[-1]
        state = np.zeros((k, n_st), dtype=np.int8)
        reason = np.zeros((k, n_st), dtype=np.int8)
        if self.s.stale and same.any():
            state[same] = _LOST
            reason[same] = _STALE
            self.stats["stale"] += int(np.count_nonzero(same))
        pos, euler, quat = fields.convert(cur, self.s.position_scale)
        assert self.next_seq is not None
        blk = Block(
            seq=np.arange(self.next_seq, self.next_seq + k, dtype=np.int64),
            time=time,
            arrival=np.ascontiguousarray(arrival),
            state=state,
            reason=reason,
            pos=pos,
            euler=euler,
            quat=quat,
            error=np.zeros((k, n_st), dtype=np.int64),
        )
        self.steady_advance(k, last_ts, ts_epoch, float(time[-1]))
        return [blk]

    def steady_advance(self, k: int, last_ts: int | None, ts_epoch: int, last_time: float) -> None:
        """Number past ``k`` steady frames and count them in: the steady path's bookkeeping,
        which the steady lane (``lane.py``) shares."""
        assert self.next_seq is not None and self.last_fc is not None
        self.next_seq += k
        self.last_fc = (self.last_fc + k) % WRAP
        self.last_time = last_time
        self.last_ts, self.ts_epoch = last_ts, ts_epoch
        self.last_st = self.last_station
        self.stats["records"] += k * self.n_st
        self.stats["frames"] += k

    def _watch_rate(self, frames: int, clock: float) -> None:
        self.rate.add(frames, clock)
        self.stats["rate_seen_hz"] = round(self.rate.seen_hz, 2)
        self.stats["rate_contradicted"] = self.rate.contradicted

    def _steady_times(
        self, ts: list[int | None], k: int
    ) -> tuple[FloatArray, int | None, int] | None:
        """The steady frames' times from their device timestamps ``ts`` (each one period after
        the last), or from the numbering when the records carry none, with the new timestamp
        state (last value, wrap epoch) to keep; None if a step is off."""
        if self.last_ts is None:
            if ts[0] is not None:
                return None
            time = np.arange(k, dtype=np.float64) + ((self.next_seq or 0) - self.anchor_seq)
            time *= self.period
            time += self.anchor_time
            return time, None, self.ts_epoch
        if None in ts:
            return None
        p_ms = self.period * 1000.0
        prev, epoch, dev = self.last_ts, self.ts_epoch, []
        for c in ts:
            assert c is not None
            if abs(((c - prev) % WRAP) / p_ms - 1.0) > self.judge.grid:
                return None
            if c < prev:
                epoch += WRAP
            dev.append((epoch + c) / 1000.0)
            prev = c
        return np.array(dev), prev, epoch

    def flush(self, t: float, ended: bool = False) -> list[Block]:
        """Close the frame under construction (its missing stations will not come);
        ``ended``: the input ended (the end of a capture, the port reopened), so its last
        records have no next one because nothing more came, not because one was lost."""
        if not self.pending:
            return []
        items = self.pending
        self.pending = _Items.empty()
        items.bad = items.bad.copy()
        # A whole frame that waited for its look-ahead (which did not come in time) is judged
        # by its past alone; the frame under construction is known complete now.
        self.awaiting = 0
        last_st = int(items.st[-1])
        blocks = self._group(items, final=True, closed_at=t, ended=ended)
        if blocks and last_st != self.last_station:  # the frame's counter as numbered
            fc, ts, last = self.last_fc, self.last_ts, blocks[-1]
            self.closed_early = ClosedEarly(
                last_st,
                -1 if fc is None else fc,
                -1 if ts is None else ts,
                int(last.seq[-1]),
                float(last.time[-1]),
            )
        return blocks

    def overdue(self, t: float) -> bool:
        """A partial frame has waited a full period (whole frames waiting for their
        look-ahead: the periods they need): its missing stations are not coming."""
        periods = self.awaiting_periods if self.awaiting else 1
        return (
            bool(self.pending) and t - self.pending.t[0] > self.period * periods + self.s.jitter_s
        )

    def close_overdue(self, t: float) -> list[Block]:
        """What :meth:`overdue` found goes out; a frame begun after a whole frame that waits
        for its look-ahead keeps its own deadline, a period after its own first record (its
        last record may be one cut short, which the next read's bytes show), and stays."""
        n = self.awaiting
        if not 0 < n < len(self.pending):
            return self.flush(t)
        later = self.pending.take(slice(n, None))
        if t - later.t[0] > self.period + self.s.jitter_s:
            return self.flush(t)
        self.pending = self.pending.take(slice(0, n))
        out = self.flush(t)
        self.pending = later
        return out

    def _group(
        self, it: _Items, final: bool = False, closed_at: float | None = None,
        ended: bool = False,
    ) -> list[Block]:  # fmt: skip
        """Cut the item stream into frames and keep the unfinished last frame for the next
        call. Records with a counter or timestamp are placed by :mod:`evidence` (``it.bad`` is
        set in place for the ones it takes as corrupt; repeats leave the stream); without
        either, by station order. ``final``: nothing more will come, so every frame is closed
        and no anomaly can wait for its confirmation; ``closed_at``: when a last frame that
        lacks its last stations was known complete (:meth:`flush`); ``ended``: see
        :meth:`flush`."""
        if self.pending:
            it = _Items.concat([self.pending, it])
        st = it.st
        col = np.where(st < self.col.shape[0], self.col[np.minimum(st, self.col.shape[0] - 1)], -1)
        known = col >= 0
        if not known.all():
            self.stats["unexpected_station"] += int(np.count_nonzero(~known))
            idx = known.nonzero()[0]
            it, col = it.take(idx), col[idx]
            st = it.st
        judged = self._judge(it, final)
        if judged is None:
            new, hold = self._by_intact_order(st, it.bad), None
            if self.n_st > 2:  # with two, two dropped records look the same
                hold = self._flipped_station(it, col, new, final)
                st = it.st
        else:
            it, col, new, hold = judged
            st = it.st
        n = len(it)
        if n == 0:
            self.pending = it
            return []
        starts = new.nonzero()[0]
        if hold is not None:  # the frame of a record that waits for the next one waits too
            n_done = int(starts.searchsorted(hold, side="right")) - 1
        else:
            n_done = starts.size if final or st[-1] == self.last_station else starts.size - 1
        self.awaiting = 0
        if n_done and self.gate.spiky and not final:
            held, periods = self._held(it, col, starts, n_done)
            if held:  # a suspect record's frame waits for the station's next records
                end = n if n_done >= starts.size else int(starts[n_done])
                n_done -= held
                self.awaiting = end - int(starts[n_done])
                self.awaiting_periods = periods
        cut = n if n_done == starts.size else int(starts[n_done])
        ahead = self._ahead(it, col, starts, n_done) if n_done and self.gate.spiky else None
        self.pending = it.take(slice(cut, None))
        if n_done == 0:
            return []
        intact = (~it.bad[:cut]).nonzero()[0]
        self.last_st = int(st[intact[-1]]) if intact.size else self.last_station
        # A frame is known complete at its last station, or when the next frame starts.
        ends = np.concatenate((starts[1:], [n]))[:n_done] - 1
        closer = np.where(st[ends] == self.last_station, ends, np.minimum(ends + 1, n - 1))
        arrival = it.t[closer]
        if closed_at is not None and st[cut - 1] != self.last_station:
            arrival[-1] = max(float(arrival[-1]), closed_at)
        fidx = new[:cut].cumsum() - 1
        # The timing model judges when a frame began to come: not when the next frame's first
        # record showed that it was complete (a period later when its last is lost), nor when
        # its last record was known (a record cut short is known by the bytes after it, which
        # may come a read later).
        return self._blocks(
            it.take(slice(0, cut)), col[:cut], fidx, arrival, it.t[starts[:n_done]], ahead,
            ended and cut == n,
        )  # fmt: skip

    def _frame_rows(self, it: _Items, starts: IntArray, k: int) -> IntArray:
        """The intact rows of frame ``k`` of ``it`` (frames starting at ``starts``)."""
        hi = int(starts[k + 1]) if k + 1 < starts.size else len(it)
        rows = np.arange(int(starts[k]), hi)
        return rows[~it.bad[rows]]

    def _frame_raw(self, it: _Items, col: IntArray, starts: IntArray, k: int) -> FloatArray:
        """Each station's record in frame ``k`` of ``it`` (-1, -2, -3: the last, the one before
        and the one before that of the frames out; NaN: none)."""
        if k < 0:
            return (self.last_raw, self.prev_raw, self.third_raw)[-1 - k]
        rows = self._frame_rows(it, starts, k)
        out = np.full((self.n_st, 10), np.nan)
        out[col[rows]] = it.raw[rows]
        return out

    def _held(self, it: _Items, col: IntArray, starts: IntArray, n_done: int) -> tuple[int, int]:
        """How many of the last frames done wait (0, 1 or 2), and how many periods the first
        of them waits from its first record: a frame with a suspect record (a step that may
        be a spike) waits for its station's next record, which alone tells; where that next
        record does not tell (:meth:`_unsure`), for the one after it too
        (:meth:`_judge_spikes`)."""
        for held in (2, 1):
            k = n_done - held
            if k < 0:
                continue
            needs = self._needs(it, col, starts, k)
            if not needs:
                continue
            end = int(starts[k + 1]) if k + 1 < starts.size else len(it)
            rest = it.st[end:][~it.bad[end:]].tolist()  # a handful: no np.isin
            if any(rest.count(s) < m for s, m in needs.items()):
                return held, max(needs.values())
        return 0, 0

    def _needs(self, it: _Items, col: IntArray, starts: IntArray, k: int) -> dict[int, int]:
        """Per station with a suspect record in frame ``k`` of ``it``, how many of its
        records after it judge it: one, or two where the next does not tell (:meth:`_unsure`)."""
        rows = self._frame_rows(it, starts, k)
        if rows.size == 0:
            return {}
        cols = col[rows]
        prev, before, third = (self._frame_raw(it, col, starts, k - i)[cols] for i in (1, 2, 3))
        cur = it.raw[rows]
        sus = self.gate.suspect(cur, prev, before, third)
        if not np.count_nonzero(sus):
            return {}
        needs = dict.fromkeys(it.st[rows[sus]].tolist(), 1)
        if k + 1 < starts.size:
            c, p, b = cur[sus], prev[sus], before[sus]
            nxt = self._frame_raw(it, col, starts, k + 1)[cols[sus]]
            two = ~np.isnan(nxt[:, 0]) & ~np.isnan(p[:, 0])
            if np.count_nonzero(two):
                c, p, b, nxt = c[two], p[two], b[two], nxt[two]
                no = np.zeros(len(c), dtype=bool)
                two[two] = self._second_look(c, p, b, nxt, self._spiked(p, c, nxt, no))
            needs.update(dict.fromkeys(it.st[rows[sus][two]].tolist(), 2))
        return needs

    def _ahead(self, it: _Items, col: IntArray, starts: IntArray, n_done: int) -> FloatArray:
        """(2, S, 10) each station's record in the two frames after the last one done (NaN:
        none yet, or that frame is not the next one by its counter or timestamp): the
        look-ahead that judges a spike in the last frames done."""
        out = np.full((2, self.n_st, 10), np.nan)
        for i in range(2):
            k = n_done + i
            if k >= starts.size:
                break
            rows, last = self._frame_rows(it, starts, k), self._frame_rows(it, starts, k - 1)
            if rows.size == 0 or last.size == 0:
                break
            a, b = int(last[0]), int(rows[0])
            if it.fc[a] >= 0 and it.fc[b] >= 0:
                nxt = (it.fc[b] - it.fc[a]) % WRAP == 1
            elif it.ts[a] >= 0 and it.ts[b] >= 0:
                step = ((it.ts[b] - it.ts[a]) % WRAP) / (self.period * 1000.0)
                nxt = abs(step - 1.0) <= self.judge.grid
            else:
                nxt = True  # without either, frames come in order (a whole frame lost is rare)
            if not nxt:
                break
            out[i, col[rows]] = it.raw[rows]
        return out

    def _flipped_station(
        self, it: _Items, col: IntArray, new: BoolArray, final: bool
    ) -> int | None:
        """Without counter or timestamp, two frames in a row from the same read that hold the
        configured stations between them, each once but for one named twice where another is
        missing, in the order the missing one would complete, are one frame whose record out
        of place is the missing station's with a damaged station number (one fault; the
        alternative needs the rest of both frames dropped): it becomes that station's,
        corrupt, and the two frames one (``it``, ``col``, ``new`` in place). A flipped number
        that breaks the station order would otherwise make two frames of one, and the timing
        model, seeing both come in one read, number every later frame one on. Records that
        came in different reads are frames of their own (dropped records leave a period
        between them).

        Returns the index of a record that waits for the next one (the second frame ends the
        call without its last station: what comes next says whether it is complete; the
        first frame waits with it), or None."""
        n, n_st = new.shape[0], self.n_st
        starts = new.nonzero()[0]
        if starts.size < 2:
            return None
        lens = np.diff(np.append(starts, n))
        pairs = (lens[:-1] + lens[1:] == n_st).nonzero()[0]
        if not pairs.size:  # (whole frames, the usual case: nothing to look at)
            return None
        taken = -1
        for f in pairs.tolist():
            a, end = int(starts[f]), int(starts[f + 2]) if f + 2 < starts.size else n
            if f <= taken or it.bad[a:end].any() or it.t[a] != it.t[end - 1]:
                continue
            if end == n and not final and int(col[n - 1]) != n_st - 1:
                return a  # the next record says whether the second frame goes on
            found = _out_of_place(col[a:end].tolist(), n_st)
            if found is None:
                continue
            i, m = found
            hit = a + i
            it.st, it.bad = it.st.copy(), it.bad.copy()
            it.st[hit], it.bad[hit], col[hit] = self.s.stations[m], True, m
            new[a + 1 : end] = False
            self.stats["implausible_station"] += 1
            taken = f + 1
        return None

    def _by_intact_order(self, st: IntArray, bad: BoolArray) -> BoolArray:
        """Frame starts by the station order of the intact records, the corrupt ones placed
        among them (:meth:`_place_bad`): the station number of a record cut short or refused
        may be the damaged part (a 3 for a 2 before the real 3 would make a frame of its own,
        and the timing model number every later frame one on)."""
        if not np.count_nonzero(bad):
            return self._by_order(st)
        new = np.zeros(st.shape[0], dtype=bool)
        good = ~bad
        new[good] = self._by_order(st[good])
        return self._place_bad(st, bad, new)

    def _by_order(self, st: IntArray) -> BoolArray:
        """Frame starts by station order alone: the order wraps, or the last station came."""
        new = np.empty(st.shape[0], dtype=bool)
        if new.size:
            new[0] = True
            new[1:] = (st[1:] <= st[:-1]) | (st[:-1] == self.last_station)
        return new

    def _judge(
        self, it: _Items, final: bool
    ) -> tuple[_Items, IntArray, BoolArray, int | None] | None:
        """The items judged by their counters or timestamps (:mod:`evidence`): corrupt ones
        get ``bad``, repeats are dropped. Returns the items left, their columns, the frame
        starts and the index of the first item that waits for its confirmation (None: none);
        None if the records carry neither counter nor timestamp (or none is intact)."""
        good = (~it.bad).nonzero()[0]
        if good.size == 0:
            return None
        # Whether the records carry each is judged by the first intact one, as the output
        # list is the same for all.
        first = int(good[0])
        fc = it.fc[good] if it.fc[first] >= 0 else None
        ts = it.ts[good] if it.ts[first] >= 0 else None
        if fc is None and ts is None:
            return None
        anchor = None
        if self.last_fc is not None or self.last_ts is not None:
            anchor = Anchor(
                -1 if self.last_fc is None else self.last_fc,
                -1 if self.last_ts is None else self.last_ts,
                self.last_st,
                True,
            )
        raw = it.raw[good]
        resent = np.zeros(good.size, dtype=bool)
        resent[1:] = (raw[1:].view(np.int64) == raw[:-1].view(np.int64)).all(axis=1)
        verdict, _ = self.judge.judge(it.st[good], fc, ts, anchor, final, resent)
        out = verdict.outcome
        hold = None if verdict.hold is None else int(good[verdict.hold])
        nf = verdict.new_frame
        key = fc if fc is not None else ts
        if self.n_st > 2 and key is not None:  # with two, a flip and a re-sent record look alike
            judged = len(good) if verdict.hold is None else verdict.hold
            wait = self._flipped_station_numbered(it, good, key, out, nf, judged, final)
            if wait is not None and wait < judged:  # (the judge's own wait may come first)
                hold = int(good[wait])
                out[wait:] = ACCEPT
        if hold is not None:  # not judged yet: taken as they come, for the cut below
            out[good.searchsorted(hold) :] = ACCEPT
        corrupt = good[out == CORRUPT]
        if corrupt.size:
            it.bad[corrupt] = True
            self.stats["implausible_counter"] += int(corrupt.size)
        repeats = out == REPEAT
        new = np.zeros(len(it), dtype=bool)
        new[good] = nf & (out == ACCEPT)
        if np.count_nonzero(repeats):
            self.stats["repeats"] += int(np.count_nonzero(repeats))
            keep = np.ones(len(it), dtype=bool)
            keep[good[repeats]] = False
            if hold is not None:
                hold -= int(np.count_nonzero(~keep[:hold]))
            idx = keep.nonzero()[0]
            it, new = it.take(idx), new[idx]
        new = self._place_bad(it.st, it.bad, new)
        if hold is not None:
            # The waiting record starts a frame if its station does not follow the one before
            # (the frame before is then complete); else its frame waits with it.
            before = (~it.bad[:hold]).nonzero()[0]
            new[hold] = before.size == 0 or bool(it.st[hold] <= it.st[before[-1]])
        return it, self._cols(it.st), new, hold

    def _flipped_station_numbered(
        self, it: _Items, good: IntArray, key: IntArray, out: NDArray[np.int8], nf: BoolArray,
        judged: int, final: bool,
    ) -> int | None:  # fmt: skip
        """With a counter or timestamp: the records of one frame (``key``, each intact record's
        counter, else timestamp) that hold the configured stations each once but for one
        named twice where another is missing, in the order the missing one would complete,
        are that frame, whose record out of place is the missing station's with a damaged
        station number, as :meth:`_flipped_station` finds without them. The judge takes the
        later of the two for a repeat of the earlier, or (where the damaged one comes first)
        the records after it for repeats; instead the damaged one becomes the missing
        station's, corrupt, and the others that frame's (``out``, ``nf`` per intact record,
        ``it`` in place). A device re-sending a record sends it bit for bit: two such stay the
        judge's. Only the first
        ``judged`` intact records are looked at (the rest wait for their confirmation).

        Returns the intact record from which all wait (None: none): the start of the last
        frame looked at, if it names a station twice and what comes next may complete it
        (the judge would drop the repeat before its frame is whole)."""
        n_st = self.n_st
        if not key.size:
            return None
        starts = np.concatenate(([0], (key[1:] != key[:-1]).nonzero()[0] + 1))
        lens = np.diff(np.append(starts, key.size))
        last = int(starts[-1])
        if not final and lens[-1] <= n_st:  # the last frame may go on in the next read
            open_st = it.st[good[last:]]
            if np.unique(open_st).size < open_st.size:
                return last
        runs = starts[(lens == n_st) & (starts + n_st <= judged)]
        if not runs.size:  # (whole frames, the usual case: only a flip makes one)
            return None
        for a in runs.tolist():
            rows = good[a : a + n_st]
            c: list[int] = self.col[it.st[rows]].tolist()
            found = _out_of_place(c, n_st)
            if found is None:
                continue
            i, m = found
            j = next(k for k in range(n_st) if k != i and c[k] == c[i])  # the same name
            if (it.raw[rows[i]].view(np.int64) == it.raw[rows[j]].view(np.int64)).all():
                continue
            it.st, it.bad = it.st.copy(), it.bad.copy()
            it.st[rows[i]], it.bad[rows[i]] = self.s.stations[m], True
            out[a : a + n_st] = ACCEPT
            nf[a + 1 : a + n_st] = False
            self.stats["implausible_station"] += 1
        return None

    def _cols(self, st: IntArray) -> IntArray:
        return np.asarray(self.col[st], dtype=np.int64)

    def _place_bad(self, st: IntArray, bad: BoolArray, new: BoolArray) -> BoolArray:
        """Frame starts with the corrupt items placed: one between two records of a frame is
        in that frame; one between frames in the earlier frame if its station follows that
        frame's last record, else in the later one (the boundary moves to it)."""
        n = st.shape[0]
        if n:
            new[0] = True
        n_bad = np.count_nonzero(bad)
        if not n_bad:
            return new
        if n_bad == n:
            return self._by_order(st)
        for b in bad.nonzero()[0].tolist():
            prev = b - 1
            while prev >= 0 and bad[prev]:
                prev -= 1
            nxt = b + 1
            while nxt < n and bad[nxt]:
                nxt += 1
            if prev < 0:  # before the call's first intact record: in its frame if it fits
                if nxt < n and st[b] < st[nxt] and b + 1 == nxt:
                    new[nxt] = False
                continue
            if new[b] or (nxt < n and not new[nxt]):
                continue  # inside a frame
            if st[b] > st[prev] or bad[b - 1]:
                continue  # fits after the frame's last record (or joins a corrupt one:
                # corrupt records between two frames make at most one frame of their own)
            new[b] = True  # a frame of its own, or the first record of the next one
            if nxt < n and st[b] < st[nxt]:
                new[nxt] = False
        return new

    # --- frames ----------------------------------------------------------------------------

    def _mark_corrupt(
        self, state: NDArray[np.int8], reason: NDArray[np.int8], f: IntArray, c: IntArray
    ) -> None:
        """The entries of corrupt records (frame ``f``, column ``c``) marked so, but where the
        station's intact record of that frame came: the corrupt one's station number was the
        damaged part, and it is the frame's one station that has no record, if it has one."""
        taken = state[f, c] == _MEASURED
        reason[f[~taken], c[~taken]] = _CORRUPT
        for k in taken.nonzero()[0].tolist():
            row = int(f[k])
            missing = ((state[row] != _MEASURED) & (reason[row] == _DROPPED)).nonzero()[0]
            if missing.size == 1:
                reason[row, missing[0]] = _CORRUPT

    def _blocks(
        self,
        it: _Items,
        cols: IntArray,
        fidx: IntArray,
        arrival: FloatArray,
        came: FloatArray,
        ahead: FloatArray | None = None,
        ended: bool = False,
    ) -> list[Block]:
        """The frames of ``it`` as blocks; ``ahead``: each station's record in the frame after
        them (NaN: none), the look-ahead of the spike check; ``ended``: nothing came after
        the last of them (:meth:`flush`)."""
        n_f = arrival.shape[0]
        good = ~it.bad
        have = good.nonzero()[0]
        self.stats["records"] += have.size
        g_f, g_c = fidx[have], cols[have]

        state = np.full((n_f, self.n_st), _LOST, dtype=np.int8)
        reason = np.full((n_f, self.n_st), _DROPPED, dtype=np.int8)
        state[g_f, g_c] = _MEASURED
        reason[g_f, g_c] = _NONE
        if have.size < good.size:
            self._mark_corrupt(state, reason, fidx[~good], cols[~good])
        rawf = np.full((n_f, self.n_st, 10), np.nan)
        rawf[g_f, g_c] = it.raw[have]
        error = np.zeros((n_f, self.n_st), dtype=np.int64)
        errs = it.err[have]
        for i in errs.nonzero()[0]:
            if self.record_fault(it.record(int(have[i]))) is not None:
                error[g_f[i], g_c[i]] = errs[i]
                state[g_f[i], g_c[i]] = _LOST
                reason[g_f[i], g_c[i]] = _DEVICE_ERROR
        first = np.full(n_f, -1, dtype=np.int64)
        first[fidx[have[::-1]]] = have[::-1]  # the first intact item of each frame
        fc = np.where(first >= 0, it.fc[first], -1)
        ts = np.where(first >= 0, it.ts[first], -1)
        last_seq = None if self.next_seq is None else self.next_seq - 1
        seq, time, restart = self._sequence(fc, ts, came)
        # Frames since the row before (the first: since the last frame out); 0 where the
        # numbering starts afresh: not judged.
        steps = seq - np.concatenate(([seq[0] if last_seq is None else last_seq], seq[:-1]))
        steps[restart] = 0
        if self.gate.spiky:
            self._mark_spikes(rawf, state, reason, steps, ahead, ended)
        before = self.last_raw.copy() if self.gate.on else self.last_raw
        # The two frames before the last one out, where they are the frames before (what the
        # next call extrapolates from).
        if steps[-1] != 1 or (n_f > 1 and steps[-2] != 1):
            self.third_raw[...] = np.nan
        else:
            self.third_raw[...] = rawf[-3] if n_f > 2 else before if n_f > 1 else self.prev_raw
        self.prev_raw[...] = np.nan if steps[-1] != 1 else rawf[-2] if n_f > 1 else before
        self._mark_stale(rawf, state, reason)
        if self.gate.on:
            believed = self._gate(rawf, state, reason, before, steps)
            if believed is not None:  # the next frame is judged against the last believed
                cols, vals = believed
                self.last_raw[cols] = vals
        pos, euler, quat = self._convert(rawf)
        button = None
        if have.size and np.count_nonzero(it.btn[have] >= 0):
            button = np.full((n_f, self.n_st), -1, dtype=np.int64)
            button[g_f, g_c] = it.btn[have]
        blocks: list[Block] = []
        cuts = [*restart.nonzero()[0].tolist(), n_f]
        if cuts[0] != 0:
            cuts.insert(0, 0)
        for a, b in itertools.pairwise(cuts):
            fresh = bool(restart[a])
            start = int(seq[a]) if fresh else self.next_seq
            assert start is not None
            if fresh and self.started:
                self.epoch += 1
            if int(seq[b - 1]) - start == b - a - 1:  # no frame lost: views of the frames
                blk = Block(seq[a:b], time[a:b], arrival[a:b], state[a:b], reason[a:b],
                            pos[a:b], euler[a:b], quat[a:b], error[a:b], fresh,
                            None if button is None else button[a:b], self.epoch)  # fmt: skip
            else:
                blk = self._with_lost(start, fresh, seq[a:b], time[a:b], arrival[a:b])
                rows = seq[a:b] - start
                blk.state[rows], blk.reason[rows] = state[a:b], reason[a:b]
                blk.error[rows] = error[a:b]
                blk.pos[rows], blk.euler[rows], blk.quat[rows] = pos[a:b], euler[a:b], quat[a:b]
                if button is not None:
                    blk.button = np.full((blk.n, self.n_st), -1, dtype=np.int64)
                    blk.button[rows] = button[a:b]
            self.next_seq = start + blk.n
            self.last_time = float(blk.time[-1])
            if fresh:
                self.stats["restarts"] += int(self.started)
                self.started = True
            blocks.append(blk)
        if self.last_fc is None:
            # The rate shown by a stream the device does not number (a counter would say
            # what was lost; such streams never take the steady lane, so every frame is
            # counted here): frames received, on the device clock where there is one.
            clock = self.last_time if self.last_ts is not None else float(came[-1])
            self._watch_rate(n_f, float(clock or 0.0))
        for blk in blocks:
            self._count(blk)
        return blocks

    def _with_lost(
        self, start: int, fresh: bool, seq: IntArray, time: FloatArray, arrival: FloatArray
    ) -> Block:
        """The block of frames ``start..seq[-1]``, of which those of ``seq`` came (at
        ``time``, complete at ``arrival``): every entry dropped, for the caller to fill in the
        frames that came; the times of the others interpolated, their arrival the next
        frame's."""
        blk = empty_block(start, int(seq[-1]) - start + 1, self.n_st)
        blk.restart, blk.epoch = fresh, self.epoch
        # A frame that never came is noticed when the next one arrives.
        blk.arrival[:] = arrival[np.searchsorted(seq - start, np.arange(blk.n))]
        if fresh or self.last_time is None:
            xp, fp = seq, time
        else:  # frames lost before the first one lie between it and the previous frame
            xp = np.concatenate([[start - 1], seq])
            fp = np.concatenate([[self.last_time], time])
        blk.time[:] = np.interp(blk.seq, xp, fp)
        return blk

    def _sequence(
        self, fc: IntArray, ts: IntArray, arrival: FloatArray
    ) -> tuple[IntArray, FloatArray, BoolArray]:
        """Each received frame's ``seq``, ``time`` and whether it restarts the numbering.

        ``fc`` / ``ts``: the frame's device counter / timestamp, -1 where not sent.
        """
        n_f = fc.shape[0]
        restart = np.zeros(n_f, dtype=bool)
        dev_time: FloatArray | None = None
        # A call whose frames are all corrupt carries no counter or timestamp: in a stream
        # that has them, the frames continue the last ones (as they would in a larger call).
        if self.last_ts is not None or np.count_nonzero(ts >= 0):
            ts = _fill_unknown(ts, self.last_ts, round(self.period * 1000.0))  # a period on
            prev = np.concatenate([[self.last_ts if self.last_ts is not None else -1], ts[:-1]])
            d = (ts - prev) % WRAP
            epoch = self.ts_epoch + ((ts < prev) & (prev >= 0)).cumsum() * WRAP
            dev_time = (epoch + ts) / 1000.0
            self.ts_epoch = int(epoch[-1])
            self.last_ts = int(ts[-1])
            ts_step = np.maximum(1, np.rint(d / (self.period * 1000.0)).astype(np.int64))
            ts_restart = (d > WRAP // 2) | (ts_step > self.s.max_jump_frames)
        if self.last_fc is not None or np.count_nonzero(fc >= 0):
            fc = _fill_unknown(fc, self.last_fc, 1)
            prev = np.concatenate([[self.last_fc if self.last_fc is not None else -1], fc[:-1]])
            step = (fc - prev) % WRAP
            restart = (step == 0) | (step > self.s.max_jump_frames)
            self.last_fc = int(fc[-1])
            base = fc  # seq is the device count
        elif dev_time is not None:
            step, restart, base = ts_step, ts_restart, None
        else:
            step = np.ones(n_f, dtype=np.int64)
            # The timing model judges each delivery (frames completed at one host time).
            firsts = np.append(True, arrival[1:] != arrival[:-1]).nonzero()[0]
            ends = [*firsts.tolist()[1:], n_f]
            for i, end in zip(firsts.tolist(), ends, strict=True):
                step[i] += self.timing.missing_before(float(arrival[i]), int(end) - int(i))
            base = None
        if self.next_seq is None:
            restart[0] = True
        if not np.count_nonzero(restart):  # the steady state: no per-segment work
            seq = int(self.next_seq or 0) - 1 + step.cumsum()
            cuts = []
        else:
            seq = np.empty(n_f, dtype=np.int64)
            cuts = [*restart.nonzero()[0].tolist(), n_f]
            if cuts[0] != 0:
                cuts.insert(0, 0)
        for a, b in itertools.pairwise(cuts):
            if restart[a]:
                if a:
                    floor = int(seq[a - 1]) + 1
                else:
                    floor = self.seq_floor if self.next_seq is None else self.next_seq
                if base is not None:  # the device count, moved up past what went out
                    first = int(base[a]) + self.seq_offset
                    if first < floor:
                        self.seq_offset += floor - first
                        first = floor
                else:
                    first = floor
            else:
                first = int(self.next_seq or 0) - 1 + int(step[a])
            seq[a] = first
            seq[a + 1 : b] = first + step[a + 1 : b].cumsum()
            if restart[a]:
                self.anchor_seq, self.anchor_time = first, float(arrival[a])
        if dev_time is None:
            dev_time = np.asarray(
                (seq - self.anchor_seq) * self.period + self.anchor_time, dtype=np.float64
            )
        return seq, np.asarray(dev_time, dtype=np.float64), np.asarray(restart, dtype=bool)

    def _gate(
        self,
        rawf: FloatArray,
        state: NDArray[np.int8],
        reason: NDArray[np.int8],
        before: FloatArray,
        steps: IntArray,
    ) -> tuple[IntArray, FloatArray] | None:
        """Measured entries that moved or turned further from the station's previous record
        than the gate allows (per frame between them: ``steps``, from ``before``, the records
        of the last frame out) become ``glitch``; the record after one is judged against the
        last one believed. Returns the stations judged one by one, with their last record
        believed, for ``last_raw``."""
        g = self.gate
        prev = np.concatenate([before[None], rawf[:-1]])
        suspect = g.beyond(rawf, prev, wide=True, steps=steps) & (state == _MEASURED)
        if not np.count_nonzero(suspect):
            if self.gated_any:
                self.gated.fill(np.nan)
                self.gated_any = False
            return None
        cols = suspect.any(axis=0).nonzero()[0]
        keep = before[cols].copy()
        k_of = steps.tolist()
        gated = np.full((self.n_st, 10), np.nan)
        for k, j in enumerate(cols.tolist()):
            last, jumped, since = keep[k], self.gated[j], 0
            for f in range(rawf.shape[0]):
                since = 0 if k_of[f] == 0 else since + k_of[f]  # frames since ``last``
                cur = rawf[f, j]
                if np.isnan(cur[0]):  # not sent: the next one is not judged (as last_raw says)
                    last, jumped, since = cur, cur, 0
                    continue
                # A jump the next record continues was real (the sensor is there now): only
                # its first record is lost.
                if (
                    state[f, j] == _MEASURED
                    and since > 0
                    and g.beyond(cur[None], last[None], False, np.array([since]))[0]
                    and (np.isnan(jumped[0]) or g.beyond(cur[None], jumped[None], False,
                                                         np.array([k_of[f] or 1]))[0])
                ):  # fmt: skip
                    state[f, j], reason[f, j] = _LOST, _GLITCH
                    jumped = cur
                    continue
                last, jumped, since = cur, gated[j], 0
            keep[k], gated[j] = last, jumped
        self.gated, self.gated_any = gated, not np.isnan(gated[:, 0]).all()
        return cols, keep

    def _mark_spikes(
        self,
        rawf: FloatArray,
        state: NDArray[np.int8],
        reason: NDArray[np.int8],
        steps: IntArray,
        ahead: FloatArray | None,
        ended: bool = False,
    ) -> None:
        """Measured records that left both their neighbours (the station's records one frame
        before and after: the previous frame out for the first, ``ahead`` (2, S, 10), the two
        frames after, for the last) and came back, further than a body moves
        (:func:`mocapd.pipeline.evidence.spikes`), are ``corrupt``, counted as ``spikes``;
        their values are dropped (NaN), so that nothing is judged against them, as after any
        record that did not come."""
        ok = state == _MEASURED
        meas = np.where(ok[..., None], rawf, np.nan)
        nxt_rows = np.full((2, self.n_st, 10), np.nan) if ahead is None else ahead
        # Each station's records in frame order, from three frames before the first: the
        # records three and two frames before, one before and one and two after each frame
        # are views of it.
        n = meas.shape[0]
        line = np.concatenate([self.third_raw[None], self.prev_raw[None], self.last_raw[None],
                               meas, nxt_rows])  # fmt: skip
        thrice, twice, prev = line[:n], line[1 : n + 1], line[2 : n + 2]
        nxt, nxt2 = line[4 : n + 4], line[5 : n + 5]
        one = steps == 1
        if np.count_nonzero(one) != n:  # frames lost between: no neighbour across them
            thrice, twice, prev = thrice.copy(), twice.copy(), prev.copy()
            nxt, nxt2 = nxt.copy(), nxt2.copy()
            prev[~one] = np.nan
            two = one & np.concatenate([[True], one[:-1]])
            twice[~two] = np.nan
            thrice[~(two & np.concatenate([[True, True], one])[:n])] = np.nan
            nxt[:-1][~one[1:]] = np.nan
            nxt2[:-1][~one[1:]] = np.nan
            nxt2[:-2][~one[2:]] = np.nan
        g = self.gate
        # A step beyond the jump gate is the gate's to judge (``glitch``), whether it comes back
        # or not.
        sus = g.suspect(meas, prev, twice, thrice) & ok
        if not np.count_nonzero(sus):
            return
        f, j = np.nonzero(sus)
        hit = self._judge_spikes(
            meas[f, j], prev[f, j], twice[f, j], nxt[f, j], nxt2[f, j], ended & (f == n - 1)
        )
        hit &= ~g.beyond(meas[f, j], prev[f, j], False, steps[f])
        marked = np.zeros(ok.shape, dtype=bool)
        marked[f[hit], j[hit]] = True
        # The record after a spike in these frames, judged across it as after any record
        # lost (else its own frames judge it so): it may be damaged too.
        k = hit & (f + 1 < n)
        if np.count_nonzero(k):
            f2, j2 = f[k] + 1, j[k]
            p, pp = prev[f[k], j[k]], twice[f[k], j[k]]
            cur = meas[f2, j2]
            lost = np.full_like(cur, np.nan)
            again = g.suspect(cur, lost, p, pp) & ~marked[f2, j2]
            if np.count_nonzero(again):
                f2, j2, p, cur = f2[again], j2[again], p[again], cur[again]
                lost = lost[again]
                h = self._judge_spikes(
                    cur, lost, p, nxt[f2, j2], nxt2[f2, j2], ended & (f2 == n - 1)
                )
                marked[f2[h], j2[h]] = True
        if np.count_nonzero(marked):
            state[marked], reason[marked] = _LOST, _CORRUPT
            rawf[marked] = np.nan
            self.stats["spikes"] += int(np.count_nonzero(marked))

    def _judge_spikes(
        self, cur: FloatArray, before: FloatArray, back2: FloatArray, after: FloatArray,
        after2: FloatArray, last: BoolArray,
    ) -> BoolArray:  # fmt: skip
        """(M,) which suspects ``cur`` (M, 10) are spikes, by the station's records one and
        two frames before and after them (NaN: lost); ``last``: the input's last records,
        whose next record never came because nothing more did.

        - By their neighbours (:meth:`_spiked`); a record whose record one frame before was
          lost, across it: against the records two frames before and one after, where a
          body's reach in a frame (the path misses by a dt^2 there, twice the midpoint's)
          bounds it.
        - Where that does not show them spikes and the next record does not tell
          (:meth:`_unsure`), across it too, against the one after: a damaged next record (a
          flipped bit, perhaps under the noise) is no neighbour to judge by, and one flipped
          bit in each of two records in a row is as likely as two in one.
        - No next record (dropped, damaged, not by the deadline): the record's past alone,
          with a body's reach from where that past puts it, or by a flipped bit that puts it
          back where that past puts it. A lost next record is a fault near it; the end of the
          input is none: there only a flipped bit judges."""
        g = self.gate
        across = np.isnan(before[:, 0]) & ~np.isnan(back2[:, 0])
        back = np.where(across[:, None], back2, before)
        hit = self._spiked(back, cur, after, across)
        beyond = self._second_look(cur, before, back2, after, hit) & ~np.isnan(after2[:, 0])
        if np.count_nonzero(beyond):  # across the next: the path's point a third of the way
            ones = np.ones(int(np.count_nonzero(beyond)), dtype=bool)
            hit[beyond] = self._spiked(after2[beyond], cur[beyond], before[beyond], ones)
        alone = np.isnan(after[:, 0])
        if np.count_nonzero(alone):
            c, b, bb = cur[alone], before[alone], back2[alone]
            hit[alone] = g.beyond_reach(c, b, bb) & ~last[alone]
            if g.code is not None:
                moved, turned = g.one_flip_from(
                    c,
                    2.0 * b[:, 0:3] - bb[:, 0:3],
                    _turn_again(_quat_of(b), _quat_of(bb)),
                    1.0,
                    noise=EXTRAPOLATED,
                )
                hit[alone] |= moved | turned
        return hit

    def _second_look(
        self, cur: FloatArray, before: FloatArray, back2: FloatArray, after: FloatArray,
        hit: BoolArray,
    ) -> BoolArray:  # fmt: skip
        """(M,) which suspects ``cur`` (M, 10), with their records one and two frames before
        and the next one (NaN: lost), are judged again across the next (:meth:`_judge_spikes`)
        and so wait for the record after it (:meth:`_needs`): those not spikes (``hit``)
        between two neighbours that came, whose next record does not tell (:meth:`_unsure`)."""
        out = ~hit & ~np.isnan(before[:, 0]) & ~np.isnan(after[:, 0])
        if np.count_nonzero(out):
            out[out] = self._unsure(before[out], cur[out], after[out], back2[out])
        return out

    def _unsure(
        self, back: FloatArray, cur: FloatArray, after: FloatArray, back2: FloatArray
    ) -> BoolArray:
        """(M,) for which suspects ``cur`` (M, 10) the next record ``after`` does not tell
        (``back``, ``back2``: the records one and two frames before): that record is a
        suspect too, judged across the suspect from ``back`` and ``back2`` as if the suspect
        were lost; or one flipped bit puts the suspect within the noise of the path between
        ``back`` and ``after``, closer than it is, but not
        :data:`~mocapd.pipeline.flips.FLIP_RATIO` times closer (a next record damaged below
        the noise moves that path)."""
        g = self.gate
        lost = np.full_like(cur, np.nan)
        out: BoolArray = g.suspect(after, lost, back, back2)
        if g.code is None or np.count_nonzero(out) == out.size:
            return out
        d = self._departures(back, cur, after, None)
        out |= self._flipped_off(d, cur, 1.0)
        return out

    def _spiked(
        self, back: FloatArray, cur: FloatArray, after: FloatArray, across: BoolArray
    ) -> BoolArray:
        """(M,) which records ``cur`` (M, 10) are spikes between their neighbours ``back``
        and ``after`` (one frame before and after; with ``across``, two frames before):
        further from the path between them than a body moves
        (:func:`~mocapd.pipeline.evidence.spikes`), or off the way and one flipped bit from
        it (:meth:`Gate.one_flip_from`)."""
        g = self.gate
        d = self._departures(back, cur, after, across)
        hit = spikes(d, np.where(across, g.reach[0], g.spike_pos),
                     np.where(across, g.reach[1], g.spike_turn_deg))  # fmt: skip
        if g.code is not None:
            hit |= self._flipped_off(d, cur, FLIP_RATIO)
        return hit

    def _departures(
        self, back: FloatArray, cur: FloatArray, after: FloatArray, across: BoolArray | None
    ) -> Departure:
        """How records ``cur`` (M, 10) left their neighbours ``back`` and ``after``
        (:func:`~mocapd.pipeline.evidence.departures`; turns only where the gate judges
        them)."""
        g = self.gate
        turns = g.spike_turn_deg < 180.0 or g.flip_turn_deg < math.inf
        return departures(
            (back[:, 0:3], cur[:, 0:3], after[:, 0:3]),
            (_quat_of(back), _quat_of(cur), _quat_of(after)) if turns else None,
            across,
        )

    def _flipped_off(self, d: Departure, cur: FloatArray, ratio: float) -> BoolArray:
        """(M,) which records ``cur`` are off the way between their neighbours (``d``) and
        one flipped bit from the path between them, ``ratio`` times closer and within the
        noise, by position or by turn (:meth:`Gate.one_flip_from`)."""
        g = self.gate
        qm = d.qm if d.qm is not None else np.full((len(cur), 4), np.nan)
        moved, turned = g.one_flip_from(cur, d.mid, qm, 1.0, ratio=ratio)
        off, off_turn = off_the_way(d, g.flip_pos, g.flip_turn_deg)
        out: BoolArray = moved & off
        if off_turn is not None:
            out |= turned & off_turn
        return out

    def _mark_stale(
        self, rawf: FloatArray, state: NDArray[np.int8], reason: NDArray[np.int8]
    ) -> None:
        """A record bit-identical to the same station's record in the previous frame is the
        device re-sending old values (compared as bits: NaN for a field not sent matches)."""
        prev = np.concatenate([self.last_raw[None], rawf[:-1]])
        self.last_raw[...] = rawf[-1]
        if not self.s.stale:
            return
        same = (rawf.view(np.int64) == prev.view(np.int64)).all(axis=2)
        same &= ~np.isnan(prev[:, :, 0]) & (state == _MEASURED)
        if same.any():
            state[same] = _LOST
            reason[same] = _STALE

    def _convert(self, rawf: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Positions to the published unit; each of Euler and quaternion from the other when the
        device sent only one."""
        pos = rawf[:, :, 0:3] * self.s.position_scale
        euler = rawf[:, :, 3:6]  # views: ``rawf`` is this call's own array
        quat = rawf[:, :, 6:10]
        have = ~np.isnan(rawf[:, :, 0])
        need_q = have & ~np.isnan(euler[..., 0]) & np.isnan(quat[..., 0])
        need_e = have & ~np.isnan(quat[..., 0]) & np.isnan(euler[..., 0])
        n_q, n_e = np.count_nonzero(need_q), np.count_nonzero(need_e)
        if n_q == need_q.size:  # every entry measured, the list without quaternions: no masks
            quat[...] = euler_to_quat(euler)
        elif n_q:
            quat[need_q] = euler_to_quat(euler[need_q])
        if n_e == need_e.size:
            euler[...] = matrix_to_euler(quat_to_matrix(quat))
        elif n_e:
            euler[need_e] = matrix_to_euler(quat_to_matrix(quat[need_e]))
        return pos, euler, quat

    def _count(self, b: Block) -> None:
        self.stats["frames"] += b.n
        lost = b.state == _LOST
        if np.count_nonzero(lost):
            counts = np.bincount(b.reason[lost], minlength=len(Reason)).tolist()
            for r, name in _REASON_STAT.items():
                self.stats[name] += counts[r]


@dataclass
class _Items:
    """Records and corrupt records not yet grouped into frames, as columns, one row each: what
    the general path works on, whether they came as records or packed.

    A corrupt row (a rejected record that named its station, or one whose counter is
    implausible) has ``bad`` set; its other columns are not used.
    """

    st: IntArray
    bad: BoolArray
    t: FloatArray
    """Host time the item was received."""
    raw: FloatArray
    """(n, 10): position, Euler, quaternion as sent; NaN for what the record does not carry."""
    fc: IntArray
    """Frame counter, -1 where not sent."""
    ts: IntArray
    """Device timestamp (ms), -1 where not sent."""
    err: IntArray
    btn: IntArray
    """Stylus buttons, -1 where not sent."""

    def __len__(self) -> int:
        return int(self.st.shape[0])

    @classmethod
    def empty(cls) -> _Items:
        return cls.corrupt(0, 0.0).take(slice(0, 0))

    @classmethod
    def corrupt(cls, station: int, t: float) -> _Items:
        return cls(
            st=np.array([station], dtype=np.int64),
            bad=np.ones(1, dtype=bool),
            t=np.array([t]),
            raw=np.full((1, 10), np.nan),
            fc=np.full(1, -1, dtype=np.int64),
            ts=np.full(1, -1, dtype=np.int64),
            err=np.zeros(1, dtype=np.int64),
            btn=np.full(1, -1, dtype=np.int64),
        )

    @classmethod
    def of_records(cls, recs: list[Record], t: FloatArray) -> _Items:
        n = len(recs)
        return cls(
            st=np.fromiter(map(_STATION, recs), dtype=np.int64, count=n),
            bad=np.zeros(n, dtype=bool),
            t=t,
            raw=_values(recs),
            fc=_ints(recs, _FRAME_COUNT),
            ts=_ints(recs, _TIMESTAMP),
            err=np.fromiter(map(_ERROR, recs), dtype=np.int64, count=n),
            # One decoder's records share their fields: without buttons, no per-record look.
            btn=_ints(recs, _BUTTON) if n and recs[0].button is not None else np.full(n, -1),
        )

    @classmethod
    def of_packed(cls, a: RecordArrays, t: FloatArray) -> _Items:
        n = a.station.shape[0]
        raw = np.full((n, 10), np.nan)
        raw[:, _Fields.known(a.present).columns] = a.values
        none = np.full(n, -1, dtype=np.int64)
        return cls(
            st=a.station.astype(np.int64),
            bad=np.zeros(n, dtype=bool),
            t=t,
            raw=raw,
            fc=none if a.frame_count is None else a.frame_count.astype(np.int64),
            ts=none if a.timestamp_ms is None else a.timestamp_ms.astype(np.int64),
            err=a.error.astype(np.int64),
            btn=none if a.button is None else a.button.astype(np.int64),
        )

    @classmethod
    def concat(cls, parts: list[_Items]) -> _Items:
        if len(parts) == 1:
            return parts[0]
        if not parts:
            return cls.empty()
        return cls(
            *(np.concatenate(cols) for cols in zip(*(_columns(p) for p in parts), strict=True))
        )

    def take(self, idx: slice | IntArray) -> _Items:
        """Rows ``idx`` (views for a slice)."""
        return _Items(*(col[idx] for col in _columns(self)))

    def record(self, i: int) -> Record:
        """Row ``i`` as a :class:`Record` (for the driver's ``record_fault``; no distortion)."""
        raw = self.raw[i]

        def vec(lo: int, hi: int) -> Any:
            return None if np.isnan(raw[lo]) else tuple(raw[lo:hi].tolist())

        fc, ts = int(self.fc[i]), int(self.ts[i])
        return Record(
            station=int(self.st[i]),
            position=vec(0, 3),
            euler=vec(3, 6),
            quaternion=vec(6, 10),
            timestamp_ms=ts if ts >= 0 else None,
            frame_count=fc if fc >= 0 else None,
            error=int(self.err[i]),
        )


def _columns(it: _Items) -> tuple[Any, ...]:
    """The columns of ``it`` in field order (``dataclasses.astuple`` would copy arrays)."""
    return (it.st, it.bad, it.t, it.raw, it.fc, it.ts, it.err, it.btn)


def _ints(recs: list[Record], get: Callable[[Record], int | None]) -> IntArray:
    """An integer field of every record, -1 where a record does not carry it."""
    try:
        return np.fromiter(map(get, recs), dtype=np.int64, count=len(recs))
    except TypeError:  # some (or all) records without it
        return np.array([-1 if v is None else v for v in map(get, recs)], dtype=np.int64)


_TIMESTAMP = attrgetter("timestamp_ms")
_BUTTON = attrgetter("button")


def _fill_unknown(x: IntArray, last: int | None, step: int) -> IntArray:
    """Counter values of frames that had none (all records corrupt): the previous one + step."""
    unknown = (x < 0).nonzero()[0]
    if unknown.size == 0:
        return x
    x = x.copy()
    for i in unknown:
        before = x[i - 1] if i else last
        x[i] = (int(before) + step) % WRAP if before is not None and before >= 0 else 0
    return x


_FRAME_COUNT = attrgetter("frame_count")


_NAN3 = (math.nan, math.nan, math.nan)
_NAN4 = (math.nan, math.nan, math.nan, math.nan)


def _values(recs: list[Record]) -> FloatArray:
    """(R, 10) position, Euler, quaternion of each record; NaN for what it does not carry."""
    n = len(recs)
    out = np.full((n, 10), np.nan)
    if n == 0:
        return out
    for lo, hi, name, nan in (
        (0, 3, "position", _NAN3),
        (3, 6, "euler", _NAN3),
        (6, 10, "quaternion", _NAN4),
    ):
        get = attrgetter(name)
        if get(recs[0]) is None and not any(map(get, recs)):
            continue  # not in the output list
        try:
            flat = np.fromiter(
                chain.from_iterable(map(get, recs)), dtype=np.float64, count=n * (hi - lo)
            )
        except TypeError:  # some records lack the field
            flat = np.fromiter(
                chain.from_iterable(v if v is not None else nan for v in map(get, recs)),
                dtype=np.float64,
                count=n * (hi - lo),
            )
        out[:, lo:hi] = flat.reshape(n, hi - lo)
    return out


def euler_to_quat(euler_deg: FloatArray) -> FloatArray:
    """(..., 3) azimuth, elevation, roll -> (..., 4) w-first quaternion of Rz Ry Rx, w >= 0.

    The product of three axis quaternions: the same rotation as
    ``matrix_to_quat(euler_to_matrix(e))`` at a fraction of the cost, for every record.
    """
    shape = euler_deg.shape[:-1]
    h = euler_deg.reshape(-1, 3) * _HALF_RADIAN  # bit for bit np.deg2rad(e) * 0.5, one call
    m = h.shape[0]
    cs = np.empty((m, 3, 2))  # (entry, angle, cos | sin)
    np.cos(h, out=cs[:, :, 0])
    np.sin(h, out=cs[:, :, 1])
    # The eight products of one factor per angle, then the signed sums that make each
    # component, as one small matrix product: a dozen numpy calls on 2-D arrays in all (each
    # ``...`` or ``None`` index costs a microsecond), which matters live, where this runs on
    # one frame per call.
    ab = cs[:, 0, :, None] * cs[:, 1, None, :]
    terms = ab.reshape(m, 4, 1) * cs[:, 2, None, :]
    q: FloatArray = terms.reshape(m, 8) @ _EULER_QUAT_SIGNS
    neg = q[:, 0] < 0
    if neg.any():
        q[neg] *= -1.0
    return q.reshape(*shape, 4)


_HALF_RADIAN = math.pi / 360.0
"""Half of a degree in radians: the halving is exact, so ``e * (pi / 360)`` rounds as
``(e * (pi / 180)) * 0.5`` does."""
_EULER_QUAT_SIGNS = np.zeros((8, 4))
"""Row 4i + 2j + k: the product of (cos, sin)[i] of half the azimuth, [j] of the elevation and
[k] of the roll; its sign in each of w, x, y, z of Rz Ry Rx."""
for _row, _col, _sign in ((0, 0, 1), (7, 0, 1), (1, 1, 1), (6, 1, -1)):
    _EULER_QUAT_SIGNS[_row, _col] = _sign
for _row, _col, _sign in ((2, 2, 1), (5, 2, 1), (4, 3, 1), (3, 3, -1)):
    _EULER_QUAT_SIGNS[_row, _col] = _sign


class _Fields:
    """The values packed records carry (the output list sets them: the same in every record),
    for the steady path: where they sit in the 10 raw columns (position, Euler, quaternion) and
    how the missing orientation form is derived, as :meth:`FrameAssembler._convert` does."""

    _known: ClassVar[dict[tuple[bool, bool, bool], _Fields]] = {}

    def __init__(self, present: tuple[bool, bool, bool]) -> None:
        spans = [(lo, hi) for (lo, hi), p in zip(RAW_SPANS, present, strict=True) if p]
        cols = [c for lo, hi in spans for c in range(lo, hi)]
        self.width = len(cols)
        contiguous = bool(cols) and cols == list(range(cols[0], cols[-1] + 1))
        self.columns: slice | IntArray = (
            slice(cols[0], cols[-1] + 1) if contiguous else np.array(cols, dtype=np.int64)
        )
        # Where each present field starts in a record's flat values.
        self.offset: dict[int, int] = {}
        at = 0
        for f, p in enumerate(present):
            if p:
                self.offset[f] = at
                at += RAW_SPANS[f][1] - RAW_SPANS[f][0]

    @classmethod
    def known(cls, present: tuple[bool, bool, bool]) -> _Fields:
        fields = cls._known.get(present)
        if fields is None:
            fields = cls._known[present] = cls(present)
        return fields

    def convert(self, cur: FloatArray, scale: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(K, S, width) values -> positions in the published unit, Euler, quaternion."""
        shape = cur.shape[:-1]

        def part(f: int) -> FloatArray | None:
            if f not in self.offset:
                return None
            a = self.offset[f]
            return cur[..., a : a + RAW_SPANS[f][1] - RAW_SPANS[f][0]]

        pos, euler, quat = part(0), part(1), part(2)
        if pos is None:  # as _convert: without a position no orientation form is derived
            return (np.full((*shape, 3), np.nan), _or_nan(euler, (*shape, 3)),
                    _or_nan(quat, (*shape, 4)))  # fmt: skip
        if quat is None and euler is not None:
            quat = euler_to_quat(euler)
        elif euler is None and quat is not None:
            euler = matrix_to_euler(quat_to_matrix(quat))
        return pos * scale, _or_nan(euler, (*shape, 3)), _or_nan(quat, (*shape, 4))


RAW_SPANS = ((0, 3), (3, 6), (6, 10))
"""Raw columns of position, Euler and quaternion."""


def _or_nan(a: FloatArray | None, shape: tuple[int, ...]) -> FloatArray:
    return np.full(shape, np.nan) if a is None else a


def empty_block(start: int, n: int, n_st: int) -> Block:
    """``n`` frames from ``start``, every entry dropped until filled in."""
    return Block(
        seq=np.arange(start, start + n, dtype=np.int64),
        time=np.zeros(n),
        arrival=np.zeros(n),
        state=np.full((n, n_st), _LOST, dtype=np.int8),
        reason=np.full((n, n_st), _DROPPED, dtype=np.int8),
        pos=np.full((n, n_st, 3), np.nan),
        euler=np.full((n, n_st, 3), np.nan),
        quat=np.full((n, n_st, 4), np.nan),
        error=np.zeros((n, n_st), dtype=np.int64),
    )


@dataclass(frozen=True)
class Batch:
    """Frames to encode, as arrays: N frames of S stations (the configured order).

    ``state``/``reason`` hold :class:`State`/:class:`Reason` codes; numbers of ``lost`` entries
    are ignored. ``error`` is the device's error code per entry (0: none).
    """

    seq: IntArray  # (N,)
    time: FloatArray  # (N,)
    state: NDArray[np.int8]  # (N, S)
    reason: NDArray[np.int8]  # (N, S)
    pos: FloatArray  # (N, S, 3), published unit
    euler: FloatArray  # (N, S, 3), degrees
    quat: FloatArray  # (N, S, 4), w first
    error: IntArray  # (N, S)
    button: IntArray | None = None
    """(N, S) stylus buttons, -1 where none (published for measured entries only)."""
