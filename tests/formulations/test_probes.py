"""Inputs a new user tried, each once wrong: plug-ins, far anchors, huge turn radii.

- A plug-in the start assignment cannot meet is not an infeasible program: other assignments
  are tried, and the status says what is known (INFEASIBLE only with a proof).
- An anchor 1e5 m away (J ~ 1e10) misled Clarabel's infeasibility test.
- A turn radius of 1e4 m or more: IPOPT met the curvature rows to an absolute 1e-9, beside
  limits of ~1e-9, and reported points far over the limit as solved.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.scenes import make_scene
from formulations import Status, casadi_, cvxpy_, solve_joint, turning
from formulations.problem import prepare
from tests.tolerances import TOL
from us_core import ActorShape, GaussianTrajectory, GoalPath, InputError

#: J of the turning scene with the plug-in g_y ≥ 0.5 at w_smooth = 1, from the global back-end
#: over every assignment (SCIP, window=None: all twenty goal points on the second segment).
GLOBAL_J = 1740.7561365157828
#: ... and at w_smooth = 0.
GLOBAL_J0 = 1740.7081954747634


def _turning_scene() -> tuple[GaussianTrajectory, GoalPath]:
    """20 waypoints of means (8t, 0.3t²), Σ_t = (0.2 + 0.8t)·I, and a goal that turns left."""
    t = np.arange(1, 21) * 0.1
    cov = (0.2 + 0.8 * t)[:, None, None] * np.eye(2)
    traj = GaussianTrajectory(np.c_[8 * t, 0.3 * t**2], cov)
    goal = GoalPath([[0, 0], [20, 0], [25, 1], [28, 4], [30, 10], [30, 60]])
    return traj, goal


SHAPE = ActorShape(4.5, 1.9)


def _above(y, g, ctx):
    return [g[:, 1] >= 0.5]


# --- plug-ins the start assignment cannot meet ---------------------------------------------------


@pytest.mark.parametrize(("w", "expected"), [(1.0, GLOBAL_J), (0.0, GLOBAL_J0)])
@pytest.mark.parametrize("monotone", [False, True])
def test_infeasible_under_the_start_is_not_infeasible(
    w: float, expected: float, monotone: bool
) -> None:
    traj, goal = _turning_scene()
    start = prepare(traj, goal, shape=SHAPE).start.segments
    assert (start == 0).all()  # the start puts every goal point where g_y = 0
    res = solve_joint(
        traj, goal, shape=SHAPE, smoothness=w, backend="cvxpy", plugins=[_above], monotone=monotone
    )
    assert res.status is Status.OPTIMAL, res.message
    assert "the start assignment was infeasible" in res.message
    r = res.residuals()
    assert not r.violations() and r.plugins <= TOL["plugin_abs"]
    assert (res.goal_points[:, 1] >= 0.5 - TOL["plugin_abs"]).all()
    # The global optimum over every assignment (SCIP) is what the candidates found here.
    assert res.objective == pytest.approx(expected, rel=TOL["global_rel"])


def test_the_relaxation_is_a_lower_bound() -> None:
    traj, goal = _turning_scene()
    p = prepare(traj, goal, shape=SHAPE, smoothness=1.0, plugins=(_above,))
    rec = cvxpy_.relaxed_recovery(p, p.start.segments)
    assert not rec.proven and rec.candidates
    bound = float(rec.message.split("relaxed J ")[1].split(",")[0])
    assert bound <= GLOBAL_J
    for seg, tau, prefix in rec.candidates:
        assert seg.shape == (20,) and tau.shape == (20,) and prefix.shape == (20, 2)
        assert not np.array_equal(seg, p.start.segments)


def test_no_feasible_assignment_is_not_called_infeasible() -> None:
    # g_t = (≤ 10, 0.5) is inside the hull of G but on no segment: the relaxation holds, no
    # assignment does; the result says exactly that.
    traj, goal = _turning_scene()

    def off_the_path(y, g, ctx):
        return [g[:, 1] == 0.5, g[:, 0] <= 10.0]

    res = solve_joint(traj, goal, shape=SHAPE, backend="cvxpy", plugins=[off_the_path])
    assert res.status is Status.NO_FEASIBLE_ASSIGNMENT and not res.status.has_solution
    assert res.message.startswith("no feasible assignment found")
    assert np.isnan(res.prefix).all() and np.isnan(res.path).all() and math.isnan(res.objective)


def test_a_proven_infeasible_plugin_is_infeasible() -> None:
    traj, goal = _turning_scene()

    def contradiction(y, g, ctx):
        return [y[0, 0] >= 1.0, y[0, 0] <= 0.0]

    res = solve_joint(traj, goal, shape=SHAPE, backend="cvxpy", plugins=[contradiction])
    assert res.status is Status.INFEASIBLE
    assert "relaxation over every assignment is infeasible" in res.message


def test_a_plugin_too_far_for_the_solver_is_no_infeasibility() -> None:
    # y ≥ 1e9 is feasible (J ~ 1e18, beyond what the solver resolves): never "infeasible".
    traj, goal = _turning_scene()

    def far(y, g, ctx):
        return [y[:, 0] >= 1e9]

    res = solve_joint(traj, goal, shape=SHAPE, backend="cvxpy", plugins=[far])
    assert res.status is Status.SOLVER_ERROR
    assert "the constraints alone have a feasible point" in res.message


# --- an anchor far away --------------------------------------------------------------------------


@pytest.mark.parametrize("anchor", [[1e5, 0.0], [0.0, 1e5], [-7e4, 7e4]])
def test_cvxpy_with_an_anchor_far_away(anchor: list[float]) -> None:
    traj, goal = _turning_scene()
    kw = {"shape": SHAPE, "smoothness": 1.0, "anchor": anchor}
    res = solve_joint(traj, goal, backend="cvxpy", **kw)
    ref = solve_joint(traj, goal, backend="osqp", **kw)
    assert res.status is Status.OPTIMAL, res.message
    assert ref.status is Status.OPTIMAL, ref.message
    assert res.objective > 1e9  # the far anchor dominates J
    assert res.objective == pytest.approx(ref.objective, rel=TOL["agree_rel"])


# --- a huge turn radius --------------------------------------------------------------------------


@pytest.mark.parametrize("radius", [1e4, 1e5, 1e6])
def test_casadi_with_a_huge_turn_radius_solves(radius: float) -> None:
    traj, goal = _turning_scene()
    kw = {"shape": SHAPE, "smoothness": 1.0, "anchor": [0.0, 0.0], "backend": "casadi"}
    res = solve_joint(traj, goal, turn_radius=radius, **kw)
    assert res.status is Status.OPTIMAL, res.message
    r = res.residuals()
    assert not r.violations()
    chain = np.vstack(([0.0, 0.0], res.prefix))
    assert turning.max_curvature(chain) <= (1 + TOL["curvature_rel"]) / radius
    free = solve_joint(traj, goal, **kw)
    assert res.objective >= free.objective * (1 - TOL["turn_order_rel"])


@pytest.mark.parametrize("radius", [1e4, 1e5])
def test_casadi_with_a_huge_turn_radius_on_a_u_turn(radius: float) -> None:
    sc = make_scene("u_turn", 3, horizon=30, segments=40)
    res = solve_joint(
        sc.trajectory, sc.goal, anchor=sc.anchor, smoothness=1.0, backend="casadi",
        turn_radius=radius,
    )  # fmt: skip
    assert res.status is Status.OPTIMAL, res.message
    chain = np.vstack((sc.anchor, res.prefix))
    assert turning.max_curvature(chain) <= (1 + TOL["curvature_rel"]) / radius


def test_huge_radii_take_the_sine_form_relative_to_its_limit() -> None:
    # On a circle of radius R sampled at 0.5 m, the curvature rows sit exactly at their
    # limit: 0 in the squared form (R ≤ 50.5 m), +1 in the sine form of huge radii, whose
    # â·b̂ ≥ 0 rows follow; on a straight chain they are strictly inside (−1 < 0 < 1 for sine).
    h = 8
    kept = tuple(range(h + 1))
    straight = np.c_[0.5 * np.arange(h + 1), np.zeros(h + 1)]
    for radius in (5.0, 8.0, 12.0, 50.0, 1e4, 1e6):
        fine = casadi_.is_fine(radius)
        assert fine is (radius > 50.5)
        fn, keep, drop, turn = casadi_.nlp_function(h, True, kept, 1e-8, 50, False, fine)
        assert (keep, drop, turn) == (h, 0, h - 1)
        lbg, ubg = casadi_.turn_bounds(keep, drop, turn, fine)
        assert lbg.size == ubg.size == keep + drop + (2 if fine else 1) * turn
        g_of = fn.get_function("nlp_g")
        nnz = fn.size1_in("p") - 3 * h - 3
        phi = 2.0 * np.arcsin(0.25 / radius) * np.arange(h + 1)  # chords of 0.5 m
        circle = np.c_[radius * np.sin(phi), 2.0 * radius * np.sin(0.5 * phi) ** 2]
        assert turning.max_curvature(circle) * radius == pytest.approx(1.0, rel=TOL["circle_rel"])
        on, flat = (
            np.asarray(
                g_of(
                    np.concatenate((chain[1:].ravel(), np.zeros(h))),
                    np.concatenate((np.zeros(nnz + 3 * h), chain[0], [0.5 / radius])),
                ),
                dtype=float,
            ).ravel()[keep + drop :]
            for chain in (circle, straight)
        )
        if fine:
            np.testing.assert_allclose(on[:turn], 1.0, rtol=TOL["circle_rel"])
            assert (on[turn:] > 0).all()
            np.testing.assert_allclose(flat[turn:], 1.0, rtol=TOL["closed_form"])  # ε² in ‖a‖
            np.testing.assert_allclose(flat[:turn], 0.0, atol=TOL["rounding"])
        else:
            np.testing.assert_allclose(on, 0.0, atol=TOL["closed_form"])
            assert (flat < 0).all()


# --- a smoothness weight past what float64 holds ---------------------------------------------


@pytest.mark.parametrize(
    ("backend", "options"),
    [("osqp", {}), ("casadi", {}), ("casadi", {"turn_radius": 8.0}), ("global", {})],
)
def test_an_extreme_smoothness_is_named_or_a_status(backend: str, options: dict) -> None:
    # smoothness is checked finite and >= 0 only: at 1e200 OSQP raised OSQPException 4,
    # CasADi a RuntimeError of its qpsol call, and the global back-end (at 1e20 already) a
    # LinAlgError of its banded Cholesky, none of them naming the argument. A documented
    # limit (an InputError naming smoothness, as the other inputs' limits in us_core.inputs)
    # or a non-solution status are what CONTRACT §3 allows.
    traj, goal = _turning_scene()
    try:
        res = solve_joint(traj, goal, smoothness=1e200, backend=backend, **options)
    except InputError as e:
        assert str(e).startswith("smoothness")
        return
    assert not res.status.has_solution and np.isnan(res.path).all()
