"""Refusal time and peak memory of the huge requests the memory guard refuses.

Each request runs in a fresh Python process (so that its peak resident memory
is its own, imports included) and must raise ParameterError; the table gives
the time from the call to the refusal and the process's peak resident set
size (``resource.getrusage(RUSAGE_SELF).ru_maxrss``).

    python scripts/measure_limits.py            # markdown table on stdout
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

#: label -> Python statement (run after the imports of CHILD)
CASES = {
    "`render --shape 40000 40000`": "render_field((40000, 40000), 100, PSF, Detector((40000, 40000)), 1)",
    "`render --stars 10000000`": "render_field((1024, 1024), 10_000_000, PSF, Detector((1024, 1024)), 1)",
    "`random_stars(10**9, (1024, 1024))`": "random_stars(10**9, (1024, 1024), rng=1)",
    "`theory crlb --sigma-psf 1e6`": "crlb(1e3, 1e6, 10.0)",
    "`study run --trials 1000000000000`": "StudyConfig(n_trials=10**12)",
    "`study run --roi 10001`": "StudyConfig(roi=[10001])",
    "`study run --block 100000000 --trials 100000000`": "StudyConfig(block_size=10**8, n_trials=10**8)",
    "`study run --sigma 0.1:1000:0.00001`": "StudyConfig(sigma_psf={'start': 0.1, 'stop': 1000, 'step': 1e-5})",
    "`calibrate model --nodes 1000000000`": "model_lut('cog', PSF, 3, n_nodes=10**9)",
    "`demo --size 200000`": "run_demo(shape=(200_000, 200_000))",
}

CHILD = """
import json, resource, sys, time
from startrack import ParameterError, StudyConfig, crlb, model_lut, random_stars, run_demo
from startrack.detector import Detector
from startrack.psf import PixelGaussian
from startrack.rendering import render_field
PSF = PixelGaussian(0.6)
t0 = time.perf_counter()
try:
    exec(sys.argv[1])
    refused, message = False, ""
except ParameterError as exc:
    refused, message = True, str(exc)
dt = time.perf_counter() - t0
print(json.dumps({"refused": refused, "seconds": dt, "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "message": message}))
"""


def main() -> int:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    env = {k: v for k, v in os.environ.items() if k != "STARTRACK_MAX_MEMORY_GB"}  # the default limit
    print("| request | refused | time to refuse, s | peak RSS of the process, MB | estimate in the message |")
    print("|---|---|---|---|---|")
    ok = True
    for label, stmt in CASES.items():
        res = subprocess.run([sys.executable, "-c", CHILD, stmt], capture_output=True, text=True, env=env, timeout=300)
        if res.returncode != 0:
            print(f"| {label} | error | | | {res.stderr.strip().splitlines()[-1]} |")
            ok = False
            continue
        r = json.loads(res.stdout.strip().splitlines()[-1])
        need = r["message"].split(" would need ")[1].split(" of memory")[0] if r["refused"] else ""
        print(f"| {label} | {'yes' if r['refused'] else 'NO'} | {r['seconds']:.4f} | {r['maxrss_kb'] / 1024:.0f} | "
              f"{need} |")
        ok &= r["refused"] and r["seconds"] < 2.0 and r["maxrss_kb"] * 1024 < 1e9
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
