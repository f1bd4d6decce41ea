"""Convergence of the alternating method: last steps, continuation, the two labels (CONTRACT §2)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.tolerances import TOL
from tests.us_core.conftest import random_scene, u_turn
from us_core import (
    GaussianTrajectory,
    GoalPath,
    InputError,
    StitchParams,
    continue_alternating,
    solve_alternating,
    solve_exact,
    stitch,
)
from us_core.__main__ import demo_scene

#: Two results farther apart than this [m] differ (CONTRACT §2).
SAME = 1e-3


def l_scene() -> tuple[GaussianTrajectory, GoalPath]:
    """One waypoint between the two legs of an L, with Σ long along x and tight along y.

    The horizontal leg is nearer (1 m below μ) so the iteration starts and stays there; the
    vertical leg (1.8 m to the right, along the loose direction) has the lower objective, so the
    exact optimum lies on it: a stationary point that is not the minimum.
    """
    traj = GaussianTrajectory([[0.0, 0.0]], [np.diag([100.0, 0.01])])
    return traj, GoalPath([[-10.0, -1.0], [1.8, -1.0], [1.8, 10.0]])


@pytest.mark.parametrize("m", [1, 2, 7])
def test_steps_are_the_last_step_of_the_iteration(m: int) -> None:
    rng = np.random.default_rng(3 + m)
    traj, goal = random_scene(rng, h=15, k=10)
    res = stitch(traj, goal, params=StitchParams(iterations=m))
    # Second method: the iteration run to M − 1 and to M steps (y⁰ = μ).
    before = traj.means if m == 1 else solve_alternating(traj, goal, res.lambdas, m - 1).prefix
    after = solve_alternating(traj, goal, res.lambdas, m)
    np.testing.assert_allclose(after.prefix, res.prefix, atol=TOL["numba"])
    want = np.hypot(*(after.prefix - before).T)
    np.testing.assert_allclose(res.steps, want, atol=TOL["numba"])
    np.testing.assert_allclose(after.steps, want, atol=TOL["numba"])
    assert (res.steps > 0).any()


def test_steps_are_zero_where_lambda_is_zero_and_for_the_exact_method() -> None:
    traj, goal = u_turn()
    zero = stitch(traj, goal, params=StitchParams(lambda0=0.0, alpha=1e-300))
    assert (zero.lambdas == 0).all() and (zero.steps == 0).all()
    ex = stitch(traj, goal, method="exact")
    assert ex.steps.shape == (traj.horizon,) and (ex.steps == 0).all()
    assert (solve_exact(traj, goal, ex.lambdas).steps == 0).all()
    # The exact result is a fixed point: one more step of the iteration does not move it.
    one = continue_alternating(traj, goal, ex.lambdas, ex.prefix, max_steps=1)
    assert np.abs(one.prefix - ex.prefix).max() < TOL["closed_form"]


def test_converged_is_the_last_step_against_a_tolerance() -> None:
    traj, goal, shape = demo_scene()
    res = stitch(traj, goal, shape=shape)
    for tol in (0.0, 1e-6, 0.05):
        np.testing.assert_array_equal(res.converged(tol), res.steps <= tol)
    assert res.converged().dtype == np.bool_ and not res.converged(1e-6).all()
    with pytest.raises(InputError, match="tol: must be >= 0"):
        res.converged(-1.0)


def test_continuation_is_the_same_iteration() -> None:
    traj, goal, shape = demo_scene()
    res = stitch(traj, goal, shape=shape)
    # 25 more steps from y^10 are y^35 (tol 0: no waypoint stops early).
    more = continue_alternating(traj, goal, res.lambdas, res.prefix, max_steps=25, tol=0.0)
    want = solve_alternating(traj, goal, res.lambdas, 35)
    np.testing.assert_allclose(more.prefix, want.prefix, atol=TOL["numba"])
    np.testing.assert_allclose(more.last_step, want.steps, atol=TOL["numba"])
    assert (more.steps == 25).all() and not more.stopped.any()


def test_the_demo_scene_had_not_converged() -> None:
    # The alternating result differs from the exact one by metres at M = 10, yet continuing the
    # iteration reaches the exact y_t at every waypoint: not converged, not another minimum.
    traj, goal, shape = demo_scene()
    alt = stitch(traj, goal, shape=shape)
    ex = stitch(traj, goal, shape=shape, method="exact")
    differ = np.hypot(*(alt.prefix - ex.prefix).T) > SAME
    assert differ.sum() > 10
    cont = continue_alternating(traj, goal, alt.lambdas, alt.prefix)
    assert cont.stopped.all() and (cont.last_step < 1e-12).all()
    assert np.hypot(*(cont.prefix - ex.prefix).T).max() < SAME
    assert cont.steps[differ].min() > 10 and cont.steps.max() <= 100_000


def test_another_stationary_point_stays_where_it_is() -> None:
    traj, goal = l_scene()
    alt = stitch(traj, goal, params=StitchParams(lambda0=1.0, alpha=1e-300))
    ex = stitch(traj, goal, params=StitchParams(lambda0=1.0, alpha=1e-300), method="exact")
    assert np.hypot(*(alt.prefix - ex.prefix).T)[0] > 1.0
    assert ex.objective[0] < alt.objective[0]
    cont = continue_alternating(traj, goal, alt.lambdas, alt.prefix)
    assert cont.stopped[0] and np.hypot(*(cont.prefix - ex.prefix).T)[0] > 1.0
    assert abs(cont.goal_points[0, 1] + 1.0) < TOL["closed_form"]  # still on the near leg


def test_continuation_rejects_bad_input() -> None:
    traj, goal = l_scene()
    with pytest.raises(InputError, match=r"start: must have shape \(1, 2\)"):
        continue_alternating(traj, goal, [1.0], [[0.0, 0.0], [1.0, 1.0]])
    with pytest.raises(InputError, match="start: contains NaN"):
        continue_alternating(traj, goal, [1.0], [[np.nan, 0.0]])
    with pytest.raises(InputError, match="max_steps: must be an integer >= 1"):
        continue_alternating(traj, goal, [1.0], [[0.0, 0.0]], max_steps=0)
    with pytest.raises(InputError, match="tol: must be >= 0"):
        continue_alternating(traj, goal, [1.0], [[0.0, 0.0]], tol=-1.0)
    with pytest.raises(InputError, match=r"lambdas\[0\]: must be in \[0, 1e\+40\]"):
        continue_alternating(traj, goal, [-1.0], [[0.0, 0.0]])
