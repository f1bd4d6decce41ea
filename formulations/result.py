"""The typed, frozen result of the joint program, which can audit itself (CONTRACT §3).

:class:`JointResult` carries the arrays, the status, J recomputed from the arrays and the
back-end's own objective; :meth:`JointResult.residuals` recomputes every constraint from the
arrays alone, and :func:`audited` gives a result that violates one a non-solution status.
"""

from __future__ import annotations

import enum
import math
import signal
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from formulations import caching, turning

if TYPE_CHECKING:
    from formulations.problem import JointProblem

__all__ = [
    "FEASIBILITY_TOL",
    "GLOBAL",
    "TURN_RADIUS_TOL",
    "Certificate",
    "JointResult",
    "Residuals",
    "Status",
    "audited",
    "check_certificate",
    "result_from",
    "with_setup_time",
]

FloatArray = NDArray[np.float64]

#: Largest violation of the τ bounds, of the goal points' segments [m], of the monotone order [m]
#: and of the plug-in constraints (in their own units) that a solution may carry.
FEASIBILITY_TOL = 1e-6
#: Largest relative excess κ_max·R − 1 of the turn-radius check (CONTRACT §3: within 1 %).
TURN_RADIUS_TOL = 1e-2
# The tolerance of each constraint residual.
_TOLERANCES = {
    "tau_bounds": FEASIBILITY_TOL,
    "goal_points": FEASIBILITY_TOL,
    "order": FEASIBILITY_TOL,
    "turn_radius": TURN_RADIUS_TOL,
    "plugins": FEASIBILITY_TOL,
}


def _over(values: Mapping[str, float]) -> dict[str, float]:
    """The residuals above their tolerance (a NaN one counts as above)."""
    return {k: v for k, v in values.items() if not v <= _TOLERANCES[k]}


class Status(enum.Enum):
    """Outcome of a joint solve; each back-end maps its own codes here explicitly.

    ``OPTIMAL`` and ``OPTIMAL_INACCURATE`` carry a solution; ``MAX_ITERATIONS`` and
    ``TIME_LIMIT`` carry the best iterate found (a feasible point of the last accepted solve).
    ``CONSTRAINT_VIOLATION`` is what a back-end returned when its arrays, audited, violate a
    constraint beyond tolerance: the arrays are kept for inspection but the path is NaN (there
    is nothing to track). ``INFEASIBLE`` says the program has no feasible point (proven: no
    assignment at all admits the constraints); ``NO_FEASIBLE_ASSIGNMENT`` says only that none
    of the assignments tried admits them (the program may still be feasible). These and
    ``SOLVER_ERROR`` carry NaN arrays, never a silent path.
    """

    OPTIMAL = "optimal"
    OPTIMAL_INACCURATE = "optimal_inaccurate"
    INFEASIBLE = "infeasible"
    MAX_ITERATIONS = "max_iterations"
    TIME_LIMIT = "time_limit"
    CONSTRAINT_VIOLATION = "constraint_violation"
    NO_FEASIBLE_ASSIGNMENT = "no_feasible_assignment"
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
        J recomputed from ``prefix`` and ``goal_points`` (the formula of CONTRACT §3).
    objective_error : float
        |J recomputed − the back-end's own objective| / max(1, |J|): OSQP's ``obj_val``,
        IPOPT's ``f``, cvxpy's ``problem.value`` (less the plug-in costs), each mapped to the
        same constant (``result.solver_objective``); NaN where the back-end reports none.
    tau_bounds : float
        Largest violation of 0 ≤ τ_t ≤ 1.
    goal_points : float
        Largest distance [m] between g_t and a_k + τ_t(b_k − a_k) on its segment k_t.
    order : float
        With monotone progress, the largest step back [m] of the arcs σ(g_t) along G (from
        σ(Π_G(y_0)) where anchored); 0 without.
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
        Largest violation of the plug-in constraints, re-evaluated at the returned arrays (0
        without plug-ins).
    """

    objective: float
    objective_error: float
    tau_bounds: float
    goal_points: float
    order: float
    assignment_gap: float
    max_curvature: float
    min_turn_radius: float
    turn_radius: float
    plugins: float

    def max_violation(self) -> float:
        """Largest constraint violation: τ bounds, goal points, order, turn radius, plug-ins."""
        return max(self.tau_bounds, self.goal_points, self.order, self.turn_radius, self.plugins)

    def violations(self) -> dict[str, float]:
        """The constraints violated beyond tolerance, name → residual (empty when feasible).

        τ bounds, goal points, order and plug-ins against :data:`FEASIBILITY_TOL`, the turn
        radius against :data:`TURN_RADIUS_TOL`; a NaN residual counts as violated.
        """
        return _over({k: getattr(self, k) for k in _TOLERANCES})


#: The candidate set of a certificate over every goal assignment (CONTRACT §3: only such a
#: certificate is called global).
GLOBAL = "all segments"


@dataclass(frozen=True)
class Certificate:
    """A proven lower bound on J over a candidate set of goal assignments, checked against J.

    Attributes
    ----------
    lower_bound : float
        A lower bound on J (plus any plug-in costs) over every assignment of the candidate set.
    objective : float
        The J (plus plug-in costs) it was checked against: the result's.
    gap : float
        (objective − lower_bound) / objective, 0 when both are 0: the proven relative gap of
        the result.
    candidate_set : str
        ``"all segments"`` (:data:`GLOBAL`) or ``"window ±k"`` (k segments either side of an
        assignment).
    nodes : int
        Nodes of the search (branch and bound, or SCIP's), 0 for a closed form.
    time : float
        Wall time of the certificate [s].
    proven : bool
        The bound passed :func:`check_certificate` (it is not above a feasible J beyond
        ``tolerance``); a bound that failed is kept for inspection but proves nothing.
    method : str
        ``"branch and bound"``, ``"scip"``, ``"per-waypoint exact"`` or ``"monotone dp"``.
    tolerance : float
        How far above J a bound may sit and still count as rounding (relative to max(1, J)).
    message : str
        Why it stopped, or why it is not proven.
    """

    lower_bound: float
    objective: float
    gap: float
    candidate_set: str
    nodes: int
    time: float
    proven: bool
    method: str
    tolerance: float = 0.0
    message: str = ""

    @property
    def is_global(self) -> bool:
        """A proven certificate over every assignment (CONTRACT §3's "global")."""
        return self.proven and self.candidate_set == GLOBAL

    def closes(self, rtol: float, atol: float = 0.0) -> bool:
        """Proven with a gap of at most ``rtol``, or J − L at most ``atol``: optimal over the set.

        ``atol`` is for J ≈ 0 (a trajectory on its lane, J ~ 1e-13), where a relative gap of
        rounding noise is meaningless: J − L of 1e-19 proves the optimum all the same.
        """
        return self.proven and (self.gap <= rtol or self.objective - self.lower_bound <= atol)


def check_certificate(
    lower_bound: float,
    objective: float,
    *,
    candidate_set: str,
    nodes: int,
    time: float,
    method: str,
    tolerance: float,
    message: str = "",
) -> Certificate:
    """A :class:`Certificate` for a claimed lower bound, checked against a feasible J.

    A lower bound can never exceed a feasible objective: one above J by more than
    ``tolerance``·max(1, |J|) is a wrong certificate (a solver's tolerance or scaling, not a
    proof) and comes back with ``proven=False`` and a message saying so; one above J within
    the tolerance is rounding and is clamped to J. A NaN bound or J proves nothing either.
    """
    lower, j = float(lower_bound), float(objective)
    slack = tolerance * max(1.0, abs(j))
    if not (math.isfinite(j) and not math.isnan(lower)):
        return Certificate(
            lower, j, math.nan, candidate_set, nodes, time, False, method, tolerance,
            f"no bound to check (lower bound {lower!r}, J {j!r}); {message}".rstrip("; "),
        )  # fmt: skip
    if lower > j + slack:
        note = (
            f"the lower bound {lower:.9g} is above a feasible J {j:.9g} (by "
            f"{(lower - j) / max(1.0, abs(j)):.3g} relative, tolerance {tolerance:.1g}): "
            "not a certificate"
        )
        gap = (j - lower) / abs(j) if j != 0.0 else -math.inf
        return Certificate(
            lower, j, gap, candidate_set, nodes, time, False, method, tolerance,
            f"{note}; {message}".rstrip("; "),
        )  # fmt: skip
    lower = min(lower, j)
    diff = j - lower
    gap = diff / abs(j) if j != 0.0 else (0.0 if diff <= 0.0 else math.inf)
    return Certificate(lower, j, gap, candidate_set, nodes, time, True, method, tolerance, message)


@dataclass(frozen=True, eq=False)
class JointResult:
    """The joint program's solution for one actor.

    Attributes
    ----------
    prefix : (H, 2)
        Stitched waypoints y_t [m] (NaN when ``status`` has no solution, except for
        ``CONSTRAINT_VIOLATION``, which keeps the violating arrays for inspection).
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
    problem : JointProblem
        The problem solved (what :meth:`residuals` audits against).
    solver_objective : float
        J as the back-end itself reported it for these arrays (OSQP's ``obj_val``, IPOPT's
        ``f``, cvxpy's ``problem.value`` less the plug-in costs, or the QP's ½xᵀPx + qᵀx + c
        after the exact polish), mapped to the constant of J; NaN where it reports none.
    certificate : Certificate or None
        The global back-end's proven lower bound on J, its gap and candidate set (None for
        the heuristics).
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
    solver_objective: float = math.nan
    certificate: Certificate | None = None

    @property
    def monotone(self) -> bool:
        """Whether monotone progress was asked for (then ``residuals().order`` is audited)."""
        return bool(self.problem is not None and self.problem.monotone)

    @property
    def arcs(self) -> FloatArray:
        """Arc length σ_t [m] of each goal point on G (needs ``problem``)."""
        if self.problem is None:
            raise ValueError("arcs need the result's problem")
        g = self.problem.goal
        return np.asarray(g.arcs[self.segments] + self.taus * g.lengths[self.segments])

    def residuals(self) -> Residuals:
        """Recompute objective, constraint violations and turn radius from the arrays.

        Everything is measured on ``prefix``, ``goal_points``, ``segments`` and ``taus`` alone
        (plug-in constraints are built again and evaluated at those values); NaN everywhere
        when the arrays are NaN (no solution).
        """
        p = self.problem
        if p is None:
            raise ValueError("residuals() needs the result's problem")
        if not (np.isfinite(self.prefix).all() and np.isfinite(self.taus).all()):
            nan = math.nan
            return Residuals(nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
        origin = p.origin
        y = self.prefix - origin
        j = p.local_objective(y, self.goal_points - origin)
        j_proj = p.local_objective(y, p.reassign(self.prefix).points - origin)
        kappa = self._max_curvature()
        return Residuals(
            objective=j,
            objective_error=abs(j - self.solver_objective) / max(1.0, abs(j)),
            assignment_gap=j - j_proj,
            max_curvature=kappa,
            min_turn_radius=math.inf if kappa == 0 else 1.0 / kappa,
            **self._constraints(kappa),
        )

    def _max_curvature(self) -> float:
        p = self.problem
        assert p is not None
        chain = self.prefix if p.anchor is None else np.vstack((p.anchor, self.prefix))
        return turning.max_curvature(chain)

    def _constraints(self, kappa: float, arrays: bool = True) -> dict[str, float]:
        """The constraint residuals of finite arrays, given the measured curvature ``kappa``.

        ``arrays=False`` leaves out the τ bounds and the goal points (the audit's compiled
        kernel measures those).
        """
        p = self.problem
        assert p is not None
        out = {
            "order": self._order(),
            "turn_radius": 0.0 if p.turn_radius is None else max(0.0, kappa * p.turn_radius - 1.0),
            "plugins": self._plugin_violation(),
        }
        if not arrays:
            return out
        bound, dist = self._on_segments()
        return {"tau_bounds": bound, "goal_points": dist, **out}

    def _on_segments(self) -> tuple[float, float]:
        """The residuals of the τ bounds and of the goal points, of finite arrays."""
        p = self.problem
        assert p is not None
        origin, goal, k, t = p.origin, p.goal, self.segments, self.taus
        on_seg = (goal.starts[k] - origin) + t[:, None] * goal.vectors[k]
        e = (self.goal_points - origin) - on_seg
        bound = np.maximum(np.maximum(-t, t - 1.0), 0.0).max()
        return float(bound), float(np.hypot(e[:, 0], e[:, 1]).max())

    def _order(self) -> float:
        """Largest step back of σ(g_t) along G under monotone progress, else 0."""
        p = self.problem
        assert p is not None
        if not p.monotone:
            return 0.0
        arcs = self.arcs
        if p.anchor_arc is not None:
            arcs = np.concatenate(([p.anchor_arc], arcs))
        return float(np.maximum(arcs[:-1] - arcs[1:], 0.0).max(initial=0.0))

    def _plugin_violation(self) -> float:
        p = self.problem
        assert p is not None
        if not p.plugins:
            return 0.0
        from formulations.cvxpy_ import plugin_violation  # cvxpy only when there are plug-ins

        return plugin_violation(p, self.prefix, self.goal_points, self.taus)


def result_from(fields: dict[str, Any]) -> JointResult:
    """``JointResult(**fields)`` without its constructor call: ``fields`` names all 20 fields.

    The same frozen result, its fields set at once instead of by the dataclass constructor's
    20 guarded assignments (about 3 µs); for the hot paths that build one per actor.
    """
    new = object.__new__(JointResult)
    new.__dict__.update(fields)
    return new


def with_setup_time(result: JointResult, extra: float) -> JointResult:
    """``replace(result, setup_time=result.setup_time + extra)`` without its constructor call.

    A new frozen result with the same fields (the arrays shared, as ``replace`` shares them):
    one dict copy instead of ``replace``'s field-by-field rebuild of the 20 fields (3.6 µs).
    """
    new = object.__new__(JointResult)
    fields = new.__dict__
    fields.update(result.__dict__)
    fields["setup_time"] = result.setup_time + extra
    return new


def _audit_kernel() -> ModuleType | None:
    """The audit's compiled kernel, or None without numba (or with it disabled)."""
    return caching.compiled("_audit_numba")


def audited(result: JointResult) -> JointResult:
    """The result if its arrays pass :meth:`JointResult.residuals`, else a violation.

    A result with a solution status whose residuals exceed tolerance (τ bounds, goal points,
    order, turn radius, plug-ins) comes back with status ``CONSTRAINT_VIOLATION``, its arrays
    kept, a NaN path and a message naming what is violated and what the back-end said; no
    back-end's word makes a violating result a solution; one with NaN arrays is a
    ``SOLVER_ERROR``. Results without a solution are returned as they are.
    """
    if not result.status.has_solution:
        return result
    p = result.problem
    if p is None:
        raise ValueError("audited() needs the result's problem")
    fast = _audit_kernel()
    if fast is not None:
        finite, bound, dist = fast.measure(
            result.prefix, result.taus, result.goal_points, result.segments,
            p.goal.starts, p.goal.vectors, p.origin,
        )  # fmt: skip
    else:
        finite = bool(np.isfinite(result.prefix).all() and np.isfinite(result.taus).all())
        if finite:
            bound, dist = result._on_segments()
    if not finite:
        return replace(
            result,
            status=Status.SOLVER_ERROR,
            path=np.full_like(result.path, np.nan),
            message=f"non-finite arrays under status {result.status.value}: {result.message}",
        )
    if not (p.monotone or p.turn_radius is not None or p.plugins):
        if bound <= _TOLERANCES["tau_bounds"] and dist <= _TOLERANCES["goal_points"]:
            return result  # order, turn radius and plug-ins measure 0: nothing is violated
    # The objective and the assignment gap are no constraints: only these are measured.
    kappa = 0.0 if p.turn_radius is None else result._max_curvature()
    values = {
        "tau_bounds": float(bound),
        "goal_points": float(dist),
        **result._constraints(kappa, arrays=False),
    }
    bad = _over(values)
    if not bad:
        return result
    listed = ", ".join(f"{k} {v:.3g}" for k, v in bad.items())
    message = (
        f"constraint violation beyond tolerance ({listed}); the back-end said "
        f"{result.status.value}: {result.message}"
    )
    return replace(
        result,
        status=Status.CONSTRAINT_VIOLATION,
        path=np.full_like(result.path, np.nan),
        message=message,
    )


#: Held around every solve by OSQP (its own and CasADi's): OSQP saves the process's SIGINT handler,
#: installs its own for the solve and puts the saved one back, so two solves at once in two
#: threads could leave OSQP's installed for good (the second saves the first's), and every later
#: Ctrl-C of the process would be lost. Under the lock the save and the restore nest.
OSQP_SIGINT_LOCK = threading.Lock()


def give_back_interrupt() -> None:
    """Deliver again a SIGINT that a solver's own handler took during its solve.

    OSQP (on its own and inside CasADi) installs a SIGINT handler for the length of a solve and
    ends the solve as "interrupted", so the process's own handling never ran. Raising the signal
    again lets it run: a ``KeyboardInterrupt`` under Python's default handler, nothing where the
    process ignores SIGINT (the harness's pool workers), an orderly stop under Dask's. A Ctrl-C
    that reaches OSQP after its last look between iterations is lost all the same (OSQP's API
    does not tell): the user's second one is then handled.
    """
    signal.raise_signal(signal.SIGINT)
