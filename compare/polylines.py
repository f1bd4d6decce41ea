"""Polyline helpers of the lane code: checks, arc lengths, resampling, cutting and joining.

Here are the small vectorised helpers the goal paths and the mode choice share, and the mean
distance of points to a polyline (the oracle's criterion). The projection itself is
:func:`us_core.geometry.project_polyline`; lane graphs and goal paths are in :mod:`compare.lanes`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from us_core.errors import InputError
from us_core.geometry import Projection
from us_core.inputs import as_points
from us_core.validation import check_positive

__all__ = ["PolylineProjection", "mean_distance", "resample_polyline"]

FloatArray = NDArray[np.float64]

# Successor polylines whose first point is this close to the path's last point drop it [m].
_JOIN_DISTANCE = 0.05


def _polyline(name: str, value: ArrayLike) -> FloatArray:
    a = np.asarray(value, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 2:
        raise InputError(name, f"must be a polyline of shape (n, 2) with n >= 2, got {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(name, "contains NaN or inf")
    return a


def _arcs(polyline: FloatArray) -> FloatArray:
    step = np.hypot(*np.diff(polyline, axis=0).T)
    return np.concatenate(([0.0], np.cumsum(step)))


#: The result of :func:`~us_core.geometry.project_polyline` (points, arcs, segments, taus,
#: distances).
PolylineProjection = Projection


def mean_distance(polyline: ArrayLike, points: ArrayLike) -> float:
    """Mean Euclidean distance [m] from ``points`` to the polyline (the oracle's criterion).

    Computed by GEOS (shapely), in C; :func:`~us_core.geometry.project_polyline` gives the same
    distances.
    """
    line = _polyline("polyline", polyline)
    q = as_points("points", points)
    return float(np.mean(shapely.distance(shapely.linestrings(line), shapely.points(q))))


def _point_at(line: FloatArray, arcs: FloatArray, s: FloatArray) -> FloatArray:
    s = np.clip(s, 0.0, arcs[-1])
    return np.column_stack([np.interp(s, arcs, line[:, 0]), np.interp(s, arcs, line[:, 1])])


def resample_polyline(
    polyline: ArrayLike, spacing: float = 1.0, *, start: float = 0.0, stop: float | None = None
) -> FloatArray:
    """Points every ``spacing`` metres of arc length from ``start`` to ``stop`` (both included).

    The last point is the one at ``stop`` (default: the end), so the spacing of the last step is
    at most ``spacing``.

    Examples
    --------
    >>> resample_polyline([[0, 0], [2.5, 0]], 1.0)[:, 0].tolist()
    [0.0, 1.0, 2.0, 2.5]
    """
    line = _polyline("polyline", polyline)
    spacing = check_positive("spacing", spacing)
    arcs = _arcs(line)
    s0 = float(np.clip(start, 0.0, arcs[-1]))
    s1 = float(arcs[-1]) if stop is None else float(np.clip(stop, s0, arcs[-1]))
    s = np.arange(s0, s1, spacing)
    s = np.append(s, s1) if s.size == 0 or s1 - s[-1] > 1e-9 else s
    if s.size == 1:
        s = np.array([s0, s1])
    return _point_at(line, arcs, s)


def _cut(line: FloatArray, arcs: FloatArray, s0: float, s1: float) -> FloatArray:
    """The part of a polyline between arc lengths ``s0 < s1`` (vertices inside kept).

    Vertices within 1e-9 m of arc of either end are left out, so no point is doubled.
    """
    inside = (arcs > s0 + 1e-9) & (arcs < s1 - 1e-9)
    head = _point_at(line, arcs, np.array([s0]))
    tail = _point_at(line, arcs, np.array([s1]))
    return np.concatenate([head, line[inside], tail])


def _join(parts: Sequence[FloatArray]) -> FloatArray:
    out = [parts[0]]
    for p in parts[1:]:
        if np.hypot(*(p[0] - out[-1][-1])) < _JOIN_DISTANCE:
            p = p[1:]
        if len(p):
            out.append(p)
    return np.concatenate(out)


def _wrap(angle: FloatArray | float) -> Any:
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi
