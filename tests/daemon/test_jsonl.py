"""The JSONL writer: lines in order, written when flush returns, errors of its thread raised."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mocapd.live.jsonl import FLUSH_LINES, JsonlWriter


def test_every_line_in_order_and_on_disk_when_flush_returns(tmp_path: Path) -> None:
    path = tmp_path / "out.jsonl"
    w = JsonlWriter(str(path))
    lines = [b'{"seq":%d}' % i for i in range(3 * FLUSH_LINES + 17)]
    for i in range(0, len(lines), 100):
        w.write(lines[i : i + 100])
    w.flush()
    assert path.read_bytes() == b"\n".join(lines) + b"\n"  # all of it, before close
    w.write([b'{"seq":-1}'])
    w.close()
    assert path.read_bytes().endswith(b'{"seq":-1}\n')
    assert w.written == len(lines) + 1


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_a_full_disk_is_raised_to_the_caller_not_lost_in_the_thread() -> None:
    w = JsonlWriter("/dev/full")
    with pytest.raises(OSError) as err:
        try:
            for _ in range(4):
                w.write([b"x" * 100] * FLUSH_LINES)
            w.flush()
        finally:
            w.close()
    assert err.value.errno == 28  # ENOSPC


GOLDEN = Path(__file__).resolve().parents[1] / "golden"


def test_replay_into_a_pipe_closed_early_stops_quietly() -> None:
    """``mocapd replay CAPTURE -c CONFIG -o - | head -1``: the reader goes away after one
    line; the replay ends with no traceback (the writer thread's error reaches the command)."""
    cmd = [sys.executable, "-m", "mocapd", "replay", str(GOLDEN / "liberty-3st-hold.mocap"),
           "-c", str(GOLDEN / "liberty-3st-hold.yaml"), "-o", "-", "-q"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    first = proc.stdout.readline()
    proc.stdout.close()
    err = proc.stderr.read().decode()
    proc.wait(30)
    assert first.startswith(b'{"v":1,"seq":0,')
    assert "Traceback" not in err, err
