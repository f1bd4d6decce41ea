"""The built-in methods: the baselines of CONTRACT §4 and the paper's stitching, solve and audit.

Here are the solve functions of ``ballistic``, ``pp``, ``learned``, ``ls1/3/5`` and the
``us_*`` methods, the audit of a stitched result and their table :data:`METHODS`. The method
type is in :mod:`compare.method_base`; the joint methods and the registry in :mod:`compare.methods`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from compare.method_base import (
    HORIZON_STEPS,
    Audit,
    Method,
    Prepared,
    Solution,
    SolveFunction,
    _trajectory_of,
)
from formulations.result import FEASIBILITY_TOL
from us_core import full_path, stitch
from us_core.geometry import project
from us_core.tracking import retime, speed_profile

__all__ = ["METHODS"]


def _ballistic(state: Prepared) -> Solution:
    dist = speed_profile(state.speed, state.acceleration, state.times).distance
    u = np.array([math.cos(state.heading), math.sin(state.heading)])
    return Solution(None, trajectory=state.position + dist[:, None] * u)


def _pp(state: Prepared) -> Solution:
    return Solution(np.asarray(state.goal.points))


def _learned(state: Prepared) -> Solution:
    return Solution(np.asarray(_trajectory_of(state).means))


def _ls(seconds: float) -> SolveFunction:
    def solve(state: Prepared) -> Solution:
        means = np.asarray(_trajectory_of(state).means)
        last = min(int(math.floor(seconds / state.dt + 1e-9)), means.shape[0])
        return Solution(full_path(means[:last], state.goal, state.params), extra={"T": last})

    return solve


def _stitched(state: Prepared, method: str) -> Solution:
    res = stitch(
        _trajectory_of(state), state.goal, shape=state.shape, params=state.params, method=method
    )
    return Solution(
        np.asarray(res.path),
        objective=float(np.sum(res.objective)),
        iterations=int(res.iterations),
        result=res,
        extra={"T": int(res.breakaway)},
    )


def _us(method: str) -> SolveFunction:
    def solve(state: Prepared) -> Solution:
        return _stitched(state, method)

    return solve


def _us_timed(state: Prepared) -> Solution:
    """US exact, its prefix y_t placed at t·dt (beyond the prefix, along the stitched path).

    With a prefix shorter than 6 s (H < 60) the trajectory goes on along the stitched path
    from y_H at the prefix's last speed ‖y_H − y_{H−1}‖/dt (from the current position for
    H = 1), so the timed prefix is all the model's and the rest is its speed carried on.
    """
    sol = _stitched(state, "exact")
    prefix = np.asarray(sol.result.prefix)
    h = prefix.shape[0]
    traj = prefix[:HORIZON_STEPS]
    if h < HORIZON_STEPS:
        before = prefix[-2] if h > 1 else state.position
        speed = float(np.hypot(*(prefix[-1] - before))) / state.dt
        tail = np.asarray(sol.path)[h - 1 :]
        more = retime(
            tail, speed, 0.0, times=state.times[: HORIZON_STEPS - h], v_max=max(speed, 15.0)
        )
        traj = np.vstack((prefix, more))
    return Solution(
        sol.path, sol.objective, sol.status, sol.iterations, traj, sol.result, dict(sol.extra)
    )


def _audit_us(state: Prepared, result: Any) -> Audit:
    """The largest distance [m] of the goal points g_t from the goal path (0 up to rounding)."""
    g = np.asarray(result.goal_points, dtype=np.float64)
    if not np.isfinite(g).all() or not np.isfinite(np.asarray(result.prefix)).all():
        return Audit(math.nan, {"finite": math.nan})
    worst = float(project(state.goal, g).distances.max())
    return Audit(worst, {} if worst <= FEASIBILITY_TOL else {"goal_points": worst})


#: The built-in methods (the joint methods are added by :func:`registry` when they can run).
METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method(
            "ballistic",
            "current state along its heading",
            _ballistic,
            tracking="none",
            uses_modes=False,
        ),
        Method("pp", "pure pursuit on the goal", _pp, uses_modes=False),
        Method("learned", "learned means, retimed", _learned, tracking="retime"),
        Method("ls1", "LS(1): 1 s of means, then the goal", _ls(1.0)),
        Method("ls3", "LS(3): 3 s of means, then the goal", _ls(3.0)),
        Method("ls5", "LS(5): 5 s of means, then the goal", _ls(5.0)),
        Method(
            "us_alternating",
            "US, alternating (the paper's)",
            _us("alternating"),
            has_objective=True,
            audit_function=_audit_us,
        ),
        Method(
            "us_exact",
            "US, exact per-waypoint optimum",
            _us("exact"),
            has_objective=True,
            audit_function=_audit_us,
        ),
        Method(
            "us_exact_timed",
            "US exact, its prefix y_t taken at t·dt (not tracked)",
            _us_timed,
            tracking="none",
            has_objective=True,
            audit_function=_audit_us,
        ),
    )
}
