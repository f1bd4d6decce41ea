"""The comparison report (compare.report): schema, numbers, figures, a real browser.

The numbers of summary.json are recomputed from results.parquet with numpy; the HTML report is
opened in headless Chromium (a system package; CI installs it), which must decode every
embedded figure and run the page's check script without a JavaScript error. Without a browser
that test is skipped with the reason, unless US_REQUIRE_BROWSER=1 (CI) makes it a failure.
"""

from __future__ import annotations

import ast
import copy
import json
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from compare import harness as R
from compare import report as Rep
from compare.metrics import GROUND_TRUTH
from compare.synthetic import synthetic_suite
from us_core.errors import InputError

METHODS = ("pp", "learned", "us_alternating", "us_exact", "joint_osqp")
CHROMIUM_INSTALL = "apt-get update && apt-get install -y chromium"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("report")
    # left turn, right turn, approach, u-turn, lane change
    scenarios = synthetic_suite(count_per_kind=1)[:5]
    grid = R.AblationGrid(
        lambda0=(0.3, 0.55), alpha=(0.3, 0.5, 0.7), smoothness=(0.0, 1.0), turn_radius=(None,)
    )
    cfg = R.RunConfig(
        methods=METHODS,
        repeats=3,
        warmup=1,
        latency_budget=10.0,
        ablation=grid,
        global_limit=0,
        chunk_size=2,
    )
    R.run(scenarios, out, cfg, progress=False)
    Rep.write_report(out)
    return out


def _summary(run_dir: Path) -> dict[str, Any]:
    def no_nan(x: str) -> None:
        raise ValueError(f"summary.json holds {x}")

    return dict(json.loads((run_dir / "summary.json").read_text(), parse_constant=no_nan))


def test_summary_follows_the_schema(run_dir: Path) -> None:
    summary = _summary(run_dir)
    Rep.validate_summary(summary)
    assert summary["schema_version"] == Rep.SCHEMA_VERSION
    assert list(summary["methods"]) == list(METHODS)
    assert summary["goal_choice"] == "oracle" and summary["predictor"]["label"] == "learned"
    assert summary["machine"]["cpu_count"] and summary["versions"]["numpy"]
    assert set(summary["ablation"]) == {"lambda0_alpha", "smoothness_turn_radius"}
    gap = summary["gaps"]["us_alternating"]
    assert gap["reference"] == "us_exact"
    assert gap["certificates"] == {
        "all segments": {
            "count": gap["compared"],
            "proven": gap["compared"],
            "methods": {"closed form": gap["compared"]},
        }
    }


def test_the_validator_rejects_what_the_schema_forbids(run_dir: Path) -> None:
    good = _summary(run_dir)
    bad = copy.deepcopy(good)
    del bad["methods"]
    with pytest.raises(ValueError, match="summary: missing required 'methods'"):
        Rep.validate_summary(bad)
    bad = copy.deepcopy(good)
    bad["methods"]["pp"]["latency_ms"]["tracking"]["p50"] = "fast"
    with pytest.raises(
        ValueError, match=r"summary.methods.pp.latency_ms.tracking.p50: expected number"
    ):
        Rep.validate_summary(bad)
    bad = copy.deepcopy(good)
    bad["ranking"]["subsets"]["all"]["methods"]["pp"]["surprise"] = 1
    with pytest.raises(ValueError, match="unexpected property 'surprise'"):
        Rep.validate_summary(bad)
    bad = copy.deepcopy(good)
    bad["goal_choice"] = "psychic"
    with pytest.raises(ValueError, match="'psychic' is not one of"):
        Rep.validate_summary(bad)
    bad = copy.deepcopy(good)
    bad["methods"]["pp"]["rows"] = -1
    with pytest.raises(ValueError, match="-1 < 0"):
        Rep.validate_summary(bad)


def test_summary_numbers_recomputed_from_the_results(run_dir: Path) -> None:
    summary = _summary(run_dir)
    rows = pq.read_table(run_dir / "results.parquet").to_pylist()
    assert len(rows) == 5 * len(METHODS)
    ranked = summary["ranking"]["subsets"]["all"]
    common = sorted(
        set.intersection(
            *({r["key"] for r in rows if r["method"] == m and r["success"]} for m in METHODS)
        )
    )
    assert ranked["n"] == len(common) == 5
    for m in METHODS:
        mine = {r["key"]: r for r in rows if r["method"] == m}
        s = summary["methods"][m]
        cte = np.array([mine[k]["cte"] for k in common])
        np.testing.assert_allclose(ranked["methods"][m]["mean"], cte.mean(axis=0), rtol=1e-12)
        np.testing.assert_allclose(ranked["methods"][m]["median"], np.median(cte, axis=0))
        np.testing.assert_allclose(ranked["methods"][m]["p90"], np.percentile(cte, 90, axis=0))
        left = np.array([mine[k]["cte"] for k in common if mine[k]["maneuver"] == "left"])
        np.testing.assert_allclose(
            summary["ranking"]["subsets"]["maneuver:left"]["methods"][m]["mean"],
            left.mean(axis=0),
            rtol=1e-12,
        )
        parts = {
            "total": "latency_ns",
            "method": "method_ns",
            "tracking": "track_ns",
        }
        for part, column in parts.items():
            lat = np.concatenate([r[column] for r in mine.values()]) * 1e-6
            assert s["latency_ms"]["samples"] == lat.size == 5 * 3
            for q in (50, 95, 99):
                got = s["latency_ms"][part][f"p{q}"]
                assert got == pytest.approx(np.percentile(lat, q), rel=1e-12)
        assert s["success_rate"] == sum(r["success"] for r in mine.values()) / len(mine)
    gap = summary["gaps"]["us_alternating"]
    alt = [r for r in rows if r["method"] == "us_alternating"]
    assert gap["compared"] == 5
    assert gap["differs"]["count"] == sum(r["differs"] for r in alt)
    conv = gap["convergence"]
    assert conv["not_converged"]["waypoints"] == sum(r["not_converged"] for r in alt)
    assert conv["another_stationary_point"]["waypoints"] == sum(r["stationary_points"] for r in alt)
    assert conv["not_converged"]["scenarios"] == sum(1 for r in alt if r["not_converged"])
    assert conv["waypoints"] == sum(len(r["last_steps"]) for r in alt)
    assert gap["objective_gap"]["max"] == pytest.approx(max(r["objective_gap"] for r in alt))
    delta = np.array([np.subtract(r["compared_cte"], r["reference_cte"]) for r in alt])
    np.testing.assert_allclose(gap["cte_delta"]["mean"], delta.mean(axis=0), atol=1e-12)
    # Ablation: the mean over the scenarios of each cell, at the last horizon.
    ab = [r for r in pq.read_table(run_dir / "ablation.parquet").to_pylist()]
    grid = summary["ablation"]["lambda0_alpha"]
    cell = [r["cte"][-1] for r in ab if (r["lambda0"], r["alpha"]) == (0.3, 0.7) and r["success"]]
    assert grid["cte_mean"][0][2] == pytest.approx(np.mean(cell), rel=1e-12)
    assert grid["count"][0][2] == len(cell) == 5


def test_report_files_are_self_contained(run_dir: Path) -> None:
    import matplotlib.image as mpimg

    figures = sorted(p.name for p in (run_dir / "figures").glob("*.png"))
    assert figures == sorted(Rep.FIGURES)
    for name in figures:
        img = mpimg.imread(run_dir / "figures" / name)
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300
    page = (run_dir / "report.html").read_text()
    assert page.count('src="data:image/png;base64,') == len(figures)
    assert not re.search(r'(src|href)="(?!data:)', page)  # nothing to fetch
    for text in ("Goal choice", "oracle", "Predictor", "learned", "Machine", "Versions"):
        assert text in page
    md = (run_dir / "report.md").read_text()
    assert all(f"figures/{n}" in md for n in figures)
    # The peak memory the manifest states, in the Machine line of both files.
    peak = R.read_manifest(run_dir)["machine"]["peak_rss"]
    memory = f"peak RSS: driver {peak['driver_mb']:.0f} MiB, workers up to"
    assert peak["driver_mb"] > 0 and memory in md and memory in page
    assert "| us_alternating |" in md


#: Set to 1 (as .ci/run does) to make a missing browser a failure instead of a skip.
REQUIRE_BROWSER = "US_REQUIRE_BROWSER"


def test_the_gap_table_uses_the_contracts_two_words(run_dir: Path) -> None:
    # CONTRACT §2: "not converged" and "another stationary point", with their counts; never
    # "different minimum" for an iteration that had not converged.
    conv = _summary(run_dir)["gaps"]["us_alternating"]["convergence"]
    md = (run_dir / "report.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| us_alternating vs us_exact"))
    for label in ("not_converged", "another_stationary_point"):
        c = conv[label]
        assert f"{c['waypoints']} waypoints in {c['scenarios']} scenarios" in row
    assert "| not converged | another stationary point |" in md
    for page in (md, (run_dir / "report.html").read_text()):
        assert GROUND_TRUTH in page  # how the ground truth is scored (not retimed)
        assert "different minimum" not in page.lower()
        assert "local minimum" not in page.lower()


def _chromium() -> str:
    """The browser's path; skips the test (fails it under US_REQUIRE_BROWSER=1) without one."""
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        path = shutil.which(name)
        if path:
            return path
    reason = (
        "Chromium is not installed: this test opens report.html in a real headless browser. "
        f"Install it with `{CHROMIUM_INSTALL}` (CI's .ci/run does)."
    )
    if os.environ.get(REQUIRE_BROWSER) == "1":
        pytest.fail(f"{reason} ({REQUIRE_BROWSER}=1 requires it)")
    pytest.skip(reason)


@pytest.mark.parametrize("required", [False, True])
def test_a_missing_browser_skips_unless_required(
    required: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(shutil, "which", lambda name: None)
    monkeypatch.setenv(REQUIRE_BROWSER, "1" if required else "0")
    outcome = pytest.fail.Exception if required else pytest.skip.Exception
    with pytest.raises(outcome, match="Chromium is not installed"):
        _chromium()


def test_html_report_opens_in_headless_chromium(run_dir: Path, tmp_path: Path) -> None:
    browser = _chromium()
    cmd = [
        browser,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp_path / 'profile'}",
        "--enable-logging=stderr",
        "--v=0",
        "--dump-dom",
        (run_dir / "report.html").resolve().as_uri(),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    dom = done.stdout
    n = len(list((run_dir / "figures").glob("*.png")))
    images = re.search(r'data-images="(\d+)/(\d+)"', dom)
    errors = re.search(r'data-js-errors="(\d+)"', dom)
    check = re.search(r'data-report-check="(\w+)"', dom)
    assert images and errors and check, "the page's check script did not run:\n" + dom[:500]
    assert (int(images.group(1)), int(images.group(2))) == (n, n)  # every figure decoded
    assert errors.group(1) == "0" and check.group(1) == "ok"
    assert "Uncaught" not in done.stderr


def test_report_re_renders_from_the_results(run_dir: Path, tmp_path: Path) -> None:
    copy_dir = tmp_path / "again"
    shutil.copytree(run_dir, copy_dir)
    for name in ("summary.json", "report.html", "report.md"):
        (copy_dir / name).unlink()
    shutil.rmtree(copy_dir / "figures")
    shutil.rmtree(copy_dir / "parts")  # only results.parquet and ablation.parquet are left
    paths = Rep.write_report(copy_dir)
    drawn = [k for k in paths if k.startswith("figures/")]
    assert paths["html"].is_file() and len(drawn) == len(Rep.FIGURES)
    a, b = _summary(run_dir), _summary(copy_dir)
    a.pop("generated"), b.pop("generated")
    assert a == b


def test_the_report_reads_trajectories_of_the_case_studies_only(
    run_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from compare.harness import store
    from compare.report import render
    from compare.scenario import load_scenarios

    whole = store.read_table(run_dir, "results")
    keys = [s.key for s in load_scenarios(run_dir / "case_studies.npz")]
    some = store.read_table(run_dir, "results", columns=("key", "method", "cte"), keys=keys[:1])
    assert some.column_names == ["key", "method", "cte"]
    assert some.num_rows == len(METHODS) and set(some["key"].to_pylist()) == {keys[0]}
    want = whole.filter(pc.equal(whole["key"], keys[0])).select(["key", "method", "cte"])
    assert some.sort_by("method").equals(want.sort_by("method"))
    with pytest.raises(InputError, match="columns.*'nope'"):
        store.read_table(run_dir, "results", columns=("key", "nope"))
    calls: list[tuple[str, Any, Any]] = []
    real = store.read_table

    def spy(output: Any, kind: str, **kw: Any) -> Any:
        calls.append((kind, kw.get("columns"), kw.get("keys")))
        return real(output, kind, **kw)

    monkeypatch.setattr(render.store, "read_table", spy)
    copy_dir = tmp_path / "again"
    shutil.copytree(run_dir, copy_dir)
    paths = Rep.write_report(copy_dir)
    assert "figures/case_studies.png" in paths
    heavy = [c for c in calls if c[0] == "results" and {"trajectory", "path"} & set(c[1] or ())]
    assert [k for _, _, k in heavy] == [keys]  # one read, of the case studies' rows
    full = [c for c in calls if c[0] == "results" and c[2] is None]
    assert full and all(c[1] is not None and "trajectory" not in c[1] for c in full)
    assert (copy_dir / "report.md").read_text() == (run_dir / "report.md").read_text()


def test_report_needs_a_run(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no run in"):
        Rep.write_report(tmp_path)


def _imports(path: Path) -> set[str]:
    """Modules a source file imports (``from pkg import mod`` counted as ``pkg.mod``)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
            found |= {f"{node.module}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
    return found


def test_the_report_reads_the_store_and_never_the_run() -> None:
    files = sorted(Path(Rep.__file__).parent.glob("*.py"))
    used = {p.name: {m for m in _imports(p) if m.startswith("compare.harness.")} for p in files}
    other = {
        m for ms in used.values() for m in ms if not f"{m}.".startswith("compare.harness.store.")
    }
    assert any(used.values()) and not other, used


def test_the_data_line_says_what_the_loader_kept(run_dir: Path) -> None:
    # An Argoverse 2 run with --limit 20: the loader's line is what it kept, then what it
    # skipped; the report called all of it "skipped" and named the folder twice.
    from compare.report.render import _about

    summary = _summary(run_dir)
    summary["data"].update(
        kind="av2",
        path="/data/av2",
        description="Argoverse 2 data in /data/av2",
        skipped="192 scenarios from 32 of 320 tracks (36 moving vehicles); skipped: 73 too short",
    )
    line = dict(_about(summary, {}))["Data"]
    assert "skipped: 192" not in line and "the loader kept 192 scenarios from 32" in line
    assert line.count("/data/av2") == 1 and "skipped: 73 too short" in line
