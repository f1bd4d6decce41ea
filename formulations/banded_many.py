"""The ``banded`` back-end's batch in bulk: the stacked inputs of many compiled loops, and results.

:func:`stacked_inputs` builds the rows of :func:`formulations._banded_loop_numba.run_batch` for
many problems without monotone progress at once (the floats of
:func:`formulations.banded_compiled.loop_inputs`, operation by operation); :func:`plain_results`
turns the common outcome (assignment stationary, active set settled, arrays clean under the
audit) into the :class:`JointResult` that :func:`formulations.banded_compiled.loop_result` builds
for it, with the world arrays and the audit's figures of all actors from one compiled call.
Both hold no state: ``solve_joint_batch(threads=N)`` runs them on N parts of a batch at once,
each part on its own thread, and the compiled calls release the GIL.
"""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formulations.build import clip
from formulations.problem import JointProblem
from formulations.result import FEASIBILITY_TOL, JointResult, Status
from us_core.extension import full_path_checked, full_paths_checked
from us_core.geometry import pack_goals, project_indices_many
from us_core.inputs import COORDINATE_LIMIT

__all__ = ["plain_results", "stacked_inputs"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def _offsets(sizes: IntArray) -> IntArray:
    """Start of each part in the stacked rows, and the end: (A + 1,)."""
    return np.concatenate(([0], np.cumsum(sizes))).astype(np.int64)


def stacked_inputs(problems: list[JointProblem]) -> tuple[Any, ...]:
    """The stacked rows of ``run_batch`` for problems without monotone progress.

    Returns the waypoint arrays (means, precisions, λ), the anchors, whether each has one, the
    origins, the five segment rows, the segment counts and offsets, the start segments, τ's and
    prefixes (local frame), the waypoint offsets (A + 1,) and us_core's :func:`pack_goals` of
    the goals (the segment rows are its first five; None without numba). The start is the exact
    per-waypoint solution (:attr:`JointProblem.start`), computed for all actors at once.
    """
    goals = [p.goal for p in problems]
    stitched = [p.stitched for p in problems]
    hs = np.array([p.horizon for p in problems], dtype=np.int64)
    ks = np.array([g.num_segments for g in goals], dtype=np.int64)
    off, goff = _offsets(hs), _offsets(ks)
    origins = np.array([p.origin for p in problems], dtype=float)
    has_anchor = np.array([p.anchor is not None for p in problems], dtype=np.bool_)
    anchors = np.zeros((len(problems), 2))
    if has_anchor.any():
        anchors[has_anchor] = [p.anchor for p in problems if p.anchor is not None]
        anchors[has_anchor] -= origins[has_anchor]  # anchor_local, y_0 − origin
    packed = pack_goals(goals)  # also what us_core's checks of the results take
    rows = (
        [np.concatenate([g.packed.kernel_arrays[r][0] for g in goals]) for r in range(5)]
        if packed is None
        else list(packed[:5])
    )
    seg0 = np.concatenate([s.segments for s in stitched]).astype(np.int64, copy=False)
    # τ of the start: clip((σ − σ(a_k)) / ℓ_k, 0, 1), the floats of JointProblem.start.
    voff = _offsets(ks + 1)
    at_vertex = seg0 + np.repeat(voff[:-1], hs)
    at_segment = seg0 + np.repeat(goff[:-1], hs)
    arcs = np.concatenate([g.arcs for g in goals])
    lengths = np.concatenate([g.lengths for g in goals])
    sigma = np.concatenate([s.arcs for s in stitched])
    tau0 = clip((sigma - arcs[at_vertex]) / lengths[at_segment], 0.0, 1.0)
    prefix0 = np.concatenate([s.prefix for s in stitched]) - np.repeat(origins, hs, axis=0)
    means = np.concatenate([p.means for p in problems])
    prec = np.concatenate([p.precisions for p in problems])
    lam = np.concatenate([p.lambdas for p in problems])
    return (
        means, prec, lam, anchors, has_anchor, origins, rows, ks, goff[:-1], seg0, tau0,
        prefix0, off, packed,
    )  # fmt: skip


def _plain(problem: JointProblem) -> bool:
    """No constraint but the τ bounds to audit (no monotone order, turn radius or plug-ins)."""
    return not problem.monotone and problem.turn_radius is None and not problem.plugins


def plain_results(
    lp: ModuleType,
    audit: ModuleType,
    problems: list[JointProblem],
    out: tuple[Any, ...],
    off: IntArray,
    times: tuple[float, float],
    general: Callable[[int], JointResult | None],
    packed: Any = None,
) -> list[JointResult | None]:
    """The results of ``run_batch``'s outcome ``out`` for ``problems`` (in its order).

    An actor whose loop converged with an optimal last round and whose arrays pass the audit
    gets the result :func:`formulations.banded_compiled.loop_result` gives it (us_core's
    projection checks the last assignment, us_core's ``full_path`` is its path); None where
    that projection disagrees; every other actor gets ``general(j)``. ``times``: the setup
    and solve time of each actor; ``packed``: us_core's :func:`pack_goals` of the
    problems' goals (from :func:`stacked_inputs`).
    """
    scalars, accepted, history, seg, taus, prefix, goal = out
    origins = np.array([p.origin for p in problems], dtype=float)
    starts = np.concatenate([p.goal.starts for p in problems])
    vectors = np.concatenate([p.goal.vectors for p in problems])
    goff = _offsets(np.array([p.goal.num_segments for p in problems], dtype=np.int64))
    world, goal_world, clean, bound, dist, size = audit.measure_many(
        prefix, taus, goal, seg, off, origins, starts, vectors, goff
    )
    setup_time, solve_time = times
    # Python numbers once for all actors (indexing numpy scalars one by one costs more).
    rows = scalars.tolist()
    ok = (
        clean & (bound <= FEASIBILITY_TOL) & (dist <= FEASIBILITY_TOL) & (size <= COORDINATE_LIMIT)
    ).tolist()
    counts = accepted.tolist()
    ends = off.tolist()
    # The actors of the common outcome: us_core's projection of their last prefixes and their
    # paths, each in one compiled call over all of them (the numbers of one call each).
    plain = [
        j
        for j, p in enumerate(problems)
        if rows[j][0] == lp.CONVERGED and rows[j][4] == 0 and ok[j] and _plain(p)
    ]
    picked = np.array(plain, dtype=np.int64)
    goals = [p.goal for p in problems]
    projected = project_indices_many(goals, world, off, picked, packed)[0] if plain else seg
    # reassign.same_assignment of each actor's rows, for all of them at once (no row is empty).
    differ = np.add.reduceat(projected != seg, off[:-1]).tolist() if plain else []
    agree = [differ[j] == 0 for j in plain]
    kept = picked[np.array(agree, dtype=np.bool_)] if plain else picked
    params = problems[0].params
    same = all(p.params == params for p in problems)
    paths = iter(
        full_paths_checked(world, off, goals, params, kept, packed) if same and kept.size else []
    )
    agreed = dict(zip(plain, agree, strict=True))
    results: list[JointResult | None] = []
    for j, p in enumerate(problems):
        stop, rounds_f, iters, _, code, kkt, primal, reported = rows[j][:8]
        if j not in agreed:
            results.append(general(j))
            continue
        if not agreed[j]:
            results.append(None)
            continue
        lo, hi = ends[j], ends[j + 1]
        y = world[lo:hi]
        segments = seg[lo:hi]
        rounds = int(rounds_f)
        hist = history[j, : counts[j]].tolist()
        path = next(paths) if same else full_path_checked(y, p.goal, p.params)
        results.append(
            JointResult(
                prefix=y,
                goal_points=goal_world[lo:hi],
                segments=segments,
                taus=taus[lo:hi],
                objective=hist[-1],
                status=Status.OPTIMAL,
                backend="banded",
                iterations=rounds,
                solver_iterations=int(iters),
                setup_time=setup_time,
                solve_time=solve_time,
                path=path,  # y checked by measure_many
                lambdas=p.lambdas,
                breakaway=p.stitched.breakaway,
                history=tuple(hist),
                message=f"assignment stationary after {rounds} round(s)",
                extras={"converged": True, "kkt": kkt, "primal": primal != 0.0, "kernel": "numba"},
                problem=p,
                solver_objective=reported,
            )
        )
    return results
