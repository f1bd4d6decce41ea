"""Branch and bound over the goal assignment: the joint program's global optimum, with a proof.

The joint program (CONTRACT §3) in the local frame is

    J(y, g) = Q(y) + Σ_t λ_t‖y_t − g_t‖²,   Q(y) = Σ_t (y_t − μ_t)ᵀΣ_t⁻¹(y_t − μ_t) + S(y),

with S(y) = w·Σ‖y_{t−1} − 2y_t + y_{t+1}‖² (y_0 the anchor where given) and each goal point g_t
on the goal path G (under monotone progress also σ(g_1) ≤ … ≤ σ(g_H), after σ(Π_G(y_0))). It
is non-convex only through the choice of the segment of each g_t.

The bound: the tangent plane of the smoothness
----------------------------------------------
S is a convex quadratic, so it lies above its tangent plane at any point ŷ:
S(y) ≥ S(ŷ) + sᵀ(y − ŷ) with s = ∇S(ŷ). Put in J, the tangent makes the minorant separable
over the waypoints, and completing the square,

    (y − μ)ᵀΣ⁻¹(y − μ) + sᵀy = (y − c)ᵀΣ⁻¹(y − c) + sᵀμ − ¼ sᵀΣs,   c = μ − ½Σs,

each waypoint's part is the paper's exact problem with the shifted mean c_t: minimised over y_t,
λ_t‖y_t − g‖² + (y_t − c_t)ᵀΣ_t⁻¹(y_t − c_t) = (g − c_t)ᵀW_t(g − c_t), W_t = (Σ_t + I/λ_t)⁻¹,
a convex quadratic h_t in τ on each segment. So, for every ŷ and every set C of goal
assignments,

    min_{(y, g) ∈ C} J ≥ L_C(ŷ) = S(ŷ) + sᵀ(μ − ŷ) − ¼ Σ_t s_tᵀΣ_t s_t + min_{g ∈ C} Σ_t h_t(g_t),

where the last minimum is separable (each g_t on its allowed segments, a clamped quadratic per
segment) or, under monotone progress, the dynamic program of :func:`monotone_minimum` over the
arc length (exact, pieces of quadratics, nothing sampled). ŷ is only a guess: the bound holds
for any ŷ, so no solver tolerance enters the certificate; only the rounding of its own closed
form does, and that is subtracted (:data:`ROUNDING`). At a KKT point y* of the QP with its
assignment fixed, each waypoint's minimum on its own segment is attained at (y*_t, g*_t), so
L(y*) = J(y*) − Σ_t δ_t with δ_t ≥ 0 what the best other segment gains for waypoint t: the
bound is exact unless some waypoint would rather jump. In one line: since
S(y) − S(ŷ) − sᵀ(y − ŷ) = w‖D(y − ŷ)‖² (D the second differences),
L_C(ŷ) = min_C [J − w‖D(y − ŷ)‖²] ≤ min_C J, and L is concave in ŷ (a minimum of functions
concave in ŷ). Its maximum is the relaxation that keeps S exact and replaces each waypoint's
prior and goal term by its convex envelope. That is never weaker than the convex-hull
relaxation (g_t anywhere in the hull of its allowed segments, the continuous relaxation of the
MIQP): at the hull relaxation's solution ŷ, each waypoint's hull minimum is attained at its
own point, and its segments lie in the hull, so L(ŷ) is at least the hull relaxation's value.
Where a waypoint's prior is weak (late waypoints, Σ of metres), the tangent lets it slide
along the lane at the cost of its prior alone, and branching resolves it.

The tree
--------
A node allows each waypoint t the segments lo_t..hi_t (under monotone progress the intervals
are propagated: lo non-decreasing, hi non-decreasing, and a node with lo_t > hi_t is empty).
Its bound is the best L of the node at its own local solution and at its parent's ŷ (a child's
allowed set is smaller, so the parent's bound holds too). The local solution is the
reassignment loop restricted to the node (exact QP with the assignment fixed, then each g_t to
its best allowed point, under monotone progress the best monotone points), started from the
parent's solution or, where that is not allowed, from the bound's own goal points. Every local
solution is a feasible point, so the best of them is the incumbent. A node whose bound is
≥ J_inc − max(rtol·J_inc, atol) is pruned; otherwise it branches on the waypoint with the
largest gain δ_t: the interval splits at the vertex midway between the waypoint's own segment
and the one its bound prefers. Nodes are taken best bound first. Optionally (``ascent``) a node
with a large gap first moves ŷ towards the QP solution of the assignment its bound picks
(L rises along that direction where the jumping waypoints' neighbours follow them).

Where time goes: per node, one or two bounds (O(H·K), or the dynamic program, O(H·pieces))
and, where the parent's solution is not allowed, a restricted reassignment loop (each round
one QP: the Schur complement in τ from the fixed inverse Hessian in y, then an active-set
solve). The dynamic program, the active-set QP, the restricted projection and the separable
minima have compiled twins (:mod:`formulations._bb_numba`, used where numba is installed; the
numpy versions stay the reference).

Proven gap: with L the least bound of the leaves (open or pruned; an empty node has none),
``gap = (J − L) / J`` for the returned J (0 for J = L = 0). It is a gap over the candidate set
the root allows: all segments, or a window around a given assignment.

Examples
--------
>>> import numpy as np
>>> from us_core import GaussianTrajectory, GoalPath
>>> from formulations.problem import prepare
>>> t = np.arange(1, 21) * 0.1
>>> traj = GaussianTrajectory(np.c_[8 * t, 0.3 * t**2], np.tile(np.eye(2), (20, 1, 1)))
>>> p = prepare(traj, GoalPath([[0, 0], [10, 0], [12, 3], [30, 3]]), smoothness=1.0)
>>> chain = Chain.of(p)
>>> out = branch_and_bound(chain, local_search(chain, p.start.segments, p.start.taus))
>>> out.proven, bool(out.gap <= 1e-8), out.nodes >= 1
(True, True, True)
"""

from __future__ import annotations

import heapq
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from formulations.build import objective
from formulations.monotone import anchor_position, goal_weights, quadratics
from formulations.problem import JointProblem

__all__ = [
    "ROUNDING",
    "Chain",
    "Local",
    "NodeBound",
    "Outcome",
    "branch_and_bound",
    "local_search",
    "monotone_minimum",
    "monotone_minimum_np",
    "node_bound",
    "solve_assignment",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

#: Rounding allowance of a bound per waypoint: L is lowered by (ROUNDING·H + 16ε) times the sum
#: of the magnitudes of the terms it adds, plus 8ε times each term's sensitivity to the rounding
#: of its coordinates (:func:`node_bound`). Summing n terms in float64 errs by at most (n − 1)ε
#: times the sum of their magnitudes (ε = 2⁻⁵² ≈ 2.2e-16); the dynamic program's coefficients
#: are sums over at most H stages, evaluated once.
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
    a: FloatArray, b: FloatArray, q0: FloatArray, q1: FloatArray, q2: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Each piece's smallest least point in [a, b] and its value."""
    v = _clamped_vertex(q1, q2, a, b)
    return v, q0 + v * (q1 + q2 * v)


_Pieces = tuple[IntArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]


def _running_min(p: _Pieces) -> _Pieces:
    """σ ↦ min over σ' ≤ σ of a continuous piecewise quadratic, exactly, as pieces.

    On a piece with the least value P of all earlier pieces and its own least point v, the
    running minimum is P up to the first point x where the piece falls below P, the piece on
    [x, v] and the constant q(v) on [v, b] (all of it P when the piece stays above P); x is the
    smaller root of q = P in the form without cancellation.
    """
    seg, a, b, q0, q1, q2 = p
    n = seg.shape[0]
    v, m = _least(a, b, q0, q1, q2)
    prev = np.empty(n)
    prev[0] = np.inf
    if n > 1:
        np.minimum.accumulate(m[:-1], out=prev[1:])
    new = m < prev
    slope = q1 + 2.0 * q2 * a
    qa = q0 + a * (q1 + q2 * a)
    finite = np.isfinite(prev)
    e = np.where(new & finite, np.maximum(qa - np.where(finite, prev, 0.0), 0.0), 0.0)
    root = np.sqrt(np.maximum(slope * slope - 4.0 * q2 * e, 0.0))
    denom = root - slope
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where((e > 0.0) & (denom > 0.0), 2.0 * e / denom, 0.0)
    x = np.where(new, np.minimum(a + s, v), b)
    vb = np.where(new, v, b)
    zero = np.zeros(n)
    const = np.where(finite, prev, 0.0)
    # Parts per piece: [a, x] the constant P, [x, v] the piece, [v, b] the constant q(v).
    lo = np.stack((a, x, vb), axis=1).ravel()
    hi = np.stack((x, vb, b), axis=1).ravel()
    r0 = np.stack((const, q0, m), axis=1).ravel()
    r1 = np.stack((zero, q1, zero), axis=1).ravel()
    r2 = np.stack((zero, q2, zero), axis=1).ravel()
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
    coefficients : (c0, c1, c2), each (H, K)
        q_t on segment k is c0 + c1·τ + c2·τ², c2 ≥ 0 (convex).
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
    kernel = _compiled()
    if kernel is not None:
        c0, c1, c2 = coefficients
        status, value, segments, taus = kernel.monotone_dp(
            np.ascontiguousarray(c0),
            np.ascontiguousarray(c1),
            np.ascontiguousarray(c2),
            np.ascontiguousarray(lo, dtype=np.int64),
            np.ascontiguousarray(hi, dtype=np.int64),
            int(first[0]),
            float(first[1]),
        )
        if status == 0:
            return float(value), segments, taus
    return monotone_minimum_np(coefficients, lo, hi, first)


def _compiled() -> Any:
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
    c0, c1, c2 = coefficients
    h = c0.shape[0]
    ks = np.arange(lo[0], hi[0] + 1, dtype=np.int64)
    a = np.zeros(ks.shape[0])
    if ks[0] == first[0]:
        a[0] = first[1]
    stage: _Pieces = (ks, a, np.ones(ks.shape[0]), c0[0, ks], c1[0, ks], c2[0, ks])
    stages = [stage]
    for t in range(1, h):
        seg, pa, pb, r0, r1, r2 = _running_min(stage)
        if hi[t] > hi[t - 1]:
            extra = np.arange(hi[t - 1] + 1, hi[t] + 1, dtype=np.int64)
            n = extra.shape[0]
            lowest = r0[-1] + pb[-1] * (r1[-1] + r2[-1] * pb[-1])
            seg = np.concatenate((seg, extra))
            pa = np.concatenate((pa, np.zeros(n)))
            pb = np.concatenate((pb, np.ones(n)))
            r0 = np.concatenate((r0, np.full(n, lowest)))
            r1 = np.concatenate((r1, np.zeros(n)))
            r2 = np.concatenate((r2, np.zeros(n)))
        keep = seg >= lo[t]
        seg, pa, pb = seg[keep], pa[keep], pb[keep]
        stage = (
            seg,
            pa,
            pb,
            r0[keep] + c0[t, seg],
            r1[keep] + c1[t, seg],
            r2[keep] + c2[t, seg],
        )
        stages.append(stage)
    seg, pa, pb, r0, r1, r2 = stage
    v, m = _least(pa, pb, r0, r1, r2)
    i = int(np.argmin(m))
    value = float(m[i])
    segments = np.empty(h, dtype=np.int64)
    taus = np.empty(h)
    segments[-1], taus[-1] = seg[i], v[i]
    for t in range(h - 2, -1, -1):
        seg, pa, pb, r0, r1, r2 = stages[t]
        k, tau = segments[t + 1], taus[t + 1]
        same = seg == k
        ok = (seg < k) | (same & (pa <= tau))
        pb = np.where(same, np.minimum(pb, tau), pb)
        v, m = _least(pa, pb, r0, r1, r2)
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
    kernel = _compiled()
    if chain.monotone or kernel is None:
        coef = quadratics(chain.weights, centres, chain.starts, chain.vectors)
        c0, c1, c2 = coef
    if chain.monotone:
        least, segments, taus = monotone_minimum(
            coef, lo, hi, (chain.first_segment, chain.first_tau)
        )
        terms = c0[idx, segments] + taus * (c1[idx, segments] + c2[idx, segments] * taus)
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
    else:
        ks = np.arange(chain.num_segments)
        allowed = (ks[None, :] >= lo[:, None]) & (ks[None, :] <= hi[:, None])
        tau_all = _clamped_vertex(c1, c2, np.zeros_like(c1), np.ones_like(c1))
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
    # Rounding: the sum of the terms errs by (n − 1)ε times their magnitudes; each term's
    # residual r = a + τd − c rounds by ε(|a| + |d| + |c|), which moves it by 2‖W‖·|r| times
    # that; the dynamic program adds the coefficients over H stages.
    eps = float(np.finfo(float).eps)
    wt = chain.weights
    norm_w = np.abs(wt[:, 0]) + 2.0 * np.abs(wt[:, 1]) + np.abs(wt[:, 2])
    reach = (
        np.abs(chain.starts[segments]).sum(axis=1)
        + np.abs(chain.vectors[segments]).sum(axis=1)
        + np.abs(centres).sum(axis=1)
    )
    resid = np.sqrt(np.maximum(terms, 0.0) / np.maximum(norm_w, 1e-300))
    summed = abs(smooth) + abs(lead) + abs(sss) + float(np.abs(terms).sum())
    if chain.monotone:
        summed += float(
            (
                np.abs(coef[0][idx, segments])
                + np.abs(coef[1][idx, segments])
                + coef[2][idx, segments]
            ).sum()
        )
    allowance = (ROUNDING * h + 16.0 * eps) * summed + 8.0 * eps * float(
        (norm_w * resid * reach).sum()
    )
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


# -- local solutions: the QP with the assignment fixed, and the restricted reassignment -----------


@dataclass(frozen=True, eq=False)
class Local:
    """A feasible point: an assignment, its τ's, the prefix (local frame) and J."""

    segments: IntArray
    taus: FloatArray
    prefix: FloatArray
    objective: float
    iterations: int = 0


def _lower_taus(chain: Chain, segments: IntArray) -> FloatArray:
    lb = np.zeros(segments.shape[0])
    if chain.monotone and chain.first_tau > 0.0:
        lb[segments == chain.first_segment] = chain.first_tau
    return lb


def _ordered(chain: Chain, segments: IntArray, taus: FloatArray) -> FloatArray:
    """τ clipped into its bounds and, under monotone progress, made non-decreasing per segment."""
    lb = _lower_taus(chain, segments)
    tau = np.clip(taus, lb, 1.0)
    if chain.monotone:
        out = tau.copy()
        for t in range(1, out.shape[0]):
            if segments[t] == segments[t - 1] and out[t] < out[t - 1]:
                out[t] = out[t - 1]
        tau = out
    return tau


def solve_assignment(chain: Chain, segments: IntArray, taus: FloatArray) -> Local:
    """The exact minimiser of J with the segments fixed (τ bounds, monotone order).

    y is eliminated (y = gram·(linear + 2λ_t(a_t + τ_t d_t))), leaving a dense QP in the τ's
    of the waypoints with λ_t > 0 under 0 ≤ τ ≤ 1 (τ ≥ τ_0 on σ_0's segment under monotone
    progress) and τ_t ≤ τ_{t+1} for consecutive waypoints on one segment; it is solved by a
    primal active-set method from ``taus`` (:func:`_active_set`). The τ's of waypoints with
    λ_t = 0 do not enter J and take their predecessor's value on the segment.
    """
    h = chain.horizon
    lam = chain.lambdas
    a = chain.starts[segments]
    d = chain.vectors[segments]
    live = np.flatnonzero(lam > 0.0)
    tau = _ordered(chain, segments, taus)
    iterations = 0
    if live.size:
        v = 2.0 * lam[:, None] * d  # the columns of B
        g4 = chain.gram.reshape(h, 2, h, 2)
        vl = v[live]
        gl = g4 if live.size == h else g4[live][:, :, live]
        quad = np.diag(2.0 * lam[live] * np.einsum("ti,ti->t", d[live], d[live]))
        quad -= np.einsum("ti,tis->ts", vl, np.einsum("tisj,sj->tis", gl, vl))
        quad = 0.5 * (quad + quad.T)
        u0 = (chain.gram @ (chain.linear + (2.0 * lam[:, None] * a).ravel())).reshape(h, 2)
        lin = 2.0 * lam[live] * np.einsum("ti,ti->t", a[live], d[live])
        lin -= np.einsum("ti,ti->t", vl, u0[live])
        sl = segments[live]
        links = (sl[1:] == sl[:-1]) if chain.monotone else np.zeros(live.size - 1, dtype=bool)
        lb = _lower_taus(chain, segments)[live]
        x, iterations = _active_set(quad, lin, lb, np.ones(live.size), links, tau[live])
        tau[live] = x
        tau = _ordered(chain, segments, _carry(tau, segments, live, lam))
    goal = chain.goal_points(segments, tau)
    prefix = chain.prefix_for(goal)
    return Local(segments, tau, prefix, chain.objective(prefix, goal), iterations)


def _carry(tau: FloatArray, segments: IntArray, live: IntArray, lam: FloatArray) -> FloatArray:
    """τ of the waypoints with λ_t = 0: the previous waypoint's on the same segment, else 0."""
    out = tau.copy()
    for t in np.flatnonzero(lam <= 0.0):
        out[t] = out[t - 1] if t > 0 and segments[t - 1] == segments[t] else 0.0
    return out


def _active_set(
    quad: FloatArray,
    lin: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    links: BoolArray,
    start: FloatArray,
    max_iter: int | None = None,
) -> tuple[FloatArray, int]:
    """Minimise ½xᵀQx + cᵀx s.t. lower ≤ x ≤ upper, x_i ≤ x_{i+1} where ``links[i]`` (Q ≻ 0).

    The primal active-set method (Nocedal & Wright, Alg. 16.3) from the feasible ``start``.
    Its working set is held as runs of consecutive variables: the active links of a run make
    its values equal, and a run is free or pinned at one bound (at its first member for the
    lower bound, its last for the upper one, so that the set stays independent; lower and upper
    are equal within a run). A step solves the reduced system of the free runs. At a stationary
    point the multipliers are partial sums of the gradient over each run: at a lower bound
    every suffix sum (the bound's and the links') must be ≥ 0, at an upper bound or free every
    prefix sum ≤ 0; the most negative one is released (the bound dropped, or the run split).
    Returns x (always feasible) and the iterations. The compiled twin
    (:func:`formulations._bb_numba.active_set`) runs where numba is installed.
    """
    n = lin.shape[0]
    limit = max_iter if max_iter is not None else 20 * n + 20
    kernel = _compiled()
    if kernel is not None and n > 0:
        x, it = kernel.active_set(
            np.ascontiguousarray(quad, dtype=float),
            np.ascontiguousarray(lin, dtype=float),
            np.ascontiguousarray(lower, dtype=float),
            np.ascontiguousarray(upper, dtype=float),
            np.ascontiguousarray(links, dtype=np.bool_),
            np.ascontiguousarray(start, dtype=float),
            limit,
        )
        return np.asarray(x), int(it)
    return _active_set_np(quad, lin, lower, upper, links, start, limit)


def _active_set_np(
    quad: FloatArray,
    lin: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    links: BoolArray,
    start: FloatArray,
    limit: int,
) -> tuple[FloatArray, int]:
    """The numpy version of :func:`_active_set` (the reference, and the path without numba)."""
    n = lin.shape[0]
    x = np.clip(start, lower, upper)
    tol = 1e-12
    if n == 0:
        return x, 0
    idx = np.arange(n)
    # head[i]: variable i starts a run; pin[i]: its run's pin (−1 lower, 0 free, 1 upper).
    head = np.ones(n, dtype=bool)
    head[1:] = ~(links & (np.abs(x[1:] - x[:-1]) <= tol))
    run = np.cumsum(head) - 1
    at_lo = np.bincount(run, weights=(x <= lower + tol)) > 0
    at_up = np.bincount(run, weights=(x >= upper - tol)) > 0
    pin = np.where(at_lo, -1, np.where(at_up, 1, 0))[run]
    scale = max(1.0, float(np.abs(lin).max()), float(np.abs(quad).max()))
    it = 0
    for it in range(1, limit + 1):
        run = np.cumsum(head) - 1
        first = np.flatnonzero(head)
        last = np.append(first[1:] - 1, n - 1)
        base = np.where(pin < 0, lower, np.where(pin > 0, upper, 0.0))
        target = base.copy()
        free = pin == 0
        if free.any():
            fm = np.flatnonzero(free)
            starts = np.flatnonzero(head[fm] | np.r_[True, fm[1:] != fm[:-1] + 1])
            rhs = -(lin + quad @ base)[fm]
            red = quad[np.ix_(fm, fm)]
            if starts.size < fm.size:
                red = np.add.reduceat(np.add.reduceat(red, starts, axis=0), starts, axis=1)
                rhs = np.add.reduceat(rhs, starts)
            try:
                u = np.asarray(scipy.linalg.solve(red, rhs, assume_a="pos", check_finite=False))
            except (np.linalg.LinAlgError, ValueError):
                u = np.asarray(np.linalg.lstsq(red, rhs, rcond=None)[0])
            mark = np.zeros(fm.size, dtype=np.int64)
            mark[starts] = 1
            target[fm] = u[np.cumsum(mark) - 1]
        step = target - x
        if np.abs(step).max() <= tol * max(1.0, float(np.abs(x).max())):
            x = target
            grad = quad @ x + lin
            csum = np.cumsum(grad)
            before = np.where(first > 0, csum[first - 1], 0.0)[run]
            prefix = csum - before  # within the run, up to and including i
            total = prefix[last][run]
            suffix = total - prefix + grad  # within the run, from i on
            # Multipliers: lower runs: suffix at every member (the first's is the bound's);
            # upper runs: −prefix at every member (the last's is the bound's); free runs:
            # −prefix at every member but the last.
            mult = np.where(pin < 0, suffix, -prefix)
            mult = np.where((pin == 0) & (idx == last[run]), np.inf, mult)
            j = int(np.argmin(mult))
            if mult[j] >= -tol * scale:
                return np.clip(x, lower, upper), it
            r = run[j]
            members = run == r
            if pin[j] < 0:
                if j == first[r]:
                    pin[members] = 0  # the lower bound is released
                else:
                    head[j] = True  # the link before j: the part from j on is free
                    pin[members & (idx >= j)] = 0
            elif pin[j] > 0 and j == last[r]:
                pin[members] = 0  # the upper bound is released
            else:
                head[j + 1] = True  # the link after j: the left part is free
                pin[members & (idx <= j)] = 0
            continue
        # Ratio test over the bounds of free runs and the links between runs.
        alpha, block = 1.0, None
        with np.errstate(divide="ignore", invalid="ignore"):
            down = np.where(free & (step < 0), (x - lower) / -step, np.inf)
            up = np.where(free & (step > 0), (upper - x) / step, np.inf)
        i_d, i_u = int(np.argmin(down)), int(np.argmin(up))
        if down[i_d] < alpha:
            alpha, block = float(down[i_d]), ("lower", i_d)
        if up[i_u] < alpha:
            alpha, block = float(up[i_u]), ("upper", i_u)
        if n > 1:
            closing = step[1:] - step[:-1]
            between = links & head[1:] & (closing < 0)
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(between, np.maximum(x[1:] - x[:-1], 0.0) / -closing, np.inf)
            i_l = int(np.argmin(ratio))
            if ratio[i_l] < alpha:
                alpha, block = float(ratio[i_l]), ("link", i_l)
        x = np.clip(x + max(alpha, 0.0) * step, lower, upper)
        if block is not None:
            kind, i = block
            members = run == run[i]
            if kind == "link":
                other = run == run[i + 1]
                merged = pin[i] if pin[i] != 0 else pin[i + 1]
                head[i + 1] = False
                pin[members | other] = merged
            else:
                pin[members] = -1 if kind == "lower" else 1
    return np.clip(x, lower, upper), it


def _reassign(
    chain: Chain, prefix: FloatArray, lo: IntArray, hi: IntArray
) -> tuple[IntArray, FloatArray]:
    """Best allowed goal points for a fixed prefix: g_t nearest to y_t (monotone: jointly)."""
    if chain.monotone:
        lam = chain.lambdas
        weights = np.stack((lam, np.zeros_like(lam), lam), axis=1)
        coef = quadratics(weights, prefix, chain.starts, chain.vectors)
        _, segments, taus = monotone_minimum(coef, lo, hi, (chain.first_segment, chain.first_tau))
        return segments, taus
    kernel = _compiled()
    if kernel is not None:
        segments, taus = kernel.nearest_allowed(
            np.ascontiguousarray(prefix),
            chain.starts,
            chain.vectors,
            np.ascontiguousarray(lo, dtype=np.int64),
            np.ascontiguousarray(hi, dtype=np.int64),
        )
        return segments, taus
    ex = prefix[:, None, :] - chain.starts[None]
    d = chain.vectors
    dd = np.einsum("ki,ki->k", d, d)
    tau = np.clip(np.einsum("tki,ki->tk", ex, d) / dd, 0.0, 1.0)
    r = ex - tau[..., None] * d[None]
    dist = np.einsum("tki,tki->tk", r, r)
    ks = np.arange(chain.num_segments)
    allowed = (ks[None, :] >= lo[:, None]) & (ks[None, :] <= hi[:, None])
    dist = np.where(allowed, dist, np.inf)
    segments = np.argmin(dist, axis=1).astype(np.int64)
    return segments, tau[np.arange(chain.horizon), segments]


def local_search(
    chain: Chain,
    segments: IntArray,
    taus: FloatArray,
    lo: IntArray | None = None,
    hi: IntArray | None = None,
    *,
    max_rounds: int = 30,
) -> Local:
    """The reassignment loop within the intervals: exact QP, best allowed goal points, repeat.

    J never rises: the QP is exact for its assignment and the reassignment keeps the current
    goal points among its choices. Stops when the assignment repeats, or after ``max_rounds``.
    """
    if lo is None or hi is None:
        lo, hi = chain.root()
    best = solve_assignment(chain, segments, taus)
    for _ in range(1, max_rounds):
        seg, tau = _reassign(chain, best.prefix, lo, hi)
        if np.array_equal(seg, best.segments):
            break
        cand = solve_assignment(chain, seg, tau)
        if not cand.objective < best.objective:
            break
        best = cand
    return best


# -- the tree ------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Outcome:
    """What branch and bound found and proved.

    Attributes
    ----------
    best : Local
        The incumbent at the end (the least J found).
    lower_bound : float
        The least bound of the leaves (module docstring); a lower bound on J over the root's
        candidate set.
    gap : float
        (J − lower_bound) / J (0 when J = lower_bound = 0).
    nodes : int
        Nodes whose bound was evaluated (the root included).
    proven : bool
        False only if the bounds contradict a feasible J beyond rounding (a bug, never expected).
    complete : bool
        The tree was closed (every leaf pruned); False when a node or time limit stopped it.
    stop : str
        Why it stopped: ``"closed"``, ``"node limit"`` or ``"time limit"``.
    time : float
        Wall time [s].
    root_bound : float
        The root's bound (at the starting incumbent).
    """

    best: Local
    lower_bound: float
    gap: float
    nodes: int
    proven: bool
    complete: bool
    stop: str
    time: float
    root_bound: float


@dataclass(order=True)
class _Node:
    bound: float
    order: int
    lo: IntArray = field(compare=False)
    hi: IntArray = field(compare=False)
    local: Local = field(compare=False)
    split: tuple[int, int, bool] | None = field(compare=False)
    yhat: FloatArray = field(compare=False)


def relative_gap(objective: float, lower: float) -> float:
    """(J − L) / J, 0 when J − L ≤ 0 and J = 0."""
    diff = objective - lower
    if objective > 0.0:
        return diff / objective
    return 0.0 if diff <= 0.0 else math.inf


def branch_and_bound(
    chain: Chain,
    incumbent: Local,
    *,
    root: tuple[IntArray, IntArray] | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-12,
    node_limit: int = 20000,
    time_limit: float = 60.0,
    ascent: int = 0,
    ascent_gap: float = 1e-3,
) -> Outcome:
    """Best-bound-first branch and bound from a feasible incumbent (module docstring).

    Parameters
    ----------
    chain : Chain
    incumbent : Local
        A feasible point inside the root (the heuristic's solution).
    root : (lo, hi), optional
        The candidate set (default: every segment, :meth:`Chain.root`).
    rtol, atol : float
        A node is pruned when its bound is ≥ J_inc − max(rtol·J_inc, atol).
    node_limit, time_limit : int, float
        Stop after this many nodes or seconds; the bound then still holds, over the open
        nodes too.
    ascent, ascent_gap : int, float
        Steps of the tangent point (``ascend``) at a node whose relative gap is above
        ``ascent_gap``.
    """
    start = time.perf_counter()
    lo0, hi0 = chain.root() if root is None else chain.propagate(*root)
    best = incumbent
    order = 0
    nodes = 0
    pruned_min = math.inf

    def tolerance() -> float:
        return max(rtol * abs(best.objective), atol)

    def split_of(b: NodeBound, local: Local) -> tuple[int, int, bool] | None:
        """The waypoint to branch on, the split vertex and whether its own side is below."""
        if chain.monotone:
            gain = b.at(local.segments, local.taus) - b.terms
        else:
            gain = b.own_minima(local.segments) - b.terms
        gain = np.where(b.segments != local.segments, gain, -np.inf)
        t = int(np.argmax(gain))
        if not np.isfinite(gain[t]):
            return None
        k, kb = int(local.segments[t]), int(b.segments[t])
        j = (k + kb + 1) // 2
        return t, j, k < kb

    def ascend(b: NodeBound, lo: IntArray, hi: IntArray, steps: int) -> NodeBound:
        """Raise L by moving ŷ towards the QP solution of the bound's own assignment.

        L is concave in ŷ; the QP solution of the assignment that attains L is a point where
        the waypoints that jump have their neighbours follow, so a step towards it (halved
        until L rises) moves ŷ towards the best tangent point. Each QP solution is a feasible
        point of the node, and so a candidate incumbent.
        """
        nonlocal best
        for _ in range(steps):
            target = solve_assignment(chain, b.segments, b.taus)
            if target.objective < best.objective:
                best = target
            improved = False
            alpha = 1.0
            for _ in range(4):
                cand = node_bound(chain, b.yhat + alpha * (target.prefix - b.yhat), lo, hi)
                if cand.value > b.value:
                    b, improved = cand, True
                    break
                alpha *= 0.5
            if not improved:
                break
        return b

    def evaluate(lo: IntArray, hi: IntArray, parent: _Node | None) -> _Node | None:
        nonlocal best, nodes
        nodes += 1
        bound = -math.inf
        local: Local | None = None
        pb: NodeBound | None = None
        if parent is not None:
            bound = parent.bound
            inherits = chain.allows(lo, hi, parent.local.segments)
            if not inherits or parent.yhat is not parent.local.prefix:
                # The parent's tangent point bounds the child too (a smaller set); where it is
                # the inherited local solution's own prefix, the bound below is the same one.
                pb = node_bound(chain, parent.yhat, lo, hi)
                bound = max(bound, pb.value)
            if inherits:
                local = parent.local
            else:
                assert pb is not None
                seg, tau = pb.segments, pb.taus
                if not chain.monotone:
                    keep = (parent.local.segments >= lo) & (parent.local.segments <= hi)
                    seg = np.where(keep, parent.local.segments, seg)
                    tau = np.where(keep, parent.local.taus, tau)
                local = local_search(chain, seg, tau, lo, hi)
        else:
            local = incumbent
        if local.objective < best.objective:
            best = local
        at_local = node_bound(chain, local.prefix, lo, hi)
        b = pb if pb is not None and pb.value > at_local.value else at_local
        gap = relative_gap(best.objective, max(bound, b.value))
        if ascent > 0 and gap > max(rtol, ascent_gap):
            b = ascend(b, lo, hi, ascent)
        bound = max(bound, b.value)
        split = split_of(at_local, local) or split_of(b, local)
        return _Node(bound, 0, lo, hi, local, split, b.yhat)

    rootnode = evaluate(lo0, hi0, None)
    assert rootnode is not None
    root_bound = rootnode.bound
    heap: list[_Node] = [rootnode]
    stop = "closed"
    while heap:
        node = heap[0]
        if node.bound >= best.objective - tolerance():
            break  # every open node is pruned
        if nodes >= node_limit:
            stop = "node limit"
            break
        if time.perf_counter() - start > time_limit:
            stop = "time limit"
            break
        heapq.heappop(heap)
        if node.split is None:
            # Nothing to branch on: the bound is attained by the node's own assignment, so the
            # node's optimum is known to the bound's accuracy; keep its bound as a leaf.
            pruned_min = min(pruned_min, node.bound)
            continue
        t, j, own_below = node.split
        for below in (True, False):
            lo, hi = node.lo.copy(), node.hi.copy()
            if below:
                hi[t] = j - 1
            else:
                lo[t] = j
            lo, hi = chain.propagate(lo, hi)
            if (lo > hi).any():
                continue  # empty: no assignment is monotone there
            child = evaluate(lo, hi, node)
            if child is None:
                continue
            if child.bound >= best.objective - tolerance():
                pruned_min = min(pruned_min, child.bound)
                continue
            order += 1
            child.order = order
            heapq.heappush(heap, child)
    open_min = min((n.bound for n in heap), default=math.inf)
    lower = min(open_min, pruned_min)
    if not math.isfinite(lower):
        lower = root_bound if not heap else open_min
    proven = lower <= best.objective + 1e-12 * max(1.0, abs(best.objective))
    complete = stop == "closed"
    return Outcome(
        best=best,
        lower_bound=min(lower, best.objective) if proven else lower,
        gap=max(relative_gap(best.objective, lower), 0.0)
        if proven
        else relative_gap(best.objective, lower),
        nodes=nodes,
        proven=proven,
        complete=complete,
        stop=stop,
        time=time.perf_counter() - start,
        root_bound=root_bound,
    )
