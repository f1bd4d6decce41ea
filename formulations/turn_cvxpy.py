"""The convex turn-radius mode through cvxpy, beside the plug-ins (back-end ``cvxpy``).

The rows of :mod:`formulations.turn_convex` as DPP parameters whose sparsity does not depend on
the thinning, added once to a :class:`~formulations.cvxpy_.CvxpyJointSolver`, and its step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formulations.problem import JointProblem
from formulations.result import Status
from formulations.turn_convex import Linearisation, Steps

__all__ = ["cvxpy_rows", "cvxpy_step"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# Bounds of the relaxed rows in the cvxpy problem (no row binds within 1e6 m).
_FAR = 1e6
# The tolerances of a step through cvxpy (a step needs no more than the acceptance test sees).
_STEP_SETTINGS = {"CLARABEL": {"tol_gap_abs": 1e-7, "tol_gap_rel": 1e-7, "tol_feas": 1e-7}}


def cvxpy_rows(solver: Any) -> None:
    """Give a :class:`~formulations.cvxpy_.CvxpyJointSolver` the convex mode's rows, relaxed.

    The rows of :class:`Linearisation` in a form whose sparsity does not depend on the
    thinning, so that the problem is DPP and compiled once: on the chain c = (y_0 or 0, y_1..y_H),
    u_i = c_i where point i is kept, else u_{i−1} (the last kept point), and w_i the same from
    the end (the next kept point), α_i ∈ {0, 1} a parameter (u_i = α_i·c_i + (1 − α_i)·u_{i−1});
    a turn row at point i is then linear in (u_{i−1}, c_i, w_{i+1}), a kept-step row in
    (u_{i−1}, c_i), a dropped point's box on c_i − u_{i−1}, each with parameter coefficients
    and bounds; the trust region bounds y. Added on the first call, set so that none binds on
    every call (for the R-free loop). The plug-ins' constraints and costs are in the same problem.
    """
    import cvxpy as cp

    h = solver.horizon
    n = h + 1
    if "turn" not in solver.extra:
        y = solver.y
        ch = cp.vstack([np.zeros((1, 2)), y])
        u, w = cp.Variable((n, 2), name="last_kept"), cp.Variable((n, 2), name="next_kept")
        par = {
            "alpha": cp.Parameter(n, name="kept"),
            "plus": cp.Parameter((n - 2, 6), name="turn_plus"),
            "minus": cp.Parameter((n - 2, 6), name="turn_minus"),
            "b_plus": cp.Parameter(n - 2, name="turn_plus_rhs"),
            "b_minus": cp.Parameter(n - 2, name="turn_minus_rhs"),
            "keep": cp.Parameter((n - 1, 4), name="keep"),
            "b_keep": cp.Parameter(n - 1, name="keep_rhs"),
            "drop_lo": cp.Parameter((n - 1, 2), name="drop_lo"),
            "drop_hi": cp.Parameter((n - 1, 2), name="drop_hi"),
            "trust_lo": cp.Parameter((h, 2), name="trust_lo"),
            "trust_hi": cp.Parameter((h, 2), name="trust_hi"),
        }
        al = par["alpha"]
        rows: list[Any] = [u[0] == ch[0], w[n - 1] == ch[n - 1]]
        for c in (0, 1):
            rows.append(
                u[1:, c] == cp.multiply(al[1:], ch[1:, c]) + cp.multiply(1 - al[1:], u[:-1, c])
            )
            rows.append(
                w[:-1, c] == cp.multiply(al[:-1], ch[:-1, c]) + cp.multiply(1 - al[:-1], w[1:, c])
            )
        turn_cols = [u[: n - 2, 0], u[: n - 2, 1], ch[1 : n - 1, 0], ch[1 : n - 1, 1]]
        turn_cols += [w[2:, 0], w[2:, 1]]
        for kind in ("plus", "minus"):
            expr = sum(cp.multiply(par[kind][:, s], col) for s, col in enumerate(turn_cols))
            rows.append(expr <= par[f"b_{kind}"])
        keep_cols = [u[: n - 1, 0], u[: n - 1, 1], ch[1:, 0], ch[1:, 1]]
        expr = sum(cp.multiply(par["keep"][:, s], col) for s, col in enumerate(keep_cols))
        rows.append(expr <= par["b_keep"])
        rows += [ch[1:] - u[: n - 1] >= par["drop_lo"], ch[1:] - u[: n - 1] <= par["drop_hi"]]
        rows += [y >= par["trust_lo"], y <= par["trust_hi"]]
        solver.extend("turn", rows, par)
    par = solver.extra["turn"]
    for name, value in _relaxed(h).items():
        par[name].value = value


def _relaxed(h: int) -> dict[str, FloatArray]:
    """Parameter values of :func:`cvxpy_rows` under which no row binds."""
    n = h + 1
    return {
        "alpha": np.ones(n),
        "plus": np.zeros((n - 2, 6)),
        "minus": np.zeros((n - 2, 6)),
        "b_plus": np.ones(n - 2),
        "b_minus": np.ones(n - 2),
        "keep": np.zeros((n - 1, 4)),
        "b_keep": np.ones(n - 1),
        "drop_lo": np.full((n - 1, 2), -_FAR),
        "drop_hi": np.full((n - 1, 2), _FAR),
        "trust_lo": np.full((h, 2), -_FAR),
        "trust_hi": np.full((h, 2), _FAR),
    }


def _cvxpy_values(
    lin: Linearisation, y_ref: FloatArray, anchored: bool, trust: float
) -> dict[str, FloatArray]:
    """The parameter values of :func:`cvxpy_rows` for one step (absolute bounds)."""
    h = y_ref.shape[0]
    off = 0 if anchored else 1  # chain index → index in (y_0 or 0, y_1..y_H)
    ref = np.vstack((np.zeros((1, 2)), y_ref))
    v = _relaxed(h)
    v["alpha"] = np.zeros(h + 1)
    v["alpha"][lin.kept + off] = 1.0
    v["alpha"][0] = 1.0
    pts = lin.turn_points + off
    base = lin.turn_rhs + np.einsum("rsc,rsc->r", lin.turn_coefs, ref[pts])
    for kind, pick in (("plus", lin.turn_plus), ("minus", ~lin.turn_plus)):
        centre = pts[pick, 1] - 1
        v[kind][centre] = lin.turn_coefs[pick].reshape(-1, 6)
        v[f"b_{kind}"][centre] = base[pick]
    kp = lin.keep_points + off
    v["keep"][kp[:, 1] - 1] = lin.keep_coefs.reshape(-1, 4)
    v["b_keep"][kp[:, 1] - 1] = lin.keep_rhs + np.einsum("rsc,rsc->r", lin.keep_coefs, ref[kp])
    d, p = lin.dropped + off, lin.pred + off
    gap = ref[d] - ref[p]
    v["drop_lo"][d - 1] = gap - lin.room[:, None]
    v["drop_hi"][d - 1] = gap + lin.room[:, None]
    v["trust_lo"] = y_ref - trust
    v["trust_hi"] = y_ref + trust
    return v


def cvxpy_step(problem: JointProblem, solver: Any) -> Callable[[IntArray], Steps]:
    """Steps through a cvxpy solver with :func:`cvxpy_rows` (its plug-ins in every step).

    A step sets the rows' parameters and solves the whole problem; ``evaluate`` re-evaluates
    the plug-in constraints (:func:`formulations.cvxpy_.plugin_violation`) and costs at x.
    """
    from formulations.cvxpy_ import plugin_violation

    h = problem.horizon
    par = solver.extra["turn"]
    origin = problem.origin
    anchored = problem.anchor_local is not None
    on: list[IntArray | None] = [None]  # the assignment the solver's problem is on

    def step_for(segments: IntArray) -> Steps:
        def move() -> None:
            # The one solver is shared by the steps of every assignment asked for: a switch
            # asked for and refused must not leave it on the refused assignment.
            if on[0] is not segments:
                solver.update(segments=segments)
                on[0] = segments

        move()

        def step(x_ref: FloatArray, lin: Linearisation, trust: float) -> tuple[Status, Any, int]:
            move()
            for name, value in _cvxpy_values(
                lin, x_ref[: 2 * h].reshape(h, 2), anchored, trust
            ).items():
                par[name].value = value
            sol = solver.solve(_STEP_SETTINGS.get(solver.solver))
            if not sol.status.has_solution:
                return sol.status, None, sol.iterations
            x = np.concatenate(((sol.prefix - origin).ravel(), sol.taus))
            return sol.status, x, sol.iterations

        def evaluate(x: FloatArray) -> tuple[float, float]:
            if not problem.plugins:
                return 0.0, 0.0
            y, tau = x[: 2 * h].reshape(h, 2), x[2 * h :]
            goal = problem.goal_points_local(segments, tau) + origin
            move()
            solver.y.value, solver.taus.value = y, tau
            cost = float(sum(float(c.value) for c in solver.plugin_costs))
            return cost, plugin_violation(problem, y + origin, goal, tau)

        return Steps(step, evaluate)

    return step_for
