"""Compiled twin of the audit of :func:`formulations.result.audited` (the ``fast`` extra).

One call measures what the audit needs of a result's arrays: whether they are finite, the τ
bounds and the goal points' distance to their segments, with the operations of
:meth:`formulations.result.JointResult._constraints` element by element (the same floats);
:meth:`~formulations.result.JointResult.residuals` keeps the numpy arithmetic.
:func:`measure_many` does it for the stacked local-frame arrays of many actors (a batch), with
their world arrays. Importing this module raises ImportError when numba is missing.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder

__all__ = ["measure", "measure_many"]


@numba.njit(cache=True, nogil=True)
def measure(prefix, taus, goal_points, segments, starts, vectors, origin):  # noqa: D103
    # Returns (finite, τ-bound violation, largest goal point distance [m]); NaN when not finite.
    h = taus.shape[0]
    for t in range(h):
        if not (
            math.isfinite(prefix[t, 0]) and math.isfinite(prefix[t, 1]) and math.isfinite(taus[t])
        ):
            return False, np.nan, np.nan
    bound = -np.inf
    dist = -np.inf
    ox, oy = origin[0], origin[1]
    for t in range(h):
        tau = taus[t]
        k = segments[t]
        bound = max(bound, max(max(-tau, tau - 1.0), 0.0))
        ex = (goal_points[t, 0] - ox) - ((starts[k, 0] - ox) + tau * vectors[k, 0])
        ey = (goal_points[t, 1] - oy) - ((starts[k, 1] - oy) + tau * vectors[k, 1])
        dist = max(dist, math.hypot(ex, ey))
    return True, bound, dist


@numba.njit(cache=True, nogil=True)
def measure_many(prefix, taus, goal, segments, off, origins, starts, vectors, goff):  # noqa: D103
    # Actor i: rows off[i]:off[i + 1] of the local prefix, τ's, goal points and segments, its
    # segments starts[goff[i]:goff[i + 1]] (world) and origin origins[i]. Returns the world
    # prefix and goal points (local + origin, as numpy adds them), and per actor whether the
    # local and world arrays are finite, the τ-bound violation and the largest goal point
    # distance (measure's, NaN when not finite) and the largest |coordinate| of the world prefix.
    n = prefix.shape[0]
    a = off.shape[0] - 1
    world = np.empty((n, 2))
    goal_world = np.empty((n, 2))
    clean = np.zeros(a, dtype=np.bool_)
    bound = np.full(a, np.nan)
    dist = np.full(a, np.nan)
    size = np.zeros(a)
    for i in range(a):
        lo, hi = off[i], off[i + 1]
        ox, oy = origins[i, 0], origins[i, 1]
        local = True
        for t in range(lo, hi):
            y0, y1 = prefix[t, 0], prefix[t, 1]
            if not (math.isfinite(y0) and math.isfinite(y1) and math.isfinite(taus[t])):
                local = False
            world[t, 0] = prefix[t, 0] + ox
            world[t, 1] = prefix[t, 1] + oy
            goal_world[t, 0] = goal[t, 0] + ox
            goal_world[t, 1] = goal[t, 1] + oy
            size[i] = max(size[i], abs(world[t, 0]), abs(world[t, 1]))
        finite, bound[i], dist[i] = measure(
            world[lo:hi], taus[lo:hi], goal_world[lo:hi], segments[lo:hi],
            starts[goff[i] : goff[i + 1]], vectors[goff[i] : goff[i + 1]], origins[i],
        )  # fmt: skip
        clean[i] = local and finite
    return world, goal_world, clean, bound, dist, size
