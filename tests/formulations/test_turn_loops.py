"""When the convex turn-radius mode runs its second loop (:mod:`formulations.turn_convex`).

:func:`formulations.turn_convex.refine_outcome` runs a second loop from the pursuit start only
where it may end below the first: the first did not converge, or took many step solves from a
start far from the second; else the first loop's result is kept as it is.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from benchmarks.scenes import turn_family
from formulations import Status, solve_joint, turn_convex
from formulations.problem import JointProblem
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
