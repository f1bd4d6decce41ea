"""Methods from other packages (compare.plugins): the entry-point group us_stitch.methods.

The "installed package" is a throwaway one written into a temporary folder: a module and a
``*.dist-info`` folder with ``entry_points.txt``, which is what pip leaves in site-packages and
all that importlib.metadata reads. The folder goes on ``sys.path`` (and ``PYTHONPATH``), which
spawned pool workers and Dask worker processes inherit, so the workers find the method through
their own entry-point lookup, as they would find a pip-installed one.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from compare import harness as R
from compare import plugins
from compare.harness.timing import WORKER
from compare.methods import registry
from compare.synthetic import synthetic_suite

MODULE = """
import dataclasses

from compare.methods import METHODS, Method


def _solve(state):
    pp = METHODS["pp"]
    solution = pp.solve_function(state)
    tracked = pp.track(state, solution)
    return dataclasses.replace(solution, trajectory=tracked.trajectory + [0.0, 1.0])


SHIFTED = Method(
    "shifted_pp", "pure pursuit, 1 m to the left", _solve, tracking="none", uses_modes=False
)


def make():
    return Method("made_pp", "pure pursuit, from a factory", METHODS["pp"].solve_function,
                  uses_modes=False)


NOT_A_METHOD = 42
"""

ENTRY_POINTS = """[us_stitch.methods]
shifted_pp = usplugdemo:SHIFTED
made_pp = usplugdemo:make
pp = usplugdemo:SHIFTED
broken = usplugdemo:NOT_A_METHOD
missing = usplugdemo:NOWHERE
"""


def _install(root: Path, entry_points: str) -> None:
    (root / "usplugdemo").mkdir()
    (root / "usplugdemo" / "__init__.py").write_text(MODULE)
    info = root / "usplugdemo-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: usplugdemo\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(entry_points)


@pytest.fixture
def installed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    root = tmp_path / "site"
    root.mkdir()
    _install(root, ENTRY_POINTS)
    monkeypatch.syspath_prepend(str(root))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]))
    plugins.load_entry_point_methods.cache_clear()
    yield root
    monkeypatch.undo()
    plugins.load_entry_point_methods.cache_clear()


def test_entry_points_add_methods_and_bad_ones_are_left_out(installed: Path) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        methods = registry()
    assert methods["shifted_pp"].description == "pure pursuit, 1 m to the left"
    assert methods["made_pp"].name == "made_pp"  # a factory
    assert methods["pp"].description == "pure pursuit on the goal"  # a built-in is never replaced
    errors = plugins.load_errors()
    assert set(errors) == {"pp", "broken", "missing"}
    assert "built-in" in errors["pp"] and "not a Method" in errors["broken"]
    assert "AttributeError" in errors["missing"]
    assert "broken" not in methods and "missing" not in methods
    assert len([w for w in caught if issubclass(w.category, RuntimeWarning)]) == 3


def test_without_the_package_there_is_no_plug_in() -> None:
    plugins.load_entry_point_methods.cache_clear()
    assert "shifted_pp" not in registry()


def _rows(out: Path) -> dict[tuple[str, str], dict[str, object]]:
    rows = pq.read_table(out / "results.parquet").to_pylist()
    return {(str(r["key"]), str(r["method"])): r for r in rows}


def test_a_plug_in_reaches_spawned_and_dask_workers(installed: Path, tmp_path: Path) -> None:
    import distributed

    scenarios = synthetic_suite(count_per_kind=1)[:4]
    cfg = R.RunConfig(
        methods=("pp", "shifted_pp"),
        repeats=1,
        warmup=0,
        ablation=None,
        global_limit=0,
        chunk_size=1,
    )
    R.run(scenarios, tmp_path / "pool", cfg, progress=False, workers=2)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=True, dashboard_address=None
    ) as cluster:
        R.run(
            scenarios, tmp_path / "dask", cfg, progress=False, scheduler=cluster.scheduler_address
        )
    for run in ("pool", "dask"):
        rows = _rows(tmp_path / run)
        assert len(rows) == 8
        for s in scenarios:
            mine, pp = rows[(s.key, "shifted_pp")], rows[(s.key, "pp")]
            assert mine["status"] == "ok" and mine["worker"] != WORKER  # ran in another process
            np.testing.assert_array_equal(
                np.asarray(mine["trajectory"]), np.asarray(pp["trajectory"]) + [0.0, 1.0]
            )
