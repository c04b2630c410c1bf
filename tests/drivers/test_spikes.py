"""A flipped bit inside a float moves a value by a power of two and passes every check a record
offers; under the jump gate it was published as measured. A record that leaves both its
neighbours and comes back, further than a body moves, is corrupt and filled: checked against
what the emulator was told to send."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mocapd.config import parse_config
from mocapd.drivers.registry import get_driver
from mocapd.emulator.motion import generated_arm
from mocapd.interp import euler_to_matrix, matrix_to_quat
from tests.drivers.emulated import config_text, play

FRAMES = 300
STATIONS = (1, 2, 3)
HITS = {100: (1, 4), 200: (2, None)}
"""Frame -> (station index, byte offset of the float in the values, None: the largest angle)."""


def _flip_top_mantissa_bit(data: bytes, at: int) -> bytes:
    """The float32 at ``at`` with bit 22 flipped: it moves by a quarter of its power of two."""
    out = bytearray(data)
    out[at + 2] ^= 0x40
    return bytes(out)


def _values_offset(cfg: str) -> int:
    t = parse_config(cfg).tracker
    dec = get_driver(t.driver).decoder(t.device_settings(), packed=True)
    return int(dec.framing.layout.packed.offsets.spans[0][0])  # type: ignore[attr-defined]


@pytest.mark.parametrize("mode,batch", [("hold", False), ("hold", True), ("predict", False)],
                         ids=["hold-live", "hold-replay", "predict"])  # fmt: skip
def test_a_flipped_bit_within_the_gate_is_corrupt_and_filled(mode: str, batch: bool) -> None:
    cfg = config_text("liberty", STATIONS, "cm", ", output: [2, 4, 8, 9, 1]")
    cfg = cfg.replace("mode: hold", f"mode: {mode}")
    motion = generated_arm(seconds=FRAMES / 240 + 2, rate_hz=240.0, n_stations=3, seed=3)
    values = _values_offset(cfg)
    moved: dict[tuple[int, int], float] = {}

    def damage(i: int, data: bytes) -> bytes:
        if i not in HITS:
            return data
        j, at = HITS[i]
        size = len(data) // len(STATIONS)
        floats = np.frombuffer(data, "<f4", 6, j * size + values).astype(np.float64)
        if at is None:  # the angle of largest magnitude: bit 22 moves it 16 to 64 degrees
            at = 12 + 4 * int(np.argmax(np.abs(floats[3:])))
        v = floats[at // 4]
        moved[(i, j)] = 2.0 ** (math.frexp(v)[1] - 2)
        return _flip_top_mantissa_bit(data, j * size + values + at)

    out = play(cfg, motion, FRAMES, batch=batch, damage=damage)
    # Within the gate (16.7 cm, 83 degrees a frame at 240 Hz), beyond the spike bound (2.9 cm,
    # 10.7 degrees from the neighbours' midpoint).
    assert 4.0 <= moved[(100, 1)] <= 16.0 and 16.0 <= moved[(200, 2)] <= 64.0, moved
    first = out.seqs[0]
    assert out.seqs == list(range(first, first + FRAMES)), "each frame once, in order"
    for i, frame in enumerate(out.frames):
        for j, e in enumerate(frame.stations):
            truth_q = matrix_to_quat(motion.rotations[first + i, j])  # the sample it played
            turn = math.degrees(2 * math.acos(min(1.0, abs(float(
                matrix_to_quat(euler_to_matrix(np.array(e.euler))) @ truth_q)))))  # fmt: skip
            off = float(np.linalg.norm(np.array(e.pos) - motion.positions[first + i, j]))
            if (i, j) in moved:
                assert (e.state, e.reason) == ("filled", "corrupt"), (i, j, e)
                assert off < 0.5 and turn < 2.0, (i, j, off, turn)
            else:
                assert e.state == "measured", (i, j, e)
                assert off < 1e-3 and turn < 1e-3, (i, j, off, turn)
    assert out.stats["spikes"] == 2 and out.stats["glitch"] == 0, out.stats
    # Not even for a while: in predict mode the frame goes out with the spike predicted, and is
    # corrected to the fill.
    for f in out.published:
        for i, j in moved:
            if f.seq == first + i:
                assert f.stations[j].state != "measured", (f.seq, f.correction, f.stations[j])
