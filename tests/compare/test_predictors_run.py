"""A chosen predictor in a run: attach, us-compare train / run --predictor, the report's section."""

from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np
import pytest

from compare import cli
from compare.calibration import main as calibration_main
from compare.harness import load_scenario_set
from compare.predictors import (
    KinematicModel,
    KnnPredictor,
    attach,
    evaluate_modes,
    evaluate_predictor,
    load_predictor,
    window_span,
)
from compare.report.calibration import summary_section, tables
from compare.report.schema import validate_summary
from compare.scenario import save_scenarios
from compare.synthetic import synthetic_suite
from us_core.errors import InputError

RUN = [
    "--methods",
    "pp,learned,us_exact",
    "--no-ablation",
    "--repeats",
    "1",
    "--workers",
    "1",
    "--global-limit",
    "0",
    "--quiet",
]


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str], match: str) -> str:
    assert cli.main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("us-compare: error: ") and match in lines[0], lines[0]
    assert "Traceback" not in captured.err + captured.out
    return lines[0]


@pytest.fixture(scope="module")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A knn model trained through the CLI on the synthetic suite, seed 0, 4 scenes per kind."""
    path = tmp_path_factory.mktemp("model") / "knn.npz"
    assert cli.main(["train", "--suite-size", "4", "--seed", "0", "-q", "-o", str(path)]) == 0
    return path


def _summary(out: Path) -> dict:
    summary = json.loads((out / "summary.json").read_text())
    validate_summary(summary)
    return summary


# --------------------------------------------------------------------------------------------
# The command line
# --------------------------------------------------------------------------------------------


def test_train_help_explains_every_option(capsys: pytest.CaptureFixture[str]) -> None:
    command = cli.cli.commands["train"]
    assert cli.main(["train", "--help"]) == 0
    text = capsys.readouterr().out
    assert command.help and command.help.split(".")[0] in " ".join(text.split())
    for param in command.params:
        if isinstance(param, click.Option) and param.name != "help":
            assert param.help, f"train {param.opts} has no help"
            assert param.opts[-1] in text
    assert cli.main(["run", "--help"]) == 0
    assert "--predictor" in capsys.readouterr().out


def test_train_then_run_on_the_synthetic_suite(
    model_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = load_predictor(model_file)
    assert isinstance(model, KnnPredictor) and model.describe()["training_windows"] == 28
    out = tmp_path / "rep"
    argv = ["run", "--suite-size", "1", "--seed", "1", "--predictor", str(model_file), *RUN]
    assert cli.main([*argv, "-o", str(out)]) == 0
    assert "7 scenarios × 3 methods" in capsys.readouterr().out
    summary = _summary(out)
    assert summary["predictor"]["label"] == "knn"
    text = summary["predictor"]["model"]
    assert text.startswith("knn: nearest neighbours") and "28 windows (28 synthetic)" in text
    assert str(model_file) in text
    cal = summary["calibration"]
    assert cal["windows"] == 7 and list(cal["predictors"]) == ["knn", "kinematic"]
    assert cal["predictor"]["training_windows"] == 28
    # The section's numbers are the predictor's own, recomputed here from the model file.
    suite = synthetic_suite(1, count_per_kind=1, with_modes=False)
    for name, pred in (("knn", model), ("kinematic", KinematicModel())):
        want = evaluate_predictor(pred, suite)
        got = cal["predictors"][name]
        np.testing.assert_allclose(got["min_ade"], want.min_ade, rtol=1e-12)
        np.testing.assert_allclose(got["min_fde"], want.min_fde, rtol=1e-12)
        np.testing.assert_allclose(got["inside_1sigma"], want.inside_1sigma, rtol=1e-12)
        np.testing.assert_allclose(got["inside_2sigma"], want.inside_2sigma, rtol=1e-12)
        assert got["mode_log_likelihood"] == pytest.approx(want.mode_log_likelihood, rel=1e-12)
    # Every method stitched or tracked the learned predictor's modes.
    assert summary["methods"]["learned"]["succeeded"] == 7
    md = (out / "report.md").read_text()
    html = (out / "report.html").read_text()
    for page in (md, html):
        assert "Short-term predictor: calibration and accuracy on the 7 evaluated windows" in page
        assert "inside 1σ (target 0.393): knn / kinematic" in page
        assert "28 windows (28 synthetic) from 28 recordings" in page
    assert '**Predictor**: "knn" — knn: nearest neighbours' in md


def test_the_default_run_reports_the_kinematic_predictor(tmp_path: Path) -> None:
    out = tmp_path / "rep"
    assert cli.main(["run", "--suite-size", "1", *RUN, "-o", str(out)]) == 0
    summary = _summary(out)
    cal = summary["calibration"]
    assert list(cal["predictors"]) == ["kinematic"] and cal["windows"] == 7
    assert cal["predictor"]["name"] == "kinematic" and cal["predictor"]["training_windows"] == 0
    assert summary["predictor"]["model"].startswith("kinematic: ctra-ut")
    suite = synthetic_suite(0, count_per_kind=1)  # the suite's own (kinematic) modes
    want = evaluate_modes(suite)
    np.testing.assert_allclose(cal["predictors"]["kinematic"]["min_fde"], want.min_fde)


def test_run_refuses_a_model_trained_on_the_evaluated_windows(
    model_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["run", "--suite-size", "1", "--seed", "0", "--predictor", str(model_file), *RUN]
    line = _one_line_error(capsys, [*argv, "-o", str(tmp_path)], "was trained on these data")
    assert "7 of 7 evaluation windows overlap the training windows" in line
    assert not (tmp_path / "run.json").exists()


def test_a_run_does_not_resume_into_another_predictors_results(
    model_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["run", "--suite-size", "1", "--seed", "1", *RUN, "-o", str(tmp_path)]
    assert cli.main(argv) == 0
    capsys.readouterr()
    _one_line_error(
        capsys,
        [*argv, "--predictor", str(model_file)],
        "short-term trajectories (the predictor) differ",
    )
    assert cli.main([*argv, "--predictor", "kinematic"]) == 0  # the same modes: resumed
    assert "(7 already on disk)" in capsys.readouterr().out
    assert cli.main([*argv, "--predictor", str(model_file), "--fresh"]) == 0
    assert _summary(tmp_path)["predictor"]["label"] == "knn"


def test_run_predictor_errors_are_one_line(
    model_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["run", "--suite-size", "1", *RUN, "-o", str(tmp_path)]
    _one_line_error(
        capsys, [*argv, "--predictor", "mdn"], "'mdn' is neither a predictor name (kinematic, knn)"
    )
    scenarios = save_scenarios(tmp_path / "s.npz", synthetic_suite(0, count_per_kind=1)[:2])
    _one_line_error(capsys, [*argv, "--predictor", str(scenarios)], "is not a predictor file")
    model = tmp_path / "mine.parquet"
    model.write_text("")
    _one_line_error(
        capsys,
        [*argv, "--predictor", "kinematic", "--model", str(model)],
        "error: --predictor and --model both give the trajectories; pass one",
    )


def test_run_cross_fits_a_named_predictor(tmp_path: Path) -> None:
    out = tmp_path / "rep"
    assert cli.main(["run", "--suite-size", "4", "--predictor", "knn", *RUN, "-o", str(out)]) == 0
    summary = _summary(out)
    cal = summary["calibration"]
    assert list(cal["predictors"]) == ["knn", "kinematic"] and cal["windows"] == 28
    assert (
        "cross-fitted on the evaluated data: its 28 recordings in 5 folds"
        in (cal["predictor"]["training_data"])
    )
    assert summary["methods"]["learned"]["succeeded"] == 28


def test_train_on_too_little_data_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = str(tmp_path / "m.npz")
    _one_line_error(
        capsys,
        ["train", "--suite-size", "2", "-q", "-o", out],
        "--data: too little data: 14 windows; the knn predictor needs at least 20",
    )
    _one_line_error(
        capsys,
        ["train", "--suite-size", "3", "--split", "scene", "-q", "-o", out],
        "--data: its training part (after --split): too little data: 16 windows",
    )
    _one_line_error(
        capsys, ["train", "--eval-fraction", "0.2", "-q", "-o", out], "applies with --split only"
    )
    _one_line_error(
        capsys,
        ["train", "--predictor", "kinematic", "--neighbours", "3", "-o", out],
        "--neighbours: applies to the knn predictor, not 'kinematic'",
    )
    _one_line_error(capsys, ["train", "--predictor", "mdn", "-o", out], "--predictor: unknown")
    assert not Path(out).exists()


def test_train_with_a_split_reports_the_held_out_windows(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "m.npz"
    argv = ["train", "--suite-size", "4", "--split", "scene", "--eval-fraction", "0.25", "-q"]
    assert cli.main([*argv, "--neighbours", "8", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "held out: 7 windows (scene split)" in text
    assert "| knn | 1 s |" in text and "| kinematic | 1 s |" in text
    model = load_predictor(out)
    assert isinstance(model, KnnPredictor) and model.params["neighbours"] == 8
    assert model.training is not None and len(model.training) == 21


# --------------------------------------------------------------------------------------------
# Argoverse 2: train on some logs, evaluate on the others
# --------------------------------------------------------------------------------------------


def _subset(shared_data: Path, root: Path, keep: set[str]) -> Path:
    """A folder of the logs named in ``keep``: real folders, files linked to the shared data."""
    av2 = shared_data / "av2"
    logs = {p.parent for p in av2.rglob("annotations.feather")}
    logs |= {p.parent for p in av2.rglob("scenario_*.parquet")}
    assert {log.name for log in logs} >= keep, sorted(log.name for log in logs)
    for log in logs:
        if log.name in keep:
            (root / log.name).mkdir(parents=True)
            for f in log.iterdir():
                (root / log.name / f.name).symlink_to(f)
    return root


@pytest.fixture(scope="module")
def av2_logs(shared_data: Path) -> list[str]:
    av2 = shared_data / "av2"
    names = {p.parent.name for p in av2.rglob("annotations.feather")}
    names |= {p.parent.name for p in av2.rglob("scenario_*.parquet")}
    assert len(names) >= 3, f"the Argoverse 2 sample at {av2} has {len(names)} logs, need 3"
    return sorted(names)


def test_av2_train_on_two_logs_run_on_the_third(
    shared_data: Path, av2_logs: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    held = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"  # the forecasting scenario: 9 windows
    assert held in av2_logs
    train = _subset(shared_data, tmp_path / "train", set(av2_logs) - {held})
    evaluation = _subset(shared_data, tmp_path / "eval", {held})
    model_path = tmp_path / "av2.npz"
    assert cli.main(["train", "--data", str(train), "-q", "-o", str(model_path)]) == 0
    capsys.readouterr()
    model = load_predictor(model_path)
    assert model.training is not None
    assert set(model.training.recordings.tolist()) == set(av2_logs) - {held}
    out = tmp_path / "rep"
    argv = ["run", "--data", str(evaluation), "--predictor", str(model_path), *RUN]
    assert cli.main([*argv, "-o", str(out)]) == 0
    capsys.readouterr()
    summary = _summary(out)
    cal = summary["calibration"]
    n = summary["data"]["scenarios"]
    assert n == cal["windows"] > 0 and list(cal["predictors"]) == ["knn", "kinematic"]
    for p in cal["predictors"].values():
        assert all(v is not None for v in p["min_ade"] + p["inside_2sigma"])
    assert summary["methods"]["learned"]["succeeded"] == n
    assert "from 2 recordings" in summary["predictor"]["model"]
    # Evaluating on the training logs is refused, in one line.
    argv = ["run", "--data", str(train), "--predictor", str(model_path), "--limit", "3", *RUN]
    _one_line_error(capsys, [*argv, "-o", str(tmp_path / "no")], "was trained on these data")


def test_a_model_of_another_map_is_refused(
    shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    place = tmp_path / "place.npz"
    argv = ["train", "--suite-size", "4", "--place-weight", "1", "-q", "-o", str(place)]
    assert cli.main(argv) == 0
    capsys.readouterr()
    data = shared_data / "av2" / "forecasting_scenarios"
    argv = ["run", "--data", str(data), "--predictor", str(place), "--limit", "2", *RUN]
    _one_line_error(
        capsys,
        [*argv, "-o", str(tmp_path / "rep")],
        "not on the map this place-bound model was trained on",
    )


# --------------------------------------------------------------------------------------------
# attach, the report section and python -m compare.calibration
# --------------------------------------------------------------------------------------------


def test_attach_keeps_given_modes_or_replaces_them() -> None:
    suite = synthetic_suite(0, count_per_kind=1)
    kept, info = attach(suite, given="their model")
    assert all(a.modes is b.modes for a, b in zip(kept, suite, strict=True))
    assert info["predictor_model"] == "their model" and info["predictor_description"] is None
    names = [p["predictor"] for p in info["calibration"]["predictors"]]
    assert names == ["their model", "kinematic"]
    shifted = [
        s.replace(
            modes=type(s.modes)(s.modes.means + 1.0, s.modes.covariances, s.modes.probabilities)
        )
        for s in suite
        if s.modes is not None
    ]
    replaced, info = attach(shifted, "kinematic")
    for a, b in zip(replaced, suite, strict=True):
        assert a.modes is not None and b.modes is not None
        np.testing.assert_array_equal(a.modes.means, b.modes.means)
    assert info["predictor_model"].startswith("kinematic: ctra-ut")
    assert [p["predictor"] for p in info["calibration"]["predictors"]] == ["kinematic"]
    with pytest.raises(InputError, match="predictor: must be a name, a path or a Predictor"):
        attach(suite, 3)
    with pytest.raises(InputError, match="^predictor: not with model: both give the trajec"):
        load_scenario_set(None, suite_size=1, predictor="kinematic", model="mine.parquet")


def test_cross_fitting_needs_two_recordings() -> None:
    one = [
        s.replace(scenario_id="log@" + str(20 * i))
        for i, s in enumerate(synthetic_suite(0, count_per_kind=4))
    ]
    assert {window_span(s)[0] for s in one} == {"log"}
    with pytest.raises(InputError, match="needs at least two recordings, got 1"):
        attach(one, "knn")


def test_load_scenario_set_with_a_predictor_object(model_file: Path) -> None:
    model = load_predictor(model_file)
    data = load_scenario_set(suite_size=1, seed=2, predictor=model)
    assert data.info["predictor"] == "knn"
    for s, m in zip(data.scenarios, model.predict_many(data.scenarios), strict=True):
        assert s.modes is not None and np.array_equal(s.modes.means, m.means)
    with pytest.raises(InputError, match="predictor: the predictor was trained on these data"):
        load_scenario_set(suite_size=1, seed=0, predictor=model)


def test_the_report_section_without_scores_is_empty() -> None:
    assert summary_section({"data": {"calibration": None}}) is None
    assert tables({"calibration": None}) == []


def test_python_dash_m_calibration_for_both_predictors(
    model_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "knn.json"
    argv = ["--predictor", "knn", "--count-per-kind", "4", "--split", "scene"]
    assert calibration_main([*argv, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "knn: fitted on 21 windows, evaluated on 7 (scene split)" in text
    assert "| knn | 1 s |" in text and "| kinematic | 1 s |" in text
    written = json.loads(out.read_text())
    assert [m["predictor"] for m in written["metrics"]] == ["knn", "kinematic"]
    assert (
        calibration_main(["--predictor", str(model_file), "--count-per-kind", "1", "--seed", "3"])
        == 0
    )
    assert f"knn: {model_file}, evaluated on all 7 windows" in capsys.readouterr().out
    with pytest.raises(SystemExit) as stop:
        calibration_main(["--predictor", str(model_file), "--count-per-kind", "1", "--seed", "0"])
    assert stop.value.code == 2
    assert "overlap the training windows" in capsys.readouterr().err
    # The kinematic predictor: the noise fit, as before.
    assert calibration_main(["--count-per-kind", "1", "--maxiter", "5"]) == 0
    assert "PredictorNoise(" in capsys.readouterr().out
