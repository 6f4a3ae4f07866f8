"""``startrack sequence``: render a sequence of frames along a trajectory, and run the star tracker over one.

Render 200 frames at 10 Hz, 50 ms exposures, turning at 1 deg/s about the camera's y axis::

    startrack sequence render --ra-deg 84 --dec-deg -5 --roll-deg 30 --rate-deg-s 0 1 0 --frames 200 \\
        --fps 10 --exposure-s 0.05 --fov-deg 11.4 --shape 768 1024 --seed 1 --out seq

Track it (lost in space, then tracking), with errors against ``seq/trajectory.csv``::

    startrack sequence track seq --fov-deg 11.4 --json - --csv seq_track.csv

No science here: everything comes from :mod:`startrack.sequence`.
"""

from __future__ import annotations

__all__ = ["register", "frame_table", "TABLE_FORMATS", "CSV_COLUMNS"]

from pathlib import Path

import numpy as np

from startrack.commands.options import (
    add_estimator,
    add_fov,
    add_json_file,
    add_no_progress,
    add_out,
    add_read_noise,
    add_roi,
    add_seed,
    add_subcommands,
    count,
    show_progress,
    write_json,
)
from startrack.commands.outputs import TABLE_OPTIONS, add_table_outputs, table_outputs, write_table_outputs
from startrack.commands.paths import check_out_dir, check_outputs
from startrack.errors import ParameterError
from startrack.io import FRAME_SUFFIXES
from startrack.motion import Trajectory
from startrack.sequence import Tracker, read_sequence, render_sequence, track_sequence
from startrack.table import Table, to_jsonable

#: table formats of ``sequence track`` (its own ``--json`` holds the frames and the summary)
TABLE_FORMATS = ("csv", "ecsv", "fits")

#: per-frame columns of ``--csv`` (the JSON ``frames`` records hold the same and the covariance and notes)
CSV_COLUMNS = ("frame", "file", "t_s", "mode", "solved", "reason", "ra_deg", "dec_deg", "roll_deg", "qw", "qx",
               "qy", "qz", "wx_deg_s", "wy_deg_s", "wz_deg_s", "sigma_cross_arcsec", "sigma_roll_arcsec", "n_stars",
               "n_new", "n_dropped", "chi2_dof", "time_ms", "err_cross_arcsec", "err_roll_arcsec", "err_rate_deg_s",
               "nees")


def register(subparsers) -> None:
    """Add the ``sequence`` command and its subcommands to `subparsers`."""
    p = subparsers.add_parser(
        "sequence",
        help="render a frame sequence along a trajectory; track one (lost in space, then tracking)",
        description="Sequences of frames: `render` writes catalogue frames along a constant-rate trajectory with "
        "the truth; `track` runs the star tracker over a sequence and reports attitude, rate and their "
        "uncertainties per frame.",
    )
    sub = add_subcommands(p, "sequence_command")
    r = sub.add_parser("render", help="render a BSC5 sequence along a constant-rate trajectory",
                       description="Frames DIR/frame_NNNN.png with DIR/frame_NNNN.truth.csv, DIR/trajectory.csv "
                       "(true attitude at mid-exposure and body rate) and the sidecar DIR/sequence.json.")
    r.add_argument("--ra-deg", type=float, required=True, help="boresight right ascension at t = 0, deg")
    r.add_argument("--dec-deg", type=float, required=True, help="boresight declination at t = 0, deg")
    r.add_argument("--roll-deg", type=float, default=0.0, help="roll at t = 0, deg (tetra3 convention, default 0)")
    r.add_argument("--rate-deg-s", type=float, nargs=3, default=[0.0, 0.0, 0.0], metavar=("WX", "WY", "WZ"),
                   help="body rate on the camera axes (x right, y down, z boresight), deg/s (default 0 0 0)")
    r.add_argument("--frames", type=count, default=100, metavar="N", help="number of frames (default 100)")
    r.add_argument("--fps", type=float, default=10.0, metavar="F", help="frame rate, frames/s (default 10)")
    r.add_argument("--exposure-s", type=float, default=0.05, metavar="T", help="exposure, s (default 0.05)")
    add_fov(r, default=11.4, help="horizontal field of view, deg (default 11.4)")
    r.add_argument("--shape", type=count, nargs=2, default=[768, 1024], metavar=("H", "W"),
                   help="frame rows and columns (default 768 1024)")
    r.add_argument("--sigma-psf", type=float, default=0.7, help="Gaussian PSF radius, px (default 0.7)")
    add_read_noise(r, default=10.0, metavar="R", help="read noise, e- RMS (default 10)")
    r.add_argument("--aperture-mm", type=float, default=20.0, help="entrance pupil diameter, mm (default 20)")
    r.add_argument("--bit-depth", type=count, default=12, help="ADC bits (default 12)")
    r.add_argument("--blank", type=count, nargs="*", default=[], metavar="K",
                   help="frames rendered without stars (a blinded sensor)")
    r.add_argument("--no-smear", action="store_true",
                   help="static spots at the mid-exposure attitude (default: each star integrated along its path)")
    r.add_argument("--format", choices=[s.lstrip(".") for s in FRAME_SUFFIXES], default="png",
                   help="frame file type (default png)")
    add_seed(r, default=0, metavar="K")
    add_out(r, required=True, metavar="DIR", help="output folder (created)")
    add_json_file(r, help="write a JSON summary ('-' = stdout)")
    r.set_defaults(func=_cmd_render)

    t = sub.add_parser("track", help="run the star tracker over a sequence",
                       description="Lost in space on the first frames, then tracking on predicted positions; "
                       "per frame the attitude, its uncertainty, the rate and the mode. With DIR/trajectory.csv "
                       "also the errors and a summary (RMS errors, fraction tracked, NEES).")
    t.add_argument("frames", nargs="+", metavar="DIR|FRAME",
                   help="a sequence folder (frames in time order, times from its sequence.json or --fps) or "
                        "frame files in time order (with --fps)")
    add_fov(t, required=True, help="horizontal field of view, deg")
    t.add_argument("--fps", type=float, default=None, help="frame rate, frames/s (times k / fps; overrides the "
                   "sidecar)")
    add_estimator(t, default="cog_lut")
    add_roi(t, default=3)
    t.add_argument("--sigma-psf", type=float, default=None,
                   help="PSF radius, px (default the sidecar's, else 0.7)")
    t.add_argument("--saturation", type=float, default=None,
                   help="saturation level, ADU (default the sidecar's, else the frame dtype's maximum)")
    t.add_argument("--min-stars", type=count, default=5, help="fewest stars of a solution (default 5)")
    t.add_argument("--exposure-s", type=float, default=None,
                   help="exposure, s: streaks predicted from the rate are fitted with the smeared model "
                        "(default the sidecar's; none: static spots)")
    t.add_argument("--static", action="store_true", help="measure every star as a static spot (no smeared model)")
    add_json_file(t, help="write the frames and the summary as JSON ('-' = stdout)")
    add_table_outputs(t, what="the per-frame table", formats=TABLE_FORMATS)
    add_no_progress(t)
    t.set_defaults(func=_cmd_track)


def _cmd_render(args) -> int:
    check_out_dir(args.out)
    check_outputs([("--json", args.json, "json", True)])
    traj = Trajectory.constant_rate((args.ra_deg, args.dec_deg, args.roll_deg), args.rate_deg_s)
    side = render_sequence(args.out, traj, n_frames=args.frames, fps=args.fps, exposure_s=args.exposure_s,
                           fov_deg=args.fov_deg, shape=tuple(args.shape), seed=args.seed, sigma_psf=args.sigma_psf,
                           read_noise_e=args.read_noise, aperture_mm=args.aperture_mm, bit_depth=args.bit_depth,
                           suffix="." + args.format, blank_frames=args.blank, smear=not args.no_smear)
    out = {"out": str(args.out), "frames": len(side["frames"]), "t_s": [side["t_s"][0], side["t_s"][-1]],
           "trajectory": str(Path(args.out) / "trajectory.csv"), "sidecar": str(Path(args.out) / "sequence.json"),
           "smear": side["smear"]}
    if args.json:
        write_json(args.json, to_jsonable(out))
    else:
        print(f"wrote {out['frames']} frames to {out['out']} (t = {out['t_s'][0]:g} .. {out['t_s'][1]:g} s), "
              f"{out['trajectory']}, {out['sidecar']}")
    return 0


def _cmd_track(args) -> int:
    if not any(Path(f).exists() for f in args.frames):
        raise ParameterError(f"no such sequence folder or frame file: {' '.join(map(repr, args.frames))}")
    src = args.frames[0] if len(args.frames) == 1 and Path(args.frames[0]).is_dir() else args.frames
    if isinstance(src, list) and any(Path(f).is_dir() for f in src):
        raise ParameterError("give one sequence folder, or frame files: not several folders or a mix")
    seq = read_sequence(src, fps=args.fps)
    inputs = [str(p) for p in seq.paths]
    check_outputs([("--json", args.json, "json", True)]
                  + table_outputs(args, formats=TABLE_FORMATS, csv_kind="text"), inputs=inputs)
    sigma = args.sigma_psf
    if sigma is None:
        sigma = (seq.sidecar.get("psf") or {}).get("sigma_psf", 0.7)
    sat = args.saturation if args.saturation is not None else seq.sidecar.get("saturation_adu")
    exposure_s = args.exposure_s
    if exposure_s is None:
        exposure_s = (seq.sidecar.get("exposure") or {}).get("length_s")
    tracker = Tracker(fov_deg=args.fov_deg, estimator=args.estimator, roi=args.roi, sigma_psf=float(sigma),
                      saturation=sat, min_stars=args.min_stars, exposure_s=exposure_s,
                      smear_aware=not args.static)
    records, summary = track_sequence(tracker, seq, progress=show_progress(args))
    write_table_outputs(args, frame_table(records), formats=TABLE_FORMATS, inputs=inputs, csv_kind="text")
    if args.json:
        write_json(args.json, to_jsonable({"frames": records, "summary": summary}, nonfinite="null"))
    if not args.json and not any(getattr(args, o[1], None) for o in TABLE_OPTIONS.values()):
        for r in records:
            state = "solved" if r["solved"] else r["reason"]
            print(f"{r['frame']:5d} {r['t_s']:9.3f} s  {r['mode']:13s} {r['n_stars']:3d} stars  "
                  f"{r['time_ms']:7.2f} ms  {state}")
        print(", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in summary.items()))
    return 0


def frame_table(records) -> Table:
    """The per-frame records of :func:`startrack.sequence.track_sequence` as a :class:`~startrack.table.Table`.

    One row per frame, the columns of :data:`CSV_COLUMNS` (the quaternion and
    the rate split into components; a missing or non-finite value is NaN in
    float columns, "" in text columns).
    """
    rows = []
    for r in records:
        row = dict(r)
        row["qw"], row["qx"], row["qy"], row["qz"] = r["q"]
        row["wx_deg_s"], row["wy_deg_s"], row["wz_deg_s"] = r["rate_deg_s"]
        rows.append(row)
    cols = {}
    for c in CSV_COLUMNS:
        vals = [row.get(c) for row in rows]
        if c in ("file", "mode", "reason"):
            cols[c] = np.array(["" if v is None else str(v) for v in vals], dtype=str)
        elif c in ("frame", "n_stars", "n_new", "n_dropped"):
            cols[c] = np.array([-1 if v is None else int(v) for v in vals], dtype=np.int64)
        elif c == "solved":
            cols[c] = np.array([bool(v) for v in vals], dtype=bool)
        else:
            cols[c] = np.array([np.nan if v is None else float(v) for v in vals], dtype=float)
    return Table(cols)
