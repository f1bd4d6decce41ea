"""Pure assembly of the joint QP's data: one block per cost term, the blocks summed (CONTRACT §3).

No solver is imported here. The variables are stacked as

    x = (y_1x, y_1y, y_2x, y_2y, ..., y_Hx, y_Hy, τ_1, ..., τ_H),   n = 3H,

and, with the goal assignment fixed (g_t = a_t + τ_t d_t on the assigned segment, a_t its start
and d_t = b_t − a_t its vector), the objective is the quadratic

    J(x) = ½ xᵀ P x + qᵀx + c,   subject to 0 ≤ τ_t ≤ 1,

the sum of three terms, each a :class:`Term` holding its own Hessian block, linear part and
constant:

- prior       Σ_t (y_t − μ_t)ᵀ Σ_t⁻¹ (y_t − μ_t)
- goal        Σ_t λ_t ‖y_t − a_t − τ_t d_t‖²
- smoothness  w Σ ‖y_{t−1} − 2y_t + y_{t+1}‖², with y_0 the fixed anchor when one is given.

Under monotone progress the assignment adds linear rows (:func:`order_bounds`): τ_t ≤ τ_{t+1}
where k_t = k_{t+1}, and τ_1 ≥ τ_0 on the anchor's segment; the rows :func:`order_rows` are
always all present (+∞ upper bounds where they do not bind), so that pattern too depends on H
alone.

Every term always emits the same entries for a horizon H (zeros where a weight or the anchor is
absent), so the sparsity pattern of P depends on H alone: a solver set up once per H can be
re-solved after any update of values (see :class:`Pattern`). All coordinates here are in the
local frame of :mod:`formulations.problem` (centred on the actor), never raw map coordinates.

Examples
--------
>>> import numpy as np
>>> h = 3
>>> terms = [prior_term(np.zeros((h, 2)), np.tile(np.eye(2), (h, 1, 1))),
...          goal_term(np.ones(h), np.zeros((h, 2)), np.tile([1.0, 0.0], (h, 1))),
...          smoothness_term(h, 0.5, None)]
>>> qp = assemble(terms)
>>> qp.P.shape, round(qp.objective(np.zeros(3 * h)), 12)
((9, 9), 0.0)
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse import _sparsetools

from us_core import InputError

__all__ = [
    "Order",
    "Pattern",
    "QPData",
    "CsrProduct",
    "Term",
    "assemble",
    "centred_smoothness_term",
    "constraint_rows",
    "goal_term",
    "num_variables",
    "objective",
    "order_bounds",
    "order_rows",
    "pattern",
    "precision_entries",
    "precision_factors",
    "precision_matrices",
    "prior_term",
    "smoothness_data",
    "smoothness_term",
    "tau_bounds",
    "tau_index",
    "y_index",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class CsrProduct:
    """y = A x for a square CSR pattern (read-only, shared indices) and this object's values.

    scipy's own kernel (``csr_matvec``: each row summed in index order into zeros) gives the
    floats of ``csr_matrix @ x`` without building a matrix or passing scipy's dispatch; the
    solvers' hot loops use it. ``data`` (the values, CSR order) belongs to this object.
    """

    def __init__(
        self, indices: NDArray[np.int32 | np.int64], indptr: NDArray[np.int32 | np.int64], n: int
    ):
        self.indices, self.indptr, self.n = indices, indptr, n
        self.data: FloatArray = np.zeros(indices.size)

    def matvec(self, x: FloatArray) -> FloatArray:
        """A x, shape (n,)."""
        if x.dtype != np.float64:
            x = np.asarray(x, dtype=np.float64)
        out = np.zeros(self.n)
        _sparsetools.csr_matvec(self.n, self.n, self.indptr, self.indices, self.data, x, out)
        return out


# np.clip's own ufunc: the same floats without np.clip's Python layers (for the hot loops).
# np.einsum without ``optimize`` is c_einsum (the same floats without its Python layers).
try:  # numpy >= 2
    from numpy._core.multiarray import c_einsum as _einsum
    from numpy._core.umath import clip  # type: ignore[attr-defined]
except ImportError:  # pragma: no cover - numpy 1.26
    from numpy.core.multiarray import c_einsum as _einsum  # type: ignore[no-redef]
    from numpy.core.umath import clip  # type: ignore[no-redef]


def num_variables(horizon: int) -> int:
    """Count n = 3H: two coordinates of y_t and one τ_t per waypoint."""
    return 3 * horizon


def y_index(horizon: int) -> IntArray:
    """Index of y_t's coordinates in x, shape (H, 2)."""
    return np.arange(2 * horizon, dtype=np.int64).reshape(horizon, 2)


def tau_index(horizon: int) -> IntArray:
    """Index of τ_t in x, shape (H,)."""
    return np.arange(2 * horizon, 3 * horizon, dtype=np.int64)


@dataclass(frozen=True, eq=False)
class Term:
    """One cost term ½ xᵀP_term x + q_termᵀx + c_term.

    ``rows``, ``cols`` and ``values`` are the upper-triangle (row ≤ col) entries of P_term as
    triplets; duplicates are summed on assembly. The positions depend only on the horizon.
    """

    name: str
    rows: IntArray
    cols: IntArray
    values: FloatArray
    linear: FloatArray
    constant: float


@functools.lru_cache(maxsize=64)
def _prior_index(h: int) -> tuple[IntArray, IntArray]:
    iy = y_index(h)
    rows = np.stack((iy[:, 0], iy[:, 0], iy[:, 1]), axis=1).ravel()
    cols = np.stack((iy[:, 0], iy[:, 1], iy[:, 1]), axis=1).ravel()
    rows.setflags(write=False)
    cols.setflags(write=False)
    return rows, cols


@functools.lru_cache(maxsize=64)
def _goal_index(h: int) -> tuple[IntArray, IntArray]:
    iy = y_index(h)
    it = tau_index(h)
    rows = np.stack((iy[:, 0], iy[:, 1], iy[:, 0], iy[:, 1], it), axis=1).ravel()
    cols = np.stack((iy[:, 0], iy[:, 1], it, it, it), axis=1).ravel()
    rows.setflags(write=False)
    cols.setflags(write=False)
    return rows, cols


def prior_term(means: FloatArray, precisions: FloatArray) -> Term:
    """Σ_t (y_t − μ_t)ᵀΣ_t⁻¹(y_t − μ_t): a 2×2 block Σ_t⁻¹ per waypoint."""
    return prior_term_parts(
        means,
        precisions[:, 0, 0],
        0.5 * (precisions[:, 0, 1] + precisions[:, 1, 0]),
        precisions[:, 1, 1],
    )


def prior_term_parts(
    means: FloatArray,
    p00: FloatArray,
    p01: FloatArray,
    p11: FloatArray,
    values: FloatArray | None = None,
) -> Term:
    """:func:`prior_term` from the entries of the precisions (the fast path of the solvers).

    ``values``: the Hessian entries of an earlier call with the same precisions (a change of
    the means alone), taken as they are.
    """
    h = means.shape[0]
    rows, cols = _prior_index(h)
    if values is None:
        block = np.empty((h, 3))
        block[:, 0] = p00
        block[:, 1] = p01
        block[:, 2] = p11
        block *= 2.0  # in place: the floats of 2.0 * p, fewer temporaries
        values = block.ravel()
    mx, my = means[:, 0], means[:, 1]
    pmx = p00 * mx + p01 * my
    pmy = p01 * mx + p11 * my
    linear = np.zeros(3 * h)
    lin = linear[: 2 * h].reshape(h, 2)
    lin[:, 0] = pmx
    lin[:, 1] = pmy
    lin *= -2.0
    constant = float(np.dot(mx, pmx) + np.dot(my, pmy))
    return Term("prior", rows, cols, values, linear, constant)


def goal_term(lambdas: FloatArray, starts: FloatArray, vectors: FloatArray) -> Term:
    """Σ_t λ_t‖y_t − a_t − τ_t d_t‖² for the assigned segments' starts a_t and vectors d_t."""
    h = lambdas.shape[0]
    rows, cols = _goal_index(h)
    lam2 = 2.0 * lambdas
    neg = -lam2
    # The five entries per waypoint written in place (the floats of a stack of the columns).
    block = np.empty((h, 5))
    block[:, 0] = lam2
    block[:, 1] = lam2
    np.multiply(neg, vectors[:, 0], out=block[:, 2])
    np.multiply(neg, vectors[:, 1], out=block[:, 3])
    np.multiply(lam2, _einsum("ti,ti->t", vectors, vectors), out=block[:, 4])
    linear = np.empty(num_variables(h))
    np.multiply(neg[:, None], starts, out=linear[: 2 * h].reshape(h, 2))
    np.multiply(lam2, _einsum("ti,ti->t", vectors, starts), out=linear[2 * h :])
    constant = float(np.dot(lambdas, _einsum("ti,ti->t", starts, starts)))
    return Term("goal", rows, cols, block.ravel(), linear, constant)


# Pairs (a ≤ b) of the three points of a second difference, and the products of their
# coefficients (1, −2, 1).
_PAIRS = np.array([(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)], dtype=np.int64)
_PAIR_COEF = np.array([1.0, -2.0, 1.0, 4.0, -2.0, 1.0])
# The anchored row y_0 − 2y_1 + y_2 over its two variables: pairs and products of (−2, 1).
_HEAD_PAIRS = np.array([(0, 0), (0, 1), (1, 1)], dtype=np.int64)
_HEAD_COEF = np.array([4.0, -2.0, 1.0])


def smoothness_term(horizon: int, weight: float, anchor: FloatArray | None) -> Term:
    """w·Σ‖y_{t−1} − 2y_t + y_{t+1}‖², over t = 2..H−1, and t = 1 with y_0 = ``anchor``.

    The anchored row is always emitted (with weight 0 without an anchor), so that the entries of
    P are the same with and without an anchor.
    """
    h = horizon
    rows, cols, _, _ = _smooth_index(h)
    values = _smooth_values(h, float(weight), anchor is not None)
    linear = np.zeros(num_variables(h))
    constant = 0.0
    if anchor is not None and h >= 2:
        # w‖e + (−2y_1 + y_2)‖² with e = y_0: linear 2w·e·(−2, 1), constant w‖e‖².
        linear[0:2] = -4.0 * weight * anchor
        linear[2:4] = 2.0 * weight * anchor
        constant = float(weight * np.dot(anchor, anchor))
    return Term("smoothness", rows, cols, values, linear, constant)


@functools.lru_cache(maxsize=64)
def _smooth_values(h: int, weight: float, anchored: bool) -> FloatArray:
    """The entries of the smoothness term (read-only: cached and shared)."""
    _, _, body, head = _smooth_index(h)
    flag = 1.0 if anchored else 0.0
    values = np.concatenate(
        (np.tile(2.0 * weight * _PAIR_COEF, body), np.tile(2.0 * weight * flag * _HEAD_COEF, head))
    )
    values.setflags(write=False)
    return values


@functools.lru_cache(maxsize=64)
def centred_smoothness_term(horizon: int, weight: float, anchored: bool) -> Term:
    """:func:`smoothness_term` with the anchor at the local origin (0, 0), or without one.

    The solvers' local frame is centred on the anchor; read-only: cached and shared.
    """
    term = smoothness_term(horizon, weight, np.zeros(2) if anchored else None)
    term.linear.setflags(write=False)
    return term


@functools.lru_cache(maxsize=64)
def smoothness_data(horizon: int, weight: float, anchored: bool) -> FloatArray:
    """The smoothness term's CSC data on :func:`pattern` (read-only: cached and shared)."""
    data = pattern(horizon).term_data(2, _smooth_values(horizon, float(weight), anchored))
    data.setflags(write=False)
    return data


@functools.lru_cache(maxsize=64)
def _smooth_index(h: int) -> tuple[IntArray, IntArray, int, int]:
    """Entries of the second-difference rows: (rows, cols, body repeats, head repeats)."""
    iy = y_index(h)
    rows_l: list[IntArray] = []
    cols_l: list[IntArray] = []
    body = head = 0
    if h >= 3:
        # Rows i = 1..H-2 (0-based centre), all three points variable; x then y coordinate.
        centre = np.arange(1, h - 1)
        pts = np.stack((centre - 1, centre, centre + 1), axis=1)  # (m, 3)
        for c in range(2):
            idx = iy[pts, c]  # (m, 3)
            rows_l.append(idx[:, _PAIRS[:, 0]].ravel())
            cols_l.append(idx[:, _PAIRS[:, 1]].ravel())
        body = 2 * (h - 2)
    if h >= 2:
        for c in range(2):
            idx = iy[:2, c]
            rows_l.append(idx[_HEAD_PAIRS[:, 0]])
            cols_l.append(idx[_HEAD_PAIRS[:, 1]])
        head = 2
    empty = np.zeros(0, dtype=np.int64)
    rows = np.concatenate(rows_l) if rows_l else empty
    cols = np.concatenate(cols_l) if cols_l else empty
    rows.setflags(write=False)
    cols.setflags(write=False)
    return rows, cols, body, head


def tau_bounds(horizon: int) -> tuple[sp.csc_matrix, FloatArray, FloatArray]:
    """Constraint rows l ≤ Ax ≤ u for 0 ≤ τ_t ≤ 1: A = [0 | I_H]."""
    n = num_variables(horizon)
    a = sp.csc_matrix(
        (np.ones(horizon), (np.arange(horizon), tau_index(horizon))), shape=(horizon, n)
    )
    return a, np.zeros(horizon), np.ones(horizon)


@functools.lru_cache(maxsize=32)
def order_rows(horizon: int) -> sp.csc_matrix:
    """The rows τ_t − τ_{t+1}, t = 1..H−1, of the monotone order: a (H−1, 3H) matrix.

    Every row is always present (its upper bound is +∞ where the segments differ), so the
    pattern depends on H alone. Read-only: cached and shared.
    """
    h = horizon
    rows = np.repeat(np.arange(h - 1), 2)
    cols = np.stack((tau_index(h)[:-1], tau_index(h)[1:]), axis=1).ravel()
    vals = np.tile([1.0, -1.0], h - 1)
    a = sp.csc_matrix((vals, (rows, cols)), shape=(max(h - 1, 0), num_variables(h)))
    for arr in (a.data, a.indices, a.indptr):
        arr.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Order:
    """Monotone progress for one fixed assignment, as bounds on linear rows of x.

    With the segments k_t fixed and non-decreasing, σ(g_t) ≤ σ(g_{t+1}) is automatic where
    k_t < k_{t+1} and reads τ_t ≤ τ_{t+1} where k_t = k_{t+1}; σ(Π_G(y_0)) ≤ σ(g_1) reads
    τ_1 ≥ τ_0 where k_1 is the anchor's segment k_0.

    Attributes
    ----------
    same : (H−1,) bool
        k_t = k_{t+1}: the row τ_t − τ_{t+1} ≤ 0 binds.
    upper : (H−1,)
        Upper bounds of the rows :func:`order_rows` (0 where ``same``, +∞ elsewhere).
    tau_lower, tau_upper : (H,)
        Bounds of τ: 0 and 1, with τ_0 as τ_1's lower bound on the anchor's segment.
    """

    same: NDArray[np.bool_]
    upper: FloatArray
    tau_lower: FloatArray
    tau_upper: FloatArray

    def project(self, taus: FloatArray) -> FloatArray:
        """τ's clipped into their bounds and made non-decreasing along each same-segment run.

        A first-order solver meets the rows only to its tolerance; this puts its τ's in order
        exactly (the running maximum within a run never leaves [τ_lower, τ_upper]).
        """
        t = clip(np.asarray(taus, dtype=float), self.tau_lower, self.tau_upper)
        for i in range(1, t.shape[0]):  # sequential by nature; H is small
            if self.same[i - 1] and t[i] < t[i - 1]:
                t[i] = t[i - 1]
        return t

    def violation(self, taus: FloatArray) -> float:
        """Largest violation of the bounds and rows at ``taus`` (0 when in order)."""
        t = np.asarray(taus, dtype=float)
        out = np.maximum(np.maximum(self.tau_lower - t, t - self.tau_upper), 0.0)
        back = np.where(self.same, t[:-1] - t[1:], 0.0)
        return float(max(out.max(initial=0.0), back.max(initial=0.0)))


def order_bounds(segments: IntArray, anchor: tuple[int, float] | None = None) -> Order:
    """The :class:`Order` of an assignment (a pure function of the segments and the anchor).

    Parameters
    ----------
    segments : (H,) int
        k_t, non-decreasing.
    anchor : (k_0, τ_0), optional
        The segment and position of Π_G(y_0) (a point on an interior vertex on the later
        segment, τ_0 = 0), when an anchor is given.

    Raises
    ------
    InputError
        Naming ``segments`` when they decrease somewhere or k_1 < k_0: no τ's put such an
        assignment in order.

    Examples
    --------
    >>> o = order_bounds(np.array([2, 2, 3, 3, 3]), anchor=(2, 0.25))
    >>> o.same.tolist(), o.upper.tolist(), o.tau_lower.tolist()
    ([True, False, True, True], [0.0, inf, 0.0, 0.0], [0.25, 0.0, 0.0, 0.0, 0.0])
    """
    k = np.asarray(segments, dtype=np.int64)
    h = k.shape[0]
    step = np.diff(k)
    if (step < 0).any():
        t = int(np.flatnonzero(step < 0)[0])
        raise InputError(
            "segments",
            f"out of order: k_{t + 1} = {int(k[t])} > k_{t + 2} = {int(k[t + 1])} "
            "(monotone progress needs non-decreasing segments)",
        )
    lower = np.zeros(h)
    if anchor is not None and h:
        k0, tau0 = int(anchor[0]), float(anchor[1])
        if k[0] < k0:
            raise InputError(
                "segments",
                f"out of order: k_1 = {int(k[0])} is before the anchor's segment {k0}",
            )
        if k[0] == k0:
            lower[0] = tau0
    same = step == 0
    return Order(same, np.where(same, 0.0, np.inf), lower, np.ones(h))


def constraint_rows(
    horizon: int, order: Order | None
) -> tuple[sp.csc_matrix, FloatArray, FloatArray]:
    """All rows l ≤ Ax ≤ u of the QP: the τ bounds, then the order rows under monotone progress.

    Without ``order`` these are :func:`tau_bounds`; with it, A = [0 | I_H; order rows], the
    τ bounds of the :class:`Order` and −∞ ≤ τ_t − τ_{t+1} ≤ ``order.upper``. The pattern of A
    depends on H alone.
    """
    if order is None:
        return tau_bounds(horizon)
    a = sp.vstack((tau_bounds(horizon)[0], order_rows(horizon)), format="csc")
    lo = np.concatenate((order.tau_lower, np.full(horizon - 1, -np.inf)))
    up = np.concatenate((order.tau_upper, order.upper))
    return a, lo, up


class Pattern:
    """The fixed upper-triangular CSC pattern of P for a list of terms, and where each goes.

    :meth:`term_data` sums a term's triplet values into the CSC data array with one
    ``bincount``, so that a solver set up with this pattern can be updated in place. The index
    arrays are read-only: one pattern per horizon is shared by every solver and thread.
    """

    def __init__(self, n: int, terms: Sequence[Term]):
        self.n = n
        keys = [t.cols.astype(np.int64) * n + t.rows for t in terms]
        allkeys = np.concatenate(keys) if keys else np.zeros(0, dtype=np.int64)
        unique, inverse = np.unique(allkeys, return_inverse=True)
        self.nnz = int(unique.size)
        self.indices = (unique % n).astype(np.int64)
        cols = unique // n
        self.indptr = np.concatenate(([0], np.cumsum(np.bincount(cols, minlength=n)))).astype(
            np.int64
        )
        bounds = np.cumsum([0] + [k.size for k in keys])
        self.maps = tuple(inverse[bounds[i] : bounds[i + 1]].copy() for i in range(len(keys)))
        for a in (self.indices, self.indptr, *self.maps):
            a.setflags(write=False)

    def term_data(self, index: int, values: FloatArray) -> FloatArray:
        """One term's contribution to the CSC data array."""
        out = np.bincount(self.maps[index], weights=values, minlength=self.nnz)
        return out.astype(np.float64, copy=False)  # float64 already with weights: no copy

    def matrix(self, data: FloatArray) -> sp.csc_matrix:
        """The CSC matrix with this pattern and ``data``; explicit zeros are kept."""
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


@functools.lru_cache(maxsize=32)
def pattern(horizon: int) -> Pattern:
    """The pattern of P for a horizon, with the term order prior, goal, smoothness (cached).

    The terms' entries do not depend on their values, so one pattern serves every problem of
    this horizon.
    """
    h = horizon
    zeros = np.zeros((h, 2))
    terms = [
        prior_term(zeros, np.tile(np.eye(2), (h, 1, 1))),
        goal_term(np.ones(h), zeros, np.ones((h, 2))),
        smoothness_term(h, 1.0, np.zeros(2)),
    ]
    return Pattern(num_variables(h), terms)


@dataclass(frozen=True, eq=False)
class QPData:
    """The assembled QP: min ½xᵀPx + qᵀx + c subject to l ≤ Ax ≤ u.

    ``P`` is upper triangular (CSC, OSQP's convention) with the fixed pattern of the horizon.
    """

    P: sp.csc_matrix
    q: FloatArray
    constant: float
    A: sp.csc_matrix
    l: FloatArray  # noqa: E741 (the QP literature's name)
    u: FloatArray
    horizon: int

    def full_hessian(self) -> sp.csc_matrix:
        """The symmetric P (both triangles)."""
        upper = self.P
        return (upper + upper.T - sp.diags(upper.diagonal())).tocsc()

    def objective(self, x: FloatArray) -> float:
        """½xᵀPx + qᵀx + c."""
        return float(0.5 * x @ (self.full_hessian() @ x) + self.q @ x + self.constant)


def assemble(terms: Sequence[Term]) -> QPData:
    """Sum the terms' blocks into one QP with the τ bounds."""
    if not terms:
        raise ValueError("assemble needs at least one term")
    n = terms[0].linear.shape[0]
    h = n // 3
    pattern = Pattern(n, terms)
    data = np.zeros(pattern.nnz)
    for i, t in enumerate(terms):
        data += pattern.term_data(i, t.values)
    q = np.sum([t.linear for t in terms], axis=0)
    a, lo, up = tau_bounds(h)
    return QPData(pattern.matrix(data), q, float(sum(t.constant for t in terms)), a, lo, up, h)


def objective(
    prefix: FloatArray,
    goal_points: FloatArray,
    means: FloatArray,
    precisions: FloatArray,
    lambdas: FloatArray,
    *,
    smoothness: float = 0.0,
    anchor: FloatArray | None = None,
) -> float:
    """J from the arrays, term by term (the formula of CONTRACT §3, no QP data).

    Parameters
    ----------
    prefix, goal_points, means : (H, 2)
    precisions : (H, 2, 2)
    lambdas : (H,)
    smoothness : float
        w ≥ 0.
    anchor : (2,), optional
        y_0 at the head of the smoothness chain.
    """
    d = prefix - means
    prior = _einsum("ti,tij,tj->", d, precisions, d)
    e = prefix - goal_points
    goal = np.dot(lambdas, _einsum("ti,ti->t", e, e))
    smooth = 0.0
    if smoothness != 0.0 and prefix.shape[0] + (anchor is not None) >= 3:
        chain = prefix
        if anchor is not None:  # np.vstack((anchor, prefix)), without its Python layers
            chain = np.empty((prefix.shape[0] + 1, 2))
            chain[0] = anchor
            chain[1:] = prefix
        dd = chain[:-2] - 2.0 * chain[1:-1] + chain[2:]
        smooth = smoothness * float(_einsum("ti,ti->", dd, dd))
    return float(prior + goal + smooth)


def precision_entries(covariances: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Entries (p00, p01, p11) of Σ_t⁻¹ for covariances (H, 2, 2), symmetrised first.

    Raises
    ------
    InputError
        Naming ``covariances`` when one is not positive definite.
    """
    c00, c11 = covariances[:, 0, 0], covariances[:, 1, 1]
    c01 = 0.5 * (covariances[:, 0, 1] + covariances[:, 1, 0])
    det = c00 * c11 - c01 * c01
    if ((det <= 0) | (c00 <= 0)).any():
        raise InputError("covariances", "must be positive definite")
    return c11 / det, -c01 / det, c00 / det


def precision_matrices(p00: FloatArray, p01: FloatArray, p11: FloatArray) -> FloatArray:
    """The symmetric 2×2 precisions (H, 2, 2) from their entries."""
    return np.stack((np.stack((p00, p01), axis=-1), np.stack((p01, p11), axis=-1)), axis=-2)


def precision_factors(precisions: FloatArray) -> FloatArray:
    """Upper-triangular L_t with L_tᵀL_t = Σ_t⁻¹, shape (H, 2, 2), for least-squares forms."""
    p00, p01, p11 = precisions[:, 0, 0], precisions[:, 0, 1], precisions[:, 1, 1]
    l00 = np.sqrt(p00)
    l01 = p01 / l00
    l11 = np.sqrt(np.maximum(p11 - l01 * l01, 0.0))
    out = np.zeros_like(precisions)
    out[:, 0, 0] = l00
    out[:, 0, 1] = l01
    out[:, 1, 1] = l11
    return out
