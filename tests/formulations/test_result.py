"""The typed, frozen result and its self-audit; the docstring examples run."""

from __future__ import annotations

import dataclasses
import doctest
import importlib

import numpy as np
import pytest

from benchmarks.scenes import make_scene
from formulations import JointResult, Status, build, solve_joint
from formulations.result import with_setup_time
from tests.tolerances import TOL


@pytest.fixture(scope="module")
def result() -> JointResult:
    sc = make_scene("sparse", 3, horizon=20, segments=10)
    return solve_joint(sc.trajectory, sc.goal, smoothness=0.5, anchor=sc.anchor)


def test_result_is_frozen_and_typed(result: JointResult) -> None:
    assert isinstance(result.status, Status) and result.status.ok and result.status.has_solution
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.objective = 0.0  # type: ignore[misc]
    h = result.prefix.shape[0]
    assert result.goal_points.shape == (h, 2) and result.segments.shape == (h,)
    assert result.taus.shape == (h,) and result.lambdas.shape == (h,)
    assert result.segments.dtype.kind == "i"
    assert result.history[-1] == pytest.approx(result.objective, rel=TOL["rounding"])


def test_with_setup_time_is_replace_of_the_setup_time_alone(result: JointResult) -> None:
    before = result.setup_time
    later = with_setup_time(result, 0.25)
    assert later is not result and type(later) is JointResult
    assert later.setup_time == dataclasses.replace(result, setup_time=before + 0.25).setup_time
    assert result.setup_time == before
    for f in dataclasses.fields(JointResult):
        if f.name != "setup_time":
            assert getattr(later, f.name) is getattr(result, f.name), f.name
    with pytest.raises(dataclasses.FrozenInstanceError):
        later.setup_time = 0.0  # type: ignore[misc]


def test_residuals_recompute_from_the_arrays(result: JointResult) -> None:
    p = result.problem
    assert p is not None
    r = result.residuals()
    # A second computation of J, straight from the formula of CONTRACT §3.
    d = result.prefix - p.trajectory.means
    prior = np.einsum("ti,tij,tj->", d, p.precisions, d)
    goal = np.sum(p.lambdas * np.sum((result.prefix - result.goal_points) ** 2, axis=1))
    chain = np.vstack((p.anchor, result.prefix))
    dd = chain[:-2] - 2 * chain[1:-1] + chain[2:]
    direct = prior + goal + p.smoothness * np.sum(dd**2)
    assert r.objective == pytest.approx(direct, rel=TOL["build_rel"])
    assert r.objective_error <= TOL["objective_error"]
    assert r.max_violation() <= TOL["feasible_abs"]
    assert r.turn_radius == 0.0
    assert r.min_turn_radius == pytest.approx(1 / r.max_curvature, rel=TOL["rounding"])
    # arcs of the goal points lie on the path
    assert (result.arcs >= 0).all() and (result.arcs <= p.goal.length + TOL["feasible_abs"]).all()
    # A moved prefix is audited too: J changes accordingly.
    moved = dataclasses.replace(result, prefix=result.prefix + 0.1)
    assert moved.residuals().objective > r.objective
    bare = dataclasses.replace(result, problem=None)
    with pytest.raises(ValueError, match="problem"):
        bare.residuals()


def test_status_flags() -> None:
    assert {s for s in Status if s.has_solution} == {
        Status.OPTIMAL,
        Status.OPTIMAL_INACCURATE,
        Status.MAX_ITERATIONS,
        Status.TIME_LIMIT,
    }
    assert [s for s in Status if s.ok] == [Status.OPTIMAL]


@pytest.mark.parametrize(
    "module",
    [
        "formulations",
        "formulations.build",
        "formulations.turning",
        "formulations.osqp_",
        "formulations.cvxpy_",
    ],
)
def test_docstring_examples_run(module: str) -> None:
    failures, tried = doctest.testmod(importlib.import_module(module), optionflags=doctest.ELLIPSIS)
    assert tried > 0 and failures == 0


def test_build_objective_matches_result(result: JointResult) -> None:
    p = result.problem
    assert p is not None
    j = build.objective(
        result.prefix - p.origin,
        result.goal_points - p.origin,
        p.means,
        p.precisions,
        p.lambdas,
        smoothness=p.smoothness,
        anchor=p.anchor_local,
    )
    assert j == pytest.approx(result.objective, rel=TOL["rounding"])
