"""One timed row: a method prepared, warmed up and timed on one scenario.

Here are the row of :data:`~compare.harness.store.RESULT_SCHEMA` a method fills and the
helpers every row builder shares (its error message, its cross-track errors). The gap
references, the ablation and the scheduling of scenarios live elsewhere in the harness.

How latency is measured
-----------------------
For each scenario and method, :meth:`~compare.methods.Method.prepare` runs first, outside any
timer (its time is kept as ``setup_time``: validating inputs, choosing the mode by DTW). Then
``warmup`` calls of :meth:`~compare.methods.Method.run` whose times are dropped, and up to
``repeats`` calls each timed alone with :func:`time.perf_counter_ns` (``latency_ns``), stopping
early once ``latency_budget`` seconds of samples are taken (at least one sample is). The very
first call of a method in a worker process (cold caches, lazily imported back-ends, compiled
kernels loaded) is kept apart as ``first_call_ns``, and a joint back-end's own problem building
and compilation as ``backend_setup_time``: one-off costs are reported apart from the p50 / p95 /
p99, which are taken over all samples of a method. Several workers on a small machine share its
cores, so the report says how many ran.
"""

from __future__ import annotations

import os
import socket
import time
import warnings
from typing import Any

import numpy as np
from numpy.typing import NDArray

from compare.harness.config import RunConfig, method_options
from compare.harness.store import ERROR, OK_STATUSES
from compare.methods import Method, Prepared
from compare.metrics import cross_track_error
from compare.scenario import Scenario
from us_core.errors import StitchError

__all__ = ["WORKER", "base_row", "error_row", "message", "method_row", "number", "scenario_cte"]

FloatArray = NDArray[np.float64]

#: Methods already called in this process (their first call is the cold one).
_CALLED: set[str] = set()
#: ``host:pid`` of this process, on every row it writes.
WORKER = f"{socket.gethostname()}:{os.getpid()}"


def message(e: BaseException) -> str:
    """The text a row keeps of an exception (its type too, unless the library raised it)."""
    text = str(e) or type(e).__name__
    return text if isinstance(e, StitchError) else f"{type(e).__name__}: {text}"


def scenario_cte(scenario: Scenario, traj: FloatArray, cfg: RunConfig) -> list[float]:
    """Cross-track errors [m] of ``traj`` against the scenario's ground truth, per horizon."""
    return cross_track_error(
        traj, scenario.future, horizons=cfg.horizons, dt=scenario.dt, origin=scenario.position
    ).tolist()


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
    }


def error_row(index: int, s: Scenario, method: str, text: str) -> dict[str, Any]:
    """The row of a method that failed on a scenario with the message ``text``."""
    row = base_row(index, s, method)
    row.update(status=ERROR, success=False, error=text)
    return row


def _timed(method: Method, state: Prepared, cfg: RunConfig) -> tuple[Any, list[int], int | None]:
    first: int | None = None
    samples: list[int] = []
    out = None
    budget = cfg.latency_budget * 1e9
    for r in range(cfg.warmup + cfg.repeats):
        t0 = time.perf_counter_ns()
        out = method.run(state)
        elapsed = time.perf_counter_ns() - t0
        if r == 0 and method.name not in _CALLED:
            _CALLED.add(method.name)
            first = elapsed
        if r >= cfg.warmup:
            samples.append(elapsed)
            if sum(samples) >= budget:
                break
    return out, samples, first


def method_row(
    index: int, s: Scenario, method: Method, cfg: RunConfig
) -> tuple[dict[str, Any], Prepared | None]:
    """The result row of ``method`` on ``s``, and its prepared state (None if prepare failed).

    Never raises for a failure of the method: the row says ``status="error"`` and why.
    """
    row = base_row(index, s, method.name)
    t0 = time.perf_counter_ns()
    try:
        state = method.prepare(s, params=cfg.params, **method_options(method, cfg))
    except Exception as e:
        row.update(status=ERROR, success=False, error=message(e))
        return row, None
    row["setup_time"] = (time.perf_counter_ns() - t0) * 1e-9
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            out, samples, first = _timed(method, state, cfg)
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
        success=str(out.status) in OK_STATUSES,
        cte=cte,
        trajectory=np.asarray(out.trajectory).tolist(),
        path=None if out.path is None else np.asarray(out.path).tolist(),
        objective=float(out.objective),
        iterations=int(out.iterations),
        mode=extra.get("mode"),
        breakaway=extra.get("T"),
        run_time=float(np.median(samples)) * 1e-9,
        latency_ns=samples,
        first_call_ns=first,
        solve_time=number(extra.get("solve_time")),
        track_time=number(extra.get("track_time")),
        backend_setup_time=number(extra.get("setup_time")),
        backend_solve_time=number(extra.get("backend_solve_time")),
        smoothness=number(extra.get("smoothness")),
        turn_radius=number(extra.get("turn_radius")),
    )
    return row, state
