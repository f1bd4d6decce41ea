"""Compiled twins of the projection kernels in :mod:`us_core._kernels` (the ``fast`` extra).

Same inputs, same tie rule, same arithmetic order per segment as the numpy versions, so the
results agree to rounding (tested to 1e-9). Importing this module raises ImportError when numba
is missing, and :mod:`us_core._kernels` then keeps the numpy path.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numba
import numpy as np

from us_core._kernels import TIE_ATOL, TIE_RTOL

if TYPE_CHECKING:
    from us_core._kernels import FloatArray, IntArray, PackedGoals


@numba.njit(cache=True, fastmath=False)
def _euclid(points, starts, vectors, len2, lengths, seg_arcs, nseg):
    a, n = points.shape[0], points.shape[1]
    seg = np.zeros((a, n), dtype=np.int64)
    taus = np.zeros((a, n))
    vals = np.zeros((a, n))
    kmax = starts.shape[1]
    d2s = np.empty(kmax)
    tt = np.empty(kmax)
    for i in range(a):
        kn = nseg[i]
        for j in range(n):
            px = points[i, j, 0]
            py = points[i, j, 1]
            best = np.inf
            for k in range(kn):
                rx = px - starts[i, k, 0]
                ry = py - starts[i, k, 1]
                vx = vectors[i, k, 0]
                vy = vectors[i, k, 1]
                t = (rx * vx + ry * vy) / len2[i, k]
                t = min(max(t, 0.0), 1.0)
                ex = rx - t * vx
                ey = ry - t * vy
                d2 = ex * ex + ey * ey
                d2s[k] = d2
                tt[k] = t
                if d2 < best:
                    best = d2
            lim = best * (1.0 + TIE_RTOL) + TIE_ATOL
            barc = np.inf
            bk = 0
            for k in range(kn):
                if d2s[k] <= lim:
                    arc = seg_arcs[i, k] + tt[k] * lengths[i, k]
                    if arc < barc:
                        barc = arc
                        bk = k
            seg[i, j] = bk
            taus[i, j] = tt[bk]
            vals[i, j] = d2s[bk]
    return seg, taus, vals


@numba.njit(cache=True, fastmath=False)
def _mahal(points, weights, starts, vectors, lengths, seg_arcs, nseg):
    a, n = points.shape[0], points.shape[1]
    seg = np.zeros((a, n), dtype=np.int64)
    taus = np.zeros((a, n))
    vals = np.zeros((a, n))
    kmax = starts.shape[1]
    qs = np.empty(kmax)
    tt = np.empty(kmax)
    for i in range(a):
        kn = nseg[i]
        for j in range(n):
            px = points[i, j, 0]
            py = points[i, j, 1]
            w00 = weights[i, j, 0, 0]
            w01 = weights[i, j, 0, 1]
            w11 = weights[i, j, 1, 1]
            best = np.inf
            for k in range(kn):
                rx = px - starts[i, k, 0]
                ry = py - starts[i, k, 1]
                vx = vectors[i, k, 0]
                vy = vectors[i, k, 1]
                wvx = w00 * vx + w01 * vy
                wvy = w01 * vx + w11 * vy
                dwd = vx * wvx + vy * wvy
                t = (rx * wvx + ry * wvy) / dwd
                t = min(max(t, 0.0), 1.0)
                ex = rx - t * vx
                ey = ry - t * vy
                q = w00 * ex * ex + 2.0 * w01 * ex * ey + w11 * ey * ey
                qs[k] = q
                tt[k] = t
                if q < best:
                    best = q
            lim = best * (1.0 + TIE_RTOL) + TIE_ATOL
            barc = np.inf
            bk = 0
            for k in range(kn):
                if qs[k] <= lim:
                    arc = seg_arcs[i, k] + tt[k] * lengths[i, k]
                    if arc < barc:
                        barc = arc
                        bk = k
            seg[i, j] = bk
            taus[i, j] = tt[bk]
            vals[i, j] = qs[bk]
    return seg, taus, vals


@numba.njit(cache=True, fastmath=False)
def _min_mahal(vertices, weights, actors, starts, vectors, nseg):
    r_count, v_count = vertices.shape[0], vertices.shape[1]
    out = np.empty(r_count)
    for r in range(r_count):
        i = actors[r]
        w00 = weights[r, 0, 0]
        w01 = weights[r, 0, 1]
        w11 = weights[r, 1, 1]
        best = np.inf
        for k in range(nseg[i]):
            vx = vectors[i, k, 0]
            vy = vectors[i, k, 1]
            wvx = w00 * vx + w01 * vy
            wvy = w01 * vx + w11 * vy
            dwd = vx * wvx + vy * wvy
            for j in range(v_count):
                rx = vertices[r, j, 0] - starts[i, k, 0]
                ry = vertices[r, j, 1] - starts[i, k, 1]
                t = (rx * wvx + ry * wvy) / dwd
                t = min(max(t, 0.0), 1.0)
                ex = rx - t * vx
                ey = ry - t * vy
                q = w00 * ex * ex + 2.0 * w01 * ex * ey + w11 * ey * ey
                if q < best:
                    best = q
        out[r] = best
    return out


def min_mahalanobis(
    vertices: FloatArray, weights: FloatArray, actors: IntArray, goals: PackedGoals
) -> FloatArray:
    """Compiled :func:`us_core._kernels.min_mahalanobis_np` (without the whitening)."""
    return _min_mahal(
        np.ascontiguousarray(vertices),
        np.ascontiguousarray(weights),
        np.ascontiguousarray(actors, dtype=np.int64),
        goals.starts,
        goals.vectors,
        goals.nseg,
    )


def project_euclidean(
    points: FloatArray, goals: PackedGoals
) -> tuple[IntArray, FloatArray, FloatArray]:
    """Compiled :func:`us_core._kernels.project_euclidean_np`."""
    return _euclid(
        np.ascontiguousarray(points),
        goals.starts,
        goals.vectors,
        goals.len2,
        goals.lengths,
        goals.seg_arcs,
        goals.nseg,
    )


def project_mahalanobis(
    points: FloatArray, weights: FloatArray, goals: PackedGoals
) -> tuple[IntArray, FloatArray, FloatArray]:
    """Compiled :func:`us_core._kernels.project_mahalanobis_np`."""
    return _mahal(
        np.ascontiguousarray(points),
        np.ascontiguousarray(weights),
        goals.starts,
        goals.vectors,
        goals.lengths,
        goals.seg_arcs,
        goals.nseg,
    )
