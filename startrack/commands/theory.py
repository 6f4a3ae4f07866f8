"""``startrack theory``: the paper's analytic errors and the Cramer-Rao bound.

Subcommands (each prints a table, or JSON with ``--json``)::

    startrack theory crlb --photons 1000 10000 --sigma-psf 0.5 0.7 --read-noise 10
    startrack theory optimum --photons 1000 --read-noise 10
    startrack theory errors --photons 10000 --sigma-psf 0.6 --roi 3 --read-noise 10

No science here: everything comes from :mod:`startrack.theory`.
"""

from __future__ import annotations

import json

from startrack import theory
from startrack.commands.options import SigmaPsfOption, add_json_flag, add_read_noise, add_roi, add_subcommands

__all__ = ["register"]

#: PSF radii, px: several for ``crlb`` (a table over them), one for ``errors``
SIGMA_PSF_MANY = SigmaPsfOption(many=True)
SIGMA_PSF = SigmaPsfOption()


def _add_common(p, *, exact=True):
    add_read_noise(p, default=10.0, help="pixel noise sigma_eta in e- (default 10)")
    if exact:
        p.add_argument(
            "--exact",
            action="store_true",
            help="exact Poisson-Gaussian likelihood instead of Winick's Gaussian approximation",
        )
    add_json_flag(p, help="print JSON instead of a table")


def register(subparsers) -> None:
    """Add the ``theory`` command and its subcommands to `subparsers`."""
    p = subparsers.add_parser(
        "theory",
        help="analytic centroid errors (paper Eqs. 17-44) and the Cramer-Rao bound",
        description="The paper's analytic centroid errors and the Cramer-Rao lower bound. "
        "Units: photons in e-, read noise in e-, sigma and errors in pixels.",
    )
    sub = add_subcommands(p, "theory_command")

    c = sub.add_parser("crlb", help="Cramer-Rao bound on x (px) for given photons and PSF radius")
    c.add_argument("--photons", type=float, nargs="+", required=True, metavar="N", help="total photoelectrons")
    SIGMA_PSF_MANY.add(c, required=True, help="PSF radius in px")
    c.add_argument(
        "--at-centre",
        action="store_true",
        help="evaluate at x0 = y0 = 0 instead of averaging over the pixel phase (paper convention)",
    )
    _add_common(c)
    c.set_defaults(func=_cmd_crlb)

    o = sub.add_parser("optimum", help="PSF radius minimising crlb/sigma_psf, and the normalised bound there")
    o.add_argument("--photons", type=float, nargs="+", required=True, metavar="N", help="total photoelectrons")
    o.add_argument("--min-sigma", type=float, default=0.2, help="search from this sigma_psf (px, default 0.2)")
    o.add_argument("--max-sigma", type=float, default=2.5, help="search up to this sigma_psf (px, default 2.5)")
    _add_common(o)
    o.set_defaults(func=_cmd_optimum)

    e = sub.add_parser("errors", help="every analytic error term for one configuration")
    e.add_argument("--photons", type=float, required=True, metavar="N", help="total photoelectrons")
    SIGMA_PSF.add(e, required=True, help="PSF radius in px")
    add_roi(e, default=3, help="ROI size (odd, default 3)")
    _add_common(e)
    e.set_defaults(func=_cmd_errors)


def _likelihood(args) -> str:
    return "exact" if getattr(args, "exact", False) else "gaussian_approx"


def _print_table(header, rows) -> None:
    cells = [[str(h) for h in header]] + [[_fmt(v) for v in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    left = [bool(rows) and isinstance(rows[0][i], str) for i in range(len(header))]
    for k, r in enumerate(cells):
        print("  ".join(c.ljust(w) if lf else c.rjust(w) for c, w, lf in zip(r, widths, left)).rstrip())
        if k == 0:
            print("  ".join("-" * w for w in widths))


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, int):
        return str(v)
    return f"{v:.6g}"


def _cmd_crlb(args) -> int:
    rows = []
    for n in args.photons:
        for s in SIGMA_PSF_MANY.parse(args.sigma_psf):
            b = theory.crlb(n, s, args.read_noise, average=not args.at_centre, likelihood=_likelihood(args))
            rows.append({"photons": n, "sigma_psf": s, "read_noise_e": args.read_noise, "crlb_px": b,
                         "crlb_normalised": b / s})
    meta = {"average": not args.at_centre, "likelihood": _likelihood(args)}
    if args.json:
        print(json.dumps({**meta, "rows": rows}))
    else:
        where = "averaged over the pixel phase" if meta["average"] else "at x0 = y0 = 0"
        print(f"Cramer-Rao bound on x ({where}, {meta['likelihood']} likelihood)")
        _print_table(["photons", "sigma_psf", "read_noise_e", "crlb_px", "crlb/sigma"],
                     [list(r.values()) for r in rows])
    return 0


def _cmd_optimum(args) -> int:
    rows = []
    for n in args.photons:
        opt = theory.optimum_sigma(n, args.read_noise, likelihood=_likelihood(args),
                                   bounds=(args.min_sigma, args.max_sigma))
        rows.append({"photons": n, "read_noise_e": args.read_noise, **opt.as_dict()})
    if args.json:
        print(json.dumps({"likelihood": _likelihood(args), "rows": rows}))
    else:
        print(f"PSF radius minimising crlb/sigma_psf ({_likelihood(args)} likelihood)")
        _print_table(
            ["photons", "read_noise_e", "sigma_psf", "crlb_px", "crlb/sigma"],
            [[r["photons"], r["read_noise_e"], r["sigma_psf"], r["crlb_px"], r["crlb_normalised"]] for r in rows],
        )
    return 0


_ERROR_LABELS = [
    ("snr", "SNR in the ROI (Eq. 29)"),
    ("light_fraction", "light inside the ROI"),
    ("f_cut", "F_cut with [1 + 1/(12 s^2)] (Eq. 23)"),
    ("f_cut_zeroth_order", "F_cut without the factor"),
    ("sigma_sys", "systematic error sigma_sys, px (Eq. 25)"),
    ("sigma_pix", "pixel-noise error sigma_pix, px (Eq. 34)"),
    ("sigma_phot", "shot-noise error sigma_phot, px (Eq. 35)"),
    ("sigma_phot_integral", "shot-noise error, integral form, px (Eq. 36)"),
    ("f_broad", "broadening factor F_broad (Eq. 41)"),
    ("sigma_res", "residual error of linear correction, px (Eq. 44)"),
    ("error_none", "CoG error, no correction, px (Eq. 38)"),
    ("error_full", "CoG error, full (LUT) correction, px (Eq. 40)"),
    ("error_linear", "CoG error, linear correction, px (Eq. 43)"),
    ("crlb", "Cramer-Rao bound, px"),
    ("crlb_normalised", "Cramer-Rao bound / sigma_psf"),
    ("detection_threshold_e", "detection threshold I_det, e- (Sec. 3.1)"),
]


def _cmd_errors(args) -> int:
    sigma_psf = SIGMA_PSF.parse(args.sigma_psf)
    b = theory.error_budget(args.photons, sigma_psf, args.roi, args.read_noise, likelihood=_likelihood(args))
    inputs = {"photons": args.photons, "sigma_psf": sigma_psf, "roi": args.roi, "read_noise_e": args.read_noise}
    if args.json:
        terms = {k: float(v) for k, v in b.items()}
        print(json.dumps({"inputs": inputs, "likelihood": _likelihood(args), "terms": terms}))
    else:
        print(
            f"Np = {args.photons:g} e-, sigma_psf = {sigma_psf:g} px, ROI {args.roi}x{args.roi}, "
            f"read noise = {args.read_noise:g} e-"
        )
        _print_table(["term", "value"], [[label, float(b[key])] for key, label in _ERROR_LABELS])
    return 0

