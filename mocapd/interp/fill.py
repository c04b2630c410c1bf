"""The entry points the daemon calls: :func:`fill_gaps` (closed gaps) and :func:`extrapolate`
(open gaps, predict mode).

A gap of a child whose parent has a pose at the gap's start and end frames is filled in the
parent's frame (paper steps 1-3) and connected to the parent's pose (measured, or filled first)
at every frame (step 4); any other gap (roots, or a child whose parent is lost there too) is
filled on its own: position with the Cartesian cubic, orientation with direction + twist of its
own axes. All gaps are interpolated in one vectorised batch and connected down the tree; only
a child's gap that starts or ends where its parent is itself missing must wait for the parent's
fill, and then the gaps go in waves (:func:`_waves`): as few batches as those waits need.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from mocapd.interp.rotations import (
    IDENTITY,
    anywhere,
    count_nonzero,
    dot,
    per_vector,
    rotation_exp,
    rotation_log,
    times_shared,
    unit,
)
from mocapd.interp.segment import GapSamples, Interpolated, interpolate
from mocapd.interp.settings import FillSettings
from mocapd.interp.skeleton import Skeleton
from mocapd.interp.velocity import candidates, end_velocities

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class FillResult:
    positions: FloatArray
    """(F, S, 3): measured entries as given, filled entries, NaN where nothing could be filled."""
    rotations: FloatArray
    """(F, S, 3, 3), likewise."""
    filled: BoolArray
    """(F, S): the entries this call filled."""


def fill_gaps(
    positions: FloatArray,
    rotations: FloatArray,
    missing: BoolArray,
    skeleton: Skeleton,
    settings: FillSettings | None = None,
) -> FillResult:
    """Fill every run of missing frames that has a measured frame before and after it.

    ``positions`` (F, S, 3), ``rotations`` (F, S, 3, 3), ``missing`` (F, S); frames consecutive at
    the nominal rate. Values of missing entries are ignored; measured entries never change.
    Runs longer than ``settings.max_gap_frames`` are left NaN.
    """
    return _fill(positions, rotations, missing, skeleton, settings or FillSettings(), closed=True)


def extrapolate(
    positions: FloatArray,
    rotations: FloatArray,
    missing: BoolArray,
    skeleton: Skeleton,
    settings: FillSettings | None = None,
) -> FillResult:
    """Predict the entries of open runs (missing up to the window's last frame, with a measured
    frame before) from the frames before them: constant velocity of a root's position, constant
    angular velocity of each pose (a child's relative to its parent, in the frame
    ``settings.anchor_frame`` picks, so its segment length stays exact). Closed runs are left to
    :func:`fill_gaps` (NaN here)."""
    return _fill(positions, rotations, missing, skeleton, settings or FillSettings(), closed=False)


def _fill(
    positions: FloatArray,
    rotations: FloatArray,
    missing: BoolArray,
    skeleton: Skeleton,
    settings: FillSettings,
    *,
    closed: bool,
) -> FillResult:
    """All runs in one batch, unless a child's run starts (or, closed, ends) where its parent is
    missing: then that parent's run must be filled first (:func:`_waves`)."""
    work = _Work.start(positions, rotations, missing, skeleton)
    runs = work.runs(settings, closed=closed)
    waits = work.missing[runs.start, runs.parent]
    if closed:
        waits |= work.missing[runs.end, runs.parent]
    batches = [runs]
    if anywhere(runs.child & waits):
        batches = _waves(runs, closed=closed)
    for batch in batches:
        if batch.j.size:
            local = work.parent_has_pose(batch, closed=closed)
            oriented, followed = work.parent_oriented(batch, local, settings, closed=closed)
            samples = work.samples(batch, local, oriented, settings)
            aim: _Aim | None = None
            rot: FloatArray | None
            if closed:
                got = interpolate(samples, settings)
                vec = got.vec
                aim = _Aim.of(batch, local, oriented, followed, got, settings)
                # aimed entries get their rotations once their direction is known
                rot = None
                if aim is None:
                    rot = work.respin(batch, got, oriented)
            else:
                vec, rot = _predict(samples, batch, settings)
            work.store(batch, vec, rot, local, oriented, followed, aim)
    return work.result()


def _waves(runs: _Runs, *, closed: bool) -> list[_Runs]:
    """``runs`` in batches that respect what a run reads of its parent's fill: a run whose
    start frame (or, closed, end frame) lies in a run of its parent reads that run's fill as
    its end sample, so it comes in a later batch; a run that only shares frames with a run of
    its parent is connected to that run's fill at those frames, which :meth:`_Work.store` does
    within one batch (parents first), so it comes in the same batch or later. Each run goes in
    the earliest batch these allow: a 16-deep chain with a frame dropped and one record cut
    short before it takes two batches, where one per tree depth took sixteen (each batch costs
    the interpolator's fixed cost again). Nothing else a run reads depends on other runs'
    fills (its context beyond the end samples is measured data only, :meth:`_Work.samples`),
    so the fills are those of working the tree depth by depth."""
    # (Python lists: a few dozen runs, where numpy's cost per call would be most of the work)
    j, start, end = runs.j.tolist(), runs.start.tolist(), runs.end.tolist()
    parent, child = runs.parent.tolist(), runs.child.tolist()
    wave: list[int] = []
    of_station: dict[int, list[int]] = {}
    for g in range(len(j)):  # parents' runs come first (ordered by depth)
        w = 0
        if child[g]:
            s, e = start[g], end[g]
            for h in of_station.get(parent[g], ()):
                if start[h] < e and end[h] > s:  # its missing frames meet s..e
                    read = start[h] < s < end[h] or (closed and start[h] < e < end[h])
                    w = max(w, wave[h] + read)
        wave.append(w)
        of_station.setdefault(j[g], []).append(g)
    waves = np.array(wave)
    return [runs.select(waves == w) for w in range(max(wave) + 1)]


def _predict(s: GapSamples, runs: _Runs, settings: FillSettings) -> tuple[FloatArray, FloatArray]:
    rel = rotation_log(s.A[:, 0] @ s.A[:, 0, :1].swapaxes(-1, -2))
    Y = np.concatenate([rel, s.V[:, 0]], axis=-1)
    fits = candidates(settings.context_frames, settings.velocity_degree)
    v = end_velocities(
        Y, s.valid[:, 0], -np.ones(len(Y)), fits, (3, 3), settings.velocity_degree == "auto"
    ).v
    k = (runs.frames - runs.start[:, None]).astype(np.float64)[..., None]
    turn = rotation_exp(k * v[:, None, :3])
    rot = times_shared(turn, s.A[:, 0, 0])
    turned = np.einsum("gtij,gj->gti", turn, s.V[:, 0, 0])
    moved = s.V[:, :1, 0] + k * v[:, None, 3:]
    return np.where(s.local[:, None, None], turned, moved), rot


@lru_cache(maxsize=16)
def _context(before: int, after: int) -> tuple[IntArray, BoolArray]:
    """Frame offsets (2, K+1) of the context samples from a gap's start and end frames (side 0
    counts back, side 1 forward), and which of them the settings ask for."""
    i = np.arange(max(before, after) + 1)
    offsets, wanted = np.stack([-i, i]), i <= np.array([[before], [after]])
    offsets.setflags(write=False)
    wanted.setflags(write=False)
    return offsets, wanted


class _Runs(NamedTuple):
    """G runs of missing frames, ordered by the depth of their station (roots first): station
    index ``j``, the measured frames ``start`` before and ``end`` after (``end`` = F for an open
    run), the gap frames (G, T) padded by repeating the last one (``real`` marks the real
    ones), and the station's ``parent`` index (0 for roots; ``child`` marks the stations that
    have one). ``at`` and ``at_parent`` (G, T) index the gap frames' entries of the station and
    of its parent in the flattened (F * S) data (made once: four steps read them)."""

    j: IntArray
    start: IntArray
    end: IntArray
    frames: IntArray
    real: BoolArray
    parent: IntArray
    child: BoolArray
    at: IntArray
    at_parent: IntArray

    def select(self, keep: BoolArray) -> _Runs:
        return _Runs(
            self.j[keep],
            self.start[keep],
            self.end[keep],
            self.frames[keep],
            self.real[keep],
            self.parent[keep],
            self.child[keep],
            self.at[keep],
            self.at_parent[keep],
        )


class _Aim(NamedTuple):
    """Where world-anchored children of long gaps turn their segment: towards their own position
    curve ``free`` (N, 3) (the station's world position on the Cartesian cubic, as a root's would
    be filled), by the weight ``w`` (N, 1) (0 = the interpolated direction ``along``, 1 = fully
    towards the curve; 0 for entries not aimed, ``aimed`` = w > 0). See
    ``FillSettings.aim_frames``. ``offset`` records the direction of each entry that ``turns``
    (N, 1) (aimed and not followed) in ``direction``; the rotations are then made along it
    (``got.rotations``), so the sensor stays on its segment as it was (followed entries keep
    their interpolated direction in the parent's frame: ``FillSettings.aim_frames``;
    ``turns`` is None when none turns). ``run_w`` holds the weights per run (T entries each) as
    Python floats: the slices ``offset`` is asked for are whole runs, and testing a dozen floats
    costs less than a numpy test per slice."""

    got: Interpolated
    free: FloatArray
    w: FloatArray
    aimed: BoolArray
    turns: BoolArray | None
    along: FloatArray
    length: FloatArray
    direction: FloatArray
    run_w: list[float]

    @classmethod
    def of(
        cls,
        runs: _Runs,
        local: BoolArray,
        oriented: BoolArray,
        followed: BoolArray,
        got: Interpolated,
        settings: FillSettings,
    ) -> _Aim | None:
        anchored = local & (~oriented | followed)  # world-anchored (followed ones included)
        w = settings.aim_weight(runs.end - runs.start - 1) * anchored  # (exact: w >= 0)
        if got.aimed is not None:  # short gaps whose left-out samples chose the aim
            w[got.aimed] = 1.0
        aimed = w > 0
        if not anywhere(aimed):
            return None
        T = runs.frames.shape[1]
        flat = got.vec.reshape(-1, 3)
        # (copied along the vectors: ``offset`` scales by it once per tree depth)
        length = per_vector(np.sqrt(dot(flat, flat)))
        along = got.direction.reshape(-1, 3)
        turning = aimed & ~followed
        turns = turning.repeat(T)[:, None] if anywhere(turning) else None
        run_w = w.tolist()
        w = w.repeat(T)[:, None]
        return cls(
            got,
            got.free.reshape(-1, 3),
            w,
            aimed.repeat(T)[:, None],
            turns,
            along,
            length,
            along if turns is None else along.copy(),  # (only turning entries write to it)
            run_w,
        )

    def offset(self, lo: int, hi: int, v: FloatArray, Pp: FloatArray) -> FloatArray:
        """The offsets (hi - lo, 3) of the entries lo:hi (whole runs) from their parents'
        positions ``Pp``: ``v`` for the entries not aimed, the others turned towards their
        curve."""
        T = len(self.w) // len(self.run_w)  # entries per run
        run_w = self.run_w[lo // T : hi // T]
        n_aimed = len(run_w) - run_w.count(0.0)  # (the weights are >= 0)
        if not n_aimed:
            return v
        along = self.along[lo:hi]
        toward = unit(self.free[lo:hi] - Pp)
        if min(run_w) < 1:
            w = self.w[lo:hi]
            mixed = unit((1 - w) * along + w * toward)  # zero only if toward = -along
            toward = np.where(dot(mixed, mixed)[:, None] > 0.5, mixed, along)
        if self.turns is not None:
            self.direction[lo:hi] = np.where(self.turns[lo:hi], toward, along)
        if n_aimed == len(run_w):  # a whole depth of children aimed (long gaps): nothing to pick
            return np.asarray(toward * self.length[lo:hi], dtype=np.float64)
        aimed = self.aimed[lo:hi]
        return np.asarray(np.where(aimed, toward * self.length[lo:hi], v), dtype=np.float64)


def _records(a: FloatArray) -> NDArray[np.void]:
    """The rows of a C-contiguous ``a`` (N, ...) as a view of N records: a scatter into rows,
    ``a[at] = b``, costs half as much on records (numpy's fancy assignment walks each row of a
    float array as a subarray of its own)."""
    return a.reshape(len(a), -1).view(_record_type(a.strides[0]))[:, 0]


@lru_cache(maxsize=4)
def _record_type(nbytes: int) -> np.dtype[np.void]:
    """The record of ``nbytes`` bytes (made once: np.dtype costs as much as the view)."""
    return np.dtype((np.void, nbytes))


@dataclass
class _Work:
    P: FloatArray
    R: FloatArray
    missing: BoolArray
    filled: BoolArray
    skeleton: Skeleton

    @classmethod
    def start(
        cls, positions: FloatArray, rotations: FloatArray, missing: BoolArray, skeleton: Skeleton
    ) -> _Work:
        P = np.asarray(positions, dtype=np.float64)
        R = np.asarray(rotations, dtype=np.float64)
        miss = np.asarray(missing, dtype=bool)
        if miss.ndim != 2 or P.shape != (*miss.shape, 3) or R.shape != (*miss.shape, 3, 3):
            raise ValueError(
                f"shapes: positions {P.shape}, rotations {R.shape}, missing {miss.shape} "
                "do not agree (want (F, S, 3), (F, S, 3, 3), (F, S))"
            )
        if len(skeleton.stations) != miss.shape[1]:
            raise ValueError(
                f"skeleton has {len(skeleton.stations)} stations, data has {miss.shape[1]}"
            )
        # copies (the caller's arrays are never written), the positions with the missing
        # entries blanked: a finite position is what tells a pose exists. Rotations are read
        # only where it does (or where the result is discarded), so they are blanked at the
        # end, only where nothing was filled (np.where on all of them costs ~2 % of a fill).
        # R * 1.0 is an exact copy, at a quarter of the cost of ndarray.copy on this many entries
        # (C order: the fill writes them through flat views)
        P = np.ascontiguousarray(np.where(miss[..., None], np.nan, P))
        R = np.ascontiguousarray(R * 1.0)
        return cls(P, R, miss, np.zeros(miss.shape, bool), skeleton)

    def result(self) -> FillResult:
        left = self.missing & ~self.filled
        if anywhere(left):
            self.R[left] = np.nan
        return FillResult(self.P, self.R, self.filled)

    def runs(self, settings: FillSettings, *, closed: bool) -> _Runs:
        F, S = self.missing.shape
        padded = np.zeros((S, F + 2), np.int8)  # np.pad costs 10x more
        padded[:, 1:-1] = self.missing.T
        edges = padded[:, 1:] - padded[:, :-1]  # np.diff, without its Python-level wrapper
        # each station's edges alternate: a run's first missing frame (+1), its end frame (-1)
        rows, at = edges.nonzero()
        j, first, end = rows[::2], at[::2], at[1::2]
        start = first - 1
        keep = (start >= 0) & ((end < F) if closed else (end == F))
        if settings.max_gap_frames is not None:
            keep &= end - start - 1 <= settings.max_gap_frames
        # parents' runs first (by the depth of the station): the order the connection needs
        keep = keep.nonzero()[0]
        keep = keep[self.skeleton.depth[j[keep]].argsort(kind="stable")]
        j, start, end = j[keep], start[keep], end[keep]
        n = end - start - 1
        k = np.arange(int(np.maximum.reduce(n, initial=1)))  # (n.max without its wrapper)
        frames = start[:, None] + 1 + np.minimum(k[None, :], n[:, None] - 1)
        parent = self.skeleton.parent_index[j]
        real = k[None, :] < n[:, None]
        clamped = np.maximum(parent, 0)
        rows = frames * S
        at, at_parent = rows + j[:, None], rows + clamped[:, None]
        return _Runs(j, start, end, frames, real, clamped, parent >= 0, at, at_parent)

    def parent_has_pose(self, runs: _Runs, *, closed: bool) -> BoolArray:
        """Whether each run's parent has a pose (measured or filled) at its start frame and, for
        a closed run, its end frame, so the run can be filled locally (an open run's parent is
        predicted in the same batch or earlier)."""
        ok = np.isfinite(self.P[runs.start, runs.parent, 0])
        if closed:
            ok &= np.isfinite(self.P[runs.end, runs.parent, 0])
        return np.asarray(runs.child & ok, dtype=bool)

    def parent_oriented(
        self, runs: _Runs, local: BoolArray, settings: FillSettings, *, closed: bool
    ) -> tuple[BoolArray, BoolArray]:
        """Which local runs use the parent's orientation (the paper's parent frame): all of them,
        or with ``anchor_frame="world"`` those whose parent is measured across the gap, and
        (closed runs) the world-anchored ones that follow their parent's rotation
        (``FillSettings.aim_frames``); and which of them do so only by following."""
        if settings.anchor_frame == "parent":
            return local, np.zeros(local.shape, bool)  # (np.zeros_like is a Python wrapper)
        # (logical_or.reduce is ndarray.any without its Python wrapper)
        lost = np.logical_or.reduce(self.missing.take(runs.at_parent) & runs.real, axis=1)
        if closed:
            followed = local & lost & settings.follows(runs.end - runs.start - 1)
        else:
            followed = np.zeros(local.shape, bool)
        return np.asarray(local & ~lost | followed, dtype=bool), followed

    def samples(
        self, runs: _Runs, local: BoolArray, oriented: BoolArray, settings: FillSettings
    ) -> GapSamples:
        """The context of each run on both sides: measured for the station, contiguous with the
        gap and, for local runs, with a parent pose; invalid samples repeat the end sample."""
        F = self.P.shape[0]
        offsets, wanted = _context(settings.context_frames, settings.after_frames)
        edge = np.empty((len(runs.j), 2, 1), np.intp)  # start and end frame of each run
        edge[:, 0, 0], edge[:, 1, 0] = runs.start, runs.end
        idx = edge + offsets  # (G, 2, K+1)
        ok = (idx >= 0) & (idx < F) & wanted
        idx = np.maximum(np.minimum(idx, F - 1), 0)
        S = self.P.shape[1]
        P, R = self.P.reshape(-1, 3), self.R.reshape(-1, 3, 3)
        station, parent = runs.j[:, None, None], runs.parent[:, None, None]
        rows = idx * S
        ok &= ~self.missing.take(rows + station)
        at_p = rows + parent
        # A local run's context needs its parent's pose, and only a measured one beyond the
        # end sample: a pose filled in this call would tie the fill to the parent's gap and so
        # to frames after this gap's look-ahead (which the daemon does not wait for).
        # (whole-array gathers: on the slice at_p[:, :, 1:] they cost twice as much)
        unmeasured = self.missing.take(at_p)
        trusted = ~unmeasured[:, :, 0]  # the parent measured at the end samples
        unmeasured[:, :, 0] = False
        parent_ok = np.isfinite(P[:, 0].take(at_p)) & ~unmeasured
        ok &= ~local[:, None, None] | parent_ok
        ok = np.logical_and.accumulate(ok, axis=2)
        ok[:, 1, 0] = True  # an open run's end sample is a stand-in (never used as data)
        rows = np.where(ok, rows, rows[:, :, :1])
        at, at_p = rows + station, rows + parent
        # take: the same gather as P[at], at a third of the cost on these small arrays
        Pc, Rc = P.take(at, axis=0), R.take(at, axis=0)
        W, world = Pc, Rc
        if anywhere(local):
            # (rows of a fresh array set by the mask: np.where broadcasting a (G, 1, 1, 1)
            # mask costs several times as much)
            origin = P.take(at_p, axis=0)
            if count_nonzero(local) < local.size:  # (ndarray.all's wrapper costs more)
                origin[~local] = 0.0
            Pc = Pc - origin
            if anywhere(oriented):  # world-anchored runs keep the transmitter's axes
                Rp = R.take(at_p, axis=0)
                if count_nonzero(oriented) < oriented.size:  # (ndarray.all's wrapper costs more)
                    Rp[~oriented] = IDENTITY
                RpT = Rp.swapaxes(-1, -2)
                Pc = (RpT @ Pc[..., None])[..., 0]
                Rc = RpT @ Rc
        steps = (runs.end - runs.start).astype(np.float64)
        t = (runs.frames - runs.start[:, None]) / steps[:, None]
        quadratic = settings.quadratic(self.skeleton.station_ids.take(runs.j))
        anchored = np.asarray(local & ~oriented, dtype=bool)
        return GapSamples(Pc, W, Rc, ok, local, trusted, steps, t, quadratic, world, anchored)

    def store(
        self,
        runs: _Runs,
        vec: FloatArray,
        rot: FloatArray | None,
        local: BoolArray,
        oriented: BoolArray,
        followed: BoolArray,
        aim: _Aim | None,
    ) -> None:
        """Write the real gap frames: runs on their own as they are, local runs connected to
        their parent's pose at each frame. ``rot`` is None only with ``aim`` (the rotations
        are made along the aimed directions). Padded gap frames repeat the last real frame's values
        and are written like it; entries left NaN (a parent with nothing to connect to) are not
        written."""
        P, R, filled = self.P.reshape(-1, 3), self.R.reshape(-1, 3, 3), self.filled.reshape(-1)
        at = runs.at
        pos = vec.reshape(-1, 3)
        if aim is not None:
            pos, orient = self._connect_aimed(runs, at, pos, local, oriented, followed, aim)
        else:
            assert rot is not None
            orient = rot.reshape(-1, 3, 3)
            if anywhere(local):
                pos, orient = self._connect(runs, at, pos, orient, local, oriented)
        good = (runs.real.reshape(-1) & np.isfinite(pos[:, 0] + orient[:, 0, 0])).nonzero()[0]
        at = at.reshape(-1)
        if good.size < at.size:  # (skips three gathers when every entry is written)
            at, pos, orient = at.take(good), pos.take(good, axis=0), orient.take(good, axis=0)
        _records(P)[at] = _records(np.ascontiguousarray(pos))
        _records(R)[at] = _records(np.ascontiguousarray(orient))
        filled[at] = True

    def _links(
        self, runs: _Runs, at: IntArray, local: BoolArray
    ) -> tuple[list[int], IntArray, FloatArray]:
        """How the N = G x T entries read their parents' positions: each entry's row ``src``
        in a table (``table``, (2N + 1, 3)) of this batch's own entries, then the parents'
        positions in the data (measured or filled by an earlier batch), then the origin (for
        roots); ``cuts`` bound the slices of entries that one pass each connects.

        The runs come ordered by the depth of their station, so an entry whose parent is in
        this batch comes after it, in an earlier slice when each slice holds one depth: a
        handful of array operations per tree depth connects them all (one slice when no entry
        reads another)."""
        G, T = at.shape
        N = G * T
        at_p = runs.at_parent.reshape(-1)
        slot = np.empty(self.missing.size, np.intp)
        slot.fill(-1)
        slot[at.reshape(-1)] = np.arange(N)
        loc = local.repeat(T)
        link = np.where(loc, slot.take(at_p), -1)  # the parent's entry in this batch
        src = np.where(link >= 0, link, np.where(loc, N + np.arange(N), 2 * N))
        cuts = [0, N]
        if anywhere(link >= 0):
            depth = self.skeleton.depth[runs.j]
            cuts = [0, *((((depth[1:] - depth[:-1]) != 0).nonzero()[0] + 1) * T).tolist(), N]
        table = np.empty((2 * N + 1, 3))
        table[N : 2 * N] = self.P.reshape(-1, 3).take(at_p, axis=0)
        table[2 * N] = 0.0
        return cuts, src, table

    def _parent_rotations(self, runs: _Runs) -> FloatArray:
        """(N, 3, 3) the parents' rotations in the data at each entry's frame."""
        at_p = runs.at_parent.reshape(-1)
        return np.asarray(self.R.reshape(-1, 3, 3).take(at_p, axis=0), dtype=np.float64)

    def _rotation_table(
        self, runs: _Runs, src: IntArray, oriented: BoolArray
    ) -> tuple[IntArray, FloatArray]:
        """Where each of the N entries reads its parent's rotation (``src_r``) in a table
        (2N + 1, 3, 3) laid out as :meth:`_links`' positions: this batch's entries (to be
        written depth by depth), the parents' rotations in the data, then the identity (for
        roots and the entries that keep the transmitter's axes)."""
        N = src.size
        src_r = np.where(oriented.repeat(runs.at.shape[1]), src, 2 * N)
        table_r = np.empty((2 * N + 1, 3, 3))
        table_r[N : 2 * N] = self._parent_rotations(runs)
        table_r[2 * N] = IDENTITY  # (np.eye costs four times the copy)
        return src_r, table_r

    def respin(
        self,
        runs: _Runs,
        got: Interpolated,
        oriented: BoolArray,
        direction: FloatArray | None = None,
    ) -> FloatArray:
        """The rotations (G, T, 3, 3) of the gaps: constructed along ``direction``
        (``got.rotations``), but for the gaps on the spline (``got.spun``, world axes) in the
        axes each gap is connected in: the parent's for ``oriented`` gaps (read from the data:
        only where the parent is measured across the gap, the others keep their construction),
        else the world's. When every gap is on the spline (a loose sensor's short gap, the
        daemon's usual fill) none is constructed."""
        if got.spun is None:
            return got.rotations(direction)
        g, world = got.spun
        turned = oriented[g]
        if anywhere(turned):
            at_p = runs.at_parent[g]
            lost = np.logical_or.reduce(self.missing.take(at_p) & runs.real[g], axis=1)
            keep = ~(turned & lost)
            if count_nonzero(keep) < keep.size:  # (usually every gap keeps its spline)
                g, world, turned, at_p = g[keep], world[keep], turned[keep], at_p[keep]
            Rp = self.R.reshape(-1, 3, 3).take(at_p[turned], axis=0)
            world[turned] = Rp.swapaxes(-1, -2) @ world[turned]
        G, T = runs.frames.shape
        # (g holds each gap once: all G of them overwrite every entry of a fresh array)
        rot = got.rotations(direction) if len(g) < G else np.empty((G, T, 3, 3))
        rot[g] = world
        return rot

    def _connect(
        self,
        runs: _Runs,
        at: IntArray,
        vec: FloatArray,
        rot: FloatArray,
        local: BoolArray,
        oriented: BoolArray,
    ) -> tuple[FloatArray, FloatArray]:
        """Poses (N, 3), (N, 3, 3) of the N = G x T entries from their local ones (``vec``,
        ``rot``): ``p = p_parent + R_parent v``, ``R = R_parent A`` (world-anchored: ``p_parent +
        v``, ``A``; roots: ``v``, ``A``), parents' poses read from one table (see
        :meth:`_links`; the rotation table ends with the identity, for roots and the rotation
        of world-anchored entries)."""
        N = at.size
        cuts, src, table_p = self._links(runs, at, local)
        turned = anywhere(oriented)
        if turned:
            src_r, table_r = self._rotation_table(runs, src, oriented)
        for lo, hi in itertools.pairwise(cuts):
            Pp = table_p.take(src[lo:hi], axis=0)
            v = vec[lo:hi]
            if turned:
                Rp = table_r.take(src_r[lo:hi], axis=0)
                v = (Rp @ v[..., None])[..., 0]
                np.matmul(Rp, rot[lo:hi], out=table_r[lo:hi])  # (out=: no temporary to copy)
            np.add(Pp, v, out=table_p[lo:hi])
        return table_p[:N], table_r[:N] if turned else rot

    def _connect_aimed(
        self,
        runs: _Runs,
        at: IntArray,
        vec: FloatArray,
        local: BoolArray,
        oriented: BoolArray,
        followed: BoolArray,
        aim: _Aim,
    ) -> tuple[FloatArray, FloatArray]:
        """As :meth:`_connect`, with aimed entries. Those are world-anchored, so
        ``anchor_frame`` is "world", where an oriented entry's parent is measured across its
        gap unless the entry is followed, and then the entry is fully aimed: no entry's
        position depends on a rotation from this batch. So the positions are connected first
        (aimed entries turned towards their curves from their parents' connected positions),
        then the rotations are made along the final directions and connected to the parents'
        (followed entries' parents may be filled in this batch, so depth by depth)."""
        G, T = at.shape
        cuts, src, table_p = self._links(runs, at, local)
        measured = oriented & ~followed  # the parent's rotation across the gap is in the data
        if anywhere(measured):
            Rp = self._parent_rotations(runs)
            vec = np.where(measured.repeat(T)[:, None], (Rp @ vec[..., None])[..., 0], vec)
        for lo, hi in itertools.pairwise(cuts):
            Pp = table_p.take(src[lo:hi], axis=0)
            np.add(Pp, aim.offset(lo, hi, vec[lo:hi], Pp), out=table_p[lo:hi])
        rot = self.respin(runs, aim.got, oriented, aim.direction.reshape(G, T, 3))
        rot = rot.reshape(G * T, 3, 3)
        if anywhere(oriented):
            src_r, table_r = self._rotation_table(runs, src, oriented)
            for lo, hi in itertools.pairwise(cuts):
                np.matmul(table_r.take(src_r[lo:hi], axis=0), rot[lo:hi], out=table_r[lo:hi])
            rot = table_r[: G * T]
        return table_p[: G * T], rot
