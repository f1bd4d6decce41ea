"""The ``banded`` back-end's compiled reassignment loop, its inputs and results: one or many actors.

:mod:`formulations._banded_loop_numba` runs the loop (no monotone progress; without numba,
:mod:`formulations.banded_loop`, whose result is built here alike); here are the
arrays it takes from a :class:`JointProblem`, the :class:`JointResult` of its outcome (the last
assignment checked by us_core's projection), and the batch of :func:`solve_many`: the loops of
all actors in one compiled call over their stacked rows, the same kernel on the same numbers.
"""

from __future__ import annotations

import time
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formulations import banded_loop, banded_many, caching, reassign
from formulations.problem import JointProblem
from formulations.result import JointResult, Status
from us_core.stitch import StitchedBatch

__all__ = ["loop_inputs", "loop_result", "outcome_one", "solve_many", "solve_numpy", "solve_one"]

FloatArray = NDArray[np.float64]


def _kernel() -> ModuleType:
    """The compiled loop (the callers check that numba is in use)."""
    lp = caching.compiled("_banded_loop_numba")
    if lp is None:
        raise RuntimeError("the compiled banded loop needs numba")
    return lp


def loop_inputs(problem: JointProblem) -> tuple[Any, ...]:
    """The per-actor inputs of the compiled loop: waypoint arrays, anchor, origin, goal rows."""
    first = problem.start
    goal = problem.goal
    anchor = problem.anchor_local
    rows = list(goal.packed.kernel_rows[:5])  # start x, y, vector x, y, 1/length² (row 0)
    return (
        problem.means, problem.precisions, problem.lambdas,
        np.zeros(2) if anchor is None else anchor, anchor is not None, problem.origin,
        rows, goal.num_segments, first.segments, first.taus, problem.start_prefix,
    )  # fmt: skip


def _run_one(
    problem: JointProblem, options: dict[str, Any], start: float
) -> tuple[tuple[Any, ...], float, float]:
    """``run_loop``'s outcome of one problem, its setup time (from ``start``) and solve time."""
    lp = _kernel()
    means, prec, lam, anchor, has_anchor, origin, rows, nseg, seg0, tau0, prefix0 = loop_inputs(
        problem
    )
    setup_time = time.perf_counter() - start
    t0 = time.perf_counter()
    out = lp.run_loop(
        means, prec, lam, problem.smoothness, anchor, has_anchor, origin, *rows, nseg, seg0,
        tau0, prefix0, options["max_rounds"], options["max_iter"],
    )  # fmt: skip
    return out, setup_time, time.perf_counter() - t0


def solve_one(problem: JointProblem, options: dict[str, Any], start: float) -> JointResult | None:
    """The reassignment loop of one problem as one compiled call (None: see :func:`loop_result`)."""
    out, setup_time, solve_time = _run_one(problem, options, start)
    return loop_result(problem, options, out, setup_time, solve_time)


def outcome_one(
    problem: JointProblem, options: dict[str, Any], start: float
) -> tuple[reassign.LoopOutcome, float] | None:
    """:func:`solve_one`'s loop as the shared loop's outcome, and its setup time (or None).

    What :func:`formulations.turn_convex.solve_after` goes on from under a turn radius: the
    same numbers as :func:`loop_result` would give a result of (``extras`` of the best round:
    ``kkt`` and ``primal``; the result's ``kernel`` is the caller's). None where
    :func:`loop_result` is None.
    """
    out, setup_time, solve_time = _run_one(problem, options, start)
    loop = _loop_of(problem, options, out, solve_time)
    if loop is None:
        return None
    if isinstance(loop, reassign.LoopOutcome):
        return loop, setup_time
    status, seg, taus, prefix, goal_local, best_j, history, message, extras, world = loop
    rounds, iters = int(out[1]), int(out[2])
    kept = {"kkt": extras["kkt"], "primal": extras["primal"]}
    last = reassign.Round(
        status, prefix, taus, iters, solve_time, extras=kept, reported=float(out[8]),
        goal_points=goal_local,
    )  # fmt: skip
    outcome = reassign.LoopOutcome(
        status, seg, taus, prefix, best_j, history, rounds, iters, solve_time, message,
        bool(extras["converged"]), last, goal_local,
    )  # fmt: skip
    return outcome, setup_time


def _loop_of(
    problem: JointProblem,
    options: dict[str, Any],
    out: tuple[Any, ...],
    solve_time: float,
    checked: bool = False,
) -> reassign.LoopOutcome | tuple[Any, ...] | None:
    """The parts of one compiled loop's outcome ``out`` (None: refused).

    A failed :class:`LoopOutcome`, or (status, segments, τ, local prefix, local goal points,
    J, history, message, extras, world prefix or None); None when us_core's projection of the
    last prefix disagrees with the kernel's. ``checked``: the loop reassigned by us_core's
    projection itself (:mod:`formulations.banded_loop`), which is then not asked again.
    """
    lp = banded_loop  # the stop codes (the compiled loop's own, the same values)
    stop, rounds, iters = int(out[0]), int(out[1]), int(out[2])
    best_round, code = int(out[4]), int(out[5])
    seg, taus, prefix, goal_local = out[9:13]
    failed = "the banded factorisation failed"
    if stop == lp.FAILED_FIRST:
        last_kkt, last_primal = float(out[13]), bool(out[14])
        last = reassign.Round(
            Status.SOLVER_ERROR, None, None, iters, solve_time, failed,
            extras={"kkt": last_kkt, "primal": last_primal},
        )  # fmt: skip
        return reassign.LoopOutcome.failed(
            Status.SOLVER_ERROR, seg, rounds=rounds, solver_iterations=iters,
            solve_time=solve_time, message=failed, last=last,
        )  # fmt: skip
    converged = stop == lp.CONVERGED
    world = None  # the world prefix, checked by the projection (converged only)
    if converged:
        world = prefix + problem.origin
        if not checked and not reassign.same_assignment(problem.reassigned(world, seg)[0], seg):
            return None
    history = out[3]
    status = Status.OPTIMAL if code == 0 else Status.MAX_ITERATIONS
    best_j = float(history[-1])
    if converged:
        message = f"assignment stationary after {rounds} round(s)"
    elif stop == lp.FAILED_LATER:
        message = f"round {rounds}: {failed}; kept round {best_round}"
    elif stop == lp.RAISED:
        message = (
            f"round {rounds} raised J from {best_j:.9g} to {float(out[15]):.9g}; "
            f"kept round {best_round}"
        )
    else:
        status = Status.MAX_ITERATIONS
        message = f"assignment still changing after max_rounds = {options['max_rounds']} round(s)"
    if code != 0:
        message += f"; active set still changing after max_iter = {options['max_iter']} iterations"
    extras = {"converged": converged, "kkt": float(out[6]), "primal": bool(out[7])}
    history_t = tuple(history.tolist())
    return status, seg, taus, prefix, goal_local, best_j, history_t, message, extras, world


def loop_result(
    problem: JointProblem,
    options: dict[str, Any],
    out: tuple[Any, ...],
    setup_time: float,
    solve_time: float,
    kernel: str = "numba",
) -> JointResult | None:
    """The result of one compiled loop's outcome ``out`` (``run_loop``'s tuple), or None.

    None when us_core's projection of the last prefix disagrees with the kernel's.
    ``kernel="numpy"``: the outcome of :func:`formulations.banded_loop.run_loop`, whose last
    assignment is us_core's projection already.
    """
    loop = _loop_of(problem, options, out, solve_time, checked=kernel == "numpy")
    if loop is None:
        return None
    if isinstance(loop, reassign.LoopOutcome):
        return reassign.finish(problem, loop, "banded", setup_time, {"kernel": kernel})
    status, seg, taus, prefix, goal_local, best_j, history, message, extras, world = loop
    # reassign.finish of the LoopOutcome of this loop, its parts passed as they are.
    return reassign.result_of(
        problem, status, seg, taus, prefix, goal_local, best_j, backend="banded",
        rounds=int(out[1]), solver_iterations=int(out[2]), setup_time=setup_time,
        solve_time=solve_time, history=history, message=message,
        extras={**extras, "kernel": kernel}, reported=float(out[8]), prefix_world=world,
    )  # fmt: skip


def solve_numpy(problem: JointProblem, options: dict[str, Any], start: float) -> JointResult:
    """The loop of :func:`formulations.banded.solve` without numba (no monotone progress).

    :func:`formulations.banded_loop.run_loop`, its result as :func:`loop_result` builds it
    (never refused: its last assignment is us_core's projection already).
    """
    setup_time = time.perf_counter() - start
    t0 = time.perf_counter()
    out = banded_loop.run_loop(problem, options["max_rounds"], options["max_iter"])
    solve_time = time.perf_counter() - t0
    res = loop_result(problem, options, out, setup_time, solve_time, "numpy")
    assert res is not None
    return res


def solve_many(
    problems: list[JointProblem],
    options: dict[str, Any],
    setup_share: float,
    stitched: StitchedBatch | None = None,
) -> list[JointResult | None]:
    """:func:`solve_one` of each problem, the loops of all of them in one compiled call.

    None for a problem under monotone progress (no compiled loop) or a turn radius (its
    convex mode runs per problem, :func:`formulations.banded.solve`) and where
    :func:`loop_result` refuses the outcome; all None when the smoothness differs between
    problems (one kernel call takes one w; ``solve_joint_batch`` shares it). ``setup_time``
    adds ``setup_share``; ``solve_time`` is an equal share of the kernel's time. The inputs
    are stacked and the common results built in bulk (:mod:`formulations.banded_many`);
    ``stitched``: the problems' exact stitch in one run (``us_core.stitch.StitchedBatch``, the
    problems in its order), whose arrays the inputs are then cut from.
    """
    start = time.perf_counter()
    results: list[JointResult | None] = [None] * len(problems)
    w = problems[0].smoothness if problems else 0.0
    if not all(p.smoothness == w for p in problems):
        return results
    fast = [i for i, p in enumerate(problems) if not p.monotone and p.turn_radius is None]
    if not fast:
        return results
    lp = _kernel()
    audit = caching.compiled("_audit_numba")
    if audit is None:
        raise RuntimeError("the batch's audit needs numba")
    mine = [problems[i] for i in fast]
    whole = stitched if len(fast) == len(problems) else None  # its rows are all the problems'
    (
        means,
        prec,
        lam,
        anchors,
        has_anchor,
        origins,
        rows,
        ks,
        goff,
        seg0,
        tau0,
        prefix0,
        off,
        where,
    ) = banded_many.stacked_inputs(mine, whole)
    setup = (time.perf_counter() - start) / len(fast) + setup_share
    t0 = time.perf_counter()
    out = lp.run_batch(
        means, prec, lam, w, anchors, has_anchor, origins, *rows, ks, goff, seg0, tau0, prefix0,
        off, options["max_rounds"], options["max_iter"],
    )  # fmt: skip
    share = (time.perf_counter() - t0) / len(fast)
    scalars, accepted, history, seg, taus, prefix, goal = out

    def general(j: int) -> JointResult | None:
        lo, hi = off[j], off[j + 1]
        sc = scalars[j]
        one = (
            sc[0], sc[1], sc[2], history[j, : accepted[j]], sc[3], sc[4], sc[5], sc[6], sc[7],
            seg[lo:hi], taus[lo:hi], prefix[lo:hi], goal[lo:hi], sc[8], sc[9], sc[10],
        )  # fmt: skip
        return loop_result(mine[j], options, one, setup, share)

    done = banded_many.plain_results(
        lp, audit, mine, out, off, (setup, share), general, where, origins
    )
    for i, r in zip(fast, done, strict=True):
        results[i] = r
    return results
