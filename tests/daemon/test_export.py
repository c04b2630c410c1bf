"""``mocapd export``: a run with fills, lost spans and corrections, written as CSV, TRC and C3D
through the real command and read back with each format's own reader (the csv module, a TRC
parser written here after OpenSim's documented layout, ezc3d); values and states compared with
the JSONL read by the json module alone."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
GOLDEN = REPO / "tests" / "golden"
RUN = GOLDEN / "liberty-3st-predict.jsonl"
"""Predict mode: 384 frames, fills, lost spans, and corrections that replace predictions."""
CONFIG = GOLDEN / "liberty-3st-predict.yaml"
IDS = (1, 2, 3)


def mocapd(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "mocapd", *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )


def expected(path: Path = RUN) -> list[dict[str, Any]]:
    """The frames of a JSONL run as they finally stand: a correction replaces its frame."""
    frames: list[dict[str, Any]] = []
    where: dict[int, int] = {}
    for line in path.read_text().splitlines():
        f = json.loads(line)
        if f.get("correction"):
            frames[where[f["seq"]]] = f
        else:
            where[f["seq"]] = len(frames)
            frames.append(f)
    return frames


def test_the_run_has_what_an_export_must_keep() -> None:
    lines = RUN.read_text().splitlines()
    frames = expected()
    assert len(frames) == 384 and len(lines) > len(frames)  # corrections
    states = {e["state"] for f in frames for e in f["stations"]}
    assert {"measured", "filled", "lost"} <= states


def test_csv_has_every_value_and_state(tmp_path: Path) -> None:
    out = tmp_path / "run.csv"
    r = mocapd("export", str(RUN), "-o", str(out), "-c", str(CONFIG))
    assert r.returncode == 0, r.stderr
    with out.open(newline="") as f:
        rows = list(csv.DictReader(f))
    frames = expected()
    assert len(rows) == len(frames)
    for row, frame in zip(rows, frames, strict=True):
        assert int(row["seq"]) == frame["seq"] and float(row["time_s"]) == frame["time"]
        for e in frame["stations"]:
            s = f"S{e['id']}"
            assert row[f"{s}_state"] == e["state"]
            assert row[f"{s}_reason"] == e.get("reason", "")
            cells = [f"{s}_x_cm", f"{s}_y_cm", f"{s}_z_cm"]
            cells += [f"{s}_azimuth_deg", f"{s}_elevation_deg", f"{s}_roll_deg"]
            cells += [f"{s}_qw", f"{s}_qx", f"{s}_qy", f"{s}_qz"]
            if e["state"] == "lost":
                assert all(row[c] == "" for c in cells)
            else:
                assert [float(row[c]) for c in cells] == [*e["pos"], *e["euler"], *e["quat"]]


def read_trc(path: Path) -> dict[str, Any]:
    """A TRC file after OpenSim's documented layout ("Marker (.trc) Files"): line 1 the path
    type, line 2 the names of line 3's values (DataRate ... Units ...), line 4 ``Frame#``,
    ``Time`` and each marker name over its three columns, line 5 ``X1 Y1 Z1 ...``, then the
    rows (``Frame#``, ``Time``, coordinates; tab separated; an empty cell is missing)."""
    lines = path.read_text().split("\n")
    assert lines[0].split("\t")[:3] == ["PathFileType", "4", "(X/Y/Z)"]
    facts = dict(zip(lines[1].split("\t"), lines[2].split("\t"), strict=True))
    names = [x for x in lines[3].split("\t")[2:] if x]
    axes = lines[4].split("\t")[2:]
    assert axes == [f"{a}{k}" for k in range(1, len(names) + 1) for a in "XYZ"]
    rows = [ln.split("\t") for ln in lines[5:] if ln.strip()]
    return {"facts": facts, "names": names, "rows": rows}


def test_trc_reads_back_with_lost_values_blank(tmp_path: Path) -> None:
    out = tmp_path / "run.trc"
    r = mocapd("export", str(RUN), "-o", str(out), "-c", str(CONFIG))
    assert r.returncode == 0, r.stderr
    trc = read_trc(out)
    frames = expected()
    facts = trc["facts"]
    assert (float(facts["DataRate"]), facts["Units"]) == (240.0, "cm")
    assert int(facts["NumFrames"]) == len(frames) and int(facts["NumMarkers"]) == 3
    assert trc["names"] == ["S1", "S2", "S3"]
    for n, (row, frame) in enumerate(zip(trc["rows"], frames, strict=True), 1):
        assert len(row) == 2 + 3 * 3
        assert int(row[0]) == n and float(row[1]) == frame["time"]
        for j, e in enumerate(frame["stations"]):
            cells = row[2 + 3 * j : 5 + 3 * j]
            if e["state"] == "lost":
                assert cells == ["", "", ""]
            else:
                assert [float(c) for c in cells] == e["pos"]


def quat_matrix(q: list[float]) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z), written out from its definition."""
    w, x, y, z = q
    return np.array(
        [
            [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
        ]
    )


def test_c3d_opens_in_ezc3d_with_rate_labels_units_residuals_and_rotations(
    tmp_path: Path,
) -> None:
    ezc3d = pytest.importorskip("ezc3d", reason="C3D needs the `export` extra (ezc3d)")
    out = tmp_path / "run.c3d"
    r = mocapd("export", str(RUN), "-o", str(out), "-c", str(CONFIG))
    assert r.returncode == 0, r.stderr
    c3d = ezc3d.c3d(str(out))
    point = c3d["parameters"]["POINT"]
    assert point["RATE"]["value"][0] == 240.0
    assert point["LABELS"]["value"] == ["S1", "S2", "S3"]
    assert point["UNITS"]["value"] == ["cm"]
    points = c3d["data"]["points"]
    residuals = c3d["data"]["meta_points"]["residuals"][0]
    rotations = c3d["data"]["rotations"]
    frames = expected()
    assert points.shape == (4, 3, len(frames)) and rotations.shape == (4, 4, 3, len(frames))
    for i, frame in enumerate(frames):
        for j, e in enumerate(frame["stations"]):
            if e["state"] == "lost":
                assert residuals[j, i] == -1 and np.isnan(points[:3, j, i]).all()
                assert np.isnan(rotations[:, :, j, i]).all()
                continue
            want = {"measured": lambda x: x > 0, "filled": lambda x: x == 0}
            want["predicted"] = want["filled"]
            assert want[e["state"]](residuals[j, i]), (i, j, e["state"], residuals[j, i])
            # C3D stores 32-bit floats: the published value, so rounded.
            assert list(points[:3, j, i]) == [float(np.float32(v)) for v in e["pos"]]
            assert np.allclose(rotations[:3, :3, j, i], quat_matrix(e["quat"]), atol=2e-6)
            assert list(rotations[:3, 3, j, i]) == [float(np.float32(v)) for v in e["pos"]]


def test_a_capture_exports_as_its_replay_does(tmp_path: Path) -> None:
    """A capture in, with its configuration: the frames of its replay (the golden JSONL)."""
    case = "liberty-3st-hold"
    from_capture = tmp_path / "capture.csv"
    from_jsonl = tmp_path / "jsonl.csv"
    cfg = str(GOLDEN / f"{case}.yaml")
    r = mocapd("export", str(GOLDEN / f"{case}.mocap"), "-o", str(from_capture), "-c", cfg)
    assert r.returncode == 0, r.stderr
    r = mocapd("export", str(GOLDEN / f"{case}.jsonl"), "-o", str(from_jsonl), "-c", cfg)
    assert r.returncode == 0, r.stderr
    assert from_capture.read_text() == from_jsonl.read_text()
    assert "export: 384 frames of 3 stations at 240 Hz in cm" in r.stderr


def test_a_jsonl_run_without_units_is_refused_and_units_can_be_given(tmp_path: Path) -> None:
    out = tmp_path / "run.trc"
    r = mocapd("export", str(RUN), "-o", str(out))
    assert r.returncode == 2 and "does not say its units" in r.stderr
    assert not out.exists()
    r = mocapd("export", str(RUN), "-o", str(out), "--units", "mm")
    assert r.returncode == 0, r.stderr
    facts = read_trc(out)["facts"]
    assert facts["Units"] == "mm"
    # Without a configuration the rate comes from the frames' times (whole-ms device clock).
    assert math.isclose(float(facts["DataRate"]), 240.0, rel_tol=1e-3)


def test_bad_inputs_are_named(tmp_path: Path) -> None:
    r = mocapd("export", str(RUN), "-o", str(tmp_path / "run.xlsx"), "--units", "cm")
    assert r.returncode == 2 and "run.xlsx" in r.stderr
    broken = tmp_path / "broken.jsonl"
    broken.write_text(RUN.read_text().splitlines()[0] + "\n{not a frame\n")
    r = mocapd("export", str(broken), "-o", str(tmp_path / "b.csv"), "--units", "cm")
    assert r.returncode == 1 and f"{broken}:2:" in r.stderr
    flock = tmp_path / "flock.yaml"
    flock.write_text("tracker: {driver: flock, rate_hz: 100, stations: [1, 2, 3]}\n")
    capture = GOLDEN / "liberty-3st-hold.mocap"
    r = mocapd("export", str(capture), "-o", str(tmp_path / "c.csv"), "-c", str(flock))
    assert r.returncode == 2 and "tracker.driver" in r.stderr


def test_an_mcap_capture_exports_with_the_configuration_it_carries(tmp_path: Path) -> None:
    """The golden capture's chunks written as MCAP with the configuration in its metadata:
    no ``-c`` needed, the same file as the export of the golden run."""
    from mocapd.drivers.capture import open_capture
    from mocapd.drivers.mcap_capture import McapCaptureWriter

    case = "liberty-3st-hold"
    cfg = GOLDEN / f"{case}.yaml"
    mcap = tmp_path / "golden.mcap"
    chunks = open_capture(GOLDEN / f"{case}.mocap", raw_rate_hz=1, raw_frame_bytes=1).chunks
    header = {"driver": "liberty"}
    with McapCaptureWriter(
        mcap, header, config_text=cfg.read_text(), t0_monotonic=100.0, t0_wall_ns=10**18
    ) as w:
        w.event(chunks[0][0], "setup")
        w.event(chunks[0][0], "streaming")
        for t, _, data in chunks:
            w.received(t, data)
    from_mcap, from_jsonl = tmp_path / "mcap.csv", tmp_path / "jsonl.csv"
    r = mocapd("export", str(mcap), "-o", str(from_mcap))
    assert r.returncode == 0, r.stderr
    r = mocapd("export", str(GOLDEN / f"{case}.jsonl"), "-o", str(from_jsonl), "-c", str(cfg))
    assert r.returncode == 0, r.stderr
    assert from_mcap.read_text() == from_jsonl.read_text()
