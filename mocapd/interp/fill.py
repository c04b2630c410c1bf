"""The entry points the daemon calls: :func:`fill_gaps` (closed gaps) and :func:`extrapolate`
(open gaps, predict mode).

A gap of a child whose parent has a pose at the gap's start and end frames is filled in the
parent's frame (paper steps 1-3) and connected to the parent's pose (measured, or filled first)
at every frame (step 4); any other gap (roots, or a child whose parent is lost there too) is
filled on its own: position with the Cartesian cubic, orientation with direction + twist of its
own axes. All gaps are interpolated in one vectorised batch and connected down the tree; only
when a child's gap starts or ends where its parent is itself missing must the parent go first,
and then the skeleton is worked level by level.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from mocapd.interp.rotations import rotation_exp, rotation_log, times_shared
from mocapd.interp.segment import GapSamples, interpolate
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
    missing: then its parent must be filled first, and the work goes level by level."""
    work = _Work.start(positions, rotations, missing, skeleton)
    runs = work.runs(settings, closed=closed)
    parent = skeleton.parent_index[runs.j]
    p = np.maximum(parent, 0)
    waits = work.missing[runs.start, p]
    if closed:
        waits |= work.missing[runs.end, p]
    batches = [runs]
    if ((parent >= 0) & waits).any():
        batches = [runs.select(np.isin(runs.j, level)) for level in skeleton.levels]
    for batch in batches:
        if batch.j.size:
            local = work.parent_has_pose(batch, closed=closed)
            oriented = work.parent_oriented(batch, local, settings)
            samples = work.samples(batch, local, oriented, settings)
            if closed:
                vec, rot = interpolate(samples, settings)
            else:
                vec, rot = _predict(samples, batch, settings)
            work.store(batch, vec, rot, local, oriented)
    return work.result()


def _predict(s: GapSamples, runs: _Runs, settings: FillSettings) -> tuple[FloatArray, FloatArray]:
    rel = rotation_log(s.A[:, 0] @ np.swapaxes(s.A[:, 0, :1], -1, -2))
    Y = np.concatenate([rel, s.V[:, 0]], axis=-1)
    fits = candidates(settings.context_frames, settings.velocity_degree)
    v, _ = end_velocities(
        Y, s.valid[:, 0], -np.ones(len(Y)), fits, (3, 3), settings.velocity_degree == "auto"
    )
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


@dataclass(frozen=True)
class _Runs:
    """G runs of missing frames: station index ``j``, the measured frames ``start`` before and
    ``end`` after (``end`` = F for an open run), and the gap frames (G, T) padded by repeating
    the last one (``real`` marks the real ones)."""

    j: IntArray
    start: IntArray
    end: IntArray
    frames: IntArray
    real: BoolArray

    def select(self, keep: BoolArray) -> _Runs:
        return _Runs(
            self.j[keep], self.start[keep], self.end[keep], self.frames[keep], self.real[keep]
        )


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
        # copies with the missing entries blanked (the caller's arrays are never written)
        P = np.where(miss[..., None], np.nan, P)
        R = np.where(miss[..., None, None], np.nan, R)
        return cls(P, R, miss, np.zeros_like(miss), skeleton)

    def result(self) -> FillResult:
        return FillResult(self.P, self.R, self.filled)

    def runs(self, settings: FillSettings, *, closed: bool) -> _Runs:
        F = self.missing.shape[0]
        padded = np.zeros((self.missing.shape[1], F + 2), np.int8)  # np.pad costs 10x more
        padded[:, 1:-1] = self.missing.T
        edges = np.diff(padded, axis=1)
        j, first = np.nonzero(edges == 1)
        _, end = np.nonzero(edges == -1)
        start = first - 1
        keep = (start >= 0) & ((end < F) if closed else (end == F))
        if settings.max_gap_frames is not None:
            keep &= end - start - 1 <= settings.max_gap_frames
        j, start, end = j[keep], start[keep], end[keep]
        n = end - start - 1
        k = np.arange(int(n.max(initial=1)))
        frames = start[:, None] + 1 + np.minimum(k[None, :], n[:, None] - 1)
        return _Runs(j, start, end, frames, k[None, :] < n[:, None])

    def parent_has_pose(self, runs: _Runs, *, closed: bool) -> BoolArray:
        """Whether each run's parent has a pose (measured or filled) at its start frame and, for
        a closed run, its end frame, so the run can be filled locally (an open run's parent is
        predicted in the same batch or earlier)."""
        parent = self.skeleton.parent_index[runs.j]
        p = np.maximum(parent, 0)
        ok = np.isfinite(self.P[runs.start, p, 0])
        if closed:
            ok &= np.isfinite(self.P[runs.end, p, 0])
        return np.asarray((parent >= 0) & ok, dtype=bool)

    def parent_oriented(self, runs: _Runs, local: BoolArray, settings: FillSettings) -> BoolArray:
        """Which local runs use the parent's orientation (the paper's parent frame): all of them,
        or with ``anchor_frame="world"`` only those whose parent is measured across the gap."""
        if settings.anchor_frame == "parent":
            return local
        parent = np.maximum(self.skeleton.parent_index[runs.j], 0)
        lost = (self.missing[runs.frames, parent[:, None]] & runs.real).any(axis=1)
        return np.asarray(local & ~lost, dtype=bool)

    def samples(
        self, runs: _Runs, local: BoolArray, oriented: BoolArray, settings: FillSettings
    ) -> GapSamples:
        """The context of each run on both sides: measured for the station, contiguous with the
        gap and, for local runs, with a parent pose; invalid samples repeat the end sample."""
        F = self.P.shape[0]
        offsets, wanted = _context(settings.context_frames, settings.after_frames)
        idx = np.stack([runs.start, runs.end], axis=1)[:, :, None] + offsets  # (G, 2, K+1)
        ok = (idx >= 0) & (idx < F) & wanted
        idx = np.maximum(np.minimum(idx, F - 1), 0)
        S = self.P.shape[1]
        P, R = self.P.reshape(-1, 3), self.R.reshape(-1, 3, 3)
        at = idx * S + runs.j[:, None, None]
        ok &= ~self.missing.reshape(-1)[at]
        parent = np.maximum(self.skeleton.parent_index[runs.j], 0)
        at_p = idx * S + parent[:, None, None]
        ok &= ~local[:, None, None] | np.isfinite(P[at_p, 0])
        ok = np.logical_and.accumulate(ok, axis=2)
        ok[:, 1, 0] = True  # an open run's end sample is a stand-in (never used as data)
        at, at_p = np.where(ok, at, at[:, :, :1]), np.where(ok, at_p, at_p[:, :, :1])
        # np.take: the same gather as P[at], at a third of the cost on these small arrays
        Pc, Rc = np.take(P, at, axis=0), np.take(R, at, axis=0)
        if local.any():
            Pc = Pc - np.where(local[:, None, None, None], np.take(P, at_p, axis=0), 0.0)
            if oriented.any():  # world-anchored runs keep the transmitter's axes
                Rp = np.take(R, at_p, axis=0)
                if not oriented.all():
                    Rp = np.where(oriented[:, None, None, None, None], Rp, np.eye(3))
                RpT = np.swapaxes(Rp, -1, -2)
                Pc = (RpT @ Pc[..., None])[..., 0]
                Rc = RpT @ Rc
        steps = (runs.end - runs.start).astype(np.float64)
        t = (runs.frames - runs.start[:, None]) / steps[:, None]
        ends = at_p[:, :, 0]
        trusted = ~self.missing.reshape(-1)[ends]
        return GapSamples(Pc, Rc, ok, local, trusted, steps, t)

    def store(
        self, runs: _Runs, vec: FloatArray, rot: FloatArray, local: BoolArray, oriented: BoolArray
    ) -> None:
        """Write the real gap frames: runs on their own as they are, local runs connected to
        their parent's pose at each frame. Padded gap frames repeat the last real frame's values
        and are written like it; entries left NaN (a parent with nothing to connect to) are not
        written."""
        S = self.P.shape[1]
        P, R, filled = self.P.reshape(-1, 3), self.R.reshape(-1, 3, 3), self.filled.reshape(-1)
        at = runs.frames * S + runs.j[:, None]  # (G, T)
        pos, orient = vec.reshape(-1, 3), rot.reshape(-1, 3, 3)
        if local.any():
            pos, orient = self._connect(runs, at, pos, orient, local, oriented)
        good = np.flatnonzero(runs.real.reshape(-1) & np.isfinite(pos[:, 0] + orient[:, 0, 0]))
        at = np.take(at, good)
        P[at] = np.take(pos, good, axis=0)
        R[at] = np.take(orient, good, axis=0)
        filled[at] = True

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
        v``, ``A``; roots: ``v``, ``A``).

        Every entry reads its parent's pose from one table: this batch's own entries first (a
        parent filled in the same batch), then the parents' poses from the data (measured or
        filled by an earlier batch), then the origin and the identity (for roots, and the
        rotation of world-anchored entries). An entry whose parent is in this batch reads it
        before that parent is connected, so the table is refreshed and read again, once per
        link of the longest such chain (bounded by the depths the linked stations span): a
        handful of whole-array passes, not per tree level or station by station."""
        G, T = at.shape
        N = G * T
        S = self.P.shape[1]
        parent = np.maximum(self.skeleton.parent_index[runs.j], 0)
        at_p = (runs.frames * S + parent[:, None]).reshape(-1)
        slot = np.full(self.missing.size, -1)
        slot[at.reshape(-1)] = np.arange(N)
        entry = np.arange(N)
        loc = np.repeat(local, T)
        link = np.where(loc, np.take(slot, at_p), -1)  # the parent's entry in this batch
        linked = link >= 0
        # row of each entry's parent position in the table: own entries, parents' data, origin
        src = np.where(linked, link, np.where(loc, N + entry, 2 * N))
        table_p = np.empty((2 * N + 1, 3))
        table_p[N : 2 * N] = np.take(self.P.reshape(-1, 3), at_p, axis=0)
        table_p[2 * N] = 0.0
        passes = 1
        if linked.any():
            depth = self.skeleton.depth[np.repeat(runs.j, T)[linked]]
            passes += int(depth.max() - depth.min()) + 1
        if not oriented.any():  # world-anchored or roots only: positions add up
            for _ in range(passes):
                table_p[:N] = np.take(table_p, src, axis=0) + vec
            return table_p[:N], rot
        turn = np.repeat(oriented, T)
        src_r = np.where(turn, src, 2 * N)
        table_r = np.empty((2 * N + 1, 3, 3))
        table_r[N : 2 * N] = np.take(self.R.reshape(-1, 3, 3), at_p, axis=0)
        table_r[2 * N] = np.eye(3)
        for _ in range(passes):
            Rp = np.take(table_r, src_r, axis=0)
            table_p[:N] = np.take(table_p, src, axis=0) + (Rp @ vec[..., None])[..., 0]
            table_r[:N] = Rp @ rot
        return table_p[:N], table_r[:N]
