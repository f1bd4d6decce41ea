"""Uncertainty-aware stitching of learned short-term trajectories with lane paths.

The paper's method (Yalamanchi et al., IEEE IV 2020), exact to ``CONTRACT.md`` §1–2:
compatibility scores and breakaway, the λ_t schedule, the alternating and exact per-waypoint
solvers (with the alternating method's convergence: ``StitchResult.steps`` and
:func:`continue_alternating`), the extension along the lane and the full path. The submodules
(``geometry``, ``compatibility``, ``schedule``, ``solvers``, ``extension``, ``tracking``) hold
each concept's functions; ``us_core.extension.extension`` gives the extension samples alone.
Scalar checks are in ``us_core.validation``, the batched kernels in the private ``_packed``,
``_kernels`` and ``_numba``. The joint program (``formulations``) and the evaluation
(``compare``) build on this package; it imports neither.

Examples
--------
>>> import numpy as np
>>> from us_core import ActorShape, GaussianTrajectory, GoalPath, stitch
>>> t = np.arange(1, 61) * 0.1
>>> traj = GaussianTrajectory(np.c_[10 * t, np.zeros(60)], np.tile(np.eye(2), (60, 1, 1)))
>>> stitch(traj, GoalPath([[0, 1], [100, 1]]), shape=ActorShape(4.5, 1.9)).breakaway
60
"""

from us_core import _kernels
from us_core.compatibility import breakaway, compatibility_scores, footprints
from us_core.errors import InputError, StitchError
from us_core.extension import full_path
from us_core.inputs import ActorShape, GaussianTrajectory, GoalPath, StitchParams
from us_core.schedule import lambda_schedule
from us_core.solvers import (
    METHODS,
    Continuation,
    continue_alternating,
    posterior_covariances,
    solve_alternating,
    solve_exact,
    waypoint_objective,
)
from us_core.stitch import StitchResult, stitch, stitch_batch


def compiled_kernels() -> bool:
    """Whether us_core runs its compiled (numba) kernels now.

    True when numba is installed (the ``fast`` extra) and the switch is on: it is off with
    ``US_CORE_DISABLE_NUMBA=1`` in the environment. Packages built on us_core follow it, so that
    one switch chooses compiled or numpy arithmetic everywhere.
    """
    return bool(_kernels.USE_NUMBA and _kernels._NB is not None)


__all__ = [
    "METHODS",
    "ActorShape",
    "Continuation",
    "GaussianTrajectory",
    "GoalPath",
    "InputError",
    "StitchError",
    "StitchParams",
    "StitchResult",
    "breakaway",
    "compatibility_scores",
    "compiled_kernels",
    "continue_alternating",
    "footprints",
    "full_path",
    "lambda_schedule",
    "posterior_covariances",
    "solve_alternating",
    "solve_exact",
    "stitch",
    "stitch_batch",
    "waypoint_objective",
]
