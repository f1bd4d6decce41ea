"""The linearised turn-radius rows of one convex step (:mod:`formulations.turn_convex`).

The allowance θ of a heading change, the check's thinning and curvature (compiled where numba
is), the predecessor of each dropped point, and :func:`linearise`: the rows of a step at a
chain as a sparse matrix and by kind (the compiled and Clarabel step solvers read the matrix,
cvxpy's the kinds).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from formulations import caching, turning

__all__ = [
    "MARGIN",
    "Linearisation",
    "allowance",
    "assess",
    "curvature",
    "kept_indices",
    "linearise",
    "max_curvature",
    "predecessors",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# The linearised rows use R·(1 + MARGIN): a little inside the limit, against the second-order
# error of the linearisation; the feasible start uses R·(1 + 2·MARGIN).
MARGIN = 2e-3
# The thinning kept by the steps, with margins on both sides of the check's 0.05 m (as casadi).
_KEEP = 1.01 * turning.MIN_STEP
_DROP = 0.99 * turning.MIN_STEP


def kept_indices(chain: FloatArray) -> IntArray:
    """:func:`formulations.turning.kept_indices` of a chain (compiled where numba is)."""
    nb = caching.compiled("_turn_rows_numba")
    if nb is None:
        return turning.kept_indices(chain)
    return np.asarray(nb.kept(np.ascontiguousarray(chain, dtype=np.float64), turning.MIN_STEP))


def max_curvature(chain: FloatArray) -> float:
    """:func:`formulations.turning.max_curvature` of a chain (compiled where numba is)."""
    nb = caching.compiled("_turn_rows_numba")
    if nb is None:
        return turning.max_curvature(chain)
    return float(nb.max_curvature(np.ascontiguousarray(chain, dtype=np.float64), turning.MIN_STEP))


def curvature(chain: FloatArray) -> float:
    """:func:`max_curvature` of a chain, NaN when a coordinate is not finite (one call)."""
    nb = caching.compiled("_turn_rows_numba")
    if nb is None:
        return turning.max_curvature(chain) if np.isfinite(chain).all() else math.nan
    return float(nb.curvature(np.ascontiguousarray(chain, dtype=np.float64), turning.MIN_STEP))


def allowance(mean_step: Any, radius: float) -> FloatArray:
    """The largest heading change θ [rad] at a point whose two steps have this mean length.

    From κ = 2·sin(θ/2) / mean step ≤ 1/R (:mod:`formulations.turning`):
    θ ≤ 2·asin(min(1, mean step / (2R))); π (a reversal) once the mean step reaches 2R.

    >>> round(float(allowance(1.0, 0.5)), 12) == round(math.pi, 12)
    True
    """
    ratio = np.minimum(1.0, np.asarray(mean_step, dtype=float) / (2.0 * radius))
    return np.asarray(2.0 * np.arcsin(ratio))


def predecessors(kept: IntArray, n: int) -> tuple[IntArray, IntArray]:
    """The dropped chain indices and the kept point each was dropped against."""
    is_kept = np.zeros(n, dtype=bool)
    is_kept[kept] = True
    dropped = np.flatnonzero(~is_kept)
    return dropped, kept[np.searchsorted(kept, dropped, side="right") - 1]


@dataclass(frozen=True, eq=False)
class Linearisation:
    """The rows of one step (:func:`linearise`), as a matrix and by kind (chain indices).

    ``g``·δy ≤ ``rhs`` holds them all (δy = y − y_now, columns (y_1x, y_1y, ..., y_Hy); ``g``
    is built from ``triplets`` when first asked for). By kind: turn rows Σ_s coef_s·δc_{points_s}
    ≤ rhs over the (previous kept, centre, next kept) points, the first of each pair the
    Δ − θ ≤ 0 row; kept-step rows over (start, end); dropped points with their kept
    predecessor and the room of each coordinate.
    """

    triplets: tuple[IntArray, IntArray, FloatArray]  # G's (row, column, value), row by row
    shape: tuple[int, int]
    rhs: FloatArray
    kept: IntArray
    turn_points: IntArray  # (r, 3)
    turn_coefs: FloatArray  # (r, 3, 2)
    turn_rhs: FloatArray  # (r,)
    turn_plus: NDArray[np.bool_]  # (r,)
    keep_points: IntArray  # (k, 2)
    keep_coefs: FloatArray  # (k, 2, 2)
    keep_rhs: FloatArray  # (k,)
    dropped: IntArray
    pred: IntArray
    room: FloatArray

    @functools.cached_property
    def g(self) -> sp.coo_matrix:
        """G as a sparse matrix (its triplets as they are)."""
        rows, cols, vals = self.triplets
        return sp.coo_matrix((vals, (rows, cols)), shape=self.shape)


def linearise(
    chain: FloatArray, anchored: bool, radius: float, relax: bool = False
) -> Linearisation:
    """The turn radius linearised at a chain (local) as linear rows in δy = y − y_now.

    With the check's thinning of the chain: at each interior kept point, with steps a and b,
    the signed heading change Δ = ∠(a, b) and the allowance θ(mean step) of :func:`allowance`
    (at R·(1 + margin)) are linearised and |Δ| ≤ θ imposed (two rows, Δ − θ ≤ 0, −Δ − θ ≤ 0);
    kept steps keep a length ≥ 1.01·0.05 m along their direction (â·a ≥ that, a convex
    restriction); dropped points stay within 0.99·0.05 m of their kept predecessor (a box).
    A current chain over a turn row's bound (an accepted iterate may be, within
    :data:`ACCEPT_TOL`) is pulled back to it; with ``relax`` such a bound is the current value
    instead, so that δy = 0 is feasible. The anchor y_0 (chain index 0 where ``anchored``) is
    fixed. Compiled in :mod:`formulations._turn_rows_numba` where numba is (the same numbers).
    """
    n_chain = chain.shape[0]
    h = n_chain - 1 if anchored else n_chain
    nb = caching.compiled("_turn_rows_numba")
    if nb is not None:
        kept, parts = nb.linearised(
            np.ascontiguousarray(chain, dtype=np.float64),
            anchored,
            radius * (1.0 + MARGIN),
            _KEEP,
            _DROP,
            relax,
            turning.MIN_STEP,
        )
        return _compiled(kept, parts, h)
    kept = turning.kept_indices(chain)
    z2, z3 = np.zeros((0, 2), np.int64), np.zeros((0, 3), np.int64)
    turn = (z3, np.zeros((0, 3, 2)), np.zeros(0), np.zeros(0, bool))
    keep = (z2, np.zeros((0, 2, 2)), np.zeros(0))
    if kept.shape[0] >= 2:
        step = np.diff(chain[kept], axis=0)
        length = np.hypot(step[:, 0], step[:, 1])
        unit = step / length[:, None]
        # −â·(c_j − c_i) ≤ |a| − min(KEEP, |a|)
        keep = (
            np.stack((kept[:-1], kept[1:]), axis=1),
            np.stack((unit, -unit), axis=1),
            length - np.minimum(_KEEP, length),
        )
        if step.shape[0] >= 2:
            turn = _turn_rows(kept, step, length, unit, radius, relax)
    dropped, pred = predecessors(kept, n_chain)
    gap = chain[dropped] - chain[pred]
    room = np.maximum(0.0, _DROP - np.hypot(gap[:, 0], gap[:, 1])) / math.sqrt(2.0)
    triplets, shape, rhs = _matrix(n_chain, h, anchored, turn, keep, (dropped, pred, room))
    return Linearisation(triplets, shape, rhs, kept, *turn, *keep, dropped, pred, room)


def assess(chain: FloatArray, anchored: bool, radius: float) -> tuple[float, Linearisation | None]:
    """:func:`curvature` of a chain and, with numba, its :func:`linearise` (in one call).

    Without numba the rows are not made (None): the caller linearises where it needs them.
    """
    nb = caching.compiled("_turn_rows_numba")
    if nb is None:
        return curvature(chain), None
    kappa, kept, parts = nb.assessed(
        np.ascontiguousarray(chain, dtype=np.float64),
        anchored,
        radius * (1.0 + MARGIN),
        _KEEP,
        _DROP,
        turning.MIN_STEP,
    )
    return float(kappa), _compiled(kept, parts, chain.shape[0] - 1 if anchored else chain.shape[0])


def _compiled(kept: IntArray, parts: tuple[Any, ...], h: int) -> Linearisation:
    """The :class:`Linearisation` of the compiled rows' tuple."""
    *kinds, row_idx, col_idx, vals, rhs = parts
    return Linearisation((row_idx, col_idx, vals), (rhs.shape[0], 2 * h), rhs, kept, *kinds)


def _turn_rows(
    kept: IntArray,
    step: FloatArray,
    length: FloatArray,
    unit: FloatArray,
    radius: float,
    relax: bool,
) -> tuple[IntArray, FloatArray, FloatArray, NDArray[np.bool_]]:
    """Points, coefficients, bounds and kind (Δ − θ ≤ 0 or −Δ − θ ≤ 0) of the turn rows."""
    a, b = step[:-1], step[1:]
    la, lb = length[:-1], length[1:]
    delta = np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], np.einsum("ij,ij->i", a, b))
    grad_a = -np.stack((-a[:, 1], a[:, 0]), axis=1) / (la**2)[:, None]
    grad_b = np.stack((-b[:, 1], b[:, 0]), axis=1) / (lb**2)[:, None]
    r_eff = radius * (1.0 + MARGIN)
    ratio = 0.5 * (la + lb) / (2.0 * r_eff)
    live = np.flatnonzero(ratio < 1.0 - 1e-9)  # else any turn is allowed
    theta = allowance(0.5 * (la + lb), r_eff)[live]
    slope = 1.0 / (r_eff * np.sqrt(1.0 - ratio[live] ** 2))
    ga, gb = grad_a[live], grad_b[live]
    ta = 0.5 * slope[:, None] * unit[:-1][live]
    tb = 0.5 * slope[:, None] * unit[1:][live]
    d = delta[live]
    points = np.stack((kept[live], kept[live + 1], kept[live + 2]), axis=1)
    coefs, bounds = [], []
    for sign, bound in ((1.0, theta - d), (-1.0, theta + d)):
        ca, cb = sign * ga - ta, sign * gb - tb  # on a = c_j − c_i and b = c_k − c_j
        coefs.append(np.stack((-ca, ca - cb, cb), axis=1))
        bounds.append(np.maximum(bound, 0.0) if relax else bound)
    n = live.shape[0]
    # Interleaved: the two rows of a point follow each other.
    inter = np.stack(coefs, axis=1).reshape(2 * n, 3, 2)
    return (
        np.repeat(points, 2, axis=0),
        inter,
        np.stack(bounds, axis=1).ravel(),
        np.tile([True, False], n),
    )


def _matrix(
    n_chain: int,
    h: int,
    anchored: bool,
    turn: tuple[IntArray, FloatArray, FloatArray, NDArray[np.bool_]],
    keep: tuple[IntArray, FloatArray, FloatArray],
    drop: tuple[IntArray, IntArray, FloatArray],
) -> tuple[tuple[IntArray, IntArray, FloatArray], tuple[int, int], FloatArray]:
    """The rows by kind as G's triplets (on δy; the anchor's coefficients dropped), its shape, h."""
    var = np.arange(n_chain) - (1 if anchored else 0)  # y index of each chain point, −1: y_0
    dropped, pred, room = drop
    nd = dropped.shape[0]
    e = np.zeros((4 * nd, 2))
    for q, (coord, sign) in enumerate(((0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0))):
        e[q * nd : (q + 1) * nd, coord] = sign
    box_points = np.stack((np.tile(dropped, 4), np.tile(pred, 4)), axis=1)
    box_coefs = np.stack((e, -e), axis=1)
    points = np.concatenate((turn[0].reshape(-1), keep[0].reshape(-1), box_points.reshape(-1)))
    coefs = np.concatenate(
        (turn[1].reshape(-1, 2), keep[1].reshape(-1, 2), box_coefs.reshape(-1, 2))
    )
    n_turn, n_rows = turn[0].shape[0], turn[0].shape[0] + keep[0].shape[0] + 4 * nd
    rows = np.concatenate(
        (np.repeat(np.arange(n_turn), 3), np.repeat(np.arange(n_turn, n_rows), 2))
    )
    rhs = np.concatenate((turn[2], keep[2], np.tile(room, 4)))
    v = var[points]
    free = v >= 0
    row_idx = np.repeat(rows[free], 2)
    col_idx = (2 * v[free][:, None] + np.arange(2)).ravel()
    return (row_idx, col_idx, coefs[free].ravel()), (n_rows, 2 * h), rhs
