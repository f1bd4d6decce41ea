"""The comparison harness (compare.harness): records, streaming, resume, failures, workers.

Tiny scenario sets and few repeats keep it fast; numbers are checked against a second
computation (the methods and metrics called directly, us_core.stitch for the gaps).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

import formulations
from compare import harness as R
from compare.harness import config, executors, timing
from compare.methods import get_method, registry
from compare.metrics import cross_track_error
from compare.report import write_report
from compare.scenario import Scenario, save_scenarios
from compare.synthetic import synthetic_suite
from tests.tolerances import TOL
from us_core import GaussianTrajectory, GoalPath, StitchParams, continue_alternating, stitch
from us_core.errors import InputError

METHODS = ("pp", "us_alternating", "us_exact")


@pytest.fixture(scope="module")
def suite() -> list[Scenario]:
    return synthetic_suite(count_per_kind=1)


def _cfg(**kw: Any) -> R.RunConfig:
    base: dict[str, Any] = {
        "methods": METHODS,
        "repeats": 2,
        "warmup": 1,
        "ablation": None,
        "global_limit": 0,
        "chunk_size": 2,
    }
    base.update(kw)
    return R.RunConfig(**base)


def _table(out: Path) -> list[dict[str, Any]]:
    rows = pq.read_table(out / "results.parquet").to_pylist()
    return sorted(rows, key=lambda r: (r["key"], r["method"]))


def _numbers(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{c: r[c] for c in R.DETERMINISTIC_COLUMNS} for r in rows]


def _same(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> None:
    assert len(a) == len(b)
    for x, y in zip(_numbers(a), _numbers(b), strict=True):
        for c in x:
            vx, vy = x[c], y[c]
            if isinstance(vx, float) and isinstance(vy, float) and math.isnan(vx):
                assert math.isnan(vy), c
            else:
                assert vx == vy, (x["key"], x["method"], c)


def test_rows_match_the_methods_called_directly(suite: list[Scenario], tmp_path: Path) -> None:
    scenarios = suite[:3]
    summary = R.run(scenarios, tmp_path, _cfg(), progress=False)
    assert (summary.scenarios, summary.rows, summary.errors) == (3, 9, 0)
    assert sorted(p.name for p in (tmp_path / "parts").glob("results-*.parquet")) == [
        "results-000000.parquet",
        "results-000001.parquet",
    ]
    rows = {(r["key"], r["method"]): r for r in _table(tmp_path)}
    for s in scenarios:
        for name in METHODS:
            row = rows[(s.key, name)]
            out = get_method(name)(s, params=StitchParams())
            cte = cross_track_error(out.trajectory, s.future, origin=s.position)
            np.testing.assert_allclose(row["cte"], cte, rtol=0, atol=TOL["closed_form"])
            np.testing.assert_allclose(row["trajectory"], out.trajectory, atol=TOL["closed_form"])
            assert row["status"] == "ok" and row["success"] and row["error"] == ""
            assert len(row["latency_ns"]) == 2 and all(x > 0 for x in row["latency_ns"])
            assert row["setup_time"] > 0 and row["maneuver"] == s.maneuver
            if name == "pp":
                assert math.isnan(row["objective"])
            else:
                assert row["objective"] == pytest.approx(out.objective, rel=1e-12)


def test_alternating_gap_against_us_core(suite: list[Scenario], tmp_path: Path) -> None:
    scenarios = suite[:4]
    R.run(scenarios, tmp_path, _cfg(methods=("us_alternating",)), progress=False)
    rows = {r["key"]: r for r in _table(tmp_path)}
    method = get_method("us_alternating")
    for s in scenarios:
        row = rows[s.key]
        st = method.prepare(s)
        assert st.trajectory is not None
        alt = stitch(st.trajectory, st.goal, shape=st.shape, method="alternating")
        ex = stitch(st.trajectory, st.goal, shape=st.shape, method="exact")
        gaps = np.asarray(row["waypoint_gaps"])
        np.testing.assert_allclose(gaps, alt.objective - ex.objective, atol=TOL["closed_form"])
        assert (gaps >= -TOL["objective_order"] * np.maximum(1.0, ex.objective)).all()
        assert row["objective_gap"] == pytest.approx(gaps.sum(), abs=1e-9)
        dist = np.hypot(*(alt.prefix - ex.prefix).T)
        assert row["prefix_distance"] == pytest.approx(dist.max(), abs=1e-12)
        assert row["differs"] == bool(dist.max() > R.SAME_POINT)
        assert row["different_waypoints"] == int((dist > R.SAME_POINT).sum())
        assert row["reference"] == "us_exact" and row["compared_cte"] == row["cte"]
        # The closed form's optimum over every segment: a certificate, named as one.
        assert row["certificate_set"] == "all segments" and row["certificate_proven"]
        assert row["certificate_method"] == "closed form"
        assert row["gap_bound"] == row["objective_gap"]
        assert len(row["reference_cte"]) == 6
        # CONTRACT §2's labels, recomputed: every differing waypoint continued from y^M.
        np.testing.assert_allclose(row["last_steps"], alt.steps, atol=TOL["numba"])
        cont = continue_alternating(st.trajectory, st.goal, alt.lambdas, alt.prefix)
        reached = np.hypot(*(cont.prefix - ex.prefix).T) <= R.SAME_POINT
        want = np.where(
            dist <= R.SAME_POINT,
            "optimum",
            np.where(reached, "not converged", "another stationary point"),
        )
        assert row["waypoint_labels"] == want.tolist()
        assert row["not_converged"] == int((want == "not converged").sum())
        assert row["stationary_points"] == int((want == "another stationary point").sum())
        assert row["not_converged"] + row["stationary_points"] == row["different_waypoints"]
        assert row["continuation_capped"] == 0
    # The suite's first scenes differ from the exact optimum, and not by another minimum.
    assert sum(rows[s.key]["not_converged"] for s in scenarios) > 0


def test_convergence_labels_name_another_stationary_point() -> None:
    # One waypoint between the legs of an L, Σ loose along x: the iteration stays on the near
    # leg while the exact optimum lies on the far one.
    from compare.harness.references import convergence_labels

    traj = GaussianTrajectory([[0.0, 0.0], [0.0, -1.0]], [np.diag([100.0, 0.01])] * 2)
    goal = GoalPath([[-10.0, -1.0], [1.8, -1.0], [1.8, 10.0]])
    params = StitchParams(lambda0=1.0, alpha=1e-300)
    alt = stitch(traj, goal, params=params)
    ex = stitch(traj, goal, params=params, method="exact")
    out = convergence_labels(traj, goal, alt, ex)
    assert out["waypoint_labels"] == ["another stationary point", "optimum"]
    assert (out["not_converged"], out["stationary_points"]) == (0, 1)
    assert out["continuation_steps"] >= 1 and out["continuation_capped"] == 0


def test_same_settings_give_the_same_numbers(suite: list[Scenario], tmp_path: Path) -> None:
    cfg = _cfg()
    R.run(suite[:3], tmp_path / "a", cfg, progress=False)
    R.run(synthetic_suite(count_per_kind=1)[:3], tmp_path / "b", cfg, progress=False)
    _same(_table(tmp_path / "a"), _table(tmp_path / "b"))


def test_resumed_run_equals_uninterrupted(suite: list[Scenario], tmp_path: Path) -> None:
    scenarios = suite[:5]
    cfg = _cfg(chunk_size=1)
    R.run(scenarios, tmp_path / "whole", cfg, progress=False)

    seen: list[int] = []

    def interrupt(result: R.ChunkResult) -> None:
        seen.append(result.scenarios)
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        R.run(scenarios, tmp_path / "cut", cfg, progress=False, callback=interrupt)
    on_disk = pq.ParquetDataset(str(tmp_path / "cut" / "parts")).read(columns=["key"])
    assert len(set(on_disk["key"].to_pylist())) == 2  # streamed before the interruption
    again = R.run(scenarios, tmp_path / "cut", cfg, progress=False)
    assert (again.skipped, again.ran, again.rows) == (2, 3, 15)
    _same(_table(tmp_path / "whole"), _table(tmp_path / "cut"))
    # A third run has nothing left to do.
    assert R.run(scenarios, tmp_path / "cut", cfg, progress=False).ran == 0


def test_resume_refuses_other_settings(suite: list[Scenario], tmp_path: Path) -> None:
    R.run(suite[:1], tmp_path, _cfg(), progress=False)
    with pytest.raises(InputError, match=r"different run \(params differ\)"):
        R.run(suite[:1], tmp_path, _cfg(params=StitchParams(lambda0=1.0)), progress=False)
    with pytest.raises(InputError, match="the scenarios differ"):
        R.run(suite[1:2], tmp_path, _cfg(), progress=False)
    # fresh=True starts over.
    assert R.run(suite[1:2], tmp_path, _cfg(), progress=False, fresh=True).rows == 3


def test_failing_scenarios_are_recorded_and_the_run_completes(
    suite: list[Scenario], tmp_path: Path
) -> None:
    no_modes = suite[1].replace(scenario_id="no-modes", modes=None)
    no_goal = suite[2].replace(scenario_id="no-goal", candidates=[], goal_index=0)
    bad_future = suite[3].future.copy()
    bad_future[40] = np.nan
    broken = suite[3].replace(scenario_id="nan-future", future=bad_future)
    scenarios = [suite[0], no_modes, no_goal, broken, suite[4]]
    summary = R.run(scenarios, tmp_path, _cfg(methods=("pp", "us_exact")), progress=False)
    assert summary.rows == 10
    rows = {(r["key"], r["method"]): r for r in _table(tmp_path)}
    assert rows[("no-modes/a0", "pp")]["success"]  # pp does not need the learned trajectory
    err = rows[("no-modes/a0", "us_exact")]
    assert (err["status"], err["success"]) == ("error", False)
    assert "modes" in err["error"] and err["cte"] is None
    for m in ("pp", "us_exact"):
        assert rows[("no-goal/a0", m)]["status"] == "error"
        assert "prepare" in rows[("no-goal/a0", m)]["error"]
        assert "ground_truth" in rows[("nan-future/a0", m)]["error"]
    for s in (suite[0], suite[4]):
        assert all(rows[(s.key, m)]["success"] for m in ("pp", "us_exact"))
    assert summary.errors == 5


def test_two_workers_give_the_numbers_of_one(suite: list[Scenario], tmp_path: Path) -> None:
    cfg = _cfg(methods=("pp", "us_alternating"), chunk_size=1)
    R.run(suite[:4], tmp_path / "one", cfg, progress=False, workers=1)
    two = R.run(suite[:4], tmp_path / "two", cfg, progress=False, workers=2)
    assert two.workers == 2
    rows = _table(tmp_path / "two")
    # Really other processes: never the driver, one or two of them (a fast worker can take every
    # chunk before the other has started).
    workers = {r["worker"] for r in rows}
    assert 1 <= len(workers) <= 2 and timing.WORKER not in workers
    _same(_table(tmp_path / "one"), rows)


def test_dask_local_cluster_gives_the_same_numbers(suite: list[Scenario], tmp_path: Path) -> None:
    import distributed  # a dependency of the compare extra: missing is a failure, not a skip

    cfg = _cfg(methods=("pp", "us_exact"))
    R.run(suite[:3], tmp_path / "local", cfg, progress=False)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        summary = R.run(
            suite[:3], tmp_path / "dask", cfg, progress=False, scheduler=cluster.scheduler_address
        )
    assert summary.scheduler == cluster.scheduler_address
    _same(_table(tmp_path / "local"), _table(tmp_path / "dask"))


def test_unreachable_scheduler_is_a_clear_error(
    suite: list[Scenario], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(executors, "DASK_CONNECT_TIMEOUT", 1.0)
    with pytest.raises(InputError, match="cannot reach a Dask scheduler"):
        R.run(
            suite[:1],
            tmp_path,
            _cfg(),
            progress=False,
            scheduler="tcp://127.0.0.1:9",  # discard port: nothing listens
        )


def test_executors_know_nothing_of_the_comparison() -> None:
    source = Path(executors.__file__).read_text()
    imports = [line for line in source.splitlines() if line.startswith(("import ", "from "))]
    assert imports and not [line for line in imports if "compare" in line], imports


def test_ablation_cells_agree_with_the_main_rows(suite: list[Scenario], tmp_path: Path) -> None:
    grid = R.AblationGrid(
        lambda0=(0.55, 2.0),
        alpha=(0.5, 0.9),
        smoothness=(1.0,),
        turn_radius=(None,),
        joint_method="joint_osqp",
    )
    cfg = _cfg(methods=("us_alternating",), ablation=grid, ablation_limit=2)
    R.run(suite[:3], tmp_path, cfg, progress=False)
    rows = pq.read_table(tmp_path / "ablation.parquet").to_pylist()
    assert len(rows) == 2 * (4 + 1)  # two scenarios (the limit), 4 + 1 cells each
    main = {r["key"]: r for r in _table(tmp_path)}
    for r in rows:
        if r["grid"] == "lambda0_alpha" and (r["lambda0"], r["alpha"]) == (0.55, 0.5):
            assert r["cte"] == main[r["key"]]["cte"]  # the default cell is the main run
        if r["grid"] == "smoothness_turn_radius":
            assert r["method"] == "joint_osqp" and r["turn_radius"] is None
            assert r["status"] == "optimal", r["error"]
    other = [r for r in rows if r["grid"] == "lambda0_alpha" and r["lambda0"] == 2.0]
    s = {x.key: x for x in suite}[other[0]["key"]]
    p = StitchParams(lambda0=2.0, alpha=other[0]["alpha"])
    out = get_method("us_alternating")(s, params=p)
    cte = cross_track_error(out.trajectory, s.future, origin=s.position)
    np.testing.assert_allclose(other[0]["cte"], cte, atol=TOL["closed_form"])


def test_plan_leaves_turn_radii_to_backends_that_handle_them(monkeypatch) -> None:
    cfg = R.RunConfig(ablation=R.AblationGrid(joint_method="joint_banded"))
    plan = cfg.ablation_plan(["us_alternating", "joint_banded"])
    assert plan["smoothness_turn_radius"]["turn_radius"] == [None, 5.0, 10.0]  # convex mode
    cfg = R.RunConfig(ablation=R.AblationGrid(joint_method="joint_osqp"))
    plan = cfg.ablation_plan(["us_alternating", "joint_osqp"])
    assert plan["smoothness_turn_radius"]["turn_radius"] == [None, 5.0, 10.0]  # convex mode
    # Chosen by itself, the ablation takes the exact NLP (casadi) before a convex mode.
    plan = R.RunConfig().ablation_plan(["joint_osqp", "joint_casadi", "joint_banded"])
    assert plan["smoothness_turn_radius"]["method"] == "joint_casadi"
    assert R.RunConfig(ablation=None).ablation_plan(["pp"]) == {}
    assert R.RunConfig().ablation_plan(["pp"]) == {}  # neither US nor a joint method runs
    assert set(R.RunConfig().ablation_plan(["us_alternating"])) == {"lambda0_alpha"}
    # A back-end without the capability gets no radius (every joint back-end has one now).
    spec = dataclasses.replace(formulations.registry.BACKENDS["banded"], turn_radius=False)
    monkeypatch.setitem(formulations.registry.BACKENDS, "banded", spec)
    cfg = R.RunConfig(ablation=R.AblationGrid(joint_method="joint_banded"))
    plan = cfg.ablation_plan(["us_alternating", "joint_banded"])
    assert plan["smoothness_turn_radius"]["turn_radius"] == [None]


def test_global_certificate_on_a_small_problem(suite: list[Scenario], tmp_path: Path) -> None:
    cfg = _cfg(
        methods=("joint_osqp",),
        global_limit=1,
        global_waypoints=4,
        global_window=1,
        global_time_limit=5.0,
    )
    R.run(suite[:2], tmp_path, cfg, progress=False)
    rows = {r["key"]: r for r in _table(tmp_path)}
    first, second = rows[suite[0].key], rows[suite[1].key]
    assert second["reference"] == ""  # only the chosen subset is certified
    assert first["reference"] == "global" and first["reference_waypoints"] == 4
    assert first["reference_status"] == "optimal", first["reference_status"]
    # A window is a candidate set of its own, never called global.
    assert first["certificate_set"] == "window ±1" and first["certificate_proven"]
    scale = TOL["feasible_abs"] * max(1.0, abs(first["objective"]))
    # The heuristic is never below a certified lower bound (up to solver tolerance) ...
    assert first["gap_bound"] >= -scale
    # ... and the gap to the proven optimum is within the bound.
    assert -scale <= first["objective_gap"] <= first["gap_bound"] + scale
    assert R.global_indices(10, 4) == {0, 2, 5, 7} and R.global_indices(3, 5) == {0, 1, 2}


def test_the_default_certificate_is_global_at_full_size(
    suite: list[Scenario], tmp_path: Path
) -> None:
    # All 60 waypoints over all segments: the only candidate set called global; the report
    # names it.
    cfg = _cfg(methods=("joint_osqp", "joint_osqp_mono"), global_limit=1)
    assert cfg.global_window is None and cfg.global_waypoints == 60
    R.run(suite[:1], tmp_path, cfg, progress=False)
    rows = [r for r in _table(tmp_path) if r["reference"] == "global"]
    assert {r["method"] for r in rows} == {"joint_osqp", "joint_osqp_mono"}
    for r in rows:
        assert r["reference_status"] == "optimal", r["reference_status"]
        assert r["reference_waypoints"] == 60 and r["certificate_set"] == "all segments"
        assert r["certificate_proven"] and r["certificate_nodes"] >= 1
        scale = TOL["feasible_abs"] * max(1.0, abs(r["objective"]))
        assert -scale <= r["objective_gap"] <= r["gap_bound"] + scale
    write_report(tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    certs = summary["gaps"]["joint_osqp"]["certificates"]
    assert certs == {
        "all segments": {"count": 1, "proven": 1, "methods": certs["all segments"]["methods"]}
    }
    assert "all segments (global): 1 of 1 proven" in (tmp_path / "report.md").read_text()


def test_load_scenario_set_formats(suite: list[Scenario], tmp_path: Path) -> None:
    path = save_scenarios(tmp_path / "s.npz", suite[:2])
    loaded = R.load_scenario_set(path, limit=1)
    assert loaded.info["kind"] == "npz" and len(loaded.scenarios) == 1
    assert loaded.scenarios[0].key == suite[0].key and loaded.info["predictor"] == "learned"
    synthetic = R.load_scenario_set(suite_size=1)
    assert synthetic.info["kind"] == "synthetic" and len(synthetic.scenarios) == 7
    with pytest.raises(InputError, match="does not exist"):
        R.load_scenario_set(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no Argoverse 2 .* or INTERACTION"):
        R.load_scenario_set(tmp_path / "empty")
    with pytest.raises(InputError, match="unknown 'csv'"):
        R.load_scenario_set(path, kind="csv")


def test_real_data_gets_the_learned_trajectory(shared_data: Path) -> None:
    loaded = R.load_scenario_set(shared_data / "interaction_format", limit=2)
    assert loaded.info["kind"] == "interaction" and len(loaded.scenarios) == 2
    assert all(s.modes is not None and s.modes.predictor == "learned" for s in loaded.scenarios)
    assert "ctra-ut" in loaded.info["predictor_model"] and loaded.info["skipped"]


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"horizons": (0.5, 7.0)}, r"horizons\[1\]: must be multiples of 0.1 s in \(0, 6\]"),
        ({"horizons": (0.05,)}, "multiples of 0.1 s"),
        ({"repeats": 0}, "repeats: must be an integer >= 1"),
        ({"goal_choice": "nearest"}, "unknown 'nearest'; valid: oracle, compatibility"),
        ({"methods": "pp"}, "must be a sequence of names"),
        ({"methods": ()}, "must not be empty"),
        ({"latency_budget": 0.0}, "latency_budget: must be > 0"),
        ({"turn_radius": -1.0}, "turn_radius: must be > 0"),
        ({"seed": 1.5}, "seed: must be an integer >= 0"),
        ({"gaps": "yes"}, "gaps: must be True or False"),
    ],
)
def test_bad_settings(kw: dict[str, Any], match: str) -> None:
    with pytest.raises(InputError, match=match):
        R.RunConfig(**kw)


def test_unknown_and_missing_methods(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(InputError, match="unknown 'nope'; available: ballistic, pp"):
        R.RunConfig(methods=("nope",)).method_names()
    real = registry()
    monkeypatch.setattr(
        config, "registry", lambda: {k: v for k, v in real.items() if k != "joint_casadi"}
    )
    with pytest.raises(InputError, match="back-end 'casadi' is not installed"):
        R.RunConfig(methods=("joint_casadi",)).method_names()
    with pytest.raises(InputError, match="ablation.method: unknown 'x'"):
        R.RunConfig(ablation=R.AblationGrid(method="x")).ablation_plan(["pp"])


def test_duplicate_keys_and_bad_grids(suite: list[Scenario], tmp_path: Path) -> None:
    with pytest.raises(InputError, match="appears more than once"):
        R.run([suite[0], suite[0]], tmp_path, _cfg(), progress=False)
    with pytest.raises(InputError, match=r"alpha\[1\]: must be in \(0, 1\]"):
        R.AblationGrid(alpha=(0.5, 1.5))
    with pytest.raises(InputError, match=r"turn_radius\[1\]: must be > 0, got -5.0"):
        R.AblationGrid(turn_radius=(None, -5.0))
    with pytest.raises(InputError, match=r"lambda0\[1\]: must be finite, got nan"):
        R.AblationGrid(lambda0=(0.5, math.nan))


def test_a_users_model_file_replaces_the_predictor(suite: list[Scenario], tmp_path: Path) -> None:
    from compare.model_file import write_model_output

    # The user's "model": the built-in modes shifted 0.5 m left, for two scenarios only.
    mine = {}
    for s in suite[:2]:
        assert s.modes is not None
        mine[(s.scenario_id, s.actor_id)] = s.modes.__class__(
            s.modes.means + [0.0, 0.5], s.modes.covariances, s.modes.probabilities
        )
    path = tmp_path / "mine.parquet"
    write_model_output(path, mine)
    data = R.load_scenario_set(None, model=path, suite_size=2)
    assert len(data.scenarios) == 2 and "mine.parquet (2 of 14" in data.info["predictor_model"]
    got = {s.key: s for s in data.scenarios}
    for s in suite[:2]:
        mode, want = got[s.key].modes, s.modes
        assert mode is not None and want is not None
        np.testing.assert_allclose(mode.means, want.means + [0.0, 0.5])


def test_a_gap_of_rounding_size_is_no_relative_gap(shared_data: Path, tmp_path: Path) -> None:
    # The INTERACTION fixture's actors drive on their lane: J ~ 1e-12, and cvxpy's J sits
    # ~1e-11 above the global optimum (Clarabel's tolerance). Over |J| alone that was a
    # "relative gap" of 11 to 15 (1500 %) of two prefixes less than 1 mm apart; relative to
    # max(|J|, 1), as the certificates' tolerances are, it is the rounding it is.
    scenarios = R.load_scenario_set(shared_data / "interaction_format").scenarios
    cfg = _cfg(methods=("joint_cvxpy",), repeats=1, warmup=0, global_limit=len(scenarios))
    R.run(scenarios, tmp_path, cfg, progress=False)
    rows = _table(tmp_path)
    assert len(rows) == len(scenarios) >= 1
    for row in rows:
        assert row["reference"] == "global" and row["reference_status"] == "optimal"
        assert not row["differs"]
        gap, ref = row["objective_gap"], row["objective"] - row["objective_gap"]
        assert abs(ref) < 1.0  # the case in point: a J far below 1
        assert row["objective_gap_rel"] == pytest.approx(gap / max(abs(ref), 1.0), rel=1e-12)
        assert abs(row["objective_gap_rel"]) <= TOL["agree_rel"]
