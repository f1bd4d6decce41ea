"""Windowing shared by the real-data loaders: tracks at 10 Hz → scenarios, and a skip report.

A loader reads its format into :class:`Track` objects (one per contiguous 10 Hz run of one
actor, in map coordinates [m]) and a :class:`~compare.scenario.LaneGraph`; :func:`build_scenarios`
turns them into :class:`~compare.scenario.Scenario` windows:

- a window is ``history_steps + 1 = 21`` states (2 s, the last one is t = 0) and
  ``horizon = 60`` future points (6 s), 81 consecutive samples in all. Windows are anchored at the
  end of the run: t0 = the last possible index, then every ``stride`` samples earlier (so an
  Argoverse 2 forecasting scenario of 110 steps yields t0 = 49, the benchmark's, then 39, 29);
- a window is kept for a **vehicle** whose track is at least 81 samples long (else *too short*)
  that travels at least ``min_travel`` = 10 m in the window (the arc length of its positions
  every 0.5 s, which ignores the jitter of a parked car's box; else *stationary*), that has a
  candidate goal path (:func:`compare.lanes.candidate_goal_paths`; else *off the map*) and an
  oracle goal within 100 m (else *off the map* too);
- the history's speed, acceleration and yaw rate are estimated from the **history only** (no
  future sample leaks into the state at t = 0) by Savitzky–Golay smoothed finite differences
  (window 9 samples = 0.8 s, quadratic): speed from the given velocity when the format has one
  (acceleration: the smoothed derivative of that speed), else the first and second smoothed
  derivatives of the arc length of the smoothed positions (exact at constant speed on any
  circle, unlike the norm of smoothed x and y velocities); yaw rate the smoothed derivative of
  the unwrapped heading. The heading is the given one, else the
  direction of the smoothed velocity (carried over while slower than 0.5 m/s);
- each scenario gets its candidates, the oracle goal (``goal_choice="oracle"``), the maneuver
  class of its ground truth (:func:`compare.metrics.maneuver_class`) and the lanes within
  ``lane_radius`` = 150 m (bounding boxes) of the actor; ``modes`` is left None for a predictor.

Everything skipped goes into a :class:`SkipReport` with its reason.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.signal import savgol_filter

from compare.lanes import (
    BACK_DISTANCE,
    MAX_CANDIDATES,
    MAX_DISTANCE,
    MAX_HEADING,
    candidate_goal_paths,
    choose_oracle,
    goal_length,
    lanes_near,
)
from compare.scenario import ActorHistory, LaneGraph, Scenario
from us_core.errors import InputError
from us_core.validation import check_integer

__all__ = [
    "DT",
    "HISTORY_STEPS",
    "HORIZON",
    "MAX_PLAUSIBLE_SPEED",
    "NOT_VEHICLE",
    "OFF_MAP",
    "REASONS",
    "STATIONARY",
    "TOO_SHORT",
    "Skip",
    "SkipReport",
    "Track",
    "build_scenarios",
    "check_position_units",
    "check_time_step",
    "check_velocity_units",
    "estimate_kinematics",
    "split_runs",
]

FloatArray = NDArray[np.float64]

DT = 0.1
HISTORY_STEPS = 20
HORIZON = 60
#: Faster than this [m/s] (250 km/h) at the 99th percentile, positions are not in metres.
MAX_PLAUSIBLE_SPEED = 70.0
# Samples further apart than this fraction of dt off the 10 Hz grid break a run.
_STEP_TOLERANCE = 0.25
_SMOOTH_WINDOW = 9
_SLOW = 0.5

TOO_SHORT = "too short"
STATIONARY = "stationary"
OFF_MAP = "off the map"
NOT_VEHICLE = "not a vehicle"
REASONS = (TOO_SHORT, STATIONARY, OFF_MAP, NOT_VEHICLE)


@dataclass(frozen=True)
class Skip:
    """One skipped track or window.

    Attributes
    ----------
    source : str
        The file or log it came from.
    actor_id : str
        The track.
    reason : str
        One of :data:`REASONS`.
    detail : str
        Why, in numbers (e.g. ``"61 samples < 81"``).
    frame : int or None
        The frame of t = 0 of a skipped window; None when the whole track was skipped.
    """

    source: str
    actor_id: str
    reason: str
    detail: str = ""
    frame: int | None = None


@dataclass
class SkipReport:
    """What a loader skipped and why, and how much it kept.

    ``tracks`` counts the runs seen, ``moving_tracks`` the vehicle runs long enough for a window
    with at least one window that travels far enough (whether on the map or not), ``kept`` the
    scenarios built and ``kept_tracks`` the runs that gave at least one scenario.
    """

    skipped: list[Skip] = field(default_factory=list)
    tracks: int = 0
    moving_tracks: int = 0
    kept: int = 0
    kept_tracks: int = 0

    def add(
        self, source: str, actor_id: str, reason: str, detail: str = "", frame: int | None = None
    ) -> None:
        """Record one skip."""
        if reason not in REASONS:
            raise InputError("reason", f"unknown {reason!r}; valid: {', '.join(REASONS)}")
        self.skipped.append(Skip(source, actor_id, reason, detail, frame))

    def counts(self) -> dict[str, int]:
        """Number of skips per reason (every reason listed, zeros included)."""
        c = Counter(s.reason for s in self.skipped)
        return {r: c.get(r, 0) for r in REASONS}

    def merge(self, other: SkipReport) -> SkipReport:
        """Add another report's entries and counts to this one; returns self."""
        self.skipped.extend(other.skipped)
        self.tracks += other.tracks
        self.moving_tracks += other.moving_tracks
        self.kept += other.kept
        self.kept_tracks += other.kept_tracks
        return self

    def summary(self) -> str:
        """One line: kept scenarios and tracks, and the skips per reason."""
        parts = ", ".join(f"{n} {r}" for r, n in self.counts().items())
        return (
            f"{self.kept} scenarios from {self.kept_tracks} of {self.tracks} tracks "
            f"({self.moving_tracks} moving vehicles); "
            f"skipped: {parts}"
        )

    def __str__(self) -> str:
        return self.summary()


@dataclass(frozen=True, eq=False)
class Track:
    """One actor's contiguous run of samples at 10 Hz, in map coordinates.

    Attributes
    ----------
    actor_id : str
    type : str
        Normalised type: ``"vehicle"``, ``"bus"``, ``"truck"``, ``"large_vehicle"`` for vehicles;
        anything else is skipped as *not a vehicle* unless ``is_vehicle``.
    is_vehicle : bool
    frames : ndarray of int, shape (N,)
        Frame numbers (consecutive).
    xy : ndarray, shape (N, 2)
        Positions [m].
    heading : ndarray, shape (N,), optional
        Headings [rad] when the format gives them.
    velocity : ndarray, shape (N, 2), optional
        Velocities [m/s] when the format gives them.
    length, width : float
        Footprint [m].
    """

    actor_id: str
    type: str
    is_vehicle: bool
    frames: NDArray[np.int64]
    xy: FloatArray
    heading: FloatArray | None = None
    velocity: FloatArray | None = None
    length: float = 4.5
    width: float = 1.9


# --------------------------------------------------------------------------------------------
# Checks used by the loaders
# --------------------------------------------------------------------------------------------


def split_runs(groups: NDArray[Any], times: FloatArray, dt: float = DT) -> list[NDArray[np.int64]]:
    """Index arrays of contiguous runs, rows sorted by (group, time) first.

    A run breaks where the group changes or the time step is off ``dt`` by more than 25 %.
    """
    n = len(times)
    if n == 0:
        return []
    step = np.diff(times)
    brk = (groups[1:] != groups[:-1]) | (np.abs(step - dt) > _STEP_TOLERANCE * dt)
    edges = np.concatenate(([0], np.flatnonzero(brk) + 1, [n]))
    return [np.arange(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def check_time_step(path: str | Path, field_name: str, steps: FloatArray, dt: float = DT) -> None:
    """Raise unless the median time step [s] is ``dt`` to 5 %."""
    steps = np.asarray(steps, dtype=float)
    if steps.size == 0:
        return
    med = float(np.median(steps))
    if not abs(med - dt) <= 0.05 * dt:
        raise InputError(
            str(path),
            f"field {field_name!r}: the time step is {med * 1000:.4g} ms; expected "
            f"{dt * 1000:.0f} ms (10 Hz) — check the units",
        )


def _step_speeds(xy: FloatArray, runs: Sequence[NDArray[np.int64]], dt: float) -> FloatArray:
    if not runs:
        return np.zeros(0)
    first = np.concatenate([r[:-1] for r in runs])
    return np.hypot(*(xy[first + 1] - xy[first]).T) / dt


def check_position_units(
    path: str | Path,
    field_name: str,
    xy: FloatArray,
    runs: Sequence[NDArray[np.int64]],
    dt: float = DT,
) -> None:
    """Raise when the positions imply implausible speeds (they are not metres, e.g. cm or mm)."""
    v = _step_speeds(xy, runs, dt)
    if v.size == 0:
        return
    p99 = float(np.percentile(v, 99))
    if p99 > MAX_PLAUSIBLE_SPEED:
        raise InputError(
            str(path),
            f"field {field_name!r}: consecutive positions imply speeds of {p99:.4g} m/s "
            f"(99th percentile) > {MAX_PLAUSIBLE_SPEED} m/s; positions must be in metres",
        )


def check_velocity_units(
    path: str | Path,
    field_name: str,
    xy: FloatArray,
    velocity: FloatArray,
    runs: Sequence[NDArray[np.int64]],
    dt: float = DT,
) -> None:
    """Raise when the given speed disagrees with the positions' finite differences by 2×."""
    if not runs:
        return
    first = np.concatenate([r[:-1] for r in runs])
    fd = np.hypot(*(xy[first + 1] - xy[first]).T) / dt
    given = np.hypot(*(0.5 * (velocity[first + 1] + velocity[first])).T)
    moving = fd > 1.0
    if moving.sum() < 5:
        return
    ratio = float(np.median(given[moving] / fd[moving]))
    if not 0.5 <= ratio <= 2.0:
        raise InputError(
            str(path),
            f"field {field_name!r}: the given speeds are {ratio:.3g} × those of the positions' "
            "finite differences; both must be metres and m/s",
        )


# --------------------------------------------------------------------------------------------
# Kinematics
# --------------------------------------------------------------------------------------------


def _smooth(a: FloatArray, deriv: int, dt: float) -> FloatArray:
    n = a.shape[-1]
    w = min(_SMOOTH_WINDOW, n if n % 2 else n - 1)
    if w < 3:
        if deriv == 0:
            return a.copy()
        d = np.gradient(a, dt, axis=-1) if n > 1 else np.zeros_like(a)
        return d if deriv == 1 or n < 2 else np.gradient(d, dt, axis=-1)
    return np.asarray(
        savgol_filter(a, w, min(2, w - 1), deriv=deriv, delta=dt, axis=-1, mode="interp")
    )


def _carry(values: FloatArray, valid: NDArray[np.bool_]) -> FloatArray:
    """Fill invalid entries with the last valid one before them (the first valid one at start)."""
    w, n = values.shape
    idx = np.where(valid, np.arange(n), 0)
    np.maximum.accumulate(idx, axis=1, out=idx)
    first = np.argmax(valid, axis=1)
    idx = np.where(np.cumsum(valid, axis=1) == 0, first[:, None], idx)
    return np.take_along_axis(values, idx, axis=1)


def estimate_kinematics(
    xy: FloatArray,
    heading: FloatArray | None = None,
    velocity: FloatArray | None = None,
    dt: float = DT,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Heading, speed, acceleration and yaw rate of sampled positions (rules in the module doc).

    Parameters
    ----------
    xy : ndarray, shape (W, N, 2) or (N, 2)
        Positions [m] of W windows of N samples.
    heading : ndarray, shape (W, N) or (N,), optional
        Given headings [rad].
    velocity : ndarray, shape (W, N, 2) or (N, 2), optional
        Given velocities [m/s].
    dt : float
        Sample spacing [s].

    Returns
    -------
    heading, speed, acceleration, yaw_rate : ndarray, shape (W, N) or (N,)
        [rad], [m/s], [m/s²], [rad/s].

    Examples
    --------
    >>> t = np.arange(21) * 0.1
    >>> h, v, a, w = estimate_kinematics(np.c_[5 * t + t**2, np.zeros(21)])
    >>> round(float(v[-1]), 6), round(float(a[-1]), 6), float(w[-1])
    (9.0, 2.0, 0.0)
    """
    single = np.ndim(xy) == 2
    p = np.asarray(xy, dtype=float)
    if single:
        p = p[None]
    vel_s = np.stack([_smooth(p[..., 0], 1, dt), _smooth(p[..., 1], 1, dt)], axis=-1)
    if velocity is not None:
        vel = np.asarray(velocity, dtype=float)
        vel = vel[None] if single else vel
        speed = np.hypot(vel[..., 0], vel[..., 1])
        acc = _smooth(speed, 1, dt)
    else:
        # Speed along the path, not the norm of a smoothed velocity: the quadratic fit of x(t)
        # and y(t) on a curve misses at the window's end (1.5 % of the speed, a false 0.7 m/s²
        # at 10 m/s on a 20 m radius), while the arc length of the smoothed positions grows
        # linearly on any curve driven at constant speed.
        q = np.stack([_smooth(p[..., 0], 0, dt), _smooth(p[..., 1], 0, dt)], axis=-1)
        step = np.hypot(*np.moveaxis(np.diff(q, axis=1), -1, 0))
        arc = np.concatenate([np.zeros((p.shape[0], 1)), np.cumsum(step, axis=1)], axis=1)
        speed = np.maximum(_smooth(arc, 1, dt), 0.0)
        acc = _smooth(arc, 2, dt)
    if heading is not None:
        psi = np.asarray(heading, dtype=float)
        psi = psi[None] if single else psi
    else:
        raw = np.arctan2(vel_s[..., 1], vel_s[..., 0])
        fast: NDArray[np.bool_] = np.asarray(np.hypot(vel_s[..., 0], vel_s[..., 1]) >= _SLOW)
        moves: NDArray[np.bool_] = np.asarray(fast.any(axis=1))
        if not moves.all():
            # A window that never moves: the chord of its positions (east if none).
            chord = p[:, -1] - p[:, 0]
            fallback = np.arctan2(chord[:, 1], chord[:, 0])
            raw = np.where(moves[:, None], raw, fallback[:, None])
            fast = fast | ~moves[:, None]
        psi = _carry(raw, fast)
    unwrapped = np.unwrap(psi, axis=-1)
    yaw = _smooth(unwrapped, 1, dt)
    if single:
        return psi[0], speed[0], acc[0], yaw[0]
    return psi, speed, acc, yaw


# --------------------------------------------------------------------------------------------
# Windows → scenarios
# --------------------------------------------------------------------------------------------


def _maneuver(history_xy: FloatArray, heading: FloatArray, future: FloatArray) -> str:
    from compare.metrics import maneuver_class

    return str(maneuver_class(history_xy, heading, future))


def crop_lanes(lanes: LaneGraph, position: FloatArray, radius: float | None) -> LaneGraph:
    """The lanes whose bounding box is within ``radius`` of ``position`` (None: all)."""
    if radius is None:
        return lanes
    keep = lanes_near(lanes, position, radius)
    ks = set(keep)
    return LaneGraph(
        {k: lanes.centerlines[k] for k in keep},
        {k: [s for s in lanes.successors.get(k, ()) if s in ks] for k in keep},
        {k: [s for s in lanes.lane_changes.get(k, ()) if s in ks] for k in keep},
    )


def build_scenarios(
    tracks: Iterable[Track],
    lanes: LaneGraph,
    *,
    source: str,
    scenario_prefix: str,
    origin: str,
    report: SkipReport,
    stride: int = 10,
    min_travel: float = 10.0,
    lane_radius: float | None = 150.0,
    max_distance: float = MAX_DISTANCE,
    max_heading: float = MAX_HEADING,
    max_candidates: int = MAX_CANDIDATES,
    back_distance: float = BACK_DISTANCE,
    dt: float = DT,
) -> list[Scenario]:
    """Scenarios from the windows of ``tracks`` on ``lanes`` (rules in the module docstring).

    Parameters
    ----------
    tracks : iterable of Track
        Contiguous 10 Hz runs.
    lanes : LaneGraph
        The map.
    source : str
        ``Scenario.source`` (``"av2"``, ``"interaction"``).
    scenario_prefix : str
        ``Scenario.scenario_id`` is ``f"{scenario_prefix}@{frame of t = 0}"``.
    origin : str
        The file or log named in skip entries.
    report : SkipReport
        Receives the skips and counts.
    stride : int
        Samples between the t = 0 of consecutive windows of one track, ≥ 1.
    min_travel : float
        Minimum distance travelled in the window [m].
    lane_radius : float or None
        Lanes kept with each scenario [m] (None: the whole map).
    max_distance, max_heading, max_candidates, back_distance
        Gates of :func:`compare.lanes.candidate_goal_paths`.
    dt : float
        Sample spacing [s].

    Returns
    -------
    list of Scenario
    """
    stride = check_integer("window_stride", stride, low=1)
    span = HISTORY_STEPS + 1 + HORIZON
    sub = max(1, round(0.5 / dt))
    out: list[Scenario] = []
    for tr in tracks:
        report.tracks += 1
        if not tr.is_vehicle:
            report.add(origin, tr.actor_id, NOT_VEHICLE, f"type {tr.type!r}")
            continue
        n = len(tr.frames)
        if n < span:
            report.add(
                origin, tr.actor_id, TOO_SHORT, f"{n} samples ({(n - 1) * dt:.1f} s) < {span}"
            )
            continue
        t0s = np.arange(n - 1 - HORIZON, HISTORY_STEPS - 1, -stride)[::-1]
        win = t0s[:, None] + np.arange(-HISTORY_STEPS, HORIZON + 1)[None, :]  # (W, 81)
        pos = tr.xy[win]
        coarse = pos[:, ::sub]
        travel = np.hypot(*np.diff(coarse, axis=1).transpose(2, 0, 1)).sum(axis=1)
        hist = win[:, : HISTORY_STEPS + 1]
        heading, speed, acc, yaw = estimate_kinematics(
            tr.xy[hist],
            None if tr.heading is None else tr.heading[hist],
            None if tr.velocity is None else tr.velocity[hist],
            dt,
        )
        kept_before = report.kept
        if (travel >= min_travel).any():
            report.moving_tracks += 1
        for w, t0 in enumerate(t0s):
            frame = int(tr.frames[t0])
            if travel[w] < min_travel:
                report.add(
                    origin,
                    tr.actor_id,
                    STATIONARY,
                    f"travelled {travel[w]:.1f} m < {min_travel} m",
                    frame,
                )
                continue
            p0 = tr.xy[t0]
            future = tr.xy[t0 + 1 : t0 + 1 + HORIZON]
            candidates = candidate_goal_paths(
                lanes,
                p0,
                float(heading[w, -1]),
                min_length=goal_length(float(speed[w, -1]), float(acc[w, -1])),
                max_distance=max_distance,
                max_heading=max_heading,
                max_candidates=max_candidates,
                back_distance=back_distance,
            )
            if not candidates:
                report.add(
                    origin,
                    tr.actor_id,
                    OFF_MAP,
                    f"no lane within {max_distance} m and "
                    f"{math.degrees(max_heading):.0f}° of the actor",
                    frame,
                )
                continue
            try:
                goal = choose_oracle(candidates, future)
            except InputError as e:
                report.add(origin, tr.actor_id, OFF_MAP, str(e), frame)
                continue
            history = ActorHistory(
                xy=tr.xy[hist[w]],
                heading=heading[w],
                speed=speed[w],
                acceleration=acc[w],
                yaw_rate=yaw[w],
                length=float(tr.length),
                width=float(tr.width),
                type=tr.type,
            )
            out.append(
                Scenario(
                    scenario_id=f"{scenario_prefix}@{frame}",
                    actor_id=tr.actor_id,
                    source=source,
                    history=history,
                    future=future.copy(),
                    lanes=crop_lanes(lanes, p0, lane_radius),
                    candidates=candidates,
                    goal_index=goal,
                    goal_choice="oracle",
                    modes=None,
                    maneuver=_maneuver(history.xy, history.heading, future),
                    dt=dt,
                )
            )
            report.kept += 1
        if report.kept > kept_before:
            report.kept_tracks += 1
    return out
