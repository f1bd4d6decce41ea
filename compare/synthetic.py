"""The built-in synthetic suite: deterministic scenes like the paper's case studies.

:func:`synthetic_suite` builds, for a seed, ``count_per_kind`` variants of each of seven kinds
(:data:`KINDS`):

``left-turn`` / ``right-turn``
    An actor at a four-way intersection, from a few metres before the stop line to inside the
    turn, turning left from the inner lane or right from the outer lane, cutting the corner.
``approach-turn``
    An actor 22–45 m before the stop line at speed: its short-term trajectory goes straight, its
    goal turns (left for even variants, right for odd ones).
``u-turn``
    A U-turn at an intersection with a median, from the inner lane into the far lane.
``lane-change``
    A lane change on a two-lane road (to the left for even variants, to the right for odd ones),
    under way at t = 0 or starting within the next second.
``straight``
    Lane keeping on a straight or gently curved road, at constant speed, accelerating or braking;
    every fourth variant is a truck.
``leave-lane``
    An actor leaving its lane where the map has none: pulling over onto the shoulder (even
    variants) or turning right into a driveway (odd variants).

**Lane graphs.** Each scene has a small :class:`~compare.scenario.LaneGraph` with the
alternatives that make the choice of goal meaningful: at the intersection the inbound lanes
branch into straight, left, right and U-turn connectors (cubic Bézier curves) and outbound lanes;
the road has two lanes split where an exit ramp branches off to the right, and a lane of
opposite direction.

**Driver model** (the ground truth). A reference path along the lanes (the connector of the
maneuver, or a lateral offset for lane changes and for leaving the lane) is resampled every
0.25 m, shifted along its left normal by ``cut·tanh(15·κ)`` (toward the inside of the turns: the
corner cutting) plus a smooth lateral wander (three sinusoids of 40–150 m wavelength, 0.05–0.3 m
amplitude) and low-pass filtered by a Gaussian of 1–4 m along the arc (the driver's smoothing,
which cuts corners further). The speed follows a profile (cruise, accelerating or braking) capped
by the lateral acceleration ``sqrt(a_lat/|κ|)``, with braking before curves (1.2–2.5 m/s²) and
acceleration after them (0.8–1.8 m/s²) enforced by a backward and a forward pass, and a slow
multiplicative wander of up to 4 %. Times follow from ``t(σ) = ∫ dσ/v``; positions, headings
and speeds are read off at 10 Hz from t = −2 s to 6 s.

**Observations.** The 2 s of history (21 states) are what a tracker reports: positions,
headings and velocity vectors with white noise (0.02–0.08 m, 0.005–0.02 rad, 0.035–0.14 m/s per
component, one noise level per variant), and the speed, acceleration and yaw rate estimated
from them by :func:`compare.loaders.common.estimate_kinematics`, as for real data. The 60
future points are the true positions.

**Frames.** Every scene is rotated by a random angle; even variants are placed around
(1000, −1000) m, odd ones near the origin, to exercise numerical frames.

**Per scenario.** Candidates are :func:`compare.lanes.candidate_goal_paths` from the measured
state with :func:`compare.lanes.goal_length` and a distance gate of 4 m (above the widest lane,
3.45 m, plus the wander, so the adjacent lane is always a candidate), the goal is the oracle
(:func:`compare.lanes.choose_oracle`, ``goal_choice="oracle"``), the maneuver is
:func:`compare.metrics.maneuver_class` of the ground truth, and the modes come from the
:class:`~compare.predictors.kinematic_model.KinematicPredictor`. A scenario's randomness comes
from ``numpy.random.default_rng([seed, kind, variant])``, so a scene does not depend on how many
others are built.

Examples
--------
>>> suite = synthetic_suite(count_per_kind=1)
>>> len(suite), sorted({s.maneuver for s in suite})
(7, ['lane-change', 'left', 'right', 'straight', 'u-turn'])
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter1d

from compare.lanes import candidate_goal_paths, choose_oracle, goal_length
from compare.loaders.common import estimate_kinematics
from compare.metrics import maneuver_class
from compare.predictors.kinematic_model import KinematicPredictor
from compare.scenario import ActorHistory, LaneGraph, Scenario
from us_core.errors import InputError
from us_core.validation import check_integer

__all__ = ["KINDS", "synthetic_suite"]

FloatArray = NDArray[np.float64]

#: The kinds of scene, in the order the suite lists them.
KINDS = (
    "left-turn",
    "right-turn",
    "approach-turn",
    "u-turn",
    "lane-change",
    "straight",
    "leave-lane",
)
#: Default number of variants per kind (7 kinds: 56 scenarios).
COUNT_PER_KIND = 8

_DT = 0.1
_HISTORY = 21  # 2 s at 10 Hz, t = -2.0 .. 0.0
_FUTURE = 60  # 6 s
_DS = 0.25  # resampling of the driver's reference path [m]
_V_MIN = 1.5  # the driver never stops (times stay defined) [m/s]
_V_MAX = 17.0
_LANE_LENGTH = 150.0  # inbound / outbound lanes [m]
# Distance gate of the start lanes [m]: above the widest lane (3.45 m) plus the driver's wander,
# so that the adjacent lane is always a candidate.
_GATE = 4.0


# --------------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------------


def _unit(angle: float) -> FloatArray:
    return np.array([math.cos(angle), math.sin(angle)])


def _straight(p0: FloatArray, angle: float, length: float, step: float = 5.0) -> FloatArray:
    n = max(2, int(math.ceil(length / step)) + 1)
    return p0 + np.linspace(0.0, length, n)[:, None] * _unit(angle)


def _bezier(
    p0: FloatArray, a0: float, p1: FloatArray, a1: float, k0: float, k1: float, n: int = 25
) -> FloatArray:
    """Cubic Bézier from p0 (heading a0) to p1 (heading a1) with control lengths k0, k1."""
    c0 = p0 + k0 * _unit(a0)
    c1 = p1 - k1 * _unit(a1)
    u = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - u) ** 3 * p0 + 3 * (1 - u) ** 2 * u * c0 + 3 * (1 - u) * u**2 * c1 + u**3 * p1


def _arc_bezier(p0: FloatArray, a0: float, a1: float, radius: float, n: int = 25) -> FloatArray:
    """Bézier approximation of a circular arc of ``radius`` from heading a0 to a1 (|Δ| ≤ π)."""
    turn = a1 - a0
    side = math.copysign(1.0, turn)
    centre = p0 + side * radius * _unit(a0 + math.pi / 2)
    p1 = centre - side * radius * _unit(a1 + math.pi / 2)
    k = 4.0 / 3.0 * math.tan(abs(turn) / 4.0) * radius
    return _bezier(p0, a0, p1, a1, k, k, n)


def _join(*parts: FloatArray) -> FloatArray:
    out = [parts[0]]
    for p in parts[1:]:
        out.append(p[1:] if np.hypot(*(p[0] - out[-1][-1])) < 1e-6 else p)
    return np.concatenate(out)


def _arcs(line: FloatArray) -> FloatArray:
    return np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(line, axis=0).T))))


def _resample(line: FloatArray, ds: float) -> tuple[FloatArray, FloatArray]:
    arcs = _arcs(line)
    s = np.arange(0.0, arcs[-1], ds)
    return s, np.column_stack([np.interp(s, arcs, line[:, 0]), np.interp(s, arcs, line[:, 1])])


def _headings(points: FloatArray) -> FloatArray:
    d = np.gradient(points, axis=0)
    return np.unwrap(np.arctan2(d[:, 1], d[:, 0]))


def _smoothstep(u: FloatArray) -> FloatArray:
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u * u)


# --------------------------------------------------------------------------------------------
# Maps
# --------------------------------------------------------------------------------------------


@dataclass
class _Map:
    centerlines: dict[str, FloatArray] = field(default_factory=dict)
    successors: dict[str, list[str]] = field(default_factory=dict)

    def add(self, lane: str, line: FloatArray, successors: Sequence[str] = ()) -> None:
        self.centerlines[lane] = line
        self.successors[lane] = list(successors)


def _intersection(width: float, median: float, box: float) -> _Map:
    """A four-way intersection seen from the south arm (local frame, centre at the origin).

    Lanes ``j = 1`` (inner) and ``2`` (outer) of each direction lie ``median/2 + (j − ½)·width``
    from the road axis. Only the south arm's inbound lanes have connectors: inner lane to straight,
    left and U-turn; outer lane to straight and right.
    """
    off = [median / 2 + (j - 0.5) * width for j in (1, 2)]
    m = _Map()
    up, down, west, east = math.pi / 2, -math.pi / 2, math.pi, 0.0
    for j, x in zip((1, 2), off, strict=True):
        m.add(f"S_in_{j}", _straight(np.array([x, -box - _LANE_LENGTH]), up, _LANE_LENGTH))
        m.add(f"N_out_{j}", _straight(np.array([x, box]), up, _LANE_LENGTH))
        m.add(f"W_out_{j}", _straight(np.array([-box, x]), west, _LANE_LENGTH))
        m.add(f"E_out_{j}", _straight(np.array([box, -x]), east, _LANE_LENGTH))
        m.add(f"S_out_{j}", _straight(np.array([-x, -box]), down, _LANE_LENGTH))
        m.add(f"N_in_{j}", _straight(np.array([-x, box + _LANE_LENGTH]), down, _LANE_LENGTH))
    x1, x2 = off
    start1, start2 = np.array([x1, -box]), np.array([x2, -box])
    conn = {
        "S_in_1>N_out_1": (_straight(start1, up, 2 * box, 2.0), "N_out_1"),
        "S_in_2>N_out_2": (_straight(start2, up, 2 * box, 2.0), "N_out_2"),
        "S_in_1>W_out_1": (
            _bezier(
                start1, up, np.array([-box, x1]), west, 0.5523 * (box + x1), 0.5523 * (box + x1)
            ),
            "W_out_1",
        ),
        "S_in_2>E_out_2": (
            _bezier(
                start2, up, np.array([box, -x2]), east, 0.5523 * (box - x2), 0.5523 * (box - x2)
            ),
            "E_out_2",
        ),
        "S_in_1>S_out_2": (
            _bezier(
                start1,
                up,
                np.array([-x2, -box]),
                down,
                4 / 3 * (x1 + x2) / 2,
                4 / 3 * (x1 + x2) / 2,
            ),
            "S_out_2",
        ),
    }
    for lane, (line, nxt) in conn.items():
        m.add(lane, line, [nxt])
    m.successors["S_in_1"] = ["S_in_1>N_out_1", "S_in_1>W_out_1", "S_in_1>S_out_2"]
    m.successors["S_in_2"] = ["S_in_2>N_out_2", "S_in_2>E_out_2"]
    return m


def _road_axis(curvature: float, s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Points and headings of a road axis of constant curvature through the origin along +x."""
    if abs(curvature) < 1e-12:
        return np.column_stack([s, np.zeros_like(s)]), np.zeros_like(s)
    r = 1.0 / curvature
    a = s * curvature
    return np.column_stack([r * np.sin(a), r * (1 - np.cos(a))]), a


def _road(width: float, curvature: float, branch: float) -> _Map:
    """Build a two-lane road along +x with an exit ramp and a lane of opposite direction.

    Lane 0 lies on the axis, lane 1 one width to its left; both are split at arc ``branch``,
    where the ramp leaves lane 0 to the right.
    """
    m = _Map()

    def lane(offset: float, s0: float, s1: float) -> FloatArray:
        s = np.linspace(s0, s1, max(2, int((s1 - s0) / 5.0) + 1))
        p, a = _road_axis(curvature, s)
        return p + offset * np.column_stack([-np.sin(a), np.cos(a)])

    back, ahead = -_LANE_LENGTH, 250.0
    m.add("R0_a", lane(0.0, back, branch), ["R0_b", "ramp"])
    m.add("R0_b", lane(0.0, branch, ahead))
    m.add("R1_a", lane(width, back, branch), ["R1_b"])
    m.add("R1_b", lane(width, branch, ahead))
    m.add("O_1", lane(2 * width + 0.5, back, ahead)[::-1].copy())
    p, a = _road_axis(curvature, np.array([branch]))
    bend = _arc_bezier(p[0], float(a[0]), float(a[0]) - 0.35, 60.0)
    m.add("ramp", _join(bend, _straight(bend[-1], float(a[0]) - 0.35, 100.0)))
    return m


# --------------------------------------------------------------------------------------------
# The driver
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Drive:
    """What the driver model needs: the reference path and the actor's place and style on it."""

    reference: FloatArray  # polyline, local frame
    s0: float  # arc of the reference at the actor's position at t = 0
    speed: Callable[[FloatArray], FloatArray]  # cruise speed [m/s] vs arc relative to s0
    offset: Callable[[FloatArray], FloatArray] | None = None  # planned lateral offset vs arc
    cut: float = 0.5  # corner cutting [m]
    smoothing: float = 2.5  # Gaussian low-pass along the arc [m]
    lateral_accel: float = 2.5  # [m/s²]
    brake: float = 1.8  # [m/s²]
    accel: float = 1.2  # [m/s²]


def _drive(rng: np.random.Generator, d: _Drive) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Ground truth at t = −2.0 .. 6.0 s: positions (81, 2), headings (81,), speeds (81,)."""
    s, ref = _resample(d.reference, _DS)
    psi_ref = _headings(ref)
    kappa_ref = np.gradient(psi_ref, _DS)
    normal = np.column_stack([-np.sin(psi_ref), np.cos(psi_ref)])
    amp = rng.uniform(0.05, 0.3)
    wander = sum(
        amp
        * rng.uniform(0.3, 1.0)
        / math.sqrt(3)
        * np.sin(2 * np.pi * s / rng.uniform(40, 150) + rng.uniform(0, 2 * np.pi))
        for _ in range(3)
    )
    offset = d.cut * np.tanh(15.0 * kappa_ref) + wander
    if d.offset is not None:
        offset = offset + d.offset(s - d.s0)
    path = gaussian_filter1d(
        ref + offset[:, None] * normal, d.smoothing / _DS, axis=0, mode="nearest"
    )
    sigma = _arcs(path)
    psi = _headings(path)
    kappa = np.gradient(psi, sigma)
    i0 = int(round(d.s0 / _DS))
    rel = sigma - sigma[i0]
    v = np.minimum(d.speed(rel), np.sqrt(d.lateral_accel / np.maximum(np.abs(kappa), 1e-9)))
    v = np.clip(v, _V_MIN, _V_MAX)
    # Braking before and accelerating after: v² limited by 2·b·Δσ backwards and 2·a·Δσ forwards.
    v2 = np.minimum.accumulate((v * v + 2 * d.brake * sigma)[::-1])[::-1] - 2 * d.brake * sigma
    v2 = np.minimum.accumulate(v2 - 2 * d.accel * sigma) + 2 * d.accel * sigma
    wobble = sum(
        rng.uniform(0.0, 0.02)
        * np.sin(2 * np.pi * sigma / rng.uniform(30, 120) + rng.uniform(0, 2 * np.pi))
        for _ in range(2)
    )
    v = np.sqrt(np.maximum(v2, _V_MIN**2)) * (1.0 + wobble)
    step = np.diff(sigma)
    t = np.concatenate(([0.0], np.cumsum(step * 0.5 * (1 / v[1:] + 1 / v[:-1]))))
    t -= t[i0]
    times = np.arange(-(_HISTORY - 1), _FUTURE + 1) * _DT
    if t[0] > times[0] or t[-1] < times[-1]:
        raise RuntimeError("synthetic reference path too short for the time window")  # a bug
    sk = np.interp(times, t, sigma)
    xy = np.column_stack([np.interp(sk, sigma, path[:, 0]), np.interp(sk, sigma, path[:, 1])])
    return xy, np.interp(sk, sigma, psi), np.interp(sk, sigma, v)


def _cruise(
    v0: float, a: float = 0.0, lo: float = 2.0, hi: float = 16.0
) -> Callable[[FloatArray], FloatArray]:
    """Speed vs arc for a constant acceleration ``a`` from ``v0`` at the actor's position."""

    def speed(rel: FloatArray) -> FloatArray:
        return np.sqrt(np.clip(v0 * v0 + 2 * a * rel, lo * lo, hi * hi))

    return speed


# --------------------------------------------------------------------------------------------
# Scene builders: (map, drive) in the local frame
# --------------------------------------------------------------------------------------------


def _turn_scene(rng: np.random.Generator, kind: str, variant: int) -> tuple[_Map, _Drive]:
    width = rng.uniform(3.1, 3.45)
    median = rng.uniform(0.0, 3.0) if kind != "u-turn" else rng.uniform(2.0, 5.0)
    x2 = median / 2 + 1.5 * width
    box = x2 + rng.uniform(6.0, 10.0)
    m = _intersection(width, median, box)
    c = m.centerlines
    if kind == "approach-turn":
        turn = "left" if variant % 2 == 0 else "right"
    else:
        turn = {"left-turn": "left", "right-turn": "right", "u-turn": "u-turn"}[kind]
    lanes = {
        "left": ("S_in_1", "S_in_1>W_out_1", "W_out_1"),
        "right": ("S_in_2", "S_in_2>E_out_2", "E_out_2"),
        "u-turn": ("S_in_1", "S_in_1>S_out_2", "S_out_2"),
    }[turn]
    reference = _join(*(c[lane] for lane in lanes))
    stop = float(_arcs(c[lanes[0]])[-1])
    if kind == "approach-turn":
        before, v, cut = rng.uniform(22.0, 45.0), rng.uniform(9.0, 13.0), rng.uniform(0.3, 1.5)
    elif kind == "u-turn":
        before, v, cut = rng.uniform(-1.0, 2.0), rng.uniform(5.0, 7.0), rng.uniform(0.0, 0.5)
    elif turn == "left":
        before, v, cut = rng.uniform(-6.0, 10.0), rng.uniform(7.0, 11.0), rng.uniform(0.3, 1.8)
    else:
        before, v, cut = rng.uniform(-4.0, 8.0), rng.uniform(6.0, 10.0), rng.uniform(0.2, 1.2)
    drive = _Drive(
        reference=reference,
        s0=stop - before,
        speed=_cruise(v),
        cut=cut,
        smoothing=rng.uniform(1.0, 2.0) if turn == "u-turn" else rng.uniform(1.5, 4.0),
        lateral_accel=rng.uniform(2.5, 3.5) if turn == "u-turn" else rng.uniform(1.8, 3.0),
        brake=rng.uniform(1.2, 2.5),
        accel=rng.uniform(0.8, 1.8),
    )
    return m, drive


def _road_curvature(rng: np.random.Generator) -> float:
    if rng.uniform() < 0.4:
        return 0.0
    return float(rng.choice([-1.0, 1.0]) / rng.uniform(250.0, 800.0))


def _road_scene(rng: np.random.Generator, kind: str, variant: int) -> tuple[_Map, _Drive]:
    width = rng.uniform(3.1, 3.45)
    curvature = _road_curvature(rng)
    branch = rng.uniform(25.0, 70.0)
    m = _road(width, curvature, branch)
    c = m.centerlines
    lane0 = _join(c["R0_a"], c["R0_b"])
    lane1 = _join(c["R1_a"], c["R1_b"])
    s_origin = _LANE_LENGTH  # arc of the road's origin along a full lane
    offset: Callable[[FloatArray], FloatArray] | None = None
    if kind == "lane-change":
        left = variant % 2 == 0
        reference = lane0 if left else lane1
        v = rng.uniform(8.0, 15.0)
        start, length = v * rng.uniform(-0.3, 1.0), v * rng.uniform(3.0, 4.5)
        sign = width if left else -width

        def offset(rel: FloatArray) -> FloatArray:
            return sign * _smoothstep((rel - start) / length)

        speed = _cruise(v, rng.uniform(-0.5, 0.5))
        cut, smoothing = 0.0, rng.uniform(1.5, 3.0)
    elif kind == "straight":
        reference = lane0 if variant % 2 == 0 else lane1
        v = rng.uniform(5.0, 15.0)
        a = (0.0, rng.uniform(0.5, 1.5), rng.uniform(-2.0, -0.8))[variant % 3]
        speed = _cruise(v, a, lo=3.0)
        cut, smoothing = 0.0, rng.uniform(1.5, 3.0)
    else:  # leave-lane
        v = rng.uniform(7.0, 12.0)
        if variant % 2 == 0:  # pull over onto the shoulder, braking
            reference = lane0
            v = rng.uniform(8.0, 12.0)
            shift = -(width / 2 + rng.uniform(1.5, 2.5))
            start, length = rng.uniform(0.0, 5.0), rng.uniform(18.0, 24.0)

            def offset(rel: FloatArray) -> FloatArray:
                return shift * _smoothstep((rel - start) / length)

            speed = _cruise(v, rng.uniform(-0.8, -0.2), lo=3.0)
        else:  # into a driveway on the right, off the map
            at = rng.uniform(8.0, 25.0)
            s_lane = _arcs(lane0)
            keep = s_lane < s_origin + at
            head = lane0[keep]
            angle = _headings(lane0)[keep][-1]
            end = float(angle) - rng.uniform(0.9, 1.4)  # 50°–80° to the right
            bend = _arc_bezier(head[-1], float(angle), end, rng.uniform(6.0, 10.0))
            reference = _join(head, bend, _straight(bend[-1], end, 60.0, 2.0))
            speed = _cruise(v)
        cut, smoothing = 0.3, rng.uniform(1.5, 3.0)
    s0 = s_origin
    # The actor sits on the road's origin at t = 0 (arc 150 m of a full lane, up to rounding).
    drive = _Drive(
        reference=reference,
        s0=s0,
        speed=speed,
        offset=offset,
        cut=cut,
        smoothing=smoothing,
        lateral_accel=rng.uniform(1.8, 3.0),
        brake=rng.uniform(1.2, 2.5),
        accel=rng.uniform(0.8, 1.8),
    )
    return m, drive


# --------------------------------------------------------------------------------------------
# The suite
# --------------------------------------------------------------------------------------------


def _scene(seed: int, k: int, variant: int) -> tuple[str, ActorHistory, FloatArray, LaneGraph]:
    kind = KINDS[k]
    rng = np.random.default_rng([seed, k, variant])
    builder = _road_scene if kind in ("lane-change", "straight", "leave-lane") else _turn_scene
    m, drive = builder(rng, kind, variant)
    xy, psi, speed = _drive(rng, drive)
    # Rigid motion of the whole scene into a map-like frame.
    theta = rng.uniform(-np.pi, np.pi)
    if variant % 2 == 0:
        origin = np.array([rng.uniform(900.0, 1100.0), rng.uniform(-1100.0, -900.0)])
    else:
        origin = rng.uniform(-50.0, 50.0, size=2)
    rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])

    def move(p: FloatArray) -> FloatArray:
        return p @ rot.T + origin

    lanes = LaneGraph({lane: move(line) for lane, line in m.centerlines.items()}, m.successors)
    xy = move(xy)
    psi = psi + theta
    # Tracker noise on the history's positions, headings and velocities; the speed,
    # acceleration and yaw rate are then estimated as the real-data loaders do.
    level = rng.uniform(0.5, 2.0)
    h = slice(0, _HISTORY)
    n = _HISTORY
    truck = kind == "straight" and variant % 4 == 3
    velocity = speed[h, None] * np.column_stack([np.cos(psi[h]), np.sin(psi[h])])
    xy_meas = xy[h] + rng.normal(0.0, 0.04 * level, size=(n, 2))
    heading, v_meas, a_meas, w_meas = estimate_kinematics(
        xy_meas,
        psi[h] + rng.normal(0.0, 0.01 * level, size=n),
        velocity + rng.normal(0.0, 0.07 * level, size=(n, 2)),
        _DT,
    )
    history = ActorHistory(
        xy=xy_meas,
        heading=heading,
        speed=v_meas,
        acceleration=a_meas,
        yaw_rate=w_meas,
        length=10.0 if truck else rng.uniform(4.2, 5.2),
        width=2.5 if truck else rng.uniform(1.75, 2.0),
        type="truck" if truck else "vehicle",
    )
    return kind, history, xy[_HISTORY:], lanes


def synthetic_suite(
    seed: int = 0,
    *,
    count_per_kind: int = COUNT_PER_KIND,
    kinds: Sequence[str] = KINDS,
    predictor: KinematicPredictor | None = None,
    with_modes: bool = True,
) -> list[Scenario]:
    """The built-in synthetic scenario set (scenes in the module docstring).

    Parameters
    ----------
    seed : int
        Seed (>= 0); the same seed gives identical arrays.
    count_per_kind : int
        Variants of each kind (default 8: 56 scenarios).
    kinds : sequence of str
        Which kinds, a subset of :data:`KINDS`.
    predictor : KinematicPredictor, optional
        Gives the modes (default: ``KinematicPredictor()``, the fitted noise).
    with_modes : bool
        Run the predictor (False leaves ``modes=None``).

    Returns
    -------
    list of Scenario
        ``source="synthetic"``, ids ``"synthetic-{seed}-{kind}-{variant:02d}"`` with actor
        ``"a0"``, oracle goals.
    """
    seed = check_integer("seed", seed, low=0)
    count_per_kind = check_integer("count_per_kind", count_per_kind, low=1)
    unknown = [k for k in kinds if k not in KINDS]
    if unknown:
        raise InputError("kinds", f"unknown {unknown!r}; valid: {', '.join(KINDS)}")
    out: list[Scenario] = []
    for kind in kinds:
        k = KINDS.index(kind)
        for variant in range(int(count_per_kind)):
            _, history, future, lanes = _scene(int(seed), k, variant)
            position, heading = history.xy[-1], float(history.heading[-1])
            length = goal_length(float(history.speed[-1]), float(history.acceleration[-1]))
            candidates = candidate_goal_paths(
                lanes, position, heading, min_length=length, max_distance=_GATE
            )
            if not candidates:
                raise RuntimeError(f"synthetic scene {kind} {variant}: no candidate (a bug)")
            out.append(
                Scenario(
                    scenario_id=f"synthetic-{seed}-{kind}-{variant:02d}",
                    actor_id="a0",
                    source="synthetic",
                    history=history,
                    future=future,
                    lanes=lanes,
                    candidates=candidates,
                    goal_index=choose_oracle(candidates, future),
                    goal_choice="oracle",
                    maneuver=maneuver_class(history.xy, history.heading, future),
                    dt=_DT,
                )
            )
    if with_modes and out:
        pred = KinematicPredictor() if predictor is None else predictor
        modes = pred.predict_many([s.history for s in out])
        out = [s.replace(modes=mo) for s, mo in zip(out, modes, strict=True)]
    return out
