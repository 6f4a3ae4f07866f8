"""``startrack demo``: render a star field, process it with several estimators, compare with the CRLB.

Example::

    startrack demo                    # 1024 x 1024, 100 stars, sigma_psf 0.6, read noise 10 e-
    startrack demo --out demo_out --stars 300 --sigma-psf 0.85

Prints per estimator the RMS x error (px), the radial error (arcsec), the
Cramer-Rao bound, completeness and time per frame; writes an overlay and an
error-against-flux plot into ``--out``. No science here:
:func:`startrack.demo.run_demo` does the work.
"""

from __future__ import annotations

import json
import math

from startrack.commands.options import (
    SigmaPsfOption,
    add_fov,
    add_json_flag,
    add_out,
    add_read_noise,
    add_seed,
    count,
)
from startrack.commands.paths import check_out_dir
from startrack.demo import run_demo
from startrack.detector import default_offset_adu
from startrack.errors import ParameterError
from startrack.table import to_jsonable

__all__ = ["register"]

#: a Gaussian PSF radius, px
SIGMA_PSF = SigmaPsfOption()


def register(subparsers) -> None:
    """Add the ``demo`` command to `subparsers`."""
    p = subparsers.add_parser(
        "demo",
        help="render a field, process it with several estimators, compare errors with the CRLB",
        description="Render a random star field (fixed seed), run the full pipeline with several centroid "
        "estimators, and print each one's RMS error (px and arcsec) next to the Cramer-Rao bound, completeness "
        "and time per frame. Writes overlay.png, error_vs_flux.png, star tables and summary.json into --out.",
    )
    add_out(p, default="startrack_demo", help="output folder (default ./startrack_demo)")
    p.add_argument("--size", type=count, nargs="+", default=[1024], metavar="N",
                   help="frame size: N (square) or W H (default 1024)")
    p.add_argument("--stars", type=count, default=100, metavar="N", help="number of stars (default 100)")
    SIGMA_PSF.add(p, default=0.6, help="PSF radius, px (default 0.6)")
    add_read_noise(p, default=10.0, help="read noise, e- (default 10)")
    p.add_argument("--offset", type=float, default=None, metavar="ADU",
                   help="bias offset, ADU (default: the library's, startrack.detector.default_offset_adu; "
                        f"{default_offset_adu():g} ADU at 10 e- read noise)")
    p.add_argument("--flux", type=float, nargs=2, default=[1e3, 1e5], metavar=("LO", "HI"),
                   help="star flux range, e- (log-uniform; default 1e3 1e5)")
    add_fov(p, default=10.0, help="horizontal field of view (default 10)")
    add_seed(p, default=1)
    p.add_argument("--repeats", type=count, default=3, help="timed runs per estimator; the median is shown (default 3)")
    p.add_argument("--no-files", action="store_true", help="do not write figures and tables")
    add_json_flag(p)
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args) -> int:
    sigma_psf = SIGMA_PSF.parse(args.sigma_psf)
    if len(args.size) == 1:
        shape = (args.size[0], args.size[0])
    elif len(args.size) == 2:
        shape = (args.size[1], args.size[0])
    else:
        raise ParameterError(f"`--size` takes N or W H, got {args.size!r}")
    if not args.no_files:
        check_out_dir(args.out, "--out")
    noise = args.read_noise if math.isfinite(args.read_noise) and args.read_noise >= 0 else 0.0  # run_demo refuses it
    offset = default_offset_adu(noise, 1.0, 16) if args.offset is None else args.offset
    res = run_demo(
        shape=shape,
        n_stars=args.stars,
        sigma_psf=sigma_psf,
        read_noise_e=args.read_noise,
        seed=args.seed,
        flux_range_e=tuple(args.flux),
        fov_deg=args.fov_deg,
        offset_adu=offset,
        repeats=args.repeats,
        out_dir=None if args.no_files else args.out,
    )
    rows = res["rows"]
    if args.json:
        doc = {"settings": res["settings"], "results": rows, "files": res["files"]}
        print(json.dumps(to_jsonable(doc, nonfinite="null"), indent=1))
        return 0
    cam = res["camera"]
    print(
        f"startrack demo: {shape[1]}x{shape[0]} px, {args.stars} stars, {args.flux[0]:.0e}-{args.flux[1]:.0e} e-, "
        f"sigma_psf {sigma_psf} px, read noise {args.read_noise} e-, seed {args.seed}; "
        f"FOV {args.fov_deg} deg ({cam.plate_scale_arcsec():.2f} arcsec/px)"
    )
    head = f"{'estimator':<18s}{'ROI':>5s}{'RMS x px':>10s}{'CRLB px':>10s}{'ratio':>7s}{'arcsec':>9s}" \
           f"{'CRLB as':>9s}{'complete':>10s}{'ms/frame':>10s}"
    print(head)
    print("-" * len(head))
    for r in rows:
        ratio = r["rms_x"] / r["crlb_x"] if r.get("crlb_x") else float("nan")
        print(
            f"{r['estimator']:<18s}{str(r['roi']) + 'x' + str(r['roi']):>5s}{r['rms_x']:>10.4f}{r['crlb_x']:>10.4f}"
            f"{ratio:>7.2f}{r.get('rms_arcsec', float('nan')):>9.3f}{r.get('crlb_arcsec', float('nan')):>9.3f}"
            f"{r['completeness']:>10.3f}{r['time_ms']:>10.1f}"
        )
    print("RMS x: one axis over matched, unflagged stars; arcsec: radial; CRLB: Winick bound at each star's flux, "
          "RMS over the same stars (theory.crlb); ms/frame: median of process_frame runs.")
    for name, path in res["files"].items():
        if name in ("overlay", "error_vs_flux", "summary"):
            print(f"wrote {path}")
    return 0
