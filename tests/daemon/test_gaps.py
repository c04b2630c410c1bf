"""Hold and predict: what goes out when, and that fills are exactly the interpolator's."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from mocapd.emulator.motion import generated_arm
from mocapd.interp import (
    FillSettings,
    Skeleton,
    fill_gaps,
    matrix_to_euler,
    matrix_to_quat,
    quat_to_matrix,
)
from mocapd.pipeline.frames import Block, Reason, State
from mocapd.pipeline.gaps import (
    FrameStore,
    GapPolicy,
    GapSettings,
    HoldPolicy,
    PredictPolicy,
    Release,
    store_capacity,
)

RATE = 240.0
CONTEXT, LOOKAHEAD, MAX_GAP = 4, 3, 30
MOTION = generated_arm(seconds=2.5, rate_hz=RATE, n_stations=3, seed=2)
QUAT = matrix_to_quat(MOTION.rotations)
SKELETON = Skeleton.from_parents(MOTION.stations, MOTION.parents)
INTERP = FillSettings.from_mapping(
    {"context_frames": CONTEXT, "lookahead_frames": LOOKAHEAD, "max_gap_frames": MAX_GAP}
)


@dataclass
class Out:
    kind: str
    seq: int
    state: np.ndarray
    reason: np.ndarray
    pos: np.ndarray
    quat: np.ndarray


@dataclass
class Harness:
    """A store and a policy fed with frames of MOTION, some entries missing."""

    mode: str
    missing: np.ndarray
    max_delay_s: float = 1.0
    out: list[Out] = field(default_factory=list)

    def __post_init__(self) -> None:
        s = GapSettings(SKELETON, INTERP, MAX_GAP, LOOKAHEAD, CONTEXT, self.max_delay_s)
        self.store = FrameStore(3, store_capacity(s, RATE, call_frames=120))  # the largest push
        self.policy: GapPolicy = (HoldPolicy if self.mode == "hold" else PredictPolicy)(
            self.store, s
        )
        self.fed = 0

    def push(self, n: int, t: float | None = None) -> list[Out]:
        """Frames fed..fed+n-1 arrive at ``t`` (default: when the last was due); what went out."""
        lo, hi = self.fed, self.fed + n
        m = self.missing[lo:hi]
        t = (hi - 1) / RATE if t is None else t
        blk = Block(
            seq=np.arange(lo, hi),
            time=np.arange(lo, hi) / RATE,
            arrival=np.full(n, t),
            state=np.where(m, State.LOST, State.MEASURED).astype(np.int8),
            reason=np.where(m, Reason.DROPPED, Reason.NONE).astype(np.int8),
            pos=np.where(m[..., None], np.nan, MOTION.positions[lo:hi]),
            euler=matrix_to_euler(MOTION.rotations[lo:hi]),
            quat=np.where(m[..., None], np.nan, QUAT[lo:hi]),
            error=np.zeros((n, 3), dtype=np.int64),
        )
        self.store.append(blk)
        self.fed = hi
        return self.step(t)

    def step(self, t: float, final: bool = False) -> list[Out]:
        # As the pipeline does: a step's frames are taken before corrections change the store.
        new = self._copy(self.policy.step(t, final=final))
        new += self._copy(self.policy.corrections(final))
        self.out += new
        return new

    def _copy(self, releases: list[Release]) -> list[Out]:
        st = self.store
        return [
            Out(
                "correction" if r.correction else "frame",
                s,
                st.state[s % st.cap].copy(),
                st.reason[s % st.cap].copy(),
                st.pos[s % st.cap].copy(),
                st.quat[s % st.cap].copy(),
            )
            for r in releases
            for s in range(r.a, r.b)
        ]

    def run(self, per_push: int = 1) -> None:
        while self.fed < self.missing.shape[0]:
            self.push(min(per_push, self.missing.shape[0] - self.fed))
        self.step(self.fed / RATE + 10, final=True)

    def frames(self) -> list[Out]:
        return [o for o in self.out if o.kind == "frame"]


def mask(n: int, *gaps: tuple[int, int, tuple[int, ...]]) -> np.ndarray:
    m = np.zeros((n, 3), dtype=bool)
    for lo, hi, cols in gaps:
        m[lo:hi, list(cols)] = True
    return m


def expected_fill(m: np.ndarray, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
    """fill_gaps on the window the daemon reads for a gap lo..hi-1: the context before it, the
    look-ahead after it; inputs as the store holds them (rotations via the quaternion)."""
    # the start frame lo - 1 and the context before it; the closing frame hi, the look-ahead
    a, b = lo - 1 - CONTEXT, hi + 1 + LOOKAHEAD
    w = m[a:b]
    pos = np.where(w[..., None], np.nan, MOTION.positions[a:b])
    rot = quat_to_matrix(np.where(w[..., None], 1.0, QUAT[a:b]))
    res = fill_gaps(pos, rot, w, SKELETON, INTERP)
    return res.positions[lo - a : hi - a], matrix_to_quat(res.rotations[lo - a : hi - a])


GAPS = ((100, 105, (1,)), (200, 203, (0, 1, 2)), (300, 300 + MAX_GAP, (2,)), (400, 402, (0,)))


@pytest.mark.parametrize("per_push", [1, 4, 120])
def test_hold_sends_every_frame_once_in_order_with_exactly_the_missing_entries_filled(
    per_push: int,
) -> None:
    m = mask(MOTION.n_frames, *GAPS)
    h = Harness("hold", m)
    h.run(per_push)
    frames = h.frames()
    assert [o.seq for o in frames] == list(range(MOTION.n_frames))
    assert not [o for o in h.out if o.kind == "correction"]
    state = np.array([o.state for o in frames])
    assert ((state == State.FILLED) == m).all()
    assert ((state == State.MEASURED) == ~m).all()
    pos = np.array([o.pos for o in frames])
    quat = np.array([o.quat for o in frames])
    np.testing.assert_array_equal(pos[~m], MOTION.positions[~m])
    for lo, hi, cols in GAPS:
        want_pos, want_quat = expected_fill(m, lo, hi)
        got = slice(lo, hi)
        np.testing.assert_allclose(pos[got][:, cols], want_pos[:, cols], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(quat[got][:, cols], want_quat[:, cols], atol=1e-12)


def test_hold_waits_for_the_gap_to_close_and_its_look_ahead() -> None:
    m = mask(300, (100, 105, (1,)))
    h = Harness("hold", m)
    for _ in range(100):
        assert len(h.push(1)) == 1  # nothing missing: out at once, no delay
    # The gap (5), its closing frame, and the look-ahead after it, of which the last releases.
    waited = [len(h.push(1)) for _ in range(5 + 1 + LOOKAHEAD - 1)]
    assert waited == [0] * (5 + 1 + LOOKAHEAD - 1)
    released = h.push(1)
    assert [o.seq for o in released] == list(range(100, 105 + 1 + LOOKAHEAD))
    assert all(o.state[1] == State.FILLED for o in released[:5])


def test_a_gap_longer_than_max_gap_frames_goes_out_lost_and_the_stream_goes_on() -> None:
    m = mask(500, (300, 300 + MAX_GAP + 1, (2,)), (320, 322, (0,)))
    h = Harness("hold", m)
    h.run()
    frames = h.frames()
    assert [o.seq for o in frames] == list(range(500))
    st = np.array([o.state for o in frames])
    reason = np.array([o.reason for o in frames])
    assert (st[300 : 300 + MAX_GAP + 1, 2] == State.LOST).all()  # never filled in part
    assert (reason[300 : 300 + MAX_GAP + 1, 2] == Reason.DROPPED).all()
    assert (st[320:322, 0] == State.FILLED).all()  # a short gap inside it is still filled
    assert np.isnan(np.array([o.pos for o in frames])[300 : 300 + MAX_GAP + 1, 2]).all()
    assert (st[~m] == State.MEASURED).all()


def test_a_long_gap_does_not_hold_frames_once_it_is_known_to_be_too_long() -> None:
    m = mask(400, (100, 400, (0,)))  # station 1 gone for good
    h = Harness("hold", m)
    for _ in range(100 + MAX_GAP):
        h.push(1)
    assert h.policy.sent == 100  # the gap may still close within max_gap_frames
    h.push(1)  # now it is one frame too long
    assert h.policy.sent == h.fed
    h.run()
    st = np.array([o.state for o in h.frames()])
    assert (st[100:, 0] == State.LOST).all() and (st[:, 1:] == State.MEASURED).all()


def test_the_hold_deadline_releases_an_open_gap_as_lost_in_poll() -> None:
    m = mask(200, (50, 200, (1,)))
    h = Harness("hold", m, max_delay_s=0.05)
    h.push(60)
    assert h.policy.sent == 50
    t_gap = 59 / RATE
    assert h.step(t_gap + 0.049) == []
    out = h.step(t_gap + 0.051)
    assert [o.seq for o in out] == list(range(50, 60))
    assert all(o.state[1] == State.LOST for o in out)
    assert h.policy.stats["deadline_releases"] == 1
    # The rest of that gap is lost too, without waiting.
    assert len(h.push(5, t=t_gap + 0.06)) == 5


def test_entries_missing_from_the_first_frame_have_nothing_to_start_from() -> None:
    m = mask(50, (0, 3, (0,)))
    h = Harness("hold", m)
    h.run()
    st = np.array([o.state for o in h.frames()])
    assert (st[:3, 0] == State.LOST).all() and (st[3:] == State.MEASURED).all()


def test_predict_never_holds_and_corrects_every_prediction_with_the_fill() -> None:
    gaps = ((100, 105, (1,)), (200, 203, (0, 1, 2)))
    m = mask(300, *gaps)
    h = Harness("predict", m)
    for _ in range(300):
        new = h.push(1)
        assert [o.seq for o in new if o.kind == "frame"] == [h.fed - 1]  # out at once
    frames = h.frames()
    st = np.array([o.state for o in frames])
    assert ((st == State.PREDICTED) == m).all()
    assert np.isfinite(np.array([o.pos for o in frames])[m]).all()
    corrections = [o for o in h.out if o.kind == "correction"]
    assert sorted(o.seq for o in corrections) == sorted(set(np.flatnonzero(m.any(axis=1))))
    by_seq = {o.seq: o for o in corrections}
    for lo, hi, cols in gaps:
        want_pos, want_quat = expected_fill(m, lo, hi)
        for k, s in enumerate(range(lo, hi)):
            c = by_seq[s]
            assert (c.state[list(cols)] == State.FILLED).all()
            np.testing.assert_allclose(
                c.pos[list(cols)], want_pos[k, list(cols)], rtol=1e-12, atol=1e-12
            )
            np.testing.assert_allclose(c.quat[list(cols)], want_quat[k, list(cols)], atol=1e-12)
            # A correction comes after the frame that completed the look-ahead.
            assert h.out.index(c) > next(
                i for i, o in enumerate(h.out) if o.kind == "frame" and o.seq == hi + LOOKAHEAD - 1
            )


def test_predict_corrects_an_overlong_gap_to_lost() -> None:
    m = mask(200, (100, 100 + MAX_GAP + 5, (2,)))
    h = Harness("predict", m)
    h.run()
    st = np.array([o.state for o in h.frames()])
    assert (st[100 : 100 + MAX_GAP, 2] == State.PREDICTED).all()
    assert (st[100 + MAX_GAP : 100 + MAX_GAP + 5, 2] == State.LOST).all()
    corrections = {o.seq: o for o in h.out if o.kind == "correction"}
    assert set(corrections) == set(range(100, 100 + MAX_GAP + 1))
    assert all(c.state[2] == State.LOST for c in corrections.values())
