"""Published units against exact constants: the emulated device plays the seeded motion (cm),
``mocapd run`` publishes it in the configured unit, and every measured value must be the true
one divided by the unit's exact length (1 in = 2.54 cm, 1 mm = 0.1 cm, 1 m = 100 cm).

Two ways a length changes unit on its way: a LIBERTY set to inches converts on the device
(the emulator's side), one set to cm is scaled by mocapd for mm and m; the Flock of Birds always
reports inches (14-bit words of its full scale), which mocapd turns into cm. A wrong inch on
either side (2.5 cm, say: 1.6 % or about 0.5 cm here) is far outside the tolerances below.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import truth
from livekit import Emulator, Proc, write_config
from numpy.typing import NDArray

from mocapd.pipeline.wire import Frame, decode

FloatArray = NDArray[np.float64]

FLOCK_FULL_SCALE_IN = 36
FLOCK_STEP_CM = FLOCK_FULL_SCALE_IN * 2.54 / 8192
"""One step of the Flock's 14-bit position words at 36 in full scale: 0.011 cm (the 16-bit
value rounded, its 2 low bits dropped: within one step of the truth)."""
FLOCK_STEP_DEG = 180 / 8192
"""One step of its 14-bit angle words: 0.022 degrees."""


def run_jsonl(spawn: Callable[..., Proc], cfg: Path) -> list[Frame]:
    """What ``mocapd run`` writes to stdout for a second of streaming (no broker)."""
    p = spawn("run", "-c", str(cfg), "--duration", "1.0")
    assert p.wait(60) == 0, p.stderr
    frames = [decode(line) for line in p.lines]
    assert len(frames) > 50, p.stderr
    return frames


def motion_index(
    frame: Frame, positions_cm: FloatArray, scale: float, near: int | None = None
) -> int:
    """The motion sample a frame shows: the pose nearest its measured positions (the motion
    never returns to a pose within the tolerances here). ``near``: search only within 10
    frames of it. A LIBERTY's counter says this exactly; a Flock's frames carry no counter,
    and on a loaded machine its timing model may take a late frame for a dropped one, which
    moves ``seq`` against the motion without changing any value."""
    cols = [j for j, e in enumerate(frame.stations) if e.state == "measured"]
    pub = np.array([frame.stations[j].pos for j in cols], dtype=float) * scale
    lo = 0 if near is None else max(0, near - 10)
    hi = len(positions_cm) if near is None else near + 11
    err = np.abs(positions_cm[lo:hi, cols] - pub[None]).max(axis=(1, 2))
    return lo + int(np.argmin(err))


def check(
    frames: list[Frame],
    emu: Emulator,
    unit: str,
    pos_tol: Callable[[FloatArray], FloatArray],
    deg_tol: float | None,
    sent: Callable[[FloatArray], FloatArray] = lambda x: x,
    counter: bool = True,
) -> int:
    """Every measured entry against the truth in ``unit``; returns how many were checked.
    The line is clean: no entry may be taken for corrupt."""
    corrupt = [(f.seq, e) for f in frames for e in f.stations if e.reason == "corrupt"]
    assert not corrupt, corrupt[:3]
    positions, rotations = truth.arm_truth(
        emu.duration + 1.0, emu.rate, len(emu.stations), emu.seed
    )
    per = truth.CM_PER_UNIT_EXACT[unit]
    offset = motion_index(frames[0], positions, per) - frames[0].seq
    n = 0
    for f in frames:
        if not any(e.state == "measured" for e in f.stations):
            continue
        if not counter:
            offset = motion_index(f, positions, per, near=f.seq + offset) - f.seq
        for j, e in enumerate(f.stations):
            if e.state != "measured":
                continue
            assert e.pos is not None and e.euler is not None
            want = sent(positions[f.seq + offset, j]) / per
            assert np.all(np.abs(np.subtract(e.pos, want)) <= pos_tol(want)), (f.seq, e, want)
            eul = truth.euler_from_matrix(rotations[f.seq + offset, j])
            tol = truth.wire_tolerance(eul, truth.ANGLE_DECIMALS) if deg_tol is None else deg_tol
            assert np.all(np.abs(truth.angle_diff_deg(e.euler, eul)) <= tol), (f.seq, e, eul)
            n += 1
    return n


@pytest.mark.parametrize("unit", ["in", "mm", "m", "cm"])
def test_liberty_publishes_the_true_motion_in_the_configured_unit(
    tmp_path: Path, spawn: Callable[..., Proc], unit: str
) -> None:
    emu = Emulator(tmp_path)
    cfg = write_config(tmp_path / "run.yaml", emu.link)
    cfg.write_text(cfg.read_text().replace("units: cm", f"units: {unit}"))
    frames = run_jsonl(spawn, cfg)
    emu.close()
    d = truth.POSITION_DECIMALS[unit]
    # The LIBERTY sends float32 in its own unit (inches or cm): the float32 of the true value.
    # In inches the device divides; in mm and m mocapd scales the device's cm.
    device_unit = "in" if unit == "in" else "cm"
    k = truth.CM_PER_UNIT_EXACT[device_unit]

    def sent(cm: FloatArray) -> FloatArray:
        return truth.float32(cm / k) * k

    n = check(frames, emu, unit, lambda v: truth.wire_tolerance(v, d), None, sent)
    assert n > 150


def test_flock_inches_become_true_centimetres(tmp_path: Path, spawn: Callable[..., Proc]) -> None:
    emu = Emulator(tmp_path, driver="flock", rate=100.0)
    cfg = tmp_path / "flock.yaml"
    cfg.write_text(
        f"tracker: {{name: flock, driver: flock, port: {emu.link}, units: cm, stations: [1, 2, 3],"
        f" full_scale_in: {FLOCK_FULL_SCALE_IN}}}\n"
        "skeleton: {2: 1, 3: 2}\n"
    )
    frames = run_jsonl(spawn, cfg)
    emu.close()
    n = check(
        frames,
        emu,
        "cm",
        lambda v: np.full_like(v, FLOCK_STEP_CM + 0.5e-4),
        FLOCK_STEP_DEG + 0.5e-4,
        counter=False,
    )
    assert n > 100
