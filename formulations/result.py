"""The typed, frozen result of the joint program, which can audit itself (CONTRACT §3).

:class:`JointResult` carries the arrays, the status as a :class:`Status` Enum, the objective J
recomputed from the returned arrays, the back-end, iterations and times;
:meth:`JointResult.residuals` recomputes, from the returned arrays alone, the constraint
violations, the objective and the turn radius measured as CONTRACT §3 says.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from formulations import build, turning

if TYPE_CHECKING:
    from formulations.problem import JointProblem

__all__ = ["JointResult", "Residuals", "Status"]

FloatArray = NDArray[np.float64]


class Status(enum.Enum):
    """Outcome of a joint solve; each back-end maps its own codes here explicitly.

    ``OPTIMAL`` and ``OPTIMAL_INACCURATE`` carry a solution; ``MAX_ITERATIONS`` and
    ``TIME_LIMIT`` carry the best iterate found (a feasible point of the last accepted solve);
    ``INFEASIBLE`` and ``SOLVER_ERROR`` carry NaN arrays, never a silent path.
    """

    OPTIMAL = "optimal"
    OPTIMAL_INACCURATE = "optimal_inaccurate"
    INFEASIBLE = "infeasible"
    MAX_ITERATIONS = "max_iterations"
    TIME_LIMIT = "time_limit"
    SOLVER_ERROR = "solver_error"

    @property
    def has_solution(self) -> bool:
        """True when the arrays hold a solution (optimal, inaccurate or an iteration cap)."""
        return self in (
            Status.OPTIMAL,
            Status.OPTIMAL_INACCURATE,
            Status.MAX_ITERATIONS,
            Status.TIME_LIMIT,
        )

    @property
    def ok(self) -> bool:
        """True for ``OPTIMAL`` only."""
        return self is Status.OPTIMAL


@dataclass(frozen=True)
class Residuals:
    """Audit of a :class:`JointResult`, recomputed from its arrays.

    Attributes
    ----------
    objective : float
        J recomputed from ``prefix`` and ``goal_points``.
    objective_error : float
        |J recomputed − ``result.objective``| / max(1, |J|).
    tau_bounds : float
        Largest violation of 0 ≤ τ_t ≤ 1.
    goal_points : float
        Largest distance [m] between g_t and a_k + τ_t(b_k − a_k) on its segment k_t.
    assignment_gap : float
        J − J with every g_t replaced by the projection Π_G(y_t), ≥ 0 up to rounding; 0 when the
        assignment is stationary (no segment change can lower J for this prefix).
    max_curvature : float
        Largest curvature [1/m] measured as CONTRACT §3 says (0 for a straight prefix).
    min_turn_radius : float
        1 / ``max_curvature`` [m] (inf when straight).
    turn_radius : float
        Relative excess max(0, κ_max·R − 1) over the requested turn radius R (0 without R).
    plugins : float
        Largest violation of the plug-in constraints at the solution (0 without plug-ins).
    """

    objective: float
    objective_error: float
    tau_bounds: float
    goal_points: float
    assignment_gap: float
    max_curvature: float
    min_turn_radius: float
    turn_radius: float
    plugins: float

    def max_violation(self) -> float:
        """Largest constraint violation: τ bounds, goal points, turn radius, plug-ins."""
        return max(self.tau_bounds, self.goal_points, self.turn_radius, self.plugins)


@dataclass(frozen=True, eq=False)
class JointResult:
    """The joint program's solution for one actor.

    Attributes
    ----------
    prefix : (H, 2)
        Stitched waypoints y_t [m] (NaN when ``status`` has no solution).
    goal_points : (H, 2)
        Goal points g_t = a_k + τ_t(b_k − a_k) on the assigned segments.
    segments : (H,) int
        Assigned segment k_t of each goal point.
    taus : (H,)
        Position τ_t ∈ [0, 1] on the segment.
    objective : float
        J recomputed from ``prefix`` and ``goal_points`` (NaN without a solution).
    status : Status
    backend : str
    iterations : int
        Solve → reassign rounds (one solve each).
    solver_iterations : int
        Total iterations reported by the solver over all rounds.
    setup_time, solve_time : float
        Wall time [s] of setup (problem building, solver setup, compilation) and of the solves.
    path : (N, 2)
        Prefix, the ``us_core`` extension and the rest of G (NaN without a solution).
    lambdas : (H,)
        λ_t of the paper's schedule.
    breakaway : int
        T of the paper's method.
    history : tuple of float
        J after each accepted round, non-increasing.
    message : str
        What the back-end said, why the loop stopped.
    extras : mapping
        Back-end specific figures (e.g. ``"lower_bound"`` and ``"gap"`` of the global back-end,
        ``"qp_objective"`` of the turn-radius NLP, ``"plugin_cost"`` of cvxpy).
    """

    prefix: FloatArray
    goal_points: FloatArray
    segments: NDArray[np.int64]
    taus: FloatArray
    objective: float
    status: Status
    backend: str
    iterations: int
    solver_iterations: int
    setup_time: float
    solve_time: float
    path: FloatArray
    lambdas: FloatArray
    breakaway: int
    history: tuple[float, ...] = ()
    message: str = ""
    extras: Mapping[str, Any] = field(default_factory=dict)
    problem: JointProblem | None = field(default=None, repr=False)

    @property
    def arcs(self) -> FloatArray:
        """Arc length σ_t [m] of each goal point on G (needs ``problem``)."""
        if self.problem is None:
            raise ValueError("arcs need the result's problem")
        g = self.problem.goal
        return np.asarray(g.arcs[self.segments] + self.taus * g.lengths[self.segments])

    def residuals(self) -> Residuals:
        """Recompute objective, constraint violations and turn radius from the arrays."""
        p = self.problem
        if p is None:
            raise ValueError("residuals() needs the result's problem")
        if not self.status.has_solution:
            nan = math.nan
            return Residuals(nan, nan, nan, nan, nan, nan, nan, nan, nan)
        origin = p.origin
        y = self.prefix - origin
        g = self.goal_points - origin
        anchor = p.anchor_local
        j = build.objective(
            y, g, p.means, p.precisions, p.lambdas, smoothness=p.smoothness, anchor=anchor
        )
        seg = self.segments
        goal = p.goal
        on_seg = goal.starts[seg] - origin + self.taus[:, None] * goal.vectors[seg]
        proj = p.reassign(self.prefix)
        j_proj = build.objective(
            y,
            proj.points - origin,
            p.means,
            p.precisions,
            p.lambdas,
            smoothness=p.smoothness,
            anchor=anchor,
        )
        chain = self.prefix if p.anchor is None else np.vstack((p.anchor, self.prefix))
        kappa = turning.max_curvature(chain)
        excess = 0.0 if p.turn_radius is None else max(0.0, kappa * p.turn_radius - 1.0)
        return Residuals(
            objective=j,
            objective_error=abs(j - self.objective) / max(1.0, abs(j)),
            tau_bounds=float(np.maximum(np.maximum(-self.taus, self.taus - 1.0), 0.0).max()),
            goal_points=float(np.hypot(*(g - on_seg).T).max()),
            assignment_gap=j - j_proj,
            max_curvature=kappa,
            min_turn_radius=math.inf if kappa == 0 else 1.0 / kappa,
            turn_radius=excess,
            plugins=float(self.extras.get("plugin_violation", 0.0)),
        )
