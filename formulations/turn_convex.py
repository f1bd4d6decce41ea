"""The convex turn-radius mode of ``osqp``, ``banded``, ``cvxpy`` and ``casadi``'s fallback (§3).

Sequential convex steps on linearised headings in a trust region, the assignment fixed, each a
QP; a step is accepted only when the exact check of :mod:`formulations.turning` passes and J
does not rise. The rows of a step are :mod:`formulations.turn_rows`' (cvxpy's form of them
:mod:`formulations.turn_cvxpy`), the check and the feasible starts
:mod:`formulations.turn_start`'s; the compiled step solver of ``osqp``'s and ``banded``'s mode
is :mod:`formulations.turn_step`.
"""

from __future__ import annotations

import functools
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
from formulations.result import FEASIBILITY_TOL, JointResult, Status
from formulations.turn_rows import Linearisation, allowance, linearise
from formulations.turn_start import (
    ACCEPT_TOL,
    LOOKS,
    Objective,
    _assess,
    _chain,
    _passes,
    feasible_start,
    passes,
    pursue,
    start_from,
    walk,
)
from us_core.validation import check_positive

__all__ = [
    "ACCEPT_TOL",
    "LOOKS",
    "OPTIONS",
    "StepSolver",
    "Steps",
    "allowance",
    "fallback",
    "feasible_start",
    "Linearisation",
    "linearise",
    "nlp_start",
    "passes",
    "pursue",
    "refine_outcome",
    "scp",
    "start_from",
    "solve_after",
    "walk",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Options of the convex mode (merged into the options of the back-ends that have it).
OPTIONS: dict[str, opt.Option] = {
    "scp_iterations": opt.Option(
        60, opt.integer(1), "cap on trust-region steps per convex turn-radius solve"
    ),
    # 1e-5 (was 1e-6): on 180 runs of the turn family (H = 60) 2 % fewer step solves, J the
    # same within 0.12 %.
    "scp_tol": opt.Option(
        1e-5, check_positive, "relative decrease of J under which the convex steps stop"
    ),
    "scp_assignments": opt.Option(
        300, opt.integer(1), "cap on the assignments one run of convex turn-radius steps visits"
    ),
}

# Trust region on y [m]: its least size, how it shrinks after a rejected step and grows after
# an accepted one that reached it, and its largest size.
_TRUST_MIN = 1e-4
# The first region: this many median steps, within 5 cm..2 m (measured on 90 runs of the turn
# family, H = 60: 4 instead of 0.5, 12 % fewer step solves and J the same or lower).
_FIRST_TRUST = 4.0
_SHRINK = 0.3
_GROW = 2.0
_TRUST_MAX = 20.0
# An accepted step that kept at least this share of the model's decrease of J (after its
# corrections) grows the region when it reached it; under the second share it shrinks it.
_GOOD = 0.5
_POOR = 0.1
# A first loop whose J is within this share over the R-free J (a lower bound, up to the
# reassignment) is kept without trying the second start. Measured on 130 runs of the turn
# family (H = 60) that ran both: the second won (by 2-36 %) only where the first ended more
# than 108 % over the R-free J (but on scene 72 of the family, R = 8, it won by 21 % where
# the first ended 62 % over).
_FAR = 0.5
# A second loop stops once it has joined the first's basin: every point within _JOIN_Y [m] of
# the first loop's end and J no lower, within _JOIN_J (relative) over the first's; or when it
# cannot reach the first's J: its gap to it over _HOPELESS times the model's decrease of its
# last step. Measured on the 66 second loops of 180 runs of the turn family (H = 60): 61 ended
# where the first did or above it, most after coming within 2 m and 5 % of its end well
# before; with both rules (and ``scp_tol`` 1e-5) 17 % fewer step solves on those runs and 19 %
# on the next 180, J within 0.3 % of the loops run out on all 360 (30 instead of 100 saved
# 7 % more, but cut a second loop's slow 3.6 % win).
_JOIN_Y = 2.0
_JOIN_J = 0.05
_HOPELESS = 100.0
# No second loop after a first that converged in fewer than _SETTLED step solves, or when the
# second start lies within _NEAR_START [m] of the first at every point (also where they are
# the same: the second loop would retrace the first). Measured on the 118 second loops of 360
# runs of the turn family (scenes 0-119, H = 60): the 12 that won (by 0.1-33 %) all followed
# a first loop of 25 or more solves from a start 6 m or more away; the rule skips 76 of the
# others (1007 of 11074 step solves, the median at R = 12 from 21 to 13), J the same on all.
_SETTLED = 20
_NEAR_START = 4.0
# Correction steps tried on a candidate over the limit before it is walked back (measured on
# 90 runs of the turn family, H = 60: one instead of two, 24 % fewer step solves, J the same).
_CORRECTIONS = 1
# ... within this share of the trust region.
_CORRECTION_TRUST = 0.3
# The least trust region [m] the steps go on with after a change of assignment.
_SWITCH_TRUST = 0.01

#: ``step(x_ref, rows, trust) -> (status, x, iterations)``: the QP of one step (local frame,
#: x = (y, τ) as :mod:`formulations.build`): J with the assignment fixed, its τ rows (bounds,
#: order), the :class:`Linearisation` ``rows`` and |y − y_ref| ≤ ``trust``; x is None on failure.
StepSolver = Callable[[FloatArray, "Linearisation", float], tuple[Status, Any, int]]


def _no_plugins(x: FloatArray) -> tuple[float, float]:
    return 0.0, 0.0


@dataclass(frozen=True)
class Steps:
    """The step solver of one assignment, and ``evaluate(x) -> (plug-in cost, violation)``."""

    step: StepSolver
    evaluate: Callable[[FloatArray], tuple[float, float]] = _no_plugins


def _initial_trust(chain: FloatArray) -> float:
    step = np.hypot(*np.diff(chain, axis=0).T)
    big = np.sort(step[step >= turning.MIN_STEP])
    if not big.size:
        return 0.05
    n = big.shape[0]  # np.median's floats: the middle one, or the mean of the two middle ones
    median = big[n // 2] if n % 2 else (big[n // 2 - 1] + big[n // 2]) / 2.0
    return min(max(float(_FIRST_TRUST * median), 0.05), 2.0)


def scp(
    problem: JointProblem,
    segments: IntArray,
    prefix: FloatArray,
    taus: FloatArray,
    steps: Steps,
    options: dict[str, Any],
    trust: float | None = None,
    hand_back: bool = False,
    step_for: Callable[[IntArray], Steps] | None = None,
    rival: tuple[FloatArray, float] | None = None,
) -> reassign.Round:
    """Trust-region steps from a feasible prefix with the assignment fixed (a :class:`Round`).

    Each step solves the QP of :func:`linearise` at the iterate. A candidate over the limit (by
    the linearisation's error, second order in the step) gets a correction step linearised at
    itself, then is walked back by :func:`pursue`; the step solves are counted in
    ``extras["scp_solves"]``. It is accepted only when :func:`passes`,
    its plug-in constraints hold (re-evaluated) and J (plus plug-in costs) does not rise. J
    is exact in the step's QP, so the model's decrease is J's at the QP's step: an accepted
    step that reached the trust region and kept half of that decrease after its corrections
    grows the region (also before a hand-back, so that the next assignment starts with it), one
    that kept under a tenth shrinks it, as a rejected one does. From a
    start over a plug-in constraint (the turn-radius start is not built for them) a step is
    accepted when it comes closer to them, whatever its J, until they hold; a round that ends
    outside them is ``CONSTRAINT_VIOLATION``. ``OPTIMAL``: the model's decrease is under
    ``scp_tol`` (relative; without plug-in costs, else the accepted step's decrease), whether
    the step is accepted or not (the iterate may sit over the rows' margin but within the
    check's, where no step lowers J); ``OPTIMAL_INACCURATE``: the trust region fell under
    0.1 mm without such a step; ``MAX_ITERATIONS``: ``scp_iterations`` steps. The iterate returned
    always passes the check (the start must). ``trust`` is the first trust region [m]
    (default: four median steps, within 5 cm..2 m); the last one is in ``extras["scp_trust"]``. With
    ``hand_back`` it also stops (``OPTIMAL``) after an accepted step whose projection onto G
    changes the assignment: the reassignment loop is the better step then. With ``step_for``
    (the step solvers of an assignment) it is that loop itself: where the steps would stop or
    hand back, the goal points move to the projection's assignment (when it changes and J does
    not rise, the plug-ins met) and the steps go on from the same iterate and trust region,
    ``scp_iterations`` steps per assignment and at most ``scp_assignments`` assignments (else
    ``MAX_ITERATIONS``); the last assignment is in ``extras["scp_segments"]``, J at each
    change and at the end in ``extras["scp_history"]``. With ``rival`` (the end of another
    run, its prefix and J, plug-in costs included) an accepted step also stops the steps where
    they can no longer end below it (:func:`_beaten`): ``OPTIMAL`` when the iterate has joined
    its basin, ``OPTIMAL_INACCURATE`` when its J is too far above for the model's decrease.
    """
    t0 = time.perf_counter()
    h = problem.horizon
    radius = problem.turn_radius
    assert radius is not None
    order = problem.order(segments)
    anchored = problem.anchor is not None
    objective = Objective(problem, segments)

    def in_bounds(tau: FloatArray) -> FloatArray:
        return build.clip(tau, 0.0, 1.0) if order is None else order.project(tau)

    y = np.array(prefix, dtype=float)
    tau = in_bounds(np.asarray(taus, dtype=float))
    chain = _chain(problem, y)  # the iterate's
    ok, kappa = _passes(problem, chain)
    if not ok:
        raise ValueError(f"scp needs a feasible start (κ·R = {kappa * radius:.6g})")
    cost, violation = _evaluate(steps, y, tau)
    off = violation  # the plug-ins' violation at the iterate
    outside = off > FEASIBILITY_TOL
    j = objective(y, tau) + cost
    trust = _initial_trust(chain) if trust is None else trust
    status, why = Status.MAX_ITERATIONS, "iteration cap"
    iterations = accepted = rejected = corrected = since = solves = 0
    history: list[float] = []
    lin_now = None  # the rows at the iterate, where known (they depend on its chain alone)
    while since < options["scp_iterations"]:
        since += 1
        x_ref = np.concatenate((y.ravel(), tau))
        if lin_now is None:
            lin_now = linearise(chain, anchored, radius)
        st, x, its = steps.step(x_ref, lin_now, trust)
        iterations += its
        solves += 1
        if not st.has_solution:  # the trust region cannot pull the chain back: relax
            lin = linearise(chain, anchored, radius, True)
            st, x, more = steps.step(x_ref, lin, trust)
            iterations += more
            solves += 1
        good = False
        model = math.inf  # the model's J at its step (J is exact in the step QP)
        if st.has_solution and x is not None and np.isfinite(x).all():
            y_new = x[: 2 * h].reshape(h, 2)
            tau_new = in_bounds(x[2 * h :])
            reach = float(np.abs(y_new - y).max())  # how far the model's step went
            model = objective(y_new, tau_new)
            fixed = False
            chain_new = _chain(problem, y_new)
            ok, lin_new = _assess(problem, chain_new)
            for _ in range(_CORRECTIONS):
                if ok:
                    break
                # Over the limit by the linearisation's error (second order in the step): a
                # correction step, linearised at the candidate, pulls it back.
                fixed = True
                x_c = np.concatenate((y_new.ravel(), tau_new))
                lin = linearise(chain_new, anchored, radius) if lin_new is None else lin_new
                st_c, x_c, its = steps.step(x_c, lin, _CORRECTION_TRUST * trust)
                iterations += its
                solves += 1
                if not st_c.has_solution or x_c is None or not np.isfinite(x_c).all():
                    break
                y_new, tau_new = x_c[: 2 * h].reshape(h, 2), in_bounds(x_c[2 * h :])
                chain_new = _chain(problem, y_new)
                ok, lin_new = _assess(problem, chain_new)
            if not ok:
                # Still over: walk it back within the limit.
                y_new, fixed, lin_new = pursue(problem, y_new), True, None
                chain_new = chain if y_new is None else _chain(problem, y_new)  # (unused if None)
            if y_new is not None:
                cost_new, violation = _evaluate(steps, y_new, tau_new)
                # J where the model's step was taken as it is: the model's (the same floats).
                j_new = (objective(y_new, tau_new) if fixed else model) + cost_new
                if outside:  # first within the plug-ins: any step that comes closer
                    good = violation <= FEASIBILITY_TOL or violation < (1.0 - 1e-3) * off
                else:
                    good = j_new <= j + 1e-12 * max(1.0, abs(j)) and violation <= FEASIBILITY_TOL
        if not good:
            rejected += 1
            if outside:  # not yet within the plug-ins: a larger region may reach them
                trust = min(_GROW * trust, _TRUST_MAX)
                continue
            if cost == 0.0 and j - model <= options["scp_tol"] * max(1.0, abs(j)):
                # The model's best is no lower than J: the iterate is stationary (it may sit
                # over the rows' margin, within the check's, and no step can lower J there).
                stop = Status.OPTIMAL, "stationary"
            else:
                trust *= _SHRINK
                if trust >= _TRUST_MIN:
                    continue
                stop = Status.OPTIMAL_INACCURATE, "trust region under 0.1 mm"
        else:
            accepted += 1
            corrected += fixed
            assert y_new is not None
            drop = math.inf if outside else j - j_new
            # The model's decrease of J (plug-in costs aside: the drop alone decides with them).
            predicted = j - cost - model if cost == cost_new == 0.0 else drop
            # The share of the model's decrease that the accepted (corrected) step kept.
            kept = drop / predicted if predicted > 0.0 else 1.0
            y, tau, j, cost, off = y_new, tau_new, j_new, cost_new, violation
            chain, lin_now = chain_new, lin_new
            outside = off > FEASIBILITY_TOL
            # The region limited a step the model predicted well: grow it (before a hand-back,
            # so that the next assignment starts with it); a poor prediction shrinks it.
            if reach >= 0.5 * trust and kept >= _GOOD:
                trust = min(_GROW * trust, _TRUST_MAX)
            elif kept < _POOR:
                trust = max(_SHRINK * trust, _TRUST_MIN)
            beaten = None if rival is None or outside else _beaten(y, j, predicted, rival)
            if beaten is not None:
                status, why = beaten
                break
            if predicted <= options["scp_tol"] * max(1.0, abs(j)):
                # The model (J exact, the rows linearised) sees no more decrease than that.
                stop = Status.OPTIMAL, "stationary"
            elif (
                step_for is None
                and hand_back
                and not reassign.same_assignment(
                    problem.reassigned(y + problem.origin)[0], segments
                )
            ):
                # The goal points want other segments: the reassignment loop moves them first.
                stop = Status.OPTIMAL, "assignment changes"
            elif step_for is None or outside:
                continue
            else:
                stop = None  # on, with the projection's assignment where it changes
        moved = (
            None
            if step_for is None or outside
            else _switch(problem, y, (segments, steps, objective), j, step_for)
        )
        if moved is None:
            if stop is None:
                continue
            status, why = stop
            break
        # The back-ends' options have the cap; a bare options dict, max_rounds.
        cap = options["scp_assignments"] if "scp_assignments" in options else options["max_rounds"]
        if len(history) + 1 >= cap:
            status, why = Status.MAX_ITERATIONS, "assignment still changing at scp_assignments"
            break
        history.append(j)
        segments, tau, steps, j, cost, off, objective = moved
        order = problem.order(segments)
        trust, since = max(trust, _SWITCH_TRUST), 0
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
            "scp_solves": solves,
            "scp_trust": trust,
            "scp_stop": why,
            "plugin_cost": cost,
            "scp_segments": segments,
            "scp_history": (*history, j),
        },
        reported=j - cost,
    )


def _beaten(
    y: FloatArray, j: float, predicted: float, rival: tuple[FloatArray, float]
) -> tuple[Status, str] | None:
    """Why steps at ``y`` (local prefix, J, the model's last decrease) cannot end below ``rival``.

    Every point within :data:`_JOIN_Y` of the rival's prefix and J within :data:`_JOIN_J` over
    its J: they end in the same basin (``OPTIMAL``); J over the rival's by more than
    :data:`_HOPELESS` model decreases (``OPTIMAL_INACCURATE``); else None.
    """
    y_end, j_end = rival
    if j < j_end:
        return None
    if j <= j_end + _JOIN_J * max(1.0, abs(j_end)) and np.abs(y - y_end).max() <= _JOIN_Y:
        return Status.OPTIMAL, "joins the first loop"
    if j - j_end > _HOPELESS * predicted:
        return Status.OPTIMAL_INACCURATE, "cannot reach the first loop's J"
    return None


def _switch(
    problem: JointProblem,
    y: FloatArray,
    now: tuple[IntArray, Steps, Objective],
    j: float,
    step_for: Callable[[IntArray], Steps],
) -> tuple[IntArray, FloatArray, Steps, float, float, float, Objective] | None:
    """The projection's assignment at ``y`` where it changes, J does not rise, plug-ins hold.

    (segments, τ, its steps, J with plug-in costs, cost, violation, its :class:`Objective`);
    else None. ``now``: the current assignment's segments, steps and :class:`Objective`.
    Steps without plug-ins (the compiled and Clarabel ones, whose ``step_for`` only sets up)
    are asked for the new assignment only once it is taken; others (cvxpy's, which moves its
    problem to the assignment) before its J, as they always were.
    """
    segments, steps, objective = now
    # Seeded with the current segments (the compiled search prunes with them): the same
    # numbers as without.
    new, taus = problem.reassigned(y + problem.origin, None if problem.monotone else segments)
    if reassign.same_assignment(new, segments):
        return None
    lazy = steps.evaluate is _no_plugins
    if not lazy:
        steps = step_for(new)
    cost, violation = _evaluate(steps, y, taus)
    moved = objective.moved(problem, new)
    j_new = moved(y, taus) + cost
    if violation > FEASIBILITY_TOL or j_new > j + 1e-12 * max(1.0, abs(j)):
        return None
    return new, taus, step_for(new) if lazy else steps, j_new, cost, violation, moved


def _evaluate(steps: Steps, y: FloatArray, tau: FloatArray) -> tuple[float, float]:
    """``steps.evaluate`` at (y, τ); (0, 0) without plug-ins, without building x."""
    if steps.evaluate is _no_plugins:
        return 0.0, 0.0
    return steps.evaluate(np.concatenate((y.ravel(), tau)))


def refine_outcome(
    problem: JointProblem,
    outcome: reassign.LoopOutcome,
    step_for: Callable[[IntArray], Steps],
    options: dict[str, Any],
) -> reassign.LoopOutcome:
    """The turn radius imposed on an R-free loop's outcome: a loop whose rounds pass the check.

    An outcome that already passes is returned as it is (the R-free optimum is feasible). Else
    the loop starts from :func:`feasible_start` of its prefix (the least-J look-ahead), the goal
    points projected onto G for it, and each round is :func:`scp` with the step solver of its
    assignment (``step_for(segments)``). When that loop does not converge or ends more than
    50 % over the R-free J (a lower bound, up to the reassignment), a second loop starts from
    :func:`start_from` (the pursuit without look-ahead) and the better is kept; after a first
    loop that converged, the second stops where it can no longer end below it (``rival`` of
    :func:`scp`), and it is not run after a first loop that converged in few step solves or
    from a start near the first's (:data:`_SETTLED`). The two starts in the other order, the
    second loop past 0.5 % over the R-free J, took 1.3× the step solves for the same J on 180
    runs of the turn family (H = 60; the least-J start ends a median 13 steps from its start,
    the other 22). The counts include the R-free loop's and both loops'.
    """
    if not outcome.status.has_solution or passes(problem, outcome.prefix)[0]:
        return outcome
    start = feasible_start(problem, outcome.prefix)
    loops = [_loop(problem, start, step_for, options)]
    bound = _total(outcome)  # J without the radius: a lower bound, up to the reassignment
    first = loops[0]
    if first.status is not Status.OPTIMAL or _total(first) > bound + _FAR * abs(bound):
        converged = first.status is Status.OPTIMAL and first.prefix is not None
        rival = (first.prefix, _total(first)) if converged else None
        other = start_from(problem, outcome.prefix)
        if not (converged and _settled(first, start, other)):
            loops.append(_loop(problem, other, step_for, options, rival))
    done = [lp for lp in loops if lp.status.has_solution] or loops
    loop = min(done, key=_total)
    return replace(
        loop,
        rounds=outcome.rounds + sum(lp.rounds for lp in loops),
        solver_iterations=outcome.solver_iterations + sum(lp.solver_iterations for lp in loops),
        solve_time=outcome.solve_time + sum(lp.solve_time for lp in loops),
        message=f"QP: {outcome.message}; convex turn radius: {loop.message}",
    )


def _settled(first: reassign.LoopOutcome, start: FloatArray, other: FloatArray) -> bool:
    """Whether a converged first loop leaves nothing to the second start (:data:`_SETTLED`)."""
    solves = first.last.extras.get("scp_solves", 0) if first.last is not None else 0
    return solves < _SETTLED or float(np.abs(other - start).max()) < _NEAR_START


def _total(outcome: reassign.LoopOutcome) -> float:
    """J plus plug-in costs of a loop's outcome (∞ without an accepted round)."""
    return outcome.history[-1] if outcome.history else math.inf


def _loop(
    problem: JointProblem,
    start: FloatArray,
    step_for: Callable[[IntArray], Steps],
    options: dict[str, Any],
    rival: tuple[FloatArray, float] | None = None,
) -> reassign.LoopOutcome:
    """The reassignment loop from one feasible start: :func:`scp` with ``step_for``.

    The goal points projected onto G for the start, then one run of steps that moves them to
    the projection's assignment where it changes: the steps and J of a reassignment loop of
    :func:`scp` rounds that each end at such a change (the same on 180 runs of the turn
    family, H = 60), without the rounds' cap of ``max_rounds`` (``scp_assignments``, 300;
    with :func:`refine_outcome`'s second loop where the first does not converge: on the
    family's 600 runs, 5 instead of 10 ``MAX_ITERATIONS``, J lower on 5, never higher).
    ``rounds`` counts the assignments; ``rival`` is :func:`scp`'s.
    """
    segments, taus = problem.reassigned(start + problem.origin)
    out = scp(
        problem, segments, start, taus, step_for(segments), options, step_for=step_for, rival=rival
    )
    last = out.extras["scp_segments"]
    history = out.extras["scp_history"]
    if not out.status.has_solution or out.prefix is None or out.taus is None:
        return reassign.LoopOutcome.failed(
            out.status,
            last,
            rounds=len(history),
            solver_iterations=out.iterations,
            solve_time=out.solve_time,
            message=out.message,
            last=out,
        )
    stop = out.extras["scp_stop"]
    return reassign.LoopOutcome(
        out.status,
        last,
        out.taus,
        out.prefix,
        out.reported,
        history,
        len(history),
        out.iterations,
        out.solve_time,
        f"{stop} after {len(history)} assignment(s)" + (f"; {out.message}" if out.message else ""),
        out.status is Status.OPTIMAL,
        out,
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


def _one_sided(a_tau: sp.csc_matrix, l_tau: FloatArray, u_tau: FloatArray, h: int) -> Any:
    """The fixed rows of every step as A·δx ≤ b (COO), and b's parts, for Clarabel.

    τ rows with a finite upper bound, then with a finite lower bound (negated), then the trust
    box on δy (I and −I); b = (u − A·x_ref, −(l − A·x_ref), trust, trust) in that order.
    """
    upper, lower = np.flatnonzero(np.isfinite(u_tau)), np.flatnonzero(np.isfinite(l_tau))
    t = sp.vstack((a_tau[upper], -a_tau[lower])).tocoo()
    n_t = upper.shape[0] + lower.shape[0]
    eye = np.arange(2 * h)
    rows = np.concatenate((t.row, n_t + eye, n_t + 2 * h + eye))
    cols = np.concatenate((t.col, eye, eye))
    vals = np.concatenate((t.data, np.ones(2 * h), -np.ones(2 * h)))
    return rows, cols, vals, upper, lower, n_t + 4 * h


def clarabel_step(problem: JointProblem) -> Callable[[IntArray], Steps]:
    """Step solvers into Clarabel (interior point): each step's QP set up and solved once.

    OSQP's ADMM needs thousands of iterations on these steps (the smoothness term and the turn
    rows of 1/‖a‖ scale; measured on U-turns: 4000 iterations and not solved where Clarabel
    takes 2–10 ms), so the convex mode solves its steps with Clarabel.
    """
    import clarabel

    h = problem.horizon
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    for name in ("tol_gap_abs", "tol_gap_rel", "tol_feas"):
        setattr(settings, name, 1e-7)

    def step_for(segments: IntArray) -> Steps:
        qp, full, a_tau, l_tau, u_tau = _step_data(problem, segments)
        rows, cols, vals, upper, lower, m_fixed = _one_sided(a_tau, l_tau, u_tau, h)

        def step(x_ref: FloatArray, lin: Linearisation, trust: float) -> tuple[Status, Any, int]:
            g = lin.g.tocoo()
            at = a_tau @ x_ref
            a = sp.csc_matrix(
                (
                    np.concatenate((vals, g.data)),
                    (np.concatenate((rows, m_fixed + g.row)), np.concatenate((cols, g.col))),
                ),
                shape=(m_fixed + g.shape[0], 3 * h),
            )
            b = np.concatenate(
                ((u_tau - at)[upper], (at - l_tau)[lower], np.full(4 * h, trust), lin.rhs)
            )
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


def fast_step(problem: JointProblem) -> Callable[[IntArray], Steps]:
    """The compiled interior point's steps with numba, else Clarabel's (Clarabel installed).

    :func:`formulations.turn_step.ipm_step`: each step solved by the compiled interior point,
    Clarabel where it does not finish; measured on 124 steps of the turn family (H = 60): the
    same x within 4e-4 m, J of the step never above Clarabel's by more than 2e-8, at 0.45× its
    CPU time (kernel alone, same run) with a banded Cholesky; its envelope Cholesky since then
    takes the same steps to the bit at 0.18× the banded one's CPU time (149 family steps).
    """
    from formulations import turn_step

    return turn_step.ipm_step(problem)


@functools.cache
def _clarabel_installed() -> bool:
    """Whether Clarabel can be imported (looked up once: it is not imported until needed)."""
    return importlib.util.find_spec("clarabel") is not None


def qp_step(problem: JointProblem, backend: str) -> Callable[[IntArray], Steps]:
    """:func:`fast_step`'s steps; without Clarabel, the mode is unavailable."""
    if not _clarabel_installed():
        from formulations.registry import BackendUnavailableError, available_backends

        raise BackendUnavailableError(
            backend, "its turn-radius mode needs the package clarabel", available_backends()
        )
    return fast_step(problem)


def nlp_start(
    problem: JointProblem, qp: reassign.LoopOutcome, options: dict[str, Any]
) -> reassign.LoopOutcome:
    """Where ``casadi``'s NLP starts: the QP loop's outcome, or the convex mode's from it.

    The convex one with ``nlp_start="convex"`` (casadi's default; Clarabel installed) when it
    has a solution. From it, with IPOPT's bound push at 1e-8, the first NLP call on the turn
    family (H = 60) takes a median of 10 iterations against 55 from the QP's.
    """
    if options["nlp_start"] != "convex" or not _clarabel_installed():
        return qp
    convex = refine_outcome(problem, qp, fast_step(problem), options)
    return convex if convex.status.has_solution else qp


def fallback(
    problem: JointProblem,
    qp: reassign.LoopOutcome,
    nlp: reassign.LoopOutcome,
    options: dict[str, Any],
    start: reassign.LoopOutcome | None = None,
) -> reassign.LoopOutcome:
    """The NLP's outcome, or the convex mode's where the NLP found no solution.

    For ``casadi``: an IPOPT run that ends without a verified solution (restoration failure,
    iteration cap over the limit) is replaced by :func:`refine_outcome` of the QP loop (when
    Clarabel is installed; ``start``, the NLP's start, when it is the convex mode's already),
    whose rounds all pass the check; its counts exclude the QP loop's.
    """
    if nlp.status.has_solution or not _clarabel_installed():
        return nlp
    convex = start if start is not None and start is not qp else None
    if convex is None:
        convex = refine_outcome(problem, qp, fast_step(problem), options)
    if not convex.status.has_solution:
        return nlp
    return replace(
        convex,
        rounds=convex.rounds - qp.rounds + nlp.rounds,
        solver_iterations=convex.solver_iterations - qp.solver_iterations + nlp.solver_iterations,
        solve_time=convex.solve_time - qp.solve_time + nlp.solve_time,
        message=f"{nlp.message}; the convex mode instead: {convex.message}",
    )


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
