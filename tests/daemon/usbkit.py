"""A fake USB tracker for the live tests: the emulator's pty behind umockdev's usbdevfs.

``mocapd.emulator.usb_device`` runs under Debian's ``/usr/bin/python3`` (whose ``python3-gi``
has umockdev's bindings); the program under test runs in the venv with umockdev's preload
library, so that real libusb and real pyusb talk to the fake device.
"""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import pytest
from livekit import Proc, wait_for

ROOT = Path(__file__).resolve().parents[2]
SYSTEM_PYTHON = "/usr/bin/python3"
PRELOAD = "libumockdev-preload.so.0"
PRELOAD_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib")


def why_not() -> str | None:
    """Why umockdev cannot run here (``None``: it can)."""
    try:
        import usb.core
    except ImportError:
        return "pyusb is not installed (pip install -e '.[dev]')"
    if not any((Path(d) / PRELOAD).exists() for d in PRELOAD_DIRS):
        return f"{PRELOAD} not found (Debian package umockdev)"
    probe = subprocess.run(
        [SYSTEM_PYTHON, "-c", "import gi; gi.require_version('UMockdev', '1.0');"
         "from gi.repository import UMockdev; UMockdev.Testbed.new()"],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    if probe.returncode != 0:
        return (
            f"{SYSTEM_PYTHON} cannot load umockdev's bindings (Debian packages python3-gi, "
            f"gir1.2-umockdev-1.0): {probe.stderr.strip().splitlines()[-1:]}"
        )
    try:
        import usb.backend.libusb1

        if usb.backend.libusb1.get_backend() is None:
            return "libusb 1.0 not found (Debian package libusb-1.0-0)"
    except OSError as exc:
        return f"libusb 1.0 cannot be loaded: {exc}"
    return None


needs_umockdev = pytest.mark.skipif(
    (reason := why_not()) is not None, reason=f"umockdev cannot run here: {reason}"
)


class FakeUsbTracker:
    """``mocapd.emulator.usb_device`` on an emulator's ``--link``, as a subprocess."""

    def __init__(self, link: Path, *args: str) -> None:
        self.proc = Proc(
            [SYSTEM_PYTHON, "-m", "mocapd.emulator.usb_device", "--pty", str(link), *args],
            env={"PYTHONPATH": str(ROOT), "LD_PRELOAD": PRELOAD},
        )
        wait_for(
            lambda: bool(self.proc.lines) or self.proc.proc.poll() is not None,
            20,
            "the fake USB device's testbed",
        )
        if not self.proc.lines:
            pytest.fail(f"the fake USB device did not start: {self.proc.stderr}")
        self.root = self.proc.lines[0]

    @property
    def env(self) -> dict[str, str]:
        """The environment the program under test needs to see the device."""
        return {"UMOCKDEV_DIR": self.root, "LD_PRELOAD": PRELOAD}

    def close(self) -> None:
        self.proc.signal(signal.SIGTERM)
        self.proc.wait(10)


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a running process (``/proc/<pid>/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
