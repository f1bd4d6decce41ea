"""The facts of CONTRACT §3 on random and adversarial scenes, for every back-end."""

from __future__ import annotations

import functools

import numpy as np
import pytest

import formulations
import us_core
from benchmarks.scenes import KINDS, Scene, make_scene
from formulations import JointResult, Status, solve_joint, turning
from tests.tolerances import TOL

HEURISTICS = ("osqp", "casadi", "cvxpy")
SCENES = [(kind, seed) for kind in KINDS for seed in (0, 1)]


@functools.cache
def scene(kind: str, seed: int, horizon: int = 60, segments: int = 90) -> Scene:
    return make_scene(kind, seed, horizon, segments)


@functools.cache
def solved(
    backend: str, kind: str, seed: int, smooth: bool, horizon: int = 60, segments: int = 90
) -> JointResult:
    sc = scene(kind, seed, horizon, segments)
    extra = {"window": 2} if backend == "global" else {}
    return solve_joint(
        sc.trajectory,
        sc.goal,
        smoothness=1.0 if smooth else 0.0,
        anchor=sc.anchor if smooth else None,
        backend=backend,
        **extra,
    )


def _audit(res: JointResult) -> None:
    r = res.residuals()
    assert r.objective_error <= TOL["objective_error"]
    assert r.tau_bounds <= TOL["feasible_abs"] and r.goal_points <= TOL["feasible_abs"]
    assert r.assignment_gap >= -TOL["assignment_rel"] * max(1.0, abs(r.objective))
    assert res.path.shape[1] == 2 and np.array_equal(res.path[: res.prefix.shape[0]], res.prefix)
    assert res.setup_time > 0 and res.solve_time > 0 and res.iterations >= 1
    hist = np.asarray(res.history)
    assert (np.diff(hist) <= TOL["monotone_rel"] * np.abs(hist[:-1])).all()


@pytest.mark.parametrize("backend", HEURISTICS)
@pytest.mark.parametrize(("kind", "seed"), SCENES)
def test_without_smoothness_j_is_the_exact_sum(backend: str, kind: str, seed: int) -> None:
    sc = scene(kind, seed)
    res = solved(backend, kind, seed, False)
    exact = us_core.stitch(sc.trajectory, sc.goal, method="exact").objective.sum()
    alternating = us_core.stitch(sc.trajectory, sc.goal, method="alternating").objective.sum()
    assert res.status is Status.OPTIMAL and res.backend == backend
    assert res.objective == pytest.approx(exact, rel=TOL["exact_sum_rel"])
    assert res.objective <= alternating * (1 + TOL["order_rel"])
    _audit(res)


@pytest.mark.parametrize("kind", ["u_turn", "sparse"])
def test_without_smoothness_global_is_the_exact_sum(kind: str) -> None:
    sc = scene(kind, 0, 10, 16)
    res = solved("global", kind, 0, False, 10, 16)
    exact = us_core.stitch(sc.trajectory, sc.goal, method="exact").objective.sum()
    assert res.status is Status.OPTIMAL
    assert res.objective == pytest.approx(exact, rel=TOL["exact_sum_rel"])


@pytest.mark.parametrize(("kind", "seed"), SCENES)
def test_with_smoothness_the_back_ends_agree(kind: str, seed: int) -> None:
    results = [solved(b, kind, seed, True) for b in HEURISTICS]
    for res in results:
        assert res.status is Status.OPTIMAL, res.message
        _audit(res)
    ref = results[0].objective
    for res in results[1:]:
        assert res.objective == pytest.approx(ref, rel=TOL["agree_rel"]), res.backend
    # Smoothness costs something: J is above the unsmoothed optimum.
    assert ref >= solved("osqp", kind, seed, False).objective * (1 - TOL["exact_sum_rel"])


@pytest.mark.parametrize("kind", KINDS)
def test_global_is_no_worse_than_each_heuristic(kind: str) -> None:
    glob = solved("global", kind, 0, True, 10, 16)
    assert glob.status is Status.OPTIMAL, glob.message
    lower = glob.extras["lower_bound"]
    for backend in HEURISTICS:
        heur = solved(backend, kind, 0, True, 10, 16)
        assert glob.objective <= heur.objective * (1 + TOL["global_rel"])
        # SCIP's certificate bounds every heuristic from below (to its tolerance).
        assert lower <= heur.objective * (1 + TOL["scip_rel"])
    assert glob.objective >= lower - TOL["scip_rel"] * abs(lower)
    assert glob.extras["gap"] >= -TOL["scip_rel"]


def test_global_certifies_the_gap_of_a_poor_heuristic() -> None:
    sc = scene("random", 7, 10, 16)
    # One round from the exact per-waypoint assignment, with strong smoothing: not optimal.
    poor = solve_joint(
        sc.trajectory, sc.goal, smoothness=30.0, anchor=sc.anchor, backend="cvxpy", max_rounds=1
    )
    glob = solve_joint(
        sc.trajectory,
        sc.goal,
        smoothness=30.0,
        anchor=sc.anchor,
        backend="global",
        heuristic=poor,
        window=3,
    )
    assert glob.status is Status.OPTIMAL
    assert glob.objective < poor.objective * (1 - TOL["improve_rel"])
    gap = (poor.objective - glob.extras["lower_bound"]) / poor.objective
    assert glob.extras["gap"] == pytest.approx(gap, rel=TOL["rounding"])
    assert glob.extras["gap"] >= glob.extras["optimality_gap"] - TOL["scip_rel"] > 0


@pytest.mark.parametrize(("kind", "seed"), SCENES)
def test_reassignment_never_increases_j(kind: str, seed: int) -> None:
    for backend in HEURISTICS:
        res = solved(backend, kind, seed, True)
        hist = np.asarray(res.history)
        assert len(hist) == res.iterations or "kept round" in res.message
        assert (np.diff(hist) <= TOL["monotone_rel"] * np.abs(hist[:-1])).all()
        # The loop starts from the exact per-waypoint assignment and only improves on it.
        one = solve_joint(
            scene(kind, seed).trajectory,
            scene(kind, seed).goal,
            smoothness=1.0,
            anchor=scene(kind, seed).anchor,
            backend="osqp",
            max_rounds=1,
        )
        assert res.objective <= one.objective * (1 + TOL["agree_rel"])


def _radius(kind: str) -> float:
    return {"random": 8.0, "u_turn": 9.0, "sparse": 12.0, "leaves_lane": 6.0}[kind]


@pytest.mark.parametrize(("kind", "seed"), SCENES)
def test_turn_radius_holds(kind: str, seed: int) -> None:
    sc = scene(kind, seed, 40, 60)
    radius = _radius(kind)
    res = solve_joint(
        sc.trajectory,
        sc.goal,
        smoothness=1.0,
        anchor=sc.anchor,
        backend="casadi",
        turn_radius=radius,
    )
    free = solve_joint(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor)
    assert res.status is Status.OPTIMAL, res.message
    chain = np.vstack((sc.anchor, res.prefix))
    assert turning.max_curvature(chain) <= (1 + TOL["curvature_rel"]) / radius
    r = res.residuals()
    assert r.turn_radius <= TOL["curvature_rel"] and not r.violations()
    assert r.objective_error <= TOL["objective_error"]
    assert res.objective >= free.objective * (1 - TOL["turn_order_rel"])
    assert res.extras["qp_objective"] == pytest.approx(free.objective, rel=TOL["agree_rel"])


def test_turn_radius_on_a_stop_and_a_u_turn() -> None:
    # The actor stands still for a second, then turns back: coincident waypoints must not hide
    # a kink from the check (the NLP keeps its thinning and its steps away from zero).
    h = 30
    t = np.arange(1, h + 1) * 0.1
    x = np.where(t < 1.0, 3 * t, np.where(t < 2.0, 3.0, 3.0 - 3 * (t - 2.0)))
    y = np.where(t < 2.0, 0.0, 0.8 * (t - 2.0))
    means = np.c_[x, y] + [500.0, 300.0]
    cov = np.tile(np.eye(2) * 0.3, (h, 1, 1))
    traj = us_core.GaussianTrajectory(means, cov)
    goal = us_core.GoalPath(np.array([[-5.0, 0.0], [30.0, 0.0]]) + [500.0, 300.0])
    anchor = np.array([500.0, 300.0])
    res = solve_joint(traj, goal, smoothness=0.5, anchor=anchor, backend="casadi", turn_radius=4.0)
    assert res.status is Status.OPTIMAL, res.message
    chain = np.vstack((anchor, res.prefix))
    assert turning.max_curvature(chain) <= (1 + TOL["curvature_rel"]) / 4.0
    kept = turning.kept_indices(chain)
    steps = np.linalg.norm(np.diff(chain[kept], axis=0), axis=1)
    assert steps.min() >= turning.MIN_STEP


def test_available_backends_lists_the_registry() -> None:
    assert formulations.available_backends() == ("osqp", "casadi", "cvxpy", "global", "banded")


def test_turn_radius_without_anchor_or_smoothness() -> None:
    sc = scene("u_turn", 1, 30, 40)
    res = solve_joint(sc.trajectory, sc.goal, backend="casadi", turn_radius=7.0)
    assert res.status is Status.OPTIMAL, res.message
    assert turning.max_curvature(res.prefix) <= (1 + TOL["curvature_rel"]) / 7.0
    free = solve_joint(sc.trajectory, sc.goal, backend="casadi")
    assert res.objective >= free.objective * (1 - TOL["turn_order_rel"])


@pytest.mark.parametrize("backend", [*HEURISTICS, "global"])
@pytest.mark.parametrize(("h", "k"), [(1, 1), (2, 3), (3, 1)])
def test_tiny_problems(backend: str, h: int, k: int) -> None:
    # A single waypoint, two waypoints, a two-point goal path: the edge cases of the chain.
    means = np.c_[np.arange(1, h + 1) * 1.0, np.ones(h)] + 1000.0
    traj = us_core.GaussianTrajectory(means, np.tile(np.eye(2), (h, 1, 1)))
    goal = us_core.GoalPath(np.c_[np.linspace(0, 10, k + 1), np.zeros(k + 1)] + 1000.0)
    exact = us_core.stitch(traj, goal, method="exact").objective.sum()
    res = solve_joint(traj, goal, backend=backend)
    assert res.status is Status.OPTIMAL
    assert res.objective == pytest.approx(exact, rel=TOL["exact_sum_rel"])
    smooth = solve_joint(traj, goal, backend=backend, smoothness=1.0, anchor=[1000.0, 1000.0])
    ref = solve_joint(traj, goal, smoothness=1.0, anchor=[1000.0, 1000.0])
    assert smooth.objective == pytest.approx(ref.objective, rel=TOL["agree_rel"])
