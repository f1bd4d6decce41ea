"""Scenes of the joint program, shared by the tests of ``formulations`` and its benchmark.

Random and adversarial ones (U-turn, sparse segments, leaving the lane) near map coordinates;
no solver and no assertion lives here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from us_core import GaussianTrajectory, GoalPath

__all__ = [
    "KINDS",
    "OFFSET",
    "TURN_KINDS",
    "Scene",
    "all_scenes",
    "make_scene",
    "turn_family",
    "turn_scene",
]

FloatArray = NDArray[np.float64]
KINDS = ("random", "u_turn", "sparse", "leaves_lane")
OFFSET = np.array([1234.5, -876.25])


@dataclass(frozen=True)
class Scene:
    """A trajectory, its goal path and the actor's position y_0 at t = 0."""

    kind: str
    trajectory: GaussianTrajectory
    goal: GoalPath
    anchor: FloatArray


def _covariances(rng: np.random.Generator, h: int) -> FloatArray:
    t = np.arange(1, h + 1) * 0.1
    sig = (0.1 + 0.4 * t) * rng.uniform(0.6, 1.5)
    ratio = rng.uniform(0.4, 2.5)
    rho = rng.uniform(-0.6, 0.6)
    cov = np.empty((h, 2, 2))
    cov[:, 0, 0] = sig**2 * ratio
    cov[:, 1, 1] = sig**2
    cov[:, 0, 1] = cov[:, 1, 0] = rho * np.sqrt(cov[:, 0, 0] * cov[:, 1, 1])
    return cov


def _rotate(points: FloatArray, angle: float) -> FloatArray:
    c, s = np.cos(angle), np.sin(angle)
    return points @ np.array([[c, s], [-s, c]])


def make_scene(kind: str, seed: int, horizon: int = 60, segments: int = 90) -> Scene:
    """One scene of the given kind, rotated and placed near ``OFFSET``.

    Kinds: ``"random"`` (a curved, jittered lane and a trajectory drifting off it),
    ``"u_turn"`` (a hairpin goal whose two branches are a lane width apart, driven slowly,
    cut and overshot), ``"sparse"`` (three long segments with a sharp corner, many waypoints
    per segment) and ``"leaves_lane"`` (the trajectory turns away: an early breakaway and large
    λ_t). All sit near map coordinates (x ≈ 1000 m), which is what the local frame is for.
    """
    rng = np.random.default_rng(seed)
    h = horizon
    t = np.arange(0, h + 1) * 0.1
    v = rng.uniform(4.0, 14.0)
    if kind == "random":
        k = segments
        s = np.linspace(0.0, 1.6 * v * t[-1] + 20.0, k + 1)
        curv = rng.uniform(-0.03, 0.03)
        theta = curv * s
        ds = s[1] - s[0]
        pts = np.c_[np.cumsum(np.cos(theta)) * ds, np.cumsum(np.sin(theta)) * ds] - [5.0, 0.0]
        pts += rng.normal(0, 0.05, pts.shape)
        lat = rng.uniform(-0.4, 0.4) * t**2 + rng.normal(0, 0.3)
        path = np.c_[v * t, lat] + rng.normal(0, 0.03, (h + 1, 2))
    elif kind == "u_turn":
        r = rng.uniform(4.0, 7.0)
        straight = 15.0
        ang = np.linspace(-np.pi / 2, np.pi / 2, max(segments - 10, 8))
        arc = np.c_[straight + r * np.cos(ang), r * np.sin(ang)]
        pts = np.vstack(
            (
                np.c_[np.linspace(-5, straight, 6), np.full(6, -r)][:-1],
                arc,
                np.c_[np.linspace(straight, -30, 6), np.full(6, r)][1:],
            )
        )
        # The actor drives the hairpin slowly, cutting it and overshooting.
        speed = rng.uniform(3.0, 5.0)
        arc_len = speed * t
        phi = np.clip((arc_len - straight) / (0.9 * r), 0, np.pi)
        x = np.where(arc_len < straight, arc_len, straight + 0.9 * r * np.sin(phi))
        y = np.where(arc_len < straight, -r, -0.9 * r * np.cos(phi))
        after = arc_len - straight - 0.9 * r * np.pi
        x = np.where(after > 0, straight - after, x)
        path = np.c_[x, y] + rng.normal(0, 0.05, (h + 1, 2))
    elif kind == "sparse":
        corner = rng.uniform(20.0, 40.0)
        pts = np.array([[-10.0, 0.0], [corner, 0.0], [corner + 30.0, 30.0], [corner + 30.0, 200.0]])
        cut = rng.uniform(0.5, 3.0)
        path = np.c_[v * t, cut * np.maximum(v * t - corner + 10.0, 0.0) ** 1.2 / 10.0]
    elif kind == "leaves_lane":
        k = segments
        pts = np.c_[np.linspace(-5.0, 150.0, k + 1), np.zeros(k + 1)]
        pts[:, 1] += rng.normal(0, 0.02, k + 1)
        side = rng.choice([-1.0, 1.0])
        path = np.c_[v * t, side * rng.uniform(0.5, 1.0) * t**2 * 4.0]
    else:
        raise ValueError(kind)
    angle = rng.uniform(-np.pi, np.pi)
    pts = _rotate(pts, angle) + OFFSET
    path = _rotate(path, angle) + OFFSET
    means = path[1:] + rng.normal(0, 0.05, (h, 2))
    traj = GaussianTrajectory(means, _covariances(rng, h))
    return Scene(kind, traj, GoalPath(pts), path[0])


def all_scenes(seeds: range, horizon: int = 60, segments: int = 90) -> list[Scene]:
    """One scene of every kind for every seed."""
    return [make_scene(k, s, horizon, segments) for s in seeds for k in KINDS]


#: The kinds of :func:`turn_scene` (the turn-radius family of issue 9).
TURN_KINDS = ("u_turn", "tight_turn", "sparse", "stop", "breakaway")


def _turn_curve(
    before: float, radius: float, angle: float, after: float, step: float
) -> FloatArray:
    """A straight of length ``before`` along +x, an arc (signed ``angle``), a straight after."""
    n1 = max(int(before / step), 1)
    straight = np.c_[np.linspace(-before, 0.0, n1 + 1), np.zeros(n1 + 1)]
    side = np.sign(angle) if angle else 1.0
    na = max(int(abs(angle) * radius / step), 2)
    phi = np.linspace(0.0, abs(angle), na + 1)[1:]
    arc = np.c_[radius * np.sin(phi), side * radius * (1.0 - np.cos(phi))]
    end, heading = arc[-1], side * abs(angle)
    n2 = max(int(after / step), 1)
    tail = end + np.linspace(0.0, after, n2 + 1)[1:, None] * [np.cos(heading), np.sin(heading)]
    return np.vstack((straight, arc, tail))


def _along(curve: FloatArray, arcs: FloatArray) -> FloatArray:
    """Points of a polyline at arc lengths ``arcs`` (clipped to its ends)."""
    seg = np.hypot(*np.diff(curve, axis=0).T)
    s = np.concatenate(([0.0], np.cumsum(seg)))
    a = np.clip(arcs, 0.0, s[-1])
    return np.c_[np.interp(a, s, curve[:, 0]), np.interp(a, s, curve[:, 1])]


def turn_scene(kind: str, seed: int, horizon: int = 60) -> Scene:
    """One hard scene for a turn radius of 5–12 m (kinds :data:`TURN_KINDS`), near ``OFFSET``.

    The turn starts 10–40 % of the way into the horizon's travel. ``"u_turn"``: a hairpin
    lane of radius 4–9 m driven at 3–6 m/s, the trajectory cutting it (0.5–0.9 of the radius)
    or overshooting it (1.1–1.5); ``"tight_turn"``: a 90–120° corner of radius 4–12 m, cut or
    overshot the same way; ``"sparse"``: a lane of two or three long segments meeting at
    60–150° corners, rounded at 3–8 m; ``"stop"``: a 90° turn with a stop of 20–35 % of the
    horizon (exactly coincident waypoints) before or in it; ``"breakaway"``: a straight lane
    that the trajectory leaves by a 60–180° turn of radius 3–10 m. Rotated at random.
    """
    rng = np.random.default_rng([seed, TURN_KINDS.index(kind)])
    h = horizon
    t = np.arange(0, h + 1) * 0.1
    side = float(rng.choice([-1.0, 1.0]))
    factor = float(rng.choice([rng.uniform(0.5, 0.9), rng.uniform(1.1, 1.5)]))
    v = rng.uniform(3.0, 6.0) if kind == "u_turn" else rng.uniform(4.0, 10.0)
    s = v * t
    moving = t[-1]
    if kind == "stop":
        begin, halt = rng.uniform(0.0, 0.4) * t[-1], rng.uniform(0.2, 0.35) * t[-1]
        s = v * (np.clip(t, 0.0, begin) + np.clip(t - begin - halt, 0.0, None))
        moving = t[-1] - halt
    lead = rng.uniform(0.1, 0.4) * v * moving  # where the turn starts on the drive
    noise = 0.03
    if kind in ("u_turn", "tight_turn", "stop"):
        r = {"u_turn": rng.uniform(4.0, 9.0), "tight_turn": rng.uniform(4.0, 12.0)}.get(
            kind, rng.uniform(5.0, 10.0)
        )
        ang = side * {"u_turn": np.pi, "tight_turn": rng.uniform(np.pi / 2, 2 * np.pi / 3)}.get(
            kind, np.pi / 2
        )
        lane = _turn_curve(lead + 15.0, r, ang, 60.0, 1.0)
        drive = _turn_curve(lead, factor * r, ang, 60.0, 0.1)
        noise = 0.0 if kind == "stop" else noise  # the stopped waypoints coincide exactly
    elif kind == "sparse":
        a1 = side * rng.uniform(np.pi / 3, 5 * np.pi / 6)
        pts = [[-10.0, 0.0], [lead, 0.0]]
        second = np.array([lead, 0.0]) + rng.uniform(30.0, 60.0) * np.array(
            [np.cos(a1), np.sin(a1)]
        )
        pts.append(second.tolist())
        if rng.random() < 0.5:
            a2 = a1 + side * rng.uniform(np.pi / 3, 2 * np.pi / 3)
            pts.append((second + 200.0 * np.array([np.cos(a2), np.sin(a2)])).tolist())
        lane = np.array(pts)
        drive = _turn_curve(lead, rng.uniform(3.0, 8.0), a1, 60.0, 0.1) + [lead, 0.0]
        noise = 0.0
    elif kind == "breakaway":
        lane = np.c_[np.linspace(-10.0, 150.0, 81), np.zeros(81)]
        ang = side * rng.uniform(np.pi / 3, np.pi)
        drive = _turn_curve(lead, rng.uniform(3.0, 10.0), ang, 60.0, 0.1) + [lead, 0.0]
    else:
        raise ValueError(kind)
    path = _along(drive, s)
    path[1:] += rng.normal(0, noise, (h, 2))
    angle = rng.uniform(-np.pi, np.pi)
    lane = _rotate(lane, angle) + OFFSET
    path = _rotate(path, angle) + OFFSET
    traj = GaussianTrajectory(path[1:], _covariances(rng, h))
    return Scene(kind, traj, GoalPath(lane), path[0])


def turn_family(count: int = 200, seed: int = 0, horizon: int = 60) -> list[Scene]:
    """``count`` scenes of :func:`turn_scene`: the kinds in turn, seeds ``seed``, ``seed + 1``..."""
    return [
        turn_scene(TURN_KINDS[i % len(TURN_KINDS)], seed + i // len(TURN_KINDS), horizon)
        for i in range(count)
    ]
