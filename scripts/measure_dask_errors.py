"""Time from ``run_study(scheduler="dask", ...)`` to its error, for addresses that are not a usable Dask scheduler.

Every case runs on the loopback interface with the default ``connect_timeout``
(:data:`startrack.study.schedulers.DEFAULT_CONNECT_TIMEOUT`); the servers are
threads of this process that stop by themselves.

    python scripts/measure_dask_errors.py       # markdown table on stdout
"""

from __future__ import annotations

import argparse
import contextlib
import socket
import threading
import time

from distributed import LocalCluster

from startrack.errors import StartrackError
from startrack.study import StudyConfig, run_study

CFG = StudyConfig(scenario="tracking", sigma_psf=[0.6], n_photons=[1e4], roi=[3], estimators=["cog"],
                  n_trials=200, block_size=100, seed=1)


@contextlib.contextmanager
def server(reply):
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    srv.settimeout(0.2)
    stop = threading.Event()

    def serve():
        conns = []
        end = time.monotonic() + 30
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
        th.join(5)


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def attempt(**kw):
    t0 = time.perf_counter()
    try:
        run_study(CFG, scheduler="dask", **kw)
    except StartrackError as exc:
        return time.perf_counter() - t0, f"{type(exc).__name__}: {str(exc)[:90]}..."
    return time.perf_counter() - t0, "no error"


def main():
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    rows = []
    with server(None) as a:
        rows.append(("accepts TCP, never answers", *attempt(address=a)))
    with server(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n") as a:
        rows.append(("answers with HTTP", *attempt(address=a)))
    rows.append(("nothing listens", *attempt(address=f"127.0.0.1:{free_port()}")))
    rows.append(("`address='foo bar:xx'`", *attempt(address="foo bar:xx")))
    rows.append(("`n_workers=-2`", *attempt(n_workers=-2)))
    with LocalCluster(n_workers=0, processes=False, protocol="tcp", host="127.0.0.1", dashboard_address=":0") as c:
        rows.append(("a scheduler with no workers", *attempt(address=c.scheduler_address)))
        w = LocalCluster(n_workers=1, processes=False, protocol="tcp", host="127.0.0.1", dashboard_address=":0")
        with w:
            rows.append(("the address of a worker", *attempt(address=next(iter(w.workers.values())).address)))
    print("| address | time to the error, s | error |")
    print("|---|---|---|")
    for label, dt, msg in rows:
        print(f"| {label} | {dt:.2f} | {msg.replace('|', '/')} |")


if __name__ == "__main__":
    main()
