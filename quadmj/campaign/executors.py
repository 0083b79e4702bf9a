"""Where campaign runs execute. Every executor ships the prepared designs (``shared``) to
each worker ONCE and then sends only the small per-run items; results stream back in
completion order, and the caller writes them to the database as they arrive.

  ProcessPool(jobs)           the default: ``concurrent.futures.ProcessPoolExecutor`` with
                              ``forkserver`` workers (all usable cores unless ``jobs``);
                              ``shared`` reaches each worker through the pool initializer.
                              A worker that dies (a crash, a kill) breaks the pool: a new
                              pool is started and the unfinished runs are resubmitted.
  DaskLocal(workers)          a ``distributed.LocalCluster`` of N single-threaded worker
                              processes (``pip install 'quadmj[cluster]'``).
  DaskScheduler(address)      an existing Dask cluster (``dask scheduler`` + ``dask worker``,
                              dask-jobqueue, dask-kubernetes): a ``tcp://host:port`` address
                              or a scheduler JSON file. ``shared`` reaches every worker,
                              and every worker that joins later, once, through a worker
                              plugin (``quadmj.campaign.dask_shared``); a worker that
                              dies has its runs rescheduled by Dask on the others. A
                              Dask task runs a few runs (``default_runs_per_task``: the
                              scheduler's cost per task).

Dask is imported only by the Dask executors. Scripts that start an executor need an
``if __name__ == "__main__":`` guard: worker processes re-import the main module.

A run whose worker keeps dying (``max_attempts`` times) is returned as an error row, so a
campaign always ends.
"""

from __future__ import annotations

import os
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

from quadmj.errors import InputError

__all__ = ["DaskLocal", "DaskScheduler", "ProcessPool", "execute", "make_executor"]

Evaluate = Callable[..., dict]


def execute(evaluate: Evaluate, shared: Mapping[str, Any], item) -> dict:
    """Worker side: one run -> its row; an exception becomes an ``error`` row (the
    campaign goes on)."""
    from quadmj.campaign.evaluate import worker_name

    t0 = time.perf_counter()
    try:
        row = dict(evaluate(shared[item.controller], item))
    except Exception as exc:  # a run that raises is a result, not the campaign's end
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" ({tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno})" if tb else ""
        row = {
            "verdict": "error",
            "reasons": [f"{type(exc).__name__}: {exc}"],
            "error": f"{type(exc).__name__}: {exc}{where}",
            "wall_s": time.perf_counter() - t0,
        }
    row["worker"] = worker_name()
    return row


def error_row(message: str) -> dict:
    return {"verdict": "error", "reasons": [message], "error": message}


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover
        return os.cpu_count() or 1


# -- local process pool -------------------------------------------------------------------

_SHARED: Mapping[str, Any] | None = None


def _init_worker(shared: Mapping[str, Any]) -> None:
    global _SHARED
    _SHARED = shared


def _pool_task(evaluate: Evaluate, item) -> dict:
    assert _SHARED is not None, "worker not initialized"
    return execute(evaluate, _SHARED, item)


class ProcessPool:
    """Local process pool of ``jobs`` workers (default: every usable core)."""

    name = "process pool"

    def __init__(self, jobs: int | None = None, *, max_attempts: int = 3) -> None:
        if jobs is not None and (isinstance(jobs, bool) or int(jobs) < 1):
            raise InputError(f"--jobs must be >= 1, got {jobs!r}")
        self.workers = int(jobs) if jobs is not None else usable_cores()
        self.max_attempts = max_attempts

    def describe(self) -> str:
        return f"process pool, {self.workers} workers"

    def _pool(self, shared):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["quadmj.campaign.evaluate", "quadmj.runs", "quadmj.mpc"])
        return ProcessPoolExecutor(
            self.workers, mp_context=ctx, initializer=_init_worker, initargs=(shared,)
        )

    def run(self, evaluate: Evaluate, shared, items: Sequence) -> Iterator[tuple[Any, dict]]:
        """Yield (item, row) as runs finish. A worker that dies breaks the pool: a new one
        starts, and the runs that were in flight are redone one at a time (so that a run
        that kills its worker is found, and is reported after ``max_attempts`` deaths
        alone, while its neighbours are redone normally)."""
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        todo = list(reversed(items))
        suspects: list = []  # in flight when a worker died: rerun alone
        attempts: dict[str, int] = {}
        pool = self._pool(shared)
        running: dict = {}
        try:
            while todo or suspects or running:
                window = 1 if suspects else 4 * self.workers
                while len(running) < window and (suspects or todo):
                    item = suspects.pop() if suspects else todo.pop()
                    running[pool.submit(_pool_task, evaluate, item)] = item
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                alone = len(running) == 1
                broken = []
                for fut in done:
                    item = running.pop(fut)
                    try:
                        row = fut.result()
                    except BrokenProcessPool:
                        broken.append(item)
                        continue
                    yield item, row
                if not broken:
                    continue
                broken += list(running.values())  # every pending future of the pool fails
                running.clear()
                pool.shutdown(wait=False, cancel_futures=True)
                pool = self._pool(shared)
                if alone:  # it died running this run by itself: the run is the cause
                    (item,) = broken
                    attempts[item.run_id] = attempts.get(item.run_id, 0) + 1
                    if attempts[item.run_id] >= self.max_attempts:
                        yield item, error_row(f"worker died {self.max_attempts} times on this run")
                        continue
                suspects.extend(broken)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


# -- Dask -----------------------------------------------------------------------------------


def _dask_task(evaluate: Evaluate, token: str, items) -> list[dict]:
    from quadmj.campaign.dask_shared import SHARED

    return [execute(evaluate, SHARED[token], item) for item in items]


def _lost(exc) -> bool:
    return type(exc).__name__ in ("FutureCancelledError", "CancelledError", "FuturesCancelledError")


def default_runs_per_task(n_items: int, workers: int) -> int:
    """Runs per Dask task: 1 to 32, so that every worker still gets >= 8 tasks (the load
    stays balanced to the end). A task costs the main process (client and, for a
    LocalCluster, the scheduler) ~5-10 ms of CPU here: one task per LQR run (~50 ms)
    would take a fifth of a core."""
    return max(1, min(32, n_items // (8 * max(1, workers))))


class _Dask:
    name = "dask"
    max_attempts = 3
    runs_per_task: int | None = None  # None: ``default_runs_per_task``

    def _client(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def run(self, evaluate: Evaluate, shared, items: Sequence) -> Iterator[tuple[Any, dict]]:
        """Yield (item, row) as tasks finish; a task runs ``runs_per_task`` runs. A task
        lost with its worker is redone; one that Dask gave up on (its workers kept
        dying, ``KilledWorker``) is redone one run per task, so that only the run that
        kills its worker is reported as an error."""
        from distributed import as_completed

        client = self._client()
        try:
            self.workers = max(1, sum(client.nthreads().values()))
            from quadmj.campaign.dask_shared import SharedDesigns

            token = f"quadmj-shared-{os.getpid()}-{time.time_ns()}"
            client.register_plugin(SharedDesigns(token, shared), name=token)
            size = self.runs_per_task or default_runs_per_task(len(items), self.workers)
            todo = [tuple(items[i : i + size]) for i in range(0, len(items), size)]
            todo.reverse()
            window = max(64, 8 * self.workers)
            futures: dict = {}

            def submit(chunk):
                fut = client.submit(
                    _dask_task, evaluate, token, chunk,
                    key=f"quadmj-run-{chunk[0].run_id}-{os.getpid()}-{time.time_ns()}",
                    pure=False,
                )  # fmt: skip
                futures[fut.key] = chunk
                return fut

            attempts: dict[str, int] = {}
            ac = as_completed(
                [submit(todo.pop()) for _ in range(min(window, len(todo)))],
                with_results=True,
                raise_errors=False,
            )
            for fut, result in ac:
                chunk = futures.pop(fut.key)
                if fut.status == "error" and isinstance(result, tuple) and len(result) == 3:
                    result = result[1]  # (type, exception, traceback)
                rows = None
                if fut.status == "finished" and isinstance(result, list):
                    rows = result
                elif fut.status == "error" and not _lost(result) and len(chunk) > 1:
                    todo.extend((item,) for item in chunk)  # find the run that kills
                elif fut.status == "error" and not _lost(result):
                    # KilledWorker (its worker died allowed-failures times), or a task
                    # that cannot be deserialized there: a result of its own
                    rows = [error_row(f"{type(result).__name__}: {result}")]
                else:  # its result was lost with a worker before we fetched it: redo
                    key = chunk[0].run_id
                    attempts[key] = attempts.get(key, 0) + 1
                    if attempts[key] < self.max_attempts:
                        todo.append(chunk)
                    else:
                        rows = [error_row(f"lost {attempts[key]} times ({fut.status})")] * len(
                            chunk
                        )
                fut.release()
                for item, row in zip(chunk, rows or ()):
                    yield item, dict(row)
                while todo and len(futures) < window:
                    ac.add(submit(todo.pop()))
            client.unregister_worker_plugin(token)
        finally:
            self._close(client)

    def _close(self, client) -> None:
        client.close()


def _check_runs_per_task(n) -> int | None:
    if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
        raise InputError(f"runs_per_task must be an integer >= 1 or None, got {n!r}")
    return n


def _import_dask():
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise InputError("--workers/--scheduler need Dask: pip install 'quadmj[cluster]'") from None


class DaskLocal(_Dask):
    """A ``distributed.LocalCluster`` of ``workers`` single-threaded processes."""

    def __init__(self, workers: int, *, runs_per_task: int | None = None) -> None:
        if isinstance(workers, bool) or int(workers) < 1:
            raise InputError(f"--workers must be >= 1, got {workers!r}")
        _import_dask()
        self.workers = int(workers)
        self.runs_per_task = _check_runs_per_task(runs_per_task)

    def describe(self) -> str:
        return f"Dask LocalCluster, {self.workers} workers"

    def _client(self):
        from distributed import Client, LocalCluster

        self._cluster = LocalCluster(
            n_workers=self.workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        )
        return Client(self._cluster)

    def _close(self, client) -> None:
        client.close()
        self._cluster.close()


class DaskScheduler(_Dask):
    """An existing Dask cluster: ``tcp://host:port`` or a scheduler JSON file."""

    def __init__(
        self, address: str, *, timeout: float = 30.0, runs_per_task: int | None = None
    ) -> None:
        _import_dask()
        self.address = str(address)
        self.timeout = timeout
        self.workers = 1
        self.runs_per_task = _check_runs_per_task(runs_per_task)

    def describe(self) -> str:
        return f"Dask scheduler {self.address}"

    def _client(self):
        from distributed import Client

        try:
            if os.path.isfile(self.address):
                client = Client(scheduler_file=self.address, timeout=self.timeout)
            else:
                client = Client(self.address, timeout=self.timeout)
        except (OSError, TimeoutError) as exc:
            raise InputError(f"cannot reach the Dask scheduler {self.address}: {exc}") from None
        client.wait_for_workers(1, timeout=self.timeout)
        return client


def make_executor(*, jobs: int | None = None, workers: int | None = None, scheduler=None):
    """The executor of the CLI options (at most one of them)."""
    given = [
        n for n, v in (("--jobs", jobs), ("--workers", workers), ("--scheduler", scheduler)) if v
    ]
    if len(given) > 1:
        raise InputError(f"choose one executor, got {' and '.join(given)}")
    if scheduler:
        return DaskScheduler(scheduler)
    if workers:
        return DaskLocal(workers)
    return ProcessPool(jobs)
