"""Command line: ``startrack <command> ...``, a thin layer over the library.

Each command lives in ``startrack/commands/<name>.py`` and exposes
``register(subparsers)``, which adds its parser and sets ``func(args) -> int``.
No science happens here or there: commands parse, call the library and print.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

__all__ = ["main", "build_parser"]

#: command modules in the order they appear in ``startrack --help``
COMMAND_MODULES = ["demo", "process", "render", "solve", "calibrate", "study", "theory"]


def build_parser() -> argparse.ArgumentParser:
    from startrack._version import __version__

    parser = argparse.ArgumentParser(
        prog="startrack",
        description="Star-tracker image processing: render, acquire, centroid, angles and attitude.",
    )
    parser.add_argument("--version", action="version", version=f"startrack {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(f".commands.{name}", __package__)
        except ModuleNotFoundError as exc:
            if exc.name == f"{__package__}.commands.{name}":
                continue
            raise
        mod.register(sub)
    return parser


def main(argv=None) -> int:
    """Run the command line with `argv` (default ``sys.argv[1:]``); return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=[logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)],
        format="%(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from startrack.errors import StartrackError

    try:
        return int(args.func(args) or 0)
    except StartrackError as exc:
        print(f"startrack {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
