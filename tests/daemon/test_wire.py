"""The wire format: numbers printed right, field rules per state, valid JSON, round trip."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from mocapd.daemon import wire
from mocapd.daemon.frames import Reason, State
from mocapd.daemon.wire import Batch, Encoder, format_numbers

DECIMALS = {"pos": 4, "euler": 4, "quat": 6}


def text_of(cells: np.ndarray) -> list[str]:
    return [bytes(c[c != 0]).decode() for c in cells.reshape(-1, cells.shape[-1])]


@pytest.mark.parametrize("decimals", [3, 4, 6])
def test_numbers_print_to_their_precision_with_python_rounding(decimals: int) -> None:
    rng = np.random.default_rng(decimals)
    v = np.concatenate(
        [
            rng.uniform(-99999, 99999, 3000),
            rng.uniform(-1, 1, 3000),
            rng.normal(0, 1e-5, 500),  # rounds to zero: printed without a sign
            [0.0, -0.0, 1.0, -1.0, 99999.4, 0.5, 12.34565],
        ]
    )
    out = text_of(format_numbers(v[:, None], np.array([decimals])))
    pattern = re.compile(rf"-?\d+\.\d{{{decimals}}}")
    for x, s in zip(v.tolist(), out, strict=True):
        assert pattern.fullmatch(s), s
        assert abs(float(s) - x) <= 0.5 * 10**-decimals * (1 + 1e-9), (x, s)
        assert not re.fullmatch(r"-0\.0*", s), s
        assert s == f"{x:.{decimals}f}".replace("-0." + "0" * decimals, "0." + "0" * decimals) or (
            # half-way cases of the binary value scaled may round the other way
            abs(abs(x) * 10**decimals % 1 - 0.5) < 1e-6
        )


def batch(n: int, stations: int, rng: np.random.Generator) -> Batch:
    return Batch(
        seq=np.arange(100, 100 + n, dtype=np.int64),
        time=np.arange(n) / 240.0 + 1000.0,
        state=rng.integers(0, 4, size=(n, stations)).astype(np.int8),
        reason=rng.integers(1, len(Reason), size=(n, stations)).astype(np.int8),
        pos=rng.uniform(-200, 200, size=(n, stations, 3)),
        euler=rng.uniform(-180, 180, size=(n, stations, 3)),
        quat=rng.uniform(-1, 1, size=(n, stations, 4)),
        error=np.where(rng.random((n, stations)) < 0.2, rng.integers(1, 300, (n, stations)), 0),
    )


@pytest.mark.parametrize("correction", [False, True])
def test_every_frame_is_json_with_the_fields_its_states_call_for(correction: bool) -> None:
    rng = np.random.default_rng(1)
    b = batch(200, 5, rng)
    b.reason[b.state == State.MEASURED] = Reason.NONE
    ids = (1, 2, 5, 7, 12)
    payloads = Encoder(ids, "cm").encode(b, correction=correction)
    assert len(payloads) == 200
    for i, p in enumerate(payloads):
        assert b"\n" not in p
        obj = json.loads(p)
        assert obj["v"] == wire.VERSION and obj["seq"] == 100 + i
        assert obj["time"] == pytest.approx(b.time[i], abs=1e-6)
        assert obj.get("correction", False) is correction
        assert [e["id"] for e in obj["stations"]] == list(ids)
        for j, e in enumerate(obj["stations"]):
            state = State(int(b.state[i, j]))
            assert e["state"] == wire.STATE_NAMES[state]
            if state == State.MEASURED:
                assert "reason" not in e
            else:
                assert e["reason"] == wire.REASON_NAMES[int(b.reason[i, j])]
            if state == State.LOST:
                assert not {"pos", "euler", "quat"} & e.keys()
            else:
                for key, arr in (("pos", b.pos), ("euler", b.euler), ("quat", b.quat)):
                    tol = 0.5 * 10 ** -DECIMALS[key] + 1e-12
                    np.testing.assert_allclose(e[key], arr[i, j], rtol=0, atol=tol)
            assert e.get("error", 0) == int(b.error[i, j])


def test_an_entry_without_finite_numbers_goes_out_lost_never_as_numbers() -> None:
    rng = np.random.default_rng(2)
    b = batch(3, 2, rng)
    b.state[:] = State.FILLED
    b.pos[1, 0, 2] = np.nan
    b.euler[2, 1, 0] = 1e7
    frames = [json.loads(p) for p in Encoder((1, 2), "cm").encode(b)]
    assert frames[1]["stations"][0]["state"] == "lost" and "pos" not in frames[1]["stations"][0]
    assert frames[2]["stations"][1]["state"] == "lost"
    assert frames[0]["stations"][0]["state"] == "filled"


def test_position_decimals_follow_the_unit() -> None:
    b = batch(1, 1, np.random.default_rng(3))
    b.state[:] = State.MEASURED
    b.pos[0, 0] = (1.23456789, -2.0, 0.000123456)
    for units, text in (("mm", "1.235"), ("m", "1.234568"), ("in", "1.2346")):
        p = Encoder((1,), units).encode(b)[0].decode()
        assert f'"pos":[{text},' in p


def test_decode_reads_back_what_encode_wrote() -> None:
    rng = np.random.default_rng(4)
    b = batch(20, 3, rng)
    b.reason[b.state == State.MEASURED] = Reason.NONE
    for i, p in enumerate(Encoder((1, 2, 3), "cm").encode(b, correction=True)):
        f = wire.decode(p)
        assert f.seq == 100 + i and f.correction
        for j, e in enumerate(f.stations):
            assert e.state == wire.STATE_NAMES[int(b.state[i, j])]
            assert (e.pos is None) == (b.state[i, j] == State.LOST)
    with pytest.raises(wire.WireError, match="version"):
        wire.decode(b'{"v": 99, "seq": 1, "time": 0, "stations": []}')
    with pytest.raises(wire.WireError):
        wire.decode(b"not json")
