"""The joint program for many actors in one call (as ``us_core.stitch_batch`` for the paper's).

:func:`solve_joint_batch` runs the exact per-waypoint start of every actor in one
``us_core.stitch_batch`` call (one per part with threads; different horizons and goal paths
allowed), builds each actor's
:class:`~formulations.problem.JointProblem` from it exactly as
:func:`formulations.problem.prepare` does, and solves each with the back-end's own ``solve``:
every result is the one :func:`formulations.solve_joint` returns for that actor, bit for bit
(``stitch_batch`` returns the numbers of one ``stitch`` call each, and nothing else is shared
between the actors).

A back-end with a ``solve_batch(problems, options, setup_share, stitched=...)`` of its own takes
many problems at once (``stitched``: their exact stitch with its padded arrays,
``us_core.stitch.StitchedBatch``, or None on the numpy pipeline): the ``banded``
back-end runs the compiled reassignment loops of all actors (without monotone progress) in one
call (:mod:`formulations.banded_compiled`), the same kernel on the same numbers as one call each,
on inputs stacked for all actors at once and with the common results built in bulk
(:mod:`formulations.banded_many`); with a turn radius each actor goes through the back-end's
``solve`` (the convex mode per problem).

Threads: ``threads=N`` splits the actors into N contiguous parts of nearly equal size (every
input is checked first, for the whole batch: ``us_core.stitch.stitch_batch_parts_stacked``).
Each part runs on a thread of its own (the first on the calling thread): its exact stitch
(us_core's serial kernels), its problems and its batched solve (one compiled call for its
loops, one each for its projections, paths and audit). The compiled kernels release the GIL
and the Python between them (about a third of the time on one thread) takes turns, so two
threads pay on a machine with an idle core and cost a few per cent of CPU on a busy one. No
state is shared between the parts (each part's arrays are its own, and nothing writes them
after they are made; what is cached on a shared ``GoalPath`` is computed from it alone), so
the results do not depend on the number of threads or the order of the actors. numba's OpenMP
threads are not used (a ``stitch_batch`` with ``threads > 1``
leaves them spinning while the solves run).

Examples
--------
>>> import numpy as np
>>> from us_core import GaussianTrajectory, GoalPath
>>> t = np.arange(1, 31) * 0.1
>>> trajs = [GaussianTrajectory(np.c_[v * t, 0.1 * t], np.tile(np.eye(2), (30, 1, 1)))
...          for v in (8.0, 10.0, 12.0)]
>>> out = solve_joint_batch(trajs, GoalPath([[0, 0], [100, 0]]), smoothness=1.0)
>>> [r.status.name for r in out], out[0].backend
(['OPTIMAL', 'OPTIMAL', 'OPTIMAL'], 'banded')
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

import us_core
from formulations import options as opt
from formulations import registry
from formulations.problem import check_anchor, from_stitch_many
from formulations.result import JointResult
from us_core import ActorShape, GaussianTrajectory, GoalPath, InputError, StitchParams
from us_core.inputs import COORDINATE_LIMIT
from us_core.stitch import StitchedBatch, stitch_batch_parts_stacked
from us_core.validation import check_bool, check_integer, check_positive

__all__ = ["solve_joint_batch"]

FloatArray = NDArray[np.float64]


def _anchors(anchors: Any, count: int) -> list[FloatArray | None]:
    """One y_0 (or None) per actor, each checked as ``prepare`` checks a single anchor."""
    if anchors is None:
        return [None] * count
    if not isinstance(anchors, Sequence | np.ndarray) or isinstance(anchors, str):
        raise InputError(
            "anchors", f"must be a sequence with one entry per actor, got {type(anchors).__name__}"
        )
    items = list(anchors)
    if len(items) != count:
        raise InputError("anchors", f"has {len(items)} entries for {count} trajectories")
    given = [i for i, a in enumerate(items) if a is not None]
    points = [items[i] for i in given]
    if all(isinstance(a, np.ndarray) and a.dtype == np.float64 and a.shape == (2,) for a in points):
        # Float points (2,) all at once: check_anchor's copies and checks, in one array.
        stacked = np.array(points).reshape(-1, 2)
        if np.isfinite(stacked).all() and (np.abs(stacked) <= COORDINATE_LIMIT).all():
            fast: list[FloatArray | None] = [None] * count
            for i, row in zip(given, stacked, strict=True):
                fast[i] = row
            return fast
    out: list[FloatArray | None] = []
    for i, a in enumerate(items):
        if a is None:
            out.append(None)
            continue
        out.append(check_anchor("anchors", a, i))
    return out


def solve_joint_batch(
    trajectories: Sequence[GaussianTrajectory],
    goals: Sequence[GoalPath] | GoalPath,
    polygons: Sequence[ArrayLike | None] | None = None,
    *,
    shapes: Sequence[ActorShape | None] | ActorShape | None = None,
    params: StitchParams | None = None,
    smoothness: float = 0.0,
    turn_radius: float | None = None,
    anchors: Sequence[ArrayLike | None] | None = None,
    backend: str = "banded",
    monotone: bool = False,
    threads: int | None = None,
    **options: Any,
) -> list[JointResult]:
    """Solve the joint program for many actors; the results of one call each.

    Parameters
    ----------
    trajectories : sequence of GaussianTrajectory
        Horizons may differ.
    goals : GoalPath or sequence of GoalPath
        One per actor, or one shared by all.
    polygons : sequence of (H_i, V_i, 2) arrays or None, optional
        Explicit footprints per actor (None for an actor without one).
    shapes : ActorShape or sequence of ActorShape or None, optional
        Rectangle footprints per actor (or one for all); not both for one actor.
    params : StitchParams, optional
        Shared by all actors; the paper's defaults when omitted.
    smoothness : float
        w ≥ 0, shared by all actors.
    turn_radius : float, optional
        R > 0 [m], shared by all actors, on a back-end with the ``turn_radius`` capability:
        each actor is then solved on its own (the convex mode, or casadi's NLP, per problem),
        as :func:`formulations.solve_joint` solves it.
    anchors : sequence of (2,) or None, optional
        y_0 of each actor (None for an actor without one).
    backend : str
        Any back-end of :func:`formulations.available_backends` (default ``"banded"``).
    monotone : bool
        Monotone progress of the goal points (CONTRACT §3) for every actor.
    threads : int, optional
        Threads over contiguous parts of the actors, each part stitched and solved on its own
        (default 1: all on the calling thread; see the module docstring).
    **options
        Options of the back-end, as :func:`formulations.solve_joint` takes them.

    Returns
    -------
    list of JointResult
        In the order of ``trajectories``. ``setup_time`` carries each actor's share of the
        batched exact stitch.

    Raises
    ------
    InputError
        As :func:`formulations.solve_joint` and ``us_core.stitch_batch``, naming the argument
        (and the actor's index).
    BackendUnavailableError
        The back-end's package is not installed.
    """
    start = time.perf_counter()
    spec = registry.get(backend)
    module = registry.load(spec.name)
    parsed = opt.parse(backend, options, module.OPTIONS)
    w = opt.check_smoothness(smoothness)
    mono = check_bool("monotone", monotone)
    radius = None if turn_radius is None else check_positive("turn_radius", turn_radius)
    registry.require(spec, "monotone", mono)
    registry.require(spec, "turn_radius", radius is not None)
    workers = 1 if threads is None else check_integer("threads", threads, low=1)
    trajs = list(trajectories)
    count = len(trajs)
    if count == 0:
        return []
    y0s = _anchors(anchors, count)
    params = us_core.inputs.DEFAULT_PARAMS if params is None else params
    parts = min(workers, count)
    # Every input checked here; each part's exact stitch runs where the part is solved.
    runs = stitch_batch_parts_stacked(
        parts, trajs, goals, polygons, shapes=shapes, params=params, method="exact"
    )
    goal_list = [goals] * count if isinstance(goals, GoalPath) else list(goals)
    bounds = [count * j // parts for j in range(parts + 1)]
    shared = (time.perf_counter() - start) / count
    many = getattr(module, "solve_batch", None)

    def part(j: int) -> list[JointResult]:
        """Actors bounds[j]:bounds[j + 1]: their stitch, problems and solves, on one thread."""
        begin = time.perf_counter()
        lo, hi = bounds[j], bounds[j + 1]
        run = runs[j]()
        stacked = run if isinstance(run, StitchedBatch) else None
        stitched = run.results if isinstance(run, StitchedBatch) else run
        problems = from_stitch_many(
            trajs[lo:hi],
            goal_list[lo:hi],
            params,
            stitched,
            smoothness=w,
            turn_radius=radius,
            anchors=y0s[lo:hi],
            monotone=mono,
            means=None if stacked is None else stacked.means,
        )
        prep = shared + (time.perf_counter() - begin) / (hi - lo)
        if many is not None:
            batched: list[JointResult] = many(problems, parsed, prep, stitched=stacked)
            return batched
        out = []
        for problem in problems:
            result: JointResult = module.solve(problem, parsed)
            out.append(replace(result, setup_time=result.setup_time + prep))
        return out

    if parts == 1:
        return part(0)
    # Parts 1.. on pool threads, part 0 on the calling thread meanwhile.
    with ThreadPoolExecutor(parts - 1) as pool:
        later = [pool.submit(part, j) for j in range(1, parts)]
        done = [part(0)] + [f.result() for f in later]
    return [r for chunk in done for r in chunk]
