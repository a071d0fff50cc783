"""Running a sweep's tasks: serially, on a Dask ``LocalCluster``, or on a Dask scheduler.

The parts folder is created only once the workers are there (a scheduler that cannot be
reached leaves nothing behind); each finished task's row is written as it arrives, so that
an interrupted sweep resumes where it stopped.
"""

from __future__ import annotations

import os
import time
from contextlib import contextmanager
from pathlib import Path

#: each worker of a local cluster renders on one core: Mesa's llvmpipe would otherwise start
#: a thread per core in every worker (a single process does render faster with them)
WORKER_ENV = {
    "PYOPENGL_PLATFORM": "egl",
    "LP_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
}
#: seconds to reach a Dask scheduler and hear it answer: a scheduler on the same network
#: answers within a fraction of that; longer is an address where nothing (or no Dask) listens
CONNECT_TIMEOUT_S = 10.0


def local_cluster(workers: int):
    """A Dask ``LocalCluster`` of ``workers`` processes, one thread each, with
    ``WORKER_ENV`` (set around their start: they inherit it)."""
    from dask.distributed import LocalCluster

    saved = {k: os.environ.get(k) for k in WORKER_ENV}
    os.environ.update(WORKER_ENV)
    try:
        return LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=40
        )
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def check_scheduler(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """A ``ValueError`` (one line, naming ``address``) unless a Dask scheduler answers there
    within ``timeout_s`` seconds. Dask's own connect waits for the handshake's reply without
    a limit: a socket that accepts and never answers would hang it."""
    import asyncio

    from distributed.comm import connect

    async def probe():
        comm = await asyncio.wait_for(connect(address, timeout=timeout_s), timeout_s)
        await comm.close()

    from concurrent.futures import ThreadPoolExecutor

    try:
        with ThreadPoolExecutor(1) as pool:  # its own event loop: the caller may be running one
            pool.submit(asyncio.run, probe()).result()
    except ValueError as exc:  # a malformed address
        raise ValueError(f"--scheduler {address}: {' '.join(str(exc).split())}") from None
    except (OSError, asyncio.TimeoutError):  # refused, no such host, or no answer in time
        raise ValueError(
            f"--scheduler {address}: no Dask scheduler answered within {timeout_s:g} s "
            "(is it running, and is the address tcp://HOST:PORT?)"
        ) from None


@contextmanager
def _client(workers: int, scheduler: str | None, timeout_s: float):
    """A Dask client of a new ``LocalCluster`` or of ``scheduler``; None to run serially."""
    if workers == 0 and scheduler is None:
        yield None
        return
    from dask.distributed import Client

    if scheduler is not None:
        check_scheduler(scheduler, timeout_s)
    cluster = local_cluster(workers) if scheduler is None else None
    client = Client(scheduler or cluster, timeout=timeout_s)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _n_workers(client) -> int:
    return 1 if client is None else max(1, sum(client.nthreads().values()))


def _run_all(todo: list[dict], parts: Path, client, retries: int, progress) -> None:
    from ibs_force.sweep.store import write_part
    from ibs_force.sweep.tasks import run_task

    if client is None:
        for t in todo:
            write_part(parts, run_task(t))
            if progress:
                progress()
        return
    from dask.distributed import as_completed

    futures = client.map(run_task, todo, key=[f"ibs-task-{t['task_id']}" for t in todo], retries=retries, pure=False)
    for fut in as_completed(futures):
        write_part(parts, fut.result())
        if progress:
            progress()


def run_sweep(
    tasks: list[dict],
    parts: Path,
    workers: int = 0,
    scheduler: str | None = None,
    progress=None,
    retries: int = 3,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
    announce=None,
) -> dict:
    """Run the tasks not yet in ``parts`` (a folder of one Parquet file per task).

    Parameters
    ----------
    tasks : the sweep's tasks (``expand_tasks``).
    parts : the folder of finished tasks' rows; created once the workers are there.
    workers : 0: serially in this process; else a ``LocalCluster`` of that many processes.
    scheduler : the address of a running Dask scheduler instead (its workers run the tasks).
    progress : called with no arguments after each task.
    retries : times a task lost with its worker is run again.
    connect_timeout_s : seconds for the scheduler to answer (``check_scheduler``).
    announce : if given, the first tasks run here first (``timed_tasks``) and
        ``announce(task_s, tasks_left, n_workers)`` is called before the others start
        (the command line prints its estimate of the time from it).

    Returns
    -------
    dict
        {"done": tasks run, "skipped": tasks already done, "seconds": wall time}.
    """
    from ibs_force.sweep.store import done_ids, write_part
    from ibs_force.sweep.tasks import timed_tasks

    have = done_ids(parts)
    todo = [t for t in tasks if t["task_id"] not in have]
    t0 = time.perf_counter()
    if not todo:
        return {"done": 0, "skipped": len(tasks), "seconds": 0.0}
    with _client(workers, scheduler, connect_timeout_s) as client:
        parts.mkdir(parents=True, exist_ok=True)
        rest = todo
        if announce is not None:
            rows, task_s = timed_tasks(todo)
            for row in rows:
                write_part(parts, row)
                if progress:
                    progress()
            rest = todo[len(rows) :]
            announce(task_s, len(rest), _n_workers(client))
        _run_all(rest, parts, client, retries, progress)
    return {"done": len(todo), "skipped": len(tasks) - len(todo), "seconds": time.perf_counter() - t0}
