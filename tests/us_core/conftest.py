"""Random scenes shared by the us_core tests."""

from __future__ import annotations

import numpy as np
import pytest

from us_core import GaussianTrajectory, GoalPath


def random_scene(
    rng: np.random.Generator, h: int = 20, k: int = 12, offset: float = 0.0
) -> tuple[GaussianTrajectory, GoalPath]:
    """A wiggly goal path and a noisy trajectory drifting away from it, near ``offset``."""
    s = np.sort(rng.uniform(0, 60, k + 1))
    s[0] = 0.0
    pts = np.c_[s, rng.normal(0, 3, k + 1)] + offset
    t = np.arange(1, h + 1)
    means = np.c_[t * rng.uniform(1, 3), rng.normal(0, 1) * t * 0.3] + rng.normal(0, 0.5, (h, 2))
    a = rng.normal(0, 1, (h, 2, 2)) * np.sqrt(0.05 * t)[:, None, None]
    cov = a @ np.swapaxes(a, 1, 2) + 0.05 * np.eye(2)
    return GaussianTrajectory(means + offset, cov), GoalPath(pts)


def u_turn(h: int = 30) -> tuple[GaussianTrajectory, GoalPath]:
    """A hairpin goal (folds back on itself) with a trajectory that overshoots the turn."""
    ang = np.linspace(-np.pi / 2, np.pi / 2, 9)
    arc = np.c_[20 + 4 * np.cos(ang), 4 * np.sin(ang)]
    pts = np.vstack(([[0, -4]], arc, [[0, 4]]))
    t = np.arange(1, h + 1) * 0.1
    means = np.c_[8 * t, -4 + 0.3 * t]
    cov = np.tile(np.diag([1.0, 0.5]), (h, 1, 1)) * (1 + t)[:, None, None]
    return GaussianTrajectory(means, cov), GoalPath(pts)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20200519)
