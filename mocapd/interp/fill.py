"""The entry points the daemon calls: :func:`fill_gaps` (closed gaps) and :func:`extrapolate`
(open gaps, predict mode).

Work goes down the skeleton one depth level at a time (paper step 4: parents first), and within
a level every gap of every station is filled in one vectorised pass. A child whose parent pose
(measured or already filled) exists at every frame from the gap's start to its end frame is
filled in the parent's frame (paper steps 1-3) and connected to that parent pose frame by frame;
any other gap (roots, or a child whose parent is itself lost there) is filled on its own: the
position with the Cartesian cubic, the orientation with direction + twist of its own axes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mocapd.interp.rotations import rotation_exp, unit
from mocapd.interp.segment import (
    Side,
    _angular_velocity,
    cubic_curve,
    end_velocities,
    interpolate_direction,
    interpolate_twist,
)
from mocapd.interp.settings import FillSettings
from mocapd.interp.skeleton import Skeleton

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


@dataclass(frozen=True)
class _Runs:
    """A batch of G runs of missing frames: station ``j``, the measured frames ``start`` before
    and ``end`` after (``end`` = F for an open run), and the gap frames (G, T) padded by
    repeating the last one (``real`` marks the real ones)."""

    j: IntArray
    start: IntArray
    end: IntArray
    frames: IntArray
    real: BoolArray

    @property
    def steps(self) -> FloatArray:
        """n + 1: frame steps from the start frame to the end frame."""
        return (self.end - self.start).astype(np.float64)

    @property
    def t(self) -> FloatArray:
        """Bézier parameter of each gap frame: equal steps of 1 / (n + 1)."""
        return (self.frames - self.start[:, None]) / self.steps[:, None]

    def select(self, keep: BoolArray) -> _Runs:
        return _Runs(
            self.j[keep], self.start[keep], self.end[keep], self.frames[keep], self.real[keep]
        )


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
    """
    settings = settings or FillSettings()
    work = _Work.start(positions, rotations, missing, skeleton)
    for level in skeleton.levels:
        runs = work.runs(level, settings, closed=True)
        local = work.parent_available(runs)
        work.fill_local(runs.select(local), settings)
        work.fill_alone(runs.select(~local), settings)
    return work.result()


def extrapolate(
    positions: FloatArray,
    rotations: FloatArray,
    missing: BoolArray,
    skeleton: Skeleton,
    settings: FillSettings | None = None,
) -> FillResult:
    """Predict the entries of open runs (missing up to the window's last frame) from the frames
    before them: constant velocity of the root position, constant angular velocity of each local
    pose, so segment lengths stay exact. Closed runs are left to :func:`fill_gaps` (NaN here)."""
    settings = settings or FillSettings()
    work = _Work.start(positions, rotations, missing, skeleton)
    for level in skeleton.levels:
        runs = work.runs(level, settings, closed=False)
        local = work.parent_available(runs)
        work.predict(runs.select(local), settings, local=True)
        work.predict(runs.select(~local), settings, local=False)
    return work.result()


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
        P = np.array(positions, dtype=np.float64)
        R = np.array(rotations, dtype=np.float64)
        miss = np.asarray(missing, dtype=bool)
        F, S = miss.shape
        if P.shape != (F, S, 3) or R.shape != (F, S, 3, 3):
            raise ValueError(
                f"shapes: positions {P.shape}, rotations {R.shape}, missing {miss.shape} "
                "do not agree (want (F, S, 3), (F, S, 3, 3), (F, S))"
            )
        if len(skeleton.stations) != S:
            raise ValueError(f"skeleton has {len(skeleton.stations)} stations, data has {S}")
        P[miss] = np.nan
        R[miss] = np.nan
        return cls(P, R, miss, np.zeros_like(miss), skeleton)

    def result(self) -> FillResult:
        return FillResult(self.P, self.R, self.filled)

    def runs(self, level: IntArray, settings: FillSettings, *, closed: bool) -> _Runs:
        F = self.missing.shape[0]
        m = self.missing[:, level].T.astype(np.int8)
        edges = np.diff(np.pad(m, ((0, 0), (1, 1))), axis=1)
        col, first = np.nonzero(edges == 1)
        _, after = np.nonzero(edges == -1)
        start, end = first - 1, after
        keep = (start >= 0) & ((end < F) if closed else (end == F))
        if settings.max_gap_frames is not None:
            keep &= end - start - 1 <= settings.max_gap_frames
        col, start, end = col[keep], start[keep], end[keep]
        n = end - start - 1
        k = np.arange(int(n.max(initial=1)))
        frames = start[:, None] + 1 + np.minimum(k[None, :], n[:, None] - 1)
        return _Runs(level[col], start, end, frames, k[None, :] < n[:, None])

    def parent_available(self, runs: _Runs) -> BoolArray:
        """Whether each run's parent has a pose at every frame from start to end (inclusive;
        end clipped to the window for open runs)."""
        parent = self.skeleton.parent_index[runs.j]
        has = parent >= 0
        F = self.P.shape[0]
        bad = np.concatenate(
            [
                np.zeros((1, self.P.shape[1]), np.intp),
                np.cumsum(~np.isfinite(self.P[..., 0]), axis=0),
            ]
        )
        p = np.where(has, parent, 0)
        stop = np.minimum(runs.end, F - 1)
        return np.asarray(has & (bad[stop + 1, p] - bad[runs.start, p] == 0), dtype=bool)

    def _side(
        self, runs: _Runs, settings: FillSettings, direction: int, local: bool
    ) -> tuple[IntArray, BoolArray]:
        """Frames (G, K+1) of one side's context and which are usable: measured for the station,
        contiguous with the gap, and (local) with a parent pose."""
        F = self.P.shape[0]
        K = settings.context_frames if direction < 0 else settings.after_frames
        origin = runs.start if direction < 0 else runs.end
        idx = origin[:, None] + direction * np.arange(K + 1)[None, :]
        inside = (idx >= 0) & (idx < F)
        idx = np.clip(idx, 0, F - 1)
        ok = inside & ~self.missing[idx, runs.j[:, None]]
        if local:
            parent = self.skeleton.parent_index[runs.j]
            ok &= np.isfinite(self.P[idx, parent[:, None], 0])
        ok = np.logical_and.accumulate(ok, axis=1)
        return np.where(ok, idx, idx[:, :1]), ok

    def _local_pose(self, idx: IntArray, j: IntArray) -> tuple[FloatArray, FloatArray]:
        """Segment vector and rotation of station j in its parent's frame at frames idx."""
        parent = self.skeleton.parent_index[j]
        jj = np.broadcast_to(j[:, None], idx.shape)
        pp = np.broadcast_to(parent[:, None], idx.shape)
        Rp_T = np.swapaxes(self.R[idx, pp], -1, -2)
        V = np.einsum("gkij,gkj->gki", Rp_T, self.P[idx, jj] - self.P[idx, pp])
        return V, Rp_T @ self.R[idx, jj]

    def _world_pose(self, idx: IntArray, j: IntArray) -> tuple[FloatArray, FloatArray]:
        jj = np.broadcast_to(j[:, None], idx.shape)
        return self.P[idx, jj], self.R[idx, jj]

    def _store(self, runs: _Runs, pos: FloatArray, rot: FloatArray, local: bool) -> None:
        """Write the real gap frames; local poses are connected to the parent's pose there."""
        f = runs.frames[runs.real]
        j = np.broadcast_to(runs.j[:, None], runs.frames.shape)[runs.real]
        pos, rot = pos[runs.real], rot[runs.real]
        if local:
            parent = self.skeleton.parent_index[j]
            Rp = self.R[f, parent]
            pos = self.P[f, parent] + np.einsum("nij,nj->ni", Rp, pos)
            rot = Rp @ rot
        self.P[f, j] = pos
        self.R[f, j] = rot
        self.filled[f, j] = True

    def fill_local(self, runs: _Runs, settings: FillSettings) -> None:
        if runs.j.size == 0:
            return
        (ib, okb), (ia, oka) = (
            self._side(runs, settings, -1, True),
            self._side(runs, settings, 1, True),
        )
        Vb, Ab = self._local_pose(ib, runs.j)
        Va, Aa = self._local_pose(ia, runs.j)
        steps, t = runs.steps, runs.t
        r0, r1 = np.linalg.norm(Vb[:, 0], axis=-1), np.linalg.norm(Va[:, 0], axis=-1)
        before, after = Side(unit(Vb), okb, -1), Side(unit(Va), oka, 1)
        d, normal = interpolate_direction(before, after, steps, t, settings)
        length = r0[:, None] + t * (r1 - r0)[:, None]
        A = interpolate_twist(
            Side(Ab, okb, -1),
            Side(Aa, oka, 1),
            before.values[:, 0],
            after.values[:, 0],
            d,
            normal,
            steps,
            t,
            settings,
        )
        self._store(runs, length[..., None] * d, A, local=True)

    def fill_alone(self, runs: _Runs, settings: FillSettings) -> None:
        if runs.j.size == 0:
            return
        (ib, okb), (ia, oka) = (
            self._side(runs, settings, -1, False),
            self._side(runs, settings, 1, False),
        )
        Pb, Rb = self._world_pose(ib, runs.j)
        Pa, Ra = self._world_pose(ia, runs.j)
        steps, t = runs.steps, runs.t
        v0, v1, _ = end_velocities(Side(Pb, okb, -1), Side(Pa, oka, 1), steps, settings)
        pos = cubic_curve(Pb[:, 0], v0, Pa[:, 0], v1, steps, t, settings)
        before, after = Side(Rb[..., 0], okb, -1), Side(Ra[..., 0], oka, 1)
        d, normal = interpolate_direction(before, after, steps, t, settings)
        rot = interpolate_twist(
            Side(Rb, okb, -1),
            Side(Ra, oka, 1),
            before.values[:, 0],
            after.values[:, 0],
            d,
            normal,
            steps,
            t,
            settings,
        )
        self._store(runs, pos, rot, local=False)

    def predict(self, runs: _Runs, settings: FillSettings, *, local: bool) -> None:
        if runs.j.size == 0:
            return
        ib, okb = self._side(runs, settings, -1, local)
        pose = self._local_pose if local else self._world_pose
        Pb, Rb = pose(ib, runs.j)
        omega, _ = _angular_velocity(Side(Rb, okb, -1), settings)
        k = (runs.frames - runs.start[:, None]).astype(np.float64)
        turn = rotation_exp(k[..., None] * omega[:, None])
        rot = turn @ Rb[:, :1]
        if local:
            pos = np.einsum("gtij,gj->gti", turn, Pb[:, 0])
        else:
            v, _ = Side(Pb, okb, -1).velocity(settings)
            pos = Pb[:, :1] + k[..., None] * v[:, None]
        self._store(runs, pos, rot, local=local)
