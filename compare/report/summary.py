"""The numbers of a run: :func:`summarize` turns the results and ablation tables into the summary.

Only arithmetic over the tables the store holds (percentiles, means, per-maneuver and per-cell
aggregates); the field-by-field meaning is in :mod:`compare.report.schema`, and the figures and
the text that show the numbers are in :mod:`compare.report.figures` and
:mod:`compare.report.render`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from compare.harness.store import ERROR
from compare.metrics import MANEUVERS
from compare.report.schema import SCHEMA_VERSION

__all__ = ["summarize", "table_rows"]

FloatArray = NDArray[np.float64]


def _f(x: Any) -> float | None:
    """A finite float, or None."""
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


def _pct(values: Sequence[float] | FloatArray, q: float) -> float | None:
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    return _f(np.percentile(a, q)) if a.size else None


def _mean(values: Sequence[float] | FloatArray) -> float | None:
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    return _f(a.mean()) if a.size else None


def _cte_stats(ctes: list[list[float]], n: int) -> dict[str, Any]:
    if not ctes:
        return {"count": 0, "mean": [None] * n, "median": [None] * n}
    a = np.asarray(ctes, dtype=float)
    return {
        "count": int(a.shape[0]),
        "mean": [_f(x) for x in np.nanmean(a, axis=0)],
        "median": [_f(x) for x in np.nanmedian(a, axis=0)],
    }


def table_rows(table: pa.Table, columns: Sequence[str]) -> list[dict[str, Any]]:
    """The rows of ``table`` as dicts, with those of ``columns`` that it has."""
    return table.select([c for c in columns if c in table.column_names]).to_pylist()


_SUMMARY_COLUMNS = (
    "index",
    "key",
    "maneuver",
    "method",
    "status",
    "success",
    "error",
    "cte",
    "objective",
    "latency_ns",
    "first_call_ns",
    "setup_time",
    "backend_setup_time",
    "reference",
    "reference_status",
    "objective_gap",
    "objective_gap_rel",
    "waypoint_gaps",
    "prefix_distance",
    "different_waypoints",
    "differs",
    "last_steps",
    "not_converged",
    "stationary_points",
    "continuation_steps",
    "continuation_capped",
    "reference_cte",
    "compared_cte",
    "reference_waypoints",
    "gap_bound",
)


def _method_summary(rows: list[dict[str, Any]], description: str, n: int) -> dict[str, Any]:
    ctes = [r["cte"] for r in rows if r["cte"] is not None]
    by: dict[str, list[list[float]]] = {}
    for r in rows:
        if r["cte"] is not None:
            by.setdefault(r["maneuver"] or "unknown", []).append(r["cte"])
    order = [m for m in MANEUVERS if m in by] + sorted(set(by) - set(MANEUVERS))
    lat = np.asarray([x for r in rows for x in (r["latency_ns"] or [])], dtype=float) * 1e-6
    first = np.asarray(
        [r["first_call_ns"] for r in rows if r["first_call_ns"] is not None], dtype=float
    )
    first *= 1e-6
    setup = [r["setup_time"] * 1e3 for r in rows if r["setup_time"] is not None]
    bset = [
        r["backend_setup_time"] * 1e3
        for r in rows
        if r["backend_setup_time"] is not None and math.isfinite(r["backend_setup_time"])
    ]
    obj = [
        r["objective"] for r in rows if r["objective"] is not None and math.isfinite(r["objective"])
    ]
    errs: dict[str, int] = {}
    for r in rows:
        if r["status"] == ERROR:
            msg = str(r["error"])
            # One message per kind of failure: drop the scenario key the methods put first.
            if " on " in msg and ": " in msg:
                head, _, rest = msg.partition(": ")
                msg = f"{head.split(' on ')[0]}: {rest}"
            errs[msg[:300]] = errs.get(msg[:300], 0) + 1
    succeeded = sum(1 for r in rows if r["success"])
    failed = sum(1 for r in rows if r["status"] == ERROR)
    return {
        "description": description,
        "rows": len(rows),
        "succeeded": succeeded,
        "failed": failed,
        "success_rate": _f(succeeded / len(rows)) if rows else None,
        "cte": {
            "all": _cte_stats(ctes, n),
            "by_maneuver": {m: _cte_stats(by[m], n) for m in order},
        },
        "latency_ms": {
            "samples": int(lat.size),
            "p50": _pct(lat, 50),
            "p95": _pct(lat, 95),
            "p99": _pct(lat, 99),
            "mean": _mean(lat),
            "min": _f(lat.min()) if lat.size else None,
            "max": _f(lat.max()) if lat.size else None,
        },
        "first_call_ms": {
            "count": int(first.size),
            "median": _pct(first, 50),
            "max": _f(first.max()) if first.size else None,
        },
        "setup_ms": {"median": _pct(setup, 50), "p95": _pct(setup, 95)},
        "backend_setup_ms": {"median": _pct(bset, 50), "p95": _pct(bset, 95)} if bset else None,
        "objective": {"mean": _mean(obj), "median": _pct(obj, 50)} if obj else None,
        "errors": [
            {"message": m, "count": c}
            for m, c in sorted(errs.items(), key=lambda kv: (-kv[1], kv[0]))[:5]
        ],
    }


def _by_waypoint(gaps: list[list[float]]) -> list[float | None]:
    """Mean gap at each waypoint t = 1..H (over the scenarios that have waypoint t)."""
    h = max(len(g) for g in gaps)
    a = np.full((len(gaps), h), np.nan)
    for i, g in enumerate(gaps):
        a[i, : len(g)] = g
    return [_mean(a[:, t]) for t in range(h)]


def _convergence_summary(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """Why the alternating method differs from the exact one (CONTRACT §2), or None elsewhere.

    Counts of waypoints and of scenarios (with at least one such waypoint) that are *not
    converged* or at *another stationary point*, the continuation's steps, and the last step of
    the alternating method over all waypoints.
    """
    labelled = [r for r in rows if r["not_converged"] is not None]
    if not labelled:
        return None
    slow = [int(r["not_converged"]) for r in labelled]
    other = [int(r["stationary_points"]) for r in labelled]
    steps = [int(r["continuation_steps"]) for r in labelled if r["continuation_steps"]]
    last = [x for r in labelled for x in (r["last_steps"] or [])]
    return {
        "scenarios": len(labelled),
        "waypoints": len(last),
        "not_converged": {"waypoints": sum(slow), "scenarios": sum(1 for c in slow if c)},
        "another_stationary_point": {
            "waypoints": sum(other),
            "scenarios": sum(1 for c in other if c),
        },
        "capped": sum(int(r["continuation_capped"] or 0) for r in labelled),
        "continuation_steps": {"median": _pct(steps, 50), "max": _pct(steps, 100)},
        "last_step_m": {"median": _pct(last, 50), "max": _pct(last, 100)},
    }


def _gap_summary(rows: list[dict[str, Any]], n: int) -> dict[str, Any] | None:
    measured = [r for r in rows if r["reference"]]
    if not measured:
        return None
    ok = [r for r in measured if r["objective_gap"] is not None]
    not_compared: dict[str, int] = {}
    for r in measured:
        if r["objective_gap"] is None:
            reason = str(r["reference_status"] or r["status"])[:200]
            not_compared[reason] = not_compared.get(reason, 0) + 1
    gap = [r["objective_gap"] for r in ok]
    rel = [r["objective_gap_rel"] for r in ok]
    way = [x for r in ok for x in (r["waypoint_gaps"] or [])]
    diff = [r for r in ok if r["differs"]]
    dist = [r["prefix_distance"] for r in diff]
    deltas = [
        np.asarray(r["compared_cte"], float) - np.asarray(r["reference_cte"], float)
        for r in measured
        if r["compared_cte"] is not None and r["reference_cte"] is not None
    ]
    bound = [r["gap_bound"] for r in measured if r["gap_bound"] is not None]
    waypoints = sorted(
        {int(r["reference_waypoints"]) for r in measured if r["reference_waypoints"]}
    )
    d = np.asarray(deltas, dtype=float).reshape(-1, n)

    def five(v: Sequence[float]) -> dict[str, float | None]:
        return {
            "mean": _mean(v),
            "median": _pct(v, 50),
            "p95": _pct(v, 95),
            "max": _pct(v, 100),
            "min": _pct(v, 0),
        }

    return {
        "reference": str(measured[0]["reference"]),
        "compared": len(ok),
        "waypoints": waypoints,
        "objective_gap": five(gap),
        "gap_bound": five(bound),
        "objective_gap_rel": five(rel),
        "waypoint_gap": {
            "mean": _mean(way),
            "max": _pct(way, 100),
            "by_waypoint": _by_waypoint([r["waypoint_gaps"] for r in ok if r["waypoint_gaps"]]),
        }
        if way
        else None,
        "differs": {
            "count": len(diff),
            "rate": _f(len(diff) / len(ok)) if ok else None,
            "waypoints": sum(int(r["different_waypoints"] or 0) for r in ok),
        },
        "convergence": _convergence_summary(ok),
        "distance_m": {"mean": _mean(dist), "median": _pct(dist, 50), "max": _pct(dist, 100)},
        "cte_delta": {
            "mean": [_f(x) for x in d.mean(axis=0)] if d.size else [None] * n,
            "median": [_f(x) for x in np.median(d, axis=0)] if d.size else [None] * n,
        },
        "not_compared": not_compared,
    }


def _axis_values(values: Iterable[Any]) -> list[float | None]:
    return [None if v is None else float(v) for v in values]


def _grid_summary(
    table: pa.Table, grid: str, plan: Mapping[str, Any], horizons: Sequence[float]
) -> dict[str, Any] | None:
    if table.num_rows == 0:
        return None
    rows = [
        r
        for r in table_rows(table, ("grid", "method", *_AXES[grid], "success", "cte"))
        if r["grid"] == grid
    ]
    if not rows:
        return None
    a_name, b_name = _AXES[grid]

    def axis(name: str) -> list[float | None]:
        if name in plan:
            return _axis_values(plan[name])
        seen = {r[name] for r in rows}
        return _axis_values(sorted(seen, key=lambda v: (v is not None, v or 0.0)))

    a_vals, b_vals = axis(a_name), axis(b_name)
    n = len(horizons)
    sums = np.zeros((len(a_vals), len(b_vals), n))
    counts = np.zeros((len(a_vals), len(b_vals)), dtype=int)

    def find(vals: list[float | None], v: Any) -> int | None:
        for i, x in enumerate(vals):
            if (x is None and v is None) or (
                x is not None and v is not None and abs(x - v) < 1e-12
            ):
                return i
        return None

    for r in rows:
        if not r["success"] or r["cte"] is None:
            continue
        i, j = find(a_vals, r[a_name]), find(b_vals, r[b_name])
        if i is None or j is None:
            continue
        sums[i, j] += np.asarray(r["cte"], float)
        counts[i, j] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        means = sums / counts[..., None]
    by_h = [[[_f(x) for x in cell] for cell in row] for row in means]
    return {
        "method": str(plan.get("method", rows[0]["method"])),
        a_name: a_vals,
        b_name: b_vals,
        "horizon": float(horizons[-1]),
        "cte_mean": [[cell[-1] for cell in row] for row in by_h],
        "cte_mean_by_horizon": by_h,
        "count": counts.tolist(),
    }


_AXES = {
    "lambda0_alpha": ("lambda0", "alpha"),
    "smoothness_turn_radius": ("smoothness", "turn_radius"),
}


def summarize(
    results: pa.Table, ablation: pa.Table | None, manifest: Mapping[str, Any]
) -> dict[str, Any]:
    """The summary of a run (its fields are documented in :mod:`compare.report.schema`)."""
    horizons = [float(h) for h in manifest["fingerprint"]["horizons"]]
    n = len(horizons)
    rows = table_rows(results, _SUMMARY_COLUMNS)
    order = list(manifest.get("methods", []))
    order += sorted({r["method"] for r in rows} - set(order))
    by_method: dict[str, list[dict[str, Any]]] = {m: [] for m in order}
    for r in rows:
        by_method[r["method"]].append(r)
    descriptions = manifest.get("descriptions", {})
    methods = {
        m: _method_summary(rs, str(descriptions.get(m, "")), n) for m, rs in by_method.items() if rs
    }
    gaps = {}
    for m, rs in by_method.items():
        g = _gap_summary(rs, n)
        if g is not None:
            gaps[m] = g
    plan = manifest.get("ablation", {}) or {}
    ablation_summary: dict[str, Any] = {}
    if ablation is not None:
        for grid in _AXES:
            if grid in plan:
                s = _grid_summary(ablation, grid, plan[grid], horizons)
                if s is not None:
                    ablation_summary[grid] = s
    data = manifest.get("data", {})
    fp = manifest["fingerprint"]
    return {
        "schema_version": SCHEMA_VERSION,
        "generated": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "data": {
            "kind": str(data.get("kind", "")),
            "path": str(data.get("path", "")),
            "description": str(data.get("description", "")),
            "scenarios": int(manifest.get("scenarios", 0)),
            "skipped": data.get("skipped"),
            "maneuvers": dict(data.get("maneuvers", {})),
        },
        "predictor": {
            "label": str(data.get("predictor") or "learned"),
            "model": str(data.get("predictor_model", "")),
        },
        "goal_choice": str(fp["goal_choice"]),
        "seed": int(fp["seed"]),
        "horizons": horizons,
        "params": dict(fp["params"]),
        "settings": dict(manifest.get("config", {})),
        "machine": dict(manifest.get("machine", {})),
        "versions": dict(manifest.get("versions", {})),
        "methods": methods,
        "gaps": gaps,
        "ablation": ablation_summary,
    }
