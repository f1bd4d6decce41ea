"""The benchmark's per-waypoint loop returns the same numbers as ``stitch`` (a third method)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.bench_us_core import SHAPE, scene
from benchmarks.loop_baseline import stitch_loop
from tests.tolerances import TOL
from us_core import StitchParams, stitch


@pytest.mark.parametrize("method", ["exact", "alternating"])
@pytest.mark.parametrize("k", [10, 90])
def test_loop_baseline_matches_stitch(method: str, k: int) -> None:
    traj, goal = scene(k, np.random.default_rng(k))
    params = StitchParams()
    prefix, objective, big_t = stitch_loop(traj, goal, SHAPE, params, method)
    r = stitch(traj, goal, shape=SHAPE, params=params, method=method)
    assert big_t == r.breakaway
    np.testing.assert_allclose(prefix, r.prefix, rtol=TOL["closed_form"], atol=TOL["closed_form"])
    np.testing.assert_allclose(objective, r.objective, rtol=1e-8, atol=1e-9)
