"""A child's segment pointed at its own position curve (the aim) on short gaps of a parent and
child together, where the samples left out beside the gap say it predicts better than the
construction (decision 018): checked against the recordings themselves."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from recordings import recordings

from mocapd.interp import FillSettings, Skeleton, fill_gaps


@pytest.mark.parametrize(("name", "bound"), [("ktk", 0.9), ("cmu-bvh", 1.02)])
@pytest.mark.parametrize("gap", [2, 5])
def test_short_chain_gaps_follow_the_childs_own_curve_where_it_predicts_better(
    name: str, bound: float, gap: int, shared_data: Path
) -> None:
    # a parent and its child missing together: the child's segment points at its own position
    # curve where that predicts the samples left out beside the gap better than the
    # construction does. The tennis serve's chains stretch (markers on skin): there it must
    # beat the construction alone (aim_frames null) by a tenth at the median; the BVH arm is
    # rigid: there it must keep the construction's accuracy (within 2 %)
    rng = np.random.default_rng(11)
    chosen, built = [], []
    for m in recordings(shared_data, name):
        F, S = m.positions.shape[:2]
        sk = Skeleton.from_parents(m.stations, m.parents)
        for _ in range(40 if name == "ktk" else 80):
            s = int(rng.integers(20, F - gap - 20))
            window = slice(s - 13, s + gap + 13)
            P, R = m.positions[window], m.rotations[window]
            miss = np.zeros((len(P), S), bool)
            miss[13 : 13 + gap, 1:3] = True  # the root's child and grandchild
            truth = P[miss]
            for out, settings in ((chosen, FillSettings()), (built, FillSettings(aim_frames=None))):
                got = fill_gaps(P, R, miss, sk, settings).positions[miss]
                out.append(float(np.sqrt(np.mean(np.sum((got - truth) ** 2, axis=-1)))))
    assert np.median(chosen) < bound * np.median(built)
