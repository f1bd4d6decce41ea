"""The reassignment loop with scripted solvers: it never returns a higher J than before."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.scenes import make_scene
from formulations import reassign
from formulations.problem import JointProblem, prepare
from formulations.result import Status


@pytest.fixture(scope="module")
def problem() -> JointProblem:
    sc = make_scene("random", 1, horizon=20, segments=20)
    return prepare(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor)


def _shifted(problem: JointProblem) -> np.ndarray:
    """A start assignment that is not the projection of the start prefix (forces round 2)."""
    seg = np.minimum(problem.start.segments + 2, problem.goal.num_segments - 1)
    proj = problem.reassign(problem.stitched.prefix)
    assert not np.array_equal(seg, proj.segments)
    return seg


def _scripted(problem: JointProblem, script: list[float | None]) -> reassign.SolveFixed:
    """Round r returns the exact prefix moved by ``script[r]`` metres, or fails on None."""
    calls = {"r": 0}

    def solve_fixed(segments, warm, taus):
        step = script[min(calls["r"], len(script) - 1)]
        calls["r"] += 1
        if step is None:
            return reassign.Round(Status.SOLVER_ERROR, None, None, 1, 0.0, "boom")
        prefix = problem.start_prefix + step
        a, d = problem.segment_arrays(segments)
        t = np.einsum("ti,ti->t", prefix - a, d) / np.einsum("ti,ti->t", d, d)
        return reassign.Round(Status.OPTIMAL, prefix, np.clip(t, 0, 1), 1, 0.0)

    return solve_fixed


def test_a_round_that_raises_j_is_rejected(problem: JointProblem) -> None:
    seg = _shifted(problem)
    out = reassign.run(
        problem, _scripted(problem, [0.0, 3.0]), max_rounds=5, segments=seg, taus=np.zeros(20)
    )
    assert out.rounds == 2 and "raised J" in out.message
    assert out.status is Status.OPTIMAL
    np.testing.assert_allclose(out.prefix, problem.start_prefix)
    assert len(out.history) == 1


def test_the_loop_lowers_j_by_reassigning(problem: JointProblem) -> None:
    seg = _shifted(problem)
    out = reassign.run(
        problem, _scripted(problem, [0.0]), max_rounds=5, segments=seg, taus=np.zeros(20)
    )
    assert out.converged and out.rounds == 2
    assert out.history[1] < out.history[0]


def test_a_failing_round_keeps_the_previous_one(problem: JointProblem) -> None:
    seg = _shifted(problem)
    out = reassign.run(
        problem, _scripted(problem, [0.0, None]), max_rounds=5, segments=seg, taus=np.zeros(20)
    )
    assert out.rounds == 2 and "boom" in out.message and out.status is Status.OPTIMAL


def test_a_failing_first_round_has_no_solution(problem: JointProblem) -> None:
    out = reassign.run(problem, _scripted(problem, [None]), max_rounds=5)
    assert out.status is Status.SOLVER_ERROR and math.isnan(out.objective)
    res = reassign.finish(problem, out, "scripted", 0.0)
    assert np.isnan(res.prefix).all() and np.isnan(res.path).all() and math.isnan(res.objective)
    assert math.isnan(res.residuals().objective)


def test_the_round_cap_is_reported(problem: JointProblem) -> None:
    seg = _shifted(problem)
    out = reassign.run(
        problem, _scripted(problem, [0.0]), max_rounds=1, segments=seg, taus=np.zeros(20)
    )
    assert not out.converged
    assert out.status is Status.MAX_ITERATIONS and "max_rounds" in out.message
