"""The report's section on the short-term predictor: what it is and how calibrated it is.

The numbers are computed when the run's scenarios are loaded (:func:`compare.predictors.attach`,
stored in the manifest's ``data``): for the modes the run stitched and, beside them, the kinematic
predictor's on the same windows, per horizon, the share of the ground truth inside the closest
mode's 1σ and 2σ ellipses (targets 1 − e^(−1/2) ≈ 0.393 and 1 − e^(−2) ≈ 0.865), minADE and
minFDE over the modes, the closest mode's error and the mixture's negative log-likelihood, and
the log-likelihood of the probability given to the closest mode
(:mod:`compare.predictors.evaluate`). Here they are copied into the summary
(:func:`summary_section`, the ``calibration`` field of :mod:`compare.report.schema`) and turned
into the report's tables (:func:`tables`).

Examples
--------
>>> summary_section({"data": {}}) is None
True
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["METRICS", "TARGET_1SIGMA", "TARGET_2SIGMA", "summary_section", "tables"]

#: P(D² ≤ 1) and P(D² ≤ 4) of a 2-D Gaussian: the shares a calibrated predictor has.
TARGET_1SIGMA = 1.0 - math.exp(-0.5)
TARGET_2SIGMA = 1.0 - math.exp(-2.0)
#: The per-horizon metrics of the section, in the order of the table.
METRICS = (
    "inside_1sigma",
    "inside_2sigma",
    "min_ade",
    "min_fde",
    "closest_error",
    "mixture_nll",
)

Table = tuple[str, str, list[str], list[list[str]]]


def _num(x: Any) -> float | None:
    if x is None or isinstance(x, bool):
        return None
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _nums(values: Any, n: int) -> list[float | None]:
    out = [_num(v) for v in (values or [])][:n]
    return out + [None] * (n - len(out))


def summary_section(manifest: Mapping[str, Any]) -> dict[str, Any] | None:
    """The ``calibration`` field of the summary, from the run's manifest (None without one)."""
    data = manifest.get("data", {}) or {}
    block = data.get("calibration")
    if not isinstance(block, Mapping) or not block.get("predictors"):
        return None
    horizons = [float(h) for h in block.get("horizons", [])]
    n = len(horizons)
    predictors: dict[str, Any] = {}
    for p in block["predictors"]:
        entry: dict[str, Any] = {
            "count": int(p.get("count", 0)),
            "mode_log_likelihood": _num(p.get("mode_log_likelihood")),
            "calibration_error": _num(p.get("calibration_error")),
        }
        for k in METRICS:
            entry[k] = _nums(p.get(k), n)
        name = str(p.get("predictor", "")) or "given"
        while name in predictors:  # two predictors of one name: keep both
            name += "'"
        predictors[name] = entry
    described = data.get("predictor_description")
    about = None
    if isinstance(described, Mapping):
        about = {
            "name": str(described.get("predictor", "")),
            "model": str(described.get("model", "")),
            "training_data": str(described.get("training_data", "")),
            "training_windows": int(described.get("training_windows", 0) or 0),
        }
    return {
        "predictor": about,
        "windows": int(block.get("windows", 0)),
        "horizons": horizons,
        "targets": {"inside_1sigma": TARGET_1SIGMA, "inside_2sigma": TARGET_2SIGMA},
        "predictors": predictors,
    }


def _fmt(v: float | None, digits: int) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def tables(summary: Mapping[str, Any]) -> list[Table]:
    """The section's tables as ``(id, title, header, rows)`` (none when the summary has none).

    One row per horizon with, in each cell, the run's predictor's value and the kinematic
    predictor's (``a / b``, in the order of the header); then one row per predictor with the
    log-likelihood of its mode probabilities and its training data.
    """
    cal = summary.get("calibration")
    if not cal:
        return []
    names: Sequence[str] = list(cal["predictors"])
    preds = cal["predictors"]
    who = " / ".join(names)
    head = [
        "horizon",
        f"inside 1σ (target {TARGET_1SIGMA:.3f}): {who}",
        f"inside 2σ (target {TARGET_2SIGMA:.3f}): {who}",
        f"minADE [m]: {who}",
        f"minFDE [m]: {who}",
        f"closest mode error [m]: {who}",
        f"mixture NLL: {who}",
    ]
    digits = {"inside_1sigma": 3, "inside_2sigma": 3}
    rows = []
    for i, h in enumerate(cal["horizons"]):
        row = [f"{h:g} s"]
        for k in METRICS:
            row.append(" / ".join(_fmt(preds[n][k][i], digits.get(k, 2)) for n in names))
        rows.append(row)
    about = cal.get("predictor") or {}
    per = []
    for n in names:
        p = preds[n]
        if about and n == about.get("name"):
            model, trained = about["model"], about["training_data"]
            size = str(about["training_windows"])
        elif n == "kinematic":
            model = "constant turn rate and acceleration, unscented-transform covariances"
            trained, size = "default noise (fitted on the synthetic suite)", "0"
        else:
            model, trained, size = "the modes that came with the data", "–", "–"
        per.append(
            [
                n,
                model,
                trained,
                size,
                str(p["count"]),
                _fmt(p["mode_log_likelihood"], 3),
                _fmt(p["calibration_error"], 3),
            ]
        )
    return [
        (
            "calibration",
            f"Short-term predictor: calibration and accuracy on the {cal['windows']} evaluated "
            "windows, closest mode",
            head,
            rows,
        ),
        (
            "calibration-predictors",
            "Short-term predictors compared (mode log-likelihood: mean log-probability of the "
            "closest mode; 0 is certain, log(1/M) uninformed)",
            [
                "predictor",
                "model",
                "training data",
                "training windows",
                "evaluated windows",
                "mode log-likelihood",
                "rms calibration error (1σ, 2σ)",
            ],
            per,
        ),
    ]
