"""``startrack process FRAME``: find, centroid and measure every star of a frame.

Examples::

    startrack process field.png --sigma-psf 0.6 --fov-deg 10 --csv stars.csv
    startrack process field.png --sigma-psf 0.6 --truth field.truth.csv --json -
    startrack process frame.tiff --sigma-psf auto --background local --overlay overlay.png

No science here: :func:`startrack.pipeline.process_frame` does the work.
"""

from __future__ import annotations

from startrack._validate import check_count
from startrack.acquire.master_files import load_master, master_paths
from startrack.batch.jobs import ProcessJob, process_summary
from startrack.centroid import CENTROIDERS
from startrack.commands.batching import add_batch_options, check_batch_options, run_batch_command
from startrack.commands.options import (
    SigmaPsfOption,
    add_estimator,
    add_focal_length,
    add_fov,
    add_json_file,
    add_pixel_pitch,
    add_read_noise,
    add_roi,
    add_smear_px,
    camera_from_args,
    count,
    parse_smear_px,
    write_json,
    write_output,
)
from startrack.commands.outputs import add_table_outputs, table_outputs, write_table_outputs
from startrack.commands.paths import check_input, check_outputs, lut_inputs, read_table_input
from startrack.errors import ParameterError
from startrack.flags import describe
from startrack.io import read_frame
from startrack.pipeline import accuracy, process_frame, table_records
from startrack.plots import check_figure_path, overlay
from startrack.table import to_jsonable

__all__ = ["register"]

#: the table outputs beside --csv and --json (startrack.commands.outputs)
TABLE_FORMATS = ("ecsv", "fits")
#: a number, a pair SX,SY (elliptical PSF), 'auto' (fit on the frame) or 'none'
SIGMA_PSF = SigmaPsfOption(auto=True, pair=True, none=True)


def register(subparsers) -> None:
    """Add the ``process`` command to `subparsers`."""
    p = subparsers.add_parser(
        "process",
        help="detect and centroid the stars of a frame (pixels, flux, flags, angles)",
        description="Background, maximum search (or tracking ROIs), centroids, flux, flags and, with a camera, "
        "angles and unit vectors of every star of FRAME. Positions are (x, y) = (column, row) in pixels, "
        "0-based, integers at pixel centres; fluxes in electrons above background; angles in radians.",
    )
    p.add_argument("frames", nargs="+", metavar="FRAME",
                   help="frame file (PNG, TIFF, FITS); RGB(A) becomes grey (mean of R, G, B); several with --out DIR")
    add_estimator(p, default="cog_lut", help="centroid estimator (default cog_lut; see --list-estimators)")
    p.add_argument("--list-estimators", action="store_true", help="print the registered estimators and exit")
    add_roi(p, default=3)
    SIGMA_PSF.add(p, default="auto",
                  help="PSF radius in px (used by cog_lut, mle, ... and the flux estimate), a pair SX,SY (elliptical "
                  "PSF), or 'auto' (default) to fit it on the frame's bright isolated stars")
    add_read_noise(p, help="pixel noise in e- for estimators that model it (default: measured background noise)")
    p.add_argument("--gain", type=float, default=1.0, metavar="G", help="electrons per ADU (default 1)")
    p.add_argument("--saturation", type=float, default=None, metavar="ADU",
                   help="saturation level, ADU (default: the integer dtype maximum)")
    p.add_argument("--background", choices=("global", "local"), default="global",
                   help="global median or local block-median map (default global)")
    p.add_argument("--threshold", type=float, default=5.0, metavar="T",
                   help="detection threshold in units of the background noise (default 5)")
    add_smear_px(p, help="image motion during the exposure, px: search with a matched filter along that streak and "
                   "cut ROIs that cover it; 'auto' searches a bank of lengths and directions (docs/streaks.md)")
    p.add_argument("--lut", default=None, metavar="NAME", help="LUT file or shipped LUT name for cog_lut")
    p.add_argument("--dark", default=None, metavar="NAME",
                   help="master dark (startrack calibrate dark; or a frame file) subtracted first; its hot pixels "
                   "are masked and flag DEFECT")
    p.add_argument("--flat", default=None, metavar="NAME",
                   help="master flat (startrack calibrate flat; or a float frame file > 0) divided after the dark")
    p.add_argument("--cosmic-rays", choices=("reject", "sharpness", "lacosmic"), default=None,
                   help="reject single-frame cosmic-ray hits before the search ('reject' = 'sharpness'; "
                   "'lacosmic' needs astroscrappy); touched stars flag COSMIC_RAY (docs/robustness.md)")
    p.add_argument("--truth", default=None, metavar="CSV", help="truth table (x, y[, id, flux_e]): adds errors")
    p.add_argument("--predicted", default=None, metavar="CSV",
                   help="tracking mode: CSV of predicted positions (x, y); no maximum search")
    cam = p.add_argument_group("camera (adds angles phi_x, phi_y and unit vectors ux, uy, uz)")
    add_focal_length(cam)
    add_pixel_pitch(cam)
    add_fov(cam)
    out = p.add_argument_group("output")
    add_json_file(out, help="write a JSON object (stars, timings); '-' = stdout")
    out.add_argument("--csv", default=None, metavar="FILE", help="write the star table as CSV ('-' = stdout)")
    add_table_outputs(out, formats=TABLE_FORMATS)
    out.add_argument("--overlay", default=None, metavar="PNG", help="write a picture of the frame with detections")
    out.add_argument("--max-rows", type=count, default=20, metavar="N", help="rows of the printed summary (default 20)")
    add_batch_options(p, what="process")
    p.set_defaults(func=_cmd_process)


def _cmd_process(args) -> int:
    if args.list_estimators:
        print("\n".join(sorted(CENTROIDERS)))
        return 0
    if check_batch_options(args, args.frames, one_without_out=True, single={
            "--truth": args.truth, "--predicted": args.predicted, "--json": args.json, "--csv": args.csv,
            "--overlay": args.overlay, "--ecsv": args.ecsv, "--fits-table": args.fits_table}):
        return run_batch_command(args, args.frames, _batch_job(args))
    args.frame = args.frames[0]
    _check_files(args)
    frame = read_frame(args.frame)
    truth = read_table_input(args.truth, "--truth", what="truth CSV") if args.truth else None
    predicted = None
    if args.predicted:
        predicted = read_table_input(args.predicted, "--predicted", what="CSV of predicted positions").xy()
    camera = camera_from_args(args, frame.shape[:2])
    stars = process_frame(
        frame,
        estimator=args.estimator,
        roi=args.roi,
        sigma_psf=SIGMA_PSF.parse(args.sigma_psf),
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
        smear_px=parse_smear_px(args.smear_px),
        dark=load_master(args.dark, "dark") if args.dark else None,
        flat=load_master(args.flat, "flat") if args.flat else None,
        cosmic_rays=args.cosmic_rays,
    )
    meta = stars.meta
    summary = process_summary(args.frame, frame, stars, camera)
    if truth is not None:
        summary["accuracy"] = accuracy(stars)
    if args.overlay:
        overlay(frame, stars, truth=truth, path=args.overlay,
                title=f"{args.frame}: {len(stars)} stars ({meta.get('estimator')} {args.roi}x{args.roi})")
    if args.csv:
        write_output(args.csv, stars.to_csv())
    write_table_outputs(args, stars, formats=TABLE_FORMATS, inputs=[args.frame, args.truth, args.predicted])
    if args.json:
        write_json(args.json, to_jsonable(dict(summary, stars=table_records(stars)), nonfinite="null"))
    if "-" not in (args.json, args.csv, args.ecsv):
        _print_summary(stars, summary, args.max_rows)
    return 0


def _check_files(args) -> None:
    """Refuse, before any work, outputs that would destroy an input or another file, and unusable options."""
    check_count("--max-rows", args.max_rows, minimum=0)
    if args.json == "-" and args.csv == "-":
        raise ParameterError("`--json -` and `--csv -` both write to stdout; send one of them to a file")
    check_input(args.frame, "FRAME", what="frame")
    if args.overlay:
        check_figure_path(args.overlay, "--overlay")
    inputs = [args.frame, args.truth, args.predicted, *lut_inputs(args.lut)]
    for opt in ("dark", "flat"):
        if getattr(args, opt):
            frame_path, json_path = master_paths(getattr(args, opt))
            check_input(frame_path if frame_path.is_file() else getattr(args, opt), f"--{opt}", what=f"master {opt}")
            inputs += [frame_path, json_path]
    check_outputs([("--csv", args.csv, "stars-csv", True), ("--json", args.json, "stars-json", True),
                   ("--overlay", args.overlay, "figure", False), *table_outputs(args, formats=TABLE_FORMATS)],
                  inputs=inputs)


def _print_summary(stars, summary, max_rows):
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


def _batch_job(args) -> ProcessJob:
    """The job of ``--out DIR``: the settings above for every frame, a camera of each frame's own shape."""
    camera_from_args(args, (2, 2))  # the same checks of the camera options as for one frame
    camera = None
    if args.fov_deg is not None:
        camera = {"fov_deg": args.fov_deg, "pixel_pitch_um": args.pixel_pitch_um}
    elif args.focal_length_mm is not None:
        camera = {"focal_length_mm": args.focal_length_mm, "pixel_pitch_um": args.pixel_pitch_um}
    settings = dict(estimator=args.estimator, roi=args.roi, sigma_psf=SIGMA_PSF.parse(args.sigma_psf),
                    read_noise_e=args.read_noise, background=args.background, threshold=args.threshold,
                    lut=args.lut, gain_e_per_adu=args.gain, saturation=args.saturation,
                    smear_px=parse_smear_px(args.smear_px), cosmic_rays=args.cosmic_rays)
    return ProcessJob(settings=settings, camera=camera, dark=args.dark, flat=args.flat)
