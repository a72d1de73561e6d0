"""Sweeps on Dask: a local cluster of single-threaded worker processes (or an existing
scheduler), the runs submitted in a moving window, results handed back as they finish.

Dask comes with the ``studies`` extra; without it this module still imports, and
:func:`dask_client` raises a one-line :class:`~backlash_mpc.errors.MissingExtraError`.
"""

from __future__ import annotations

import contextlib
import importlib
import itertools
import logging
import os
import re
import warnings
from collections.abc import Callable, Iterator
from typing import Any

from .._extras import require
from ..errors import BacklashMPCError
from .study import Run

__all__ = [
    "SweepError",
    "dask_client",
    "default_workers",
    "group_spec",
    "run_on_dask",
    "workers_ignore_ctrl_c",
]


#: What needs Dask, as the error for a missing ``studies`` extra says it.
DASK_FEATURE = "a sweep on more than one worker (or on --scheduler)"


class SweepError(BacklashMPCError):
    """A sweep cannot start or a run of it failed.

    Examples
    --------
    >>> from backlash_mpc.errors import BacklashMPCError
    >>> error = SweepError("run p0-r1: valves.backlash: expected a value >= 0, got -1.0")
    >>> isinstance(error, BacklashMPCError)
    True
    """


_SCHEDULER = re.compile(r"((tcp|tls|ucx|ws|wss)://)?([A-Za-z0-9._-]+|\[[0-9A-Fa-f:.]+\]):(\d{1,5})/?")


def check_scheduler(address: Any) -> str:
    """A Dask scheduler address, ``[tcp://]HOST:PORT`` (or tls, ucx, ws, wss); refused here,
    before anything is created, instead of by Dask after the output directory exists.

    Parameters
    ----------
    address : object
        The ``--scheduler`` option's value.

    Returns
    -------
    str
        The address, as given.

    Raises
    ------
    SweepError
        Not a string of the form ``[SCHEME://]HOST:PORT`` with a port in 1–65535.

    Examples
    --------
    >>> check_scheduler("tcp://127.0.0.1:8786"), check_scheduler("scheduler.local:8786")
    ('tcp://127.0.0.1:8786', 'scheduler.local:8786')
    >>> check_scheduler("127.0.0.1")
    Traceback (most recent call last):
    ...
    backlash_mpc.workflow.cluster.SweepError: --scheduler: expected a Dask scheduler ... got '127.0.0.1'
    """
    m = _SCHEDULER.fullmatch(address) if isinstance(address, str) else None
    if m is None or not 0 < int(m.group(4)) < 65536:
        raise SweepError(f"--scheduler: expected a Dask scheduler address tcp://HOST:PORT, got {address!r}")
    return address


def _warm_up() -> int:
    """Imported on every worker before the clock starts (numpy, scipy, the solver)."""
    importlib.import_module("backlash_mpc.workflow.sweep")
    importlib.import_module("backlash_mpc.workflow.strategies")
    return os.getpid()


def default_workers() -> int:
    """The cores this process may use.

    Returns
    -------
    int
        The cores in this process's affinity mask (the CPU count where there is none), at
        least 1.

    Examples
    --------
    >>> default_workers() >= 1
    True
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def workers_ignore_ctrl_c() -> Iterator[None]:
    """Within: SIGINT ignored, so that the worker processes started here ignore it (an ignored
    signal survives exec) and a Ctrl-C reaches only this process, which then saves its runs
    and shuts the cluster down. Outside the main thread (which alone has signal handlers)
    it does nothing.

    Yields
    ------
    None

    Examples
    --------
    >>> import signal
    >>> with workers_ignore_ctrl_c():
    ...     signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    True
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


# The local cluster runs many short, uniform tasks and shares the machine with this process:
# keep the bookkeeping small. The workers' statistical profiler samples every thread each
# 10 ms (about half of a worker's overhead for runs of ~0.1 s, and without a dashboard nobody
# sees it); work stealing has nothing to balance; the event-loop tick monitor and the system
# monitor only feed the dashboard. Every submitted run goes to a worker at once (the
# scheduler's default holds back all but about one per thread, so that each worker waits for
# a scheduler round trip after every run: a third of the sweep's time on a busy machine); the
# sweep's own window bounds what is in flight.
_LOCAL_CONFIG = {
    "distributed.scheduler.worker-saturation": float("inf"),
    "distributed.worker.profile.enabled": False,
    "distributed.scheduler.work-stealing": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
}


@contextlib.contextmanager
def dask_client(workers: int, scheduler: str | None) -> Iterator[tuple[Any, int]]:
    """A ``distributed.Client`` on the given scheduler, or on a local cluster of ``workers``
    single-threaded processes bound to 127.0.0.1; yields it and its number of worker threads.

    Parameters
    ----------
    workers : int
        The local cluster's worker processes (not used with ``scheduler``).
    scheduler : str or None
        An existing scheduler's address (checked by :func:`check_scheduler`), or None for a
        local cluster.

    Yields
    ------
    client : distributed.Client
        The client, its workers warmed up (the package imported on each).
    threads : int
        The number of worker threads.

    Raises
    ------
    MissingExtraError
        The ``studies`` extra (Dask) is not installed.
    SweepError
        The scheduler cannot be reached, or no worker joined it within 60 s.

    Examples
    --------
    Nothing starts until the context is entered (a sweep enters it once its output
    directory is checked):

    >>> context = dask_client(2, None)
    >>> hasattr(context, "__enter__")
    True
    """
    require("studies", DASK_FEATURE, "dask", "distributed")
    from distributed import Client, LocalCluster

    cluster = None
    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError, ValueError, TypeError) as exc:
                raise SweepError(f"--scheduler: cannot connect to {scheduler} ({exc})") from None
        else:
            import dask

            with dask.config.set(_LOCAL_CONFIG), workers_ignore_ctrl_c(), warnings.catch_warnings():
                # the scheduler's HTTP server falls back to a free port when 8787 is taken (by
                # another cluster): nothing the user needs to act on
                warnings.filterwarnings("ignore", message=r"Port \d+ is already in use", category=UserWarning)
                cluster = LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=None,
                    memory_limit=0,  # no memory polling: a run holds a few MB
                    silence_logs=logging.ERROR,
                )
            client = Client(cluster)
        try:
            try:
                client.wait_for_workers(1, timeout=60)
            except TimeoutError:
                raise SweepError(f"--scheduler: no worker joined {scheduler} within 60 s") from None
            client.run(_warm_up)
            threads = sum(client.nthreads().values())
            yield client, threads
        except KeyboardInterrupt:
            _quiet_teardown()
            raise
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def _quiet_teardown() -> None:
    """After a Ctrl-C, the in-flight tasks' connections are cut while the cluster shuts down;
    Dask and tornado log each one as an error. Nothing is lost (the finished runs are saved),
    so keep the terminal to the one line that says so."""
    for name in ("distributed", "tornado", "tornado.application", "asyncio"):
        logging.getLogger(name).setLevel(logging.CRITICAL)


def group_spec(group: list[Run]) -> dict[str, Any]:
    """A group's task as :func:`run_on_dask` hands it to the task function
    (``sweep.run_group``): its runs' ids and scenario dicts, in order.

    Parameters
    ----------
    group : list of Run
        The group's runs.

    Returns
    -------
    dict
        ``{"runs": [{"run_id": ..., "data": ...}, ...]}``.

    Examples
    --------
    >>> from backlash_mpc.workflow.study import Run
    >>> group_spec([Run(0, 0, 0, (), {"x": 1}, "p0-r0")])
    {'runs': [{'run_id': 'p0-r0', 'data': {'x': 1}}]}
    """
    return {"runs": [{"run_id": r.run_id, "data": r.data} for r in group]}


def run_on_dask(
    client: Any,
    task: Callable[[dict[str, Any]], tuple[list[list[dict[str, Any]]], str | None]],
    groups: list[list[Run]],
    window: int,
    on_done: Callable[[Run, list[dict[str, Any]]], None],
    describe: Callable[[Run], str],
) -> None:
    """Run ``task`` on each group of runs (``{"runs": [{"run_id", "data"}, ...]}``), at most
    ``window`` groups at a time, and hand each run's rows to ``on_done`` as its group
    arrives. A run that failed with a project error (the task's second value, in words)
    stops the sweep with a :class:`SweepError` naming the run (``describe``), after the rows
    of the runs before it in its group are handed over.

    Parameters
    ----------
    client : distributed.Client
        The client (:func:`dask_client`).
    task : callable
        ``task({"runs": [...]}) -> (rows per finished run, error or None)``: one group, on a
        worker (:func:`~backlash_mpc.workflow.sweep.run_group`).
    groups : list of list of Run
        The runs to do, in groups (one task each).
    window : int
        The most groups submitted at a time (the window is topped up as half of it finishes).
    on_done : callable
        ``on_done(run, rows)``, called in this process for each finished run.
    describe : callable
        ``describe(run) -> str``: the run in words, for the error of a failed run.

    Raises
    ------
    SweepError
        A run failed with a project error (the groups still pending are cancelled).
    Exception
        A run failed with any other error (re-raised with its traceback).

    Examples
    --------
    On an in-process cluster (threads, no network, nothing to set up):

    >>> from distributed import Client
    >>> from backlash_mpc.workflow.study import Run
    >>> runs = [Run(0, r, r, (), {"x": r}, f"p0-r{r}") for r in range(3)]
    >>> def square(payload):
    ...     return [[{"y": run["data"]["x"] ** 2}] for run in payload["runs"]], None
    >>> done = {}
    >>> with Client(processes=False, n_workers=1, threads_per_worker=1, dashboard_address=None) as client:
    ...     run_on_dask(client, square, [runs[:2], runs[2:]], 2,
    ...                 lambda run, rows: done.update({run.run_id: rows[0]["y"]}), lambda run: run.run_id)
    >>> sorted(done.items())
    [('p0-r0', 0), ('p0-r1', 1), ('p0-r2', 4)]
    """
    from distributed import as_completed

    by_key = {f"backlash-run-{g[0].run_id}": g for g in groups}  # (a group's task key: its first run's)
    queue = iter(by_key.items())

    def submit(count: int) -> list[Any]:
        # One client.map per batch: one graph update for the scheduler instead of one per group.
        batch = list(itertools.islice(queue, count))
        if not batch:
            return []
        return list(
            client.map(
                task,
                [group_spec(g) for _, g in batch],
                key=[k for k, _ in batch],
            )
        )

    futures = submit(window)
    live = set(futures)
    # Results are fetched in the background, so this thread only waits on a condition (a
    # Ctrl-C there is clean) and never blocks inside a Dask call.
    ac = as_completed(futures, with_results=True, raise_errors=False)
    try:
        for fut, result in ac:
            live.discard(fut)
            group = by_key[fut.key]
            if fut.status == "error":
                _, exc, tb = result
                if isinstance(exc, BacklashMPCError):
                    raise SweepError(f"{describe(group[0])}: {exc}") from None
                raise exc.with_traceback(tb)
            rows, error = result
            for run, one in zip(group, rows, strict=False):
                on_done(run, one)
            if error is not None:
                raise SweepError(f"{describe(group[len(rows)])}: {error}")
            if len(live) <= window // 2:  # top the window up, half of it at a time
                for f in submit(window - len(live)):
                    live.add(f)
                    ac.add(f)
    finally:
        for f in live:
            f.cancel()
