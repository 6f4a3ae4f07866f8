"""Where the tasks of a study run: in this process, or on a Dask cluster.

Both runners take the study's canonical configuration (a plain dict,
:meth:`StudyConfig.to_dict`), the tasks still to do, ``on_done(task, result)``
(called in this process for every finished task, in completion order) and
``should_stop()`` (checked after each task). Results do not depend on the
runner or on the order: every task draws from its own random stream
(:func:`startrack.study.engine.block_rng`).
"""

from __future__ import annotations

__all__ = ["SCHEDULERS", "run_local", "run_dask", "dask_client"]

from startrack.errors import StudyError
from startrack.study.engine import run_task

#: the ``scheduler`` values of :func:`startrack.study.run_study`
SCHEDULERS = ("local", "dask")


def run_local(cfgd: dict, todo: list, on_done, should_stop) -> None:
    """Run the tasks one after another in this process."""
    for t in todo:
        if should_stop():
            break
        on_done(t, run_task(cfgd, t))


def dask_client(address=None, n_workers=None, connect_timeout: float = 3.0, processes: bool = True):
    """A ``distributed.Client`` and the LocalCluster it owns (None when connected to `address`).

    Parameters
    ----------
    address : str, optional
        Scheduler of an existing cluster; without it a LocalCluster of
        `n_workers` (default 2) single-threaded workers is started, processes
        or (``processes=False``) threads.
    connect_timeout : float
        Seconds to wait for the scheduler at `address`, s.

    Raises
    ------
    StudyError
        dask.distributed is not installed, or `address` does not answer in time.
    """
    try:
        from distributed import Client, LocalCluster
    except ImportError:  # dask is an optional extra
        raise StudyError("scheduler='dask' needs dask[distributed] (pip install startrack[dask])") from None
    if address:
        try:
            client = Client(address, timeout=f"{connect_timeout}s")
        except (OSError, TimeoutError) as exc:
            raise StudyError(
                f"cannot reach the Dask scheduler at `address` {address!r} within {connect_timeout} s: {exc}"
            ) from None
        return client, None
    cluster = LocalCluster(n_workers=n_workers or 2, threads_per_worker=1, processes=processes, dashboard_address=":0")
    return Client(cluster), cluster


def run_dask(cfgd: dict, todo: list, on_done, should_stop, *, address=None, n_workers=None,
             connect_timeout: float = 3.0, processes: bool = True) -> None:
    """Run the tasks on dask.distributed (see :func:`dask_client`); pending tasks are cancelled on a stop."""
    client, cluster = dask_client(address, n_workers, connect_timeout, processes)
    try:
        from distributed import as_completed

        cfg_f = client.scatter(cfgd, broadcast=True)
        futs = {}
        for t in todo:
            f = client.submit(run_task, cfg_f, t, pure=False)
            futs[f] = t
        for f in as_completed(list(futs)):
            t = futs[f]
            on_done(t, f.result())
            if should_stop():
                for g in futs:
                    g.cancel()
                break
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
