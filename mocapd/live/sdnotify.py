"""The systemd notification protocol, standalone: one datagram per message to ``$NOTIFY_SOCKET``.

systemd documents the protocol as stable and ships a self-contained example of exactly this
(``man/notify-selfcontained-example.py``); the PyPI ``sdnotify`` package swallows every error
and has not been released since 2017, and ``systemd-python`` needs libsystemd headers to build.
So the dozen lines live here, and the daemon needs no dependency to run under ``Type=notify``.

Outside systemd (no ``$NOTIFY_SOCKET``) every call is a no-op, so ``mocapd run`` behaves the
same in a terminal.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Mapping

log = logging.getLogger(__name__)


class Notifier:
    """Sends ``KEY=value`` lines to the service manager; silent when there is none.

    A send that fails (systemd restarted, socket gone) is logged once and otherwise ignored:
    acquisition must not stop because the supervisor cannot be told about it.
    """

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        self._address: str | None = None
        if address:
            # A leading "@" names a socket in the abstract namespace (sd_notify(3), Notes).
            self._address = "\0" + address[1:] if address.startswith("@") else address
        self._sock: socket.socket | None = None
        self._warned = False
        self.watchdog_interval_s = _watchdog_interval(env)
        """Seconds between ``WATCHDOG=1`` pings (half of ``$WATCHDOG_USEC``), or ``None``."""
        self.next_ping = 0.0
        """When :meth:`watchdog` pings next (the reader thread pings in its place meanwhile)."""
        self._watchdog_sock: socket.socket | None = None

    @property
    def enabled(self) -> bool:
        """Whether a service manager listens (``$NOTIFY_SOCKET`` was set)."""
        return self._address is not None

    def send(self, *lines: str) -> None:
        """Send ``lines`` (``READY=1``, ``STATUS=...``) as one datagram."""
        if self._address is None:
            return
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto("\n".join(lines).encode(), self._address)
        except OSError as exc:
            self._cannot(exc)

    def _cannot(self, exc: OSError) -> None:
        """Say once that the service manager cannot be told (then go on without it)."""
        if not self._warned and self._address is not None:
            log.warning("cannot notify systemd at %s: %s", self._address.lstrip("\0"), exc)
            self._warned = True

    def ready(self, status: str) -> None:
        """Tell systemd that start-up is finished (``Type=notify`` waits for this)."""
        self.send("READY=1", f"STATUS={status}")

    def status(self, status: str) -> None:
        """One line for ``systemctl status``."""
        self.send(f"STATUS={status}")

    def stopping(self, status: str) -> None:
        """Tell systemd that the stop it asked for (or an error) is under way."""
        self.send("STOPPING=1", f"STATUS={status}")

    def watchdog(self, now: float | None = None) -> None:
        """Ping the watchdog if half its interval has passed since the last ping.

        Cheap enough to call for every chunk read from the port: the data path is what must
        prove it is alive, so a reader that stops being called stops the pings and systemd
        restarts the service.
        """
        interval = self.watchdog_interval_s
        if interval is None:
            return
        t = time.monotonic() if now is None else now
        if t >= self.next_ping:
            self.next_ping = t + interval
            self.send("WATCHDOG=1")

    def watchdog_fd(self) -> int:
        """A socket connected to the service manager, for the reader thread's ``WATCHDOG=1``
        pings (``stream.py``); -1 when there is no watchdog (or the socket cannot connect,
        logged once)."""
        if self.watchdog_interval_s is None or self._address is None:
            return -1
        if self._watchdog_sock is None:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            try:
                sock.connect(self._address)
            except OSError as exc:
                sock.close()
                self._cannot(exc)
                return -1
            self._watchdog_sock = sock
        return self._watchdog_sock.fileno()

    def close(self) -> None:
        """Close the socket (the next send reopens it)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if self._watchdog_sock is not None:
            self._watchdog_sock.close()
            self._watchdog_sock = None


def _watchdog_interval(env: Mapping[str, str]) -> float | None:
    """Half of ``$WATCHDOG_USEC`` when the watchdog is meant for this process.

    sd_watchdog_enabled(3): the variables apply only when ``$WATCHDOG_PID`` is unset or names
    this process (a child started by the service must not ping for it).
    """
    usec = env.get("WATCHDOG_USEC", "")
    pid = env.get("WATCHDOG_PID", "")
    if not usec or (pid and pid != str(os.getpid())):
        return None
    try:
        value = int(usec)
    except ValueError:
        return None
    return value / 2e6 if value > 0 else None
