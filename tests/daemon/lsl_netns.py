"""The live part of ``test_lsl.py``, run inside a private network namespace.

``test_lsl.py`` starts this script as ``unshare -n sh -c '<loopback set-up>; exec python
lsl_netns.py MODE WORKDIR'``: in that namespace only ``lo`` exists, with multicast routed onto
it, and ``lsl_api.cfg`` keeps discovery on the machine, so no LSL packet leaves the test. Here
the real ``mocapd`` runs (``run`` against the emulator on a pty, or ``replay --realtime`` of a
capture) with an ``lsl: {}`` section, and a pylsl inlet reads the stream. Everything read is
saved in WORKDIR for the test to check (this script checks nothing itself):

* ``lsl.npz``: ``samples`` (N, C), ``stamps`` (N,), ``pulled`` (N,: ``local_clock()`` after
  the pull that returned each sample), ``resolved_type``;
* ``lsl_info.xml``: the stream's full description, as the inlet got it;
* ``out.jsonl``: the frames the same ``mocapd`` process wrote as JSON lines;
* ``mocapd.stderr``, ``mocapd.rc``.

``run``: the emulator is stopped (SIGSTOP) until the inlet is connected, so the daemon's
set-up waits for it and the inlet gets the stream from the first frame. ``replay``: the
replay itself waits for an inlet before its first chunk.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
LSL_CFG = "[multicast]\nResolveScope = machine\n[ports]\nIPv6 = disable\n"
SETTLE_TIMEOUT_S = 30.0
"""Upper bound for each wait below (a failure bound, never a measurement)."""


def main(mode: str, workdir: Path) -> int:
    cfg_file = workdir / "lsl_api.cfg"
    cfg_file.write_text(LSL_CFG)
    os.environ["LSLAPICFG"] = str(cfg_file)  # read by liblsl in this process and in mocapd's
    sys.path.insert(0, str(HERE))
    import numpy as np
    import pylsl
    from livekit import Emulator, Proc, mocapd_cmd

    config = workdir / "mocapd.yaml"
    jsonl = workdir / "out.jsonl"
    emu: Emulator | None = None
    if mode == "run":
        emu = Emulator(workdir, *sys.argv[3:], duration=120.0)
        emu.proc.proc.send_signal(signal.SIGSTOP)
        daemon = Proc(
            mocapd_cmd("run", "-c", str(config), "--jsonl", str(jsonl), "--duration", "4")
        )
    else:
        daemon = Proc(
            mocapd_cmd(
                "replay", str(workdir / "capture.mocap"), "-c", str(config), "--realtime",
                "-o", str(jsonl),
            )
        )  # fmt: skip
    try:
        found = pylsl.resolve_byprop("type", "Mocap", 1, SETTLE_TIMEOUT_S)
        if not found:
            raise SystemExit(f"no stream of type Mocap resolved; mocapd: {daemon.stderr}")
        inlet = pylsl.StreamInlet(found[0], max_buflen=360, recover=False)
        info = inlet.info(SETTLE_TIMEOUT_S)
        (workdir / "lsl_info.xml").write_text(info.as_xml())
        inlet.open_stream(SETTLE_TIMEOUT_S)
        if emu is not None:
            emu.proc.proc.send_signal(signal.SIGCONT)
        samples: list[list[float]] = []
        stamps: list[float] = []
        pulled: list[float] = []
        deadline = time.monotonic() + 60.0
        last_seq: int | None = None
        while time.monotonic() < deadline:
            chunk, ts = inlet.pull_chunk(timeout=0.2, max_samples=4096)
            now = pylsl.local_clock()
            samples += chunk
            stamps += ts
            pulled += [now] * len(ts)
            if last_seq is None and daemon.proc.poll() is not None:
                last_seq = _last_seq(jsonl)
            if last_seq is not None and samples and samples[-1][-1] >= last_seq:
                break
        np.savez(
            workdir / "lsl.npz",
            samples=np.array(samples, dtype=np.float64).reshape(len(samples), -1),
            stamps=np.array(stamps),
            pulled=np.array(pulled),
            resolved_type=np.array(found[0].type()),
        )
        rc = daemon.wait(30)
    finally:
        daemon.close()
        if emu is not None:
            emu.proc.proc.send_signal(signal.SIGCONT)
            emu.close()
    (workdir / "mocapd.stderr").write_text(daemon.stderr)
    (workdir / "mocapd.rc").write_text(str(rc))
    return 0


def _last_seq(jsonl: Path) -> int:
    """The ``seq`` of the last frame the daemon wrote (-1: none)."""
    import json

    lines = jsonl.read_text().splitlines() if jsonl.exists() else []
    return int(json.loads(lines[-1])["seq"]) if lines else -1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], Path(sys.argv[2])))
