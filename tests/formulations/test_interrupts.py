"""A Ctrl-C that a solver's own SIGINT handler takes is given back as ``KeyboardInterrupt``.

OSQP (on its own and inside CasADi) installs a SIGINT handler for the length of a solve and ends
the solve with an "interrupted" status: the Python handler never runs. The back-ends turn that
status into ``KeyboardInterrupt`` instead of a failed solve, so that Ctrl-C stops the caller.
"""

from __future__ import annotations

import os
import signal
import threading
from typing import Any

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from formulations import casadi_, osqp_
from formulations.result import Status


def test_osqp_swallows_a_sigint_and_its_status_is_raised_again() -> None:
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
        res = solver.solve(raise_error=False)
    finally:
        timer.join()
    assert res.info.status_val == osqp.SolverStatus.OSQP_SIGINT  # the handler never ran
    with pytest.raises(KeyboardInterrupt, match="OSQP was interrupted"):
        osqp_.map_status(res.info.status_val)


@pytest.mark.parametrize(
    ("value", "status"),
    [
        (osqp.SolverStatus.OSQP_SOLVED, Status.OPTIMAL),
        (osqp.SolverStatus.OSQP_NON_CVX, Status.SOLVER_ERROR),
        (osqp.SolverStatus.OSQP_UNSOLVED, Status.SOLVER_ERROR),
    ],
)
def test_other_osqp_statuses_map_without_raising(value: int, status: Status) -> None:
    assert osqp_.map_status(value) is status


def test_casadi_osqp_interrupt_is_raised_and_other_errors_are_not_renamed() -> None:
    def fails(message: str) -> Any:
        def fn(**_: Any) -> Any:
            raise RuntimeError(message)

        return fn

    interrupted = (
        "Error in Function::call for 'joint_qp' [MXFunction]\n"
        'osqp_interface.cpp:349: Assertion "ret==0" failed:\nProblem in osqp_solve'
    )
    with pytest.raises(KeyboardInterrupt, match="interrupted"):
        casadi_._call(fails(interrupted), x0=0.0)
    with pytest.raises(RuntimeError, match="mismatching shape"):
        casadi_._call(fails("Input 1 (y) has mismatching shape"), x0=0.0)
