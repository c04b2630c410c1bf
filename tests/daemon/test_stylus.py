"""The stylus button as a field of the published entry, end to end in process.

The emulated device is set up by the driver's own conversation (with ``stylus: true``) and
told when the button is pressed; its bytes go through the daemon's pipeline, and the
published frames must carry ``"button"`` exactly then, on measured entries only.
"""

from __future__ import annotations

import json

import pytest

from mocapd.config import parse_config
from mocapd.drivers.registry import get_driver
from mocapd.emulator.device import MotionSamples, set_up
from mocapd.emulator.models import make_device
from mocapd.emulator.motion import generated_arm
from mocapd.pipeline.chain import Pipeline
from mocapd.pipeline.wire import decode

CONFIG = """\
tracker:
  driver: {driver}
  rate_hz: {rate}
  stations: [1, 2]
  output: {output}
  controls: {{1: {{stylus: true}}, 2: {{stylus: true}}}}
skeleton: {{2: 1}}
fill: {{mode: hold, max_gap_frames: 10, lookahead_frames: 3}}
"""
CASES = {
    "liberty": ("[2, 4, 8, 9, 10, 1]", 240.0),
    "fastrak": ("[2, 4, 16, 1]", 60.0),
    "flock": ("[2, 4, 1]", 100.0),
}
PRESSES = {1: [(10, 19)], 2: [(15, 15), (30, 31)]}


@pytest.mark.parametrize("driver", sorted(CASES))
def test_published_entries_carry_the_button_when_it_is_pressed(driver: str) -> None:
    output, rate = CASES[driver]
    config = parse_config(CONFIG.format(driver=driver, rate=rate, output=output))
    pipeline = Pipeline(config)
    settings = config.tracker.device_settings()
    motion = generated_arm(seconds=2.0, rate_hz=rate, n_stations=2, seed=3)
    device = make_device(driver, None, (1, 2), MotionSamples(motion, (1, 2), loop=False), 0.0)
    device.presses = PRESSES
    set_up(device, get_driver(driver).setup(settings), 0.1)
    messages = []
    for index in range(40):
        due = device.next_due()
        frame = device.frame(due)
        if index == 25:  # station 2's record lost: its fill must not say it was pressed
            frame.records = frame.records[:1]
        messages += pipeline.feed(b"".join(r.data for r in frame.records), due)
    messages += pipeline.finish(device.next_due())
    frames = [decode(m.payload) for m in messages if m.kind == "frame"]
    assert len(frames) == 40
    for index, f in enumerate(frames):
        for e in f.stations:
            if e.state != "measured":
                assert (index, e.id) == (25, 2) and e.button is None
                continue
            down = any(lo <= index <= hi for lo, hi in PRESSES[e.id])
            assert e.button == int(down), (index, e)
    text = messages[12].payload
    assert b'"button":1' in text and json.loads(text)["stations"][0]["button"] == 1
