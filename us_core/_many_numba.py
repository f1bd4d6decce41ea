"""Compiled kernels over many actors' stacked points, each actor on its own row of a batch.

The Euclidean projection of :func:`us_core.geometry.project_indices` and the extension of
:func:`us_core.extension.full_path_checked` for many actors in one call: the same kernels of
:mod:`us_core._numba` (``_project_one``, ``_extend``) on the same numbers, one row at a time.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numba
import numpy as np

from us_core._numba import _extend, _project_one, kernel_array
from us_core._packed import CHUNK, FloatArray, IntArray, PackedGoals
from us_core.inputs import GoalPath
from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder

__all__ = [
    "boxes",
    "paths_batch",
    "paths_packed",
    "paths_rows",
    "project_batch",
    "project_packed",
    "project_rows",
    "stack",
]


def stack(goals: Sequence[GoalPath]) -> tuple[Any, ...]:
    """The segment arrays of the goals' own packed rows, concatenated, with their offsets.

    The start x, y, vector x, y, 1/length², boxes, segment counts, lengths, segment and vertex
    arcs and path lengths of each goal's ``packed.kernel_arrays`` (row 0), one after the other;
    the kernels put them back into rows (the same floats as each goal's own row). Then the
    segment and box offsets, and the goals' vertices (their K + 1 points each).
    """
    cols = list(zip(*(g.packed.kernel_rows for g in goals), strict=True))
    # Each goal's row 0, kept as views on its packed batch (cheaper than slicing them here).
    rows = tuple(np.concatenate(cols[j]) for j in (0, 1, 2, 3, 4, 5, 7, 8, 9))
    nseg = np.array(cols[6], dtype=np.int64)
    total = np.array(cols[10], dtype=np.float64)
    zero = np.zeros(1, dtype=np.int64)
    koff = np.concatenate((zero, np.cumsum(nseg)))
    coff = np.concatenate((zero, np.cumsum((nseg + CHUNK - 1) // CHUNK)))
    return (*rows, nseg, total, koff, coff, np.concatenate([g.points for g in goals]))


@numba.njit(cache=True, inline="always")
def _lower(a, b):
    # np.minimum of two finite floats: b when they are equal (the sign of a zero included).
    return a if a < b else b


@numba.njit(cache=True, inline="always")
def _upper(a, b):
    # np.maximum of two finite floats: b when they are equal.
    return a if a > b else b


@numba.njit(cache=True, nogil=True)
def boxes(starts, vectors, valid):
    """:attr:`us_core._packed.PackedGoals.boxes` in one pass, the same floats bit for bit.

    Each run's minimum taken in order from its first segment, as numpy's reduction does.
    """
    a, k = valid.shape
    c = (k + CHUNK - 1) // CHUNK
    out = np.empty((a, c, 4))
    for i in range(a):
        for r in range(c):
            lx = ly = np.inf
            hx = hy = -np.inf
            for j in range(r * CHUNK, min(k, (r + 1) * CHUNK)):
                if valid[i, j]:
                    sx, sy = starts[i, j, 0], starts[i, j, 1]
                    ex, ey = sx + vectors[i, j, 0], sy + vectors[i, j, 1]
                    lx, ly = _lower(lx, _lower(sx, ex)), _lower(ly, _lower(sy, ey))
                    hx, hy = _upper(hx, _upper(sx, ex)), _upper(hy, _upper(sy, ey))
            out[i, r, 0], out[i, r, 1], out[i, r, 2], out[i, r, 3] = lx, ly, hx, hy
    return out


@numba.njit(cache=True)
def _pad(flat, off, width):
    """Part r of ``flat`` (at off[r]:off[r + 1]) as row r of an (R, width) array, zero after."""
    out = np.zeros((off.shape[0] - 1, width))
    for r in range(off.shape[0] - 1):
        for k in range(off[r + 1] - off[r]):
            out[r, k] = flat[off[r] + k]
    return out


@numba.njit(cache=True)
def _unstack(sx, sy, vx, vy, il2, boxes, lengths, seg_arcs, vert_arcs, nseg, koff, coff):
    """The rows of :func:`stack`'s arrays: each goal's kernel arrays on its own row."""
    width = max(1, np.max(nseg))
    chunks = (width + CHUNK - 1) // CHUNK
    n = nseg.shape[0]
    gbb = _pad(boxes.ravel(), coff * 4, chunks * 4).reshape((n, chunks, 4))
    voff = koff + np.arange(n + 1)
    return (
        _pad(sx, koff, width), _pad(sy, koff, width), _pad(vx, koff, width),
        _pad(vy, koff, width), _pad(il2, koff, width), gbb, _pad(lengths, koff, width),
        _pad(seg_arcs, koff, width), _pad(vert_arcs, voff, width + 1),
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _project_rows(points, off, rows, seeds, sx, sy, vx, vy, il2, boxes, lengths, seg_arcs,
                  vert_arcs, nseg, total, koff, coff, vertices):  # fmt: skip
    """Segment and τ of points[off[a]:off[a + 1]] on path a for each a in ``rows``."""
    gsx, gsy, gvx, gvy, gil2, gbb, _, _, _ = _unstack(
        sx, sy, vx, vy, il2, boxes, lengths, seg_arcs, vert_arcs, nseg, koff, coff
    )
    return _project_core(points, off, rows, np.arange(nseg.shape[0]), seeds, gsx, gsy, gvx, gvy,
                         gil2, gbb, nseg)  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _project_core(points, off, actors, rows, seeds, gsx, gsy, gvx, gvy, gil2, gbb, nseg):
    """Segment and τ of points[off[a]:off[a + 1]] on path rows[a] for each a in ``actors``.

    ``seeds`` (N,): a segment to try first for each point (−1: none), as in ``_search``: the
    numbers do not depend on it.
    """
    seg = np.zeros(points.shape[0], dtype=np.int64)
    taus = np.zeros(points.shape[0])
    for r in range(actors.shape[0]):
        a = actors[r]
        i = rows[a]
        for n in range(off[a], off[a + 1]):
            seg[n], taus[n], _ = _project_one(
                points[n, 0], points[n, 1], i, gsx, gsy, gvx, gvy, gil2, gbb, nseg, seeds[n]
            )
    return seg, taus


@numba.njit(cache=True, nogil=True)
def project_packed(points, off, actors, rows, seeds, gsx, gsy, gvx, gvy, gil2, gbb, nseg):
    """:func:`_project_core` on a batch's packed goal rows (``PackedGoals.kernel_arrays``)."""
    return _project_core(points, off, actors, rows, seeds, gsx, gsy, gvx, gvy, gil2, gbb, nseg)


@numba.njit(cache=True, nogil=True)
def _paths_rows(points, off, rows, samples_j, sample_distance, end_tol, sx, sy, vx, vy,
                il2, boxes, lengths, seg_arcs, vert_arcs, nseg, total, koff, coff,
                vertices):  # fmt: skip
    """The full path of points[off[a]:off[a + 1]] on path a for a = rows[r], stacked.

    :func:`_paths_core` on the rows of :func:`stack`'s arrays.
    """
    gsx, gsy, gvx, gvy, gil2, gbb, glen, gsa, gva = _unstack(
        sx, sy, vx, vy, il2, boxes, lengths, seg_arcs, vert_arcs, nseg, koff, coff
    )
    return _paths_core(
        points, off, rows, np.arange(nseg.shape[0]), samples_j, sample_distance, end_tol, gsx,
        gsy, gvx, gvy, gil2, gbb, glen, gsa, gva, nseg, total, vertices, koff + np.arange(
            nseg.shape[0] + 1),
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def paths_packed(points, off, actors, rows, samples_j, sample_distance, end_tol, gsx, gsy, gvx,
                 gvy, gil2, gbb, lengths, seg_arcs, vert_arcs, nseg, total, vertices,
                 voff):  # fmt: skip
    """:func:`_paths_core` on a batch's packed goal rows (``PackedGoals.kernel_arrays``)."""
    return _paths_core(
        points, off, actors, rows, samples_j, sample_distance, end_tol, gsx, gsy, gvx, gvy,
        gil2, gbb, lengths, seg_arcs, vert_arcs, nseg, total, vertices, voff,
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _paths_core(points, off, actors, rows, samples_j, sample_distance, end_tol, gsx, gsy, gvx,
                gvy, gil2, gbb, glen, gsa, gva, nseg, total, vertices, voff):  # fmt: skip
    """The full path of points[off[a]:off[a + 1]] on path rows[a] for a = actors[r], stacked.

    Prefix, the extension samples on the path, then the vertices with arc length beyond
    ``after + end_tol`` (:func:`us_core.extension.assemble_path`); path i's vertices are
    ``vertices[voff[i]:voff[i + 1]]``. Returns the stacked paths and their offsets (R + 1,).
    """
    count = actors.shape[0]
    samples = np.zeros((count, samples_j, 2))
    on_path = np.zeros((count, samples_j), dtype=np.bool_)
    first = np.zeros(count, dtype=np.int64)
    poff = np.zeros(count + 1, dtype=np.int64)
    for r in range(count):
        a = actors[r]
        i = rows[a]
        last = off[a + 1] - 1
        after = _extend(
            points[last, 0], points[last, 1], i, -1, samples_j, sample_distance, gsx, gsy, gvx,
            gvy, gil2, gbb, glen, gsa, gva, nseg, total, samples[r], on_path[r],
        )  # fmt: skip
        f = 0
        for m in range(nseg[i] + 1):
            if gva[i, m] <= after + end_tol:
                f += 1
        first[r] = f
        size = off[a + 1] - off[a] + nseg[i] + 1 - f
        for j in range(samples_j):
            if on_path[r, j]:
                size += 1
        poff[r + 1] = poff[r] + size
    out = np.empty((poff[count], 2))
    for r in range(count):
        a = actors[r]
        i = rows[a]
        q = poff[r]
        for n in range(off[a], off[a + 1]):
            out[q, 0] = points[n, 0]
            out[q, 1] = points[n, 1]
            q += 1
        for j in range(samples_j):
            if on_path[r, j]:
                out[q, 0] = samples[r, j, 0]
                out[q, 1] = samples[r, j, 1]
                q += 1
        v0 = voff[i]  # the goal's first vertex
        for m in range(first[r], nseg[i] + 1):
            out[q, 0] = vertices[v0 + m, 0]
            out[q, 1] = vertices[v0 + m, 1]
            q += 1
    return out, poff


def project_rows(
    points: FloatArray,
    off: IntArray,
    rows: IntArray,
    goals: tuple[Any, ...],
    seeds: IntArray | None = None,
) -> tuple[IntArray, FloatArray]:
    """Segments and τ's (N,) of the points of each actor a in ``rows`` on goal a (:func:`stack`).

    Entries of actors not in ``rows`` are 0. ``seeds`` (N,): a segment to try first for each
    point (e.g. an assignment to check), which makes the search shorter, not its result other.
    """
    k: Any = _project_rows
    arr = kernel_array
    first = np.full(points.shape[0], -1, dtype=np.int64) if seeds is None else arr(seeds, np.int64)
    return k(arr(points), arr(off, np.int64), arr(rows, np.int64), first, *goals)


def paths_rows(
    points: FloatArray,
    off: IntArray,
    rows: IntArray,
    goals: tuple[Any, ...],
    samples_j: int,
    sample_distance: float,
    end_tol: float,
) -> tuple[FloatArray, IntArray]:
    """The full paths of the actors in ``rows``, stacked (M, 2), and their offsets (R + 1,)."""
    k: Any = _paths_rows
    arr = kernel_array
    return k(
        arr(points), arr(off, np.int64), arr(rows, np.int64), int(samples_j),
        float(sample_distance), float(end_tol), *goals,
    )  # fmt: skip


def project_batch(
    points: FloatArray,
    off: IntArray,
    actors: IntArray,
    seeds: IntArray,
    goals: PackedGoals,
    rows: IntArray,
) -> tuple[IntArray, FloatArray]:
    """:func:`project_rows` of actor a on row ``rows[a]`` of a batch's packed ``goals``.

    The same kernel on the same floats as on each goal's own row; entries of actors not in
    ``actors`` are 0.
    """
    k: Any = project_packed
    arr = kernel_array
    return k(arr(points), arr(off, np.int64), arr(actors, np.int64), arr(rows, np.int64),
             arr(seeds, np.int64), *goals.kernel_arrays[:7])  # fmt: skip


def paths_batch(
    points: FloatArray,
    off: IntArray,
    actors: IntArray,
    goals: PackedGoals,
    rows: IntArray,
    vertices: tuple[FloatArray, IntArray],
    samples_j: int,
    sample_distance: float,
    end_tol: float,
) -> tuple[FloatArray, IntArray]:
    """:func:`paths_rows` of actor a on row ``rows[a]`` of a batch's packed ``goals``.

    ``vertices``: the paths' vertices stacked and the offset of each row's (R + 1,).
    """
    k: Any = paths_packed
    arr = kernel_array
    ka = goals.kernel_arrays
    return k(
        arr(points), arr(off, np.int64), arr(actors, np.int64), arr(rows, np.int64),
        int(samples_j), float(sample_distance), float(end_tol), *ka[:6], *ka[7:10], ka[6], ka[10],
        arr(vertices[0]), arr(vertices[1], np.int64),
    )  # fmt: skip
