"""Compatibility of the learned waypoints with the goal path, and the breakaway T (CONTRACT §2).

S_t = 1 when the footprint P_t intersects G (touching counts, through shapely's vectorised
predicates); otherwise S_t = max over the vertices p of exp(−D²/2) with
D² = min over g ∈ G of (g − p)ᵀΣ_t⁻¹(g − p) (``projection="mahalanobis"``) or
D² = (Π_G(p) − p)ᵀΣ_t⁻¹(Π_G(p) − p) (``"euclidean"``, the paper's onboard shortcut).
The breakaway is T = max{t : S_t ≥ α}, and T = 0 when no waypoint is compatible.

Also here: the footprints (rectangles along the headings). The projections are
:mod:`us_core.geometry`'s kernels; the schedule that uses T is :mod:`us_core.schedule`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from us_core import _kernels as K
from us_core._packed import FloatArray
from us_core.errors import InputError
from us_core.inputs import (
    PROJECTIONS,
    ActorShape,
    GaussianTrajectory,
    GoalPath,
    validate_polygons,
)

__all__ = ["breakaway", "compatibility_scores", "footprints", "headings_of"]

_MIN_STEP = 1e-6


def headings_of(trajectory: GaussianTrajectory) -> FloatArray:
    """Headings ψ_t [rad] used for a footprint, shape (H,).

    The trajectory's own headings when given; else the direction of
    ``numpy.gradient(means, axis=0)``, carrying the last valid heading over steps shorter than
    1e-6 m (leading short steps take the first valid heading; with none at all, or H = 1, the
    heading is 0: a rectangle is then placed along the x axis).
    """
    if trajectory.headings is not None:
        return trajectory.headings
    return _headings_from_means(trajectory.means[None])[0]


def _headings_from_means(means: FloatArray) -> FloatArray:
    """Batched :func:`headings_of` for means (A, H, 2)."""
    a, h, _ = means.shape
    if h < 2:
        return np.zeros((a, h))
    grad = np.gradient(means, axis=1)
    valid = np.hypot(grad[..., 0], grad[..., 1]) >= _MIN_STEP
    psi = np.arctan2(grad[..., 1], grad[..., 0])
    idx = np.where(valid, np.arange(h)[None, :], -1)
    idx = np.maximum.accumulate(idx, axis=1)
    first = np.where(valid.any(axis=1), valid.argmax(axis=1), -1)
    idx = np.where(idx < 0, first[:, None], idx)
    out = np.take_along_axis(psi, np.maximum(idx, 0), axis=1)
    return np.where(idx < 0, 0.0, out)


def _rectangles(
    means: FloatArray, psi: FloatArray, length: FloatArray, width: FloatArray
) -> FloatArray:
    """Rectangles (A, H, 4, 2) centred on means (A, H, 2) along psi (A, H)."""
    corners = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])
    local = corners[None, None] * np.stack((length, width), axis=-1)[:, None, None, :]
    c, s = np.cos(psi)[..., None], np.sin(psi)[..., None]
    x = local[..., 0] * c - local[..., 1] * s
    y = local[..., 0] * s + local[..., 1] * c
    return means[:, :, None, :] + np.stack((x, y), axis=-1)


def footprints(trajectory: GaussianTrajectory, shape: ActorShape) -> FloatArray:
    """Rectangle footprints (H, 4, 2) of ``shape`` centred on μ_t along :func:`headings_of`."""
    if not isinstance(shape, ActorShape):
        raise InputError("shape", f"must be an ActorShape, got {type(shape).__name__}")
    psi = headings_of(trajectory)
    return _rectangles(
        trajectory.means[None], psi[None], np.array([shape.length]), np.array([shape.width])
    )[0]


def actor_footprints(
    trajectory: GaussianTrajectory, polygons: ArrayLike | None, shape: ActorShape | None
) -> FloatArray | None:
    """Resolve the footprint arguments: explicit polygons, a shape, or None (the point μ_t)."""
    if polygons is not None and shape is not None:
        raise InputError("polygons", "give either polygons or shape, not both")
    if polygons is not None:
        return validate_polygons(polygons, trajectory.horizon)
    if shape is not None:
        return footprints(trajectory, shape)
    return None


def scores_packed(
    means: FloatArray,
    precisions: FloatArray,
    polygons: FloatArray | None,
    has_polygon: NDArray[np.bool_],
    goals: K.PackedGoals,
    lines: Sequence[object],
    projection: str,
) -> FloatArray:
    """Batched scores (A, H).

    ``polygons`` is (A, H, V, 2) (rows of actors without a footprint hold their means), or None
    when no actor has one; ``lines`` are the prepared shapely paths, one per actor.
    """
    a, h, _ = means.shape
    verts = means[:, :, None, :] if polygons is None else polygons
    v = verts.shape[2]
    hit = np.zeros((a, h), dtype=bool)
    if polygons is not None and has_polygon.any():
        rows = np.flatnonzero(has_polygon)
        polys = shapely.polygons(polygons[rows].reshape(rows.size * h, v, 2))
        line_arr = np.empty(rows.size, dtype=object)
        line_arr[:] = [lines[int(i)] for i in rows]
        hit[rows] = shapely.intersects(np.repeat(line_arr, h), polys).reshape(rows.size, h)
    scores = np.ones((a, h))
    if projection == "mahalanobis":
        if polygons is None and not K.USE_NUMBA:
            # No footprint hits (there are none): every row, without gathered copies (the
            # numpy kernel reads these views as it reads copies).
            d2 = K.min_mahalanobis_np(
                verts.reshape(a * h, v, 2),
                precisions.reshape(a * h, 2, 2),
                np.arange(a * h) // h,
                goals,
            )
            return np.exp(-0.5 * d2).reshape(a, h)
        # Only footprints that miss the path need the vertex distances.
        todo = np.flatnonzero(~hit.ravel())
        if todo.size:
            d2 = K.min_mahalanobis(
                verts.reshape(a * h, v, 2)[todo],
                precisions.reshape(a * h, 2, 2)[todo],
                todo // h,
                goals,
            )
            scores.ravel()[todo] = np.exp(-0.5 * d2)
        return scores
    pts = verts.reshape(a, h * v, 2)
    seg, tau, _ = K.project_euclidean(pts, goals)
    g = K.points_on(goals, seg, tau)
    d2 = K.quad2(precisions[:, :, None], (g - pts).reshape(a, h, v, 2)).min(axis=2)
    return np.where(hit, 1.0, np.exp(-0.5 * d2))


def compatibility_scores(
    trajectory: GaussianTrajectory,
    goal: GoalPath,
    polygons: ArrayLike | None = None,
    *,
    shape: ActorShape | None = None,
    projection: str = "mahalanobis",
) -> FloatArray:
    """Compatibility S_t ∈ [0, 1] of every waypoint with the goal path, shape (H,).

    Parameters
    ----------
    trajectory : GaussianTrajectory
    goal : GoalPath
    polygons : array_like (H, V, 2), optional
        Explicit footprints; or give ``shape``; with neither, the footprint is the point μ_t.
    shape : ActorShape, optional
    projection : {"mahalanobis", "euclidean"}

    Examples
    --------
    >>> import numpy as np
    >>> from us_core import GaussianTrajectory, GoalPath
    >>> traj = GaussianTrajectory([[0.0, 1.0]], [np.eye(2)])
    >>> compatibility_scores(traj, GoalPath([[-5, 0], [5, 0]])).round(4).tolist()
    [0.6065]
    """
    if projection not in PROJECTIONS:
        raise InputError("projection", f"unknown {projection!r}; valid: {', '.join(PROJECTIONS)}")
    polys = actor_footprints(trajectory, polygons, shape)
    return scores_packed(
        trajectory.means[None],
        trajectory.precisions[None],
        None if polys is None else polys[None],
        np.array([polys is not None]),
        K.PackedGoals.pack([goal]),
        [goal.prepared_line],
        projection,
    )[0]


def breakaway(scores: ArrayLike, alpha: float) -> int:
    """T = max{t : S_t ≥ α} (1-based), and 0 when no waypoint is compatible."""
    s = np.asarray(scores, dtype=float)
    if s.ndim != 1:
        raise InputError("scores", f"must be 1-D (H,), got shape {s.shape}")
    if not 0 < alpha <= 1:
        raise InputError("alpha", f"must be in (0, 1], got {alpha!r}")
    return int(breakaway_packed(s[None], alpha)[0])


def breakaway_packed(scores: FloatArray, alpha: float) -> NDArray[np.int64]:
    """Batched breakaway (A,) from scores (A, H) (padding must hold scores below α)."""
    ok = scores >= alpha
    h = scores.shape[1]
    last = h - np.argmax(ok[:, ::-1], axis=1)
    return np.where(ok.any(axis=1), last, 0).astype(np.int64)
