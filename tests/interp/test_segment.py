"""The way round of the direction and twist angles across a gap (mocapd.interp.segment)."""

from __future__ import annotations

import numpy as np
import pytest

from mocapd.interp.segment import way_round

DEG = np.pi / 180


def _way(short_deg: float, r0: float, r1: float, steps: float) -> float:
    """The chosen end angle (deg) for one angle with end rates r0, r1 (deg/frame)."""
    rates = np.array([[[r0], [r1]]]) * DEG
    got = way_round(
        np.array([[short_deg * DEG]]), rates, np.array([[steps]]), np.ones((1, 1), bool)
    )
    return float(got[0, 0] / DEG)


@pytest.mark.parametrize(
    ("short", "r0", "r1", "steps", "want"),
    [
        (-74.0, 10.0, 9.0, 41, 286.0),  # a steady fast turn: the long way
        (120.0, -5.0, -5.0, 60, -240.0),
        (-74.0, 13.1, -2.9, 21, -74.0),  # a fast turn braking into the gap: rates disagree
        (-74.0, 13.1, 0.0, 41, -74.0),
        (114.5, -1.8, -1.6, 41, 114.5),  # held, the rates cover less than a half turn
        (-63.3, 3.8, 2.7, 41, -63.3),
        # a fast turn away from the end as the gap begins, arriving slowly: the mean rate
        # would cover 200 degrees, the slower end 53
        (64.6, -8.4, -1.3, 41, 64.6),
        (64.6, -8.4, -7.5, 41, -295.4),  # both ends fast: the long way
        # each end covers a half turn, but not 3/4 of the long way (-333 degrees)
        (27.0, -4.4, -4.8, 41, 27.0),
        (27.0, -6.2, -6.5, 41, -333.0),
        (30.0, 1.0, 1.0, 20, 30.0),  # the short way agrees with the rates
    ],
)
def test_the_long_way_needs_each_end_rate_to_look_like_a_steady_turn_there(
    short: float, r0: float, r1: float, steps: float, want: float
) -> None:
    assert _way(short, r0, r1, steps) == pytest.approx(want)


def test_unknown_rates_keep_the_short_way() -> None:
    rates = np.full((1, 2, 1), 10 * DEG)
    got = way_round(np.array([[-74 * DEG]]), rates, np.array([[41.0]]), np.zeros((1, 1), bool))
    assert got[0, 0] == pytest.approx(-74 * DEG)
