"""The wire format: numbers printed right, field rules per state, valid JSON, round trip."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from mocapd.pipeline import wire
from mocapd.pipeline.frames import Batch, Reason, State
from mocapd.pipeline.wire import Encoder

DECIMALS = {"pos": 4, "euler": 4, "quat": 6}


UNITS_OF_DECIMALS = {3: "mm", 4: "cm", 6: "m"}


def printed_positions(values: np.ndarray, decimals: int) -> list[str]:
    """The texts the encoder prints for ``values`` as position coordinates (3 a frame)."""
    pos = values.reshape(-1, 1, 3)
    n = pos.shape[0]
    b = Batch(
        seq=np.arange(n, dtype=np.int64),
        time=np.zeros(n),
        state=np.zeros((n, 1), dtype=np.int8),
        reason=np.zeros((n, 1), dtype=np.int8),
        pos=pos,
        euler=np.zeros((n, 1, 3)),
        quat=np.zeros((n, 1, 4)),
        error=np.zeros((n, 1), dtype=np.int64),
    )
    texts: list[str] = []
    for p in Encoder((1,), UNITS_OF_DECIMALS[decimals]).encode(b):
        m = re.search(rb'"pos":\[([^\]]*)\]', p)
        assert m, p
        texts += m.group(1).decode().split(",")
    return texts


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
    out = printed_positions(v, decimals)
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


def reference_payload(b: Batch, i: int, ids: tuple[int, ...], units: str, corr: bool) -> bytes:
    """Frame ``i`` of ``b`` as the documented rules print it, in plain Python, one number at a
    time: half to even of the binary value scaled (``round`` of the float product, as
    ``np.rint``), no sign on a number that rounds to 0, an entry with a number that is not
    finite or rounds to 100000 or more goes out lost."""
    decimals = [wire.POSITION_DECIMALS[units]] * 3 + [wire.EULER_DECIMALS] * 3
    decimals += [wire.QUAT_DECIMALS] * 4

    def number(x: float, d: int) -> str | None:
        if not math.isfinite(x):
            return None
        k = round(abs(x) * 10.0**d)
        if k >= 10 ** (5 + d):
            return None
        return ("-" if x < 0 and k else "") + f"{k // 10**d}.{k % 10**d:0{d}d}"

    entries = []
    for j, sid in enumerate(ids):
        values = [*b.pos[i, j].tolist(), *b.euler[i, j].tolist(), *b.quat[i, j].tolist()]
        texts = [number(x, d) for x, d in zip(values, decimals, strict=True)]
        state, reason = int(b.state[i, j]), int(b.reason[i, j])
        if None in texts:
            state = State.LOST
        e = f'{{"id":{sid},"state":"{wire.STATE_NAMES[state]}"'
        if reason:
            e += f',"reason":"{wire.REASON_NAMES[reason]}"'
        if state != State.LOST:
            t = [str(x) for x in texts]
            e += f',"pos":[{",".join(t[:3])}],"euler":[{",".join(t[3:6])}]'
            e += f',"quat":[{",".join(t[6:])}]'
        if b.error[i, j]:
            e += f',"error":{min(max(int(b.error[i, j]), 0), 99999)}'
        entries.append(e + "}")
    head = f'{{"v":1,"seq":{int(b.seq[i])},"time":{float(b.time[i]):.6f}'
    head += ',"correction":true' if corr else ""
    return (head + ',"stations":[' + ",".join(entries) + "]}").encode()


def awkward_batch(n: int, stations: int, rng: np.random.Generator, kind: int) -> Batch:
    """Every state and reason, error codes, lost entries, non-finite and out-of-range numbers,
    -0.0, numbers that round to 0, half-way cases; ``kind`` 0 is all measured (the steady
    state), 1 adds error codes only, 2 everything."""

    def values(shape: tuple[int, ...], span: float) -> np.ndarray:
        v = rng.uniform(-span, span, shape)
        m = rng.random(shape)
        v[m < 0.05] = rng.normal(0, 1e-5, int((m < 0.05).sum()))
        v[(m >= 0.05) & (m < 0.08)] = -0.0
        for lo, hi, d in ((0.08, 0.12, 3), (0.12, 0.16, 4), (0.16, 0.2, 6)):
            h = (m >= lo) & (m < hi)
            v[h] = (np.floor(v[h] * 10**d) + 0.5) / 10**d  # half-way, as far as binary allows
        big = (m >= 0.2) & (m < 0.23)
        v[big] = rng.uniform(-99999.99, 99999.99, int(big.sum()))
        edge = (m >= 0.23) & (m < 0.24)
        near = [99999.99994, -99999.99996, 99999.9999996, 1e5, -1e5]
        v[edge] = rng.choice(near, int(edge.sum()))
        return v

    pos, euler = values((n, stations, 3), 300), values((n, stations, 3), 180)
    quat = values((n, stations, 4), 1)
    if kind == 2:
        bad = rng.random((n, stations)) < 0.03
        pos[bad, 1] = rng.choice([np.nan, np.inf, -np.inf, 2e7], int(bad.sum()))
    shape = (n, stations)
    zeros = np.zeros(shape, dtype=np.int8)
    return Batch(
        seq=rng.integers(0, 2**40) + np.arange(n, dtype=np.int64),
        time=rng.uniform(0, 1e6) + np.arange(n) / 240.0,
        state=rng.integers(0, len(State), shape).astype(np.int8) if kind == 2 else zeros,
        reason=rng.integers(0, len(Reason), shape).astype(np.int8) if kind == 2 else zeros,
        pos=pos,
        euler=euler,
        quat=quat,
        error=np.where(rng.random(shape) < 0.2, rng.integers(-5, 200000, shape), 0) * (kind > 0),
    )


def frame(b: Batch, i: int) -> Batch:
    z = slice(i, i + 1)
    return Batch(
        b.seq[z], b.time[z], b.state[z], b.reason[z], b.pos[z], b.euler[z], b.quat[z], b.error[z]
    )


@pytest.mark.parametrize("units", ["cm", "mm", "m"])
@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6, 7, 8, 9, 20, 300, 700])
def test_a_batch_encodes_as_its_frames_one_by_one_and_as_the_rules_say(units: str, n: int) -> None:
    """A replay (large batches) must publish byte for byte what the live daemon (one frame, or a
    few, a call) published, and both what the documented rules print."""
    rng = np.random.default_rng(n)
    for kind in (0, 1, 2):
        stations = int(rng.choice([1, 3, 16]))
        ids = tuple(int(i) for i in rng.choice([*range(1, 300), 12345], stations, replace=False))
        enc = Encoder(ids, units)
        b = awkward_batch(n, stations, rng, kind)
        for corr in (False, True):
            whole = enc.encode(b, correction=corr)
            assert len(whole) == n
            for i in rng.choice(n, min(n, 40), replace=False).tolist():
                want = reference_payload(b, i, ids, units, corr)
                assert whole[i] == want, (kind, i)
                assert enc.encode(frame(b, i), correction=corr) == [want], (kind, i)
                json.loads(want)


def test_a_number_that_rounds_to_100000_goes_out_lost() -> None:
    b = batch(1, 2, np.random.default_rng(5))
    b.state[:] = State.MEASURED
    b.reason[:] = Reason.NONE
    b.error[:] = 0
    b.pos[0, 0, 0] = 99999.99994  # 99999.9999 in cm
    b.pos[0, 1, 0] = -99999.99996  # would be -100000.0000
    (p,) = Encoder((1, 2), "cm").encode(b)
    e = json.loads(p)["stations"]
    assert e[0]["pos"][0] == 99999.9999 and b'"pos":[99999.9999,' in p
    assert e[1] == {"id": 2, "state": "lost"}
