"""A method's row of the results, and the latency pass that times the methods.

Here are the row of :data:`~compare.harness.store.RESULT_SCHEMA` a method fills in the accuracy
pass (:func:`method_row`), the helpers every row builder shares (its error message, its
cross-track errors, the goal fit) and the latency pass (:func:`latency_pass`). The gap
references, the ablation and the scheduling of scenarios live elsewhere in the harness.

Accuracy pass
-------------
For each scenario, the learned mode is chosen once (:func:`compare.methods.choose_scenario_mode`,
dynamic time warping to the goal), outside every method's timer; its time is the row's
``mode_choice_ns``, the same on every row of the scenario that uses the modes. Each method is
then prepared (``setup_time``), solved and tracked once, and its result audited after that
(:meth:`~compare.methods.Method.audit`: ``max_violation``, ``violations``): a row is a
**success** when its status is OK and no residual is over its tolerance. The row also keeps
the scenario's **goal fit** (``goal_fit``: the distance [m] of the ground truth at 1..6 s to
the goal path, which tells a stitching failure from a map that does not describe the drive)
and the number of candidate goal paths.

Latency pass
------------
After the accuracy pass, :func:`latency_pass` times every method on ``latency_limit``
scenarios spread over the set, in one process that is the only busy one of the run: by
default a freshly started one (``latency_fresh``), so that each method's **first call** in it
is cold; it is made apart from the samples (``first_call_ns``). Then ``warmup`` untimed calls
and up to ``repeats`` timed ones (stopping once ``latency_budget`` seconds are taken), each
timed in two parts with :func:`time.perf_counter_ns`: the method (``method_ns``:
:meth:`~compare.methods.Method.solve`) and the tracking (``track_ns``:
:meth:`~compare.methods.Method.track`); ``latency_ns`` is their sum per call. Preparation and
the mode choice stay outside both timers. ``latency.json`` states how the pass ran (processes,
cores, the load average of the machine during it) and :data:`CACHES`, everything that survives
from one timed call to the next.
"""

from __future__ import annotations

import multiprocessing
import os
import socket
import sys
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from compare.harness import store
from compare.harness.config import RunConfig, latency_indices, method_options
from compare.harness.executors import quiet_stdout
from compare.harness.store import ERROR, OK_STATUSES
from compare.lanes import assign_goals
from compare.methods import Method, ModeChoice, Prepared, choose_scenario_mode, registry
from compare.metrics import HORIZONS, cross_track_error
from compare.scenario import Scenario
from us_core.errors import StitchError
from us_core.geometry import project_polyline
from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder

__all__ = [
    "CACHES",
    "WORKER",
    "LatencyResult",
    "LatencyTask",
    "base_row",
    "error_row",
    "goal_fit",
    "latency_pass",
    "message",
    "method_row",
    "mode_choice",
    "number",
    "scenario_cte",
    "time_chunk",
    "with_goal",
]

FloatArray = NDArray[np.float64]

#: ``host:pid`` of this process, on every row it writes.
WORKER = f"{socket.gethostname()}:{os.getpid()}"
#: Methods already called by the latency pass in this process (their first call is apart).
_CALLED: set[str] = set()

#: Everything that survives from one timed call to the next: (what, where, what it holds).
#: The report lists them; a test checks that every cache in the code is named here.
CACHES = (
    (
        "prepared state",
        "compare.methods.Prepared",
        "the validated goal path, the chosen mode and the actor's state: built once per "
        "scenario and method by prepare(), outside the timers, and reused by every call",
    ),
    (
        "compiled kernels",
        "us_core._numba",
        "numba kernels, compiled once per process and argument layout (cache=True: loaded "
        "from __pycache__ on disk); the first call that needs one pays for it",
    ),
    (
        "compiled kernels",
        "us_core._many_numba",
        "numba kernels of us_core's batched projection and extension over many actors' rows "
        "(the joint batch's results), compiled once per process (cache=True: loaded from "
        "__pycache__ on disk)",
    ),
    (
        "no-footprint rows",
        "us_core.stitch",
        "the footprint arrays one actor without a footprint passes to the compiled stages, "
        "made once per horizon (read only)",
    ),
    (
        "problem patterns",
        "formulations.build",
        "lru_caches of the joint program's sparsity pattern and index arrays per horizon "
        "(read only)",
    ),
    (
        "OSQP layouts",
        "formulations.osqp_",
        "lru_caches of the CSR layout, the upper triangle's int32 indices and the τ-bound rows "
        "per horizon, OSQP_INFTY and the release check (read only; the OSQP solver itself is "
        "set up anew in every call)",
    ),
    (
        "polish layouts",
        "formulations.refine",
        "lru_cache of the KKT layout per horizon (read only)",
    ),
    (
        "CasADi functions",
        "formulations.casadi_",
        "per-thread compiled qpsol and IPOPT Functions per horizon (and thinning of the "
        "chain for the turn-radius NLP)",
    ),
    (
        "cvxpy problems",
        "formulations.cvxpy_",
        "a per-thread compiled DPP problem per (horizon, solver); parameters are set anew in "
        "every call, solved without warm start",
    ),
    (
        "lane index",
        "compare.goal_paths",
        "the lane graph's segment index per LaneGraph (weak references): used when goal "
        "paths are built, never inside a timed call",
    ),
    (
        "plug-in methods",
        "compare.plugins",
        "lru_cache of the methods the us_stitch.methods entry points declare (read once per "
        "process, at registry lookup, never inside a timed call)",
    ),
    (
        "predictor interpolation",
        "compare.predictors.knn_modes",
        "lru_caches of the kinematic prior's spline weights, knots and clustering grid per "
        "(dt, horizon) (read only): used when the short-term trajectories are predicted, "
        "before any method runs",
    ),
    (
        "predictor fit matrices",
        "compare.predictors.knn_features",
        "lru_cache of the state fits' design matrices and (XᵀX)⁻¹ per (window, dt, degree) "
        "(read only): used when the short-term trajectories are predicted",
    ),
    (
        "compiled kernels",
        "compare.predictors._numba",
        "numba twins of the predictors' propagation, state fits, lane features and blend, "
        "compiled once per process (cache=True: loaded from __pycache__ on disk); used when the "
        "short-term trajectories are predicted, before any method runs",
    ),
    (
        "compiled kernels",
        "formulations._banded_numba",
        "numba kernels of the banded back-end's stages, compiled once per process (cache=True: "
        "loaded from __pycache__ on disk)",
    ),
    (
        "compiled kernels",
        "formulations._banded_loop_numba",
        "the numba kernel of the banded back-end's reassignment loop (solves, J, projections), "
        "compiled once per process (cache=True: loaded from __pycache__ on disk)",
    ),
    (
        "smoothness bands",
        "formulations.banded_loop",
        "lru_cache of 2w DᵀD in the banded numpy loop's band storage per (horizon, w, anchor) "
        "(read only; each call adds its own terms to a copy)",
    ),
    (
        "compiled kernels",
        "formulations._turn_ipm_numba",
        "the numba kernel of the convex turn-radius mode's steps (a banded interior point), "
        "compiled once per process (cache=True: loaded from __pycache__ on disk)",
    ),
    (
        "step patterns",
        "formulations.turn_step",
        "lru_cache of the convex turn-radius steps' P pattern per horizon (read only; each "
        "call gets its own copies)",
    ),
    (
        "compiled kernels",
        "formulations._audit_numba",
        "the numba kernel of the joint result's audit (τ bounds, goal points), compiled once "
        "per process (cache=True: loaded from __pycache__ on disk)",
    ),
    (
        "default parameters",
        "formulations.problem",
        "the paper's StitchParams() built once (frozen, read only) for calls without params",
    ),
    (
        "compiled kernels",
        "formulations._bb_numba",
        "numba kernels of the branch and bound's stages, compiled once per process (cache=True: "
        "loaded from __pycache__ on disk)",
    ),
    (
        "compiled kernels",
        "formulations._monotone_numba",
        "numba kernels of the monotone dynamic program's stages, compiled once per process "
        "(cache=True: loaded from __pycache__ on disk)",
    ),
    (
        "compiled kernels",
        "formulations._banded_linalg_numba",
        "numba kernels of the banded back-end's factor and solves, compiled once per process "
        "(cache=True: loaded from __pycache__ on disk)",
    ),
    (
        "compiled kernels",
        "formulations._turn_rows_numba",
        "numba kernels of the convex turn-radius mode's rows, thinning and curvature check, "
        "compiled once per process (cache=True: loaded from __pycache__ on disk)",
    ),
    (
        "compiled kernels",
        "formulations._turn_walk_numba",
        "the numba kernels of the convex turn-radius mode's walk back within the limit, compiled "
        "once per process (cache=True: loaded from __pycache__ on disk)",
    ),
    (
        "compiled kernels",
        "formulations._turn_objective_numba",
        "the numba kernel of the convex turn-radius mode's J of an assignment, compiled once "
        "per process (cache=True: loaded from __pycache__ on disk)",
    ),
    (
        "package lookup",
        "formulations.turn_convex",
        "a functools cache of whether Clarabel can be imported (looked up once per process)",
    ),
    (
        "projection offsets",
        "us_core._kernels",
        "lru_cache of the flat row offsets of the numpy projections per array shape (read only)",
    ),
    (
        "extension steps",
        "us_core.extension",
        "lru_cache of the extension's sample offsets j·s and shrink factors per (J, s) (read only)",
    ),
    (
        "kernel cache stamp",
        "us_core.kernel_cache",
        "once per process and folder: the stamp of the sources beside the numba kernels, which "
        "drops their on-disk cache index when a source changed (before any kernel runs)",
    ),
)


def message(e: BaseException) -> str:
    """The text a row keeps of an exception (its type too, unless the library raised it)."""
    text = str(e) or type(e).__name__
    return text if isinstance(e, StitchError) else f"{type(e).__name__}: {text}"


def scenario_cte(scenario: Scenario, traj: FloatArray, cfg: RunConfig) -> list[float]:
    """Cross-track errors [m] of ``traj`` against the scenario's ground truth, per horizon."""
    return cross_track_error(
        traj, scenario.future, horizons=cfg.horizons, dt=scenario.dt, origin=scenario.position
    ).tolist()


def goal_fit(scenario: Scenario) -> list[float]:
    """Distance [m] from the ground truth at 1..6 s to the scenario's goal path.

    The goal is the chosen candidate (the oracle's under the paper's choice): where it runs far
    from what the driver did, no method that follows it can be accurate. NaN at a horizon the
    ground truth does not reach.
    """
    future = np.asarray(scenario.future, dtype=np.float64)
    steps = np.rint(np.asarray(HORIZONS) / scenario.dt).astype(np.int64)
    inside = steps <= future.shape[0]
    out = np.full(len(HORIZONS), np.nan)
    if inside.any():
        points = future[steps[inside] - 1]
        out[inside] = project_polyline(scenario.goal.points, points).distances
    return out.tolist()


def number(value: Any) -> float | None:
    """``value`` as a float, or None when it is missing or not a number."""
    if value is None:
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def base_row(index: int, s: Scenario, method: str) -> dict[str, Any]:
    """The columns of a result row that name the scenario and the method."""
    return {
        "index": index,
        "key": s.key,
        "scenario_id": s.scenario_id,
        "actor_id": s.actor_id,
        "source": s.source,
        "maneuver": s.maneuver,
        "goal_choice": s.goal_choice,
        "predictor": None if s.modes is None else s.modes.predictor,
        "method": method,
        "worker": WORKER,
        "reference": "",
        "error": "",
        "candidates": len(s.candidates),
    }


def error_row(index: int, s: Scenario, method: str, text: str) -> dict[str, Any]:
    """The row of a method that failed on a scenario with the message ``text``."""
    row = base_row(index, s, method)
    row.update(status=ERROR, success=False, error=text)
    return row


def mode_choice(s: Scenario) -> ModeChoice | None:
    """The scenario's mode choice, once for all its methods (None: it has no usable modes).

    Without one, each method that needs the modes fails in its own ``prepare`` with the reason.
    """
    if s.modes is None:
        return None
    try:
        return choose_scenario_mode(s)
    except Exception:
        return None


def _violations(violations: Mapping[str, float]) -> str:
    return "; ".join(f"{k}={v:.3g}" for k, v in violations.items())


def method_row(
    index: int, s: Scenario, method: Method, cfg: RunConfig, *, choice: ModeChoice | None = None
) -> tuple[dict[str, Any], Prepared | None]:
    """The result row of ``method`` on ``s``, and its prepared state (None if prepare failed).

    ``choice`` is the scenario's mode (:func:`mode_choice`); computed here when omitted. Never
    raises for a failure of the method: the row says ``status="error"`` and why.
    """
    row = base_row(index, s, method.name)
    try:
        row["goal_fit"] = goal_fit(s)
    except Exception:  # a goal the method cannot use either: its prepare says why
        row["goal_fit"] = None
    if method.uses_modes:
        if choice is None:
            choice = mode_choice(s)
        if choice is not None:
            row.update(mode_choice_ns=choice.time_ns, mode_choice=choice.how)
    t0 = time.perf_counter_ns()
    try:
        state = method.prepare(
            s,
            params=cfg.params,
            choice=choice if method.uses_modes else None,
            **method_options(method, cfg),
        )
    except Exception as e:
        row.update(status=ERROR, success=False, error=message(e))
        return row, None
    row["setup_time"] = (time.perf_counter_ns() - t0) * 1e-9
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            out = method.run(state)
        audit = method.audit(state, out)
        cte = scenario_cte(s, out.trajectory, cfg)
    except Exception as e:
        row.update(status=ERROR, success=False, error=message(e))
        return row, state
    if caught:
        messages = dict.fromkeys(f"{w.category.__name__}: {w.message}" for w in caught)
        row["warnings"] = "; ".join(messages)[:1000]
    extra = out.extra
    row.update(
        status=str(out.status),
        success=str(out.status) in OK_STATUSES and audit.ok,
        cte=cte,
        trajectory=np.asarray(out.trajectory).tolist(),
        path=None if out.path is None else np.asarray(out.path).tolist(),
        objective=float(out.objective),
        iterations=int(out.iterations),
        mode=extra.get("mode"),
        breakaway=extra.get("T"),
        backend_setup_time=number(extra.get("setup_time")),
        backend_solve_time=number(extra.get("backend_solve_time")),
        smoothness=number(extra.get("smoothness")),
        turn_radius=number(extra.get("turn_radius")),
        max_violation=audit.max_violation,
        violations=_violations(audit.violations),
    )
    return row, state


# --------------------------------------------------------------------------------------------
# The latency pass
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LatencyTask:
    """Some scenarios to time: ``(scenario, methods)`` pairs, and the settings."""

    items: list[tuple[Scenario, tuple[str, ...]]]
    config: RunConfig


@dataclass(frozen=True, eq=False)
class LatencyResult:
    """The rows of a :class:`LatencyTask` and the state of the process that timed them."""

    rows: list[dict[str, Any]]
    worker: str
    load: float | None
    cold: tuple[str, ...]


def _load() -> float | None:
    try:
        return float(os.getloadavg()[0])
    except (OSError, AttributeError):  # not on every platform
        return None


def with_goal(s: Scenario, cfg: RunConfig) -> Scenario:
    """The scenario with the goal of ``cfg.goal_choice`` (itself when it has that one)."""
    if s.goal_choice == cfg.goal_choice:
        return s
    return assign_goals(s, cfg.goal_choice, params=cfg.params)  # type: ignore[arg-type]


def _median_s(values: Sequence[int]) -> float | None:
    return float(np.median(values)) * 1e-9 if values else None


def _time_method(
    method: Method, s: Scenario, choice: ModeChoice | None, cfg: RunConfig
) -> dict[str, Any]:
    """The latency row of one method on one scenario (never raises)."""
    row: dict[str, Any] = {"key": s.key, "method": method.name, "latency_error": ""}
    try:
        state = method.prepare(
            s,
            params=cfg.params,
            choice=choice if method.uses_modes else None,
            **method_options(method, cfg),
        )
        if method.name not in _CALLED:
            _CALLED.add(method.name)
            t0 = time.perf_counter_ns()
            method.run(state)
            row["first_call_ns"] = time.perf_counter_ns() - t0
        for _ in range(cfg.warmup):
            method.run(state)
        total: list[int] = []
        solve: list[int] = []
        track: list[int] = []
        budget = cfg.latency_budget * 1e9
        for _ in range(cfg.repeats):
            t0 = time.perf_counter_ns()
            solution = method.solve(state)
            t1 = time.perf_counter_ns()
            method.track(state, solution)
            t2 = time.perf_counter_ns()
            solve.append(t1 - t0)
            track.append(t2 - t1)
            total.append(t2 - t0)
            if sum(total) >= budget:
                break
    except Exception as e:
        row["latency_error"] = message(e)[:500]
        return row
    row.update(
        latency_ns=total,
        method_ns=solve,
        track_ns=track,
        run_time=_median_s(total),
        solve_time=_median_s(solve),
        track_time=_median_s(track),
    )
    return row


def time_chunk(task: LatencyTask) -> LatencyResult:
    """Time the methods of each scenario of ``task`` (in any process); never raises.

    Solvers' output and Python warnings are silenced while it runs.
    """
    available = registry()
    cold = tuple(sorted(_CALLED))
    load = _load()
    rows: list[dict[str, Any]] = []
    with quiet_stdout(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for original, names in task.items:
            try:
                s = with_goal(original, task.config)
            except Exception as e:
                text = f"goal choice: {message(e)}"[:500]
                rows += [{"key": original.key, "method": n, "latency_error": text} for n in names]
                continue
            choice = mode_choice(s)
            for name in names:
                method = available.get(name)
                if method is None:
                    text = f"method {name!r} is not available here"
                    rows.append({"key": s.key, "method": name, "latency_error": text})
                    continue
                rows.append(_time_method(method, s, choice, task.config))
    return LatencyResult(rows, WORKER, load, cold)


def _fresh_process(tasks: Sequence[LatencyTask]) -> Iterator[LatencyResult]:
    """Run the tasks one after the other in one freshly spawned process."""
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=1, mp_context=ctx)
    todo = iter(tasks)
    pending: set[Future[LatencyResult]] = set()
    try:
        for task in todo:
            pending.add(pool.submit(time_chunk, task))
            if len(pending) >= 2:  # bounded memory: at most two tasks in flight
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                yield from (f.result() for f in finished)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            yield from (f.result() for f in finished)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def latency_pass(
    output: str | Path,
    scenarios: Sequence[Scenario],
    names: Sequence[str],
    cfg: RunConfig,
    *,
    progress: bool = True,
) -> dict[str, Any]:
    """Time ``names`` on ``cfg.latency_limit`` of ``scenarios``; write the parts and latency.json.

    Run after the accuracy pass, so that the latency process is the only busy one of the run.
    Pairs already timed in ``output`` are skipped (a resumed run).

    Returns
    -------
    dict
        What ``latency.json`` holds (empty when the pass is off): ``scenarios`` and ``pairs``
        timed, ``processes`` (1), ``cpu_count``, ``fresh_process``, ``load_average``
        (``{start, end, max}`` of the 1-minute load average, every program on the machine
        included), ``first_calls`` (cold or warm), ``order`` (of the methods' first calls),
        ``caches`` (:data:`CACHES`), ``worker``, ``error`` (why the pass stopped early, "" when
        it did not: the results are kept either way).
    """
    out = Path(output)
    if cfg.latency_limit == 0 or not names:
        return {}
    picked = latency_indices(len(scenarios), cfg.latency_limit)
    done = store.latency_done(out)
    items = [
        (scenarios[i], tuple(n for n in names if (scenarios[i].key, n) not in done)) for i in picked
    ]
    items = [(s, ms) for s, ms in items if ms]
    info = store.read_latency_info(out)
    if not items:
        return info
    tasks = [
        LatencyTask(items[k : k + cfg.chunk_size], cfg)
        for k in range(0, len(items), cfg.chunk_size)
    ]
    loads = [x for x in (_load(),) if x is not None]
    start_load = loads[0] if loads else None
    writer = store.PartWriter(out)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(
            total=len(items), unit="scenario", desc="latency", file=sys.stderr, dynamic_ncols=True
        )
    results = _fresh_process(tasks) if cfg.latency_fresh else map(time_chunk, tasks)
    worker, first_cold, lost = WORKER, True, ""
    try:
        for k, result in enumerate(results):
            writer.write_latency(result.rows)
            if result.load is not None:
                loads.append(result.load)
            if k == 0:
                worker, first_cold = result.worker, not result.cold
            if bar is not None:
                bar.update(len(tasks[k].items))
    except Exception as e:  # a crashed latency process loses times, never the results
        lost = f"the latency pass stopped: {message(e)}"[:500]
    finally:
        if bar is not None:
            bar.close()
    end_load = _load()
    if end_load is not None:
        loads.append(end_load)
    timed = len(store.latency_done(out))
    fresh = bool(cfg.latency_fresh)
    info = {
        "scenarios": len(picked),
        "pairs": timed,
        "processes": 1,
        "cpu_count": os.cpu_count(),
        "fresh_process": fresh,
        "load_average": {
            "start": start_load,
            "end": end_load,
            "max": max(loads) if loads else None,
        },
        "first_calls": (
            "cold: each method's first call in a freshly started process"
            if fresh and first_cold
            else "warm: the timing process had called the methods before (the accuracy pass "
            "or an earlier run in the same process)"
        ),
        "order": list(names),
        "caches": [{"what": a, "where": b, "holds": c} for a, b, c in CACHES],
        "worker": worker,
        "repeats": cfg.repeats,
        "warmup": cfg.warmup,
        "budget_s": cfg.latency_budget,
        "error": lost,
    }
    store.write_latency_info(out, info)
    return info
