"""The turn-radius check of CONTRACT §3, the same for every back-end and for the tests.

A chain of points (the prefix, with the anchor y_0 at its head where one is given) is first
thinned: walking from the first point, every point closer than ``MIN_STEP`` = 0.05 m to the last
kept point is dropped. At each interior kept point, with a and b the two steps meeting there and
θ ∈ [0, π] the angle they turn by, the curvature is

    κ = 2·sin(θ/2) / ((‖a‖ + ‖b‖) / 2) = ‖a/‖a‖ − b/‖b‖‖ / ((‖a‖ + ‖b‖) / 2),

exact on a uniformly sampled circle (κ = 1/R), and a reversal (θ = π) counts as a kink of
curvature 2 / mean step. A turn radius R holds when max κ ≤ 1/R (checked within 1 %).
The thinning is :func:`us_core.geometry.thin`; the back-ends that impose the radius are their own
modules.

Examples
--------
>>> import numpy as np
>>> phi = np.linspace(0, 1, 11)
>>> round(max_curvature(np.c_[20 * np.cos(phi), 20 * np.sin(phi)]), 12)
0.05
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from us_core.geometry import thin

__all__ = ["MIN_STEP", "curvatures", "kept_indices", "max_curvature"]

FloatArray = NDArray[np.float64]

#: Points closer than this [m] to the previous kept point are dropped before measuring.
MIN_STEP = 0.05


def kept_indices(points: ArrayLike, min_step: float = MIN_STEP) -> NDArray[np.int64]:
    """Indices of the points kept by the thinning (the first point is always kept).

    The walk of :func:`us_core.geometry.thin`; an empty chain keeps nothing.
    """
    p = np.asarray(points, dtype=float)
    if p.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    return thin(p, min_step)


def curvatures(points: ArrayLike, min_step: float = MIN_STEP) -> FloatArray:
    """Curvature [1/m] at each interior kept point, shape (m,) (empty for < 3 kept points)."""
    p = np.asarray(points, dtype=float)
    kept = p[kept_indices(p, min_step)]
    if kept.shape[0] < 3:
        return np.zeros(0)
    steps = np.diff(kept, axis=0)
    length = np.hypot(steps[:, 0], steps[:, 1])
    unit = steps / length[:, None]
    chord = np.hypot(*(unit[1:] - unit[:-1]).T)  # 2·sin(θ/2)
    return np.asarray(chord / (0.5 * (length[1:] + length[:-1])))


def max_curvature(points: ArrayLike, min_step: float = MIN_STEP) -> float:
    """Largest curvature [1/m] of the chain, 0 when it has fewer than three kept points."""
    k = curvatures(points, min_step)
    return float(k.max()) if k.size else 0.0
