"""Honest results (CONTRACT §3): residuals from the result's own arrays, no violating solution.

The audit is checked two ways: on results whose arrays are changed by hand after the solve (the
residuals must follow the arrays, not the solver's report), and on real inputs where a solver
returns a point over the turn radius (a stop-and-reverse trajectory on a radius-8 U-turn lane).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from benchmarks.scenes import make_scene
from formulations import JointResult, Status, casadi_, solve_joint, turning
from formulations.result import audited
from tests.tolerances import TOL
from us_core import GaussianTrajectory, GoalPath, InputError

R_LANE = 8.0


def _u_turn_lane() -> GoalPath:
    """A lane that turns back on a half circle of radius 8 m."""
    ang = np.linspace(-np.pi / 2, np.pi / 2, 17)
    arc = np.c_[20.0 + R_LANE * np.cos(ang), R_LANE * np.sin(ang)]
    return GoalPath(np.vstack(([[-10.0, -R_LANE]], arc, [[-10.0, R_LANE]])) + [300.0, 200.0])


def _stop_and_reverse(h: int, stop: float) -> GaussianTrajectory:
    """6 m/s along the lane's first leg, then a stop at ``stop`` seconds and back at 6 m/s."""
    t = np.arange(1, h + 1) * 0.1
    x = np.where(t < stop, 6.0 * t, 6.0 * stop - 6.0 * (t - stop))
    means = np.c_[x, np.full(h, -R_LANE)] + [300.0, 200.0]
    cov = np.tile(np.eye(2), (h, 1, 1)) * (0.3 * (1 + t))[:, None, None]
    return GaussianTrajectory(means, cov)


ANCHOR = np.array([300.0, 200.0 - R_LANE])


@pytest.mark.parametrize("backend", ["osqp", "casadi", "cvxpy", "global", "banded"])
def test_objective_error_compares_with_the_solvers_own_objective(backend: str) -> None:
    sc = make_scene("random", 3, horizon=10, segments=12)
    res = solve_joint(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, backend=backend)
    r = res.residuals()
    assert res.status is Status.OPTIMAL, res.message
    assert math.isfinite(res.solver_objective)
    assert r.objective_error <= TOL["objective_error"]
    # The recomputed J follows the arrays, the solver's figure does not.
    moved = dataclasses.replace(res, prefix=res.prefix + 0.5)
    assert moved.residuals().objective_error > 1e3 * TOL["objective_error"]


@pytest.mark.parametrize("backend", ["osqp", "banded"])
def test_the_convex_mode_reports_its_steps_objective(backend: str) -> None:
    # The convex turn-radius mode: the solver's figure is the last accepted step's J.
    sc = make_scene("u_turn", 1, horizon=30, segments=40)
    res = solve_joint(
        sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, backend=backend, turn_radius=7.0
    )
    assert res.status is Status.OPTIMAL, res.message
    assert res.extras["turn_active"] and not res.residuals().violations()
    assert res.residuals().objective_error <= TOL["objective_error"]
    assert res.solver_objective != res.extras["qp_objective"]


def test_the_nlp_reports_ipopts_objective() -> None:
    sc = make_scene("u_turn", 1, horizon=30, segments=40)
    res = solve_joint(
        sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, backend="casadi", turn_radius=7.0
    )
    assert res.status is Status.OPTIMAL, res.message
    assert res.residuals().objective_error <= TOL["objective_error"]
    assert res.solver_objective != res.extras["qp_objective"]


def test_plugin_constraints_are_re_evaluated_at_the_arrays() -> None:
    sc = make_scene("leaves_lane", 2, horizon=20, segments=20)
    top = float(sc.trajectory.means[:, 1].mean())

    def below(y, g, ctx):
        return y[:, 1] <= top

    res = solve_joint(sc.trajectory, sc.goal, backend="cvxpy", plugins=[below])
    assert res.status is Status.OPTIMAL, res.message
    assert res.residuals().plugins <= TOL["plugin_abs"]
    # Lift the prefix above the bound: the residual is the lift beyond it, from the arrays.
    lifted = res.prefix.copy()
    lifted[:, 1] = np.maximum(lifted[:, 1], top) + 0.25
    moved = dataclasses.replace(res, prefix=lifted)
    assert moved.residuals().plugins == pytest.approx(0.25, rel=TOL["closed_form"])
    bad = audited(moved)
    assert bad.status is Status.CONSTRAINT_VIOLATION and not bad.status.has_solution
    assert "plugins 0.25" in bad.message and np.isnan(bad.path).all()
    np.testing.assert_array_equal(bad.prefix, lifted)  # kept for inspection


def _broken(res: JointResult, what: str) -> JointResult:
    """``res`` with one constraint broken by hand in its arrays."""
    if what == "tau_bounds":  # τ past the segment's end, the goal point moved with it
        p = res.problem
        assert p is not None
        taus = res.taus.copy()
        taus[3] = 1.05
        g = res.goal_points.copy()
        g[3] = p.goal.starts[res.segments[3]] + 1.05 * p.goal.vectors[res.segments[3]]
        return dataclasses.replace(res, taus=taus, goal_points=g)
    if what == "goal_points":  # a goal point off its segment by 1 cm
        return dataclasses.replace(res, goal_points=res.goal_points + [0.0, 0.01])
    # order: the goal points of waypoints 5 and 6 swapped (monotone progress asked for)
    idx = np.arange(res.segments.size)
    idx[[5, 6]] = [6, 5]
    return dataclasses.replace(
        res, segments=res.segments[idx], taus=res.taus[idx], goal_points=res.goal_points[idx]
    )


@pytest.mark.parametrize("what", ["tau_bounds", "goal_points", "order"])
def test_each_broken_constraint_is_a_constraint_violation(what: str) -> None:
    sc = make_scene("random", 3, horizon=12, segments=12)
    res = solve_joint(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, monotone=True)
    assert res.status is Status.OPTIMAL and not res.residuals().violations()
    assert len(set(res.arcs[4:8].round(6))) == 4  # the swap below is a step back
    bad = audited(_broken(res, what))
    assert bad.status is Status.CONSTRAINT_VIOLATION and not bad.status.has_solution
    assert what in bad.residuals().violations() and what in bad.message
    assert np.isnan(bad.path).all()


def test_a_kinked_prefix_under_a_turn_radius_is_no_solution() -> None:
    sc = make_scene("random", 4, horizon=20, segments=20)
    res = solve_joint(
        sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, backend="casadi", turn_radius=8.0
    )
    assert res.status is Status.OPTIMAL and not res.residuals().violations()
    kinked = res.prefix.copy()
    kinked[10] += [0.0, 1.0]
    bad = audited(dataclasses.replace(res, prefix=kinked))
    r = bad.residuals()
    assert bad.status is Status.CONSTRAINT_VIOLATION
    assert r.turn_radius > TOL["curvature_rel"] and set(r.violations()) == {"turn_radius"}
    assert r.max_curvature == pytest.approx(
        turning.max_curvature(np.vstack((sc.anchor, kinked))), rel=TOL["rounding"]
    )


def test_monotone_order_is_audited() -> None:
    # Stopping and reversing, the per-waypoint optimal goal points step back along G.
    res = solve_joint(_stop_and_reverse(30, 1.5), _u_turn_lane(), anchor=ANCHOR)
    arcs = res.arcs
    back = float(np.maximum(arcs[:-1] - arcs[1:], 0.0).max())
    assert back > 0.1  # the prefix folds back
    assert res.residuals().order == 0.0  # not asked for: not a constraint
    assert res.problem is not None
    monotone = dataclasses.replace(res.problem, monotone=True)
    r = dataclasses.replace(res, problem=monotone).residuals()
    assert r.order == pytest.approx(back, rel=TOL["rounding"])
    assert "order" in r.violations()


def _casadi_on_reverse(h: int, stop: float, w: float, radius: float, **kw: object) -> JointResult:
    """The ``casadi`` back-end with a turn radius on the stop-and-reverse trajectory."""
    return solve_joint(
        _stop_and_reverse(h, stop),
        _u_turn_lane(),
        smoothness=w,
        anchor=ANCHOR,
        backend="casadi",
        turn_radius=radius,
        **kw,
    )


@pytest.mark.parametrize("start", ["qp", "convex"])
def test_stop_and_reverse_on_a_u_turn_lane_is_honest(start: str) -> None:
    # IPOPT ended these at its iteration cap or "succeeded" over the limit from the QP
    # solution; whatever it says, a result carries a solution status exactly when it passes.
    for h, stop, w in ((30, 1.0, 1.0), (40, 1.0, 0.0), (60, 1.0, 1.0), (60, 2.0, 0.0)):
        res = _casadi_on_reverse(h, stop, w, R_LANE, nlp_start=start)
        r = res.residuals()
        assert res.status.has_solution is not bool(r.violations()), res.message
        assert res.status.has_solution, res.message  # the straight-chain restart is feasible
        chain = np.vstack((ANCHOR, res.prefix))
        assert turning.max_curvature(chain) <= (1 + TOL["curvature_rel"]) / R_LANE


@pytest.mark.parametrize("radius", [1e4, 1e5, 1e6])
@pytest.mark.parametrize("start", ["qp", "convex"])
def test_stop_and_reverse_with_a_huge_radius_is_solved_by_the_nlp(
    radius: float, start: str
) -> None:
    # A straight chain is feasible; IPOPT itself must find it (no convex fallback): once it
    # ended CONSTRAINT_VIOLATION at R = 1e5 and SOLVER_ERROR (restoration failure, also from
    # the straight chain) at R = 1e6, the squared curvature rows being degenerate there.
    for h, stop, w in ((40, 1.0, 0.0), (60, 1.0, 1.0), (60, 2.0, 0.0), (60, 1.5, 1.0)):
        res = _casadi_on_reverse(h, stop, w, radius, nlp_start=start, convex_fallback=False)
        assert res.status is Status.OPTIMAL, (h, stop, res.message)
        r = res.residuals()
        assert not r.violations() and r.max_curvature * radius <= 1 + TOL["curvature_rel"]
        free = solve_joint(_stop_and_reverse(h, stop), _u_turn_lane(), smoothness=w, anchor=ANCHOR)
        assert res.objective >= free.objective * (1 - TOL["turn_order_rel"])


def test_a_capped_nlp_over_the_limit_is_a_constraint_violation(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Capped at 5 iterations from the QP's solution IPOPT ends over the limit; the restart
    # from a straight chain (feasible, and kept so by IPOPT since bound_push is 1e-8) is made
    # to start from the same point, so that both attempts end over the limit.
    monkeypatch.setattr(casadi_, "_straight_chain", lambda warm, anchor, kept: warm)
    res = _casadi_on_reverse(
        60,
        1.0,
        1.0,
        R_LANE,
        ipopt_max_iter=5,
        nlp_start="qp",  # the convex mode's start is feasible
        convex_fallback=False,  # else the convex mode replaces what IPOPT found
    )
    r = res.residuals()
    assert res.status is Status.CONSTRAINT_VIOLATION and not res.status.has_solution
    assert "curvature" in res.message and "straight chain" in res.message
    assert np.isfinite(res.prefix).all() and np.isnan(res.path).all()
    assert r.turn_radius > TOL["curvature_rel"] and "turn_radius" in r.violations()
    assert r.max_curvature == pytest.approx(
        turning.max_curvature(np.vstack((ANCHOR, res.prefix))), rel=TOL["rounding"]
    )


def test_no_solution_means_nan_residuals() -> None:
    sc = make_scene("leaves_lane", 2, horizon=10, segments=10)

    def impossible(y, g, ctx):
        return [y[0, 0] >= ctx.means[0, 0] + 1e3, y[0, 0] <= ctx.means[0, 0]]

    res = solve_joint(sc.trajectory, sc.goal, backend="cvxpy", plugins=[impossible])
    assert res.status is Status.INFEASIBLE
    assert all(math.isnan(v) for v in dataclasses.astuple(res.residuals()))
    assert audited(res) is res


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (math.inf, "turn_radius.*finite"),
        (math.nan, "turn_radius.*finite"),
        (-math.inf, "turn_radius.*finite"),
        (0.0, "turn_radius.*> 0"),
        (True, "turn_radius.*number"),
        ("8", "turn_radius.*number"),
    ],
)
def test_bad_turn_radius(value: object, match: str) -> None:
    sc = make_scene("random", 0, horizon=5, segments=5)
    with pytest.raises(InputError, match=match):
        solve_joint(sc.trajectory, sc.goal, backend="casadi", turn_radius=value)


@pytest.mark.parametrize("anchor", [[np.nan, 0.0], [0.0, np.inf], [[0.0, 0.0], [1.0, 1.0]]])
def test_bad_anchor(anchor: object) -> None:
    sc = make_scene("random", 0, horizon=5, segments=5)
    with pytest.raises(InputError, match="anchor"):
        solve_joint(sc.trajectory, sc.goal, anchor=anchor)


def test_a_solution_status_with_nan_arrays_is_a_solver_error() -> None:
    sc = make_scene("random", 1, horizon=6, segments=6)
    res = solve_joint(sc.trajectory, sc.goal)
    broken = dataclasses.replace(res, prefix=np.full_like(res.prefix, np.nan))
    out = audited(broken)
    assert out.status is Status.SOLVER_ERROR and "non-finite" in out.message
    assert np.isnan(out.path).all()


@pytest.mark.parametrize("kind", ["random", "u_turn", "sparse", "leaves_lane"])
def test_the_compiled_audit_measures_what_the_numpy_one_does(
    kind: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # audited() takes the τ bounds and goal-point distances from a compiled kernel when numba
    # is there; the numpy residuals are the reference, on clean and on broken arrays.
    from formulations import result as result_mod
    from us_core import _kernels as us_kernels

    kernel = result_mod._audit_kernel()
    if kernel is None:
        pytest.skip(reason="numba is not installed or is disabled")
    sc = make_scene(kind, 5, horizon=30, segments=20)
    res = solve_joint(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, backend="banded")
    assert res.status is Status.OPTIMAL, res.message
    rng = np.random.default_rng(7)
    taus = res.taus.copy()
    taus[[3, 17]] = [-2e-6, 1.0 + 5e-6]  # out of [0, 1]
    off = res.goal_points + rng.normal(0.0, 1e-5, res.goal_points.shape)  # off their segments
    variants = [res, dataclasses.replace(res, taus=taus), dataclasses.replace(res, goal_points=off)]
    p = res.problem
    assert p is not None
    for v in variants:
        finite, bound, dist = kernel.measure(
            v.prefix, v.taus, v.goal_points, v.segments, p.goal.starts, p.goal.vectors, p.origin
        )
        r = v.residuals()
        assert finite and bound == r.tau_bounds and dist == r.goal_points
        fast = audited(v)
        monkeypatch.setattr(us_kernels, "USE_NUMBA", False)
        slow = audited(v)
        monkeypatch.setattr(us_kernels, "USE_NUMBA", True)
        assert (fast.status, fast.message) == (slow.status, slow.message)
    assert audited(variants[0]) is variants[0]
    assert audited(variants[1]).status is Status.CONSTRAINT_VIOLATION
    assert audited(variants[2]).status is Status.CONSTRAINT_VIOLATION
    nan = dataclasses.replace(res, prefix=np.full_like(res.prefix, np.nan))
    assert not kernel.measure(
        nan.prefix, nan.taus, nan.goal_points, nan.segments, p.goal.starts, p.goal.vectors,
        p.origin,
    )[0]  # fmt: skip
    assert audited(nan).status is Status.SOLVER_ERROR
