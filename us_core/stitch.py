"""The whole method in one call: scores, breakaway, schedule, solve, extension (CONTRACT §2).

:func:`stitch` handles one actor; :func:`stitch_batch` many actors at once (different goal
paths and horizons allowed), padding them into arrays so that no Python loop over actors or
waypoints runs in the numerical part. A single call is a batch of one, so both return the same
numbers. This module wires the stages (the numpy pipeline, or the two compiled calls of
:mod:`us_core._numba`); each stage's maths and its one-actor function live in its own module.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from itertools import pairwise
from types import ModuleType
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from us_core import _kernels as K
from us_core._packed import CHUNK_ELEMENTS, PARALLEL_ACTORS, FloatArray, distinct
from us_core.compatibility import breakaway_packed, scores_packed
from us_core.errors import InputError
from us_core.extension import extension_packed, rest_start
from us_core.inputs import (
    ActorShape,
    GaussianTrajectory,
    GoalPath,
    StitchParams,
    check_params,
    validate_polygons,
)
from us_core.padding import padded_footprints, stack_trajectories
from us_core.schedule import lambdas_packed, schedule_from_pulls
from us_core.solvers import (
    METHODS,
    alternating_packed,
    exact_packed,
    identity_plus_inverse,
    objective_packed,
    posterior_packed,
)
from us_core.validation import check_integer, check_number

__all__ = [
    "StitchResult",
    "StitchedBatch",
    "stitch",
    "stitch_batch",
    "stitch_batch_parts",
    "stitch_batch_parts_stacked",
]


@dataclass(frozen=True, eq=False)
class StitchResult:
    """The stitched path of one actor.

    Attributes
    ----------
    prefix : (H, 2)
        Stitched waypoints y_t [m].
    goal_points : (H, 2)
        Their goal points g_t on G.
    segments : (H,) int
        Segment of G holding each g_t.
    arcs : (H,)
        Arc length of each g_t [m].
    scores : (H,)
        Compatibility S_t.
    breakaway : int
        T (0 when no waypoint is compatible).
    lambdas : (H,)
        λ_t [1/m²].
    objective : (H,)
        F_t at the result.
    covariances : (H, 2, 2)
        Posterior covariances (Σ_t⁻¹ + λ_t I)⁻¹.
    extension : (J', 2)
        The extension samples.
    path : (N, 2)
        Prefix, extension, rest of G.
    method : str
        ``"alternating"`` or ``"exact"``.
    iterations : int
        Iterations used (M for alternating, 1 for exact).
    elapsed : float
        Wall time [s] of the call; in a batch, the call's time divided by the number of actors.
    steps : (H,)
        The last step ‖y^M − y^{M−1}‖ [m] of the alternating method per waypoint (0 where
        λ_t = 0). Zeros for the exact method: its y_t is the global minimiser of F_t, a fixed
        point of the iteration, so there is no step left to measure. Diagnostics only (the
        prefix is y^M whatever the steps); see :meth:`converged`.
    """

    prefix: FloatArray
    goal_points: FloatArray
    segments: NDArray[np.int64]
    arcs: FloatArray
    scores: FloatArray
    breakaway: int
    lambdas: FloatArray
    objective: FloatArray
    covariances: FloatArray
    extension: FloatArray
    path: FloatArray
    method: str
    iterations: int
    elapsed: float
    steps: FloatArray

    @property
    def total_objective(self) -> float:
        """Σ_t F_t."""
        return float(self.objective.sum())

    def converged(self, tol: float = 1e-6) -> NDArray[np.bool_]:
        """Whether each waypoint's last step is at most ``tol`` [m], shape (H,).

        A small last step says the iteration has stalled, not how far y^M is from the fixed
        point it approaches (a slowly contracting iteration takes small steps far from it).
        Whether y^M is the exact optimum, not converged, or at another stationary point of F_t is
        what :func:`us_core.solvers.continue_alternating` tells (CONTRACT §2).

        Examples
        --------
        >>> import numpy as np
        >>> from us_core import GaussianTrajectory, GoalPath
        >>> traj = GaussianTrajectory([[1.0, 2.0]], [np.eye(2)])
        >>> stitch(traj, GoalPath([[0, 0], [5, 0]])).converged(1e-9).tolist()
        [True]
        """
        tol = check_number("tol", tol, low=0.0)
        return np.asarray(self.steps <= tol)


def _check_method(method: str) -> str:
    if method not in METHODS:
        raise InputError("method", f"unknown {method!r}; valid: {', '.join(METHODS)}")
    return method


def stitch(
    trajectory: GaussianTrajectory,
    goal: GoalPath,
    polygons: ArrayLike | None = None,
    *,
    shape: ActorShape | None = None,
    params: StitchParams | None = None,
    method: str = "alternating",
) -> StitchResult:
    """Stitch a learned trajectory with a goal path.

    Parameters
    ----------
    trajectory : GaussianTrajectory
        The learned short-term trajectory (H Gaussians).
    goal : GoalPath
        The goal lane path.
    polygons : array_like (H, V, 2), optional
        Explicit footprints, one per waypoint.
    shape : ActorShape, optional
        A rectangle footprint instead of ``polygons``; with neither the footprint is μ_t.
    params : StitchParams, optional
        The paper's defaults when omitted.
    method : {"alternating", "exact"}
        The paper's M alternating steps, or the per-waypoint global optimum.

    Returns
    -------
    StitchResult

    Examples
    --------
    >>> import numpy as np
    >>> from us_core import ActorShape, GaussianTrajectory, GoalPath, stitch
    >>> t = np.arange(1, 61) * 0.1
    >>> traj = GaussianTrajectory(np.c_[10 * t, 0.05 * t**2], np.tile(np.eye(2) * 0.5, (60, 1, 1)))
    >>> res = stitch(traj, GoalPath([[0, 0], [200, 0]]), shape=ActorShape(4.5, 1.9), method="exact")
    >>> res.breakaway, round(float(res.prefix[-1, 1]), 3)
    (60, 1.412)
    """
    start = time.perf_counter()
    if (
        polygons is None
        and shape is None
        and isinstance(trajectory, GaussianTrajectory)
        and isinstance(goal, GoalPath)
        and method in METHODS
    ):
        # stitch_batch's checks of one actor without footprints, which these are.
        params = check_params(params)
        if K.USE_NUMBA and K._NB is not None:
            return _one_compiled(trajectory, goal, params, method, start)
        one = _Batch(
            [trajectory], [goal], [None], [None], np.array([trajectory.horizon], dtype=np.int64)
        )
        return _run(one, params, method, None, start)[0]
    # One actor's checks under this function's names (stitch_batch's name the batch's
    # arguments and the actor's index).
    if not isinstance(trajectory, GaussianTrajectory):
        raise InputError(
            "trajectory", f"must be GaussianTrajectory, got {type(trajectory).__name__}"
        )
    if not isinstance(goal, GoalPath):
        raise InputError("goal", f"must be a GoalPath, got {type(goal).__name__}")
    if shape is not None and not isinstance(shape, ActorShape):
        raise InputError("shape", f"must be an ActorShape, got {type(shape).__name__}")
    if polygons is not None and shape is not None:
        raise InputError("polygons", "give either polygons or shape, not both")
    return stitch_batch(
        [trajectory],
        [goal],
        None if polygons is None else [polygons],
        shapes=None if shape is None else [shape],
        params=params,
        method=method,
    )[0]


def _broadcast(name: str, value: object, count: int) -> list[object]:
    if value is None:
        return [None] * count
    if isinstance(value, GoalPath | ActorShape):
        return [value] * count
    if not isinstance(value, Sequence | np.ndarray):
        raise InputError(
            name, f"must be a sequence with one entry per actor, got {type(value).__name__}"
        )
    items = list(value)
    if len(items) != count:
        raise InputError(name, f"has {len(items)} entries for {count} trajectories")
    return items


def stitch_batch(
    trajectories: Sequence[GaussianTrajectory],
    goals: Sequence[GoalPath] | GoalPath,
    polygons: Sequence[ArrayLike | None] | None = None,
    *,
    shapes: Sequence[ActorShape | None] | ActorShape | None = None,
    params: StitchParams | None = None,
    method: str = "alternating",
    threads: int | None = None,
) -> list[StitchResult]:
    """Stitch many actors in one call; the same numbers as :func:`stitch` on each.

    Parameters
    ----------
    trajectories : sequence of GaussianTrajectory
        Horizons may differ.
    goals : GoalPath or sequence of GoalPath
        One per actor, or one shared by all.
    polygons : sequence of (H_i, V_i, 2) arrays or None, optional
        Explicit footprints per actor (None for an actor without one).
    shapes : ActorShape or sequence of ActorShape or None, optional
        Rectangle footprints per actor (or one for all); an actor may have polygons or a
        shape, not both.
    params : StitchParams, optional
        Shared by all actors.
    method : {"alternating", "exact"}
    threads : int, optional
        Threads over the actors of the compiled pipeline (numba): by default numba's own count
        (``NUMBA_NUM_THREADS``) from a batch of 8 actors up; 1 runs on the calling thread alone,
        which is the faster choice on a machine whose cores are busy with other work (numba's
        OpenMP threads wait by spinning). The numbers do not depend on it; the numpy pipeline
        runs on the calling thread.

    Returns
    -------
    list of StitchResult
    """
    start = time.perf_counter()
    _check_method(method)
    workers = None if threads is None else check_integer("threads", threads, low=1)
    batch, params = _checked(trajectories, goals, polygons, shapes, params)
    if not batch.trajs:
        return []
    return _run(batch, params, method, workers, start)


def stitch_batch_parts(
    parts: int, trajectories: Sequence[GaussianTrajectory], goals: Sequence[GoalPath] | GoalPath,
    polygons: Sequence[ArrayLike | None] | None = None, *,
    shapes: Sequence[ActorShape | None] | ActorShape | None = None,
    params: StitchParams | None = None, method: str = "alternating",
) -> list[Callable[[], list[StitchResult]]]:  # fmt: skip
    """:func:`stitch_batch` in contiguous parts: all inputs checked now, each part run later.

    Returns one callable per part (``min(parts, actors)`` of them, of nearly equal sizes, in
    order) that runs :func:`stitch_batch` with ``threads=1`` on its actors: the compiled
    kernels release the GIL, so a caller can run the parts on threads of its own. Bad input
    raises here, naming the actor's index in the whole batch.
    """
    batch, params, bounds = _parts(parts, trajectories, goals, polygons, shapes, params, method)

    def part(lo: int, hi: int) -> Callable[[], list[StitchResult]]:
        return lambda: _run(batch.part(lo, hi), params, method, 1, time.perf_counter())

    return [part(lo, hi) for lo, hi in pairwise(bounds)]


class StitchedBatch(NamedTuple):
    """A part's results with the padded arrays of the compiled run they were cut from.

    ``results`` are :func:`stitch_batch`'s; the arrays are (A, H, ...) padded to the longest
    horizon (actor i's first ``hs[i]`` rows are its own): the means, precisions, prefixes,
    segments, arcs and λ's of the results, and ``goals`` the distinct goal paths packed, actor
    i's on row ``rows[i]``. None of them is written after the run.
    """

    results: list[StitchResult]
    hs: NDArray[np.int64]
    means: FloatArray
    precisions: FloatArray
    prefix: FloatArray
    segments: NDArray[np.int64]
    arcs: FloatArray
    lambdas: FloatArray
    goals: K.PackedGoals
    rows: NDArray[np.int64]


def stitch_batch_parts_stacked(
    parts: int, trajectories: Sequence[GaussianTrajectory], goals: Sequence[GoalPath] | GoalPath,
    polygons: Sequence[ArrayLike | None] | None = None, *,
    shapes: Sequence[ActorShape | None] | ActorShape | None = None,
    params: StitchParams | None = None, method: str = "alternating",
) -> list[Callable[[], StitchedBatch | list[StitchResult]]]:  # fmt: skip
    """:func:`stitch_batch_parts` whose parts also give their run's arrays.

    Each callable returns a :class:`StitchedBatch` when the compiled pipeline runs (numba),
    else the results alone (the numpy pipeline runs in chunks of its own).
    """
    batch, params, bounds = _parts(parts, trajectories, goals, polygons, shapes, params, method)

    def part(lo: int, hi: int) -> Callable[[], StitchedBatch | list[StitchResult]]:
        return lambda: _run_stacked(batch.part(lo, hi), params, method, time.perf_counter())

    return [part(lo, hi) for lo, hi in pairwise(bounds)]


def _parts(
    parts: int,
    trajectories: Sequence[GaussianTrajectory],
    goals: Sequence[GoalPath] | GoalPath,
    polygons: Sequence[ArrayLike | None] | None,
    shapes: Sequence[ActorShape | None] | ActorShape | None,
    params: StitchParams | None,
    method: str,
) -> tuple[_Batch, StitchParams, list[int]]:
    """The checked inputs of :func:`stitch_batch_parts` and the bounds of its parts."""
    _check_method(method)
    count = check_integer("parts", parts, low=1)
    batch, params = _checked(trajectories, goals, polygons, shapes, params)
    a = len(batch.trajs)
    n = min(count, a)
    return batch, params, [a * j // n for j in range(n + 1)] if a else [0]


def _run_stacked(
    batch: _Batch, params: StitchParams, method: str, start: float
) -> StitchedBatch | list[StitchResult]:
    """:func:`_run` on one thread, with the compiled run's arrays (the results alone on numpy)."""
    if not (K.USE_NUMBA and K._NB is not None):
        return _run(batch, params, method, 1, start)
    with _numba_threads(1):
        arrays, means, prec, packed, rows = _compiled_run(batch, params, method)
    hs = batch.hs
    elapsed = (time.perf_counter() - start) / len(batch.trajs)
    results = _results(arrays, hs.tolist(), batch.goals, params, method, elapsed)
    y, _, seg, arcs, _, _, _, lam = arrays[:8]
    return StitchedBatch(results, hs, means, prec, y, seg, arcs, lam, packed, rows)


def _checked(
    trajectories: Sequence[GaussianTrajectory],
    goals: Sequence[GoalPath] | GoalPath,
    polygons: Sequence[ArrayLike | None] | None,
    shapes: Sequence[ActorShape | None] | ActorShape | None,
    params: StitchParams | None,
) -> tuple[_Batch, StitchParams]:
    """The checked inputs of :func:`stitch_batch` (no actors: an empty batch)."""
    params = check_params(params)
    if isinstance(trajectories, GaussianTrajectory) or not isinstance(trajectories, Iterable):
        raise InputError(
            "trajectories",
            f"must be a sequence of GaussianTrajectory, got {type(trajectories).__name__}"
            + (" (stitch() takes one)" if isinstance(trajectories, GaussianTrajectory) else ""),
        )
    trajs = list(trajectories)
    a = len(trajs)
    if a == 0:
        return _Batch([], [], [], [], np.zeros(0, dtype=np.int64)), params
    for i, tr in enumerate(trajs):
        if not isinstance(tr, GaussianTrajectory):
            raise InputError(
                "trajectories", f"must be GaussianTrajectory, got {type(tr).__name__}", i
            )
    goal_list: list[GoalPath] = []
    for i, g in enumerate(_broadcast("goals", goals, a)):
        if not isinstance(g, GoalPath):
            raise InputError("goals", f"must be a GoalPath, got {type(g).__name__}", i)
        goal_list.append(g)
    shape_list = _broadcast("shapes", shapes, a)
    poly_list: list[FloatArray | None] = []
    for i, p in enumerate(_broadcast("polygons", polygons, a)):
        if p is not None and shape_list[i] is not None:
            raise InputError("polygons", "give either polygons or shape, not both", i)
        poly_list.append(None if p is None else validate_polygons(p, trajs[i].horizon))  # type: ignore[arg-type]  # _broadcast returns objects; validate_polygons checks them
    for i, s in enumerate(shape_list):
        if s is not None and not isinstance(s, ActorShape):
            raise InputError("shapes", f"must be an ActorShape, got {type(s).__name__}", i)
    hs = np.array([tr.horizon for tr in trajs], dtype=np.int64)
    return _Batch(trajs, goal_list, poly_list, shape_list, hs), params


def _run(
    batch: _Batch, params: StitchParams, method: str, workers: int | None, start: float
) -> list[StitchResult]:
    """:func:`stitch_batch` of checked inputs (``start``: when the call began)."""
    trajs, goal_list, poly_list, _, hs = batch
    a = len(trajs)
    if K.USE_NUMBA and K._NB is not None:
        step = a
        run = _pipeline_compiled
    else:
        # The numpy kernels build (actors × waypoints × vertices × segments) temporaries: large
        # batches run in chunks of actors small enough for those to stay in cache and on the
        # allocator's reused pages (a loop over chunks, not actors; CHUNK_ELEMENTS), which also
        # bounds the memory.
        kmax = max(g.num_segments for g in goal_list)
        vmax = max([4] + [p.shape[1] for p in poly_list if p is not None])
        step = max(1, CHUNK_ELEMENTS // (int(hs.max()) * kmax * vmax))
        run = _pipeline_numpy
    # Chunks of equal size (the last one is not left small); one chunk with numba.
    count = -(-a // step)
    if run is _pipeline_numpy and count > 1:
        arrays = _gathered(batch, [a * j // count for j in range(count + 1)], params, method)
    elif run is _pipeline_numpy or workers is None:
        arrays = run(batch, params, method)  # numba's threads as they are
    else:
        with _numba_threads(workers):
            arrays = run(batch, params, method)
    elapsed = (time.perf_counter() - start) / a
    return _results(arrays, hs.tolist(), goal_list, params, method, elapsed)


def _gathered(batch: _Batch, bounds: list[int], params: StitchParams, method: str) -> _Arrays:
    """The numpy pipeline on the chunks of actors between ``bounds``, in arrays of the batch.

    Each chunk's arrays are copied into arrays of the whole batch (made once, to the first
    chunk's shapes) and dropped before the next chunk runs. Kept instead, every chunk's
    small arrays would sit among its freed temporaries (megabytes each), and the next chunk's
    temporaries would take new pages of the heap: at 1000 actors and K = 90, some 2,300 page
    faults per chunk, the last chunks 1.8× slower than the first. The same numbers either way.
    """
    whole: list[NDArray[Any]] = []
    h = int(batch.hs.max())
    for lo, hi in pairwise(bounds):
        part = _pipeline_numpy(batch.part(lo, hi), params, method)
        if not whole:
            whole = [
                np.zeros((bounds[-1], h, *x.shape[2:]) if wide else (bounds[-1], *x.shape[1:]),
                         dtype=x.dtype)
                for x, wide in zip(part, _BY_WAYPOINT, strict=True)
            ]  # fmt: skip
        for out, x, wide in zip(whole, part, _BY_WAYPOINT, strict=True):
            if wide:
                out[lo:hi, : x.shape[1]] = x
            else:
                out[lo:hi] = x
        del part
    return tuple(whole)  # type: ignore[return-value]  # the pipeline's 13 arrays, in order


def _results(
    arrays: _Arrays,
    hs: list[int],
    goals: list[GoalPath],
    params: StitchParams,
    method: str,
    elapsed: float,
) -> list[StitchResult]:
    """The results of the actors of one pipeline run (their horizons ``hs``, goal paths)."""
    y, g, seg, arcs, steps, scores, big_t, lam, obj, post, samples, ons, rest = arrays
    iterations = params.iterations if method == "alternating" else 1
    # The samples on the path come first (their arcs increase), so a count picks them.
    on = ons.tolist()
    firsts = rest.tolist()
    breaks = big_t.tolist()
    each = (y, g, seg, arcs, scores, lam, obj, post, steps)
    # Actor i's first hs[i] rows of each, as views: with every horizon the longest, the rows
    # numpy iterates over (made in C), else slices.
    if all(n == y.shape[1] for n in hs):
        cols: Iterable[tuple[NDArray[Any], ...]] = zip(*each, strict=True)
    else:
        cols = (tuple(x[i, :n] for x in each) for i, n in enumerate(hs))
    out = []
    for i, (prefix, gi, si, ai, sci, li, oi, pi, sti) in enumerate(cols):
        ext = samples[i, : on[i]]
        path = np.concatenate((prefix, ext, goals[i].points[firsts[i] :]), axis=0)
        fields = (prefix, gi, si, ai, sci, breaks[i], li, oi, pi, ext, path)
        out.append(_result(fields, method, iterations, elapsed, sti))
    return out


def _result_one(
    arrays: _Arrays, goal: GoalPath, params: StitchParams, method: str, elapsed: float
) -> StitchResult:
    """:func:`_results` of a run of one actor (its rows 0: the same arrays and numbers)."""
    y, g, seg, arcs, steps, scores, big_t, lam, obj, post, samples, ons, rest = arrays
    iterations = params.iterations if method == "alternating" else 1
    prefix = y[0]
    ext = samples[0, : int(ons[0])]
    path = np.concatenate((prefix, ext, goal.points[int(rest[0]) :]), axis=0)
    fields = (prefix, g[0], seg[0], arcs[0], scores[0], int(big_t[0]), lam[0], obj[0], post[0])
    return _result((*fields, ext, path), method, iterations, elapsed, steps[0])


def _result(
    fields: tuple[Any, ...], method: str, iterations: int, elapsed: float, steps: FloatArray
) -> StitchResult:
    """``StitchResult(...)`` set directly (not by the constructor's 15 guarded assignments)."""
    prefix, gi, si, ai, sci, big_t, li, oi, pi, ext, path = fields
    r = object.__new__(StitchResult)
    r.__dict__.update(
        {
            "prefix": prefix,
            "goal_points": gi,
            "segments": si,
            "arcs": ai,
            "scores": sci,
            "breakaway": big_t,
            "lambdas": li,
            "objective": oi,
            "covariances": pi,
            "extension": ext,
            "path": path,
            "method": method,
            "iterations": iterations,
            "elapsed": elapsed,
            "steps": steps,
        }
    )
    return r


# The arrays of a pipeline run: y, g, segments, arcs, last steps, scores, breakaways, lambdas,
# objective, posterior covariances, extension samples, how many samples lie on the path (the
# first ones), and the index of the first vertex of G that follows them (the rest of the path).
_Arrays = tuple[
    FloatArray,
    FloatArray,
    NDArray[np.int64],
    FloatArray,
    FloatArray,
    FloatArray,
    NDArray[np.int64],
    FloatArray,
    FloatArray,
    FloatArray,
    FloatArray,
    NDArray[np.int64],
    NDArray[np.int64],
]


# Which of the _Arrays have a waypoint axis (second, padded to the run's longest horizon).
_BY_WAYPOINT = (True, True, True, True, True, True, False, True, True, True, False, False, False)


class _Batch(NamedTuple):
    """The checked inputs of a run of actors: trajectories, goals, footprints, horizons."""

    trajs: list[GaussianTrajectory]
    goals: list[GoalPath]
    polygons: list[FloatArray | None]
    shapes: list[object]
    hs: NDArray[np.int64]

    def part(self, lo: int, hi: int) -> _Batch:
        """Actors ``lo`` to ``hi`` (a chunk of a numpy run, or a part of a batch in parts)."""
        return _Batch(
            self.trajs[lo:hi],
            self.goals[lo:hi],
            self.polygons[lo:hi],
            self.shapes[lo:hi],
            self.hs[lo:hi],
        )


def _pipeline_numpy(batch: _Batch, params: StitchParams, method: str) -> _Arrays:
    """The reference pipeline in numpy, on padded arrays."""
    trajs, goal_list, poly_list, shape_list, hs = batch
    a, h = len(trajs), int(hs.max())
    means, cov, prec = stack_trajectories(trajs, hs)
    given_psi = trajs[0].headings[None] if a == 1 and trajs[0].headings is not None else None
    packed = K.PackedGoals.pack(goal_list)
    polys = padded_footprints(trajs, poly_list, shape_list, means, given_psi, h)
    has_polygon = np.array(
        [p is not None or s is not None for p, s in zip(poly_list, shape_list, strict=True)]
    )
    lines = [g.prepared_line for g in goal_list]
    scores = scores_packed(means, prec, polys, has_polygon, packed, lines, params.projection)
    if a > 1:
        scores = np.where(np.arange(h)[None, :] < hs[:, None], scores, 0.0)
    big_t = breakaway_packed(scores, params.alpha)
    lam = lambdas_packed(means, prec, packed, big_t, params)
    # (I + λΣ)⁻¹ once for the solver and the posterior; the projection of y once for F_t and
    # the extension (from each actor's last y): the same floats as computing them in each.
    inv = identity_plus_inverse(lam, cov)
    if method == "exact":
        y, g, seg, arcs, steps = exact_packed(means, cov, lam, packed, inv)
    else:
        y, g, seg, arcs, steps = alternating_packed(means, cov, lam, packed, params.iterations, inv)
    y_seg, y_tau, y_d2 = K.project_euclidean(y, packed)
    obj = objective_packed(means, prec, lam, y, packed, y_d2)
    post = posterior_packed(cov, lam, inv)
    # Each actor's last waypoint (one actor: the last column, as views).
    ends = (slice(None), slice(h - 1, h)) if a == 1 else (np.arange(a)[:, None], hs[:, None] - 1)
    last = (y_seg[ends], y_tau[ends], y_d2[ends])
    samples, on_path, after = extension_packed(y[ends][:, 0], packed, params, last)
    rest = rest_start(packed.vert_arcs, after)
    ons = on_path.sum(axis=1)
    return y, g, seg, arcs, steps, scores, big_t, lam, obj, post, samples, ons, rest


@contextmanager
def _numba_threads(threads: int | None) -> Iterator[None]:
    """Numba's thread count for the calling thread (it is thread-local), put back after."""
    if threads is None:
        yield
        return
    import numba

    before = numba.get_num_threads()
    most = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]  # set at import; no stub
    numba.set_num_threads(min(threads, most))
    try:
        yield
    finally:
        numba.set_num_threads(before)


def _numba_thread_count() -> int:
    import numba

    return int(numba.get_num_threads())


def _pipeline_compiled(batch: _Batch, params: StitchParams, method: str) -> _Arrays:
    """The same pipeline as two compiled calls (numba); the schedule stays in numpy."""
    return _compiled_run(batch, params, method)[0]


def _compiled_run(
    batch: _Batch, params: StitchParams, method: str
) -> tuple[_Arrays, FloatArray, FloatArray, K.PackedGoals, NDArray[np.int64]]:
    """:func:`_pipeline_compiled`'s arrays, and the padded means, precisions and goals it read.

    The goals: the distinct paths packed, and each actor's row of them.
    """
    trajs, goal_list, poly_list, shape_list, hs = batch
    nb = K._NB
    if nb is None:  # the dispatch in stitch_batch chooses this pipeline only with numba loaded
        raise RuntimeError("the compiled pipeline needs us_core._numba")
    a, h = len(trajs), int(hs.max())
    means, cov, prec = stack_trajectories(trajs, hs)
    # Each distinct path packed once: actors on one lane read the same row.
    unique, rows = distinct(goal_list)
    packed = K.PackedGoals.pack(unique)
    kind = np.zeros(a, dtype=np.int64)
    dims = np.zeros((a, 2))
    psi = np.zeros((a, h))
    has_psi = np.zeros(a, dtype=np.bool_)
    verts = np.zeros((1, 1, 3, 2))
    if any(p is not None for p in poly_list):
        built = padded_footprints(trajs, poly_list, shape_list, means, None, h)
        if built is not None:
            verts = np.ascontiguousarray(built)
        for i, (p, s) in enumerate(zip(poly_list, shape_list, strict=True)):
            kind[i] = 0 if p is None and s is None else 2
    else:
        shaped = [i for i, s in enumerate(shape_list) if s is not None]
        sizes = []
        for i in shaped:
            s = shape_list[i]
            if not isinstance(s, ActorShape):
                raise InputError("shapes", f"must be an ActorShape, got {type(s).__name__}", i)
            sizes.append((s.length, s.width))
            hd = trajs[i].headings
            if hd is not None:
                psi[i, : hd.shape[0]] = hd
                has_psi[i] = True
        if shaped:
            kind[shaped] = 1
            dims[shaped] = sizes
    # Every array the kernels read in one layout (one compilation serves all calls): writable
    # and C-contiguous, as those made here are; the inputs' frozen arrays are copied.
    arr = nb.kernel_array
    # Threads over the actors of a batch; one actor, or a thread count of 1 (stitch_batch's
    # threads), stays on the serial compilation.
    parallel = a >= PARALLEL_ACTORS and _numba_thread_count() > 1
    footprints = (kind, dims, psi, has_psi, arr(verts))
    means, prec = arr(means), arr(prec)
    arrays = _stages(
        nb, means, arr(cov), prec, arr(hs, np.int64), footprints, rows, packed, params, method,
        parallel,
    )  # fmt: skip
    return arrays, means, prec, packed, rows


def _one_compiled(
    trajectory: GaussianTrajectory,
    goal: GoalPath,
    params: StitchParams,
    method: str,
    start: float,
) -> StitchResult:
    """:func:`stitch_batch`'s compiled run of one actor without a footprint, and its result.

    The arrays of :func:`_pipeline_compiled` for this batch of one (row 0 of the path's own
    packed layout), built directly.
    """
    nb = K._NB
    if nb is None:  # stitch() chooses this path only with numba loaded
        raise RuntimeError("the compiled pipeline needs us_core._numba")
    h = trajectory.horizon
    arr = nb.kernel_array
    row, footprints, hs = _no_footprints(h)
    arrays = _stages(
        nb, arr(trajectory.means[None]), arr(trajectory.covariances[None]),
        arr(trajectory.precisions[None]), hs, footprints, row, K.PackedGoals.pack([goal]),
        params, method, False,
    )  # fmt: skip
    return _result_one(arrays, goal, params, method, time.perf_counter() - start)


@functools.cache
def _no_footprints(h: int) -> tuple[NDArray[np.int64], tuple[NDArray[Any], ...], NDArray[np.int64]]:
    """Row 0, the footprint arrays of one actor without a footprint and its horizon (1,).

    Made once per horizon and shared by every call (and thread): the kernels only read them.
    """
    row = np.zeros(1, dtype=np.int64)
    footprints = (row.copy(), np.zeros((1, 2)), np.zeros((1, h)), np.zeros(1, dtype=np.bool_),
                  np.zeros((1, 1, 3, 2)))  # fmt: skip
    return row, footprints, np.array([h], dtype=np.int64)


def _stages(
    nb: ModuleType,
    means: FloatArray,
    cov: FloatArray,
    prec: FloatArray,
    hs_k: NDArray[np.int64],
    footprints: tuple[NDArray[Any], ...],
    rows: NDArray[np.int64],
    packed: K.PackedGoals,
    params: StitchParams,
    method: str,
    parallel: bool,
) -> _Arrays:
    """The two compiled stages on arrays in the kernels' layout, and the rest of each path.

    ``footprints``: the footprint kind, rectangle sizes, headings ψ, whether ψ is given and the
    vertices, as the scores stage takes them.
    """
    goal_arrays = nb.goal_arrays(packed)
    stage_scores = nb.stage_scores_parallel if parallel else nb.stage_scores
    stage_solve = nb.stage_solve_parallel if parallel else nb.stage_solve
    scores, big_t, pull = stage_scores(
        means,
        prec,
        hs_k,
        *footprints,
        params.projection == "mahalanobis",
        params.alpha,
        rows,
        *goal_arrays,
    )
    default = params.decay is None
    # The schedule is written by the kernel (default decay), into a fresh array.
    arr = nb.kernel_array
    lam = np.empty_like(pull) if default else arr(schedule_from_pulls(pull, big_t, params))
    lengths, seg_arcs, vert_arcs, total = packed.kernel_arrays[7:]
    y, g, seg, arcs, steps, obj, post, samples, ons, rest = stage_solve(
        means, cov, prec, lam, pull, big_t, params.lambda0, params.c,
        default, hs_k, method == "exact", params.iterations, params.extension_samples,
        params.sample_distance, rows, *goal_arrays[:6], lengths, seg_arcs, vert_arcs,
        goal_arrays[6], total,
    )  # fmt: skip
    return y, g, seg, arcs, steps, scores, big_t, lam, obj, post, samples, ons, rest
