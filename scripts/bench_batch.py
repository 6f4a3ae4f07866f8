"""Many frames through ``startrack process FRAMES... --out DIR``: serial vs parallel, identical results, kill + resume.

Renders --frames star fields (--size x --size px, --stars stars, seeded), then
runs the command line on all of them

1. serially (``--scheduler local``, one process),
2. on a pool of --workers local processes (``--scheduler local --workers N``),
3. on a Dask LocalCluster (``--scheduler dask --workers N``),
4. on Dask again, killed (SIGKILL) once a quarter of the frames are done, then
   run again on the same folder to finish the rest,

checks that every run wrote the same result files (apart from the wall-clock
timings) and prints the wall time per frame of each run (whole command,
start-up included) and the median time per frame inside the workers. The
machine's other load is not controlled: the numbers are medians of
--repeats runs.

    OPENBLAS_NUM_THREADS=1 python scripts/bench_batch.py --frames 200 --workers 2 --out runs/bench_batch
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

TIMING_KEYS = ("timings_ms", "time_s")


def _strip(rec):
    if isinstance(rec, dict):
        return {k: _strip(v) for k, v in rec.items() if k not in TIMING_KEYS}
    if isinstance(rec, list):
        return [_strip(v) for v in rec]
    return rec


def results(folder: Path) -> dict:
    """{name: result without timings} of a batch folder."""
    return {p.name: _strip(json.loads(p.read_text())) for p in sorted(folder.glob("*.process.json"))}


def render_frames(folder: Path, n: int, size: int, stars: int) -> list:
    from startrack.detector import Detector
    from startrack.psf import PixelGaussian
    from startrack.rendering import render_field, save_render

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    det = Detector((size, size), read_noise_e=10.0, background_e=100.0, offset_adu=100.0)
    for k in range(n):
        p = folder / f"frame{k:04d}.png"
        if not p.exists():
            frame, truth, settings = render_field((size, size), stars, PixelGaussian(0.8), det, k,
                                                  flux_range_e=(2e3, 1e5), min_separation=8.0)
            save_render(p, frame, truth, settings)
        paths.append(str(p))
    return paths


def command(frames, out: Path, extra) -> list:
    return [sys.executable, "-m", "startrack", "process", *frames, "--out", str(out), "--sigma-psf", "0.8",
            "--fov-deg", "8", "--no-progress", *extra]


def timed_run(frames, out: Path, extra) -> float:
    t0 = time.perf_counter()
    subprocess.run(command(frames, out, extra), check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def worker_times(folder: Path) -> list:
    with open(folder / "summary.csv") as fh:
        return [float(r["time_s"]) for r in csv.DictReader(fh) if r["status"] == "done"]


def cpu_per_frame(frames) -> float:
    """Median CPU time of one frame's job in this process, ms (less sensitive to other load than wall time)."""
    from startrack.batch import ProcessJob

    job = ProcessJob(settings={"sigma_psf": 0.8}, camera={"fov_deg": 8.0})
    times = []
    for f in frames:
        t0 = time.process_time()
        job(f)
        times.append(time.process_time() - t0)
    return 1e3 * statistics.median(times)


def kill_and_resume(frames, out: Path, extra) -> dict:
    """Start a run, SIGKILL it once a quarter of the frames are written, run again; what each part did."""
    proc = subprocess.Popen(command(frames, out, extra), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    target = max(1, len(frames) // 4)
    deadline = time.monotonic() + 600
    while len(list(out.glob("*.process.json"))) < target and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    n_killed = len(list(out.glob("*.process.json")))
    t_kill, orphans, gone_s = time.monotonic(), True, None
    while time.monotonic() - t_kill < 30:  # the cluster's worker processes notice that their parent is gone
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            orphans, gone_s = False, time.monotonic() - t_kill
            break
        time.sleep(0.1)
    if orphans:
        os.killpg(proc.pid, signal.SIGKILL)  # the processes this script started
    t0 = time.perf_counter()
    rerun = subprocess.run(command(frames, out, extra), capture_output=True, text=True, check=True)
    return {"done_at_kill": n_killed, "orphans_after_30s": orphans, "workers_gone_after_s": gone_s,
            "rerun_s": time.perf_counter() - t0,
            "rerun_says": rerun.stdout.strip()}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=200, help="number of frames (default 200)")
    p.add_argument("--size", type=int, default=512, help="frame side, px (default 512)")
    p.add_argument("--stars", type=int, default=60, help="stars per frame (default 60)")
    p.add_argument("--workers", type=int, default=2, help="parallel workers (default 2)")
    p.add_argument("--repeats", type=int, default=1, help="runs of each scheduler; the median is reported")
    p.add_argument("--out", default="runs/bench_batch", help="work folder (frames and results)")
    p.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    a = p.parse_args(argv)
    work = Path(a.out)
    frames = render_frames(work / "frames", a.frames, a.size, a.stars)
    runs = {"serial": [], "pool": ["--workers", str(a.workers)],
            "dask": ["--scheduler", "dask", "--workers", str(a.workers)]}
    report = {"load_average": os.getloadavg(), "frames": a.frames, "size": a.size, "stars": a.stars,
              "workers": a.workers, "runs": {}}
    ref = None
    for name, extra in runs.items():
        walls, inner = [], []
        for r in range(a.repeats):
            out = work / f"{name}{r}"
            if out.exists():
                for f in out.iterdir():
                    f.unlink()
            walls.append(timed_run(frames, out, extra))
            inner.append(statistics.median(worker_times(out)))
            res = results(out)
            ref = res if ref is None else ref
            assert len(res) == a.frames, f"{name}: {len(res)} results"
            assert res == ref, f"{name}: results differ from the serial run"
        report["runs"][name] = {"wall_s": statistics.median(walls),
                                "wall_ms_per_frame": 1e3 * statistics.median(walls) / a.frames,
                                "worker_ms_per_frame_median": 1e3 * statistics.median(inner),
                                "identical_to_serial": True}
    report["cpu_ms_per_frame_median"] = cpu_per_frame(frames[:50])
    out = work / "killed"
    if out.exists():
        for f in out.iterdir():
            f.unlink()
    k = kill_and_resume(frames, out, runs["dask"][:])
    k["identical_to_serial"] = results(out) == ref
    report["kill_and_resume"] = k
    print(f"{a.frames} frames {a.size}x{a.size}, {a.stars} stars each, {a.workers} workers, "
          f"{os.cpu_count()} CPUs, load average before the runs {report['load_average'][0]:.1f}")
    print(f"{'run':<8} {'wall s':>8} {'ms/frame (wall)':>16} {'ms/frame (worker, median)':>26}  identical")
    for name, r in report["runs"].items():
        print(f"{name:<8} {r['wall_s']:8.2f} {r['wall_ms_per_frame']:16.1f} {r['worker_ms_per_frame_median']:26.1f}"
              f"  {r['identical_to_serial']}")
    print(f"one frame's work: {report['cpu_ms_per_frame_median']:.1f} ms of CPU time (median, in this process)")
    gone = (f"its worker processes ended {k['workers_gone_after_s']:.1f} s later" if not k["orphans_after_30s"]
            else "its worker processes were still running 30 s later")
    print(f"killed: {k['done_at_kill']} of {a.frames} written at the kill ({gone}); rerun {k['rerun_s']:.1f} s: "
          f"{k['rerun_says']}; identical to serial: {k['identical_to_serial']}")
    if a.json:
        Path(a.json).write_text(json.dumps(report, indent=1) + "\n")
    return 0 if k["identical_to_serial"] else 1


if __name__ == "__main__":
    sys.exit(main())
