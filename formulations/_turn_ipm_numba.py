"""Compiled step QP of the convex turn-radius mode (the ``fast`` extra): one call per step.

min ½xᵀPx + qᵀx subject to A·x ≤ b and the one-variable rows c_k·x_{i_k} ≤ d_k (the trust box,
τ's bounds) by a primal-dual interior point (Mehrotra's predictor and corrector, infeasible
start), the variables in the per-waypoint order (y_tx, y_ty, τ_t) where P + AᵀWA is nearly
banded: its Cholesky in the row envelope of its lower triangle (row i from its least column on,
packed; a dropped point's box row spans its run, not the whole band), the one-variable rows on
its diagonal, and the triangular solves are written out here; a call may start from the duals
of the step before (a warm start). Every call allocates its own arrays (nothing shared; the GIL
is released). Importing this module raises ImportError when numba is missing.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder

#: Outcome codes of :func:`solve_step`.
OK, CAP, FAILED = 0, 1, 2

_STEP_TO_BOUNDARY = 0.99
_REGULARISATION = 1e-12
# A factorisation lost to rounding ends the solve as solved within this multiple of tol.
_NEAR = 100.0
# ... or when the residuals grow this much over the best iterate's, which is returned.
_STALL = 100.0
# The largest diagonal shift (relative) tried before the solve gives up.
_MAX_SHIFT = 1e-5


@numba.njit(cache=True, nogil=True)
def _envelope(pp: Any, pi: Any, ap: Any, ai: Any) -> Any:
    # The row envelope of P + AᵀA's lower triangle: first[i], the least column of row i, and
    # where each row starts in the packed storage (row i: columns first[i]..i).
    n, m = pp.shape[0] - 1, ap.shape[0] - 1
    first = np.arange(n)
    for r in range(n):
        for p in range(pp[r], pp[r + 1]):
            first[r] = min(first[r], pi[p])
    for r in range(m):
        low = n
        for p in range(ap[r], ap[r + 1]):
            low = min(low, ai[p])
        for p in range(ap[r], ap[r + 1]):
            first[ai[p]] = min(first[ai[p]], low)
    ptr = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        ptr[i + 1] = ptr[i] + i - first[i] + 1
    return first, ptr


@numba.njit(cache=True, nogil=True)
def _scatter(ap: Any, ai: Any, ad: Any, first: Any, ptr: Any) -> Any:
    # Where each row's products a_rp·a_rk (column k ≤ column p) go in the envelope: row r's
    # run of (position, product) is at spot[r]..spot[r + 1], so AᵀWA is one pass per call.
    m = ap.shape[0] - 1
    most = 0
    for r in range(m):
        most += (ap[r + 1] - ap[r]) ** 2
    spot = np.zeros(m + 1, dtype=np.int64)
    where = np.empty(most, dtype=np.int64)
    product = np.empty(most)
    e = 0
    for r in range(m):
        for p in range(ap[r], ap[r + 1]):
            cp = ai[p]
            o = ptr[cp] - first[cp]
            for k in range(ap[r], ap[r + 1]):
                if ai[k] <= cp:
                    where[e] = o + ai[k]
                    product[e] = ad[p] * ad[k]
                    e += 1
        spot[r + 1] = e
    return spot, where, product


@numba.njit(cache=True, nogil=True)
def _prior(pp, pi, pd, first, ptr):  # noqa: D103
    # P's lower triangle in the envelope (and a tiny diagonal).
    n = pp.shape[0] - 1
    env = np.zeros(ptr[n])
    for r in range(n):
        o = ptr[r] - first[r]
        env[o + r] += _REGULARISATION
        for p in range(pp[r], pp[r + 1]):
            c = pi[p]
            if c <= r:
                env[o + c] += pd[p]
    return env


@numba.njit(cache=True, nogil=True)
def _normal(out, env_p, spot, where, product, w, diag, bi, bsq, wb):  # noqa: D103
    # out = P + Aᵀ·diag(w)·A + Σ_k wb_k·c_k²·e_{i_k}e_{i_k}ᵀ in the envelope (P's: env_p).
    out[:] = env_p
    for r in range(spot.shape[0] - 1):
        wr = w[r]
        for e in range(spot[r], spot[r + 1]):
            out[where[e]] += wr * product[e]
    for k in range(bi.shape[0]):
        out[diag[bi[k]]] += wb[k] * bsq[k]


@numba.njit(cache=True, nogil=True)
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


@numba.njit(cache=True, nogil=True)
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


@numba.njit(cache=True, nogil=True)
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


@numba.njit(cache=True, nogil=True)
def _add_transposed(ap, ai, ad, bi, bv, z, out):  # noqa: D103
    # out += Aᵀ·z over both kinds of rows.
    mg = ap.shape[0] - 1
    for r in range(mg):
        zr = z[r]
        for p in range(ap[r], ap[r + 1]):
            out[ai[p]] += ad[p] * zr
    for k in range(bi.shape[0]):
        out[bi[k]] += bv[k] * z[mg + k]


@numba.njit(cache=True, nogil=True)
def _direction(rows, lf, first, ptr, inv, s_inv, z, rd, rp, rc, t, dx, ds, dz):  # noqa: D103
    # P dx + Aᵀdz = −rd, A dx + ds = −rp, Z ds + S dz = −rc (s_inv = 1 / s; t: work of m
    # entries).
    ap, ai, ad, bi, bv = rows
    for r in range(z.shape[0]):
        t[r] = (rc[r] - z[r] * rp[r]) * s_inv[r]
    for i in range(rd.shape[0]):
        dx[i] = -rd[i]
    _add_transposed(ap, ai, ad, bi, bv, t, dx)
    _solve(lf, first, ptr, inv, dx)
    _times(ap, ai, ad, bi, bv, dx, ds)
    for r in range(z.shape[0]):
        ds[r] = -rp[r] - ds[r]
        dz[r] = (-rc[r] - z[r] * ds[r]) * s_inv[r]


@numba.njit(cache=True, nogil=True)
def _longest(v: Any, dv: Any, alpha: float) -> float:  # the largest α ≤ alpha with v + α·dv ≥ 0
    for i in range(v.shape[0]):
        if dv[i] < 0.0:
            alpha = min(alpha, -v[i] / dv[i])
    return alpha


@numba.njit(cache=True, nogil=True)
def _abs_max(v: Any) -> float:
    out = 0.0
    for i in range(v.shape[0]):
        out = max(out, abs(v[i]))
    return out


@numba.njit(cache=True, nogil=True)
def solve_step(pp, pi, pd, q, ap, ai, ad, b, bi, bv, bb, tol, max_iter, scale, z0, floor):  # noqa: D103
    # P (CSR, full symmetric), A (CSR) with b, and the one-variable rows bv[k]·x[bi[k]] ≤ bb[k],
    # in the per-waypoint order; z, s: A's rows, then the one-variable ones. The gap is
    # relative to max(1, |objective|, scale). z0: duals to start from (x = 0, s = max(b,
    # floor), z = max(z0, floor)) when it has m entries, else the cold start. Returns (code,
    # x, iterations, z).
    n, mg = q.shape[0], b.shape[0]
    m = mg + bb.shape[0]
    rows = (ap, ai, ad, bi, bv)
    first, ptr = _envelope(pp, pi, ap, ai)
    spot, where, product = _scatter(ap, ai, ad, first, ptr)
    diagonal = ptr[1:] - 1
    env_p = _prior(pp, pi, pd, first, ptr)
    bsq = bv * bv
    rhs_b = np.concatenate((b, bb))
    lf, inv = np.empty(ptr[n]), np.empty(n)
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
        if _factor(lf, first, ptr, inv):
            x[:] = -q
            _add_transposed(ap, ai, ad, bi, bv, rhs_b, x)
            _solve(lf, first, ptr, inv, x)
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
        rd[:] = px + q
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
            return OK, x, it, z
        if worst < best:
            best = worst
            best_x[:] = x
        elif worst > _STALL * best and best <= _NEAR * tol:
            break  # rounding: the dual residual grows again
        for r in range(m):
            s_inv[r] = 1.0 / s[r]
            w[r] = z[r] * s_inv[r]
        _normal(lf, env_p, spot, where, product, w, diagonal, bi, bsq, w[mg:])
        # A factorisation lost to rounding (large z/s on nearly dependent rows) is tried again
        # with a larger diagonal, relative to the largest: the direction stays a descent one.
        big = lf[diagonal].max()
        shift = _REGULARISATION
        while not _factor(lf, first, ptr, inv):
            shift *= 1e3
            if shift > _MAX_SHIFT:
                return (OK if best <= _NEAR * tol else FAILED), best_x, it, z
            _normal(lf, env_p, spot, where, product, w, diagonal, bi, bsq, w[mg:])
            lf[diagonal] += shift * big
        mu = gap / m
        for r in range(m):
            rc[r] = s[r] * z[r]
        _direction(rows, lf, first, ptr, inv, s_inv, z, rd, rp, rc, t, dx, ds, dz)
        alpha = _longest(z, dz, _longest(s, ds, 1.0))
        mu_aff = 0.0
        for r in range(m):
            mu_aff += (s[r] + alpha * ds[r]) * (z[r] + alpha * dz[r])
        sigma = (mu_aff / m / mu) ** 3
        for r in range(m):
            rc[r] = s[r] * z[r] + ds[r] * dz[r] - sigma * mu
        _direction(rows, lf, first, ptr, inv, s_inv, z, rd, rp, rc, t, dx, ds, dz)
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
            return FAILED, best_x, it, z
    return (OK if best <= _NEAR * tol else CAP), best_x, it + 1, z


@numba.njit(cache=True, nogil=True)
def linearised_step(p, linear, constant, new, x_ref, trust, fixed, bounds, g, tol, max_iter, z0, floor):  # noqa: D103
    # The step QP at x_ref, in δx = x − x_ref: P (CSR of the interleaved order) with the
    # linear part and constant of J (interleaved); new[j], the interleaved index of x_j. The
    # fixed rows of more than one nonzero (CSR, interleaved) F·δx ≤ c − F·x_ref; the bounds
    # c_k·δx_{i_k} ≤ d_k + t_k·trust − e_k·x_ref_{i_k} (the trust box: t = 1, e = 0; τ's:
    # t = 0, e = c); the step's rows G·δy ≤ g_rhs as triplets sorted by row (columns of y).
    # Returns solve_step's (code, x_ref + δx in the original order, iterations, z).
    pp, pi, pd = p
    fp, fi, fv, fc = fixed
    bi, bv, bd, bt, be = bounds
    gr, gc, gv, g_rhs = g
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
    code, x, its, z = solve_step(
        pp, pi, pd, q, ap, ai, ad, b, bi, bv, bb, tol, max_iter, abs(j_ref), z0, floor
    )
    out = np.empty(n)
    for j in range(n):
        out[j] = x_ref[j] + x[new[j]]
    return code, out, its, z
