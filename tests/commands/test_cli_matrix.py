"""Hostile but fair use of the command line: every case is a clean result or a one-line error, nothing destroyed.

Each case runs ``python -m startrack ...`` in a subprocess, in its own copy of
a small workspace (a rendered frame with its truth table and sidecar, a LUT,
a folder, a text file, a binary file, ...). It checks the exit code, that
stderr holds no Python traceback (and, for an error, is one line naming the
option), that every file of the workspace is unchanged (SHA-256 before and
after) except those the case may rewrite, and that a refused command writes
nothing. The cases run a few at a time, so that the module stays fast.

Faults that cannot be made from outside without privileges (a full disk, a
read-only folder as root, Ctrl-C at a given step) are simulated in-process
through :func:`startrack.cli.main`.
"""

from __future__ import annotations

import errno
import hashlib
import io
import os
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from startrack.cli import EXIT_ERROR, EXIT_INPUT, EXIT_INTERRUPT, EXIT_PIPE, main
from startrack.detector import Detector
from startrack.lut import model_lut
from startrack.psf import PixelGaussian
from startrack.rendering import render_field, save_render
from startrack.table import Table

TIMEOUT_S = 120
LONG = "a" * 300


@dataclass
class Case:
    """One command (or several run in turn: ``steps``) and what it must do."""

    id: str
    steps: list
    rc: int = EXIT_INPUT
    err: str = ""  # text the (one-line) error must contain
    may_change: tuple = ()  # workspace files the case may rewrite
    creates: tuple = ()  # files that must exist afterwards
    env: dict = field(default_factory=dict)

    @property
    def subprocess(self) -> bool:
        """Also run in a subprocess (``python -m startrack``): one or two cases of each kind."""
        return self.id in SUBPROCESS


def _c(id, *argv, **kw):
    return Case(id, [list(argv)], **kw)


CASES = [
    # nothing destroyed: an output that is an input, or a file of another kind
    _c("csv-is-input", "process", "field.png", "--csv", "field.png", err="`--csv` 'field.png' is one of"),
    _c("overlay-is-input", "process", "field.png", "--overlay", "field.png", err="`--overlay`"),
    _c("json-is-sidecar", "process", "field.png", "--json", "field.json", err="render sidecar"),
    _c("csv-is-truth", "process", "field.png", "--csv", "field.truth.csv", err="truth table"),
    _c("csv-is-lut-table", "process", "field.png", "--csv", "mylut.npz", err="LUT table"),
    _c("lut-is-input", "process", "field.png", "--lut", "mylut", "--json", "mylut.json", err="inputs"),
    _c("render-over-lut-json", "render", "--shape", "32", "32", "--stars", "2", "--out", "mylut.png",
       err="'mylut.json', which exists and is a LUT's JSON"),
    _c("render-over-figure", "render", "--shape", "32", "32", "--stars", "2", "--out", "figure.png",
       err="a figure"),
    _c("lut-over-sidecar", "calibrate", "model", "--sigma-psf", "0.6", "--nodes", "21", "--out", "field",
       err="render sidecar"),
    _c("lut-out-is-folder", "calibrate", "model", "--sigma-psf", "0.6", "--nodes", "21", "--out", "adir",
       err="is a folder"),
    _c("blind-over-sidecar", "calibrate", "blind", "field.png", "--out", "field.json", err="render sidecar"),
    _c("solve-json-is-truth", "solve", "field.png", "--fov-deg", "10", "--json", "field.truth.csv",
       err="truth table"),
    _c("two-outputs-one-file", "process", "field.png", "--csv", "o.csv", "--json", "o.csv", err="both write"),
    # OS-level: folders, files, names
    _c("json-is-folder", "process", "field.png", "--json", "adir", err="`--json` 'adir' is a folder"),
    _c("csv-is-folder", "process", "field.png", "--csv", "adir", err="is a folder"),
    _c("csv-under-file", "process", "field.png", "--csv", "afile/x.csv", err="'afile' is a file"),
    _c("csv-long-name", "process", "field.png", "--csv", LONG + ".csv", err="file name of 304 bytes"),
    _c("csv-long-folder", "process", "field.png", "--csv", LONG + "/x.csv", err="folder name of 300 bytes"),
    _c("demo-out-is-file", "demo", "--size", "64", "--stars", "3", "--out", "afile", err="`--out` 'afile' is a file"),
    _c("study-out-is-file", "study", "run", "--grid", "--trials", "100", "--block", "100", "--out", "afile",
       err="is a file"),
    _c("reproduce-out-is-file", "study", "reproduce", "table2", "--quick", "--out", "afile", err="is a file"),
    _c("frame-is-folder", "process", "adir", err="`FRAME` 'adir' is a folder"),
    _c("frame-is-binary", "process", "bin.dat", err="bin.dat"),
    _c("frame-missing", "solve", "nothere.png", "--fov-deg", "10", err="nothere.png"),
    # bad input files and values
    _c("truth-missing", "process", "field.png", "--truth", "missing.csv", err="`--truth` 'missing.csv'"),
    _c("truth-binary", "process", "field.png", "--truth", "bin.dat", err="not a text file"),
    _c("truth-non-numeric", "process", "field.png", "--truth", "nonnum.csv", err="column 'x' must hold numbers"),
    _c("truth-is-folder", "process", "field.png", "--truth", "adir", err="is a folder"),
    _c("predicted-binary", "process", "field.png", "--predicted", "bin.dat", err="`--predicted`"),
    _c("calibrate-truth-binary", "calibrate", "measured", "field.png", "--truth", "bin.dat", "--out", "m",
       err="`--truth` 'bin.dat'"),
    _c("overlay-txt", "process", "field.png", "--overlay", "o.txt", err="`--overlay` 'o.txt' has suffix '.txt'"),
    _c("histogram-txt", "calibrate", "blind", "field.png", "--out", "b", "--histogram", "h.txt", err="`--histogram`"),
    _c("render-out-txt", "render", "--shape", "32", "32", "--out", "x.txt", err="suffix '.txt'"),
    _c("smoothing-unknown", "calibrate", "measured", "field.png", "--truth", "field.truth.csv", "--smoothing",
       "wiggly", "--out", "m", err="`--smoothing`"),
    _c("toml-not-utf8", "study", "run", "bad.toml", "--out", "st", err="not UTF-8"),
    _c("toml-is-folder", "study", "run", "adir", "--out", "st", err="cannot read study configuration 'adir'"),
    _c("csv-is-a-device", "process", "field.png", "--csv", "/dev/null", err="use '-' for stdout"),
    _c("max-rows-negative", "process", "field.png", "--max-rows", "-1", err="`--max-rows`"),
    # contradictory options
    _c("catalog-with-stars", "render", "--catalog", "bsc5", "--stars", "5", "--ra-deg", "10", "--dec-deg", "10",
       "--fov-deg", "10", "--shape", "32", "32", "--out", "c.png", err="`--stars`"),
    _c("fov-without-catalog", "render", "--shape", "32", "32", "--fov-deg", "10", "--out", "c.png",
       err="`--fov-deg`: only for a catalogue field"),
    _c("address-with-local", "study", "run", "--grid", "--address", "tcp://127.0.0.1:9", "--out", "st",
       err="`--address` needs `--scheduler dask`"),
    _c("grid-options-with-toml", "study", "run", "study.toml", "--sigma", "0.5", "--out", "st",
       err="`--sigma`: only with --grid"),
    _c("json-and-csv-on-stdout", "process", "field.png", "--json", "-", "--csv", "-", err="stdout"),
    _c("solve-same-frame-twice", "solve", "field.png", "field.png", "--fov-deg", "10", "--calibrate",
       err="are the same file"),
    _c("solve-copy-of-frame", "solve", "field.png", "copy.png", "--fov-deg", "10", "--calibrate",
       err="have the same content"),
    _c("measured-same-frame-twice", "calibrate", "measured", "field.png", "field.png", "--truth", "field.truth.csv",
       "field.truth.csv", "--out", "m", err="are the same file"),
    # what works keeps working; a previous output of the same command may be overwritten
    Case("process-outputs-twice", [["process", "field.png", "--sigma-psf", "0.8", "--csv", "out/s.csv", "--json",
                                    "out/s.json", "--overlay", "out/o.png"]] * 2, rc=0,
         creates=("out/s.csv", "out/s.json", "out/o.png")),
    Case("render-twice", [["render", "--shape", "32", "40", "--stars", "3", "--out", "out/r.png"]] * 2, rc=0,
         creates=("out/r.png", "out/r.truth.csv", "out/r.json")),
    Case("render-over-own-render", [["render", "--shape", "64", "80", "--stars", "6", "--sigma-psf", "0.8",
                                     "--seed", "3", "--out", "field.png"]], rc=0,
         may_change=("field.png", "field.truth.csv", "field.json")),
    Case("lut-twice", [["calibrate", "model", "--sigma-psf", "0.6", "--nodes", "21", "--out", "out/l"]] * 2, rc=0,
         creates=("out/l.npz", "out/l.json")),
    _c("process-with-lut", "process", "field.png", "--sigma-psf", "0.6", "--lut", "mylut", "--estimator",
       "cog_lut", "--json", "-", rc=0),
    _c("non-utf8-file-name", "process", os.fsdecode(b"\xff.png"), "--sigma-psf", "0.8", "--csv",
       os.fsdecode(b"\xfe.csv"), rc=0, creates=(os.fsdecode(b"\xfe.csv"),)),
]


#: the cases also run as ``python -m startrack`` in a subprocess (each costs a start of the interpreter)
SUBPROCESS = {
    "csv-is-input", "json-is-sidecar", "render-over-lut-json", "lut-out-is-folder", "json-is-folder",
    "demo-out-is-file", "truth-binary", "toml-not-utf8",
    "catalog-with-stars", "json-and-csv-on-stdout", "solve-same-frame-twice",
    "process-outputs-twice", "non-utf8-file-name",
}


def _hashes(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """The files every case starts from (rendered once)."""
    d = tmp_path_factory.mktemp("ws")
    shape = (64, 80)
    det = Detector(shape, read_noise_e=5.0, offset_adu=100.0)
    frame, truth, settings = render_field(shape, 6, PixelGaussian(0.8), det, 3, flux_range_e=(2e4, 6e4),
                                          min_separation=12.0)
    save_render(d / "field.png", frame, truth, settings)
    shutil.copy(d / "field.png", d / "copy.png")
    shutil.copy(d / "field.png", d / os.fsdecode(b"\xff.png"))
    model_lut("cog", PixelGaussian(0.6), 3, n_nodes=101).save(d / "mylut")
    (d / "adir").mkdir()
    (d / "afile").write_text("notes\n")
    (d / "bin.dat").write_bytes(bytes(np.random.default_rng(1).integers(0, 256, 200, dtype=np.uint8)))
    (d / "nonnum.csv").write_text("x,y\na,b\n")
    (d / "bad.toml").write_bytes(b"\xff\xfe[grid]\n")
    (d / "study.toml").write_text('scenario = "tracking"\nn_trials = 100\nblock_size = 100\n')
    from startrack.plots import new_figure, save_figure

    fig = new_figure((2, 2))
    fig.add_subplot().plot([0, 1])
    save_figure(fig, d / "figure.png")
    return d


def _env(extra=None) -> dict:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    env.update(extra or {})
    return env


def _run_case(case: Case, base: Path, root: Path) -> dict:
    ws = root / case.id
    shutil.copytree(base, ws)
    before = _hashes(ws)
    runs = []
    t0 = time.perf_counter()
    for argv in case.steps:
        p = subprocess.run([sys.executable, "-m", "startrack", *argv], cwd=ws, capture_output=True,
                           timeout=TIMEOUT_S, env=_env(case.env))
        runs.append((p.returncode, p.stdout.decode("utf-8", "replace"), p.stderr.decode("utf-8", "replace")))
    return {"ws": ws, "before": before, "after": _hashes(ws), "runs": runs, "wall_s": time.perf_counter() - t0}


@pytest.fixture(scope="module")
def results(request, workspace, tmp_path_factory):
    """Run the selected cases, three at a time, each in its own copy of the workspace."""
    wanted = {item.callspec.params["case"].id for item in request.session.items
              if getattr(item, "originalname", None) == "test_cli_case" and hasattr(item, "callspec")}
    cases = [c for c in CASES if c.id in wanted and c.subprocess]
    root = tmp_path_factory.mktemp("cases")
    with ThreadPoolExecutor(max_workers=3) as pool:
        futures = {c.id: pool.submit(_run_case, c, workspace, root) for c in cases}
        return {k: f.result() for k, f in futures.items()}


def _check(case: Case, r: dict) -> None:
    for rc, _, err in r["runs"][:-1]:
        assert rc == 0, err
    rc, out, err = r["runs"][-1]
    assert "Traceback" not in err, err
    assert rc == case.rc, f"exit code {rc}, stderr: {err}"
    changed = {k for k in r["before"] if r["after"].get(k) != r["before"][k]}
    assert changed <= set(case.may_change), f"changed or removed: {sorted(changed)}"
    new = set(r["after"]) - set(r["before"])
    if rc != 0:
        lines = err.strip().splitlines()
        assert len(lines) == 1, err
        assert lines[0].startswith("startrack ") and ": error: " in lines[0], err
        assert case.err in lines[0], err
        assert not new, f"a refused command wrote {sorted(new)}"
    for f in case.creates:
        assert (r["ws"] / f).is_file(), f
    assert not [f for f in new if f.endswith(".tmp")], new


SUB_CASES = [c for c in CASES if c.subprocess]


@pytest.mark.parametrize("case", SUB_CASES, ids=[c.id for c in SUB_CASES])
def test_cli_case(case, results):
    """``python -m startrack ...`` in a subprocess."""
    _check(case, results[case.id])


#: pytest's captured stdout cannot hold the raw bytes of a non-UTF-8 file name: that case runs in a subprocess only
IN_PROCESS = [c for c in CASES if c.id != "non-utf8-file-name"]


@pytest.mark.parametrize("case", IN_PROCESS, ids=[c.id for c in IN_PROCESS])
def test_cli_case_in_process(case, workspace, tmp_path, monkeypatch, capsys):
    """Every case through :func:`startrack.cli.main` in this process (no exception may escape it)."""
    ws = tmp_path / "ws"
    shutil.copytree(workspace, ws)
    monkeypatch.chdir(ws)
    before = _hashes(ws)
    runs = []
    for argv in case.steps:
        rc = main(list(argv))
        cap = capsys.readouterr()
        runs.append((rc, cap.out, cap.err))
    _check(case, {"ws": ws, "before": before, "after": _hashes(ws), "runs": runs})


# ---------------------------------------------------------------------------
# faults made from outside: a closed pipe, Ctrl-C


def test_output_piped_into_head_exits_quietly(tmp_path):
    """``startrack theory crlb ... | head -1``: the reader goes away; no traceback, exit code 141."""
    photons = [str(n) for n in range(100, 60100, 100)]
    p = subprocess.Popen([sys.executable, "-m", "startrack", "theory", "crlb", "--photons", *photons,
                          "--sigma-psf", "0.5", "0.6", "0.7", "0.8"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         env=_env(), cwd=tmp_path)
    first = p.stdout.readline()
    p.stdout.close()  # like head -1
    err = p.stderr.read().decode()
    p.stderr.close()
    rc = p.wait(timeout=TIMEOUT_S)
    assert first.startswith(b"Cramer-Rao bound")
    assert rc == EXIT_PIPE and err == "", err


def _interrupt(argv, cwd, ready, *, timeout=TIMEOUT_S):
    """Run the CLI, send SIGINT once `ready()` holds; return (exit code, stderr)."""
    p = subprocess.Popen([sys.executable, "-m", "startrack", *argv], cwd=cwd, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=_env(),
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    t0 = time.perf_counter()
    while not ready() and p.poll() is None and time.perf_counter() - t0 < timeout:
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=timeout)
    return p.returncode, err.decode()


def test_ctrl_c_during_study_is_one_line_and_resumable(tmp_path):
    from startrack.study import StudyConfig, run_study

    argv = ["study", "run", "--grid", "--sigma", "0.5:0.8:0.1", "--n-photons", "1000,3000,10000", "--trials",
            "4000", "--block", "1000", "--seed", "5", "--out", "st", "--json"]
    tasks = tmp_path / "st" / "tasks.jsonl"
    rc, err = _interrupt(argv, tmp_path, lambda: tasks.exists() and tasks.read_text().count("\n") >= 2)
    assert rc == EXIT_INTERRUPT, err
    assert err.strip() == "startrack study: interrupted; run the same command again to resume"
    n_before = tasks.read_text().count("\n")
    assert n_before < 48  # it was interrupted
    p = subprocess.run([sys.executable, "-m", "startrack", *argv], cwd=tmp_path, capture_output=True,
                       timeout=TIMEOUT_S, env=_env())
    assert p.returncode == 0, p.stderr.decode()
    # the resumed study equals one run without interruption (in-process, no files)
    ref = run_study(StudyConfig(scenario="acquisition", sigma_psf={"start": 0.5, "stop": 0.8, "step": 0.1},
                                n_photons=[1000, 3000, 10000], roi=[3], read_noise_e=[10], n_trials=4000,
                                block_size=1000, seed=5, estimators=[{"name": "cog"}]))
    got = Table.from_csv(tmp_path / "st" / "results.csv")
    np.testing.assert_array_equal(got["rms_x"], ref.table["rms_x"])


def test_ctrl_c_during_demo_is_one_line(tmp_path):
    start = time.perf_counter()
    # enough repeats that the demo is still running (tens of seconds) when Ctrl-C arrives after 3 s
    rc, err = _interrupt(["demo", "--size", "512", "--stars", "200", "--repeats", "5000", "--out", "d"], tmp_path,
                         lambda: time.perf_counter() - start > 3.0)
    assert rc == EXIT_INTERRUPT, err
    # (while the package is still loading on a slow machine, the line has no command name)
    assert err.strip() in ("startrack demo: interrupted", "startrack: interrupted"), err


# ---------------------------------------------------------------------------
# faults simulated in-process: a full disk, a read-only folder, Ctrl-C, a bug


@pytest.fixture()
def frame_dir(workspace, tmp_path):
    for name in ("field.png", "field.truth.csv", "field.json"):
        shutil.copy(workspace / name, tmp_path / name)
    return tmp_path


def test_full_disk_is_one_line_and_keeps_the_old_file(frame_dir, monkeypatch, capsys):
    out = frame_dir / "stars.csv"
    assert main(["process", str(frame_dir / "field.png"), "--sigma-psf", "0.8", "--csv", str(out)]) == 0
    old = out.read_bytes()
    capsys.readouterr()

    class Full(io.RawIOBase):
        def __init__(self, fd, mode):
            os.close(fd)

        def writable(self):
            return True

        def write(self, b):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    real_fdopen = os.fdopen
    monkeypatch.setattr(os, "fdopen", lambda fd, mode="r", *a, **k: Full(fd, mode) if "w" in mode
                        else real_fdopen(fd, mode, *a, **k))
    rc = main(["process", str(frame_dir / "field.png"), "--sigma-psf", "0.8", "--csv", str(out)])
    err = capsys.readouterr().err
    assert rc == EXIT_ERROR
    assert err.strip() == f"startrack process: error: {os.strerror(errno.ENOSPC)}"
    assert out.read_bytes() == old  # atomic: the previous output is intact
    assert not list(frame_dir.glob(".*.tmp"))


def test_read_only_folder_is_one_line(frame_dir, monkeypatch, capsys):
    ro = frame_dir / "ro"
    ro.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, *a, **k: False if Path(p) == ro and mode & os.W_OK
                        else real_access(p, mode, *a, **k))
    rc = main(["process", str(frame_dir / "field.png"), "--csv", str(ro / "s.csv")])
    err = capsys.readouterr().err
    assert rc == EXIT_INPUT and "is not writable" in err and len(err.strip().splitlines()) == 1
    # the operating system refusing at the last step (a folder made read-only meanwhile) is one line too
    monkeypatch.setattr(os, "access", real_access)

    def denied(src, dst):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(dst))

    monkeypatch.setattr(os, "replace", denied)
    rc = main(["process", str(frame_dir / "field.png"), "--sigma-psf", "0.8", "--csv", str(ro / "s.csv")])
    err = capsys.readouterr().err
    assert rc == EXIT_ERROR
    assert err.strip() == f"startrack process: error: {os.strerror(errno.EACCES)}: {str(ro / 's.csv')!r}"
    assert not list(ro.iterdir())


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root writes into read-only folders")
def test_real_read_only_folder(frame_dir):
    ro = frame_dir / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        p = subprocess.run([sys.executable, "-m", "startrack", "process", "field.png", "--csv", "ro/s.csv"],
                           cwd=frame_dir, capture_output=True, timeout=TIMEOUT_S, env=_env())
    finally:
        ro.chmod(0o755)
    assert p.returncode == EXIT_INPUT and b"Traceback" not in p.stderr and b"not writable" in p.stderr


def test_ctrl_c_during_solve_is_one_line(frame_dir, monkeypatch, capsys):
    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr("startrack.commands.solve.solve_frame", interrupted)
    rc = main(["solve", str(frame_dir / "field.png"), "--fov-deg", "10"])
    assert rc == EXIT_INTERRUPT
    assert capsys.readouterr().err == "startrack solve: interrupted\n"


def test_a_bug_is_one_line_with_a_hint_and_debug_shows_the_stack(frame_dir, monkeypatch, capsys):
    def broken(*a, **k):
        raise RuntimeError("something deep failed")

    monkeypatch.setattr("startrack.commands.process.process_frame", broken)
    rc = main(["process", str(frame_dir / "field.png")])
    err = capsys.readouterr().err
    assert rc == EXIT_ERROR and "Traceback" not in err
    assert err == ("startrack process: internal error: RuntimeError: something deep failed "
                   "(rerun with --debug to see where)\n")
    for argv in (["--debug", "process", str(frame_dir / "field.png")],
                 ["process", str(frame_dir / "field.png"), "--debug"]):
        rc = main(argv)
        err = capsys.readouterr().err
        assert rc == EXIT_ERROR and "Traceback (most recent call last)" in err and "something deep failed" in err
    # a StartrackError with --debug: the stack, then the usual line and exit code 2
    rc = main(["process", str(frame_dir / "field.png"), "--truth", "missing.csv", "--debug"])
    err = capsys.readouterr().err
    assert rc == EXIT_INPUT and "Traceback" in err and err.strip().splitlines()[-1].startswith("startrack process:")


# ---------------------------------------------------------------------------
# progress on a terminal


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_bar_only_on_a_terminal(tmp_path, monkeypatch, capsys):
    names = []
    for seed in (1, 2):
        det = Detector((160, 160), read_noise_e=5.0, offset_adu=100.0)
        frame, truth, settings = render_field((160, 160), 70, PixelGaussian(0.8), det, seed, flux_range_e=(2e4, 6e4),
                                              min_separation=9.0)
        names.append(str(save_render(tmp_path / f"f{seed}.png", frame, truth, settings)[0]))
    args = ["calibrate", "blind", *names, "--sigma-psf", "0.8", "--out", str(tmp_path / "lut")]
    assert main(args) == 0
    assert capsys.readouterr().err == ""  # stderr is not a terminal: no bar
    tty = _Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    assert main(args) == 0
    assert "frames:" in tty.getvalue() and "/2 [" in tty.getvalue()
    tty.seek(0)
    tty.truncate()
    assert main(args + ["--no-progress"]) == 0
    assert tty.getvalue() == ""


class _Unsolved:
    """What solve_frame returns for a frame it cannot solve (enough for the command to print it)."""

    solved, reason, epoch = False, "not solved (stub)", 2000.0

    def to_dict(self):
        return {"solved": False, "reason": self.reason}


def test_solve_says_what_it_does_on_a_terminal(frame_dir, monkeypatch):
    # the identification itself is stubbed: only what the command shows while it runs is tested here
    monkeypatch.setattr("startrack.commands.solve.solve_frame",
                        lambda *a, **k: (_Unsolved(), Table({"x": []}, meta={"sigma_psf": 0.8})))
    tty = _Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    assert main(["solve", str(frame_dir / "field.png"), "--fov-deg", "30"]) == 1
    assert tty.getvalue().startswith("solving field.png: identifying the stars in the catalogue")
    assert tty.getvalue().endswith("\r\033[K")  # the status line is erased when the step ends
    tty.seek(0)
    tty.truncate()
    shutil.copy(frame_dir / "field.png", frame_dir / "b.png")
    main(["solve", str(frame_dir / "field.png"), str(frame_dir / "b.png"), "--fov-deg", "10"])
    assert "2/2" in tty.getvalue()
    tty.seek(0)
    tty.truncate()
    main(["solve", str(frame_dir / "field.png"), str(frame_dir / "b.png"), "--fov-deg", "10", "--no-progress"])
    assert tty.getvalue() == ""
    monkeypatch.setattr(sys, "stderr", io.StringIO())  # not a terminal: nothing either
    main(["solve", str(frame_dir / "field.png"), "--fov-deg", "30"])
    assert sys.stderr.getvalue() == ""


def test_study_progress_only_on_a_terminal(tmp_path, monkeypatch, capsys):
    argv = ["study", "run", "--grid", "--trials", "200", "--block", "100", "--out"]
    assert main(argv + [str(tmp_path / "a")]) == 0
    assert capsys.readouterr().err == ""
    tty = _Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    assert main(argv + [str(tmp_path / "b")]) == 0
    assert "study: 100%" in tty.getvalue() and "2/2" in tty.getvalue()
    tty.seek(0)
    tty.truncate()
    assert main(argv + [str(tmp_path / "c"), "--no-progress"]) == 0
    assert tty.getvalue() == ""
