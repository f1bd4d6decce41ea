"""Compiled twin of the monotone dynamic program of :mod:`formulations.branch_bound`.

The same recursion and the same arithmetic as :func:`formulations.branch_bound.monotone_minimum`
(the numpy version, which stays the reference and the fallback), in scalar loops: one stage is
a pass over the pieces of the previous one, so the program costs O(H·pieces) with no numpy
call per stage. Importing this module raises ImportError when numba is missing.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def _least(a: float, b: float, q1: float, q2: float) -> float:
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
def monotone_dp(c0, c1, c2, lo, hi, first_seg, first_tau):
    """Least Σ_t q_t(σ_t) over monotone σ on the allowed segments; see the numpy version.

    Returns (status, value, segments, taus); status 1 means a stage outgrew its buffer (the
    caller then runs the numpy version).
    """
    h, k = c0.shape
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
        s0[0, m] = c0[0, kk]
        s1[0, m] = c1[0, kk]
        s2[0, m] = c2[0, kk]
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
            q0 = s0[t - 1, i]
            q1 = s1[t - 1, i]
            q2 = s2[t - 1, i]
            v = _least(a, b, q1, q2)
            mv = q0 + v * (q1 + q2 * v)
            # Parts: [a, x] the constant prev, [x, v] the piece, [v, b] the constant q(v).
            if mv < prev:
                x = a
                if prev < math.inf:
                    qa = q0 + a * (q1 + q2 * a)
                    e = max(qa - prev, 0.0)
                    slope = q1 + 2.0 * q2 * a
                    root = math.sqrt(max(slope * slope - 4.0 * q2 * e, 0.0))
                    denom = root - slope
                    if e > 0.0 and denom > 0.0:
                        x = min(a + 2.0 * e / denom, v)
                record = prev
                prev = mv
                if seg < cut:
                    continue
                m = _emit(t, m, seg, a, x, record, 0.0, 0.0, False, sseg, sa, sb, s0, s1, s2)
                m = _emit(t, m, seg, x, v, q0, q1, q2, False, sseg, sa, sb, s0, s1, s2)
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
            s0[t, i] += c0[t, kk]
            s1[t, i] += c1[t, kk]
            s2[t, i] += c2[t, kk]
        count[t] = m
    best = math.inf
    arg = 0
    argv = 0.0
    for i in range(count[h - 1]):
        v = _least(sa[h - 1, i], sb[h - 1, i], s1[h - 1, i], s2[h - 1, i])
        mv = s0[h - 1, i] + v * (s1[h - 1, i] + s2[h - 1, i] * v)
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
            v = _least(a, b, s1[t, i], s2[t, i])
            mv = s0[t, i] + v * (s1[t, i] + s2[t, i] * v)
            if mv < low:
                low, segments[t], taus[t] = mv, seg, v
    return 0, best, segments, taus
