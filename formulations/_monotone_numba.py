"""Compiled twin of the monotone dynamic program of :mod:`formulations.monotone` (numba).

The same stages in the same arithmetic order per piece as the numpy version
(``_stages_numpy``: least points, running minima, the three parts of each piece, the merge of
equal runs, the backtracking marks), written as loops over pieces, so the results agree to
rounding (tested to 1e-12). Importing this module raises ImportError when numba is missing, and
:mod:`formulations.monotone` keeps the numpy path.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder

__all__ = ["stages"]


@numba.njit(cache=True, inline="always")
def _least(lo: float, hi: float, r: float, q: float, u: float) -> tuple[float, float]:
    """The piece r + q·(τ − u)²'s smallest least point v in [lo, hi] and its value (``_least``)."""
    v = min(max(u, lo), hi) if q > 0.0 else lo
    return v, r + q * (v - u) ** 2


@numba.njit(cache=True, inline="always")
def _add_vertex(p: Any, j: int, r2: float, q2: float, u2: float) -> None:
    """Piece j of ``p`` plus r2 + q2·(τ − u2)², in place (as ``add_vertex``)."""
    r, q, u = p[2, j], p[3, j], p[4, j]
    qs = q + q2
    if qs > 0.0:
        p[2, j] = r + r2 + (q * q2 / qs) * (u - u2) ** 2
        if q == 0.0:
            p[4, j] = u2
        elif q2 != 0.0:
            p[4, j] = (q * u + q2 * u2) / qs
    else:
        p[2, j] = r + r2 + 0.0
    p[3, j] = qs


@numba.njit(cache=True)
def _grow_int(a: Any, need: int) -> Any:
    if need <= a.shape[0]:
        return a
    out = np.empty(max(need, 2 * a.shape[0]), dtype=np.int64)
    out[: a.shape[0]] = a
    return out


@numba.njit(cache=True)
def _grow_rows(a: Any, need: int) -> Any:
    if need <= a.shape[0]:
        return a
    out = np.empty((max(need, 2 * a.shape[0]), a.shape[1]))
    out[: a.shape[0]] = a
    return out


@numba.njit(cache=True, inline="always")
def _emit(
    parts: Any,
    psegs: Any,
    k: int,
    segment: int,
    lo: float,
    hi: float,
    c0: float,
    c1: float,
    c2: float,
    rec: float,
    rec_tau: float,
    src: float,
) -> int:
    """Append a part of non-zero width; the new count of parts."""
    if hi > lo:
        parts[0, k] = lo
        parts[1, k] = hi
        parts[2, k] = c0
        parts[3, k] = c1
        parts[4, k] = c2
        parts[5, k] = rec
        parts[6, k] = rec_tau
        parts[7, k] = src
        psegs[k] = segment
        return k + 1
    return k


@numba.njit(cache=True)
def stages(coef: Any, k0: int, tau0: float) -> tuple[Any, Any, float, Any]:
    """The dynamic program on ``coef`` (H, 3, K) from (k_0, τ_0 < 1): k_t, τ_t, min, pieces.

    ``coef`` holds r, q, u of each h_t's vertex form r + q·(τ − u)², and so do the pieces.
    """
    h = coef.shape[0]
    nseg = coef.shape[2]
    n = nseg - k0
    seg = np.empty(n, dtype=np.int64)
    p = np.empty((5, n))
    for j in range(n):
        seg[j] = k0 + j
        p[0, j] = 0.0
        p[1, j] = 1.0
        p[2, j] = coef[0, 0, k0 + j]
        p[3, j] = coef[0, 1, k0 + j]
        p[4, j] = coef[0, 2, k0 + j]
    p[0, 0] = tau0
    counts = np.empty(h, dtype=np.int64)
    counts[0] = n
    # Per stage t ≥ 1: the segments and marks (record index, record τ, source) of its pieces.
    offsets = np.zeros(h + 1, dtype=np.int64)
    offsets[1] = n
    store_seg = np.empty(max(4 * n * h, 16), dtype=np.int64)
    store_marks = np.empty((max(4 * n * h, 16), 3))
    store_seg[:n] = seg
    for t in range(1, h):
        v = np.empty(n)
        m = np.empty(n)
        for j in range(n):
            v[j], m[j] = _least(p[0, j], p[1, j], p[2, j], p[3, j], p[4, j])
        # The three parts of each piece, then the merge of equal runs of one segment.
        parts = np.empty((8, 3 * n))
        psegs = np.empty(3 * n, dtype=np.int64)
        prev = math.inf
        record = 0.0
        before = 0.0
        follows = False
        k = 0
        for j in range(n):
            lo, hi, r, q, u = p[0, j], p[1, j], p[2, j], p[3, j], p[4, j]
            if j > 0:
                prev = min(prev, m[j - 1])
            new = m[j] < prev
            before = record if j > 0 else 0.0
            if new:
                record = float(j)
            excess = r + q * (lo - u) ** 2 - prev
            rising = new and excess > 0.0 and not follows
            x = hi
            if rising:
                x = min(max(u - math.sqrt(max(prev - r, 0.0) / q), lo), v[j])
            elif new:
                x = lo
            vb = v[j] if new else hi
            ib = int(before)
            # [lo, x] at the earlier minimum, [x, vb] the piece itself, [vb, hi] at q(v).
            fj = float(j)
            k = _emit(parts, psegs, k, seg[j], lo, x, prev, 0.0, 0.0, before, v[ib], fj)
            k = _emit(parts, psegs, k, seg[j], x, vb, r, q, u, -1.0, 0.0, fj)
            k = _emit(parts, psegs, k, seg[j], vb, hi, m[j], 0.0, 0.0, fj, v[j], fj)
            follows = new and v[j] == hi
        # Merge runs of one segment with equal coefficients.
        out_n = 0
        nseg_arr = np.empty(k, dtype=np.int64)
        np_ = np.empty((5, k))
        marks = np.empty((k, 3))
        for i in range(k):
            start = (
                i == 0
                or psegs[i] != psegs[i - 1]
                or parts[2, i] != parts[2, i - 1]
                or parts[3, i] != parts[3, i - 1]
                or parts[4, i] != parts[4, i - 1]
            )
            if start:
                nseg_arr[out_n] = psegs[i]
                for r in range(5):
                    np_[r, out_n] = parts[r, i]
                marks[out_n, 0] = parts[5, i]
                marks[out_n, 1] = parts[6, i]
                marks[out_n, 2] = parts[7, i]
                out_n += 1
            else:
                np_[1, out_n - 1] = parts[1, i]
        n = out_n
        seg = nseg_arr[:n].copy()
        p = np_[:, :n].copy()
        for j in range(n):
            _add_vertex(p, j, coef[t, 0, seg[j]], coef[t, 1, seg[j]], coef[t, 2, seg[j]])
        counts[t] = n
        offsets[t + 1] = offsets[t] + n
        store_seg = _grow_int(store_seg, offsets[t + 1])
        store_marks = _grow_rows(store_marks, offsets[t + 1])
        store_seg[offsets[t] : offsets[t + 1]] = seg
        store_marks[offsets[t] : offsets[t + 1]] = marks[:n]
    best = 0
    best_m = math.inf
    best_v = 0.0
    for j in range(n):
        vj, mj = _least(p[0, j], p[1, j], p[2, j], p[3, j], p[4, j])
        if mj < best_m:
            best, best_m, best_v = j, mj, vj
    segs = np.empty(h, dtype=np.int64)
    taus = np.empty(h)
    i = best
    kk = seg[i]
    tau = best_v
    segs[h - 1] = kk
    taus[h - 1] = tau
    for t in range(h - 1, 0, -1):
        row = offsets[t] + i
        rec = store_marks[row, 0]
        if rec >= 0.0:
            i = int(rec)
            kk = store_seg[offsets[t - 1] + i]
            tau = store_marks[row, 1]
        else:
            i = int(store_marks[row, 2])
        segs[t - 1] = kk
        taus[t - 1] = tau
    return segs, taus, best_m, counts
