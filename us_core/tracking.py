"""Tracking a path the way the paper's evaluation does (CONTRACT §4).

The polyline projection and the thinning are :mod:`us_core.geometry`'s; the evaluation that
tracks every method's path and scores it lives in :mod:`compare`.

Three pieces, shared by every method of the comparison:

- :func:`speed_profile`: the paper's speed profile from the state at t = 0: the acceleration
  a0 is held for ``hold`` = 2 s, then brought to zero with a jerk of 1 m/s³, and the speed is
  clamped to [0, 15] m/s. Speed and distance travelled are closed forms, vectorised over time.
- :func:`pure_pursuit`: a kinematic unicycle that follows a path with the pure-pursuit law from
  the actor's position, heading, speed and acceleration at t = 0 (lookahead 5 m, turn radius at
  least 5 m — 10 m for large vehicles, which the caller passes — two steps per 0.1 s). Its
  progress along the path never decreases, and a fold or hook of the path (a stitched path
  that steps back before going on, a tail of stacked points) cannot trap it: when the
  lookahead point falls behind the actor it moves on to the path ahead, and past its end a path
  runs on along its direction over the last lookahead when its last step turns back or is too
  short to have one (see the function's docstring). Paths are tracked as given: nothing is
  thinned beyond merging points closer than 1e-9 m.
- :func:`retime`: places points along a polyline at the distances of the same speed profile.

Examples
--------
>>> import numpy as np
>>> prof = speed_profile(10.0, 1.0, [0.0, 2.0, 3.0, 6.0])
>>> prof.speed
array([10. , 12. , 12.5, 12.5])
>>> tr = pure_pursuit([[0.0, 0.0], [100.0, 0.0]], (0.0, 0.0), 0.0, 10.0, 0.0)
>>> tr.xy.shape, float(tr.xy[-1, 0])
((60, 2), 60.0)
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from us_core._packed import FloatArray
from us_core.errors import InputError
from us_core.geometry import project_polyline, thin
from us_core.inputs import as_points
from us_core.validation import check_integer, check_number

__all__ = ["SpeedProfile", "Tracked", "pure_pursuit", "retime", "speed_profile"]


#: Consecutive path points closer than this [m] are merged before tracking or retiming.
MERGE_DISTANCE = 1e-9
#: Pure pursuit searches the projection up to twice the step's travel plus this [m] ahead of the
#: previous one: wide enough to keep up with the actor (a lagging projection catches up at this
#: rate), narrow enough not to jump across a fold of the path. A fold that would trap the
#: tracker is left by the recovery step instead (:func:`pure_pursuit`).
WINDOW_MARGIN = 1.0
#: Past its end a path runs on along its last segment when that is at least this long [m] and
#: does not turn back from the path's direction over the last lookahead; otherwise (a tail of
#: stacked points, which has no direction of its own, or a fold at the very end) along that
#: direction over the last lookahead.
END_HEADING_STEP = 0.5


class SpeedProfile(NamedTuple):
    """Speed [m/s] and distance travelled [m] at the requested times (same shape as times)."""

    speed: FloatArray
    distance: FloatArray


class Tracked(NamedTuple):
    """A tracked trajectory at ``t = dt, 2·dt, …, horizon``.

    Attributes
    ----------
    times : ndarray, shape (H,)
        Output times [s].
    xy : ndarray, shape (H, 2)
        Positions [m].
    heading : ndarray, shape (H,)
        Headings [rad], continuous (not wrapped).
    speed : ndarray, shape (H,)
        Speeds [m/s] from :func:`speed_profile`.
    curvature : ndarray, shape (H·substeps,)
        Curvature [1/m] commanded in each integration step (after the turn-radius clamp).
    progress : ndarray, shape (H,)
        Arc length [m] of the tracker's projection on the path at the output times (past the
        path's length on the extension of its last segment); never decreasing.
    recoveries : int
        Integration steps in which the lookahead point lay behind the actor and the projection
        moved on to the path ahead (0 on a path without folds or hooks).
    """

    times: FloatArray
    xy: FloatArray
    heading: FloatArray
    speed: FloatArray
    curvature: FloatArray
    progress: FloatArray
    recoveries: int


def _unclamped(
    t: FloatArray, v0: float, a0: float, hold: float, jerk: float
) -> tuple[FloatArray, FloatArray]:
    """Speed and distance of the profile without the speed clamp (closed form)."""
    s = math.copysign(1.0, a0)
    ramp = abs(a0) / jerk  # duration of the jerk phase
    v1 = v0 + a0 * hold
    x1 = v0 * hold + 0.5 * a0 * hold * hold
    v2 = v1 + 0.5 * a0 * ramp
    x2 = x1 + v1 * ramp + 0.5 * a0 * ramp * ramp - s * jerk * ramp**3 / 6.0
    t1 = np.minimum(t, hold)
    u = np.clip(t - hold, 0.0, ramp)
    w = np.maximum(t - hold - ramp, 0.0)
    v = np.where(
        t <= hold,
        v0 + a0 * t1,
        np.where(t <= hold + ramp, v1 + a0 * u - 0.5 * s * jerk * u * u, v2),
    )
    x = np.where(
        t <= hold,
        v0 * t1 + 0.5 * a0 * t1 * t1,
        np.where(
            t <= hold + ramp,
            x1 + v1 * u + 0.5 * a0 * u * u - s * jerk * u**3 / 6.0,
            x2 + v2 * w,
        ),
    )
    return v, x


def _crossing(v0: float, a0: float, bound: float, hold: float, jerk: float) -> float:
    """First time at which the unclamped speed reaches ``bound`` (inf if never)."""
    if a0 == 0.0 or (bound - v0) * a0 < 0:
        return math.inf
    if (bound - v0) == 0.0:
        return 0.0
    v1 = v0 + a0 * hold
    if (bound - v1) * a0 <= 0:  # reached while the acceleration is held
        return (bound - v0) / a0
    amp = abs(a0)
    gap = abs(bound - v1)  # what is left to gain in the jerk phase, where |Δv| = A·u − j·u²/2
    if gap > amp * amp / (2.0 * jerk):
        return math.inf
    disc = max(amp * amp - 2.0 * jerk * gap, 0.0)
    # The smaller root, written to avoid cancellation when the gap is small.
    return hold + 2.0 * gap / (amp + math.sqrt(disc))


def speed_profile(
    v0: float,
    a0: float,
    times: ArrayLike,
    *,
    hold: float = 2.0,
    jerk: float = 1.0,
    v_max: float = 15.0,
) -> SpeedProfile:
    r"""Speed and distance travelled under the paper's speed profile, in closed form.

    The acceleration is a0 for ``0 ≤ t ≤ hold``, then its magnitude decreases linearly to zero at
    the rate ``jerk`` (over ``|a0|/jerk`` seconds), then it is zero. The speed starts at
    ``clip(v0, 0, v_max)`` and saturates at 0 or ``v_max``: because the acceleration never
    changes sign, the unclamped speed is monotone and the clamped one is its clip, with the
    distance continued linearly at the bound after the crossing time. With A = |a0|, s = sign a0,
    u = t − hold, ramp = A/j:

    .. math::
        v(t) = v_0 + a_0 t \;(t \le h),\quad v_1 + a_0 u - s j u^2/2 \;(u \le A/j),\quad
        v_1 + a_0 A / (2j) \;\text{after}.

    Parameters
    ----------
    v0 : float
        Speed at t = 0 [m/s]; clipped into [0, v_max].
    a0 : float
        Acceleration at t = 0 [m/s²].
    times : array_like
        Times [s], any shape, each ≥ 0.
    hold : float
        How long a0 is held [s], ≥ 0.
    jerk : float
        Rate at which the acceleration is brought to zero [m/s³], > 0.
    v_max : float
        Upper speed bound [m/s], > 0.

    Returns
    -------
    SpeedProfile
        ``speed`` [m/s] and ``distance`` [m] from t = 0, arrays with the shape of ``times``.

    Examples
    --------
    >>> speed_profile(2.0, -1.0, [1.0, 5.0]).speed
    array([1., 0.])
    """
    v0 = check_number("v0", v0)
    a0 = check_number("a0", a0)
    hold = check_number("hold", hold, low=0.0)
    jerk = check_number("jerk", jerk, low=0.0, strict=True)
    v_max = check_number("v_max", v_max, low=0.0, strict=True)
    try:
        t = np.asarray(times, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise InputError("times", f"must be an array of numbers, got {type(times).__name__}") from e
    if not np.isfinite(t).all():
        raise InputError("times", "contains NaN or inf; valid: finite times >= 0 [s]")
    if (t < 0).any():
        raise InputError("times", f"must be >= 0 [s], got min {float(t.min())!r}")
    v0 = min(max(v0, 0.0), v_max)
    v, x = _unclamped(t, v0, a0, hold, jerk)
    if a0 == 0.0:
        return SpeedProfile(np.full_like(t, v0), v0 * t)
    bound = v_max if a0 > 0 else 0.0
    tc = _crossing(v0, a0, bound, hold, jerk)
    if math.isfinite(tc):
        _, xc = _unclamped(np.array(tc), v0, a0, hold, jerk)
        after = t > tc
        v = np.where(after, bound, v)
        x = np.where(after, float(xc) + bound * (t - tc), x)
    # Rounding near the crossing can step a hair outside the bounds.
    return SpeedProfile(np.clip(v, 0.0, v_max), x)


def _clean_polyline(name: str, points: ArrayLike) -> FloatArray:
    """Points as (N, 2) with consecutive near-duplicates (< MERGE_DISTANCE) merged."""
    pts = as_points(name, points)
    return pts[thin(pts, MERGE_DISTANCE)]


def _time_grid(horizon: float, dt: float) -> int:
    n = horizon / dt
    steps = round(n)
    if steps < 1 or abs(n - steps) > 1e-6:
        raise InputError(
            "horizon", f"must be a positive multiple of dt = {dt}, got {horizon} ({n:.6g} steps)"
        )
    return steps


def _initial_arc(
    pts: FloatArray, ext: FloatArray, arcs: FloatArray, p: FloatArray
) -> tuple[float, int]:
    """Return the arc and segment of p's projection on the path (ties to the smallest arc).

    Only when it falls on the end vertex is the path extended past the end (an actor already
    beyond the path), along the end direction of ``ext`` (the path with, where its last
    segment is short, the vertex of :func:`_with_end_direction`), so a closed path starts at
    its beginning, not its end.
    """
    proj = project_polyline(pts, p)
    k, t = int(proj.segments[0]), float(proj.taus[0])
    if k == pts.shape[0] - 2 and t >= 1.0:
        if ext.shape[0] > pts.shape[0]:
            k, t = k + 1, 0.0  # on along the end direction
        v = ext[k + 1] - ext[k]
        r = p - ext[k]
        t = max(float((r[0] * v[0] + r[1] * v[1]) / (v[0] * v[0] + v[1] * v[1])), t)
    return float(arcs[k] + t * (arcs[k + 1] - arcs[k])), k


def _chord_back(pts: FloatArray, distance: float) -> FloatArray:
    """Unit vector to the end from the last point at least ``distance`` from it (else the first)."""
    rel = pts[:-1] - pts[-1]
    far = np.flatnonzero(np.hypot(rel[:, 0], rel[:, 1]) >= distance)
    d = -rel[far[-1]] if far.size else -rel[0]
    return np.asarray(d / math.hypot(d[0], d[1]))


def _with_end_direction(pts: FloatArray, lookahead: float) -> FloatArray:
    """The path with one more vertex past its end where its last segment gives no direction.

    Past its end a path runs on along its last segment when that is at least
    :data:`END_HEADING_STEP` long and turns back by at most 90° from the path's direction over
    the last ``lookahead`` (the direction to the end from the last point at least that far from
    it). Otherwise it runs on along that direction over the last ``lookahead``: a tail of
    stacked points with steps of millimetres (a prediction that slows down) has no direction of
    its own, and a path that ends in a fold or hook continues as it went before the fold. For
    these a vertex ``END_HEADING_STEP`` past the end along that direction is added; other paths
    are returned as they are. Only the tracking loop sees the added vertex; the initial
    projection uses the path itself (a closed path must not start on it).
    """
    last = pts[-1] - pts[-2]
    length = math.hypot(last[0], last[1])
    overall = _chord_back(pts, lookahead)
    if length >= END_HEADING_STEP and float(last @ overall) >= 0.0:
        return pts
    return np.concatenate([pts, [pts[-1] + END_HEADING_STEP * overall]])


def _clamped_point(
    x: float,
    y: float,
    m: int,
    lo: float,
    hi: float,
    px: list[float],
    py: list[float],
    ux: list[float],
    uy: list[float],
) -> tuple[float, float]:
    """Closest point to (x, y) of segment m's stretch [lo, hi] [m]: its offset along m, and d²."""
    along = (x - px[m]) * ux[m] + (y - py[m]) * uy[m]
    along = min(max(along, lo), hi)
    qx = px[m] + along * ux[m] - x
    qy = py[m] + along * uy[m] - y
    return along, qx * qx + qy * qy


def _point_along(
    target: float,
    j: int,
    last: int,
    arcs: list[float],
    px: list[float],
    py: list[float],
    ux: list[float],
    uy: list[float],
    x: float,
    y: float,
) -> tuple[int, float, float]:
    """The point at arc ``target`` (on from segment j, past the end along the last one).

    Returns its segment and the vector to it from (x, y).
    """
    while j < last and arcs[j + 1] < target:
        j += 1
    off = target - arcs[j]
    return j, px[j] + off * ux[j] - x, py[j] + off * uy[j] - y


def _ahead_projection(
    x: float,
    y: float,
    c: float,
    s: float,
    start: float,
    first: int,
    px: list[float],
    py: list[float],
    ux: list[float],
    uy: list[float],
    arcs: list[float],
    lens: list[float],
    reach: float,
) -> tuple[float, int] | None:
    """Closest point to (x, y) of the path beyond arc ``start`` and ahead of the actor.

    "Ahead" is the open half-plane in front of the heading (cos ψ, sin ψ) = (c, s). On each
    segment from ``first`` on (the last one extended past the end of the path) that part is an
    interval of the segment, so the closest point is the clamped projection onto it. Returns
    its arc and segment, or None when no part of the path beyond ``start`` is ahead within
    ``reach`` of the actor.
    """
    last = len(lens) - 1
    best_d2 = reach * reach
    best: tuple[float, int] | None = None
    for m in range(first, last + 1):
        lo = max(start - arcs[m], 0.0)
        hi = math.inf if m == last else lens[m]
        if lo > hi:
            continue
        # (P(a) − x)·u > 0 with P(a) = p_m + a·u_m: a·(u_m·u) > −(p_m − x)·u.
        rate = ux[m] * c + uy[m] * s
        offset = (px[m] - x) * c + (py[m] - y) * s
        if rate > 0.0:
            lo = max(lo, -offset / rate)
        elif rate < 0.0:
            hi = min(hi, -offset / rate)
        elif offset <= 0.0:
            continue
        if not lo < hi:
            continue
        along, d2 = _clamped_point(x, y, m, lo, hi, px, py, ux, uy)
        if d2 <= best_d2 and (best is None or d2 < best_d2):
            best_d2, best = d2, (arcs[m] + along, m)
    return best


def pure_pursuit(
    path: ArrayLike,
    position: ArrayLike,
    heading: float,
    speed: float,
    acceleration: float,
    *,
    horizon: float = 6.0,
    dt: float = 0.1,
    lookahead: float = 5.0,
    min_turn_radius: float = 5.0,
    substeps: int = 2,
) -> Tracked:
    """Follow ``path`` with a kinematic unicycle and the pure-pursuit law (CONTRACT §4).

    From the state at t = 0, each of the ``horizon/dt · substeps`` integration steps:

    1. projects the position on the path, searching only forward of the previous projection
       (arc from the previous one up to twice the step's travel plus ``WINDOW_MARGIN`` = 1 m
       ahead), so progress is monotone and a path that turns back (a U-turn) is followed, not
       short-cut; past its end the path runs on along its end direction (the last segment's,
       unless that segment is shorter than ``END_HEADING_STEP`` = 0.5 m or turns back from
       the path's direction over the last lookahead, which is then taken: a tail of stacked
       points or a fold at the very end; see :func:`_with_end_direction`);
    2. takes the lookahead point ``lookahead`` metres further along the path (past the end,
       along the end direction). When that point is not ahead of the actor (it lies
       behind the line through the actor across its heading, so pursuing it would turn the
       actor around), the path folds back within the lookahead, as a stitched path with a hook
       or a zig-zag of stacked points does. The projection then moves on to the closest point of
       the path beyond the lookahead point that lies ahead of the actor and within the lookahead
       distance of it, and the lookahead point is taken from there (a *recovery*, counted in
       ``Tracked.recoveries``). A path that turns back for good (a U-turn) has no such point and
       is followed round as before; a path the actor follows never triggers it;
    3. steers with the curvature κ = 2 sin(α)/ℓ, α the angle from the heading to the lookahead
       point and ℓ its distance (ℓ equals the lookahead on a straight path; with ℓ the law is
       exact on a circle), clamped to ``|κ| ≤ 1/min_turn_radius``;
    4. moves along the arc of curvature κ (integrated exactly) by the distance the speed
       profile travels in that step.

    Parameters
    ----------
    path : array_like, shape (N, 2)
        The path [m], at least two distinct points.
    position : array_like, shape (2,)
        Position at t = 0 [m].
    heading : float
        Heading at t = 0 [rad].
    speed, acceleration : float
        Speed [m/s] and acceleration [m/s²] at t = 0 (see :func:`speed_profile`).
    horizon, dt : float
        The output is at ``dt, 2·dt, …, horizon`` [s].
    lookahead : float
        Lookahead distance along the path [m], > 0.
    min_turn_radius : float
        Smallest turn radius [m], > 0 (5 m; 10 m for large vehicles).
    substeps : int
        Integration steps per ``dt``, ≥ 1.

    Returns
    -------
    Tracked
        Times, positions, headings, speeds, the commanded curvatures, the progress along the
        path and the number of recoveries.

    Examples
    --------
    >>> tr = pure_pursuit([[0.0, 0.0], [50.0, 0.0]], (0.0, 2.0), 0.0, 10.0, 0.0)
    >>> abs(float(tr.xy[-1, 1])) < 0.05
    True
    """
    pts = _clean_polyline("path", path)
    if pts.shape[0] < 2:
        raise InputError("path", f"needs at least two distinct points, got {pts.shape[0]}")
    pos = as_points("position", position)
    if pos.shape[0] != 1:
        raise InputError("position", f"must be one point (2,), got {pos.shape[0]} points")
    psi = check_number("heading", heading)
    speed = check_number("speed", speed)
    acceleration = check_number("acceleration", acceleration)
    dt = check_number("dt", dt, low=0.0, strict=True)
    horizon = check_number("horizon", horizon, low=0.0, strict=True)
    lookahead = check_number("lookahead", lookahead, low=0.0, strict=True)
    min_turn_radius = check_number("min_turn_radius", min_turn_radius, low=0.0, strict=True)
    substeps = check_integer("substeps", substeps, low=1)
    steps = _time_grid(horizon, dt)
    n = steps * substeps
    h = dt / substeps
    tgrid = np.arange(n + 1) * h
    prof = speed_profile(speed, acceleration, tgrid)
    travel = np.diff(prof.distance).tolist()
    kmax = 1.0 / min_turn_radius

    ext = _with_end_direction(pts, lookahead)
    vec = ext[1:] - ext[:-1]
    seglen = np.hypot(vec[:, 0], vec[:, 1])
    arcs_a = np.concatenate(([0.0], np.cumsum(seglen)))
    px = ext[:, 0].tolist()
    py = ext[:, 1].tolist()
    ux = (vec[:, 0] / seglen).tolist()
    uy = (vec[:, 1] / seglen).tolist()
    arcs = arcs_a.tolist()
    lens = seglen.tolist()
    last = len(lens) - 1

    x, y = float(pos[0, 0]), float(pos[0, 1])
    sigma, k = _initial_arc(pts, ext, arcs_a, pos[0])
    j = k  # segment of the lookahead point (monotone, like k)
    xs = np.empty(n)
    ys = np.empty(n)
    psis = np.empty(n)
    kappas = np.empty(n)
    sigmas = np.empty(n)
    recoveries = 0
    # The inner loop is scalar Python: the state is sequential, and the per-step work (a few
    # segments near the projection) is too small for numpy's call overhead to pay off.
    for i in range(n):
        ds = travel[i]
        # 1. forward projection over the window [sigma, sigma + 2 ds + WINDOW_MARGIN].
        top = sigma + 2.0 * ds + WINDOW_MARGIN
        best_d2 = math.inf
        best_s = sigma
        best_k = k
        m = k
        while m <= last and arcs[m] <= top:
            lo = max(sigma - arcs[m], 0.0)
            hi = top - arcs[m] if m == last else min(lens[m], top - arcs[m])
            along, d2 = _clamped_point(x, y, m, lo, hi, px, py, ux, uy)
            if d2 < best_d2:
                best_d2, best_s, best_k = d2, arcs[m] + along, m
            m += 1
        sigma, k = best_s, best_k
        # 2. the lookahead point.
        target = sigma + lookahead
        j, gx, gy = _point_along(target, max(j, k), last, arcs, px, py, ux, uy, x, y)
        c, s = math.cos(psi), math.sin(psi)
        if gx * c + gy * s <= 0.0:
            # Not ahead: the path folds back within the lookahead. Move on to the path ahead.
            ahead = _ahead_projection(x, y, c, s, target, j, px, py, ux, uy, arcs, lens, lookahead)
            if ahead is not None:
                recoveries += 1
                sigma, k = ahead
                target = sigma + lookahead
                j, gx, gy = _point_along(target, k, last, arcs, px, py, ux, uy, x, y)
        # 3. the pure-pursuit curvature: 2 sin α / ℓ = 2 (lateral offset) / ℓ².
        lat = -s * gx + c * gy
        l2 = gx * gx + gy * gy
        kappa = 2.0 * lat / l2 if l2 > 1e-18 else 0.0
        kappa = min(max(kappa, -kmax), kmax)
        # 4. exact arc step: chord 2 sin(κ ds/2)/κ along the mean heading.
        half = 0.5 * kappa * ds
        chord = ds * (math.sin(half) / half if abs(half) > 1e-6 else 1.0 - half * half / 6.0)
        mid = psi + half
        x += chord * math.cos(mid)
        y += chord * math.sin(mid)
        psi += 2.0 * half
        xs[i], ys[i], psis[i], kappas[i], sigmas[i] = x, y, psi, kappa, sigma
    out = slice(substeps - 1, None, substeps)
    times = np.arange(1, steps + 1, dtype=np.float64) * dt
    return Tracked(
        times=times,
        xy=np.column_stack([xs[out], ys[out]]),
        heading=psis[out].copy(),
        speed=prof.speed[substeps::substeps].copy(),
        curvature=kappas,
        progress=sigmas[out].copy(),
        recoveries=recoveries,
    )


def retime(
    xy: ArrayLike,
    v0: float,
    a0: float,
    *,
    times: ArrayLike,
    origin: ArrayLike | None = None,
    hold: float = 2.0,
    jerk: float = 1.0,
    v_max: float = 15.0,
) -> FloatArray:
    """Place points along a polyline at the distances of the speed profile.

    The point for time t lies at arc length ``speed_profile(v0, a0, t).distance`` from the start
    of the polyline (``origin`` first when given, then ``xy``), on the polyline, or past its end
    on the extension of its last segment. Retiming changes when the actor is where, never
    where it goes.

    Parameters
    ----------
    xy : array_like, shape (n, 2)
        The polyline [m] (e.g. a learned trajectory's means).
    v0, a0 : float
        Speed [m/s] and acceleration [m/s²] at t = 0.
    times : array_like, shape (m,)
        Times [s], each ≥ 0.
    origin : array_like, shape (2,), optional
        The current position, prepended to the polyline (arc 0).
    hold, jerk, v_max : float
        Parameters of :func:`speed_profile`.

    Returns
    -------
    ndarray, shape (m, 2)
        The retimed points [m].

    Raises
    ------
    InputError
        If the polyline has zero length but a positive distance is asked for (no direction to
        move in), or on invalid input.

    Examples
    --------
    >>> retime([[0.0, 0.0], [1.0, 0.0]], 2.0, 0.0, times=[0.5, 1.0])
    array([[1., 0.],
           [2., 0.]])
    """
    pts = as_points("xy", xy)
    if origin is not None:
        pts = np.concatenate([as_points("origin", origin)[:1], pts])
    pts = _clean_polyline("xy", pts)
    t = np.asarray(times, dtype=np.float64)
    if t.ndim != 1:
        raise InputError("times", f"must have shape (m,), got {t.shape}")
    dist = speed_profile(v0, a0, t, hold=hold, jerk=jerk, v_max=v_max).distance
    if pts.shape[0] < 2:
        if (dist > 0).any():
            raise InputError(
                "xy",
                "has zero length, so there is no direction to retime along; valid: a "
                "polyline with two distinct points",
            )
        return np.repeat(pts, t.shape[0], axis=0)
    vec = np.diff(pts, axis=0)
    seglen = np.hypot(vec[:, 0], vec[:, 1])
    arcs = np.concatenate(([0.0], np.cumsum(seglen)))
    k = np.clip(np.searchsorted(arcs, dist, side="right") - 1, 0, seglen.shape[0] - 1)
    along = (dist - arcs[k]) / seglen[k]
    return pts[k] + along[:, None] * vec[k]
