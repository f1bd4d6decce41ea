"""Batched geometry kernels on padded arrays: the hot path of every public function.

Everything here works on ``A`` actors at once: points ``(A, N, 2)`` against goal paths packed into
``(A, K, 2)`` segment arrays (shorter paths padded with invalid segments). One actor is ``A = 1``,
so a single call and a batch run the very same arithmetic and return the same numbers.

Two implementations share one signature: numpy (always) and numba (the ``fast`` extra, used
automatically when importable; see :mod:`us_core._numba`). ``USE_NUMBA`` switches between them.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from us_core.inputs import GoalPath

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# Ties between segments: a candidate within this of the least value counts as tied, and the one
# with the smallest arc length wins. Relative part for large values, absolute part (m²) for ~0.
TIE_RTOL = 1e-12
TIE_ATOL = 1e-20
#: Segments per bounding box in the compiled kernels' pruning.
CHUNK = 8


@dataclass(frozen=True, eq=False)
class PackedGoals:
    """Goal paths of ``A`` actors padded to the longest one's ``K`` segments."""

    starts: FloatArray  # (A, K, 2) segment start points
    vectors: FloatArray  # (A, K, 2) segment vectors b - a
    len2: FloatArray  # (A, K) squared lengths (1 on padding, never 0)
    lengths: FloatArray  # (A, K)
    seg_arcs: FloatArray  # (A, K) arc length at each segment start
    vert_arcs: FloatArray  # (A, K+1) arc length at each vertex, +inf on padding
    nseg: IntArray  # (A,) number of real segments
    total: FloatArray  # (A,) path length
    valid: NDArray[np.bool_]  # (A, K)

    @cached_property
    def soa(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """Start x, y, vector x, y and 1/length² as contiguous (A, 1, K) arrays (numpy path)."""

        def col(x: FloatArray) -> FloatArray:
            return np.ascontiguousarray(x)[:, None, :]

        return (
            col(self.starts[..., 0]),
            col(self.starts[..., 1]),
            col(self.vectors[..., 0]),
            col(self.vectors[..., 1]),
            col(1.0 / self.len2),
        )

    @cached_property
    def boxes(self) -> FloatArray:
        """Bounding boxes (A, C, 4) = (min x, min y, max x, max y) of runs of ``CHUNK`` segments.

        The compiled kernels skip a run whose box is farther than the best candidate so far
        (an exact pruning: no point of a run is nearer than its box).
        """
        a, k = self.lengths.shape
        c = -(-k // CHUNK)
        pad = c * CHUNK - k
        ends = self.starts + self.vectors
        lo = np.minimum(self.starts, ends)
        hi = np.maximum(self.starts, ends)
        valid = self.valid[..., None]
        lo = np.where(valid, lo, np.inf)
        hi = np.where(valid, hi, -np.inf)
        lo = np.pad(lo, ((0, 0), (0, pad), (0, 0)), constant_values=np.inf)
        hi = np.pad(hi, ((0, 0), (0, pad), (0, 0)), constant_values=-np.inf)
        lo = lo.reshape(a, c, CHUNK, 2).min(axis=2)
        hi = hi.reshape(a, c, CHUNK, 2).max(axis=2)
        return np.ascontiguousarray(np.concatenate((lo, hi), axis=-1))

    @classmethod
    def single(cls, g: GoalPath) -> PackedGoals:
        """One path as a batch of one (views of its arrays); cached as ``GoalPath.packed``."""
        return cls(
            starts=g.starts[None],
            vectors=g.vectors[None],
            len2=(g.lengths * g.lengths)[None],
            lengths=g.lengths[None],
            seg_arcs=g.arcs[None, :-1],
            vert_arcs=g.arcs[None],
            nseg=np.array([g.num_segments], dtype=np.int64),
            total=np.array([g.length]),
            valid=np.ones((1, g.num_segments), dtype=bool),
        )

    @classmethod
    def pack(cls, goals: Sequence[GoalPath]) -> PackedGoals:
        """Pack goal paths (one per actor)."""
        a = len(goals)
        if a == 1:
            return goals[0].packed
        nseg = np.array([g.num_segments for g in goals], dtype=np.int64)
        k = int(nseg.max())
        starts = np.zeros((a, k, 2))
        # Padding: unit segments along x (finite arithmetic), masked out by ``valid``.
        vectors = np.zeros((a, k, 2))
        vectors[..., 0] = 1.0
        lengths = np.ones((a, k))
        vert = np.full((a, k + 1), np.inf)
        valid = np.arange(k)[None, :] < nseg[:, None]
        for i, g in enumerate(goals):
            n = g.num_segments
            starts[i, :n] = g.starts
            vectors[i, :n] = g.vectors
            lengths[i, :n] = g.lengths
            vert[i, : n + 1] = g.arcs
        return cls(
            starts=starts,
            vectors=vectors,
            len2=lengths * lengths,
            lengths=lengths,
            seg_arcs=vert[:, :-1],
            vert_arcs=vert,
            nseg=nseg,
            total=np.array([g.length for g in goals]),
            valid=valid,
        )


def _first_min(values: FloatArray) -> IntArray:
    """Index of the least value over the last axis (segments), ties to the smallest arc length.

    For one query point the candidate on segment k has an arc length in
    [arc(a_k), arc(b_k)], so arc lengths never decrease with k: the first tied segment holds
    the smallest arc (a later one can only equal it, at their shared vertex).
    """
    vmin = values.min(axis=-1, keepdims=True)
    return np.argmax(values <= vmin * (1.0 + TIE_RTOL) + TIE_ATOL, axis=-1)


def _pick(values: FloatArray, k: IntArray) -> FloatArray:
    """values[a, n, k[a, n]] for values (A, N, K) and k (A, N)."""
    a, n = k.shape
    return values[np.arange(a)[:, None], np.arange(n)[None, :], k]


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
    tmp = np.empty_like(rx)
    tau = np.multiply(rx, vx)
    tau += np.multiply(ry, vy, out=tmp)
    tau *= inv_len2
    np.clip(tau, 0.0, 1.0, out=tau)
    rx -= np.multiply(tau, vx, out=tmp)
    ry -= np.multiply(tau, vy, out=tmp)
    d2 = np.multiply(rx, rx, out=rx)
    d2 += np.multiply(ry, ry, out=tmp)
    if not goals.valid.all():
        d2 = np.where(goals.valid[:, None, :], d2, np.inf)
    k = _first_min(d2)
    return k, _pick(tau, k), _pick(d2, k)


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
    np.clip(tau, 0.0, 1.0, out=tau)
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
    if not goals.valid.all():
        val = np.where(goals.valid[:, None, :], val, np.inf)
    k = _first_min(val)
    return k, _pick(tau, k), _pick(val, k)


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

    def whiten(x: FloatArray) -> FloatArray:
        # x (R, M, 2) -> L x
        shape = (-1,) + (1,) * (x.ndim - 2)
        c00, c01, c11 = l00.reshape(shape), l01.reshape(shape), l11.reshape(shape)
        return np.stack((c00 * x[..., 0] + c01 * x[..., 1], c11 * x[..., 1]), axis=-1)

    s = whiten(goals.starts[actors])  # (R, K, 2)
    v = whiten(goals.vectors[actors])
    p = whiten(vertices)  # (R, V, 2)
    rx = p[:, :, None, 0] - s[:, None, :, 0]
    ry = p[:, :, None, 1] - s[:, None, :, 1]
    vx, vy = v[:, None, :, 0], v[:, None, :, 1]
    tmp = np.empty_like(rx)
    tau = rx * vx
    tau += np.multiply(ry, vy, out=tmp)
    tau /= vx * vx + vy * vy
    np.clip(tau, 0.0, 1.0, out=tau)
    rx -= np.multiply(tau, vx, out=tmp)
    ry -= np.multiply(tau, vy, out=tmp)
    d2 = np.multiply(rx, rx, out=rx)
    d2 += np.multiply(ry, ry, out=tmp)
    if not goals.valid.all():
        d2 = np.where(goals.valid[actors][:, None, :], d2, np.inf)
    return d2.min(axis=(1, 2))


def _load_numba() -> Any:
    if os.environ.get("US_CORE_DISABLE_NUMBA", "") not in ("", "0"):
        return None
    try:
        from us_core import _numba
    except ImportError:
        return None
    return _numba


_NB = _load_numba()
#: True when the compiled kernels are in use (numba installed and not disabled by
#: ``US_CORE_DISABLE_NUMBA=1``).
USE_NUMBA: bool = _NB is not None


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


def gather_points(
    goals: PackedGoals, segments: IntArray, taus: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Points ``a_k + τ(b_k − a_k)`` and their arc lengths, shapes (A, N, 2) and (A, N)."""
    rows = np.arange(segments.shape[0])[:, None]
    pts = goals.starts[rows, segments] + taus[..., None] * goals.vectors[rows, segments]
    arcs = goals.seg_arcs[rows, segments] + taus * goals.lengths[rows, segments]
    return pts, arcs


def segment_at_arc(goals: PackedGoals, arcs: FloatArray) -> IntArray:
    """Segment holding each arc length (A, N): the later one at a vertex, clamped to the path."""
    inner = goals.vert_arcs[:, None, 1:-1]  # vertices between segments
    k = (inner <= arcs[..., None]).sum(axis=-1)
    return np.minimum(k, goals.nseg[:, None] - 1).astype(np.int64)


def point_and_normal_at(goals: PackedGoals, arcs: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Points G(σ) and left unit normals n(σ), each (A, N, 2); σ clamped to [0, length]."""
    k = segment_at_arc(goals, arcs)
    rows = np.arange(k.shape[0])[:, None]
    seg_len = goals.lengths[rows, k]
    tau = np.clip((arcs - goals.seg_arcs[rows, k]) / seg_len, 0.0, 1.0)
    pts, _ = gather_points(goals, k, tau)
    u = goals.vectors[rows, k] / seg_len[..., None]
    return pts, np.stack((-u[..., 1], u[..., 0]), axis=-1)


def inv2(m: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Inverse and determinant of a stack of 2×2 matrices (..., 2, 2)."""
    a, b, c, d = m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1]
    det = a * d - b * c
    out = np.empty_like(m)
    out[..., 0, 0] = d / det
    out[..., 0, 1] = -b / det
    out[..., 1, 0] = -c / det
    out[..., 1, 1] = a / det
    return out, det


def quad2(m: FloatArray, v: FloatArray) -> FloatArray:
    """vᵀMv for stacks (..., 2, 2) and (..., 2)."""
    x, y = v[..., 0], v[..., 1]
    return m[..., 0, 0] * x * x + (m[..., 0, 1] + m[..., 1, 0]) * x * y + m[..., 1, 1] * y * y


def matvec2(m: FloatArray, v: FloatArray) -> FloatArray:
    """Mv for stacks (..., 2, 2) and (..., 2)."""
    x, y = v[..., 0], v[..., 1]
    return np.stack((m[..., 0, 0] * x + m[..., 0, 1] * y, m[..., 1, 0] * x + m[..., 1, 1] * y), -1)
