"""Compiled reassignment loop of the ``banded`` back-end (the ``fast`` extra): one actor or many.

The rounds of :func:`formulations.reassign.run` for a QP without order pairs (no monotone
progress): the exact solve with the assignment fixed, J from the arrays (the formula of
:func:`formulations.build.objective`) and the reassignment Π_G(y_t) of every waypoint (ties to
the smallest arc, the rule of :func:`us_core.geometry.project`), until the assignment stops
changing. τ_t enters only λ_t‖y_t − a_t − τ_t d_t‖², so a round solves for y alone (2H
unknowns, bandwidth 5): a free τ_t leaves λ_t times the squared distance to the segment's line,
a τ_t at a bound the distance to that end. Primal-dual active-set steps on the τ bounds, seeded
by the exact stitch's τ in the first round and by the last round's active set after it, each
one factor (kept through the steps and rounds, recomputed from the first waypoint whose block
changed) and one solve, until the KKT error is at rounding level; projected Newton on the whole
QP (:func:`formulations._banded_numba.solve_kept`) when they do not end there.
:mod:`formulations.banded_compiled` turns the outcome into the loop's result and checks the
last assignment with us_core's own projection; :func:`run_batch` runs the loops of many actors
on their stacked rows. Every call allocates its own arrays and releases the GIL. ImportError
without numba.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from formulations._banded_linalg_numba import YBAND, backward5, factor5, factor_state, forward5
from formulations._banded_numba import _INERT, _KKT_TOL, CAP, FAILED, OK, solve_kept
from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder

# Ties of the projection: a segment within this of the least squared distance counts as tied,
# and the first of the tied ones (smallest arc length) wins (us_core's tie rule).
_TIE_RTOL = 1e-12
_TIE_ATOL = 1e-20
# Runs of segments share a bounding box; a box farther than the best value so far by more than
# this margin (rounding of the two squared distances) cannot hold the minimiser or a tie.
_RUN = 8
# Active-set steps of a round in y alone before projected Newton on the whole QP takes over.
_STEPS = 10
_PRUNE_RTOL = 1e-9
_PRUNE_ATOL = 1e-18

#: How the loop stopped (the first field of :func:`run_loop`'s result).
CONVERGED, FAILED_FIRST, FAILED_LATER, RAISED, CAPPED = 0, 1, 2, 3, 4


@numba.njit(cache=True, nogil=True)
def objective(prefix, goal, means, prec, lam, w, anchor, has_anchor):  # noqa: D103
    # J of local-frame arrays, term by term (formulations.build.objective).
    h = prefix.shape[0]
    prior = 0.0
    near = 0.0
    for t in range(h):
        d0 = prefix[t, 0] - means[t, 0]
        d1 = prefix[t, 1] - means[t, 1]
        prior += d0 * (prec[t, 0, 0] * d0 + prec[t, 0, 1] * d1)
        prior += d1 * (prec[t, 1, 0] * d0 + prec[t, 1, 1] * d1)
        e0 = prefix[t, 0] - goal[t, 0]
        e1 = prefix[t, 1] - goal[t, 1]
        near += lam[t] * (e0 * e0 + e1 * e1)
    smooth = 0.0
    if w != 0.0 and h + (1 if has_anchor else 0) >= 3:
        first = -1 if has_anchor else 0
        for r in range(first, h - 2):
            # Second difference of chain points r, r+1, r+2 (chain point −1 is the anchor).
            for c in range(2):
                a = anchor[c] if r < 0 else prefix[r, c]
                dd = a - 2.0 * prefix[r + 1, c] + prefix[r + 2, c]
                smooth += dd * dd
        smooth *= w
    return prior + near + smooth


@numba.njit(cache=True, nogil=True)
def boxes(gsx, gsy, gvx, gvy, nseg):  # noqa: D103
    # Bounding boxes of runs of _RUN segments, (4, C): min x, min y, max x, max y of run c.
    nc = (nseg + _RUN - 1) // _RUN
    out = np.empty((4, nc))
    for c in range(nc):
        out[0, c] = out[1, c] = np.inf
        out[2, c] = out[3, c] = -np.inf
        for k in range(c * _RUN, min(nseg, (c + 1) * _RUN)):
            for x, y in ((gsx[k], gsy[k]), (gsx[k] + gvx[k], gsy[k] + gvy[k])):
                out[0, c] = min(out[0, c], x)
                out[1, c] = min(out[1, c], y)
                out[2, c] = max(out[2, c], x)
                out[3, c] = max(out[3, c], y)
    return out


@numba.njit(cache=True, nogil=True)
def project(prefix, origin, gsx, gsy, gvx, gvy, gil2, nseg, box, seg, taus, qs, ts):  # noqa: D103
    # Π_G(prefix + origin) into seg, taus: the least squared distance over the segments, then
    # the first segment within the tie tolerance of it. A run of segments whose box (boxes)
    # is farther than the bound (with a margin for rounding) cannot hold either and is not
    # evaluated; the previous waypoint's segment gives the first bound. qs, ts: scratch
    # (K,); the runs evaluated are listed, and only their segments are searched for the first
    # one tied.
    seed = 0
    nc = box.shape[1]
    runs = np.empty(nc, dtype=np.int64)
    far = np.empty(nc)
    for t in range(prefix.shape[0]):
        px = prefix[t, 0] + origin[0]
        py = prefix[t, 1] + origin[1]
        for c in range(nc):
            # The squared distances to all boxes at once (a loop without branches).
            dx = max(max(box[0, c] - px, px - box[2, c]), 0.0)
            dy = max(max(box[1, c] - py, py - box[3, c]), 0.0)
            far[c] = dx * dx + dy * dy
        best = np.inf
        count = 0
        home = seed // _RUN
        for step in range(nc + 1):
            c = home if step == 0 else step - 1
            if step > 0 and c == home:
                continue
            if far[c] > best * (1.0 + _PRUNE_RTOL) + _PRUNE_ATOL:
                continue
            runs[count] = c
            count += 1
            for k in range(c * _RUN, min(nseg, (c + 1) * _RUN)):
                rx = px - gsx[k]
                ry = py - gsy[k]
                tk = min(max((rx * gvx[k] + ry * gvy[k]) * gil2[k], 0.0), 1.0)
                ex = rx - tk * gvx[k]
                ey = ry - tk * gvy[k]
                qs[k] = ex * ex + ey * ey
                ts[k] = tk
                best = min(best, qs[k])
        lim = best * (1.0 + _TIE_RTOL) + _TIE_ATOL
        first = nseg
        for r in range(count):
            c = runs[r]
            if c * _RUN >= first:
                continue
            for k in range(c * _RUN, min(nseg, (c + 1) * _RUN)):
                if qs[k] <= lim:
                    first = min(first, k)
                    break
        if first < nseg:  # always, for a finite prefix
            seg[t] = first
            taus[t] = ts[first]
            seed = first


@numba.njit(cache=True, nogil=True)
def _base(means, p00, p01, p11, w, anchor, has_anchor):  # noqa: D103
    # The QP's y-part without the goal term (2P + the smoothness's), in the upper band storage
    # mb[5 + i − j, j] of the per-waypoint order (y_tx, y_ty), and its right-hand side 2Pm
    # (minus the anchor's linear term): the same in every round.
    h = means.shape[0]
    n = 2 * h
    mb = np.zeros((YBAND + 1, n))
    ry = np.empty(n)
    for t in range(h):
        i = 2 * t
        mx, my = means[t, 0], means[t, 1]
        mb[5, i] = 2.0 * p00[t]
        mb[5, i + 1] = 2.0 * p11[t]
        mb[4, i + 1] = 2.0 * p01[t]
        ry[i] = 2.0 * (p00[t] * mx + p01[t] * my)
        ry[i + 1] = 2.0 * (p01[t] * mx + p11[t] * my)
    w2 = 2.0 * w
    for r in range(1, h - 1):
        # Row y_{r−1} − 2y_r + y_{r+1}, per coordinate: the products of its coefficients.
        c0 = 2 * (r - 1)
        for e in range(2):
            mb[5, c0 + e] += w2
            mb[3, c0 + 2 + e] += -2.0 * w2
            mb[1, c0 + 4 + e] += w2
            mb[5, c0 + 2 + e] += 4.0 * w2
            mb[3, c0 + 4 + e] += -2.0 * w2
            mb[5, c0 + 4 + e] += w2
    if has_anchor and h >= 2:
        # Row y_0 − 2y_1 + y_2 with y_0 the anchor: (−2, 1) on the first two waypoints.
        for e in range(2):
            mb[5, e] += 4.0 * w2
            mb[3, 2 + e] += -2.0 * w2
            mb[5, 2 + e] += w2
        ry[0] += 4.0 * w * anchor[0]
        ry[1] += 4.0 * w * anchor[1]
        ry[2] -= 2.0 * w * anchor[0]
        ry[3] -= 2.0 * w * anchor[1]
    return mb, ry


@numba.njit(cache=True, nogil=True)
def _round(mb, ry, off_max, lam, starts, vectors, region, fixv, state, limit):  # noqa: D103
    # The QP of one assignment with τ eliminated: a free τ_t leaves λ_t·dist²(y_t, line of
    # the segment), a fixed one λ_t‖y_t − a_t − τ_t d_t‖²; primal-dual active-set steps on the
    # τ bounds from ``region`` (0 free, 1 at 0, 2 at 1, 3 inert at fixv) until the KKT error
    # is at rounding level. ``state`` (_state) holds the matrix and right-hand side of the
    # last solve, its factor and forward solve, and how many of their leading entries hold.
    # Returns (code: OK, CAP after ``limit`` steps, FAILED; or −1 when not converged within
    # limit), steps, kkt; state's y and taus receive the last iterate.
    fb, rb, ub, inv, z, y, taus, pre, moved, valid = state
    h = lam.shape[0]
    n = 2 * h
    scale = max(1.0, off_max)
    for t in range(h):
        # Per waypoint: a free τ_t's block 2λ_t n nᵀ and right-hand side 2Pm + 2λ_t n nᵀ a_t
        # (n the segment's normal over its length), 1/‖d‖², 2λ‖d‖², those of τ_t at 0 and 1.
        l2 = 2.0 * lam[t]
        dx, dy = vectors[t, 0], vectors[t, 1]
        ax, ay = starts[t, 0], starts[t, 1]
        i = 2 * t
        dd = dx * dx + dy * dy
        scale = max(scale, abs(mb[5, i] + l2), abs(mb[5, i + 1] + l2))
        scale = max(scale, abs(l2 * dx), abs(l2 * dy), l2 * dd)
        scale = max(scale, abs(ry[i] + l2 * ax), abs(ry[i + 1] + l2 * ay))
        scale = max(scale, abs(l2 * (dx * ax + dy * ay)))
        if region[t] != 3:
            c = l2 / dd
            e = c * (dy * ax - dx * ay)
            pre[t, 0], pre[t, 1], pre[t, 2] = c * dy * dy, -c * dx * dy, c * dx * dx
            pre[t, 3], pre[t, 4] = ry[i] + e * dy, ry[i + 1] - e * dx
            pre[t, 5], pre[t, 6] = 1.0 / dd, l2 * dd
            pre[t, 7], pre[t, 8] = ry[i] + l2 * ax, ry[i + 1] + l2 * ay
            pre[t, 9], pre[t, 10] = ry[i] + l2 * (ax + dx), ry[i + 1] + l2 * (ay + dy)
        moved[t] = t
    count = h  # the waypoints whose region may have changed since the last solve
    kkt = np.inf
    for it in range(1, limit + 1):
        first = n  # the first entry of the matrix that changed
        first_b = n  # ... of the right-hand side
        for m in range(count):
            # Waypoint t's blocks of the matrix and of the right-hand side for its region.
            t = moved[m]
            i = 2 * t
            r = region[t]
            if r == 0:
                b00, b01, b11, r0, r1 = pre[t, 0], pre[t, 1], pre[t, 2], pre[t, 3], pre[t, 4]
            else:
                l2 = 2.0 * lam[t]
                b00, b01, b11 = l2, 0.0, l2
                if r == 1:
                    r0, r1 = pre[t, 7], pre[t, 8]
                elif r == 2:
                    r0, r1 = pre[t, 9], pre[t, 10]
                else:
                    v = fixv[t]
                    r0 = ry[i] + l2 * (starts[t, 0] + v * vectors[t, 0])
                    r1 = ry[i + 1] + l2 * (starts[t, 1] + v * vectors[t, 1])
            v00 = mb[5, i] + b00
            v01 = mb[4, i + 1] + b01
            v11 = mb[5, i + 1] + b11
            if v00 != fb[5, i] or v01 != fb[4, i + 1] or v11 != fb[5, i + 1]:
                fb[5, i] = v00
                fb[4, i + 1] = v01
                fb[5, i + 1] = v11
                first = min(first, i)
            if r0 != rb[i] or r1 != rb[i + 1]:
                rb[i] = r0
                rb[i + 1] = r1
                first_b = min(first_b, i)
        valid[0] = min(valid[0], first)
        valid[1] = min(valid[1], first, first_b)
        if valid[0] < n:
            valid[0] = factor5(fb, ub, inv, valid[0])
            if valid[0] < n:
                valid[1] = min(valid[1], valid[0])
                return FAILED, it, np.nan
        forward5(ub, inv, rb, z, valid[1])
        valid[1] = n
        backward5(ub, inv, z, y)
        kkt = 0.0
        for t in range(h):
            r = region[t]
            if r == 3:
                continue
            ex = y[2 * t] - starts[t, 0]
            ey = y[2 * t + 1] - starts[t, 1]
            tt = (ex * vectors[t, 0] + ey * vectors[t, 1]) * pre[t, 5]
            taus[t] = tt
            if r == 0:
                kkt = max(kkt, -tt, tt - 1.0)
            else:
                kkt = max(kkt, pre[t, 6] * (tt if r == 1 else 1.0 - tt) / scale)
        done = kkt <= _KKT_TOL
        if not done and it < limit:
            count = 0
            for t in range(h):
                r = region[t]
                if r != 3:
                    tt = taus[t]
                    nr = 1 if tt < 0.0 else (2 if tt > 1.0 else 0)
                    if nr != r:
                        region[t] = nr
                        moved[count] = t
                        count += 1
            continue
        for t in range(h):
            r = region[t]
            taus[t] = min(max(taus[t], 0.0), 1.0) if r == 0 else (fixv[t] if r == 3 else r - 1.0)
        return (OK if done else -1), it, kkt
    return -1, 0, kkt


@numba.njit(cache=True, nogil=True)
def _state(mb):  # noqa: D103
    # A round's arrays kept through the loop (see _round): the matrix (from mb), right-hand
    # side, factor, 1/diag, forward solve, y, τ, per-waypoint constants, the waypoints to
    # place; the leading columns of the factor and of the forward solve that hold.
    n = mb.shape[1]
    h = n // 2
    return (
        mb.copy(), np.zeros(n), np.empty((n, YBAND + 1)), np.empty(n), np.empty(n),
        np.empty(n), np.empty(h), np.empty((h, 11)), np.empty(h, dtype=np.int64),
        np.zeros(2, dtype=np.int64),
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _reported(  # noqa: D103
    mb, ry, means, p00, p01, p11, lam, starts, vectors, w, anchor, has_anchor, x, taus
):
    # The QP's own objective ½xᵀPx + qᵀx + c at (x, taus), x the prefix (h, 2), from its
    # parts: ½yᵀ(mb + 2Λ)y, the τ terms of the goal term, the linear terms and the constant.
    h = lam.shape[0]
    obj = 0.0
    for j in range(2 * h):
        yj = x[j // 2, j % 2]
        s = 0.5 * mb[5, j] * yj
        for o in range(1, min(j, YBAND) + 1):
            s += mb[5 - o, j] * x[(j - o) // 2, (j - o) % 2]
        obj += yj * s
    for t in range(h):
        lt = lam[t]
        yx, yy = x[t, 0], x[t, 1]
        tau = taus[t]
        dx, dy = vectors[t, 0], vectors[t, 1]
        ax, ay = starts[t, 0], starts[t, 1]
        mx, my = means[t, 0], means[t, 1]
        obj += lt * (yx * yx + yy * yy) - 2.0 * lt * tau * (dx * yx + dy * yy)
        obj += lt * (dx * dx + dy * dy) * tau * tau + 2.0 * lt * (dx * ax + dy * ay) * tau
        obj -= (ry[2 * t] + 2.0 * lt * ax) * yx + (ry[2 * t + 1] + 2.0 * lt * ay) * yy
        obj += mx * (p00[t] * mx + p01[t] * my) + my * (p01[t] * mx + p11[t] * my)
        obj += lt * (ax * ax + ay * ay)
    if has_anchor and h >= 2:
        obj += w * (anchor[0] * anchor[0] + anchor[1] * anchor[1])
    return obj


@numba.njit(cache=True, nogil=True)
def run_loop(  # noqa: D103
    means, prec, lam, w, anchor, has_anchor, origin, gsx, gsy, gvx, gvy, gil2, nseg,
    seg0, tau0, prefix0, max_rounds, max_iter,
):  # fmt: skip
    # Returns (stop, rounds, solver iterations, history, best round, its code, kkt, primal,
    # QP objective, segments, taus, prefix, goal points, the last round's kkt and primal, J of
    # a round that raised it). A round takes up to _STEPS active-set steps (max_iter if
    # fewer), then projected Newton with max_iter (solve_kept without duals to start from:
    # no primal-dual steps, 0 of them).
    h = means.shape[0]
    n = 2 * h
    p00 = np.empty(h)
    p01 = np.empty(h)
    p11 = np.empty(h)
    for t in range(h):
        p00[t] = prec[t, 0, 0]
        p01[t] = 0.5 * (prec[t, 0, 1] + prec[t, 1, 0])
        p11[t] = prec[t, 1, 1]
    mb, ry = _base(means, p00, p01, p11, w, anchor, has_anchor)
    off_max = 0.0
    for o in range(YBAND):
        for j in range(n):
            off_max = max(off_max, abs(mb[o, j]))
    state = _state(mb)
    y, taus = state[5], state[6]
    region = np.empty(h, dtype=np.int64)
    fixv = np.empty(h)
    seg = seg0.copy()
    tau = tau0.copy()
    warm = prefix0.copy()
    starts = np.empty((h, 2))
    vectors = np.empty((h, 2))
    prefix = np.empty((h, 2))
    goal = np.empty((h, 2))
    new_seg = np.empty(h, dtype=np.int64)
    new_tau = np.empty(h)
    qs = np.empty(nseg)
    ts = np.empty(nseg)
    box = boxes(gsx, gsy, gvx, gvy, nseg)
    history = np.empty(max_rounds)
    best_seg = seg0.copy()
    best_tau = np.full(h, np.nan)
    best_prefix = np.full((h, 2), np.nan)
    best_goal = np.full((h, 2), np.nan)
    best_starts = np.empty((h, 2))
    best_vectors = np.empty((h, 2))
    accepted = 0
    best_round = 0
    best_code = 0
    best_kkt = np.nan
    best_total = np.inf
    kkt = np.nan
    raised = np.nan
    iterations = 0
    rounds = 0
    stop = CAPPED
    for t in range(h):
        v = min(max(tau[t], 0.0), 1.0)
        region[t] = 1 if v <= 0.0 else (2 if v >= 1.0 else 0)
    for r in range(1, max_rounds + 1):
        for t in range(h):
            k = seg[t]
            starts[t, 0] = gsx[k] - origin[0]
            starts[t, 1] = gsy[k] - origin[1]
            vectors[t, 0] = gvx[k]
            vectors[t, 1] = gvy[k]
            fixv[t] = min(max(tau[t], 0.0), 1.0)
            dx, dy = gvx[k], gvy[k]
            if 2.0 * lam[t] * (dx * dx + dy * dy) <= _INERT:
                region[t] = 3
            elif region[t] == 3:
                region[t] = 0
        limit = max(1, min(_STEPS, max_iter))
        code, its, kkt = _round(mb, ry, off_max, lam, starts, vectors, region, fixv, state, limit)
        for t in range(h):
            prefix[t, 0] = y[2 * t]
            prefix[t, 1] = y[2 * t + 1]
        if code == -1 and its == max_iter:
            code = CAP
        elif code == -1:
            # Projected Newton on the whole QP from the round's start (solve_kept's path).
            x0 = np.empty(3 * h)
            for t in range(h):
                x0[2 * t] = warm[t, 0]
                x0[2 * t + 1] = warm[t, 1]
                x0[2 * h + t] = fixv[t]
            none = np.zeros(0, dtype=np.int64)
            x, code, extra, kkt, _, _, _ = solve_kept(
                means, p00, p01, p11, lam, starts, vectors, w, anchor, has_anchor, x0,
                np.zeros(h), np.ones(h), none, none, np.zeros(h), False,
                np.zeros(h, dtype=np.bool_), np.zeros(h, dtype=np.bool_),
                np.zeros(0, dtype=np.bool_), False, 0, max_iter, factor_state(3 * h),
            )  # fmt: skip
            its += extra
            for t in range(h):
                prefix[t, 0] = x[2 * t]
                prefix[t, 1] = x[2 * t + 1]
                taus[t] = min(max(x[2 * h + t], 0.0), 1.0)
                if region[t] != 3:
                    region[t] = 1 if taus[t] <= 0.0 else (2 if taus[t] >= 1.0 else 0)
        rounds = r
        iterations += its
        finite = True
        for t in range(h):
            if not (math.isfinite(prefix[t, 0]) and math.isfinite(prefix[t, 1])):
                finite = False
            if not math.isfinite(taus[t]):
                finite = False
        if code == FAILED or not finite:
            stop = FAILED_FIRST if accepted == 0 else FAILED_LATER
            break
        for t in range(h):
            goal[t, 0] = starts[t, 0] + taus[t] * vectors[t, 0]
            goal[t, 1] = starts[t, 1] + taus[t] * vectors[t, 1]
        j = objective(prefix, goal, means, prec, lam, w, anchor, has_anchor)
        if accepted > 0 and j > best_total:
            stop = RAISED
            raised = j
            break
        history[accepted] = j
        accepted += 1
        best_round, best_code, best_kkt = r, code, kkt
        best_total = j
        best_seg[:] = seg
        best_starts[:] = starts
        best_vectors[:] = vectors
        best_tau[:] = taus
        best_prefix[:] = prefix
        best_goal[:] = goal
        project(prefix, origin, gsx, gsy, gvx, gvy, gil2, nseg, box, new_seg, new_tau, qs, ts)
        same = True
        for t in range(h):
            if new_seg[t] != seg[t]:
                same = False
        if same:
            stop = CONVERGED
            break
        # The next round starts from this one's active set where the segment stays, and
        # from the projection's τ (at an end: at that bound) where it changes.
        for t in range(h):
            if new_seg[t] != seg[t]:
                region[t] = 1 if new_tau[t] <= 0.0 else (2 if new_tau[t] >= 1.0 else 0)
        seg[:] = new_seg
        tau[:] = new_tau
        warm[:] = prefix
    best_reported = np.nan
    if accepted > 0:
        best_reported = _reported(
            mb, ry, means, p00, p01, p11, lam, best_starts, best_vectors, w, anchor, has_anchor,
            best_prefix, best_tau,
        )  # fmt: skip
    return (
        stop, rounds, iterations, history[:accepted], best_round, best_code, best_kkt,
        False, best_reported, best_seg, best_tau, best_prefix, best_goal, kkt, False,
        raised,
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def run_batch(  # noqa: D103
    means, prec, lam, w, anchors, has_anchor, origins, gsx, gsy, gvx, gvy, gil2, nseg, goff,
    seg0, tau0, prefix0, off, max_rounds, max_iter,
):  # fmt: skip
    # run_loop for actor i on rows off[i]:off[i + 1] of the stacked waypoint arrays and entries
    # goff[i]:goff[i] + nseg[i] of the stacked segment arrays, one after another. Returns the
    # scalars per actor (A, 11: stop, rounds, iterations, best round, its code, kkt, primal,
    # QP objective, last kkt, last primal, raised), the accepted rounds per actor and their J
    # (A, max_rounds), and the stacked segments, taus, prefixes and goal points.
    a = off.shape[0] - 1
    n = off[a]
    scalars = np.empty((a, 11))
    accepted = np.zeros(a, dtype=np.int64)
    history = np.full((a, max_rounds), np.nan)
    seg = np.empty(n, dtype=np.int64)
    taus = np.empty(n)
    prefix = np.empty((n, 2))
    goal = np.empty((n, 2))
    for i in range(a):
        lo, hi = off[i], off[i + 1]
        g0, g1 = goff[i], goff[i] + nseg[i]
        out = run_loop(
            means[lo:hi], prec[lo:hi], lam[lo:hi], w, anchors[i], has_anchor[i], origins[i],
            gsx[g0:g1], gsy[g0:g1], gvx[g0:g1], gvy[g0:g1], gil2[g0:g1], nseg[i],
            seg0[lo:hi], tau0[lo:hi], prefix0[lo:hi], max_rounds, max_iter,
        )  # fmt: skip
        stop, rounds, iters, hist, best_round, code, kkt, primal, reported = out[:9]
        s, t, p, gp, last_kkt, last_primal, raised = out[9:]
        scalars[i, 0] = stop
        scalars[i, 1] = rounds
        scalars[i, 2] = iters
        scalars[i, 3] = best_round
        scalars[i, 4] = code
        scalars[i, 5] = kkt
        scalars[i, 6] = 1.0 if primal else 0.0
        scalars[i, 7] = reported
        scalars[i, 8] = last_kkt
        scalars[i, 9] = 1.0 if last_primal else 0.0
        scalars[i, 10] = raised
        accepted[i] = hist.shape[0]
        history[i, : hist.shape[0]] = hist
        seg[lo:hi] = s
        taus[lo:hi] = t
        prefix[lo:hi] = p
        goal[lo:hi] = gp
    return scalars, accepted, history, seg, taus, prefix, goal
