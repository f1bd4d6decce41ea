"""Scores of a predicted trajectory against the ground truth (CONTRACT §4).

- :func:`cross_track_error`: at horizons 1..6 s, the distance from the predicted point to the
  ground-truth track, extended linearly along its end headings.
- :func:`maneuver_class`: left, right, u-turn, straight or lane-change from the ground truth, so
  that results split by class as in the paper's Figure 4.

The tracking that turns a path into predicted points is :mod:`us_core.tracking`; the tables
that aggregate the scores are the report's.

The ground truth is not retimed
-------------------------------
CONTRACT §4 says "ground truth and learned trajectories are retimed with the same speed
profile". Here the predicted trajectories are retimed (the learned means by
:func:`us_core.tracking.retime`, the paths by pure pursuit at the speed profile) and the ground
truth is scored as recorded: :func:`cross_track_error` measures the distance from a predicted
point to the ground-truth *track*, which does not depend on when the actor was where along it.
Retiming the ground truth would only move the end of that track to the distance the speed
profile travels in 6 s: cut it short where the actor went farther (the predicted points beyond
the cut are then scored against a straight line through it instead of where the actor
drove), or extend it straight where the actor went less far (which the end extension here
already does). Measured both ways with ``python -m benchmarks.ground_truth_retiming``
(figures in BENCHMARKS.md, "Ground truth: recorded or retimed"): on the built-in suite the
means barely move and the ranking is the same; on the Argoverse 2 sample about a sixth of
the rows change, mostly for the worse at the 90th percentile. The recorded track keeps where
the actor actually went, so it is the reference (:data:`GROUND_TRUTH`, as the report states).

Examples
--------
>>> import numpy as np
>>> t = np.arange(1, 61) * 0.1
>>> gt = np.c_[10.0 * t, np.zeros(60)]
>>> cross_track_error(gt + [0.0, 1.5], gt, origin=(0.0, 0.0))
array([1.5, 1.5, 1.5, 1.5, 1.5, 1.5])
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from us_core.errors import InputError
from us_core.geometry import project_polyline, thin
from us_core.inputs import as_points
from us_core.validation import check_positive

__all__ = [
    "GROUND_TRUTH",
    "HORIZONS",
    "LANE_CHANGE_HEADING",
    "LANE_CHANGE_SHIFT",
    "MANEUVERS",
    "TURN_HEADING",
    "U_TURN_HEADING",
    "cross_track_error",
    "heading_change",
    "maneuver_class",
]

FloatArray = NDArray[np.float64]

#: How the ground truth is scored, in the words the report uses (see the module docstring).
GROUND_TRUTH = (
    "cross-track error to the recorded ground-truth track (not retimed: the distance to the "
    "track does not depend on the timing along it; see compare.metrics)"
)
#: The horizons of the paper's evaluation [s].
HORIZONS = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
#: The maneuver classes, in the order reports list them.
MANEUVERS = ("straight", "left", "right", "u-turn", "lane-change")
#: |Δψ| above this [rad] (150°) is a U-turn.
U_TURN_HEADING = math.radians(150.0)
#: |Δψ| above this [rad] (30°) is a left (Δψ > 0) or right (Δψ < 0) turn.
TURN_HEADING = math.radians(30.0)
#: A lane change needs |Δψ| at most this [rad] (30°, so any non-turn) ...
LANE_CHANGE_HEADING = math.radians(30.0)
#: ... and a lateral shift above this [m] (about 2/3 of a 3.5 m lane).
LANE_CHANGE_SHIFT = 2.5
#: Ground-truth points closer than this [m] to the previous kept one are ignored for headings.
HEADING_STEP = 0.5
#: A future step turning back by more than this from the previous one is jitter [rad].
REVERSAL = np.radians(120.0)
#: Points of the track closer than this [m] to the previous kept one are merged.
_MERGE = 1e-6


def _horizon_indices(horizons: Sequence[float], dt: float, n: int, name: str) -> NDArray[np.int64]:
    h = np.asarray(horizons, dtype=np.float64)
    if h.ndim != 1 or h.size == 0 or not np.isfinite(h).all():
        raise InputError("horizons", f"must be a non-empty 1-D sequence of times [s], got {h!r}")
    steps = h / dt
    idx = np.rint(steps).astype(np.int64)
    bad = np.flatnonzero((np.abs(steps - idx) > 1e-6) | (idx < 1))
    if bad.size:
        raise InputError(
            "horizons", f"must be positive multiples of dt = {dt} s, got {h[bad[0]]}", int(bad[0])
        )
    if idx.max() > n:
        raise InputError(
            name, f"has {n} points ({n * dt:g} s) but horizon {h.max():g} s needs {idx.max()}"
        )
    return idx - 1


def cross_track_error(
    predicted: ArrayLike,
    ground_truth: ArrayLike,
    *,
    horizons: Sequence[float] = HORIZONS,
    dt: float = 0.1,
    origin: ArrayLike | None = None,
) -> FloatArray:
    """Distance from the predicted point at each horizon to the ground-truth track.

    The track is the polyline through ``origin`` (the current position, when given) and the
    ground-truth points. A predicted point is projected on it (Euclidean, ties to the smallest
    arc length); when the projection falls on an end of the track, the distance is measured to
    the straight line through that end along its heading instead (both ends), so a
    prediction that runs past the last ground-truth point is scored by its lateral error only.
    The heading at an end is the direction to the first track point at least
    ``HEADING_STEP`` = 0.5 m from it (the end segment's when the actor moves 0.5 m per step or
    more). A track of zero length (an actor that does not move) scores the plain distance to its
    point.

    Parameters
    ----------
    predicted : array_like, shape (F, 2)
        Predicted positions [m] at ``dt, 2·dt, …``.
    ground_truth : array_like, shape (F', 2)
        Ground-truth positions [m] at the same times.
    horizons : sequence of float
        Horizons [s], multiples of ``dt``; the point for horizon h is ``predicted[h/dt - 1]``.
    dt : float
        Time step [s].
    origin : array_like, shape (2,), optional
        The current position, the first point of the track.

    Returns
    -------
    ndarray, shape (len(horizons),)
        Cross-track errors [m].

    Examples
    --------
    >>> gt = np.c_[np.arange(1.0, 61.0), np.zeros(60)]
    >>> cross_track_error(np.c_[np.arange(1.0, 61.0) + 30.0, np.ones(60)], gt, horizons=[6.0])
    array([1.])
    """
    dt = check_positive("dt", dt)
    pred = as_points("predicted", predicted)
    track = as_points("ground_truth", ground_truth)
    idx = _horizon_indices(horizons, dt, pred.shape[0], "predicted")
    if origin is not None:
        track = np.concatenate([as_points("origin", origin)[:1], track])
    track = track[thin(track, _MERGE)]
    p = pred[idx]
    if track.shape[0] == 1:
        return np.hypot(*(p - track[0]).T)
    proj = project_polyline(track, p)
    k = proj.segments
    # Projection on an end: the distance to the line through that end along its heading.
    u0 = _end_direction(track)
    u1 = _end_direction(track[::-1])
    r0 = p - track[0]
    r1 = p - track[-1]
    cross_first = np.abs(u0[0] * r0[:, 1] - u0[1] * r0[:, 0])
    cross_last = np.abs(u1[0] * r1[:, 1] - u1[1] * r1[:, 0])
    at_start = (k == 0) & (proj.taus <= 0.0)
    at_end = (k == track.shape[0] - 2) & (proj.taus >= 1.0) & ~at_start
    return np.where(at_start, cross_first, np.where(at_end, cross_last, proj.distances))


def _end_direction(track: FloatArray) -> FloatArray:
    """Return the unit direction at the first point of ``track``.

    It points to the first point at least ``HEADING_STEP`` away (the last point if none is), so
    slow, noisy steps do not swing it.
    """
    rel = track[1:] - track[0]
    far = np.flatnonzero(np.hypot(rel[:, 0], rel[:, 1]) >= HEADING_STEP)
    d = rel[far[0]] if far.size else rel[-1]
    return d / math.hypot(d[0], d[1])


def heading_change(history_heading: ArrayLike, future: ArrayLike, origin: ArrayLike) -> float:
    """Signed heading change Δψ [rad] from the current heading to the end of the ground truth.

    Headings along the future are those of its steps at least ``HEADING_STEP`` = 0.5 m long,
    unwrapped starting from the current heading, so a U-turn of 200° is 200°, not −160°; a
    step turning back by more than ``REVERSAL`` = 120° from the previous one (the jitter of an
    annotated box when the actor stops) is ignored.
    Returns 0 when the actor moves less than 0.5 m.
    """
    hh = np.asarray(history_heading, dtype=np.float64).reshape(-1)
    if hh.size == 0 or not np.isfinite(hh[-1]):
        raise InputError("history_heading", "needs a finite last (current) heading [rad]")
    psi0 = float(hh[-1])
    pts = np.concatenate([as_points("origin", origin)[:1], as_points("future", future)])
    pts = pts[thin(pts, HEADING_STEP)]
    if pts.shape[0] < 2:
        return 0.0
    step = np.diff(pts, axis=0)
    psi = np.unwrap(np.concatenate(([psi0], np.arctan2(step[:, 1], step[:, 0]))))
    # A step that turns back by more than REVERSAL from the one before is box jitter of an
    # almost stopped actor (a real U-turn turns gradually over many steps): skip it.
    kept = [psi[0]]
    for p in psi[1:]:
        if abs(p - kept[-1]) <= REVERSAL:
            kept.append(p)
    return float(kept[-1] - psi0)


def maneuver_class(history_xy: ArrayLike, history_heading: ArrayLike, future: ArrayLike) -> str:
    """Classify the ground truth's maneuver as left, right, u-turn, straight or lane-change.

    With Δψ from :func:`heading_change` (positive to the left):

    - ``|Δψ| > 150°``: u-turn;
    - ``Δψ > 30°``: left, ``Δψ < −30°``: right;
    - otherwise a lane change when the lateral shift exceeds 2.5 m. The shift is the end point's
      offset from the line along the current heading, minus what the heading change alone
      explains (a constant-curvature arc with chord D turning by Δψ ends D·sin(Δψ/2) to the
      side), so a gently curving road is not a lane change;
    - else straight.

    Parameters
    ----------
    history_xy : array_like, shape (N, 2)
        Past positions [m]; the last one is the current position.
    history_heading : array_like, shape (N,)
        Past headings [rad]; the last one is the current heading.
    future : array_like, shape (F, 2)
        Ground-truth future positions [m].

    Returns
    -------
    str
        One of :data:`MANEUVERS`.

    Examples
    --------
    >>> a = np.linspace(0.0, np.pi / 2, 61)[1:]
    >>> maneuver_class([[0.0, 0.0]], [0.0], np.c_[20 * np.sin(a), 20 - 20 * np.cos(a)])
    'left'
    """
    hist = as_points("history_xy", history_xy)
    fut = as_points("future", future)
    p0 = hist[-1]
    dpsi = heading_change(history_heading, fut, p0)
    if abs(dpsi) > U_TURN_HEADING:
        return "u-turn"
    if dpsi > TURN_HEADING:
        return "left"
    if dpsi < -TURN_HEADING:
        return "right"
    psi0 = float(np.asarray(history_heading, dtype=np.float64).reshape(-1)[-1])
    d = fut[-1] - p0
    lateral = math.cos(psi0) * d[1] - math.sin(psi0) * d[0]
    shift = lateral - math.hypot(d[0], d[1]) * math.sin(0.5 * dpsi)
    if abs(dpsi) <= LANE_CHANGE_HEADING and abs(shift) > LANE_CHANGE_SHIFT:
        return "lane-change"
    return "straight"
