"""The ``mocapd`` command: one sub-command per module, each with ``configure`` and ``main``.

Each sub-command module exposes ``HELP`` (one line), ``configure(parser)`` to add its arguments
and ``main(args) -> int`` returning the exit status. Only the command that runs is imported:
the listing (``mocapd --help``) reads each module's ``HELP`` from its source without running
it, so it loads neither numpy nor MQTT and answers as fast as Python starts.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import importlib.util
import re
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


_HELP_LINE = re.compile(r"""^HELP = (["'].*["'])$""", re.M)


def _help_line(name: str) -> str:
    """The one-line ``HELP = "..."`` of a command's module, read from its source, not run."""
    spec = importlib.util.find_spec(COMMANDS[name])
    assert spec is not None and spec.origin is not None
    with open(spec.origin, encoding="utf-8") as f:
        found = _HELP_LINE.search(f.read())
    value = ast.literal_eval(found[1]) if found else ""
    return value if isinstance(value, str) else ""


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser; its one configured command is ``only`` (the others are listed by name and
    help line only), so running a command imports just its module."""
    parser = argparse.ArgumentParser(
        prog="mocapd",
        description="Magnetic motion-tracker daemon with real-time gap filling.",
    )
    parser.add_argument("--version", action="version", version=f"mocapd {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        if name != only:
            sub.add_parser(name, help=_help_line(name) if only is None else None, add_help=False)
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
