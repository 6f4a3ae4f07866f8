"""``startrack render``: write a synthetic frame with its truth table and JSON sidecar.

Random field::

    startrack render --shape 512 512 --stars 50 --sigma-psf 0.7 --read-noise 10 --seed 1 --out field.png

Catalogue (Yale BSC) field seen by a pinhole camera, attitude in the tetra3
convention (roll = angle of north from image up, counter-clockwise)::

    startrack render --catalog bsc5 --ra-deg 172.369 --dec-deg 57.649 --roll-deg 303.422 \\
        --fov-deg 11.425 --shape 768 1024 --aperture-mm 18.4 --exposure-s 0.2 --out sky.png

A moving camera (streaked stars; the attitude is the one at mid-exposure of
the first row), optionally with a rolling shutter::

    startrack render --catalog bsc5 --ra-deg 172.369 --dec-deg 57.649 --roll-deg 303.422 \\
        --fov-deg 11.425 --shape 768 1024 --exposure-s 0.2 --rate-deg-s 0.2 -0.5 0.3 --readout-s 0.03 --out moving.png

Uniform streaks on a random field: ``--smear-px DX DY``.

Beside ``field.png`` it writes ``field.truth.csv`` and ``field.json`` (every
setting and the seed; :func:`startrack.rendering.rerender` repeats the frame).
No science here: everything comes from :mod:`startrack.rendering`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from startrack.commands.options import (
    SigmaPsfOption,
    add_focal_length,
    add_fov,
    add_json_flag,
    add_out,
    add_pixel_pitch,
    add_read_noise,
    add_seed,
    camera_from_args,
    count,
)
from startrack.commands.paths import check_outputs
from startrack.commands.sensor_options import add_sensor_arguments, sensor_from_args
from startrack.detector import Detector, default_offset_adu
from startrack.errors import ParameterError
from startrack.flags import Flag
from startrack.io import FRAME_SUFFIXES, sidecar_paths
from startrack.motion import Exposure, Trajectory
from startrack.psf import Airy, PixelGaussian
from startrack.rendering import render_field, render_sky_field, save_render
from startrack.rendering.fields import sensor_events_path

__all__ = ["register"]

#: a Gaussian PSF radius, px
SIGMA_PSF = SigmaPsfOption()

#: options of a random field (argparse dest -> default), refused with --catalog
RANDOM_OPTIONS = {"stars": 100, "flux_range": [1e3, 1e5], "margin": 5.0, "min_separation": 0.0, "smear_px": None}
#: options of a catalogue field (argparse dest -> default), refused without --catalog
CATALOG_OPTIONS = {"ra_deg": None, "dec_deg": None, "roll_deg": 0.0, "fov_deg": None, "focal_length_mm": None,
                   "aperture_mm": 20.0, "mag_limit": None, "epoch": None, "throughput": 1.0, "rate_deg_s": None,
                   "readout_s": None}


def register(subparsers) -> None:
    """Add the ``render`` command to `subparsers`."""
    p = subparsers.add_parser(
        "render",
        help="render a synthetic frame (random or catalogue field) with truth table and sidecar",
        description="Render a synthetic star-tracker frame with exact truth. Units: electrons (e-), pixels, "
        "degrees where the option says deg. Writes FRAME, FRAME-stem.truth.csv and FRAME-stem.json.",
    )
    add_out(p, required=True, metavar="FRAME", help="output frame (.png, .tif/.tiff, .fits)")
    p.add_argument("--shape", type=count, nargs=2, default=[1024, 1024], metavar=("H", "W"),
                   help="frame rows and columns (default 1024 1024)")
    add_seed(p, default=0, metavar="K")
    g = p.add_argument_group("random field")
    g.add_argument("--stars", type=count, default=None, metavar="N", help="number of random stars (default 100)")
    g.add_argument("--flux-range", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="log-uniform star flux range in e- (default 1e3 1e5)")
    g.add_argument("--margin", type=float, default=None, help="min distance of stars from the edge, px (default 5)")
    g.add_argument("--min-separation", type=float, default=None, help="min distance between stars, px (default 0)")
    g.add_argument("--smear-px", type=float, nargs=2, default=None, metavar=("DX", "DY"),
                   help="streak every star by (DX, DY) px during the exposure (x, y are mid-exposure positions)")
    s = p.add_argument_group("catalogue field (only with --catalog)")
    s.add_argument("--catalog", metavar="bsc5|PATH", help="render a catalogue field: 'bsc5' (packaged) or a BSC5 file")
    s.add_argument("--ra-deg", type=float, help="boresight right ascension, deg (J2000)")
    s.add_argument("--dec-deg", type=float, help="boresight declination, deg (J2000)")
    s.add_argument("--roll-deg", type=float, default=None, help="roll, deg (tetra3 convention, default 0)")
    add_fov(s, help="horizontal field of view, deg (pinhole, boresight at centre)")
    add_focal_length(s, help="focal length, mm (with --pixel-pitch-um, instead of FOV)")
    s.add_argument("--aperture-mm", type=float, default=None, help="entrance pupil diameter, mm (default 20)")
    s.add_argument("--mag-limit", type=float, default=None, help="faintest V magnitude rendered (default all)")
    s.add_argument("--epoch", type=float, default=None, help="apply proper motion to this epoch, years")
    s.add_argument("--throughput", type=float, default=None, help="optics transmission (default 1)")
    s.add_argument("--rate-deg-s", type=float, nargs=3, default=None, metavar=("WX", "WY", "WZ"),
                   help="body rate on the camera axes, deg/s (the attitude given is at mid-exposure of the first "
                        "row; +WY moves stars along -x, +WX along +y, +WZ rolls the image counter-clockwise)")
    s.add_argument("--readout-s", type=float, default=None,
                   help="rolling shutter: readout time of the whole frame, s (row r starts r * R / H after row 0; "
                        "default 0: global shutter; needs --rate-deg-s)")
    q = p.add_argument_group("PSF")
    q.add_argument("--psf", choices=["gauss", "airy"], default="gauss", help="PSF model (default gauss)")
    SIGMA_PSF.add(q, default=0.6, help="Gaussian PSF radius, px (default 0.6)")
    q.add_argument("--wavelength-um", type=float, default=0.55, help="Airy: wavelength, um (default 0.55)")
    q.add_argument("--f-number", type=float, default=4.0, help="Airy: f-number (default 4)")
    add_pixel_pitch(q, help="pixel pitch, um (Airy default 5)")
    q.add_argument("--stamp-size", type=count, default=None, help="odd stamp size, px (default: the PSF's)")
    d = p.add_argument_group("detector")
    add_read_noise(d, default=10.0, metavar="R", help="read noise, e- RMS (default 10)")
    d.add_argument("--background", type=float, default=0.0, help="background, e-/pixel (default 0)")
    d.add_argument("--dark-current", type=float, default=0.0, help="dark current, e-/s/pixel (default 0)")
    d.add_argument("--exposure-s", type=float, default=1.0, help="exposure, s (default 1)")
    d.add_argument("--gain", type=float, default=1.0, help="gain, e-/ADU (default 1)")
    d.add_argument("--offset", type=float, default=None,
                   help="bias offset, ADU (default: the library's, startrack.detector.default_offset_adu: "
                        f"{default_offset_adu():g} ADU for 16 bits, gain 1 and 10 e-, more for more read noise, "
                        "so that the noise is not clipped at 0 ADU)")
    d.add_argument("--bit-depth", type=count, default=16, help="ADC bits (default 16)")
    d.add_argument("--full-well", type=float, default=float("inf"), help="full well, e- (default inf)")
    d.add_argument("--qe", type=float, default=1.0, help="quantum efficiency (sky fields; default 1)")
    add_sensor_arguments(p)
    add_json_flag(p, help="print a JSON summary instead of text")
    p.set_defaults(func=_cmd_render)


def _field_options(args) -> None:
    """Refuse the options of the other kind of field; fill in the defaults of this kind."""
    mine, other = (CATALOG_OPTIONS, RANDOM_OPTIONS) if args.catalog else (RANDOM_OPTIONS, CATALOG_OPTIONS)
    given = ["--" + k.replace("_", "-") for k in other if getattr(args, k) is not None]
    if given:
        names = ", ".join(f"`{g}`" for g in given)
        if args.catalog:
            raise ParameterError(f"{names}: only for a random field; with `--catalog` the catalogue sets the stars "
                                 "(choose them with `--mag-limit`)")
        raise ParameterError(f"{names}: only for a catalogue field; give `--catalog bsc5` (or a catalogue file) "
                             f"or leave {'it' if len(given) == 1 else 'them'} out")
    for k, v in mine.items():
        if getattr(args, k) is None:
            setattr(args, k, v)


def _sky_motion(args):
    """(attitude, render_sky_field keywords) of a catalogue field: still, or turning at --rate-deg-s."""
    attitude = (args.ra_deg, args.dec_deg, args.roll_deg)
    if args.rate_deg_s is None:
        if args.readout_s is not None:
            raise ParameterError("`--readout-s` (rolling shutter) needs `--rate-deg-s`: a still camera's frame does "
                                 "not depend on the row timing")
        return attitude, {}
    exposure = Exposure(args.exposure_s, start_s=0.0, readout_s=0.0 if args.readout_s is None else args.readout_s)
    trajectory = Trajectory.constant_rate(attitude, args.rate_deg_s, t0_s=exposure.mid_s)
    return None, {"trajectory": trajectory, "exposure": exposure}


def _check_files(args) -> None:
    """Refuse an output that would overwrite a file of another kind (a LUT's JSON as the sidecar ...)."""
    suffix = Path(args.out).suffix.lower()
    if suffix not in FRAME_SUFFIXES:
        raise ParameterError(f"`--out` {str(args.out)!r} has suffix {suffix!r}; a frame can be written as: "
                             + ", ".join(FRAME_SUFFIXES))
    truth_path, side_path = sidecar_paths(args.out)
    inputs = [args.catalog] if args.catalog and args.catalog != "bsc5" else []  # read (and checked) by the library
    check_outputs([("--out", args.out, "frame", False), (f"--out:{args.out}", truth_path, "truth", False),
                   (f"--out:{args.out}", side_path, "render-sidecar", False),
                   (f"--out:{args.out}", sensor_events_path(args.out), "truth", False)], inputs=inputs)


def _cmd_render(args) -> int:
    _field_options(args)
    _check_files(args)
    shape = tuple(args.shape)
    sigma_psf = SIGMA_PSF.parse(args.sigma_psf)
    offset = {} if args.offset is None else {"offset_adu": args.offset}
    det = Detector(shape, read_noise_e=args.read_noise, dark_current_e_s=args.dark_current, exposure_s=args.exposure_s,
                   background_e=args.background, gain_e_per_adu=args.gain, bit_depth=args.bit_depth,
                   full_well_e=args.full_well, qe=args.qe, **offset)
    sensor = sensor_from_args(args)
    if args.psf == "airy":
        psf = Airy(args.wavelength_um, args.f_number, args.pixel_pitch_um or 5.0)
    else:
        psf = PixelGaussian(sigma_psf)
    if args.catalog:
        if args.ra_deg is None or args.dec_deg is None:
            raise ParameterError("`--ra-deg` and `--dec-deg` are required with --catalog")
        cam = camera_from_args(args, shape, required_for="for --catalog")
        attitude, motion = _sky_motion(args)
        frame, truth, settings = render_sky_field(
            cam, attitude, psf, det, args.seed, aperture_mm=args.aperture_mm,
            catalog=args.catalog, mag_limit=args.mag_limit, epoch=args.epoch, throughput=args.throughput,
            stamp_size=args.stamp_size, sensor=sensor, **motion,
        )
    else:
        frame, truth, settings = render_field(
            shape, args.stars, psf, det, args.seed, flux_range_e=tuple(args.flux_range), margin=args.margin,
            min_separation=args.min_separation, stamp_size=args.stamp_size, sensor=sensor,
            **({} if args.smear_px is None else {"smear_px": tuple(args.smear_px)}),
        )
    paths = save_render(args.out, frame, truth, settings)
    flags = truth["flags"] if len(truth) else []
    summary = {
        "frame": str(paths[0]),
        "truth": str(paths[1]),
        "sidecar": str(paths[2]),
        "shape": list(shape),
        "dtype": str(frame.dtype),
        "stars": int(len(truth)),
        "outside_frame": int(sum(1 for f in flags if f & Flag.OUTSIDE_FRAME)),
        "partly_outside": int(sum(1 for f in flags if f & Flag.PARTLY_OUTSIDE)),
        "saturated_pixels": int((frame >= det.saturation_adu).sum()),
        "seed": int(args.seed),
    }
    if "dx" in truth.colnames:
        summary["streak_cut"] = int(sum(1 for f in flags if f & Flag.STREAK_CUT))
        summary["longest_streak_px"] = round(float(max(np.hypot(truth["dx"], truth["dy"]), default=0.0)), 6)
    if "sensor_events" in truth.meta:
        ev = truth.meta["sensor_events"]
        summary["sensor_events"] = str(sensor_events_path(paths[0]))
        summary["defects"] = int(sum(1 for k in ev["kind"] if k != "cosmic"))
        summary["cosmic_rays"] = int(sum(1 for k in ev["kind"] if k == "cosmic"))
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"wrote {summary['frame']} ({shape[0]}x{shape[1]} {summary['dtype']}), {summary['stars']} stars "
              f"({summary['partly_outside']} partly outside, {summary['outside_frame']} outside)")
        print(f"truth {summary['truth']}, sidecar {summary['sidecar']}")
        if "sensor_events" in summary:
            print(f"sensor: {summary['defects']} defects, {summary['cosmic_rays']} cosmic-ray hits listed in "
                  f"{summary['sensor_events']}")
    return 0
