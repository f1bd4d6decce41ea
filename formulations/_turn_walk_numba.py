"""Compiled walk of :func:`formulations.turn_convex.pursue` (the ``fast`` extra).

:func:`walk` is :func:`formulations.turn_convex.walk` (the chain walked along its kept points
with the same step lengths, each step turned towards its target by at most the allowance)
compiled by numba: the same function, so the same floating-point operations. Importing this
module raises ImportError without numba.
"""

from __future__ import annotations

import numba

from formulations import turn_convex
from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder

walk = numba.njit(cache=True, nogil=True)(turn_convex.walk)
