"""Compiled rows of one convex turn-radius step and the check's thinning (the ``fast`` extra).

:func:`rows` computes what :func:`formulations.turn_rows.linearise` does with numpy (the same
operations in the same order, element by element), in one call: the rows by kind and G's
triplets. :func:`kept` is the walk of :func:`us_core.geometry.thin` and :func:`max_curvature`
:func:`formulations.turning.max_curvature` (the same floats); :func:`linearised` and
:func:`curvature` join them in one call each (one dispatch). Importing this module raises
ImportError when numba is missing.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder


@numba.njit(cache=True, nogil=True)
def _emit(w, points, coefs, off, row_idx, col_idx, vals, e):  # noqa: D103
    # Row w's triplets over its points (the anchor, variable −1, left out); the next free slot.
    for s in range(points.shape[0]):
        v = points[s] - off
        if v >= 0:
            for d in range(2):
                row_idx[e], col_idx[e], vals[e] = w, 2 * v + d, coefs[s, d]
                e += 1
    return e


@numba.njit(cache=True, nogil=True)
def rows(chain, kept, anchored, r_eff, keep_len, drop_len, relax):  # noqa: D103, C901
    # Returns (turn_points, turn_coefs, turn_rhs, turn_plus, keep_points, keep_coefs,
    # keep_rhs, dropped, pred, room, row_idx, col_idx, vals, rhs).
    n_chain = chain.shape[0]
    k = kept.shape[0]
    ns = max(k - 1, 0)
    step = np.empty((ns, 2))
    length = np.empty(ns)
    unit = np.empty((ns, 2))
    for t in range(ns):
        i, j = kept[t], kept[t + 1]
        step[t, 0] = chain[j, 0] - chain[i, 0]
        step[t, 1] = chain[j, 1] - chain[i, 1]
        length[t] = math.hypot(step[t, 0], step[t, 1])
        unit[t, 0] = step[t, 0] / length[t]
        unit[t, 1] = step[t, 1] / length[t]
    keep_points = np.empty((ns, 2), np.int64)
    keep_coefs = np.empty((ns, 2, 2))
    keep_rhs = np.empty(ns)
    for t in range(ns):
        keep_points[t, 0], keep_points[t, 1] = kept[t], kept[t + 1]
        keep_coefs[t, 0, 0], keep_coefs[t, 0, 1] = unit[t, 0], unit[t, 1]
        keep_coefs[t, 1, 0], keep_coefs[t, 1, 1] = -unit[t, 0], -unit[t, 1]
        keep_rhs[t] = length[t] - min(keep_len, length[t])
    # Interior kept points under 2R of mean step (else any turn is allowed).
    nt = max(ns - 1, 0)
    live = np.empty(nt, np.int64)
    n_live = 0
    for t in range(nt):
        ratio = 0.5 * (length[t] + length[t + 1]) / (2.0 * r_eff)
        if ratio < 1.0 - 1e-9:
            live[n_live] = t
            n_live += 1
    turn_points = np.empty((2 * n_live, 3), np.int64)
    turn_coefs = np.empty((2 * n_live, 3, 2))
    turn_rhs = np.empty(2 * n_live)
    turn_plus = np.empty(2 * n_live, np.bool_)
    for r in range(n_live):
        t = live[r]
        a0, a1, b0, b1 = step[t, 0], step[t, 1], step[t + 1, 0], step[t + 1, 1]
        la, lb = length[t], length[t + 1]
        delta = math.atan2(a0 * b1 - a1 * b0, a0 * b0 + a1 * b1)
        la2, lb2 = la**2, lb**2
        ga0, ga1 = a1 / la2, -a0 / la2  # −(−a_y, a_x)/|a|²
        gb0, gb1 = -b1 / lb2, b0 / lb2
        mean = 0.5 * (la + lb)
        ratio = mean / (2.0 * r_eff)
        theta = 2.0 * math.asin(min(1.0, mean / (2.0 * r_eff)))
        slope = 1.0 / (r_eff * math.sqrt(1.0 - ratio**2))
        ta0, ta1 = 0.5 * slope * unit[t, 0], 0.5 * slope * unit[t, 1]
        tb0, tb1 = 0.5 * slope * unit[t + 1, 0], 0.5 * slope * unit[t + 1, 1]
        for q in range(2):
            sign = 1.0 if q == 0 else -1.0
            bound = theta - delta if q == 0 else theta + delta
            ca0, ca1 = sign * ga0 - ta0, sign * ga1 - ta1
            cb0, cb1 = sign * gb0 - tb0, sign * gb1 - tb1
            w = 2 * r + q
            turn_points[w, 0], turn_points[w, 1] = kept[t], kept[t + 1]
            turn_points[w, 2] = kept[t + 2]
            turn_coefs[w, 0, 0], turn_coefs[w, 0, 1] = -ca0, -ca1
            turn_coefs[w, 1, 0], turn_coefs[w, 1, 1] = ca0 - cb0, ca1 - cb1
            turn_coefs[w, 2, 0], turn_coefs[w, 2, 1] = cb0, cb1
            turn_rhs[w] = max(bound, 0.0) if relax else bound
            turn_plus[w] = q == 0
    # Dropped points and the kept point each was dropped against.
    nd = n_chain - k
    dropped = np.empty(nd, np.int64)
    pred = np.empty(nd, np.int64)
    room = np.empty(nd)
    c, last = 0, kept[0] if k else 0
    p = 0
    for i in range(n_chain):
        if p < k and kept[p] == i:
            last = i
            p += 1
            continue
        dropped[c], pred[c] = i, last
        gap = math.hypot(chain[i, 0] - chain[last, 0], chain[i, 1] - chain[last, 1])
        room[c] = max(0.0, drop_len - gap) / math.sqrt(2.0)
        c += 1
    # G's triplets row by row: turn rows (3 points), kept steps (2), then the boxes of the
    # dropped points, (x, +), (x, −), (y, +), (y, −) each over all dropped points.
    off = 1 if anchored else 0
    n_turn = 2 * n_live
    n_rows = n_turn + ns + 4 * nd
    rhs = np.empty(n_rows)
    cap = 6 * n_turn + 4 * ns + 4 * 4 * nd
    row_idx = np.empty(cap, np.int64)
    col_idx = np.empty(cap, np.int64)
    vals = np.empty(cap)
    e = 0
    for w in range(n_turn):
        rhs[w] = turn_rhs[w]
        e = _emit(w, turn_points[w], turn_coefs[w], off, row_idx, col_idx, vals, e)
    for t in range(ns):
        rhs[n_turn + t] = keep_rhs[t]
        e = _emit(n_turn + t, keep_points[t], keep_coefs[t], off, row_idx, col_idx, vals, e)
    for q in range(4):
        coord, sign = q // 2, 1.0 if q % 2 == 0 else -1.0
        for c in range(nd):
            w = n_turn + ns + q * nd + c
            rhs[w] = room[c]
            for s in range(2):
                v = (dropped[c] if s == 0 else pred[c]) - off
                if v >= 0:
                    for d in range(2):
                        coef = 0.0
                        if d == coord:
                            coef = sign if s == 0 else -sign
                        row_idx[e], col_idx[e], vals[e] = w, 2 * v + d, coef
                        e += 1
    return (
        turn_points,
        turn_coefs,
        turn_rhs,
        turn_plus,
        keep_points,
        keep_coefs,
        keep_rhs,
        dropped,
        pred,
        room,
        row_idx[:e],
        col_idx[:e],
        vals[:e],
        rhs,
    )


@numba.njit(cache=True, nogil=True)
def kept(points, min_distance):  # noqa: D103
    n = points.shape[0]
    out = np.empty(n, np.int64)
    if n == 0:
        return out
    out[0] = 0
    c = 1
    for i in range(1, n):
        j = out[c - 1]
        if math.hypot(points[i, 0] - points[j, 0], points[i, 1] - points[j, 1]) >= min_distance:
            out[c] = i
            c += 1
    return out[:c]


@numba.njit(cache=True, nogil=True)
def max_curvature(points, min_distance):  # noqa: D103
    k = kept(points, min_distance)
    best = 0.0
    for t in range(k.shape[0] - 2):
        i, j, m = k[t], k[t + 1], k[t + 2]
        a0, a1 = points[j, 0] - points[i, 0], points[j, 1] - points[i, 1]
        b0, b1 = points[m, 0] - points[j, 0], points[m, 1] - points[j, 1]
        la, lb = math.hypot(a0, a1), math.hypot(b0, b1)
        chord = math.hypot(b0 / lb - a0 / la, b1 / lb - a1 / la)
        best = max(best, chord / (0.5 * (lb + la)))
    return best


@numba.njit(cache=True, nogil=True)
def linearised(chain, anchored, r_eff, keep_len, drop_len, relax, min_step):  # noqa: D103
    # kept() and rows() in one call: (kept, rows' tuple).
    k = kept(chain, min_step)
    return k, rows(chain, k, anchored, r_eff, keep_len, drop_len, relax)


@numba.njit(cache=True, nogil=True)
def curvature(chain, min_step):  # noqa: D103
    # max_curvature() of a finite chain, NaN where a coordinate is not finite.
    for i in range(chain.shape[0]):
        if not (math.isfinite(chain[i, 0]) and math.isfinite(chain[i, 1])):
            return math.nan
    return max_curvature(chain, min_step)


@numba.njit(cache=True, nogil=True)
def assessed(chain, anchored, r_eff, keep_len, drop_len, min_step):  # noqa: D103
    # curvature() and linearised() (not relaxed) of one chain in one call: (κ_max, kept, rows).
    kappa = curvature(chain, min_step)
    k, r = linearised(chain, anchored, r_eff, keep_len, drop_len, False, min_step)
    return kappa, k, r
