"""The ``us-compare`` command line (compare.cli): help, errors, run, report, list."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import click
import pytest

from compare import cli
from compare.harness import config
from compare.methods import registry
from tests.compare.conftest import REPO

SMALL = [
    "--suite-size",
    "1",
    "--limit",
    "3",
    "--methods",
    "pp,us_alternating,us_exact",
    "--no-ablation",
    "--repeats",
    "2",
    "--workers",
    "1",
    "--global-limit",
    "0",
    "--quiet",
]


def _commands() -> dict[str, click.Command]:
    return dict(cli.cli.commands)


@pytest.mark.parametrize("name", ["run", "report", "export", "list"])
def test_help_explains_every_option(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    command = _commands()[name]
    assert cli.main([name, "--help"]) == 0
    text = capsys.readouterr().out
    assert command.help and command.help.split(".")[0] in " ".join(text.split())
    for param in command.params:
        if isinstance(param, click.Option) and param.name != "help":
            assert param.help, f"{name} {param.opts} has no help"
            assert param.opts[-1] in text


def test_top_level_help_names_the_commands(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(c in out for c in ("run", "report", "export", "list", "Exit status"))


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str], match: str) -> None:
    assert cli.main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("us-compare: error: ") and match in lines[0], lines[0]
    assert "Traceback" not in captured.err + captured.out


def test_bad_arguments_are_one_clear_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _one_line_error(
        capsys, ["run", "--methods", "pp,warp_drive"], "--methods: unknown 'warp_drive'"
    )
    _one_line_error(capsys, ["run", "--methods", ""], "--methods: is empty")
    _one_line_error(capsys, ["run", "--methods", " , "], "--methods: no method left to run")
    _one_line_error(capsys, ["run", "--data", str(tmp_path / "nowhere")], "does not exist")
    _one_line_error(capsys, ["run", "--workers", "0"], "'--workers': 0 is not in the range")
    _one_line_error(capsys, ["run", "--horizons", "1,x"], "comma-separated numbers")
    _one_line_error(
        capsys, ["run", "--horizons", "9"], "--horizons[0]: must be multiples of 0.1 s in (0, 6]"
    )
    _one_line_error(capsys, ["run", "--horizons", "1,6.5"], "--horizons[1]: must be multiples")
    _one_line_error(capsys, ["run", "--alpha", "2"], "--alpha: must be in (0, 1]")
    _one_line_error(capsys, ["run", "--c", "0"], "--c: must be > 0 [m]")
    _one_line_error(capsys, ["run", "--sample-distance", "20"], "--sample-distance: must be in (0")
    _one_line_error(capsys, ["run", "--decay-distance", "-1"], "--decay-distance: must be > 0")
    _one_line_error(capsys, ["run", "--window-stride", "5"], "--window-stride: applies to av2")
    _one_line_error(capsys, ["run", "--lane-radius", "x"], "--lane-radius: must be comma-sep")
    _one_line_error(capsys, ["run", "--scheduler", "notanaddress"], "--scheduler: cannot reach")
    _one_line_error(capsys, ["run", "--model", str(tmp_path / "m.csv")], "--model: no model")
    _one_line_error(capsys, ["run", "--exclude", "nope"], "--exclude: unknown nope")
    _one_line_error(capsys, ["run", "--frobnicate"], "No such option '--frobnicate'")
    _one_line_error(capsys, ["report", "-o", str(tmp_path / "none")], "is not a folder")
    _one_line_error(capsys, ["report", "-o", str(tmp_path)], "no run in")
    # A joint back-end whose package is missing.
    real = registry()
    monkeypatch.setattr(
        config, "registry", lambda: {k: v for k, v in real.items() if k != "joint_casadi"}
    )
    _one_line_error(capsys, ["run", "--methods", "joint_casadi"], "'casadi' is not installed")


def test_run_then_report(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out = tmp_path / "rep"
    assert cli.main(["run", *SMALL, "-o", str(out)]) == 0
    captured = capsys.readouterr()
    last = captured.out.strip().splitlines()[-1]
    assert last.startswith("us-compare: 3 scenarios × 3 methods in ")
    assert "9/9 results ok, 0 failed" in last and "best CTE at 6 s" in last
    assert str(out / "report.html") in last
    for name in ("report.html", "report.md", "results.parquet", "summary.json", "run.json"):
        assert (out / name).is_file()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["settings"]["repeats"] == 2 and summary["data"]["scenarios"] == 3
    # Resume: nothing left to run, same rows.
    assert cli.main(["run", *SMALL, "-o", str(out)]) == 0
    assert "(3 already on disk)" in capsys.readouterr().out
    # Another setting in the same folder is refused in one line ...
    _one_line_error(capsys, ["run", *SMALL, "--lambda0", "1", "-o", str(out)], "different run")
    # ... unless asked to start afresh.
    assert cli.main(["run", *SMALL, "--lambda0", "1", "--fresh", "-o", str(out)]) == 0
    capsys.readouterr()
    (out / "report.html").unlink()
    assert cli.main(["report", "-o", str(out), "--no-figures"]) == 0
    assert "report re-rendered" in capsys.readouterr().out
    assert (out / "report.html").is_file()


def _listing(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_an_error_loses_nothing_in_the_output_folder(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "rep"
    assert cli.main(["run", *SMALL, "-o", str(out)]) == 0
    capsys.readouterr()
    before = _listing(out)
    bad = tmp_path / "bad.csv"
    bad.write_text("scenario,actor\n")
    for argv, match in [
        (["--scheduler", "notanaddress"], "--scheduler: cannot reach"),
        (["--scheduler", "tcp://127.0.0.1:9"], "--scheduler: cannot reach"),
        (["--model", str(bad)], "--model: "),
        (["--methods", ""], "--methods: is empty"),
        (["--horizons", "7"], "--horizons[0]"),
        (["--lambda0", "-1"], "--lambda0: must be >= 0"),
    ]:
        # --fresh would delete the earlier run: an error found first must not let it.
        _one_line_error(capsys, ["run", *SMALL, *argv, "--fresh", "-o", str(out)], match)
        assert _listing(out) == before, argv


def test_stitch_parameters_reach_the_run(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    argv = ["run", *SMALL, "--c", "2.5", "--sample-distance", "0.5", "--decay-distance", "8"]
    assert cli.main([*argv, "-o", str(tmp_path)]) == 0
    params = json.loads((tmp_path / "run.json").read_text())["fingerprint"]["params"]
    assert (params["c"], params["sample_distance"], params["decay_distance"]) == (2.5, 0.5, 8.0)


def test_latency_options_reach_the_run(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    argv = ["run", *SMALL, "--latency-limit", "2", "--no-latency-fresh", "-o", str(tmp_path)]
    assert cli.main(argv) == 0
    settings = json.loads((tmp_path / "run.json").read_text())["config"]
    assert (settings["latency_limit"], settings["latency_fresh"]) == (2, False)
    latency = json.loads((tmp_path / "latency.json").read_text())
    assert latency["scenarios"] == 2 and latency["fresh_process"] is False
    # The other way round: every scenario of the three, in a process of its own.
    out = tmp_path / "fresh"
    argv = ["run", *SMALL, "--latency-limit", "9", "--latency-fresh", "-o", str(out)]
    assert cli.main(argv) == 0
    assert json.loads((out / "run.json").read_text())["config"]["latency_fresh"] is True
    latency = json.loads((out / "latency.json").read_text())
    assert latency["scenarios"] == 3 and latency["fresh_process"] is True
    capsys.readouterr()
    _one_line_error(capsys, ["run", "--latency-limit", "-1"], "'--latency-limit': -1 is not in")
    _one_line_error(capsys, ["run", "--latency-limit", "many"], "'--latency-limit': 'many' is not")
    _one_line_error(capsys, ["run", "--latency-fresh=no"], "'--latency-fresh' does not take a")


def test_run_defaults_are_the_run_configs() -> None:
    params = {p.name: p for p in _commands()["run"].params}
    defaults = config.RunConfig()
    for name in (
        "repeats",
        "warmup",
        "latency_budget",
        "latency_limit",
        "latency_fresh",
        "gaps",
        "global_limit",
        "chunk_size",
    ):
        assert params[name].default == getattr(defaults, name), name


def test_run_on_real_data(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, shared_data: Path
) -> None:
    data = shared_data / "interaction_format"
    argv = ["run", "--data", str(data), *SMALL[2:], "-o", str(tmp_path)]
    assert cli.main(argv) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["data"]["kind"] == "interaction" and summary["data"]["skipped"]
    assert summary["predictor"]["label"] == "learned"
    _one_line_error(capsys, ["run", "--data", str(data), "--suite-size", "2"], "synthetic suite")


def test_list_shows_methods_backends_and_formats(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    for text in ("us_alternating", "Joint back-ends", "osqp", "global", "av2", "interaction"):
        assert text in out


def test_python_dash_m_compare(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "compare", "run", "--methods", "nope"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(REPO)},  # this checkout, whatever is installed
        timeout=120,
        check=False,
    )
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        done.stderr.strip(),
    ] and done.stderr.startswith("us-compare: error: --methods: unknown 'nope'")


def test_global_limit_help_says_which_scenarios(capsys: pytest.CaptureFixture[str]) -> None:
    # The help said "on the first N scenarios" (and "MIQP"); the run certifies N scenarios
    # spread evenly over the set, by branch and bound unless asked for SCIP.
    from compare.harness.references import global_indices

    option = next(p for p in _commands()["run"].params if p.name == "global_limit")
    text = " ".join(str(option.help).split())
    assert "first N" not in text and "spread evenly" in text and "MIQP" not in text
    assert global_indices(10, 3) == {0, 3, 6}  # what "spread evenly, the first included" means


@pytest.mark.parametrize(
    ("option", "value", "match"),
    [
        ("--ablation-lambda0", "0.3,-1", "--ablation-lambda0[1]: must be >= 0"),
        ("--ablation-alpha", "2", "--ablation-alpha[0]: must be in (0, 1]"),
        ("--ablation-smoothness", "nan", "--ablation-smoothness[0]: must be finite"),
        ("--ablation-turn-radius", "none,-5", "--ablation-turn-radius[1]: must be > 0"),
    ],
)
def test_a_bad_ablation_value_names_its_option(
    option: str, value: str, match: str, capsys: pytest.CaptureFixture[str]
) -> None:
    # The grid's checks named its fields, which the CLI turned into the run's own options:
    # "--lambda0[1]: ...", "--turn-radius[1]: ..." for a value the user gave elsewhere.
    _one_line_error(capsys, ["run", option, value], match)
