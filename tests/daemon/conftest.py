"""Fixtures for the daemon's live tests: a Mosquitto of our own, subscribers, mocapd processes.

The shared parts themselves are in ``livekit.py``, so that tests can import the types.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from livekit import Broker, Proc, Subscriber, mocapd_cmd


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Broker]:
    d = tmp_path / "broker"
    d.mkdir()
    b = Broker(d)
    b.start()
    yield b
    b.stop()


@pytest.fixture
def subscribe(broker: Broker) -> Iterator[Callable[..., Subscriber]]:
    subs: list[Subscriber] = []

    def make(topics: list[str], qos: int = 0, client_id: str | None = None) -> Subscriber:
        s = Subscriber(broker.port, topics, qos, client_id).start()
        subs.append(s)
        return s

    yield make
    for s in subs:
        s.stop()


@pytest.fixture
def spawn() -> Iterator[Callable[..., Proc]]:
    """Start ``mocapd`` sub-commands; whatever is still running at the end is killed."""
    procs: list[Proc] = []

    def make(*args: str, env: dict[str, str] | None = None) -> Proc:
        p = Proc(mocapd_cmd(*args), env)
        procs.append(p)
        return p

    yield make
    for p in procs:
        # pytest shows a fixture's teardown output only for a test that failed: what each
        # daemon said is then in the report
        head = f"--- {' '.join(p.args[-3:])}: exit {p.proc.poll()}, stderr (tail):"
        print(head, p.stderr[-4000:], sep="\n")
        p.close()
