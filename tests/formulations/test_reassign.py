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


# --- an infeasible start: other assignments, and what the result says ----------------------------


def _infeasible_unless(problem: JointProblem, good: np.ndarray) -> reassign.SolveFixed:
    """INFEASIBLE for every assignment but ``good`` (the exact prefix there)."""
    base = _scripted(problem, [0.0])

    def solve_fixed(segments, warm, taus):
        if not np.array_equal(segments, good):
            return reassign.Round(Status.INFEASIBLE, None, None, 1, 0.0, "no")
        return base(segments, warm, taus)

    return solve_fixed


def _recovery(problem: JointProblem, segs: list[np.ndarray], proven: bool = False):
    calls: list[np.ndarray] = []

    def recover(segments):
        calls.append(segments)
        cands = tuple((s, np.zeros(problem.horizon), problem.start_prefix) for s in segs)
        return reassign.Recovery(proven, cands, "scripted")

    return recover, calls


def test_an_infeasible_start_tries_the_candidates(problem: JointProblem) -> None:
    good = _shifted(problem)
    bad = np.zeros_like(good)
    recover, calls = _recovery(problem, [bad, good])
    out = reassign.run(problem, _infeasible_unless(problem, good), max_rounds=5, recover=recover)
    assert len(calls) == 1 and np.array_equal(calls[0], problem.start.segments)
    assert out.status.has_solution and len(out.history) >= 1
    assert "candidate 2 of 2 (scripted)" in out.message


def test_no_candidate_feasible_is_no_feasible_assignment(problem: JointProblem) -> None:
    never = np.full(problem.horizon, -1)
    recover, _ = _recovery(problem, [np.zeros(problem.horizon, np.int64)] * 2)
    out = reassign.run(problem, _infeasible_unless(problem, never), max_rounds=5, recover=recover)
    assert out.status is Status.NO_FEASIBLE_ASSIGNMENT
    assert out.message.startswith("no feasible assignment found (the start and 2 candidate(s))")
    assert math.isnan(out.objective)


def test_a_proof_makes_it_infeasible(problem: JointProblem) -> None:
    never = np.full(problem.horizon, -1)
    recover, _ = _recovery(problem, [], proven=True)
    out = reassign.run(problem, _infeasible_unless(problem, never), max_rounds=5, recover=recover)
    assert out.status is Status.INFEASIBLE and out.message.startswith("infeasible: scripted")


def test_without_recovery_an_infeasible_start_stays_as_it_was(problem: JointProblem) -> None:
    never = np.full(problem.horizon, -1)
    out = reassign.run(problem, _infeasible_unless(problem, never), max_rounds=5)
    assert out.status is Status.INFEASIBLE and out.rounds == 1
