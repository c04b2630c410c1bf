"""The serial supervisor on a real pty: set-up replies checked, chunks timed, loss survived.

The test plays the device on the pty's master side with a few lines of its own, so that each
behaviour (an answer, no answer, a hang-up, silence) is under its control; the emulator-backed
tests in test_e2e_* run the same code against the drivers' emulator.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import tty
from dataclasses import dataclass

import pytest

from mocapd.drivers.base import SetupStep, UnexpectedReply
from mocapd.live.sdnotify import Notifier
from mocapd.live.serial_input import PortSettings, SerialError, SerialInput


@dataclass
class Expect:
    """Reply check for a fixed answer (the drivers' checks follow the same protocol)."""

    answer: bytes
    description: str = "the answer OK"

    def __call__(self, received: bytes) -> int | None:
        if received.startswith(self.answer):
            return len(self.answer)
        if not self.answer.startswith(received[: len(self.answer)]):
            raise UnexpectedReply(f"not {self.answer!r}")
        return None


SETUP = [
    SetupStep(b"stop\r", "stop streaming", settle_s=0.05),
    SetupStep(b"hello\r", "the hello command", expect=Expect(b"OK\r\n"), timeout_s=0.5),
    SetupStep(b"go\r", "start streaming"),
]


class Device:
    """The master side of a pty, answering ``hello`` and streaming after ``go``."""

    def __init__(self) -> None:
        self.master, slave = os.openpty()
        tty.setraw(self.master)
        self.path = os.ttyname(slave)
        self.slave = slave  # kept open so the slave exists until pyserial has it
        self.heard = b""

    def serve(self, loop: asyncio.AbstractEventLoop, answer: bytes = b"OK\r\n") -> None:
        def readable() -> None:
            try:
                data = os.read(self.master, 1024)
            except OSError:
                loop.remove_reader(self.master)
                return
            self.heard += data
            if data.endswith(b"hello\r"):
                os.write(self.master, answer)
            if data.endswith(b"go\r"):
                os.write(self.master, b"DATA1")

        loop.add_reader(self.master, readable)

    def close(self) -> None:
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


def _input(dev: Device, chunks: list[bytes], states: list[str], **kw: float) -> SerialInput:
    return SerialInput(
        PortSettings(dev.path, 115200),
        SETUP,
        [SetupStep(b"stop\r", "stop streaming")],
        on_chunk=lambda data, t: chunks.append(data),
        on_state=lambda state, detail: states.append(state),
        on_reset=lambda: states.append("reset"),
        silence_timeout_s=kw.get("silence", 5.0),
        backoff_s=(0.05, 0.1),
        notifier=Notifier({}),
    )


def test_setup_then_stream_and_stop() -> None:
    dev = Device()
    chunks: list[bytes] = []
    states: list[str] = []

    async def scenario() -> None:
        dev.serve(asyncio.get_running_loop())
        inp = _input(dev, chunks, states)
        await inp.start()
        for _ in range(100):
            if b"".join(chunks) == b"DATA1":
                break
            await asyncio.sleep(0.01)
        await inp.stop()
        await asyncio.sleep(0.05)

    try:
        asyncio.run(scenario())
    finally:
        dev.close()
    assert dev.heard == b"stop\rhello\rgo\rstop\r"
    assert b"".join(chunks) == b"DATA1"
    assert states == ["starting", "streaming", "stopped"]


def test_wrong_answer_names_port_command_and_expectation() -> None:
    dev = Device()

    async def scenario() -> None:
        dev.serve(asyncio.get_running_loop(), answer=b"ERR\r\n")
        await _input(dev, [], []).start()

    with pytest.raises(SerialError) as err:
        asyncio.run(scenario())
    dev.close()
    msg = str(err.value)
    assert dev.path in msg and "the hello command" in msg and "the answer OK" in msg
    assert "b'ERR" in msg


def test_no_answer_is_a_clear_error() -> None:
    dev = Device()  # nobody serves the master side

    async def scenario() -> None:
        await _input(dev, [], []).start()

    with pytest.raises(SerialError) as err:
        asyncio.run(scenario())
    dev.close()
    msg = str(err.value)
    assert msg.startswith(f"{dev.path}: no answer to the hello command within 0.5 s")
    assert "got no answer at all" in msg


def test_missing_port_is_a_clear_error() -> None:
    async def scenario() -> None:
        dev = Device()
        dev.close()
        await _input(dev, [], []).start()

    with pytest.raises(SerialError, match="cannot open the port"):
        asyncio.run(scenario())


def test_silence_reopens_and_sets_up_again() -> None:
    dev = Device()
    chunks: list[bytes] = []
    states: list[str] = []

    async def scenario() -> SerialInput:
        dev.serve(asyncio.get_running_loop())
        inp = _input(dev, chunks, states, silence=0.3)
        await inp.start()
        runner = asyncio.create_task(inp.run())
        for _ in range(300):
            if inp.reopens >= 1 and b"".join(chunks) == b"DATA1DATA1":
                break
            await asyncio.sleep(0.01)
        await inp.stop()
        await runner
        return inp

    inp = asyncio.run(scenario())
    dev.close()
    assert inp.reopens >= 1 and inp.losses.get("silence", 0) >= 1
    assert dev.heard.startswith(b"stop\rhello\rgo\rstop\rhello\rgo\r")
    assert states[:5] == ["starting", "streaming", "reset", "reconnecting", "streaming"]
