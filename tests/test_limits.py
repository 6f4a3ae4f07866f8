"""The memory guard: huge requests are refused at once, with the estimate and the limit; normal ones pass."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import tracemalloc

import numpy as np
import pytest

from startrack import ParameterError, StudyConfig, crlb, model_lut, random_stars, render, run_demo
from startrack.detector import Detector
from startrack.limits import (
    DEFAULT_MAX_MEMORY_GB,
    MEMORY_ENV_VAR,
    array_bytes,
    check_memory,
    format_bytes,
    memory_limit_bytes,
    set_memory_limit,
)
from startrack.psf import PixelGaussian
from startrack.rendering import render_field
from startrack.rendering.frame import render_memory
from startrack.study.config import grid

PSF = PixelGaussian(0.6)

#: every huge request of the hardening list, through the library API (the CLI calls the same functions)
HUGE = {
    "render --shape 40000 40000": lambda: render_field((40000, 40000), 100, PSF, Detector((40000, 40000)), 1),
    "render(Detector((40000, 40000)))": lambda: render(random_stars(10, (40000, 40000), rng=1), PSF,
                                                       Detector((40000, 40000)), rng=1),
    "render --stars 10000000": lambda: render_field((1024, 1024), 10_000_000, PSF, Detector((1024, 1024)), 1),
    "random_stars(10**9)": lambda: random_stars(10**9, (1024, 1024), rng=1),
    "theory crlb --sigma-psf 1e6": lambda: crlb(1e3, 1e6, 10.0),
    "crlb(average=False, sigma_psf=1e6)": lambda: crlb(1e3, 1e6, 10.0, average=False),
    "study run --trials 1e12": lambda: StudyConfig(n_trials=10**12),
    "study run --roi 10001": lambda: StudyConfig(roi=[10001]),
    "study run --block 1e8 --trials 1e8": lambda: StudyConfig(block_size=10**8, n_trials=10**8),
    "study run --sigma 0.1:1000:0.00001": lambda: StudyConfig(sigma_psf={"start": 0.1, "stop": 1000, "step": 1e-5}),
    "study frame scenario 100000 x 100000": lambda: StudyConfig(scenario="frame", frame_shape=(100_000, 100_000)),
    "calibrate model --nodes 1e9": lambda: model_lut("cog", PSF, 3, n_nodes=10**9),
    "demo --size 200000": lambda: run_demo(shape=(200_000, 200_000)),
}


@pytest.fixture(autouse=True)
def _default_limit(monkeypatch):
    """Every test starts from the default limit (no environment override, no process-wide setting)."""
    monkeypatch.delenv(MEMORY_ENV_VAR, raising=False)
    previous = set_memory_limit(None)
    yield
    set_memory_limit(previous)


@pytest.mark.parametrize("case", sorted(HUGE))
def test_huge_request_is_refused_fast_and_small(case):
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        with pytest.raises(ParameterError) as info:
            HUGE[case]()
        elapsed = time.perf_counter() - t0
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    msg = str(info.value)
    assert "would need about" in msg and "the limit is 4 GB" in msg and MEMORY_ENV_VAR in msg, msg
    assert "\n" not in msg
    assert elapsed < 2.0, f"{case}: refused after {elapsed:.2f} s"
    assert peak < 1e9, f"{case}: peak {peak / 1e6:.0f} MB traced before the refusal"


def test_the_message_gives_the_estimate_and_the_limit():
    with pytest.raises(ParameterError, match=r"would need about 1.6 GB of memory; the limit is 1 GB") as info:
        set_memory_limit(1.0)
        check_memory("a request", 1.6e9, hint="ask for less")
    assert str(info.value).endswith("; ask for less")
    assert "`shape`=(40000, 40000)" in _message(lambda: render(random_stars(1, (40000, 40000), rng=1), PSF,
                                                                  Detector((40000, 40000))))
    assert "`n_nodes`=1000000000" in _message(HUGE["calibrate model --nodes 1e9"])
    assert "`sigma_psf`=1e+06" in _message(HUGE["theory crlb --sigma-psf 1e6"])
    assert "`n_trials`=1000000000000" in _message(HUGE["study run --trials 1e12"])


def _message(fn) -> str:
    with pytest.raises(ParameterError) as info:
        fn()
    return str(info.value)


def test_limit_sources_default_environment_and_function(monkeypatch):
    assert DEFAULT_MAX_MEMORY_GB == 4.0 and memory_limit_bytes() == 4e9
    monkeypatch.setenv(MEMORY_ENV_VAR, "0.5")
    assert memory_limit_bytes() == 5e8
    with pytest.raises(ParameterError, match=f"from {MEMORY_ENV_VAR}=0.5"):
        check_memory("a request", 6e8)
    assert set_memory_limit(2) is None
    assert memory_limit_bytes() == 2e9  # the function wins over the environment
    assert set_memory_limit(None) == 2.0
    assert memory_limit_bytes() == 5e8
    monkeypatch.setenv(MEMORY_ENV_VAR, "inf")
    assert check_memory("a huge request", 1e30) == 1e30


@pytest.mark.parametrize("bad", ["abc", "0", "-1", "nan"])
def test_a_bad_environment_value_is_named(monkeypatch, bad):
    monkeypatch.setenv(MEMORY_ENV_VAR, bad)
    with pytest.raises(ParameterError, match=MEMORY_ENV_VAR):
        memory_limit_bytes()


@pytest.mark.parametrize("bad", ["4GB", 0, -1.0, float("nan"), True, [4]])
def test_a_bad_limit_is_refused(bad):
    with pytest.raises(ParameterError, match="`gb`"):
        set_memory_limit(bad)


def test_raising_the_limit_lets_a_request_through(monkeypatch):
    stars = random_stars(5, (64, 64), rng=1)
    need = render_memory(5, (64, 64), PSF.stamp_size())
    monkeypatch.setenv(MEMORY_ENV_VAR, str(need / 2 / 1e9))
    with pytest.raises(ParameterError, match="rendering 5 star"):
        render(stars, PSF, Detector((64, 64)), rng=1)
    monkeypatch.setenv(MEMORY_ENV_VAR, str(need * 2 / 1e9))
    frame, truth = render(stars, PSF, Detector((64, 64)), rng=1)
    assert frame.shape == (64, 64) and len(truth) == 5


def test_estimates_bound_the_measured_peak():
    """The render estimate is an upper bound within a factor of 3 of the traced peak."""
    shape, n = (512, 512), 20_000
    stars = random_stars(n, shape, rng=2)
    det = Detector(shape, offset_adu=100)
    tracemalloc.start()
    try:
        render(stars, PSF, det, rng=2)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    est = render_memory(n, shape, PSF.stamp_size())
    assert peak <= est <= 3 * peak


def test_ordinary_requests_still_pass():
    assert StudyConfig().n_tasks() == 1
    assert StudyConfig(block_size=10**8).memory_bytes() < 1e8  # the block is capped by n_trials
    assert len(StudyConfig(sigma_psf={"start": 0.2, "stop": 1.5, "step": 0.01}).tasks()) == 131
    assert len(grid(0.2, 1.5, 0.01)) == 131
    assert np.isfinite(crlb(1e4, 20.0, 10.0))
    assert model_lut("cog", PSF, 3).true.size == 2001


def test_helpers():
    assert array_bytes(40000, 40000) == 12_800_000_000
    assert array_bytes(10**9, 10**9, itemsize=8) == 8 * 10**18  # exact, no int64 overflow
    assert format_bytes(8000) == "8 kB" and format_bytes(1.6e9) == "1.6 GB" and format_bytes(3.3e16) == "33 PB"
    assert format_bytes(12) == "12 bytes" and format_bytes(float("inf")) == "unlimited"


def test_fresh_interpreter_peak_rss_stays_under_1_gb():
    """All the huge requests in one new process: the process's peak resident memory stays under 1 GB."""
    code = (
        "import json, resource, sys, time\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "import test_limits as t\n"
        "out = {}\n"
        "for name, fn in t.HUGE.items():\n"
        "    t0 = time.perf_counter()\n"
        "    try:\n"
        "        fn()\n"
        "    except t.ParameterError:\n"
        "        out[name] = time.perf_counter() - t0\n"
        "print(json.dumps({'times': out, 'maxrss_kb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != MEMORY_ENV_VAR}
    res = subprocess.run([sys.executable, "-c", code, os.path.dirname(__file__)], capture_output=True, text=True,
                         timeout=120, env=env)
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout.strip().splitlines()[-1])
    assert set(report["times"]) == set(HUGE)  # each one refused with ParameterError
    assert max(report["times"].values()) < 2.0, report["times"]
    assert report["maxrss_kb"] * 1024 < 1e9, report
