"""A Dask scheduler address that is wrong, silent, foreign or without workers ends in a clear error within seconds.

Every server here listens on 127.0.0.1 only, in a daemon thread that stops by
itself (an accept timeout and a deadline); every wait is bounded.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time

import pytest
from study_util import small_cfg

from startrack.errors import ParameterError, StudyError
from startrack.study import run_study, schedulers
from startrack.study.engine import run_task
from startrack.study.schedulers import MAX_LOCAL_WORKERS, check_address, dask_client, probe_scheduler

distributed = pytest.importorskip("distributed")

LIMIT_S = 10.0  # every case must end well within this, s


@contextlib.contextmanager
def tcp_server(reply: bytes | None, life_s: float = 20.0):
    """Accept connections on 127.0.0.1; send `reply` after the first bytes arrive (None: never answer)."""
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    srv.settimeout(0.2)
    stop = threading.Event()
    conns = []

    def serve():
        end = time.monotonic() + life_s
        while not stop.is_set() and time.monotonic() < end:
            try:
                c, _ = srv.accept()
            except OSError:
                continue
            conns.append(c)
            if reply is not None:
                c.settimeout(1.0)
                with contextlib.suppress(OSError):
                    c.recv(4096)
                    c.sendall(reply)
        for c in conns:
            c.close()
        srv.close()

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        yield f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    finally:
        stop.set()
        th.join(5.0)


def slow_task(cfgd, task):
    time.sleep(0.3)
    return run_task(cfgd, task)


def free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def timed_error(exc_type, match, fn, *a, **kw):
    t0 = time.monotonic()
    with pytest.raises(exc_type, match=match) as info:
        fn(*a, **kw)
    elapsed = time.monotonic() - t0
    assert elapsed < LIMIT_S, f"took {elapsed:.1f} s"
    return info.value, elapsed


def test_silent_server_times_out(tmp_path):
    with tcp_server(None) as addr:
        err, dt = timed_error(StudyError, r"no Dask scheduler answered at `address`.*within 1\.5", run_study,
                              small_cfg(), tmp_path / "s", scheduler="dask", address=addr, connect_timeout=1.5)
    assert addr in str(err)
    assert 1.0 < dt < 1.5 + 4.0  # the timeout, not an immediate failure, and not a hang


def test_http_server_is_not_a_scheduler():
    http = b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
    with tcp_server(http) as addr:
        timed_error(StudyError, "is not a Dask scheduler", run_study, small_cfg(), scheduler="dask", address=addr,
                    connect_timeout=3.0)


def test_garbage_server_is_not_a_scheduler():
    # a length prefix of a few bytes followed by nothing: must not wait past the timeout
    with tcp_server(b"\x05\x00\x00\x00\x00\x00\x00\x00abc") as addr:
        timed_error(StudyError, "not a Dask scheduler|no Dask scheduler answered", probe_scheduler, addr, 2.0)


def test_nothing_listening_fails_fast():
    port = free_port()
    _, dt = timed_error(StudyError, f"cannot reach a Dask scheduler at `address` 'tcp://127.0.0.1:{port}'",
                        run_study, small_cfg(), scheduler="dask", address=f"127.0.0.1:{port}", connect_timeout=3.0)
    assert dt < 2.0


@pytest.mark.parametrize("address", [
    "foo bar:xx", "127.0.0.1", "tcp://127.0.0.1", "127.0.0.1:0", "127.0.0.1:70000", "127.0.0.1:-1",
    "http://127.0.0.1:8786", "tcp://:8786", "", "tcp://127.0.0.1:87a6", 8786, b"127.0.0.1:8786",
])
def test_bad_address_strings(address, tmp_path):
    _, dt = timed_error(ParameterError, "`address` must be", run_study, small_cfg(), tmp_path / "s",
                        scheduler="dask", address=address)
    assert dt < 1.0
    assert not (tmp_path / "s").exists()  # refused before anything is written


@pytest.mark.parametrize("address, expected", [
    ("127.0.0.1:8786", "tcp://127.0.0.1:8786"),
    ("tcp://127.0.0.1:8786", "tcp://127.0.0.1:8786"),
    (" TCP://sched.example.org:1 ", "tcp://sched.example.org:1"),
    ("[::1]:8786", "tcp://[::1]:8786"),
    ("node-3_a:65535", "tcp://node-3_a:65535"),
])
def test_good_address_strings(address, expected):
    assert check_address(address) == expected


@pytest.mark.parametrize("n", [-2, 0, 1.5, "2", True, MAX_LOCAL_WORKERS + 1])
def test_bad_worker_counts(n):
    with pytest.raises(ParameterError, match="`n_workers` must be an integer 1-"):
        run_study(small_cfg(), scheduler="dask", n_workers=n)
    with pytest.raises(ParameterError, match="`n_workers`"):
        dask_client(None, n)


@pytest.mark.parametrize("t", [0, -1, float("nan"), float("inf"), "x", None])
def test_bad_connect_timeouts(t):
    with pytest.raises(ParameterError, match="`connect_timeout` must be"):
        run_study(small_cfg(), scheduler="dask", address="127.0.0.1:8786", connect_timeout=t)


def test_scheduler_without_workers():
    with distributed.LocalCluster(n_workers=0, processes=False, protocol="tcp", host="127.0.0.1",
                                  dashboard_address=":0") as cluster:
        err, dt = timed_error(StudyError, "has no worker .waited 1.5 s", run_study, small_cfg(), scheduler="dask",
                              address=cluster.scheduler_address, connect_timeout=1.5)
        assert cluster.scheduler_address in str(err)
        assert dt >= 1.4


def test_worker_address_is_not_a_scheduler():
    with distributed.LocalCluster(n_workers=1, processes=False, protocol="tcp", host="127.0.0.1",
                                  dashboard_address=":0") as cluster:
        worker = next(iter(cluster.workers.values())).address
        timed_error(StudyError, "not a Dask scheduler .it says it is a 'Worker'", run_study, small_cfg(),
                    scheduler="dask", address=worker, connect_timeout=3.0)


def test_external_cluster_same_results(tmp_path):
    cfg = small_cfg()
    ref = run_study(cfg).table
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=":0") as cluster:
        addr = cluster.scheduler_address.removeprefix("tcp://")  # host:port form
        res = run_study(cfg, tmp_path / "x", scheduler="dask", address=addr, connect_timeout=5.0)
    assert res.complete
    for c in ("rms_x", "n_trials", "frac_offset_1"):
        assert list(res.table[c]) == list(ref[c])


def test_all_workers_lost_mid_run(tmp_path, monkeypatch):
    """Workers that vanish while tasks are pending: a StudyError after about `connect_timeout`, the folder resumes."""
    cfg = small_cfg()
    ref = run_study(cfg).table
    out = tmp_path / "lost"
    monkeypatch.setattr(schedulers, "run_task", slow_task)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=":0") as cluster:
        state = {"n": 0}

        def cb(done, total):
            state["n"] += 1
            if state["n"] == 1:  # after the first finished task, take every worker away
                cluster.scale(0)

        t0 = time.monotonic()
        with pytest.raises(StudyError, match="has no worker for 1.5 s .*run again to resume"):
            run_study(cfg, out, scheduler="dask", address=cluster.scheduler_address, connect_timeout=1.5,
                             callback=cb)
        assert time.monotonic() - t0 < LIMIT_S + 5
    res = run_study(cfg, out)
    assert res.complete
    assert list(res.table["rms_x"]) == list(ref["rms_x"])
