"""Scenes of the joint program, shared by the tests of ``formulations`` and its benchmark.

Random and adversarial ones (U-turn, sparse segments, leaving the lane) near map coordinates;
no solver and no assertion lives here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from us_core import GaussianTrajectory, GoalPath

__all__ = ["KINDS", "OFFSET", "Scene", "all_scenes", "make_scene"]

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
