"""``startrack solve FRAME [--fov-deg D]``: lost-in-space attitude of a real or rendered frame.

Examples::

    startrack solve frame.tiff                  # field of view unknown: found and printed
    startrack solve frame.tiff --fov-deg 11.4   # nominal field of view, +-12 % tolerated
    startrack solve frame.tiff --fov-deg 11.4 --fov-tolerance 0.02 --timeout-ms 200
    startrack solve frame.tiff --fov-deg 11.4 --estimator cog_lut --roi 3 --sigma-psf auto --json -
    startrack solve frame.tiff --fov-deg 11.4 --overlay solved.png
    startrack solve a.tiff b.tiff c.tiff d.tiff --fov-deg 11.4 --calibrate
    startrack solve frame.tiff --fov-deg 11.4 --wcs frame.wcs.fits --ecsv stars.ecsv
    startrack solve frame.tiff --fov-deg 11.4 --write-fits solved.fits --fits-table stars.fits
    startrack solve frame.tiff --fov-deg 11.4 --aberration      # correct annual aberration (epoch needed)

Several frames are solved one by one; ``--calibrate`` then fits one camera
(focal length, k1, principal point) to all of them
(:func:`startrack.attitude.calibrate_camera`) and prints it.

Without ``--fov-deg`` the field of view is found from scale-free star
patterns over the pattern database's range (5-30 deg) and printed.

The pattern database is loaded from the cache, or built there on first use
(one line on stderr says so; ``--no-progress`` silences it), and only for a
frame with enough detections to be solved: a frame with fewer than
``--min-matches`` detections is "not solved" at once.

Exit code 0 when solved (every frame), 1 when a frame could not be solved (the
reason is printed, e.g. "time budget spent" after ``--timeout-ms``; with
``--calibrate``, when fewer than 2 frames solved), 2 on bad input. No science
here: :func:`startrack.io.read_real_frame`, :func:`startrack.pipeline.solve_frame`
and :func:`startrack.attitude.calibrate_camera` do the work.
"""

from __future__ import annotations

import inspect
import json
import sys
from pathlib import Path

import numpy as np

from startrack.attitude import calibrate_camera, identify, predict_catalogue, reference_stars
from startrack.attitude.patterns import DEFAULT_FOV_RANGE, FORMAT_VERSION, cached_pattern_files, pattern_database
from startrack.attitude.wcs import wcs_fits_bytes
from startrack.batch import SolveJob
from startrack.commands.batching import add_batch_options, check_batch_options, run_batch_command
from startrack.commands.options import (
    SigmaPsfOption,
    Status,
    add_estimator,
    add_fov,
    add_json_file,
    add_no_progress,
    add_roi,
    add_smear_px,
    count,
    parse_smear_px,
    show_progress,
    write_json,
)
from startrack.commands.outputs import add_table_outputs, fits_output, table_outputs, write_table_outputs
from startrack.commands.paths import check_distinct_inputs, check_input, check_output, check_outputs
from startrack.errors import ParameterError
from startrack.io import read_real_frame
from startrack.pipeline import solve_frame
from startrack.pipeline.solve import solved_star_table
from startrack.plots import check_figure_path, overlay, save_figure
from startrack.sky.aberration import aberration_velocity
from startrack.table import atomic_write_bytes

__all__ = ["register"]

#: a number, a pair SX,SY (elliptical PSF) or 'auto' (fit on the frame)
SIGMA_PSF = SigmaPsfOption(auto=True, pair=True)
#: the solver's tolerated relative error of a nominal field of view, used when --fov-tolerance is not given
FOV_TOLERANCE = inspect.signature(identify).parameters["fov_tolerance"].default
#: the pattern database's settings that the solver's default database has (besides catalogue and range)
DATABASE_DEFAULTS = {k: inspect.signature(pattern_database).parameters[k].default
                     for k in ("stars_per_field", "bin_width")}
#: build time of the default pattern database (5-30 deg) on one core, seconds (``startrack database build``: 3-4 s)
BUILD_TIME_S = 5


def register(subparsers) -> None:
    """Add the ``solve`` command to `subparsers`."""
    p = subparsers.add_parser(
        "solve",
        help="lost-in-space star identification and attitude (RA, Dec, roll) of a frame",
        description="Detect and centroid the stars of FRAME, identify them against the Yale Bright Star "
        "Catalogue from the nominal field of view or, without --fov-deg, from scale-free star patterns alone, and "
        "fit attitude, focal length and one radial distortion term. "
        "Prints RA, Dec, roll (tetra3 convention: roll is the angle of celestial north from "
        "image up, counter-clockwise), the field of view, RMS residuals and per-star residuals. With several "
        "frames of one camera and --calibrate, also fit one focal length, k1 and principal point to all of them.",
    )
    p.add_argument("frames", nargs="+", metavar="FRAME",
                   help="frame file(s) (PNG, TIFF, FITS; 8/16-bit, 12-bit shifted, RGB(A)); several frames of one "
                        "camera with --calibrate")
    add_fov(p, help="nominal horizontal field of view, degrees (outer pixel edges); default: unknown, found from "
                    f"scale-free star patterns over {DEFAULT_FOV_RANGE[0]:g}-{DEFAULT_FOV_RANGE[1]:g} deg and printed")
    p.add_argument("--fov-tolerance", type=float, default=None, metavar="F",
                   help=f"relative error of --fov-deg tolerated (default {FOV_TOLERANCE:g} = "
                        f"{100 * FOV_TOLERANCE:g}%%); smaller is faster when the field of view is well known")
    p.add_argument("--timeout-ms", type=float, default=None, metavar="MS",
                   help="time budget of the identification, milliseconds (> 0; the first frame's includes loading "
                        "the pattern database, about 0.05 s, or building it on a first run): when spent, the frame is "
                        "'not solved: time budget spent' (exit code 1); default none")
    add_estimator(p, default="cog")
    add_roi(p, default=5)
    SIGMA_PSF.add(p, help="PSF radius in px, a pair SX,SY (elliptical PSF), or 'auto' to fit it on the frame "
                          "(needed by cog_lut, mle, ...)")
    p.add_argument("--elliptical-psf", action="store_true",
                   help="with --sigma-psf auto: give the fitted (sigma_x, sigma_y) to the estimators with an "
                        "elliptical model (mle, lsq, cog_lut) instead of their geometric mean")
    p.add_argument("--background", choices=("global", "local"), default="local",
                   help="background estimate (default local)")
    p.add_argument("--threshold", type=float, default=5.0, metavar="T",
                   help="detection threshold in units of the background noise (default 5)")
    p.add_argument("--gain", type=float, default=1.0, metavar="G",
                   help="electrons per stored unit (default 1); matters for estimators with a noise model (mle)")
    add_smear_px(p, help="image motion during the exposure, px: streaked stars are found with a matched filter "
                 "and measured over ROIs that cover the streak ('auto': a bank of lengths and directions); use "
                 "with `--estimator mle` (or lsq, streak_cog), which then fit the smeared spot")
    p.add_argument("--saturation", type=float, default=None, metavar="ADU",
                   help="saturation level (default: from the data's bit depth, e.g. 65520 for 12-bit << 4)")
    p.add_argument("--epoch", type=float, default=None, metavar="YEAR",
                   help="observation epoch for proper motion (default: a date in the file name, else J2000)")
    p.add_argument("--mag-limit", type=float, default=6.5, metavar="V", help="faintest catalogue star (default 6.5)")
    p.add_argument("--min-matches", type=count, default=6, metavar="N", help="fewest matched stars (default 6)")
    p.add_argument("--false-alarm", type=float, default=1e-6, metavar="P",
                   help="largest accepted false-match probability (default 1e-6)")
    add_json_file(p)
    p.add_argument("--overlay", default=None, metavar="PNG",
                   help="write a picture of the frame with detections and matched catalogue stars")
    p.add_argument("--max-rows", type=count, default=40, metavar="N", help="per-star rows printed (default 40)")
    p.add_argument("--calibrate", action="store_true",
                   help="after solving the frames (at least 2, one camera), fit one focal length, k1 and principal "
                        "point to all of them, one attitude per frame, and print the calibration")
    p.add_argument("--fixed-principal-point", action="store_true",
                   help="with --calibrate: keep the principal point at the frame centre")
    ab = p.add_argument_group("stellar aberration (default: not corrected, as tetra3 and astrometry.net)")
    ab.add_argument("--aberration", action="store_true",
                    help="correct annual aberration (the Earth's velocity at the epoch; up to 20 arcsec): the "
                         "attitude becomes the camera's orientation; needs an epoch (--epoch or a date in the name)")
    ab.add_argument("--observer-velocity", default=None, metavar="VX,VY,VZ",
                    help="correct aberration for this barycentric observer velocity, km/s, ICRS axes (a "
                         "spacecraft: the Earth's velocity plus its orbital velocity)")
    wo = p.add_argument_group("world coordinates and tables (one FRAME)")
    wo.add_argument("--wcs", default=None, metavar="OUT.fits",
                    help="write the solution's WCS (TAN-SIP, ICRS) as a header-only FITS file, as astrometry.net "
                         "does; not written for a frame that is not solved")
    wo.add_argument("--write-fits", default=None, metavar="OUT.fits",
                    help="write the frame as FITS with the solution's WCS in its header")
    add_table_outputs(wo, what="the star table with each star's RA/Dec (deg) and catalogue match",
                      formats=("csv", "ecsv", "fits"))
    add_no_progress(p)
    add_batch_options(p, what="solve")
    p.set_defaults(func=_cmd_solve)


class _LazyDatabase:
    """The pattern database of a run, loaded from the cache or built only when the solver first looks a pattern up.

    The solver calls it (a database function, :func:`startrack.attitude.identify`)
    only once it has counted enough detections, so a frame with too few never
    loads or builds it. ``meta`` (catalogue, number of stars) and
    ``fov_range`` are known without the database; any other attribute loads
    it (:func:`startrack.attitude.patterns.pattern_database`), first saying on
    stderr, when it has to be built, that this takes a while.
    """

    def __init__(self, stars, fov_range, *, say: bool, tty: bool):
        self._stars, self._fov_range, self._say, self._tty = stars, tuple(fov_range), say, tty
        self._db = None
        self.meta = {"catalog_key": stars.catalog_key, "n_stars": len(stars), "mag_limit": stars.mag_limit,
                     "fov_range": list(self._fov_range)}

    @property
    def fov_range(self) -> tuple:
        return self._fov_range

    def _is_cached(self) -> bool:
        """Whether the cache holds a file for this catalogue and range (its metadata only are read here)."""
        want = {**self.meta, **DATABASE_DEFAULTS, "format_version": FORMAT_VERSION}
        for path in cached_pattern_files():
            try:
                with np.load(path, allow_pickle=False) as z:
                    meta = json.loads(str(z["meta"]))
            except Exception:  # an unreadable file: pattern_database warns and rebuilds it
                continue
            if all(_same(meta.get(k), v) for k, v in want.items()):
                return True
        return False

    def _load(self):
        if self._db is None:
            if self._say and not self._is_cached():
                clear = "\r\033[K" if self._tty else ""  # a status line or bar on the terminal gives way to it
                lo, hi = self._fov_range
                about = (f"about {BUILD_TIME_S} s" if self._fov_range == DEFAULT_FOV_RANGE else
                         f"for fields of view {lo:.3g}-{hi:.3g} deg, a few seconds")
                sys.stderr.write(f"{clear}building the pattern database (once, {about}) ...\n")
                sys.stderr.flush()
            self._db = pattern_database(self._stars, fov_range=self._fov_range)
            self.meta = self._db.meta
        return self._db

    def __call__(self):
        return self._load()

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._load(), name)


def _same(a, b) -> bool:
    """Metadata values equal after a JSON round trip (numbers to rounding)."""
    if isinstance(b, (int, float, list, tuple)) and not isinstance(b, bool):
        try:
            return bool(np.allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float), rtol=1e-9, atol=0))
        except (TypeError, ValueError):
            return False
    return a == b


def _database_range(fov_deg):
    """The field-of-view range of the pattern database the solver uses for `fov_deg` (as :func:`identify` picks it),
    or None when that is not a valid range (the solver then reports the bad `fov_deg`)."""
    lo, hi = DEFAULT_FOV_RANGE
    if fov_deg is not None and not lo <= fov_deg <= hi:
        lo, hi = max(fov_deg / 1.3, 0.5), min(fov_deg * 1.3, 60.0)
    return (lo, hi) if np.isfinite(lo) and np.isfinite(hi) and 0.5 <= lo < hi <= 60.0 else None


def _solve_one(path, args, status: bool = False, databases: dict | None = None, tty: bool = False):
    rf = read_real_frame(path, saturation=args.saturation)
    epoch = args.epoch if args.epoch is not None else rf.epoch
    tol = FOV_TOLERANCE if args.fov_tolerance is None else args.fov_tolerance
    fov = (f"FOV {args.fov_deg:g} deg +- {100 * tol:g}%" if args.fov_deg is not None else
           f"FOV unknown, searched over {DEFAULT_FOV_RANGE[0]:g}-{DEFAULT_FOV_RANGE[1]:g} deg")
    msg = f"solving {Path(path).name}: identifying the stars in the catalogue ({fov})"
    with Status(status, msg):
        database = _database(args, databases if databases is not None else {}, tty)
        res, stars = _solve(rf, epoch, args, database)
    out = res.to_dict()
    out["frame"] = rf.describe()
    out["settings"] = {"estimator": args.estimator, "roi": args.roi, "sigma_psf": stars.meta.get("sigma_psf"),
                       "background": args.background, "threshold": args.threshold, "fov_deg_nominal": args.fov_deg,
                       "fov_tolerance": tol if args.fov_deg is not None else None, "timeout_ms": args.timeout_ms,
                       "mag_limit": args.mag_limit}
    return rf, res, stars, out


def _database(args, databases: dict, tty: bool):
    """The run's (lazy) pattern database for ``--fov-deg`` and ``--mag-limit``, shared by its frames; None leaves the
    choice (and the error for a field of view no database serves) to the solver."""
    fov_range = _database_range(args.fov_deg)
    if fov_range is None:
        return None
    key = (fov_range, args.mag_limit)
    if key not in databases:
        databases[key] = _LazyDatabase(reference_stars(mag_limit=args.mag_limit), fov_range,
                                       say=not args.no_progress, tty=tty)
    return databases[key]


def _solve(rf, epoch, args, database=None):
    kw = {} if args.fov_tolerance is None else {"fov_tolerance": args.fov_tolerance}
    if args.timeout_ms is not None:
        kw["timeout_ms"] = args.timeout_ms
    if database is not None:
        kw["database"] = database
    return solve_frame(
        rf.data,
        args.fov_deg,
        estimator=args.estimator,
        roi=args.roi,
        sigma_psf=SIGMA_PSF.parse(args.sigma_psf),
        threshold=args.threshold,
        background=args.background,
        epoch=epoch,
        saturation=rf.saturation,
        aberration=True if args.aberration else None,
        observer_velocity_kms=args.observer_velocity,
        process_kw={"gain_e_per_adu": args.gain, "smear_px": parse_smear_px(args.smear_px)},
        elliptical_psf=args.elliptical_psf,
        mag_limit=args.mag_limit,
        min_matches=args.min_matches,
        false_alarm=args.false_alarm,
        **kw,
    )


def _check_options(args) -> None:
    """Refuse, before any work, a time budget that is not > 0 and a tolerance without a field of view."""
    if args.timeout_ms is not None and not args.timeout_ms > 0:
        raise ParameterError(f"`--timeout-ms` must be a number of milliseconds > 0, got {args.timeout_ms:g}")
    if args.fov_tolerance is not None and args.fov_deg is None:
        raise ParameterError(f"`--fov-tolerance`={args.fov_tolerance:g} is the tolerated error of `--fov-deg`: give "
                             "`--fov-deg` too, or neither (the field of view is then found)")


def _check_files(args) -> None:
    """Refuse, before any work, missing frames, the same frame twice for --calibrate, and destructive outputs."""
    for f in args.frames:
        check_input(f, "FRAME", what="frame")
    if args.calibrate:
        check_distinct_inputs(args.frames, "FRAME", content=True)
    if args.overlay:
        check_figure_path(args.overlay, "--overlay")
    std = [o for o, p in (("--json", args.json), ("--csv", args.csv), ("--ecsv", args.ecsv)) if p == "-"]
    if len(std) > 1:
        raise ParameterError(f"{' and '.join(f'`{o} -`' for o in std)} all write to stdout; send all but one to files")
    outs = [("--json", args.json, "solve-json", True), ("--overlay", args.overlay, "figure", False)]
    if args.wcs:
        outs.append(fits_output(args.wcs, "--wcs", "header"))
    if args.write_fits:
        outs.append(fits_output(args.write_fits, "--write-fits", "image"))
    check_outputs(outs + table_outputs(args, formats=("csv", "ecsv", "fits")), inputs=args.frames)


def _cmd_solve(args) -> int:
    if args.calibrate and len(args.frames) < 2:
        raise ParameterError(f"`--calibrate` needs at least 2 FRAMEs of one camera, got {len(args.frames)}")
    if args.overlay and len(args.frames) > 1:
        raise ParameterError(f"`--overlay` takes one FRAME, got {len(args.frames)}")
    for opt, value in _single_outputs(args).items():
        if value is not None and len(args.frames) > 1:
            raise ParameterError(f"`{opt}` takes one FRAME, got {len(args.frames)}")
    args.observer_velocity = _velocity(args.observer_velocity)
    _check_options(args)
    if check_batch_options(args, args.frames, single={"--json": args.json, "--overlay": args.overlay,
                                                      "--calibrate": args.calibrate, **_single_outputs(args)}):
        return run_batch_command(args, args.frames, _batch_job(args))
    _check_files(args)
    show = show_progress(args)
    databases: dict = {}
    if len(args.frames) == 1 and not args.calibrate:
        args.frame = args.frames[0]
        rf, res, stars, out = _solve_one(args.frame, args, status=show, databases=databases, tty=show)
        if args.overlay:
            _overlay(rf.data, stars, res, args)
        if args.json:
            write_json(args.json, out)
        _write_outputs(rf, res, stars, args)
        if args.json != "-" and "-" not in (args.csv, args.ecsv):
            _print(res, rf, stars, args)
        if not res.solved and (args.wcs or args.write_fits):
            names = " and ".join(f"`{o}` {p!r}" for o, p in (("--wcs", args.wcs), ("--write-fits", args.write_fits))
                                 if p)
            sys.stderr.write(f"startrack solve: {names} not written: the frame is not solved ({res.reason})\n")
        return 0 if res.solved else 1
    results, outs = [], []
    bar = None
    if show:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(args.frames), desc="solve", unit="frame", file=sys.stderr)
    try:
        for path in args.frames:  # one frame at a time
            args.frame = path
            if bar is not None:
                bar.set_postfix_str(str(path)[-40:], refresh=True)
            rf, res, stars, out = _solve_one(path, args, databases=databases, tty=show)
            results.append(res)
            outs.append(out)
            if bar is not None:
                bar.update(1)
            if args.json != "-":
                if bar is not None:
                    with bar.external_write_mode(file=sys.stdout):
                        _print(res, rf, stars, args)
                        print()
                else:
                    _print(res, rf, stars, args)
                    print()
    finally:
        if bar is not None:
            bar.close()
    doc = {"results": outs}
    rc = 0 if all(r.solved for r in results) else 1
    if args.calibrate:
        solved = [i for i, r in enumerate(results) if r.solved]
        if len(solved) < 2:
            msg = f"only {len(solved)} of {len(results)} frames solved: at least 2 are needed to calibrate"
            doc["calibration"] = None
            doc["calibration_reason"] = msg
            rc = 1
            if args.json != "-":
                print(f"NOT CALIBRATED: {msg}")
        else:
            cal = calibrate_camera([results[i] for i in solved], fit_principal_point=not args.fixed_principal_point)
            doc["calibration"] = {**cal.to_dict(), "frames_used": [args.frames[i] for i in solved]}
            if args.json != "-":
                _print_calibration(cal, [args.frames[i] for i in solved], [results[i] for i in solved])
    if args.json:
        write_json(args.json, doc)
    return rc


def _print_calibration(cal, names, results):
    ln, sg = cal.lens, cal.sigma
    h, w = ln.shape
    print(f"joint camera calibration from {len(names)} frames ({cal.n_params} parameters, "
          f"{int(cal.n_fit.sum())} stars)")
    print(f"focal length     {ln.focal_length_px:.2f} +- {sg['focal_length_px']:.2f} px")
    print(f"k1               {ln.k1:.5f} +- {sg['k1']:.5f}")
    print(f"principal point  ({ln.cx:.2f} +- {sg['cx']:.2f}, {ln.cy:.2f} +- {sg['cy']:.2f}) px; frame centre "
          f"({(w - 1) / 2:.1f}, {(h - 1) / 2:.1f})")
    print(f"FOV              {cal.fov_deg:.6f} +- {sg['fov_deg']:.6f} deg (horizontal)")
    print(f"residual         pooled x {cal.pooled_rms_px[0]:.4f} px, y {cal.pooled_rms_px[1]:.4f} px "
          f"(dof-corrected {cal.pooled_rms_px_dof[0]:.4f}, {cal.pooled_rms_px_dof[1]:.4f}), "
          f"{cal.pooled_rms_arcsec:.2f} arcsec RMS")
    width = max([5] + [len(Path(n).name) for n in names])
    print(f"{'frame':<{width}} {'RA':>11} {'Dec':>10} {'roll':>10} {'x px':>7} {'y px':>7} {'arcsec':>7} {'stars':>5}"
          f" {'per-frame x, y px':>18}")
    for name, a, r, ra, n, res in zip(names, cal.attitudes_deg, cal.rms_px, cal.rms_arcsec, cal.n_fit, results):
        print(f"{Path(name).name:<{width}} {a[0]:11.5f} {a[1]:10.5f} {a[2]:10.4f} {r[0]:7.4f} {r[1]:7.4f} {ra:7.2f} "
              f"{int(n):5d} {res.rms_px[0]:8.4f}, {res.rms_px[1]:.4f}")
    print("(RA, Dec, roll: the optical axis through the fitted principal point; the per-frame solutions above put it "
          "at the frame centre)")


def _overlay(frame, stars, res, args):
    pred = predict_catalogue(res, mag_limit=args.mag_limit)
    title = (f"{args.frame}: " + (f"RA {res.ra_deg:.4f} Dec {res.dec_deg:.4f} roll {res.roll_deg:.3f} deg, "
                                  f"{res.n_matches} matches" if res.solved else "not solved"))
    fig = overlay(frame, stars, truth=pred if len(pred) else None, title=title)
    ax = fig.axes[0]
    for line in ax.get_lines():
        if line.get_label() == "truth":
            line.set_label(f"catalogue V <= {args.mag_limit:g} (predicted)")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.6)
    m = res.matches
    for i in range(len(m)):
        ax.annotate(f"HR {int(m['cat_id'][i])}", (m["x"][i], m["y"][i]), color="cyan", fontsize=6,
                    xytext=(4, -8), textcoords="offset points")
    save_figure(fig, args.overlay)


def _print(res, rf, stars, args):
    depth = f"{rf.bit_depth}-bit" if rf.bit_depth is not None else f"{rf.data.dtype} float"
    print(f"frame     {args.frame}  {rf.data.shape[1]}x{rf.data.shape[0]}, {depth}"
          f"{f' (shifted by {rf.shift})' if rf.shift else ''}, {rf.channels} channel(s), {len(stars)} detections, "
          f"epoch {res.epoch:.2f}")
    if not res.solved:
        print(f"NOT SOLVED: {res.reason}")
        return
    print(f"RA        {res.ra_deg:.6f} deg")
    print(f"Dec       {res.dec_deg:.6f} deg")
    print(f"roll      {res.roll_deg:.6f} deg (north from image up, counter-clockwise)")
    found = "; found from the star patterns, no --fov-deg given" if args.fov_deg is None else ""
    print(f"FOV       {res.fov_deg:.6f} deg (horizontal{found}), focal length {res.focal_length_px:.2f} px, "
          f"k1 {res.k1:.5f}")
    if res.velocity_kms is not None:
        v = np.asarray(res.velocity_kms)
        print(f"aberration corrected for an observer velocity of {np.linalg.norm(v):.3f} km/s "
              f"({', '.join(f'{c:.3f}' for c in v)} km/s, ICRS): RA, Dec, roll are the camera's orientation")
    print(f"residual  {res.rms_arcsec:.2f} arcsec RMS; per axis x {res.rms_px[0]:.4f} px, y {res.rms_px[1]:.4f} px")
    print(f"matches   {res.n_matches} of {res.n_predicted} catalogue stars on the frame ({res.n_fit} in the fit), "
          f"false-match probability {res.p_false:.2g}, {res.time_s * 1e3:.0f} ms")
    m = res.matches
    print(f"{'det':>4} {'HR':>6} {'V':>5} {'x':>9} {'y':>9} {'dx px':>7} {'dy px':>7} {'arcsec':>7}  fit")
    for i in range(min(len(m), args.max_rows)):
        print(f"{int(m['det_index'][i]):4d} {int(m['cat_id'][i]):6d} {m['mag'][i]:5.2f} {m['x'][i]:9.3f} "
              f"{m['y'][i]:9.3f} {m['dx_px'][i]:7.3f} {m['dy_px'][i]:7.3f} {m['residual_arcsec'][i]:7.2f}  "
              f"{'yes' if m['inlier'][i] else 'no'}")


def _batch_job(args) -> SolveJob:
    """The job of ``--out DIR``: every frame solved as :func:`_solve` solves one."""
    settings = dict(estimator=args.estimator, roi=args.roi, sigma_psf=SIGMA_PSF.parse(args.sigma_psf),
                    threshold=args.threshold, background=args.background,
                    process_kw={"gain_e_per_adu": args.gain, "smear_px": parse_smear_px(args.smear_px)},
                    elliptical_psf=args.elliptical_psf, mag_limit=args.mag_limit, min_matches=args.min_matches,
                    false_alarm=args.false_alarm)
    if args.fov_tolerance is not None:
        settings["fov_tolerance"] = args.fov_tolerance
    if args.timeout_ms is not None:
        settings["timeout_ms"] = args.timeout_ms
    if args.aberration or args.observer_velocity is not None:
        settings.update(aberration=True if args.aberration else None, observer_velocity_kms=args.observer_velocity)
    return SolveJob(fov_deg=args.fov_deg, epoch=args.epoch, saturation=args.saturation, settings=settings)


def _single_outputs(args) -> dict:
    """The options that write one file of one frame's solution."""
    return {"--wcs": args.wcs, "--write-fits": args.write_fits, "--csv": args.csv, "--ecsv": args.ecsv,
            "--fits-table": args.fits_table}


def _velocity(text):
    """``--observer-velocity VX,VY,VZ`` as three floats (km/s); ParameterError otherwise."""
    if text is None:
        return None
    parts = [p.strip() for p in str(text).split(",")]
    try:
        v = [float(p) for p in parts]
    except ValueError:
        v = []
    if len(v) != 3:
        raise ParameterError(f"`--observer-velocity` takes three numbers VX,VY,VZ (km/s), got {text!r}")
    aberration_velocity(None, None, v)  # NaN or faster than light: refused before any work
    return v


def _write_outputs(rf, res, stars, args) -> None:
    """The WCS, the FITS frame and the star tables of a solved (or not) frame; each checked again, then written."""
    if res.solved and args.wcs:
        entry = fits_output(args.wcs, "--wcs", "header")
        check_output(entry[1], entry[0], entry[2], inputs=args.frames)
        atomic_write_bytes(args.wcs, wcs_fits_bytes(res))
    if res.solved and args.write_fits:
        entry = fits_output(args.write_fits, "--write-fits", "image")
        check_output(entry[1], entry[0], entry[2], inputs=args.frames)
        atomic_write_bytes(args.write_fits, wcs_fits_bytes(res, rf.data))
    if any(p is not None for p in (args.csv, args.ecsv, args.fits_table)):
        write_table_outputs(args, solved_star_table(stars, res), formats=("csv", "ecsv", "fits"), inputs=args.frames)
