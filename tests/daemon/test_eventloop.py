"""The live commands' event loop: uvloop when installed, asyncio when asked for or missing."""

from __future__ import annotations

import asyncio
import time

import pytest

from mocapd.live import eventloop


def test_uvloop_is_the_default_where_installed(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("uvloop")
    monkeypatch.delenv(eventloop.ENV, raising=False)
    assert eventloop.loop_name() == "uvloop"

    async def loop_module() -> str:
        return type(asyncio.get_running_loop()).__module__

    assert eventloop.run(loop_module()).startswith("uvloop")


def test_environment_forces_asyncio(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(eventloop.ENV, "asyncio")
    assert eventloop.loop_name() == "asyncio"

    async def loop_module() -> str:
        return type(asyncio.get_running_loop()).__module__

    assert eventloop.run(loop_module()).startswith("asyncio")


@pytest.mark.parametrize("name", ["asyncio", "uvloop"])
def test_call_at_monotonic_is_on_time_on_both_loops(
    name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """uvloop's loop.time() counts milliseconds from its own origin: a call_at with a
    time.monotonic() instant would be off; call_at_monotonic is not (to the loop's timer
    resolution, 1 ms on uvloop)."""
    if name == "uvloop":
        pytest.importorskip("uvloop")
        monkeypatch.delenv(eventloop.ENV, raising=False)
    else:
        monkeypatch.setenv(eventloop.ENV, "asyncio")

    async def fired_after() -> float:
        done: asyncio.Future[float] = asyncio.get_running_loop().create_future()
        start = time.monotonic()
        eventloop.call_at_monotonic(start + 0.05, lambda: done.set_result(time.monotonic()))
        return await done - start

    late = eventloop.run(fired_after())
    assert 0.048 <= late < 0.2
