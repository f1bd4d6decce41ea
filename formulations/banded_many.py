"""The ``banded`` back-end's batch in bulk: the stacked inputs of many compiled loops, and results.

:func:`stacked_inputs` builds the rows of :func:`formulations._banded_loop_numba.run_batch` for
many problems without monotone progress at once (the floats of
:func:`formulations.banded_compiled.loop_inputs`, operation by operation); :func:`plain_results`
turns the common outcome (assignment stationary, active set settled, arrays clean under the
audit) into the :class:`JointResult` that :func:`formulations.banded_compiled.loop_result` builds
for it, with the world arrays and the audit's figures of all actors from one compiled call.
With the arrays of the part's exact stitch (``us_core.stitch.StitchedBatch``) the rows are cut
from its padded arrays and its packed goals serve us_core's checks, instead of being gathered
from each problem. Both hold no state: ``solve_joint_batch(threads=N)`` runs them on N parts of
a batch at once, each part on its own thread, and the compiled calls release the GIL.
"""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from formulations.build import clip
from formulations.problem import JointProblem
from formulations.result import FEASIBILITY_TOL, JointResult, Status, result_from
from us_core import GoalPath
from us_core.extension import full_path_checked, full_paths_checked, full_paths_packed
from us_core.geometry import pack_goals, project_indices_many, project_indices_packed
from us_core.inputs import COORDINATE_LIMIT
from us_core.stitch import StitchedBatch

__all__ = ["Goals", "plain_results", "project_check", "stacked_inputs"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class Goals(NamedTuple):
    """The problems' goals as us_core's batch kernels read them, and their stacked segments.

    ``stack``: :func:`us_core.geometry.pack_goals` of ``goals`` (None without numba), or
    ``packed`` and ``rows``: the packed distinct paths ``unique`` of the part's exact stitch
    and each actor's row. ``starts``, ``vectors``: the segments of each actor's goal, one actor
    after the other, from ``goff`` (A + 1,).
    """

    goals: list[GoalPath]
    stack: Any
    packed: Any  # us_core's PackedGoals of the distinct paths, or None
    rows: IntArray | None
    unique: list[GoalPath] | None
    starts: FloatArray
    vectors: FloatArray
    goff: IntArray


def _offsets(sizes: IntArray) -> IntArray:
    """Start of each part in the stacked rows, and the end: (A + 1,)."""
    return np.concatenate(([0], np.cumsum(sizes))).astype(np.int64)


def stacked_inputs(
    problems: list[JointProblem], stitched: StitchedBatch | None = None
) -> tuple[Any, ...]:
    """The stacked rows of ``run_batch`` for problems without monotone progress.

    Returns the waypoint arrays (means, precisions, λ), the anchors, whether each has one, the
    origins, the five segment rows, the segment counts and offsets, the start segments, τ's and
    prefixes (local frame), the waypoint offsets (A + 1,) and the :class:`Goals`. The start is
    the exact per-waypoint solution (:attr:`JointProblem.start`), computed for all actors at
    once. ``stitched``: the exact stitch of exactly these problems, in order, whose padded
    arrays then give the same floats without a gather over the problems.
    """
    goals = [p.goal for p in problems]
    origins = np.array([p.origin for p in problems], dtype=float)
    has_anchor = np.array([p.anchor is not None for p in problems], dtype=np.bool_)
    anchors = np.zeros((len(problems), 2))
    if has_anchor.any():
        anchors[has_anchor] = [p.anchor for p in problems if p.anchor is not None]
        anchors[has_anchor] -= origins[has_anchor]  # anchor_local, y_0 − origin
    if stitched is not None:
        return _from_stitched(stitched, goals, origins, anchors, has_anchor)
    stitch = [p.stitched for p in problems]
    hs = np.array([p.horizon for p in problems], dtype=np.int64)
    ks = np.array([g.num_segments for g in goals], dtype=np.int64)
    off, goff = _offsets(hs), _offsets(ks)
    packed = pack_goals(goals)  # also what us_core's checks of the results take
    rows = (
        [np.concatenate([g.packed.kernel_arrays[r][0] for g in goals]) for r in range(5)]
        if packed is None
        else list(packed[:5])
    )
    seg0 = np.concatenate([s.segments for s in stitch]).astype(np.int64, copy=False)
    # τ of the start: clip((σ − σ(a_k)) / ℓ_k, 0, 1), the floats of JointProblem.start.
    voff = _offsets(ks + 1)
    at_vertex = seg0 + np.repeat(voff[:-1], hs)
    at_segment = seg0 + np.repeat(goff[:-1], hs)
    arcs = np.concatenate([g.arcs for g in goals])
    lengths = np.concatenate([g.lengths for g in goals])
    sigma = np.concatenate([s.arcs for s in stitch])
    tau0 = clip((sigma - arcs[at_vertex]) / lengths[at_segment], 0.0, 1.0)
    prefix0 = np.concatenate([s.prefix for s in stitch]) - np.repeat(origins, hs, axis=0)
    means = np.concatenate([p.means for p in problems])
    prec = np.concatenate([p.precisions for p in problems])
    lam = np.concatenate([p.lambdas for p in problems])
    starts = np.concatenate([g.starts for g in goals])
    vectors = np.concatenate([g.vectors for g in goals])
    where = Goals(goals, packed, None, None, None, starts, vectors, goff)
    return (
        means, prec, lam, anchors, has_anchor, origins, rows, ks, goff[:-1], seg0, tau0,
        prefix0, off, where,
    )  # fmt: skip


def _from_stitched(
    st: StitchedBatch,
    goals: list[GoalPath],
    origins: FloatArray,
    anchors: FloatArray,
    has_anchor: NDArray[np.bool_],
) -> tuple[Any, ...]:
    """:func:`stacked_inputs` cut from the padded arrays of the problems' exact stitch.

    Actor i's rows are its first ``hs[i]`` of each padded array, one actor after the other
    (a boolean mask takes them in that order), and its goal's segments the valid entries of
    its packed row: the floats :func:`stacked_inputs` gathers from the problems, since the
    problems' arrays are these (local frame: the same subtraction of the origin).
    """
    hs, packed, gr = st.hs, st.goals, st.rows
    off = _offsets(hs)
    same = int(hs.min()) == st.means.shape[1]

    def flat(x: NDArray[Any]) -> NDArray[Any]:
        return x.reshape((int(off[-1]), *x.shape[2:])) if same else _heads(x, hs)

    local = origins[:, None, :]
    ks = packed.nseg[gr]
    goff = _offsets(ks)
    # Every actor on a path of its own (rows 0, 1, ...): its packed row is its own.
    own = gr.shape[0] == packed.nseg.shape[0] and bool((gr == np.arange(gr.shape[0])).all())
    ka = packed.kernel_arrays

    def segs(x: NDArray[Any]) -> NDArray[Any]:
        return _heads(x if own else x[gr], ks)

    rows = [segs(ka[r]) for r in range(5)]
    seg0 = flat(st.segments)
    at = np.repeat(gr, hs)
    # τ of the start: clip((σ − σ(a_k)) / ℓ_k, 0, 1), the floats of JointProblem.start.
    tau0 = clip((flat(st.arcs) - packed.vert_arcs[at, seg0]) / packed.lengths[at, seg0], 0.0, 1.0)
    prefix0 = flat(st.prefix - local)
    means = flat(st.means - local)
    prec = flat(st.precisions)
    lam = flat(st.lambdas)
    unique = _unique(goals, gr)
    where = Goals(goals, None, packed, gr, unique, segs(packed.starts), segs(packed.vectors), goff)
    return (
        means, prec, lam, anchors, has_anchor, origins, rows, ks, goff[:-1], seg0, tau0,
        prefix0, off, where,
    )  # fmt: skip


def _heads(x: NDArray[Any], counts: IntArray) -> NDArray[Any]:
    """``np.concatenate([x[i, :counts[i]] for i ...])`` of an (A, M, ...) array, in one mask.

    On its (A, M·r) view (r the size of the trailing dimensions), where numpy's boolean mask
    is fast: the same elements in the same order.
    """
    a, m = x.shape[0], x.shape[1]
    r = x.size // max(a * m, 1)
    mask = np.arange(m * r)[None, :] < (counts * r)[:, None]
    return x.reshape(a, m * r)[mask].reshape((-1, *x.shape[2:]))


def _unique(goals: list[GoalPath], rows: IntArray) -> list[GoalPath]:
    """The distinct paths in the order of their rows (each actor's ``goals[i]`` on ``rows[i]``)."""
    out: dict[int, GoalPath] = {}
    for g, r in zip(goals, rows.tolist(), strict=True):
        out.setdefault(r, g)
    return [out[r] for r in range(len(out))]


def project_check(
    where: Goals, points: FloatArray, off: IntArray, actors: IntArray, seeds: IntArray
) -> IntArray:
    """us_core's projection of each actor's points in ``actors`` on its goal: the segments (N,).

    ``seeds``: the assignment to check, the segments tried first (the same numbers, found
    sooner). Entries of the other actors are 0.
    """
    if where.packed is not None and where.rows is not None:
        return project_indices_packed(points, off, actors, seeds, where.packed, where.rows)[0]
    return project_indices_many(where.goals, points, off, actors, where.stack, seeds=seeds)[0]


def _paths(
    where: Goals, points: FloatArray, off: IntArray, actors: IntArray, params: Any
) -> list[FloatArray]:
    """us_core's ``full_path_checked`` of the actors in ``actors`` (in that order)."""
    if where.packed is not None and where.rows is not None and where.unique is not None:
        return full_paths_packed(
            points, off, actors, where.packed, where.rows, where.unique, params
        )
    return full_paths_checked(points, off, where.goals, params, actors, where.stack)


def _per_actor(x: NDArray[Any], ends: list[int], equal: bool) -> list[NDArray[Any]]:
    """The views ``x[ends[j]:ends[j + 1]]`` of the stacked rows ``x``, one per actor.

    ``equal``: all parts of one size, the rows of an (A, H, ...) view then (made at once).
    """
    a = len(ends) - 1
    if equal and a:
        return list(x.reshape((a, ends[1], *x.shape[1:])))
    return [x[ends[j] : ends[j + 1]] for j in range(a)]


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
    where: Goals,
    origins: FloatArray,
) -> list[JointResult | None]:
    """The results of ``run_batch``'s outcome ``out`` for ``problems`` (in its order).

    An actor whose loop converged with an optimal last round and whose arrays pass the audit
    gets the result :func:`formulations.banded_compiled.loop_result` gives it (us_core's
    projection checks the last assignment, us_core's ``full_path`` is its path); None where
    that projection disagrees; every other actor gets ``general(j)``. ``times``: the setup
    and solve time of each actor; ``where``, ``origins``: the problems' goals and origins
    (from :func:`stacked_inputs`).
    """
    scalars, accepted, history, seg, taus, prefix, goal = out
    world, goal_world, clean, bound, dist, size = audit.measure_many(
        prefix, taus, goal, seg, off, origins, where.starts, where.vectors, where.goff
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
    projected = project_check(where, world, off, picked, seg) if plain else seg
    # reassign.same_assignment of each actor's rows, for all of them at once (no row is empty).
    differ = np.add.reduceat(projected != seg, off[:-1]).tolist() if plain else []
    agree = [differ[j] == 0 for j in plain]
    kept = picked[np.array(agree, dtype=np.bool_)] if plain else picked
    params = problems[0].params
    same = all(p.params is params or p.params == params for p in problems)
    paths = iter(_paths(where, world, off, kept, params) if same and kept.size else [])
    agreed = dict(zip(plain, agree, strict=True))
    hist_rows = history.tolist()
    sizes = np.diff(off)
    equal = bool((sizes == sizes[0]).all())
    cols = zip(*(_per_actor(x, ends, equal) for x in (world, goal_world, seg, taus)), strict=True)
    results: list[JointResult | None] = []
    for j, (p, (y, gj, sj, tj)) in enumerate(zip(problems, cols, strict=True)):
        if j not in agreed:
            results.append(general(j))
            continue
        if not agreed[j]:
            results.append(None)
            continue
        _, rounds_f, iters, _, _, kkt, primal, reported = rows[j][:8]
        rounds = int(rounds_f)
        hist = hist_rows[j][: counts[j]]
        # JointResult(...) of these fields (loop_result's for this outcome), set directly.
        results.append(
            result_from(
                {
                    "prefix": y,
                    "goal_points": gj,
                    "segments": sj,
                    "taus": tj,
                    "objective": hist[-1],
                    "status": Status.OPTIMAL,
                    "backend": "banded",
                    "iterations": rounds,
                    "solver_iterations": int(iters),
                    "setup_time": setup_time,
                    "solve_time": solve_time,
                    "path": next(paths) if same else full_path_checked(y, p.goal, p.params),
                    "lambdas": p.lambdas,
                    "breakaway": p.stitched.breakaway,
                    "history": tuple(hist),
                    "message": f"assignment stationary after {rounds} round(s)",
                    "extras": {
                        "converged": True,
                        "kkt": kkt,
                        "primal": primal != 0.0,
                        "kernel": "numba",
                    },  # fmt: skip
                    "problem": p,
                    "solver_objective": reported,
                    "certificate": None,
                }
            )
        )
    return results
