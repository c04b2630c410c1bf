"""The event loop every live command runs on: uvloop where it is installed, else asyncio's own.

At a LIBERTY's full rate the daemon wakes 240 times a second for a few microseconds of work
each, so the loop's own cost per wake-up is most of what it spends. ``bench/daemon_floor.py``
measured, on a pty streaming 16 stations at 240 Hz with nothing done per read: 1.27 % of a
core for asyncio's selector loop, 0.67 % for uvloop (libuv, in C), 0.47 % for ``cat``. uvloop
is a drop-in replacement (the same ``asyncio`` API, used by aiomqtt unchanged), so it is a
dependency on the platforms it supports, and the fallback elsewhere is asyncio itself.

``MOCAPD_EVENT_LOOP=asyncio`` in the environment forces asyncio's loop (to compare the two, or
to rule uvloop out when chasing a problem).

One difference matters here: uvloop's clock, ``loop.time()``, counts whole milliseconds, and
its timers fire to the millisecond. Code that arms a timer for a ``time.monotonic()`` instant
uses :func:`call_at_monotonic`, which works on both loops.
"""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

T = TypeVar("T")

ENV = "MOCAPD_EVENT_LOOP"


def loop_name() -> str:
    """The loop :func:`run` will use: ``uvloop`` or ``asyncio``."""
    if os.environ.get(ENV, "").strip().lower() == "asyncio":
        return "asyncio"
    try:
        import uvloop  # noqa: F401
    except ImportError:
        return "asyncio"
    return "uvloop"


def run(main: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run(main)`` on the loop :func:`loop_name` names."""
    if loop_name() == "uvloop":
        import uvloop

        return uvloop.run(main)
    return asyncio.run(main)


def call_at_monotonic(when: float, callback: Callable[[], object]) -> asyncio.TimerHandle:
    """Call ``callback`` at ``time.monotonic()`` instant ``when`` (or as soon after as the
    loop's timers allow), whatever the loop's own clock."""
    delay = max(0.0, when - time.monotonic())
    return asyncio.get_running_loop().call_later(delay, callback)
