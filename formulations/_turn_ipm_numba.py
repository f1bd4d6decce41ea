"""Compiled step QP of the convex turn-radius mode (the ``fast`` extra): one call per step.

min ½xᵀPx + qᵀx subject to A·x ≤ b by a primal-dual interior point (Mehrotra's predictor and
corrector, infeasible start), the variables in the per-waypoint order (y_tx, y_ty, τ_t) where
P + AᵀWA is banded: its banded Cholesky (lower band storage l[i − j, j]) and triangular solves
are written out here. Every call allocates its own arrays (nothing shared; the GIL is released).
Importing this module raises ImportError when numba is missing.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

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
def _factor(mb: Any, bw: int) -> bool:  # in place: mb becomes L (lower band)
    n = mb.shape[1]
    for j in range(n):
        d = mb[0, j]
        for k in range(max(0, j - bw), j):
            d -= mb[j - k, k] * mb[j - k, k]
        if not d > 0.0:
            return False
        ljj = math.sqrt(d)
        mb[0, j] = ljj
        for i in range(j + 1, min(n, j + bw + 1)):
            v = mb[i - j, j]
            for k in range(max(0, i - bw), j):
                v -= mb[i - k, k] * mb[j - k, k]
            mb[i - j, j] = v / ljj
    return True


@numba.njit(cache=True, nogil=True)
def _solve(lb: Any, bw: int, r: Any) -> Any:  # (L Lᵀ)⁻¹ r
    n = r.shape[0]
    y = r.copy()
    for i in range(n):
        v = y[i]
        for k in range(max(0, i - bw), i):
            v -= lb[i - k, k] * y[k]
        y[i] = v / lb[0, i]
    for i in range(n - 1, -1, -1):
        v = y[i]
        for k in range(i + 1, min(n, i + bw + 1)):
            v -= lb[k - i, i] * y[k]
        y[i] = v / lb[0, i]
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
def _direction(ap, ai, ad, lb, bw, s, z, rd, rp, rc):  # noqa: D103
    # P dx + Aᵀdz = −rd, A dx + ds = −rp, Z ds + S dz = −rc.
    n, m = rd.shape[0], rp.shape[0]
    rhs = -rd + _rmatvec(ap, ai, ad, (rc - z * rp) / s, n)
    dx = _solve(lb, bw, rhs)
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
def _normal(pp, pi, pd, ap, ai, ad, w, bw):  # noqa: D103
    # P + Aᵀ·diag(w)·A in lower band storage (and a tiny diagonal).
    n, m = pp.shape[0] - 1, ap.shape[0] - 1
    mb = np.zeros((bw + 1, n))
    for r in range(n):
        mb[0, r] += _REGULARISATION
        for p in range(pp[r], pp[r + 1]):
            c = pi[p]
            if c <= r:
                mb[r - c, c] += pd[p]
    for r in range(m):
        for p in range(ap[r], ap[r + 1]):
            cp, vp = ai[p], ad[p] * w[r]
            for k in range(ap[r], ap[r + 1]):
                ck = ai[k]
                if ck <= cp:
                    mb[cp - ck, ck] += vp * ad[k]
    return mb


@numba.njit(cache=True, nogil=True)
def solve_step(pp, pi, pd, q, ap, ai, ad, b, bw, tol, max_iter, scale):  # noqa: D103
    # P (CSR, full symmetric), A (CSR), both in the per-waypoint order; bw: the half bandwidth
    # of P + AᵀA; the gap is relative to max(1, |objective|, scale). Returns (code, x,
    # iterations).
    n, m = q.shape[0], b.shape[0]
    # The start of CVXOPT's coneqp: x minimises ½xᵀPx + qᵀx + ½‖Ax − b‖², s = b − Ax and
    # z = Ax − b, each shifted inside its cone when it is not.
    x = np.zeros(n)
    s = np.ones(m)
    z = np.ones(m)
    lb = _normal(pp, pi, pd, ap, ai, ad, np.ones(m), bw)
    if _factor(lb, bw):
        x = _solve(lb, bw, _rmatvec(ap, ai, ad, b, n) - q)
        z = _matvec(ap, ai, ad, x, m) - b
        s = -z
        if m:
            low = s.min()
            if low <= 0.0:
                s += 1.0 - low
            low = z.min()
            if low <= 0.0:
                z += 1.0 - low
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
            return OK, x, it
        if worst < best:
            best, best_x = worst, x.copy()
        elif worst > _STALL * best and best <= _NEAR * tol:
            break  # rounding: the dual residual grows again
        mb = _normal(pp, pi, pd, ap, ai, ad, z / s, bw)
        # A factorisation lost to rounding (large z/s on nearly dependent rows) is tried again
        # with a larger diagonal, relative to the largest: the direction stays a descent one.
        big = mb[0].max()
        lb = mb.copy()
        shift = _REGULARISATION
        while not _factor(lb, bw):
            shift *= 1e3
            if shift > _MAX_SHIFT:
                return (OK if best <= _NEAR * tol else FAILED), best_x, it
            lb[:] = mb
            for r in range(n):
                lb[0, r] += shift * big
        mb = lb
        mu = gap / m
        dx, ds, dz = _direction(ap, ai, ad, mb, bw, s, z, rd, rp, s * z)
        alpha = min(1.0, _longest(s, ds), _longest(z, dz))
        mu_aff = ((s + alpha * ds) @ (z + alpha * dz)) / m
        sigma = (mu_aff / mu) ** 3
        rc = s * z + ds * dz - sigma * mu
        dx, ds, dz = _direction(ap, ai, ad, mb, bw, s, z, rd, rp, rc)
        alpha = min(1.0, _STEP_TO_BOUNDARY * min(_longest(s, ds), _longest(z, dz)))
        x = x + alpha * dx
        s = s + alpha * ds
        z = z + alpha * dz
        if not (np.isfinite(x).all() and np.isfinite(z).all()):
            return FAILED, best_x, it
    return (OK if best <= _NEAR * tol else CAP), best_x, it + 1
