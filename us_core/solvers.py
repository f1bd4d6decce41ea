"""Per-waypoint solvers of F_t(y) = (y − μ_t)ᵀΣ_t⁻¹(y − μ_t) + λ_t·dist(y, G)² (CONTRACT §2).

For a fixed goal point g the minimiser is the product of two Gaussians,
y = (Σ⁻¹ + λI)⁻¹(Σ⁻¹μ + λg), computed here as (I + λΣ)⁻¹(μ + λΣg) so that no Σ⁻¹ is formed and
λ = 0 gives y = μ exactly.

- ``alternating`` (the paper's): y⁰ = μ; for m = 1..M, g^m = Π_G(y^{m−1}), then the closed form.
- ``exact``: min over y of the objective for fixed g equals (g − μ)ᵀ(Σ + I/λ)⁻¹(g − μ), so g_t is
  the Mahalanobis projection of μ_t under Σ_t + I/λ_t, then the closed form. The weight is scaled to
  (λΣ + I)⁻¹ (same minimiser), which stays finite at λ = 0, where it is the identity: g_t is then
  the Euclidean projection Π_G(μ_t) and y_t = μ_t.

Convergence of the alternating method (diagnostics only; the result stays y^M): the last step
‖y^M − y^{M−1}‖ of every waypoint (``steps``; 0 where λ_t = 0, since then y^m = μ_t for all m),
and :func:`continue_alternating`, which runs the same iteration on from y^M until a step is
below a tolerance (CONTRACT §2: at most 10⁵ steps, until a step is below 1e-12 m). A waypoint
whose continued iterate reaches the exact y_t had *not converged*; one whose iterate stays
away sits at *another stationary point* of F_t. The exact solver's ``steps`` are zeros: its
y_t is the global minimiser, a fixed point of the iteration (one more step returns it, up to
rounding), so there is no last step to measure.

Also here: F_t at a given prefix and the posterior covariances. The schedule λ_t is
:mod:`us_core.schedule`'s; the whole method in one call is :mod:`us_core.stitch`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from us_core import _kernels as K
from us_core._packed import FloatArray, IntArray
from us_core.errors import InputError
from us_core.inputs import LAMBDA_LIMIT, GaussianTrajectory, GoalPath
from us_core.validation import check_integer, check_number

__all__ = [
    "CONTINUE_STEPS",
    "CONTINUE_TOL",
    "METHODS",
    "Continuation",
    "WaypointSolution",
    "continue_alternating",
    "posterior_covariances",
    "solve_alternating",
    "solve_exact",
    "waypoint_objective",
]


#: Valid values of ``method``.
METHODS = ("alternating", "exact")
#: Most steps :func:`continue_alternating` takes per waypoint (CONTRACT §2: 10⁵).
CONTINUE_STEPS = 100_000
#: :func:`continue_alternating` stops a waypoint at a step shorter than this [m] (CONTRACT §2).
CONTINUE_TOL = 1e-12


@dataclass(frozen=True, eq=False)
class WaypointSolution:
    """Solved prefix y_t (H, 2) with its goal points g_t (H, 2), their segments and arcs (H,).

    ``steps`` (H,) is the last step ‖y^M − y^{M−1}‖ [m] of the alternating method (zeros for
    the exact solver, whose result is a fixed point of the iteration).
    """

    prefix: FloatArray
    goal_points: FloatArray
    segments: IntArray
    arcs: FloatArray
    steps: FloatArray


@dataclass(frozen=True, eq=False)
class Continuation:
    """The alternating iteration continued from a given prefix (:func:`continue_alternating`).

    Attributes
    ----------
    prefix : (H, 2)
        The iterate y where each waypoint stopped [m].
    goal_points : (H, 2)
        Its last goal point Π_G(y) before the final step.
    steps : (H,) int
        Steps taken per waypoint (at least 1, at most ``max_steps``).
    last_step : (H,)
        Length of the last step [m].
    stopped : (H,) bool
        Whether the last step was shorter than ``tol`` (else the waypoint hit ``max_steps``).
    """

    prefix: FloatArray
    goal_points: FloatArray
    steps: IntArray
    last_step: FloatArray
    stopped: NDArray[np.bool_]


def _identity_plus(lambdas: FloatArray, cov: FloatArray) -> FloatArray:
    m = lambdas[..., None, None] * cov
    m[..., 0, 0] += 1.0
    m[..., 1, 1] += 1.0
    return m


def identity_plus_inverse(lambdas: FloatArray, cov: FloatArray) -> FloatArray:
    """(I + λΣ)⁻¹, batched.

    The matrix of :func:`closed_form`, the exact solver's weight and the posterior's factor
    (one computation for all three in :mod:`us_core.stitch`).
    """
    inv, _ = K.inv2(_identity_plus(lambdas, cov))
    return inv


def closed_form(
    means: FloatArray,
    cov: FloatArray,
    lambdas: FloatArray,
    goal_points: FloatArray,
    inv: FloatArray | None = None,
) -> FloatArray:
    """Y = (I + λΣ)⁻¹(μ + λΣg) = (Σ⁻¹ + λI)⁻¹(Σ⁻¹μ + λg), batched over leading axes.

    ``inv``: (I + λΣ)⁻¹ when the caller has it (:func:`identity_plus_inverse`).
    """
    if inv is None:
        inv = identity_plus_inverse(lambdas, cov)
    rhs = means + lambdas[..., None] * K.matvec2(cov, goal_points)
    return K.matvec2(inv, rhs)


def exact_packed(
    means: FloatArray,
    cov: FloatArray,
    lambdas: FloatArray,
    goals: K.PackedGoals,
    inv: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, IntArray, FloatArray, FloatArray]:
    """Batched exact solver: y, g (A, H, 2), segments, arcs and steps (zeros) (A, H).

    ``inv``: (I + λΣ)⁻¹ when the caller has it (:func:`identity_plus_inverse`).
    """
    weights = identity_plus_inverse(lambdas, cov) if inv is None else inv
    seg, tau, _ = K.project_mahalanobis(means, weights, goals)
    g, arcs = K.gather_points(goals, seg, tau)
    y = closed_form(means, cov, lambdas, g, weights)
    return y, g, seg, arcs, np.zeros(lambdas.shape)


def _step_lengths(y: FloatArray, prev: FloatArray, lambdas: FloatArray) -> FloatArray:
    """‖y − prev‖ per waypoint, exactly 0 where λ_t = 0."""
    d = y - prev
    return np.where(lambdas == 0.0, 0.0, np.hypot(d[..., 0], d[..., 1]))


def alternating_packed(
    means: FloatArray,
    cov: FloatArray,
    lambdas: FloatArray,
    goals: K.PackedGoals,
    iterations: int,
    inv: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, IntArray, FloatArray, FloatArray]:
    """Batched alternating solver, the paper's M steps from y⁰ = μ; also the last steps (A, H).

    ``inv``: (I + λΣ)⁻¹ when the caller has it (:func:`identity_plus_inverse`).
    """
    if inv is None:
        inv = identity_plus_inverse(lambdas, cov)
    lam_cov = lambdas[..., None, None] * cov
    y = prev = means
    for _ in range(iterations):
        seg, tau, _ = K.project_euclidean(y, goals)
        g, arcs = K.gather_points(goals, seg, tau)
        prev = y
        y = K.matvec2(inv, means + K.matvec2(lam_cov, g))
    return y, g, seg, arcs, _step_lengths(y, prev, lambdas)


def continue_packed(
    means: FloatArray,
    cov: FloatArray,
    lambdas: FloatArray,
    start: FloatArray,
    goals: K.PackedGoals,
    max_steps: int,
    tol: float,
) -> tuple[FloatArray, FloatArray, IntArray, FloatArray]:
    """The alternating iteration from ``start`` (1, H, 2): y, g, steps taken, last step.

    Only the waypoints still moving are iterated (the active set shrinks as they stop), so the
    cost is that of the slowest waypoints, not H times it. The compiled twin runs one loop per
    waypoint with the same arithmetic.
    """
    if K.USE_NUMBA and K._NB is not None:
        return K._NB.continue_alternating(means, cov, lambdas, start, goals, max_steps, tol)
    inv, _ = K.inv2(_identity_plus(lambdas, cov))
    lam_cov = lambdas[..., None, None] * cov
    y = np.array(start, dtype=np.float64)
    g = np.zeros_like(y)
    h = y.shape[1]
    count = np.zeros((1, h), dtype=np.int64)
    last = np.zeros((1, h))
    active = np.arange(h)
    for _ in range(max_steps):
        ya = y[:, active]
        seg, tau, _ = K.project_euclidean(ya, goals)
        ga = K.points_on(goals, seg, tau)
        yn = K.matvec2(inv[:, active], means[:, active] + K.matvec2(lam_cov[:, active], ga))
        step = _step_lengths(yn, ya, lambdas[:, active])
        y[:, active] = yn
        g[:, active] = ga
        last[:, active] = step
        count[:, active] += 1
        active = active[step[0] >= tol]
        if active.size == 0:
            break
    return y, g, count, last


def objective_packed(
    means: FloatArray,
    precisions: FloatArray,
    lambdas: FloatArray,
    y: FloatArray,
    goals: K.PackedGoals,
    d2: FloatArray | None = None,
) -> FloatArray:
    """F_t at y (A, H), with dist(y, G) measured by a fresh projection.

    ``d2``: the squared distances of that projection (:func:`us_core._kernels.project_euclidean`
    of ``y``) when the caller has them.
    """
    if d2 is None:
        _, _, d2 = K.project_euclidean(y, goals)
    return K.quad2(precisions, y - means) + lambdas * d2


def posterior_packed(
    cov: FloatArray, lambdas: FloatArray, inv: FloatArray | None = None
) -> FloatArray:
    """(Σ⁻¹ + λI)⁻¹ = (I + λΣ)⁻¹Σ, symmetrised, batched (``inv``: (I + λΣ)⁻¹ if known)."""
    if inv is None:
        inv = identity_plus_inverse(lambdas, cov)
    p = inv @ cov
    return 0.5 * (p + np.swapaxes(p, -1, -2))


def _lambdas(trajectory: GaussianTrajectory, lambdas: ArrayLike) -> FloatArray:
    lam = np.asarray(lambdas, dtype=float)
    if lam.shape != (trajectory.horizon,):
        raise InputError(
            "lambdas", f"must have shape (H,) = ({trajectory.horizon},), got {lam.shape}"
        )
    bad = ~np.isfinite(lam) | (lam < 0) | (lam > LAMBDA_LIMIT)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError("lambdas", f"must be in [0, {LAMBDA_LIMIT:g}] [1/m²], got {lam[i]!r}", i)
    return lam


def _single(
    trajectory: GaussianTrajectory, goal: GoalPath, lambdas: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray, K.PackedGoals]:
    """Means, covariances and checked λ_t of one actor as a batch of one, with its goal."""
    lam = _lambdas(trajectory, lambdas)
    packed = K.PackedGoals.pack([goal])
    return trajectory.means[None], trajectory.covariances[None], lam[None], packed


def _solution(
    out: tuple[FloatArray, FloatArray, IntArray, FloatArray, FloatArray],
) -> WaypointSolution:
    y, g, seg, arcs, steps = out
    return WaypointSolution(y[0], g[0], seg[0], arcs[0], steps[0])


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


def continue_alternating(
    trajectory: GaussianTrajectory,
    goal: GoalPath,
    lambdas: ArrayLike,
    start: ArrayLike,
    *,
    max_steps: int = CONTINUE_STEPS,
    tol: float = CONTINUE_TOL,
) -> Continuation:
    """Continue the alternating iteration from ``start`` until each waypoint stops moving.

    Each waypoint runs g = Π_G(y), y ← (Σ_t⁻¹ + λ_t I)⁻¹(Σ_t⁻¹μ_t + λ_t g) (the iteration of
    :func:`solve_alternating`, with the same arithmetic) until a step is shorter than ``tol``
    or ``max_steps`` steps are taken. The defaults are CONTRACT §2's convergence test: started
    from the alternating result y^M, a waypoint that reaches the exact y_t within 1 mm had not
    converged; one that stops elsewhere sits at another stationary point of F_t. Vectorised
    over the waypoints (a compiled loop per waypoint with numba).

    Parameters
    ----------
    trajectory : GaussianTrajectory
    goal : GoalPath
    lambdas : array_like, shape (H,)
        λ_t [1/m²], e.g. ``StitchResult.lambdas``.
    start : array_like, shape (H, 2)
        The iterate to continue from [m], e.g. ``StitchResult.prefix`` of the alternating
        method.
    max_steps : int
        Most steps per waypoint, ≥ 1.
    tol : float
        A waypoint stops after a step shorter than this [m], ≥ 0.

    Returns
    -------
    Continuation

    Examples
    --------
    >>> import numpy as np
    >>> from us_core import GaussianTrajectory, GoalPath
    >>> traj = GaussianTrajectory([[1.0, 2.0]], [np.eye(2)])
    >>> c = continue_alternating(traj, GoalPath([[0, 0], [5, 0]]), [1.0], [[1.0, 1.0]])
    >>> c.prefix.round(6).tolist(), bool(c.stopped[0])
    ([[1.0, 1.0]], True)
    """
    means, cov, lam, packed = _single(trajectory, goal, lambdas)
    y0 = np.asarray(start, dtype=float)
    if y0.shape != trajectory.means.shape:
        raise InputError("start", f"must have shape {trajectory.means.shape}, got {y0.shape}")
    if not np.isfinite(y0).all():
        raise InputError("start", "contains NaN or inf; valid: finite coordinates [m]")
    max_steps = check_integer("max_steps", max_steps, low=1)
    tol = check_number("tol", tol, low=0.0)
    y, g, count, last = continue_packed(means, cov, lam, y0[None], packed, max_steps, tol)
    return Continuation(y[0], g[0], count[0], last[0], last[0] < tol)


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
