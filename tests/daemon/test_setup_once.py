"""A set-up step taken once (a boresight) is not redone when the link is set up again.

The boresight takes the sensor's pose at the moment of the command; after a reconnect the
device still has it (only a power cycle loses it), and redoing it would take whatever pose
the sensor has then. Played on a real pty with the device side of ``test_serial_input``.
"""

from __future__ import annotations

import asyncio

from test_serial_input import SETUP, Device

from mocapd.drivers.base import SetupStep
from mocapd.live.sdnotify import Notifier
from mocapd.live.serial_input import PortSettings, SerialInput

ONCE = SetupStep(b"bore\r", "boresight", once=True)


def test_a_step_taken_once_is_not_replayed_after_a_reconnect() -> None:
    dev = Device()
    chunks: list[bytes] = []
    steps = [SETUP[0], ONCE, *SETUP[1:]]

    async def scenario() -> SerialInput:
        dev.serve(asyncio.get_running_loop())
        inp = SerialInput(
            PortSettings(dev.path, 115200),
            steps,
            [SetupStep(b"stop\r", "stop streaming")],
            on_chunk=lambda data, t: chunks.append(data),
            on_state=lambda state, detail: None,
            on_reset=lambda: None,
            silence_timeout_s=0.3,
            backoff_s=(0.05, 0.1),
            notifier=Notifier({}),
        )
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
    assert inp.reopens >= 1
    assert dev.heard.startswith(b"stop\rbore\rhello\rgo\rstop\rhello\rgo\r"), dev.heard
    assert dev.heard.count(b"bore\r") == 1
