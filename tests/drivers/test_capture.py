"""The capture format: write, read back, truncated files, raw captures, gzip; reading streams
(the same chunks as a whole-file read, memory that does not grow with the file)."""

from __future__ import annotations

import gzip
import io
import random
import tracemalloc
import zlib
from pathlib import Path

import pytest

from mocapd.drivers import capture as capture_module
from mocapd.drivers.capture import (
    CHUNK,
    FROM_DEVICE,
    KINDS,
    MAGIC,
    MARKER,
    MAX_CHUNK,
    SETUP_REPLY,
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
    path.write_bytes(MAGIC + b"[1]\n")
    with pytest.raises(CaptureError, match=r"bad\.mocap: header is not a JSON object"):
        open_capture(path, raw_rate_hz=1, raw_frame_bytes=1)
    path.write_bytes(MAGIC + b'{"no": "end of line"}')
    with pytest.raises(CaptureError, match=r"bad\.mocap: header line is not terminated"):
        open_capture(path, raw_rate_hz=1, raw_frame_bytes=1)
    # A damaged chunk is found when a pass reaches it (the header alone is read at open).
    path.write_bytes(MAGIC + b"{}\n" + CHUNK.pack(0.0, 9, 1) + b"x")
    with pytest.raises(CaptureError, match=r"bad\.mocap: chunk at byte 20 has kind 9"):
        _ = open_capture(path, raw_rate_hz=1, raw_frame_bytes=1).chunks
    path.write_bytes(MAGIC + b"{}\n" + CHUNK.pack(0.0, 0, MAX_CHUNK + 1))
    with pytest.raises(CaptureError, match=rf"bad\.mocap: chunk at byte 20 .* {MAX_CHUNK + 1}"):
        _ = open_capture(path, raw_rate_hz=1, raw_frame_bytes=1).chunks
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


# --- Streaming: the same chunks as reading the whole file, bounded memory ---------------------


def _whole(blob: bytes, path: Path) -> tuple[list[tuple[float, int, bytes]], bool]:
    """The reference: the whole-file parser ``open_capture`` was before it streamed.

    Returns (chunks, truncated); raises CaptureError with the message the old reader gave."""
    assert blob.startswith(MAGIC)
    pos = blob.index(b"\n", len(MAGIC)) + 1
    chunks: list[tuple[float, int, bytes]] = []
    while pos < len(blob):
        if len(blob) - pos < CHUNK.size:
            return chunks, True
        t, kind, length = CHUNK.unpack_from(blob, pos)
        if kind not in KINDS or length > MAX_CHUNK:
            raise CaptureError(f"{path}: chunk at byte {pos} has kind {kind}, length {length}")
        if len(blob) - pos - CHUNK.size < length:
            return chunks, True
        chunks.append((t, kind, blob[pos + CHUNK.size : pos + CHUNK.size + length]))
        pos += CHUNK.size + length
    return chunks, False


def _random_capture(rng: random.Random, n: int, long_every: int = 0) -> bytes:
    buf = io.BytesIO()
    with CaptureWriter(buf, {"driver": "liberty", "n": n}) as w:
        for i in range(n):
            size = rng.choice((0, 1, 12, 13, 14, 41, 200))
            if long_every and i % long_every == long_every - 1:
                size = 3000  # longer than the blocks read in these tests
            w.write(i * 0.004 + rng.random() * 1e-3, rng.randbytes(size), rng.choice(KINDS))
    return buf.getvalue()


BLOCKS = [3, 13, 64, 1000, capture_module.READ_BYTES]
"""Block sizes the reader is run with: smaller than a chunk head, odd, and the real one."""


@pytest.mark.parametrize("block", BLOCKS)
def test_streaming_reads_what_a_whole_file_read_gives_at_every_cut(
    tmp_path: Path, block: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(capture_module, "READ_BYTES", block)
    blob = _random_capture(random.Random(block), 30, long_every=11)
    path = tmp_path / "cut.mocap"
    start = blob.index(b"\n", len(MAGIC)) + 1
    cuts = sorted({*range(start, len(blob) + 1, 7), *range(len(blob) - 40, len(blob) + 1)})
    for cut in cuts:
        path.write_bytes(blob[:cut])
        want, truncated = _whole(blob[:cut], path)
        cap = open_capture(path, raw_rate_hz=240, raw_frame_bytes=41)
        assert cap.truncated == truncated, cut  # asked first: found by a pass of its own
        with cap.read() as reader:
            got = list(reader)
            assert reader.finished and reader.truncated == truncated
            assert reader.position == reader.size == cut
        assert got == want, cut
        assert list(cap) == [(t, d) for t, k, d in want if k == FROM_DEVICE]


@pytest.mark.parametrize("block", [13, 1000, capture_module.READ_BYTES])
def test_gzip_captures_stream_the_same_chunks(
    tmp_path: Path, block: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(capture_module, "READ_BYTES", block)
    blob = _random_capture(random.Random(7), 200, long_every=50)
    path = tmp_path / "cap.mocap.gz"
    for cut in (len(blob), len(blob) - 1, len(blob) - 3001, len(blob) - 3010):
        path.write_bytes(gzip.compress(blob[:cut]))  # a gzip file whose content was cut
        want, truncated = _whole(blob[:cut], path)
        cap = open_capture(path, raw_rate_hz=240, raw_frame_bytes=41)
        assert cap.header["n"] == 200
        with cap.read() as reader:
            assert list(reader) == want
            assert reader.truncated == truncated == cap.truncated
            assert reader.position == reader.size == path.stat().st_size  # compressed bytes


@pytest.mark.parametrize("block", [1, 40, 41, 100, capture_module.READ_BYTES])
@pytest.mark.parametrize("name", ["tty.bin", "tty.bin.gz"])
def test_raw_captures_stream_the_same_chunks(
    tmp_path: Path, block: int, name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(capture_module, "READ_BYTES", block)
    rng = random.Random(block)
    path = tmp_path / name
    for n in (0, 1, 40, 41, 42, 41 * 25, 41 * 25 + 3):
        blob = rng.randbytes(n).replace(MAGIC[:1], b"?")
        path.write_bytes(gzip.compress(blob) if name.endswith(".gz") else blob)
        cap = open_capture(path, raw_rate_hz=240.0, raw_frame_bytes=41)
        want = [(i / 240.0, FROM_DEVICE, blob[o : o + 41]) for i, o in enumerate(range(0, n, 41))]
        assert cap.chunks == want, n
        assert cap.data == blob and not cap.truncated


@pytest.mark.parametrize("block", [5, 64, capture_module.READ_BYTES])
def test_a_damaged_chunk_halfway_comes_after_the_chunks_before_it(
    tmp_path: Path, block: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(capture_module, "READ_BYTES", block)
    good = _random_capture(random.Random(3), 20)
    path = tmp_path / "damaged.mocap"
    path.write_bytes(good + CHUNK.pack(1.0, 7, 3) + b"abc" + good[-100:])
    want, _ = _whole(good, path)
    with pytest.raises(CaptureError) as err:
        _whole(path.read_bytes(), path)
    got = []
    with (
        pytest.raises(CaptureError, match=rf"damaged\.mocap: chunk at byte {len(good)} has kind 7"),
        open_capture(path, raw_rate_hz=1, raw_frame_bytes=1).read() as reader,
    ):
        for chunk in reader:
            got.append(chunk)
    assert got == want
    assert str(err.value) == f"{path}: chunk at byte {len(good)} has kind 7, length 3"


def test_read_errors_become_capture_errors_naming_the_file(tmp_path: Path) -> None:
    blob = _random_capture(random.Random(5), 2000)
    path = tmp_path / "cut.mocap.gz"
    packed = gzip.compress(blob)
    path.write_bytes(packed[:-5000])  # the compressed stream itself cut short
    cap = open_capture(path, raw_rate_hz=1, raw_frame_bytes=1)
    with pytest.raises(CaptureError, match=r"cut\.mocap\.gz: .*ended"):
        _ = cap.chunks
    # ... after every chunk whose bytes precede the cut (what zlib gives for the bytes kept).
    kept = zlib.decompressobj(31).decompress(packed[:-5000])
    want, _ = _whole(kept, path)
    got = []
    with pytest.raises(CaptureError, match="cut short"), cap.read() as reader:
        got.extend(reader)
    assert got == want and len(want) > 1000
    path = tmp_path / "plain.mocap.gz"
    path.write_bytes(blob)  # not gzip at all
    with pytest.raises(CaptureError, match=r"plain\.mocap\.gz: not gzip data at compressed byte 0"):
        open_capture(path, raw_rate_hz=1, raw_frame_bytes=1)
    path = tmp_path / "gone.mocap"
    path.write_bytes(blob)
    cap = open_capture(path, raw_rate_hz=1, raw_frame_bytes=1)
    path.unlink()
    with pytest.raises(CaptureError, match=r"gone\.mocap: .*No such file"):
        _ = cap.chunks


def _peak_while_reading(path: Path) -> tuple[int, int]:
    """(chunks, peak bytes allocated) of one pass that keeps nothing."""
    cap = open_capture(path, raw_rate_hz=240, raw_frame_bytes=720)
    tracemalloc.start()
    try:
        n = 0
        with cap.read() as reader:
            for _ in reader:
                n += 1
        return n, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("name", ["long.mocap", "long.mocap.gz", "long.raw"])
def test_memory_while_reading_does_not_grow_with_the_capture(
    tmp_path: Path, name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Honest: a reader that kept the file, or a list of its chunks, fails this."""
    monkeypatch.setattr(capture_module, "READ_BYTES", 1 << 16)
    chunk = bytes(range(256)) * 11 + bytes(64)  # 2880 bytes: 4 frames of 16 LIBERTY records
    peaks = {}
    for n in (2000, 8000):
        path = tmp_path / f"{n}-{name}"
        if name.endswith(".raw"):
            path.write_bytes(chunk * n)
        else:
            with CaptureWriter(path, {"n": n}) as w:
                for i in range(n):
                    w.write(i / 60, chunk)
        got, peaks[n] = _peak_while_reading(path)
        assert got == (n * len(chunk) // 720 if name.endswith(".raw") else n)
    file_4n = 8000 * len(chunk)  # 23 MB
    assert peaks[8000] < 1.25 * peaks[2000] + (64 << 10), peaks
    assert peaks[8000] < file_4n / 20, peaks


# --- MCAP captures: the same chunks as written, set-up replies apart, cuts read to a chunk ---


def _mcap(path: Path, chunk_bytes: int = 1 << 16) -> list[tuple[float, int, bytes]]:
    """An MCAP capture of a set-up (command, reply with the stream's first bytes), a stream, a
    lost line and a reopen; returns the chunks a reader must give."""
    from mocapd.drivers.mcap_capture import McapCaptureWriter

    rng = random.Random(11)
    want: list[tuple[float, int, bytes]] = []
    with McapCaptureWriter(
        path,
        {"driver": "liberty"},
        config_text="tracker: {driver: liberty}\n",
        t0_monotonic=5000.25,
        t0_wall_ns=1_800_000_000_000_000_000,
        chunk_bytes=chunk_bytes,
    ) as w:
        t = 5000.5
        for reopen in (False, True):
            w.event(t, "setup")
            w.sent(t, b"F1\r")
            want.append((t, TO_DEVICE, b"F1\r"))
            reply, head = b"ok\r\n", rng.randbytes(30)
            w.received(t + 0.01, reply + head)  # the reply and the stream's start, one read
            want.append((t + 0.01, SETUP_REPLY, reply + head))
            w.event(t + 0.01, "reopen" if reopen else "streaming", head_bytes=len(head))
            if reopen:
                want.append((t + 0.01, MARKER, b"reopen"))
            want.append((t + 0.01, FROM_DEVICE, head))
            for i in range(400):
                t = 5000.5 + (1 + reopen) * 10 + i / 60
                data = rng.randbytes(rng.choice((0, 41, 123, 500)))
                w.received(t, data)
                want.append((t, FROM_DEVICE, data))
            if not reopen:
                w.event(t, "lost", "silence: no data for 0.5 s")
                want.append((t, MARKER, b"lost: silence: no data for 0.5 s"))
    return want


def _close(got: list[tuple[float, int, bytes]], want: list[tuple[float, int, bytes]]) -> None:
    """Equal chunks, times to the nanosecond MCAP keeps."""
    assert [(k, d) for _, k, d in got] == [(k, d) for _, k, d in want]
    assert all(abs(a[0] - b[0]) < 1e-6 for a, b in zip(got, want, strict=True))


def test_mcap_capture_reads_back_its_chunks_header_and_configuration(tmp_path: Path) -> None:
    path = tmp_path / "cap.mcap"
    want = _mcap(path)
    cap = open_capture(path, raw_rate_hz=240, raw_frame_bytes=41)
    assert cap.mcap and cap.header["format"] == "mcap" and cap.header["driver"] == "liberty"
    assert cap.header["config"] == "tracker: {driver: liberty}\n"
    _close(cap.chunks, want)
    assert cap.data == b"".join(d for _, k, d in want if k == FROM_DEVICE)
    assert not cap.truncated


def test_an_mcap_capture_cut_anywhere_reads_its_whole_chunks_then_says_truncated(
    tmp_path: Path,
) -> None:
    """A recorder killed mid-write: the MCAP chunks written before the cut read back, in order,
    a prefix of the capture; never an exception."""
    path = tmp_path / "full.mcap"
    want = _mcap(path, chunk_bytes=4096)
    blob = path.read_bytes()
    cut_path = tmp_path / "cut.mcap"
    seen = set()
    opened = False
    for cut in range(9, len(blob) - 1, max(1, len(blob) // 80)):
        cut_path.write_bytes(blob[:cut])
        try:
            cap = open_capture(cut_path, raw_rate_hz=1, raw_frame_bytes=1)
        except CaptureError as e:  # only before the metadata is whole
            assert not opened and "cut short before its capture metadata" in str(e), cut
            continue
        opened = True
        got = cap.chunks
        assert cap.truncated, cut
        _close(got, want[: len(got)])
        seen.add(len(got))
    assert len(seen) > 10  # cuts at many places, each reading up to its last whole chunk
