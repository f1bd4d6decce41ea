"""Compiled walk of :func:`formulations.turn_convex.pursue` (the ``fast`` extra).

The chain walked along its kept points with the same step lengths, each step turned towards
its target by at most the allowance; the same floating-point operations as the Python loop of
:func:`formulations.turn_convex.walk`. Importing this module raises ImportError without numba.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def walk(ref: Any, length: Any, heading: Any, limit: Any, look: int) -> Any:  # noqa: D103
    m = length.shape[0]
    new = ref.copy()
    phi = 0.0
    two_pi = 2.0 * math.pi
    for t in range(m):
        want = heading[t]
        if look:
            k = min(t + 1 + look, m)
            d0, d1 = ref[k, 0] - new[t, 0], ref[k, 1] - new[t, 1]
            if d0 * d0 + d1 * d1 > 1e-12:
                want = math.atan2(d1, d0)
        if t == 0:
            phi = want
        else:
            turn = want - phi
            turn -= two_pi * np.rint(turn / two_pi)
            phi += min(max(turn, -limit[t - 1]), limit[t - 1])
        new[t + 1, 0] = new[t, 0] + length[t] * math.cos(phi)
        new[t + 1, 1] = new[t, 1] + length[t] * math.sin(phi)
    return new
