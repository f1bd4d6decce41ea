"""The paper's method as a plain per-waypoint Python loop: the benchmark's baseline.

The same mathematics as :func:`us_core.stitch` (CONTRACT §2), written the way a first port of
the paper would be: one waypoint at a time, numpy only across the segments of the path, shapely
one polygon at a time. ``tests/test_loop_baseline.py`` checks it returns the same numbers, so
the speed comparison is between equal answers.
"""

from __future__ import annotations

import numpy as np
import shapely

from us_core import ActorShape, GaussianTrajectory, GoalPath, StitchParams
from us_core.compatibility import headings_of


def _project(
    goal: GoalPath, p: np.ndarray, w: np.ndarray | None = None
) -> tuple[np.ndarray, float]:
    """Closest point of G to p in the metric w (identity when None), ties to the smallest arc."""
    a, d = goal.starts, goal.vectors
    w = np.eye(2) if w is None else w
    wd = d @ w
    tau = np.clip(np.einsum("ki,ki->k", p - a, wd) / np.einsum("ki,ki->k", d, wd), 0.0, 1.0)
    e = a + tau[:, None] * d - p
    q = np.einsum("ki,ij,kj->k", e, w, e)
    k = int(np.argmax(q <= q.min() * (1 + 1e-12) + 1e-20))
    return a[k] + tau[k] * d[k], float(q[k])


def stitch_loop(
    traj: GaussianTrajectory,
    goal: GoalPath,
    shape: ActorShape,
    params: StitchParams,
    method: str,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Prefix (H, 2), objective (H,) and breakaway T, one waypoint at a time."""
    h = traj.horizon
    psi = headings_of(traj)
    line = goal.as_linestring()
    scores = np.empty(h)
    for t in range(h):
        c, s = np.cos(psi[t]), np.sin(psi[t])
        corners = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]) * [
            shape.length,
            shape.width,
        ]
        poly = traj.means[t] + corners @ np.array([[c, s], [-s, c]])
        if shapely.intersects(shapely.Polygon(poly), line):
            scores[t] = 1.0
            continue
        p = traj.precisions[t]
        scores[t] = max(np.exp(-0.5 * _project(goal, v, p)[1]) for v in poly)
    ok = np.flatnonzero(scores >= params.alpha)
    big_t = int(ok[-1]) + 1 if ok.size else 0
    prefix = np.empty((h, 2))
    objective = np.empty(h)
    for t in range(h):
        mu, cov, prec = traj.means[t], traj.covariances[t], traj.precisions[t]
        lam = params.lambda0
        if t + 1 > big_t:
            g0, _ = _project(goal, mu)
            lam += float((t + 1 - big_t) * np.linalg.norm(prec @ (mu - g0)) / params.c)
        m = np.linalg.inv(np.eye(2) + lam * cov)
        if method == "exact":
            g, _ = _project(goal, mu, m)
            y = m @ (mu + lam * cov @ g)
        else:
            y = mu
            for _ in range(params.iterations):
                g, _ = _project(goal, y)
                y = m @ (mu + lam * cov @ g)
        prefix[t] = y
        objective[t] = (y - mu) @ prec @ (y - mu) + lam * _project(goal, y)[1]
    return prefix, objective, big_t
