"""The stateful fast paths: set up once, update, re-solve (OSQP, cvxpy DPP, CasADi Functions)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks.scenes import make_scene
from formulations import Status, casadi_, cvxpy_, osqp_, solve_joint, turning
from formulations.problem import prepare
from tests.tolerances import TOL
from us_core import GaussianTrajectory, GoalPath, InputError


@pytest.fixture(scope="module")
def sc():
    return make_scene("random", 4, horizon=30, segments=40)


def _setup(sc, solver, smoothness=1.0):
    p = prepare(sc.trajectory, sc.goal, smoothness=smoothness, anchor=sc.anchor)
    tr = sc.trajectory
    solver.setup(
        tr.means,
        tr.covariances,
        p.lambdas,
        sc.goal,
        p.start.segments,
        smoothness=smoothness,
        anchor=sc.anchor,
    )
    return p


def test_osqp_update_equals_a_fresh_setup(sc) -> None:
    s = osqp_.OsqpJointSolver(30)
    p = _setup(sc, s)
    s.warm_start(p.stitched.prefix, p.start.taus)
    first = s.solve()
    assert first.status is Status.OPTIMAL and first.refined > 0
    rng = np.random.default_rng(1)
    means = sc.trajectory.means + rng.normal(0, 0.05, (30, 2))
    cov = sc.trajectory.covariances * 1.1
    s.update(means=means, covariances=cov)
    again = s.solve()
    fresh = osqp_.OsqpJointSolver(30)
    fresh.setup(means, cov, p.lambdas, sc.goal, p.start.segments, smoothness=1.0, anchor=sc.anchor)
    cold = fresh.solve()
    assert again.status is Status.OPTIMAL and cold.status is Status.OPTIMAL
    np.testing.assert_allclose(again.prefix, cold.prefix, atol=TOL["solution_abs"])
    np.testing.assert_allclose(again.taus, cold.taus, atol=TOL["solution_abs"])


def test_osqp_sends_only_what_changed(sc, monkeypatch) -> None:
    s = osqp_.OsqpJointSolver(30)
    _setup(sc, s)
    s.solve()
    sent: list[set[str]] = []
    raw_update = s.raw.update

    def spy(**kw):
        sent.append(set(kw))
        raw_update(**kw)

    monkeypatch.setattr(s.raw, "update", spy)
    s.update(means=sc.trajectory.means + 0.01)  # P unchanged: the factorisation is kept
    s.solve()
    s.update(lambdas=np.ones(30))
    s.solve()
    assert sent == [{"q", "l", "u"}, {"q", "l", "u", "Px"}]


def test_osqp_rejects_unknown_keys_and_bad_order(sc) -> None:
    s = osqp_.OsqpJointSolver(30)
    with pytest.raises(InputError, match="update.*setup"):
        s.update(means=sc.trajectory.means)
    with pytest.raises(InputError, match="solve.*setup"):
        s.solve()
    _setup(sc, s)
    with pytest.raises(InputError, match="update.*unknown key.*speed.*valid: means"):
        s.update(speed=3.0)
    with pytest.raises(InputError, match="lambdas"):
        s.update(lambdas=-np.ones(30))
    with pytest.raises(InputError, match="segments"):
        s.update(segments=np.full(30, 999))
    with pytest.raises(InputError, match="horizon"):
        osqp_.OsqpJointSolver(0)


def test_osqp_status_map_defaults_to_solver_error() -> None:
    assert osqp_.map_status(1) is Status.OPTIMAL
    assert osqp_.map_status(9) is Status.SOLVER_ERROR  # non-convex
    assert osqp_.map_status(12345) is Status.SOLVER_ERROR


def test_cvxpy_problem_is_dpp_and_compiled_once(sc) -> None:
    first = solve_joint(sc.trajectory, sc.goal, smoothness=1.0, backend="cvxpy")
    second = solve_joint(sc.trajectory, sc.goal, smoothness=2.0, anchor=sc.anchor, backend="cvxpy")
    assert first.extras["dpp"] and second.extras["dpp"]
    assert second.extras["compile_time"] == 0.0  # the cached, compiled problem was re-solved
    assert cvxpy_._shared(30, "CLARABEL") is cvxpy_._shared(30, "CLARABEL")
    s = cvxpy_.CvxpyJointSolver(30)
    assert s.problem.is_dpp()
    with pytest.raises(InputError, match="update.*unknown key.*foo"):
        s.update(foo=1)
    assert cvxpy_.map_status("optimal") is Status.OPTIMAL
    assert cvxpy_.map_status("unbounded") is Status.SOLVER_ERROR
    assert cvxpy_.map_status(None) is Status.SOLVER_ERROR


def test_cvxpy_with_osqp_agrees(sc) -> None:
    a = solve_joint(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, backend="cvxpy")
    b = solve_joint(
        sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, backend="cvxpy", solver="osqp"
    )
    assert b.status.has_solution and b.extras["solver"] == "OSQP"
    assert b.objective == pytest.approx(a.objective, rel=TOL["agree_rel"])


def test_casadi_functions_are_compiled_once() -> None:
    f1 = casadi_.qp_function(30, 1e-5, 1e-5, 4000)
    assert casadi_.qp_function(30, 1e-5, 1e-5, 4000) is f1
    kept = tuple(range(31))
    n1 = casadi_.nlp_function(30, True, kept, 1e-8, 500)
    assert casadi_.nlp_function(30, True, kept, 1e-8, 500) is n1
    # counts of kept-step, dropped-point and curvature constraints
    assert n1[1:] == (30, 0, 29)
    _, keep, drop, turn = casadi_.nlp_function(30, False, (0, 2, 5, 29), 1e-8, 500)
    assert (keep, drop, turn) == (3, 26, 2)


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 1000), angle=st.floats(-np.pi, np.pi), shift=st.floats(-5e4, 5e4))
def test_rigid_motions_move_the_solution_with_the_scene(
    seed: int, angle: float, shift: float
) -> None:
    # The local frame makes the answer independent of where the scene sits on the map.
    sc = make_scene("random", seed, horizon=20, segments=20)
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])

    def move(p):
        return p @ rot.T + shift

    traj = GaussianTrajectory(move(sc.trajectory.means), rot @ sc.trajectory.covariances @ rot.T)
    goal = GoalPath(move(sc.goal.points))
    base = solve_joint(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor)
    moved = solve_joint(traj, goal, smoothness=1.0, anchor=move(sc.anchor))
    assert moved.status is Status.OPTIMAL
    assert moved.objective == pytest.approx(base.objective, rel=TOL["rigid_rel"])
    np.testing.assert_allclose(moved.prefix, move(base.prefix), atol=TOL["rigid_abs"])


def test_the_nlp_restart_chain_is_feasible() -> None:
    rng = np.random.default_rng(2)
    warm = np.cumsum(rng.normal(0, 0.2, (30, 2)), axis=0)
    warm[10:14] = warm[9]  # standing still: dropped points
    anchor = np.zeros(2)
    chain = np.vstack((anchor, warm))
    kept = tuple(int(i) for i in turning.kept_indices(chain))
    straight = casadi_._straight_chain(warm, anchor, kept)
    new_chain = np.vstack((anchor, straight))
    assert tuple(turning.kept_indices(new_chain)) == kept
    assert turning.max_curvature(new_chain) == pytest.approx(0.0, abs=TOL["rounding"])


def test_turn_radius_where_ipopt_needs_the_restart(monkeypatch: pytest.MonkeyPatch) -> None:
    # Leaving the lane, the QP prefix stops and reverses; from it IPOPT ends over the limit in
    # the first rounds. (From the straight chain tried next it now stays feasible, bound_push
    # being 1e-8: the restart is made to start from the same point.) Those rounds are no
    # solution, but reassigned from them the loop converges.
    monkeypatch.setattr(casadi_, "_straight_chain", lambda warm, anchor, kept: warm)
    sc = make_scene("leaves_lane", 303)
    res = solve_joint(
        sc.trajectory,
        sc.goal,
        smoothness=1.0,
        anchor=sc.anchor,
        backend="casadi",
        turn_radius=6.0,
        nlp_start="qp",
    )
    assert res.status is Status.OPTIMAL, res.message
    assert "first rejected: over a constraint" in res.message
    chain = np.vstack((sc.anchor, res.prefix))
    assert turning.max_curvature(chain) <= (1 + TOL["curvature_rel"]) / 6.0
    assert not res.residuals().violations()


def test_osqp_monotone_refuses_an_assignment_out_of_order_and_keeps_its_own(sc) -> None:
    p = prepare(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, monotone=True)
    s = osqp_.OsqpJointSolver(30, monotone=True)
    tr = sc.trajectory
    s.setup(tr.means, tr.covariances, p.lambdas, sc.goal, p.start.segments, smoothness=1.0,
            anchor=sc.anchor, prefix=p.start_prefix + p.origin, taus=p.start.taus)  # fmt: skip
    first = s.solve()
    assert first.status is Status.OPTIMAL and first.refined > 0
    backwards = p.start.segments[::-1].copy()
    assert (np.diff(backwards) < 0).any()
    with pytest.raises(InputError, match="^segments: out of order"):
        s.update(segments=backwards)
    s.warm_start(p.start_prefix + p.origin, p.start.taus)
    again = s.solve()  # the solver still holds the assignment it had
    np.testing.assert_allclose(again.prefix, first.prefix, atol=TOL["solution_abs"])
    assert again.objective == pytest.approx(first.objective, rel=TOL["solution_abs"])
