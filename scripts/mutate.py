#!/usr/bin/env python3
"""Mutation check: do the tests notice realistic mistakes in the data path?

Each mutant is one text substitution in one file of ``mocapd/`` (a constant, a comparison, a
flag, a line of bookkeeping), the kind of slip a change could make. For each, the tree is
copied once to a temporary directory, the mutant is applied there, and only the tests that
should notice it run (``pytest -x``, niced, with a time limit); the copy is restored after.
A mutant is *killed* when those tests fail, *survives* when they pass. The report gives the
kill rate and names every survivor, which then is either equivalent (no observable change:
say why in ``EQUIVALENT``) or a missing test.

The substitutions are text, so they outlive refactoring only as long as their text does: a
mutant whose ``old`` text is not found exactly once is reported ``not applicable`` and the
run exits 2, so the list is kept up to date rather than silently shrinking.

    .venv/bin/python scripts/mutate.py              # all mutants (about 15-25 minutes)
    .venv/bin/python scripts/mutate.py -k wire -k retain   # those whose id contains a word
    .venv/bin/python scripts/mutate.py --list
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutant:
    id: str
    file: str
    old: str
    new: str
    tests: tuple[str, ...]
    """Pytest node ids or files, fastest first (``-x`` stops at the first failure)."""


GOLDEN = "tests/golden/test_goldens_truth.py"
WRAP = "tests/daemon/test_wrap_truth.py"
UNITS = "tests/daemon/test_e2e_units.py"
E2E_HOLD = "tests/daemon/test_e2e_run.py::test_hold_mode_end_to_end"
RETAINED = (
    "tests/daemon/test_e2e_run.py::"
    "test_status_and_last_will_are_retained_for_subscribers_that_come_later"
)
LIBERTY = "tests/drivers/test_liberty.py"
FASTRAK = "tests/drivers/test_fastrak.py"
FLOCK = "tests/drivers/test_flock.py"
FRAMES = "tests/daemon/test_frames.py"
FLIPS = "tests/daemon/test_flips.py"
GAPS = "tests/daemon/test_gaps.py"
WIRE = "tests/daemon/test_wire.py"
SPLINE_POSITIONS = (
    "tests/interp/test_spline.py::"
    "test_short_root_gaps_take_the_curve_that_predicts_the_samples_left_out"
)
SPLINE_ROTATIONS = (
    "tests/interp/test_spline.py::"
    "test_short_root_gaps_turn_on_the_curve_that_predicts_the_rotations_left_out"
)
SINK = "tests/daemon/test_mqtt_sink.py"
FLOCK_UNITS = f"{UNITS}::test_flock_inches_become_true_centimetres"
LIBERTY_UNITS = f"{UNITS}::test_liberty_publishes_the_true_motion_in_the_configured_unit"

M = Mutant
MUTANTS: list[Mutant] = [
    # --- units and the device's own unit ---------------------------------------------------
    M("config-inch", "mocapd/config/schema.py", '"in": 2.54', '"in": 2.5', (FLOCK_UNITS,)),
    M("config-mm", "mocapd/config/schema.py", '"mm": 0.1', '"mm": 1.0', (GOLDEN,)),
    M("config-m", "mocapd/config/schema.py", '"m": 100.0', '"m": 10.0', (LIBERTY_UNITS + "[m]",)),
    M("emulator-inch", "mocapd/emulator/device.py", "CM_PER_IN = 2.54", "CM_PER_IN = 2.5",
      (LIBERTY_UNITS + "[in]",)),
    # --- drivers ---------------------------------------------------------------------------
    M("polhemus-position-limit", "mocapd/drivers/polhemus.py", "POSITION_LIMIT_EXP = 11",
      "POSITION_LIMIT_EXP = 5", (LIBERTY, GOLDEN)),
    M("polhemus-angle-limit", "mocapd/drivers/polhemus.py", "ANGLE_LIMIT_EXP = 9",
      "ANGLE_LIMIT_EXP = 7", (LIBERTY, GOLDEN)),
    M("polhemus-run-float-endianness", "mocapd/drivers/polhemus.py",
      'values = raw[:, a:b].view("<f4").astype(np.float64)',
      'values = raw[:, a:b].view(">f4").astype(np.float64)', (LIBERTY, GOLDEN)),
    M("liberty-header-endianness", "mocapd/drivers/liberty.py",
      'HEADER = struct.Struct("<2sBBBBH")', 'HEADER = struct.Struct(">2sBBBBH")',
      (LIBERTY, GOLDEN)),
    M("liberty-space-is-no-error", "mocapd/drivers/liberty.py",
      "NO_ERROR = frozenset({0x00, 0x20})", "NO_ERROR = frozenset({0x00})", (LIBERTY, GOLDEN)),
    M("fastrak-status-fault", "mocapd/drivers/fastrak.py", "        if record.error == 0:\n",
      "        if record.error != 0:\n", (FASTRAK, GOLDEN)),
    M("flock-decode-scale", "mocapd/drivers/flock.py",
      "values = [w * s / 32768.0 for w", "values = [w * s / 32767.0 for w", (FLOCK, FLOCK_UNITS)),
    M("flock-encode-scale", "mocapd/drivers/flock.py", "round(value * 32768.0 / scale)",
      "round(value * 32767.0 / scale)", (FLOCK, FLOCK_UNITS)),
    M("flock-word-sign", "mocapd/drivers/flock.py",
      "words.append(w - 0x10000 if w & 0x8000 else w)", "words.append(w)", (FLOCK, FLOCK_UNITS)),
    M("flock-elevation-check", "mocapd/drivers/flock.py", "abs(values[4]) > 90.0 + 180.0 / 8192",
      "abs(values[4]) > 80.0 + 180.0 / 8192", (FLOCK, FLOCK_UNITS)),
    # --- frames ----------------------------------------------------------------------------
    M("frames-wrap-size", "mocapd/pipeline/frames.py", "WRAP = 2**32", "WRAP = 2**31",
      (WRAP, FRAMES)),
    M("frames-timestamp-wrap-python-path", "mocapd/pipeline/frames.py",
      "((ts < prev) & (prev >= 0)).cumsum() * WRAP", "((ts < prev) & (prev >= 0)).cumsum() * 0",
      (WRAP, FRAMES)),
    M("frames-timestamp-wrap-steady-path", "mocapd/pipeline/frames.py",
      "                epoch += WRAP\n", "                epoch += 0\n", (WRAP, FRAMES)),
    M("frames-steady-unit-scale", "mocapd/pipeline/frames.py",
      "fields.convert(cur, self.s.position_scale)", "fields.convert(cur, 1.0)",
      (LIBERTY_UNITS + "[mm]", GOLDEN)),
    M("frames-general-unit-scale", "mocapd/pipeline/frames.py",
      "pos = rawf[:, :, 0:3] * self.s.position_scale", "pos = rawf[:, :, 0:3]", (GOLDEN,)),
    M("frames-quat-sign", "mocapd/pipeline/frames.py", "neg = q[:, 0] < 0", "neg = q[:, 0] > 0",
      (GOLDEN,)),
    M("frames-quat-half-angle", "mocapd/pipeline/frames.py", "_HALF_RADIAN = math.pi / 360.0",
      "_HALF_RADIAN = math.pi / 180.0", (GOLDEN,)),
    M("frames-records-counter", "mocapd/pipeline/frames.py",
      'self.stats["records"] += have.size', 'self.stats["records"] += 0', (FRAMES, E2E_HOLD)),
    M("frames-station-flip-merge", "mocapd/pipeline/frames.py",
      "            new[a + 1 : end] = False\n", "            pass\n", (FRAMES,)),
    M("frames-flush-time", "mocapd/pipeline/frames.py",
      "            arrival[-1] = max(float(arrival[-1]), closed_at)",
      "            arrival[:] = closed_at", (FLIPS, FRAMES)),
    M("frames-judged-across", "mocapd/pipeline/frames.py",
      "        across = np.isnan(before[:, 0]) & ~np.isnan(back2[:, 0])",
      "        across = np.zeros(len(before), dtype=bool)", (FLIPS,)),
    M("frames-station-flip-numbered", "mocapd/pipeline/frames.py",
      "        if self.n_st > 2 and key is not None:", "        if False:", (FRAMES,)),
    M("frames-station-flip-numbered-waits", "mocapd/pipeline/frames.py",
      "                return last\n", "                pass\n", (FRAMES,)),
    M("frames-cut-by-intact-order", "mocapd/pipeline/frames.py",
      "            new, hold = self._by_intact_order(st, it.bad), None",
      "            new, hold = self._by_order(st), None", (FRAMES,)),
    M("frames-end-of-input-no-lost-neighbour", "mocapd/pipeline/frames.py",
      "hit[alone] = g.beyond_reach(c, b, bb) & ~last[alone]",
      "hit[alone] = g.beyond_reach(c, b, bb)", (FRAMES,)),
    M("frames-judged-across-the-next", "mocapd/pipeline/frames.py",
      "hit[beyond] = self._spiked(after2[beyond], cur[beyond], before[beyond], ones)",
      "hit[beyond] = False", (FLIPS,)),
    M("frames-after-a-spike-judged", "mocapd/pipeline/frames.py",
      "                marked[f2[h], j2[h]] = True\n", "                pass\n", (FLIPS,)),
    M("frames-position-off-the-line-past-a-lost-record", "mocapd/pipeline/frames.py",
      "out[out] = (e * e).sum(axis=-1) > past2 * misses**2", "out[out] = False", (FLIPS,)),
    M("evidence-timestamp-grid", "mocapd/pipeline/evidence.py", "TS_GRID = 1.0 / 3.0",
      "TS_GRID = 0.5", (FRAMES,)),
    M("flips-within-the-noise", "mocapd/pipeline/flips.py",
      "(best * ratio <= distance) & (best <= within)", "(best * ratio <= distance)", (FLIPS,)),
    M("flips-angle-limits", "mocapd/pipeline/flips.py",
      "    flipped[np.abs(flipped) > _LIMITS[lo:hi, None]] = np.nan\n", "", (FLIPS,)),
    M("flips-ratio", "mocapd/pipeline/flips.py", "FLIP_RATIO = 8.0", "FLIP_RATIO = 1.0", (FLIPS,)),
    M("flips-off-the-way-left-only", "mocapd/pipeline/evidence.py",
      "pos = d.left | (d.way > pos_noise)", "pos = d.left", (FLIPS,)),
    M("flips-line-past-a-lost-record", "mocapd/pipeline/frames.py",
      "out[by_b] = 3.0 * before[by_b] - 2.0 * third[by_b]", "out[by_b] = np.nan", (FLIPS,)),
    M("flips-turn-on-the-parabola", "mocapd/pipeline/frames.py",
      "nxt[curve] = _qmul(change, last[curve])", "nxt[curve] = last[curve]", (FLIPS,)),
    M("flips-line-past-a-record-lost-before", "mocapd/pipeline/frames.py",
      "out[by_p] = 1.5 * prev[by_p] - 0.5 * third[by_p]", "out[by_p] = np.nan", (FLIPS,)),
    # --- gaps ------------------------------------------------------------------------------
    M("gaps-lost-counter", "mocapd/pipeline/gaps.py",
      'self.stats["lost"] += int(np.count_nonzero(s == _LOST))',
      'self.stats["lost"] += 0', (GOLDEN,)),
    M("gaps-filled-counter", "mocapd/pipeline/gaps.py",
      'self.stats["filled"] += int(np.count_nonzero(s == _FILLED))',
      'self.stats["filled"] += 0', (GOLDEN,)),
    M("gaps-max-gap-off-by-one-fillable", "mocapd/pipeline/gaps.py",
      "return gap.hi - gap.lo <= self.s.max_gap_frames and",
      "return gap.hi - gap.lo < self.s.max_gap_frames and", (GAPS, GOLDEN)),
    M("gaps-max-gap-off-by-one-settle", "mocapd/pipeline/gaps.py",
      "if gap.hi - gap.lo > self.s.max_gap_frames or (final and not gap.closed):",
      "if gap.hi - gap.lo >= self.s.max_gap_frames or (final and not gap.closed):",
      (GAPS, GOLDEN)),
    M("gaps-max-gap-off-by-one-wait", "mocapd/pipeline/gaps.py",
      "if hi - first > self.s.max_gap_frames:", "if hi - first >= self.s.max_gap_frames:",
      (GAPS, GOLDEN)),
    # --- wire ------------------------------------------------------------------------------
    M("wire-rounding", "mocapd/pipeline/wire.py", "np.rint(y, out=y)", "np.floor(y, out=y)",
      (GOLDEN, WIRE)),
    M("wire-negative-zero", "mocapd/pipeline/wire.py", "neg = y < 0  #", "neg = y <= 0  #",
      (WIRE, GOLDEN)),
    M("wire-metre-decimals", "mocapd/pipeline/wire.py", '"mm": 3, "m": 6}', '"mm": 3, "m": 5}',
      (LIBERTY_UNITS + "[m]",)),
    M("wire-mm-decimals", "mocapd/pipeline/wire.py", '"mm": 3, "m": 6}', '"mm": 2, "m": 6}',
      (GOLDEN,)),
    M("wire-euler-decimals", "mocapd/pipeline/wire.py", "EULER_DECIMALS = 4", "EULER_DECIMALS = 3",
      (GOLDEN,)),
    M("wire-quat-decimals", "mocapd/pipeline/wire.py", "QUAT_DECIMALS = 6", "QUAT_DECIMALS = 5",
      (GOLDEN,)),
    # --- MQTT sink -------------------------------------------------------------------------
    M("sink-will-not-retained", "mocapd/live/mqtt_sink.py",
      'will=aiomqtt.Will(self.status_topic, b"offline", qos=1, retain=True)',
      'will=aiomqtt.Will(self.status_topic, b"offline", qos=1, retain=False)', (RETAINED,)),
    M("sink-online-not-retained", "mocapd/live/mqtt_sink.py",
      'await client.publish(self.status_topic, b"online", qos=1, retain=True)',
      'await client.publish(self.status_topic, b"online", qos=1, retain=False)', (RETAINED,)),
    M("sink-offline-not-retained", "mocapd/live/mqtt_sink.py",
      'await client.publish(self.status_topic, b"offline", qos=1, retain=True)',
      'await client.publish(self.status_topic, b"offline", qos=1, retain=False)', (RETAINED,)),
    M("sink-device-not-retained", "mocapd/live/mqtt_sink.py",
      "await client.publish(self.device_topic, self._device_state, qos=1, retain=True)",
      "await client.publish(self.device_topic, self._device_state, qos=1, retain=False)",
      (RETAINED,)),
    M("sink-frames-qos", "mocapd/live/mqtt_sink.py",
      "await client.publish(self.frames_topic, items[0].payload, qos=qos)",
      "await client.publish(self.frames_topic, items[0].payload, qos=0)", (SINK,)),
    # --- gap filling: the choices by the samples left out ----------------------------------
    M("interp-positions-choice-inverted", "mocapd/interp/segment.py",
      "lo.summed(lo.at_frames(spline) - left, scored) < lo.summed(cubic - left, scored)",
      "lo.summed(lo.at_frames(spline) - left, scored) > lo.summed(cubic - left, scored)",
      (SPLINE_POSITIONS,)),
    M("interp-rotations-choice-inverted", "mocapd/interp/segment.py",
      "(on_spline < lo.summed(built - lo.left(s.A[g]), scored))",
      "(on_spline > lo.summed(built - lo.left(s.A[g]), scored))",
      (SPLINE_ROTATIONS,)),
    M("interp-roots-rotations-not-asked", "mocapd/interp/segment.py",
      "asked = (smooth | (within & loose)) & ~taken", "asked = within & loose & ~taken",
      (SPLINE_ROTATIONS,)),
]  # fmt: skip

EQUIVALENT: dict[str, str] = {}
"""Survivors that change nothing observable, each with the reason (none known)."""


def copy_tree(dest: Path) -> None:
    """The working tree as it is (built extension included), without .git and the venv."""
    ignore = shutil.ignore_patterns(".git", ".venv", "__pycache__", "*.egg-info", ".*_cache")
    shutil.copytree(REPO, dest, ignore=ignore, dirs_exist_ok=True)


def run_tests(tree: Path, tests: tuple[str, ...], timeout: float) -> tuple[str, float, str]:
    """(outcome, seconds, last lines): outcome killed / survived / timeout / error."""
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONDONTWRITEBYTECODE": "1"}
    cmd = ["nice", "-n", "10", sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider"]
    start = time.monotonic()
    try:
        r = subprocess.run(
            [*cmd, *tests], cwd=tree, env=env, capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        return "timeout", time.monotonic() - start, ""
    tail = "\n".join(r.stdout.strip().splitlines()[-3:])
    outcome = {0: "survived", 1: "killed"}.get(r.returncode, "error")
    return outcome, time.monotonic() - start, tail


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("-k", action="append", default=[], help="only mutants whose id contains this")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per mutant (300)")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--baseline", action="store_true", help="first run each test set unmutated")
    args = ap.parse_args()
    chosen = [m for m in MUTANTS if not args.k or any(k in m.id for k in args.k)]
    if args.list:
        for m in chosen:
            print(f"{m.id:40s} {m.file}  {' '.join(m.tests)}")
        return 0
    results: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="mocapd-mutate-") as tmp:
        tree = Path(tmp)
        copy_tree(tree)
        if args.baseline:
            for tests in dict.fromkeys(m.tests for m in chosen):
                outcome, secs, tail = run_tests(tree, tests, args.timeout)
                print(f"baseline {outcome:9s} {secs:6.1f}s {' '.join(tests)}", flush=True)
                if outcome != "survived":
                    print(tail)
                    return 1
        for m in chosen:
            path = tree / m.file
            original = path.read_text()
            if original.count(m.old) != 1:
                results[m.id] = "not applicable"
                print(f"{m.id:40s} NOT APPLICABLE: old text found {original.count(m.old)} "
                      f"times in {m.file}", flush=True)  # fmt: skip
                continue
            path.write_text(original.replace(m.old, m.new))
            try:
                outcome, secs, tail = run_tests(tree, m.tests, args.timeout)
            finally:
                path.write_text(original)
            results[m.id] = outcome
            note = f"  (equivalent: {EQUIVALENT[m.id]})" if m.id in EQUIVALENT else ""
            print(f"{m.id:40s} {outcome:9s} {secs:6.1f}s{note}", flush=True)
            if outcome == "error":
                print("    " + tail.replace("\n", "\n    "))
    applied = [k for k, v in results.items() if v != "not applicable"]
    killed = [k for k in applied if results[k] in ("killed", "timeout", "error")]
    survivors = [k for k in applied if results[k] == "survived"]
    equivalent = [k for k in survivors if k in EQUIVALENT]
    scored = len(applied) - len(equivalent)
    rate = 100.0 * len(killed) / scored if scored else 100.0
    print(f"\n{len(killed)} of {scored} non-equivalent mutants killed: {rate:.1f} %"
          f" ({len(equivalent)} equivalent, {len(applied)} applied of {len(chosen)})")  # fmt: skip
    for k in survivors:
        print(f"  survived: {k}" + (f" (equivalent: {EQUIVALENT[k]})" if k in EQUIVALENT else ""))
    if len(applied) < len(chosen):
        print("some mutants are not applicable: update their text in scripts/mutate.py")
        return 2
    return 0 if rate >= 95.0 else 1


if __name__ == "__main__":
    sys.exit(main())
