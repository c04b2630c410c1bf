"""An emulated device played into the real pipeline, in process: the device model set up by the
driver's own set-up conversation, its faults logged, every frame fed at its due time (as the
live daemon reads a pty) or all at once (as ``replay`` does). The oracle is what the emulator
was told: the motion it played and its fault log."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mocapd.config import parse_config
from mocapd.drivers.registry import get_driver
from mocapd.emulator.device import MotionSamples, set_up
from mocapd.emulator.faults import FaultInjector, parse_faults
from mocapd.emulator.models import make_device
from mocapd.emulator.motion import Motion
from mocapd.emulator.runner import Emulation
from mocapd.pipeline.chain import Pipeline
from mocapd.pipeline.wire import Frame, decode


@dataclass
class Played:
    """What went out, and what the emulator says it did."""

    frames: list[Frame]
    """The final version of each frame, in ``seq`` order of first appearance."""
    seqs: list[int]
    """``seq`` of every frame message (not corrections), in order."""
    faults: list[dict[str, Any]]
    stats: dict[str, int | float]
    published: list[Frame]
    """Every frame message and correction, in the order they went out."""


def config_text(
    driver: str, stations: tuple[int, ...], units: str = "cm", extra_tracker: str = "",
    extra_fill: str = "",
) -> str:  # fmt: skip
    """A configuration of the driver's defaults (rate included) with a generous hold bound."""
    tracker = f"driver: {driver}, units: {units}, stations: {list(stations)}{extra_tracker}"
    return (
        f"tracker: {{{tracker}}}\n"
        f"fill: {{mode: hold, max_gap_frames: 30, max_delay_s: 30.0{extra_fill}}}\n"
    )


def play(
    config: str,
    motion: Motion,
    frames: int,
    faults: tuple[str, ...] = (),
    seed: int = 1,
    batch: bool = False,
    rate_hz: float | None = None,
    loop: bool = True,
    damage: Callable[[int, bytes], bytes] | None = None,
) -> Played:
    """Set the device up with the driver's conversation, stream ``frames`` frames of
    ``motion`` (the device station ``stations[i]`` plays motion station ``i``) into a
    :class:`Pipeline`: one frame a read at its due time, or all in one ``feed_many``;
    ``rate_hz``: the device's rate, if not its own; without ``loop``, the motion plays once
    (and fewer frames may come); ``damage``: what the line makes of frame ``i``'s bytes."""
    cfg = parse_config(config)
    t = cfg.tracker
    driver = get_driver(t.driver)
    samples = MotionSamples(motion, t.stations, loop=loop)
    device = make_device(t.driver, t.model, t.stations, samples, 0.0, rate_hz)
    log: list[dict[str, Any]] = []
    emu = Emulation(device, FaultInjector(parse_faults(list(faults)), seed, log.append))
    set_up(device, driver.setup(t.device_settings()))
    pipe = Pipeline(cfg)
    chunks: list[tuple[float, bytes]] = []
    for _ in range(frames):
        due = emu.next_due()
        out = None if due is None else emu.tick(due)
        if due is None or out is None:
            break  # the motion ended (``loop``: False)
        data = out.data if damage is None else damage(len(chunks), out.data)
        chunks.append((due + 0.0005, data))
    messages = []
    if batch:
        messages += pipe.feed_many(chunks)
    else:
        for at, data in chunks:
            messages += pipe.poll(at) + pipe.feed(data, at)
    messages += pipe.finish(chunks[-1][0] + 60.0)
    by_seq: dict[int, Frame] = {}
    seqs = []
    published = [decode(m.payload) for m in messages]
    for f in published:
        if not f.correction:
            seqs.append(f.seq)
        by_seq[f.seq] = f
    return Played([by_seq[s] for s in dict.fromkeys(seqs)], seqs, log, pipe.stats, published)


def still(motion: Motion, station_index: int, noise_cm: float, seed: int = 0) -> Motion:
    """``motion`` with one station at rest at its first pose, plus position noise of
    ``noise_cm`` (standard deviation; 0: exact repeats)."""
    pos = motion.positions.copy()
    rot = motion.rotations.copy()
    pos[:, station_index] = pos[0, station_index]
    rot[:, station_index] = rot[0, station_index]
    if noise_cm:
        rng = np.random.default_rng(seed)
        pos[:, station_index] += rng.normal(0.0, noise_cm, pos[:, station_index].shape)
    return Motion(motion.rate_hz, motion.stations, motion.parents, pos, rot, "still")
