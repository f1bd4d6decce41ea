"""The ranking tables of the report (compare.report.summary) on hand-built results.

Every number is checked against a second computation with numpy: the common subset, the
statistics on it, the shares above 2 m and 5 m, the best baseline, the paired bootstrap
intervals (against the normal approximation on a large sample), and the goal-fit split.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pyarrow as pa
import pytest

from compare.harness.store import RESULT_SCHEMA
from compare.report import summarize, validate_summary
from compare.report.summary import FIT_THRESHOLD, common_subset, paired_bootstrap

HORIZONS = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
METHODS = ["pp", "learned", "ls1", "us_exact", "joint_osqp"]
MANIFEST: dict[str, Any] = {
    "fingerprint": {
        "horizons": HORIZONS,
        "goal_choice": "oracle",
        "seed": 0,
        "params": {"lambda0": 0.55},
    },
    "methods": METHODS,
}


def _rows(n: int = 12, seed: int = 3) -> list[dict[str, Any]]:
    """Every method succeeds on ``n`` scenarios; errors grow with the horizon."""
    rng = np.random.default_rng(seed)
    scale = {"pp": 1.0, "learned": 2.0, "ls1": 0.8, "us_exact": 0.6, "joint_osqp": 0.7}
    rows = []
    for i in range(n):
        fit = [0.1 * (i % 4) * t for t in HORIZONS]  # 6 s fit: 0, 0.6, 1.2, 1.8 m
        for m in METHODS:
            cte = (scale[m] * np.asarray(HORIZONS) * rng.uniform(0.2, 1.8)).tolist()
            rows.append(
                {
                    "index": i,
                    "key": f"s{i:02d}/a",
                    "maneuver": "left" if i % 3 == 0 else "straight",
                    "method": m,
                    "status": "ok",
                    "success": True,
                    "error": "",
                    "cte": cte,
                    "goal_fit": fit,
                    "candidates": 2 + i % 3,
                }
            )
    return rows


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    s = summarize(pa.Table.from_pylist(rows, schema=RESULT_SCHEMA), None, MANIFEST)
    validate_summary(s)
    return s


def _cte(rows: list[dict[str, Any]], method: str, keys: list[str]) -> np.ndarray:
    by = {r["key"]: r["cte"] for r in rows if r["method"] == method}
    return np.asarray([by[k] for k in keys])


def test_statistics_on_the_common_subset() -> None:
    rows = _rows()
    s = _summary(rows)
    all_ = s["ranking"]["subsets"]["all"]
    keys = sorted({r["key"] for r in rows})
    assert all_["n"] == len(keys) == s["ranking"]["common"] == 12
    baseline_means = {m: _cte(rows, m, keys).mean(axis=0) for m in ("pp", "learned", "ls1")}
    for j in range(len(HORIZONS)):
        assert all_["best_baseline"][j] == min(baseline_means, key=lambda m: baseline_means[m][j])
    for m in METHODS:
        a = _cte(rows, m, keys)
        e = all_["methods"][m]
        np.testing.assert_allclose(e["mean"], a.mean(axis=0), rtol=1e-12)
        np.testing.assert_allclose(e["median"], np.median(a, axis=0), rtol=1e-12)
        np.testing.assert_allclose(e["p90"], np.percentile(a, 90, axis=0), rtol=1e-12)
        assert e["above"] == [np.mean(a[:, -1] > 2.0), np.mean(a[:, -1] > 5.0)]
        best = np.stack(
            [_cte(rows, b, keys)[:, j] for j, b in enumerate(all_["best_baseline"])], axis=1
        )
        np.testing.assert_allclose(e["delta"]["mean"], (a - best).mean(axis=0), rtol=1e-12)
        # The interval holds the point estimate, and is zero-width for the best baseline.
        for j in range(len(HORIZONS)):
            assert e["delta"]["low"][j] <= e["delta"]["mean"][j] <= e["delta"]["high"][j]
            if all_["best_baseline"][j] == m:
                assert e["delta"]["low"][j] == e["delta"]["high"][j] == 0.0


def test_a_failed_method_removes_the_scenario_from_every_ranking() -> None:
    rows = _rows()
    for r in rows:
        if r["key"] == "s05/a" and r["method"] == "us_exact":
            r.update(status="error", success=False, cte=None, error="us_exact on s05/a: boom")
        if r["key"] == "s07/a" and r["method"] == "joint_osqp":  # status OK, residuals over
            r.update(success=False, max_violation=0.3, violations="tau_bounds=0.3")
    s = _summary(rows)
    kept = sorted({r["key"] for r in rows} - {"s05/a", "s07/a"})
    all_ = s["ranking"]["subsets"]["all"]
    assert all_["n"] == len(kept) == 10
    assert s["ranking"]["excluded_by"] == {
        "pp": 0,
        "learned": 0,
        "ls1": 0,
        "us_exact": 1,
        "joint_osqp": 1,
    }
    for m in METHODS:  # every method, on the same scenarios: the same n for all
        np.testing.assert_allclose(all_["methods"][m]["mean"], _cte(rows, m, kept).mean(axis=0))
    assert s["methods"]["joint_osqp"]["over_tolerance"] == 1
    assert s["methods"]["us_exact"]["failed"] == 1
    assert s["methods"]["joint_osqp"]["succeeded"] == 11


def test_a_method_that_never_succeeds_is_not_ranked() -> None:
    rows = _rows()
    for r in rows:
        if r["method"] == "joint_osqp":
            r.update(status="solver_error", success=False)
    s = _summary(rows)
    assert s["ranking"]["unranked"] == {"joint_osqp": "no successful row"}
    assert "joint_osqp" not in s["ranking"]["subsets"]["all"]["methods"]
    assert s["ranking"]["subsets"]["all"]["n"] == 12
    assert s["methods"]["joint_osqp"]["not_ok"] == {"solver_error": 12}


def test_goal_fit_splits_the_common_subset() -> None:
    rows = _rows()
    s = _summary(rows)
    subsets = s["ranking"]["subsets"]
    within = sorted({r["key"] for r in rows if r["goal_fit"][-1] <= FIT_THRESHOLD})
    beyond = sorted({r["key"] for r in rows if r["goal_fit"][-1] > FIT_THRESHOLD})
    assert subsets["fit:within"]["n"] == len(within) == 9
    assert subsets["fit:beyond"]["n"] == len(beyond) == 3
    for key, keys in (("fit:within", within), ("fit:beyond", beyond)):
        for m in METHODS:
            np.testing.assert_allclose(
                subsets[key]["methods"][m]["mean"], _cte(rows, m, keys).mean(axis=0)
            )
    fit = np.asarray([r["goal_fit"] for r in rows if r["method"] == "pp"])
    np.testing.assert_allclose(s["goal_fit"]["median"], np.median(fit, axis=0))
    assert s["goal_fit"]["within"] == pytest.approx(9 / 12)
    assert s["goal_fit"]["candidates"] == {"median": 3.0, "max": 4}
    left = [k for k in within + beyond if int(k[1:3]) % 3 == 0]
    assert subsets["maneuver:left"]["n"] == len(left) == 4


def test_paired_bootstrap_against_the_normal_approximation() -> None:
    # A large sample: the percentile interval of the mean is the normal one to a few percent.
    rng = np.random.default_rng(11)
    d = rng.normal(0.3, 1.0, size=(800, 2)) * [1.0, 3.0]
    low, high = paired_bootstrap(d)
    half = 1.959964 * d.std(axis=0, ddof=1) / np.sqrt(d.shape[0])
    np.testing.assert_allclose(low, d.mean(axis=0) - half, rtol=0.05, atol=0.01)
    np.testing.assert_allclose(high, d.mean(axis=0) + half, rtol=0.05, atol=0.01)
    # Seeded: the same numbers again; another seed moves them only a little.
    again = paired_bootstrap(d)
    np.testing.assert_array_equal(again[0], low)
    other = paired_bootstrap(d, seed=5)
    assert not np.array_equal(other[0], low)
    np.testing.assert_allclose(other[0], low, atol=0.02)
    # A constant difference has a zero-width interval at that constant.
    c_low, c_high = paired_bootstrap(np.full(7, 0.25))
    assert float(c_low) == float(c_high) == pytest.approx(0.25)


def test_paired_bootstrap_against_resampling_by_hand() -> None:
    # The same draws taken as indices: the mean of each resample, then its percentiles.
    rng = np.random.default_rng(4)
    d = rng.gamma(2.0, 1.0, size=(37, 3)) - 1.5
    idx = np.random.default_rng(0).integers(0, 37, size=(2000, 37))
    means = d[idx].mean(axis=1)
    low, high = paired_bootstrap(d, seed=0)
    np.testing.assert_allclose(low, np.percentile(means, 2.5, axis=0), rtol=1e-12)
    np.testing.assert_allclose(high, np.percentile(means, 97.5, axis=0), rtol=1e-12)
    # The same resamples for every column: one call for all equals one call per column.
    for j in range(3):
        one = paired_bootstrap(d[:, j], seed=0)
        np.testing.assert_allclose([one[0], one[1]], [low[j], high[j]], rtol=1e-12)


def test_common_subset_and_empty_rankings() -> None:
    assert common_subset({"a": ["x", "y"], "b": ["y"]}, ["a", "b"]) == ["y"]
    assert common_subset({"a": ["x"]}, []) == []
    rows = [r for r in _rows() if r["method"] != "pp"]
    for r in rows:
        r["goal_fit"] = [0.1] * 6  # every goal fits: the other split is empty
    s = _summary(rows)
    beyond = s["ranking"]["subsets"]["fit:beyond"]
    assert beyond["n"] == 0 and beyond["methods"] == {}
    assert s["ranking"]["baselines"] == ["learned", "ls1"]


def test_the_schema_holds_the_rankings() -> None:
    s = _summary(_rows())
    bad = copy.deepcopy(s)
    bad["ranking"]["subsets"]["all"]["n"] = -1
    with pytest.raises(ValueError, match=r"summary.ranking.subsets.all.n: -1 < 0"):
        validate_summary(bad)
    bad = copy.deepcopy(s)
    del bad["ranking"]["subsets"]["all"]["methods"]["pp"]["delta"]
    with pytest.raises(ValueError, match="missing required 'delta'"):
        validate_summary(bad)
