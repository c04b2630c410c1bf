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

``run``: the daemon's port is a pty of this script's, relayed to the emulator's, and the
relay holds the command that starts continuous output (``C``) until the inlet is connected,
so the inlet gets the stream from the first frame. ``replay``: the replay itself waits for an
inlet before its first chunk.
"""

from __future__ import annotations

import os
import select
import sys
import threading
import time
import tty
from pathlib import Path

HERE = Path(__file__).resolve().parent
LSL_CFG = "[multicast]\nResolveScope = machine\n[ports]\nIPv6 = disable\n"
SETTLE_TIMEOUT_S = 30.0
"""Upper bound for each wait below (a failure bound, never a measurement)."""
START_STREAMING = b"C\r"
EMULATOR_S = 120.0
"""The emulator's ``--duration`` (``test_lsl.py`` rebuilds its motion from it)."""


class Gate:
    """A pty for the daemon, relayed to the emulator's pty by a thread; bytes from the daemon
    from :data:`START_STREAMING` on wait until :meth:`open`."""

    def __init__(self, device_path: str) -> None:
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        self._slave = slave  # kept open: the pty stays up between the daemon's opens
        self.device = os.open(device_path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.device)
        self._open = threading.Event()
        self._held = b""
        threading.Thread(target=self._relay, daemon=True).start()

    def open(self) -> None:
        self._open.set()

    def _relay(self) -> None:
        while True:
            r, _, _ = select.select([self.master, self.device], [], [], 0.05)
            try:
                if self.device in r:
                    os.write(self.master, os.read(self.device, 4096))
                if self.master in r:
                    self._held += os.read(self.master, 4096)
            except OSError:
                return
            if self._open.is_set() or START_STREAMING not in self._held:
                out, self._held = self._held, b""
            else:
                cut = self._held.index(START_STREAMING)
                out, self._held = self._held[:cut], self._held[cut:]
            if out:
                os.write(self.device, out)


def main(mode: str, workdir: Path) -> int:
    cfg_file = workdir / "lsl_api.cfg"
    cfg_file.write_text(LSL_CFG)
    os.environ["LSLAPICFG"] = str(cfg_file)  # read by liblsl in this process and in mocapd's
    sys.path[:0] = [str(HERE), str(HERE.parent)]  # livekit, and the truth it imports
    import numpy as np
    import pylsl
    from livekit import Emulator, Proc, mocapd_cmd

    config = workdir / "mocapd.yaml"
    jsonl = workdir / "out.jsonl"
    emu: Emulator | None = None
    if mode == "run":
        emu = Emulator(workdir, *sys.argv[3:], duration=EMULATOR_S)
        gate = Gate(emu.path)
        config.write_text(config.read_text().replace("@PORT@", gate.path))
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
            gate.open()
        samples: list[list[float]] = []
        stamps: list[float] = []
        pulled: list[float] = []
        deadline = time.monotonic() + 60.0
        last_seq: int | None = None
        while time.monotonic() < deadline:
            try:
                chunk, ts = inlet.pull_chunk(timeout=0.2, max_samples=4096)
            except pylsl.util.LostError:  # the outlet is gone: the test says what was missed
                break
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
        (workdir / "mocapd.rc").write_text(str(daemon.wait(30)))
    finally:
        daemon.close()
        (workdir / "mocapd.stderr").write_text(daemon.stderr)
        if emu is not None:
            emu.close()
    return 0


def _last_seq(jsonl: Path) -> int:
    """The ``seq`` of the last frame the daemon wrote (-1: none)."""
    import json

    lines = jsonl.read_text().splitlines() if jsonl.exists() else []
    return int(json.loads(lines[-1])["seq"]) if lines else -1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], Path(sys.argv[2])))
