"""The reassignment loop shared by the heuristic back-ends, and the result it returns.

Start from the exact per-waypoint assignment (under monotone progress the exact monotone one,
:attr:`formulations.problem.JointProblem.start`); solve the convex program with the assignment
fixed; reassign each g_t to its best segment for the new prefix (the projection Π_G(y_t), or
under monotone progress the best goal points in order, :meth:`JointProblem.reassign`; neither
raises J, and the second is never out of order); repeat until the assignment stops changing or
``max_rounds`` solves. Until a round is accepted, a round whose arrays violate a constraint (an
NLP iterate over the turn radius) is rejected but still reassigned from, so the loop can leave
an assignment where the solver fails. A first round that is infeasible *under its assignment*
(plug-in constraints that the assigned segments cannot meet) is not the program's
infeasibility: a back-end may supply a :data:`Recover` that proves the program infeasible or
proposes other assignments, which are tried in turn; when none is feasible the result says so
(``Status.NO_FEASIBLE_ASSIGNMENT``), never ``INFEASIBLE`` without a proof.
A round whose J (plus any plug-in cost) is above the previous round's is rejected and the loop
stops with the previous one, so the returned J never exceeds that of an earlier round, even with
an inexact solver. A back-end supplies one function, *solve with the assignment fixed*, as a
:data:`SolveFixed`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formulations.problem import JointProblem
from formulations.result import JointResult, Status, audited, result_from
from us_core.extension import full_path, full_path_checked

__all__ = [
    "LoopOutcome",
    "Recover",
    "Recovery",
    "Round",
    "SolveFixed",
    "finish",
    "result_of",
    "run",
    "same_assignment",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class Round:
    """Outcome of one solve with the assignment fixed (local frame)."""

    status: Status
    prefix: FloatArray | None
    taus: FloatArray | None
    iterations: int
    solve_time: float
    message: str = ""
    extra_cost: float = 0.0
    extras: Mapping[str, Any] = field(default_factory=dict)
    #: J of this round as the solver itself reported it (NaN: none).
    reported: float = math.nan
    #: g_t − origin of ``taus`` on the round's segments, when the back-end has them (the
    #: floats of :meth:`JointProblem.goal_points_local`); None: computed by the loop.
    goal_points: FloatArray | None = None


#: ``solve_fixed(segments, warm_prefix_local, warm_taus) -> Round``.
SolveFixed = Callable[[IntArray, FloatArray, FloatArray], Round]


@dataclass(frozen=True, eq=False)
class Recovery:
    """What a back-end knows when the start assignment is infeasible.

    ``proven``: the program itself is infeasible (e.g. its convex relaxation over every
    assignment is); ``candidates``: other assignments (segments, τ's, local prefix) to try,
    best first; ``message`` says how they were found.
    """

    proven: bool
    candidates: tuple[tuple[IntArray, FloatArray, FloatArray], ...]
    message: str
    solve_time: float = 0.0


#: ``recover(segments) -> Recovery``, called once when the first round (with these segments)
#: is infeasible.
Recover = Callable[[IntArray], Recovery]


@dataclass(frozen=True, eq=False)
class LoopOutcome:
    """The best accepted round of the loop, and how the loop went."""

    status: Status
    segments: IntArray
    taus: FloatArray
    prefix: FloatArray  # local frame
    objective: float  # J (without plug-in costs)
    history: tuple[float, ...]
    rounds: int
    solver_iterations: int
    solve_time: float
    message: str
    converged: bool
    last: Round | None
    #: g_t − origin of the best round, which ``objective`` was computed from (None: not kept).
    goal_points: FloatArray | None = None

    @classmethod
    def failed(
        cls,
        status: Status,
        segments: IntArray,
        *,
        rounds: int,
        solver_iterations: int,
        solve_time: float,
        message: str,
        last: Round | None = None,
    ) -> LoopOutcome:
        """An outcome without a solution and no history.

        The arrays are NaN, except for a ``CONSTRAINT_VIOLATION`` round, whose arrays are kept
        for inspection.
        """
        h = segments.shape[0]
        taus, prefix = np.full(h, np.nan), np.full((h, 2), np.nan)
        if status is Status.CONSTRAINT_VIOLATION and last is not None:
            if last.prefix is not None and last.taus is not None:
                taus, prefix = last.taus, last.prefix
        return cls(
            status,
            segments,
            taus,
            prefix,
            math.nan,
            (),
            rounds,
            solver_iterations,
            solve_time,
            message,
            False,
            last,
        )


def run(
    problem: JointProblem,
    solve_fixed: SolveFixed,
    *,
    max_rounds: int,
    segments: IntArray | None = None,
    taus: FloatArray | None = None,
    prefix: FloatArray | None = None,
    recover: Recover | None = None,
) -> LoopOutcome:
    """Run solve → reassign rounds from an assignment (default: :attr:`JointProblem.start`).

    ``recover`` is asked once when the first round is ``INFEASIBLE`` (see the module
    docstring); its candidates take rounds of ``max_rounds`` like any other.
    """
    if segments is None or taus is None:
        start = problem.start
        seg = start.segments if segments is None else segments
        tau = start.taus if taus is None else taus
    else:
        seg, tau = segments, taus
    warm = problem.start_prefix if prefix is None else prefix
    history: list[float] = []
    best: Round | None = None
    best_seg = seg
    best_j = math.nan
    best_goal: FloatArray | None = None
    best_total = math.inf
    best_round = 0
    rejected = 0
    iterations = 0
    solve_time = 0.0
    message = ""
    converged = False
    rounds = 0
    recovery: Recovery | None = None
    pending: list[tuple[IntArray, FloatArray, FloatArray]] = []
    for r in range(1, max_rounds + 1):
        out = solve_fixed(seg, warm, tau)
        rounds = r
        iterations += out.iterations
        solve_time += out.solve_time
        if not out.status.has_solution or out.prefix is None or out.taus is None:
            detail = out.message or out.status.value
            if best is None and r < max_rounds and _violating(out):
                # Not accepted, but its projection is a new assignment to try from there.
                assert out.prefix is not None
                new_seg, new_tau = problem.reassigned(out.prefix + problem.origin)
                if not same_assignment(new_seg, seg):
                    seg, tau, warm = new_seg, new_tau, out.prefix
                    rejected += 1
                    continue
            if best is None and out.status is Status.INFEASIBLE and recover is not None:
                if recovery is None:
                    recovery = recover(seg)
                    solve_time += recovery.solve_time
                    pending = list(recovery.candidates)
                if not recovery.proven and pending and r < max_rounds:
                    seg, tau, warm = pending.pop(0)
                    continue
                tried = len(recovery.candidates) - len(pending)
                status = Status.INFEASIBLE if recovery.proven else Status.NO_FEASIBLE_ASSIGNMENT
                what = (
                    "infeasible"
                    if recovery.proven
                    else f"no feasible assignment found (the start and {tried} candidate(s))"
                )
                return LoopOutcome.failed(
                    status,
                    seg,
                    rounds=r,
                    solver_iterations=iterations,
                    solve_time=solve_time,
                    message=f"{what}: {recovery.message}; last round: {detail}",
                    last=out,
                )
            if best is None:
                return LoopOutcome.failed(
                    out.status,
                    seg,
                    rounds=r,
                    solver_iterations=iterations,
                    solve_time=solve_time,
                    message=detail,
                    last=out,
                )
            message = f"round {r}: {detail}; kept round {best_round}"
            break
        goal_local = out.goal_points
        if goal_local is None:
            goal_local = problem.goal_points_local(seg, out.taus)
        j = problem.local_objective(out.prefix, goal_local)
        total = j + out.extra_cost
        if best is not None and total > best_total:
            message = (
                f"round {r} raised J from {best_total:.9g} to {total:.9g}; kept round {best_round}"
            )
            break
        best, best_seg, best_j, best_total, best_round = out, seg, j, total, r
        best_goal = goal_local
        history.append(total)
        new_seg, new_tau = problem.reassigned(out.prefix + problem.origin)
        if same_assignment(new_seg, seg):
            converged = True
            message = f"assignment stationary after {r} round(s)"
            if rejected:
                message += f" ({rejected} first rejected: over a constraint)"
            break
        seg, tau, warm = new_seg, new_tau, out.prefix
    assert best is not None  # the first round either succeeded or returned above
    status = best.status
    if not converged and not message:
        status = Status.MAX_ITERATIONS
        message = f"assignment still changing after max_rounds = {max_rounds} round(s)"
    if best.message:
        message = f"{message}; {best.message}"
    if recovery is not None:
        tried = len(recovery.candidates) - len(pending)
        message = (
            f"{message}; the start assignment was infeasible, the first feasible one was "
            f"candidate {tried} of {len(recovery.candidates)} ({recovery.message})"
        )
    assert best.prefix is not None and best.taus is not None
    return LoopOutcome(
        status,
        best_seg,
        best.taus,
        best.prefix,
        best_j,
        tuple(history),
        rounds,
        iterations,
        solve_time,
        message,
        converged,
        best,
        best_goal,
    )


def same_assignment(a: IntArray, b: IntArray) -> bool:
    """Equal assignments (``np.array_equal`` of two int arrays, without its overhead)."""
    return a.shape == b.shape and bool((a == b).all())


def _violating(out: Round) -> bool:
    """A round whose arrays exist but violate a constraint (not accepted, but informative)."""
    return (
        out.status is Status.CONSTRAINT_VIOLATION
        and out.prefix is not None
        and out.taus is not None
        and bool(np.isfinite(out.prefix).all())
    )


def finish(
    problem: JointProblem,
    outcome: LoopOutcome,
    backend: str,
    setup_time: float,
    extras: Mapping[str, Any] | None = None,
) -> JointResult:
    """Move the outcome back to world coordinates, add the us_core path, recompute J, audit.

    The result is :func:`formulations.result.audited`: a solution whose arrays violate a
    constraint beyond tolerance is returned as ``CONSTRAINT_VIOLATION``.
    """
    info: dict[str, Any] = {"converged": outcome.converged}
    if outcome.last is not None:
        info.update(outcome.last.extras)
    if extras:
        info.update(extras)
    return result_of(
        problem,
        outcome.status,
        outcome.segments,
        outcome.taus,
        outcome.prefix,
        outcome.goal_points,
        outcome.objective,
        backend=backend,
        rounds=outcome.rounds,
        solver_iterations=outcome.solver_iterations,
        setup_time=setup_time,
        solve_time=outcome.solve_time,
        history=outcome.history,
        message=outcome.message,
        extras=info,
        reported=math.nan if outcome.last is None else outcome.last.reported,
    )


def result_of(
    problem: JointProblem,
    status: Status,
    segments: IntArray,
    taus: FloatArray,
    prefix_local: FloatArray,
    goal_local: FloatArray | None,
    objective: float,
    *,
    backend: str,
    rounds: int,
    solver_iterations: int,
    setup_time: float,
    solve_time: float,
    history: tuple[float, ...],
    message: str,
    extras: dict[str, Any],
    reported: float,
    prefix_world: FloatArray | None = None,
) -> JointResult:
    """:func:`finish` of a loop's best round given as its parts (no :class:`LoopOutcome`).

    ``objective`` is J of ``prefix_local`` and ``goal_local`` (recomputed when ``goal_local``
    is None). ``prefix_world``, when the caller has it, is ``prefix_local + problem.origin``
    as :meth:`JointProblem.reassigned` has checked it (finite, within us_core's coordinate
    limit: so is ``prefix_local`` then), which the path then takes unchecked.
    """
    h = problem.horizon
    if (prefix_world is not None or np.isfinite(prefix_local).all()) and np.isfinite(taus).all():
        # A solution, or the arrays of a violation kept for inspection (no path to track).
        if goal_local is None:
            goal_local = problem.goal_points_local(segments, taus)
            objective = problem.local_objective(prefix_local, goal_local)
        prefix = prefix_local + problem.origin if prefix_world is None else prefix_world
        goal_points = goal_local + problem.origin
        if not status.has_solution:
            path = np.full((h, 2), np.nan)
        elif prefix_world is None:
            path = full_path(prefix, problem.goal, problem.params)
        else:
            path = full_path_checked(prefix, problem.goal, problem.params)
    else:
        prefix = np.full((h, 2), np.nan)
        goal_points = prefix.copy()
        taus = np.full(h, np.nan)
        objective = math.nan
        path = prefix.copy()
    return audited(
        result_from(
            {
                "prefix": prefix,
                "goal_points": goal_points,
                "segments": segments,
                "taus": taus,
                "objective": objective,
                "status": status,
                "backend": backend,
                "iterations": rounds,
                "solver_iterations": solver_iterations,
                "setup_time": setup_time,
                "solve_time": solve_time,
                "path": path,
                "lambdas": problem.lambdas,
                "breakaway": problem.stitched.breakaway,
                "history": history,
                "message": message,
                "extras": extras,
                "problem": problem,
                "solver_objective": reported,
                "certificate": None,
            }
        )
    )
