"""Batches on Dask: the same results as the serial run; an address where no scheduler answers fails in seconds."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from batch_util import SETTINGS, make_frames, read_results

from startrack.batch import process_batch
from startrack.cli import main
from startrack.errors import StudyError

distributed = pytest.importorskip("distributed")
HERE = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    return make_frames(tmp_path_factory.mktemp("frames"))


def test_dask_local_cluster_identical_to_serial(frames, tmp_path, capsys):
    bad = tmp_path / "junk.png"
    bad.write_bytes(b"junk")
    fr = [str(p) for p in frames] + [str(bad)]
    args = ["--sigma-psf", "0.7", "--fov-deg", "4", "--no-progress"]
    assert main(["process", *fr, "--out", str(tmp_path / "serial"), *args]) == 1
    assert main(["process", *fr, "--out", str(tmp_path / "dask"), "--scheduler", "dask", "--workers", "2",
                 *args]) == 1
    cap = capsys.readouterr()
    assert f"{len(frames)} done now, 0 done before, 1 failed" in cap.out and "junk.png" in cap.err
    serial, dask = read_results(tmp_path / "serial"), read_results(tmp_path / "dask")
    assert len(serial) == len(frames) and dask == serial
    assert (tmp_path / "dask" / "junk.error.json").read_text() == (tmp_path / "serial" / "junk.error.json").read_text()


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def silent_server(life_s: float = 15.0):
    """Accepts TCP connections on 127.0.0.1 and never answers."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    srv.settimeout(0.2)
    stop, conns = threading.Event(), []

    def serve():
        end = time.monotonic() + life_s
        while not stop.is_set() and time.monotonic() < end:
            with contextlib.suppress(OSError):
                conns.append(srv.accept()[0])
        for c in conns:
            c.close()
        srv.close()

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        yield f"127.0.0.1:{srv.getsockname()[1]}"
    finally:
        stop.set()
        th.join(5.0)


def test_unreachable_address_is_a_clear_error_within_seconds(frames, tmp_path):
    t0 = time.monotonic()
    with pytest.raises(StudyError, match="cannot reach a Dask scheduler"):
        process_batch(frames[:2], tmp_path / "o", scheduler="dask", address=f"127.0.0.1:{_closed_port()}",
                      connect_timeout=0.5, **SETTINGS)
    assert time.monotonic() - t0 < 5
    assert not list((tmp_path / "o").glob("*.process.json"))
    t0 = time.monotonic()
    with silent_server() as addr, pytest.raises(StudyError, match="no Dask scheduler answered"):
        process_batch(frames[:2], tmp_path / "o", scheduler="dask", address=addr, connect_timeout=0.5, **SETTINGS)
    assert time.monotonic() - t0 < 6


def test_unreachable_address_from_the_command_line(frames, tmp_path, capsys):
    t0 = time.monotonic()
    rc = main(["process", str(frames[0]), "--out", str(tmp_path / "o"), "--sigma-psf", "0.7",
               "--scheduler", "dask", "--address", f"127.0.0.1:{_closed_port()}"])
    assert rc == 2 and time.monotonic() - t0 < 10   # default connect timeout 3 s
    assert "cannot reach a Dask scheduler at `address` 'tcp://127.0.0.1:" in capsys.readouterr().err


def test_ctrl_c_on_dask_stops_quietly_and_a_rerun_finishes(frames, tmp_path):
    """SIGINT to the process group (what Ctrl-C sends) while the cluster works: one line, no worker tracebacks."""
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), str(HERE.parents[1])]))
    log = tmp_path / "stderr.txt"
    with open(log, "wb") as err:
        proc = subprocess.Popen([sys.executable, str(HERE / "batch_util.py"), "--dask", str(out), *map(str, frames)],
                                env=env, stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        while len(list(out.glob("*.process.json"))) < 1 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(30) == 130
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    assert log.read_text().strip() == "interrupted"
    n_before = len(list(out.glob("*.process.json")))
    assert 1 <= n_before < len(frames)
    for p in out.glob("*.process.json"):
        json.loads(p.read_text())
    res = process_batch(frames, out, **SETTINGS)
    assert res.complete and res.n_skipped == n_before
    ref = process_batch(frames, tmp_path / "ref", **SETTINGS)
    assert ref.complete and read_results(out) == read_results(tmp_path / "ref")
