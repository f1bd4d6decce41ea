"""Multipliers for a start of ``casadi``'s turn-radius NLP (:mod:`formulations.casadi_`).

IPOPT started from a feasible, near-optimal point (the convex mode's) and no multipliers spends
most of its iterations finding them; here they are fitted to stationarity at the start.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import nnls

__all__ = ["dual_start", "row_scales"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# A row the NLP's start meets within this share of its bound's scale is active for the
# multiplier estimate (:func:`dual_start`): the convex start meets its rows with a margin
# of 2e-3 (formulations.turn_rows.MARGIN) and the check within 1 %.
_ACTIVE = 0.02
# ... the order rows and τ's bounds within this much.
_ACTIVE_TAU = 1e-6


def row_scales(
    chain: FloatArray,
    triples: IntArray,
    counts: tuple[int, int, int],
    step_bounds: tuple[float, float],
    fine: bool,
    half_inv_r: float,
    n_order: int,
) -> FloatArray:
    """The scale of each row's bound of casadi's NLP at a chain (for :func:`dual_start`).

    Kept steps and dropped points: their bounds ``step_bounds``; a curvature row: its limit
    ((‖a‖ + ‖b‖)/(2R))² at the chain (the sine form's rows: 1); order rows: so that
    :data:`_ACTIVE` of it is :data:`_ACTIVE_TAU`.
    """
    n_keep, n_drop, n_turn = counts
    keep, drop = step_bounds
    parts = [np.full(n_keep, keep), np.full(n_drop, drop)]
    if fine:
        parts.append(np.ones(2 * n_turn))
    elif n_turn:
        a = chain[triples[:, 1]] - chain[triples[:, 0]]
        b = chain[triples[:, 2]] - chain[triples[:, 1]]
        parts.append(((np.hypot(a[:, 0], a[:, 1]) + np.hypot(b[:, 0], b[:, 1])) * half_inv_r) ** 2)
    parts.append(np.full(n_order, _ACTIVE_TAU / _ACTIVE))
    return np.concatenate(parts)


def dual_start(
    jac_g: ca.Function,
    x0: FloatArray,
    p: FloatArray,
    grad: FloatArray,
    limits: dict[str, FloatArray],
    scale: FloatArray,
) -> tuple[FloatArray, FloatArray, float]:
    """Multipliers of the NLP's rows and bounds for a start x0, from stationarity at x0.

    ∇J(x0) + J_g(x0)ᵀλ_g + λ_x = 0 (CasADi's signs: λ ≥ 0 at an upper bound, ≤ 0 at a lower
    one) in the least-squares sense over the rows that x0 meets within :data:`_ACTIVE` of
    their ``scale`` (:func:`row_scales`) and the τ's at a bound, each multiplier of its
    bound's sign (nonnegative least squares on unit columns); the others 0. ``jac_g`` is
    the NLP's (rows, Jacobian), ``grad`` J's gradient at x0. Also the residual's norm
    relative to ‖∇J‖ (at least 1).
    """
    rows_at, jac = jac_g(ca.DM(x0), ca.DM(p))  # DMs: see casadi_._call
    g = np.asarray(rows_at, dtype=float).ravel()
    pattern = jac.sparsity().get_triplet()
    room = _ACTIVE * scale
    upper = limits["ubg"] - g <= room
    lower = ~upper & (g - limits["lbg"] <= room)
    tau_up = limits["ubx"] - x0 <= _ACTIVE_TAU
    tau_low = ~tau_up & (x0 - limits["lbx"] <= _ACTIVE_TAU)
    rows = np.flatnonzero(upper | lower)
    sign_g = np.where(upper[rows], 1.0, -1.0)
    bounds = np.flatnonzero(tau_up | tau_low)
    sign_x = np.where(tau_up[bounds], 1.0, -1.0)
    n, k = x0.shape[0], rows.shape[0]
    dense = np.zeros((g.shape[0], n))  # the Jacobian from its nonzeros (DM.full is slow)
    dense[pattern] = jac.nonzeros()
    a = np.zeros((n, k + bounds.shape[0]))
    a[:, :k] = (dense[rows] * sign_g[:, None]).T
    a[bounds, k + np.arange(bounds.shape[0])] = sign_x
    norm = np.linalg.norm(a, axis=0)
    norm[norm == 0.0] = 1.0
    if a.shape[1]:
        mu, fitted = nnls(a / norm, -grad)
        mu, residual = mu / norm, float(fitted)
    else:  # nothing active (scipy's nnls must not see an empty matrix: it crashes)
        mu, residual = np.zeros(0), float(np.linalg.norm(grad))
    lam_g = np.zeros(g.shape[0])
    lam_g[rows] = sign_g * mu[:k]
    lam_x = np.zeros(n)
    lam_x[bounds] = sign_x * mu[k:]
    return lam_g, lam_x, float(residual) / max(1.0, float(np.linalg.norm(grad)))
