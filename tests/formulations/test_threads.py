"""Thread independence (CONTRACT §3): the same call gives the same answer from any thread.

Four threads solve the same 50 problems (mixed horizons and repeats of one horizon, with and
without smoothness, some under monotone progress; CasADi and banded also with a turn radius),
each in its own order, while the others solve too; every result must be the serial solve of
the same problem bit for bit. Every back-end is deterministic once nothing is shared: OSQP and
SCIP get a fresh solver per call, CasADi a Function per thread, cvxpy a compiled problem per
thread solved without warm start (a warm start would make the answer depend on what the
thread solved before). A tiny GIL switch interval makes the threads interleave inside the
solves.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import pytest

from benchmarks.scenes import KINDS, make_scene
from formulations import JointResult, available_backends, build, casadi_, cvxpy_, refine
from formulations import solve_joint as solve
from formulations.result import give_back_interrupt

THREADS = 4
HORIZONS = (8, 12, 16, 12)  # 12 twice as often: the same horizon from several threads at once


@pytest.fixture(autouse=True)
def interleave() -> Iterator[None]:
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    yield
    sys.setswitchinterval(old)


def _problems(backend: str, count: int, radius: bool = False) -> list[tuple[Any, dict[str, Any]]]:
    out = []
    for i in range(count):
        sc = make_scene(KINDS[i % 4], 500 + i, HORIZONS[i % 4], 12)
        smooth = (i // 4) % 2 == 1
        kw: dict[str, Any] = {
            "smoothness": 1.0 if smooth else 0.0,
            "anchor": sc.anchor if smooth else None,
            "backend": backend,
            "monotone": i % 5 == 2,
        }
        if (backend == "casadi" and i % 3 == 0) or radius:
            kw["turn_radius"] = 6.0 + i % 5
        out.append((sc, kw))
    return out


def _same(a: JointResult, b: JointResult) -> bool:
    return (
        a.status is b.status
        and np.array_equal(a.prefix, b.prefix, equal_nan=True)
        and np.array_equal(a.goal_points, b.goal_points, equal_nan=True)
        and np.array_equal(a.segments, b.segments)
        and np.array_equal(a.objective, b.objective, equal_nan=True)
        and a.iterations == b.iterations
    )


def _threaded(problems: list[tuple[Any, dict[str, Any]]]) -> tuple[list[JointResult], int]:
    """Serial results, and how many of the threaded ones differ from them."""

    def run(i: int) -> JointResult:
        sc, kw = problems[i]
        return solve(sc.trajectory, sc.goal, **kw)

    serial = [run(i) for i in range(len(problems))]
    orders = [np.random.default_rng(k).permutation(len(problems)) for k in range(THREADS)]
    with ThreadPoolExecutor(THREADS) as pool:
        done = list(pool.map(lambda order: [(int(i), run(int(i))) for i in order], orders))
    wrong = sum(not _same(res, serial[i]) for batch in done for i, res in batch)
    # OSQP saves the SIGINT handler it finds and puts it back after its solve: solves at once
    # must not leave its handler installed (every later Ctrl-C would be lost).
    with pytest.raises(KeyboardInterrupt):
        give_back_interrupt()
    return serial, wrong


@pytest.mark.parametrize("backend", ["osqp", "casadi", "cvxpy"])
def test_heuristics_from_four_threads_equal_the_serial_solves(backend: str) -> None:
    if backend not in available_backends():
        pytest.skip(reason=f"{backend} is not installed")
    problems = _problems(backend, 50)
    serial, wrong = _threaded(problems)
    assert wrong == 0
    assert all(r.status.ok for r in serial), [r.message for r in serial if not r.status.ok]


@pytest.mark.parametrize("backend", ["casadi", "banded"])
def test_a_turn_radius_from_four_threads_equals_the_serial_solves(backend: str) -> None:
    # Every problem with a turn radius. casadi: the IPOPT Functions are compiled and called
    # from four threads at once (one Function per thread and thinning), which used to crash
    # the process; banded: its exact loop (compiled, or the Python one under monotone
    # progress), then the convex mode's compiled steps (per-call state).
    if backend not in available_backends():
        pytest.skip(reason=f"{backend} is not installed")
    problems = _problems(backend, 24, radius=True)
    assert all("turn_radius" in kw for _, kw in problems)
    serial, wrong = _threaded(problems)
    assert wrong == 0
    assert all(r.status.ok for r in serial), [r.message for r in serial if not r.status.ok]


def test_global_from_four_threads_equals_the_serial_solves() -> None:
    if "global" not in available_backends():
        pytest.skip(reason="global is not installed")
    # Branch and bound over every segment (the default); SCIP runs in a child process per call.
    problems = _problems("global", 50)
    serial, wrong = _threaded(problems)
    assert wrong == 0
    # Every certificate proven over all segments and closed (scene 42, J = 0.02 beside a 170 m
    # segment, was stopped at gap 1.3e-8 by the bound's rounding allowance before the DP's
    # vertex form; test_global_bnb's small-J certificate).
    certs = [r.certificate for r in serial]
    assert all(r.status.has_solution for r in serial), [r.message for r in serial]
    assert all(c is not None and c.proven and c.is_global for c in certs)
    assert all(r.status.ok for r in serial), [r.message for r in serial if not r.status.ok]


def test_mutable_solver_objects_are_per_thread() -> None:
    # What a solve writes into (a compiled cvxpy problem, a CasADi Function, the banded KKT's
    # buffers) is never the object another thread holds; what it only reads is shared.
    def in_thread(fn: Any) -> Any:
        out: list[Any] = []
        t = threading.Thread(target=lambda: out.append(fn()))
        t.start()
        t.join()
        return out[0]

    mine = cvxpy_._shared(5, "CLARABEL")
    assert cvxpy_._shared(5, "CLARABEL") is mine
    assert in_thread(lambda: cvxpy_._shared(5, "CLARABEL")) is not mine
    qp = casadi_.qp_function(5, 1e-5, 1e-5, 4000)
    assert in_thread(lambda: casadi_.qp_function(5, 1e-5, 1e-5, 4000)) is not qp
    a, b = refine.banded_kkt(5), refine.banded_kkt(5)
    assert a is not b and a.layout is b.layout
    pattern = build.pattern(5)
    for arr in (pattern.indices, pattern.indptr, *pattern.maps, a.layout.take, a.layout.pos):
        assert not arr.flags.writeable
