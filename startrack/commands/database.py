"""``startrack database build|info|clear``: the cached star-pattern database of lost-in-space identification.

Examples::

    startrack database build                      # BSC to V 6.5, fields of view 5-30 deg
    startrack database build --fov-range 8 16 --mag-limit 6.0
    startrack database info --json
    startrack database clear

The database is built on first use anyway (a few seconds) and cached in
``$STARTRACK_CACHE_DIR/patterns`` or the user cache folder
(:func:`startrack.attitude.patterns.pattern_cache_dir`); ``build`` does it
ahead of time and times it, ``info`` lists and checks the cached files (a
damaged one is reported, not used), ``clear`` deletes them. No science here:
:mod:`startrack.attitude.patterns` does the work.
"""

from __future__ import annotations

import json
import time

from startrack.attitude import reference_stars
from startrack.attitude.patterns import (
    DEFAULT_FOV_RANGE,
    PatternDatabase,
    cached_pattern_files,
    clear_pattern_cache,
    pattern_cache_dir,
    pattern_database,
)
from startrack.commands.options import add_json_flag, add_subcommands
from startrack.errors import CatalogError

__all__ = ["register"]


def register(subparsers) -> None:
    """Add the ``database`` command and its subcommands to `subparsers`."""
    p = subparsers.add_parser(
        "database",
        help="build, inspect or clear the cached star-pattern database of lost-in-space identification",
        description="The 4-star pattern database (edge ratios, hash table) that lost-in-space identification "
        "looks detected patterns up in. It is built on first use and cached on disk; these subcommands manage it.",
    )
    sub = add_subcommands(p, "database_command")
    b = sub.add_parser("build", help="build the database now (timed) and cache it")
    b.add_argument("--mag-limit", type=float, default=6.5, metavar="V", help="faintest catalogue star (default 6.5)")
    b.add_argument("--fov-range", type=float, nargs=2, default=list(DEFAULT_FOV_RANGE), metavar=("LO", "HI"),
                   help=f"horizontal fields of view served, degrees (default {DEFAULT_FOV_RANGE[0]:g} "
                        f"{DEFAULT_FOV_RANGE[1]:g})")
    b.add_argument("--rebuild", action="store_true", help="build anew even when a valid one is cached")
    add_json_flag(b)
    b.set_defaults(func=_cmd_build)
    i = sub.add_parser("info", help="list and check the cached databases")
    add_json_flag(i)
    i.set_defaults(func=_cmd_info)
    c = sub.add_parser("clear", help="delete the cached databases")
    c.set_defaults(func=_cmd_clear)


def _cmd_build(args) -> int:
    stars = reference_stars(mag_limit=args.mag_limit)
    t0 = time.perf_counter()
    db = pattern_database(stars, fov_range=tuple(args.fov_range), rebuild=args.rebuild)
    dt = time.perf_counter() - t0
    out = {"path": None if db.path is None else str(db.path), "patterns": len(db), "stars": db.meta["n_stars"],
           "mag_limit": db.meta["mag_limit"], "fov_range_deg": list(db.fov_range),
           "build_time_s": db.meta["build_time_s"], "elapsed_s": round(dt, 4),
           "size_mb": None if db.path is None else round(db.path.stat().st_size / 1e6, 2)}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"{db!r}\n  file: {out['path']} ({out['size_mb']} MB)\n  built in {out['build_time_s']:.2f} s "
              f"(this call {dt:.2f} s)")
    return 0


def _cmd_info(args) -> int:
    rows = []
    for path in cached_pattern_files():
        row = {"path": str(path), "size_mb": round(path.stat().st_size / 1e6, 2)}
        try:
            db = PatternDatabase.load(path)
            row.update(ok=True, patterns=len(db), stars=db.meta["n_stars"], mag_limit=db.meta["mag_limit"],
                       fov_range_deg=list(db.fov_range), catalog_key=db.meta["catalog_key"],
                       build_time_s=db.meta["build_time_s"])
        except CatalogError as exc:
            row.update(ok=False, error=str(exc))
        rows.append(row)
    if args.json:
        print(json.dumps({"cache_dir": str(pattern_cache_dir()), "databases": rows}, indent=2))
        return 0
    print(f"cache folder: {pattern_cache_dir()}")
    if not rows:
        print("no cached pattern database (one is built on first use)")
    for r in rows:
        if r["ok"]:
            lo, hi = r["fov_range_deg"]
            print(f"  {r['path']}: {r['patterns']} patterns, {r['stars']} stars, V <= {r['mag_limit']}, "
                  f"FOV {lo:g}-{hi:g} deg, {r['size_mb']} MB")
        else:
            print(f"  {r['path']}: UNUSABLE ({r['error']}); it will be rebuilt when needed")
    return 0


def _cmd_clear(args) -> int:
    gone = clear_pattern_cache()
    print(f"deleted {len(gone)} pattern database file(s) from {pattern_cache_dir()}")
    return 0
