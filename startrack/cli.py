"""Command line: ``startrack <command> ...``, a thin layer over the library.

Each command lives in ``startrack/commands/<name>.py`` and exposes
``register(subparsers)``, which adds its parser and sets ``func(args) -> int``;
the options several commands share come from :mod:`startrack.commands.options`.
This module only builds the parser and dispatches: no science happens here
or in the commands, which parse, call the library and print.

No exception reaches the user as a stack trace (:func:`main`): bad input is
one line and exit code 2, a failure of the operating system (a full disk, a
folder that cannot be written) one line and exit code 1, any other error one
line with a hint to rerun with ``--debug`` (which prints the stack) and exit
code 1, Ctrl-C one line and exit code 130; output cut short by a closed pipe
(``startrack ... | head``) ends quietly with exit code 141 (128 + SIGPIPE).
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import sys
import traceback

from startrack._version import __version__
from startrack.commands import calibrate, database, demo, process, render, sequence, solve, study, theory
from startrack.commands.options import OneLineParser
from startrack.errors import StartrackError

__all__ = ["main", "build_parser", "COMMANDS", "EXIT_ERROR", "EXIT_INPUT", "EXIT_INTERRUPT", "EXIT_PIPE"]

#: exit code of a failure that is not bad input (the operating system, an internal error)
EXIT_ERROR = 1
#: exit code of bad input (a :class:`~startrack.errors.StartrackError`, a bad option)
EXIT_INPUT = 2
#: exit code after Ctrl-C (128 + SIGINT)
EXIT_INTERRUPT = 130
#: exit code when stdout was closed by its reader (128 + SIGPIPE)
EXIT_PIPE = 141

#: command modules in the order they appear in ``startrack --help``
COMMANDS = (demo, process, render, solve, calibrate, database, study, theory, sequence)


def build_parser() -> argparse.ArgumentParser:
    """The ``startrack`` parser with every command of :data:`COMMANDS`."""
    parser = OneLineParser(
        prog="startrack",
        description="Star-tracker image processing: render, acquire, centroid, angles and attitude.",
    )
    parser.add_argument("--version", action="version", version=f"startrack {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    parser.add_argument("--debug", action="store_true", help="on an error, print the Python stack too")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in COMMANDS:
        mod.register(sub)
    _add_debug(sub)
    return parser


def _add_debug(subparsers_action) -> None:
    """``--debug`` on every (sub)command too, so that it may follow the command name."""
    for p in subparsers_action.choices.values():
        if not any("--debug" in a.option_strings for a in p._actions):
            p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                           help="on an error, print the Python stack too")
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                _add_debug(a)


def _os_message(exc: OSError) -> str:
    """One line for an OSError: what failed and on which file (the file a temporary file stood for)."""
    what = exc.strerror or str(exc) or type(exc).__name__
    names = []
    for f in (exc.filename, exc.filename2):
        if f is None:
            continue
        f = os.fsdecode(f)
        head, tail = os.path.split(f)
        m = re.fullmatch(r"\.(.+)\.[A-Za-z0-9_]+\.tmp", tail)
        if m:  # the atomic writer's temporary file: name the file it was writing
            f = os.path.join(head, m.group(1)) if head else m.group(1)
        if f not in names:
            names.append(f)
    return what + (f": {names[0]!r}" if names else "")


def _safe_streams() -> None:
    """Let stdout and stderr print any file name (one that is not valid UTF-8, or not in the terminal's encoding).

    File names that are not valid UTF-8 reach Python as lone surrogates; a
    strict stream would fail on them. They are written back as the original
    bytes on a UTF-8 stream, as backslash escapes on any other.
    """
    for stream in (sys.stdout, sys.stderr):
        if getattr(stream, "errors", None) != "strict" or not hasattr(stream, "reconfigure"):
            continue
        utf8 = str(getattr(stream, "encoding", "")).lower().replace("-", "") == "utf8"
        try:
            stream.reconfigure(errors="surrogateescape" if utf8 else "backslashreplace")
        except (ValueError, OSError, AttributeError):
            pass


def _quiet_stdout() -> None:
    """Point stdout at /dev/null so that Python's final flush does not fail again on a closed pipe."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def main(argv=None) -> int:
    """Run the command line with `argv` (default ``sys.argv[1:]``); return the exit code.

    Returns
    -------
    int
        The command's code (0 on success); :data:`EXIT_INPUT` (2) for bad
        input (a :class:`~startrack.errors.StartrackError`, printed as
        ``startrack COMMAND: error: ...``) or no command; :data:`EXIT_ERROR`
        (1) for a failure of the operating system (``OSError``: a full disk,
        a folder that cannot be written) or any other error (one line with a
        hint to rerun with ``--debug``, which also prints the stack);
        :data:`EXIT_INTERRUPT` (130) after Ctrl-C; :data:`EXIT_PIPE` (141),
        without a message, when the reader of stdout went away.
    """
    _safe_streams()
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=[logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)],
        format="%(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_INPUT
    name = f"startrack {args.command}"
    debug = bool(getattr(args, "debug", False))

    def fail(message: str, code: int) -> int:
        if debug:
            traceback.print_exc()
        print(f"{name}: {message}", file=sys.stderr)
        return code

    try:
        rc = int(args.func(args) or 0)
        sys.stdout.flush()
        return rc
    except StartrackError as exc:
        return fail(f"error: {exc}", EXIT_INPUT)
    except KeyboardInterrupt:
        hint = "; run the same command again to resume" if args.command == "study" else ""
        return fail(f"interrupted{hint}", EXIT_INTERRUPT)
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_PIPE
    except OSError as exc:
        return fail(f"error: {_os_message(exc)}", EXIT_ERROR)
    except MemoryError:
        return fail("error: out of memory (a smaller frame, grid or table needs less)", EXIT_ERROR)
    except Exception as exc:  # anything else is a bug: one line, and the stack with --debug
        what = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
        hint = "" if debug else " (rerun with --debug to see where)"
        return fail(f"internal error: {what}{hint}", EXIT_ERROR)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
