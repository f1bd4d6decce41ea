"""The comparison report: summary.json, report.html, report.md and figures (issue 5).

:func:`write_report` reads a run's output folder (:mod:`compare.runner`) and writes

- ``results.parquet`` — one row per scenario × method (:data:`compare.runner.RESULT_SCHEMA`),
  and ``ablation.parquet`` (:data:`compare.runner.ABLATION_SCHEMA`), gathered from the parts;
- ``summary.json`` — the numbers, in the schema below (:data:`SCHEMA`, checked by
  :func:`validate_summary` before it is written);
- ``figures/*.png`` — cross-track error against horizon per method (all scenarios, left turns,
  right turns: the paper's Figures 3a and 4), the (λ0, α) ablation heat map (Figure 3b) and the
  (w_smooth, R) one, latency distributions per method, the objective-gap histogram and
  case-study panels (lanes, the learned trajectory with its 1σ / 2σ ellipses, PP, US, joint,
  ground truth: Figure 5);
- ``report.html`` — self-contained (figures embedded as base64 PNG) — and ``report.md``.

Both reports state the data, the predictor (called "learned"), the goal choice (oracle or not),
the machine and the package versions.

Schema of ``summary.json`` (version 1)
--------------------------------------
Numbers that do not exist (no successful row, a horizon nobody reached) are ``null``; times are
in milliseconds, distances and cross-track errors in metres.

``schema_version`` (int, 1), ``generated`` (ISO time), ``data`` (``kind``, ``path``,
``description``, ``scenarios``, ``skipped``, ``maneuvers``: counts per class), ``predictor``
(``label``: what reports call it, "learned"; ``model``: what it is), ``goal_choice``
("oracle" | "compatibility"), ``seed``, ``horizons`` [s], ``params`` (the StitchParams),
``settings`` (the run's settings), ``machine``, ``versions``, and:

``methods``: for each method name —

- ``description``; ``rows``, ``succeeded``, ``failed`` (status "error"), ``success_rate``
  (succeeded / rows; success is status "ok", or "optimal" for a joint back-end);
- ``cte``: ``all`` and ``by_maneuver.<class>``, each ``{count, mean: [per horizon],
  median: [per horizon]}``, over the rows that produced a trajectory;
- ``latency_ms``: ``{samples, p50, p95, p99, mean, min, max}`` over every timed call of the
  method's ``run`` (preparation excluded);
- ``first_call_ms``: ``{count, median, max}`` of the first call in each worker process (cold
  caches, lazy imports, compilation), apart from the percentiles;
- ``setup_ms``: ``{median, p95}`` of ``prepare`` (outside the timer);
  ``backend_setup_ms``: ``{median, p95}`` of a joint back-end's own set-up, or null;
- ``objective``: ``{mean, median}`` of the stitching objective, or null;
- ``errors``: up to five ``{message, count}``, most frequent first.

``gaps``: for each approximate method measured against a reference (``us_alternating`` against
the exact per-waypoint optimum ``us_exact``; ``joint_<backend>`` against ``global``) —
``reference``, ``compared`` (scenarios with a certified gap), ``waypoints`` (horizons of the
compared problems: 60 for alternating, ``global_waypoints`` for the MIQP), ``objective_gap``
and ``objective_gap_rel`` (``{mean, median, p95, max, min}``: objective minus the reference's,
absolute and relative, where the reference is a proven optimum), ``gap_bound`` (the same five
of the certified upper bound on the gap: objective minus the reference's lower bound),
``waypoint_gap`` (``{mean, max, by_waypoint}``: over all waypoints, and the mean at each
waypoint t = 1..H; null where the objective is not a sum over waypoints),
``different_minimum`` (``{count, rate}``: the prefix farther than 1 mm from the reference's at
some waypoint), ``distance_m`` (``{mean, median, max}`` of that largest distance, over the
scenarios with a different minimum), ``cte_delta`` (``{mean, median}`` per horizon of the
compared solution's cross-track error minus the reference's, both tracked by pure pursuit:
positive when the gap costs accuracy) and
``not_compared`` (reason → count).

``ablation``: ``lambda0_alpha`` and ``smoothness_turn_radius`` when run, each with ``method``,
the two axes (``lambda0`` and ``alpha``, or ``smoothness`` and ``turn_radius`` — null is no
limit), ``horizon`` (the last one [s]), ``cte_mean`` (rows: first axis, columns: second axis,
the mean cross-track error at ``horizon`` over successful cells), ``cte_mean_by_horizon``
(the same per horizon, the horizon last) and ``count``.

Examples
--------
>>> validate_summary({"schema_version": 1})  # doctest: +IGNORE_EXCEPTION_DETAIL
Traceback (most recent call last):
ValueError: summary: missing required 'generated'
"""

from __future__ import annotations

import base64
import html
import json
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from numpy.typing import NDArray

from compare.harness.store import DIFFERENT_MINIMUM, ERROR, gather, read_manifest
from compare.metrics import MANEUVERS
from compare.scenario import Scenario, load_scenarios
from us_core.errors import InputError

__all__ = [
    "FIGURES",
    "SCHEMA",
    "SCHEMA_VERSION",
    "summarize",
    "validate_summary",
    "write_report",
]

FloatArray = NDArray[np.float64]
SCHEMA_VERSION = 1

# --------------------------------------------------------------------------------------------
# The schema (a JSON Schema subset, checked by validate_summary)
# --------------------------------------------------------------------------------------------

_NUM = {"type": ["number", "null"]}
_INT = {"type": "integer", "minimum": 0}
_STR = {"type": "string"}
_NUMS = {"type": "array", "items": _NUM}


def _obj(props: Mapping[str, Any], required: Iterable[str] | None = None) -> dict[str, Any]:
    return {
        "type": "object",
        "properties": dict(props),
        "required": list(props if required is None else required),
        "additionalProperties": False,
    }


def _stats(*names: str) -> dict[str, Any]:
    return _obj({n: _NUM for n in names})


_CTE = _obj({"count": _INT, "mean": _NUMS, "median": _NUMS})
_FREE = {"type": "object"}
_METHOD = _obj(
    {
        "description": _STR,
        "rows": _INT,
        "succeeded": _INT,
        "failed": _INT,
        "success_rate": _NUM,
        "cte": _obj({"all": _CTE, "by_maneuver": {"type": "object", "additionalProperties": _CTE}}),
        "latency_ms": _obj(
            {
                "samples": _INT,
                "p50": _NUM,
                "p95": _NUM,
                "p99": _NUM,
                "mean": _NUM,
                "min": _NUM,
                "max": _NUM,
            }
        ),
        "first_call_ms": _obj({"count": _INT, "median": _NUM, "max": _NUM}),
        "setup_ms": _stats("median", "p95"),
        "backend_setup_ms": {
            "type": ["object", "null"],
            **{k: v for k, v in _stats("median", "p95").items() if k != "type"},
        },
        "objective": {
            "type": ["object", "null"],
            **{k: v for k, v in _stats("mean", "median").items() if k != "type"},
        },
        "errors": {
            "type": "array",
            "items": _obj({"message": _STR, "count": _INT}),
        },
    }
)
_GAP = _obj(
    {
        "reference": _STR,
        "compared": _INT,
        "waypoints": {"type": "array", "items": _INT},
        "objective_gap": _stats("mean", "median", "p95", "max", "min"),
        "gap_bound": _stats("mean", "median", "p95", "max", "min"),
        "objective_gap_rel": _stats("mean", "median", "p95", "max", "min"),
        "waypoint_gap": {
            "type": ["object", "null"],
            **{
                k: v
                for k, v in _obj({"mean": _NUM, "max": _NUM, "by_waypoint": _NUMS}).items()
                if k != "type"
            },
        },
        "different_minimum": _obj({"count": _INT, "rate": _NUM}),
        "distance_m": _stats("mean", "median", "max"),
        "cte_delta": _obj({"mean": _NUMS, "median": _NUMS}),
        "not_compared": {"type": "object", "additionalProperties": _INT},
    }
)
_GRID_COMMON = {
    "method": _STR,
    "horizon": {"type": "number"},
    "cte_mean": {"type": "array", "items": _NUMS},
    "cte_mean_by_horizon": {"type": "array", "items": {"type": "array", "items": _NUMS}},
    "count": {"type": "array", "items": {"type": "array", "items": _INT}},
}

#: JSON Schema (draft 2020-12 subset: type, properties, required, additionalProperties, items,
#: enum, minimum) of ``summary.json``; the module docstring explains every field.
SCHEMA: dict[str, Any] = _obj(
    {
        "schema_version": {"type": "integer", "enum": [SCHEMA_VERSION]},
        "generated": _STR,
        "data": _obj(
            {
                "kind": _STR,
                "path": _STR,
                "description": _STR,
                "scenarios": _INT,
                "skipped": {"type": ["string", "null"]},
                "maneuvers": {"type": "object", "additionalProperties": _INT},
            }
        ),
        "predictor": _obj({"label": _STR, "model": _STR}),
        "goal_choice": {"type": "string", "enum": ["oracle", "compatibility"]},
        "seed": _INT,
        "horizons": {"type": "array", "items": {"type": "number"}},
        "params": _FREE,
        "settings": _FREE,
        "machine": _FREE,
        "versions": {"type": "object", "additionalProperties": {"type": ["string", "null"]}},
        "methods": {"type": "object", "additionalProperties": _METHOD},
        "gaps": {"type": "object", "additionalProperties": _GAP},
        "ablation": _obj(
            {
                "lambda0_alpha": _obj({**_GRID_COMMON, "lambda0": _NUMS, "alpha": _NUMS}),
                "smoothness_turn_radius": _obj(
                    {**_GRID_COMMON, "smoothness": _NUMS, "turn_radius": _NUMS}
                ),
            },
            required=(),
        ),
    }
)

_TYPES: dict[str, Any] = {
    "object": dict,
    "array": list,
    "string": str,
    "boolean": bool,
    "null": type(None),
}


def _is(value: Any, kind: str) -> bool:
    if kind == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "number":
        return (
            isinstance(value, int | float)
            and not isinstance(value, bool)
            and math.isfinite(float(value))
        )
    return isinstance(value, _TYPES[kind])


def _validate(value: Any, schema: Mapping[str, Any], where: str, errors: list[str]) -> None:
    kinds = schema.get("type")
    if kinds is not None:
        kinds = [kinds] if isinstance(kinds, str) else list(kinds)
        if not any(_is(value, k) for k in kinds):
            errors.append(f"{where}: expected {' or '.join(kinds)}, got {value!r:.60}")
            return
    if "enum" in schema and value not in schema["enum"]:
        errors.append(f"{where}: {value!r} is not one of {schema['enum']}")
    if "minimum" in schema and _is(value, "number") and value < schema["minimum"]:
        errors.append(f"{where}: {value!r} < {schema['minimum']}")
    if isinstance(value, dict):
        props = schema.get("properties", {})
        for name in schema.get("required", []):
            if name not in value:
                errors.append(f"{where}: missing required {name!r}")
        extra = schema.get("additionalProperties", True)
        for name, v in value.items():
            if name in props:
                _validate(v, props[name], f"{where}.{name}", errors)
            elif extra is False:
                errors.append(f"{where}: unexpected property {name!r}")
            elif isinstance(extra, dict):
                _validate(v, extra, f"{where}.{name}", errors)
    if isinstance(value, list) and "items" in schema:
        for i, v in enumerate(value):
            _validate(v, schema["items"], f"{where}[{i}]", errors)


def validate_summary(summary: Any, schema: Mapping[str, Any] = SCHEMA) -> None:
    """Check ``summary`` against :data:`SCHEMA`.

    Raises
    ------
    ValueError
        Listing every violation (path, what was expected, what was found).
    """
    errors: list[str] = []
    _validate(summary, schema, "summary", errors)
    if errors:
        more = f" (and {len(errors) - 10} more)" if len(errors) > 10 else ""
        raise ValueError("; ".join(errors[:10]) + more)


# --------------------------------------------------------------------------------------------
# Numbers
# --------------------------------------------------------------------------------------------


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


def _rows(table: pa.Table, columns: Sequence[str]) -> list[dict[str, Any]]:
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
    "different_minimum",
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
    diff = [r for r in ok if r["different_minimum"]]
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
        "different_minimum": {
            "count": len(diff),
            "rate": _f(len(diff) / len(ok)) if ok else None,
        },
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
        for r in _rows(table, ("grid", "method", *_AXES[grid], "success", "cte"))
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
    """The summary of a run (the schema in the module docstring)."""
    horizons = [float(h) for h in manifest["fingerprint"]["horizons"]]
    n = len(horizons)
    rows = _rows(results, _SUMMARY_COLUMNS)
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


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------

#: Figure files, in report order.
FIGURES = (
    "cte_vs_horizon.png",
    "ablation_lambda0_alpha.png",
    "ablation_smoothness_turn_radius.png",
    "latency.png",
    "objective_gap.png",
    "case_studies.png",
)

_STYLE = {
    "ballistic": ("#7f7f7f", ":", "x"),
    "pp": ("#8c564b", "--", "s"),
    "learned": ("#1f77b4", "-", "o"),
    "ls1": ("#c5b0d5", "-.", "v"),
    "ls3": ("#9467bd", "-.", "^"),
    "ls5": ("#5e3c99", "-.", "<"),
    "us_alternating": ("#d62728", "-", "D"),
    "us_exact": ("#ff7f0e", "--", "d"),
}
_JOINT_COLORS = ("#2ca02c", "#17becf", "#bcbd22", "#e377c2")


def _style(method: str) -> tuple[str, str, str]:
    """Colour, line style and marker of a method, the same in every figure."""
    if method in _STYLE:
        return _STYLE[method]
    k = sum(ord(c) for c in method)  # joint back-ends: a stable colour per name
    if method.startswith("joint_"):
        known = ("joint_osqp", "joint_casadi", "joint_cvxpy")
        k = known.index(method) if method in known else k
    return (_JOINT_COLORS[k % len(_JOINT_COLORS)], "-", "P")


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    fig.savefig(path, dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return path


def _fig_cte(summary: Mapping[str, Any], path: Path) -> Path | None:
    plt = _plt()
    methods = summary["methods"]
    h = summary["horizons"]
    panels = [("All scenarios", None), ("Left turns", "left"), ("Right turns", "right")]
    fig, axes = plt.subplots(1, 3, figsize=(13.5, 4.4), sharey=True)
    handles = []
    for ax, (title, maneuver) in zip(axes, panels, strict=True):
        count = 0
        for m, s in methods.items():
            stats = s["cte"]["all"] if maneuver is None else s["cte"]["by_maneuver"].get(maneuver)
            if not stats or not stats["count"]:
                continue
            y = [np.nan if v is None else v for v in stats["mean"]]
            color, ls, marker = _style(m)
            (line,) = ax.plot(h, y, color=color, ls=ls, marker=marker, ms=4, lw=1.6, label=m)
            if ax is axes[0]:
                handles.append(line)
            count = max(count, stats["count"])
        ax.set_title(f"{title} (n = {count})")
        ax.set_xlabel("horizon [s]")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("mean cross-track error [m] (log)")
    if not handles:
        plt.close(fig)
        return None
    fig.legend(
        handles=handles,
        loc="lower center",
        ncol=min(len(handles), 6),
        frameon=False,
        bbox_to_anchor=(0.5, -0.12),
    )
    fig.suptitle("Cross-track error against horizon (paper Figs. 3a and 4)")
    return _save(fig, path)


def _fig_grid(grid: Mapping[str, Any], a_name: str, b_name: str, path: Path, title: str) -> Path:
    plt = _plt()
    data = np.array([[np.nan if v is None else v for v in row] for row in grid["cte_mean"]])
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    im = ax.imshow(data, cmap="viridis_r", aspect="auto", origin="lower")
    fmt = {"turn_radius": lambda v: "none" if v is None else f"{v:g} m"}
    lab = {
        "lambda0": "λ0 [1/m²]",
        "alpha": "α",
        "smoothness": "w_smooth [1/m²]",
        "turn_radius": "turn radius R",
    }
    ax.set_yticks(
        range(len(grid[a_name])), [fmt.get(a_name, lambda v: f"{v:g}")(v) for v in grid[a_name]]
    )
    ax.set_xticks(
        range(len(grid[b_name])), [fmt.get(b_name, lambda v: f"{v:g}")(v) for v in grid[b_name]]
    )
    ax.set_ylabel(lab[a_name])
    ax.set_xlabel(lab[b_name])
    for i in range(data.shape[0]):
        for j in range(data.shape[1]):
            v = data[i, j]
            if not np.isfinite(v):
                ax.text(j, i, "–", ha="center", va="center", fontsize=8)
                continue
            r, g, b, _ = im.cmap(im.norm(v))
            dark = 0.299 * r + 0.587 * g + 0.114 * b < 0.5
            ax.text(
                j,
                i,
                f"{v:.3f}",
                ha="center",
                va="center",
                fontsize=8,
                color="white" if dark else "black",
            )
    fig.colorbar(im, ax=ax, label=f"mean cross-track error at {grid['horizon']:g} s [m]")
    ax.set_title(f"{title}\n{grid['method']}")
    return _save(fig, path)


def _fig_latency(results: pa.Table, order: Sequence[str], path: Path) -> Path | None:
    plt = _plt()
    rows = _rows(results, ("method", "latency_ns"))
    data = {m: [] for m in order}  # type: dict[str, list[float]]
    for r in rows:
        if r["latency_ns"]:
            data.setdefault(r["method"], []).extend(x * 1e-6 for x in r["latency_ns"])
    names = [m for m in data if data[m]]
    if not names:
        return None
    fig, ax = plt.subplots(figsize=(8.5, 0.45 * len(names) + 1.6))
    ax.boxplot(
        [data[m] for m in names],
        orientation="horizontal",
        whis=(1, 99),
        showfliers=True,
        flierprops={"markersize": 2, "alpha": 0.4},
    )
    ax.set_yticks(range(1, len(names) + 1), names)
    ax.invert_yaxis()
    ax.set_xscale("log")
    ax.set_xlabel("latency of run() per call [ms] (log; box: p25–p75, whiskers: p1–p99)")
    for i, m in enumerate(names, start=1):
        p50 = float(np.median(data[m]))
        ax.text(ax.get_xlim()[1], i, f" p50 {p50:.3g} ms", va="center", fontsize=8)
    ax.grid(True, axis="x", which="both", alpha=0.3)
    ax.set_title("Latency per method (preparation excluded; first calls apart)")
    return _save(fig, path)


def _fig_gaps(results: pa.Table, path: Path) -> Path | None:
    plt = _plt()
    rows = _rows(results, ("method", "reference", "objective_gap_rel", "objective_gap"))
    series: dict[str, list[float]] = {}
    for r in rows:
        if r["reference"] and r["objective_gap_rel"] is not None:
            series.setdefault(f"{r['method']} vs {r['reference']}", []).append(
                r["objective_gap_rel"]
            )
    if not series:
        return None
    floor = 1e-9
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    edges = np.logspace(-9, 1, 41)
    for k, (name, vals) in enumerate(series.items()):
        v = np.clip(np.abs(np.asarray(vals, float)), floor, edges[-1])
        ax.hist(
            v,
            bins=edges,
            alpha=0.6,
            label=f"{name} (n = {len(vals)})",
            color=("#d62728", "#2ca02c", "#17becf", "#bcbd22")[k % 4],
        )
    ax.set_xscale("log")
    ax.set_xlabel(
        f"relative objective gap per scenario (|gap| / reference; ≤ {floor:g} binned at the left)"
    )
    ax.set_ylabel("scenarios")
    ax.legend(frameon=False)
    ax.set_title("Exact against approximate: objective gap")
    return _save(fig, path)


def _ellipse(cov: FloatArray, k: float, n: int = 48) -> FloatArray:
    w, v = np.linalg.eigh(cov)
    t = np.linspace(0, 2 * np.pi, n)
    circle = np.stack([np.cos(t), np.sin(t)], axis=1)
    return np.asarray((circle * (k * np.sqrt(np.maximum(w, 0.0)))) @ v.T)


def _fig_cases(
    scenarios: Sequence[Scenario], results: pa.Table, order: Sequence[str], path: Path
) -> Path | None:
    if not scenarios:
        return None
    plt = _plt()
    keys = [s.key for s in scenarios]
    sub = results.filter(pc.is_in(results["key"], value_set=pa.array(keys)))
    rows = _rows(sub, ("key", "method", "trajectory", "mode", "status"))
    traj: dict[tuple[str, str], Any] = {(r["key"], r["method"]): r for r in rows}
    joint = next((m for m in order if m.startswith("joint_")), None)
    shown = [("pp", "PP"), ("us_alternating", "US"), ("us_exact", "US exact")]
    if joint is not None:
        shown.append((joint, f"joint ({joint[6:]})"))
    n = len(scenarios)
    cols = 2 if n > 1 else 1
    rows_n = math.ceil(n / cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(6.2 * cols, 5.4 * rows_n), squeeze=False)
    for ax, s in zip(axes.flat, scenarios, strict=False):
        p0 = s.position
        pts = [s.future, p0[None, :]]
        for line in s.lanes.centerlines.values():
            ax.plot(line[:, 0], line[:, 1], color="#cccccc", lw=1.0, zorder=1)
        goal = np.asarray(s.candidates[s.goal_index])
        ax.plot(
            goal[:, 0],
            goal[:, 1],
            color="#555555",
            lw=2.2,
            ls="--",
            zorder=2,
            label=f"goal lane ({s.goal_choice})",
        )
        learned = traj.get((s.key, "learned"))
        mode = None if learned is None else learned["mode"]
        if mode is None and s.modes is not None:
            mode = int(np.argmax(s.modes.probabilities))
        if s.modes is not None and mode is not None:
            mu = s.modes.means[mode]
            cov = s.modes.covariances[mode]
            ax.plot(mu[:, 0], mu[:, 1], color="#1f77b4", lw=1.4, zorder=4, label="learned (means)")
            for t in range(9, mu.shape[0], 10):
                e1 = _ellipse(cov[t], 1.0) + mu[t]
                e2 = _ellipse(cov[t], 2.0) + mu[t]
                ax.fill(e1[:, 0], e1[:, 1], color="#1f77b4", alpha=0.22, lw=0, zorder=3)
                ax.plot(e2[:, 0], e2[:, 1], color="#1f77b4", alpha=0.45, lw=0.7, ls=":", zorder=3)
            pts.append(mu)
        for m, label in shown:
            r = traj.get((s.key, m))
            if r is None or r["trajectory"] is None:
                continue
            xy = np.asarray(r["trajectory"], float)
            color, ls, _ = _style(m)
            ax.plot(xy[:, 0], xy[:, 1], color=color, ls=ls, lw=1.5, zorder=5, label=label)
            pts.append(xy)
        ax.plot(
            s.future[:, 0],
            s.future[:, 1],
            color="black",
            lw=3.2,
            alpha=0.55,
            zorder=4.5,
            label="ground truth",
        )
        ax.plot(*p0, marker="o", color="black", ms=6, zorder=7)
        allp = np.concatenate(pts)
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        centre, half = (lo + hi) / 2, 0.56 * float(np.max(hi - lo)) + 3.0
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_aspect("equal", adjustable="box")
        ax.set_title(f"{s.maneuver or 'scenario'}: {s.key}", fontsize=9)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(True, alpha=0.2)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(
        handles,
        labels,
        loc="lower center",
        ncol=min(len(labels), 7),
        frameon=False,
        bbox_to_anchor=(0.5, -0.03),
    )
    fig.suptitle(
        "Case studies (paper Fig. 5): the learned mode with its 1σ (filled) and 2σ (dotted) "
        "ellipses every 1 s"
    )
    fig.tight_layout(rect=(0, 0.03, 1, 0.97))
    return _save(fig, path)


# --------------------------------------------------------------------------------------------
# Text
# --------------------------------------------------------------------------------------------


def _fmt(v: Any) -> str:
    """A number for a table: three significant digits, fixed decimals, e-notation when tiny."""
    if v is None:
        return "–"
    if isinstance(v, float):
        a = abs(v)
        if v == 0:
            return "0"
        if a < 1e-3 or a >= 1e5:
            return f"{v:.2e}"
        decimals = 0 if a >= 100 else 1 if a >= 10 else 2 if a >= 1 else 3
        return f"{v:.{decimals}f}"
    return str(v)


def _tables(summary: Mapping[str, Any]) -> list[tuple[str, str, list[str], list[list[str]]]]:
    """(id, title, header, rows) of every table; both reports render them."""
    h = summary["horizons"]
    methods = summary["methods"]
    out = []
    head = ["method", *[f"{x:g} s" for x in h], "n", "success"]
    rows = []
    for m, s in methods.items():
        c = s["cte"]["all"]
        rows.append(
            [
                m,
                *[_fmt(v) for v in c["mean"]],
                str(c["count"]),
                f"{100 * (s['success_rate'] or 0):.0f} %",
            ]
        )
    out.append(("cte", "Mean cross-track error [m] by horizon, all scenarios", head, rows))
    rows = []
    for m, s in methods.items():
        c = s["cte"]["all"]
        rows.append(
            [
                m,
                *[_fmt(v) for v in c["median"]],
                str(c["count"]),
                f"{100 * (s['success_rate'] or 0):.0f} %",
            ]
        )
    out.append(("cte-median", "Median cross-track error [m] by horizon, all scenarios", head, rows))
    classes: list[str] = []
    for s in methods.values():
        for k in s["cte"]["by_maneuver"]:
            if k not in classes:
                classes.append(k)
    if classes:
        last = f"{h[-1]:g} s"
        rows = []
        for m, s in methods.items():
            by = s["cte"]["by_maneuver"]
            rows.append(
                [
                    m,
                    *[
                        f"{_fmt(by[k]['mean'][-1])} (n={by[k]['count']})" if k in by else "–"
                        for k in classes
                    ],
                ]
            )
        out.append(
            (
                "maneuver",
                f"Mean cross-track error [m] at {last} by maneuver class",
                ["method", *classes],
                rows,
            )
        )
    rows = []
    for m, s in methods.items():
        lat = s["latency_ms"]
        first = s["first_call_ms"]
        bs = s["backend_setup_ms"]
        rows.append(
            [
                m,
                _fmt(lat["p50"]),
                _fmt(lat["p95"]),
                _fmt(lat["p99"]),
                str(lat["samples"]),
                _fmt(first["median"]),
                _fmt(s["setup_ms"]["median"]),
                "–" if bs is None else _fmt(bs["median"]),
            ]
        )
    out.append(
        (
            "latency",
            "Latency [ms] of run() per call; one-off costs apart",
            [
                "method",
                "p50",
                "p95",
                "p99",
                "samples",
                "first call (median)",
                "prepare (median)",
                "back-end setup (median)",
            ],
            rows,
        )
    )
    gaps = summary["gaps"]
    if gaps:
        rows = []
        mid_i = len(h) // 2 - 1 if len(h) > 1 else 0
        for m, g in gaps.items():
            og, rel, dm, dist = (
                g["objective_gap"],
                g["objective_gap_rel"],
                g["different_minimum"],
                g["distance_m"],
            )
            delta = g["cte_delta"]["mean"]
            rows.append(
                [
                    f"{m} vs {g['reference']}",
                    ", ".join(str(w) for w in g["waypoints"]) or "–",
                    str(g["compared"]),
                    _fmt(og["mean"]),
                    _fmt(og["max"]),
                    _fmt(g["gap_bound"]["max"]),
                    _fmt(rel["median"]),
                    _fmt(rel["max"]),
                    f"{dm['count']} ({100 * (dm['rate'] or 0):.0f} %)",
                    _fmt(dist["median"]),
                    _fmt(dist["max"]),
                    _fmt(delta[mid_i]),
                    _fmt(delta[-1]),
                    "; ".join(f"{k}: {v}" for k, v in g["not_compared"].items()) or "–",
                ]
            )
        out.append(
            (
                "gaps",
                "Exact against approximate (gap = objective − reference's)",
                [
                    "method vs reference",
                    "waypoints",
                    "certified scenarios",
                    "mean gap",
                    "max gap",
                    "max certified bound",
                    "median rel. gap",
                    "max rel. gap",
                    f"different minimum (> {DIFFERENT_MINIMUM * 1e3:g} mm)",
                    "median distance [m]",
                    "max distance [m]",
                    f"Δ CTE at {h[mid_i]:g} s [m]",
                    f"Δ CTE at {h[-1]:g} s [m]",
                    "not compared",
                ],
                rows,
            )
        )
    errs = [(m, e) for m, s in methods.items() for e in s["errors"]]
    if errs:
        out.append(
            (
                "errors",
                "Failures (most frequent messages per method)",
                ["method", "count", "message"],
                [[m, str(e["count"]), e["message"]] for m, e in errs],
            )
        )
    return out


def _about(summary: Mapping[str, Any], manifest: Mapping[str, Any]) -> list[tuple[str, str]]:
    d = summary["data"]
    p = summary["params"]
    mach = summary["machine"]
    versions = ", ".join(f"{k} {v}" for k, v in summary["versions"].items() if v)
    goal = summary["goal_choice"]
    goal_text = (
        "oracle — the candidate lane path closest to the ground truth (the paper's choice; "
        "it uses the future, so it is an upper bound on what a real goal choice gives)"
        if goal == "oracle"
        else "compatibility — the candidate most compatible with the learned trajectory "
        "(no ground truth used)"
    )
    settings = summary["settings"]
    smooth = settings.get("smoothness")
    radius = settings.get("turn_radius")
    skipped = f"; loader skipped: {d['skipped']}" if d.get("skipped") else ""
    radius_text = (
        "the actor's (5 m / 10 m) where the back-end handles one" if radius is None else radius
    )
    maneuvers = ", ".join(f"{k} {v}" for k, v in d["maneuvers"].items())
    return [
        (
            "Data",
            f"{d['description']}{' at ' + d['path'] if d['path'] else ''}: "
            f"{d['scenarios']} scenarios ({maneuvers}){skipped}",
        ),
        ("Predictor", f'"{summary["predictor"]["label"]}" — {summary["predictor"]["model"]}'),
        ("Goal choice", goal_text),
        (
            "Parameters",
            f"λ0 = {p['lambda0']:g} 1/m², α = {p['alpha']:g}, M = {p['iterations']}, "
            f"c = {p['c']:g} m, projection {p['projection']}; joint: w_smooth = "
            f"{'method default' if smooth is None else smooth}, turn radius = "
            f"{radius_text}",
        ),
        (
            "Latency",
            f"{settings.get('warmup')} warm-up + up to {settings.get('repeats')} timed "
            f"calls per scenario and method (budget {settings.get('latency_budget')} s), "
            f"time.perf_counter_ns around run() only",
        ),
        (
            "Machine",
            f"{mach.get('platform')}, {mach.get('processor')}, {mach.get('cpu_count')} "
            f"CPUs, Python {mach.get('python')}; {mach.get('workers')} worker(s) via "
            f"{mach.get('scheduler')}",
        ),
        ("Versions", versions),
        ("Seed", str(summary["seed"])),
    ]


_CHECK_SCRIPT = """
<script>
(function () {
  var errors = [];
  window.addEventListener('error', function (e) { errors.push(String(e.message)); });
  window.addEventListener('load', function () {
    var imgs = document.images, ok = 0;
    for (var i = 0; i < imgs.length; i++) {
      if (imgs[i].complete && imgs[i].naturalWidth > 0) { ok++; }
    }
    var b = document.body;
    b.setAttribute('data-images', ok + '/' + imgs.length);
    b.setAttribute('data-js-errors', String(errors.length));
    var good = ok === imgs.length && errors.length === 0;
    b.setAttribute('data-report-check', good ? 'ok' : 'failed');
  });
})();
</script>
"""

_CSS = """
body { font-family: system-ui, -apple-system, Segoe UI, Roboto, sans-serif; margin: 2em auto;
       max-width: 1200px; padding: 0 1em; color: #222; }
h1 { font-size: 1.6em; } h2 { margin-top: 1.8em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.9em; }
th, td { border: 1px solid #ddd; padding: 3px 8px; text-align: right; }
th:first-child, td:first-child, .desc th, .desc td { text-align: left; }
th { background: #f4f4f4; }
dl { display: grid; grid-template-columns: max-content auto; gap: 4px 16px; }
dt { font-weight: 600; } dd { margin: 0; }
img { max-width: 100%; height: auto; display: block; margin: 0.6em 0; }
.note { color: #555; font-size: 0.9em; }
"""

_CAPTIONS = {
    "cte_vs_horizon.png": "Mean cross-track error against horizon per method: all scenarios, "
    "left turns, right turns (the paper's Figures 3a and 4).",
    "ablation_lambda0_alpha.png": "Ablation over (λ0, α) of the paper's method: mean "
    "cross-track error at the last horizon (the paper's Figure 3b).",
    "ablation_smoothness_turn_radius.png": "Ablation of the joint program over w_smooth and "
    "the turn radius R.",
    "latency.png": "Latency distribution of each method's run() (preparation outside the "
    "timer; the first call in each worker process is reported apart).",
    "objective_gap.png": "Objective gap of each approximate method to its reference (the exact "
    "per-waypoint optimum, or the global MIQP), relative, per scenario.",
    "case_studies.png": "Case studies: lanes, goal lane, learned mode with its 1σ and 2σ "
    "ellipses, PP, US, the joint program and the ground truth (the paper's Figure 5).",
}


def _html(summary: Mapping[str, Any], manifest: Mapping[str, Any], figures: Sequence[Path]) -> str:
    e = html.escape
    parts = [
        '<!doctype html><html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        "<title>us-compare report</title>",
        f'<style>{_CSS}</style></head><body data-report-check="pending">',
        "<h1>Uncertainty-aware stitching: comparison report</h1>",
        '<p class="note">Accuracy (cross-track error) and latency of the paper\'s method (US), '
        "its baselines and the joint program, after Yalamanchi et al., IEEE IV 2020.</p>",
        "<h2>About this run</h2><dl>",
    ]
    for k, v in _about(summary, manifest):
        parts.append(f"<dt>{e(k)}</dt><dd>{e(v)}</dd>")
    parts.append("</dl>")
    desc = {m: s["description"] for m, s in summary["methods"].items()}
    parts.append('<h2>Methods</h2><table class="desc"><tr><th>method</th><th>what it is</th></tr>')
    parts += [
        f'<tr><td>{e(m)}</td><td style="text-align:left">{e(d)}</td></tr>' for m, d in desc.items()
    ]
    parts.append("</table>")
    figs = {p.name: p for p in figures}
    tables = _tables(summary)
    placement = {
        "cte": ["cte_vs_horizon.png"],
        "latency": ["latency.png"],
        "gaps": ["objective_gap.png"],
    }
    for tid, title, head, rows in tables:
        parts.append(f'<h2 id="{tid}">{e(title)}</h2><table><tr>')
        parts += [f"<th>{e(x)}</th>" for x in head]
        parts.append("</tr>")
        for r in rows:
            parts.append("<tr>" + "".join(f"<td>{e(x)}</td>" for x in r) + "</tr>")
        parts.append("</table>")
        for name in placement.get(tid, []):
            if name in figs:
                parts.append(_img(figs[name]))
    ab = [
        n
        for n in ("ablation_lambda0_alpha.png", "ablation_smoothness_turn_radius.png")
        if n in figs
    ]
    if ab:
        parts.append('<h2 id="ablation">Ablation</h2>')
        parts += [_img(figs[n]) for n in ab]
    if "case_studies.png" in figs:
        parts.append('<h2 id="cases">Case studies</h2>')
        parts.append(_img(figs["case_studies.png"]))
    parts.append(
        '<h2>Files</h2><p class="note">results.parquet (one row per scenario × method), '
        "ablation.parquet, summary.json (schema in compare/report.py), run.json (the "
        "settings), figures/*.png, parts/ (the streamed chunks).</p>"
    )
    parts.append(f'<p class="note">Generated {e(summary["generated"])} by us-compare.</p>')
    parts.append(_CHECK_SCRIPT)
    parts.append("</body></html>")
    return "\n".join(parts)


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    cap = html.escape(_CAPTIONS.get(path.name, path.name))
    return (
        f'<figure><img alt="{cap}" src="data:image/png;base64,{data}">'
        f'<figcaption class="note">{cap}</figcaption></figure>'
    )


def _markdown(
    summary: Mapping[str, Any], manifest: Mapping[str, Any], figures: Sequence[Path]
) -> str:
    lines = ["# Uncertainty-aware stitching: comparison report", ""]
    for k, v in _about(summary, manifest):
        lines.append(f"- **{k}**: {v}")
    lines.append("")
    for _, title, head, rows in _tables(summary):
        lines += [
            f"## {title}",
            "",
            "| " + " | ".join(head) + " |",
            "|" + "|".join("---" for _ in head) + "|",
        ]
        lines += ["| " + " | ".join(x.replace("|", "\\|") for x in r) + " |" for r in rows]
        lines.append("")
    lines.append("## Figures")
    lines.append("")
    for p in figures:
        lines += [
            f"![{_CAPTIONS.get(p.name, p.name)}](figures/{p.name})",
            "",
            f"*{_CAPTIONS.get(p.name, p.name)}*",
            "",
        ]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------------------------


def _read(path: Path, schema: pa.Schema) -> pa.Table:
    return pq.read_table(path, schema=schema) if path.is_file() else schema.empty_table()


def write_report(output: str | Path, *, figures: bool = True) -> dict[str, Path]:
    """Write (or re-render) the report of the run in ``output``.

    Parameters
    ----------
    output : path-like
        A folder written by :func:`compare.runner.run`.
    figures : bool
        Draw the figures (False: tables only).

    Returns
    -------
    dict
        ``"summary"``, ``"html"``, ``"markdown"``, ``"results"`` and ``"figures/<name>"`` paths.

    Raises
    ------
    InputError
        No run in ``output``, or no result rows in it.
    """
    from compare.harness.store import ABLATION_SCHEMA, RESULT_SCHEMA

    out = Path(output)
    manifest = read_manifest(out)
    if (out / "parts").is_dir():
        gather(out)
    results = _read(out / "results.parquet", RESULT_SCHEMA)
    if results.num_rows == 0:
        raise InputError("output", f"{out} holds no result rows yet; run `us-compare run` first")
    ablation = _read(out / "ablation.parquet", ABLATION_SCHEMA)
    summary = summarize(results, ablation, manifest)
    validate_summary(summary)
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2, allow_nan=False))
    tmp.replace(out / "summary.json")
    paths: dict[str, Path] = {"summary": out / "summary.json", "results": out / "results.parquet"}
    drawn: list[Path] = []
    if figures:
        folder = out / "figures"
        folder.mkdir(exist_ok=True)
        for stale in folder.glob("*.png"):
            stale.unlink()
        order = list(summary["methods"])
        made: list[Path | None] = [_fig_cte(summary, folder / "cte_vs_horizon.png")]
        ab = summary["ablation"]
        if "lambda0_alpha" in ab:
            made.append(
                _fig_grid(
                    ab["lambda0_alpha"],
                    "lambda0",
                    "alpha",
                    folder / "ablation_lambda0_alpha.png",
                    "Ablation over (λ0, α)",
                )
            )
        if "smoothness_turn_radius" in ab:
            made.append(
                _fig_grid(
                    ab["smoothness_turn_radius"],
                    "smoothness",
                    "turn_radius",
                    folder / "ablation_smoothness_turn_radius.png",
                    "Joint program: w_smooth × turn radius",
                )
            )
        made.append(_fig_latency(results, order, folder / "latency.png"))
        made.append(_fig_gaps(results, folder / "objective_gap.png"))
        cases = out / "case_studies.npz"
        if cases.is_file():
            made.append(
                _fig_cases(load_scenarios(cases), results, order, folder / "case_studies.png")
            )
        drawn = [p for p in made if p is not None]
        drawn.sort(key=lambda p: FIGURES.index(p.name) if p.name in FIGURES else len(FIGURES))
        paths.update({f"figures/{p.name}": p for p in drawn})
    (out / "report.html").write_text(_html(summary, manifest, drawn), encoding="utf-8")
    (out / "report.md").write_text(_markdown(summary, manifest, drawn), encoding="utf-8")
    paths["html"] = out / "report.html"
    paths["markdown"] = out / "report.md"
    return paths
