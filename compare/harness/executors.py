"""Where chunks of work run: this process, a local process pool, or a Dask cluster.

An executor takes a callable and an iterator of tasks and yields each task with its result (or
the exception that lost it) as tasks finish; it knows nothing of methods or scenarios. The
callable and the tasks must pickle for the pool and the cluster.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, TypeVar

from us_core.errors import InputError

__all__ = ["DASK_CONNECT_TIMEOUT", "dask", "execute", "process_pool", "quiet_stdout", "serial"]

#: Seconds to wait for a Dask scheduler before giving up.
DASK_CONNECT_TIMEOUT = 10.0

T = TypeVar("T")
R = TypeVar("R")
#: What an executor yields: a task, and its result or the exception that lost it.
Outcome = tuple[T, R | BaseException]


def serial(fn: Callable[[T], R], tasks: Iterable[T]) -> Iterator[Outcome[T, R]]:
    """Run the tasks one after the other in this process (an exception propagates)."""
    for task in tasks:
        yield task, fn(task)


def process_pool(fn: Callable[[T], R], tasks: Iterable[T], workers: int) -> Iterator[Outcome[T, R]]:
    """Run the tasks on ``workers`` spawned processes, at most two per worker in flight."""
    todo = iter(tasks)
    ctx = multiprocessing.get_context("spawn")  # like a cluster worker: no state inherited
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    pending: dict[Future[R], T] = {}

    def fill() -> None:  # at most 2 chunks per worker in flight: bounded memory
        while len(pending) < 2 * workers:
            task = next(todo, None)
            if task is None:
                return
            pending[pool.submit(fn, task)] = task

    try:
        fill()
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                task = pending.pop(f)
                exc = f.exception()
                yield task, (exc if exc is not None else f.result())
            fill()
    finally:
        for f in pending:
            f.cancel()
        pool.shutdown(wait=True, cancel_futures=True)


def dask(fn: Callable[[T], R], tasks: Iterable[T], scheduler: Any) -> Iterator[Outcome[T, R]]:
    """Run the tasks on the Dask cluster of ``scheduler`` (an address or a ``Client``).

    At most two tasks per worker thread are in flight. A client made here from an address is
    closed at the end; a given one is left open.

    Raises
    ------
    InputError
        ``dask.distributed`` is not installed, or no scheduler answers at the address.
    """
    try:
        import distributed
    except ImportError as e:
        raise InputError(
            "scheduler", "needs dask.distributed: pip install 'dask[distributed]'"
        ) from e
    own = not isinstance(scheduler, distributed.Client)
    try:
        client = (
            distributed.Client(scheduler, timeout=f"{DASK_CONNECT_TIMEOUT}s") if own else scheduler
        )
    except (OSError, TimeoutError) as e:
        raise InputError("scheduler", f"cannot reach a Dask scheduler at {scheduler}: {e}") from e
    try:
        n = max(1, sum(client.nthreads().values()))
        pending: dict[Any, T] = {}
        queue = distributed.as_completed()
        todo = iter(tasks)

        def submit_next() -> bool:
            task = next(todo, None)
            if task is None:
                return False
            fut = client.submit(fn, task, pure=False)
            pending[fut] = task
            queue.add(fut)
            return True

        for _ in range(2 * n):
            if not submit_next():
                break
        for fut in queue:
            task = pending.pop(fut)
            try:
                result: R | BaseException = fut.result()
            except Exception as e:
                result = e
            fut.release()
            yield task, result
            submit_next()
    finally:
        if own:
            client.close()


def execute(
    fn: Callable[[T], R], tasks: Iterable[T], *, workers: int = 1, scheduler: Any = None
) -> Iterator[Outcome[T, R]]:
    """The executor for the settings: Dask when a scheduler is given, else a pool or serial."""
    if scheduler is not None:
        return dask(fn, tasks, scheduler)
    if workers > 1:
        return process_pool(fn, tasks, workers)
    return serial(fn, tasks)


_QUIET_LOCK = threading.Lock()
_QUIET_STATE: dict[str, int] = {"depth": 0, "saved": -1}


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """Send file descriptor 1 to /dev/null while solvers run (OSQP, SCIP print there).

    Re-entrant across threads (a Dask worker runs several chunks at once): the first one in
    redirects, the last one out restores.
    """
    with _QUIET_LOCK:
        if _QUIET_STATE["depth"] == 0:
            try:
                sys.stdout.flush()
                saved = os.dup(1)
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, 1)
                os.close(devnull)
                _QUIET_STATE["saved"] = saved
            except (OSError, ValueError, AttributeError):  # no real fd 1 (e.g. captured)
                _QUIET_STATE["saved"] = -1
        _QUIET_STATE["depth"] += 1
    try:
        yield
    finally:
        with _QUIET_LOCK:
            _QUIET_STATE["depth"] -= 1
            if _QUIET_STATE["depth"] == 0 and _QUIET_STATE["saved"] >= 0:
                os.dup2(_QUIET_STATE["saved"], 1)
                os.close(_QUIET_STATE["saved"])
                _QUIET_STATE["saved"] = -1
