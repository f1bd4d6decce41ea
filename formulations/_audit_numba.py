"""Compiled twin of the audit of :func:`formulations.result.audited` (the ``fast`` extra).

One call measures what the audit needs of a result's arrays: whether they are finite, the τ
bounds and the goal points' distance to their segments, with the operations of
:meth:`formulations.result.JointResult._constraints` element by element (the same floats);
:meth:`~formulations.result.JointResult.residuals` keeps the numpy arithmetic. Importing this
module raises ImportError when numba is missing.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["measure"]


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
