"""The goldens, and what ``mocapd replay`` publishes for their captures, against the truth.

A golden ``.jsonl`` is what the replay printed when it was made, so comparing the replay with it
(``tests/daemon/test_replay.py``) only shows that nothing changed. Here both are checked against
what is independently true of each case (``tests/truth.py``): the seeded motion its capture
plays, the faults written into its bytes (``make_goldens.CASES``), exact unit constants and the
wire's documented decimals, and rotations written from their equations.

* measured: the value the device was told to send (float32 on these formats), in the configured
  unit, to the wire's last decimal; the quaternion is that of the sent Euler angles;
* ``seq`` the device frame counter (LIBERTY) or the daemon's count (FASTRAK), every frame once;
  ``time`` the device's millisecond clock, or the nominal rate from the first frame;
* filled: within ``FILL_CM`` / ``FILL_DEG`` of the true motion (the motion is smooth and the gaps
  short: the interpolator is measured at a few micrometres here, the bound leaves it 20x);
* predicted (an extrapolation, later corrected): within ``PREDICT_CM`` / ``PREDICT_DEG``;
* a fault makes exactly its entry non-measured, with its reason; ``lost`` carries no value.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import truth
from make_goldens import CASES, SEED, Case, capture_path

from mocapd.config import parse_config

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]

FILL_CM = 1e-3
FILL_DEG = 1e-2
"""Fills of these 1-3 frame gaps are measured within 5e-5 cm and 1e-4 degrees of the truth."""
PREDICT_CM = 2.0
PREDICT_DEG = 5.0
"""Predictions (extrapolated up to 36 frames at 240 Hz) are measured within 0.84 cm, 2.3 deg."""
QUAT_TOL = 0.5e-6 + 1e-6
"""Half the quaternion's last decimal, plus what 4-decimal Euler angles change of it."""


class Truth:
    """What the device sent in each frame of a case, and which entries it did not send intact."""

    def __init__(
        self,
        case: Case,
        fill: tuple[float, float] = (FILL_CM, FILL_DEG),
        predict: tuple[float, float] = (PREDICT_CM, PREDICT_DEG),
    ) -> None:
        self.case = case
        self.fill, self.predict = fill, predict
        cfg = parse_config(case.config)
        self.tracker = cfg.tracker
        self.rate = cfg.tracker.rate_hz
        self.unit = cfg.tracker.units
        self.stations = cfg.tracker.stations
        self.max_gap = cfg.fill.max_gap_frames
        pos_cm, rot = truth.arm_truth(case.seconds, self.rate, case.stations, SEED)
        self.true_cm, self.true_rot = pos_cm, rot
        # The device's float32 fields; a stale repeat re-sends the previous frame's values.
        sent_cm, sent_euler = truth.float32(pos_cm), truth.float32(truth.euler_from_matrix(rot))
        for f, st in sorted(case.faults.stale):
            j = self.stations.index(st)
            sent_cm[f, j], sent_euler[f, j] = sent_cm[f - 1, j], sent_euler[f - 1, j]
        self.sent_pos = sent_cm / truth.CM_PER_UNIT_EXACT[self.unit]
        self.sent_euler = sent_euler
        self.n_frames = pos_cm.shape[0]
        faults = case.faults
        self.reasons = {k: "dropped" for k in faults.drop} | {k: "corrupt" for k in faults.corrupt}
        self.reasons |= {k: "device_error" for k in faults.device_error}
        self.stale = set(faults.stale)

    def check_time(self, seq: int, time: float, first: float) -> None:
        if self.tracker.driver in ("liberty", "patriot"):  # item 8: the device's ms clock
            want = round(seq * 1000 / self.rate) / 1000
        else:  # no clock on the wire: the nominal rate from the first frame
            want = first + seq / self.rate
        assert abs(time - want) <= 0.5e-6 + 1e-9, (seq, time, want)

    def check_measured(self, seq: int, j: int, e: dict[str, Any]) -> None:
        d = truth.POSITION_DECIMALS[self.unit]
        want = self.sent_pos[seq, j]
        assert np.all(np.abs(np.subtract(e["pos"], want)) <= truth.wire_tolerance(want, d)), (
            seq,
            e,
            want,
        )
        eul = self.sent_euler[seq, j]
        tol = truth.wire_tolerance(eul, truth.ANGLE_DECIMALS)
        assert np.all(np.abs(truth.angle_diff_deg(e["euler"], eul)) <= tol), (seq, e, eul)
        q = truth.quat_from_euler(eul)
        assert np.abs(np.subtract(e["quat"], q)).max() <= QUAT_TOL, (seq, e, q)

    def check_estimate(self, seq: int, j: int, e: dict[str, Any], cm: float, deg: float) -> None:
        """A fill or prediction: near the true motion, its quaternion that of its angles."""
        pos_cm = np.multiply(e["pos"], truth.CM_PER_UNIT_EXACT[self.unit])
        err_cm = np.abs(pos_cm - self.true_cm[seq, j]).max()
        rot = truth.matrix_from_euler(np.array(e["euler"]))
        err_deg = truth.rotation_angle_deg(rot, self.true_rot[seq, j])
        assert err_cm <= cm and err_deg <= deg, (seq, e, err_cm, err_deg)
        q_err = np.abs(np.subtract(e["quat"], truth.quat_from_euler(np.array(e["euler"])))).max()
        assert q_err <= QUAT_TOL, (seq, e, q_err)

    def expected_state(self, key: tuple[int, int]) -> str:
        """filled, or lost when its run of missing frames is longer than max_gap_frames."""
        seq, st = key
        missing = self.reasons.keys() | self.stale
        lo = hi = seq
        while (lo - 1, st) in missing:
            lo -= 1
        while (hi + 1, st) in missing:
            hi += 1
        return "lost" if hi - lo + 1 > self.max_gap else "filled"

    def counters(self, lines: list[bytes]) -> dict[str, int]:
        """The replay summary's counters as the faults make them: entries by final state, and
        the missing entries by reason (a stale repeat counts only where it was called so)."""
        final = {(m["seq"], e["id"]): e for m in map(json.loads, lines) for e in m["stations"]}
        states = [e["state"] for e in final.values()]
        stale = sum(e.get("reason") == "stale" for e in final.values())
        f = self.case.faults
        return {
            "filled": states.count("filled"),
            "lost": states.count("lost"),
            "dropped": len(f.drop),
            "corrupt": len(f.corrupt),
            "stale": stale,
            "device error": len(f.device_error),
        }

    def check(self, lines: list[bytes]) -> dict[str, int]:
        """Every message of a replay's output; returns how many entries of each state."""
        messages = [json.loads(x) for x in lines]
        frames = [m for m in messages if not m.get("correction")]
        assert [m["seq"] for m in frames] == list(range(self.n_frames)), "seq not 0, 1, 2, ..."
        corrected = [m["seq"] for m in messages if m.get("correction")]
        assert len(corrected) == len(set(corrected)), "a frame corrected more than once"
        first = frames[0]["time"]
        counts: dict[str, int] = {}
        final: dict[tuple[int, int], dict[str, Any]] = {}
        for m in messages:
            seq = m["seq"]
            self.check_time(seq, m["time"], first)
            assert [e["id"] for e in m["stations"]] == list(self.stations)
            for j, e in enumerate(m["stations"]):
                key = (seq, e["id"])
                final[key] = e
                counts[e["state"]] = counts.get(e["state"], 0) + 1
                if e["state"] == "measured":
                    assert key not in self.reasons, (key, "measured but never sent intact")
                    self.check_measured(seq, j, e)
                elif e["state"] == "predicted":
                    self.check_estimate(seq, j, e, *self.predict)
                elif e["state"] == "filled":
                    self.check_estimate(seq, j, e, *self.fill)
                else:
                    assert e["state"] == "lost" and "pos" not in e and "euler" not in e, e
        for key, e in final.items():  # as last published: corrections applied
            if key in self.reasons:
                assert e["state"] == self.expected_state(key), (key, e)
                assert e["reason"] == self.reasons[key], (key, e)
            elif key in self.stale and e["state"] != "measured":
                # A repeat is either taken for what it is (measured: the values sent again,
                # checked above) or called stale.
                assert e["reason"] == "stale", (key, e)
                assert e["state"] == self.expected_state(key), (key, e)
            else:
                assert e["state"] == "measured", (key, e)
            if e["state"] != "measured" and e["reason"] == "device_error":
                assert e["error"] == 49, e  # LIBERTY's out-of-range code, as sent
        return counts


def replay(case: Case) -> tuple[list[bytes], dict[str, int]]:
    """What the ``mocapd replay`` command prints for the case's capture, and the counters of
    its summary line (``... 14 entries filled, ... 36 lost (dropped 46, corrupt 1, ...)``)."""
    cfg = HERE / f"{case.name}.yaml"
    args = ["replay", str(capture_path(case)), "-c", str(cfg), "-o", "-"]
    r = subprocess.run(
        [sys.executable, "-m", "mocapd", *args],
        capture_output=True,
        cwd=REPO,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr.decode()
    summary = r.stderr.decode().strip().splitlines()[-1]
    counts = {
        m.group(2): int(m.group(1))
        for m in re.finditer(r"(\d+) (?:entries )?([a-z ]+?)\b", summary)
    }
    counts |= {m.group(1): int(m.group(2)) for m in re.finditer(r"([a-z ]+?) (\d+)[,)]", summary)}
    return r.stdout.splitlines(), {k.strip(): v for k, v in counts.items()}


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_golden_file_is_the_truth(case: Case) -> None:
    counts = Truth(case).check((HERE / f"{case.name}.jsonl").read_bytes().splitlines())
    assert counts["measured"] > 0.9 * sum(counts.values())


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_replay_of_the_golden_capture_is_the_truth(case: Case) -> None:
    lines, summary = replay(case)
    t = Truth(case)
    counts = t.check(lines)
    want = t.counters(lines)
    if "predict" in case.config:
        # Predictions count as published; an entry the frame went out with predicted and its
        # correction made lost counts as predicted, not lost (lost: published so in a frame).
        want["predicted"] = counts.get("predicted", 0)
        frames = [m for m in map(json.loads, lines) if not m.get("correction")]
        want["lost"] = sum(e["state"] == "lost" for m in frames for e in m["stations"])
    assert {k: summary.get(k) for k in want} == want, summary
    assert counts.get("filled", 0) > 0, counts
    if "predict" in case.config:
        assert counts.get("predicted", 0) > 0, counts


def test_truth_is_sensitive_to_the_inch() -> None:
    """The check itself can fail: a value published with 2.5 cm to the inch is refused."""
    case = next(c for c in CASES if c.name == "fastrak-2st-raw")
    t = Truth(case)
    lines = (HERE / f"{case.name}.jsonl").read_bytes().splitlines()
    frame = json.loads(lines[0])
    frame["stations"][0]["pos"] = [v * 1.016 for v in frame["stations"][0]["pos"]]  # 2.54 / 2.5
    with pytest.raises(AssertionError):
        t.check([json.dumps(frame).encode(), *lines[1:]])


@pytest.mark.parametrize("live", [False, True], ids=["replay", "live"])
@pytest.mark.parametrize("mode", ["hold", "predict"])
def test_a_gap_of_exactly_max_gap_frames_is_filled_and_its_child_with_it(
    tmp_path: Path, mode: str, live: bool
) -> None:
    """Edge of ``fill.max_gap_frames``: the parent's gap is exactly that long (filled, not
    lost), the child's gap lies inside it (filled with it), a gap one frame longer is lost."""
    from make_goldens import LIBERTY_CONFIG, Faults, _frames, capture_bytes

    config = LIBERTY_CONFIG.replace("MODE", mode)
    faults = Faults(drop=_frames((100, 130, (1,)), (110, 115, (2,)), (200, 231, (3,))))
    case = Case(f"edge-{mode}", config, 1.2, 3, faults, chunking=lambda k: (1, 3, 2, 4)[k % 4])
    cfg = parse_config(config)
    chunks = capture_bytes(
        case, cfg.tracker.stations, cfg.tracker.driver, cfg.tracker.device_settings()
    )
    if live:  # fed read by read as the daemon does, its timer polled after each
        from mocapd.pipeline.chain import Pipeline

        pipe = Pipeline(cfg)
        out = []
        for t, data in chunks:
            out += pipe.feed(data, t) + pipe.poll(t + 0.002)
        out += pipe.finish(chunks[-1][0] + 1.0)
        lines = [m.payload for m in out]
    else:
        lines = replay_capture(tmp_path, case, chunks)
    # A 30-frame gap is filled within 0.009 cm and 0.03 degrees here, and predicted 30 frames
    # ahead within 1.1 cm and 5.1 degrees.
    counts = Truth(case, fill=(0.05, 0.25), predict=(3.0, 10.0)).check(lines)
    assert counts["filled"] >= 35, counts  # final states (filled / lost) checked by check()


def replay_capture(tmp_path: Path, case: Case, chunks: list[tuple[float, bytes]]) -> list[bytes]:
    """``mocapd replay`` of ``chunks`` written as a capture, with the case's configuration."""
    from mocapd.drivers.capture import CaptureWriter

    cap = tmp_path / "edge.mcap"
    with CaptureWriter(cap, {"driver": "liberty"}) as w:
        for t, data in chunks:
            w.write(t, data)
    yaml = tmp_path / f"{case.name}.yaml"
    yaml.write_text(case.config)
    r = subprocess.run(
        [sys.executable, "-m", "mocapd", "replay", str(cap), "-c", str(yaml), "-o", "-", "-q"],
        capture_output=True,
        cwd=REPO,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr.decode()
    return r.stdout.splitlines()
