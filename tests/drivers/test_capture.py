"""The capture format: write, read back, truncated files, raw captures, gzip."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from mocapd.drivers.capture import (
    CHUNK,
    FROM_DEVICE,
    MAGIC,
    MARKER,
    TO_DEVICE,
    CaptureError,
    CaptureWriter,
    open_capture,
)


def _write(path: Path) -> list[tuple[float, int, bytes]]:
    chunks = [
        (10.0, TO_DEVICE, b"F1\r"),
        (10.001, FROM_DEVICE, b"LY\x01C"),
        (10.0042, FROM_DEVICE, b"\x00" * 300),
        (10.5, MARKER, b"reopen"),
        (10.6, FROM_DEVICE, b""),
    ]
    with CaptureWriter(path, {"driver": "liberty", "stations": [1, 2]}) as w:
        for t, kind, data in chunks:
            w.write(t, data, kind)
    return chunks


@pytest.mark.parametrize("name", ["cap.mocap", "cap.mocap.gz"])
def test_round_trip_keeps_times_kinds_and_bytes(tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    chunks = _write(path)
    cap = open_capture(path, raw_rate_hz=240, raw_frame_bytes=41)
    assert cap.header == {
        "format": "mocapd-capture",
        "version": 1,
        "driver": "liberty",
        "stations": [1, 2],
    }
    assert cap.chunks == chunks
    assert list(cap) == [(t, d) for t, k, d in chunks if k == FROM_DEVICE]
    assert cap.data == b"LY\x01C" + b"\x00" * 300
    assert not cap.truncated


def test_a_file_cut_inside_a_chunk_reads_up_to_the_last_whole_one(tmp_path: Path) -> None:
    path = tmp_path / "cap.mocap"
    chunks = _write(path)
    blob = path.read_bytes()
    # From the end: the last chunk is a bare head (13 bytes), before it "reopen" (13 + 6), and
    # before that the 300-byte chunk. Cut inside the last head, then inside the 300 bytes.
    in_last_head = len(blob) - 5
    in_big_chunk = len(blob) - CHUNK.size - (CHUNK.size + 6) - 100
    for cut, n_whole in ((in_last_head, 4), (in_big_chunk, 2)):
        path.write_bytes(blob[:cut])
        cap = open_capture(path, raw_rate_hz=240, raw_frame_bytes=41)
        assert cap.truncated
        assert cap.chunks == chunks[:n_whole]


def test_raw_capture_gets_nominal_times(tmp_path: Path) -> None:
    path = tmp_path / "ttyUSB0.bin"
    path.write_bytes(bytes(range(100)))
    cap = open_capture(path, raw_rate_hz=50.0, raw_frame_bytes=41)
    assert cap.header["format"] == "raw"
    assert [t for t, _ in cap] == [0.0, 0.02, 0.04]
    assert [len(d) for _, d in cap] == [41, 41, 18]
    assert cap.data == bytes(range(100))


def test_corrupt_header_and_chunk_are_errors_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.mocap"
    path.write_bytes(MAGIC + b"{not json\n")
    with pytest.raises(CaptureError, match=r"bad\.mocap: header is not JSON"):
        open_capture(path, raw_rate_hz=1, raw_frame_bytes=1)
    path.write_bytes(MAGIC + b"{}\n" + CHUNK.pack(0.0, 9, 1) + b"x")
    with pytest.raises(CaptureError, match="kind 9"):
        open_capture(path, raw_rate_hz=1, raw_frame_bytes=1)
    with pytest.raises(CaptureError, match="missing"):
        open_capture(tmp_path / "missing", raw_rate_hz=1, raw_frame_bytes=1)


def test_writer_to_an_open_file_leaves_it_open() -> None:
    buf = io.BytesIO()
    w = CaptureWriter(buf, {})
    w.write(1.5, b"abc")
    w.close()
    assert not buf.closed
    assert buf.getvalue().startswith(MAGIC)
    assert buf.getvalue().endswith(CHUNK.pack(1.5, FROM_DEVICE, 3) + b"abc")
