"""The bound of a branch-and-bound node: the chain of one actor, the tangent-plane bound, the DP.

:class:`Chain` (the joint program as branch and bound reads it), the monotone dynamic program
over the arc length and :func:`node_bound`; the maths is in :mod:`formulations.branch_bound`.
Local solutions live in :mod:`formulations.bb_local`, the tree in :mod:`formulations.branch_bound`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from formulations.build import objective
from formulations.monotone import (
    add_vertex,
    anchor_position,
    goal_weights,
    vertex_quadratics,
)
from formulations.problem import JointProblem

__all__ = [
    "ROUNDING",
    "Chain",
    "NodeBound",
    "kernels",
    "monotone_minimum",
    "monotone_minimum_np",
    "node_bound",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


#: Rounding allowance of a bound per waypoint: L is lowered by (ROUNDING·H + 16ε) times the sum
#: of the magnitudes of the terms it adds, plus 8ε times each term's sensitivity to the rounding
#: of its coordinates (:func:`_allowance`). Summing n terms in float64 errs by at most (n − 1)ε
#: times the sum of their magnitudes (ε = 2⁻⁵² ≈ 2.2e-16); the dynamic program adds the terms in
#: vertex form over at most H stages, every number it adds ≥ 0 and of the terms' size, plus its
#: vertices' rounding times the terms' slopes. (Summed as c0 + c1·τ + c2·τ², its coefficients
#: were of the size of ‖a_k − c_t‖², up to 10⁴·J beside a long segment, and so was the allowance.)
ROUNDING = float(np.finfo(float).eps)
_BAND = 4  # bandwidth of J's Hessian in y (order y_1x, y_1y, y_2x, …)


@dataclass(frozen=True, eq=False)
class Chain:
    """One actor's joint program as branch and bound uses it (local frame, read-only).

    Attributes
    ----------
    horizon, num_segments : int
    means : (H, 2)
    covariances, precisions : (H, 2, 2)
    lambdas : (H,)
    starts, vectors : (K, 2)
        Segment starts a_k (local frame) and vectors d_k = b_k − a_k.
    smoothness : float
    anchor : (2,) or None
        y_0, local frame.
    monotone : bool
    first_segment, first_tau : int, float
        Under monotone progress with an anchor, σ_0 = σ(Π_G(y_0)) as a segment and τ (on the
        later segment at an interior vertex); (0, 0.0) otherwise.
    weights : (H, 3)
        Entries (w00, w01, w11) of W_t = (Σ_t + I/λ_t)⁻¹ = λ_t(I + λ_tΣ_t)⁻¹ (0 for λ_t = 0).
    rows : (R, H)
        The second differences of the smoothness term, S(y) = w·‖rows·y + offsets‖².
    offsets : (R, 2)
        y_0 in the anchored row, 0 elsewhere.
    gram : (2H, 2H)
        The inverse of J's Hessian in y with the goal points fixed, 2(Σ_t⁻¹ + λ_tI) plus
        2w·rowsᵀrows per coordinate (it does not depend on the assignment).
    linear : (2H,)
        The assignment-free part of the right-hand side, 2Σ_t⁻¹μ_t − 2w·rowsᵀoffsets, so that
        y = gram·(linear + 2λ_t g_t) minimises J for fixed goal points.
    factor : (5, 2H)
        The banded Cholesky factor of that Hessian (scipy's upper form).
    """

    horizon: int
    num_segments: int
    means: FloatArray
    covariances: FloatArray
    precisions: FloatArray
    lambdas: FloatArray
    starts: FloatArray
    vectors: FloatArray
    smoothness: float
    anchor: FloatArray | None
    monotone: bool
    first_segment: int
    first_tau: float
    weights: FloatArray
    rows: FloatArray
    offsets: FloatArray
    gram: FloatArray
    linear: FloatArray
    factor: FloatArray

    @classmethod
    def of(cls, problem: JointProblem) -> Chain:
        """The chain of a :class:`~formulations.problem.JointProblem` (its turn radius aside)."""
        h = problem.horizon
        goal = problem.goal
        lam = problem.lambdas
        cov = problem.covariances
        prec = problem.precisions
        w = problem.smoothness
        weights = goal_weights(lam, cov)
        anchor = problem.anchor_local
        rows, offsets = _second_differences(h, anchor)
        hess = np.zeros((2 * h, 2 * h))
        idx = np.arange(h)
        blocks = 2.0 * (prec + lam[:, None, None] * np.eye(2))
        for i in range(2):
            for j in range(2):
                hess[2 * idx + i, 2 * idx + j] = blocks[:, i, j]
        dtd = 2.0 * w * (rows.T @ rows)
        hess[0::2, 0::2] += dtd
        hess[1::2, 1::2] += dtd
        # Banded (bandwidth 4 in the order y_1x, y_1y, y_2x, …): a banded Cholesky factor, and
        # the inverse from it (no dense factorisation).
        band = np.zeros((_BAND + 1, 2 * h))
        for off in range(_BAND + 1):
            band[_BAND - off, off:] = np.diagonal(hess, off)
        factor = scipy.linalg.cholesky_banded(band, lower=False, check_finite=False)
        gram = scipy.linalg.cho_solve_banded((factor, False), np.eye(2 * h), check_finite=False)
        gram = 0.5 * (gram + gram.T)
        linear = 2.0 * np.einsum("tij,tj->ti", prec, problem.means) - 2.0 * w * rows.T @ offsets
        first_k, first_tau = 0, 0.0
        if problem.monotone:
            first_k, first_tau, _ = anchor_position(goal, problem.anchor)
        out = cls(
            horizon=h,
            num_segments=goal.num_segments,
            means=problem.means,
            covariances=cov,
            precisions=prec,
            lambdas=lam,
            starts=goal.starts - problem.origin,
            vectors=goal.vectors,
            smoothness=w,
            anchor=anchor,
            monotone=problem.monotone,
            first_segment=first_k,
            first_tau=first_tau,
            weights=weights,
            rows=rows,
            offsets=offsets,
            gram=gram,
            linear=linear.ravel(),
            factor=factor,
        )
        for a in (weights, rows, offsets, out.gram, out.linear, out.starts, factor):
            a.setflags(write=False)
        return out

    def goal_points(self, segments: IntArray, taus: FloatArray) -> FloatArray:
        """g_t = a_k + τ_t d_k, local frame."""
        return self.starts[segments] + taus[:, None] * self.vectors[segments]

    def objective(self, prefix: FloatArray, goal_points: FloatArray) -> float:
        """J from the arrays (the formula of CONTRACT §3)."""
        return objective(
            prefix,
            goal_points,
            self.means,
            self.precisions,
            self.lambdas,
            smoothness=self.smoothness,
            anchor=self.anchor,
        )

    def prefix_for(self, goal_points: FloatArray) -> FloatArray:
        """The prefix minimising J for fixed goal points (one linear solve)."""
        rhs = self.linear + (2.0 * self.lambdas[:, None] * goal_points).ravel()
        y = scipy.linalg.cho_solve_banded((self.factor, False), rhs, check_finite=False)
        return np.asarray(y).reshape(self.horizon, 2)

    def root(
        self, segments: IntArray | None = None, half: int | None = None
    ) -> tuple[IntArray, IntArray]:
        """The root's intervals: every segment, or ``half`` either side of ``segments``."""
        h, k = self.horizon, self.num_segments
        if half is None or segments is None or 2 * half + 1 >= k:
            lo = np.zeros(h, dtype=np.int64)
            hi = np.full(h, k - 1, dtype=np.int64)
        else:
            width = 2 * half + 1
            lo = np.clip(segments - half, 0, k - width).astype(np.int64)
            hi = lo + width - 1
        return self.propagate(lo, hi)

    def propagate(self, lo: IntArray, hi: IntArray) -> tuple[IntArray, IntArray]:
        """Intervals implied by monotone progress (lo and hi non-decreasing, after σ_0)."""
        if not self.monotone:
            return lo, hi
        lo = np.maximum.accumulate(np.maximum(lo, self.first_segment))
        hi = np.minimum.accumulate(hi[::-1])[::-1]
        return lo, hi

    def allows(self, lo: IntArray, hi: IntArray, segments: IntArray) -> bool:
        """Whether an assignment lies in the intervals."""
        return bool(((segments >= lo) & (segments <= hi)).all())


def _second_differences(h: int, anchor: FloatArray | None) -> tuple[FloatArray, FloatArray]:
    """Rows D and offsets e with Σ‖y_{t−1} − 2y_t + y_{t+1}‖² = ‖D y + e‖² (y_0 fixed in e)."""
    rows: list[FloatArray] = []
    offsets: list[FloatArray] = []
    if anchor is not None and h >= 2:
        r = np.zeros(h)
        r[0], r[1] = -2.0, 1.0
        rows.append(r)
        offsets.append(np.asarray(anchor, dtype=float))
    for c in range(1, h - 1):
        r = np.zeros(h)
        r[c - 1 : c + 2] = (1.0, -2.0, 1.0)
        rows.append(r)
        offsets.append(np.zeros(2))
    if not rows:
        return np.zeros((0, h)), np.zeros((0, 2))
    return np.array(rows), np.array(offsets)


# -- the per-segment quadratics and the monotone dynamic program ------------------------------


def _clamped_vertex(c1: FloatArray, c2: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Smallest least point of c1·τ + c2·τ² (c2 ≥ 0) on [lo, hi]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.where(c2 > 0.0, -c1 / (2.0 * c2), np.where(c1 < 0.0, np.inf, -np.inf))
    return np.clip(v, lo, hi)


def _least(
    a: FloatArray, b: FloatArray, r: FloatArray, q: FloatArray, u: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Each piece r + q·(τ − u)²'s smallest least point in [a, b] and its value."""
    v = np.where(q > 0.0, np.clip(u, a, b), a)
    return v, r + q * (v - u) ** 2


_Pieces = tuple[IntArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]


def _running_min(p: _Pieces) -> _Pieces:
    """σ ↦ min over σ' ≤ σ of a continuous piecewise quadratic, exactly, as pieces.

    On a piece with the least value P of all earlier pieces and its own least point v, the
    running minimum is P up to the first point x where the piece falls below P, the piece on
    [x, v] and the constant q(v) on [v, b] (all of it P when the piece stays above P). In the
    vertex form r + q·(τ − u)², x = u − √((P − r)/q): P − r is a difference of two values of
    the function's size, so nothing cancels.
    """
    seg, a, b, r, q, u = p
    n = seg.shape[0]
    v, m = _least(a, b, r, q, u)
    prev = np.empty(n)
    prev[0] = np.inf
    if n > 1:
        np.minimum.accumulate(m[:-1], out=prev[1:])
    new = m < prev
    finite = np.isfinite(prev)
    const = np.where(finite, prev, 0.0)
    # The piece starts above P and falls below it (so q > 0): the crossing inside [a, v].
    cross = new & finite & (r + q * (a - u) ** 2 > const)
    with np.errstate(divide="ignore", invalid="ignore"):
        drop = np.sqrt(np.where(cross, np.maximum(const - r, 0.0) / q, 0.0))
    x = np.where(new, np.where(cross, np.clip(u - drop, a, v), a), b)
    vb = np.where(new, v, b)
    zero = np.zeros(n)
    # Parts per piece: [a, x] the constant P, [x, v] the piece, [v, b] the constant q(v).
    lo = np.stack((a, x, vb), axis=1).ravel()
    hi = np.stack((x, vb, b), axis=1).ravel()
    r0 = np.stack((const, r, m), axis=1).ravel()
    r1 = np.stack((zero, q, zero), axis=1).ravel()
    r2 = np.stack((zero, u, zero), axis=1).ravel()
    segs = np.repeat(seg, 3)
    keep = hi > lo
    if not keep.any():  # a single point: the domain is σ_0 = L
        keep = np.zeros(3 * n, dtype=bool)
        keep[1] = True
    segs, lo, hi, r0, r1, r2 = segs[keep], lo[keep], hi[keep], r0[keep], r1[keep], r2[keep]
    # Merge runs of one segment with equal coefficients (the constant runs).
    start = np.ones(segs.shape[0], dtype=bool)
    start[1:] = (
        (segs[1:] != segs[:-1]) | (r0[1:] != r0[:-1]) | (r1[1:] != r1[:-1]) | (r2[1:] != r2[:-1])
    )
    first = np.flatnonzero(start)
    last = np.append(first[1:] - 1, segs.shape[0] - 1)
    return segs[first], lo[first], hi[last], r0[first], r1[first], r2[first]


def monotone_minimum(
    coefficients: tuple[FloatArray, FloatArray, FloatArray],
    lo: IntArray,
    hi: IntArray,
    first: tuple[int, float] = (0, 0.0),
) -> tuple[float, IntArray, FloatArray]:
    """Least Σ_t q_t(σ_t) over σ_1 ≤ … ≤ σ_H with σ_t on the segments lo_t..hi_t.

    The compiled kernel where numba is installed (:mod:`formulations._bb_numba`), else
    :func:`monotone_minimum_np`; the same recursion and arithmetic.

    Parameters
    ----------
    coefficients : (r, q, u), each (H, K)
        q_t on segment k in vertex form, r + q·(τ − u)² with q ≥ 0 (convex; u anywhere, a
        constant where q = 0), as :func:`formulations.monotone.vertex_quadratics` gives it.
        The program only adds such terms, all ≥ 0 (:func:`add_vertex`), so its rounding is
        relative to the values it adds, never to ‖a_k − c_t‖² (:func:`node_bound`).
    lo, hi : (H,) int
        Allowed segments, lo and hi non-decreasing and lo ≤ hi (see :meth:`Chain.propagate`).
    first : (segment, τ)
        σ_1 ≥ this point (the anchor's projection σ_0); it matters where lo_1 is its segment.

    Returns
    -------
    value, segments, taus
        The least value and a minimiser (segments non-decreasing, τ non-decreasing within a
        segment). Exact: V_t(σ) = q_t(σ) + min_{σ' ≤ σ} V_{t−1}(σ') held as pieces of
        quadratics (nothing sampled), then backtracked.
    """
    kernel = kernels()
    if kernel is not None:
        r, q, u = coefficients
        status, value, segments, taus = kernel.monotone_dp(
            np.ascontiguousarray(r),
            np.ascontiguousarray(q),
            np.ascontiguousarray(u),
            np.ascontiguousarray(lo, dtype=np.int64),
            np.ascontiguousarray(hi, dtype=np.int64),
            int(first[0]),
            float(first[1]),
        )
        if status == 0:
            return float(value), segments, taus
    return monotone_minimum_np(coefficients, lo, hi, first)


def kernels() -> Any:
    """The compiled kernels, or None (numba missing, or ``US_CORE_DISABLE_NUMBA`` set)."""
    global _KERNELS
    if _KERNELS is False:
        if os.environ.get("US_CORE_DISABLE_NUMBA", "") not in ("", "0"):
            _KERNELS = None
        else:
            try:
                from formulations import _bb_numba
            except ImportError:
                _KERNELS = None
            else:
                _KERNELS = _bb_numba
    return _KERNELS


_KERNELS: Any = False  # not looked up yet


def monotone_minimum_np(
    coefficients: tuple[FloatArray, FloatArray, FloatArray],
    lo: IntArray,
    hi: IntArray,
    first: tuple[int, float] = (0, 0.0),
) -> tuple[float, IntArray, FloatArray]:
    """:func:`monotone_minimum` in numpy (the reference, and the path without numba)."""
    cr, cq, cu = coefficients
    h = cr.shape[0]
    ks = np.arange(lo[0], hi[0] + 1, dtype=np.int64)
    a = np.zeros(ks.shape[0])
    if ks[0] == first[0]:
        a[0] = first[1]
    stage: _Pieces = (ks, a, np.ones(ks.shape[0]), cr[0, ks], cq[0, ks], cu[0, ks])
    stages = [stage]
    for t in range(1, h):
        seg, pa, pb, pr, pq, pu = _running_min(stage)
        if hi[t] > hi[t - 1]:
            extra = np.arange(hi[t - 1] + 1, hi[t] + 1, dtype=np.int64)
            n = extra.shape[0]
            lowest = pr[-1] + pq[-1] * (pb[-1] - pu[-1]) ** 2
            seg = np.concatenate((seg, extra))
            pa = np.concatenate((pa, np.zeros(n)))
            pb = np.concatenate((pb, np.ones(n)))
            pr = np.concatenate((pr, np.full(n, lowest)))
            pq = np.concatenate((pq, np.zeros(n)))
            pu = np.concatenate((pu, np.zeros(n)))
        keep = seg >= lo[t]
        seg, pa, pb = seg[keep], pa[keep], pb[keep]
        summed = add_vertex(pr[keep], pq[keep], pu[keep], cr[t, seg], cq[t, seg], cu[t, seg])
        stage = (seg, pa, pb, *summed)
        stages.append(stage)
    seg, pa, pb, pr, pq, pu = stage
    v, m = _least(pa, pb, pr, pq, pu)
    i = int(np.argmin(m))
    value = float(m[i])
    segments = np.empty(h, dtype=np.int64)
    taus = np.empty(h)
    segments[-1], taus[-1] = seg[i], v[i]
    for t in range(h - 2, -1, -1):
        seg, pa, pb, pr, pq, pu = stages[t]
        k, tau = segments[t + 1], taus[t + 1]
        same = seg == k
        ok = (seg < k) | (same & (pa <= tau))
        pb = np.where(same, np.minimum(pb, tau), pb)
        v, m = _least(pa, pb, pr, pq, pu)
        m = np.where(ok, m, np.inf)
        i = int(np.argmin(m))
        segments[t], taus[t] = seg[i], v[i]
    return value, segments, taus


# -- the bound ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class NodeBound:
    """The tangent-plane bound L(ŷ) of a node (module docstring) and where it is attained.

    Attributes
    ----------
    value : float
        L(ŷ) less its rounding allowance: a lower bound on J over the node.
    segments, taus : (H,)
        The goal assignment minimising the separable (or monotone) part.
    terms : (H,)
        h_t at that assignment.
    centres : (H, 2)
        The shifted means c_t = μ_t − ½Σ_t s_t of the h_t.
    yhat : (H, 2)
        The tangent point.
    chain : Chain
    """

    value: float
    segments: IntArray
    taus: FloatArray
    terms: FloatArray
    centres: FloatArray
    yhat: FloatArray
    chain: Chain = field(repr=False)

    def _on(self, segments: IntArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """h_t's coefficients (c0, c1, c2) in τ on the given segment of each waypoint."""
        ch = self.chain
        w = ch.weights
        d = ch.vectors[segments]
        e = ch.starts[segments] - self.centres
        wd = np.stack(
            (w[:, 0] * d[:, 0] + w[:, 1] * d[:, 1], w[:, 1] * d[:, 0] + w[:, 2] * d[:, 1]), 1
        )
        we = np.stack(
            (w[:, 0] * e[:, 0] + w[:, 1] * e[:, 1], w[:, 1] * e[:, 0] + w[:, 2] * e[:, 1]), 1
        )
        return (e * we).sum(axis=1), 2.0 * (e * wd).sum(axis=1), (d * wd).sum(axis=1)

    def at(self, segments: IntArray, taus: FloatArray) -> FloatArray:
        """h_t at another assignment (H,)."""
        c0, c1, c2 = self._on(segments)
        return c0 + taus * (c1 + c2 * taus)

    def own_minima(self, segments: IntArray) -> FloatArray:
        """Least h_t over τ ∈ [0, 1] on the given segment of each waypoint (H,)."""
        c0, c1, c2 = self._on(segments)
        tau = _clamped_vertex(c1, c2, np.zeros_like(c1), np.ones_like(c1))
        return c0 + tau * (c1 + c2 * tau)


def _allowance(
    chain: Chain,
    segments: IntArray,
    taus: FloatArray,
    terms: FloatArray,
    centres: FloatArray,
    rest: float,
    vertex: tuple[FloatArray, FloatArray] | None = None,
) -> float:
    """The rounding allowance of a bound (:data:`ROUNDING`), ``rest`` the smoothness terms' size.

    ``vertex`` (q_t, u_t) of the terms, under monotone progress.

    The sum of n terms errs by (n − 1)ε times their magnitudes; each term's residual
    r = a + τd − c rounds by ε(|a| + |d| + |c|), which moves it by 2‖W‖·|r| times that. Under
    monotone progress the dynamic program adds the terms in vertex form over up to H stages:
    every number it adds is ≥ 0 and of the size of the terms (so their sum covers it), and its
    vertices u round by ε(|u| + 1) per stage, and by 4ε|a − c|·|Wd|/q where they are computed,
    each moving a term by its slope 2q|τ − u| times that. The magnitudes are taken at the
    minimiser found (the exact minimiser's terms sum to no more, up to this allowance): a stated
    error model of float64 arithmetic, not an interval proof.
    """
    eps = float(np.finfo(float).eps)
    h = chain.horizon
    wt = chain.weights
    d = chain.vectors[segments]
    norm_w = np.abs(wt[:, 0]) + 2.0 * np.abs(wt[:, 1]) + np.abs(wt[:, 2])
    reach = np.abs(chain.starts[segments]).sum(axis=1) + np.abs(d).sum(axis=1)
    reach += np.abs(centres).sum(axis=1)
    per_stage = ROUNDING * h + 16.0 * eps
    slopes = 0.0
    if vertex is not None:
        q, u = vertex
        reach += np.abs(u) * np.abs(d).sum(axis=1)
        wd = np.abs(wt[:, 0] * d[:, 0] + wt[:, 1] * d[:, 1])
        wd += np.abs(wt[:, 1] * d[:, 0] + wt[:, 2] * d[:, 1])
        away = np.abs(chain.starts[segments] - centres).sum(axis=1)
        where = np.zeros_like(q)
        np.divide(4.0 * eps * away * wd, q, out=where, where=q > 0.0)
        slope = 2.0 * q * np.abs(taus - u)
        slopes = float((slope * (per_stage * (1.0 + np.abs(u)) + where)).sum())
    resid = np.sqrt(np.maximum(terms, 0.0) / np.maximum(norm_w, 1e-300))
    summed = rest + float(np.abs(terms).sum())
    return per_stage * summed + slopes + 8.0 * eps * float((norm_w * resid * reach).sum())


def node_bound(chain: Chain, yhat: FloatArray, lo: IntArray, hi: IntArray) -> NodeBound:
    """L(ŷ) over the assignments with segments lo_t..hi_t (and monotone where the chain is)."""
    w = chain.smoothness
    mu = chain.means
    cov = chain.covariances
    if w > 0.0 and chain.rows.shape[0]:
        resid = chain.rows @ yhat + chain.offsets  # (R, 2)
        s = 2.0 * w * (chain.rows.T @ resid)
        smooth = w * float(np.einsum("ri,ri->", resid, resid))
    else:
        s = np.zeros_like(yhat)
        smooth = 0.0
    # Grouped so that the terms are each of the size of J (no cancellation between large ones).
    lead = float(np.einsum("ti,ti->", s, mu - yhat))
    sss = 0.25 * float(np.einsum("ti,tij,tj->", s, cov, s))
    centres = mu - 0.5 * np.einsum("tij,tj->ti", cov, s)
    h = chain.horizon
    idx = np.arange(h)
    kernel = kernels()
    if chain.monotone:
        vertex = vertex_quadratics(chain.weights, centres, chain.starts, chain.vectors)
        least, segments, taus = monotone_minimum(
            vertex, lo, hi, (chain.first_segment, chain.first_tau)
        )
        vr, vq, vu = (c[idx, segments] for c in vertex)
        terms = vr + vq * (taus - vu) ** 2
        vertex_at: tuple[FloatArray, FloatArray] | None = (vq, vu)
    elif kernel is not None:
        segments, taus, terms = kernel.allowed_minima(
            centres,
            chain.weights,
            chain.starts,
            chain.vectors,
            np.ascontiguousarray(lo, dtype=np.int64),
            np.ascontiguousarray(hi, dtype=np.int64),
        )
        least = float(terms.sum())
        vertex_at = None
    else:
        _, _, u = vertex_quadratics(chain.weights, centres, chain.starts, chain.vectors)
        ks = np.arange(chain.num_segments)
        allowed = (ks[None, :] >= lo[:, None]) & (ks[None, :] <= hi[:, None])
        tau_all = np.clip(u, 0.0, 1.0)  # u = 0 where h is 0 (λ_t = 0)
        # The value as the quadratic form of the residual (no cancellation of c0 against c1).
        rx = chain.starts[None, :, 0] + tau_all * chain.vectors[None, :, 0] - centres[:, :1]
        ry = chain.starts[None, :, 1] + tau_all * chain.vectors[None, :, 1] - centres[:, 1:]
        wt = chain.weights
        vals = wt[:, :1] * rx * rx + 2.0 * wt[:, 1:2] * rx * ry + wt[:, 2:] * ry * ry
        vals = np.where(allowed, vals, np.inf)
        segments = np.argmin(vals, axis=1).astype(np.int64)
        taus = tau_all[idx, segments]
        terms = vals[idx, segments]
        least = float(terms.sum())
        vertex_at = None
    rest = abs(smooth) + abs(lead) + abs(sss)
    allowance = _allowance(chain, segments, taus, terms, centres, rest, vertex_at)
    value = smooth + lead - sss + least
    return NodeBound(
        value=value - allowance,
        segments=segments,
        taus=taus,
        terms=terms,
        centres=centres,
        yhat=yhat,
        chain=chain,
    )
