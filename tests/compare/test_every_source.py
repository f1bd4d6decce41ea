"""Issue 4's end state: scenarios from every source are scored by every method."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from compare import harness as R
from compare.methods import registry
from compare.metrics import cross_track_error

SOURCES = {
    "av2 forecasting": "av2/forecasting_scenarios",
    "av2 sensor log": "av2/sensor/val",
    "interaction": "interaction_format",
    "synthetic": None,
}


@pytest.mark.parametrize("source", list(SOURCES))
def test_every_method_scores_every_source(source: str, shared_data: Path) -> None:
    rel = SOURCES[source]
    data = R.load_scenario_set(
        None if rel is None else shared_data / rel, suite_size=1 if rel is None else None, limit=2
    )
    assert data.scenarios and all(s.modes is not None for s in data.scenarios)
    methods = registry()
    assert {"ballistic", "pp", "learned", "ls1", "ls3", "ls5", "us_alternating", "us_exact"} <= set(
        methods
    )
    assert {"joint_osqp", "joint_casadi", "joint_cvxpy"} <= set(methods), (
        "install the solvers extra"
    )
    for scenario in data.scenarios:
        for name, method in methods.items():
            out = method(scenario)
            assert out.trajectory.shape == (60, 2) and np.isfinite(out.trajectory).all(), name
            cte = cross_track_error(out.trajectory, scenario.future, origin=scenario.position)
            assert cte.shape == (6,) and np.isfinite(cte).all(), name
            if method.has_objective:
                assert np.isfinite(out.objective), name
