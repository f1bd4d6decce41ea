"""The convex turn-radius mode of the QP back-ends (``osqp``, ``cvxpy``, and ``casadi``'s start).

Sequential convex programming with the goal assignment fixed: the heading change at each interior
kept point of the chain is linearised at a feasible iterate and bounded by the contract's
allowance inside a trust region, so that each step is a QP; a step is accepted only when the exact
check of :mod:`formulations.turning` passes and J does not rise. The reassignment loop runs around.
"""

from __future__ import annotations

import importlib.util
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from formulations import build, reassign, turning
from formulations import options as opt
from formulations.problem import JointProblem
from formulations.result import FEASIBILITY_TOL, TURN_RADIUS_TOL, JointResult, Status
from us_core.validation import check_positive

__all__ = [
    "ACCEPT_TOL",
    "OPTIONS",
    "StepSolver",
    "Steps",
    "allowance",
    "cvxpy_rows",
    "cvxpy_step",
    "feasible_start",
    "linearise",
    "passes",
    "refine_outcome",
    "scp",
    "solve_after",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Options of the convex mode (merged into the options of the back-ends that have it).
OPTIONS: dict[str, opt.Option] = {
    "scp_iterations": opt.Option(
        60, opt.integer(1), "cap on trust-region steps per convex turn-radius solve"
    ),
    "scp_tol": opt.Option(
        1e-6, check_positive, "relative decrease of J under which the convex steps stop"
    ),
}

#: An iterate is accepted when κ_max·R ≤ 1 + ACCEPT_TOL: half the contract's 1 %, so that the
#: audit of the returned arrays (in world coordinates) passes with room for rounding.
ACCEPT_TOL = 0.5 * TURN_RADIUS_TOL
# The linearised rows use R·(1 + _MARGIN): a little inside the limit, against the second-order
# error of the linearisation; the feasible start uses R·(1 + 2·_MARGIN).
_MARGIN = 2e-3
# The thinning kept by the steps, with margins on both sides of the check's 0.05 m (as casadi).
_KEEP = 1.01 * turning.MIN_STEP
_DROP = 0.99 * turning.MIN_STEP
# Trust region on y [m]: its least size, how it shrinks after a rejected step and grows after
# an accepted one that reached it, and its largest size.
_TRUST_MIN = 1e-4
_SHRINK = 0.3
_GROW = 2.0
_TRUST_MAX = 20.0

#: ``step(x_ref, rows, rhs, trust) -> (status, x, iterations)``: the QP of one step (local frame,
#: x = (y, τ) as :mod:`formulations.build`): J with the assignment fixed, its τ rows (bounds,
#: order), ``rows``·(y − y_ref) ≤ ``rhs`` and |y − y_ref| ≤ ``trust``; x is None on failure.
StepSolver = Callable[[FloatArray, sp.csr_matrix, FloatArray, float], tuple[Status, Any, int]]


def _no_plugins(x: FloatArray) -> tuple[float, float]:
    return 0.0, 0.0


@dataclass(frozen=True)
class Steps:
    """The step solver of one assignment, and ``evaluate(x) -> (plug-in cost, violation)``."""

    step: StepSolver
    evaluate: Callable[[FloatArray], tuple[float, float]] = _no_plugins


def allowance(mean_step: Any, radius: float) -> FloatArray:
    """The largest heading change θ [rad] at a point whose two steps have this mean length.

    From κ = 2·sin(θ/2) / mean step ≤ 1/R (:mod:`formulations.turning`):
    θ ≤ 2·asin(min(1, mean step / (2R))); π (a reversal) once the mean step reaches 2R.

    >>> round(float(allowance(1.0, 0.5)), 12) == round(math.pi, 12)
    True
    """
    ratio = np.minimum(1.0, np.asarray(mean_step, dtype=float) / (2.0 * radius))
    return np.asarray(2.0 * np.arcsin(ratio))


def _chain(problem: JointProblem, prefix: FloatArray) -> FloatArray:
    """The chain the check measures: (y_0, y_1..y_H) where anchored, else y_1..y_H (local)."""
    y0 = problem.anchor_local
    return prefix if y0 is None else np.vstack((y0, prefix))


def passes(problem: JointProblem, prefix: FloatArray) -> tuple[bool, float]:
    """Whether a local prefix passes the turn-radius check with :data:`ACCEPT_TOL`, and κ_max."""
    radius = problem.turn_radius
    assert radius is not None
    if not np.isfinite(prefix).all():
        return False, math.nan
    kappa = turning.max_curvature(_chain(problem, prefix))
    return kappa * radius <= 1.0 + ACCEPT_TOL, kappa


def _predecessors(kept: IntArray, n: int) -> tuple[IntArray, IntArray]:
    """The dropped chain indices and the kept point each was dropped against."""
    dropped = np.setdiff1d(np.arange(n), kept)
    return dropped, kept[np.searchsorted(kept, dropped, side="right") - 1]


def pursue(problem: JointProblem, prefix: FloatArray, look: int = 0) -> FloatArray | None:
    """The chain walked with the turn limit, pursuing ``prefix`` (local); None if it fails.

    Along the kept points of the check's thinning, with the same step lengths: each step
    heads for the kept point ``look`` steps beyond its own end (``look = 0``: the given step's
    own heading; more: towards a point ahead, which keeps the chain near the given one after
    a turn it cannot follow), turning by at most the allowance (at R·(1 + 2·margin)); dropped
    points sit on their kept predecessor. So the thinning is the same and every curvature is at
    most 1/R, unless rounding defeats it: the result is checked, None when it fails.
    """
    radius = problem.turn_radius
    assert radius is not None
    chain = _chain(problem, prefix)
    kept = turning.kept_indices(chain)
    out = np.repeat(chain[:1], chain.shape[0], axis=0)
    if kept.shape[0] >= 2:
        ref = chain[kept]
        step = np.diff(ref, axis=0)
        length = np.hypot(step[:, 0], step[:, 1])
        heading = np.arctan2(step[:, 1], step[:, 0])
        limit = allowance(0.5 * (length[:-1] + length[1:]), radius * (1.0 + 2.0 * _MARGIN))
        m = step.shape[0]
        new = ref.copy()
        phi = 0.0
        for t in range(m):  # sequential by nature; H is small
            want = heading[t]
            if look:
                d = ref[min(t + 1 + look, m)] - new[t]
                if d @ d > 1e-12:
                    want = math.atan2(d[1], d[0])
            if t == 0:
                phi = want
            else:
                turn = math.remainder(want - phi, 2.0 * math.pi)
                phi += min(max(turn, -limit[t - 1]), limit[t - 1])
            new[t + 1] = new[t] + length[t] * np.array([math.cos(phi), math.sin(phi)])
        out[kept] = new
        dropped, pred = _predecessors(kept, chain.shape[0])
        out[dropped] = out[pred]
    start = out if problem.anchor_local is None else out[1:]
    return start if passes(problem, start)[0] else None


#: The look-aheads :func:`feasible_start` tries.
LOOKS = (0, 2, 5)


def feasible_start(problem: JointProblem, prefix: FloatArray) -> FloatArray:
    """A prefix near ``prefix`` that passes the check (local frame).

    The best (least J, goal points projected) of :func:`pursue` with the look-aheads
    :data:`LOOKS`; if rounding defeats them all, the chain straight along its first kept step
    with the same step lengths (κ = 0).
    """
    best, best_j = None, math.inf
    for look in LOOKS:
        y = pursue(problem, prefix, look)
        if y is not None:
            j = problem.local_objective(y, problem.reassign(y + problem.origin).points - problem.origin)
            if j < best_j:
                best, best_j = y, j
    if best is not None:
        return best
    chain = _chain(problem, prefix)
    kept = turning.kept_indices(chain)
    first = chain[kept[1]] - chain[kept[0]] if kept.shape[0] >= 2 else np.array([1.0, 0.0])
    unit = first / max(float(np.hypot(*first)), 1e-300)
    step = np.hypot(*np.diff(chain, axis=0).T)
    out = chain[0] + np.concatenate(([0.0], np.cumsum(step)))[:, None] * unit
    return out if problem.anchor_local is None else out[1:]


def linearise(
    chain: FloatArray, anchored: bool, radius: float, relax: bool = False
) -> tuple[sp.csr_matrix, FloatArray]:
    """Rows G·δy ≤ h of the turn radius linearised at a chain (local), δy = y − y_now, (·, 2H).

    With the check's thinning of the chain: at each interior kept point, with steps a and b,
    the signed heading change Δ = ∠(a, b) and the allowance θ(mean step) of :func:`allowance`
    (at R·(1 + margin)) are linearised and |Δ| ≤ θ imposed (two rows, Δ + θ ≥ 0, Δ − θ ≤ 0);
    kept steps keep a length ≥ 1.01·0.05 m along their direction (â·a ≥ that, a convex
    restriction); dropped points stay within 0.99·0.05 m of their kept predecessor (a box).
    A current chain over a turn row's bound (an accepted iterate may be, within
    :data:`ACCEPT_TOL`) is pulled back to it; with ``relax`` such a bound is the current value
    instead, so that δy = 0 is feasible. The anchor y_0 (chain index 0 where ``anchored``) is
    fixed.
    """
    n_chain = chain.shape[0]
    h = n_chain - 1 if anchored else n_chain
    var = np.arange(n_chain) - (1 if anchored else 0)  # y index of each chain point, −1: y_0
    kept = turning.kept_indices(chain)
    rows: list[IntArray] = []
    points: list[IntArray] = []
    coefs: list[FloatArray] = []
    rhs: list[FloatArray] = []
    count = 0

    def add(pt: IntArray, coef: FloatArray, r: IntArray) -> None:
        rows.append(r)
        points.append(pt)
        coefs.append(coef)

    if kept.shape[0] >= 2:
        step = np.diff(chain[kept], axis=0)
        length = np.hypot(step[:, 0], step[:, 1])
        unit = step / length[:, None]
        m = step.shape[0]
        r = np.arange(m)
        add(kept[:-1], unit, r)  # −â·(c_j − c_i) ≤ |a| − min(KEEP, |a|)
        add(kept[1:], -unit, r)
        rhs.append(length - np.minimum(_KEEP, length))
        count = m
        if m >= 2:
            a, b = step[:-1], step[1:]
            la, lb = length[:-1], length[1:]
            delta = np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], np.einsum("ij,ij->i", a, b))
            grad_a = -np.c_[-a[:, 1], a[:, 0]] / (la**2)[:, None]
            grad_b = np.c_[-b[:, 1], b[:, 0]] / (lb**2)[:, None]
            r_eff = radius * (1.0 + _MARGIN)
            ratio = 0.5 * (la + lb) / (2.0 * r_eff)
            live = np.flatnonzero(ratio < 1.0 - 1e-9)  # else any turn is allowed
            theta = allowance(0.5 * (la + lb), r_eff)[live]
            slope = 1.0 / (r_eff * np.sqrt(1.0 - ratio[live] ** 2))
            ga, gb = grad_a[live], grad_b[live]
            ta = 0.5 * slope[:, None] * unit[:-1][live]
            tb = 0.5 * slope[:, None] * unit[1:][live]
            d = delta[live]
            i, j, k = kept[live], kept[live + 1], kept[live + 2]
            for sign, bound in ((1.0, theta - d), (-1.0, theta + d)):
                ca, cb = sign * ga - ta, sign * gb - tb
                r = count + np.arange(live.shape[0])
                add(i, -ca, r)
                add(j, ca - cb, r)
                add(k, cb, r)
                rhs.append(np.maximum(bound, 0.0) if relax else bound)
                count += live.shape[0]
    dropped, pred = _predecessors(kept, n_chain)
    if dropped.shape[0]:
        gap = chain[dropped] - chain[pred]
        room = np.maximum(0.0, _DROP - np.hypot(gap[:, 0], gap[:, 1])) / math.sqrt(2.0)
        nd = dropped.shape[0]
        for coord in (0, 1):
            for sign in (1.0, -1.0):
                e = np.zeros((nd, 2))
                e[:, coord] = sign
                r = count + np.arange(nd)
                add(dropped, e, r)
                add(pred, -e, r)
                rhs.append(room)
                count += nd
    if not rows:
        return sp.csr_matrix((0, 2 * h)), np.zeros(0)
    r_all = np.concatenate(rows)
    p_all = np.concatenate(points)
    c_all = np.concatenate(coefs)
    v = var[p_all]
    free = v >= 0
    row_idx = np.repeat(r_all[free], 2)
    col_idx = (2 * v[free][:, None] + np.arange(2)).ravel()
    g = sp.csr_matrix((c_all[free].ravel(), (row_idx, col_idx)), shape=(count, 2 * h))
    return g, np.concatenate(rhs)


def _initial_trust(chain: FloatArray) -> float:
    step = np.hypot(*np.diff(chain, axis=0).T)
    big = step[step >= turning.MIN_STEP]
    return float(np.clip(0.5 * np.median(big), 0.05, 2.0)) if big.size else 0.05


def scp(
    problem: JointProblem,
    segments: IntArray,
    prefix: FloatArray,
    taus: FloatArray,
    steps: Steps,
    options: dict[str, Any],
    trust: float | None = None,
) -> reassign.Round:
    """Trust-region steps from a feasible prefix with the assignment fixed (a :class:`Round`).

    Each step solves the QP of :func:`linearise` at the iterate; the candidate (τ's put into
    their bounds and order) is accepted only when :func:`passes`, its plug-in constraints hold
    (re-evaluated) and J (plus plug-in costs) does not rise, and the trust region grows;
    otherwise it shrinks. A start over a plug-in constraint (the turn-radius start is not
    built for them) takes the first candidate that holds them all, whatever its J. ``OPTIMAL``: an accepted step lowered J by less
    than ``scp_tol`` (relative); ``OPTIMAL_INACCURATE``: the trust region fell under 0.1 mm
    without such a step; ``MAX_ITERATIONS``: ``scp_iterations`` steps. The iterate returned
    always passes the check (the start must). ``trust`` is the first trust region [m]
    (default: half the median step); the last one is in ``extras["scp_trust"]``.
    """
    t0 = time.perf_counter()
    h = problem.horizon
    radius = problem.turn_radius
    assert radius is not None
    order = problem.order(segments)
    anchored = problem.anchor_local is not None

    def objective(y: FloatArray, tau: FloatArray) -> float:
        return problem.local_objective(y, problem.goal_points_local(segments, tau))

    def in_bounds(tau: FloatArray) -> FloatArray:
        return np.clip(tau, 0.0, 1.0) if order is None else order.project(tau)

    y = np.array(prefix, dtype=float)
    tau = in_bounds(np.asarray(taus, dtype=float))
    ok, kappa = passes(problem, y)
    if not ok:
        raise ValueError(f"scp needs a feasible start (κ·R = {kappa * radius:.6g})")
    cost, violation = steps.evaluate(np.concatenate((y.ravel(), tau)))
    outside = violation > FEASIBILITY_TOL
    j = objective(y, tau) + cost
    trust = _initial_trust(_chain(problem, y)) if trust is None else trust
    status, why = Status.MAX_ITERATIONS, "iteration cap"
    iterations = accepted = rejected = corrected = 0
    for _ in range(options["scp_iterations"]):
        x_ref = np.concatenate((y.ravel(), tau))
        st, x, its = steps.step(x_ref, *linearise(_chain(problem, y), anchored, radius), trust)
        iterations += its
        if not st.has_solution:  # the trust region cannot pull the chain back: relax
            g, rhs = linearise(_chain(problem, y), anchored, radius, True)
            st, x, more = steps.step(x_ref, g, rhs, trust)
            iterations += more
        good = False
        if st.has_solution and x is not None and np.isfinite(x).all():
            y_new = x[: 2 * h].reshape(h, 2)
            tau_new = in_bounds(x[2 * h :])
            fixed = False
            if not passes(problem, y_new)[0]:
                # Over the limit by the linearisation's error: walk it back within the limit.
                y_new, fixed = pursue(problem, y_new), True
            if y_new is not None:
                cost_new, violation = steps.evaluate(np.concatenate((y_new.ravel(), tau_new)))
                j_new = objective(y_new, tau_new) + cost_new
                good = (outside or j_new <= j + 1e-12 * max(1.0, abs(j))) and (
                    violation <= FEASIBILITY_TOL
                )
        if not good:
            rejected += 1
            if outside:  # not yet within the plug-ins: a larger region may reach them
                trust = min(_GROW * trust, _TRUST_MAX)
                continue
            trust *= _SHRINK
            if trust < _TRUST_MIN:
                status, why = Status.OPTIMAL_INACCURATE, "trust region under 0.1 mm"
                break
            continue
        accepted += 1
        corrected += fixed
        assert y_new is not None
        moved = 0.0 if fixed else float(np.abs(y_new - y).max())
        drop = math.inf if outside else j - j_new
        y, tau, j, cost, outside = y_new, tau_new, j_new, cost_new, False
        if drop <= options["scp_tol"] * max(1.0, abs(j)):
            status, why = Status.OPTIMAL, "stationary"
            break
        if moved >= 0.5 * trust:
            trust = min(_GROW * trust, _TRUST_MAX)
    message = (
        ""
        if status is Status.OPTIMAL
        else f"convex turn radius: {why} ({accepted} steps accepted, {rejected} rejected)"
    )
    if outside:
        status = Status.CONSTRAINT_VIOLATION
        message = f"convex turn radius: no step met the plug-in constraints ({why})"
    return reassign.Round(
        status,
        y,
        tau,
        iterations,
        time.perf_counter() - t0,
        message,
        extra_cost=cost,
        extras={
            "scp_accepted": accepted,
            "scp_rejected": rejected,
            "scp_corrected": corrected,
            "scp_trust": trust,
            "plugin_cost": cost,
        },
        reported=j - cost,
    )


def refine_outcome(
    problem: JointProblem,
    outcome: reassign.LoopOutcome,
    step_for: Callable[[IntArray], Steps],
    options: dict[str, Any],
) -> reassign.LoopOutcome:
    """The turn radius imposed on an R-free loop's outcome: a loop whose rounds pass the check.

    An outcome that already passes is returned as it is (the R-free optimum is feasible). Else
    the loop starts from :func:`feasible_start` of its prefix with the goal points projected
    onto G for it, and each round is :func:`scp` with the step solver of its assignment
    (``step_for(segments)``); the counts include the R-free loop's.
    """
    if not outcome.status.has_solution or passes(problem, outcome.prefix)[0]:
        return outcome
    start = feasible_start(problem, outcome.prefix)
    proj = problem.reassign(start + problem.origin)
    state: dict[str, Any] = {"trust": None}

    def solve_fixed(segments: IntArray, warm: FloatArray, taus: FloatArray) -> reassign.Round:
        if not passes(problem, warm)[0]:
            warm = feasible_start(problem, warm)
        out = scp(problem, segments, warm, taus, step_for(segments), options, state["trust"])
        # The next assignment starts where this one's trust region ended (at least 1 cm).
        state["trust"] = max(float(out.extras["scp_trust"]), 0.01)
        return out

    loop = reassign.run(
        problem,
        solve_fixed,
        max_rounds=options["max_rounds"],
        segments=proj.segments,
        taus=proj.taus,
        prefix=start,
    )
    return replace(
        loop,
        rounds=outcome.rounds + loop.rounds,
        solver_iterations=outcome.solver_iterations + loop.solver_iterations,
        solve_time=outcome.solve_time + loop.solve_time,
        message=f"QP: {outcome.message}; convex turn radius: {loop.message}",
    )


def _step_data(
    problem: JointProblem, segments: IntArray
) -> tuple[build.QPData, sp.csr_matrix, sp.csc_matrix, FloatArray, FloatArray]:
    """J's QP data of an assignment (P upper, q), P in full, and its τ rows l ≤ A·x ≤ u."""
    h = problem.horizon
    a, d = problem.segment_arrays(segments)
    prior = build.prior_term(problem.means, problem.precisions)
    smooth = build.smoothness_term(h, problem.smoothness, problem.anchor_local)
    qp = build.assemble([prior, build.goal_term(problem.lambdas, a, d), smooth])
    a_tau, l_tau, u_tau = build.constraint_rows(h, problem.order(segments))
    return qp, qp.full_hessian().tocsr(), a_tau, l_tau, u_tau


def _step_rows(
    h: int, a_tau: sp.csc_matrix, g: sp.csr_matrix, at: FloatArray
) -> tuple[sp.csc_matrix, int]:
    """The rows of a step in δx: the τ rows, the turn rows G (on δy) and the trust box."""
    m = g.shape[0]
    trust = sp.hstack((sp.identity(2 * h), sp.csr_matrix((2 * h, h))))
    return sp.vstack((a_tau, sp.hstack((g, sp.csr_matrix((m, h)))), trust), "csc"), m


def clarabel_step(problem: JointProblem) -> Callable[[IntArray], Steps]:
    """Step solvers into Clarabel (interior point): each step's QP set up and solved once.

    OSQP's ADMM needs thousands of iterations on these steps (the smoothness term and the turn
    rows of 1/‖a‖ scale; measured on U-turns: 4000 iterations and not solved where Clarabel
    takes 2–10 ms), so the convex mode solves its steps here when Clarabel is installed.
    """
    import clarabel

    h = problem.horizon
    settings = clarabel.DefaultSettings()
    settings.verbose = False

    def step_for(segments: IntArray) -> StepSolver:
        qp, full, a_tau, l_tau, u_tau = _step_data(problem, segments)

        def step(
            x_ref: FloatArray, g: sp.csr_matrix, rhs: FloatArray, trust: float
        ) -> tuple[Status, Any, int]:
            at = a_tau @ x_ref
            rows, m = _step_rows(h, a_tau, g, at)
            lo = np.concatenate((l_tau - at, np.full(m, -np.inf), np.full(2 * h, -trust)))
            up = np.concatenate((u_tau - at, rhs, np.full(2 * h, trust)))
            upper, lower = np.isfinite(up), np.isfinite(lo)
            a = sp.vstack((rows[upper], -rows[lower]), "csc")
            b = np.concatenate((up[upper], -lo[lower]))
            cones = [clarabel.NonnegativeConeT(b.shape[0])]
            solver = clarabel.DefaultSolver(qp.P, full @ x_ref + qp.q, a, b, cones, settings)
            sol = solver.solve()
            raw = str(sol.status)
            status = {"Solved": Status.OPTIMAL, "AlmostSolved": Status.OPTIMAL_INACCURATE}.get(
                raw, Status.INFEASIBLE if "Infeasible" in raw else Status.SOLVER_ERROR
            )
            x = x_ref + np.asarray(sol.x, dtype=float) if status.has_solution else None
            return status, x, int(sol.iterations)

        return Steps(step)

    return step_for


def osqp_step(problem: JointProblem, options: dict[str, Any]) -> Callable[[IntArray], Steps]:
    """Step solvers into OSQP (a new set-up per step), used when Clarabel is not installed."""
    import osqp

    from formulations.osqp_ import map_status

    h = problem.horizon
    settings = {
        "eps_abs": options.get("eps_abs", 1e-5),
        "eps_rel": options.get("eps_rel", 1e-5),
        "max_iter": options.get("max_iter", 4000),
        "polishing": False,
        "verbose": False,
    }

    def step_for(segments: IntArray) -> StepSolver:
        qp, full, a_tau, l_tau, u_tau = _step_data(problem, segments)

        def step(
            x_ref: FloatArray, g: sp.csr_matrix, rhs: FloatArray, trust: float
        ) -> tuple[Status, Any, int]:
            at = a_tau @ x_ref
            rows, m = _step_rows(h, a_tau, g, at)
            lo = np.concatenate((l_tau - at, np.full(m, -np.inf), np.full(2 * h, -trust)))
            up = np.concatenate((u_tau - at, rhs, np.full(2 * h, trust)))
            solver = osqp.OSQP()
            solver.setup(qp.P, full @ x_ref + qp.q, rows, lo, up, **settings)
            res = solver.solve(raise_error=False)
            status = map_status(res.info.status_val)
            x = None if res.x is None else x_ref + np.asarray(res.x, dtype=float)
            return status, x, int(res.info.iter)

        return Steps(step)

    return step_for


def qp_step(problem: JointProblem, options: dict[str, Any]) -> Callable[[IntArray], Steps]:
    """Clarabel's steps when it is installed (:func:`clarabel_step`), else OSQP's."""
    if importlib.util.find_spec("clarabel") is not None:
        return clarabel_step(problem)
    return osqp_step(problem, options)


# Bounds of the relaxed rows in the cvxpy problem (no row binds within 1e6 m).
_FAR = 1e6


def _cvxpy_rows_max(h: int) -> int:
    """Most rows of :func:`linearise` for H waypoints (anchored): 2 per turn, ≤ 4 per step."""
    return 2 * max(h - 1, 0) + 4 * h


def cvxpy_rows(solver: Any) -> None:
    """Give a :class:`~formulations.cvxpy_.CvxpyJointSolver` the convex mode's rows, relaxed.

    G·vec(y) ≤ b and lo ≤ y ≤ hi with G (dense), b, lo and hi parameters (the problem stays
    DPP and is compiled once); added on the first call, and set so that none binds (G = 0,
    b = 1, |y| ≤ 1e6 m) on every call, for the R-free loop. The plug-ins' constraints and costs
    stay in the same problem.
    """
    import cvxpy as cp

    h = solver.horizon
    if "turn" not in solver.extra:
        m = _cvxpy_rows_max(h)
        g, b = cp.Parameter((m, 2 * h), name="turn_rows"), cp.Parameter(m, name="turn_rhs")
        lo, hi = cp.Parameter((h, 2), name="trust_lo"), cp.Parameter((h, 2), name="trust_hi")
        rows = [g @ cp.vec(solver.y, order="C") <= b, solver.y >= lo, solver.y <= hi]
        solver.extend("turn", rows, (g, b, lo, hi))
    g, b, lo, hi = solver.extra["turn"]
    g.value = np.zeros(g.shape)
    b.value = np.ones(b.shape)
    lo.value = np.full((h, 2), -_FAR)
    hi.value = np.full((h, 2), _FAR)


def cvxpy_step(problem: JointProblem, solver: Any) -> Callable[[IntArray], Steps]:
    """Steps through a cvxpy solver with :func:`cvxpy_rows` (its plug-ins in every step).

    A step sets the rows' parameters and solves the whole problem; ``evaluate`` re-evaluates
    the plug-in constraints (:func:`formulations.cvxpy_.plugin_violation`) and costs at x.
    """
    from formulations.cvxpy_ import plugin_violation

    h = problem.horizon
    g_par, b_par, lo_par, hi_par = solver.extra["turn"]
    m = g_par.shape[0]
    origin = problem.origin

    def step_for(segments: IntArray) -> Steps:
        solver.update(segments=segments)

        def step(
            x_ref: FloatArray, g: sp.csr_matrix, rhs: FloatArray, trust: float
        ) -> tuple[Status, Any, int]:
            y_ref = x_ref[: 2 * h]
            dense = np.zeros((m, 2 * h))
            dense[: g.shape[0]] = g.toarray()
            b = np.ones(m)
            b[: g.shape[0]] = rhs + g @ y_ref
            g_par.value, b_par.value = dense, b
            lo_par.value = y_ref.reshape(h, 2) - trust
            hi_par.value = y_ref.reshape(h, 2) + trust
            sol = solver.solve()
            if not sol.status.has_solution:
                return sol.status, None, sol.iterations
            return sol.status, np.concatenate(((sol.prefix - origin).ravel(), sol.taus)), 0

        def evaluate(x: FloatArray) -> tuple[float, float]:
            if not problem.plugins:
                return 0.0, 0.0
            y, tau = x[: 2 * h].reshape(h, 2), x[2 * h :]
            goal = problem.goal_points_local(segments, tau) + origin
            solver.y.value, solver.taus.value = y, tau
            cost = float(sum(float(c.value) for c in solver.plugin_costs))
            return cost, plugin_violation(problem, y + origin, goal, tau)

        return Steps(step, evaluate)

    return step_for


def solve_after(
    problem: JointProblem,
    outcome: reassign.LoopOutcome,
    backend: str,
    setup_time: float,
    step_for: Callable[[IntArray], Steps],
    options: dict[str, Any],
    extras: dict[str, Any] | None = None,
) -> JointResult:
    """:func:`refine_outcome`, then the audited result (:func:`formulations.reassign.finish`)."""
    t0 = time.perf_counter()
    turned = refine_outcome(problem, outcome, step_for, options)
    info = {
        **(extras or {}),
        "turn_mode": "convex",
        "qp_objective": outcome.objective,
        "turn_time": time.perf_counter() - t0,
        "turn_active": turned is not outcome,
    }
    return reassign.finish(problem, turned, backend, setup_time, info)
