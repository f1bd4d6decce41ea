"""The step QP of the convex turn-radius mode by the compiled interior point.

:func:`ipm_step` gives the step solvers of :mod:`formulations.turn_convex` that solve each step
with :mod:`formulations._turn_ipm_numba` (the ``fast`` extra): P's pattern once per horizon,
its data once per assignment, both in the per-waypoint order (y_tx, y_ty, τ_t), where
P + AᵀWA is nearly banded; the rows of one variable (trust box, τ's bounds) are the kernel's
bounds, and each step's QP is assembled by the kernel from the linearised rows. A step the
kernel proves infeasible is ``INFEASIBLE``; one it does not solve to its tolerance (rounding)
is solved again by Clarabel; without numba the steps are Clarabel's alone.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from types import ModuleType
from typing import Any

import numpy as np
import scipy.sparse as sp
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


def split_rows(a: tuple[Any, ...]) -> tuple[IntArray, tuple[Any, ...], tuple[Any, ...]]:
    """A's rows of one nonzero apart: (the others' indices, their CSR, (column, value) of each).

    ``a`` is :func:`_csr`'s; the kernel takes a row of one nonzero c·x_i ≤ d as a bound on the
    diagonal of its normal matrix (the trust box, τ's bounds) and its duals after the others'.
    The row indices of the one-nonzero rows follow the others' in the returned order.
    """
    indptr, cols, vals = a
    count = np.diff(indptr)
    single = count == 1
    general = np.flatnonzero(~single)
    keep = np.repeat(~single, count)
    g_ptr = np.zeros(general.shape[0] + 1, dtype=np.int64)
    np.cumsum(count[general], out=g_ptr[1:])
    at = indptr[:-1][single]
    order = np.concatenate((general, np.flatnonzero(single)))
    return order, (g_ptr, cols[keep], vals[keep]), (cols[at], vals[at])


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
    at x = 0, each at least :data:`WARM_FLOOR`; else from CVXOPT's start. A's rows of one
    nonzero are bounds to the kernel (:func:`split_rows`). Needs numba (:func:`kernel` not
    None).
    """
    nb = kernel()
    assert nb is not None
    order, general, (bi, bv) = split_rows(a)
    z0 = np.zeros(0) if duals is None else duals[order]
    mg = general[0].shape[0] - 1
    code, x, its, z_split, _ = nb.solve_step(
        *p, q, *general, b[order[:mg]], bi, bv, b[order[mg:]], _taus(q.shape[0] // 3),
        IPM_TOL, _MAX_ITER, scale, z0, WARM_FLOOR, nb.no_plan(),
    )  # fmt: skip
    z = np.empty_like(z_split)
    z[order] = z_split
    return int(code), x, int(its), z


def ipm_step(
    problem: JointProblem, fallback: bool = True
) -> Callable[[IntArray], turn_convex.Steps]:
    """Step solvers into the compiled interior point, with Clarabel where it does not finish.

    Each step starts from the duals of the step before when it has as many rows (the steps of
    one convex loop follow each other), and with the kernel's plan of the step before (kept
    while the patterns are the same). The rows of one variable (the trust box, τ's bounds
    without monotone progress) are the kernel's bounds; P and those rows are set up once per
    assignment (the steps of an assignment met again are the same), a step adds its
    linearised rows. A step whose duals prove it infeasible is ``INFEASIBLE`` (x None), as
    Clarabel says of those steps, without Clarabel.

    Without numba: :func:`formulations.turn_convex.clarabel_step`. With ``fallback=False`` a
    step the kernel does not finish otherwise is ``SOLVER_ERROR`` (x None) instead of
    Clarabel's.
    """
    nb = kernel()
    if nb is None:
        return turn_convex.clarabel_step(problem)
    h = problem.horizon
    new = interleave(h)
    leaves = _taus(h)
    # What does not depend on the assignment: the prior and smoothness terms, and the τ rows
    # without monotone progress.
    fixed_terms = (
        build.prior_term(problem.means, problem.precisions),
        build.smoothness_term(h, problem.smoothness, problem.anchor_local),
    )
    # P's pattern (both triangles, interleaved) and where each term's triplet goes in it.
    pattern, to_fixed, to_goal = _pattern(h)
    p_fixed = np.bincount(to_fixed, _mirror(fixed_terms), minlength=pattern[1].shape[0]).astype(
        np.float64, copy=False
    )  # (float already: the weights'; for the type checker)
    linear_fixed = np.sum([t.linear for t in fixed_terms], axis=0)
    constant_fixed = float(sum(t.constant for t in fixed_terms))
    rows_cache: dict[bool, tuple[Any, ...]] = {}
    # Per assignment: the steps (revisited by the reassignment, e.g. a change tried and
    # refused), each of this call's own.
    steps_of: dict[bytes, turn_convex.Steps] = {}
    # The duals of the last step solved (of this problem: one call's own), where the next
    # step, of the same rows, starts.
    # The kernel's plan of the last step's patterns (the next step's, mostly: the same
    # thinning and rows), also of this call's own: in the kernel's box (a typed list of one),
    # which the kernel updates in place (no plan boxed into Python objects per step).
    memo: dict[str, Any] = {"plan": nb.plan_box()}

    def tau_rows(segments: IntArray) -> tuple[Any, ...]:
        order = problem.order(segments)
        if order is None and False in rows_cache:
            return rows_cache[False]
        out = (
            _box_rows(h, new)
            if order is None
            else _fixed_rows(*build.constraint_rows(h, order), h, new)
        )
        if order is None:
            rows_cache[False] = out
        return out

    def step_for(segments: IntArray) -> turn_convex.Steps:
        key = np.asarray(segments, dtype=np.int64).tobytes()
        if key not in steps_of:
            steps_of[key] = steps(segments)
        return steps_of[key]

    def steps(segments: IntArray) -> turn_convex.Steps:
        a, d = problem.segment_arrays(segments)
        goal = build.goal_term(problem.lambdas, a, d)
        # The goal term's entries are distinct (to_goal has no repeats): the floats of
        # p_fixed + bincount(to_goal, values) without its pass over all of P.
        p_data = p_fixed.copy()
        p_data[to_goal] += _mirror((goal,))
        p = (*pattern, p_data)
        linear = np.empty(3 * h)
        linear[new] = linear_fixed + goal.linear
        constant = constant_fixed + float(goal.constant)
        fixed, bounds = tau_rows(segments)
        instead: list[turn_convex.Steps] = []  # Clarabel's, made when first needed

        def step(
            x_ref: FloatArray, lin: turn_convex.Linearisation, trust: float
        ) -> tuple[Status, Any, int]:
            last = memo.get("duals")
            m = fixed[0].shape[0] - 1 + lin.shape[0] + bounds[0].shape[0]
            code, x, its, z = nb.linearised_step_boxed(
                p, linear, constant, new, x_ref, float(trust), fixed, bounds,
                (*lin.triplets, lin.rhs), leaves, (IPM_TOL, _MAX_ITER, WARM_FLOOR),
                last if last is not None and last.shape[0] == m else np.zeros(0), memo["plan"],
            )  # fmt: skip
            memo["duals"] = z if code == nb.OK else None
            if code == nb.OK:
                return Status.OPTIMAL, x, int(its)
            if code == nb.INFEASIBLE:  # its duals prove it (Clarabel's word on these steps)
                return Status.INFEASIBLE, None, int(its)
            if not fallback:
                return Status.SOLVER_ERROR, None, int(its)
            if not instead:
                instead.append(turn_convex.clarabel_step(problem)(segments))
            st, xc, more = instead[0].step(x_ref, lin, trust)
            return st, xc, int(its) + more

        return turn_convex.Steps(step)

    return step_for


def _taus(h: int) -> NDArray[np.bool_]:
    """The τ's of the interleaved order: the kernel eliminates them first where it can."""
    out = np.zeros(3 * h, dtype=bool)
    out[2::3] = True
    return out


def _mirror(terms: tuple[build.Term, ...]) -> FloatArray:
    """The terms' upper triplets' values, then those off the diagonal again (P in full)."""
    values = np.concatenate([t.values for t in terms])
    off = np.concatenate([t.rows != t.cols for t in terms])
    return np.concatenate((values, values[off]))


def _pattern(h: int) -> tuple[tuple[IntArray, IntArray], IntArray, IntArray]:
    """P's CSR pattern (indptr, indices; interleaved, both triangles) and each triplet's entry.

    For the prior's and smoothness term's triplets and the goal term's (whose positions depend
    on H alone), in :func:`_mirror`'s order: P's data is a ``bincount`` of the values into the
    entries. Copies of :func:`_pattern_of`'s (read-only, cached per H).
    """
    (indptr, indices), to_fixed, to_goal = _pattern_of(h)
    return (indptr.copy(), indices.copy()), to_fixed, to_goal


@functools.lru_cache(maxsize=16)
def _pattern_of(h: int) -> tuple[tuple[IntArray, IntArray], IntArray, IntArray]:
    zero, one = np.zeros((h, 2)), np.ones(h)
    fixed_terms = (
        build.prior_term(zero, np.broadcast_to(np.eye(2), (h, 2, 2))),
        build.smoothness_term(h, 1.0, zero[0]),
    )
    goal = build.goal_term(one, zero, zero)
    new = interleave(h)
    keys = []
    for terms in (fixed_terms, (goal,)):
        r = np.concatenate([t.rows for t in terms])
        c = np.concatenate([t.cols for t in terms])
        off = r != c
        rows, cols = new[np.concatenate((r, c[off]))], new[np.concatenate((c, r[off]))]
        keys.append(rows.astype(np.int64) * (3 * h) + cols)
    unique, inverse = np.unique(np.concatenate(keys), return_inverse=True)
    indptr = np.zeros(3 * h + 1, dtype=np.int64)
    np.cumsum(np.bincount(unique // (3 * h), minlength=3 * h), out=indptr[1:])
    split = keys[0].shape[0]
    out = (indptr, unique % (3 * h)), inverse[:split], inverse[split:]
    for a in (indptr, *out[0], out[1], out[2]):
        a.setflags(write=False)
    return out


def _box_rows(h: int, new: IntArray) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
    """:func:`_fixed_rows` of :func:`formulations.build.tau_bounds` (0 ≤ τ ≤ 1), without scipy."""
    tau = new[2 * h :]
    return _fixed_rows_of(
        (np.arange(2 * h + 1), np.concatenate((tau, tau)), np.repeat([1.0, -1.0], h)),
        np.concatenate((np.ones(h), np.zeros(h))),
        h,
        new,
    )


def _fixed_rows(
    a_tau: Any, l_tau: FloatArray, u_tau: FloatArray, h: int, new: IntArray
) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
    """The rows every step has, in the kernel's form (interleaved columns).

    The τ rows one-sided as :func:`formulations.turn_convex._one_sided` makes them (a finite
    upper bound a·x ≤ u, then a finite lower one −a·x ≤ −l), then the trust box on δy: those
    of more than one nonzero, F·δx ≤ c − F·x_ref, as (CSR, c); those of one, the bounds
    c_k·δx_{i_k} ≤ d_k + t_k·trust − e_k·x_ref_{i_k}, as (i, c, d, t, e).
    """
    csr = sp.csr_matrix(a_tau)
    upper, lower = np.flatnonzero(np.isfinite(u_tau)), np.flatnonzero(np.isfinite(l_tau))
    picked = np.concatenate((upper, lower))
    sign = np.concatenate((np.ones(upper.shape[0]), -np.ones(lower.shape[0])))
    count = np.diff(csr.indptr)[picked]
    ptr = np.zeros(picked.shape[0] + 1, dtype=np.int64)
    np.cumsum(count, out=ptr[1:])
    at = np.repeat(csr.indptr[picked] - ptr[:-1], count) + np.arange(ptr[-1])
    one_sided = (ptr, new[csr.indices[at]], csr.data[at] * np.repeat(sign, count))
    return _fixed_rows_of(one_sided, np.concatenate((u_tau[upper], -l_tau[lower])), h, new)


def _fixed_rows_of(
    one_sided: tuple[Any, ...], const: FloatArray, h: int, new: IntArray
) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
    """:func:`_fixed_rows` from the one-sided τ rows (CSR, interleaved) and their c."""
    order, general, (bi, bv) = split_rows(one_sided)
    mg = general[0].shape[0] - 1
    y, ones = new[: 2 * h], np.ones(2 * h)
    bounds = (
        np.concatenate((bi, y, y)),
        np.concatenate((bv, ones, -ones)),
        np.concatenate((const[order[mg:]], np.zeros(4 * h))),
        np.concatenate((np.zeros(bi.shape[0]), ones, ones)),
        np.concatenate((bv, np.zeros(4 * h))),
    )
    return (*general, const[order[:mg]]), bounds
