"""``mocapd emulate``: play a motion as a tracker on a pseudo-terminal, with faults on demand."""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from mocapd.drivers.base import DeviceSettings
from mocapd.drivers.registry import get_driver
from mocapd.emulator.controls import parse_presses
from mocapd.emulator.device import MotionSamples
from mocapd.emulator.faults import FaultInjector, parse_faults
from mocapd.emulator.models import emulated_drivers, make_device
from mocapd.emulator.motion import MotionError, generated_arm, load_motion
from mocapd.emulator.runner import Emulation, run_pty

HELP = "emulate a tracker on a pseudo-terminal (prints the pty path first), with faults"

GENERATED_SECONDS = 20.0


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--driver", required=True, choices=emulated_drivers())
    parser.add_argument("--model", help="device model within the driver (e.g. latus)")
    parser.add_argument(
        "--motion",
        default="generated",
        help="'generated' (seeded arm motion) or a .bvh/.traj/.csv/.jsonl file",
    )
    parser.add_argument("--stations", default="1,2,3", help="station numbers, e.g. 1,2,3")
    parser.add_argument("--rate", type=float, help="frame rate in Hz (default: the device's)")
    parser.add_argument("--link", type=Path, help="make this path a symlink to the pty")
    parser.add_argument("--seed", type=int, default=0, help="seed of motion and faults")
    parser.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KIND=VALUE",
        help="drop_frame, drop_record, truncate, bitflip, garbage, stall, out_of_range, unplug, "
        "reset (the device's frame counter and clock restart) "
        "= a rate (0.01) or frames (@100-104 or drop_frames=100-104[:STATION+STATION]); "
        "stall_s, garbage_max, out_of_range_frames = numbers",
    )
    parser.add_argument("--fault-log", type=Path, help="write each injected fault as a JSON line")
    parser.add_argument(
        "--press",
        action="append",
        default=[],
        metavar="STATION=FRAMES",
        help="hold the stylus button of STATION down in these streamed frames, e.g. 1=100-150",
    )
    parser.add_argument("--duration", type=float, help="stop after this many seconds")
    parser.add_argument("--loop", action="store_true", help="repeat the motion at its end")
    parser.add_argument(
        "--reopen-after",
        type=float,
        metavar="S",
        help="after an unplug fault, open a new pty (same --link) after S seconds",
    )


def _stations(text: str) -> tuple[int, ...]:
    try:
        stations = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise ValueError(f"--stations: {text!r} is not a list of numbers") from None
    if not stations:
        raise ValueError("--stations: none given")
    return stations


def main(args: argparse.Namespace) -> int:
    try:
        stations = _stations(args.stations)
        spec = parse_faults(args.fault)
        presses = parse_presses(args.press)
        driver = get_driver(args.driver)
        settings = DeviceSettings(stations=stations, model=args.model)
        for problem in driver.validate(settings):
            if problem.startswith("stations"):
                raise ValueError(f"--{problem}")
        rate = args.rate or driver.default_rate_hz
        if args.motion == "generated":
            seconds = args.duration or GENERATED_SECONDS
            motion = generated_arm(
                seconds=seconds + 1.0, rate_hz=rate, n_stations=len(stations), seed=args.seed
            )
        else:
            motion = load_motion(args.motion)
        samples = MotionSamples(motion, stations, loop=args.loop)
        # Check driver, model and stations now, so a bad option fails before the pty exists.
        make_device(args.driver, args.model, stations, samples, 0.0, args.rate)
    except (ValueError, MotionError) as exc:
        print(f"mocapd emulate: {exc}", file=sys.stderr)
        return 2

    def make(now: float, log: Callable[[dict[str, Any]], None]) -> Emulation:
        device = make_device(args.driver, args.model, stations, samples, now, args.rate)
        device.presses = presses
        return Emulation(device, FaultInjector(spec, args.seed, log))

    with contextlib.ExitStack() as stack:
        fault_log: IO[str] | None = None
        if args.fault_log is not None:
            fault_log = stack.enter_context(open(args.fault_log, "w", encoding="utf-8"))
        return run_pty(
            make,
            link=args.link,
            duration_s=args.duration,
            reopen_after_s=args.reopen_after,
            fault_log=fault_log,
        )
