"""Large runs (compare.harness): the same numbers however and whenever they are computed.

A Dask cluster equals a serial run, a killed run resumes to the same numbers, results are
gathered in bounded memory, the manifest states the peak memory. Small sets stand in for the
10,000-scenario run: what they check (the same rows whatever runs them, the same rows after a
kill, the same file whatever the window of the gather) is what makes the large run trustworthy.
"""

from __future__ import annotations

import importlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from compare import harness as R
from compare.harness import store
from compare.model_file import write_model_output
from compare.scenario import Scenario
from compare.synthetic import synthetic_suite
from tests.compare.conftest import REPO
from us_core.errors import InputError

DEADLINE = 900.0  # only ends a hung child; nothing asserts a duration


def _rows(out: Path) -> list[dict[str, Any]]:
    rows = pq.read_table(out / "results.parquet").to_pylist()
    return sorted(rows, key=lambda r: (r["key"], r["method"]))


def _no_nan(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows with NaN as None, so that == compares them."""
    return [
        {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in r.items()}
        for r in rows
    ]


def _same(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> None:
    assert len(a) == len(b) and a
    for x, y in zip(a, b, strict=True):
        for c in R.DETERMINISTIC_COLUMNS:
            vx, vy = x[c], y[c]
            if isinstance(vx, float) and isinstance(vy, float) and math.isnan(vx):
                assert math.isnan(vy), (x["key"], x["method"], c)
            else:
                assert vx == vy, (x["key"], x["method"], c)


@pytest.fixture(scope="module")
def suite() -> list[Scenario]:
    return synthetic_suite(count_per_kind=3)  # 21 scenarios


def test_local_cluster_with_two_threads_per_worker_equals_serial(
    suite: list[Scenario], tmp_path: Path
) -> None:
    import distributed

    grid = R.AblationGrid(
        lambda0=(0.3, 0.55), alpha=(0.5,), smoothness=(0.0, 1.0), turn_radius=(None, 5.0)
    )
    cfg = R.RunConfig(  # every method, the joint ones included
        repeats=1, warmup=0, ablation=grid, ablation_limit=6, global_limit=0, chunk_size=2
    )
    assert {"joint_osqp", "joint_casadi", "joint_cvxpy"} <= set(cfg.method_names())
    R.run(suite, tmp_path / "serial", cfg, progress=False)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=True, dashboard_address=None
    ) as cluster:
        summary = R.run(
            suite, tmp_path / "dask", cfg, progress=False, scheduler=cluster.scheduler_address
        )
    rows = _rows(tmp_path / "dask")
    assert summary.rows == len(rows) == 21 * len(cfg.method_names())
    assert summary.workers == 1 and len({r["worker"] for r in rows}) == 1
    _same(_rows(tmp_path / "serial"), rows)
    a = pq.read_table(tmp_path / "serial" / "ablation.parquet").to_pylist()
    b = pq.read_table(tmp_path / "dask" / "ablation.parquet").to_pylist()
    assert a and _no_nan(a) == _no_nan(b)
    machine = R.read_manifest(tmp_path / "dask")["machine"]
    assert machine["scheduler"] == f"Dask at {cluster.scheduler_address}: 1 worker(s) × 2 thread(s)"
    assert machine["peak_rss"]["worker_max_mb"] > 0 and machine["peak_rss"]["driver_mb"] > 0


def _cli(out: Path) -> list[str]:
    return [
        sys.executable, "-m", "compare", "run", "--suite-size", "2", "--no-ablation",
        "--methods", "pp,us_alternating,us_exact,joint_osqp,joint_cvxpy", "--global-limit", "0",
        "--repeats", "1", "--warmup", "0", "--chunk-size", "1", "--workers", "1", "--quiet",
        "-o", str(out),
    ]  # fmt: skip


def test_a_killed_run_resumes_to_the_same_numbers(tmp_path: Path) -> None:
    whole = subprocess.run(_cli(tmp_path / "whole"), cwd=REPO, timeout=DEADLINE, check=False)
    assert whole.returncode == 0
    cut = tmp_path / "cut"
    proc = subprocess.Popen(
        _cli(cut), cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.monotonic() + DEADLINE
    while len(list((cut / "parts").glob("results-*.parquet"))) < 3:
        assert proc.poll() is None, "the run ended before the kill"
        assert time.monotonic() < deadline, "no parts written"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)  # no handler, no clean-up: as a crash or an OOM kill
    proc.wait(timeout=60)
    done = len(list((cut / "parts").glob("results-*.parquet")))
    assert 3 <= done < 14
    again = subprocess.run(
        _cli(cut), cwd=REPO, capture_output=True, text=True, timeout=DEADLINE, check=False
    )
    assert again.returncode == 0, again.stderr[-2000:]
    assert f"({done} already on disk)" in again.stdout or f"({done + 1} already" in again.stdout
    _same(_rows(tmp_path / "whole"), _rows(cut))


def test_gather_in_small_windows_writes_the_same_file(
    suite: list[Scenario], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    grid = R.AblationGrid(lambda0=(0.3, 0.55), alpha=(0.5,), smoothness=(0.0,), turn_radius=(None,))
    cfg = R.RunConfig(
        methods=("pp", "us_exact", "us_alternating"),
        repeats=1,
        ablation=grid,
        global_limit=0,
        chunk_size=3,
    )
    out = tmp_path / "run"
    R.run(suite[:9], out, cfg, progress=False)
    # A resumed run that adds a method: its parts interleave with the first ones.
    R.run(suite[:9], out, R.RunConfig(**{**cfg.__dict__, "methods": ("ballistic", "pp")}),
          progress=False)  # fmt: skip
    whole = {k: pq.read_table(out / f"{k}.parquet") for k in ("results", "ablation")}
    monkeypatch.setattr(store, "SORT_LIMIT", 4)  # a few rows at a time
    assert store.gather(out) == (9 * 4, 0)
    for kind, table in whole.items():
        small = pq.read_table(out / f"{kind}.parquet")
        assert _no_nan(small.to_pylist()) == _no_nan(table.to_pylist())
        assert small.num_rows == table.num_rows > 0
    methods = whole["results"]["method"].to_pylist()
    index = whole["results"]["index"].to_pylist()
    assert index == sorted(index)
    assert methods[:4] == ["pp", "us_exact", "us_alternating", "ballistic"]


def test_a_resume_needs_the_same_modes(suite: list[Scenario], tmp_path: Path) -> None:
    scenarios = suite[:2]
    cfg = R.RunConfig(methods=("pp",), repeats=1, ablation=None, global_limit=0)
    R.run(scenarios, tmp_path, cfg, progress=False)
    for path, shift in (("a.parquet", 0.0), ("b.parquet", 0.5)):
        modes = {}
        for s in scenarios:
            assert s.modes is not None
            modes[(s.scenario_id, s.actor_id)] = s.modes.__class__(
                s.modes.means + shift, s.modes.covariances, s.modes.probabilities
            )
        write_model_output(tmp_path / path, modes)
    same = R.load_scenario_set(None, suite_size=3, model=tmp_path / "a.parquet")
    other = R.load_scenario_set(None, suite_size=3, model=tmp_path / "b.parquet")
    assert [s.key for s in same.scenarios] == [s.key for s in scenarios]
    assert R.run(same, tmp_path, cfg, progress=False).ran == 0  # the same data: resumed
    with pytest.raises(InputError, match=r"different run \(the scenarios' data"):
        R.run(other, tmp_path, cfg, progress=False)


def test_the_manifest_states_peak_memory_per_worker(suite: list[Scenario], tmp_path: Path) -> None:
    cfg = R.RunConfig(methods=("pp",), repeats=1, ablation=None, global_limit=0, chunk_size=1)
    summary = R.run(suite[:4], tmp_path, cfg, progress=False, workers=2)
    memory = json.loads((tmp_path / "run.json").read_text())["machine"]["peak_rss"]
    assert memory == summary.peak_rss
    # One entry per worker process that ran a chunk: a fast worker may take all four chunks
    # before the other one has started, so there are one or two, never the driver.
    pids = {int(w.split(":")[1]) for w in memory["per_worker_mb"]}
    assert 1 <= len(pids) == len(memory["per_worker_mb"]) <= 2 and os.getpid() not in pids
    assert memory["worker_max_mb"] == max(memory["per_worker_mb"].values()) > 0
    assert np.isfinite(memory["driver_mb"]) and memory["driver_mb"] > 0


def test_the_predictor_runs_in_batches_with_the_same_modes(
    shared_data: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    attach_module = importlib.import_module("compare.predictors.attach")  # not the function

    whole = R.load_scenario_set(shared_data / "av2")
    monkeypatch.setattr(attach_module, "PREDICT_BATCH", 7)
    batched = R.load_scenario_set(shared_data / "av2")
    assert len(whole.scenarios) == len(batched.scenarios) > 7
    for a, b in zip(whole.scenarios, batched.scenarios, strict=True):
        assert a.modes is not None and b.modes is not None
        np.testing.assert_array_equal(a.modes.means, b.modes.means)
        np.testing.assert_array_equal(a.modes.covariances, b.modes.covariances)
