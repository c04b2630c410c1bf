"""The tree of stations a fill works on: which sensor hangs on which."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


class SkeletonError(ValueError):
    """The parent map does not describe a tree of the given stations."""


@dataclass(frozen=True)
class Skeleton:
    stations: tuple[int, ...]
    parent_index: NDArray[np.intp]
    """(S,) index of each station's parent in ``stations``, -1 for roots."""
    depth: NDArray[np.intp]
    """(S,) depth of each station in its tree, 0 for roots."""
    levels: tuple[NDArray[np.intp], ...]
    """Station indexes grouped by depth (roots first), for work that must go parents first."""
    station_ids: NDArray[np.intp]
    """(S,) ``stations`` as an array (for per-station settings)."""

    @classmethod
    def from_parents(cls, stations: Sequence[int], parents: Mapping[int, int]) -> Skeleton:
        """Build from station ids and a child -> parent map (roots omitted)."""
        ids = tuple(int(s) for s in stations)
        if len(set(ids)) != len(ids):
            raise SkeletonError(f"station listed twice in {list(ids)}")
        index = {s: i for i, s in enumerate(ids)}
        parent_index = np.full(len(ids), -1, dtype=np.intp)
        for child, parent in parents.items():
            if child not in index:
                raise SkeletonError(f"unknown station {child} (stations are {list(ids)})")
            if parent not in index:
                raise SkeletonError(f"station {child}: unknown parent {parent}")
            if child == parent:
                raise SkeletonError(f"station {child} is its own parent")
            parent_index[index[child]] = index[parent]
        depth = np.full(len(ids), -1, dtype=np.intp)
        for i in range(len(ids)):
            chain = [i]
            while parent_index[chain[-1]] >= 0 and depth[chain[-1]] < 0:
                nxt = int(parent_index[chain[-1]])
                if nxt in chain:
                    cycle = " -> ".join(str(ids[c]) for c in [*chain[chain.index(nxt) :], nxt])
                    raise SkeletonError(f"cycle in parents: {cycle}")
                chain.append(nxt)
            base = depth[chain[-1]] if depth[chain[-1]] >= 0 else 0
            for k, c in enumerate(reversed(chain)):
                if depth[c] < 0:
                    depth[c] = base + k
        levels = tuple(np.flatnonzero(depth == d) for d in range(int(depth.max(initial=-1)) + 1))
        return cls(ids, parent_index, depth, levels, np.array(ids, dtype=np.intp))

    def read_by(self, wanted: NDArray[np.intp], missing: NDArray[np.bool_]) -> NDArray[np.intp]:
        """The stations (indexes, in order) that a fill of the stations ``wanted`` reads, given
        the entries ``missing`` (F, S): each of them, and the parent of every one with an entry
        missing (a child is filled in its parent's frame, the parent first where it is missing
        too). A station with nothing missing is only read, so its own parent is not needed;
        leaving the rest out of a call changes no fill but for rounding, and makes it cheaper
        (the interpolator's cost grows with the stations it is given)."""
        # (Python lists and a set: the daemon asks this for a station or two per fill, where
        # numpy's cost per call would be most of the work)
        lacks: list[bool] = np.logical_or.reduce(missing, axis=0).tolist()
        parent: list[int] = self.parent_index.tolist()
        keep: set[int] = set()
        todo: list[int] = wanted.tolist()
        while todo:
            j = todo.pop()
            if j not in keep:
                keep.add(j)
                p = parent[j]
                if p >= 0 and lacks[j]:
                    todo.append(p)
        return np.array(sorted(keep), dtype=np.intp)

    def part(self, cols: Sequence[int]) -> Skeleton:
        """The skeleton of the stations at indexes ``cols``: one whose parent is not among them
        is a root."""
        kept = set(cols)
        ids = self.stations
        parents = {ids[c]: ids[int(self.parent_index[c])] for c in cols
                   if int(self.parent_index[c]) in kept}  # fmt: skip
        return Skeleton.from_parents([ids[c] for c in cols], parents)
