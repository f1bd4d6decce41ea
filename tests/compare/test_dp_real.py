"""The exact monotone DP and its certificate on real AV2 windows (w = 0, monotone, anchored).

Every window of the forecasting scenario and of one sensor log, with the kinematic predictor's
modes and the oracle goal path: the lanes of a real map give goal paths that fold back (a U-turn
lane), stopped actors whose predicted waypoints coincide, and per-waypoint optima that land
behind their predecessors. The global back-end's certificate is the DP's there, and OPTIMAL.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

import us_core
from compare.loaders import load_av2, load_interaction
from compare.methods import METHODS
from compare.predictors import attach
from formulations import Status, branch_bound, global_
from formulations import options as opt
from formulations.monotone import solve_monotone
from formulations.problem import prepare
from tests.tolerances import TOL
from us_core.geometry import project

FOLDERS = ("forecasting_scenarios", "sensor_dataset_logs/adcf7d18-0510-35b0-a2fa-b4cea13a6d76")


def test_the_dp_certifies_every_real_window(shared_data: Path) -> None:
    scenarios = []
    for folder in FOLDERS:
        scenarios += load_av2(shared_data / "av2" / folder)[0]
    scenarios, _ = attach(scenarios, "kinematic")
    assert len(scenarios) >= 60
    hard = {"fold": 0, "stopped": 0, "behind": 0}
    options = opt.parse("global", {}, global_.OPTIONS)
    for sc in scenarios:
        st = METHODS["us_exact"].prepare(sc)
        assert st.trajectory is not None
        traj, goal = st.trajectory, st.goal
        p = prepare(traj, goal, shape=st.shape, params=st.params, anchor=st.position)
        p = replace(p, monotone=True)
        res = global_.solve(p, options)
        dp = solve_monotone(p)
        cert = res.certificate
        assert res.status is Status.OPTIMAL, (sc.key, res.message)
        assert cert is not None and cert.method == "monotone dp" and cert.is_global
        assert cert.gap <= TOL["dp_gap_rel"], sc.key
        assert abs(res.objective - dp.objective) <= TOL["dp_exact_rel"] * dp.objective, sc.key
        arcs = np.concatenate(([project(goal, st.position).arcs[0]], res.arcs))
        assert (np.diff(arcs) >= -TOL["order_abs"]).all(), sc.key
        heading = np.unwrap(np.arctan2(goal.vectors[:, 1], goal.vectors[:, 0]))
        hard["fold"] += int(heading.max() - heading.min() >= np.radians(150.0))
        steps = np.hypot(*np.diff(traj.means, axis=0).T)
        hard["stopped"] += int((steps < 1e-3).sum() >= 10)
        exact = us_core.stitch(traj, goal, shape=st.shape, params=st.params, method="exact")
        hard["behind"] += int((np.diff(exact.arcs) < 0.0).any())
    # The hard cases are among them (measured on the 68 windows: 1 fold, 8 stopped, 15 behind).
    assert all(n >= 1 for n in hard.values()), hard


def test_interactions_straight_lane_windows_are_certified(shared_data: Path) -> None:
    # The test scenario drives exactly along a straight lane of three segments: J ~ 5e-13,
    # rounding noise, whose relative gap (7e-7) says nothing; J − L = 4e-19 closes it (ATOL).
    # Summed as c0 + c1·τ + c2·τ² the bound was −2e-10 (relative gap 300).
    scenarios, _ = load_interaction(shared_data / "interaction_format")
    scenarios, _ = attach(scenarios, "kinematic")
    assert len(scenarios) >= 2
    for sc in scenarios:
        st = METHODS["us_exact"].prepare(sc)
        assert st.trajectory is not None
        p = prepare(st.trajectory, st.goal, shape=st.shape, params=st.params, anchor=st.position)
        res = global_.solve(replace(p, monotone=True), opt.parse("global", {}, global_.OPTIONS))
        cert = res.certificate
        assert res.status is Status.OPTIMAL, (sc.key, res.message)
        assert cert is not None and cert.is_global and cert.method == "monotone dp"
        assert res.objective - cert.lower_bound <= branch_bound.ATOL, sc.key
