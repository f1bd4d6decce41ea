"""Plug-ins: user constraints and cost terms through cvxpy (and the global back-end)."""

from __future__ import annotations

import math

import cvxpy as cp
import numpy as np
import pytest

from benchmarks.scenes import make_scene
from formulations import Status, solve_joint
from tests.tolerances import TOL
from us_core import InputError


@pytest.fixture(scope="module")
def sc():
    return make_scene("leaves_lane", 2, horizon=40, segments=40)


def _frame(sc):
    """Unit tangent and normal of the goal's first segment, and its start (world)."""
    d = sc.goal.vectors[0] / sc.goal.lengths[0]
    return sc.goal.starts[0], d, np.array([-d[1], d[0]])


def test_corridor_steps_and_pull(sc) -> None:
    a0, u, n = _frame(sc)
    free = solve_joint(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, backend="cvxpy")
    lateral_free = (free.prefix - a0) @ n
    half = 0.5 * float(np.abs(lateral_free).max())  # the corridor cuts the free solution

    def corridor(y, g, ctx):
        lat = (y - a0[None, :]) @ n
        return [lat <= half, lat >= -half]

    vmax = (
        0.9 * float(np.linalg.norm(np.diff(free.prefix, axis=0), axis=1).max()) / sc.trajectory.dt
    )

    def steps(y, g, ctx):
        return cp.norm(y[1:] - y[:-1], 2, axis=1) <= vmax * ctx.dt

    target = free.prefix[-1] + 3.0 * u

    def pull(y, g, ctx):
        return 5.0 * cp.sum_squares(y[-1] - target)

    res = solve_joint(
        sc.trajectory,
        sc.goal,
        smoothness=1.0,
        anchor=sc.anchor,
        backend="cvxpy",
        plugins=[corridor, steps, pull],
    )
    assert res.status is Status.OPTIMAL, res.message
    lat = (res.prefix - a0) @ n
    assert np.abs(lat).max() <= half + TOL["plugin_abs"]
    step = np.linalg.norm(np.diff(res.prefix, axis=0), axis=1)
    assert step.max() <= vmax * sc.trajectory.dt + TOL["plugin_abs"]
    assert np.linalg.norm(res.prefix[-1] - target) < np.linalg.norm(free.prefix[-1] - target)
    assert res.residuals().plugins <= TOL["plugin_abs"]
    # J is the contract's; the pull is reported apart, and costs J something.
    assert res.extras["plugin_cost"] == pytest.approx(
        5.0 * float(np.sum((res.prefix[-1] - target) ** 2)), rel=TOL["improve_rel"]
    )
    assert res.objective >= free.objective * (1 - TOL["assignment_rel"])
    hist = np.asarray(res.history)
    assert (np.diff(hist) <= TOL["monotone_rel"] * hist[:-1]).all()


def test_an_infeasible_plugin_says_so(sc) -> None:
    def impossible(y, g, ctx):
        return [y[0, 0] >= ctx.means[0, 0] + 1e3, y[0, 0] <= ctx.means[0, 0]]

    res = solve_joint(sc.trajectory, sc.goal, backend="cvxpy", plugins=[impossible])
    assert res.status is Status.INFEASIBLE
    assert "infeasible" in res.message and "plug-in" in res.message
    assert np.isnan(res.prefix).all() and np.isnan(res.path).all() and math.isnan(res.objective)


def test_bad_plugins_are_input_errors(sc) -> None:
    with pytest.raises(InputError, match=r"plugins\[1\].*returned str"):
        solve_joint(
            sc.trajectory,
            sc.goal,
            backend="cvxpy",
            plugins=[lambda y, g, c: None, lambda y, g, c: "y <= 3"],
        )
    with pytest.raises(InputError, match="plugins.*not DCP"):
        solve_joint(
            sc.trajectory,
            sc.goal,
            backend="cvxpy",
            plugins=[lambda y, g, c: -cp.sum_squares(y)],
        )
    with pytest.raises(InputError, match=r"plugins\[0\].*callable"):
        solve_joint(sc.trajectory, sc.goal, backend="cvxpy", plugins=[3])  # type: ignore[list-item]
    with pytest.raises(InputError, match="plugins.*takes no plug-ins"):
        solve_joint(sc.trajectory, sc.goal, backend="osqp", plugins=[lambda y, g, c: None])


def test_plugin_in_the_global_back_end() -> None:
    small = make_scene("random", 5, horizon=8, segments=12)

    def box(y, g, ctx):
        return y[:, 0] <= float(ctx.means[3, 0])  # a wall the prefix cannot pass

    res = solve_joint(
        small.trajectory, small.goal, smoothness=1.0, backend="global", plugins=[box], window=2
    )
    assert res.status is Status.OPTIMAL, res.message
    assert res.prefix[:, 0].max() <= small.trajectory.means[3, 0] + TOL["plugin_abs"]
    assert res.objective <= res.extras["heuristic_objective"] * (1 + TOL["global_rel"])
