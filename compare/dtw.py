"""Kernels of the DTW distance (:func:`compare.lanes.dtw_distance`) for a batch of sequences.

A numpy path over skewed anti-diagonals, all sequences at once, and a numba twin (the ``fast``
extra; ``US_CORE_DISABLE_NUMBA=1`` switches it off) that computes the same floats: the same
``hypot``, the same sums and the same exact minima, so the two agree bit for bit.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from us_core import compiled_kernels
from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder

FloatArray = NDArray[np.float64]


def dtw_batch_np(x: FloatArray, y: FloatArray, open_end: bool) -> FloatArray:
    """DTW distances of each ``x[k]`` (shape (K, n, 2)) to ``y`` (shape (m, 2)), shape (K,).

    Cell ``(i, j)`` of anti-diagonal ``d = i + j`` lives at index ``i + 1`` of a row of length
    ``n + 1`` whose index 0 (and every cell off the grid) holds ``inf``, so each diagonal is
    three slices of the two before it: ``D(i−1, j)`` is ``prev[i]``, ``D(i, j−1)`` is
    ``prev[i + 1]`` and ``D(i−1, j−1)`` is ``prev2[i]``. The virtual ``D(−1, −1) = 0`` starts
    the recursion, so cell ``(0, 0)`` is its cost plus 0, exactly.
    """
    k, n, m = x.shape[0], x.shape[1], y.shape[0]
    diags = n + m - 1
    i = np.arange(n)
    j = np.arange(diags)[:, None] - i[None, :]  # (diags, n): column of cell (i, d − i)
    on = (j >= 0) & (j < m)
    jc = np.clip(j, 0, m - 1)
    # cost[d, k, i] = ‖x[k, i] − y[d − i]‖, inf off the grid.
    dx = x[None, :, :, 0] - y[jc][:, None, :, 0]
    dy = x[None, :, :, 1] - y[jc][:, None, :, 1]
    cost = np.where(on[:, None, :], np.hypot(dx, dy), np.inf)
    rows = np.full((3, k, n + 1), np.inf)
    rows[0, :, 0] = 0.0  # diagonal −2: D(−1, −1) = 0
    best = np.full(k, np.inf)
    tmp = np.empty((k, n))
    for d in range(diags):
        prev2, prev, cur = rows[d % 3], rows[(d + 1) % 3], rows[(d + 2) % 3]
        np.minimum(prev[:, :-1], prev[:, 1:], out=tmp)
        np.minimum(tmp, prev2[:, :-1], out=tmp)
        np.add(cost[d], tmp, out=cur[:, 1:])
        cur[:, 0] = np.inf
        if open_end and d >= n - 1:
            np.minimum(best, cur[:, n], out=best)
    return best if open_end else rows[(diags + 1) % 3][:, n].copy()


#: True when :func:`dtw_batch` uses the compiled kernel: when us_core's kernels do (numba
#: installed and not switched off by ``US_CORE_DISABLE_NUMBA=1``).
USE_NUMBA: bool = compiled_kernels()


def _dtw_rows(x: Any, y: Any, open_end: bool) -> Any:  # pragma: no cover - compiled by numba
    """Row by row, the recursion of :func:`dtw_batch_np` cell by cell (same floats)."""
    k, n, m = x.shape[0], x.shape[1], y.shape[0]
    out = np.empty(k)
    prev = np.empty(m + 1)
    cur = np.empty(m + 1)
    for r in range(k):
        prev[:] = np.inf
        prev[0] = 0.0  # D(−1, −1)
        for i in range(n):
            cur[0] = np.inf
            for j in range(m):
                c = np.hypot(x[r, i, 0] - y[j, 0], x[r, i, 1] - y[j, 1])
                cur[j + 1] = c + min(min(prev[j + 1], cur[j]), prev[j])
            prev, cur = cur, prev
        out[r] = prev[1:].min() if open_end else prev[m]
    return out


_dtw_rows_nb: Any = None
if USE_NUMBA:
    import numba

    _dtw_rows_nb = numba.njit(
        "float64[::1](float64[:, :, ::1], float64[:, ::1], boolean)", cache=True
    )(_dtw_rows)


def dtw_batch(x: FloatArray, y: FloatArray, open_end: bool) -> FloatArray:
    """:func:`dtw_batch_np` or its compiled twin; ``x`` (K, n, 2), ``y`` (m, 2) finite."""
    if _dtw_rows_nb is None:
        return dtw_batch_np(x, y, open_end)
    return np.asarray(_dtw_rows_nb(_kernel_array(x), _kernel_array(y), bool(open_end)))


def _kernel_array(x: FloatArray) -> FloatArray:
    """``x`` as the one array type the compiled kernel takes: writable, C-ordered float64."""
    if x.dtype == np.float64 and x.flags.c_contiguous and x.flags.writeable:
        return x
    return np.array(x, dtype=np.float64, order="C")
