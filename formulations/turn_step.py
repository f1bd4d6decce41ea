"""The step QP of the convex turn-radius mode by the compiled interior point.

:func:`ipm_step` gives the step solvers of :mod:`formulations.turn_convex` that solve each step
with :mod:`formulations._turn_ipm_numba` (the ``fast`` extra): the step's P and rows put in the
per-waypoint order (y_tx, y_ty, τ_t), where P + AᵀWA is nearly banded (its Cholesky is
factored in its envelope). A step it does not solve to its tolerance (rounding, an infeasible
step) is solved again by Clarabel, which also says whether it is infeasible; without numba
the steps are Clarabel's alone.
"""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formulations import build, caching, turn_convex
from formulations.problem import JointProblem
from formulations.result import Status

__all__ = ["IPM_TOL", "WARM_FLOOR", "interleave", "ipm_step", "kernel", "solve_interleaved"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Relative tolerance of the interior point on the primal and dual residuals and the gap
#: (Clarabel's, as the convex mode sets it).
IPM_TOL = 1e-7
_MAX_ITER = 60
#: The least slack and dual of a warm start. Measured on 180 runs of the turn family (H = 60):
#: each step from the duals of the one before takes 12 iterations instead of 18 (1e-1..1e-4
#: alike), J the same within 0.5 % on 179 runs (the other 5.6 % lower).
WARM_FLOOR = 1e-2


def kernel() -> ModuleType | None:
    """The compiled kernel, or None without numba (or with ``US_CORE_DISABLE_NUMBA=1``)."""
    return caching.compiled("_turn_ipm_numba")


def interleave(h: int) -> IntArray:
    """New index of each variable of x = (y_1x, y_1y, ..., y_Hy, τ_1..τ_H): (y_tx, y_ty, τ_t)."""
    y = (3 * np.arange(h)[:, None] + np.arange(2)).ravel()
    return np.concatenate((y, 3 * np.arange(h) + 2))


def _csr(rows: IntArray, cols: IntArray, vals: FloatArray, m: int) -> tuple[Any, ...]:
    """CSR arrays (indptr, indices, data) of m rows' triplets."""
    order = np.argsort(rows, kind="stable")
    rows, cols, vals = rows[order], cols[order].astype(np.int64), vals[order]
    indptr = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=m), out=indptr[1:])
    return indptr, cols, vals


def solve_interleaved(
    p: tuple[Any, ...],
    q: FloatArray,
    a: tuple[Any, ...],
    b: FloatArray,
    scale: float = 1.0,
    duals: FloatArray | None = None,
) -> tuple[int, FloatArray, int, FloatArray]:
    """Min ½xᵀPx + qᵀx subject to A·x ≤ b, in the interleaved order: (code, x, iterations, z).

    ``p`` and ``a`` are :func:`_csr`'s (P with both triangles); the duality gap is relative to
    max(1, |objective|, ``scale``) (the step's J, whose decrease the objective is). The code
    is the kernel's (``OK``, ``CAP`` or ``FAILED``); z the rows' duals. With ``duals`` of the
    same rows (a step before) the interior point starts from x = 0, their duals and the slack
    at x = 0, each at least :data:`WARM_FLOOR`; else from CVXOPT's start. Needs numba
    (:func:`kernel` not None).
    """
    nb = kernel()
    assert nb is not None
    z0 = np.zeros(0) if duals is None else duals
    code, x, its, z = nb.solve_step(
        p[0], p[1], p[2], q, a[0], a[1], a[2], b, IPM_TOL, _MAX_ITER, scale, z0, WARM_FLOOR
    )
    return int(code), x, int(its), z


def ipm_step(
    problem: JointProblem, fallback: bool = True
) -> Callable[[IntArray], turn_convex.Steps]:
    """Step solvers into the compiled interior point, with Clarabel where it does not finish.

    Each step starts from the duals of the step before when it has as many rows (the steps of
    one convex loop follow each other).

    Without numba: :func:`formulations.turn_convex.clarabel_step`. With ``fallback=False`` a
    step the kernel does not finish is ``SOLVER_ERROR`` (x None) instead of Clarabel's.
    """
    nb = kernel()
    clarabel_for = turn_convex.clarabel_step(problem)
    if nb is None:
        return clarabel_for
    h = problem.horizon
    new = interleave(h)
    # What does not depend on the assignment: the prior and smoothness terms, and the τ rows
    # without monotone progress.
    fixed_terms = (
        build.prior_term(problem.means, problem.precisions),
        build.smoothness_term(h, problem.smoothness, problem.anchor_local),
    )
    rows_cache: dict[bool, tuple[Any, ...]] = {}
    # The duals of the last step solved (of this problem: one call's own), where the next
    # step, of the same rows, starts.
    memo: dict[str, Any] = {}

    def tau_rows(segments: IntArray) -> tuple[Any, ...]:
        order = problem.order(segments)
        if order is None and False in rows_cache:
            return rows_cache[False]
        a_tau, l_tau, u_tau = build.constraint_rows(h, order)
        out = (a_tau, l_tau, u_tau, *turn_convex._one_sided(a_tau, l_tau, u_tau, h))
        if order is None:
            rows_cache[False] = out
        return out

    def step_for(segments: IntArray) -> turn_convex.Steps:
        a, d = problem.segment_arrays(segments)
        terms = (*fixed_terms, build.goal_term(problem.lambdas, a, d))
        upper_r = np.concatenate([t.rows for t in terms])
        upper_c = np.concatenate([t.cols for t in terms])
        upper_v = np.concatenate([t.values for t in terms])
        off = upper_r != upper_c  # P in full: the upper triplets and their mirror
        p_r = np.concatenate((upper_r, upper_c[off]))
        p_c = np.concatenate((upper_c, upper_r[off]))
        p_v = np.concatenate((upper_v, upper_v[off]))
        linear = np.sum([t.linear for t in terms], axis=0)
        constant = float(sum(t.constant for t in terms))
        p = _csr(new[p_r], new[p_c], p_v, 3 * h)
        a_tau, l_tau, u_tau, rows, cols, vals, upper, lower, m_fixed = tau_rows(segments)
        # The fixed rows in CSR once; a step's rows (sorted by row already) are appended.
        f_ptr, f_cols, f_vals = _csr(rows, new[cols], vals, m_fixed)
        instead: list[turn_convex.Steps] = []  # Clarabel's, made when first needed

        def step(
            x_ref: FloatArray, lin: turn_convex.Linearisation, trust: float
        ) -> tuple[Status, Any, int]:
            g_rows, g_cols, g_vals = lin.triplets
            at = a_tau @ x_ref
            g_ptr = np.cumsum(np.bincount(g_rows, minlength=lin.shape[0]))
            a = (
                np.concatenate((f_ptr, f_ptr[-1] + g_ptr)),
                np.concatenate((f_cols, new[g_cols])),
                np.concatenate((f_vals, g_vals)),
            )
            b = np.concatenate(
                ((u_tau - at)[upper], (at - l_tau)[lower], np.full(4 * h, trust), lin.rhs)
            )
            q = np.empty(3 * h)
            px = np.bincount(p_r, p_v * x_ref[p_c], minlength=3 * h)
            q[new] = px + linear
            j_ref = 0.5 * float(x_ref @ px) + float(linear @ x_ref) + constant
            last = memo.get("duals")
            warm = last if last is not None and last.shape == b.shape else None
            code, x, its, z = solve_interleaved(p, q, a, b, abs(j_ref), warm)
            memo["duals"] = z if code == nb.OK else None
            if code == nb.OK:
                return Status.OPTIMAL, x_ref + x[new], its
            if not fallback:
                return Status.SOLVER_ERROR, None, its
            if not instead:
                instead.append(clarabel_for(segments))
            st, xc, more = instead[0].step(x_ref, lin, trust)
            return st, xc, its + more

        return turn_convex.Steps(step)

    return step_for
