"""Compiled walk of :func:`formulations.turn_start.pursue` (the ``fast`` extra).

:func:`walk` is :func:`formulations.turn_start.walk` (the chain walked along its kept points
with the same step lengths, each step turned towards its target by at most the allowance)
compiled by numba: the same function, so the same floating-point operations. :func:`prepare`
and :func:`walked` are the rest of the pursuit around it (numpy's arctan2 and arcsin stay
numpy's, between them: their floats are not libm's). Importing this module raises ImportError
without numba.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from formulations import turn_start
from formulations._turn_rows_numba import kept as _kept
from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder

walk = numba.njit(cache=True, nogil=True)(turn_start.walk)


@numba.njit(cache=True, nogil=True)
def prepare(chain, min_step, radius):  # noqa: D103
    # The kept indices, their points, steps, step lengths and allowance ratios
    # min(1, mean step / 2R) of turn_start.pursue (np.diff, np.hypot, np.minimum's floats).
    kept = _kept(chain, min_step)
    k = kept.shape[0]
    ref = np.empty((k, 2))
    for t in range(k):
        ref[t, 0], ref[t, 1] = chain[kept[t], 0], chain[kept[t], 1]
    ns = max(k - 1, 0)
    step = np.empty((ns, 2))
    length = np.empty(ns)
    for t in range(ns):
        step[t, 0] = ref[t + 1, 0] - ref[t, 0]
        step[t, 1] = ref[t + 1, 1] - ref[t, 1]
        length[t] = math.hypot(step[t, 0], step[t, 1])
    ratio = np.empty(max(ns - 1, 0))
    for t in range(ns - 1):
        r = 0.5 * (length[t] + length[t + 1]) / (2.0 * radius)
        ratio[t] = 1.0 if r > 1.0 else r  # NaN stays NaN, as np.minimum
    return kept, ref, step, length, ratio


@numba.njit(cache=True, nogil=True)
def walked(chain, kept, ref, length, heading, limit, look):  # noqa: D103
    # walk() over the kept points, each dropped point on its kept predecessor's new place.
    new = walk(ref, length, heading, limit, look)
    out = np.empty_like(chain)
    p, last = 0, 0
    for i in range(chain.shape[0]):
        if p < kept.shape[0] and kept[p] == i:
            last = p
            p += 1
        out[i, 0], out[i, 1] = new[last, 0], new[last, 1]
    return out
