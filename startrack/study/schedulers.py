"""Where the tasks of a study run: in this process, or on a Dask cluster.

Both runners take the study's canonical configuration (a plain dict,
:meth:`StudyConfig.to_dict`), the tasks still to do, ``on_done(task, result)``
(called in this process for every finished task, in completion order) and
``should_stop()`` (checked after each task). Results do not depend on the
runner or on the order: every task draws from its own random stream
(:func:`startrack.study.engine.block_rng`).

Nothing here waits without a bound. Before a cluster at ``address`` is used,
the address string is checked, the scheduler is asked who it is over the Dask
protocol (within `connect_timeout`, :data:`DEFAULT_CONNECT_TIMEOUT` s by
default), and at least one worker must be connected within the same time;
while the tasks run, a cluster left without any worker for `connect_timeout`
seconds ends the run with a :class:`~startrack.errors.StudyError` (the tasks
finished so far are kept by the caller).
"""

from __future__ import annotations

__all__ = [
    "SCHEDULERS",
    "DEFAULT_CONNECT_TIMEOUT",
    "MAX_LOCAL_WORKERS",
    "check_address",
    "check_workers",
    "check_timeout",
    "probe_scheduler",
    "run_local",
    "run_dask",
    "dask_client",
    "dask_map",
]

import asyncio
import logging
import math
import os
import re
import socket
import threading
import time
from concurrent.futures import CancelledError

from startrack.errors import ParameterError, StudyError
from startrack.study.engine import run_task

#: the ``scheduler`` values of :func:`startrack.study.run_study`
SCHEDULERS = ("local", "dask")

#: default seconds to wait for a Dask scheduler to answer, and for it to have a worker, s
DEFAULT_CONNECT_TIMEOUT = 3.0

#: most workers of a LocalCluster started by a study (processes or threads of this machine)
MAX_LOCAL_WORKERS = max(8, 4 * (os.cpu_count() or 1))

_HOST = re.compile(r"^(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9](?:[A-Za-z0-9_.-]{0,252}))$")


def check_address(address) -> str:
    """Return a Dask scheduler address as ``"tcp://host:port"``, or raise ParameterError.

    Parameters
    ----------
    address : str
        ``"tcp://host:port"`` or ``"host:port"``; host a name, an IPv4 address
        or a bracketed IPv6 address, port an integer 1-65535.

    Raises
    ------
    ParameterError
        Not a string of that form.
    """
    allowed = "'tcp://host:port' or 'host:port' with a port 1-65535"
    if not isinstance(address, str):
        raise ParameterError(f"`address` must be a string {allowed}, got {address!r}")
    s = address.strip()
    rest = s[len("tcp://"):] if s.lower().startswith("tcp://") else s
    host, sep, port = rest.rpartition(":")
    ok = (bool(sep) and "://" not in rest and _HOST.match(host) is not None
          and port.isascii() and port.isdigit() and 1 <= int(port) <= 65535)
    if not ok:
        raise ParameterError(f"`address` must be {allowed}, got {address!r}")
    return f"tcp://{host}:{int(port)}"


def check_workers(n_workers):
    """Return `n_workers` (None or an int 1..:data:`MAX_LOCAL_WORKERS`), or raise ParameterError."""
    if n_workers is None:
        return None
    if isinstance(n_workers, bool) or not isinstance(n_workers, int) and not hasattr(n_workers, "__index__"):
        raise ParameterError(f"`n_workers` must be an integer 1-{MAX_LOCAL_WORKERS} or None, got {n_workers!r}")
    n = int(n_workers)
    if not 1 <= n <= MAX_LOCAL_WORKERS:
        raise ParameterError(
            f"`n_workers` must be an integer 1-{MAX_LOCAL_WORKERS} or None (the default: 2), got {n_workers!r}")
    return n


def check_timeout(connect_timeout) -> float:
    """Return `connect_timeout` as a float, s, or raise ParameterError unless it is finite and > 0."""
    try:
        t = float(connect_timeout)
    except (TypeError, ValueError):
        t = float("nan")
    if isinstance(connect_timeout, bool) or not (math.isfinite(t) and t > 0):
        raise ParameterError(f"`connect_timeout` must be a finite number of seconds > 0, got {connect_timeout!r}")
    return t


async def _identity(address: str, timeout: float) -> dict:
    from distributed.comm import connect

    comm = await connect(address, timeout=timeout)
    try:
        await comm.write({"op": "identity"})
        return await comm.read()
    finally:
        comm.abort()


def probe_scheduler(address: str, timeout: float = DEFAULT_CONNECT_TIMEOUT) -> dict:
    """Ask the Dask scheduler at `address` who it is; return its identity (a dict).

    The connection, the Dask handshake and the ``identity`` request together
    are bounded by `timeout` (s), in a thread of their own, so that a peer
    that accepts TCP but never answers, or answers with another protocol,
    cannot stall the caller.

    Parameters
    ----------
    address : str
        As :func:`check_address` returns it.
    timeout : float
        s.

    Returns
    -------
    dict
        The scheduler's identity: ``type`` ("Scheduler"), ``n_workers``, ``workers``...

    Raises
    ------
    StudyError
        Nothing answers, the peer does not speak the Dask protocol in time,
        or what answers is not a Dask scheduler (e.g. a worker).
    """
    host, port = address[len("tcp://"):].rsplit(":", 1)
    where = f"`address` {address!r}"
    t0 = time.monotonic()
    try:  # a plain TCP connection first: tells "nothing listens" from "something else answers"
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except TimeoutError:
        raise StudyError(f"cannot reach a Dask scheduler at {where}: no TCP connection within {timeout:g} s "
                         "(raise `connect_timeout` for a slow network)") from None
    except OSError as exc:
        raise StudyError(f"cannot reach a Dask scheduler at {where}: {exc.strerror or exc}") from None
    total, timeout = timeout, max(timeout - (time.monotonic() - t0), 0.5)
    box = {}

    def target():
        try:
            box["reply"] = asyncio.run(asyncio.wait_for(_identity(address, timeout), timeout))
        except BaseException as exc:  # reported to the caller below (MemoryError: a foreign protocol)
            box["error"] = exc

    th = threading.Thread(target=target, name="startrack-dask-probe", daemon=True)
    th.start()
    th.join(timeout + 2.0)
    if th.is_alive() or isinstance(box.get("error"), (TimeoutError, asyncio.TimeoutError)):
        raise StudyError(f"no Dask scheduler answered at {where} within {total:g} s "
                         "(something accepts TCP there but does not speak the Dask protocol, or the host is slow; "
                         "raise `connect_timeout` for a slow network)")
    exc = box.get("error")
    if isinstance(exc, OSError):
        raise StudyError(f"cannot reach a Dask scheduler at {where} within {total:g} s: {exc}")
    if exc is not None:
        raise StudyError(f"what answers at {where} is not a Dask scheduler "
                         f"(its reply could not be read as the Dask protocol: {type(exc).__name__})")
    reply = box.get("reply")
    kind = reply.get("type") if isinstance(reply, dict) else None
    if kind != "Scheduler":
        raise StudyError(f"what answers at {where} is not a Dask scheduler (it says it is a {kind!r}); "
                         "give the scheduler's address")
    return reply


def run_local(cfgd: dict, todo: list, on_done, should_stop) -> None:
    """Run the tasks one after another in this process."""
    for t in todo:
        if should_stop():
            break
        on_done(t, run_task(cfgd, t))


def dask_client(address=None, n_workers=None, connect_timeout: float = DEFAULT_CONNECT_TIMEOUT,
                processes: bool = True):
    """A ``distributed.Client`` and the LocalCluster it owns (None when connected to `address`).

    Parameters
    ----------
    address : str, optional
        Scheduler of an existing cluster, ``"tcp://host:port"`` or
        ``"host:port"`` (:func:`check_address`); without it a LocalCluster of
        `n_workers` (default 2, at most :data:`MAX_LOCAL_WORKERS`)
        single-threaded workers is started, processes or (``processes=False``)
        threads.
    n_workers : int, optional
        Workers of the LocalCluster (ignored with `address`).
    connect_timeout : float
        Seconds to wait for the scheduler at `address` to answer as a Dask
        scheduler, and then for it to have at least one worker, s (default
        :data:`DEFAULT_CONNECT_TIMEOUT`).
    processes : bool
        LocalCluster workers are processes (True) or threads.

    Raises
    ------
    ParameterError
        A malformed `address`, a bad `n_workers` or `connect_timeout`.
    StudyError
        dask.distributed is not installed; nothing answers at `address`, or
        not a Dask scheduler, within `connect_timeout`; the scheduler has no
        worker within `connect_timeout`.
    """
    n_workers = check_workers(n_workers)
    connect_timeout = check_timeout(connect_timeout)
    if address is not None:
        address = check_address(address)
    try:
        from distributed import Client, LocalCluster
    except ImportError:  # dask is an optional extra
        raise StudyError("scheduler='dask' needs dask[distributed] (pip install startrack[dask])") from None
    if address is None:
        # its warnings (workers killed at close, tasks lost with a worker) are about what this module
        # handles and reports itself
        cluster = LocalCluster(n_workers=n_workers or 2, threads_per_worker=1, processes=processes,
                               dashboard_address=":0", silence_logs=logging.ERROR)
        try:
            return Client(cluster), cluster
        except BaseException:
            cluster.close()
            raise
    probe_scheduler(address, connect_timeout)
    try:
        client = Client(address, timeout=f"{connect_timeout}s")
    except (OSError, TimeoutError) as exc:
        raise StudyError(
            f"cannot reach the Dask scheduler at `address` {address!r} within {connect_timeout:g} s: {exc}"
        ) from None
    try:
        client.wait_for_workers(1, timeout=connect_timeout)
    except (OSError, TimeoutError):
        client.close()
        raise StudyError(f"the Dask scheduler at `address` {address!r} has no worker "
                         f"(waited {connect_timeout:g} s); start workers or raise `connect_timeout`") from None
    except BaseException:
        client.close()
        raise
    return client, None


def _n_workers(client, timeout: float) -> int | None:
    """Workers connected to the client's scheduler, or None when the scheduler does not answer in time."""
    try:
        return int(client.sync(client.scheduler.identity, n_workers=0, callback_timeout=timeout)["n_workers"])
    except Exception:  # the scheduler is gone or slow: the caller decides
        return None


def run_dask(cfgd: dict, todo: list, on_done, should_stop, *, address=None, n_workers=None,
             connect_timeout: float = DEFAULT_CONNECT_TIMEOUT, processes: bool = True) -> None:
    """Run the tasks on dask.distributed (see :func:`dask_client`); pending tasks are cancelled on a stop.

    Each task carries the (small) configuration itself, so that a task can
    run on any worker, also one that joins later. A cluster without any
    worker, or a scheduler that does not answer, for `connect_timeout` s while
    tasks are pending ends the run with StudyError, as do tasks the cluster
    cancels and a connection to the scheduler that breaks; a KeyboardInterrupt
    cancels the pending tasks, closes the client (and the LocalCluster) and
    propagates. The tasks finished before stay with the caller (``on_done``).
    """
    client, cluster = dask_client(address, n_workers, connect_timeout, processes)
    try:
        dask_map(client, run_task, [(t, (cfgd, t)) for t in todo], on_done, connect_timeout=connect_timeout,
                 resume="the finished tasks are kept: run again to resume", should_stop=should_stop)
    finally:
        try:
            client.close()
        finally:
            if cluster is not None:
                cluster.close()


def dask_map(client, fn, tasks, on_done, *, connect_timeout: float, resume: str, noun: str = "tasks",
             describe=None, on_error=None, should_stop=None) -> None:
    """Submit ``fn(*args)`` for every ``(key, args)`` of `tasks` and hand each result to ``on_done(key, result)``.

    Results are handed over as they arrive (in submission order among those
    that finish together). A cluster without any worker, or a scheduler that
    does not answer, for `connect_timeout` s while tasks are pending raises
    StudyError, as do tasks the cluster cancels and a broken connection to the
    scheduler; every message ends with `resume`. The pending tasks are
    cancelled on the way out (one request for all); closing the client is the
    caller's.

    Parameters
    ----------
    client : distributed.Client
    fn : callable
        Picklable function run on the workers.
    tasks : list of (key, tuple)
        A key (given back to `on_done`) and the arguments of each task.
    on_done : callable
        ``on_done(key, result)``, in the calling process.
    connect_timeout : float
        Seconds without a worker (or an answer) before the run ends.
    resume : str
        What the user can do, appended to every error.
    noun : str
        What the tasks are, for the messages ("tasks", "frames").
    describe : callable, optional
        ``describe(key)``: how a message names one task (default "a task (key)").
    on_error : callable, optional
        ``on_error(key, exc) -> result`` for a task that raised (e.g. its
        worker died: ``KilledWorker``); default: the exception propagates.
    should_stop : callable, optional
        Checked after each result; True ends the run (pending tasks cancelled).
    """
    from distributed import wait

    describe = describe or (lambda key: f"a task ({key})")
    futs = {}
    try:
        for key, args in tasks:
            futs[client.submit(fn, *args, pure=False)] = key
        order = {f: i for i, f in enumerate(futs)}
        pending = set(futs)
        poll = max(0.2, min(2.0, connect_timeout / 4))  # s between looks at the cluster while nothing finishes
        starved_since = None
        while pending:
            try:
                done, pending = wait(pending, timeout=poll, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            except CancelledError as exc:
                raise StudyError(f"the Dask cluster cancelled pending {noun} ({exc}); {resume}") from None
            except OSError as exc:
                raise StudyError(f"lost the connection to the Dask scheduler ({exc}); {resume}") from None
            for f in sorted(done, key=order.__getitem__):
                try:
                    res = f.result()
                except CancelledError:
                    raise StudyError(f"the Dask cluster cancelled {describe(futs[f])}; {resume}") from None
                except Exception as exc:
                    if on_error is None:
                        raise
                    res = on_error(futs[f], exc)
                on_done(futs[f], res)
                if should_stop is not None and should_stop():
                    return
            if done:
                starved_since = None
                continue
            nw = _n_workers(client, connect_timeout)
            if nw:
                starved_since = None
                continue
            now = time.monotonic()
            starved_since = starved_since or now
            if now - starved_since >= connect_timeout:
                what = "has no worker" if nw == 0 else "does not answer"
                raise StudyError(f"the Dask cluster {what} for {connect_timeout:g} s with {len(pending)} {noun} "
                                 f"pending; {resume}")
    finally:
        if futs:  # one request for all (a cancel per future is a round trip each)
            client.cancel(list(futs))

