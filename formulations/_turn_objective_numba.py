"""Compiled J of one assignment for the convex turn-radius mode (the ``fast`` extra).

:func:`objective` is :func:`formulations.build.objective` at the goal points a + τ·d of an
assignment, in one call and one pass (sums in waypoint order: the floats differ from numpy's
einsum and dot by rounding). Importing this module raises ImportError without numba.
"""

from __future__ import annotations

import numba

from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder


@numba.njit(cache=True, nogil=True)
def objective(y, a, d, tau, means, precisions, lambdas, smoothness, y0):  # noqa: D103
    # J = Σ (y−μ)ᵀΣ⁻¹(y−μ) + Σ λ‖y − (a + τd)‖² + w Σ ‖second difference of (y0?, y)‖².
    h = y.shape[0]
    prior = 0.0
    goal = 0.0
    for t in range(h):
        d0, d1 = y[t, 0] - means[t, 0], y[t, 1] - means[t, 1]
        p = precisions[t]
        prior += d0 * (p[0, 0] * d0 + p[0, 1] * d1) + d1 * (p[1, 0] * d0 + p[1, 1] * d1)
        e0 = y[t, 0] - (a[t, 0] + tau[t] * d[t, 0])
        e1 = y[t, 1] - (a[t, 1] + tau[t] * d[t, 1])
        goal += lambdas[t] * (e0 * e0 + e1 * e1)
    smooth = 0.0
    anchored = y0.shape[0] == 2
    if smoothness != 0.0 and h + anchored >= 3:
        s = 0.0
        for t in range(h - 2 + anchored):
            # chain points t, t+1, t+2 (chain = (y0, y) where anchored)
            i = t - anchored
            p0, p1 = (y0[0], y0[1]) if i < 0 else (y[i, 0], y[i, 1])
            q0, q1 = y[i + 1, 0], y[i + 1, 1]
            r0, r1 = y[i + 2, 0], y[i + 2, 1]
            dd0, dd1 = p0 - 2.0 * q0 + r0, p1 - 2.0 * q1 + r1
            s += dd0 * dd0 + dd1 * dd1
        smooth = smoothness * s
    return prior + goal + smooth
