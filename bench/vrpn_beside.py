"""mocapd beside VRPN's ``vrpn_server``: the same emulated LIBERTY, read by one and then the other.

Usage: ``.venv/bin/python bench/vrpn_beside.py --vrpn-git DIR [--build DIR] [--pairs 3]
[--seconds 20] [--stations 16] [--rate 240] [--fault KIND=VALUE ...]``

``DIR`` is a git directory of https://github.com/vrpn/vrpn (a clone, or the tool library's
``fetch`` of ``github:vrpn/vrpn``). Its HEAD is unpacked into ``--build`` (default: a temporary
folder, deleted afterwards), patched to 16 stations (``vrpn_LIBERTY_MAX_STATIONS`` and the 8
that ``vrpn_Generic_server_object.C`` passes), and ``vrpn_server`` and ``vrpn_print_devices``
are built there with CMake; nothing of VRPN goes into this repository. Then one emulator
streams on a pty, and the two daemons take turns on it, ``--pairs`` times: VRPN (with
``vrpn_print_devices`` as its client, output to /dev/null) and ``mocapd run`` (to a Mosquitto
of its own, nobody subscribed). Each window starts once the daemon streams (VRPN's reset
sleeps about 15 s) and lasts ``--seconds``. It prints daemon CPU (% of one core, from
/proc/<pid>/stat) and RSS for each window, and mocapd's over VRPN's per pair.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import tarfile
import tempfile
import time
from pathlib import Path

from daemon_rig import Broker, cpu_seconds, mocapd, rss_mb, start_emulator, stop, write_config

PATCHES = {
    "vrpn_Tracker_Liberty.h": ("vrpn_LIBERTY_MAX_STATIONS = 8;", "vrpn_LIBERTY_MAX_STATIONS = 16;"),
    "server_src/vrpn_Generic_server_object.C": (", 0, 8, rcmd", ", 0, 16, rcmd"),
}


def build(git_dir: Path, where: Path) -> tuple[Path, Path]:
    """Unpack, patch and build; returns the paths of vrpn_server and vrpn_print_devices."""
    src, out = where / "src", where / "build"
    if not (src / "CMakeLists.txt").exists():
        src.mkdir(parents=True, exist_ok=True)
        archive = where / "vrpn.tar"
        with archive.open("wb") as f:
            subprocess.run(["git", f"--git-dir={git_dir}", "archive", "HEAD"], stdout=f,
                           check=True)  # fmt: skip
        with tarfile.open(archive) as t:
            t.extractall(src, filter="data")
        for name, (old, new) in PATCHES.items():
            path = src / name
            text = path.read_text()
            if old not in text:
                raise SystemExit(f"{name}: {old!r} not found; VRPN changed, patch by hand")
            path.write_text(text.replace(old, new))
    subprocess.run(["cmake", "-S", str(src), "-B", str(out), "-DCMAKE_BUILD_TYPE=Release",
                    "-DVRPN_BUILD_JAVA=OFF", "-DVRPN_BUILD_PYTHON=OFF",
                    "-DVRPN_BUILD_PYTHON_HANDCODED_3X=OFF", "-DVRPN_USE_HID=OFF",
                    "-DVRPN_BUILD_SERVER_LIBRARY=ON", "-DVRPN_BUILD_CLIENT_LIBRARY=ON"],
                   check=True, stdout=subprocess.DEVNULL)  # fmt: skip
    subprocess.run(["nice", "cmake", "--build", str(out), "-j2", "--target", "vrpn_server",
                    "vrpn_print_devices"], check=True, stdout=subprocess.DEVNULL)  # fmt: skip
    server = next(out.rglob("vrpn_server"))
    client = next(out.rglob("vrpn_print_devices"))
    return server, client


def wait_streaming(pid: int, settle_s: float) -> None:
    """Until the process has used CPU steadily for a second (it streams), at most ``settle_s``."""
    deadline = time.monotonic() + settle_s
    while time.monotonic() < deadline:
        c0 = cpu_seconds(pid)
        time.sleep(1.0)
        if cpu_seconds(pid) - c0 > 0.005:
            return


def window(pid: int, seconds: float) -> dict[str, float]:
    c0, t0 = cpu_seconds(pid), time.monotonic()
    time.sleep(seconds)
    c1, t1 = cpu_seconds(pid), time.monotonic()
    return {"cpu_percent": round(100 * (c1 - c0) / (t1 - t0), 2), "rss_mb": round(rss_mb(pid), 1)}


def run_vrpn(server: Path, client: Path, pty: str, d: Path, seconds: float) -> dict[str, float]:
    cfg = d / "vrpn.cfg"
    cfg.write_text(f"vrpn_Tracker_Liberty Tracker0 {pty} 115200\n")
    port = str(3883 + os.getpid() % 1000)
    proc = subprocess.Popen([str(server), "-f", str(cfg), port], cwd=d,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    viewer = subprocess.Popen([str(client), f"Tracker0@localhost:{port}"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        time.sleep(15.0)  # VRPN's reset: 2 s after each of its characters, then more
        wait_streaming(proc.pid, 30.0)
        return window(proc.pid, seconds)
    finally:
        viewer.terminate()
        viewer.wait()
        proc.terminate()
        proc.wait()


def run_mocapd(pty: str, d: Path, broker: Broker, args: argparse.Namespace) -> dict[str, float]:
    cfg = write_config(d / "mocapd.yaml", pty, args.stations, args.rate, broker.port)
    proc = mocapd("run", "-c", str(cfg), stdin=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(2.0)
        wait_streaming(proc.pid, 20.0)
        return window(proc.pid, args.seconds)
    finally:
        stop(proc)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vrpn-git", type=Path, required=True)
    ap.add_argument("--build", type=Path, help="keep the VRPN build here (default: temporary)")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--stations", type=int, default=16)
    ap.add_argument("--rate", type=float, default=240.0)
    ap.add_argument("--fault", action="append", default=[], help="emulator fault (repeatable)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="mocapd-vrpn-") as tmp:
        d = Path(tmp)
        server, client = build(args.vrpn_git.resolve(), (args.build or d / "vrpn").resolve())
        broker = Broker(d)
        broker.start()
        emu, pty = start_emulator(args.stations, args.rate, faults=tuple(args.fault))
        pairs = []
        try:
            for _ in range(args.pairs):
                v = run_vrpn(server, client, pty, d, args.seconds)
                m = run_mocapd(pty, d, broker, args)
                pairs.append({"vrpn": v, "mocapd": m,
                              "cpu_ratio": round(m["cpu_percent"] / v["cpu_percent"], 2)
                              if v["cpu_percent"] else None})  # fmt: skip
        finally:
            stop(emu)
            broker.stop()
    ratios = [p["cpu_ratio"] for p in pairs if p["cpu_ratio"] is not None]
    print(json.dumps({"stations": args.stations, "rate_hz": args.rate, "faults": args.fault,
                      "pairs": pairs,
                      "cpu_ratio_median": statistics.median(ratios) if ratios else None},
                     indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
