"""Local solutions of branch and bound: the exact QP with the assignment fixed, and the loop.

:func:`solve_assignment` (y eliminated, an active set on the τ's), the restricted reassignment
and :func:`local_search`, each a feasible point of a node. The bound lives in
:mod:`formulations.bb_bound`, the tree in :mod:`formulations.branch_bound`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from formulations.bb_bound import Chain, kernels, monotone_minimum
from formulations.monotone import vertex_quadratics

__all__ = ["Local", "local_search", "solve_assignment"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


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
    kernel = kernels()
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
        coef = vertex_quadratics(weights, prefix, chain.starts, chain.vectors)
        _, segments, taus = monotone_minimum(coef, lo, hi, (chain.first_segment, chain.first_tau))
        return segments, taus
    kernel = kernels()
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
