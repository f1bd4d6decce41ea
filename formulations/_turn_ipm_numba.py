"""Compiled step QP of the convex turn-radius mode (the ``fast`` extra): one call per step.

min ½xᵀPx + qᵀx subject to A·x ≤ b by a primal-dual interior point (Mehrotra's predictor and
corrector, infeasible start), the variables in the per-waypoint order (y_tx, y_ty, τ_t) where
P + AᵀWA is nearly banded: its Cholesky in the row envelope of its lower triangle (row i from
its least column on, packed; a dropped point's box row spans its run, not the whole band) and
the triangular solves are written out here; a call may start from the duals of the step
before (a warm start). Every call allocates its own arrays (nothing shared; the GIL is
released). Importing this module raises ImportError when numba is missing.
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
    # where each row starts in the packed storage (row i: columns first[i]..i); last[j], the
    # last row whose envelope holds column j.
    n, m = pp.shape[0] - 1, ap.shape[0] - 1
    first = np.arange(n)
    for r in range(n):
        for p in range(pp[r], pp[r + 1]):
            first[r] = min(first[r], pi[p])
    for r in range(m):
        if ap[r + 1] > ap[r]:
            low = ai[ap[r] : ap[r + 1]].min()
            for p in range(ap[r], ap[r + 1]):
                first[ai[p]] = min(first[ai[p]], low)
    ptr = np.zeros(n + 1, dtype=np.int64)
    last = np.arange(n)
    for i in range(n):
        ptr[i + 1] = ptr[i] + i - first[i] + 1
        for j in range(first[i], i):
            last[j] = i
    return first, ptr, last


@numba.njit(cache=True, nogil=True)
def _factor(env: Any, first: Any, ptr: Any) -> bool:  # in place: env becomes L (row-wise)
    # The same sums in the same order as a banded Cholesky: the entries outside the envelope
    # are zero in L too, and their products are left out.
    n = first.shape[0]
    for i in range(n):
        fi, oi = first[i], ptr[i] - first[i]
        for j in range(fi, i):
            fj, oj = first[j], ptr[j] - first[j]
            v = env[oi + j]
            for k in range(max(fi, fj), j):
                v -= env[oi + k] * env[oj + k]
            env[oi + j] = v / env[oj + j]
        d = env[oi + i]
        for k in range(fi, i):
            d -= env[oi + k] * env[oi + k]
        if not d > 0.0:
            return False
        env[oi + i] = math.sqrt(d)
    return True


@numba.njit(cache=True, nogil=True)
def _solve(env: Any, first: Any, ptr: Any, last: Any, r: Any) -> Any:  # (L Lᵀ)⁻¹ r
    n = r.shape[0]
    y = r.copy()
    for i in range(n):
        oi = ptr[i] - first[i]
        v = y[i]
        for k in range(first[i], i):
            v -= env[oi + k] * y[k]
        y[i] = v / env[oi + i]
    for i in range(n - 1, -1, -1):
        v = y[i]
        for k in range(i + 1, last[i] + 1):
            if first[k] <= i:
                v -= env[ptr[k] - first[k] + i] * y[k]
        y[i] = v / env[ptr[i] - first[i] + i]
    return y


@numba.njit(cache=True, nogil=True)
def _matvec(indptr: Any, indices: Any, data: Any, x: Any, m: int) -> Any:
    out = np.zeros(m)
    for r in range(m):
        v = 0.0
        for p in range(indptr[r], indptr[r + 1]):
            v += data[p] * x[indices[p]]
        out[r] = v
    return out


@numba.njit(cache=True, nogil=True)
def _rmatvec(indptr: Any, indices: Any, data: Any, z: Any, n: int) -> Any:
    out = np.zeros(n)
    for r in range(indptr.shape[0] - 1):
        for p in range(indptr[r], indptr[r + 1]):
            out[indices[p]] += data[p] * z[r]
    return out


@numba.njit(cache=True, nogil=True)
def _direction(ap, ai, ad, lf, first, ptr, last, s, z, rd, rp, rc):  # noqa: D103
    # P dx + Aᵀdz = −rd, A dx + ds = −rp, Z ds + S dz = −rc.
    n, m = rd.shape[0], rp.shape[0]
    rhs = -rd + _rmatvec(ap, ai, ad, (rc - z * rp) / s, n)
    dx = _solve(lf, first, ptr, last, rhs)
    ds = -rp - _matvec(ap, ai, ad, dx, m)
    dz = (-rc - z * ds) / s
    return dx, ds, dz


@numba.njit(cache=True, nogil=True)
def _longest(v: Any, dv: Any) -> float:  # the largest α with v + α·dv ≥ 0 (1e300: any)
    alpha = 1e300
    for i in range(v.shape[0]):
        if dv[i] < 0.0:
            alpha = min(alpha, -v[i] / dv[i])
    return alpha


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
def _normal(env_p, ap, ai, ad, w, first, ptr):  # noqa: D103
    # P + Aᵀ·diag(w)·A in the envelope, P's part (``_prior``) given.
    m = ap.shape[0] - 1
    env = env_p.copy()
    for r in range(m):
        for p in range(ap[r], ap[r + 1]):
            cp, vp = ai[p], ad[p] * w[r]
            o = ptr[cp] - first[cp]
            for k in range(ap[r], ap[r + 1]):
                ck = ai[k]
                if ck <= cp:
                    env[o + ck] += vp * ad[k]
    return env


@numba.njit(cache=True, nogil=True)
def solve_step(pp, pi, pd, q, ap, ai, ad, b, tol, max_iter, scale, z0, floor):  # noqa: D103
    # P (CSR, full symmetric), A (CSR), both in the per-waypoint order; the gap is relative to
    # max(1, |objective|, scale). z0: duals to start from (x = 0, s = max(b, floor), z =
    # max(z0, floor)) when it has m entries, else the cold start. Returns (code, x,
    # iterations, z).
    n, m = q.shape[0], b.shape[0]
    first, ptr, last = _envelope(pp, pi, ap, ai)
    diagonal = ptr[1:] - 1
    env_p = _prior(pp, pi, pd, first, ptr)
    # The start of CVXOPT's coneqp: x minimises ½xᵀPx + qᵀx + ½‖Ax − b‖², s = b − Ax and
    # z = Ax − b, each shifted inside its cone when it is not.
    x = np.zeros(n)
    s = np.ones(m)
    z = np.ones(m)
    lf = _normal(env_p, ap, ai, ad, np.ones(m), first, ptr)
    if not (m and z0.shape[0] == m) and _factor(lf, first, ptr):
        x = _solve(lf, first, ptr, last, _rmatvec(ap, ai, ad, b, n) - q)
        z = _matvec(ap, ai, ad, x, m) - b
        s = -z
        if m:
            low = s.min()
            if low <= 0.0:
                s += 1.0 - low
            low = z.min()
            if low <= 0.0:
                z += 1.0 - low
    if m and z0.shape[0] == m:
        x = np.zeros(n)
        s = np.maximum(b, floor)
        z = np.maximum(z0, floor)
    scale_b = 1.0 + np.abs(b).max() if m else 1.0
    scale_q = 1.0 + np.abs(q).max()
    best, best_x = math.inf, x.copy()
    for it in range(max_iter):
        px = _matvec(pp, pi, pd, x, n)
        rd = px + q + _rmatvec(ap, ai, ad, z, n)
        rp = _matvec(ap, ai, ad, x, m) + s - b
        gap = s @ z
        objective = 0.5 * (x @ px) + q @ x
        # The worst of the three residuals relative to its tolerance.
        worst = max(
            np.abs(rp).max() / scale_b,
            np.abs(rd).max() / scale_q,
            gap / max(1.0, abs(objective), scale),
        )
        if worst <= tol:
            return OK, x, it, z
        if worst < best:
            best, best_x = worst, x.copy()
        elif worst > _STALL * best and best <= _NEAR * tol:
            break  # rounding: the dual residual grows again
        mn = _normal(env_p, ap, ai, ad, z / s, first, ptr)
        # A factorisation lost to rounding (large z/s on nearly dependent rows) is tried again
        # with a larger diagonal, relative to the largest: the direction stays a descent one.
        big = mn[diagonal].max()
        lf = mn.copy()
        shift = _REGULARISATION
        while not _factor(lf, first, ptr):
            shift *= 1e3
            if shift > _MAX_SHIFT:
                return (OK if best <= _NEAR * tol else FAILED), best_x, it, z
            lf[:] = mn
            lf[diagonal] += shift * big
        mu = gap / m
        dx, ds, dz = _direction(ap, ai, ad, lf, first, ptr, last, s, z, rd, rp, s * z)
        alpha = min(1.0, _longest(s, ds), _longest(z, dz))
        mu_aff = ((s + alpha * ds) @ (z + alpha * dz)) / m
        sigma = (mu_aff / mu) ** 3
        rc = s * z + ds * dz - sigma * mu
        dx, ds, dz = _direction(ap, ai, ad, lf, first, ptr, last, s, z, rd, rp, rc)
        alpha = min(1.0, _STEP_TO_BOUNDARY * min(_longest(s, ds), _longest(z, dz)))
        x = x + alpha * dx
        s = s + alpha * ds
        z = z + alpha * dz
        if not (np.isfinite(x).all() and np.isfinite(z).all()):
            return FAILED, best_x, it, z
    return (OK if best <= _NEAR * tol else CAP), best_x, it + 1, z
