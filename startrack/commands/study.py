"""``startrack study``: run Monte Carlo studies and reproduce the paper's tables and figures.

Examples::

    startrack study run --grid --scenario acquisition --sigma 0.4:1.2:0.1 --n-photons 1000,10000 \\
        --roi 3,5,7 --estimator cog --estimator t3=cog_threshold:n_sigma=3 --trials 20000 --out runs/my_study
    startrack study run --grid --scenario tracking --n-photons 10000 --roi 25 --smear-px 0,10,20 \
        --estimator cog --estimator 'mle_smear=mle:smear_px=["=smear_dx","=smear_dy"]' --out runs/smear
    startrack study run study.toml --out runs/my_study
    startrack study reproduce table2 --quick --out runs/t2

No science here: :func:`startrack.study.run_study` and :func:`startrack.paper.reproduce` do the work.
"""

from __future__ import annotations

import json

from startrack.commands.options import (
    add_estimator,
    add_json_flag,
    add_no_progress,
    add_out,
    add_seed,
    add_subcommands,
    count,
    show_progress,
)
from startrack.commands.paths import check_out_dir
from startrack.errors import StudyError
from startrack.paper import TARGETS, reproduce
from startrack.study import StudyConfig, load_config_toml, run_study

__all__ = ["register"]


def _floats(text):
    """'0.2:1.5:0.01' (inclusive range) or '1000,10000' -> list or range dict."""
    text = text.strip()
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise StudyError(f"a range must be start:stop:step, got {text!r}")
        try:
            a, b, c = (float(p) for p in parts)
        except ValueError:
            raise StudyError(f"a range must be numbers start:stop:step, got {text!r}") from None
        return {"start": a, "stop": b, "step": c}
    try:
        return [float(p) for p in text.split(",") if p.strip()]
    except ValueError:
        raise StudyError(f"expected comma-separated numbers, got {text!r}") from None


def _split_settings(rest):
    """Split 'a=1,b=[2,3]' at the commas outside brackets."""
    items, depth, cur = [], 0, ""
    for ch in rest:
        depth += {"[": 1, "]": -1}.get(ch, 0)
        if ch == "," and depth == 0:
            items.append(cur)
            cur = ""
        else:
            cur += ch
    return [x for x in items + [cur] if x]


def _estimator(text):
    """'name' or 'name:key=value,key=value' or 'label=name:key=value' (a value may be a JSON list)."""
    label = ""
    if "=" in text.split(":")[0]:
        label, text = text.split("=", 1)
    name, _, rest = text.partition(":")
    settings = {}
    for item in _split_settings(rest):
        k, eq, v = item.partition("=")
        if not eq:
            raise StudyError(f"estimator setting must be key=value, got {item!r} in {text!r}")
        try:
            settings[k.strip()] = json.loads(v)
        except ValueError:
            settings[k.strip()] = v
    return {"name": name.strip(), "settings": settings, "label": label.strip()}


def register(subparsers) -> None:
    """Add the ``study`` command and its subcommands to `subparsers`."""
    p = subparsers.add_parser("study", help="Monte Carlo studies and the paper's reproduction")
    sub = add_subcommands(p, "study_command")

    r = sub.add_parser("run", help="run (or resume) a study from a TOML file or a --grid")
    r.add_argument("config", nargs="?", help="study configuration (TOML)")
    r.add_argument("--grid", action="store_true", help="take the configuration from the options below")
    r.add_argument("--scenario", default=None, choices=["tracking", "acquisition"],
                   help="with --grid (default acquisition)")
    r.add_argument("--sigma", default=None, help="sigma_psf values, px: '0.4,0.6' or start:stop:step (default 0.6)")
    r.add_argument("--n-photons", default=None, help="photon numbers Np, e- (default 1000)")
    r.add_argument("--roi", default=None, help="odd ROI sizes, e.g. 3,5,7 (default 3)")
    r.add_argument("--read-noise", default=None, help="pixel noise s_eta, e- (default 10)")
    r.add_argument("--smear-px", default=None,
                   help="streak lengths L, px (>= 0), swept like the others: '0,10,20' or start:stop:step "
                        "(default 0: static spots)")
    r.add_argument("--smear-angle-deg", type=float, default=None,
                   help="streak direction from +x towards +y, deg (default 0: x is along the streak)")
    add_estimator(r, repeatable=True,
                  help="estimator, repeatable: NAME, NAME:key=value,... or LABEL=NAME:key=value (default cog)")
    r.add_argument("--trials", type=count, default=None, help="trials per cell (default 10000)")
    r.add_argument("--block", type=count, default=None, help="trials per task (default 10000)")
    add_seed(r, default=None, help="random seed (default 0)")
    _common(r)
    r.set_defaults(func=_run)

    q = sub.add_parser("reproduce", help="reproduce a table or figure of the paper")
    q.add_argument("target", choices=TARGETS)
    q.add_argument("--quick", action="store_true", help="small version (under a minute)")
    q.add_argument("--trials", type=count, default=None, help="override the trial count per cell")
    _common(q)
    q.set_defaults(func=_reproduce)


def _common(p):
    add_out(p, required=True, help="output folder (resumable)")
    p.add_argument("--scheduler", default="local", choices=["local", "dask"])
    p.add_argument("--address", default=None, help="address of an existing Dask scheduler")
    p.add_argument("--workers", type=count, default=None, help="LocalCluster workers (default 2)")
    add_no_progress(p)
    add_json_flag(p, help="print a JSON summary")


def _check_common(args, inputs=()) -> None:
    """Refuse scheduler options that would be ignored, and an output folder that is a file."""
    if args.scheduler != "dask":
        given = [f"`{o}`" for o, v in (("--address", args.address), ("--workers", args.workers)) if v is not None]
        if given:
            raise StudyError(f"{' and '.join(given)} {'needs' if len(given) == 1 else 'need'} `--scheduler dask` "
                             "(the local scheduler runs the tasks in this process)")
    elif args.address is not None and args.workers is not None:
        raise StudyError("`--workers` starts a local Dask cluster; with `--address` the cluster has its own workers: "
                         "give one of them")
    check_out_dir(args.out, "--out", inputs=inputs)


def _load_config(path):
    try:
        return load_config_toml(path)
    except UnicodeDecodeError as exc:
        raise StudyError(f"study configuration {str(path)!r} is not UTF-8 text (byte {exc.start}); "
                         "give a TOML file") from None


#: the options of ``study run --grid`` (argparse dest -> default); refused with a CONFIG.toml
GRID_OPTIONS = {"scenario": "acquisition", "sigma": "0.6", "n_photons": "1000", "roi": "3", "read_noise": "10",
                "smear_px": "0", "smear_angle_deg": 0.0, "estimator": None, "trials": 10000, "block": 10000,
                "seed": 0}


def _run(args) -> int:
    if args.config and args.grid:
        raise StudyError("give either CONFIG.toml or --grid, not both")
    given = [f"`--{k.replace('_', '-')}`" for k in GRID_OPTIONS if getattr(args, k) is not None]
    if args.config and given:
        raise StudyError(f"{', '.join(given)}: only with --grid; CONFIG.toml {args.config!r} sets the whole study "
                         "(edit it, or use --grid)")
    for k, v in GRID_OPTIONS.items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    _check_common(args, inputs=[args.config] if args.config else [])
    if args.config:
        cfg = _load_config(args.config)
    elif args.grid:
        cfg = StudyConfig(
            scenario=args.scenario,
            sigma_psf=_floats(args.sigma),
            n_photons=_floats(args.n_photons),
            roi=_floats(args.roi),
            read_noise_e=_floats(args.read_noise),
            smear_px=_floats(args.smear_px),
            smear_angle_deg=args.smear_angle_deg,
            estimators=[_estimator(e) for e in (args.estimator or ["cog"])],
            n_trials=args.trials,
            block_size=args.block,
            seed=args.seed,
        )
    else:
        raise StudyError("give a CONFIG.toml or --grid")
    res = run_study(cfg, args.out, scheduler=args.scheduler, address=args.address, n_workers=args.workers,
                    progress=show_progress(args))
    summary = {"out": args.out, "complete": res.complete, "rows": len(res.table), "tasks_run": res.n_tasks_run,
               "wall_s": round(res.wall_s, 2), "smear_px": list(res.config.smear_px),
               "results": f"{args.out}/results.csv", "minima": f"{args.out}/minima.csv"}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"study done in {res.wall_s:.1f} s: {len(res.table)} rows -> "
              f"{args.out}/results.csv, {args.out}/minima.csv")
    return 0


def _reproduce(args) -> int:
    _check_common(args)
    out = reproduce(args.target, args.out, quick=args.quick, n_trials=args.trials, scheduler=args.scheduler,
                    address=args.address, n_workers=args.workers, progress=show_progress(args))
    if args.json:
        print(json.dumps({k: v for k, v in out.items() if k != "checks"} | {"checks": out.get("checks", {})}))
    else:
        print(f"{args.target}: report {out['report']} ({out['wall_s']:.1f} s)")
        for name, ok in out.get("checks", {}).items():
            print(f"  {'PASS' if ok['pass'] else 'FAIL'} {name}: {ok['detail']}")
    return 0
