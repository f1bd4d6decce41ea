"""Compiled twins of the kernels in :mod:`us_core._kernels` and the fused stitch pipeline.

Numba (the ``fast`` extra) compiles the projections, the footprint scores and the per-waypoint
solve over the segment arrays of :class:`~us_core._packed.PackedGoals`. Same inputs and tie rule
as the numpy kernels, so the results agree to rounding. Importing this module without numba
raises ``ModuleNotFoundError``, and :mod:`us_core._kernels` then keeps the numpy path; the numpy
kernels, the dispatch and the packing live there and in :mod:`us_core._packed`.

One compilation per kernel: numba compiles a kernel anew for every new combination of array
types, and an array's type includes its layout (C, F or any), its dtype and whether it is
read-only. So every array a kernel reads goes through :func:`kernel_array`: a writable
C-contiguous array of the kernel's dtype, the given one when it is that already, else a copy
(the frozen arrays of the inputs, a Fortran-ordered trajectory, a slice). A 2-point goal, a
Fortran-ordered trajectory, a frozen input or a fresh batch array then reach the same
compiled code. Writable, not read-only, because numba's dispatcher types writable arrays on
its fast path (a read-only argument costs about 0.4 µs more per call). The kernels never write
their inputs; the arrays they return are allocated inside them.
"""

from __future__ import annotations

import types
from typing import Any, Final

import numba
import numpy as np
from numpy.typing import NDArray

from us_core._packed import CHUNK, TIE_ATOL, TIE_RTOL, FloatArray, IntArray, PackedGoals
from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder

# Division by zero gives inf or NaN, as in the numpy kernels, instead of raising (numba's
# "python" model checks every division: without it the per-waypoint solve takes 0.83× the time).
# On checked inputs no divisor here is zero: segments are ≥ 1e-9 m (GoalPath merges closer
# points), covariances positive definite (det(I + λΣ) ≥ 1), c > 0.
ERRORS: Final = "numpy"  # Final: the Literal numba.njit takes

# Pruning: runs of CHUNK segments with their bounding boxes (PackedGoals.boxes). No point of a
# run is nearer than its box, and (g − p)ᵀW(g − p) ≥ λ_min(W)·‖g − p‖², so a run whose box bound
# exceeds the best value so far (with a margin for rounding) cannot hold the minimiser or a tie.
_PRUNE_RTOL = 1e-9
_PRUNE_ATOL = 1e-18


@numba.njit(cache=True, error_model=ERRORS, inline="always")
def _box_d2(px, py, gbb, i, c):
    dx = max(max(gbb[i, c, 0] - px, px - gbb[i, c, 2]), 0.0)
    dy = max(max(gbb[i, c, 1] - py, py - gbb[i, c, 3]), 0.0)
    return dx * dx + dy * dy


@numba.njit(cache=True, error_model=ERRORS, inline="always")
def _lambda_min(w00, w01, w11):
    """Least eigenvalue of a symmetric 2×2 matrix, shrunk a little to stay a lower bound."""
    half = 0.5 * (w00 + w11)
    d = np.sqrt((0.5 * (w00 - w11)) ** 2 + w01 * w01)
    return max(half - d, 0.0) * (1.0 - 1e-9)


@numba.njit(cache=True, error_model=ERRORS, inline="always")
def _seg_euclid(px, py, i, k, gsx, gsy, gvx, gvy, gil2):
    rx = px - gsx[i, k]
    ry = py - gsy[i, k]
    vx = gvx[i, k]
    vy = gvy[i, k]
    t = (rx * vx + ry * vy) * gil2[i, k]
    t = min(max(t, 0.0), 1.0)
    ex = rx - t * vx
    ey = ry - t * vy
    return t, ex * ex + ey * ey


@numba.njit(cache=True, error_model=ERRORS, inline="always")
def _seg_mahal(px, py, w00, w01, w11, i, k, gsx, gsy, gvx, gvy):
    rx = px - gsx[i, k]
    ry = py - gsy[i, k]
    vx = gvx[i, k]
    vy = gvy[i, k]
    wvx = w00 * vx + w01 * vy
    wvy = w01 * vx + w11 * vy
    dwd = vx * wvx + vy * wvy
    t = (rx * wvx + ry * wvy) / dwd
    t = min(max(t, 0.0), 1.0)
    ex = rx - t * vx
    ey = ry - t * vy
    return t, w00 * ex * ex + 2.0 * w01 * ex * ey + w11 * ey * ey


@numba.njit(cache=True, error_model=ERRORS, inline="always")
def _seg_value(px, py, w00, w01, w11, euclid, i, k, gsx, gsy, gvx, gvy, gil2):
    if euclid:
        return _seg_euclid(px, py, i, k, gsx, gsy, gvx, gvy, gil2)
    return _seg_mahal(px, py, w00, w01, w11, i, k, gsx, gsy, gvx, gvy)


@numba.njit(cache=True, error_model=ERRORS, inline="always")
def _search(
    px, py, w00, w01, w11, euclid, i, gsx, gsy, gvx, gvy, gil2, gbb, nseg, best, want_arg, seed
):  # fmt: skip
    """Least value over path i's segments (and, with ``want_arg``, its segment and tau).

    The metric is Euclidean when ``euclid``, else (g − p)ᵀW(g − p); ``best`` is an upper bound
    already known (np.inf for none). Runs are visited nearest box first, then in order, skipping
    those that cannot reach the best so far. With ``want_arg`` a second look at the segments
    before the best one finds the first (smallest arc length) within the tie tolerance; a
    skipped run's values all exceed it. Returns (segment, tau, value); segment −1 when nothing
    beat ``best``. No buffers: stores into scratch arrays defeat the compiler's alias analysis.

    A ``seed`` segment (≥ 0; −1 for none), e.g. the previous waypoint's, is evaluated first and
    its run visited first instead of the nearest box: a near seed prunes most runs at once.
    The result is the same: the least value is the least over all segments whatever the order,
    and the segment returned is the first one within the tie tolerance of it.
    """
    kn = nseg[i]
    nc = (kn + CHUNK - 1) // CHUNK
    lmin = 1.0 if euclid else _lambda_min(w00, w01, w11)
    kbest = -1
    tbest = 0.0
    if seed >= 0:
        first = seed // CHUNK
        t, q = _seg_value(px, py, w00, w01, w11, euclid, i, seed, gsx, gsy, gvx, gvy, gil2)
        if q < best:
            best = q
            kbest = seed
            tbest = t
    else:
        first = 0
        bmin = np.inf
        for c in range(nc):
            b = _box_d2(px, py, gbb, i, c)
            if b < bmin:
                bmin = b
                first = c
    for step in range(nc + 1):
        c = first if step == 0 else step - 1
        if step > 0 and c == first:
            continue
        if lmin * _box_d2(px, py, gbb, i, c) > best * (1.0 + _PRUNE_RTOL) + _PRUNE_ATOL:
            continue
        for k in range(c * CHUNK, min(kn, (c + 1) * CHUNK)):
            t, q = _seg_value(px, py, w00, w01, w11, euclid, i, k, gsx, gsy, gvx, gvy, gil2)
            if q < best:
                best = q
                kbest = k
                tbest = t
    if not want_arg or kbest < 0:
        return kbest, tbest, best
    lim = best * (1.0 + TIE_RTOL) + TIE_ATOL
    for c in range(kbest // CHUNK + 1):
        if lmin * _box_d2(px, py, gbb, i, c) > lim * (1.0 + _PRUNE_RTOL) + _PRUNE_ATOL:
            continue
        for k in range(c * CHUNK, min(kbest, (c + 1) * CHUNK)):
            t, q = _seg_value(px, py, w00, w01, w11, euclid, i, k, gsx, gsy, gvx, gvy, gil2)
            if q <= lim:
                return k, t, q
    return kbest, tbest, best


@numba.njit(cache=True, error_model=ERRORS, inline="always")
def _project_one(px, py, i, gsx, gsy, gvx, gvy, gil2, gbb, nseg, seed):
    """Euclidean projection of one point on path i: (segment, tau, d2); ``seed`` as in _search."""
    return _search(px, py, 1.0, 0.0, 1.0, True, i, gsx, gsy, gvx, gvy, gil2, gbb, nseg, np.inf,
                   True, seed)  # fmt: skip


# --- The per-function kernels behind us_core._kernels (public geometry functions).


@numba.njit(cache=True, error_model=ERRORS)
def _project(points, weights, euclid, gsx, gsy, gvx, gvy, gil2, gbb, nseg):
    """Projection of each actor's points on its path; ``weights`` unread when ``euclid``."""
    a, n = points.shape[0], points.shape[1]
    seg = np.zeros((a, n), dtype=np.int64)
    taus = np.zeros((a, n))
    vals = np.zeros((a, n))
    for i in range(a):
        for j in range(n):
            w00, w01, w11 = 1.0, 0.0, 1.0
            if not euclid:
                w00, w01, w11 = weights[i, j, 0, 0], weights[i, j, 0, 1], weights[i, j, 1, 1]
            seg[i, j], taus[i, j], vals[i, j] = _search(
                points[i, j, 0], points[i, j, 1], w00, w01, w11, euclid, i,
                gsx, gsy, gvx, gvy, gil2, gbb, nseg, np.inf, True, -1,
            )  # fmt: skip
    return seg, taus, vals


# A weights argument of the right type for the Euclidean calls (never read).
_NO_WEIGHTS = np.zeros((0, 0, 2, 2))


@numba.njit(cache=True, error_model=ERRORS)
def _min_mahal(vertices, weights, actors, gsx, gsy, gvx, gvy, gil2, gbb, nseg):
    out = np.empty(vertices.shape[0])
    for r in range(vertices.shape[0]):
        best = np.inf
        for j in range(vertices.shape[1]):
            _k, _t, best = _search(
                vertices[r, j, 0], vertices[r, j, 1], weights[r, 0, 0], weights[r, 0, 1],
                weights[r, 1, 1], False, actors[r], gsx, gsy, gvx, gvy, gil2, gbb, nseg, best,
                False, -1,
            )  # fmt: skip
        out[r] = best
    return out


def _call(kernel: object) -> Any:
    """A compiled kernel as a plain callable (numba's stub types its dispatcher too narrowly)."""
    return kernel


def kernel_array(x: Any, dtype: type = np.float64) -> Any:
    """``x`` as a writable C-contiguous array of ``dtype``: the one layout every kernel sees.

    ``x`` itself when it is one already (the kernels only read it), else a copy.
    """
    if (
        isinstance(x, np.ndarray)
        and x.dtype == dtype
        and x.flags.c_contiguous
        and x.flags.writeable
    ):
        return x
    return np.array(x, dtype=dtype, order="C")


def soa(goals: PackedGoals) -> tuple[FloatArray, ...]:
    """Start x, y, vector x, y and 1/length², each a C-contiguous (A, K) array.

    Structure of arrays: the segment loops then read memory in order (about twice as fast as
    reading the interleaved (A, K, 2) arrays).
    """
    return goals.kernel_arrays[:5]


def goal_arrays(goals: PackedGoals) -> tuple[Any, ...]:
    """The segment arrays, boxes and segment counts the kernels take, in their layout."""
    return goals.kernel_arrays[:7]


def min_mahalanobis(
    vertices: FloatArray, weights: FloatArray, actors: IntArray, goals: PackedGoals
) -> FloatArray:
    """Compiled :func:`us_core._kernels.min_mahalanobis_np` (without the whitening)."""
    arr = kernel_array
    return _call(_min_mahal)(
        arr(vertices), arr(weights), arr(actors, np.int64), *goal_arrays(goals)
    )


def project_euclidean(
    points: FloatArray, goals: PackedGoals
) -> tuple[IntArray, FloatArray, FloatArray]:
    """Compiled :func:`us_core._kernels.project_euclidean_np`."""
    return _call(_project)(kernel_array(points), _NO_WEIGHTS, True, *goal_arrays(goals))


def project_mahalanobis(
    points: FloatArray, weights: FloatArray, goals: PackedGoals
) -> tuple[IntArray, FloatArray, FloatArray]:
    """Compiled :func:`us_core._kernels.project_mahalanobis_np`."""
    return _call(_project)(kernel_array(points), kernel_array(weights), False, *goal_arrays(goals))


# --- The fused pipeline: footprints, intersection, scores, breakaway, pull norms (stage 1) and
# --- solve, objective, posterior, extension samples (stage 2), one compiled call each. The
# --- arithmetic mirrors the numpy pipeline of us_core.stitch operation by operation.

_CORNERS = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])


@numba.njit(cache=True, error_model=ERRORS)
def _orient(ax, ay, bx, by, cx, cy):
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


@numba.njit(cache=True, error_model=ERRORS)
def _on_segment(ax, ay, bx, by, cx, cy):
    """Whether c lies in the bounding box of ab (used once c is collinear with ab)."""
    return min(ax, bx) <= cx <= max(ax, bx) and min(ay, by) <= cy <= max(ay, by)


@numba.njit(cache=True, error_model=ERRORS)
def _segments_touch(ax, ay, bx, by, cx, cy, dx, dy):
    d1 = _orient(cx, cy, dx, dy, ax, ay)
    d2 = _orient(cx, cy, dx, dy, bx, by)
    d3 = _orient(ax, ay, bx, by, cx, cy)
    d4 = _orient(ax, ay, bx, by, dx, dy)
    if ((d1 > 0 and d2 < 0) or (d1 < 0 and d2 > 0)) and (
        (d3 > 0 and d4 < 0) or (d3 < 0 and d4 > 0)
    ):
        return True
    if d1 == 0 and _on_segment(cx, cy, dx, dy, ax, ay):
        return True
    if d2 == 0 and _on_segment(cx, cy, dx, dy, bx, by):
        return True
    if d3 == 0 and _on_segment(ax, ay, bx, by, cx, cy):
        return True
    return d4 == 0 and _on_segment(ax, ay, bx, by, dx, dy)


@numba.njit(cache=True, error_model=ERRORS)
def _polygon_hits_path(poly, i, gsx, gsy, gvx, gvy, gbb, nseg):
    """Whether the closed polygon (V, 2) meets actor i's polyline (touching counts)."""
    v = poly.shape[0]
    # The bounding box in one loop (reductions over column views cost more than the test).
    minx = maxx = poly[0, 0]
    miny = maxy = poly[0, 1]
    for j in range(1, v):
        minx = min(minx, poly[j, 0])
        maxx = max(maxx, poly[j, 0])
        miny = min(miny, poly[j, 1])
        maxy = max(maxy, poly[j, 1])
    kn = nseg[i]
    for c in range((kn + CHUNK - 1) // CHUNK):
        if gbb[i, c, 2] < minx or gbb[i, c, 0] > maxx or gbb[i, c, 3] < miny or gbb[i, c, 1] > maxy:
            continue
        for k in range(c * CHUNK, min(kn, (c + 1) * CHUNK)):
            if _segment_hits_polygon(poly, v, i, k, gsx, gsy, gvx, gvy, minx, maxx, miny, maxy):
                return True
    return _path_inside_polygon(poly, v, i, gsx, gsy)


@numba.njit(cache=True, error_model=ERRORS)
def _segment_hits_polygon(poly, v, i, k, gsx, gsy, gvx, gvy, minx, maxx, miny, maxy):
    """Whether segment k of actor i's path meets an edge of the polygon."""
    ax = gsx[i, k]
    ay = gsy[i, k]
    bx = ax + gvx[i, k]
    by = ay + gvy[i, k]
    if max(ax, bx) < minx or min(ax, bx) > maxx or max(ay, by) < miny or min(ay, by) > maxy:
        return False
    for j in range(v):
        cx = poly[j, 0]
        cy = poly[j, 1]
        dx = poly[(j + 1) % v, 0]
        dy = poly[(j + 1) % v, 1]
        if _segments_touch(ax, ay, bx, by, cx, cy, dx, dy):
            return True
    return False


@numba.njit(cache=True, error_model=ERRORS)
def _path_inside_polygon(poly, v, i, gsx, gsy):
    """With no edge meeting the path, it is wholly inside or outside: test its first vertex."""
    px = gsx[i, 0]
    py = gsy[i, 0]
    inside = False
    for j in range(v):
        cx = poly[j, 0]
        cy = poly[j, 1]
        dx = poly[(j + 1) % v, 0]
        dy = poly[(j + 1) % v, 1]
        if (cy > py) != (dy > py):
            if px < (dx - cx) * (py - cy) / (dy - cy) + cx:
                inside = not inside
    return inside


@numba.njit(cache=True, error_model=ERRORS)
def _headings(means, n, out):
    """Directions of numpy.gradient(means[:n], axis=0), carrying over steps < 1e-6 m."""
    if n < 2:
        for t in range(n):
            out[t] = 0.0
        return
    last = -1
    first = -1
    for t in range(n):
        if t == 0:
            gx = means[1, 0] - means[0, 0]
            gy = means[1, 1] - means[0, 1]
        elif t == n - 1:
            gx = means[n - 1, 0] - means[n - 2, 0]
            gy = means[n - 1, 1] - means[n - 2, 1]
        else:
            gx = (means[t + 1, 0] - means[t - 1, 0]) / 2.0
            gy = (means[t + 1, 1] - means[t - 1, 1]) / 2.0
        if np.hypot(gx, gy) >= 1e-6:
            out[t] = np.arctan2(gy, gx)
            last = t
            if first < 0:
                first = t
        elif last >= 0:
            out[t] = out[last]
        else:
            out[t] = np.nan
    for t in range(n):
        if np.isnan(out[t]):
            out[t] = out[first] if first >= 0 else 0.0


def _stage_scores(
    means,
    prec,
    hs,
    kind,
    dims,
    psi_given,
    has_psi,
    verts,
    mahalanobis,
    alpha,
    rows,
    gsx,
    gsy,
    gvx,
    gvy,
    gil2,
    gbb,
    nseg,
):
    """Scores (A, H), breakaways (A,) and pull norms ‖Σ⁻¹(μ − Π_G(μ))‖ (A, H).

    ``kind`` per actor: 0 the point μ_t, 1 a rectangle of ``dims`` along the headings,
    2 the explicit footprints in ``verts``. Actor i's path is row ``rows[i]`` of the goal arrays
    (actors that share a path share its row).
    """
    a, h = means.shape[0], means.shape[1]
    scores = np.zeros((a, h))
    pull = np.zeros((a, h))
    big_t = np.zeros(a, dtype=np.int64)
    for i in numba.prange(a):
        psi = np.empty(h)
        rect = np.empty((4, 2))
        point = np.empty((1, 2))
        n = hs[i]
        r = numba.uint64(rows[i])  # unsigned: an index numba need not wrap around
        if kind[i] == 1:
            if has_psi[i]:
                psi[:n] = psi_given[i, :n]
            else:
                _headings(means[i], n, psi)
        near = -1  # the segment nearest the previous mean: the seed of this waypoint's searches
        for t in range(n):
            mx = means[i, t, 0]
            my = means[i, t, 1]
            p00 = prec[i, t, 0, 0]
            p01 = prec[i, t, 0, 1]
            p10 = prec[i, t, 1, 0]
            p11 = prec[i, t, 1, 1]
            near, tt, _ = _project_one(mx, my, r, gsx, gsy, gvx, gvy, gil2, gbb, nseg, near)
            rx = mx - (gsx[r, near] + tt * gvx[r, near])
            ry = my - (gsy[r, near] + tt * gvy[r, near])
            pull[i, t] = np.hypot(p00 * rx + p01 * ry, p10 * rx + p11 * ry)
            if kind[i] == 0:
                point[0, 0] = mx
                point[0, 1] = my
                poly = point
            elif kind[i] == 1:
                c = np.cos(psi[t])
                s = np.sin(psi[t])
                for j in range(4):
                    lx = _CORNERS[j, 0] * dims[i, 0]
                    ly = _CORNERS[j, 1] * dims[i, 1]
                    rect[j, 0] = mx + (lx * c - ly * s)
                    rect[j, 1] = my + (lx * s + ly * c)
                poly = rect
            else:
                poly = verts[i, t]
            if kind[i] != 0 and _polygon_hits_path(poly, r, gsx, gsy, gvx, gvy, gbb, nseg):
                scores[i, t] = 1.0
            else:
                best = np.inf
                for j in range(poly.shape[0]):
                    px = poly[j, 0]
                    py = poly[j, 1]
                    if mahalanobis:
                        _k, _t, best = _search(
                            px, py, p00, p01, p11, False, r, gsx, gsy, gvx, gvy, gil2, gbb,
                            nseg, best, False, near,
                        )  # fmt: skip
                    else:
                        k, tt, _ = _project_one(
                            px, py, r, gsx, gsy, gvx, gvy, gil2, gbb, nseg, near
                        )
                        ex = gsx[r, k] + tt * gvx[r, k] - px
                        ey = gsy[r, k] + tt * gvy[r, k] - py
                        q = p00 * ex * ex + (p01 + p10) * ex * ey + p11 * ey * ey
                        if q < best:
                            best = q
                scores[i, t] = np.exp(-0.5 * best)
            if scores[i, t] >= alpha:
                big_t[i] = t + 1
    return scores, big_t, pull


def _renamed(func: Any, name: str) -> Any:
    """``func`` as a function of its own name: a compilation of its own in numba's cache.

    numba's cache index keys a compilation by the function's name, line, bytecode and argument
    types, not by ``parallel``: the serial and threaded compilations of one function share an
    entry, and a process would load whichever was saved first (the threaded one, under the
    serial name, starts threads for one actor).
    """
    out = types.FunctionType(
        func.__code__.replace(co_name=name), func.__globals__, name, func.__defaults__
    )
    out.__qualname__ = name
    out.__doc__ = func.__doc__
    return out


# One body, two compilations: serial for one actor (no thread start-up), threads over the actors
# of a batch. Each actor writes only its own rows, so both give the same numbers. The serial one
# releases the GIL (callers may run batches on threads of their own).
stage_scores = numba.njit(cache=True, error_model=ERRORS, nogil=True)(_stage_scores)
stage_scores_parallel = numba.njit(cache=True, error_model=ERRORS, parallel=True)(
    _renamed(_stage_scores, "_stage_scores_parallel")
)


@numba.njit(cache=True, error_model=ERRORS, inline="always")
def _shrunk_inverse(la, cov, i, t):
    """The entries of Σ = cov[i, t] and of (I + λΣ)⁻¹: s00, s01, s10, s11, i00, i01, i10, i11."""
    s00 = cov[i, t, 0, 0]
    s01 = cov[i, t, 0, 1]
    s10 = cov[i, t, 1, 0]
    s11 = cov[i, t, 1, 1]
    m00 = la * s00 + 1.0
    m01 = la * s01
    m10 = la * s10
    m11 = la * s11 + 1.0
    det = m00 * m11 - m01 * m10
    return s00, s01, s10, s11, m11 / det, -m01 / det, -m10 / det, m00 / det


@numba.njit(cache=True, error_model=ERRORS, inline="always")
def _pulled(mx, my, gx, gy, la, i00, i01, i10, i11):
    """The point g + (I + λΣ)⁻¹(μ − g); μ itself where λ = 0 (``solvers.closed_form``'s form)."""
    if la == 0.0:
        return mx, my
    dx = mx - gx
    dy = my - gy
    return i00 * dx + i01 * dy + gx, i10 * dx + i11 * dy + gy


@numba.njit(cache=True, error_model=ERRORS, inline="always")
def _extend(
    lx, ly, r, seed, samples_j, sample_distance, gsx, gsy, gvx, gvy, gil2, gbb, lengths,
    seg_arcs, vert_arcs, nseg, total, samples, on_path,
):  # fmt: skip
    """The extension samples from (lx, ly) on path r into ``samples``, ``on_path`` (J, ...).

    Returns the arc length after which the rest of G follows; ``seed`` as in :func:`_search`.
    """
    k0, t0, d2 = _project_one(lx, ly, r, gsx, gsy, gvx, gvy, gil2, gbb, nseg, seed)
    px = gsx[r, k0] + t0 * gvx[r, k0]
    py = gsy[r, k0] + t0 * gvy[r, k0]
    sigma = seg_arcs[r, k0] + t0 * lengths[r, k0]
    cross = gvx[r, k0] * (ly - py) - gvy[r, k0] * (lx - px)
    side = 1.0 if cross > 0 else (-1.0 if cross < 0 else 0.0)
    e = side * np.sqrt(d2)
    count = 0
    kn = nseg[r]
    # k: how many interior vertices have arc length up to the sample's (at most K − 1). The
    # vertex arcs never decrease along the path and the samples' arcs increase, so each count
    # goes on from the last one (the same count as comparing every vertex again).
    below = 0
    for j in range(samples_j):
        jj = j + 1.0
        arc = sigma + jj * sample_distance
        on = arc <= total[r] + 1e-9
        on_path[j] = on
        if on:
            count += 1
        while below + 1 < kn and vert_arcs[r, below + 1] <= arc:
            below += 1
        k = below
        seg_len = lengths[r, k]
        tt = min(max((arc - seg_arcs[r, k]) / seg_len, 0.0), 1.0)
        qx = gsx[r, k] + tt * gvx[r, k]
        qy = gsy[r, k] + tt * gvy[r, k]
        ux = gvx[r, k] / seg_len
        uy = gvy[r, k] / seg_len
        shrink = e * (1.0 - jj / samples_j)
        samples[j, 0] = qx + shrink * (-uy)
        samples[j, 1] = qy + shrink * ux
    return sigma + count * sample_distance if count > 0 else sigma


def _stage_solve(
    means, cov, prec, lam, pull, big_t, lambda0, c, default_decay, hs, exact, iterations,
    samples_j, sample_distance, rows, gsx, gsy, gvx, gvy, gil2, gbb, lengths, seg_arcs, vert_arcs,
    nseg, total,
):  # fmt: skip
    """Prefix, goal points, segments, arcs, last steps, objective, posterior, extension samples.

    Then per actor how many samples lie on the path (the first ones) and the first vertex of
    G after the extension (the rest of the path). With ``default_decay`` the schedule
    λ0 + (t − T)·pull/c is computed here into ``lam`` (f(t) = 1/(t − T)); otherwise ``lam``
    holds the caller's schedule. The last step ‖y^M − y^{M−1}‖ is 0 for the exact solver and
    where λ_t = 0. Actor i's path is row ``rows[i]`` of the goal arrays.
    """
    a, h = means.shape[0], means.shape[1]
    if default_decay:
        for i in range(a):
            for t in range(h):
                lam[i, t] = lambda0
                if t + 1 > big_t[i]:
                    lam[i, t] += ((t + 1 - big_t[i]) * pull[i, t]) / c
    y = np.zeros((a, h, 2))
    g = np.zeros((a, h, 2))
    seg = np.zeros((a, h), dtype=np.int64)
    arcs = np.zeros((a, h))
    steps = np.zeros((a, h))
    obj = np.zeros((a, h))
    post = np.zeros((a, h, 2, 2))
    samples = np.zeros((a, samples_j, 2))
    on_path = np.zeros((a, samples_j), dtype=np.bool_)
    after = np.zeros(a)
    ons = np.zeros(a, dtype=np.int64)
    rest = np.zeros(a, dtype=np.int64)
    for i in numba.prange(a):
        r = numba.uint64(rows[i])  # unsigned: an index numba need not wrap around
        kk = -1  # the goal segment of the last waypoint or iteration: the next searches' seed
        for t in range(hs[i]):
            la = lam[i, t]
            s00, s01, s10, s11, i00, i01, i10, i11 = _shrunk_inverse(la, cov, i, t)
            mx = means[i, t, 0]
            my = means[i, t, 1]
            if exact:
                # Unseeded: the weighted optimum can sit far from the last one's segment, and the
                # nearest box is then the better first run (measured on the benchmark scenes).
                kk, tt, _q = _search(
                    mx, my, i00, i01, i11, False, r, gsx, gsy, gvx, gvy, gil2, gbb, nseg,
                    np.inf, True, -1,
                )  # fmt: skip
                gx = gsx[r, kk] + tt * gvx[r, kk]
                gy = gsy[r, kk] + tt * gvy[r, kk]
                yx, yy = _pulled(mx, my, gx, gy, la, i00, i01, i10, i11)
            else:
                yx = mx
                yy = my
                tt = 0.0
                gx = 0.0
                gy = 0.0
                qx = yx
                qy = yy
                for _ in range(iterations):
                    kk, tt, _d = _project_one(yx, yy, r, gsx, gsy, gvx, gvy, gil2, gbb, nseg, kk)
                    gx = gsx[r, kk] + tt * gvx[r, kk]
                    gy = gsy[r, kk] + tt * gvy[r, kk]
                    qx = yx
                    qy = yy
                    yx, yy = _pulled(mx, my, gx, gy, la, i00, i01, i10, i11)
                if la != 0.0:
                    steps[i, t] = np.hypot(yx - qx, yy - qy)
            y[i, t, 0] = yx
            y[i, t, 1] = yy
            g[i, t, 0] = gx
            g[i, t, 1] = gy
            seg[i, t] = kk
            arcs[i, t] = seg_arcs[r, kk] + tt * lengths[r, kk]
            _k, _t, d2 = _search(
                yx, yy, 1.0, 0.0, 1.0, True, r, gsx, gsy, gvx, gvy, gil2, gbb, nseg, np.inf,
                False, kk,
            )  # fmt: skip
            dx = yx - mx
            dy = yy - my
            p00 = prec[i, t, 0, 0]
            p01 = prec[i, t, 0, 1]
            p10 = prec[i, t, 1, 0]
            p11 = prec[i, t, 1, 1]
            obj[i, t] = (p00 * dx * dx + (p01 + p10) * dx * dy + p11 * dy * dy) + la * d2
            q00 = i00 * s00 + i01 * s10
            q01 = i00 * s01 + i01 * s11
            q10 = i10 * s00 + i11 * s10
            q11 = i10 * s01 + i11 * s11
            post[i, t, 0, 0] = 0.5 * (q00 + q00)
            post[i, t, 0, 1] = 0.5 * (q01 + q10)
            post[i, t, 1, 0] = 0.5 * (q10 + q01)
            post[i, t, 1, 1] = 0.5 * (q11 + q11)
        # Extension from y_H.
        n = hs[i]
        after[i] = _extend(
            y[i, n - 1, 0], y[i, n - 1, 1], r, seg[i, n - 1], samples_j, sample_distance,
            gsx, gsy, gvx, gvy, gil2, gbb, lengths, seg_arcs, vert_arcs, nseg, total,
            samples[i], on_path[i],
        )  # fmt: skip
        ons[i], rest[i] = _path_counts(on_path[i], after[i], r, vert_arcs, nseg)
    return y, g, seg, arcs, steps, obj, post, samples, ons, rest


@numba.njit(cache=True, error_model=ERRORS, inline="always")
def _path_counts(on_path, after, r, vert_arcs, nseg):
    """The samples on the path (they come first) and the first vertex of G after ``after``.

    ``us_core.extension.rest_start``: the vertices with arc length up to ``after`` plus the
    end's rounding (1e-9 m, ``extension._END_TOL``) are not the rest.
    """
    on = 0
    for j in range(on_path.shape[0]):
        if on_path[j]:
            on += 1
    first = 0
    for m in range(nseg[r] + 1):
        if vert_arcs[r, m] <= after + 1e-9:
            first += 1
    return on, first


stage_solve = numba.njit(cache=True, error_model=ERRORS, nogil=True)(_stage_solve)
stage_solve_parallel = numba.njit(cache=True, error_model=ERRORS, parallel=True)(
    _renamed(_stage_solve, "_stage_solve_parallel")
)


@numba.njit(cache=True, error_model=ERRORS)
def _continue(means, cov, lam, start, max_steps, tol, gsx, gsy, gvx, gvy, gil2, gbb, nseg):
    """The alternating iteration of :func:`_stage_solve` from ``start``, per waypoint of actor 0.

    Each waypoint runs until a step is shorter than ``tol`` or ``max_steps`` steps are taken.
    """
    h = means.shape[1]
    y = np.zeros((1, h, 2))
    g = np.zeros((1, h, 2))
    count = np.zeros((1, h), dtype=np.int64)
    last = np.zeros((1, h))
    kk = -1  # the last goal segment: the seed of the next projection
    for t in range(h):
        la = lam[0, t]
        s00, s01, s10, s11, i00, i01, i10, i11 = _shrunk_inverse(la, cov, 0, t)
        mx = means[0, t, 0]
        my = means[0, t, 1]
        yx = start[0, t, 0]
        yy = start[0, t, 1]
        gx = 0.0
        gy = 0.0
        step = 0.0
        n = 0
        while n < max_steps:
            kk, tt, _d = _project_one(yx, yy, 0, gsx, gsy, gvx, gvy, gil2, gbb, nseg, kk)
            gx = gsx[0, kk] + tt * gvx[0, kk]
            gy = gsy[0, kk] + tt * gvy[0, kk]
            nx, ny = _pulled(mx, my, gx, gy, la, i00, i01, i10, i11)
            step = 0.0 if la == 0.0 else np.hypot(nx - yx, ny - yy)
            yx = nx
            yy = ny
            n += 1
            if step < tol:
                break
        y[0, t, 0] = yx
        y[0, t, 1] = yy
        g[0, t, 0] = gx
        g[0, t, 1] = gy
        count[0, t] = n
        last[0, t] = step
    return y, g, count, last


def continue_alternating(
    means: FloatArray,
    cov: FloatArray,
    lam: FloatArray,
    start: FloatArray,
    goals: PackedGoals,
    max_steps: int,
    tol: float,
) -> tuple[FloatArray, FloatArray, IntArray, FloatArray]:
    """Compiled :func:`us_core.solvers.continue_packed` (one actor, arrays (1, H, ...))."""
    arr = kernel_array
    return _call(_continue)(
        arr(means), arr(cov), arr(lam), arr(start), int(max_steps), float(tol), *goal_arrays(goals)
    )


@numba.njit(cache=True, error_model=ERRORS)
def _extension_one(last, samples_j, sample_distance, gsx, gsy, gvx, gvy, gil2, gbb, nseg,
                   lengths, seg_arcs, vert_arcs, total):  # fmt: skip
    samples = np.zeros((samples_j, 2))
    on_path = np.zeros(samples_j, dtype=np.bool_)
    after = _extend(
        last[0], last[1], 0, -1, samples_j, sample_distance, gsx, gsy, gvx, gvy, gil2, gbb,
        lengths, seg_arcs, vert_arcs, nseg, total, samples, on_path,
    )  # fmt: skip
    on, first = _path_counts(on_path, after, 0, vert_arcs, nseg)
    return samples, on_path, after, on, first


def extension_one(
    last: FloatArray, goals: PackedGoals, samples_j: int, sample_distance: float
) -> tuple[FloatArray, NDArray[np.bool_], float, int, int]:
    """Compiled extension of :func:`us_core.extension.extension_packed` for one path (row 0).

    The samples (J, 2), which lie on the path (J,), the arc after which G follows, how many
    samples lie on the path (the first ones) and the first vertex of G after that arc
    (:func:`us_core.extension.rest_start`): the operations of the compiled pipeline's
    extension, which are the numpy ones.
    """
    ka = goals.kernel_arrays
    return _call(_extension_one)(
        kernel_array(last), int(samples_j), float(sample_distance), *ka[:7], *ka[7:11]
    )
