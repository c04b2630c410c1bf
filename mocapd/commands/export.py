"""``mocapd export IN -o OUT.{c3d,trc,csv} [-c CONFIG] [--units U]``: frames for analysis tools.

``IN`` is a JSONL run (``mocapd run --jsonl``, ``mocapd replay -o``) or a capture, replayed here
with its configuration (the one an MCAP capture carries, or ``-c``). Every station's position
goes out, rotations where the format has them, the units stated, the fill state kept (C3D
residual -1 lost, 0 filled or predicted, positive measured; a state column in CSV; TRC, which
has no flags, leaves lost values blank) and corrections applied. The format is the output's
extension. A JSONL run does not say its units: ``-c`` or ``--units`` does.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path

from mocapd.commands.replay import EXIT_CONFIG, EXIT_INPUT, ReplayRun, check_recorded, replay_config
from mocapd.config import Config, ConfigError, load_config
from mocapd.drivers.capture import CaptureError
from mocapd.exports.table import Table, TableError, build_table
from mocapd.exports.writers import FORMATS, write_c3d, write_csv, write_trc
from mocapd.pipeline.wire import Frame, WireError, decode

HELP = "write a JSONL run or a capture as C3D, TRC or CSV, with each entry's fill state"

UNITS = ("cm", "in", "mm", "m")
WRITERS = {"csv": write_csv, "trc": write_trc, "c3d": write_c3d}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", metavar="IN", help="JSONL run, or capture (MCAP, .mocap, raw)")
    parser.add_argument(
        "-o", "--output", required=True, metavar="OUT", help="file to write: .c3d, .trc or .csv"
    )
    parser.add_argument(
        "-c", "--config", metavar="CONFIG", help="YAML file (units, rate; replays a capture)"
    )
    parser.add_argument("--units", choices=UNITS, help="units of a JSONL run without -c")


def main(args: argparse.Namespace) -> int:
    fmt = Path(args.output).suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        return _fail(f"{args.output}: the extension names no format (one of {FORMATS})", 2)
    try:
        table = _table(args)
    except (ConfigError, _OptionsError) as e:
        return _fail(str(e), EXIT_CONFIG)
    except (OSError, ValueError) as e:  # CaptureError, TableError, unreadable input
        text = str(e)
        return _fail(text if args.input in text else f"{args.input}: {text}", EXIT_INPUT)
    if fmt == "c3d":
        try:
            import ezc3d  # noqa: F401  # the `export` extra
        except ImportError:
            return _fail("C3D needs ezc3d: pip install 'mocapd[export]'", EXIT_CONFIG)
    try:
        WRITERS[fmt](table, Path(args.output))
    except OSError as e:
        return _fail(f"{args.output}: {e.strerror or e}", EXIT_INPUT)
    lost = int((table.state == "lost").sum())
    filled = int(((table.state == "filled") | (table.state == "predicted")).sum())
    print(
        f"export: {table.frames} frames of {len(table.ids)} stations at {table.rate_hz:g} Hz in"
        f" {table.units} to {args.output} ({filled} entries filled, {lost} lost)",
        file=sys.stderr,
    )
    return 0


class _OptionsError(ValueError):
    """The input and the options do not fit together (exit 2)."""


def _fail(message: str, status: int) -> int:
    print(f"mocapd export: {message}", file=sys.stderr)
    return status


def _is_jsonl(path: str) -> bool:
    with open(path, "rb") as f:
        return f.read(4096).lstrip()[:1] == b"{"


def _table(args: argparse.Namespace) -> Table:
    if _is_jsonl(args.input):
        config = load_config(args.config) if args.config else None
        if config is None and args.units is None:
            raise _OptionsError(
                f"{args.input}: a JSONL run does not say its units: give -c or --units"
            )
        if config is not None and args.units not in (None, config.tracker.units):
            raise _OptionsError(
                f"--units {args.units}, but {config.source} has {config.tracker.units}"
            )
        units = config.tracker.units if config is not None else args.units
        rate = config.tracker.rate_hz if config is not None else None
        return build_table(_jsonl_frames(args.input), units=units, rate_hz=rate)
    config = replay_config(args.input, args.config)
    if args.units not in (None, config.tracker.units):
        raise _OptionsError(f"--units {args.units}, but {config.source} has {config.tracker.units}")
    return build_table(
        _replayed(args.input, config), units=config.tracker.units, rate_hz=config.tracker.rate_hz
    )


def _jsonl_frames(path: str) -> Iterator[Frame]:
    """The frames of a JSONL run; a line that is not a frame is an error naming it (an export
    must not silently leave frames out)."""
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                yield decode(line)
            except WireError as e:
                raise TableError(f"{path}:{n}: {e}") from None


def _replayed(path: str, config: Config) -> Iterator[Frame]:
    """The frames a replay of the capture publishes (the capture checked against ``config``)."""
    run = ReplayRun.open(path, config)
    mismatch = check_recorded(run.capture, config)
    if mismatch:
        raise _OptionsError(mismatch)
    for _, messages in run.batches():
        for m in messages:
            yield decode(m.payload)
    for m in run.finish():
        yield decode(m.payload)
    if not run.pipeline.stats["records"]:
        raise CaptureError(f"{path}: no valid {config.tracker.driver} record in the capture")
