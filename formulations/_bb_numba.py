"""Compiled twin of the monotone dynamic program of :mod:`formulations.bb_bound`.

The same recursion and the same arithmetic as :func:`formulations.bb_bound.monotone_minimum`
(the numpy version, which stays the reference and the fallback), in scalar loops: one stage is
a pass over the pieces of the previous one, so the program costs O(H·pieces) with no numpy
call per stage. Importing this module raises ImportError when numba is missing.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from formulations._banded_numba import bound_ratio
from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder


@numba.njit(cache=True)
def _least(a: float, b: float, r: float, q: float, u: float) -> tuple[float, float]:
    """Smallest least point of r + q·(τ − u)² (q ≥ 0) on [a, b], and the value there."""
    v = min(max(u, a), b) if q > 0.0 else a
    return v, r + q * (v - u) ** 2


@numba.njit(cache=True)
def _least_tau(a: float, b: float, q1: float, q2: float) -> float:
    """Smallest least point of q1·τ + q2·τ² (q2 ≥ 0) on [a, b]."""
    if q2 > 0.0:
        v = -q1 / (2.0 * q2)
    elif q1 < 0.0:
        v = b
    else:
        v = a
    return min(max(v, a), b)


@numba.njit(cache=True, inline="always")
def _emit(t, m, seg, lo, hi, r0, r1, r2, point, sseg, sa, sb, s0, s1, s2):
    """Append a piece to stage t (merged into the last one when it continues it); −1: full."""
    if m < 0 or not (hi > lo or point):
        return m
    if (
        m > 0
        and sseg[t, m - 1] == seg
        and s0[t, m - 1] == r0
        and s1[t, m - 1] == r1
        and s2[t, m - 1] == r2
    ):
        sb[t, m - 1] = hi
        return m
    if m >= sseg.shape[1]:
        return -1
    sseg[t, m] = seg
    sa[t, m] = lo
    sb[t, m] = hi
    s0[t, m] = r0
    s1[t, m] = r1
    s2[t, m] = r2
    return m + 1


@numba.njit(cache=True)
def monotone_dp(cr, cq, cu, lo, hi, first_seg, first_tau):
    """Least Σ_t q_t(σ_t) over monotone σ on the allowed segments; see the numpy version.

    The terms in vertex form r + q·(τ − u)² (``cr``, ``cq``, ``cu``, each (H, K)), and so the
    pieces (rows s0, s1, s2 of a stage: r, q, u). Returns (status, value, segments, taus);
    status 1 means a stage outgrew its buffer (the caller then runs the numpy version).
    """
    h, k = cr.shape
    cap = 4 * k + 8 * h + 16
    sseg = np.empty((h, cap), dtype=np.int64)
    sa = np.empty((h, cap))
    sb = np.empty((h, cap))
    s0 = np.empty((h, cap))
    s1 = np.empty((h, cap))
    s2 = np.empty((h, cap))
    count = np.zeros(h, dtype=np.int64)
    segments = np.zeros(h, dtype=np.int64)
    taus = np.zeros(h)
    m = 0
    for kk in range(lo[0], hi[0] + 1):
        sseg[0, m] = kk
        sa[0, m] = first_tau if kk == first_seg else 0.0
        sb[0, m] = 1.0
        s0[0, m] = cr[0, kk]
        s1[0, m] = cq[0, kk]
        s2[0, m] = cu[0, kk]
        m += 1
    count[0] = m
    for t in range(1, h):
        m = 0
        prev = math.inf
        cut = lo[t]
        for i in range(count[t - 1]):
            seg = sseg[t - 1, i]
            a = sa[t - 1, i]
            b = sb[t - 1, i]
            pr = s0[t - 1, i]
            pq = s1[t - 1, i]
            pu = s2[t - 1, i]
            v, mv = _least(a, b, pr, pq, pu)
            # Parts: [a, x] the constant prev, [x, v] the piece, [v, b] the constant q(v).
            if mv < prev:
                x = a
                record = prev if prev < math.inf else 0.0
                if prev < math.inf and pr + pq * (a - pu) ** 2 > prev:
                    x = min(max(pu - math.sqrt(max(prev - pr, 0.0) / pq), a), v)
                prev = mv
                if seg < cut:
                    continue
                m = _emit(t, m, seg, a, x, record, 0.0, 0.0, False, sseg, sa, sb, s0, s1, s2)
                m = _emit(t, m, seg, x, v, pr, pq, pu, False, sseg, sa, sb, s0, s1, s2)
                m = _emit(t, m, seg, v, b, mv, 0.0, 0.0, a == b, sseg, sa, sb, s0, s1, s2)
            else:
                if seg < cut:
                    continue
                m = _emit(t, m, seg, a, b, prev, 0.0, 0.0, a == b, sseg, sa, sb, s0, s1, s2)
            if m < 0:
                return 1, 0.0, segments, taus
        for kk in range(max(hi[t - 1] + 1, cut), hi[t] + 1):
            if m >= cap:
                return 1, 0.0, segments, taus
            sseg[t, m] = kk
            sa[t, m] = 0.0
            sb[t, m] = 1.0
            s0[t, m] = prev
            s1[t, m] = 0.0
            s2[t, m] = 0.0
            m += 1
        for i in range(m):
            kk = sseg[t, i]
            r, q, u = s0[t, i], s1[t, i], s2[t, i]
            q2, u2 = cq[t, kk], cu[t, kk]
            qs = q + q2
            if qs > 0.0:
                s0[t, i] = r + cr[t, kk] + (q * q2 / qs) * (u - u2) ** 2
                if q == 0.0:
                    s2[t, i] = u2
                elif q2 != 0.0:
                    s2[t, i] = (q * u + q2 * u2) / qs
            else:
                s0[t, i] = r + cr[t, kk]
            s1[t, i] = qs
        count[t] = m
    best = math.inf
    arg = 0
    argv = 0.0
    for i in range(count[h - 1]):
        v, mv = _least(sa[h - 1, i], sb[h - 1, i], s0[h - 1, i], s1[h - 1, i], s2[h - 1, i])
        if mv < best:
            best, arg, argv = mv, i, v
    segments[h - 1] = sseg[h - 1, arg]
    taus[h - 1] = argv
    for t in range(h - 2, -1, -1):
        kn = segments[t + 1]
        tn = taus[t + 1]
        low = math.inf
        for i in range(count[t]):
            seg = sseg[t, i]
            if seg > kn:
                break
            a = sa[t, i]
            b = sb[t, i]
            if seg == kn:
                if a > tn:
                    break
                b = min(b, tn)
            v, mv = _least(a, b, s0[t, i], s1[t, i], s2[t, i])
            if mv < low:
                low, segments[t], taus[t] = mv, seg, v
    return 0, best, segments, taus


@numba.njit(cache=True)
def active_set(quad, lin, lower, upper, links, start, max_iter):
    """The primal active-set QP of :func:`formulations.bb_local._active_set`, compiled.

    The same working set (runs of linked variables, free or pinned at one bound), the same
    steps, multipliers and ratio test, in scalar loops. Returns (x, iterations).
    """
    n = lin.shape[0]
    x = np.empty(n)
    for i in range(n):
        x[i] = min(max(start[i], lower[i]), upper[i])
    tol = 1e-12
    if n == 0:
        return x, 0
    head = np.ones(n, dtype=np.bool_)
    for i in range(1, n):
        head[i] = not (links[i - 1] and abs(x[i] - x[i - 1]) <= tol)
    run = np.empty(n, dtype=np.int64)
    pin = np.zeros(n, dtype=np.int64)
    scale = 1.0
    for i in range(n):
        scale = max(scale, abs(lin[i]))
        for j in range(n):
            scale = max(scale, abs(quad[i, j]))
    # Initial pins: a run touching a bound is pinned there.
    i = 0
    while i < n:
        j = i + 1
        while j < n and not head[j]:
            j += 1
        p = 0
        for m in range(i, j):
            if x[m] <= lower[m] + tol:
                p = -1
                break
        if p == 0:
            for m in range(i, j):
                if x[m] >= upper[m] - tol:
                    p = 1
                    break
        for m in range(i, j):
            pin[m] = p
        i = j
    base = np.empty(n)
    target = np.empty(n)
    step = np.empty(n)
    grad = np.empty(n)
    label = np.empty(n, dtype=np.int64)
    first = np.empty(n, dtype=np.int64)
    last = np.empty(n, dtype=np.int64)
    it = 0
    for it in range(1, max_iter + 1):
        nrun = 0
        for i in range(n):
            if head[i]:
                first[nrun] = i
                nrun += 1
            run[i] = nrun - 1
        for r in range(nrun):
            last[r] = first[r + 1] - 1 if r + 1 < nrun else n - 1
        nfree = 0
        for i in range(n):
            base[i] = lower[i] if pin[i] < 0 else (upper[i] if pin[i] > 0 else 0.0)
            if pin[i] == 0:
                if head[i] or nfree == 0:
                    nfree += 1
                label[i] = nfree - 1
            else:
                label[i] = -1
        for i in range(n):
            target[i] = base[i]
        if nfree > 0:
            red = np.zeros((nfree, nfree))
            rhs = np.zeros(nfree)
            for i in range(n):
                if label[i] < 0:
                    continue
                acc = lin[i]
                for j in range(n):
                    acc += quad[i, j] * base[j]
                rhs[label[i]] -= acc
                for j in range(n):
                    if label[j] >= 0:
                        red[label[i], label[j]] += quad[i, j]
            u = np.linalg.solve(red, rhs)
            for i in range(n):
                if label[i] >= 0:
                    target[i] = u[label[i]]
        big = 0.0
        xmax = 1.0
        for i in range(n):
            step[i] = target[i] - x[i]
            big = max(big, abs(step[i]))
            xmax = max(xmax, abs(x[i]))
        if big <= tol * xmax:
            for i in range(n):
                x[i] = target[i]
            for i in range(n):
                acc = lin[i]
                for j in range(n):
                    acc += quad[i, j] * x[j]
                grad[i] = acc
            worst = -tol * scale
            where = -1
            for r in range(nrun):
                a, b = first[r], last[r]
                if pin[a] < 0:
                    acc = 0.0
                    for m in range(b, a - 1, -1):  # suffix sums: m = a is the bound's
                        acc += grad[m]
                        if acc < worst:
                            worst, where = acc, m
                else:
                    acc = 0.0
                    for m in range(a, b + 1):  # −prefix sums: m = b is the upper bound's
                        acc += grad[m]
                        if m == b and pin[a] == 0:
                            break
                        if -acc < worst:
                            worst, where = -acc, m
            if where < 0:
                for i in range(n):
                    x[i] = min(max(x[i], lower[i]), upper[i])
                return x, it
            j = where
            r = run[j]
            a, b = first[r], last[r]
            if pin[j] < 0:
                if j == a:
                    for m in range(a, b + 1):
                        pin[m] = 0
                else:
                    head[j] = True
                    for m in range(j, b + 1):
                        pin[m] = 0
            elif pin[j] > 0 and j == b:
                for m in range(a, b + 1):
                    pin[m] = 0
            else:
                head[j + 1] = True
                for m in range(a, j + 1):
                    pin[m] = 0
            continue
        alpha = 1.0
        kind = 0  # 1 lower, 2 upper, 3 link
        at = -1
        for i in range(n):
            if pin[i] != 0:
                continue
            ratio, side = bound_ratio(x[i], lower[i], upper[i], step[i])
            if ratio < alpha:
                alpha, kind, at = ratio, side, i
        for i in range(n - 1):
            closing = step[i + 1] - step[i]
            if links[i] and head[i + 1] and closing < 0.0:
                ratio = max(x[i + 1] - x[i], 0.0) / -closing
                if ratio < alpha:
                    alpha, kind, at = ratio, 3, i
        alpha = max(alpha, 0.0)
        for i in range(n):
            x[i] = min(max(x[i] + alpha * step[i], lower[i]), upper[i])
        if kind == 3:
            r = run[at]
            p = pin[at] if pin[at] != 0 else pin[at + 1]
            head[at + 1] = False
            for m in range(first[r], last[run[at + 1]] + 1):
                pin[m] = p
        elif kind > 0:
            r = run[at]
            for m in range(first[r], last[r] + 1):
                pin[m] = -1 if kind == 1 else 1
    for i in range(n):
        x[i] = min(max(x[i], lower[i]), upper[i])
    return x, it


@numba.njit(cache=True)
def nearest_allowed(points, starts, vectors, lo, hi):
    """Nearest point of each waypoint's allowed segments lo_t..hi_t: (segments, taus).

    Ties go to the smallest segment (the first met), as the numpy version's argmin.
    """
    h = points.shape[0]
    segments = np.empty(h, dtype=np.int64)
    taus = np.empty(h)
    for t in range(h):
        best = math.inf
        px, py = points[t, 0], points[t, 1]
        for k in range(lo[t], hi[t] + 1):
            dx, dy = vectors[k, 0], vectors[k, 1]
            ex, ey = px - starts[k, 0], py - starts[k, 1]
            tau = min(max((ex * dx + ey * dy) / (dx * dx + dy * dy), 0.0), 1.0)
            rx, ry = ex - tau * dx, ey - tau * dy
            d2 = rx * rx + ry * ry
            if d2 < best:
                best, segments[t], taus[t] = d2, k, tau
    return segments, taus


@numba.njit(cache=True)
def allowed_minima(centres, weights, starts, vectors, lo, hi):
    """Least (g − c_t)ᵀW_t(g − c_t) over g on the segments lo_t..hi_t, per waypoint.

    Returns (segments, taus, values): the minimiser (smallest segment on ties) and the value,
    computed as the quadratic form of the residual, as the numpy version.
    """
    h = centres.shape[0]
    segments = np.empty(h, dtype=np.int64)
    taus = np.empty(h)
    values = np.empty(h)
    for t in range(h):
        w00, w01, w11 = weights[t, 0], weights[t, 1], weights[t, 2]
        cx, cy = centres[t, 0], centres[t, 1]
        best = math.inf
        for k in range(lo[t], hi[t] + 1):
            dx, dy = vectors[k, 0], vectors[k, 1]
            ex, ey = starts[k, 0] - cx, starts[k, 1] - cy
            wdx = w00 * dx + w01 * dy
            wdy = w01 * dx + w11 * dy
            c2 = dx * wdx + dy * wdy
            c1 = 2.0 * (ex * wdx + ey * wdy)
            tau = _least_tau(0.0, 1.0, c1, c2)
            rx = starts[k, 0] + tau * dx - cx
            ry = starts[k, 1] + tau * dy - cy
            v = w00 * rx * rx + 2.0 * w01 * rx * ry + w11 * ry * ry
            if v < best:
                best, segments[t], taus[t] = v, k, tau
        values[t] = best
    return segments, taus, values
