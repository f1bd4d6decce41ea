"""Where chunks of work run: this process, a local process pool, or a Dask cluster.

An executor takes a callable and an iterator of tasks and yields each task with its result (or
the exception that lost it) as tasks finish; it knows nothing of methods or scenarios. The
callable and the tasks must pickle for the pool and the cluster.

Interruption
------------
A Ctrl-C (SIGINT) stops every executor at once, with a ``KeyboardInterrupt`` in the thread that
iterates it; results already yielded stay with the caller, the tasks in flight are dropped.

- **serial**: the tasks run one after the other in a helper thread while the calling (main)
  thread only waits. Solvers put their own SIGINT handling in place during a solve (CasADi turns
  the ``KeyboardInterrupt`` of an IPOPT iteration callback into a log line and goes on), so the
  waiting thread re-installs a handler of its own every :data:`POLL` seconds and raises at once
  when it fires. The helper thread then sees :func:`stop_requested` (a task function checks it
  between its steps, :func:`check_stop`) and ends; its unfinished task is dropped. One solver
  holds the GIL for a whole solve, SCIP (PySCIPOpt's ``optimize``): no thread of the process
  runs meanwhile, and an interrupt during it takes effect when that solve ends (the harness
  gives it a time limit of a few seconds).
- **pool**: the workers ignore SIGINT; the parent, which only waits, gets the interrupt and
  terminates them.
- **dask**: the futures in flight are cancelled and the client (and a cluster started here)
  closed.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import queue
import resource
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, TypeVar

from us_core.errors import InputError

__all__ = [
    "DASK_CONNECT_TIMEOUT",
    "LOCAL_CLUSTER",
    "POLL",
    "Stopped",
    "check_stop",
    "dask",
    "dask_client",
    "execute",
    "peak_rss",
    "process_pool",
    "quiet_stdout",
    "serial",
    "stop_requested",
]

#: Seconds to wait for a Dask scheduler before giving up.
DASK_CONNECT_TIMEOUT = 10.0
#: The scheduler "address" that starts a Dask LocalCluster on this machine.
LOCAL_CLUSTER = "local"
#: Seconds between two re-installs of the SIGINT handler while the serial executor waits.
POLL = 0.02

T = TypeVar("T")
R = TypeVar("R")
#: What an executor yields: a task, and its result or the exception that lost it.
Outcome = tuple[T, R | BaseException]


class Stopped(BaseException):
    """Raised by :func:`check_stop` in a task asked to stop.

    A ``BaseException``, so that no ``except Exception`` of a task swallows it.
    """


_LOCAL = threading.local()


def stop_requested() -> bool:
    """Whether the serial executor running this thread's task was interrupted."""
    event = getattr(_LOCAL, "stop", None)
    return event is not None and event.is_set()


def check_stop() -> None:
    """Raise :class:`Stopped` when :func:`stop_requested`; task functions call it between steps."""
    if stop_requested():
        raise Stopped


def peak_rss() -> int:
    """Peak resident set size of this process so far [bytes]."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)  # Linux counts KiB


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


_DONE = object()


def serial(fn: Callable[[T], R], tasks: Iterable[T]) -> Iterator[Outcome[T, R]]:
    """Run the tasks one after the other (an exception of ``fn`` propagates).

    From the main thread the tasks run in a helper thread, one ahead of the caller at most, so
    that a Ctrl-C is handled at once whatever solver runs (module docstring); from any other
    thread they run in that thread.
    """
    todo = iter(tasks)
    if threading.current_thread() is not threading.main_thread():
        for task in todo:
            yield task, fn(task)
        return
    stop = threading.Event()
    requests: queue.Queue[bool] = queue.Queue()
    results: queue.Queue[Any] = queue.Queue()

    def work() -> None:
        _LOCAL.stop = stop
        while requests.get() and not stop.is_set():
            try:
                task = next(todo, _DONE)
                if task is _DONE:
                    results.put(_DONE)
                    return
                results.put((task, fn(task), None))  # type: ignore[arg-type]
            except Stopped:
                return
            except BaseException as e:  # handed to the caller's thread, raised there
                results.put((None, None, e))
                return

    previous = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, _raise_interrupt)
    helper = threading.Thread(target=work, name="us-compare-serial", daemon=True)
    helper.start()
    try:
        requests.put(True)
        while True:
            item = _wait(results)
            if item is _DONE:
                return
            task, value, error = item
            if error is not None:
                raise error
            requests.put(True)  # the next task runs while the caller handles this one
            yield task, value
    finally:
        stop.set()
        requests.put(False)
        helper.join(timeout=1.0)  # a task stops between steps; a long solve is left behind
        signal.signal(signal.SIGINT, previous if previous is not None else signal.SIG_DFL)


def _wait(results: queue.Queue[Any]) -> Any:
    while True:
        try:
            return results.get(timeout=POLL)
        except queue.Empty:
            # A solver may have put its own handler in place: ours again.
            signal.signal(signal.SIGINT, _raise_interrupt)


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Stop a pool's workers now, whatever they are doing."""
    kill = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if kill is not None:
        kill()
        return
    # Before 3.14 the executor has no public way to stop running work: its processes.
    processes = list(getattr(pool, "_processes", {}).values())
    for p in processes:
        p.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        p.join(timeout=5.0)


def process_pool(fn: Callable[[T], R], tasks: Iterable[T], workers: int) -> Iterator[Outcome[T, R]]:
    """Run the tasks on ``workers`` spawned processes, at most two per worker in flight."""
    todo = iter(tasks)
    ctx = multiprocessing.get_context("spawn")  # like a cluster worker: no state inherited
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_ignore_sigint)
    pending: dict[Future[R], T] = {}

    def fill() -> None:  # at most 2 chunks per worker in flight: bounded memory
        while len(pending) < 2 * workers:
            task = next(todo, None)
            if task is None:
                return
            pending[pool.submit(fn, task)] = task

    completed = False
    try:
        fill()
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                task = pending.pop(f)
                exc = f.exception()
                yield task, (exc if exc is not None else f.result())
            fill()
        completed = True
    finally:
        for f in pending:
            f.cancel()
        if completed:
            pool.shutdown(wait=True)
        else:  # interrupted, or the caller stopped iterating: do not wait for running chunks
            _terminate(pool)


@contextlib.contextmanager
def dask_client(scheduler: Any, *, workers: int = 1, threads: int = 1) -> Iterator[Any]:
    """A Dask client for ``scheduler``: an address, :data:`LOCAL_CLUSTER` or a ``Client``.

    ``"local"`` starts a ``distributed.LocalCluster`` of ``workers`` processes with ``threads``
    threads each, closed at the end; a client made here from an address is closed at the end;
    a given one is left open.

    Raises
    ------
    InputError
        ``dask.distributed`` is not installed, or no scheduler answers at the address (one
        line: a malformed address, a refused connection or a time-out).
    """
    try:
        import distributed
    except ImportError as e:
        raise InputError(
            "scheduler", "needs dask.distributed: pip install 'dask[distributed]'"
        ) from e
    if isinstance(scheduler, distributed.Client):
        yield scheduler
        return
    cluster = None
    if scheduler == LOCAL_CLUSTER:
        cluster = distributed.LocalCluster(
            n_workers=workers,
            threads_per_worker=threads,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
        client = distributed.Client(cluster)
    else:
        try:
            client = distributed.Client(scheduler, timeout=f"{DASK_CONNECT_TIMEOUT}s")
        except Exception as e:  # distributed raises ValueError, OSError, TimeoutError, ...
            text = " ".join(str(e).split()) or type(e).__name__
            raise InputError(
                "scheduler",
                f"cannot reach a Dask scheduler at {scheduler!r}: {text}; valid: an address "
                f"like tcp://host:8786, or {LOCAL_CLUSTER!r} for a cluster on this machine",
            ) from None
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def dask(fn: Callable[[T], R], tasks: Iterable[T], scheduler: Any) -> Iterator[Outcome[T, R]]:
    """Run the tasks on the Dask cluster of ``scheduler`` (as :func:`dask_client` takes it).

    At most two tasks per worker thread are in flight.

    Raises
    ------
    InputError
        As :func:`dask_client`.
    """
    import distributed

    with dask_client(scheduler) as client:
        n = max(1, sum(client.nthreads().values()))
        pending: dict[Any, T] = {}
        queue_ = distributed.as_completed()
        todo = iter(tasks)

        def submit_next() -> bool:
            task = next(todo, None)
            if task is None:
                return False
            fut = client.submit(fn, task, pure=False)
            pending[fut] = task
            queue_.add(fut)
            return True

        try:
            for _ in range(2 * n):
                if not submit_next():
                    break
            for fut in queue_:
                task = pending.pop(fut)
                try:
                    result: R | BaseException = fut.result()
                except Exception as e:
                    result = e
                fut.release()
                yield task, result
                submit_next()
        finally:
            if pending:  # interrupted: what is in flight is dropped
                client.cancel(list(pending))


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
