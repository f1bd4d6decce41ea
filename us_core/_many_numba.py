"""Compiled kernels over many actors' stacked points, each actor on its own row of a batch.

The Euclidean projection of :func:`us_core.geometry.project_indices` and the extension of
:func:`us_core.extension.full_path_checked` for many actors in one call: the same kernels of
:mod:`us_core._numba` (``_project_one``, ``_extend``) on the same numbers, one row at a time.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from us_core._numba import _extend, _project_one, kernel_array
from us_core._packed import FloatArray, IntArray, PackedGoals
from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder

__all__ = ["extension_rows", "project_rows"]


@numba.njit(cache=True)
def _project_rows(points, off, rows, gsx, gsy, gvx, gvy, gil2, gbb, nseg):
    """Segment and τ of points[off[a]:off[a + 1]] on path r for each r, a = rows[r]."""
    seg = np.zeros(points.shape[0], dtype=np.int64)
    taus = np.zeros(points.shape[0])
    for r in range(rows.shape[0]):
        a = rows[r]
        for n in range(off[a], off[a + 1]):
            seg[n], taus[n], _ = _project_one(
                points[n, 0], points[n, 1], r, gsx, gsy, gvx, gvy, gil2, gbb, nseg, -1
            )
    return seg, taus


@numba.njit(cache=True)
def _extension_rows(points, off, rows, samples_j, sample_distance, gsx, gsy, gvx, gvy, gil2,
                    gbb, nseg, lengths, seg_arcs, vert_arcs, total):  # fmt: skip
    """The extension from the last of points[off[a]:off[a + 1]] on path r, a = rows[r]."""
    count = rows.shape[0]
    samples = np.zeros((count, samples_j, 2))
    on_path = np.zeros((count, samples_j), dtype=np.bool_)
    after = np.zeros(count)
    for r in range(count):
        last = off[rows[r] + 1] - 1
        after[r] = _extend(
            points[last, 0], points[last, 1], r, -1, samples_j, sample_distance, gsx, gsy, gvx,
            gvy, gil2, gbb, lengths, seg_arcs, vert_arcs, nseg, total, samples[r], on_path[r],
        )  # fmt: skip
    return samples, on_path, after


def project_rows(
    points: FloatArray, off: IntArray, rows: IntArray, goals: PackedGoals
) -> tuple[IntArray, FloatArray]:
    """Segments and τ's (N,) of the points of actor rows[r] on path r of ``goals``.

    Entries of actors not in ``rows`` are 0.
    """
    k: Any = _project_rows
    ka = goals.kernel_arrays
    arr = kernel_array
    return k(arr(points), arr(off, np.int64), arr(rows, np.int64), *ka[:7])  # type: ignore[no-any-return]


def extension_rows(
    points: FloatArray,
    off: IntArray,
    rows: IntArray,
    goals: PackedGoals,
    samples_j: int,
    sample_distance: float,
) -> tuple[FloatArray, Any, FloatArray]:
    """Extension samples (R, J, 2), which lie on the path (R, J) and the arcs after (R,)."""
    k: Any = _extension_rows
    ka = goals.kernel_arrays
    arr = kernel_array
    return k(  # type: ignore[no-any-return]
        arr(points), arr(off, np.int64), arr(rows, np.int64), int(samples_j),
        float(sample_distance), *ka[:7], *ka[7:11],
    )  # fmt: skip
