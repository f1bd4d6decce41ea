"""The joint program: the whole stitched prefix as one problem (CONTRACT §3).

J = Σ_t [(y_t − μ_t)ᵀΣ_t⁻¹(y_t − μ_t) + λ_t‖y_t − g_t‖²] + w·Σ‖y_{t−1} − 2y_t + y_{t+1}‖²,

λ_t from the paper's schedule (``us_core``), optionally y_0 (the actor's current position) fixed
at the head of the smoothness chain, and g_t = a_k + τ_t(b_k − a_k), τ_t ∈ [0, 1], on an assigned
segment k_t of the goal path. With the assignment fixed, J is a convex QP in (y, τ). Every
back-end starts from the exact per-waypoint assignment of ``us_core`` and alternates solve →
reassign (each g_t to its best segment for the new y) until the assignment stops changing,
never increasing J. An optional hard turn radius R limits the prefix's turning (checked as
:mod:`formulations.turning` says). With ``monotone=True`` the goal points advance along G
(σ(g_1) ≤ … ≤ σ(g_H), after σ(Π_G(y_0)) when anchored): the loop starts from the exact
monotone optimum without smoothness (:mod:`formulations.monotone`), the QP gets the linear
order rows of :func:`formulations.build.order_bounds`, and the reassignment is the dynamic
program that picks the best goal points in order.

Back-ends (:func:`available_backends`, capability flags in :mod:`formulations.registry`):

- ``"osqp"``: the sparse QP straight into OSQP, set up once, warm re-solves
  (:class:`formulations.osqp_.OsqpJointSolver`);
- ``"casadi"``: ``qpsol`` with the osqp plugin, and the turn radius as an IPOPT NLP started
  from the same frame's QP solution;
- ``"cvxpy"``: a DPP-parameterised problem compiled once, with user plug-ins
  (:mod:`formulations.cvxpy_` documents the plug-in interface);
- ``"global"``: the optimum over every goal assignment with a certificate: branch and bound
  (the default without plug-ins; needs osqp only), or the assignment as binary variables
  (SCIP's MIQP, ``solver="scip"`` and plug-ins; needs cvxpy and pyscipopt).

- ``"banded"``: the QP solved exactly by a banded Cholesky and an active set, the whole
  reassignment loop one compiled call with numba (:mod:`formulations.banded`).

With a turn radius, ``"osqp"``, ``"cvxpy"`` and ``"banded"`` run the convex mode of
:mod:`formulations.turn_convex` after their R-free loop (linearised heading rows in a trust
region, each accepted iterate checked; on cvxpy beside the plug-ins).

Examples
--------
>>> import numpy as np
>>> from us_core import GaussianTrajectory, GoalPath
>>> t = np.arange(1, 61) * 0.1
>>> traj = GaussianTrajectory(np.c_[10 * t, 0.2 * t**2], np.tile(np.eye(2), (60, 1, 1)))
>>> res = solve_joint(traj, GoalPath([[0, 0], [100, 0]]), smoothness=1.0)
>>> res.status.name, res.backend, res.prefix.shape
('OPTIMAL', 'osqp', (60, 2))
>>> bool(res.residuals().max_violation() < 1e-6)
True
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from numpy.typing import ArrayLike

from formulations import options as opt
from formulations import registry
from formulations.batch import solve_joint_batch
from formulations.problem import JointProblem, prepare
from formulations.registry import BackendUnavailableError, available_backends
from formulations.result import JointResult, Residuals, Status, with_setup_time
from us_core import ActorShape, GaussianTrajectory, GoalPath, InputError, StitchParams
from us_core.validation import check_bool

__all__ = [
    "BackendUnavailableError",
    "JointProblem",
    "JointResult",
    "Residuals",
    "Status",
    "available_backends",
    "solve_joint",
    "solve_joint_batch",
]


def _check_plugins(plugins: Any) -> tuple[Callable[..., Any], ...]:
    if plugins is None:
        return ()
    if callable(plugins):
        plugins = (plugins,)
    if not isinstance(plugins, Sequence) or isinstance(plugins, str):
        raise InputError(
            "plugins", f"must be a sequence of callables, got {type(plugins).__name__}"
        )
    for i, p in enumerate(plugins):
        if not callable(p):
            raise InputError("plugins", f"must be callable, got {type(p).__name__}", i)
    return tuple(plugins)


def solve_joint(
    trajectory: GaussianTrajectory,
    goal: GoalPath,
    polygons: ArrayLike | None = None,
    *,
    shape: ActorShape | None = None,
    params: StitchParams | None = None,
    smoothness: float = 0.0,
    turn_radius: float | None = None,
    anchor: ArrayLike | None = None,
    backend: str = "osqp",
    plugins: Sequence[Callable[..., Any]] = (),
    monotone: bool = False,
    **options: Any,
) -> JointResult:
    """Solve the joint program for one actor.

    Parameters
    ----------
    trajectory : GaussianTrajectory
    goal : GoalPath
    polygons : array_like (H, V, 2), optional
        Footprints for the compatibility scores (as ``us_core.stitch``).
    shape : ActorShape, optional
        A rectangle footprint instead of ``polygons``.
    params : StitchParams, optional
        The paper's parameters (schedule λ_t, extension); the paper's defaults when omitted.
    smoothness : float
        0 ≤ w ≤ 1e8 (``options.SMOOTHNESS_LIMIT``: past it J loses its digits to rounding),
        weight of the second differences [1/m²].
    turn_radius : float, optional
        R > 0 [m], hard; back-ends with the ``turn_radius`` capability: ``"casadi"`` (an
        IPOPT NLP), ``"osqp"``, ``"cvxpy"`` and ``"banded"`` (convex steps,
        :mod:`formulations.turn_convex`).
    anchor : (2,), optional
        y_0, the actor's current position, fixed at the head of the smoothness chain and of the
        turn-radius check; also the centre of the local frame.
    backend : {"osqp", "casadi", "cvxpy", "global", "banded"}
    plugins : sequence of callables
        User constraints and cost terms (back-ends with the ``plugins`` capability; see
        :mod:`formulations.cvxpy_`).
    monotone : bool
        Monotone progress: the goal points advance along G, σ(g_1) ≤ … ≤ σ(g_H), after
        σ(Π_G(y_0)) when anchored. The loop then starts from the exact monotone optimum
        without smoothness (:mod:`formulations.monotone`; with ``smoothness=0`` and no turn
        radius that is the answer, which the back-end's QP confirms) and every reassignment
        keeps the order.
    **options
        Back-end options (``max_rounds`` for all; see each back-end's ``OPTIONS``). An unknown
        option is an :class:`~us_core.InputError` naming it.

    Returns
    -------
    JointResult
        ``setup_time`` includes the exact per-waypoint start (``us_core.stitch``). The result
        is audited from its own arrays: one that violates a constraint beyond tolerance (τ
        bounds, goal points, turn radius, plug-ins) has status ``CONSTRAINT_VIOLATION``, never
        a solution status, whatever the solver said.

    Raises
    ------
    InputError
        Bad input: as ``us_core.stitch``, plus ``smoothness`` < 0, ``turn_radius`` ≤ 0,
        ``monotone`` not a bool, an unknown back-end or option, a capability the back-end
        lacks.
    BackendUnavailableError
        The back-end's package is not installed; the message lists the installed back-ends.
    """
    start = time.perf_counter()
    spec = registry.get(backend)
    plugs = _check_plugins(plugins)
    ordered = check_bool("monotone", monotone)
    registry.require(spec, "monotone", ordered)
    registry.require(spec, "turn_radius", turn_radius is not None)
    registry.require(spec, "plugins", bool(plugs))
    module = registry.load(backend)
    parsed = opt.parse(backend, options, module.OPTIONS)
    problem = prepare(
        trajectory,
        goal,
        polygons,
        shape=shape,
        params=params,
        smoothness=smoothness,
        turn_radius=turn_radius,
        anchor=anchor,
        plugins=plugs,
        monotone=ordered,
    )
    prep_time = time.perf_counter() - start
    result: JointResult = module.solve(problem, parsed)
    return with_setup_time(result, prep_time)
