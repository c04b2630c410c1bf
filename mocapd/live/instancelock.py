"""One daemon per serial port and per broker identity, on the whole machine.

A lock is a listening socket bound to a name in Linux's abstract Unix namespace: no file to
create (a sandboxed service may write nowhere), visible to every user, and gone the moment its
holder exits, however it exits. A second instance finds the name taken and asks the holder's
pid of the kernel (``SO_PEERCRED``) to say who holds it, before it has touched the device or
the broker, so the first instance never sees it.
"""

from __future__ import annotations

import hashlib
import socket
import struct


class InUseError(Exception):
    """The lock is held by another process (``pid``, 0 when the kernel would not say)."""

    def __init__(self, what: str, pid: int) -> None:
        self.what = what
        self.pid = pid
        holder = f"another mocapd (pid {pid})" if pid else "another mocapd"
        super().__init__(f"{what} is in use by {holder}")


def _address(key: str) -> str:
    # Abstract names hold 107 bytes: a digest keeps any path or client id within them.
    return "\0mocapd-" + hashlib.sha256(key.encode("utf-8", "surrogatepass")).hexdigest()[:40]


def hold(key: str, what: str) -> socket.socket:
    """The lock ``key`` (kept while the returned socket is open); :class:`InUseError` when taken.
    ``what`` names it in the message ("port /dev/ttyUSB0")."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
    try:
        s.bind(_address(key))
    except OSError:
        s.close()
        raise InUseError(what, _holder(key)) from None
    s.listen(4)
    return s


def _holder(key: str) -> int:
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as c:
            c.settimeout(0.5)
            c.connect(_address(key))
            creds = c.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
            pid: int = struct.unpack("3i", creds)[0]
            return pid
    except OSError:
        return 0
