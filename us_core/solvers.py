"""Per-waypoint solvers of F_t(y) = (y − μ_t)ᵀΣ_t⁻¹(y − μ_t) + λ_t·dist(y, G)² (CONTRACT §2).

For a fixed goal point g the minimiser is the product of two Gaussians,
y = (Σ⁻¹ + λI)⁻¹(Σ⁻¹μ + λg), computed here as (I + λΣ)⁻¹(μ + λΣg) so that no Σ⁻¹ is formed and
λ = 0 gives y = μ exactly.

- ``alternating`` (the paper's): y⁰ = μ; for m = 1..M, g^m = Π_G(y^{m−1}), then the closed form.
- ``exact``: min over y of the objective for fixed g equals (g − μ)ᵀ(Σ + I/λ)⁻¹(g − μ), so g_t is
  the Mahalanobis projection of μ_t under Σ_t + I/λ_t, then the closed form. The weight is scaled to
  (λΣ + I)⁻¹ (same minimiser), which stays finite at λ = 0, where it is the identity: g_t is then
  the Euclidean projection Π_G(μ_t) and y_t = μ_t.

Also here: F_t at a given prefix and the posterior covariances. The schedule λ_t is
:mod:`us_core.schedule`'s; the whole method in one call is :mod:`us_core.stitch`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from us_core import _kernels as K
from us_core._packed import FloatArray, IntArray
from us_core.errors import InputError
from us_core.inputs import GaussianTrajectory, GoalPath
from us_core.validation import check_integer

__all__ = [
    "METHODS",
    "WaypointSolution",
    "posterior_covariances",
    "solve_alternating",
    "solve_exact",
    "waypoint_objective",
]


#: Valid values of ``method``.
METHODS = ("alternating", "exact")


@dataclass(frozen=True, eq=False)
class WaypointSolution:
    """Solved prefix y_t (H, 2) with its goal points g_t (H, 2), their segments and arcs (H,)."""

    prefix: FloatArray
    goal_points: FloatArray
    segments: IntArray
    arcs: FloatArray


def _identity_plus(lambdas: FloatArray, cov: FloatArray) -> FloatArray:
    m = lambdas[..., None, None] * cov
    m[..., 0, 0] += 1.0
    m[..., 1, 1] += 1.0
    return m


def closed_form(
    means: FloatArray, cov: FloatArray, lambdas: FloatArray, goal_points: FloatArray
) -> FloatArray:
    """Y = (I + λΣ)⁻¹(μ + λΣg) = (Σ⁻¹ + λI)⁻¹(Σ⁻¹μ + λg), batched over leading axes."""
    inv, _ = K.inv2(_identity_plus(lambdas, cov))
    rhs = means + lambdas[..., None] * K.matvec2(cov, goal_points)
    return K.matvec2(inv, rhs)


def exact_packed(
    means: FloatArray, cov: FloatArray, lambdas: FloatArray, goals: K.PackedGoals
) -> tuple[FloatArray, FloatArray, IntArray, FloatArray]:
    """Batched exact solver: y, g (A, H, 2), segments and arcs (A, H)."""
    weights, _ = K.inv2(_identity_plus(lambdas, cov))
    seg, tau, _ = K.project_mahalanobis(means, weights, goals)
    g, arcs = K.gather_points(goals, seg, tau)
    return closed_form(means, cov, lambdas, g), g, seg, arcs


def alternating_packed(
    means: FloatArray, cov: FloatArray, lambdas: FloatArray, goals: K.PackedGoals, iterations: int
) -> tuple[FloatArray, FloatArray, IntArray, FloatArray]:
    """Batched alternating solver, the paper's M steps from y⁰ = μ."""
    inv, _ = K.inv2(_identity_plus(lambdas, cov))
    lam_cov = lambdas[..., None, None] * cov
    y = means
    for _ in range(iterations):
        seg, tau, _ = K.project_euclidean(y, goals)
        g, arcs = K.gather_points(goals, seg, tau)
        y = K.matvec2(inv, means + K.matvec2(lam_cov, g))
    return y, g, seg, arcs


def objective_packed(
    means: FloatArray,
    precisions: FloatArray,
    lambdas: FloatArray,
    y: FloatArray,
    goals: K.PackedGoals,
) -> FloatArray:
    """F_t at y (A, H), with dist(y, G) measured by a fresh projection."""
    _, _, d2 = K.project_euclidean(y, goals)
    return K.quad2(precisions, y - means) + lambdas * d2


def posterior_packed(cov: FloatArray, lambdas: FloatArray) -> FloatArray:
    """(Σ⁻¹ + λI)⁻¹ = (I + λΣ)⁻¹Σ, symmetrised, batched."""
    inv, _ = K.inv2(_identity_plus(lambdas, cov))
    p = inv @ cov
    return 0.5 * (p + np.swapaxes(p, -1, -2))


def _lambdas(trajectory: GaussianTrajectory, lambdas: ArrayLike) -> FloatArray:
    lam = np.asarray(lambdas, dtype=float)
    if lam.shape != (trajectory.horizon,):
        raise InputError(
            "lambdas", f"must have shape (H,) = ({trajectory.horizon},), got {lam.shape}"
        )
    if not np.isfinite(lam).all() or (lam < 0).any():
        i = int(np.flatnonzero(~np.isfinite(lam) | (lam < 0))[0])
        raise InputError("lambdas", f"must be finite and >= 0, got {lam[i]!r}", i)
    return lam


def _single(
    trajectory: GaussianTrajectory, goal: GoalPath, lambdas: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray, K.PackedGoals]:
    """Means, covariances and checked λ_t of one actor as a batch of one, with its goal."""
    lam = _lambdas(trajectory, lambdas)
    packed = K.PackedGoals.pack([goal])
    return trajectory.means[None], trajectory.covariances[None], lam[None], packed


def _solution(
    out: tuple[FloatArray, FloatArray, IntArray, FloatArray],
) -> WaypointSolution:
    y, g, seg, arcs = out
    return WaypointSolution(y[0], g[0], seg[0], arcs[0])


def solve_exact(
    trajectory: GaussianTrajectory, goal: GoalPath, lambdas: ArrayLike
) -> WaypointSolution:
    """Global minimiser of every F_t (see the module docstring)."""
    return _solution(exact_packed(*_single(trajectory, goal, lambdas)))


def solve_alternating(
    trajectory: GaussianTrajectory, goal: GoalPath, lambdas: ArrayLike, iterations: int = 10
) -> WaypointSolution:
    """The paper's alternating projection and closed form, ``iterations`` = M ≥ 1 steps."""
    batch = _single(trajectory, goal, lambdas)
    return _solution(alternating_packed(*batch, check_integer("iterations", iterations, low=1)))


def waypoint_objective(
    trajectory: GaussianTrajectory, goal: GoalPath, lambdas: ArrayLike, prefix: ArrayLike
) -> FloatArray:
    """F_t(y_t) for every waypoint, shape (H,)."""
    means, _, lam, packed = _single(trajectory, goal, lambdas)
    y = np.asarray(prefix, dtype=float)
    if y.shape != trajectory.means.shape:
        raise InputError("prefix", f"must have shape {trajectory.means.shape}, got {y.shape}")
    return objective_packed(means, trajectory.precisions[None], lam, y[None], packed)[0]


def posterior_covariances(trajectory: GaussianTrajectory, lambdas: ArrayLike) -> FloatArray:
    """Posterior covariances (Σ_t⁻¹ + λ_t I)⁻¹ of y_t, shape (H, 2, 2)."""
    lam = _lambdas(trajectory, lambdas)
    return posterior_packed(trajectory.covariances, lam)
