"""Data in and out: the windows export (compare.export) and --model keyed by its windows.

Also the README's round trip (export → a model → run --model), run as a user types it: its
```python my_model.py``` block is the model script (tests/test_readme.py runs the other blocks).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from compare import cli
from compare import harness as R
from compare.export import WINDOW_SCHEMA, is_windows_file, read_windows, write_windows
from compare.model_file import write_model_output
from compare.scenario import Modes, Scenario
from compare.synthetic import synthetic_suite
from tests.compare.conftest import REPO
from us_core.errors import InputError

README = REPO / "README.md"


def _same_scenario(a: Scenario, b: Scenario) -> None:
    assert (a.scenario_id, a.actor_id, a.source, a.maneuver, a.dt) == (
        b.scenario_id,
        b.actor_id,
        b.source,
        b.maneuver,
        b.dt,
    )
    assert (a.goal_index, a.goal_choice) == (b.goal_index, b.goal_choice)
    ha, hb = a.history, b.history
    assert (ha.length, ha.width, ha.type) == (hb.length, hb.width, hb.type)
    for name in ("xy", "heading", "speed", "acceleration", "yaw_rate"):
        np.testing.assert_array_equal(getattr(ha, name), getattr(hb, name))
    np.testing.assert_array_equal(a.future, b.future)
    assert len(a.candidates) == len(b.candidates)
    for ca, cb in zip(a.candidates, b.candidates, strict=True):
        np.testing.assert_array_equal(ca, cb)
    assert a.lanes.lane_ids() == b.lanes.lane_ids()
    for lane in a.lanes.lane_ids():
        np.testing.assert_array_equal(a.lanes.centerlines[lane], b.lanes.centerlines[lane])
        assert list(a.lanes.successors.get(lane, ())) == list(b.lanes.successors.get(lane, ()))
    assert b.modes is None


@pytest.mark.parametrize("source", ["synthetic", "av2", "interaction_format"])
def test_windows_read_back_bit_for_bit(source: str, shared_data: Path, tmp_path: Path) -> None:
    if source == "synthetic":  # the suite comes with modes; the export leaves them out
        data = R.load_scenario_set(None, suite_size=1, predict=False)
    else:
        data = R.load_scenario_set(shared_data / source, predict=False)
        assert all(s.modes is None for s in data.scenarios)  # no predictor ran
    assert data.scenarios
    path = write_windows(tmp_path / "w.parquet", data.scenarios, description="x")
    assert is_windows_file(path) and not is_windows_file(tmp_path / "nope.parquet")
    back = read_windows(path)
    assert len(back) == len(data.scenarios)
    for a, b in zip(data.scenarios, back, strict=True):
        _same_scenario(a, b)
    table = pq.read_table(path)
    assert table.schema.names == WINDOW_SCHEMA.names
    first = table.slice(0, 1).to_pylist()[0]
    s = data.scenarios[0]
    assert first["history_t"][0] == -2.0 and first["history_t"][-1] == 0.0
    assert first["future_t"][-1] == 6.0 and len(first["future_x"]) == len(s.future)
    assert first["key"] == s.key == f"{first['scenario']}/{first['actor']}"


def test_a_run_on_the_windows_gives_the_numbers_of_the_data(
    shared_data: Path, tmp_path: Path
) -> None:
    data = shared_data / "interaction_format"
    cfg = R.RunConfig(methods=("pp", "us_exact"), repeats=1, ablation=None, global_limit=0)
    path = write_windows(tmp_path / "w.parquet", R.load_scenario_set(data, predict=False).scenarios)
    direct = R.load_scenario_set(data)
    again = R.load_scenario_set(path)
    assert again.info["kind"] == "windows"
    R.run(direct, tmp_path / "a", cfg, progress=False)
    R.run(again, tmp_path / "b", cfg, progress=False)
    a = pq.read_table(tmp_path / "a" / "results.parquet").to_pylist()
    b = pq.read_table(tmp_path / "b" / "results.parquet").to_pylist()
    assert len(a) == len(b) == 4
    for x, y in zip(a, b, strict=True):
        for c in R.DETERMINISTIC_COLUMNS:
            same = x[c] == y[c] or (isinstance(x[c], float) and np.isnan(x[c]) and np.isnan(y[c]))
            assert same, (x["key"], x["method"], c)


def test_bad_windows_files(tmp_path: Path) -> None:
    plain = tmp_path / "plain.parquet"
    pq.write_table(pa.table({"scenario": ["a"]}), plain)
    with pytest.raises(InputError, match="not a windows file"):
        read_windows(plain)
    s = synthetic_suite(count_per_kind=1)[:1]
    path = write_windows(tmp_path / "w.parquet", s)
    table = pq.read_table(path)
    cut = tmp_path / "cut.parquet"
    pq.write_table(table.drop_columns(["future_x"]), cut)
    with pytest.raises(InputError, match="future_x: .*missing column"):
        read_windows(cut)
    with pytest.raises(InputError, match=r"output: .*\.parquet or \.pq"):
        write_windows(tmp_path / "w.csv", s)


def _one_line(capsys: pytest.CaptureFixture[str], argv: list[str], match: str) -> None:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("us-compare: error: ") and match in err[0], err


def test_export_command(
    capsys: pytest.CaptureFixture[str], shared_data: Path, tmp_path: Path
) -> None:
    data = str(shared_data / "interaction_format")
    out = tmp_path / "w.parquet"
    assert cli.main(["export", "--data", data, "--window-stride", "5", "-o", str(out)]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("us-compare: 4 windows of INTERACTION-format data") and str(out) in line
    meta = pq.read_schema(out).metadata
    assert json.loads(meta[b"us_stitch.options"]) == {"window_stride": 5}
    assert len(read_windows(out)) == 4
    assert cli.main(["export", "--data", data, "-o", str(tmp_path / "w10.parquet"), "-q"]) == 0
    assert len(read_windows(tmp_path / "w10.parquet")) == 2  # one window per second, not 0.5 s
    _one_line(capsys, ["export", "--data", data, "-o", str(tmp_path / "w.csv")], "--output: ")
    _one_line(capsys, ["export", "--min-travel", "3"], "--min-travel: applies to av2")
    _one_line(capsys, ["export", "--data", data, "--include-ego"], "--include-ego: applies to av2")


def _modes_for(scenarios: list[Scenario], shift: float = 0.0) -> dict[tuple[str, str], Modes]:
    out = {}
    for s in scenarios:
        t = np.arange(1, 31) * s.dt
        u = np.array([np.cos(s.history.heading[-1]), np.sin(s.history.heading[-1])])
        means = s.position + (s.history.speed[-1] * t)[:, None] * u + [0.0, shift]
        cov = np.tile(np.eye(2), (30, 1, 1)) * (0.1 + t**2)[:, None, None]
        out[(s.scenario_id, s.actor_id)] = Modes(means[None], cov[None], np.ones(1))
    return out


def test_model_rows_must_be_keyed_by_the_windows(
    capsys: pytest.CaptureFixture[str], shared_data: Path, tmp_path: Path
) -> None:
    data = shared_data / "interaction_format"
    windows = R.load_scenario_set(data, predict=False, loader_options={"window_stride": 5})
    assert len(windows.scenarios) == 4
    # A model for 3 of the 4 windows: the fourth is left out, and counted.
    model = write_model_output(tmp_path / "m.parquet", _modes_for(windows.scenarios[:3]))
    got = R.load_scenario_set(data, model=model, loader_options={"window_stride": 5})
    assert len(got.scenarios) == 3 and got.info["model_missing"] == 1
    assert "3 of 4 windows; 1 without a model row" in got.info["predictor_model"]
    first = windows.scenarios[0]
    modes = got.scenarios[0].modes
    assert got.scenarios[0].key == first.key and modes is not None
    want = _modes_for([first])[(first.scenario_id, first.actor_id)]
    np.testing.assert_array_equal(modes.means, want.means)
    # A key that no window has (the default stride makes other windows): one line, --model.
    stray = _modes_for(windows.scenarios)
    with pytest.raises(InputError, match=r"model: m.parquet: 2 of its 4 .* match no window"):
        R.load_scenario_set(data, model=write_model_output(tmp_path / "m.parquet", stray))
    argv = ["run", "--data", str(data), "--model", str(tmp_path / "m.parquet"), "-q"]
    _one_line(capsys, argv, "--model: m.parquet: 2 of its 4 (scenario, actor) keys match no")
    # The run says how many windows lack a model row.
    write_model_output(tmp_path / "m3.parquet", _modes_for(windows.scenarios[:3]))
    argv = [
        "run",
        "--data",
        str(data),
        "--window-stride",
        "5",
        "--model",
        str(tmp_path / "m3.parquet"),
    ]
    argv += ["--methods", "pp,learned", "--no-ablation", "--global-limit", "0", "--repeats", "1"]
    argv += ["--workers", "1", "-o", str(tmp_path / "rep")]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert "1 window(s) have no row in" in err and "3 scenarios × 2 methods" in err


def _readme_round_trip() -> tuple[list[str], str]:
    text = README.read_text()
    section = text[text.index("## Your own model") : text.index("## Your own method")]
    commands = re.search(r"```bash\n(.*?)```", section, re.S)
    script = re.search(r"```python my_model.py\n(.*?)```", section, re.S)
    assert commands and script, "the README's round trip is missing"
    lines = [line.split("#")[0].strip() for line in commands.group(1).splitlines()]
    return [line for line in lines if line], script.group(1)


def test_readme_round_trip_runs(shared_data: Path, tmp_path: Path) -> None:
    commands, script = _readme_round_trip()
    (tmp_path / "my_model.py").write_text(script)
    env = {**os.environ, "PYTHONPATH": str(REPO)}  # this checkout, whatever is installed
    assert [c.split()[:2] for c in commands] == [
        ["us-compare", "export"],
        ["python", "my_model.py"],
        ["us-compare", "run"],
    ]
    for command in commands:
        argv = shlex.split(command.replace("../shared/data", str(shared_data)))
        if argv[0] == "us-compare":
            argv = [sys.executable, "-m", "compare", *argv[1:]]
        else:
            argv = [sys.executable, *argv[1:]]
        done = subprocess.run(
            argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900, check=False
        )
        assert done.returncode == 0, (command, done.stderr[-3000:])
    summary = json.loads((tmp_path / "report-mine" / "summary.json").read_text())
    assert "model.parquet (2 of 2 windows; 0 without a model row)" in summary["predictor"]["model"]
    rows = pq.read_table(tmp_path / "report-mine" / "results.parquet").to_pylist()
    model = pq.read_table(tmp_path / "model.parquet").to_pylist()
    for row in (r for r in rows if r["method"] == "learned"):  # the model's means, as written
        mine: dict[str, Any] = {}
        for m in model:
            if f"{m['scenario']}/{m['actor']}" == row["key"]:
                mine[round(m["t"], 6)] = (m["mean_x"], m["mean_y"])
        means = [mine[k] for k in sorted(mine)]
        np.testing.assert_array_equal(np.asarray(row["path"]), np.asarray(means))
