"""Ctrl-C stops a run at once, keeps what was written and exits 130 (compare.harness.executors).

Solvers install their own SIGINT handling while they run: CasADi turns the interrupt of an IPOPT
solve into a log line and goes on, SCIP catches it to end its own solve. The serial executor is
tested in this process with a signal sent from a timer thread into a long IPOPT loop or a long
SCIP solve: the executor must raise ``KeyboardInterrupt`` while the task is still running (had
the solver swallowed the signal, the task would end first, and the executor would not raise).
The command line is tested end to end in a child process: exit status 130, the parts kept, and
no worker process left behind.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest

import formulations
from compare.harness import executors
from compare.methods import registry
from compare.synthetic import synthetic_suite

REPO = Path(__file__).resolve().parents[2]
# Bounds that only end a hung child or task; nothing asserts a duration.
START_DEADLINE = 600.0
STOP_DEADLINE = 120.0
TASK_SECONDS = 60.0  # a task runs this long unless interrupted
SUITE = ["--suite-size", "20"]  # 140 scenarios, far more than run before the signal
TOTAL = 140


def _interrupt_after(
    seconds: float, started: threading.Event, cancel: threading.Event, again: float | None = None
) -> threading.Thread:
    # ``cancel`` keeps a late signal from reaching the test session once the task is over (a
    # task that ends before the signal fails its test; it must not stop the whole run).
    # ``again``: a second Ctrl-C that many seconds later, as a user presses one when the first
    # did nothing.
    def send() -> None:
        started.wait()
        if not cancel.wait(seconds):
            os.kill(os.getpid(), signal.SIGINT)
            if again is not None and not cancel.wait(again):
                os.kill(os.getpid(), signal.SIGINT)

    timer = threading.Thread(target=send, daemon=True)
    timer.start()
    return timer


def _interrupted_task(
    task: Callable[[threading.Event], Any], delay: float, again: float | None = None
) -> dict[str, Any]:
    """Run ``task`` in the serial executor with a SIGINT after ``delay`` s; what happened."""
    started, finished = threading.Event(), threading.Event()
    seen: dict[str, Any] = {}

    def fn(_: int) -> Any:
        started.set()
        try:
            return task(finished)
        except BaseException:
            # A solver's own SIGINT handler took the signal: the back-end delivered it again
            # (the executor raises) and the interrupted solve ended the task with an error.
            seen["raised"] = True
            raise
        finally:
            seen["stopped"] = executors.stop_requested()

    cancel = threading.Event()
    _interrupt_after(delay, started, cancel, again)
    try:
        with pytest.raises(KeyboardInterrupt):
            for _ in executors.serial(fn, [0]):
                pass
    finally:
        cancel.set()
    seen["finished_before"] = finished.is_set()
    seen.setdefault("stopped", None)
    seen["handler"] = signal.getsignal(signal.SIGINT)
    return seen


def _casadi_state() -> Any:
    scenario = synthetic_suite(count_per_kind=1)[0]
    method = registry()["joint_casadi"]
    return method, method.prepare(scenario)


def test_serial_executor_stops_during_ipopt() -> None:
    method, state = _casadi_state()
    method.run(state)  # compiled and warm: the loop below is IPOPT solves

    def ipopt_loop(finished: threading.Event) -> int:
        n, t0 = 0, time.monotonic()
        while time.monotonic() - t0 < TASK_SECONDS and not executors.stop_requested():
            method.run(state)
            n += 1
        if not executors.stop_requested():
            finished.set()  # ran its course: the interrupt was lost
        return n

    # OSQP (inside CasADi) holds its own SIGINT handler for the whole solve but looks at it only
    # between iterations: a Ctrl-C after its last look is taken and lost (nothing in OSQP's API
    # tells), so a user presses again, and so does this test if the task is still running.
    seen = _interrupted_task(ipopt_loop, 1.0, again=10.0)
    assert not seen["finished_before"]  # raised while IPOPT was still solving ...
    # ... and the task saw the stop between two solves, or the interrupt landed in a solve
    # (OSQP inside CasADi takes a SIGINT during its solve; the back-end delivers it again).
    assert seen["stopped"] is True or seen.get("raised") is True
    assert seen["handler"] is signal.default_int_handler  # the handler is given back


def test_serial_executor_stops_after_a_scip_solve() -> None:
    # SCIP solves in a child process (formulations.global_): the interrupt takes effect while
    # this process waits for it or once it ends, and nothing after it runs.
    _, state = _casadi_state()
    common: dict[str, Any] = {"shape": state.shape, "smoothness": 1.0}
    heuristic = formulations.solve_joint(state.trajectory, state.goal, backend="cvxpy", **common)
    solves: list[str] = []

    def two_solves(finished: threading.Event) -> None:
        for _ in range(2):
            executors.check_stop()
            res = formulations.solve_joint(
                state.trajectory,
                state.goal,
                backend="global",
                solver="scip",
                heuristic=heuristic,
                time_limit=3.0,
                **common,
            )
            solves.append(res.status.value)
        finished.set()

    seen = _interrupted_task(two_solves, 0.5)
    time.sleep(1.5)  # the helper thread, if it went on, would start the second solve now
    assert not seen["finished_before"] and len(solves) <= 1


# --------------------------------------------------------------------------------------------
# The command line
# --------------------------------------------------------------------------------------------


def _start(out: Path, *args: str) -> subprocess.Popen[str]:
    argv = [sys.executable, "-m", "compare", "run", *SUITE, "--no-ablation", "--warmup", "0"]
    argv += ["--chunk-size", "1", "--global-limit", "0", "--quiet", "-o", str(out), *args]
    return subprocess.Popen(
        argv,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal's foreground job
    )


def _wait_for_parts(proc: subprocess.Popen[str], out: Path, count: int = 1) -> None:
    deadline = time.monotonic() + START_DEADLINE
    while len(list((out / "parts").glob("results-*.parquet"))) < count:
        if proc.poll() is not None:
            pytest.fail(f"the run ended before the signal: {proc.communicate()}")
        if time.monotonic() > deadline:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail("no part written in time")
        time.sleep(0.05)


def _check_interrupted(
    proc: subprocess.Popen[str], out: Path, *, group: bool = False, children: bool = False
) -> None:
    if group:
        os.killpg(proc.pid, signal.SIGINT)
    else:
        proc.send_signal(signal.SIGINT)
    try:
        stdout, stderr = proc.communicate(timeout=STOP_DEADLINE)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("the run did not stop on SIGINT")
    assert proc.returncode == 130, (stdout, stderr)
    lines = stderr.strip().splitlines()
    said = [ln for ln in lines if ln.startswith("us-compare: error: ")]
    assert said and said[-1].startswith(
        "us-compare: error: interrupted; the results on disk are kept"
    )
    if children:
        # A terminal's SIGINT reaches the worker processes too (pool workers, Dask nannies), and
        # some print their own KeyboardInterrupt or teardown traceback as they end, possibly after
        # the run's last line; none may come from this library's code.
        ours = ("/compare/", "/us_core/", "/formulations/")
        frames = [ln for ln in stderr.splitlines() if ln.strip().startswith('File "')]
        assert not [ln for ln in frames if any(o in ln for o in ours)], stderr
    else:
        assert "Traceback" not in stderr
    parts = sorted((out / "parts").glob("results-*.parquet"))
    keys = {k for p in parts for k in pq.read_table(p, columns=["key"])["key"].to_pylist()}
    assert 1 <= len(keys) < TOTAL  # what was written is kept, and the run did stop
    assert not list((out / "parts").glob("*.tmp"))
    assert (out / "run.json").is_file()


# Many timed repeats of joint_casadi: the run spends its time in IPOPT when the signal comes.
IPOPT_RUN = ["--methods", "joint_casadi", "--repeats", "40", "--latency-budget", "100"]


def test_ctrl_c_stops_a_serial_run(tmp_path: Path) -> None:
    out = tmp_path / "serial"
    proc = _start(out, *IPOPT_RUN, "--workers", "1")
    _wait_for_parts(proc, out)
    _check_interrupted(proc, out)


def test_ctrl_c_terminates_the_worker_pool(tmp_path: Path) -> None:
    out = tmp_path / "pool"
    proc = _start(out, *IPOPT_RUN, "--workers", "2")
    _wait_for_parts(proc, out, count=2)
    _check_interrupted(proc, out, group=True, children=True)  # a terminal signals the group
    deadline = time.monotonic() + STOP_DEADLINE
    while True:  # no worker is left behind
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        if time.monotonic() > deadline:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail("worker processes outlived the run")
        time.sleep(0.1)


def test_ctrl_c_stops_a_run_on_a_local_dask_cluster(tmp_path: Path) -> None:
    out = tmp_path / "dask"
    proc = _start(out, *IPOPT_RUN, "--scheduler", "local", "--workers", "1")
    _wait_for_parts(proc, out)
    _check_interrupted(proc, out, group=True, children=True)  # the cluster ends with the run
