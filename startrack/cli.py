"""Command line: ``startrack <command> ...``, a thin layer over the library.

Each command lives in ``startrack/commands/<name>.py`` and exposes
``register(subparsers)``, which adds its parser and sets ``func(args) -> int``;
the options several commands share come from :mod:`startrack.commands.options`.
This module only builds the parser and dispatches: no science happens here
or in the commands, which parse, call the library and print.
"""

from __future__ import annotations

import argparse
import logging
import sys

from startrack._version import __version__
from startrack.commands import calibrate, demo, process, render, solve, study, theory
from startrack.errors import StartrackError

__all__ = ["main", "build_parser", "COMMANDS"]

#: command modules in the order they appear in ``startrack --help``
COMMANDS = (demo, process, render, solve, calibrate, study, theory)


def build_parser() -> argparse.ArgumentParser:
    """The ``startrack`` parser with every command of :data:`COMMANDS`."""
    parser = argparse.ArgumentParser(
        prog="startrack",
        description="Star-tracker image processing: render, acquire, centroid, angles and attitude.",
    )
    parser.add_argument("--version", action="version", version=f"startrack {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in COMMANDS:
        mod.register(sub)
    return parser


def main(argv=None) -> int:
    """Run the command line with `argv` (default ``sys.argv[1:]``); return the exit code.

    2 for bad input (a :class:`~startrack.errors.StartrackError`, printed as
    ``startrack COMMAND: error: ...``) or no command; otherwise the command's code.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=[logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)],
        format="%(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except StartrackError as exc:
        print(f"startrack {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
