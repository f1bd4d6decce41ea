"""A Ctrl-C that a solver's own SIGINT handler takes is delivered again to the process.

OSQP (on its own and inside CasADi) installs a SIGINT handler for the length of a solve and ends
the solve with an "interrupted" status: the process's own handler never runs. The back-ends raise
the signal again (:func:`formulations.result.give_back_interrupt`), so that the process's own
handling decides: ``KeyboardInterrupt`` under Python's default handler, nothing where SIGINT is
ignored (the harness's pool workers); the interrupted solve itself is a solver error.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from formulations import casadi_, osqp_
from formulations.result import Status, give_back_interrupt


@pytest.fixture
def ignored() -> Iterator[None]:
    """SIGINT ignored, as in a pool worker of the harness."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def test_osqp_swallows_a_sigint_and_it_is_a_solver_error() -> None:
    n = 2000
    diagonal = (np.arange(n), np.arange(n + 1))
    p = sp.csc_matrix((np.full(n, 2.0), *diagonal), shape=(n, n))
    eye = sp.csc_matrix((np.ones(n), *diagonal), shape=(n, n))
    q = np.random.default_rng(0).normal(size=n)
    solver = osqp.OSQP()
    box = 0.01 * np.ones(n)
    # No termination check: the solve runs until it is interrupted.
    solver.setup(
        P=p, q=q, A=eye, l=-box, u=box, max_iter=10**9, eps_abs=1e-15,
        eps_rel=1e-15, check_termination=0, adaptive_rho=False, verbose=False,
    )  # fmt: skip
    timer = threading.Timer(0.3, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    try:
        res = solver.solve(raise_error=False)  # no KeyboardInterrupt: OSQP's handler took it
    finally:
        timer.join()
    assert res.info.status_val == osqp.SolverStatus.OSQP_SIGINT
    assert osqp_.map_status(res.info.status_val) is Status.SOLVER_ERROR


def test_the_interrupt_is_given_back_to_the_process() -> None:
    with pytest.raises(KeyboardInterrupt):
        give_back_interrupt()  # Python's default handler (pytest's, here)


def test_a_process_that_ignores_sigint_goes_on(ignored: None) -> None:
    give_back_interrupt()  # nothing happens


@pytest.mark.parametrize(
    ("value", "status"),
    [
        (osqp.SolverStatus.OSQP_SOLVED, Status.OPTIMAL),
        (osqp.SolverStatus.OSQP_NON_CVX, Status.SOLVER_ERROR),
        (osqp.SolverStatus.OSQP_UNSOLVED, Status.SOLVER_ERROR),
    ],
)
def test_other_osqp_statuses_map_as_before(value: int, status: Status) -> None:
    assert osqp_.map_status(value) is status


def _fails(message: str) -> Any:
    def fn(**_: Any) -> Any:
        raise RuntimeError(message)

    return fn


INTERRUPTED = (
    "Error in Function::call for 'joint_qp' [MXFunction]\n"
    'osqp_interface.cpp:349: Assertion "ret==0" failed:\nProblem in osqp_solve'
)


def test_casadi_osqp_interrupt_is_given_back() -> None:
    with pytest.raises(KeyboardInterrupt):
        casadi_._call(_fails(INTERRUPTED), x0=0.0)


def test_casadi_osqp_interrupt_where_sigint_is_ignored_stays_an_error(ignored: None) -> None:
    with pytest.raises(RuntimeError, match="Problem in osqp_solve"):
        casadi_._call(_fails(INTERRUPTED), x0=0.0)
    with pytest.raises(RuntimeError, match="mismatching shape"):
        casadi_._call(_fails("Input 1 (y) has mismatching shape"), x0=0.0)
