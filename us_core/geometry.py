"""Geometry on a polyline, vectorised over many points and all segments at once (shapely-style).

Projections onto a goal path (:func:`project`, :func:`project_mahalanobis`) or onto any polyline
(:func:`project_polyline`, :func:`project_segments`), points, normals and tangents at arc lengths,
the signed lateral offset, and the thinning walk :func:`thin` that drops points too close to the
last kept one. Every function takes one point ``(2,)`` or many ``(N, 2)``. The numpy arithmetic
lives in :mod:`us_core._kernels` (with numba twins for goal paths); the footprint scores, the
schedule and the solvers live in their own modules.

Examples
--------
>>> from us_core import GoalPath
>>> g = GoalPath([[0, 0], [10, 0], [10, 10]])
>>> project(g, [4.0, 3.0]).points.tolist()
[[4.0, 0.0]]
>>> float(lateral_offset(g, [4.0, 3.0])[0])
3.0
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from us_core import _kernels as K
from us_core._packed import FloatArray, IntArray, PackedGoals
from us_core.errors import InputError
from us_core.inputs import GoalPath, as_points
from us_core.validation import check_number

__all__ = [
    "Projection",
    "lateral_offset",
    "pack_goals",
    "normal_at",
    "point_at",
    "project",
    "project_indices",
    "project_indices_many",
    "project_indices_packed",
    "project_indices_seeded",
    "project_mahalanobis",
    "project_polyline",
    "project_segments",
    "tangent_at",
    "thin",
]


# Actor 0 on row 0: the index arrays of one path's seeded projection (the kernels only read them).
_ZERO = np.zeros(1, dtype=np.int64)


@dataclass(frozen=True, eq=False)
class Projection:
    """Points on the path with their arc length, segment and position τ on the segment.

    ``values`` is the squared Euclidean distance for :func:`project` and the quadratic
    (g − p)ᵀW(g − p) at the minimiser for :func:`project_mahalanobis`.
    """

    points: FloatArray  # (N, 2)
    arcs: FloatArray  # (N,)
    segments: NDArray[np.int64]  # (N,)
    taus: FloatArray  # (N,)
    values: FloatArray  # (N,)

    @property
    def distances(self) -> FloatArray:
        """Euclidean distances from the query points (only for :func:`project`)."""
        return np.sqrt(self.values)


def _goal(goal: GoalPath) -> PackedGoals:
    if not isinstance(goal, GoalPath):
        raise InputError("goal", f"must be a GoalPath, got {type(goal).__name__}")
    return goal.packed


def _projection(
    packed: PackedGoals, seg: NDArray[np.int64], tau: FloatArray, values: FloatArray
) -> Projection:
    """The :class:`Projection` of one path's (1, N) kernel results."""
    pts, arcs = K.gather_points(packed, seg, tau)
    return Projection(pts[0], arcs[0], seg[0], tau[0], values[0])


def project(goal: GoalPath, points: ArrayLike) -> Projection:
    """Euclidean projection Π_G(p): the closest point of G; ties go to the smallest arc length.

    Parameters
    ----------
    goal : GoalPath
    points : array_like, (2,) or (N, 2)

    Returns
    -------
    Projection
        ``values`` are squared distances [m²].
    """
    packed = _goal(goal)
    p = as_points("points", points)
    return _projection(packed, *K.project_euclidean(p[None], packed))


def project_indices(goal: GoalPath, points: FloatArray) -> tuple[NDArray[np.int64], FloatArray]:
    """Π_G(p) as segment indices and τ's, for a float64 array (N, 2) the caller has checked.

    :func:`project` without its input checks, arc lengths and points: the same kernel and the
    same numbers, for loops that project arrays of their own (the joint program's reassignment).
    The points must be finite and within the coordinate limit of :func:`project`'s check.
    """
    seg, tau, _ = K.project_euclidean(points[None], goal.packed)
    return seg[0], tau[0]


def project_indices_seeded(
    goal: GoalPath, points: FloatArray, seeds: IntArray
) -> tuple[NDArray[np.int64], FloatArray]:
    """:func:`project_indices` whose compiled search tries ``seeds`` (N,) first: the same numbers.

    A near seed (the assignment being checked) prunes most of the path at once; the search
    returns the least value over all segments, ties to the smallest arc, whatever it tried
    first.
    """
    many = K.many_kernels()
    if many is None:
        return project_indices(goal, points)
    n = points.shape[0]
    return many.project_batch(points, np.array([0, n]), _ZERO, seeds, goal.packed, _ZERO)


def project_indices_packed(
    points: FloatArray,
    off: IntArray,
    actors: IntArray,
    seeds: IntArray,
    packed: K.PackedGoals,
    rows: IntArray,
) -> tuple[NDArray[np.int64], FloatArray]:
    """:func:`project_indices_many` on a batch's packed goals (numba only).

    Actor a's points ``points[off[a]:off[a + 1]]`` on row ``rows[a]`` of ``packed`` (the
    ``goals`` and ``rows`` of ``us_core.stitch.StitchedBatch``), for a in ``actors``; ``seeds``
    as in :func:`project_indices_many`. The numbers of one :func:`project_indices` call each.
    """
    many = K.many_kernels()
    if many is None:
        raise RuntimeError("project_indices_packed needs the compiled kernels")
    return many.project_batch(points, off, actors, seeds, packed, rows)


def pack_goals(goals: Sequence[GoalPath]) -> Any:
    """The goals' segment arrays for the ``packed`` of the batched functions of many actors.

    :func:`project_indices_many` and :func:`us_core.extension.full_paths_checked` take the goals
    of all the actors in this form (one serves both). A tuple whose first five entries are the
    start x, y, vector x, y and 1/length² of each goal's ``packed.kernel_arrays`` (row 0),
    concatenated in order; None when the compiled kernels are not in use (the functions then
    take it as not given).
    """
    many = K.many_kernels()
    return None if many is None else many.stack(goals)


def project_indices_many(
    goals: Sequence[GoalPath],
    points: FloatArray,
    off: IntArray,
    rows: IntArray | None = None,
    packed: Any = None,
    *,
    seeds: IntArray | None = None,
) -> tuple[NDArray[np.int64], FloatArray]:
    """:func:`project_indices` of many actors at once: the points of actor a on ``goals[a]``.

    ``points`` (N, 2) stacks the actors' points, actor a's at ``off[a]:off[a + 1]``; only the
    actors in ``rows`` (default all) are projected, the others' entries are 0. ``packed``:
    :func:`pack_goals` of ``goals``, when the caller has it. Returns the segments and τ's (N,),
    each actor's the numbers of one :func:`project_indices` call (the compiled kernels when
    numba is in use, else that call for each). ``seeds`` (N,): a segment for the compiled
    search to try first for each point (an assignment to check): the same numbers, sooner.
    """
    todo = np.arange(len(goals), dtype=np.int64) if rows is None else rows
    many = K.many_kernels()
    if many is not None:
        seg, tau = many.project_rows(
            points, off, todo, many.stack(goals) if packed is None else packed, seeds
        )
        return seg, tau
    seg = np.zeros(points.shape[0], dtype=np.int64)
    tau = np.zeros(points.shape[0])
    for a in todo.tolist():
        lo, hi = int(off[a]), int(off[a + 1])
        seg[lo:hi], tau[lo:hi] = project_indices(goals[a], points[lo:hi])
    return seg, tau


def project_polyline(polyline: ArrayLike, points: ArrayLike) -> Projection:
    """Euclidean projection onto any polyline, given by its vertices (nothing merged).

    The closest point of each segment a + τ(b − a) is at τ = clamp((p − a)·(b − a) / ‖b − a‖²,
    0, 1); the least squared distance over the segments wins, and of equal ones the first
    (smallest arc length). A zero-length segment counts as its point (τ = 0). Unlike
    :func:`project` this takes raw vertices (a lane centerline, a ground-truth track) and always
    runs the numpy kernel.

    Parameters
    ----------
    polyline : array_like, (n, 2)
        Vertices [m], n ≥ 2.
    points : array_like, (2,) or (N, 2)
        Query points [m].

    Returns
    -------
    Projection
        ``values`` are squared distances [m²]; ``distances`` their roots.

    Examples
    --------
    >>> p = project_polyline([[0, 0], [10, 0]], [[3, 4]])
    >>> float(p.arcs[0]), float(p.distances[0])
    (3.0, 4.0)
    """
    line = as_points("polyline", polyline)
    if line.shape[0] < 2:
        raise InputError("polyline", f"needs at least two vertices, got {line.shape[0]}")
    p = as_points("points", points)
    starts = line[:-1]
    vectors = np.diff(line, axis=0)
    tau, d2 = _segments(p[:, None, :], starts, vectors)  # (N, K)
    k = K.first_min(d2, exact=True)
    n = np.arange(p.shape[0])
    t = tau[n, k]
    lengths = np.hypot(vectors[:, 0], vectors[:, 1])
    arcs = np.concatenate(([0.0], np.cumsum(lengths)))
    return Projection(starts[k] + t[:, None] * vectors[k], arcs[k] + t * lengths[k], k, t, d2[n, k])


def project_segments(
    points: ArrayLike, starts: ArrayLike, vectors: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Closest point of each segment a + τv, τ ∈ [0, 1], to each point, elementwise.

    τ = clamp((p − a)·v / ‖v‖², 0, 1) and the squared distance ‖p − a − τv‖², for arrays of
    points, starts a and vectors v of any shapes ``(..., 2)`` that broadcast together (a zero
    vector gives τ = 0). The building block of :func:`project_polyline`, for callers that reduce
    over their own groups of segments (the segments of many lanes at once, say).

    Returns
    -------
    taus, squared distances : ndarray
        Both of the broadcast shape without the last axis.

    Examples
    --------
    One point against two segments; ``points[:, None]`` would pair every point with every
    segment.

    >>> tau, d2 = project_segments([2.0, 1.0], [[0, 0], [5, 5]], [[4, 0], [0, 1]])
    >>> tau.tolist(), d2.tolist()
    ([0.5, 0.0], [1.0, 25.0])
    """
    return _segments(
        _float_pairs("points", points),
        _float_pairs("starts", starts),
        _float_pairs("vectors", vectors),
    )


def _segments(p: FloatArray, a: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
    shape = np.broadcast_shapes(p.shape, a.shape, v.shape)[:-1]
    # At least one axis: the kernel works in place, which a 0-d result cannot.
    rx = np.broadcast_to(p[..., 0] - a[..., 0], shape).reshape(shape or (1,)).copy()
    ry = np.broadcast_to(p[..., 1] - a[..., 1], shape).reshape(shape or (1,)).copy()
    vx, vy = v[..., 0], v[..., 1]
    n2 = vx * vx + vy * vy
    tau, d2 = K.clamped_projection(rx, ry, vx, vy, norm2=np.where(n2 > 0, n2, 1.0))
    return tau.reshape(shape), d2.reshape(shape)


def _float_pairs(name: str, value: ArrayLike) -> FloatArray:
    a = np.asarray(value, dtype=float)
    if a.ndim == 0 or a.shape[-1] != 2:
        raise InputError(name, f"must have shape (..., 2), got {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(name, "contains NaN or inf")
    return a


def thin(points: ArrayLike, min_distance: float) -> NDArray[np.int64]:
    """Indices of the points kept when those closer than ``min_distance`` to the last kept go.

    The walk starts at the first point, which is always kept. Each decision depends on the last
    kept point, so this is a walk, not a filter on consecutive steps: a run of short steps is
    thinned to points ``min_distance`` apart. When every step is long enough all points are
    kept without the walk. A point with NaN coordinates is never far enough and is dropped.

    Parameters
    ----------
    points : array_like, (N, 2)
        The chain [m], N ≥ 0.
    min_distance : float
        Least distance [m] of a kept point from the previous kept one, ≥ 0.

    Returns
    -------
    ndarray of int, (M,)
        Increasing indices into ``points``; ``points[thin(points, d)]`` is the thinned chain.

    Examples
    --------
    >>> thin([[0, 0], [0.3, 0], [0.6, 0], [0.9, 0], [2, 0]], 0.5).tolist()
    [0, 2, 4]
    """
    d = check_number("min_distance", min_distance, low=0.0)
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError("points", f"must have shape (N, 2), got {p.shape}")
    return K.thin_indices(p, d)


def project_mahalanobis(goal: GoalPath, points: ArrayLike, weights: ArrayLike) -> Projection:
    """Point g of G least in (g − p)ᵀW(g − p), with one weight matrix W per point.

    On each segment a + τ(b − a) the quadratic is minimised in closed form at
    τ* = clamp(dᵀW(p − a) / dᵀWd, 0, 1), d = b − a; the least over segments wins, ties to the
    smallest arc length. With W = Σ⁻¹ this is the Mahalanobis distance D² of the contract.

    Parameters
    ----------
    goal : GoalPath
    points : array_like, (2,) or (N, 2)
    weights : array_like, (2, 2) or (N, 2, 2)
        Symmetric positive definite matrices.
    """
    packed = _goal(goal)
    p = as_points("points", points)
    w = np.asarray(weights, dtype=float)
    if w.shape == (2, 2):
        w = np.broadcast_to(w, (p.shape[0], 2, 2))
    if w.shape != (p.shape[0], 2, 2):
        raise InputError(
            "weights", f"must have shape (2, 2) or ({p.shape[0]}, 2, 2), got {w.shape}"
        )
    if not np.isfinite(w).all():
        raise InputError("weights", "contains NaN or inf")
    return _projection(
        packed, *K.project_mahalanobis(p[None], np.ascontiguousarray(w)[None], packed)
    )


def _arcs(arcs: ArrayLike) -> FloatArray:
    s = np.atleast_1d(np.asarray(arcs, dtype=float))
    if s.ndim != 1 or not np.isfinite(s).all():
        raise InputError("arcs", "must be a finite number or a 1-D array of them [m]")
    return s


def point_at(goal: GoalPath, arcs: ArrayLike) -> FloatArray:
    """Points G(σ) at arc lengths σ, clamped to [0, length]; shape (N, 2)."""
    pts, _ = K.point_and_normal_at(_goal(goal), _arcs(arcs)[None])
    return pts[0]


def normal_at(goal: GoalPath, arcs: ArrayLike) -> FloatArray:
    """Left unit normals n(σ) at arc lengths σ; at a vertex, the later segment's; shape (N, 2)."""
    _, n = K.point_and_normal_at(_goal(goal), _arcs(arcs)[None])
    return n[0]


def tangent_at(goal: GoalPath, arcs: ArrayLike) -> FloatArray:
    """Unit tangents u(σ) at arc lengths σ; at a vertex, the later segment's; shape (N, 2)."""
    n = normal_at(goal, arcs)
    return np.stack((n[:, 1], -n[:, 0]), axis=-1)


def lateral_offset(goal: GoalPath, points: ArrayLike) -> FloatArray:
    """Signed distance to G: positive left of the tangent of the projection's segment; (N,)."""
    p = as_points("points", points)
    proj = project(goal, p)
    v = goal.vectors[proj.segments]
    rel = p - proj.points
    side = np.sign(v[:, 0] * rel[:, 1] - v[:, 1] * rel[:, 0])
    return side * np.sqrt(proj.values)
