"""Published frames as one table: a row per frame, per station its state, position and rotation.

What every export format writes from. Corrections (predict mode) replace the frame they correct,
so a table holds each frame as it finally stood. A ``seq`` that goes back (the device restarted
its numbering) starts a new numbering: rows stay in the order the frames were published, and a
correction replaces the latest frame of its ``seq``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mocapd.pipeline.wire import Frame

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
StrArray = npt.NDArray[np.str_]

STATES = ("measured", "filled", "predicted", "lost")


@dataclass(frozen=True)
class Table:
    """Frames ``n`` by stations ``s``; values of a ``lost`` entry are NaN."""

    ids: tuple[int, ...]
    """Station numbers, in the frames' order."""
    seq: IntArray
    """(n,) frame numbers."""
    time: FloatArray
    """(n,) seconds, as published."""
    state: StrArray
    """(n, s) ``measured``, ``filled``, ``predicted`` or ``lost``."""
    reason: StrArray
    """(n, s) why an entry is not measured (empty when it is)."""
    pos: FloatArray
    """(n, s, 3) x, y, z in :attr:`units`."""
    euler: FloatArray
    """(n, s, 3) azimuth, elevation, roll in degrees."""
    quat: FloatArray
    """(n, s, 4) w, x, y, z."""
    units: str
    """Unit of the positions (``cm``, ``in``, ``mm``, ``m``)."""
    rate_hz: float
    """Frames per second."""

    @property
    def frames(self) -> int:
        return len(self.seq)


class TableError(ValueError):
    """The frames cannot make a table (none, or stations that change between frames)."""


def build_table(frames: Iterable[Frame], *, units: str, rate_hz: float | None) -> Table:
    """The table of ``frames`` in publication order, corrections applied. ``rate_hz`` None:
    the frames' ``seq`` steps over their ``time`` (a mean: a device clock in whole
    milliseconds makes single steps of 4 and 5 ms at 240 Hz)."""
    rows: list[Frame] = []
    latest: dict[int, int] = {}  # seq -> row, in the current numbering
    for frame in frames:
        if frame.correction:
            row = latest.get(frame.seq)
            if row is None:
                raise TableError(f"a correction of frame {frame.seq}, which was never published")
            rows[row] = frame
            continue
        if rows and frame.seq <= rows[-1].seq:
            latest = {}  # the device started a new numbering
        latest[frame.seq] = len(rows)
        rows.append(frame)
    if not rows:
        raise TableError("no frame to export")
    ids = tuple(e.id for e in rows[0].stations)
    n, s = len(rows), len(ids)
    state = np.full((n, s), "lost", dtype="<U9")
    reason = np.full((n, s), "", dtype="<U12")
    pos = np.full((n, s, 3), np.nan)
    euler = np.full((n, s, 3), np.nan)
    quat = np.full((n, s, 4), np.nan)
    for i, frame in enumerate(rows):
        if tuple(e.id for e in frame.stations) != ids:
            raise TableError(f"frame {frame.seq} has stations other than {list(ids)}")
        for j, e in enumerate(frame.stations):
            if e.state not in STATES:
                raise TableError(f"frame {frame.seq} station {e.id}: unknown state {e.state!r}")
            state[i, j] = e.state
            reason[i, j] = e.reason or ""
            if e.state != "lost":
                if e.pos is None or e.euler is None or e.quat is None:
                    raise TableError(f"frame {frame.seq} station {e.id}: {e.state} without values")
                pos[i, j], euler[i, j], quat[i, j] = e.pos, e.euler, e.quat
    seq = np.array([f.seq for f in rows], dtype=np.int64)
    time = np.array([f.time for f in rows])
    if rate_hz is None:
        rate_hz = _rate(seq, time)
    return Table(ids, seq, time, state, reason, pos, euler, quat, units, rate_hz)


def _rate(seq: IntArray, time: FloatArray) -> float:
    steps = np.diff(seq)
    dt = np.diff(time)
    ok = (steps > 0) & (dt > 0)
    if not ok.any():
        raise TableError("too few frames to tell the rate: give the configuration (-c)")
    return float(steps[ok].sum() / dt[ok].sum())
