"""The global back-end's certificates, SCIP as an independent check, and thread independence.

Certificates are checked against J; a crash of SCIP stays in its process; an infeasible plug-in
is found infeasible at once.
"""

from __future__ import annotations

import importlib.util
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from benchmarks.scenes import KINDS, make_scene
from formulations import JointResult, Status, global_, solve_joint
from formulations import options as opt
from formulations.problem import JointProblem, prepare
from formulations.result import FEASIBILITY_TOL, GLOBAL, check_certificate
from us_core import ActorShape, GaussianTrajectory, GoalPath

#: Every tolerance of these tests, with what it bounds and why it is that size.
TOL = {
    # SCIP against branch and bound: SCIP's J is its assignment re-solved exactly, so both are
    # exact J's of optimal assignments, each certified to its own gap (SCIP's feasibility
    # tolerance 1e-6 on cones normalised by J): relative.
    "agree_rel": 1e-6,
    # A proven bound against another method's J: SCIP's holds to its tolerance (relative).
    "scip_bound_rel": 1e-5,
    "bnb_bound_rel": 1e-9,
    # Feasibility of the returned arrays [m].
    "feasible_abs": 1e-7,
}

pytestmark = pytest.mark.skipif(
    not all(importlib.util.find_spec(p) for p in global_.SCIP_REQUIRES),
    reason="the global back-end's SCIP mode (cvxpy, pyscipopt) is not installed",
)


def _options(**given: Any) -> dict[str, Any]:
    return opt.parse("global", given, global_.OPTIONS)


def _turning_scene(horizon: int) -> tuple[GaussianTrajectory, GoalPath]:
    """The scene of the wrong certificate: a turning goal, Σ_t = (0.2 + 0.8t)·I."""
    t = np.arange(1, horizon + 1) * 0.1
    traj = GaussianTrajectory(np.c_[8 * t, 0.3 * t**2], (0.2 + 0.8 * t)[:, None, None] * np.eye(2))
    goal = GoalPath([[0, 0], [20, 0], [25, 1], [28, 4], [30, 10], [30, 60]])
    return traj, goal


def test_a_bound_above_a_feasible_j_is_no_certificate() -> None:
    # The figures SCIP once reported as OPTIMAL: lower bound 1.98571 above J 1.96904.
    cert = check_certificate(
        1.98571, 1.96904, candidate_set=GLOBAL, nodes=1, time=0.1, method="scip", tolerance=1e-5
    )
    assert not cert.proven and not cert.is_global and "not a certificate" in cert.message
    assert cert.gap < 0
    # Within the tolerance it is rounding, clamped to J.
    near = check_certificate(
        1.96904 * (1 + 1e-7), 1.96904, candidate_set=GLOBAL, nodes=1, time=0.1, method="scip",
        tolerance=1e-5,
    )  # fmt: skip
    assert near.proven and near.lower_bound == 1.96904 and near.gap == 0.0
    nan = check_certificate(
        float("nan"), 1.0, candidate_set=GLOBAL, nodes=0, time=0.0, method="scip", tolerance=1e-5
    )
    assert not nan.proven


@pytest.mark.parametrize("solver", ["bnb", "scip"])
def test_the_wrong_certificate_scene_is_certified_below_j(solver: str) -> None:
    # 20 waypoints, smoothness 1e5: SCIP's bound was 0.85 % above a feasible J while the weight
    # stood outside the squares (its feasibility tolerance on the cone t ≥ ‖x‖² multiplied by
    # 1e5). With the weights inside the squares and J normalised, both solvers certify below J.
    traj, goal = _turning_scene(20)
    res = solve_joint(
        traj, goal, shape=ActorShape(4.5, 1.9), smoothness=1e5, backend="global", solver=solver
    )
    cert = res.certificate
    assert res.status is Status.OPTIMAL, res.message
    assert cert is not None and cert.proven and cert.is_global
    assert cert.lower_bound <= res.objective
    assert res.objective == pytest.approx(1.96904, abs=1e-5)
    rel = TOL["scip_bound_rel"] if solver == "scip" else TOL["bnb_bound_rel"]
    assert cert.gap <= rel


def test_a_stopped_scip_bounds_from_below() -> None:
    # H = 40, w = 1 on the turning scene: SCIP once claimed a bound 53 % above a feasible J
    # when stopped. A node limit (deterministic, unlike its clock) stops it here; its bound must
    # lie below branch and bound's certified optimum.
    traj, goal = _turning_scene(40)
    kw: dict[str, Any] = {"shape": ActorShape(4.5, 1.9), "smoothness": 1.0, "backend": "global"}
    bnb = solve_joint(traj, goal, solver="bnb", **kw)
    scip = solve_joint(traj, goal, solver="scip", node_limit=20, **kw)
    assert bnb.status is Status.OPTIMAL and bnb.certificate is not None
    assert scip.status is Status.MAX_ITERATIONS and scip.certificate is not None
    assert scip.certificate.proven and scip.certificate.nodes <= 21
    assert scip.certificate.lower_bound <= bnb.objective * (1 + TOL["scip_bound_rel"])
    assert bnb.certificate.lower_bound <= scip.objective * (1 + TOL["bnb_bound_rel"])


def test_all_segments_at_h60_is_certified_and_scip_returns() -> None:
    # H = 60, w = 1, window=None on the turning scene once ended the caller's process with
    # "double free or corruption (!prev)" inside SCIP. Branch and bound (the default) certifies
    # it over every segment; SCIP runs in its own process and comes back with a bound below J.
    traj, goal = _turning_scene(60)
    kw: dict[str, Any] = {"shape": ActorShape(4.5, 1.9), "smoothness": 1.0, "backend": "global"}
    bnb = solve_joint(traj, goal, window=None, **kw)
    cert = bnb.certificate
    assert bnb.status is Status.OPTIMAL, bnb.message
    assert cert is not None and cert.is_global and cert.proven and cert.gap <= 1e-8
    assert bnb.residuals().max_violation() <= TOL["feasible_abs"]
    scip = solve_joint(traj, goal, window=None, solver="scip", time_limit=3.0, **kw)
    assert scip.status in (Status.OPTIMAL, Status.TIME_LIMIT), scip.message
    assert scip.certificate is not None and scip.certificate.proven
    assert scip.certificate.candidate_set == GLOBAL
    assert scip.certificate.lower_bound <= bnb.objective * (1 + TOL["scip_bound_rel"])
    assert scip.objective >= cert.lower_bound * (1 - TOL["bnb_bound_rel"])


def _small(seed: int, monotone: bool) -> JointProblem:
    sc = make_scene(KINDS[seed % 4], 40 + seed, 7, 8)
    p = prepare(sc.trajectory, sc.goal, smoothness=float(1 + seed), anchor=sc.anchor)
    return replace(p, monotone=monotone)


@pytest.mark.parametrize("monotone", [False, True])
@pytest.mark.parametrize("seed", range(4))
def test_branch_and_bound_agrees_with_scip_on_small_problems(seed: int, monotone: bool) -> None:
    p = _small(seed, monotone)
    bnb = global_.solve(p, _options(solver="bnb"))
    scip = global_.solve(p, _options(solver="scip", time_limit=60.0))
    assert bnb.status is Status.OPTIMAL, bnb.message
    assert scip.status is Status.OPTIMAL, scip.message
    assert bnb.certificate is not None and scip.certificate is not None
    assert scip.certificate.method == "scip" and scip.certificate.proven
    assert bnb.objective == pytest.approx(scip.objective, rel=TOL["agree_rel"])
    # Each certificate bounds the other solver's J from below.
    assert bnb.certificate.lower_bound <= scip.objective * (1 + TOL["bnb_bound_rel"])
    assert scip.certificate.lower_bound <= bnb.objective * (1 + TOL["scip_bound_rel"])
    for res in (bnb, scip):
        r = res.residuals()
        assert r.max_violation() <= TOL["feasible_abs"] and r.order <= TOL["feasible_abs"]


def test_a_crash_of_scip_stays_in_its_process(monkeypatch: pytest.MonkeyPatch) -> None:
    # The native library once ended the caller with "double free or corruption"; SCIP runs in
    # a child process, whose death is a SOLVER_ERROR here. A child that aborts stands in for it.
    monkeypatch.setattr(global_, "_WORKER", (sys.executable, "-c", "import os; os.abort()"))
    p = _small(0, False)
    res = global_.solve(p, _options(solver="scip"))
    assert res.status is Status.SOLVER_ERROR
    assert "SCIP's process ended with signal" in res.message and "SIGABRT" in res.message
    assert np.isnan(res.prefix).all() and res.certificate is None


def test_a_child_that_returns_garbage_is_a_solver_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(global_, "_WORKER", (sys.executable, "-c", "print('hello')"))
    res = global_.solve(_small(1, False), _options(solver="scip"))
    assert res.status is Status.SOLVER_ERROR and "returned no result" in res.message


@pytest.mark.parametrize(
    "plugins",
    [
        [lambda y, g, ctx: y[:, 0] >= 1.0, lambda y, g, ctx: y[:, 0] <= 0.0],  # contradictory
        [lambda y, g, ctx: g[:, 0] >= 1e3],  # every goal point beyond the lane's end
    ],
    ids=["contradictory", "off-the-lane"],
)
def test_an_infeasible_plugin_is_infeasible_at_once(plugins: list[Any]) -> None:
    # The continuous relaxation (every assignment at once) decides a plug-in that cannot hold
    # before any branching, instead of SCIP running to its limit.
    traj, goal = _turning_scene(20)
    res = solve_joint(traj, goal, smoothness=1.0, backend="global", time_limit=5.0, plugins=plugins)
    assert res.status is Status.INFEASIBLE
    assert "continuous relaxation" in res.message and "scip_status" not in res.extras


def test_a_feasible_badly_scaled_plugin_is_never_called_infeasible() -> None:
    # y >= 1e9 m holds (y is free), with J near 1e18: SCIP may not finish on it, but the
    # result must not say INFEASIBLE, and a solution status must meet the plug-in.
    traj, goal = _turning_scene(20)
    res = solve_joint(
        traj,
        goal,
        smoothness=1.0,
        backend="global",
        time_limit=2.0,
        plugins=[lambda y, g, ctx: y[:, 0] >= 1e9],
    )
    assert res.status is not Status.INFEASIBLE, res.message
    # No solution: the message says what SCIP stopped on, and what the heuristic found.
    assert res.status.has_solution or (
        "without a feasible point" in res.message and "badly scaled" in res.message
    )
    # (the audit's own tolerance: a solution status above it would be CONSTRAINT_VIOLATION)
    assert not res.status.has_solution or res.residuals().plugins <= FEASIBILITY_TOL


def test_plugins_go_to_scip_and_are_certified() -> None:
    sc = make_scene("random", 5, 8, 8)

    def box(y: Any, g: Any, ctx: Any) -> Any:
        return y[:, 1] <= float(np.median(sc.trajectory.means[:, 1])) + 0.5

    res = solve_joint(
        sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, backend="global", plugins=[box]
    )
    cert = res.certificate
    assert res.status is Status.OPTIMAL, res.message
    assert cert is not None and cert.method == "scip" and cert.proven
    assert res.residuals().plugins <= TOL["feasible_abs"]
    assert res.extras["heuristic_objective"] >= res.objective * (1 - TOL["scip_bound_rel"])


def _same(a: JointResult, b: JointResult) -> bool:
    return (
        a.status is b.status
        and np.array_equal(a.prefix, b.prefix, equal_nan=True)
        and np.array_equal(a.segments, b.segments)
        and a.objective == b.objective
        and a.certificate is not None
        and b.certificate is not None
        and a.certificate.lower_bound == b.certificate.lower_bound
        and a.certificate.nodes == b.certificate.nodes
    )


def test_branch_and_bound_from_four_threads_equals_the_serial_solves() -> None:
    problems = []
    for i in range(12):
        sc = make_scene(KINDS[i % 4], 900 + i, (20, 30, 24)[i % 3], 20)
        p = prepare(sc.trajectory, sc.goal, smoothness=float(i % 3), anchor=sc.anchor)
        problems.append(replace(p, monotone=i % 2 == 1))
    opts = _options(solver="bnb")
    serial = [global_.solve(p, dict(opts)) for p in problems]
    orders = [np.random.default_rng(k).permutation(len(problems)) for k in range(4)]
    with ThreadPoolExecutor(4) as pool:
        done = list(
            pool.map(
                lambda order: [
                    (int(i), global_.solve(problems[int(i)], dict(opts))) for i in order
                ],
                orders,
            )
        )
    wrong = sum(not _same(res, serial[i]) for batch in done for i, res in batch)
    assert wrong == 0
    assert all(r.status is Status.OPTIMAL for r in serial), [r.message for r in serial]
