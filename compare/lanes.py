"""Goal paths from a lane graph, and the choice of the learned mode by dynamic time warping.

Here are :func:`dtw_distance` and :func:`choose_mode` (the paper's mode choice), with the goal
paths re-exported from where they live: the candidates in :mod:`compare.goal_paths`, the
oracle and compatible choices in :mod:`compare.goal_choice`, polyline helpers in
:mod:`compare.polylines`.

The choice of the goal among the candidates is either the paper's **oracle**
(:func:`choose_oracle`: smallest mean distance of the ground truth to the path, within 100 m) or,
without looking at the future, the **most compatible** path (:func:`choose_compatible`: the
largest breakaway T of the contract's compatibility score, ties broken by the mean score). With
several modes of the learned model, :func:`choose_mode` takes the one closest to the goal path by
dynamic time warping (:func:`dtw_distance`), as the paper does.

The polyline projection is :func:`us_core.geometry.project_polyline` (re-exported here); the
lane graph itself is :class:`compare.scenario.LaneGraph`, built by the loaders.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from compare.dtw import dtw_batch
from compare.goal_choice import ORACLE_MAX_DISTANCE, assign_goals, choose_compatible, choose_oracle
from compare.goal_paths import (
    BACK_DISTANCE,
    LANE_CHANGE_MIN_LENGTH,
    LANE_CHANGE_SHARE,
    MAX_CANDIDATES,
    MAX_DISTANCE,
    MAX_HEADING,
    MAX_LANE_CHANGES,
    candidate_goal_paths,
    goal_length,
    lanes_near,
)
from compare.polylines import PolylineProjection, _polyline, mean_distance, resample_polyline
from compare.scenario import Modes
from us_core import GoalPath
from us_core.errors import InputError
from us_core.geometry import project_polyline
from us_core.inputs import as_points

__all__ = [
    "BACK_DISTANCE",
    "LANE_CHANGE_MIN_LENGTH",
    "LANE_CHANGE_SHARE",
    "MAX_CANDIDATES",
    "MAX_LANE_CHANGES",
    "MAX_DISTANCE",
    "MAX_HEADING",
    "ORACLE_MAX_DISTANCE",
    "PolylineProjection",
    "assign_goals",
    "candidate_goal_paths",
    "choose_compatible",
    "choose_mode",
    "choose_oracle",
    "dtw_distance",
    "goal_length",
    "lanes_near",
    "mean_distance",
    "project_polyline",
    "resample_polyline",
]


def dtw_distance(a: ArrayLike, b: ArrayLike, *, open_end: bool = False) -> float:
    """Dynamic time warping distance between two point sequences.

    ``D(i, j) = ‖a_i − b_j‖ + min(D(i−1, j), D(i, j−1), D(i−1, j−1))`` with ``D(0, 0) = ‖a_0 −
    b_0‖``; the result is ``D(n−1, m−1)``, or with ``open_end`` ``min_j D(n−1, j)`` (all of ``a``
    matched to a prefix of ``b``). O(n·m) work: compiled with numba when it is installed, else
    by anti-diagonals in n + m numpy steps (:mod:`compare.dtw`; both give the same floats).

    Parameters
    ----------
    a : array_like, shape (n, 2)
    b : array_like, shape (m, 2)
    open_end : bool
        Let ``a`` end anywhere along ``b``.

    Examples
    --------
    >>> dtw_distance([[0, 0], [1, 0]], [[0, 1], [0, 1], [1, 1]])
    3.0
    """
    x = as_points("a", a)
    y = as_points("b", b)
    if len(x) == 0 or len(y) == 0:
        raise InputError("a" if len(x) == 0 else "b", "must have at least one point")
    return float(dtw_batch(x[None], y, open_end)[0])


def choose_mode(
    modes: Modes | ArrayLike,
    goal: GoalPath | ArrayLike,
    *,
    start: ArrayLike | None = None,
    spacing: float = 1.0,
) -> int:
    """The mode closest to the goal path by dynamic time warping (the paper's choice).

    The goal path is resampled every ``spacing`` metres from the projection of ``start``
    (default: the mean of the modes' first waypoints) to its end, and each mode's means are
    compared with it by open-end DTW (:func:`dtw_distance`, all modes in one call): the whole
    mode against the part of the goal it covers, so a mode that stops early is not penalised for
    the path beyond it.

    Parameters
    ----------
    modes : Modes or array_like, shape (M, H, 2)
        The modes (their means).
    goal : GoalPath or array_like, shape (n, 2)
        The goal path.
    start : array_like, shape (2,), optional
        Where the comparison starts along the goal (typically the actor's position).
    spacing : float
        Resampling distance [m] of the goal path.

    Returns
    -------
    int
        Index of the closest mode (the first on ties).
    """
    means = np.asarray(modes.means if isinstance(modes, Modes) else modes, dtype=float)
    if means.ndim != 3 or means.shape[2] != 2 or means.shape[0] < 1 or means.shape[1] < 1:
        raise InputError("modes", f"means must have shape (M, H, 2), got {means.shape}")
    if not np.isfinite(means).all():
        raise InputError("modes", "means must be finite")
    line = _polyline("goal", goal.points if isinstance(goal, GoalPath) else goal)
    s = means[:, 0].mean(axis=0) if start is None else as_points("start", start)[0]
    s0 = float(project_polyline(line, s).arcs[0])
    ref = resample_polyline(line, spacing, start=s0)
    return int(np.argmin(dtw_batch(means, ref, open_end=True)))
