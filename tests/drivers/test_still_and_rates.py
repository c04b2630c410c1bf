"""A sensor at rest is measured on every driver and unit, and a device's own rate is the
default: checked against what the emulator was told to play and its fault log."""

from __future__ import annotations

from pathlib import Path

import pytest

from mocapd.drivers.base import DeviceSettings
from mocapd.drivers.registry import get_driver
from mocapd.emulator.motion import Motion, generated_arm, load_motion
from tests.drivers.emulated import Played, config_text, play, still

DRIVERS = {
    # driver: (stations, extra tracker settings, resolution-scale noise in cm)
    "liberty": ((1, 2), ", output: [2, 4, 8, 9, 1]", 1e-7),
    "patriot": ((1, 2), ", output: [2, 4, 1]", 1e-7),
    "fastrak": ((1, 2), "", 1e-4),
    "flock": ((1, 2), "", 1e-4),
}
FRAMES = 300


@pytest.mark.parametrize("batch", [False, True], ids=["live", "replay"])
@pytest.mark.parametrize("noise", [False, True], ids=["exact", "noise"])
@pytest.mark.parametrize("units", ["cm", "in"])
@pytest.mark.parametrize("driver", sorted(DRIVERS))
def test_a_still_sensor_is_measured_while_a_moving_one_gets_its_dropouts_filled(
    driver: str, units: str, noise: bool, batch: bool
) -> None:
    stations, extra, noise_cm = DRIVERS[driver]
    cfg = config_text(driver, stations, units, extra)
    rate = get_driver(driver).rate_hz(DeviceSettings(stations=stations))
    motion = still(generated_arm(seconds=FRAMES / rate + 2, rate_hz=rate, n_stations=2, seed=3),
                   0, noise_cm if noise else 0.0)  # fmt: skip
    # Station 2 moves and loses records now and then: those are filled, nothing else.
    out = play(cfg, motion, FRAMES, faults=("drop_records=40-42,120,200-203:2",), batch=batch)
    first = out.frames[0].seq
    assert out.seqs == list(range(first, first + FRAMES)), "each frame once, in order"
    dropped = {(f["frame"], s) for f in out.faults for s in f["stations"]}
    assert dropped == {(k, 2) for k in (40, 41, 42, 120, 200, 201, 202, 203)}
    for i, frame in enumerate(out.frames):
        e1, e2 = frame.stations
        assert e1.state == "measured", (i, e1)
        assert e2.state == ("filled" if (i, 2) in dropped else "measured"), (i, e2)
    assert out.stats["stale"] == 0
    # Without the moving station's drops nothing waits in hold mode: every frame goes out
    # as it completes.
    clean = play(cfg, motion, FRAMES, batch=batch)
    assert all(e.state == "measured" for f in clean.frames for e in f.stations)
    if not batch:
        assert clean.stats["held_frames"] == 0


@pytest.mark.parametrize("n_stations", [1, 2, 3, 4])
def test_fastrak_default_rate_suits_any_station_count(n_stations: int) -> None:
    stations = tuple(range(1, n_stations + 1))
    rate = 120.0 / n_stations
    motion = generated_arm(seconds=12.0, rate_hz=rate, n_stations=n_stations, seed=1)
    out = play(config_text("fastrak", stations), motion, 8 * round(rate))
    assert out.seqs == list(range(len(out.seqs)))
    assert all(e.state == "measured" for f in out.frames for e in f.stations)
    assert out.stats["rate_contradicted"] == 0
    assert out.stats["rate_seen_hz"] == pytest.approx(rate, rel=0.02)


def test_a_configured_rate_the_stream_contradicts_is_reported() -> None:
    motion = generated_arm(seconds=12.0, rate_hz=40.0, n_stations=3, seed=1)
    cfg = config_text("fastrak", (1, 2, 3), extra_tracker=", rate_hz: 120")
    out = play(cfg, motion, 320)
    assert out.stats["rate_contradicted"] > 0
    assert out.stats["rate_seen_hz"] == pytest.approx(40.0, rel=0.05)


def _real_recordings(shared: Path) -> list[Path]:
    folder = shared / "fastrak-wrist" / "pick_and_place"
    return [
        shared / "ktk" / "tennis_serve_right_arm_1.csv",
        shared / "ktk" / "tennis_serve_left_arm_1.csv",
        shared / "cmu-bvh" / "131_01.bvh",
        *sorted(folder.glob("*.traj"))[::10],
        folder / "user1_spray_can1.traj",  # its last frame 17 cm from where its past puts it
    ]


def _play_real(path: Path, driver: str, faults: tuple[str, ...] = ()) -> tuple[Motion, Played]:
    """A real recording played once at its own rate by ``driver`` (LIBERTY: its first three
    sensors, with counter and timestamp; FASTRAK: the first), in cm, with ``faults``."""
    motion = load_motion(path)
    n_st = min(len(motion.stations), 3 if driver == "liberty" else 1)
    stations = tuple(range(1, n_st + 1))
    extra = f", rate_hz: {motion.rate_hz:g}"
    if driver == "liberty":
        extra += ", output: [2, 4, 8, 9, 1]"
    out = play(config_text(driver, stations, "cm", extra), motion, motion.n_frames,
               faults=faults, rate_hz=motion.rate_hz, loop=False)  # fmt: skip
    return motion, out


@pytest.mark.parametrize("driver", ["liberty", "fastrak"])
def test_real_recordings_played_clean_are_measured_throughout(
    shared_data: Path, driver: str
) -> None:
    """The tennis serve (13 m/s, 50 Hz), the CMU walk and FASTRAK recordings (with their
    jumps and repeats), played at their own rates: no entry taken as corrupt or implausible."""
    for path in _real_recordings(shared_data):
        motion, out = _play_real(path, driver)
        assert len(out.frames) > motion.n_frames // 2
        odd = [(f.seq, e.id, e.state, e.reason) for f in out.frames for e in f.stations
               if e.state != "measured"]  # fmt: skip
        assert not odd, (path.name, odd[:5])
        assert out.stats["glitch"] == 0 and out.stats["corrupt"] == 0, path.name


@pytest.mark.parametrize("driver", ["liberty", "fastrak"])
def test_real_recordings_with_records_dropped_lose_only_those(
    shared_data: Path, driver: str
) -> None:
    """The same recordings with 3 % of their records dropped on the line (no byte damaged):
    the records next to a lost one are judged by the line through the two of the three
    before them that came, and none of them is taken as corrupt; the entries not measured
    are those dropped."""
    for path in _real_recordings(shared_data):
        _, out = _play_real(path, driver, ("drop_record=0.03",))
        assert out.faults, path.name
        assert out.stats["corrupt"] == 0 and out.stats["glitch"] == 0, path.name
        odd = [(f.seq, e.id, e.reason) for f in out.frames for e in f.stations
               if e.state != "measured" and e.reason != "dropped"]  # fmt: skip
        assert not odd, (path.name, odd[:5])
