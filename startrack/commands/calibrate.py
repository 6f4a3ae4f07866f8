"""``startrack calibrate``: make calibration LUTs from the model, from frames with truth, or blind.

Subcommands::

    startrack calibrate model --estimator cog --sigma-psf 0.6 --roi 3 --out mylut
    startrack calibrate measured FRAME... --truth CSV... --out mylut [--roi 3 --sigma-psf 0.6 --bins 50]
    startrack calibrate blind FRAME... --out mylut [--roi 3 --estimator cog --histogram phases.png]
    startrack calibrate show NAME_OR_PATH [--sigma-psf S]
    startrack calibrate list
    startrack calibrate dark FRAME... --out NAME [--method clipped_mean --hot-sigma 5]
    startrack calibrate flat FRAME... --out NAME [--dark NAME --low 0.5 --high 1.5]

``--out NAME`` writes ``NAME.npz`` and ``NAME.json``; ``startrack process
FRAME --lut NAME`` uses the LUT. ``calibrate dark`` and ``calibrate flat``
write a master frame ``NAME.tif`` (float32) and ``NAME.json`` (its history and
defect pixels), for ``startrack process FRAME --dark NAME --flat NAME``. No
science here: everything comes from :mod:`startrack.lut`,
:mod:`startrack.pipeline` (LUTs from frames) and
:mod:`startrack.acquire.calibration` (masters).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from startrack.acquire.calibration import COMBINE_METHODS, master_dark, master_flat
from startrack.acquire.master_files import load_master, master_paths, save_master
from startrack.commands.options import (
    SigmaPsfOption,
    add_estimator,
    add_json_flag,
    add_no_progress,
    add_out,
    add_roi,
    add_seed,
    add_subcommands,
    count,
    show_progress,
)
from startrack.commands.paths import check_distinct_inputs, check_input, check_outputs, read_table_input
from startrack.errors import CalibrationError, ParameterError
from startrack.io import read_frame
from startrack.lut import load_lut, load_lut_family, model_lut, shipped_luts
from startrack.lut.files import file_stem
from startrack.pipeline import blind_lut_from_frames, measured_lut_from_frames
from startrack.plots import check_figure_path, save_phase_histograms
from startrack.psf import PixelGaussian
from startrack.sensor import PixelResponse

__all__ = ["register"]

#: LUTs from frames: a PSF radius, px, or 'auto' (fit on the frames)
SIGMA_PSF_FRAMES = SigmaPsfOption(auto=True)
#: model LUTs and LUT families: a PSF radius, px
SIGMA_PSF = SigmaPsfOption()


def _settings(pairs):
    """``key=value`` strings -> dict (values parsed as JSON when they can be, else kept as strings)."""
    out = {}
    for p in pairs or []:
        if "=" not in p:
            raise ParameterError(f"`--set` takes key=value, got {p!r}")
        k, v = p.split("=", 1)
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def _add_frame_options(p):
    p.add_argument("frames", nargs="+", metavar="FRAME", help="frame files (PNG, TIFF, FITS)")
    add_estimator(p, default="cog", help="raw estimator the LUT corrects (default cog)")
    add_roi(p, default=3, help="ROI size (odd, default 3)")
    SIGMA_PSF_FRAMES.add(p, help="PSF radius in px, or 'auto' (for detection/flux)")
    p.add_argument("--threshold", type=float, default=5.0, help="detection threshold in noise units (default 5)")
    p.add_argument("--background", choices=["global", "local"], default="global")
    p.add_argument("--gain", type=float, default=1.0, metavar="E_PER_ADU", help="electrons per ADU (default 1)")
    add_no_progress(p)


def _add_out(p):
    add_out(p, required=True, metavar="NAME", help="output LUT: writes NAME.npz and NAME.json")
    add_json_flag(p, help="print the LUT summary as JSON")


def register(subparsers) -> None:
    """Add the ``calibrate`` command and its subcommands to `subparsers`."""
    p = subparsers.add_parser(
        "calibrate",
        help="make calibration LUTs (model, measured with truth, blind)",
        description="Make a lookup table that removes a centroid estimator's systematic error (paper Eq. 27-28).",
    )
    sub = add_subcommands(p, "calibrate_command")

    m = sub.add_parser("model", help="LUT from noise-free model ROIs")
    add_estimator(m, default="cog", help="registered estimator (default cog)")
    SIGMA_PSF.add(m, required=True, help="Gaussian PSF radius in px")
    add_roi(m, default=3, help="ROI size (odd, default 3)")
    m.add_argument("--nodes", type=count, default=2001, help="table nodes over [-K/2, K/2] (default 2001)")
    m.add_argument("--flux-e", type=float, default=1.0, help="star flux in e- (matters for thresholded estimators)")
    m.add_argument("--y-phases", type=count, default=1,
                   help="average over this many y0 phases (non-separable estimators)")
    m.add_argument("--half-range", type=float, default=None, help="table over [-H, H] px (default K/2)")
    m.add_argument("--set", nargs="*", metavar="KEY=VALUE", help="estimator settings, e.g. threshold=30")
    r = m.add_argument_group("pixel response (default: an ideal pixel)")
    r.add_argument("--crosstalk", type=float, default=None, metavar="ALPHA",
                   help="inter-pixel crosstalk: charge fraction to each nearest neighbour")
    r.add_argument("--crosstalk-xy", type=float, nargs=2, default=None, metavar=("AX", "AY"),
                   help="crosstalk per axis; the LUT is for x (swap the values, and the PSF, for y)")
    r.add_argument("--intrapixel", type=float, default=0.0, metavar="DEPTH",
                   help="intra-pixel sensitivity loss at the pixel edge, 1 - DEPTH (2u)^2")
    r.add_argument("--diffusion", type=float, default=0.0, metavar="PX", help="charge-diffusion sigma, px")
    _add_out(m)
    m.set_defaults(func=_cmd_model)

    me = sub.add_parser("measured", help="LUT from frames with truth tables")
    _add_frame_options(me)
    me.add_argument("--truth", nargs="+", required=True, metavar="CSV", help="one truth CSV per frame (x, y columns)")
    me.add_argument("--bins", type=count, default=50, help="bins of true offset over [-1/2, 1/2] (default 50)")
    me.add_argument("--smoothing", default="spline", help="'spline' (default), 'none' or a spline lambda")
    _add_out(me)
    me.set_defaults(func=_cmd_measured)

    b = sub.add_parser("blind", help="LUT from star frames without truth (uniform sub-pixel phases)")
    _add_frame_options(b)
    b.add_argument("--nodes", type=count, default=None, help="table nodes (default: one per 20 samples, 11-101)")
    b.add_argument("--asymmetric", action="store_true", help="do not assume a PSF symmetric in x -> -x")
    b.add_argument("--min-snr", type=float, default=None, help="use only stars with SNR (Eq. 29) >= this")
    add_seed(b, default=0, help="seed of the bootstrap (default 0)")
    b.add_argument("--noise-px", type=float, default=None,
                   help="per-axis RMS noise of the raw estimator (px): partly undo the noise broadening")
    b.add_argument("--histogram", default=None, metavar="PNG", help="write phase histograms before/after")
    b.add_argument("--title", default=None, help="title of the histogram figure (e.g. the frames' credit)")
    _add_out(b)
    b.set_defaults(func=_cmd_blind)

    s = sub.add_parser("show", help="print a LUT's metadata")
    s.add_argument("lut", metavar="NAME_OR_PATH")
    SIGMA_PSF.add(s, help="member of a LUT family (shipped cog_roi3 ...)")
    add_json_flag(s, help="print the LUT metadata as JSON")
    s.set_defaults(func=_cmd_show)

    ls = sub.add_parser("list", help="list the shipped LUTs")
    add_json_flag(ls, help="print the list as JSON")
    ls.set_defaults(func=_cmd_list)
    _register_masters(sub)


def _summary(lut, paths=None) -> dict:
    d = {
        "estimator": lut.estimator,
        "roi": lut.roi,
        "method": lut.method,
        "n_nodes": int(lut.true.size),
        "n_samples": lut.n_samples,
        "valid_range_px": list(lut.valid_range),
        "true_range_px": list(lut.true_range),
        "psf": lut.psf,
    }
    for k in ("n_dropped_nan", "n_dropped_range", "n_dropped_far", "n_frames", "n_excluded"):
        if k in lut.meta:
            d[k] = lut.meta[k]
    if "uncertainty" in lut.meta:
        d["uncertainty"] = {k: v for k, v in lut.meta["uncertainty"].items() if k != "node_se_px"}
    if paths:
        d["files"] = [str(p) for p in paths]
    return d


def _print(d: dict, as_json: bool):
    if as_json:
        print(json.dumps(d, indent=1, default=str))
        return
    for k, v in d.items():
        if isinstance(v, dict):
            print(f"{k}:")
            for kk, vv in v.items():
                print(f"  {kk}: {vv:.6g}" if isinstance(vv, float) else f"  {kk}: {vv}")
        elif isinstance(v, list) and v and isinstance(v[0], float):
            print(f"{k}: " + ", ".join(f"{x:.5f}" for x in v))
        else:
            print(f"{k}: {v}")


def _check_out(args, inputs=(), figures=()) -> None:
    """Refuse a LUT name that is a folder, or whose ``.npz``/``.json`` would destroy an input or another file."""
    out = Path(args.out)
    if str(args.out) == "" or out.is_dir():
        raise ParameterError(f"`--out` {str(args.out)!r} is a folder; give a LUT name (NAME.npz and NAME.json "
                             f"are written), e.g. {str(out / 'mylut')!r}")
    stem = file_stem(out)
    outputs = [("--out:" + str(args.out), stem.with_name(stem.name + ".npz"), "lut-table", False),
               ("--out:" + str(args.out), stem.with_name(stem.name + ".json"), "lut-json", False)]
    for opt, path in figures:
        if path:
            check_figure_path(path, opt)
            outputs.append((opt, path, "figure", False))
    check_outputs(outputs, inputs=inputs)


def _check_frames(args) -> None:
    for f in args.frames:
        check_input(f, "FRAME", what="frame")
    check_distinct_inputs(args.frames, "FRAME")


def _smoothing(text):
    """``--smoothing``: 'spline', 'none' or a spline lambda >= 0."""
    if text in ("spline", "none"):
        return text
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise ParameterError(f"`--smoothing` must be 'spline', 'none' or a spline lambda >= 0, got {text!r}")
    return value


def _process_options(args) -> dict:
    return {"threshold": args.threshold, "background": args.background, "gain_e_per_adu": args.gain}


def _response(args):
    """The PixelResponse of ``calibrate model``'s response options (None: an ideal pixel)."""
    if args.crosstalk is not None and args.crosstalk_xy is not None:
        raise ParameterError("give `--crosstalk` or `--crosstalk-xy`, not both")
    alpha = tuple(args.crosstalk_xy) if args.crosstalk_xy is not None else (args.crosstalk or 0.0)
    resp = PixelResponse(crosstalk=alpha, intrapixel=args.intrapixel, diffusion_px=args.diffusion)
    return None if resp.is_ideal else resp


def _cmd_model(args) -> int:
    _check_out(args)
    lut = model_lut(
        args.estimator,
        PixelGaussian(SIGMA_PSF.parse(args.sigma_psf)),
        args.roi,
        n_nodes=args.nodes,
        flux_e=args.flux_e,
        n_y_phases=args.y_phases,
        half_range=args.half_range,
        response=_response(args),
        **_settings(args.set),
    )
    paths = lut.save(args.out)
    _print(_summary(lut, paths), args.json)
    return 0


def _cmd_measured(args) -> int:
    if len(args.truth) != len(args.frames):
        raise ParameterError(f"`--truth` needs one CSV per frame: {len(args.frames)} frames, {len(args.truth)} CSVs")
    smoothing = _smoothing(args.smoothing)
    _check_frames(args)
    _check_out(args, inputs=[*args.frames, *args.truth])
    truths = [read_table_input(t, "--truth", what="truth CSV") for t in args.truth]
    lut = measured_lut_from_frames(
        args.frames,
        truths,
        estimator=args.estimator,
        roi=args.roi,
        sigma_psf=SIGMA_PSF_FRAMES.parse(args.sigma_psf),
        process=_process_options(args),
        progress=show_progress(args),
        bins=args.bins,
        smoothing=smoothing,
    )
    paths = lut.save(args.out)
    _print(_summary(lut, paths), args.json)
    return 0


def _cmd_blind(args) -> int:
    _check_frames(args)
    _check_out(args, inputs=args.frames, figures=[("--histogram", args.histogram)])
    lut, rep = blind_lut_from_frames(
        args.frames,
        estimator=args.estimator,
        roi=args.roi,
        sigma_psf=SIGMA_PSF_FRAMES.parse(args.sigma_psf),
        process=_process_options(args),
        min_snr=args.min_snr,
        n_nodes=args.nodes,
        symmetric=not args.asymmetric,
        rng=args.seed,
        noise_px=args.noise_px,
        progress=show_progress(args),
    )
    paths = lut.save(args.out)
    d = _summary(lut, paths)
    for k in ("before", "after", "after_held_out"):
        if k in rep:
            d[f"flatness_{k}"] = {kk: rep[k][kk] for kk in ("chi2", "dof", "p_value", "n")}
    if args.histogram:
        panels = {"raw CoG": np.concatenate(rep["offsets"])}
        if "held_out_offsets" in rep:
            panels["blind LUT, held-out frame"] = np.concatenate(rep["held_out_offsets"])
        panels["blind LUT, in-sample"] = lut.apply(np.concatenate(rep["offsets"]))
        title = f"{args.title + ': ' if args.title else ''}{rep['n_stars']} stars"
        d["histogram"] = str(save_phase_histograms(args.histogram, panels, title=title))
    _print(d, args.json)
    return 0


def _cmd_show(args) -> int:
    lut = load_lut(args.lut, sigma_psf=SIGMA_PSF.parse(args.sigma_psf))
    _print(_summary(lut), args.json)
    return 0


def _cmd_list(args) -> int:
    rows = []
    for name in shipped_luts():
        try:
            fam = load_lut_family(name)
            rows.append({"name": name, "estimator": fam.estimator, "roi": fam.roi,
                         "sigma_psf": [float(fam.sigma[0]), float(fam.sigma[-1]), int(fam.sigma.size)]})
        except CalibrationError as exc:  # a single LUT, or a broken file: list it with the reason
            rows.append({"name": name, "note": str(exc)})
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        for r in rows:
            if "sigma_psf" in r:
                lo, hi, n = r["sigma_psf"]
                print(f"{r['name']}: {r['estimator']} {r['roi']}x{r['roi']}, sigma_psf {lo:g}..{hi:g} ({n} values)")
            else:
                print(f"{r['name']}: {r['note']}")
    return 0


# -- master darks and flats -----------------------------------------------------------------------------------
def _register_masters(sub) -> None:
    d = sub.add_parser("dark", help="master dark and its hot/telegraphic pixels from a stack of dark frames")
    d.add_argument("frames", nargs="+", metavar="FRAME",
                   help="dark frames (PNG, TIFF, FITS) of the star frames' exposure, gain and temperature (3 or more)")
    _add_combine(d)
    d.add_argument("--hot-sigma", type=float, default=5.0, metavar="K",
                   help="telegraphic pixel: second-highest value K sigmas above its median (default 5)")
    d.add_argument("--gain", type=float, default=None, metavar="E_PER_ADU",
                   help="electrons per ADU: also mask pixels whose dark level implies a high shot noise")
    _add_master_out(d)
    d.set_defaults(func=_cmd_dark)

    f = sub.add_parser("flat", help="master flat (relative response, median 1) and its dead pixels from flat frames")
    f.add_argument("frames", nargs="+", metavar="FRAME",
                   help="flat-field frames (uniform light, unsaturated; 3 or more)")
    f.add_argument("--dark", default=None, metavar="NAME", help="master dark of the flat frames' exposure")
    _add_combine(f)
    f.add_argument("--low", type=float, default=0.5, metavar="FRACTION",
                   help="pixels below this response are defects (dead, low; in (0, 1), default 0.5)")
    f.add_argument("--high", type=float, default=1.5, metavar="R",
                   help="pixels above this response are defects (> 1, default 1.5)")
    _add_master_out(f)
    f.set_defaults(func=_cmd_flat)


def _add_combine(p) -> None:
    p.add_argument("--method", choices=COMBINE_METHODS, default="clipped_mean",
                   help="per-pixel combination (default clipped_mean: rejects cosmic-ray hits)")
    p.add_argument("--clip-sigma", type=float, default=4.0, metavar="K", help="clipping limit, sigmas (default 4)")


def _add_master_out(p) -> None:
    add_out(p, required=True, metavar="NAME",
            help="output master: writes NAME.tif (float32) and NAME.json (history, defect pixels)")
    add_json_flag(p, help="print the master's summary as JSON")


def _check_master_out(args, inputs) -> None:
    """Refuse a master name that is a folder, or whose frame/JSON would destroy an input or another file."""
    if str(args.out) == "" or Path(args.out).is_dir():
        raise ParameterError(f"`--out` {str(args.out)!r} is a folder; give a master name (NAME.tif and NAME.json "
                             "are written)")
    frame_path, json_path = master_paths(args.out)
    check_outputs([("--out:" + str(args.out), frame_path, "frame", False),
                   ("--out:" + str(args.out), json_path, "json", False)], inputs=inputs)


def _read_stack(args) -> list:
    _check_frames(args)
    frames = []
    for f in args.frames:
        a = read_frame(f)
        if a.ndim != 2:
            raise ParameterError(f"`FRAME` {str(f)!r} must be a grey 2-D frame, got shape {a.shape}")
        frames.append(a)
    return frames


def _master_summary(master, paths) -> dict:
    info = master.info
    d = {"n_frames": master.n_frames, "shape": list(master.defects.shape), "method": info.get("method"),
         "n_defects": int(master.defects.sum()), "rejected_fraction": info.get("rejected_fraction")}
    for k in ("median_adu", "spread_adu", "temporal_noise_adu", "n_hot", "n_telegraphic", "low", "high"):
        if k in info:
            d[k] = info[k]
    d["files"] = [str(p) for p in paths]
    return d


def _cmd_dark(args) -> int:
    _check_master_out(args, args.frames)
    stack = _read_stack(args)
    master = master_dark(stack, method=args.method, clip_sigma=args.clip_sigma, hot_sigma=args.hot_sigma,
                         gain_e_per_adu=args.gain)
    _print(_master_summary(master, save_master(args.out, master)), args.json)
    return 0


def _cmd_flat(args) -> int:
    dark_inputs = list(master_paths(args.dark)) if args.dark else []
    _check_master_out(args, [*args.frames, *dark_inputs])
    dark = load_master(args.dark, "dark") if args.dark else None
    stack = _read_stack(args)
    master = master_flat(stack, dark=dark, method=args.method, clip_sigma=args.clip_sigma, low=args.low,
                         high=args.high)
    _print(_master_summary(master, save_master(args.out, master)), args.json)
    return 0
