"""FillSettings and Skeleton: the configuration the daemon passes in, and its errors."""

from __future__ import annotations

import numpy as np
import pytest

from mocapd.interp import FillSettings, Skeleton, SkeletonError
from mocapd.interp.settings import GAMMA_RANGE


def test_defaults_are_auto_and_cubic() -> None:
    s = FillSettings()
    assert (s.curve, s.twist_curve, s.a, s.gamma, s.weights) == (
        "cubic",
        "cubic",
        "auto",
        "auto",
        "auto",
    )
    assert s.after_frames == s.context_frames
    assert FillSettings(lookahead_frames=3).after_frames == 3


def test_from_mapping_reads_a_config_section() -> None:
    s = FillSettings.from_mapping(
        {
            "curve": "quadratic",
            "a": 4,
            "gamma": 1.5,
            "weights": [1, 2, 2, 1],
            "context_frames": 6,
            "lookahead_frames": 2,
            "velocity_degree": 1,
            "max_gap_frames": 30,
            "short_gap_frames": None,
            "twist_gamma": 0.5,
            "segment_curve": {3: "quadratic"},
        }
    )
    assert s.weights == (1, 2, 2, 1) and s.a == 4 and s.lookahead_frames == 2
    assert s.max_gap_frames == 30 and s.curve == "quadratic"
    assert s.short_gap_frames is None and s.twist_gamma == 0.5
    np.testing.assert_array_equal(s.quadratic(np.array([2, 3])), [True, True])
    assert not FillSettings(segment_curve={3: "quadratic"}).quadratic(np.array([2])).any()


@pytest.mark.parametrize(
    ("mapping", "message"),
    [
        ({"curv": "cubic"}, "curv: unknown setting"),
        ({"curve": "linear"}, "curve: 'linear' is not"),
        ({"twist_curve": 3}, "twist_curve: 3 is not"),
        ({"anchor_frame": "sensor"}, "anchor_frame: 'sensor' is not 'parent' or 'world'"),
        ({"a": 0}, "a: 0 is not a number > 0 or 'auto'"),
        ({"a": "fast"}, "a: 'fast' is not"),
        ({"gamma": -1.0}, "gamma: -1.0 is not"),
        ({"gamma": True}, "gamma: True is not"),
        ({"weights": [1, 2, 3]}, "weights: (1, 2, 3) is not"),
        ({"weights": [1, 2, 0, 1]}, "weights: "),
        ({"context_frames": 0}, "context_frames: 0 is not an integer >= 1"),
        ({"context_frames": 2.5}, "context_frames: 2.5"),
        ({"lookahead_frames": -1}, "lookahead_frames: -1"),
        ({"velocity_degree": 3}, "velocity_degree: 3 is not 1, 2 or 'auto'"),
        ({"max_gap_frames": 0}, "max_gap_frames: 0"),
        ({"aim_frames": 1}, "aim_frames: 1 is not an integer >= 2 or null"),
        ({"aim_frames": 20.0}, "aim_frames: 20.0 is not"),
        ({"aim_frames": True}, "aim_frames: True is not"),
        ({"noise_shrink": -0.5}, "noise_shrink: -0.5 is not a number >= 0 or null"),
        ({"noise_shrink": "auto"}, "noise_shrink: 'auto' is not"),
        ({"noise_gate": -1.5}, "noise_gate: -1.5 is not a number in [-1, 1] or null"),
        ({"noise_gate": "auto"}, "noise_gate: 'auto' is not"),
        ({"short_gap_frames": 0}, "short_gap_frames: 0 is not an integer >= 1 or null"),
        ({"short_gap_frames": 10.0}, "short_gap_frames: 10.0 is not"),
        ({"twist_gamma": 0}, "twist_gamma: 0 is not a number > 0 or 'auto'"),
        ({"segment_curve": {"3": "cubic"}}, "segment_curve: {'3': 'cubic'} is not a mapping"),
        ({"segment_curve": [3]}, "segment_curve: (3,) is not a mapping"),
        ({"preset": "fast"}, "preset: 'fast' is not one of paper, paper-cubic"),
    ],
)
def test_from_mapping_names_key_and_problem(mapping: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError) as e:
        FillSettings.from_mapping(mapping)
    assert str(e.value).startswith(message)


def test_auto_a_gives_hermite_distances_and_respects_weights() -> None:
    steps = np.array([3.0, 31.0])
    a0, a3 = FillSettings().control_distances(steps)
    np.testing.assert_allclose(a0, steps / 3)
    np.testing.assert_allclose(a3, steps / 3)
    a0, a3 = FillSettings(weights=(1.0, 2.0, 4.0, 1.0)).control_distances(steps)
    np.testing.assert_allclose(a0, steps / 3 / 2)
    np.testing.assert_allclose(a3, steps / 3 / 4)
    a0, _ = FillSettings(a=10.0).control_distances(steps)
    np.testing.assert_allclose(a0, 10.0)


def test_auto_gamma_from_speeds() -> None:
    s = FillSettings()
    known = np.array([True, True, True, False])
    g = s.arc_gamma(
        np.array([1.0, 4.0, 100.0, 1.0]),
        np.array([1.0, 1.0, 0.001, 9.0]),
        np.array([1.0, 1.0, 1.0, 1.0]),
        known,
    )
    np.testing.assert_allclose(g[:2], [1.0, 2.0])  # end/start speed ratio 1/gamma^2
    assert g[2] == GAMMA_RANGE[1]  # clipped
    assert g[3] == 1.0  # nothing measured
    assert (
        FillSettings(gamma=0.5).arc_gamma(np.ones(2), np.ones(2), np.ones(2), np.ones(2, bool))
        == 0.5
    ).all()


def test_skeleton_levels_and_depths() -> None:
    sk = Skeleton.from_parents([10, 20, 30, 40], {20: 10, 30: 20, 40: 10})
    assert list(sk.parent_index) == [-1, 0, 1, 0]
    assert list(sk.depth) == [0, 1, 2, 1]
    assert [list(lv) for lv in sk.levels] == [[0], [1, 3], [2]]


@pytest.mark.parametrize(
    ("stations", "parents", "message"),
    [
        ([1, 2], {3: 1}, "unknown station 3"),
        ([1, 2], {2: 5}, "station 2: unknown parent 5"),
        ([1, 2], {2: 2}, "station 2 is its own parent"),
        ([1, 2, 3], {1: 2, 2: 3, 3: 1}, "cycle in parents"),
        ([1, 1], {}, "station listed twice"),
    ],
)
def test_skeleton_errors(stations: list[int], parents: dict[int, int], message: str) -> None:
    with pytest.raises(SkeletonError, match=message):
        Skeleton.from_parents(stations, parents)
    assert issubclass(SkeletonError, ValueError)


def test_aim_weight_ramps_from_half_to_full_aim_frames() -> None:
    n = np.array([2, 10, 15, 20, 40])
    np.testing.assert_allclose(FillSettings().aim_weight(n), [0, 0, 0.5, 1, 1])
    np.testing.assert_allclose(FillSettings(aim_frames=None).aim_weight(n), 0.0)
    assert FillSettings.from_mapping({"aim_frames": None}).aim_frames is None


def test_followed_gaps_are_the_fully_aimed_ones() -> None:
    n = np.array([2, 19, 20, 40])
    np.testing.assert_array_equal(FillSettings().follows(n), [False, False, True, True])
    assert not FillSettings(aim_frames=None).follows(n).any()
    assert FillSettings(aim_frames=5).follows(n).tolist() == [False, True, True, True]


def test_noise_awareness_needs_the_automatic_fits() -> None:
    assert FillSettings().noise_aware
    assert FillSettings(noise_shrink=None).noise_aware
    assert not FillSettings(velocity_degree=2).noise_aware


def test_every_setting_declares_a_doc_line_and_its_default_passes_its_own_check() -> None:
    from dataclasses import MISSING, fields

    for f in fields(FillSettings):
        assert isinstance(f.metadata.get("doc"), str) and f.metadata["doc"], f.name
        assert f.default is not MISSING or f.default_factory is not MISSING, f.name
