"""The schema of ``summary.json`` (:data:`SCHEMA`) and the validator that checks it.

A small JSON Schema subset, checked by hand so the report needs no schema package; what the
numbers are and how they are computed is :mod:`compare.report.summary`.

Schema of ``summary.json`` (version 2)
--------------------------------------
Numbers that do not exist (no successful row, a horizon nobody reached) are ``null``; times are
in milliseconds, distances and cross-track errors in metres.

``schema_version`` (int, 2), ``generated`` (ISO time), ``data`` (``kind``, ``path``,
``description``, ``scenarios``, ``skipped``, ``maneuvers``: counts per class), ``predictor``
(``label``: what reports call it, "learned"; ``model``: what it is), ``goal_choice``
("oracle" | "compatibility"), ``seed``, ``horizons`` [s], ``params`` (the StitchParams),
``settings`` (the run's settings), ``machine``, ``versions``, and:

``methods``: for each method name —

- ``description``; ``role`` ("baseline", "stitching" or "joint"); ``rows``, ``succeeded``
  (status OK and residuals under tolerance), ``failed`` (status "error"), ``not_ok`` (status →
  count of the other statuses that are not OK), ``over_tolerance`` (status OK but a residual
  over its tolerance), ``max_violation`` (the largest residual), ``success_rate``
  (succeeded / rows);
- ``latency_ms``: ``samples`` and ``scenarios`` timed in the latency pass, and ``total`` (the
  method and its tracking, per call), ``method`` (the method alone) and ``tracking`` (the
  tracking alone), each ``{p50, p95, p99, mean, min, max}`` over every timed call (preparation
  and the mode choice excluded);
- ``first_call_ms``: ``{count, median, max}`` of each method's first call in the latency
  process, apart from the percentiles;
- ``setup_ms``: ``{median, p95}`` of ``prepare`` (outside the timer);
  ``backend_setup_ms``: ``{median, p95}`` of a joint back-end's own set-up, or null;
- ``objective``: ``{mean, median}`` of the stitching objective, or null;
- ``errors``: up to five ``{message, count}``, most frequent first.

``ranking``: the accuracy tables (:mod:`compare.report.summary` says how they are made) —
``methods`` (ranked, in report order), ``unranked`` (method → why), ``baselines`` (the ranked
baselines), ``scenarios`` (with any row), ``common`` (where every ranked method succeeded),
``excluded_by`` (method → scenarios it did not succeed on), ``bootstrap`` (``resamples``,
``seed``, ``level``, ``kind``), ``miss_thresholds`` ([2, 5] m), and ``subsets``: ``all``,
``maneuver:<class>``, ``fit:within`` and ``fit:beyond``, each ``{label, n, best_baseline: [per
horizon], methods: {name: {mean, median, p90: [per horizon], above: [share above each miss
threshold at the last horizon], delta: {mean, low, high: [per horizon]} or null}}}``, where
``delta`` is the method minus the best baseline at that horizon with its bootstrap interval.

``goal_fit``: the distance of the ground truth to the goal path per scenario — ``horizons``
(1..6 s), ``count``, ``threshold`` (1.5 m), ``mean``, ``median``, ``p90`` (per horizon),
``within`` (share at most the threshold at 6 s), ``by_maneuver`` (class → ``{count, median,
within}`` at 6 s) and ``candidates`` (``{median, max}`` candidate goal paths per scenario).

``latency``: ``pass`` (``latency.json``: how the latency pass ran — ``processes``,
``cpu_count``, ``fresh_process``, ``load_average``, ``first_calls``, ``order``, ``caches``, …;
empty without a pass) and ``mode_choice_ms`` (``{scenarios, p50, p95, p99, how}``: the
per-scenario choice of the learned mode, outside every method's timer).

``gaps``: for each approximate method measured against a reference (``us_alternating`` against
the exact per-waypoint optimum ``us_exact``; ``joint_<backend>`` against ``global``) —
``reference``, ``compared`` (scenarios with a certified gap), ``waypoints`` (horizons of the
compared problems: 60 for alternating, ``global_waypoints`` for the global back-end),
``objective_gap`` and ``objective_gap_rel`` (``{mean, median, p95, max, min}``: objective
minus the reference's, absolute and relative to max(|reference's|, 1) as the certificates'
tolerances are, where the reference is a proven optimum),
``gap_bound`` (the same five of the certified upper bound on the gap: objective minus the
reference's lower bound),
``certificates`` (per candidate set of the reference's certificates, ``"all segments"`` — the
only one called global — or ``"window ±k"``: ``{count, proven, methods}``; ``us_exact``'s are
the closed form's, over all segments; empty for a reference without certificates),
``waypoint_gap`` (``{mean, max, by_waypoint}``: over all waypoints, and the mean at each
waypoint t = 1..H; null where the objective is not a sum over waypoints),
``differs`` (``{count, rate, waypoints}``: scenarios whose prefix is farther than 1 mm from the
reference's at some waypoint, and how many waypoints are), ``convergence`` (alternating only,
else null; CONTRACT §2: ``{scenarios, waypoints, not_converged, another_stationary_point,
capped, continuation_steps, last_step_m}``, the two labels each ``{waypoints, scenarios}``: a
differing waypoint is *not converged* when the continued iteration reaches the exact optimum
within 1 mm, and at *another stationary point* otherwise; ``capped`` counts those at another
stationary point whose continuation stopped at 10⁵ steps still moving; ``continuation_steps``
and ``last_step_m`` are ``{median, max}`` of the continuation's steps and of the alternating
method's last step ‖y^M − y^{M−1}‖),
``distance_m`` (``{mean, median, max}`` of the largest distance, over the scenarios that
differ), ``cte_delta`` (``{mean, median}`` per horizon of the
compared solution's cross-track error minus the reference's, both tracked by pure pursuit:
positive when the gap costs accuracy) and
``not_compared`` (reason → count).

``ablation``: ``lambda0_alpha`` and ``smoothness_turn_radius`` when run, each with ``method``,
the two axes (``lambda0`` and ``alpha``, or ``smoothness`` and ``turn_radius`` — null is no
limit), ``horizon`` (the last one [s]), ``cte_mean`` (rows: first axis, columns: second axis,
the mean cross-track error at ``horizon`` over successful cells), ``cte_mean_by_horizon``
(the same per horizon, the horizon last) and ``count``.

``calibration`` (null when the run has no scores of its modes): the short-term predictor on the
evaluated windows (:mod:`compare.report.calibration`) — ``predictor`` (``{name, model,
training_data, training_windows}``, or null for modes that came with the data), ``windows``,
``horizons`` [s], ``targets`` (``inside_1sigma``, ``inside_2sigma``: the shares of a calibrated
predictor) and ``predictors``: for the run's predictor and the kinematic one, ``{count,
mode_log_likelihood, calibration_error, inside_1sigma, inside_2sigma, min_ade, min_fde,
closest_error, mixture_nll}``, the last six per horizon.

Examples
--------
>>> validate_summary({"schema_version": 2})  # doctest: +IGNORE_EXCEPTION_DETAIL
Traceback (most recent call last):
ValueError: summary: missing required 'generated'
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

__all__ = ["SCHEMA", "SCHEMA_VERSION", "validate_summary"]

SCHEMA_VERSION = 2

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


_FREE = {"type": "object"}
_SPREAD = _stats("p50", "p95", "p99", "mean", "min", "max")
_NULLABLE_STATS = {
    "type": ["object", "null"],
    **{k: v for k, v in _stats("median", "p95").items() if k != "type"},
}
_METHOD = _obj(
    {
        "description": _STR,
        "role": {"type": "string", "enum": ["baseline", "stitching", "joint"]},
        "rows": _INT,
        "succeeded": _INT,
        "failed": _INT,
        "not_ok": {"type": "object", "additionalProperties": _INT},
        "over_tolerance": _INT,
        "max_violation": _NUM,
        "success_rate": _NUM,
        "latency_ms": _obj(
            {
                "samples": _INT,
                "scenarios": _INT,
                "total": _SPREAD,
                "method": _SPREAD,
                "tracking": _SPREAD,
            }
        ),
        "first_call_ms": _obj({"count": _INT, "median": _NUM, "max": _NUM}),
        "setup_ms": _stats("median", "p95"),
        "backend_setup_ms": _NULLABLE_STATS,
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
_DELTA = {
    "type": ["object", "null"],
    **{k: v for k, v in _obj({"mean": _NUMS, "low": _NUMS, "high": _NUMS}).items() if k != "type"},
}
_RANKED = _obj({"mean": _NUMS, "median": _NUMS, "p90": _NUMS, "above": _NUMS, "delta": _DELTA})
_SUBSET = _obj(
    {
        "label": _STR,
        "n": _INT,
        "best_baseline": {"type": "array", "items": {"type": ["string", "null"]}},
        "methods": {"type": "object", "additionalProperties": _RANKED},
    }
)
_RANKING = _obj(
    {
        "methods": {"type": "array", "items": _STR},
        "unranked": {"type": "object", "additionalProperties": _STR},
        "baselines": {"type": "array", "items": _STR},
        "scenarios": _INT,
        "common": _INT,
        "excluded_by": {"type": "object", "additionalProperties": _INT},
        "bootstrap": _obj(
            {"resamples": _INT, "seed": _INT, "level": {"type": "number"}, "kind": _STR}
        ),
        "miss_thresholds": {"type": "array", "items": {"type": "number"}},
        "subsets": {"type": "object", "additionalProperties": _SUBSET},
    }
)
_GOAL_FIT = _obj(
    {
        "horizons": {"type": "array", "items": {"type": "number"}},
        "count": _INT,
        "threshold": {"type": "number"},
        "mean": _NUMS,
        "median": _NUMS,
        "p90": _NUMS,
        "within": _NUM,
        "by_maneuver": {
            "type": "object",
            "additionalProperties": _obj({"count": _INT, "median": _NUM, "within": _NUM}),
        },
        "candidates": _obj({"median": _NUM, "max": {"type": ["integer", "null"]}}),
    }
)
_LATENCY = _obj(
    {
        "pass": _FREE,
        "mode_choice_ms": _obj(
            {
                "scenarios": _INT,
                "p50": _NUM,
                "p95": _NUM,
                "p99": _NUM,
                "how": {"type": "object", "additionalProperties": _INT},
            }
        ),
    }
)
_GAP = _obj(
    {
        "reference": _STR,
        "compared": _INT,
        "waypoints": {"type": "array", "items": _INT},
        "objective_gap": _stats("mean", "median", "p95", "max", "min"),
        "gap_bound": _stats("mean", "median", "p95", "max", "min"),
        "certificates": {
            "type": "object",
            "additionalProperties": _obj(
                {
                    "count": _INT,
                    "proven": _INT,
                    "methods": {"type": "object", "additionalProperties": _INT},
                }
            ),
        },
        "objective_gap_rel": _stats("mean", "median", "p95", "max", "min"),
        "waypoint_gap": {
            "type": ["object", "null"],
            **{
                k: v
                for k, v in _obj({"mean": _NUM, "max": _NUM, "by_waypoint": _NUMS}).items()
                if k != "type"
            },
        },
        "differs": _obj({"count": _INT, "rate": _NUM, "waypoints": _INT}),
        "convergence": {
            "type": ["object", "null"],
            **{
                k: v
                for k, v in _obj(
                    {
                        "scenarios": _INT,
                        "waypoints": _INT,
                        "not_converged": _obj({"waypoints": _INT, "scenarios": _INT}),
                        "another_stationary_point": _obj({"waypoints": _INT, "scenarios": _INT}),
                        "capped": _INT,
                        "continuation_steps": _stats("median", "max"),
                        "last_step_m": _stats("median", "max"),
                    }
                ).items()
                if k != "type"
            },
        },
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
        "ranking": _RANKING,
        "goal_fit": _GOAL_FIT,
        "latency": _LATENCY,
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
        "calibration": {
            "type": ["object", "null"],
            "properties": {
                "predictor": {
                    "type": ["object", "null"],
                    "properties": {
                        "name": _STR,
                        "model": _STR,
                        "training_data": _STR,
                        "training_windows": _INT,
                    },
                    "required": ["name", "model", "training_data", "training_windows"],
                    "additionalProperties": False,
                },
                "windows": _INT,
                "horizons": {"type": "array", "items": {"type": "number"}},
                "targets": _obj({"inside_1sigma": _NUM, "inside_2sigma": _NUM}),
                "predictors": {
                    "type": "object",
                    "additionalProperties": _obj(
                        {
                            "count": _INT,
                            "mode_log_likelihood": _NUM,
                            "calibration_error": _NUM,
                            **{
                                k: _NUMS
                                for k in (
                                    "inside_1sigma",
                                    "inside_2sigma",
                                    "min_ade",
                                    "min_fde",
                                    "closest_error",
                                    "mixture_nll",
                                )
                            },
                        }
                    ),
                },
            },
            "required": ["predictor", "windows", "horizons", "targets", "predictors"],
            "additionalProperties": False,
        },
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
