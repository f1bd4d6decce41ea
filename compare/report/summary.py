"""The numbers of a run: :func:`summarize` turns the results and ablation tables into the summary.

Only arithmetic over the tables the store holds; the field-by-field meaning is in
:mod:`compare.report.schema`, and the figures and the text that show the numbers are in
:mod:`compare.report.figures` and :mod:`compare.report.render`.

How the accuracy tables are made (CONTRACT §4)
----------------------------------------------
A row is a **success** when its status is OK and its residuals, recomputed outside the timed
call, are under tolerance (the ``success`` column). A table that ranks methods uses only the
scenarios on which *every* ranked method succeeded (the **common subset**, its size ``n`` in
the table); a method with no success at all is not ranked (it would empty the subset) and the
report says so. On that subset each method gets, per horizon, the mean, the median and the
90th percentile of the cross-track error, and at the last horizon the share of scenarios above
2 m and above 5 m (catastrophic misses). The **best baseline** at a horizon is the baseline
(:data:`compare.methods.BASELINES`) with the lowest mean there; each method's difference to it
carries a paired bootstrap 95 % interval: the scenarios are resampled with replacement
(:data:`BOOTSTRAP_RESAMPLES` times, seeded with :data:`BOOTSTRAP_SEED`, the same resamples for
every method), the mean of the per-scenario differences taken on each resample, and the 2.5 %
and 97.5 % percentiles of those means reported (:func:`paired_bootstrap`).

The same tables are repeated on parts of the common subset: each maneuver class, and the
scenarios whose goal path fits what the driver did (``goal_fit`` at 6 s at most
:data:`FIT_THRESHOLD` = 1.5 m) and the rest, so that a reader can tell a stitching failure
from a map that does not describe the drive.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import ArrayLike, NDArray

from compare.harness.store import ERROR, OK_STATUSES
from compare.methods import BASELINES, JOINT_PROGRAMS
from compare.metrics import HORIZONS, MANEUVERS
from compare.report.calibration import summary_section
from compare.report.schema import SCHEMA_VERSION

__all__ = [
    "BOOTSTRAP_LEVEL",
    "BOOTSTRAP_RESAMPLES",
    "BOOTSTRAP_SEED",
    "FIT_THRESHOLD",
    "MISS_THRESHOLDS",
    "common_subset",
    "paired_bootstrap",
    "summarize",
    "table_rows",
]

FloatArray = NDArray[np.float64]

#: Resamples, seed and level of the paired bootstrap intervals.
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0
BOOTSTRAP_LEVEL = 0.95
#: A goal path fits the drive when the ground truth at 6 s is at most this far from it [m].
FIT_THRESHOLD = 1.5
#: Cross-track errors above these [m] at the last horizon are catastrophic misses.
MISS_THRESHOLDS = (2.0, 5.0)
# Largest number of resampled values drawn at once by the bootstrap (bounded memory).
_BOOTSTRAP_BLOCK = 4_000_000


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


def _floats(values: Iterable[Any]) -> list[float | None]:
    return [_f(v) for v in values]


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
    "method_ns",
    "track_ns",
    "first_call_ns",
    "setup_time",
    "backend_setup_time",
    "mode_choice_ns",
    "mode_choice",
    "max_violation",
    "violations",
    "goal_fit",
    "candidates",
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
    "certificate_set",
    "certificate_method",
    "certificate_proven",
    "certificate_nodes",
)


# --------------------------------------------------------------------------------------------
# Per method: success, latency, one-off costs
# --------------------------------------------------------------------------------------------


def _spread(values_ms: FloatArray) -> dict[str, float | None]:
    """p50, p95, p99, mean, min and max of some times [ms]."""
    a = values_ms[np.isfinite(values_ms)]
    return {
        "p50": _pct(a, 50),
        "p95": _pct(a, 95),
        "p99": _pct(a, 99),
        "mean": _mean(a),
        "min": _f(a.min()) if a.size else None,
        "max": _f(a.max()) if a.size else None,
    }


def _samples_ms(rows: list[dict[str, Any]], column: str) -> FloatArray:
    return np.asarray([x for r in rows for x in (r.get(column) or [])], dtype=float) * 1e-6


def _role(method: str) -> str:
    if method in BASELINES:
        return "baseline"
    return "joint" if method in JOINT_PROGRAMS or method.startswith("joint_") else "stitching"


def _method_summary(rows: list[dict[str, Any]], description: str) -> dict[str, Any]:
    total = _samples_ms(rows, "latency_ns")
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
    ran = [r for r in rows if r["status"] != ERROR]
    status_ok = [r for r in ran if r["status"] in OK_STATUSES]
    violated = [r for r in status_ok if not r["success"]]
    succeeded = sum(1 for r in rows if r["success"])
    statuses: dict[str, int] = {}
    for r in ran:
        if r["status"] not in OK_STATUSES:
            statuses[str(r["status"])] = statuses.get(str(r["status"]), 0) + 1
    violations = [r["max_violation"] for r in ran if r["max_violation"] is not None]
    return {
        "description": description,
        "role": _role(rows[0]["method"]) if rows else "stitching",
        "rows": len(rows),
        "succeeded": succeeded,
        "failed": len(rows) - len(ran),
        "not_ok": dict(sorted(statuses.items())),
        "over_tolerance": len(violated),
        "max_violation": _pct(violations, 100),
        "success_rate": _f(succeeded / len(rows)) if rows else None,
        "latency_ms": {
            "samples": int(total.size),
            "scenarios": sum(1 for r in rows if r.get("latency_ns")),
            "total": _spread(total),
            "method": _spread(_samples_ms(rows, "method_ns")),
            "tracking": _spread(_samples_ms(rows, "track_ns")),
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


# --------------------------------------------------------------------------------------------
# Rankings on the common subset
# --------------------------------------------------------------------------------------------


def paired_bootstrap(
    differences: ArrayLike,
    *,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
    level: float = BOOTSTRAP_LEVEL,
) -> tuple[FloatArray, FloatArray]:
    """Percentile bootstrap interval of the mean of paired differences, per column.

    Parameters
    ----------
    differences : array_like, shape (n,) or (n, k)
        One row per scenario: a method's error minus the reference's, per horizon.
    resamples, seed, level
        Resamples of the n scenarios (with replacement, drawn by
        ``numpy.random.default_rng(seed)``: the same resamples for the same n, whatever the
        number of columns), and the interval's level.

    Returns
    -------
    (low, high) : ndarray, shape (k,) (or scalars' arrays of shape () for 1-D input)
        The (1 − level)/2 and (1 + level)/2 percentiles of the resampled means; NaN for n = 0.

    Examples
    --------
    >>> low, high = paired_bootstrap(np.arange(10.0))
    >>> bool(low < 4.5 < high)
    True
    """
    d = np.asarray(differences, dtype=np.float64)
    flat = d.ndim == 1
    d = d.reshape(d.shape[0], -1)
    n, k = d.shape
    if n == 0:
        nan = np.full(k, np.nan)
        return (nan[0], nan[0]) if flat else (nan, nan.copy())
    rng = np.random.default_rng(seed)
    # Each resample as the count of every scenario in it, so its mean is one matrix product;
    # blocks of resamples bound the memory, and depend on n alone, so that the resamples are
    # the same whatever the number of columns.
    block = max(1, _BOOTSTRAP_BLOCK // n)
    means = np.empty((resamples, k))
    for start in range(0, resamples, block):
        b = min(resamples, start + block) - start
        idx = rng.integers(0, n, size=(b, n)) + n * np.arange(b)[:, None]
        counts = np.bincount(idx.ravel(), minlength=b * n).reshape(b, n)
        means[start : start + b] = counts @ d / n
    tail = 50.0 * (1.0 - level)
    low, high = np.percentile(means, [tail, 100.0 - tail], axis=0)
    return (low[0], high[0]) if flat else (low, high)


def common_subset(successes: Mapping[str, Iterable[str]], methods: Sequence[str]) -> list[str]:
    """The scenario keys on which every one of ``methods`` succeeded, in a stable order.

    ``successes`` maps each method to the keys of its successful rows.

    Examples
    --------
    >>> common_subset({"a": ["s1", "s2"], "b": ["s2", "s3"]}, ["a", "b"])
    ['s2']
    """
    if not methods:
        return []
    sets = [set(successes.get(m, ())) for m in methods]
    return sorted(set.intersection(*sets))


def _ranking(
    label: str,
    keys: Sequence[str],
    errors: Mapping[str, Mapping[str, FloatArray]],
    methods: Sequence[str],
    baselines: Sequence[str],
) -> dict[str, Any]:
    """The accuracy table of ``methods`` on the scenarios ``keys`` (every one succeeded)."""
    n = len(keys)
    out: dict[str, Any] = {"label": label, "n": n, "best_baseline": [], "methods": {}}
    if n == 0:
        return out
    cte = {m: np.stack([errors[m][k] for k in keys]) for m in methods}
    h = next(iter(cte.values())).shape[1]
    best: list[str | None] = []
    for j in range(h):
        means = {b: float(cte[b][:, j].mean()) for b in baselines}
        best.append(min(means, key=lambda b: (means[b], baselines.index(b))) if means else None)
    out["best_baseline"] = best
    diffs: dict[str, FloatArray] = {}
    if all(b is not None for b in best):
        ref = np.stack([cte[str(b)][:, j] for j, b in enumerate(best)], axis=1)
        diffs = {m: cte[m] - ref for m in methods}
        # One bootstrap for all methods: the same resamples of the scenarios for each.
        low, high = paired_bootstrap(np.concatenate([diffs[m] for m in methods], axis=1))
        bounds = {
            m: (low[i * h : (i + 1) * h], high[i * h : (i + 1) * h]) for i, m in enumerate(methods)
        }
    for m in methods:
        a = cte[m]
        entry: dict[str, Any] = {
            "mean": _floats(a.mean(axis=0)),
            "median": _floats(np.median(a, axis=0)),
            "p90": _floats(np.percentile(a, 90, axis=0)),
            "above": [_f(np.mean(a[:, -1] > t)) for t in MISS_THRESHOLDS],
            "delta": None,
        }
        if diffs:
            entry["delta"] = {
                "mean": _floats(diffs[m].mean(axis=0)),
                "low": _floats(bounds[m][0]),
                "high": _floats(bounds[m][1]),
            }
        out["methods"][m] = entry
    return out


def _rankings(
    rows: list[dict[str, Any]], order: Sequence[str], n_horizons: int
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The ranking tables (all, by maneuver, by goal fit) and the goal-fit summary."""
    errors: dict[str, dict[str, FloatArray]] = {m: {} for m in order}
    successes: dict[str, list[str]] = {m: [] for m in order}
    keys_of: dict[str, set[str]] = {m: set() for m in order}
    maneuver: dict[str, str] = {}
    fit: dict[str, list[float]] = {}
    candidates: dict[str, int] = {}
    for r in rows:
        key, m = r["key"], r["method"]
        keys_of[m].add(key)
        maneuver.setdefault(key, r["maneuver"] or "unknown")
        if r.get("goal_fit") is not None and key not in fit:
            fit[key] = [np.nan if v is None else float(v) for v in r["goal_fit"]]
        if r.get("candidates") is not None:
            candidates.setdefault(key, int(r["candidates"]))
        if r["success"] and r["cte"] is not None and len(r["cte"]) == n_horizons:
            a = np.asarray(r["cte"], dtype=float)
            if np.isfinite(a).all():
                errors[m][key] = a
                successes[m].append(key)
    ranked = [m for m in order if successes[m]]
    unranked = {m: "no successful row" for m in order if not successes[m] and keys_of[m]}
    baselines = [m for m in ranked if m in BASELINES]
    common = common_subset(successes, ranked)
    all_keys = sorted(set().union(*keys_of.values())) if keys_of else []
    excluded = {m: len(keys_of[m]) - len(successes[m]) for m in ranked}
    subsets: dict[str, Any] = {"all": _ranking("all scenarios", common, errors, ranked, baselines)}
    classes = [c for c in MANEUVERS if any(maneuver[k] == c for k in common)]
    classes += sorted({maneuver[k] for k in common} - set(MANEUVERS))
    for c in classes:
        keys = [k for k in common if maneuver[k] == c]
        subsets[f"maneuver:{c}"] = _ranking(f"{c}", keys, errors, ranked, baselines)
    last = len(HORIZONS) - 1
    fits = [k for k in common if k in fit and fit[k][last] <= FIT_THRESHOLD]
    misfits = [k for k in common if k in fit and fit[k][last] > FIT_THRESHOLD]
    subsets["fit:within"] = _ranking(
        f"goal fit ≤ {FIT_THRESHOLD:g} m at 6 s", fits, errors, ranked, baselines
    )
    subsets["fit:beyond"] = _ranking(
        f"goal fit > {FIT_THRESHOLD:g} m at 6 s", misfits, errors, ranked, baselines
    )
    ranking = {
        "methods": ranked,
        "unranked": unranked,
        "baselines": baselines,
        "scenarios": len(all_keys),
        "common": len(common),
        "excluded_by": excluded,
        "bootstrap": {
            "resamples": BOOTSTRAP_RESAMPLES,
            "seed": BOOTSTRAP_SEED,
            "level": BOOTSTRAP_LEVEL,
            "kind": "paired percentile bootstrap of the mean difference over scenarios",
        },
        "miss_thresholds": list(MISS_THRESHOLDS),
        "subsets": subsets,
    }
    f = np.asarray([fit[k] for k in all_keys if k in fit], dtype=float).reshape(-1, len(HORIZONS))
    by: dict[str, Any] = {}
    rank = {c: i for i, c in enumerate(MANEUVERS)}
    for c in sorted({maneuver[k] for k in fit}, key=lambda c: (rank.get(c, len(rank)), c)):
        at6 = [fit[k][last] for k in fit if maneuver[k] == c]
        by[c] = {
            "count": len(at6),
            "median": _pct(at6, 50),
            "within": _f(np.mean(np.asarray(at6) <= FIT_THRESHOLD)) if at6 else None,
        }
    counts = list(candidates.values())
    goal_fit = {
        "horizons": [float(x) for x in HORIZONS],
        "count": int(f.shape[0]),
        "threshold": FIT_THRESHOLD,
        "mean": [_mean(f[:, j]) for j in range(f.shape[1])],
        "median": [_pct(f[:, j], 50) for j in range(f.shape[1])],
        "p90": [_pct(f[:, j], 90) for j in range(f.shape[1])],
        "within": _f(np.mean(f[:, last] <= FIT_THRESHOLD)) if f.size else None,
        "by_maneuver": by,
        "candidates": {
            "median": _pct(counts, 50),
            "max": int(max(counts)) if counts else None,
        },
    }
    return ranking, goal_fit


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
        "certificates": _certificate_summary(measured),
    }


def _certificate_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per candidate set, how many certificates there are, how many proven, by which method."""
    out: dict[str, Any] = {}
    for r in rows:
        if r["certificate_set"] is None:
            continue
        entry = out.setdefault(r["certificate_set"], {"count": 0, "proven": 0, "methods": {}})
        entry["count"] += 1
        entry["proven"] += int(bool(r["certificate_proven"]))
        method = str(r["certificate_method"])
        entry["methods"][method] = entry["methods"].get(method, 0) + 1
    return out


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


def _mode_choice(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Spread [ms] of the per-scenario mode choice (one value per scenario)."""
    per: dict[str, float] = {}
    how: dict[str, str] = {}
    for r in rows:
        if r.get("mode_choice_ns") is not None and r["key"] not in per:
            per[r["key"]] = r["mode_choice_ns"] * 1e-6
    for r in rows:
        if r.get("mode_choice") and r["key"] not in how:
            how[r["key"]] = str(r["mode_choice"])
    a = np.asarray(list(per.values()), dtype=float)
    kinds: dict[str, int] = {}
    for v in how.values():
        kinds[v] = kinds.get(v, 0) + 1
    return {
        "scenarios": int(a.size),
        "p50": _pct(a, 50),
        "p95": _pct(a, 95),
        "p99": _pct(a, 99),
        "how": dict(sorted(kinds.items())),
    }


def summarize(
    results: pa.Table,
    ablation: pa.Table | None,
    manifest: Mapping[str, Any],
    latency: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The summary of a run (its fields are documented in :mod:`compare.report.schema`).

    ``latency`` is the run's ``latency.json`` (how the latency pass ran), when there is one.
    """
    horizons = [float(h) for h in manifest["fingerprint"]["horizons"]]
    n = len(horizons)
    rows = table_rows(results, _SUMMARY_COLUMNS)
    for r in rows:
        for c in _SUMMARY_COLUMNS:
            r.setdefault(c, None)
    order = list(manifest.get("methods", []))
    order += sorted({r["method"] for r in rows} - set(order))
    by_method: dict[str, list[dict[str, Any]]] = {m: [] for m in order}
    for r in rows:
        by_method[r["method"]].append(r)
    order = [m for m in order if by_method[m]]
    descriptions = manifest.get("descriptions", {})
    methods = {m: _method_summary(by_method[m], str(descriptions.get(m, ""))) for m in order}
    ranking, fit = _rankings(rows, order, n)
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
        "ranking": ranking,
        "goal_fit": fit,
        "latency": {"pass": dict(latency or {}), "mode_choice_ms": _mode_choice(rows)},
        "gaps": gaps,
        "ablation": ablation_summary,
        "calibration": summary_section(manifest),
    }
