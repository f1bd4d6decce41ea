"""Geometry on a goal path, vectorised over many points and all segments at once.

Every function takes one point ``(2,)`` or many ``(N, 2)`` and returns arrays over the points.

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

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from us_core import _kernels as K
from us_core.errors import InputError
from us_core.inputs import GoalPath, as_points

__all__ = [
    "Projection",
    "lateral_offset",
    "normal_at",
    "point_at",
    "project",
    "project_mahalanobis",
    "tangent_at",
]

FloatArray = NDArray[np.float64]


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


def _goal(goal: GoalPath) -> K.PackedGoals:
    if not isinstance(goal, GoalPath):
        raise InputError("goal", f"must be a GoalPath, got {type(goal).__name__}")
    return K.PackedGoals.pack([goal])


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
    seg, tau, d2 = K.project_euclidean(p[None], packed)
    pts, arcs = K.gather_points(packed, seg, tau)
    return Projection(pts[0], arcs[0], seg[0], tau[0], d2[0])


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
    seg, tau, val = K.project_mahalanobis(p[None], np.ascontiguousarray(w)[None], packed)
    pts, arcs = K.gather_points(packed, seg, tau)
    return Projection(pts[0], arcs[0], seg[0], tau[0], val[0])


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
    packed = _goal(goal)
    p = as_points("points", points)
    seg, tau, d2 = K.project_euclidean(p[None], packed)
    pts, _ = K.gather_points(packed, seg, tau)
    v = goal.vectors[seg[0]]
    rel = p - pts[0]
    side = np.sign(v[:, 0] * rel[:, 1] - v[:, 1] * rel[:, 0])
    return side * np.sqrt(d2[0])
