"""Compiled kernel of the ``banded`` back-end (the ``fast`` extra): one call per QP solve.

The same algorithm as :meth:`formulations.refine.BandedKKT.refine` (which is the numpy path):
the QP of :mod:`formulations.build` assembled directly in the per-waypoint order (y_tx, y_ty,
τ_t), bandwidth 6; primal-dual active-set steps seeded by the last solve's duals, projected
Newton on the τ bounds ended by an exact KKT check, and, with order pairs, the primal
active-set method with the active pairs in the range space. P is in LAPACK's upper band
storage ab[6 + i − j, j] = a[i, j]; the banded Cholesky A = UᵀU (its factor stored by column,
ub[j, 6 + i − j] = u[i, j], so the inner products read contiguous memory), its triangular
solves and P·x are in :mod:`formulations._banded_linalg_numba`. :func:`solve_qp` allocates all
its arrays; :func:`solve_kept` takes the factor of the caller's previous solve
(:func:`~formulations._banded_linalg_numba.factor_state`, owned by that caller, e.g. one
reassignment loop) and recomputes only its columns that changed. Nothing is shared between
calls, and the kernels release the GIL. Importing this module raises ImportError when numba is
missing.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

from formulations._banded_linalg_numba import BAND as _BAND
from formulations._banded_linalg_numba import buffers as _buffers
from formulations._banded_linalg_numba import factor_state
from formulations._banded_linalg_numba import keep as _keep
from formulations._banded_linalg_numba import matvec as _matvec
from formulations._banded_linalg_numba import refactor as _refactor
from formulations._banded_linalg_numba import solve_fixed as _solve_fixed
from formulations._banded_linalg_numba import solve_fixed2 as _solve_fixed2
from formulations._banded_linalg_numba import trisolve as _trisolve
from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder

_KKT_TOL = 1e-10
_INERT = 1e-300
_ON = 1e-12

#: Outcome codes of :func:`solve_qp`.
OK, CAP, FAILED = 0, 1, 2


@numba.njit(cache=True, nogil=True)
def assemble(means, p00, p01, p11, lam, starts, vectors, w, anchor, has_anchor):  # noqa: D103
    # ½xᵀPx + qᵀx + c of the three terms of formulations.build, per-waypoint order.
    h = means.shape[0]
    n = 3 * h
    ab = np.zeros((_BAND + 1, n))
    q = np.zeros(n)
    c = 0.0
    for t in range(h):
        i = 3 * t
        mx, my = means[t, 0], means[t, 1]
        pmx = p00[t] * mx + p01[t] * my
        pmy = p01[t] * mx + p11[t] * my
        l2 = 2.0 * lam[t]
        dx, dy = vectors[t, 0], vectors[t, 1]
        ax, ay = starts[t, 0], starts[t, 1]
        ab[6, i] += 2.0 * p00[t] + l2
        ab[6, i + 1] += 2.0 * p11[t] + l2
        ab[5, i + 1] += 2.0 * p01[t]
        ab[4, i + 2] += -l2 * dx
        ab[5, i + 2] += -l2 * dy
        ab[6, i + 2] += l2 * (dx * dx + dy * dy)
        q[i] += -2.0 * pmx - l2 * ax
        q[i + 1] += -2.0 * pmy - l2 * ay
        q[i + 2] += l2 * (dx * ax + dy * ay)
        c += mx * pmx + my * pmy + lam[t] * (ax * ax + ay * ay)
    w2 = 2.0 * w
    coef = np.array([1.0, -2.0, 1.0])
    for r in range(1, h - 1):
        # Row y_{r-1} − 2y_r + y_{r+1}: the products of its coefficients, per coordinate.
        for a in range(3):
            for b in range(a, 3):
                v = w2 * coef[a] * coef[b]
                off = 3 * (b - a)
                col = 3 * (r - 1 + b)
                ab[6 - off, col] += v
                ab[6 - off, col + 1] += v
    if has_anchor and h >= 2:
        # Row y_0 − 2y_1 + y_2 with y_0 fixed: (−2, 1) on the first two waypoints.
        ab[6, 0] += 4.0 * w2
        ab[6, 1] += 4.0 * w2
        ab[3, 3] += -2.0 * w2
        ab[3, 4] += -2.0 * w2
        ab[6, 3] += w2
        ab[6, 4] += w2
        q[0] += -4.0 * w * anchor[0]
        q[1] += -4.0 * w * anchor[1]
        q[3] += 2.0 * w * anchor[0]
        q[4] += 2.0 * w * anchor[1]
        c += w * (anchor[0] * anchor[0] + anchor[1] * anchor[1])
    return ab, q, c


@numba.njit(cache=True, nogil=True)
def bound_ratio(v, lo, hi, step):
    """The step α at which v + α·step meets a bound, and which (1 lower, 2 upper, 0 none)."""
    if step < 0.0:
        return (v - lo) / -step, 1
    if step > 0.0:
        return (hi - v) / step, 2
    return np.inf, 0


@numba.njit(cache=True, nogil=True)
def _root(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@numba.njit(cache=True, nogil=True)
def _join(parent, i, j):
    a = _root(parent, i)
    b = _root(parent, j)
    if a == b:
        return False
    parent[a] = b
    return True


@numba.njit(cache=True, nogil=True)
def _eqp(ab, ub, inv, q, fixed, value, bs, bu, act, x, nu, tmp):
    """Minimise with ``fixed`` at ``value`` and x[bs[i]] = x[bu[i]] for the active pairs.

    The range-space method on the banded factor ``ub``; returns False when a solve fails.
    """
    if not _solve_fixed(ab, ub, inv, q, fixed, value, x, tmp):
        return False
    n = x.shape[0]
    m = 0
    for i in range(act.shape[0]):
        if act[i]:
            m += 1
    if m == 0:
        return True
    idx = np.empty(m, dtype=np.int64)
    k = 0
    for i in range(act.shape[0]):
        if act[i]:
            idx[k] = i
            k += 1
    z = np.zeros((m, n))
    for k in range(m):
        i = idx[k]
        if not fixed[bu[i]]:
            z[k, bu[i]] = 1.0
        if not fixed[bs[i]]:
            z[k, bs[i]] = -1.0
        _trisolve(ub, inv, z[k])
    s = np.empty((m, m))
    r = np.empty(m)
    for a in range(m):
        ia = idx[a]
        r[a] = x[bs[ia]] - x[bu[ia]]
        for b in range(m):
            s[a, b] = z[b, bu[ia]] - z[b, bs[ia]]
    # Dense Cholesky of the Schur complement (SPD for an independent working set).
    for j in range(m):
        d = s[j, j]
        for k in range(j):
            d -= s[j, k] * s[j, k]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        s[j, j] = d
        for i in range(j + 1, m):
            v = s[i, j]
            for k in range(j):
                v -= s[i, k] * s[j, k]
            s[i, j] = v / d
    for i in range(m):
        v = r[i]
        for k in range(i):
            v -= s[i, k] * r[k]
        r[i] = v / s[i, i]
    for i in range(m - 1, -1, -1):
        v = r[i]
        for k in range(i + 1, m):
            v -= s[k, i] * r[k]
        r[i] = v / s[i, i]
    for k in range(m):
        nu[idx[k]] = r[k]
        for j in range(n):
            x[j] += z[k, j] * r[k]
    for j in range(n):
        if not math.isfinite(x[j]):
            return False
    return True


@numba.njit(cache=True, nogil=True)
def _primal(ab, q, x, tb, lo, hi, inert, ps, pu, wl, wu, wp, use_working, scale, max_iter, kept):
    """Primal active-set method on the τ bounds and order pairs (refine.BandedKKT._primal).

    ``x`` (banded) is the start and is overwritten; returns (code, iterations, kkt, duals).
    """
    n = x.shape[0]
    h = tb.shape[0]
    m = ps.shape[0]
    tau = np.empty(h)
    for t in range(h):
        tau[t] = min(max(x[tb[t]], lo[t]), hi[t])
    for i in range(m):
        if tau[pu[i]] < tau[ps[i]]:
            tau[pu[i]] = tau[ps[i]]
    pinned = np.empty(h, dtype=np.bool_)
    free = np.empty(h, dtype=np.bool_)
    for t in range(h):
        pinned[t] = lo[t] >= hi[t] and not inert[t]
        free[t] = not inert[t] and not pinned[t]
    # The working set: the given one where it holds at the start, else the constraints
    # active there, kept independent (a forest on the τ's and the ground node h).
    holds = use_working
    if holds:
        for t in range(h):
            if wl[t] and free[t] and abs(tau[t] - lo[t]) > _ON:
                holds = False
            if wu[t] and free[t] and abs(tau[t] - hi[t]) > _ON:
                holds = False
        for i in range(m):
            if wp[i] and abs(tau[pu[i]] - tau[ps[i]]) > _ON:
                holds = False
    cand_l = np.empty(h, dtype=np.bool_)
    cand_u = np.empty(h, dtype=np.bool_)
    cand_p = np.empty(m, dtype=np.bool_)
    for t in range(h):
        if holds:
            cand_l[t] = wl[t] and free[t]
            cand_u[t] = wu[t] and free[t] and not cand_l[t]
        else:
            cand_l[t] = free[t] and tau[t] <= lo[t] + _ON
            cand_u[t] = free[t] and tau[t] >= hi[t] - _ON and not cand_l[t]
    for i in range(m):
        cand_p[i] = wp[i] if holds else abs(tau[pu[i]] - tau[ps[i]]) <= _ON
    parent = np.arange(h + 1)
    for t in range(h):
        if not free[t]:
            _join(parent, t, h)
    at_lo = np.zeros(h, dtype=np.bool_)
    at_up = np.zeros(h, dtype=np.bool_)
    on_pair = np.zeros(m, dtype=np.bool_)
    for t in range(h):
        if (cand_l[t] or cand_u[t]) and _join(parent, t, h):
            at_lo[t] = cand_l[t]
            at_up[t] = cand_u[t]
    for i in range(m):
        if cand_p[i]:
            on_pair[i] = _join(parent, ps[i], pu[i])
    for t in range(h):
        if at_lo[t]:
            tau[t] = lo[t]
        elif at_up[t]:
            tau[t] = hi[t]
        x[tb[t]] = tau[t]
    bs = np.empty(m, dtype=np.int64)
    bu = np.empty(m, dtype=np.int64)
    for i in range(m):
        bs[i] = tb[ps[i]]
        bu[i] = tb[pu[i]]
    fixed, tmp, target = _buffers(n)
    ub, inv = kept[0], kept[1]
    value = np.zeros(n)
    grad = np.empty(n)
    nu = np.zeros(m)
    duals = np.zeros(h)
    net = np.empty(h)
    step = np.empty(h)
    group = np.empty(h, dtype=np.int64)
    grounded = np.empty(h + 1, dtype=np.bool_)
    kkt = np.inf
    for it in range(1, max_iter + 1):
        for t in range(h):
            j = tb[t]
            fixed[j] = at_lo[t] or at_up[t] or inert[t] or pinned[t]
            value[j] = hi[t] if at_up[t] else (lo[t] if at_lo[t] or pinned[t] else tau[t])
        if not _refactor(ab, fixed, kept):
            return FAILED, it, np.nan, duals
        for i in range(m):
            nu[i] = 0.0
        if not _eqp(ab, ub, inv, q, fixed, value, bs, bu, on_pair, target, nu, tmp):
            return FAILED, it, np.nan, duals
        for t in range(h):
            step[t] = target[tb[t]] - tau[t]
        # Groups tied by the active pairs; a grounded group (one τ fixed) cannot move.
        any_pair = False
        for i in range(m):
            any_pair = any_pair or on_pair[i]
        if any_pair:
            for t in range(h):
                parent[t] = t
            for i in range(m):
                if on_pair[i]:
                    _join(parent, ps[i], pu[i])
            for t in range(h + 1):
                grounded[t] = False
            for t in range(h):
                group[t] = _root(parent, t)
                if fixed[tb[t]]:
                    grounded[group[t]] = True
        else:
            for t in range(h):
                group[t] = t
                grounded[t] = False
        best = np.inf
        kind = 0
        which = -1
        for t in range(h):
            if fixed[tb[t]] or grounded[group[t]]:
                continue
            r, side = bound_ratio(tau[t], lo[t], hi[t], step[t])
            if r < best:
                best, kind, which = r, side, t
        for i in range(m):
            # A pair within a group, or between two fixed groups, is implied: it cannot block.
            gs, gu = group[ps[i]], group[pu[i]]
            if on_pair[i] or gs == gu or (grounded[gs] and grounded[gu]):
                continue
            rate = step[pu[i]] - step[ps[i]]
            if rate < 0.0:
                r = (tau[pu[i]] - tau[ps[i]]) / -rate
                if r < best:
                    best, kind, which = r, 3, i
        alpha = min(1.0, max(0.0, best))
        for j in range(n):
            x[j] = x[j] + alpha * (target[j] - x[j])
        for t in range(h):
            tau[t] = x[tb[t]]
        if alpha < 1.0:
            if kind == 3:
                on_pair[which] = True
                tau[pu[which]] = tau[ps[which]]
            elif kind == 1:
                at_lo[which] = True
                tau[which] = lo[which]
            else:
                at_up[which] = True
                tau[which] = hi[which]
            for t in range(h):
                x[tb[t]] = tau[t]
            continue
        _matvec(ab, x, grad)
        for t in range(h):
            net[t] = grad[tb[t]] + q[tb[t]]
        for i in range(m):
            if on_pair[i]:
                net[pu[i]] -= nu[i]
                net[ps[i]] += nu[i]
        worst = 0.0
        worst_p = 0.0
        jb = -1
        jp = -1
        for t in range(h):
            duals[t] = -net[t] if at_lo[t] or at_up[t] else 0.0
            wrong = -net[t] if at_lo[t] else (net[t] if at_up[t] else 0.0)
            if wrong > worst:
                worst, jb = wrong, t
        for i in range(m):
            if on_pair[i] and -nu[i] > worst_p:
                worst_p, jp = -nu[i], i
        kkt = max(worst, worst_p) / scale
        if kkt <= _KKT_TOL:
            for t in range(h):
                tau[t] = min(max(tau[t], lo[t]), hi[t])
            for i in range(m):
                if tau[pu[i]] < tau[ps[i]]:
                    tau[pu[i]] = tau[ps[i]]
            for t in range(h):
                x[tb[t]] = tau[t]
            wl[:] = at_lo
            wu[:] = at_up
            wp[:] = on_pair
            return OK, it, kkt, duals
        if worst_p > worst:
            on_pair[jp] = False
        else:
            at_lo[jb] = False
            at_up[jb] = False
    wl[:] = at_lo
    wu[:] = at_up
    wp[:] = on_pair
    return CAP, max_iter, kkt, duals


@numba.njit(cache=True, nogil=True)
def _objective(ab, q, x, px):
    _matvec(ab, x, px)
    j = 0.0
    for i in range(x.shape[0]):
        j += x[i] * (0.5 * px[i] + q[i])
    return j


@numba.njit(cache=True, nogil=True)
def _newton(ab, q, x, tb, lo, hi, inert, scale, max_iter, wl, wu, kept):
    """Projected Newton on the τ bounds (refine.BandedKKT._newton); ``x`` is overwritten.

    Returns (code, iterations, kkt, duals); wl, wu receive the binding set at the end.
    """
    n = x.shape[0]
    h = tb.shape[0]
    free = np.empty(h, dtype=np.bool_)
    dt = np.empty(h)
    tau = np.empty(h)
    for t in range(h):
        pinned = lo[t] >= hi[t] and not inert[t]
        free[t] = not inert[t] and not pinned
        dt[t] = 1.0 if inert[t] else ab[6, tb[t]]
        tau[t] = lo[t] if pinned else min(max(x[tb[t]], lo[t]), hi[t])
        x[tb[t]] = tau[t]
    px = np.empty(n)
    g = np.empty(n)
    j = _objective(ab, q, x, px)
    for i in range(n):
        g[i] = px[i] + q[i]
    fixed, tmp, target = _buffers(n)
    ub, inv = kept[0], kept[1]
    snap = np.zeros(n)
    cur = np.zeros(n)
    cand = np.empty(n)
    step = np.empty(n)
    xn = np.empty(n)
    gn = np.empty(n)
    duals = np.zeros(h)
    kkt = np.inf
    for it in range(1, max_iter + 1):
        eps = 0.0
        for t in range(h):
            if free[t]:
                v = tau[t] - g[tb[t]] / dt[t]
                v = min(max(v, lo[t]), hi[t])
                eps = max(eps, abs(tau[t] - v))
        eps = min(eps, 1e-2)
        same_snap = True
        for t in range(h):
            gt = g[tb[t]]
            wl[t] = free[t] and tau[t] <= lo[t] + eps and gt > 0.0
            wu[t] = free[t] and tau[t] >= hi[t] - eps and gt < 0.0
            k = tb[t]
            fixed[k] = wl[t] or wu[t] or not free[t]
            snap[k] = lo[t] if wl[t] else (hi[t] if wu[t] else tau[t])
            cur[k] = tau[t]
            if snap[k] != cur[k]:
                same_snap = False
        if not _refactor(ab, fixed, kept):
            return FAILED, it, np.nan, duals
        # The candidate (binding τ's at their bounds) and, unless the two coincide, the step's
        # target (them kept where they are) in one pass of the solves.
        if same_snap:
            ok, ok_target = _solve_fixed(ab, ub, inv, q, fixed, snap, cand, tmp), True
        else:
            ok, ok_target = _solve_fixed2(ab, ub, inv, q, fixed, snap, cand, cur, target, tmp)
        if not ok:
            return FAILED, it, np.nan, duals
        _matvec(ab, cand, gn)
        kkt = 0.0
        for t in range(h):
            k = tb[t]
            gk = gn[k] + q[k]
            if not fixed[k]:
                kkt = max(kkt, lo[t] - cand[k], cand[k] - hi[t])
            if wl[t]:
                kkt = max(kkt, -gk / scale)
            elif wu[t]:
                kkt = max(kkt, gk / scale)
        if kkt <= _KKT_TOL:
            for i in range(n):
                x[i] = cand[i]
            for t in range(h):
                k = tb[t]
                x[k] = min(max(x[k], lo[t]), hi[t])
                duals[t] = -(gn[k] + q[k]) if wl[t] or wu[t] else 0.0
            return OK, it, kkt, duals
        if same_snap:
            for i in range(n):
                target[i] = cand[i]
        elif not ok_target:
            return FAILED, it, np.nan, duals
        for i in range(n):
            step[i] = target[i] - x[i]
        for t in range(h):
            if wl[t] or wu[t]:
                step[tb[t]] = -g[tb[t]] / dt[t]
        alpha = 1.0
        jn = j
        while True:
            for i in range(n):
                xn[i] = x[i] + alpha * step[i]
            for t in range(h):
                k = tb[t]
                xn[k] = min(max(xn[k], lo[t]), hi[t]) if free[t] else tau[t]
            jn = _objective(ab, q, xn, px)
            decrease = 0.0
            for i in range(n):
                decrease += g[i] * (x[i] - xn[i])
            if jn <= j - 1e-4 * decrease or alpha < 1e-12:
                break
            alpha *= 0.5
        j = jn
        for i in range(n):
            x[i] = xn[i]
            g[i] = px[i] + q[i]
        for t in range(h):
            tau[t] = x[tb[t]]
    return CAP, max_iter, kkt, duals


@numba.njit(cache=True, nogil=True)
def solve_qp(  # noqa: D103
    means, p00, p01, p11, lam, starts, vectors, w, anchor, has_anchor,
    x0, lo, hi, ps, pu, duals0, use_duals, wl, wu, wp, use_working, pdas_iter, primal_iter,
):  # fmt: skip
    # Returns (x original order, code, iterations, kkt, duals, objective ½xᵀPx + qᵀx + c,
    # whether the primal method ran); wl, wu, wp receive the final working set.
    return solve_kept(
        means, p00, p01, p11, lam, starts, vectors, w, anchor, has_anchor, x0, lo, hi, ps, pu,
        duals0, use_duals, wl, wu, wp, use_working, pdas_iter, primal_iter,
        factor_state(3 * means.shape[0]),
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def solve_kept(  # noqa: D103
    means, p00, p01, p11, lam, starts, vectors, w, anchor, has_anchor, x0, lo, hi, ps, pu,
    duals0, use_duals, wl, wu, wp, use_working, pdas_iter, primal_iter, kept,
):  # fmt: skip
    # solve_qp with a factor kept from the caller's last solve (factor_state): its columns
    # that still hold are not recomputed (the same floats as a new factor); it then holds this
    # solve's last factor.
    ab, q, const = assemble(means, p00, p01, p11, lam, starts, vectors, w, anchor, has_anchor)
    _keep(ab, kept)
    h = means.shape[0]
    n = 3 * h
    tb = np.empty(h, dtype=np.int64)
    xb = np.empty(n)
    for t in range(h):
        tb[t] = 3 * t + 2
        xb[3 * t] = x0[2 * t]
        xb[3 * t + 1] = x0[2 * t + 1]
        xb[3 * t + 2] = x0[2 * h + t]
    scale = 1.0
    for j in range(n):
        scale = max(scale, abs(q[j]))
        for o in range(_BAND + 1):
            scale = max(scale, abs(ab[o, j]))
    inert = np.empty(h, dtype=np.bool_)
    pinned = np.empty(h, dtype=np.bool_)
    tau = np.empty(h)
    lam_ = np.zeros(h)
    grad = np.empty(n)
    for t in range(h):
        inert[t] = ab[6, tb[t]] <= _INERT
        pinned[t] = lo[t] >= hi[t] and not inert[t]
        tau[t] = min(max(xb[tb[t]], lo[t]), hi[t])
    m = ps.shape[0]
    code = FAILED
    iters = 0
    kkt = np.nan
    duals = np.zeros(h)
    primal = False
    if m > 0 and (use_working or not use_duals):
        # With order pairs: the primal method from the start made feasible (refine's rule).
        primal = True
    else:
        converged = False
        if use_duals:
            # Primal-dual steps seeded by the last solve's duals (its active set first).
            for t in range(h):
                lam_[t] = 0.0 if inert[t] else duals0[t]
            fixed, tmp, x = _buffers(n)
            ub, inv = kept[0], kept[1]
            value = np.zeros(n)
            for it in range(1, pdas_iter + 1):
                iters = it
                for t in range(h):
                    wu[t] = tau[t] + lam_[t] > hi[t] and not inert[t] and not pinned[t]
                    wl[t] = tau[t] + lam_[t] < lo[t] and not inert[t] and not pinned[t]
                    j = tb[t]
                    fixed[j] = wu[t] or wl[t] or inert[t] or pinned[t]
                    value[j] = hi[t] if wu[t] else (tau[t] if inert[t] else lo[t])
                if not _refactor(ab, fixed, kept):
                    return x0.copy(), FAILED, it, np.nan, duals, np.nan, False
                if not _solve_fixed(ab, ub, inv, q, fixed, value, x, tmp):
                    return x0.copy(), FAILED, it, np.nan, duals, np.nan, False
                _matvec(ab, x, grad)
                kkt = 0.0
                for t in range(h):
                    tau[t] = x[tb[t]]
                    g = grad[tb[t]] + q[tb[t]]
                    lam_[t] = -g if fixed[tb[t]] and not inert[t] else 0.0
                    if not fixed[tb[t]]:
                        kkt = max(kkt, lo[t] - tau[t], tau[t] - hi[t])
                    if wu[t]:
                        kkt = max(kkt, -lam_[t] / scale)
                    elif wl[t]:
                        kkt = max(kkt, lam_[t] / scale)
                if kkt <= _KKT_TOL:
                    converged = True
                    for t in range(h):
                        tau[t] = min(max(tau[t], lo[t]), hi[t])
                        x[tb[t]] = tau[t]
                        duals[t] = lam_[t]
                    xb = x
                    code = OK
                    break
        if not converged:
            # Projected Newton from the guess (xb is still the start point).
            code, extra, kkt, duals = _newton(
                ab, q, xb, tb, lo, hi, inert, scale, primal_iter, wl, wu, kept
            )
            iters += extra
        for i in range(m):
            wp[i] = False
        if code == OK:
            for i in range(m):
                if xb[tb[pu[i]]] - xb[tb[ps[i]]] < -_ON:
                    primal = True
            use_working = False
    if primal:
        code, extra, kkt, duals = _primal(
            ab,
            q,
            xb,
            tb,
            lo,
            hi,
            inert,
            ps,
            pu,
            wl,
            wu,
            wp,
            use_working,
            scale,
            primal_iter,
            kept,
        )
        iters += extra
    out = np.empty(n)
    for t in range(h):
        out[2 * t] = xb[3 * t]
        out[2 * t + 1] = xb[3 * t + 1]
        out[2 * h + t] = xb[3 * t + 2]
    _matvec(ab, xb, grad)
    obj = const
    for j in range(n):
        obj += xb[j] * (0.5 * grad[j] + q[j])
    return out, code, iters, kkt, duals, obj, primal


def warm_up() -> Any:
    """Compile the kernel on a tiny problem (the first call otherwise pays for it)."""
    h = 3
    z = np.zeros((h, 2))
    one = np.ones(h)
    vec = np.tile([1.0, 0.0], (h, 1))
    e = np.zeros(0, dtype=np.int64)
    b = np.zeros(h, dtype=np.bool_)
    return solve_qp(
        z, one, 0 * one, one, one, z, vec, 1.0, np.zeros(2), True, np.zeros(3 * h),
        0 * one, one, e, e, 0 * one, False, b, b.copy(), np.zeros(0, np.bool_), False, 10, 50,
    )  # fmt: skip
