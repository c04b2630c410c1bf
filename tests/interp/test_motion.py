"""Motion sources (mocapd/emulator/motion.py): the files the emulator plays and the benchmarks
fill, and the generated motion every always-run test uses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mocapd.emulator.motion import MotionError, generated_arm, load_motion
from mocapd.interp import euler_to_matrix


def _write_csv(path: Path, motion_rows: list[str], meta: str = "") -> Path:
    path.write_text(meta + "frame,station,x,y,z,az,el,roll\n" + "\n".join(motion_rows) + "\n")
    return path


def test_generated_arm_has_constant_segments_and_moves() -> None:
    m = generated_arm(seconds=2.0, rate_hz=100.0, n_stations=7, seed=4)
    assert m.positions.shape == (200, 7, 3) and m.rotations.shape == (200, 7, 3, 3)
    assert m.parents == {2: 1, 3: 2, 4: 1, 5: 1, 6: 2, 7: 2}
    for child, parent in m.parents.items():
        c, p = child - 1, parent - 1
        seg = m.positions[:, c] - m.positions[:, p]
        L = np.linalg.norm(seg, axis=-1)
        np.testing.assert_allclose(L, L[0], rtol=1e-12)
        # Ax of the child along its segment; the segment turns in the parent's frame
        np.testing.assert_allclose(
            np.einsum("fi,fi->f", m.rotations[:, c, :, 0], seg), L, rtol=1e-12
        )
        local = np.einsum("fji,fj->fi", m.rotations[:, p], seg) / L[:, None]
        assert np.degrees(np.arccos(np.clip(local @ local[0], -1, 1))).max() > 10
    np.testing.assert_allclose(
        np.swapaxes(m.rotations, -1, -2) @ m.rotations,
        np.broadcast_to(np.eye(3), m.rotations.shape),
        atol=1e-12,
    )
    again = generated_arm(seconds=2.0, rate_hz=100.0, n_stations=7, seed=4)
    np.testing.assert_array_equal(again.positions, m.positions)
    assert not np.array_equal(generated_arm(2.0, 100.0, 7, seed=5).positions, m.positions)


def test_csv_round_trip(tmp_path: Path) -> None:
    m = generated_arm(seconds=0.1, rate_hz=100.0, n_stations=2)
    e = m.euler_deg()
    rows = [
        f"{f},{s},{','.join(repr(float(v)) for v in (*m.positions[f, i], *e[f, i]))}"
        for f in range(m.n_frames)
        for i, s in enumerate(m.stations)
    ]
    got = load_motion(_write_csv(tmp_path / "m.csv", rows, "# rate_hz: 100\n# parents: 2=1\n"))
    assert got.rate_hz == 100.0 and got.stations == (1, 2) and got.parents == {2: 1}
    np.testing.assert_allclose(got.positions, m.positions, atol=1e-12)
    np.testing.assert_allclose(got.rotations, m.rotations, atol=1e-12)
    np.testing.assert_allclose(got.euler_deg(), e, atol=1e-9)


def test_jsonl_reads_euler_or_quat_and_skips_other_messages(tmp_path: Path) -> None:
    lines = [
        json.dumps({"kind": "status", "note": "not a frame"}),
        json.dumps(
            {
                "time": 0.0,
                "seq": 1,
                "stations": [
                    {"id": 1, "pos": [1, 2, 3], "euler": [90, 0, 0], "flags": ["measured"]},
                    {"id": 2, "pos": [4, 5, 6], "euler": [0, 0, 0], "parent": 1},
                ],
            }
        ),
        json.dumps(
            {
                "time": 0.01,
                "stations": [
                    {"id": 1, "pos": [1, 2, 3.5], "euler": [90, 0, 0]},
                    {"id": 2, "pos": [4, 5, 6], "euler": [0, 45, 0], "parent": 1},
                ],
            }
        ),
    ]
    p = tmp_path / "out.jsonl"
    p.write_text("\n".join(lines) + "\n")
    m = load_motion(p)
    assert m.rate_hz == pytest.approx(100.0) and m.parents == {2: 1} and m.n_frames == 2
    np.testing.assert_allclose(m.rotations[1, 1], euler_to_matrix(np.array([0, 45.0, 0])))
    q = tmp_path / "q.jsonl"
    q.write_text(
        "\n".join(
            json.dumps(
                {
                    "time": t,
                    "stations": [
                        {"id": 3, "pos": [0, 0, 0], "quat": [np.cos(0.25), 0, 0, np.sin(0.25)]}
                    ],
                }
            )
            for t in (0.0, 0.5)
        )
    )
    mq = load_motion(q)
    np.testing.assert_allclose(mq.euler_deg()[0, 0], [np.degrees(0.5), 0, 0], atol=1e-9)
    assert mq.rate_hz == 2.0


def test_traj_reads_matrices_in_metres(tmp_path: Path) -> None:
    R = euler_to_matrix(np.array([30.0, 10.0, -20.0]))
    block = "\n".join(" ".join(f"{v:.6g}" for v in (*R[i], [1.2, 0.8, 2.2][i])) for i in range(3))
    p = tmp_path / "a.traj"
    p.write_text((block + "\n0 0 0 1\n\n") * 3)
    m = load_motion(p)
    assert m.rate_hz == 100.0 and m.stations == (1,) and m.parents == {}
    np.testing.assert_allclose(m.positions[:, 0], [[120.0, 80.0, 220.0]] * 3)
    np.testing.assert_allclose(m.rotations[0, 0], R, atol=1e-5)
    Rm = m.rotations[0, 0]
    np.testing.assert_allclose(Rm.T @ Rm, np.eye(3), atol=1e-12)


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("a.xyz", "", "unknown motion format '.xyz'"),
        ("b.csv", "frame,station,x\n", "header 'frame,station,x'"),
        (
            "c.csv",
            "frame,station,x,y,z,az,el,roll\n0,1,1,2,3,0,0,0\n0,1,1,2,3,0,0,0\n",
            "c.csv:3: frame 0 station 1 repeated",
        ),
        (
            "d.csv",
            "frame,station,x,y,z,az,el,roll\n0,1,1,2,3,0,0,0\n0,2,1,2,3,0,0,0\n1,1,1,2,3,0,0,0\n",
            "frame 1 has no station 2",
        ),
        (
            "e.csv",
            "frame,station,x,y,z,az,el,roll\n0,1,1,2,3,0,0,0\n2,1,1,2,3,0,0,0\n",
            "not consecutive",
        ),
        ("f.csv", "frame,station,x,y,z,az,el,roll\n0,1,1,2,x,0,0,0\n", "could not convert"),
        ("g.traj", "1 2 3\n", "3 numbers is not a whole number of 4x4 matrices"),
        (
            "h.jsonl",
            '{"time": 0, "stations": [{"id": 1, "pos": [0, 0, 0]}]}\n',
            "h.jsonl:1: station 1 has no pose",
        ),
        ("i.jsonl", "{not json\n", "i.jsonl:1:"),
        (
            "j.bvh",
            "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 0\n}\nMOTION\nFrames: 1\n"
            "Frame Time: 0.01\n\n",
            "no joint(s) RightShoulder",
        ),
    ],
)
def test_errors_name_file_and_problem(tmp_path: Path, name: str, text: str, message: str) -> None:
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(MotionError) as e:
        load_motion(p)
    assert name in str(e.value) and message in str(e.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(MotionError, match=r"nope\.csv"):
        load_motion(tmp_path / "nope.csv")


def test_cmu_bvh_arm_chain(shared_data: Path) -> None:
    m = load_motion(shared_data / "cmu-bvh" / "131_01.bvh")
    assert m.n_frames == 994 and m.stations == (1, 2, 3) and m.parents == {2: 1, 3: 2}
    assert m.rate_hz == pytest.approx(120.0, rel=1e-4)
    upper = np.linalg.norm(m.positions[:, 1] - m.positions[:, 0], axis=-1)
    fore = np.linalg.norm(m.positions[:, 2] - m.positions[:, 1], axis=-1)
    # the BVH offsets: RightElbow 4.46073, RightWrist 3.44416 units of 5.644 cm
    np.testing.assert_allclose(upper, 4.46073 * 5.644, rtol=1e-9)
    np.testing.assert_allclose(fore, 3.44416 * 5.644, rtol=1e-9)


def test_fastrak_wrist_recording(shared_data: Path) -> None:
    m = load_motion(shared_data / "fastrak-wrist" / "pick_and_place" / "user1_cup0.traj")
    assert m.stations == (1,) and m.rate_hz == 100.0 and m.n_frames > 100
    np.testing.assert_allclose(m.positions[0, 0], [120.716, 83.6179, 221.4])
