"""The options several commands share, defined once: how they are spelled, parsed and written out.

Each ``add_*`` function adds one option to an :mod:`argparse` parser (or
argument group) with the same name, type and metavar in every command; the
command passes its own default and help text. Values that need more than an
argparse type (``--sigma-psf``, the camera options) are read after parsing,
so that bad values are reported as :class:`~startrack.errors.ParameterError`
(``startrack CMD: error: ...``, exit code 2) like every other bad input.
"""

from __future__ import annotations

__all__ = [
    "count",
    "add_smear_px",
    "parse_smear_px",
    "OneLineParser",
    "SigmaPsfOption",
    "parse_sigma_psf",
    "add_subcommands",
    "add_estimator",
    "add_roi",
    "add_read_noise",
    "add_seed",
    "add_json_flag",
    "add_json_file",
    "add_out",
    "add_fov",
    "add_focal_length",
    "add_pixel_pitch",
    "camera_from_args",
    "write_output",
    "write_json",
    "add_no_progress",
    "show_progress",
    "Status",
]

import argparse
import json
import re
import shutil
import sys
from dataclasses import dataclass

from startrack.camera import Camera
from startrack.errors import ParameterError
from startrack.table import atomic_write_text

# ---------------------------------------------------------------------------
# --sigma-psf

def parse_sigma_psf(value, *, auto: bool = False, pair: bool = False, none: bool = False):
    """The value of ``--sigma-psf``: a PSF radius in px, a pair (sigma_x, sigma_y), "auto" or None.

    Parameters
    ----------
    value : str, float or None
        The option's text (or its default). None stays None (option not given).
    auto : bool
        Accept ``auto`` (the command fits the PSF radius on the frame).
    pair : bool
        Accept a pair ``SX,SY`` or ``"SX SY"`` (one word) for an elliptical,
        axis-aligned PSF; returned as a tuple of floats.
    none : bool
        Accept ``none`` (returned as None: no PSF radius).

    Raises
    ------
    ParameterError
        Anything else; the message names ``--sigma-psf`` and what it takes.
    """
    if value is None:
        return None
    if isinstance(value, (int, float)):
        return float(value)
    if auto and value == "auto":
        return value
    if none and value == "none":
        return None
    try:
        parts = [float(v) for v in re.split(r"[,\s]+", value.strip())]
    except ValueError:
        parts = []
    if len(parts) == 1:
        return parts[0]
    if pair and len(parts) == 2:
        return tuple(parts)
    what = "a number of pixels" + (", a pair SX,SY" if pair else "")
    what += " or 'auto'" if auto else ""
    raise ParameterError(f"`--sigma-psf` must be {what}, got {value!r}")


def count(text: str) -> int:
    """An argparse type for whole numbers that also takes the e-notation of one (``1e6``, ``2.5e3``).

    The size it names is checked by the library (which refuses sizes it cannot
    hold, saying how much memory they would take), not here.
    """
    try:
        value = int(text)
    except ValueError:
        try:
            f = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
        if not f.is_integer():
            raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
        value = int(f)
    return value


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (``PROG: error: ...``) and exit 2, without the usage block."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


@dataclass(frozen=True)
class SigmaPsfOption:
    """``--sigma-psf`` of one command: which inputs it takes (see :func:`parse_sigma_psf`).

    A number always; ``auto`` where the command can fit the PSF radius on the
    frame; a pair ``SX,SY`` where it supports elliptical PSFs; several numbers
    (``many``, a list) where it tabulates over PSF radii.
    """

    auto: bool = False
    pair: bool = False
    none: bool = False
    many: bool = False

    @property
    def metavar(self) -> str:
        return "S" + ("|SX,SY" if self.pair else "") + ("|auto" if self.auto else "")

    def add(self, parser, *, default=None, required: bool = False, help: str | None = None):
        """Add ``--sigma-psf`` to `parser` (the text is kept; :meth:`parse` reads it)."""
        if help is None:
            help = "PSF radius in px" + (", a pair SX,SY (elliptical PSF)" if self.pair else "")
            help += ", or 'auto' to fit it on the frame" if self.auto else ""
        parser.add_argument("--sigma-psf", default=default, required=required, nargs="+" if self.many else None,
                            metavar=self.metavar, help=help)

    def parse(self, value):
        """The option's value: a float, a (sigma_x, sigma_y) tuple, "auto", None or (``many``) a list."""
        if self.many and isinstance(value, list):
            return [self.parse(v) for v in value]
        return parse_sigma_psf(value, auto=self.auto, pair=self.pair, none=self.none)


# ---------------------------------------------------------------------------
# the other shared options

def add_subcommands(parser, dest: str):
    """Sub-parsers of `parser` under `dest`; without a subcommand the command prints its help (exit code 2)."""
    sub = parser.add_subparsers(dest=dest, metavar="SUBCOMMAND")
    parser.set_defaults(func=lambda args: (parser.print_help(), 2)[1])
    return sub


def add_estimator(parser, *, default=None, repeatable: bool = False, help: str | None = None):
    """``--estimator NAME``: a registered centroid estimator (repeatable: a list, one per use)."""
    if repeatable:
        parser.add_argument("--estimator", action="append", default=default, help=help)
    else:
        parser.add_argument("--estimator", default=default, help=help or f"centroid estimator (default {default})")


def add_roi(parser, *, default: int = 3, help: str | None = None):
    """``--roi K``: the ROI side, px (odd; checked by the library)."""
    parser.add_argument("--roi", type=count, default=default, metavar="K",
                        help=help or f"ROI size, odd (default {default})")


def add_read_noise(parser, *, default=None, metavar: str = "E", help: str | None = None):
    """``--read-noise E``: pixel (read) noise sigma_eta, e-."""
    parser.add_argument("--read-noise", type=float, default=default, metavar=metavar,
                        help=help or f"read noise, e- (default {default})")


def add_seed(parser, *, default: int = 0, metavar: str | None = None, help: str | None = None):
    """``--seed K``: the random seed."""
    parser.add_argument("--seed", type=count, default=default, metavar=metavar,
                        help=help or f"random seed (default {default})")


def add_json_flag(parser, *, help: str = "print the results as JSON"):
    """``--json``: print JSON instead of text."""
    parser.add_argument("--json", action="store_true", help=help)


def add_json_file(parser, *, help: str = "write the result as JSON ('-' = stdout)"):
    """``--json FILE``: write JSON to FILE, ``-`` for stdout (see :func:`write_json`)."""
    parser.add_argument("--json", default=None, metavar="FILE", help=help)


def add_out(parser, *, required: bool = False, default=None, metavar: str = "DIR", help: str | None = None):
    """``--out``: where the command writes (a folder, a file or a file stem, by command)."""
    parser.add_argument("--out", required=required, default=default, metavar=metavar, help=help)


def add_fov(parser, *, default=None, required: bool = False, help: str = "horizontal field of view, degrees"):
    """``--fov-deg D``: horizontal field of view, degrees (outer pixel edges)."""
    parser.add_argument("--fov-deg", type=float, default=default, required=required, metavar="D", help=help)


def add_focal_length(parser, *, help: str | None = None):
    """``--focal-length-mm F``: focal length, mm (with ``--pixel-pitch-um``, instead of ``--fov-deg``)."""
    parser.add_argument("--focal-length-mm", type=float, default=None, metavar="F", help=help)


def add_pixel_pitch(parser, *, help: str | None = None):
    """``--pixel-pitch-um P``: pixel pitch, um."""
    parser.add_argument("--pixel-pitch-um", type=float, default=None, metavar="P", help=help)


def camera_from_args(args, shape, *, required_for: str | None = None):
    """The :class:`~startrack.camera.Camera` of ``--fov-deg`` or ``--focal-length-mm`` + ``--pixel-pitch-um``.

    Parameters
    ----------
    args : argparse.Namespace
        With ``fov_deg``, ``focal_length_mm`` and ``pixel_pitch_um``.
    shape : (int, int)
        Frame (H, W), px.
    required_for : str, optional
        When given, a camera is required (the error says what for);
        otherwise None is returned when no camera option is given.

    Raises
    ------
    ParameterError
        Both ``--fov-deg`` and ``--focal-length-mm``, only one of focal length
        and pitch, or no camera where one is required.
    """
    fov, focal, pitch = args.fov_deg, args.focal_length_mm, args.pixel_pitch_um
    if fov is not None:
        if focal is not None:
            raise ParameterError("give either `--fov-deg` or `--focal-length-mm` with `--pixel-pitch-um`, not both")
        return Camera.from_fov(fov, shape, pixel_pitch_um=pitch)
    if focal is not None and pitch is not None:
        return Camera(focal_length_mm=focal, pixel_pitch_um=pitch, shape=shape)
    if required_for is not None:
        raise ParameterError(f"give `--fov-deg`, or `--focal-length-mm` with `--pixel-pitch-um`, {required_for}")
    if focal is not None or pitch is not None:
        raise ParameterError(
            "`--focal-length-mm` and `--pixel-pitch-um` go together, got "
            f"focal_length_mm={focal!r}, pixel_pitch_um={pitch!r}"
        )
    return None


# ---------------------------------------------------------------------------
# output

def write_output(dest: str, text: str) -> None:
    """Write `text` to the file `dest` (through a temporary file and a rename), or to stdout for ``-``."""
    if dest == "-":
        sys.stdout.write(text)
    else:
        atomic_write_text(dest, text)


def write_json(dest: str, obj) -> None:
    """Write `obj` (plain JSON types) as indented JSON plus a newline to `dest` (``-`` = stdout)."""
    write_output(dest, json.dumps(obj, indent=1) + "\n")


# ---------------------------------------------------------------------------
# progress

def add_no_progress(parser):
    """``--no-progress``: no progress bar or status line (both go to stderr, and only when it is a terminal)."""
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bar or status line (shown on stderr only when it is a terminal)")


def show_progress(args) -> bool:
    """Whether to show progress: stderr is a terminal and ``--no-progress`` was not given."""
    if getattr(args, "no_progress", False):
        return False
    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError):
        return False


class Status:
    """A one-line status on stderr while a long step runs (``with Status(show, "solving ..."):``).

    Shown only when `show` is true (see :func:`show_progress`), cut to the
    terminal's width; the line is erased when the step ends, so that it never
    mixes with the results.
    """

    def __init__(self, show: bool, message: str):
        self.show, self.message = bool(show), message

    def __enter__(self):
        if self.show:
            width = shutil.get_terminal_size((80, 24)).columns - 1
            text = self.message + " ..."
            if len(text) > width:  # one terminal line, so that it can be erased
                text = text[:max(width - 3, 0)] + "..."
            sys.stderr.write(text)
            sys.stderr.flush()
        return self

    def __exit__(self, *exc):
        if self.show:
            sys.stderr.write("\r\033[K")
            sys.stderr.flush()
        return False


def add_smear_px(parser, *, help: str) -> None:
    """``--smear-px DX DY|auto``: the image motion of the stars during the exposure, px (:func:`parse_smear_px`)."""
    parser.add_argument("--smear-px", nargs="+", default=None, metavar="DX DY|auto", help=help)


def parse_smear_px(values):
    """``--smear-px``: None, 'auto' or a pair (dx, dy) of numbers, px; ParameterError otherwise (one line).

    >>> parse_smear_px(["10", "-2.5"]), parse_smear_px(["auto"]), parse_smear_px(None)
    ((10.0, -2.5), 'auto', None)
    """
    if values is None:
        return None
    if values == ["auto"]:
        return "auto"
    try:
        if len(values) == 2:
            return float(values[0]), float(values[1])
    except ValueError:
        pass
    raise ParameterError(f"`--smear-px` takes two numbers DX DY (px) or 'auto', got {' '.join(values)!r}")
