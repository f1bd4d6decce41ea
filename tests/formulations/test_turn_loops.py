"""When the convex turn-radius mode runs its second loop, and when it skips a correction step.

:func:`formulations.turn_convex.refine_outcome` runs a second loop from the pursuit start only
where it may end below the first (the first did not converge, or took many step solves from a
start far from the second); :func:`formulations.turn_convex.scp` walks a candidate whose
linearisation is lost (κ·R over ``_LOST``) back at once, without a correction step.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from benchmarks.scenes import turn_family, turn_scene
from formulations import Status, reassign, solve_joint, turn_convex
from formulations.problem import JointProblem, prepare
from tests.tolerances import TOL

H = 30


def _record_loops(monkeypatch: pytest.MonkeyPatch) -> list[tuple[JointProblem, np.ndarray, Any]]:
    """Every ``_loop`` call's problem, start and outcome, in order."""
    calls: list[tuple[JointProblem, np.ndarray, Any]] = []
    inner = turn_convex._loop

    def loop(problem: JointProblem, start: np.ndarray, *args: Any, **kw: Any) -> Any:
        out = inner(problem, start, *args, **kw)
        calls.append((problem, start, out))
        return out

    monkeypatch.setattr(turn_convex, "_loop", loop)
    return calls


def test_the_second_loop_runs_only_where_it_may_win(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _record_loops(monkeypatch)
    seen = {"one": 0, "two": 0, "skipped": 0}
    for i, sc in enumerate(turn_family(45, horizon=H)):
        calls.clear()
        radius = (5.0, 8.0, 12.0)[i % 3]
        kw = {"smoothness": 1.0, "anchor": sc.anchor, "turn_radius": radius}
        res = solve_joint(sc.trajectory, sc.goal, backend="osqp", **kw)
        assert res.status.has_solution and not res.residuals().violations(), (i, res.message)
        if not calls:
            continue  # the R-free optimum passes
        (p, start, first), *rest = calls
        assert first.last is not None
        solves = first.last.extras["scp_solves"]
        far = res.extras["qp_objective"] * (1.0 + turn_convex._FAR)
        wanted = first.status is not Status.OPTIMAL or first.history[-1] > far
        if rest:
            ((_, other, _),) = rest
            seen["two"] += 1
            assert wanted
            assert first.status is not Status.OPTIMAL or (
                solves >= turn_convex._SETTLED
                and np.abs(other - start).max() >= turn_convex._NEAR_START
            )
        else:
            seen["one"] += 1
            if wanted:  # skipped: the kept result is the first loop's, as it is
                seen["skipped"] += 1
                assert first.status is Status.OPTIMAL
                assert res.objective == pytest.approx(first.objective, rel=TOL["closed_form"])
                np.testing.assert_array_equal(res.prefix, first.prefix + p.origin)
    assert seen["skipped"] >= 1 and seen["one"] >= 1, seen


def _u_turn_loop(
    monkeypatch: pytest.MonkeyPatch, lost: float
) -> tuple[JointProblem, reassign.Round, list[int]]:
    """A U-turn's convex loop at R = 12 with ``_LOST = lost``; p, the round, the step calls."""
    monkeypatch.setattr(turn_convex, "_LOST", lost)
    sc = turn_scene("u_turn", 4, horizon=H)
    p = prepare(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, turn_radius=12.0)
    qp = solve_joint(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor)
    start = turn_convex.feasible_start(p, qp.prefix - p.origin)
    proj = p.reassign(start + p.origin)
    inner = turn_convex.fast_step(p)
    count = [0, 0]  # step calls, those without a solution

    def step_for(segments: np.ndarray) -> turn_convex.Steps:
        steps = inner(segments)

        def step(*args: Any) -> Any:
            out = steps.step(*args)
            count[0] += 1
            count[1] += not out[0].has_solution
            return out

        return turn_convex.Steps(step, steps.evaluate)

    options = {"scp_iterations": 60, "scp_tol": 1e-5, "scp_assignments": 300}
    out = turn_convex.scp(
        p, proj.segments, start, proj.taus, step_for(proj.segments), options, step_for=step_for
    )
    return p, out, count


def test_a_lost_candidate_is_walked_back_without_a_correction(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # With every candidate over the limit lost, each step is one solve (and a relaxed one where
    # the trust region cannot pull the chain back); with none lost, corrections are solved too.
    for lost, corrections in ((0.0, False), (np.inf, True)):
        p, out, (calls, failed) = _u_turn_loop(monkeypatch, lost)
        assert out.status is Status.OPTIMAL, out.message
        assert out.prefix is not None and turn_convex.passes(p, out.prefix)[0]
        ex = out.extras
        assert ex["scp_solves"] == calls
        steps = ex["scp_accepted"] + ex["scp_rejected"]
        assert ex["scp_corrected"] >= 1  # candidates over the limit were walked back
        if corrections:
            assert calls > steps + failed
        else:
            assert steps <= calls <= steps + failed
