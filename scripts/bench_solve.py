"""Lost-in-space solving from centroids: startrack against cedar-solve (tetra3) on identical centroid lists.

The script makes its own test fields: random attitudes (boresight uniform on
the sphere, roll uniform), the Yale Bright Star Catalogue (the copy packaged
in ``startrack/data/bsc5``, J2000, no proper motion) projected through its
own pinhole camera (11.4 deg x 8.6 deg, 1024 x 768, no distortion), stars to
V 6.0 (and a V 5.0 variant), the brightest 30 kept, 0.1 px Gaussian noise per
axis. Conditions, each on the same attitudes:

========  ==================================================================
clean     as above; the solver gets the true horizontal field of view
false     15 % of the stars dropped, 3 false stars (uniform on the frame) at
          random places in the brightness order
fov3      the field-of-view estimate 3 % off (sign random per case)
fov10     the estimate 10 % off
unknown   no field-of-view estimate (skipped for a solver that needs one)
random    30 uniform random points, no star at all (true FOV given)
random_unknown
          the same random points, no field-of-view estimate
========  ==================================================================

For each solver and condition it reports the solve rate, the false-solve
rate (a solution whose boresight is more than 60 arcsec from the truth, or
any solution of random points), the boresight and roll errors of the correct
solutions and the median / 95th percentile wall time per solve (warm: one
solve first to load catalogues and tables). BLAS is held to one thread.

startrack is called through :func:`startrack.attitude.identify` (library
defaults, the argument ``fov_deg`` the estimate; ``timeout_ms`` where the
installed version has it). cedar-solve pins numpy < 2, so it runs in its own
virtual environment: the centroid lists are written to a file
(:func:`startrack.io.to_tetra3_centroids` converts the coordinates) and this
same script is started with that environment's Python in ``--cedar-worker``
mode, which imports only numpy and tetra3. Make the environment with::

    python3 -m venv /tmp/cedar && /tmp/cedar/bin/pip install cedar-solve

(its default pattern database, 10-30 deg, Hipparcos to magnitude 8, ships in
the wheel). Run::

    python scripts/bench_solve.py --n 2000 --cedar-python /tmp/cedar/bin/python --json bench_solve.json

``--passes K`` runs each condition K times, the solvers in turn, and times
every case by its fastest pass (both solvers alike). ``--merge`` combines
runs made separately (``--no-startrack`` runs cedar-solve alone). ``--real
DIR`` instead times the real tetra3 frames in DIR: warm
``read_real_frame``, detection and ``solve_frame``, fresh ``python -m
startrack solve FRAME --fov-deg 11.4`` processes, and cedar-solve's
``solve_from_image`` on the same frames (in its environment).

Results and the table: ``docs/solve_benchmark.md``.
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

SHAPE = (768, 1024)
FOV_DEG = 11.4
N_BRIGHTEST = 30
NOISE_PX = 0.1
CONDITIONS = ("clean", "false", "fov3", "fov10", "unknown", "random", "random_unknown")
RANDOM_CONDITIONS = ("random", "random_unknown")
FALSE_SOLVE_ARCSEC = 60.0
ARCSEC = np.pi / (180.0 * 3600.0)


# -- the test fields ------------------------------------------------------------------------------------------------
def catalogue_vectors(mag_limit):
    """ICRS unit vectors (n, 3) and V magnitudes (n,) of the BSC5 stars to `mag_limit`, J2000."""
    from startrack.sky import read_bsc5

    cat = read_bsc5()
    keep = np.asarray(cat["mag"], dtype=float) <= mag_limit
    ra, dec = np.asarray(cat["ra"], dtype=float)[keep], np.asarray(cat["dec"], dtype=float)[keep]
    v = np.column_stack([np.cos(dec) * np.cos(ra), np.cos(dec) * np.sin(ra), np.sin(dec)])
    return v, np.asarray(cat["mag"], dtype=float)[keep]


def random_attitude(rng):
    """A uniformly random attitude: rows are the camera x, y, z axes in ICRS (v_cam = R @ v_icrs)."""
    z = rng.normal(size=3)
    z /= np.linalg.norm(z)
    a = rng.normal(size=3)
    x = a - (a @ z) * z
    x /= np.linalg.norm(x)
    return np.array([x, np.cross(z, x), z])


def project(vectors, R, fov_deg=FOV_DEG, shape=SHAPE):
    """Pinhole projection: pixel (x, y) of the catalogue rows on the frame (centre of the first pixel at 0, 0)."""
    h, w = shape
    f = (w / 2.0) / np.tan(np.radians(fov_deg) / 2.0)
    c = vectors @ R.T
    front = np.flatnonzero(c[:, 2] > 0.5)
    c = c[front]
    x = (w - 1) / 2.0 + f * c[:, 0] / c[:, 2]
    y = (h - 1) / 2.0 + f * c[:, 1] / c[:, 2]
    on = (x >= -0.5) & (x <= w - 0.5) & (y >= -0.5) & (y <= h - 0.5)
    return front[on], np.column_stack([x[on], y[on]])


def make_cases(condition, n, mag_limit, seed):
    """The centroid lists of one condition: a list of dicts (xy brightest first, fov estimate, truth)."""
    vec, mag = catalogue_vectors(mag_limit)
    h, w = SHAPE
    cases = []
    for i in range(n):
        rng = np.random.default_rng([seed, i])  # the same attitude for case i in every condition
        R = random_attitude(rng)
        rows, xy = project(vec, R)
        order = np.argsort(mag[rows], kind="stable")
        rows, xy = rows[order], xy[order]
        n_field = len(rows)
        crng = np.random.default_rng([seed, i, CONDITIONS.index(condition) + 1, int(round(10 * mag_limit))])
        fov = FOV_DEG
        if condition == "false":
            keep = crng.random(len(rows)) >= 0.15
            xy = xy[keep]
            for _ in range(3):
                at = int(crng.integers(0, min(len(xy), N_BRIGHTEST - 1) + 1))
                xy = np.insert(xy, at, crng.uniform([-0.5, -0.5], [w - 0.5, h - 0.5]), axis=0)
        elif condition in ("fov3", "fov10"):
            off = 0.03 if condition == "fov3" else 0.10
            fov = FOV_DEG * (1.0 + off * (1 if crng.random() < 0.5 else -1))
        elif condition == "unknown":
            fov = None
        elif condition in RANDOM_CONDITIONS:
            # the same points for both random conditions
            prng = np.random.default_rng([seed, i, CONDITIONS.index("random") + 1, int(round(10 * mag_limit))])
            xy = prng.uniform([-0.5, -0.5], [w - 0.5, h - 0.5], (N_BRIGHTEST, 2))
            crng = prng
            R = None
            fov = None if condition == "random_unknown" else FOV_DEG
        xy = xy[:N_BRIGHTEST]
        xy = xy + crng.normal(0.0, NOISE_PX, xy.shape)
        cases.append({"xy": xy, "fov": fov, "R": R, "n_field": n_field if R is not None else 0})
    return cases


# -- startrack --------------------------------------------------------------------------------------------------------
def startrack_solver(timeout_ms):
    """A function (xy, fov or None) -> (solved, R or None, seconds) calling startrack.attitude.identify."""
    import inspect

    from startrack.attitude import identify
    from startrack.errors import StartrackError

    params = inspect.signature(identify).parameters
    extra = {}
    if timeout_ms is not None and "timeout_ms" in params:
        extra["timeout_ms"] = float(timeout_ms)

    def solve(xy, fov):
        t, c = time.perf_counter(), time.process_time()
        try:
            res = identify(xy, SHAPE, fov, **extra)
        except StartrackError:  # e.g. a version that needs a field-of-view estimate
            return None, None, time.perf_counter() - t, time.process_time() - c
        dt, dc = time.perf_counter() - t, time.process_time() - c
        return bool(res.solved), (np.asarray(res.rotation) if res.solved else None), dt, dc

    return solve, {"function": "startrack.attitude.identify", "extra_arguments": extra}


def run_startrack(cases, timeout_ms):
    solve, info = startrack_solver(timeout_ms)
    first = next((c for c in cases if c["fov"] is not None), cases[0])
    solve(first["xy"], first["fov"])  # warm up: catalogue, pair table or database
    out = []
    for c in cases:
        ok, R, dt, dc = solve(c["xy"], c["fov"])
        out.append({"solved": ok, "R": R, "time_s": dt, "cpu_s": dc})
    return out, info


# -- cedar-solve, in its own environment -------------------------------------------------------------------------------
def cedar_worker(case_file, result_file, timeout_ms):
    """Run tetra3 (cedar-solve) on the saved centroid lists; write RA, Dec, roll, time per case (JSON)."""
    import logging

    logging.disable(logging.INFO)  # tetra3's "Loading database" notice
    import tetra3

    data = np.load(case_file)
    cents, counts, fovs = data["centroids"], data["counts"], data["fov"]
    size = tuple(int(v) for v in data["size"])
    t3 = tetra3.Tetra3()
    out = []

    def one(k):
        cen = cents[k, :counts[k]]
        fov = None if not np.isfinite(fovs[k]) else float(fovs[k])
        t, c = time.perf_counter(), time.process_time()
        r = t3.solve_from_centroids(cen, size, fov_estimate=fov, solve_timeout=timeout_ms)
        dt, dc = time.perf_counter() - t, time.process_time() - c
        ok = r.get("RA") is not None
        return {"solved": ok, "status": int(r.get("status", -1)) if r.get("status") is not None else None,
                "ra": r["RA"] if ok else None, "dec": r["Dec"] if ok else None, "roll": r["Roll"] if ok else None,
                "fov": r["FOV"] if ok else None, "time_s": dt, "cpu_s": dc}

    if len(counts):
        one(int(np.argmax(np.isfinite(fovs))))  # warm up
    for k in range(len(counts)):
        out.append(one(k))
    Path(result_file).write_text(json.dumps(out))


def run_cedar(cases, python, timeout_ms):
    """Save the cases in tetra3's convention, run this script's worker with `python`, read the results back."""
    from startrack.io import to_tetra3_centroids
    from startrack.sky import attitude_matrix

    n_max = max(len(c["xy"]) for c in cases)
    cents = np.full((len(cases), n_max, 2), np.nan)
    for k, c in enumerate(cases):
        if len(c["xy"]):
            cents[k, :len(c["xy"])] = to_tetra3_centroids(c["xy"])
    with tempfile.TemporaryDirectory() as tmp:
        case_file, result_file = Path(tmp) / "cases.npz", Path(tmp) / "results.json"
        np.savez(case_file, centroids=cents, counts=np.array([len(c["xy"]) for c in cases]),
                 fov=np.array([np.nan if c["fov"] is None else c["fov"] for c in cases]), size=np.array(SHAPE))
        subprocess.run([python, str(Path(__file__).resolve()), "--cedar-worker", str(case_file), str(result_file),
                        "--cedar-timeout-ms", str(timeout_ms)], check=True, env=dict(os.environ))
        raw = json.loads(result_file.read_text())
    out = []
    for r in raw:
        R = attitude_matrix(r["ra"], r["dec"], r["roll"]) if r["solved"] else None
        out.append({"solved": r["solved"], "R": R, "time_s": r["time_s"], "cpu_s": r["cpu_s"]})
    return out


# -- real frames: whole-frame solves ----------------------------------------------------------------------------------
def _median_times(fn, repeats):
    """(result of the last call, median wall s, median CPU s) of `repeats` calls of `fn`."""
    walls, cpus = [], []
    out = None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return out, float(np.median(walls)), float(np.median(cpus))


def fresh_process(frame, repeats):
    """Wall and CPU (user + sys) seconds of fresh ``python -m startrack solve FRAME --fov-deg 11.4`` processes."""
    import resource

    cmd = [sys.executable, "-m", "startrack", "solve", str(frame), "--fov-deg", str(FOV_DEG)]

    def run():
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        subprocess.run(cmd, stdout=subprocess.DEVNULL, check=False, env=dict(os.environ))
        wall = time.perf_counter() - t
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)

    first = run()  # may build and cache the pattern database
    runs = [run() for _ in range(repeats)]
    return {"first_wall_s": first[0], "first_cpu_s": first[1], "wall_s": [w for w, _ in runs],
            "cpu_s": [c for _, c in runs], "wall_s_median": float(np.median([w for w, _ in runs])),
            "cpu_s_median": float(np.median([c for _, c in runs]))}


def bench_real(folder, repeats, fresh_repeats, cedar_python):
    """Warm read, detection and solve of the tetra3 frames in `folder`, fresh processes, and cedar's image solve."""
    from startrack.io import read_real_frame
    from startrack.io.real import inspect_bits
    from startrack.pipeline import process_frame, solve_frame

    frames = sorted(Path(folder).glob("tetra3_*.tiff"))
    if not frames:
        raise SystemExit(f"no tetra3_*.tiff frames in {folder}")
    out = {"frames": {}}
    for p in frames:
        rf = read_real_frame(p)
        solve_frame(rf.data, FOV_DEG, epoch=rf.epoch, saturation=rf.saturation)  # warm up
        _, read_w, read_c = _median_times(lambda p=p: read_real_frame(p), repeats)
        _, bits_w, bits_c = _median_times(lambda rf=rf: inspect_bits(rf.data), repeats)
        # detection and centroids with solve_frame's defaults
        _, det_w, det_c = _median_times(lambda rf=rf: process_frame(
            rf.data, estimator="cog", roi=5, threshold=5.0, background="local", saturation=rf.saturation), repeats)
        (res, stars), sol_w, sol_c = _median_times(
            lambda rf=rf: solve_frame(rf.data, FOV_DEG, epoch=rf.epoch, saturation=rf.saturation), repeats)
        out["frames"][p.name] = {
            "solved": bool(res.solved), "ra_deg": res.ra_deg, "dec_deg": res.dec_deg, "roll_deg": res.roll_deg,
            "fov_deg": res.fov_deg, "focal_length_px": res.focal_length_px, "k1": res.k1,
            "rms_arcsec": res.rms_arcsec, "n_matches": int(res.n_matches), "n_detections": len(stars),
            "read_real_frame_ms": [1e3 * read_w, 1e3 * read_c], "inspect_bits_ms": [1e3 * bits_w, 1e3 * bits_c],
            "process_frame_ms": [1e3 * det_w, 1e3 * det_c], "solve_frame_ms": [1e3 * sol_w, 1e3 * sol_c]}
        print(f"{p.name}: solved {res.solved}, read {1e3 * read_c:.1f} ms (inspect_bits {1e3 * bits_c:.2f}), "
              f"detection {1e3 * det_c:.1f} ms, solve_frame {1e3 * sol_c:.1f} ms CPU "
              f"({1e3 * sol_w:.1f} ms wall)", flush=True)
    if fresh_repeats:
        out["fresh_process"] = fresh_process(frames[0], fresh_repeats)
        fp = out["fresh_process"]
        print(f"fresh `python -m startrack solve {frames[0].name} --fov-deg {FOV_DEG}`: median "
              f"{fp['wall_s_median']:.2f} s wall, {fp['cpu_s_median']:.2f} s CPU (first run "
              f"{fp['first_wall_s']:.2f} s)", flush=True)
    if cedar_python:
        with tempfile.TemporaryDirectory() as tmp:
            result_file = Path(tmp) / "images.json"
            subprocess.run([cedar_python, str(Path(__file__).resolve()), "--repeat", str(repeats),
                            "--cedar-image-worker", str(result_file), *[str(p) for p in frames]], check=True,
                           env=dict(os.environ))
            out["cedar"] = json.loads(result_file.read_text())
        for name, r in out["cedar"].items():
            mine = out["frames"][name]
            if r["solved"] and mine["solved"]:
                a = np.radians([mine["ra_deg"], mine["dec_deg"], r["ra_deg"], r["dec_deg"]])
                cos = np.sin(a[1]) * np.sin(a[3]) + np.cos(a[1]) * np.cos(a[3]) * np.cos(a[0] - a[2])
                r["boresight_vs_startrack_arcsec"] = float(np.arccos(np.clip(cos, -1.0, 1.0)) / ARCSEC)
            print(f"{name}: cedar solve_from_image {r['cpu_ms']:.1f} ms CPU ({r['wall_ms']:.1f} ms wall); startrack "
                  f"solve_frame / cedar = {mine['solve_frame_ms'][1] / r['cpu_ms']:.2f} (CPU); boresights "
                  f"{r.get('boresight_vs_startrack_arcsec', float('nan')):.1f} arcsec apart", flush=True)
    return out


def cedar_image_worker(result_file, repeats, paths):
    """tetra3's solve_from_image on each frame (FOV estimate 11.4 deg), warm, median times; JSON to `result_file`."""
    import logging

    logging.disable(logging.INFO)
    import tetra3
    from PIL import Image

    t3 = tetra3.Tetra3()
    out = {}
    for p in paths:
        img = Image.open(p)
        t3.solve_from_image(img, fov_estimate=FOV_DEG)  # warm up
        r, wall, cpu = _median_times(lambda img=img: t3.solve_from_image(img, fov_estimate=FOV_DEG), repeats)
        out[Path(p).name] = {"solved": r.get("RA") is not None, "ra_deg": r.get("RA"), "dec_deg": r.get("Dec"),
                             "roll_deg": r.get("Roll"), "fov_deg": r.get("FOV"), "wall_ms": 1e3 * wall,
                             "cpu_ms": 1e3 * cpu}
    Path(result_file).write_text(json.dumps(out))


# -- scoring ----------------------------------------------------------------------------------------------------------
def score(cases, results):
    """Solve rate, false-solve rate, errors and times of one solver on one condition."""
    n = len(cases)
    if any(r["solved"] is None for r in results):
        return {"n": n, "supported": False}
    solved = np.array([bool(r["solved"]) for r in results])
    times = np.array([r["time_s"] for r in results]) * 1e3
    cpu = np.array([r.get("cpu_s", np.nan) for r in results]) * 1e3
    correct = np.zeros(n, dtype=bool)
    false = np.zeros(n, dtype=bool)
    bore, roll = [], []
    for k, (c, r) in enumerate(zip(cases, results)):
        if not r["solved"]:
            continue
        if c["R"] is None:
            false[k] = True
            continue
        Rt, Rs = c["R"], np.asarray(r["R"])
        b = np.arccos(np.clip(Rt[2] @ Rs[2], -1.0, 1.0)) / ARCSEC
        if b > FALSE_SOLVE_ARCSEC:
            false[k] = True
            continue
        correct[k] = True
        bore.append(b)
        # roll: the angle between the camera x axes projected across the true boresight
        xs = Rs[0] - (Rs[0] @ Rt[2]) * Rt[2]
        roll.append(np.arctan2(np.cross(Rt[0], xs) @ Rt[2], Rt[0] @ xs) / ARCSEC)
    bore, roll = np.array(bore), np.abs(np.array(roll))

    def q(a, p):
        return float(np.percentile(a, p)) if len(a) else None

    return {
        "n": n, "supported": True, "solve_rate": float(correct.mean()), "any_solution_rate": float(solved.mean()),
        "n_false": int(false.sum()), "false_solve_rate": float(false.mean()),
        "boresight_error_arcsec_median": q(bore, 50), "boresight_error_arcsec_p95": q(bore, 95),
        "roll_error_arcsec_median": q(roll, 50), "roll_error_arcsec_p95": q(roll, 95),
        "time_ms_median": q(times, 50), "time_ms_p95": q(times, 95), "time_ms_max": float(times.max()),
        "time_ms_median_solved": q(times[solved], 50), "time_ms_median_unsolved": q(times[~solved], 50),
        "cpu_ms_median": q(cpu, 50), "cpu_ms_p95": q(cpu, 95), "cpu_ms_max": float(cpu.max()),
        "false_cases": [int(k) for k in np.flatnonzero(false)],
    }


def table(doc, clock="wall"):
    """A markdown table of the scores, times by the `clock` ('wall' or 'cpu', the process's CPU time)."""
    solvers = doc["solvers"]
    key = "time_ms" if clock == "wall" else "cpu_ms"
    head = "| V | condition | n | " + " | ".join(
        f"{s} solve rate | {s} false | {s} median / p95 ms ({clock}) | {s} boresight error median arcsec"
        for s in solvers)
    lines = [head + " |", "|" + "---|" * (3 + 4 * len(solvers))]
    for mag, conds in doc["results"].items():
        for cond, per in conds.items():
            ns = [str(per[s]["n"]) for s in solvers if s in per]
            cells = [mag, cond, " / ".join(ns) if len(set(ns)) > 1 else str(per["n"])]
            for s in solvers:
                r = per.get(s)
                if r is None or not r.get("supported", True):
                    cells += ["n/a"] * 4
                    continue
                rate = f"{r['solve_rate']:.3f}" if cond not in RANDOM_CONDITIONS else "-"
                err = r["boresight_error_arcsec_median"]
                cells += [rate, str(r["n_false"]), f"{r[key + '_median']:.1f} / {r[key + '_p95']:.1f}",
                          "-" if err is None else f"{err:.1f}"]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def merge(docs):
    """One document from several runs on the same cases: the solvers of each, the settings of the first."""
    out = {"settings": dict(docs[0]["settings"]), "solvers": [], "results": {}, "runs": [d["settings"] for d in docs]}
    for d in docs:
        out["solvers"] += [s for s in d["solvers"] if s not in out["solvers"]]
        for mag, conds in d["results"].items():
            for cond, entry in conds.items():
                out["results"].setdefault(mag, {}).setdefault(cond, {}).update(entry)
    return out


def fastest(best, res):
    """Per case, the results of the first pass with the shortest wall and CPU time of all passes so far."""
    if best is None:
        return res
    for b, r in zip(best, res):
        b["time_s"], b["cpu_s"] = min(b["time_s"], r["time_s"]), min(b["cpu_s"], r["cpu_s"])
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=2000, help="attitudes per condition (default 2000)")
    ap.add_argument("--n-random", type=int, default=None, help="random-point fields per random condition (default --n)")
    ap.add_argument("--mag", type=float, nargs="+", default=[6.0, 5.0], help="catalogue limits of the fields")
    ap.add_argument("--conditions", nargs="+", default=list(CONDITIONS), choices=CONDITIONS,
                    help="default all; random_unknown: the random points without a field-of-view estimate")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout-ms", type=float, default=None,
                    help="startrack's time budget per solve, where identify() takes one (default: its default)")
    ap.add_argument("--cedar-python", default=None, metavar="PYTHON",
                    help="the Python of a virtual environment with cedar-solve installed; default: cedar-solve "
                         "in this environment if importable, else startrack only")
    ap.add_argument("--cedar-timeout-ms", type=float, default=5000.0, help="tetra3's solve_timeout (default 5000)")
    ap.add_argument("--no-startrack", action="store_true", help="run cedar-solve only")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="times in the printed table: wall time per solve, or the process's CPU time (steadier on "
                         "a shared machine); the JSON has both")
    ap.add_argument("--passes", type=int, default=1,
                    help="run each condition this many times, the solvers in turn, and time each case by its "
                         "fastest pass (the same for both solvers: takes the load of a shared machine out)")
    ap.add_argument("--json", default=None, metavar="FILE", help="write the results as JSON")
    ap.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                    help="combine the results of earlier runs (e.g. startrack and cedar-solve run separately) "
                         "into one table and --json, instead of running")
    ap.add_argument("--real", default=None, metavar="DIR",
                    help="instead of the centroid benchmark: warm read / detection / solve_frame of the tetra3 frames "
                         "in DIR, fresh `startrack solve` processes, and cedar-solve's solve_from_image on them")
    ap.add_argument("--repeat", type=int, default=7, help="with --real: repeats per timing (median)")
    ap.add_argument("--fresh", type=int, default=5, help="with --real: fresh processes timed (0: none)")
    ap.add_argument("--cedar-image-worker", nargs="+", metavar="ARG", help=argparse.SUPPRESS)
    ap.add_argument("--cedar-worker", nargs=2, metavar=("CASES", "RESULTS"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.cedar_worker:
        cedar_worker(*args.cedar_worker, args.cedar_timeout_ms)
        return 0
    if args.cedar_image_worker:
        cedar_image_worker(args.cedar_image_worker[0], args.repeat, args.cedar_image_worker[1:])
        return 0
    if args.real:
        cedar_python = args.cedar_python
        doc = bench_real(args.real, args.repeat, args.fresh, cedar_python)
        if args.json:
            Path(args.json).write_text(json.dumps(doc, indent=1))
        return 0
    if args.merge:
        doc = merge([json.loads(Path(f).read_text()) for f in args.merge])
        print(table(doc, args.clock))
        if args.json:
            Path(args.json).write_text(json.dumps(doc, indent=1))
        return 0

    cedar_python = args.cedar_python
    if cedar_python is None:
        import importlib.util

        if importlib.util.find_spec("tetra3") is not None:
            cedar_python = sys.executable
    solvers = ([] if args.no_startrack else ["startrack"]) + (["cedar"] if cedar_python else [])
    doc = {"settings": {"n": args.n, "n_random": args.n_random or args.n, "mag": args.mag, "seed": args.seed,
                        "passes": max(args.passes, 1),
                        "shape": list(SHAPE), "fov_deg": FOV_DEG, "n_brightest": N_BRIGHTEST, "noise_px": NOISE_PX,
                        "false_solve_arcsec": FALSE_SOLVE_ARCSEC, "timeout_ms": args.timeout_ms,
                        "cedar_python": cedar_python, "cedar_timeout_ms": args.cedar_timeout_ms,
                        "threads": os.environ.get("OPENBLAS_NUM_THREADS")},
           "solvers": solvers, "results": {}}
    t_all = time.perf_counter()
    for mag in args.mag:
        per_mag = doc["results"][f"{mag:g}"] = {}
        for cond in args.conditions:
            n = (args.n_random or args.n) if cond in RANDOM_CONDITIONS else args.n
            cases = make_cases(cond, n, mag, args.seed)
            entry = per_mag[cond] = {"n": n, "n_field_ge6": int(sum(c["n_field"] >= 6 for c in cases))}
            got = {}
            for _ in range(max(args.passes, 1)):  # the solvers in turn, pass after pass
                if "startrack" in solvers:
                    res, info = run_startrack(cases, args.timeout_ms)
                    got["startrack"] = fastest(got.get("startrack"), res)
                    doc["settings"]["startrack_call"] = info
                if "cedar" in solvers:
                    got["cedar"] = fastest(got.get("cedar"), run_cedar(cases, cedar_python, args.cedar_timeout_ms))
            for sv, res in got.items():
                entry[sv] = score(cases, res)
            print(f"V <= {mag:g} {cond:8s} n={n}: " + "; ".join(
                f"{s} " + (f"rate {entry[s]['solve_rate']:.3f}, false {entry[s]['n_false']}, "
                           f"{entry[s]['time_ms_median']:.1f} / {entry[s]['time_ms_p95']:.1f} ms wall, "
                           f"{entry[s]['cpu_ms_median']:.1f} / {entry[s]['cpu_ms_p95']:.1f} ms CPU"
                           if entry[s].get("supported") else "n/a") for s in solvers), flush=True)
    doc["wall_time_s"] = time.perf_counter() - t_all
    print()
    print(table(doc, args.clock))
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
