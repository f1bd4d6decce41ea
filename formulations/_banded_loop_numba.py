"""Compiled reassignment loop of the ``banded`` back-end (the ``fast`` extra): one actor or many.

The rounds of :func:`formulations.reassign.run` for a QP without order pairs (no monotone
progress): the exact solve of :func:`formulations._banded_numba.solve_qp` with the assignment
fixed (:func:`~formulations._banded_numba.solve_kept`, one factor kept through the rounds), J
from the arrays (the formula of :func:`formulations.build.objective`) and the reassignment
Π_G(y_t) of every waypoint (ties to the smallest arc, the rule of
:func:`us_core.geometry.project`), until the assignment stops changing. A round after an
optimal one first takes primal-dual steps seeded by that round's duals (the active set of the
last solution; one factorisation when it still holds), then projected Newton as the first.
:mod:`formulations.banded_compiled` turns the outcome into the loop's result and checks the
last assignment with us_core's own projection; :func:`run_batch` runs the loops of many actors
on their stacked rows. Every call allocates its own arrays and releases the GIL. ImportError
without numba.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from formulations._banded_linalg_numba import factor_state
from formulations._banded_numba import FAILED, OK, solve_kept
from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder

# Ties of the projection: a segment within this of the least squared distance counts as tied,
# and the first of the tied ones (smallest arc length) wins (us_core's tie rule).
_TIE_RTOL = 1e-12
_TIE_ATOL = 1e-20
# Runs of segments share a bounding box; a box farther than the best value so far by more than
# this margin (rounding of the two squared distances) cannot hold the minimiser or a tie.
_RUN = 8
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
    # Bounding boxes (min x, min y, max x, max y) of runs of _RUN segments, (C, 4).
    nc = (nseg + _RUN - 1) // _RUN
    out = np.empty((nc, 4))
    for c in range(nc):
        out[c, 0] = out[c, 1] = np.inf
        out[c, 2] = out[c, 3] = -np.inf
        for k in range(c * _RUN, min(nseg, (c + 1) * _RUN)):
            for x, y in ((gsx[k], gsy[k]), (gsx[k] + gvx[k], gsy[k] + gvy[k])):
                out[c, 0] = min(out[c, 0], x)
                out[c, 1] = min(out[c, 1], y)
                out[c, 2] = max(out[c, 2], x)
                out[c, 3] = max(out[c, 3], y)
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _box_d2(px, py, box, c):
    dx = max(max(box[c, 0] - px, px - box[c, 2]), 0.0)
    dy = max(max(box[c, 1] - py, py - box[c, 3]), 0.0)
    return dx * dx + dy * dy


@numba.njit(cache=True, nogil=True)
def project(prefix, origin, gsx, gsy, gvx, gvy, gil2, nseg, box, seg, taus, qs, ts):  # noqa: D103
    # Π_G(prefix + origin) into seg, taus: the least squared distance over the segments, then
    # the first segment within the tie tolerance of it. A run of segments whose box is farther
    # than the bound (with a margin for rounding) cannot hold either and is not evaluated; the
    # previous waypoint's segment gives the first bound. qs, ts: scratch (K,); the runs
    # evaluated are listed, and only their segments are searched for the first one tied.
    seed = 0
    runs = np.empty(box.shape[0], dtype=np.int64)
    for t in range(prefix.shape[0]):
        px = prefix[t, 0] + origin[0]
        py = prefix[t, 1] + origin[1]
        best = np.inf
        count = 0
        for step in range(box.shape[0] + 1):
            c = seed // _RUN if step == 0 else step - 1
            if step > 0 and c == seed // _RUN:
                continue
            if _box_d2(px, py, box, c) > best * (1.0 + _PRUNE_RTOL) + _PRUNE_ATOL:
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
def run_loop(  # noqa: D103
    means, prec, lam, w, anchor, has_anchor, origin, gsx, gsy, gvx, gvy, gil2, nseg,
    seg0, tau0, prefix0, max_rounds, pdas_iter, max_iter,
):  # fmt: skip
    # Returns (stop, rounds, solver iterations, history, best round, its code, kkt, primal,
    # QP objective, segments, taus, prefix, goal points, the last round's kkt and primal, J of
    # a round that raised it).
    h = means.shape[0]
    p00 = np.empty(h)
    p01 = np.empty(h)
    p11 = np.empty(h)
    for t in range(h):
        p00[t] = prec[t, 0, 0]
        p01[t] = 0.5 * (prec[t, 0, 1] + prec[t, 1, 0])
        p11[t] = prec[t, 1, 1]
    lo = np.zeros(h)
    hi = np.ones(h)
    none = np.zeros(0, dtype=np.int64)
    wl = np.zeros(h, dtype=np.bool_)
    wu = np.zeros(h, dtype=np.bool_)
    wp = np.zeros(0, dtype=np.bool_)
    duals0 = np.zeros(h)
    seg = seg0.copy()
    tau = tau0.copy()
    warm = prefix0.copy()
    starts = np.empty((h, 2))
    vectors = np.empty((h, 2))
    x0 = np.empty(3 * h)
    prefix = np.empty((h, 2))
    taus = np.empty(h)
    goal = np.empty((h, 2))
    new_seg = np.empty(h, dtype=np.int64)
    new_tau = np.empty(h)
    qs = np.empty(nseg)
    ts = np.empty(nseg)
    box = boxes(gsx, gsy, gvx, gvy, nseg)
    # One factor through the rounds: a round recomputes it from the first waypoint whose
    # segment (or binding τ) changed.
    kept = factor_state(3 * h)
    history = np.empty(max_rounds)
    best_seg = seg0.copy()
    best_tau = np.full(h, np.nan)
    best_prefix = np.full((h, 2), np.nan)
    best_goal = np.full((h, 2), np.nan)
    accepted = 0
    best_round = 0
    best_code = 0
    best_kkt = np.nan
    best_primal = False
    best_reported = np.nan
    best_total = np.inf
    kkt = np.nan
    primal = False
    raised = np.nan
    iterations = 0
    rounds = 0
    stop = CAPPED
    seeded = False
    for r in range(1, max_rounds + 1):
        for t in range(h):
            k = seg[t]
            starts[t, 0] = gsx[k] - origin[0]
            starts[t, 1] = gsy[k] - origin[1]
            vectors[t, 0] = gvx[k]
            vectors[t, 1] = gvy[k]
            x0[2 * t] = warm[t, 0]
            x0[2 * t + 1] = warm[t, 1]
            x0[2 * h + t] = min(max(tau[t], 0.0), 1.0)
        x, code, its, kkt, duals, reported, primal = solve_kept(
            means, p00, p01, p11, lam, starts, vectors, w, anchor, has_anchor, x0, lo, hi,
            none, none, duals0, seeded, wl, wu, wp, False, pdas_iter, max_iter, kept,
        )  # fmt: skip
        rounds = r
        iterations += its
        finite = True
        for i in range(3 * h):
            if not math.isfinite(x[i]):
                finite = False
        if code == FAILED or not finite:
            stop = FAILED_FIRST if accepted == 0 else FAILED_LATER
            break
        for t in range(h):
            prefix[t, 0] = x[2 * t]
            prefix[t, 1] = x[2 * t + 1]
            taus[t] = min(max(x[2 * h + t], 0.0), 1.0)
            goal[t, 0] = starts[t, 0] + taus[t] * vectors[t, 0]
            goal[t, 1] = starts[t, 1] + taus[t] * vectors[t, 1]
        j = objective(prefix, goal, means, prec, lam, w, anchor, has_anchor)
        if accepted > 0 and j > best_total:
            stop = RAISED
            raised = j
            break
        history[accepted] = j
        accepted += 1
        best_round, best_code, best_kkt, best_primal = r, code, kkt, primal
        best_reported, best_total = reported, j
        best_seg[:] = seg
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
        # The next round first tries the active set of this one when it was optimal (primal-dual
        # steps seeded by its duals, none where the segment changed); projected Newton from the
        # start when those do not end at a KKT point, as in the first round.
        seeded = code == OK
        for t in range(h):
            duals0[t] = duals[t] if new_seg[t] == seg[t] else 0.0
        seg[:] = new_seg
        tau[:] = new_tau
        warm[:] = prefix
    return (
        stop, rounds, iterations, history[:accepted], best_round, best_code, best_kkt,
        best_primal, best_reported, best_seg, best_tau, best_prefix, best_goal, kkt, primal,
        raised,
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def run_batch(  # noqa: D103
    means, prec, lam, w, anchors, has_anchor, origins, gsx, gsy, gvx, gvy, gil2, nseg, goff,
    seg0, tau0, prefix0, off, max_rounds, pdas_iter, max_iter,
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
            seg0[lo:hi], tau0[lo:hi], prefix0[lo:hi], max_rounds, pdas_iter, max_iter,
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
