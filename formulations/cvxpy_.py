"""Back-end ``cvxpy``: the QP as a DPP-parameterised problem compiled once, with plug-ins.

The problem is written once per horizon with every number a ``cvxpy.Parameter`` (precision
factors, λ's, the assigned segments, the smoothness weight, the anchor), checked with
``is_dpp()``, so that cvxpy compiles it on the first solve and a re-solve only maps new
parameter values (:class:`CvxpyJointSolver`). Without plug-ins one compiled problem per
(horizon, solver) is cached for the calls of each thread (a solve sets its parameters, so two
threads never share one: :mod:`formulations.caching`). Solvers: ``"CLARABEL"`` (default,
interior point, accurate) or ``"OSQP"``.

Plug-ins
--------
A plug-in is a callable ``plugin(y, g, ctx)`` called when the problem is built, and again by
:meth:`~formulations.JointResult.residuals` on variables holding the returned arrays (so its
constraints are re-evaluated at the result, not taken from the solver). ``y`` (H, 2) and ``g``
(H, 2) are cvxpy expressions of the prefix and the goal points **in world coordinates**; ``ctx``
is a :class:`PluginContext` with the actor's data (μ, Σ, λ, the goal path, the anchor) and the
local-frame variables. It returns a cvxpy constraint, a scalar cvxpy expression (a convex cost
term added to J), an iterable of those, or None. The returned ``objective`` stays J of CONTRACT
§3 (the plug-in costs are in ``extras["plugin_cost"]``); the reassignment loop keeps J + plug-in
costs non-increasing. A plug-in that the start assignment cannot meet is not yet an infeasible
program: the convex relaxation over every assignment (:func:`relaxed_recovery`) either proves
the program infeasible (``Status.INFEASIBLE``) or proposes other assignments, tried in turn;
when none is feasible the status is ``Status.NO_FEASIBLE_ASSIGNMENT`` (both with NaN arrays,
no path, a message, never an exception). An infeasibility claim of the solver is believed only
after a strict re-solve and a check of the constraints alone (a badly scaled cost misleads the
solver, not the feasible set). A result that violates the constraints beyond tolerance is
``Status.CONSTRAINT_VIOLATION``; a plug-in that returns something else, or makes the problem
non-convex (not DCP), is an ``InputError`` naming ``plugins``. Under monotone progress the
order rows are parameters of the compiled problem, and so is the anchor's bound on τ_1.

Examples
--------
Keep every y_t inside a convex corridor (half-planes n·y ≤ b), bound each step's length,
and pull y_H towards a point:

>>> import cvxpy as cp
>>> import numpy as np
>>> from formulations import solve_joint
>>> from us_core import GaussianTrajectory, GoalPath
>>> t = np.arange(1, 31) * 0.1
>>> traj = GaussianTrajectory(np.c_[1000 + 10 * t, 500 + 0.5 * t**2],
...                           np.tile(np.eye(2), (30, 1, 1)))
>>> goal = GoalPath([[990, 500], [1100, 500]])
>>> def corridor(y, g, ctx):          # 500 - 0.5 <= y_t,y <= 500 + 1.5
...     return [y[:, 1] <= 501.5, y[:, 1] >= 499.5]
>>> def steps(y, g, ctx):             # at most 12 m/s
...     return cp.norm(y[1:] - y[:-1], 2, axis=1) <= 12.0 * ctx.dt
>>> def pull(y, g, ctx):              # a cost term: y_H towards (1030, 501)
...     return 10.0 * cp.sum_squares(y[-1] - np.array([1030.0, 501.0]))
>>> res = solve_joint(traj, goal, smoothness=1.0, backend="cvxpy",
...                   plugins=[corridor, steps, pull])
>>> res.status.name, bool(res.prefix[:, 1].max() <= 501.5 + 1e-6)
('OPTIMAL', True)
>>> bool(np.linalg.norm(np.diff(res.prefix, axis=0), axis=1).max() <= 1.2 + 1e-6)
True
>>> def contradiction(y, g, ctx):      # cannot hold together with the corridor
...     return y[0, 1] >= 502.0
>>> bad = solve_joint(traj, goal, backend="cvxpy", plugins=[corridor, contradiction])
>>> bad.status.name, bad.message.startswith("infeasible"), bool(np.isnan(bad.path).all())
('INFEASIBLE', True, True)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np
from numpy.typing import NDArray

from formulations import build, reassign, turn_convex, turn_cvxpy
from formulations import options as opt
from formulations.caching import per_thread_cache
from formulations.monotone import anchor_position
from formulations.problem import JointProblem
from formulations.result import OSQP_SIGINT_LOCK, JointResult, Status
from us_core import GoalPath, InputError
from us_core.validation import check_bool, check_integer

__all__ = ["OPTIONS", "SOLVERS", "CvxpyJointSolver", "PluginContext", "solve", "solve_with"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Plugin = Callable[..., Any]

#: Solvers this back-end accepts (both installed with the ``solvers`` extra).
SOLVERS = ("CLARABEL", "OSQP")

OPTIONS: dict[str, opt.Option] = {
    "solver": opt.Option("CLARABEL", opt.one_of(*SOLVERS), "cvxpy solver"),
    **turn_convex.OPTIONS,
}

_STATUS = {
    cp.OPTIMAL: Status.OPTIMAL,
    cp.OPTIMAL_INACCURATE: Status.OPTIMAL_INACCURATE,
    cp.INFEASIBLE: Status.INFEASIBLE,
    cp.INFEASIBLE_INACCURATE: Status.INFEASIBLE,
    cp.USER_LIMIT: Status.MAX_ITERATIONS,
}

# Solver settings: tight enough for the facts of CONTRACT §3 (J to 1e-6 relative).
_SETTINGS: dict[str, dict[str, Any]] = {
    "CLARABEL": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    "OSQP": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 100000, "polishing": False},
}
#: Assignments tried when the start is infeasible under the plug-ins (:func:`relaxed_recovery`).
MAX_CANDIDATES = 16
# ... and the strict infeasibility certificates a claim of infeasibility is checked with.
_STRICT: dict[str, dict[str, Any]] = {
    "CLARABEL": {"tol_infeas_abs": 1e-14, "tol_infeas_rel": 1e-14},
    "OSQP": {"eps_prim_inf": 1e-14, "eps_dual_inf": 1e-14},
}


def map_status(status: str | None) -> Status:
    """Map cvxpy's status string to a :class:`Status`; anything unlisted is a solver error."""
    return _STATUS.get(status or "", Status.SOLVER_ERROR)


@dataclass(frozen=True, eq=False)
class PluginContext:
    """What a plug-in may use besides ``y`` and ``g`` (world coordinates unless *local*).

    Attributes
    ----------
    horizon : int
    dt : float
        Time step [s].
    means : (H, 2)
        μ_t.
    covariances : (H, 2, 2)
        Σ_t.
    lambdas : (H,)
        λ_t.
    goal : GoalPath
    anchor : (2,) or None
        y_0.
    origin : (2,)
        Centre of the local frame (world = local + origin).
    y_local, g_local : cvxpy expressions (H, 2)
        The prefix and goal points in the local frame (better conditioned constraints).
    taus : cvxpy Variable (H,)
    """

    horizon: int
    dt: float
    means: FloatArray
    covariances: FloatArray
    lambdas: FloatArray
    goal: GoalPath | None
    anchor: FloatArray | None
    origin: FloatArray
    y_local: Any = field(repr=False)
    g_local: Any = field(repr=False)
    taus: Any = field(repr=False)


def collect(index: int, out: Any) -> tuple[list[Any], list[Any]]:
    """Split a plug-in's return value into constraints and scalar cost terms."""
    if out is None:
        return [], []
    items = out if isinstance(out, Iterable) and not isinstance(out, cp.Expression) else [out]
    constraints: list[Any] = []
    costs: list[Any] = []
    for item in items:
        if isinstance(item, cp.constraints.constraint.Constraint):
            constraints.append(item)
        elif isinstance(item, cp.Expression) and item.is_scalar():
            costs.append(item)
        else:
            raise InputError(
                "plugins",
                f"returned {type(item).__name__}; valid: cvxpy constraints, scalar cvxpy "
                "expressions (cost terms), an iterable of them, or None",
                index,
            )
    return constraints, costs


def apply_plugins(
    plugins: Sequence[Plugin], ctx: PluginContext, origin: Any
) -> tuple[list[Any], list[Any]]:
    """Call every plug-in on y and g in world coordinates: its constraints and cost terms.

    ``origin`` (an array or a cvxpy Parameter (2,)) is added to ``ctx.y_local`` and
    ``ctx.g_local``; a plug-in's bad return value is an InputError naming its index.
    """
    shift = cp.reshape(origin, (1, 2), order="C")
    y_world = ctx.y_local + shift
    g_world = ctx.g_local + shift
    constraints: list[Any] = []
    costs: list[Any] = []
    for i, plugin in enumerate(plugins):
        cons, cost = collect(i, plugin(y_world, g_world, ctx))
        constraints += cons
        costs += cost
    return constraints, costs


def problem_context(problem: JointProblem, y_local: Any, g_local: Any, taus: Any) -> PluginContext:
    """The :class:`PluginContext` of a joint problem with the given local-frame expressions."""
    traj = problem.trajectory
    return PluginContext(
        horizon=problem.horizon,
        dt=traj.dt,
        means=traj.means,
        covariances=traj.covariances,
        lambdas=problem.lambdas,
        goal=problem.goal,
        anchor=problem.anchor,
        origin=problem.origin,
        y_local=y_local,
        g_local=g_local,
        taus=taus,
    )


def plugin_violation(
    problem: JointProblem, prefix: FloatArray, goal_points: FloatArray, taus: FloatArray
) -> float:
    """Largest violation of the problem's plug-in constraints at the given arrays (world).

    The plug-ins are called again on variables holding these values, so the check is that of
    the returned arrays, not the solver's own report.
    """
    h = problem.horizon
    y_local = cp.Variable((h, 2))
    y_local.value = prefix - problem.origin
    g_local = cp.Variable((h, 2))
    g_local.value = goal_points - problem.origin
    tau = cp.Variable(h)
    tau.value = taus
    ctx = problem_context(problem, y_local, g_local, tau)
    constraints, _ = apply_plugins(problem.plugins, ctx, problem.origin)
    return max((float(np.max(c.violation())) for c in constraints), default=0.0)


class CvxpyJointSolver:
    """The joint QP for one horizon as a DPP problem: parameters updated, compiled once.

    Parameters
    ----------
    horizon : int
    solver : {"CLARABEL", "OSQP"}
    plugins : sequence of callables
        See the module docstring; called once here (and again by ``residuals()``).
    context : PluginContext fields, optional
        ``means``, ``covariances``, ``lambdas``, ``goal``, ``anchor``, ``origin``, ``dt`` for
        the plug-ins (required when there are plug-ins).
    monotone : bool
        Monotone progress: τ_t ≤ τ_{t+1} + s_t with s_t = 0 where k_t = k_{t+1} and 1 (never
        binding) elsewhere, and τ_1 ≥ τ_0 on the anchor's segment, as parameters
        (:func:`formulations.build.order_bounds`).

    Examples
    --------
    >>> import numpy as np
    >>> from us_core import GoalPath
    >>> s = CvxpyJointSolver(3)
    >>> s.update(means=np.array([[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]]),
    ...          covariances=np.tile(np.eye(2), (3, 1, 1)), lambdas=np.ones(3),
    ...          goal=GoalPath([[0, 0], [10, 0]]), segments=np.zeros(3, int))
    >>> sol = s.solve()
    >>> sol.status.name, np.round(sol.prefix[:, 1], 6).tolist()
    ('OPTIMAL', [0.5, 0.5, 0.5])
    """

    UPDATE_KEYS = ("means", "covariances", "lambdas", "goal", "segments", "smoothness", "anchor")

    def __init__(
        self,
        horizon: int,
        *,
        solver: str = "CLARABEL",
        plugins: Sequence[Plugin] = (),
        context: dict[str, Any] | None = None,
        monotone: bool = False,
    ):
        h = self.horizon = check_integer("horizon", horizon, low=1)
        self.solver = opt.one_of(*SOLVERS)("solver", solver)
        self.monotone = check_bool("monotone", monotone)
        self._anchor_at: tuple[int, float] | None = None
        self._order: build.Order | None = None
        self._values: dict[str, Any] = {"smoothness": 0.0, "anchor": None}
        self.y = cp.Variable((h, 2), name="y")
        self.taus = cp.Variable(h, name="tau")
        # Few, grouped parameters: each assignment of a value is checked by cvxpy, so fewer
        # is faster; update() sets only the groups whose inputs changed.
        par = self.par = {
            # l00, l01, l11 of the precision factor L_t (LᵀL = Σ⁻¹) and c_t = L_t μ_t
            "prior": cp.Parameter((h, 5), name="prior"),
            # sqrt(λ_t), sqrt(λ_t)·a_t, sqrt(λ_t)·d_t of the assigned segments
            "goal": cp.Parameter((h, 5), name="goal"),
            # a_t and d_t themselves, for g_t = a_t + τ_t d_t
            "seg": cp.Parameter((h, 4), name="segments"),
            # sqrt(w), sqrt(w) with an anchor (else 0), sqrt(w)·y_0 (local)
            "smooth": cp.Parameter(4, name="smoothness"),
            "origin": cp.Parameter(2, name="origin"),
        }
        y, tau = self.y, self.taus
        pr, go, sm = par["prior"], par["goal"], par["smooth"]
        prior_x = cp.multiply(pr[:, 0], y[:, 0]) + cp.multiply(pr[:, 1], y[:, 1]) - pr[:, 3]
        prior_y = cp.multiply(pr[:, 2], y[:, 1]) - pr[:, 4]
        goal_x = cp.multiply(go[:, 0], y[:, 0]) - go[:, 1] - cp.multiply(go[:, 3], tau)
        goal_y = cp.multiply(go[:, 0], y[:, 1]) - go[:, 2] - cp.multiply(go[:, 4], tau)
        cost = cp.sum_squares(prior_x) + cp.sum_squares(prior_y)
        cost += cp.sum_squares(goal_x) + cp.sum_squares(goal_y)
        if h >= 3:
            cost += cp.sum_squares(sm[0] * (y[:-2] - 2 * y[1:-1] + y[2:]))
        if h >= 2:
            cost += cp.sum_squares(sm[1] * (y[1] - 2 * y[0]) + sm[2:4])
        seg = par["seg"]
        self.g_local = seg[:, 0:2] + cp.multiply(seg[:, 2:4], cp.reshape(tau, (h, 1), order="C"))
        constraints: list[Any] = [tau <= 1]
        if self.monotone:
            par["tau_lower"] = cp.Parameter(h, name="tau_lower")
            constraints.append(tau >= par["tau_lower"])
            if h >= 2:
                par["order"] = cp.Parameter(h - 1, name="order")
                constraints.append(tau[:-1] - tau[1:] <= par["order"])
        else:
            constraints.append(tau >= 0)
        self.plugin_constraints: list[Any] = []
        self.plugin_costs: list[Any] = []
        if plugins:
            if context is None:
                raise InputError("context", "plug-ins need the actor's context")
            ctx = PluginContext(
                horizon=h,
                dt=float(context["dt"]),
                means=context["means"],
                covariances=context["covariances"],
                lambdas=context["lambdas"],
                goal=context["goal"],
                anchor=context["anchor"],
                origin=context["origin"],
                y_local=y,
                g_local=self.g_local,
                taus=tau,
            )
            self.plugin_constraints, self.plugin_costs = apply_plugins(plugins, ctx, par["origin"])
            constraints += self.plugin_constraints
        extra = cp.sum(cp.hstack(self.plugin_costs)) if self.plugin_costs else 0.0
        self.problem = cp.Problem(cp.Minimize(cost + extra), constraints)
        if not self.problem.is_dcp():
            raise InputError(
                "plugins",
                "the plug-ins make the problem non-convex (not DCP); valid: convex "
                "constraints and convex cost terms in the cvxpy sense",
            )
        self.dpp = bool(self.problem.is_dpp())
        self.origin: FloatArray | None = None
        self._factors: FloatArray | None = None
        self._pending: set[str] = set()
        self.compile_time = 0.0
        self._solved_once = False
        #: What :meth:`extend` added, by name (the turn rows of :mod:`formulations.turn_convex`).
        self.extra: dict[str, Any] = {}

    def extend(self, name: str, constraints: list[Any], parameters: Any) -> None:
        """Add constraints to the problem (before its first solve), keeping their parameters."""
        self.problem = cp.Problem(self.problem.objective, self.problem.constraints + constraints)
        self.dpp = bool(self.problem.is_dpp())
        self.extra[name] = parameters

    def update(self, **changes: Any) -> None:
        """Set parameter values; keys as :class:`~formulations.osqp_.OsqpJointSolver`.

        Only the parameter groups whose inputs changed are recomputed and assigned.
        """
        opt.check_keys("update", changes, self.UPDATE_KEYS)
        self._values.update(changes)
        v = self._values
        missing = [k for k in ("means", "covariances", "lambdas", "goal", "segments") if k not in v]
        if missing:
            self._pending |= set(changes)
            return  # the first update may come in parts; solve() refuses an incomplete one
        changed = self._pending | set(changes)
        self._pending = set()
        h = self.horizon
        anchor = v["anchor"]
        means = np.asarray(v["means"], dtype=float)
        if means.shape != (h, 2):
            raise InputError("means", f"must have shape ({h}, 2), got {means.shape}")
        origin = np.asarray(anchor if anchor is not None else means[0], dtype=float)
        moved = self.origin is None or not np.array_equal(origin, self.origin)
        self.origin = origin
        p = self.par
        if moved:
            p["origin"].value = origin
        if moved or changed & {"means", "covariances"}:
            cov = np.asarray(v["covariances"], dtype=float)
            if cov.shape != (h, 2, 2):
                raise InputError("covariances", f"must have shape ({h}, 2, 2), got {cov.shape}")
            if "covariances" in changed or self._factors is None:
                prec = build.precision_matrices(*build.precision_entries(cov))
                self._factors = build.precision_factors(prec)
            fac = self._factors
            c = np.einsum("tij,tj->ti", fac, means - origin)
            p["prior"].value = np.column_stack((fac[:, 0, 0], fac[:, 0, 1], fac[:, 1, 1], c))
        if moved or changed & {"lambdas", "goal", "segments"}:
            lam = np.asarray(v["lambdas"], dtype=float)
            seg = np.asarray(v["segments"], dtype=np.int64)
            if lam.shape != (h,) or seg.shape != (h,):
                raise InputError("update", f"lambdas and segments must have shape ({h},)")
            goal: GoalPath = v["goal"]
            a = goal.starts[seg] - origin
            d = goal.vectors[seg]
            sq = np.sqrt(lam)[:, None]
            p["goal"].value = np.column_stack((sq, sq * a, sq * d))
            p["seg"].value = np.column_stack((a, d))
        if self.monotone and (moved or changed & {"goal", "segments", "anchor"}):
            if moved or changed & {"goal", "anchor"}:
                at = anchor_position(v["goal"], None if anchor is None else np.asarray(anchor))
                self._anchor_at = None if anchor is None else (at[0], at[1])
            order = self._order = build.order_bounds(np.asarray(v["segments"]), self._anchor_at)
            p["tau_lower"].value = order.tau_lower
            if "order" in p:
                p["order"].value = np.where(order.same, 0.0, 1.0)
        if moved or changed & {"smoothness", "anchor"}:
            sw = float(np.sqrt(v["smoothness"]))
            if anchor is None:
                p["smooth"].value = np.array([sw, 0.0, 0.0, 0.0])
            else:
                e = sw * (np.asarray(anchor, dtype=float) - origin)
                p["smooth"].value = np.array([sw, sw, e[0], e[1]])

    def solve(self, settings: dict[str, Any] | None = None) -> CvxpySolution:
        """Solve with the current parameters (the first call compiles the problem).

        No warm start is passed: Clarabel is an interior-point method, and with OSQP cvxpy
        warm-starts from the previous solution itself. ``settings`` override the solver's
        defaults for this solve (the convex turn-radius steps loosen the tolerances).
        """
        if self.origin is None or self._pending:
            raise InputError(
                "solve", "call update() with means, covariances, lambdas, goal and segments first"
            )
        start = time.perf_counter()
        raw, status, message = self._call({**_SETTINGS[self.solver], **(settings or {})})
        if not self._solved_once:
            self.compile_time = time.perf_counter() - start
            self._solved_once = True
        if status is Status.INFEASIBLE:
            # An interior-point method's infeasibility test is relative to the size of its
            # iterates; on badly scaled data (an anchor 1e5 m away: J ~ 1e10) Clarabel stops
            # with a false certificate after a few steps. The claim is checked once with
            # certificates held to 1e-14 before it is believed.
            raw, status, message = self._call({**_SETTINGS[self.solver], **_STRICT[self.solver]})
            if status is Status.INFEASIBLE:
                message = (
                    "infeasible under this assignment: the plug-in constraints cannot all hold "
                    f"with the goal points on the assigned segments (cvxpy/{self.solver} status "
                    f"{raw!r})"
                )
                # Without plug-ins the QP is feasible by construction (τ's at their lower
                # bounds); with them, feasibility does not depend on the cost, whose size is
                # what misleads the solver (a plug-in y ≥ 1e9 makes J ~ 1e18), so the claim is
                # tested once more on the constraints alone.
                if not self.plugin_constraints or feasible_point(
                    self.problem.constraints, self.solver
                ):
                    status = Status.SOLVER_ERROR
                    message = (
                        f"cvxpy/{self.solver} claims infeasibility, also with strict "
                        "certificates, but the constraints alone have a feasible point: the "
                        "problem is too badly scaled for the solver"
                    )
        elapsed = time.perf_counter() - start
        h = self.horizon
        if not status.has_solution or self.y.value is None or self.taus.value is None:
            nan = np.full((h, 2), np.nan)
            return CvxpySolution(
                nan, np.full(h, np.nan), status, raw, message, elapsed, 0.0, np.nan, 0, np.nan
            )
        stats = self.problem.solver_stats
        iters = int(stats.num_iters) if stats is not None and stats.num_iters is not None else 0
        cost = float(sum(float(c.value) for c in self.plugin_costs))
        viol = max((float(np.max(c.violation())) for c in self.plugin_constraints), default=0.0)
        value = self.problem.value
        taus = np.clip(np.asarray(self.taus.value, dtype=float), 0.0, 1.0)
        if self._order is not None:
            # The solver meets the order rows only to its tolerance: put its τ's in order.
            taus = self._order.project(taus)
        return CvxpySolution(
            np.asarray(self.y.value, dtype=float) + self.origin,
            taus,
            status,
            raw,
            message,
            elapsed,
            cost,
            viol,
            iters,
            math.nan if value is None else float(value) - cost,
        )

    def _call(self, settings: dict[str, Any]) -> tuple[str, Status, str]:
        """One solve with these settings: cvxpy's raw status, the mapped one and a message."""
        try:
            solve_with(self.problem, self.solver, warm_start=False, **settings)
            raw = str(self.problem.status)
            status = map_status(raw)
            message = "" if status is Status.OPTIMAL else f"cvxpy/{self.solver}: {raw}"
        except cp.error.SolverError as e:
            raw, status, message = "solver_error", Status.SOLVER_ERROR, f"cvxpy/{self.solver}: {e}"
        return raw, status, message


@dataclass(frozen=True, eq=False)
class CvxpySolution:
    """One solve: prefix (world coordinates), τ, status, the plug-ins' cost and violation.

    ``objective`` is cvxpy's ``problem.value`` less the plug-in costs: J as the solver reported
    it (NaN without a solution).
    """

    prefix: FloatArray
    taus: FloatArray
    status: Status
    raw_status: str
    message: str
    solve_time: float
    plugin_cost: float
    plugin_violation: float
    iterations: int
    objective: float


def solve_with(problem: cp.Problem, solver: str, **settings: Any) -> None:
    """``problem.solve(solver=solver, **settings)``; OSQP's under the SIGINT lock.

    OSQP sets its own SIGINT handler for a solve (:data:`formulations.result.OSQP_SIGINT_LOCK`).
    """
    if solver == "OSQP":
        with OSQP_SIGINT_LOCK:
            problem.solve(solver=solver, **settings)
    else:
        problem.solve(solver=solver, **settings)


def feasible_point(constraints: Sequence[Any], solver: str) -> bool:
    """Whether the constraints alone (zero cost) have a point the solver accepts as feasible."""
    check = cp.Problem(cp.Minimize(0), list(constraints))
    try:
        solve_with(check, solver, **_SETTINGS[solver])
    except cp.error.SolverError:
        return False
    return map_status(check.status).has_solution


def relaxed_recovery(
    problem: JointProblem, segments: IntArray, solver: str = "CLARABEL"
) -> reassign.Recovery:
    """What the convex relaxation over every assignment says when ``segments`` are infeasible.

    The relaxation lets each goal point lie in the convex hull of G: g_t = Σ_k (z_tk·a_k +
    w_tk·d_k) with z_t on the simplex and 0 ≤ w_tk ≤ z_tk (every assignment is a vertex of
    this set; the global back-end's MIQP with z relaxed), with the same J, the plug-ins and,
    under monotone progress, the order of the arcs σ_t = Σ_k (z_tk·σ_k + w_tk·L_k), which are
    linear too. If it is infeasible (checked with strict certificates), so is the program:
    ``proven``. Otherwise its solution proposes assignments: the segment of most weight, the
    segment at the relaxed arc, and the goal points nearest the relaxed g_t and y_t. The
    relaxation is weak (a goal point may sit inside the hull, off G), so the infeasible
    assignment shifted along G by ±1, ±2, ±3 segments follows, then every goal point on one
    segment of those the start spans (±3); all in order under monotone progress, each once,
    at most :data:`MAX_CANDIDATES`.
    """
    start = time.perf_counter()
    h = problem.horizon
    goal = problem.goal
    a = goal.starts - problem.origin
    d = goal.vectors
    y = cp.Variable((h, 2), name="y")
    z = cp.Variable((h, goal.num_segments), nonneg=True, name="z")
    w = cp.Variable((h, goal.num_segments), name="w")
    g = z @ a + w @ d
    constraints: list[Any] = [cp.sum(z, axis=1) == 1, w >= 0, w <= z]
    sigma = z @ goal.arcs[:-1] + w @ goal.lengths
    if problem.monotone:
        if h >= 2:
            constraints.append(sigma[:-1] <= sigma[1:])
        if problem.anchor_arc is not None:
            constraints.append(sigma[0] >= problem.anchor_arc)
    fac = build.precision_factors(problem.precisions)
    c = np.einsum("tij,tj->ti", fac, problem.means)
    cost = cp.sum_squares(
        cp.multiply(fac[:, 0, 0], y[:, 0]) + cp.multiply(fac[:, 0, 1], y[:, 1]) - c[:, 0]
    )
    cost += cp.sum_squares(cp.multiply(fac[:, 1, 1], y[:, 1]) - c[:, 1])
    s = np.sqrt(problem.lambdas)[:, None]
    cost += cp.sum_squares(cp.multiply(s, y - g))
    if problem.smoothness > 0:
        chain = y if problem.anchor_local is None else cp.vstack([problem.anchor_local[None], y])
        if chain.shape[0] >= 3:
            cost += problem.smoothness * cp.sum_squares(chain[:-2] - 2 * chain[1:-1] + chain[2:])
    ctx = problem_context(problem, y, g, None)
    plug_constraints, plug_costs = apply_plugins(problem.plugins, ctx, problem.origin)
    extra = cp.sum(cp.hstack(plug_costs)) if plug_costs else 0.0
    relaxed = cp.Problem(cp.Minimize(cost + extra), constraints + plug_constraints)
    status = Status.SOLVER_ERROR
    for settings in (_SETTINGS[solver], {**_SETTINGS[solver], **_STRICT[solver]}):
        try:
            solve_with(relaxed, solver, **settings)
            status = map_status(relaxed.status)
        except cp.error.SolverError:
            status = Status.SOLVER_ERROR
        if status is not Status.INFEASIBLE:
            break
    what = f"relaxed J {relaxed.value:.6g}, a lower bound of the program's"
    if status is Status.INFEASIBLE:
        # Believed only if the constraints alone are infeasible too (the cost's scale can
        # mislead the solver, not the feasible set); else the feasible point found there
        # proposes the assignments.
        if not feasible_point(relaxed.constraints, solver):
            return reassign.Recovery(
                True,
                (),
                "the convex relaxation over every assignment is infeasible (strict "
                "certificates, and with the constraints alone)",
                time.perf_counter() - start,
            )
        status = Status.OPTIMAL_INACCURATE
        what = "its solver failed on the cost; the candidates come from a feasible point"
    elapsed = time.perf_counter() - start
    if not status.has_solution or y.value is None or z.value is None or w.value is None:
        return reassign.Recovery(False, (), f"the relaxation failed ({relaxed.status})", elapsed)
    y_local = np.asarray(y.value, dtype=float)
    zv, wv = np.asarray(z.value, dtype=float), np.asarray(w.value, dtype=float)
    rows = np.arange(h)
    heavy = np.argmax(zv, axis=1)
    heavy_tau = np.clip(wv[rows, heavy] / np.maximum(zv[rows, heavy], 1e-300), 0.0, 1.0)
    arc = np.clip(np.asarray(sigma.value, dtype=float), 0.0, goal.length)
    at_arc = np.clip(np.searchsorted(goal.arcs, arc, side="right") - 1, 0, goal.num_segments - 1)
    arc_tau = np.clip((arc - goal.arcs[at_arc]) / goal.lengths[at_arc], 0.0, 1.0)
    g_world = np.asarray(g.value, dtype=float) + problem.origin
    proposals = [(heavy, heavy_tau), (at_arc, arc_tau)]
    for points in (g_world, y_local + problem.origin):
        proj = problem.reassign(points)
        proposals.append((proj.segments, proj.taus))
    last = goal.num_segments - 1
    half = np.full(h, 0.5)
    for shift in (1, -1, 2, -2, 3, -3):
        proposals.append((np.clip(segments + shift, 0, last), half))
    low, high = max(int(segments.min()) - 3, 0), min(int(segments.max()) + 3, last)
    proposals += [(np.full(h, k), half) for k in range(low, high + 1)]
    out: list[tuple[IntArray, FloatArray, FloatArray]] = []
    for seg, tau in proposals:
        seg = np.asarray(seg, dtype=np.int64)
        if problem.monotone:
            seg, tau = _in_order(problem, seg, tau)
        if not any(np.array_equal(seg, o[0]) for o in out) and not np.array_equal(seg, segments):
            out.append((seg, np.asarray(tau, dtype=float), y_local))
    return reassign.Recovery(
        False,
        tuple(out[:MAX_CANDIDATES]),
        f"candidate assignments from the convex relaxation ({what})",
        elapsed,
    )


def _recover(problem: JointProblem, solver: str) -> reassign.Recover:
    def recover(segments: IntArray) -> reassign.Recovery:
        return relaxed_recovery(problem, segments, solver)

    return recover


def _in_order(
    problem: JointProblem, segments: IntArray, taus: FloatArray
) -> tuple[IntArray, FloatArray]:
    """The nearest assignment in order (a repair of proposals that are not).

    Segments become their running maximum from the anchor's; τ's are clipped and made
    non-decreasing within a segment (τ = 0 where a segment was raised).
    """
    at = problem.anchor_position
    floor = 0 if at is None else at[0]
    raised = np.maximum.accumulate(np.maximum(segments, floor))
    tau = np.where(raised == segments, taus, 0.0)
    order = problem.order(raised)
    assert order is not None
    return raised, order.project(tau)


@per_thread_cache(maxsize=8)
def _shared(
    horizon: int, solver: str, monotone: bool = False, turn: bool = False
) -> CvxpyJointSolver:
    """One compiled problem per (horizon, solver, order, turn rows) and thread, without plug-ins."""
    return CvxpyJointSolver(horizon, solver=solver, monotone=monotone)


def solve(
    problem: JointProblem, options: dict[str, Any], *, segments: IntArray | None = None
) -> JointResult:
    """Run the reassignment loop on one compiled problem (see the module docstring).

    ``segments`` replaces the exact per-waypoint assignment as the start (used by ``global``).
    """
    start = time.perf_counter()
    h = problem.horizon
    traj = problem.trajectory
    plugins = problem.plugins
    if plugins:
        context = {
            "dt": traj.dt,
            "means": traj.means,
            "covariances": traj.covariances,
            "lambdas": problem.lambdas,
            "goal": problem.goal,
            "anchor": problem.anchor,
            "origin": problem.origin,
        }
        solver = CvxpyJointSolver(
            h, solver=options["solver"], plugins=plugins, context=context, monotone=problem.monotone
        )
    else:
        solver = _shared(h, options["solver"], problem.monotone, problem.turn_radius is not None)
    if problem.turn_radius is not None:
        turn_cvxpy.cvxpy_rows(solver)  # the convex mode's rows, relaxed for the R-free loop
    fresh = not solver._solved_once
    solver.update(
        means=traj.means,
        covariances=traj.covariances,
        lambdas=problem.lambdas,
        goal=problem.goal,
        segments=problem.start.segments if segments is None else segments,
        smoothness=problem.smoothness,
        anchor=problem.anchor,
    )
    setup_time = time.perf_counter() - start

    def solve_fixed(segments: IntArray, warm: FloatArray, taus: FloatArray) -> reassign.Round:
        t0 = time.perf_counter()
        solver.update(segments=segments)
        sol = solver.solve()
        elapsed = time.perf_counter() - t0
        prefix = sol.prefix - problem.origin if sol.status.has_solution else None
        tau = sol.taus if sol.status.has_solution else None
        return reassign.Round(
            sol.status,
            prefix,
            tau,
            sol.iterations,
            elapsed,
            sol.message,
            extra_cost=sol.plugin_cost,
            extras={"plugin_cost": sol.plugin_cost},
            reported=sol.objective,
        )

    outcome = reassign.run(
        problem,
        solve_fixed,
        max_rounds=options["max_rounds"],
        segments=segments,
        taus=None if segments is None else np.zeros(h),
        recover=_recover(problem, options["solver"]) if plugins else None,
    )
    extras = {
        "dpp": solver.dpp,
        "compile_time": solver.compile_time if fresh else 0.0,
        "solver": solver.solver,
    }
    if problem.turn_radius is not None:  # the convex mode (formulations.turn_convex)
        steps = turn_cvxpy.cvxpy_step(problem, solver)
        return turn_convex.solve_after(
            problem, outcome, "cvxpy", setup_time, steps, options, extras
        )
    return reassign.finish(problem, outcome, "cvxpy", setup_time, extras)
