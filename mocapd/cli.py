"""The ``mocapd`` command: one sub-command per module, each with ``configure`` and ``main``.

Each sub-command module exposes ``HELP`` (one line), ``configure(parser)`` to add its arguments
and ``main(args) -> int`` returning the exit status. Keeping the table here, and the commands in
the part of the package they belong to, lets ``emulate`` live beside the drivers while ``run``
lives in the daemon.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from types import ModuleType

from mocapd import __version__

COMMANDS: dict[str, str] = {
    "run": "mocapd.commands.run",
    "replay": "mocapd.commands.replay",
    "record": "mocapd.commands.record",
    "export": "mocapd.commands.export",
    "check-config": "mocapd.commands.check_config",
    "plot": "mocapd.commands.plot",
    "demo": "mocapd.commands.demo",
    "emulate": "mocapd.commands.emulate",
}


def _load(name: str) -> ModuleType:
    return importlib.import_module(COMMANDS[name])


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The full parser, or (``only``) one whose single configured command is ``only``.

    Running a command imports just its module, so ``mocapd emulate`` starts without loading
    MQTT or matplotlib, and a listing (``mocapd --help``) imports them all for their ``HELP``.
    """
    parser = argparse.ArgumentParser(
        prog="mocapd",
        description="Magnetic motion-tracker daemon with real-time gap filling.",
    )
    parser.add_argument("--version", action="version", version=f"mocapd {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        if only is not None and name != only:
            continue
        module = _load(name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.configure(p)
        p.set_defaults(_main=module.main)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    only = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(only if only in COMMANDS else None)
    args = parser.parse_args(argv)
    try:
        status: int = args._main(args)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # stdout closed early (e.g. piped into `head`): a normal end for a Unix filter.
        sys.stderr.close()
        return 141
    return status
