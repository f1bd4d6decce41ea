"""The accuracy rows and the latency pass of the harness (compare.harness.timing).

No timed asserts: the tests check what is timed and where the numbers go (the method and the
tracking apart, their sum per call, first calls apart, the pass's own facts), never how fast.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
import shapely

from compare import harness as R
from compare.harness import config, timing
from compare.methods import Audit, Method, Solution
from compare.scenario import Scenario
from compare.synthetic import synthetic_suite

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def suite() -> list[Scenario]:
    return synthetic_suite(count_per_kind=1)


def _cfg(**kw: Any) -> R.RunConfig:
    base: dict[str, Any] = {
        "methods": ("ballistic", "pp", "learned", "us_exact", "us_exact_timed"),
        "repeats": 3,
        "warmup": 1,
        "latency_budget": 10.0,
        "latency_fresh": False,
        "ablation": None,
        "global_limit": 0,
        "gaps": False,
        "chunk_size": 2,
    }
    base.update(kw)
    return R.RunConfig(**base)


def _rows(out: Path) -> list[dict[str, Any]]:
    return list(pq.read_table(out / "results.parquet").to_pylist())


def test_the_method_and_its_tracking_are_timed_apart(suite: list[Scenario], tmp_path: Path) -> None:
    R.run(suite[:3], tmp_path, _cfg(), progress=False)
    rows = _rows(tmp_path)
    assert len(rows) == 15
    for r in rows:
        total, solve, track = r["latency_ns"], r["method_ns"], r["track_ns"]
        assert len(total) == len(solve) == len(track) == 3, r["method"]
        assert [a + b for a, b in zip(solve, track, strict=True)] == total
        assert min(solve) > 0 and min(track) > 0
        assert r["solve_time"] == pytest.approx(np.median(solve) * 1e-9)
        assert r["track_time"] == pytest.approx(np.median(track) * 1e-9)
        assert r["run_time"] == pytest.approx(np.median(total) * 1e-9)
    info = json.loads((tmp_path / "latency.json").read_text())
    assert info["processes"] == 1 and info["cpu_count"] == os.cpu_count()
    assert info["scenarios"] == 3 and info["pairs"] == 15 and not info["fresh_process"]
    assert info["first_calls"].startswith("warm")  # this process ran the accuracy pass
    assert [c["where"] for c in info["caches"]] == [c[1] for c in timing.CACHES]
    assert info["order"] == list(_cfg().methods or ()) and info["error"] == ""


def test_a_fresh_process_keeps_every_first_call_apart(
    suite: list[Scenario], tmp_path: Path
) -> None:
    cfg = _cfg(methods=("pp", "us_exact"), latency_fresh=True)
    R.run(suite[:3], tmp_path, cfg, progress=False)
    rows = _rows(tmp_path)
    for m in ("pp", "us_exact"):
        first = [r["first_call_ns"] for r in rows if r["method"] == m]
        assert sum(x is not None for x in first) == 1 and first[0] is not None, m
        assert all(len(r["latency_ns"]) == 3 for r in rows if r["method"] == m)
    info = json.loads((tmp_path / "latency.json").read_text())
    assert info["fresh_process"] and info["first_calls"].startswith("cold")
    assert info["worker"] != timing.WORKER  # another process timed them


def test_the_latency_pass_times_a_spread_of_scenarios_and_resumes(
    suite: list[Scenario], tmp_path: Path
) -> None:
    cfg = _cfg(methods=("pp", "learned"), latency_limit=2)
    R.run(suite[:5], tmp_path, cfg, progress=False)
    timed = {r["index"] for r in _rows(tmp_path) if r["latency_ns"] is not None}
    assert timed == set(config.latency_indices(5, 2)) == {0, 2}
    assert all(r["cte"] is not None for r in _rows(tmp_path))  # accuracy for every scenario
    parts = sorted((tmp_path / "parts").glob("latency-*.parquet"))
    R.run(suite[:5], tmp_path, cfg, progress=False)  # resumed: nothing left to time
    assert sorted((tmp_path / "parts").glob("latency-*.parquet")) == parts
    off = _cfg(methods=("pp",), latency_limit=0)
    R.run(suite[:2], tmp_path / "off", off, progress=False)
    assert all(r["latency_ns"] is None for r in _rows(tmp_path / "off"))
    assert not (tmp_path / "off" / "latency.json").exists()


def test_the_mode_choice_has_its_own_column(suite: list[Scenario], tmp_path: Path) -> None:
    R.run(suite[:2], tmp_path, _cfg(), progress=False)
    by_key: dict[str, dict[str, Any]] = {}
    for r in _rows(tmp_path):
        by_key.setdefault(r["key"], {})[r["method"]] = r
    for rows in by_key.values():
        uses = [rows[m] for m in ("learned", "us_exact", "us_exact_timed")]
        # Once per scenario: the same choice and the same time on every row that uses it.
        assert len({r["mode_choice_ns"] for r in uses}) == 1 and uses[0]["mode_choice_ns"] > 0
        assert {r["mode_choice"] for r in uses} == {"dtw"} and len({r["mode"] for r in uses}) == 1
        for m in ("ballistic", "pp"):
            assert rows[m]["mode_choice_ns"] is None and rows[m]["mode_choice"] is None


def _fake(audit: Audit) -> Method:
    return Method(
        "fake",
        "pure pursuit on the goal, with a set audit",
        lambda state: Solution(np.asarray(state.goal.points)),
        uses_modes=False,
        audit_function=lambda state, result: audit,
    )


def test_a_row_succeeds_only_when_its_audit_passes(suite: list[Scenario]) -> None:
    s = suite[0]
    good, _ = timing.method_row(0, s, _fake(Audit(1e-12, {})), _cfg())
    assert good["status"] == "ok" and good["success"] and good["violations"] == ""
    bad, _ = timing.method_row(0, s, _fake(Audit(0.5, {"goal_points": 0.5})), _cfg())
    assert bad["status"] == "ok" and not bad["success"]
    assert bad["max_violation"] == 0.5 and bad["violations"] == "goal_points=0.5"
    assert bad["cte"] == good["cte"]  # the trajectory is kept; only the verdict differs


def test_us_rows_carry_their_residuals(suite: list[Scenario], tmp_path: Path) -> None:
    R.run(suite[:2], tmp_path, _cfg(latency_limit=0), progress=False)
    for r in _rows(tmp_path):
        if r["method"].startswith("us_"):
            assert r["max_violation"] is not None and 0 <= r["max_violation"] < 1e-6
            assert r["success"] and r["violations"] == ""
        else:
            assert r["max_violation"] is None


def test_goal_fit_is_the_distance_to_the_goal_path(suite: list[Scenario]) -> None:
    for s in suite[:6]:
        line = shapely.LineString(s.candidates[s.goal_index])
        points = shapely.points(s.future[[9, 19, 29, 39, 49, 59]])
        np.testing.assert_allclose(timing.goal_fit(s), shapely.distance(line, points), atol=1e-9)
    short = suite[0].replace(future=suite[0].future[:35])
    fit = timing.goal_fit(short)
    assert np.isfinite(fit[:3]).all() and np.isnan(fit[3:]).all()


# What keeps a cache in the source, and the modules allowed to hold one without being named.
_CACHE_PATTERN = re.compile(
    r"lru_cache\(|per_thread_cache\(maxsize|jit\([^)]*cache=True|WeakKeyDictionary\(|functools\.cache\b"
)
_MECHANISMS = {"formulations.caching"}  # defines per_thread_cache, holds nothing itself


def test_every_cache_in_the_code_is_named_in_the_report() -> None:
    holders = set()
    for package in ("us_core", "formulations", "compare"):
        for path in sorted((REPO / package).rglob("*.py")):
            if _CACHE_PATTERN.search(path.read_text()):
                holders.add(".".join(path.relative_to(REPO).with_suffix("").parts))
    named = {where for _, where, _ in timing.CACHES}
    missing = sorted(
        h for h in holders - _MECHANISMS if not any(w == h or w.startswith(h + ".") for w in named)
    )
    assert holders and not missing, f"caches not named in compare.harness.timing.CACHES: {missing}"
    assert "compare.methods" not in holders  # the mode choice is not cached any more
