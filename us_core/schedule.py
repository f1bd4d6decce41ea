"""The weight schedule λ_t of the goal term (CONTRACT §2).

λ_t = λ0 for t ≤ T, and λ_t = λ0 + ‖Σ_t⁻¹(μ_t − Π_G(μ_t))‖ / (c·f(t)) for t > T. With the default
f(t) = 1/(t − T) the weight grows linearly after the breakaway:
λ_t = λ0 + (t − T)·‖Σ_t⁻¹(μ_t − Π_G(μ_t))‖ / c.

T comes from :mod:`us_core.compatibility`; the solvers that weigh the goal term with λ_t are
:mod:`us_core.solvers`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from us_core import _kernels as K
from us_core._packed import FloatArray
from us_core.errors import InputError
from us_core.inputs import LAMBDA_LIMIT, GaussianTrajectory, GoalPath, StitchParams
from us_core.validation import check_integer

__all__ = ["lambda_schedule"]


def pull_norms_packed(
    means: FloatArray, precisions: FloatArray, goals: K.PackedGoals
) -> FloatArray:
    """‖Σ_t⁻¹(μ_t − Π_G(μ_t))‖ for means and precisions (A, H, ...); shape (A, H)."""
    seg, tau, _ = K.project_euclidean(means, goals)
    g = K.points_on(goals, seg, tau)
    pull = K.matvec2(precisions, means - g)
    return np.hypot(pull[..., 0], pull[..., 1])


def lambdas_packed(
    means: FloatArray,
    precisions: FloatArray,
    goals: K.PackedGoals,
    breakaways: NDArray[np.int64],
    params: StitchParams,
) -> FloatArray:
    """Batched schedule (A, H) for means and precisions (A, H, ...) and breakaways (A,)."""
    return schedule_from_pulls(pull_norms_packed(means, precisions, goals), breakaways, params)


def schedule_from_pulls(
    norm: FloatArray, breakaways: NDArray[np.int64], params: StitchParams
) -> FloatArray:
    """λ (A, H) from the pull norms (A, H) and the breakaways (A,)."""
    a, h = norm.shape
    if params.decay is None:
        # (t − T)·norm/c after T, by broadcasting (1, H) against (A, 1): the same floats.
        step = np.arange(1, h + 1, dtype=np.int64)[None, :] - breakaways[:, None]
        pull = step * norm
        pull /= params.c
        return params.lambda0 + np.where(step > 0, pull, 0.0)
    t = np.broadcast_to(np.arange(1, h + 1, dtype=np.int64)[None, :], (a, h))
    big_t = np.broadcast_to(breakaways[:, None], (a, h))
    after = t > big_t
    lam = np.full((a, h), params.lambda0)
    if after.any():
        f = np.asarray(params.decay(t[after], big_t[after]), dtype=float)
        if f.shape != (int(after.sum()),) or not np.isfinite(f).all() or (f <= 0).any():
            raise InputError(
                "decay",
                f"f(t, T) must return one finite value > 0 per waypoint t > T "
                f"({int(after.sum())} of them), got shape {f.shape} with min "
                f"{np.min(f) if f.size else 'n/a'}",
            )
        lam[after] += norm[after] / (params.c * f)
        if not (lam <= LAMBDA_LIMIT).all():
            big = float(lam[~(lam <= LAMBDA_LIMIT)][0])
            raise InputError(
                "decay",
                f"f(t, T) gives λ_t = {big:.3g} [1/m²]; valid: at most {LAMBDA_LIMIT:g} "
                "(f too small for the pull λ0 + ‖Σ⁻¹(μ − Π_G(μ))‖/(c·f))",
            )
    return lam


def lambda_schedule(
    trajectory: GaussianTrajectory,
    goal: GoalPath,
    breakaway: int,
    params: StitchParams | None = None,
) -> FloatArray:
    """λ_t for every waypoint, shape (H,) [1/m²].

    Parameters
    ----------
    trajectory : GaussianTrajectory
    goal : GoalPath
    breakaway : int
        T in 0..H.
    params : StitchParams, optional
        ``lambda0``, ``c`` and ``decay``: f(t, T) is called with two int arrays of equal
        length, the waypoint numbers t > T and the breakaway T, and must return values > 0.

    Examples
    --------
    >>> import numpy as np
    >>> from us_core import GaussianTrajectory, GoalPath
    >>> traj = GaussianTrajectory([[0, 1.0], [1, 2.0]], np.tile(np.eye(2), (2, 1, 1)))
    >>> lambda_schedule(traj, GoalPath([[-5, 0], [5, 0]]), 1).tolist()
    [0.55, 2.55]
    """
    params = StitchParams() if params is None else params
    h = trajectory.horizon
    breakaway = check_integer("breakaway", breakaway, low=0)
    if breakaway > h:
        raise InputError("breakaway", f"must be in 0..H = 0..{h}, got {breakaway}")
    return lambdas_packed(
        trajectory.means[None],
        trajectory.precisions[None],
        K.PackedGoals.pack([goal]),
        np.array([breakaway], dtype=np.int64),
        params,
    )[0]
