"""Compiled step QP of the convex turn-radius mode (the ``fast`` extra): one call per step.

min ½xᵀPx + qᵀx subject to A·x ≤ b and the one-variable rows c_k·x_{i_k} ≤ d_k (the trust box,
τ's bounds, on the normal matrix's diagonal) by a primal-dual interior point (Mehrotra's
predictor and corrector, infeasible start), the variables in the per-waypoint order
(y_tx, y_ty, τ_t) where P + AᵀWA is nearly banded. Each τ that couples to its y_t alone is
eliminated first (a Schur complement on the y's); the rest is factored in the row envelope of
its lower triangle (row i from its least column on, packed; a dropped point's box row spans its
run, not the whole band), and the triangular solves are written out here. The patterns' plan
(structure, where each product goes) is handed back for the next call, which keeps it while
the patterns are the same (:func:`linearised_step_boxed` keeps it in its caller's box instead,
a typed list of one made by :func:`plan_box`: the plan is not boxed into Python objects on
every return); a call may start from the duals of the step before (a warm start); duals that
prove the step infeasible end it so. Every call allocates its own work arrays and reads the
plan only, or writes its caller's own box (nothing shared; the GIL is released). Importing
this module raises ImportError when numba is missing.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
from numba.typed import List

from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder

#: Outcome codes of :func:`solve_step` (INFEASIBLE: with a checked certificate).
OK, CAP, FAILED, INFEASIBLE = 0, 1, 2, 3

_STEP_TO_BOUNDARY = 0.99
_REGULARISATION = 1e-12
# A factorisation lost to rounding ends the solve as solved within this multiple of tol.
_NEAR = 100.0
# ... or when the residuals grow this much over the best iterate's, which is returned.
_STALL = 100.0
# The largest diagonal shift (relative) tried before the solve gives up.
_MAX_SHIFT = 1e-5
# From this iteration on, a solve not yet done looks for a certificate of infeasibility in its
# duals (a step whose rows the trust region cannot meet; they grow without bound), with this
# margin relative to the sums' magnitudes.
_CERTIFY_FROM = 8
_CERTIFY_MARGIN = 1e-9


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _leaves(pp: Any, pi: Any, ap: Any, ai: Any, candidate: Any) -> Any:
    # The candidates (τ's) none of whose neighbours in P + AᵀA is a candidate: each is
    # eliminated on its own before the Cholesky (a Schur complement on its neighbours).
    leaf = candidate.copy()
    for r in range(pp.shape[0] - 1):
        if candidate[r]:
            for p in range(pp[r], pp[r + 1]):
                if pi[p] != r and candidate[pi[p]]:
                    leaf[r] = False
    for r in range(ap.shape[0] - 1):
        for p in range(ap[r], ap[r + 1]):
            if candidate[ai[p]]:
                for k in range(ap[r], ap[r + 1]):
                    if ai[k] != ai[p] and candidate[ai[k]]:
                        leaf[ai[p]] = False
    return leaf


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _add(nbr: Any, lptr: Any, lcnt: Any, leaf: int, j: int) -> None:
    # j among the neighbours of a leaf (once).
    for e in range(lptr[leaf], lptr[leaf] + lcnt[leaf]):
        if nbr[e] == j:
            return
    nbr[lptr[leaf] + lcnt[leaf]] = j
    lcnt[leaf] += 1


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _structure(pp: Any, pi: Any, ap: Any, ai: Any, leaf: Any) -> Any:
    # Where P + AᵀWA lives: the kept variables' envelope (the Schur complement on them, row i
    # of the reduced order from its least column first[i] on, packed from ptr[i]), then each
    # leaf's diagonal (at E + its index), then its couplings to its neighbours (at C + e,
    # e in lptr[l]..lptr[l] + lcnt[l], neighbour nbr[e] in the reduced order).
    n, m = pp.shape[0] - 1, ap.shape[0] - 1
    pos = np.empty(n, dtype=np.int64)
    nk = nl = 0
    for i in range(n):
        if leaf[i]:
            pos[i] = nl
            nl += 1
        else:
            pos[i] = nk
            nk += 1
    var = np.empty(n, dtype=np.int64)  # the kept variables, then the leaves
    for i in range(n):
        var[pos[i] + (nk if leaf[i] else 0)] = i
    lptr = np.zeros(nl + 1, dtype=np.int64)
    for i in range(n):
        if leaf[i]:
            lptr[pos[i] + 1] += pp[i + 1] - pp[i]
    for r in range(m):
        for p in range(ap[r], ap[r + 1]):
            if leaf[ai[p]]:
                lptr[pos[ai[p]] + 1] += ap[r + 1] - ap[r]
    for j in range(nl):
        lptr[j + 1] += lptr[j]
    nbr, lcnt = np.empty(lptr[nl], dtype=np.int64), np.zeros(nl, dtype=np.int64)
    for i in range(n):
        if leaf[i]:
            for p in range(pp[i], pp[i + 1]):
                if pi[p] != i:
                    _add(nbr, lptr, lcnt, pos[i], pos[pi[p]])
    for r in range(m):
        for p in range(ap[r], ap[r + 1]):
            if leaf[ai[p]]:
                for k in range(ap[r], ap[r + 1]):
                    if ai[k] != ai[p]:
                        _add(nbr, lptr, lcnt, pos[ai[p]], pos[ai[k]])
    first = np.arange(nk)
    for i in range(n):
        if not leaf[i]:
            for p in range(pp[i], pp[i + 1]):
                if not leaf[pi[p]]:
                    first[pos[i]] = min(first[pos[i]], pos[pi[p]])
    for r in range(m):
        low = nk
        for p in range(ap[r], ap[r + 1]):
            if not leaf[ai[p]]:
                low = min(low, pos[ai[p]])
        for p in range(ap[r], ap[r + 1]):
            if not leaf[ai[p]]:
                first[pos[ai[p]]] = min(first[pos[ai[p]]], low)
    for j in range(nl):
        low = nk
        for e in range(lptr[j], lptr[j] + lcnt[j]):
            low = min(low, nbr[e])
        for e in range(lptr[j], lptr[j] + lcnt[j]):
            first[nbr[e]] = min(first[nbr[e]], low)
    ptr = np.zeros(nk + 1, dtype=np.int64)
    for i in range(nk):
        ptr[i + 1] = ptr[i] + i - first[i] + 1
    diag_at, coupling_at = ptr[nk], ptr[nk] + nl
    return pos, leaf, var, first, ptr, nbr, lptr, lcnt, diag_at, coupling_at, coupling_at + lptr[nl]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _positions(st: Any, rows: Any, cols: Any) -> Any:
    # Where each entry (rows[e], cols[e]) = (cols[e], rows[e]) of P + AᵀWA is kept (original
    # indices; never two leaves).
    pos, leaf, _, first, ptr, nbr, lptr, lcnt, diag_at, coupling_at, _ = st
    out = np.empty(rows.shape[0], dtype=np.int64)
    for e in range(rows.shape[0]):
        i, j = rows[e], cols[e]
        if leaf[j]:
            i, j = j, i
        if not leaf[i]:
            a, b = max(pos[i], pos[j]), min(pos[i], pos[j])
            out[e] = ptr[a] - first[a] + b
        elif i == j:
            out[e] = diag_at + pos[i]
        else:
            out[e] = -1  # not a neighbour: never asked
            for k in range(lptr[pos[i]], lptr[pos[i]] + lcnt[pos[i]]):
                if nbr[k] == pos[j]:
                    out[e] = coupling_at + k
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _schur(st: Any) -> Any:
    # The Schur complement's updates of the kept envelope: for each leaf and each pair of
    # its neighbours (the lower one in the reduced order second), the entry, the two
    # couplings' places and the leaf.
    _, _, _, first, ptr, nbr, lptr, lcnt, _, coupling_at, _ = st
    count = 0
    for j in range(lcnt.shape[0]):
        count += lcnt[j] * lcnt[j]
    where, one = np.empty(count, dtype=np.int64), np.empty(count, dtype=np.int64)
    two, of = np.empty(count, dtype=np.int64), np.empty(count, dtype=np.int64)
    e = 0
    for j in range(lcnt.shape[0]):
        for e1 in range(lptr[j], lptr[j] + lcnt[j]):
            for e2 in range(lptr[j], lptr[j] + lcnt[j]):
                a, b = nbr[e1], nbr[e2]
                if b <= a:
                    where[e], one[e], two[e], of[e] = ptr[a] - first[a] + b, e1, e2, j
                    e += 1
    return where[:e], one[:e] + coupling_at, two[:e] + coupling_at, of[:e]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _pairs(ap: Any, ai: Any) -> Any:
    # Each row's pairs of entries (p, k), column k ≤ column p: row r's run is at
    # spot[r]..spot[r + 1], so AᵀWA is one pass.
    m = ap.shape[0] - 1
    most = 0
    for r in range(m):
        most += (ap[r + 1] - ap[r]) ** 2
    spot = np.zeros(m + 1, dtype=np.int64)
    one, two = np.empty(most, dtype=np.int64), np.empty(most, dtype=np.int64)
    e = 0
    for r in range(m):
        for p in range(ap[r], ap[r + 1]):
            for k in range(ap[r], ap[r + 1]):
                if ai[k] <= ai[p]:
                    one[e], two[e] = p, k
                    e += 1
        spot[r + 1] = e
    return spot, one[:e].copy(), two[:e].copy()


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _plan(pp: Any, pi: Any, ap: Any, ai: Any, leaves: Any) -> Any:
    # What P + AᵀWA's storage and factor need from the patterns of P and A alone (kept for
    # the next call with the same patterns): the patterns, the structure, the Schur
    # complement's updates, A's pairs and where their products go, where P's lower entries
    # go (−1: upper) and each diagonal entry.
    n = pp.shape[0] - 1
    st = _structure(pp, pi, ap, ai, _leaves(pp, pi, ap, ai, leaves))
    spot, one, two = _pairs(ap, ai)
    where = _positions(st, ai[one], ai[two])
    rows = np.empty(pi.shape[0], dtype=np.int64)
    for r in range(n):
        rows[pp[r] : pp[r + 1]] = r
    p_at = _positions(st, rows, pi)
    for p in range(pi.shape[0]):
        if pi[p] > rows[p]:
            p_at[p] = -1
    diagonal = _positions(st, np.arange(n), np.arange(n))
    patterns = (pp.copy(), pi.copy(), ap.copy(), ai.copy(), leaves.copy())
    return patterns, st, _schur(st), (spot, one, two, where), p_at, diagonal


@numba.njit(cache=True, nogil=True, error_model="numpy")
def no_plan() -> Any:
    """A plan of no pattern: the first call of a run makes its own."""
    none = np.zeros(1, dtype=np.int64)
    return _plan(none, none[:0], none, none[:0], np.zeros(0, dtype=np.bool_))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _equal(u: Any, v: Any) -> bool:
    if u.shape[0] != v.shape[0]:
        return False
    for i in range(u.shape[0]):
        if u[i] != v[i]:
            return False
    return True


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _fits(plan: Any, pp: Any, pi: Any, ap: Any, ai: Any, leaves: Any) -> bool:
    # Whether a plan was made for these patterns.
    kp, ki, ka, kj, kl = plan[0]
    return (
        _equal(ka, ap) and _equal(kj, ai) and _equal(kp, pp) and _equal(ki, pi)
        and _equal(kl, leaves)
    )  # fmt: skip


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _prior(pd, plan):  # noqa: D103
    # P's lower triangle in the storage (and a tiny diagonal).
    env = np.zeros(plan[1][-1])
    for i in plan[5]:
        env[i] += _REGULARISATION
    p_at = plan[4]
    for p in range(pd.shape[0]):
        if p_at[p] >= 0:
            env[p_at[p]] += pd[p]
    return env


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _normal(out, env_p, spot, where, product, w, diag, bi, bsq, wb):  # noqa: D103
    # out = P + Aᵀ·diag(w)·A + Σ_k wb_k·c_k²·e_{i_k}e_{i_k}ᵀ in the storage (P's: env_p).
    out[:] = env_p
    for r in range(spot.shape[0] - 1):
        wr = w[r]
        for e in range(spot[r], spot[r + 1]):
            out[where[e]] += wr * product[e]
    for k in range(bi.shape[0]):
        out[diag[bi[k]]] += wb[k] * bsq[k]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _factor(env: Any, first: Any, ptr: Any, inv: Any) -> bool:
    # In place: env becomes L (row-wise), inv[i] = 1 / L_ii. The entries outside the envelope
    # are zero in L too, and their products are left out.
    n = first.shape[0]
    for i in range(n):
        fi, oi = first[i], ptr[i] - first[i]
        d = env[oi + i]
        for j in range(fi, i):
            fj, oj = first[j], ptr[j] - first[j]
            v = env[oi + j]
            for k in range(max(fi, fj), j):
                v -= env[oi + k] * env[oj + k]
            v *= inv[j]
            env[oi + j] = v
            d -= v * v
        if not d > 0.0:
            return False
        root = math.sqrt(d)
        env[oi + i] = root
        inv[i] = 1.0 / root
    return True


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _solve(env: Any, first: Any, ptr: Any, inv: Any, y: Any) -> None:
    # In place: y ← (L Lᵀ)⁻¹ y; Lᵀ's solve walks L's rows (each row's entries in a run).
    n = y.shape[0]
    for i in range(n):
        oi = ptr[i] - first[i]
        v = y[i]
        for k in range(first[i], i):
            v -= env[oi + k] * y[k]
        y[i] = v * inv[i]
    for i in range(n - 1, -1, -1):
        oi = ptr[i] - first[i]
        v = y[i] * inv[i]
        y[i] = v
        for k in range(first[i], i):
            y[k] -= env[oi + k] * v


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _factor_all(buf: Any, st: Any, schur: Any, inv: Any, inv_leaf: Any) -> bool:
    # In place: the leaves eliminated (inv_leaf: 1 / their diagonal), the Schur complement's
    # Cholesky in the kept envelope (inv: 1 / its diagonal).
    diag_at = st[8]
    for j in range(inv_leaf.shape[0]):
        d = buf[diag_at + j]
        if not d > 0.0:
            return False
        inv_leaf[j] = 1.0 / d
    where, one, two, of = schur
    for e in range(where.shape[0]):
        buf[where[e]] -= buf[one[e]] * buf[two[e]] * inv_leaf[of[e]]
    return _factor(buf, st[3], st[4], inv)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _solve_all(buf: Any, st: Any, inv: Any, inv_leaf: Any, r: Any, y: Any) -> None:
    # In place: r ← (P + AᵀWA)⁻¹ r by the leaves' elimination (y: work of the kept ones).
    _, _, var, first, ptr, nbr, lptr, lcnt, _, coupling_at, _ = st
    nk = y.shape[0]
    for k in range(nk):
        y[k] = r[var[k]]
    for j in range(inv_leaf.shape[0]):
        t = r[var[nk + j]] * inv_leaf[j]
        for e in range(lptr[j], lptr[j] + lcnt[j]):
            y[nbr[e]] -= buf[coupling_at + e] * t
    _solve(buf, first, ptr, inv, y)
    for j in range(inv_leaf.shape[0]):
        v = r[var[nk + j]]
        for e in range(lptr[j], lptr[j] + lcnt[j]):
            v -= buf[coupling_at + e] * y[nbr[e]]
        r[var[nk + j]] = v * inv_leaf[j]
    for k in range(nk):
        r[var[k]] = y[k]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _times(ap, ai, ad, bi, bv, x, out):  # noqa: D103
    # out = (A·x, c_k·x_{i_k}).
    mg = ap.shape[0] - 1
    for r in range(mg):
        v = 0.0
        for p in range(ap[r], ap[r + 1]):
            v += ad[p] * x[ai[p]]
        out[r] = v
    for k in range(bi.shape[0]):
        out[mg + k] = bv[k] * x[bi[k]]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _add_transposed(ap, ai, ad, bi, bv, z, out):  # noqa: D103
    # out += Aᵀ·z over both kinds of rows.
    mg = ap.shape[0] - 1
    for r in range(mg):
        zr = z[r]
        for p in range(ap[r], ap[r + 1]):
            out[ai[p]] += ad[p] * zr
    for k in range(bi.shape[0]):
        out[bi[k]] += bv[k] * z[mg + k]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _direction(rows, lf, st, inv, s_inv, z, rd, rp, rc, t, dx, ds, dz):  # noqa: D103
    # P dx + Aᵀdz = −rd, A dx + ds = −rp, Z ds + S dz = −rc (s_inv = 1 / s; t: work of m
    # entries).
    ap, ai, ad, bi, bv = rows
    for r in range(z.shape[0]):
        t[r] = (rc[r] - z[r] * rp[r]) * s_inv[r]
    for i in range(rd.shape[0]):
        dx[i] = -rd[i]
    _add_transposed(ap, ai, ad, bi, bv, t, dx)
    _solve_all(lf, st, inv[0], inv[1], dx, inv[2])
    _times(ap, ai, ad, bi, bv, dx, ds)
    for r in range(z.shape[0]):
        ds[r] = -rp[r] - ds[r]
        dz[r] = (-rc[r] - z[r] * ds[r]) * s_inv[r]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _longest(v: Any, dv: Any, alpha: float) -> float:  # the largest α ≤ alpha with v + α·dv ≥ 0
    for i in range(v.shape[0]):
        if dv[i] < 0.0:
            alpha = min(alpha, -v[i] / dv[i])
    return alpha


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _abs_max(v: Any) -> float:
    out = 0.0
    for i in range(v.shape[0]):
        out = max(out, abs(v[i]))
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _box(n: int, bi: Any, bv: Any, bb: Any) -> Any:
    # The box the one-variable rows make: low ≤ x ≤ high (±inf where none).
    low, high = np.full(n, -np.inf), np.full(n, np.inf)
    for k in range(bi.shape[0]):
        if bv[k] > 0.0:
            high[bi[k]] = min(high[bi[k]], bb[k] / bv[k])
        elif bv[k] < 0.0:
            low[bi[k]] = max(low[bi[k]], bb[k] / bv[k])
    return low, high


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _infeasible(ap, ai, ad, b, z, low, high, c):  # noqa: D103
    # Whether A's duals z ≥ 0 prove that no x of the box meets A·x ≤ b: then zᵀA·x ≤ zᵀb
    # for every such x, so min over the box of (Aᵀz)ᵀx > zᵀb cannot be (c: work of n).
    c[:] = 0.0
    mg = ap.shape[0] - 1
    for r in range(mg):
        zr = max(z[r], 0.0)
        for p in range(ap[r], ap[r + 1]):
            c[ai[p]] += ad[p] * zr
    least, size = 0.0, 0.0
    for i in range(c.shape[0]):
        if c[i] > 0.0:
            v = c[i] * low[i]
        elif c[i] < 0.0:
            v = c[i] * high[i]
        else:
            continue
        if not math.isfinite(v):
            return False
        least += v
        size += abs(v)
    zb = 0.0
    for r in range(mg):
        zb += max(z[r], 0.0) * b[r]
        size += abs(max(z[r], 0.0) * b[r])
    return least - zb > _CERTIFY_MARGIN * size


@numba.njit(cache=True, nogil=True, error_model="numpy")
def solve_step(
    pp, pi, pd, q, ap, ai, ad, b, bi, bv, bb, leaves, tol, max_iter, scale, z0, floor, plan
):  # noqa: D103
    # P (CSR, full symmetric), A (CSR) with b, and the one-variable rows bv[k]·x[bi[k]] ≤ bb[k],
    # in the per-waypoint order; z, s: A's rows, then the one-variable ones. leaves: the
    # variables to eliminate first where none of their neighbours is one (τ's). The gap is
    # relative to max(1, |objective|, scale). z0: duals to start from (x = 0, s = max(b,
    # floor), z = max(z0, floor)) when it has m entries, else the cold start. plan: a plan of
    # the patterns (_plan; made again unless it fits). Returns (code, x, iterations, z, plan).
    n, mg = q.shape[0], b.shape[0]
    m = mg + bb.shape[0]
    rows = (ap, ai, ad, bi, bv)
    if not _fits(plan, pp, pi, ap, ai, leaves):
        plan = _plan(pp, pi, ap, ai, leaves)
    _, st, schur, (spot, one, two, where), _, diagonal = plan
    nk = st[4].shape[0] - 1
    product = np.empty(one.shape[0])
    for e in range(one.shape[0]):
        product[e] = ad[one[e]] * ad[two[e]]
    env_p = _prior(pd, plan)
    bsq = bv * bv
    rhs_b = np.concatenate((b, bb))
    box_low, box_high = _box(n, bi, bv, bb)
    if (box_low > box_high).any():  # one variable's rows contradict each other
        return INFEASIBLE, np.zeros(n), 0, np.zeros(m), plan
    lf = np.empty(env_p.shape[0])
    inv = (np.empty(nk), np.empty(n - nk), np.empty(nk))  # 1 / diagonals, the kept's work
    x, px, rd, dx = np.zeros(n), np.empty(n), np.empty(n), np.empty(n)
    s, z, rp, w, t = np.ones(m), np.ones(m), np.empty(m), np.empty(m), np.empty(m)
    ds, dz, rc, s_inv = np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    warm = m > 0 and z0.shape[0] == m
    if warm:
        for r in range(m):
            s[r] = max(rhs_b[r], floor)
            z[r] = max(z0[r], floor)
    else:
        # The start of CVXOPT's coneqp: x minimises ½xᵀPx + qᵀx + ½‖Ax − b‖², s = b − Ax and
        # z = Ax − b, each shifted inside its cone when it is not.
        _normal(lf, env_p, spot, where, product, s, diagonal, bi, bsq, s[mg:])
        if _factor_all(lf, st, schur, inv[0], inv[1]):
            x[:] = -q
            _add_transposed(ap, ai, ad, bi, bv, rhs_b, x)
            _solve_all(lf, st, inv[0], inv[1], x, inv[2])
            _times(ap, ai, ad, bi, bv, x, z)
            z -= rhs_b
            s[:] = -z
            if m:
                low = s.min()
                if low <= 0.0:
                    s += 1.0 - low
                low = z.min()
                if low <= 0.0:
                    z += 1.0 - low
    scale_b = 1.0 + _abs_max(rhs_b)
    scale_q = 1.0 + _abs_max(q)
    best, best_x = math.inf, x.copy()
    for it in range(max_iter):
        _times(pp, pi, pd, bi[:0], bv[:0], x, px)
        for i in range(n):
            rd[i] = px[i] + q[i]
        _add_transposed(ap, ai, ad, bi, bv, z, rd)
        _times(ap, ai, ad, bi, bv, x, rp)
        gap = 0.0
        for r in range(m):
            rp[r] += s[r] - rhs_b[r]
            gap += s[r] * z[r]
        objective = 0.5 * (x @ px) + q @ x
        # The worst of the three residuals relative to its tolerance.
        worst = max(
            _abs_max(rp) / scale_b,
            _abs_max(rd) / scale_q,
            gap / max(1.0, abs(objective), scale),
        )
        if worst <= tol:
            return OK, x, it, z, plan
        if worst < best:
            best = worst
            best_x[:] = x
        elif worst > _STALL * best and best <= _NEAR * tol:
            break  # rounding: the dual residual grows again
        if it >= _CERTIFY_FROM and _infeasible(ap, ai, ad, b, z, box_low, box_high, px):
            return INFEASIBLE, best_x, it, z, plan
        for r in range(m):
            s_inv[r] = 1.0 / s[r]
            w[r] = z[r] * s_inv[r]
        _normal(lf, env_p, spot, where, product, w, diagonal, bi, bsq, w[mg:])
        # A factorisation lost to rounding (large z/s on nearly dependent rows) is tried again
        # with a larger diagonal, relative to the largest: the direction stays a descent one.
        big = lf[diagonal[0]]  # lf[diagonal].max() without its copy (NaN kept alike)
        for i in range(1, n):
            v = lf[diagonal[i]]
            if v > big or v != v:
                big = v
        shift = _REGULARISATION
        while not _factor_all(lf, st, schur, inv[0], inv[1]):
            shift *= 1e3
            if shift > _MAX_SHIFT:
                return (OK if best <= _NEAR * tol else FAILED), best_x, it, z, plan
            _normal(lf, env_p, spot, where, product, w, diagonal, bi, bsq, w[mg:])
            lf[diagonal] += shift * big
        mu = gap / m
        for r in range(m):
            rc[r] = s[r] * z[r]
        _direction(rows, lf, st, inv, s_inv, z, rd, rp, rc, t, dx, ds, dz)
        alpha = _longest(z, dz, _longest(s, ds, 1.0))
        mu_aff = 0.0
        for r in range(m):
            mu_aff += (s[r] + alpha * ds[r]) * (z[r] + alpha * dz[r])
        sigma = (mu_aff / m / mu) ** 3
        for r in range(m):
            rc[r] = s[r] * z[r] + ds[r] * dz[r] - sigma * mu
        _direction(rows, lf, st, inv, s_inv, z, rd, rp, rc, t, dx, ds, dz)
        alpha = min(1.0, _STEP_TO_BOUNDARY * _longest(z, dz, _longest(s, ds, 1e300)))
        finite = True
        for i in range(n):
            x[i] += alpha * dx[i]
            finite = finite and math.isfinite(x[i])
        for r in range(m):
            s[r] += alpha * ds[r]
            z[r] += alpha * dz[r]
            finite = finite and math.isfinite(z[r])
        if not finite:
            return FAILED, best_x, it, z, plan
    return (OK if best <= _NEAR * tol else CAP), best_x, it + 1, z, plan


@numba.njit(cache=True, nogil=True, error_model="numpy")
def linearised_step(
    p, linear, constant, new, x_ref, trust, fixed, bounds, g, leaves, how, z0, plan
):  # noqa: D103
    # The step QP at x_ref, in δx = x − x_ref: P (CSR of the interleaved order) with the
    # linear part and constant of J (interleaved); new[j], the interleaved index of x_j. The
    # fixed rows of more than one nonzero (CSR, interleaved) F·δx ≤ c − F·x_ref; the bounds
    # c_k·δx_{i_k} ≤ d_k + t_k·trust − e_k·x_ref_{i_k} (the trust box: t = 1, e = 0; τ's:
    # t = 0, e = c); the step's rows G·δy ≤ g_rhs as triplets sorted by row (columns of y).
    # how: solve_step's (tol, max_iter, floor). Returns solve_step's (code, x_ref + δx in the
    # original order, iterations, z, plan).
    pp, pi, pd = p
    fp, fi, fv, fc = fixed
    bi, bv, bd, bt, be = bounds
    gr, gc, gv, g_rhs = g
    tol, max_iter, floor = how
    n, mf, mr = x_ref.shape[0], fp.shape[0] - 1, g_rhs.shape[0]
    xr = np.empty(n)
    for j in range(n):
        xr[new[j]] = x_ref[j]
    q = np.empty(n)
    _times(pp, pi, pd, bi[:0], bv[:0], xr, q)
    j_ref = constant
    for i in range(n):
        j_ref += xr[i] * (0.5 * q[i] + linear[i])
        q[i] += linear[i]
    # A = [F; G] in CSR (G's triplets placed by row: in their order within a row).
    ap = np.empty(mf + mr + 1, dtype=np.int64)
    ap[: mf + 1] = fp
    ap[mf + 1 :] = 0
    for e in range(gr.shape[0]):
        ap[mf + 1 + gr[e]] += 1
    for r in range(mf, mf + mr):
        ap[r + 1] += ap[r]
    ai = np.empty(ap[mf + mr], dtype=np.int64)
    ad = np.empty(ap[mf + mr])
    ai[: fp[mf]] = fi
    ad[: fp[mf]] = fv
    cursor = ap[mf:-1].copy()
    for e in range(gr.shape[0]):
        at = cursor[gr[e]]
        ai[at] = new[gc[e]]
        ad[at] = gv[e]
        cursor[gr[e]] = at + 1
    b = np.empty(mf + mr)
    _times(fp, fi, fv, bi[:0], bv[:0], xr, b)
    for r in range(mf):
        b[r] = fc[r] - b[r]
    b[mf:] = g_rhs
    bb = np.empty(bi.shape[0])
    for k in range(bi.shape[0]):
        bb[k] = bd[k] + bt[k] * trust - be[k] * xr[bi[k]]
    code, x, its, z, plan = solve_step(
        pp, pi, pd, q, ap, ai, ad, b, bi, bv, bb, leaves, tol, max_iter, abs(j_ref), z0, floor,
        plan,
    )  # fmt: skip
    out = np.empty(n)
    for j in range(n):
        out[j] = x_ref[j] + x[new[j]]
    return code, out, its, z, plan


@numba.njit(cache=True, nogil=True, error_model="numpy")
def plan_box() -> Any:
    """A typed list of one plan (:func:`no_plan`) for :func:`linearised_step_boxed`."""
    box = List()
    box.append(no_plan())
    return box


@numba.njit(cache=True, nogil=True, error_model="numpy")
def linearised_step_boxed(
    p, linear, constant, new, x_ref, trust, fixed, bounds, g, leaves, how, z0, box
):  # noqa: D103
    # linearised_step with its plan kept in box[0] (plan_box's, one caller's own): the plan
    # is not boxed into Python objects on every return. Returns (code, x, iterations, z).
    code, out, its, z, plan = linearised_step(
        p, linear, constant, new, x_ref, trust, fixed, bounds, g, leaves, how, z0, box[0]
    )
    box[0] = plan
    return code, out, its, z
