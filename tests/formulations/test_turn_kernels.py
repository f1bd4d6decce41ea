"""The compiled helpers of the convex turn-radius mode against their numpy forms.

:mod:`formulations._turn_rows_numba` (the rows of a step, the check's thinning and curvature,
both in one call), :mod:`formulations._turn_walk_numba` (the pursuit of
:func:`formulations.turn_start.pursue`) and :mod:`formulations._turn_objective_numba` (J of an
assignment) on random chains and prefixes: short and long steps, points that the check's
thinning drops, anchored or not, relaxed or not.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from benchmarks.scenes import turn_family
from formulations import caching, turn_convex, turn_rows, turn_start, turning
from formulations.problem import JointProblem, prepare
from tests.tolerances import TOL

needs_numba = pytest.mark.skipif(
    caching.compiled("_turn_rows_numba") is None or caching.compiled("_turn_walk_numba") is None,
    reason="the compiled kernels need numba (the fast extra), not US_CORE_DISABLE_NUMBA=1",
)

FIELDS = (
    *("kept", "turn_points", "turn_coefs", "turn_plus", "keep_points", "keep_coefs"),
    *("keep_rhs", "dropped", "pred", "room"),
)


def chains(seed: int, count: int = 60) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        n = int(rng.integers(2, 62))
        scale = float(rng.choice([0.02, 0.3, 2.0]))  # 0.02: most points dropped by the thinning
        out.append(np.cumsum(rng.normal(scale=scale, size=(n, 2)), axis=0))
    out.append(np.zeros((5, 2)))  # a stop: one kept point, the others dropped
    return out


@needs_numba
@pytest.mark.parametrize("seed", [0, 1])
def test_the_compiled_rows_are_numpys(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    compiled = caching.compiled
    for chain in chains(seed):
        for anchored in (True, False):
            for relax in (False, True):
                radius = 5.0 if relax else 12.0
                fast = turn_rows.linearise(chain, anchored, radius, relax)
                monkeypatch.setattr(caching, "compiled", lambda name: None)
                slow = turn_rows.linearise(chain, anchored, radius, relax)
                monkeypatch.setattr(caching, "compiled", compiled)
                assert fast.shape == slow.shape
                for name in FIELDS:
                    np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name))
                for a, b in zip(fast.triplets, slow.triplets, strict=True):
                    np.testing.assert_array_equal(a, b)
                for name in ("turn_rhs", "rhs"):
                    a, b = getattr(fast, name), getattr(slow, name)
                    assert a.shape == b.shape
                    np.testing.assert_allclose(a, b, rtol=0.0, atol=TOL["turn_rows_abs"])
    assert slow.turn_points.shape[0] == 0 and slow.dropped.shape[0] == 4  # the stop


@needs_numba
@pytest.mark.parametrize("look", [0, 1, 5, 20])
def test_the_compiled_walk_is_the_python_loop(look: int) -> None:
    nb = caching.compiled("_turn_walk_numba")
    assert nb is not None
    rng = np.random.default_rng(look)
    for _ in range(40):
        m = int(rng.integers(1, 60))
        ref = np.cumsum(rng.normal(size=(m + 1, 2)), axis=0)
        step = np.diff(ref, axis=0)
        length = np.hypot(step[:, 0], step[:, 1])
        heading = np.arctan2(step[:, 1], step[:, 0])
        limit = rng.uniform(0.0, 1.0, size=m - 1)
        slow = turn_convex.walk(ref, length, heading, limit, look)
        np.testing.assert_array_equal(nb.walk(ref, length, heading, limit, look), slow)
        # Each turn within its limit (the walk's purpose).
        walked = np.diff(slow, axis=0)
        angles = np.arctan2(walked[:, 1], walked[:, 0])
        turns = np.abs(np.remainder(np.diff(angles) + np.pi, 2 * np.pi) - np.pi)
        assert (turns <= limit + TOL["closed_form"]).all()


@needs_numba
def test_the_compiled_thinning_and_curvature_are_the_checks(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    rng = np.random.default_rng(7)
    for chain in [*chains(2), np.zeros((0, 2)), np.zeros((1, 2))]:
        chain = chain + rng.normal(scale=0.01, size=chain.shape)  # near the 5 cm thinning
        kept, kappa = turn_rows.kept_indices(chain), turn_rows.max_curvature(chain)
        np.testing.assert_array_equal(kept, turning.kept_indices(chain))
        assert kappa == turning.max_curvature(chain)
        monkeypatch.setattr(caching, "compiled", lambda name: None)
        np.testing.assert_array_equal(turn_rows.kept_indices(chain), kept)
        assert turn_rows.max_curvature(chain) == kappa
        monkeypatch.undo()


def _numpy_only(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(caching, "compiled", lambda name: None)


@needs_numba
@pytest.mark.parametrize("radius", [5.0, 12.0])
def test_the_compiled_pursuit_is_numpys(radius: float, monkeypatch: pytest.MonkeyPatch) -> None:
    for chain in chains(3):
        fast = turn_start.walked(chain, radius, turn_start.LOOKS)
        _numpy_only(monkeypatch)
        slow = turn_start.walked(chain, radius, turn_start.LOOKS)
        monkeypatch.undo()
        assert len(fast) == len(slow) == len(turn_start.LOOKS)
        for a, b in zip(fast, slow, strict=True):
            np.testing.assert_array_equal(a, b)
            assert a.shape == chain.shape
            # The check's thinning is the same, every point on or after the walk's start.
            np.testing.assert_array_equal(turning.kept_indices(a), turning.kept_indices(chain))
            np.testing.assert_array_equal(a[0], chain[0])


@needs_numba
def test_the_compiled_curvature_and_assessment_are_the_checks(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    for chain in chains(4):
        kappa = turn_rows.curvature(chain)
        assert kappa == turning.max_curvature(chain)
        for anchored in (True, False):
            got, lin = turn_rows.assess(chain, anchored, 8.0)
            assert got == kappa
            assert lin is not None
            ref = turn_rows.linearise(chain, anchored, 8.0)
            assert lin.shape == ref.shape
            for name in (*FIELDS, "turn_rhs", "rhs"):
                np.testing.assert_array_equal(getattr(lin, name), getattr(ref, name))
            for a, b in zip(lin.triplets, ref.triplets, strict=True):
                np.testing.assert_array_equal(a, b)
        bad = chain.copy()
        bad[-1, 1] = np.nan
        assert np.isnan(turn_rows.curvature(bad))
        _numpy_only(monkeypatch)
        assert turn_rows.curvature(chain) == kappa
        assert np.isnan(turn_rows.curvature(bad))
        assert turn_rows.assess(chain, True, 8.0) == (kappa, None)
        monkeypatch.undo()


@functools.cache
def _problems() -> tuple[JointProblem, ...]:
    out = []
    for i, sc in enumerate(turn_family(6, horizon=30)):
        out.append(
            prepare(
                sc.trajectory,
                sc.goal,
                smoothness=(0.0, 1.0, 1e3)[i % 3],
                anchor=sc.anchor if i % 2 else None,
                turn_radius=8.0,
            )
        )
    return tuple(out)


def test_the_objective_of_an_assignment_is_the_problems(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(11)
    for problem in _problems():
        h, k = problem.horizon, problem.goal.starts.shape[0]
        for _ in range(10):
            segments = np.sort(rng.integers(0, k, size=h))
            y = problem.start_prefix + rng.normal(scale=2.0, size=(h, 2))
            tau = rng.uniform(0.0, 1.0, size=h)
            want = problem.local_objective(y, problem.goal_points_local(segments, tau))
            got = turn_start.Objective(problem, segments)(y, tau)
            assert abs(got - want) <= TOL["rounding"] * max(1.0, abs(want))
            other = np.sort(rng.integers(0, k, size=h))
            moved = turn_start.Objective(problem, segments).moved(problem, other)(y, tau)
            want = problem.local_objective(y, problem.goal_points_local(other, tau))
            assert abs(moved - want) <= TOL["rounding"] * max(1.0, abs(want))
            _numpy_only(monkeypatch)  # without numba: the problem's own floats
            assert turn_start.Objective(problem, other)(y, tau) == want
            monkeypatch.undo()


def test_the_first_trust_region_is_four_median_steps() -> None:
    for chain in [*chains(5), np.zeros((3, 2))]:
        step = np.hypot(*np.diff(chain, axis=0).T)
        big = step[step >= turning.MIN_STEP]
        want = (
            float(np.clip(turn_convex._FIRST_TRUST * np.median(big), 0.05, 2.0))
            if big.size
            else 0.05
        )
        assert turn_convex._initial_trust(chain) == want
