"""The exact monotone DP (w = 0) as the global certificate, on the hard cases of a map.

A U-turn and a hairpin that fold back, a sparse lane of two long segments, a stop with
coincident waypoints, an actor standing still, a per-waypoint optimum whose goal point lands
behind its predecessor's: the global back-end's certificate is the dynamic program's, OPTIMAL
to its rounding allowance, on the compiled and the numpy paths. Each scene first asserts the
property that makes it hard, so that none of them is vacuous.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

import us_core
from benchmarks.scenes import turn_scene
from formulations import Status, bb_bound, branch_bound, global_, monotone
from formulations import options as opt
from formulations.monotone import solve_monotone
from formulations.problem import JointProblem, prepare
from formulations.result import GLOBAL, check_certificate
from tests.tolerances import TOL
from us_core import GaussianTrajectory, GoalPath
from us_core.geometry import point_at, project


def _problem(traj: GaussianTrajectory, goal: GoalPath, anchor: np.ndarray) -> JointProblem:
    return replace(prepare(traj, goal, anchor=anchor), monotone=True)


def u_turn() -> JointProblem:
    sc = turn_scene("u_turn", 0)
    heading = np.unwrap(np.arctan2(sc.goal.vectors[:, 1], sc.goal.vectors[:, 0]))
    assert heading.max() - heading.min() >= np.pi - 1e-9  # the lane turns back on itself
    return _problem(sc.trajectory, sc.goal, sc.anchor)


def hairpin() -> JointProblem:
    # Branches 3 m apart, the trajectory cutting across from one to the other: the
    # per-waypoint optimum jumps to the far branch and back.
    ang = np.linspace(-np.pi / 2, np.pi / 2, 12)
    lane = np.vstack(([[-20.0, -1.5]], np.c_[1.5 * np.cos(ang), 1.5 * np.sin(ang)], [[-20.0, 1.5]]))
    t = np.arange(1, 41) * 0.1
    means = np.c_[-12.0 + 4.0 * t, -1.5 + 0.9 * t] + [503.0, -212.0]
    cov = np.einsum("t,ij->tij", (0.2 + 0.4 * t) ** 2, np.eye(2))
    goal = GoalPath(lane + [503.0, -212.0])
    arcs = us_core.stitch(GaussianTrajectory(means, cov), goal, method="exact").arcs
    assert (np.diff(arcs) < 0).any()
    return _problem(GaussianTrajectory(means, cov), goal, means[0] - [0.4, 0.0])


def sparse_two_segments() -> JointProblem:
    sc = turn_scene("sparse", 4)
    assert sc.goal.num_segments == 2 and sc.goal.lengths.min() >= 25.0
    return _problem(sc.trajectory, sc.goal, sc.anchor)


def long_sparse_small_j() -> JointProblem:
    # The thread test's scene: segments of 48, 42 and 170 m, J = 0.0209 (no anchor).
    from benchmarks.scenes import make_scene

    sc = make_scene("sparse", 542, 16, 12)
    assert sc.goal.lengths.max() >= 150.0
    return replace(prepare(sc.trajectory, sc.goal), monotone=True)


def stop() -> JointProblem:
    sc = turn_scene("stop", 2)
    steps = np.hypot(*np.diff(sc.trajectory.means, axis=0).T)
    assert (steps == 0.0).sum() >= 10  # exactly coincident waypoints
    return _problem(sc.trajectory, sc.goal, sc.anchor)


def standing() -> JointProblem:
    # Every waypoint at the anchor, 0.3 m off a 120 m lane; the covariances still grow.
    goal = GoalPath([[0.0, 0.0], [60.0, 0.0], [60.0, 60.0]])
    here = np.array([30.0, 0.3])
    t = np.arange(1, 31) * 0.1
    traj = GaussianTrajectory(np.tile(here, (30, 1)), np.einsum("t,ij->tij", 0.1 + t, np.eye(2)))
    return _problem(traj, goal, here)


def goal_behind() -> JointProblem:
    # The breakaway of issue 9: right after it, the exact goal point of a waypoint lands
    # behind its predecessor's on the lane.
    sc = turn_scene("breakaway", 0)
    arcs = us_core.stitch(sc.trajectory, sc.goal, method="exact").arcs
    assert (np.diff(arcs) < 0.0).sum() >= 10 and arcs.max() - arcs[-1] >= 2.0
    return _problem(sc.trajectory, sc.goal, sc.anchor)


def reversing() -> JointProblem:
    # Backing along the lane: every exact goal point is behind the one before.
    goal = GoalPath([[0.0, 0.0], [40.0, 0.0], [80.0, 10.0]])
    t = np.arange(1, 21) * 0.1
    means = point_at(goal, 50.0 - 3.0 * t) + [0.0, 0.5]
    traj = GaussianTrajectory(means, np.einsum("t,ij->tij", 0.05 + t, np.eye(2)))
    arcs = us_core.stitch(traj, goal, method="exact").arcs
    assert (np.diff(arcs) < 0).all()
    return _problem(traj, goal, point_at(goal, [50.0])[0])


CASES: dict[str, Callable[[], JointProblem]] = {
    f.__name__: f
    for f in (
        u_turn,
        hairpin,
        sparse_two_segments,
        long_sparse_small_j,
        stop,
        standing,
        goal_behind,
        reversing,
    )
}


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("case", list(CASES))
def test_the_dp_certifies_the_hard_cases(
    case: str, compiled: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    if compiled and (bb_bound.kernels() is None or not monotone.USE_NUMBA):
        pytest.skip(reason="numba is not installed")
    if not compiled:
        monkeypatch.setattr(bb_bound, "_KERNELS", None)
        monkeypatch.setattr(monotone, "USE_NUMBA", False)
    p = CASES[case]()
    res = global_.solve(p, opt.parse("global", {}, global_.OPTIONS))
    dp = solve_monotone(p)
    cert = res.certificate
    assert res.status is Status.OPTIMAL, res.message
    assert cert is not None and cert.method == "monotone dp" and cert.nodes == 1
    assert cert.is_global and cert.proven
    assert cert.lower_bound <= res.objective and cert.gap <= TOL["dp_gap_rel"]
    assert res.objective == pytest.approx(dp.objective, rel=TOL["dp_exact_rel"])
    assert res.residuals().max_violation() <= TOL["dp_feasible_abs"]
    # Never a step backward along G, from the anchor's projection on.
    start = [] if p.anchor is None else [float(project(p.goal, p.anchor).arcs[0])]
    arcs = np.concatenate((start, res.arcs))
    assert (np.diff(arcs) >= -TOL["dp_feasible_abs"]).all()
    assert (np.diff(dp.arcs) >= 0.0).all()
    # The bound's own dynamic program is the DP: its value is J up to the allowance.
    chain = bb_bound.Chain.of(p)
    bound = bb_bound.node_bound(chain, dp.prefix - p.origin, *chain.root())
    assert bound.value == pytest.approx(dp.objective, rel=TOL["dp_gap_rel"])
    assert bound.value <= dp.objective


def test_a_j_of_rounding_noise_closes_by_the_absolute_tolerance() -> None:
    # A trajectory exactly on a straight lane (as INTERACTION's test scenario): J is rounding
    # noise (~1e-26) and so is its relative gap, but J − L is far below ATOL: OPTIMAL, and the
    # message says by which rule.
    goal = GoalPath(np.array([[0.0, 0.0], [200.0, 0.0], [200.0, 200.0]]) + [3e3, -2e3])
    t = np.arange(1, 61) * 0.1
    means = np.c_[100.0 + 8.0 * t, np.zeros(60)] + [3e3, -2e3]
    traj = GaussianTrajectory(means, np.tile(0.01 * np.eye(2), (60, 1, 1)))
    p = _problem(traj, goal, means[0] - [0.8, 0.0])
    res = global_.solve(p, opt.parse("global", {}, global_.OPTIONS))
    cert = res.certificate
    assert res.status is Status.OPTIMAL, res.message
    assert cert is not None and cert.proven and cert.is_global
    assert 0.0 <= res.objective <= 1e-20 and res.objective - cert.lower_bound <= branch_bound.ATOL
    assert cert.gap <= TOL["dp_gap_rel"] or "absolute" in res.message
    # The rule itself: a relative gap above rtol closes only where J − L is within atol.
    noisy = check_certificate(
        -4e-25, 5e-26, candidate_set=GLOBAL, nodes=1, time=0.0, method="monotone dp", tolerance=1e-9
    )
    assert noisy.proven and noisy.gap > 1.0
    assert not noisy.closes(1e-8) and noisy.closes(1e-8, branch_bound.ATOL)
    far = check_certificate(
        0.5, 1.0, candidate_set=GLOBAL, nodes=1, time=0.0, method="monotone dp", tolerance=1e-9
    )
    assert not far.closes(1e-8, branch_bound.ATOL)
