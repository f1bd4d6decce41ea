"""Batched geometry kernels on padded arrays: the hot path of every public function.

Everything here works on ``A`` actors at once: points ``(A, N, 2)`` against goal paths packed into
``(A, K, 2)`` segment arrays (shorter paths padded with invalid segments). One actor is ``A = 1``,
so a single call and a batch run the very same arithmetic and return the same numbers.

Here: the numpy kernels (projections, the clamped segment projection they share, the thinning
walk, 2×2 helpers) and the dispatch to their compiled twins in :mod:`us_core._numba` (the
``fast`` extra, used when numba is installed; ``USE_NUMBA`` switches). Not here: the packed
layout (:mod:`us_core._packed`) and the validated public functions (:mod:`us_core.geometry`).
"""

from __future__ import annotations

import functools
import importlib
import os
from types import ModuleType

import numpy as np

from us_core._packed import TIE_ATOL, TIE_RTOL, FloatArray, IntArray, PackedGoals

# np.clip's own ufunc: the same floats without np.clip's Python layers (hot paths).
try:  # numpy >= 2
    from numpy._core.umath import clip as _clip  # type: ignore[attr-defined]
except ImportError:  # pragma: no cover - numpy 1.26
    from numpy.core.umath import clip as _clip  # type: ignore[no-redef]

__all__ = [
    "USE_NUMBA",
    "FloatArray",
    "IntArray",
    "PackedGoals",
    "gather_points",
    "inv2",
    "matvec2",
    "many_kernels",
    "min_mahalanobis",
    "point_and_normal_at",
    "points_on",
    "project_euclidean",
    "project_mahalanobis",
    "quad2",
    "segment_at_arc",
]


def first_min(values: FloatArray, *, exact: bool = False) -> IntArray:
    """Index of the least value over the last axis (segments), ties to the smallest arc length.

    For one query point the candidate on segment k has an arc length in
    [arc(a_k), arc(b_k)], so arc lengths never decrease with k: the first tied segment holds
    the smallest arc (a later one can only equal it, at their shared vertex). Candidates within
    ``TIE_RTOL``/``TIE_ATOL`` of the least value count as tied, or only equal ones with
    ``exact`` (``numpy.argmin``'s first minimum).
    """
    if exact:
        return values.argmin(axis=-1)
    if values.ndim == 3 and values.flags.c_contiguous:
        # The least value read at argmin's index (one pass, cheaper than a min reduction);
        # a NaN row gives NaN both ways.
        vmin = values.ravel().take(_flat_index(values, values.argmin(axis=-1)))[..., None]
    else:
        vmin = np.minimum.reduce(values, axis=-1, keepdims=True)
    return (values <= vmin * (1.0 + TIE_RTOL) + TIE_ATOL).argmax(axis=-1)


@functools.lru_cache(maxsize=64)
def _row_starts(a: int, n: int, k: int) -> IntArray:
    """Flat position of values[a, n, 0] in a C-contiguous (A, N, K) array (read-only, shared)."""
    out = np.arange(0, a * n * k, k, dtype=np.int64).reshape(a, n)
    out.setflags(write=False)
    return out


def _flat_index(values: FloatArray, k: IntArray) -> IntArray:
    """Flat positions of values[a, n, k[a, n]] in a C-contiguous (A, N, K) ``values``."""
    a, n = k.shape
    return _row_starts(a, n, values.shape[-1]) + k


def _pick(values: FloatArray, k: IntArray) -> FloatArray:
    """values[a, n, k[a, n]] for values (A, N, K) and k (A, N)."""
    a, n = k.shape
    return values[np.arange(a)[:, None], np.arange(n)[None, :], k]


def _pick_two(first: FloatArray, second: FloatArray, k: IntArray) -> tuple[FloatArray, ...]:
    """:func:`_pick` of two arrays of one shape (A, N, K), the index built once."""
    if first.flags.c_contiguous and second.flags.c_contiguous:
        at = _flat_index(first, k)
        return first.ravel().take(at), second.ravel().take(at)
    return _pick(first, k), _pick(second, k)


def _least(
    tau: FloatArray, values: FloatArray, goals: PackedGoals
) -> tuple[IntArray, FloatArray, FloatArray]:
    """The least value over the segments (padding excluded): its segment, τ and value (A, N)."""
    if not goals.all_valid:
        values = np.where(goals.valid[:, None, :], values, np.inf)
    k = first_min(values)
    tau_k, val_k = _pick_two(tau, values, k)
    return k, tau_k, val_k


def clamped_projection(
    rx: FloatArray,
    ry: FloatArray,
    vx: FloatArray,
    vy: FloatArray,
    *,
    norm2: FloatArray | None = None,
    inv_norm2: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Closest point of each segment a + τv, τ ∈ [0, 1], to each point p: τ and the distance².

    τ = clamp(r·v / ‖v‖², 0, 1) and d² = ‖r − τv‖² with r = p − a. Inputs broadcast; ``rx`` and
    ``ry`` (the components of r) already have the full shape and are overwritten. Give ‖v‖²
    either as ``norm2`` (divided by) or as ``inv_norm2`` (multiplied by): the goal-path kernels
    multiply by the 1/‖v‖² that their compiled twins use too, raw polylines divide by vₓ² + v_y².
    """
    tmp = np.empty_like(rx)
    tau = np.multiply(rx, vx)
    tau += np.multiply(ry, vy, out=tmp)
    if inv_norm2 is not None:
        tau *= inv_norm2
    else:
        tau /= norm2
    _clip(tau, 0.0, 1.0, out=tau)
    rx -= np.multiply(tau, vx, out=tmp)
    ry -= np.multiply(tau, vy, out=tmp)
    d2 = np.multiply(rx, rx, out=rx)
    d2 += np.multiply(ry, ry, out=tmp)
    return tau, d2


def project_euclidean_np(
    points: FloatArray, goals: PackedGoals
) -> tuple[IntArray, FloatArray, FloatArray]:
    """Closest point of each actor's path to its points.

    Parameters
    ----------
    points : (A, N, 2)
    goals : PackedGoals

    Returns
    -------
    segments (A, N) int, taus (A, N) in [0, 1], squared distances (A, N).
    """
    sx, sy, vx, vy, inv_len2 = goals.soa
    rx = points[..., 0:1] - sx  # (A, N, K)
    ry = points[..., 1:2] - sy
    tau, d2 = clamped_projection(rx, ry, vx, vy, inv_norm2=inv_len2)
    return _least(tau, d2, goals)


def project_mahalanobis_np(
    points: FloatArray, weights: FloatArray, goals: PackedGoals
) -> tuple[IntArray, FloatArray, FloatArray]:
    """Point g of each path least in (g − p)ᵀW(g − p), one weight matrix per point.

    On segment a + τ(b − a) the quadratic in τ is minimised in closed form,
    τ* = clamp(dᵀW(p − a) / dᵀWd, 0, 1), then the least over the segments is taken.

    Parameters
    ----------
    points : (A, N, 2)
    weights : (A, N, 2, 2) symmetric positive definite
    goals : PackedGoals

    Returns
    -------
    segments (A, N) int, taus (A, N), values (A, N) of the quadratic at the minimiser.
    """
    w00 = weights[:, :, 0, 0, None]
    w01 = weights[:, :, 0, 1, None]
    w11 = weights[:, :, 1, 1, None]
    sx, sy, vx, vy, _ = goals.soa
    rx = points[..., 0:1] - sx  # (A, N, K)
    ry = points[..., 1:2] - sy
    tmp = np.empty_like(rx)
    wvx = w00 * vx
    wvx += np.multiply(w01, vy, out=tmp)
    wvy = w01 * vx
    wvy += np.multiply(w11, vy, out=tmp)
    dwd = vx * wvx
    dwd += np.multiply(vy, wvy, out=tmp)
    tau = np.multiply(rx, wvx, out=wvx)
    tau += np.multiply(ry, wvy, out=tmp)
    tau /= dwd
    _clip(tau, 0.0, 1.0, out=tau)
    rx -= np.multiply(tau, vx, out=tmp)
    ry -= np.multiply(tau, vy, out=tmp)
    val = np.multiply(rx, rx, out=dwd)
    val *= w00
    cross = np.multiply(rx, ry, out=wvy)
    cross *= w01
    cross *= 2.0
    val += cross
    np.multiply(ry, ry, out=rx)
    rx *= w11
    val += rx
    return _least(tau, val, goals)


def min_mahalanobis_np(
    vertices: FloatArray, weights: FloatArray, actors: IntArray, goals: PackedGoals
) -> FloatArray:
    """Least (g − p)ᵀW(g − p) over the vertices p and g ∈ G, one W per row; values only.

    Each row r (a footprint) has vertices (R, V, 2), a weight (R, 2, 2) and its actor's path
    ``actors[r]``. W = LᵀL (Cholesky) turns the quadratic into a squared Euclidean distance
    in whitened coordinates, where the projection on each segment is the usual clamped one.

    Returns
    -------
    (R,) least values.
    """
    a = weights[:, 0, 0]
    b = weights[:, 0, 1]
    l00 = np.sqrt(a)
    l01 = b / l00
    l11 = np.sqrt(weights[:, 1, 1] - l01 * l01)
    # L x = (l00 x + l01 y, l11 y), component by component (no gathered or stacked copies):
    # the goal's segments of all rows' actors as (R, 1, K), or (1, K) broadcast when one path.
    sx, sy, gx, gy, _ = goals.soa
    if sx.shape[0] == 1:
        sx, sy, gx, gy = sx[0], sy[0], gx[0], gy[0]
    else:
        sx, sy, gx, gy = sx[actors], sy[actors], gx[actors], gy[actors]
    c00, c01, c11 = l00[:, None, None], l01[:, None, None], l11[:, None, None]
    s_x = c00 * sx + c01 * sy  # (R, 1, K): whitened starts
    s_y = c11 * sy
    vx = c00 * gx + c01 * gy  # whitened vectors
    vy = c11 * gy
    px = vertices[..., 0]  # (R, V)
    py = vertices[..., 1]
    p_x = c00[..., 0] * px + c01[..., 0] * py
    p_y = c11[..., 0] * py
    rx = p_x[:, :, None] - s_x  # (R, V, K)
    ry = p_y[:, :, None] - s_y
    _, d2 = clamped_projection(rx, ry, vx, vy, norm2=vx * vx + vy * vy)
    if not goals.all_valid:
        d2 = np.where(goals.valid[actors][:, None, :], d2, np.inf)
    return np.minimum.reduce(d2, axis=(1, 2))


def _load_numba() -> ModuleType | None:
    """The compiled kernels, or None when numba is not installed or ``US_CORE_DISABLE_NUMBA``.

    Only numba itself missing falls back to numpy: any other error of the compiled module
    (a broken install, an import of ours that fails) is raised, never hidden behind the slower
    path.
    """
    if os.environ.get("US_CORE_DISABLE_NUMBA", "") not in ("", "0"):
        return None
    try:
        return importlib.import_module("us_core._numba")
    except ModuleNotFoundError as e:
        if e.name != "numba":
            raise
        return None


_NB = _load_numba()
#: True when the compiled kernels are in use (numba installed and not disabled by
#: ``US_CORE_DISABLE_NUMBA=1``).
USE_NUMBA: bool = _NB is not None


def many_kernels() -> ModuleType | None:
    """The compiled kernels over many actors' rows (:mod:`us_core._many_numba`), or None.

    None when the compiled kernels are not in use (:data:`USE_NUMBA`).
    """
    if not (USE_NUMBA and _NB is not None):
        return None
    return importlib.import_module("us_core._many_numba")


def project_euclidean(
    points: FloatArray, goals: PackedGoals
) -> tuple[IntArray, FloatArray, FloatArray]:
    """Dispatch :func:`project_euclidean_np` or its compiled twin."""
    if USE_NUMBA and _NB is not None:
        return _NB.project_euclidean(points, goals)
    return project_euclidean_np(points, goals)


def project_mahalanobis(
    points: FloatArray, weights: FloatArray, goals: PackedGoals
) -> tuple[IntArray, FloatArray, FloatArray]:
    """Dispatch :func:`project_mahalanobis_np` or its compiled twin."""
    if USE_NUMBA and _NB is not None:
        return _NB.project_mahalanobis(points, weights, goals)
    return project_mahalanobis_np(points, weights, goals)


def min_mahalanobis(
    vertices: FloatArray, weights: FloatArray, actors: IntArray, goals: PackedGoals
) -> FloatArray:
    """Dispatch :func:`min_mahalanobis_np` or its compiled twin."""
    if USE_NUMBA and _NB is not None:
        return _NB.min_mahalanobis(vertices, weights, actors, goals)
    return min_mahalanobis_np(vertices, weights, actors, goals)


def row_take(values: FloatArray, k: IntArray) -> FloatArray:
    """values[a, k[a, n]] for per-actor arrays (A, K, ...) and indices (A, N): (A, N, ...).

    One flat ``take`` (fancy indexing with a row and a column array costs several times more
    on the small arrays of one actor); the same values.
    """
    a, kk = values.shape[:2]
    idx = k if a == 1 else k + (np.arange(a) * kk)[:, None]
    return values.reshape((a * kk, *values.shape[2:])).take(idx, axis=0)


def gather_points(
    goals: PackedGoals, segments: IntArray, taus: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Points ``a_k + τ(b_k − a_k)`` and their arc lengths, shapes (A, N, 2) and (A, N)."""
    pts = row_take(goals.starts, segments) + taus[..., None] * row_take(goals.vectors, segments)
    arcs = row_take(goals.seg_arcs, segments) + taus * row_take(goals.lengths, segments)
    return pts, arcs


def points_on(goals: PackedGoals, segments: IntArray, taus: FloatArray) -> FloatArray:
    """The points of :func:`gather_points` alone (A, N, 2), for callers without the arcs."""
    return row_take(goals.starts, segments) + taus[..., None] * row_take(goals.vectors, segments)


def segment_at_arc(goals: PackedGoals, arcs: FloatArray) -> IntArray:
    """Segment holding each arc length (A, N): the later one at a vertex, clamped to the path."""
    inner = goals.vert_arcs[:, 1:-1]  # vertices between segments
    if inner.shape[0] == 1 and arcs.shape[0] == 1:
        # One path: its arcs never decrease, so the count of those ≤ σ is a binary search
        # (side="right"); a NaN σ counts none, as the comparison does.
        k = np.searchsorted(inner[0], arcs, side="right").astype(np.int64, copy=False)
        k[np.isnan(arcs)] = 0
        return np.minimum(k, int(goals.nseg[0]) - 1, out=k)
    k = (inner[:, None, :] <= arcs[..., None]).sum(axis=-1)
    return np.minimum(k, goals.nseg[:, None] - 1).astype(np.int64)


def point_and_normal_at(goals: PackedGoals, arcs: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Points G(σ) and left unit normals n(σ), each (A, N, 2); σ clamped to [0, length]."""
    k = segment_at_arc(goals, arcs)
    seg_len = row_take(goals.lengths, k)
    tau = (arcs - row_take(goals.seg_arcs, k)) / seg_len
    _clip(tau, 0.0, 1.0, out=tau)
    vec = row_take(goals.vectors, k)
    pts = row_take(goals.starts, k) + tau[..., None] * vec  # the points of gather_points
    u = vec / seg_len[..., None]
    normals = np.empty_like(u)
    np.negative(u[..., 1], out=normals[..., 0])
    normals[..., 1] = u[..., 0]
    return pts, normals


def thin_indices(points: FloatArray, min_distance: float) -> IntArray:
    """Indices kept by the walk of :func:`us_core.geometry.thin` (unvalidated arguments).

    Walking from the first point (always kept), a point closer than ``min_distance`` to the last
    kept one is dropped. A step of at least ``min_distance`` from a kept point keeps the next
    one without a second distance, and when every step is that long all points are kept at
    once. A NaN distance is never ``>= min_distance``, so a NaN point is dropped.
    """
    n = points.shape[0]
    if n < 2:
        return np.arange(n, dtype=np.int64)
    steps = np.diff(points, axis=0)
    step = np.hypot(steps[:, 0], steps[:, 1])
    far = step >= min_distance
    if far.all():
        return np.arange(n, dtype=np.int64)
    # Sequential by nature: each decision depends on the last kept point.
    kept = [0]
    for i in range(1, n):
        j = kept[-1]
        if far[i - 1] if j == i - 1 else np.hypot(*(points[i] - points[j])) >= min_distance:
            kept.append(i)
    return np.asarray(kept, dtype=np.int64)


_ADJUGATE_SIGNS = np.array([[1.0, -1.0], [-1.0, 1.0]])
_ADJUGATE_SIGNS.setflags(write=False)


def inv2(m: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Inverse and determinant of a stack of 2×2 matrices (..., 2, 2)."""
    a, b, c, d = m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1]
    det = a * d - b * c
    # The adjugate [[d, −b], [−c, a]] (a sign flip is exact, so (−b)/det is −b/det to the bit)
    # divided by det in one call: m reversed on both axes and transposed is [[d, b], [c, a]].
    adj = np.swapaxes(m[..., ::-1, ::-1], -1, -2) * _ADJUGATE_SIGNS
    adj /= det[..., None, None]
    return adj, det


def quad2(m: FloatArray, v: FloatArray) -> FloatArray:
    """vᵀMv for stacks (..., 2, 2) and (..., 2)."""
    x, y = v[..., 0], v[..., 1]
    return m[..., 0, 0] * x * x + (m[..., 0, 1] + m[..., 1, 0]) * x * y + m[..., 1, 1] * y * y


def matvec2(m: FloatArray, v: FloatArray) -> FloatArray:
    """Mv for stacks (..., 2, 2) and (..., 2)."""
    # Row i is m_i0·x + m_i1·y: both rows at once from m's columns (no stacked copy).
    out = m[..., 0] * v[..., None, 0]
    out += m[..., 1] * v[..., None, 1]
    return out
