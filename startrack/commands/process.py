"""``startrack process FRAME``: find, centroid and measure every star of a frame.

Examples::

    startrack process field.png --sigma-psf 0.6 --fov-deg 10 --csv stars.csv
    startrack process field.png --sigma-psf 0.6 --truth field.truth.csv --json -
    startrack process frame.tiff --sigma-psf auto --background local --overlay overlay.png

No science here: :func:`startrack.pipeline.process_frame` does the work.
"""

from __future__ import annotations

import json
import sys

__all__ = ["register"]


def register(subparsers) -> None:
    """Add the ``process`` command to `subparsers`."""
    p = subparsers.add_parser(
        "process",
        help="detect and centroid the stars of a frame (pixels, flux, flags, angles)",
        description="Background, maximum search (or tracking ROIs), centroids, flux, flags and, with a camera, "
        "angles and unit vectors of every star of FRAME. Positions are (x, y) = (column, row) in pixels, "
        "0-based, integers at pixel centres; fluxes in electrons above background; angles in radians.",
    )
    p.add_argument("frame", metavar="FRAME", help="frame file (PNG, TIFF, FITS); RGB(A) becomes grey (mean of R, G, B)")
    p.add_argument("--estimator", default="cog_lut", help="centroid estimator (default cog_lut; see --list-estimators)")
    p.add_argument("--list-estimators", action="store_true", help="print the registered estimators and exit")
    p.add_argument("--roi", type=int, default=3, metavar="K", help="ROI size, odd (default 3)")
    p.add_argument("--sigma-psf", default="auto", metavar="S|auto",
                   help="PSF radius in px (used by cog_lut, mle, ... and the flux estimate), or 'auto' (default) "
                   "to fit it on the frame's bright isolated stars")
    p.add_argument("--read-noise", type=float, default=None, metavar="E",
                   help="pixel noise in e- for estimators that model it (default: measured background noise)")
    p.add_argument("--gain", type=float, default=1.0, metavar="G", help="electrons per ADU (default 1)")
    p.add_argument("--saturation", type=float, default=None, metavar="ADU",
                   help="saturation level, ADU (default: the integer dtype maximum)")
    p.add_argument("--background", choices=("global", "local"), default="global",
                   help="global median or local block-median map (default global)")
    p.add_argument("--threshold", type=float, default=5.0, metavar="T",
                   help="detection threshold in units of the background noise (default 5)")
    p.add_argument("--lut", default=None, metavar="NAME", help="LUT file or shipped LUT name for cog_lut")
    p.add_argument("--truth", default=None, metavar="CSV", help="truth table (x, y[, id, flux_e]): adds errors")
    p.add_argument("--predicted", default=None, metavar="CSV",
                   help="tracking mode: CSV of predicted positions (x, y); no maximum search")
    cam = p.add_argument_group("camera (adds angles phi_x, phi_y and unit vectors ux, uy, uz)")
    cam.add_argument("--focal-length-mm", type=float, default=None, metavar="F")
    cam.add_argument("--pixel-pitch-um", type=float, default=None, metavar="P")
    cam.add_argument("--fov-deg", type=float, default=None, metavar="D", help="horizontal field of view, degrees")
    out = p.add_argument_group("output")
    out.add_argument("--json", default=None, metavar="FILE", help="write a JSON object (stars, timings); '-' = stdout")
    out.add_argument("--csv", default=None, metavar="FILE", help="write the star table as CSV ('-' = stdout)")
    out.add_argument("--overlay", default=None, metavar="PNG", help="write a picture of the frame with detections")
    out.add_argument("--max-rows", type=int, default=20, metavar="N", help="rows of the printed summary (default 20)")
    p.set_defaults(func=_cmd_process)


def _camera(args, shape):
    from startrack.camera import Camera
    from startrack.errors import ParameterError

    if args.fov_deg is not None:
        if args.focal_length_mm is not None:
            raise ParameterError("give either `--fov-deg` or `--focal-length-mm` with `--pixel-pitch-um`, not both")
        return Camera.from_fov(args.fov_deg, shape, pixel_pitch_um=args.pixel_pitch_um)
    if args.focal_length_mm is not None or args.pixel_pitch_um is not None:
        if args.focal_length_mm is None or args.pixel_pitch_um is None:
            raise ParameterError(
                "`--focal-length-mm` and `--pixel-pitch-um` go together, got "
                f"focal_length_mm={args.focal_length_mm!r}, pixel_pitch_um={args.pixel_pitch_um!r}"
            )
        return Camera(focal_length_mm=args.focal_length_mm, pixel_pitch_um=args.pixel_pitch_um, shape=shape)
    return None


def _sigma(value):
    from startrack.errors import ParameterError

    if value is None or value == "auto":
        return value
    if value == "none":
        return None
    try:
        return float(value)
    except ValueError:
        raise ParameterError(f"`--sigma-psf` must be a number of pixels or 'auto', got {value!r}") from None


def _cmd_process(args) -> int:
    from startrack.centroid import CENTROIDERS
    from startrack.io.files import read_truth
    from startrack.io.frames import read_frame
    from startrack.pipeline.core import accuracy, process_frame, table_records
    from startrack.table import Table, atomic_write_text, to_jsonable

    if args.list_estimators:
        print("\n".join(sorted(CENTROIDERS)))
        return 0
    frame = read_frame(args.frame)
    truth = read_truth(args.truth) if args.truth else None
    predicted = None
    if args.predicted:
        predicted = Table.from_csv(args.predicted, required=("x", "y")).xy()
    camera = _camera(args, frame.shape[:2])
    stars = process_frame(
        frame,
        estimator=args.estimator,
        roi=args.roi,
        sigma_psf=_sigma(args.sigma_psf),
        read_noise_e=args.read_noise,
        camera=camera,
        background=args.background,
        threshold=args.threshold,
        mode="tracking" if predicted is not None else "acquisition",
        predicted=predicted,
        lut=args.lut,
        truth=truth,
        gain_e_per_adu=args.gain,
        saturation=args.saturation,
    )
    meta = stars.meta
    summary = {
        "frame": str(args.frame),
        "shape": list(frame.shape),
        "n_stars": len(stars),
        "settings": {k: meta.get(k) for k in ("estimator", "roi", "mode", "background", "threshold", "sigma_psf",
                                               "read_noise_e", "gain_e_per_adu", "saturation_adu")},
        "background_adu": meta.get("background_adu"),
        "noise_adu": meta.get("noise_adu"),
        "noise_e": meta.get("noise_e"),
        "threshold_adu": meta.get("threshold_adu"),
        "timings_ms": meta.get("timings_ms", {}),
    }
    if camera is not None:
        summary["camera"] = camera.describe()
    if truth is not None:
        summary["accuracy"] = accuracy(stars)
    if args.overlay:
        from startrack.plots import overlay

        overlay(frame, stars, truth=truth, path=args.overlay,
                title=f"{args.frame}: {len(stars)} stars ({meta.get('estimator')} {args.roi}x{args.roi})")
    if args.csv:
        text = stars.to_csv()
        if args.csv == "-":
            sys.stdout.write(text)
        else:
            atomic_write_text(args.csv, text)
    if args.json:
        obj = dict(summary, stars=table_records(stars))
        text = json.dumps(to_jsonable(obj, nonfinite="null"), indent=1)
        if args.json == "-":
            sys.stdout.write(text + "\n")
        else:
            atomic_write_text(args.json, text + "\n")
    if args.json != "-" and args.csv != "-":
        _print_summary(stars, summary, args.max_rows)
    return 0


def _print_summary(stars, summary, max_rows):
    from startrack.flags import describe

    t = summary["timings_ms"]
    print(
        f"{summary['frame']}: {summary['n_stars']} stars; background {summary['background_adu']:.6g} ADU, "
        f"noise {summary['noise_e']:.4g} e-; {t.get('total', float('nan')):.1f} ms"
    )
    if "accuracy" in summary:
        a = summary["accuracy"]
        line = f"vs truth: completeness {a['completeness']:.3f}, RMS x {a['rms_x']:.4f} px, y {a['rms_y']:.4f} px"
        if "rms_arcsec" in a:
            line += f", {a['rms_arcsec']:.3f} arcsec"
        print(line + f" ({a['n']} stars)")
    if not len(stars):
        return
    cols = ["x", "y", "flux_e", "snr"] + [c for c in ("phi_x", "phi_y", "err_x", "err_y") if c in stars]
    print("  ".join(f"{c:>12s}" for c in cols) + "  flags")
    for i in range(min(len(stars), max_rows)):
        vals = "  ".join(f"{float(stars[c][i]):12.6g}" for c in cols)
        print(f"{vals}  {describe(int(stars['flags'][i]))}")
    if len(stars) > max_rows:
        print(f"... {len(stars) - max_rows} more (use --csv or --json for all)")
