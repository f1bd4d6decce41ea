"""Back-end ``global``: the goal assignment as binary variables, solved to global optimality.

For each waypoint t a window W_t of candidate segments (``window`` segments either side of the
heuristic's assignment, or all segments with ``window=None``) gets binaries z_tk with
Σ_k z_tk = 1 and continuous w_tk with 0 ≤ w_tk ≤ z_tk, and

    g_t = Σ_{k∈W_t} (z_tk·a_k + w_tk·(b_k − a_k)),

the convex-hull (perspective) formulation of "g_t lies on one of the segments": with z_tk = 1,
w_tk = τ_t. J is then a convex quadratic in (y, z, w): a mixed-integer QP, solved by SCIP
through cvxpy (branch and bound with a proven lower bound). The chosen assignment is then
re-solved exactly as a QP (:mod:`formulations.cvxpy_`, Clarabel), so the returned J is as
accurate as the heuristics' and never above the heuristic's.

The heuristic is the ``cvxpy`` back-end's reassignment loop on the same problem (plug-ins
included; or a :class:`~formulations.JointResult` given as ``heuristic=``). ``extras`` carries
``heuristic_objective``, SCIP's ``lower_bound`` (on J plus any plug-in costs), the
**certified gap** of the heuristic ``gap = (J_heuristic − lower_bound) / J_heuristic`` and
``optimality_gap`` (J_heuristic − J) / J, with plug-in costs added to both J's.
The certificate holds over the candidate windows (over every assignment with
``window=None``) and to SCIP's tolerances. For small problems: the MIQP grows with H·|W|
binaries (BENCHMARKS.md gives its times).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import cvxpy as cp
import numpy as np
from numpy.typing import NDArray

from formulations import build, cvxpy_, reassign
from formulations import options as opt
from formulations.problem import JointProblem
from formulations.result import JointResult, Status, audited
from us_core import InputError
from us_core.validation import check_integer, check_positive

__all__ = ["OPTIONS", "candidate_windows", "solve"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def _window(name: str, value: Any) -> int | None:
    if value is None:
        return None
    return check_integer(name, value, low=0)


def _heuristic(name: str, value: Any) -> JointResult | None:
    if value is not None and not isinstance(value, JointResult):
        raise InputError(name, f"must be a JointResult or None, got {type(value).__name__}")
    return value


OPTIONS: dict[str, opt.Option] = {
    "window": opt.Option(5, _window, "candidate segments either side (None: all segments)"),
    "time_limit": opt.Option(60.0, check_positive, "SCIP time limit [s]"),
    "mip_gap": opt.Option(1e-9, check_positive, "SCIP relative gap to stop at"),
    "feastol": opt.Option(1e-6, check_positive, "SCIP feasibility tolerance (its default)"),
    "heuristic": opt.Option(None, _heuristic, "a JointResult to certify (default: cvxpy's)"),
}

_SCIP_STATUS = {
    "optimal": Status.OPTIMAL,
    "gaplimit": Status.OPTIMAL,
    "timelimit": Status.TIME_LIMIT,
    "nodelimit": Status.MAX_ITERATIONS,
    "totalnodelimit": Status.MAX_ITERATIONS,
    "infeasible": Status.INFEASIBLE,
}


def candidate_windows(segments: IntArray, num_segments: int, half: int | None) -> IntArray:
    """Candidate segments (H, W) per waypoint: ``half`` either side, shifted into 0..K−1."""
    k = num_segments
    if half is None or 2 * half + 1 >= k:
        return np.tile(np.arange(k, dtype=np.int64), (segments.shape[0], 1))
    width = 2 * half + 1
    first = np.clip(segments - half, 0, k - width)
    return (first[:, None] + np.arange(width)[None, :]).astype(np.int64)


def _miqp(problem: JointProblem, windows: IntArray) -> tuple[cp.Problem, cp.Variable]:
    h, width = windows.shape
    goal = problem.goal
    a = goal.starts[windows] - problem.origin  # (H, W, 2)
    d = goal.vectors[windows]
    y = cp.Variable((h, 2), name="y")
    z = cp.Variable((h, width), boolean=True, name="z")
    w = cp.Variable((h, width), name="w")
    gx = cp.sum(cp.multiply(z, a[..., 0]) + cp.multiply(w, d[..., 0]), axis=1)
    gy = cp.sum(cp.multiply(z, a[..., 1]) + cp.multiply(w, d[..., 1]), axis=1)
    fac = build.precision_factors(problem.precisions)
    c = np.einsum("tij,tj->ti", fac, problem.means)
    cost = cp.sum_squares(
        cp.multiply(fac[:, 0, 0], y[:, 0]) + cp.multiply(fac[:, 0, 1], y[:, 1]) - c[:, 0]
    )
    cost += cp.sum_squares(cp.multiply(fac[:, 1, 1], y[:, 1]) - c[:, 1])
    s = np.sqrt(problem.lambdas)
    cost += cp.sum_squares(cp.multiply(s, y[:, 0] - gx)) + cp.sum_squares(
        cp.multiply(s, y[:, 1] - gy)
    )
    sw = math.sqrt(problem.smoothness)
    if sw > 0:
        chain = y if problem.anchor_local is None else cp.vstack([problem.anchor_local[None, :], y])
        if chain.shape[0] >= 3:
            cost += sw**2 * cp.sum_squares(chain[:-2] - 2 * chain[1:-1] + chain[2:])
    constraints = [cp.sum(z, axis=1) == 1, w >= 0, w <= z]
    g_local = cp.hstack([cp.reshape(gx, (h, 1), order="C"), cp.reshape(gy, (h, 1), order="C")])
    ctx = cvxpy_.problem_context(problem, y, g_local, None)
    plug_constraints, plug_costs = cvxpy_.apply_plugins(problem.plugins, ctx, problem.origin)
    extra = cp.sum(cp.hstack(plug_costs)) if plug_costs else 0.0
    miqp = cp.Problem(cp.Minimize(cost + extra), constraints + plug_constraints)
    if not miqp.is_dcp():
        raise InputError("plugins", "the plug-ins make the problem non-convex (not DCP)")
    return miqp, z


def solve(problem: JointProblem, options: dict[str, Any]) -> JointResult:
    """Heuristic, MIQP over the candidate windows, exact re-solve of the chosen assignment."""
    start = time.perf_counter()
    heuristic = options["heuristic"]
    if heuristic is None:
        heuristic = cvxpy_.solve(
            problem, {"solver": "CLARABEL", "max_rounds": options["max_rounds"]}
        )
    elif heuristic.prefix.shape != (problem.horizon, 2):
        raise InputError(
            "heuristic", f"has horizon {heuristic.prefix.shape[0]}, expected {problem.horizon}"
        )
    base = heuristic.segments if heuristic.status.has_solution else problem.start.segments
    windows = candidate_windows(base, problem.goal.num_segments, options["window"])
    miqp, z = _miqp(problem, windows)
    setup_time = time.perf_counter() - start
    t0 = time.perf_counter()
    scip_params = {
        "limits/gap": options["mip_gap"],
        "limits/time": options["time_limit"],
        "numerics/feastol": options["feastol"],
    }
    try:
        miqp.solve(solver=cp.SCIP, scip_params=scip_params)
        stats = miqp.solver_stats.extra_stats if miqp.solver_stats is not None else None
        model = stats.get("model") if isinstance(stats, dict) else None
        raw = str(model.getStatus()) if model is not None else str(miqp.status)
    except cp.error.SolverError as e:
        model, raw = None, f"solver error: {e}"
    miqp_time = time.perf_counter() - t0
    status = _SCIP_STATUS.get(raw, Status.SOLVER_ERROR)
    info: dict[str, Any] = {
        "heuristic_objective": heuristic.objective,
        "heuristic_status": heuristic.status.value,
        "window": options["window"],
        "candidates": int(windows.shape[1]),
        "scip_status": raw,
        "miqp_time": miqp_time,
        "heuristic_time": heuristic.setup_time + heuristic.solve_time,
    }
    if model is None or z.value is None or not status.has_solution:
        if status.has_solution:
            status = Status.SOLVER_ERROR
        outcome = reassign.LoopOutcome.failed(
            status,
            base,
            rounds=1,
            solver_iterations=0,
            solve_time=miqp_time,
            message=f"SCIP: {raw}",
        )
        return reassign.finish(problem, outcome, "global", setup_time, info)
    # SCIP's bound refers to its own (shifted) objective; the difference to its incumbent does
    # not, so the lower bound on J is cvxpy's value minus SCIP's absolute gap.
    abs_gap = max(0.0, float(model.getPrimalbound() - model.getDualbound()))
    miqp_value = float(miqp.value)
    lower = miqp_value - abs_gap
    chosen = windows[np.arange(problem.horizon), np.argmax(z.value, axis=1)]
    # The exact re-solve of the chosen assignment (one round: the certificate is for it).
    exact = cvxpy_.solve(problem, {"solver": "CLARABEL", "max_rounds": 1}, segments=chosen)
    if exact.status is Status.MAX_ITERATIONS:
        # One round by design: the assignment "changes" only through ties at vertices.
        exact = replace(exact, status=Status.OPTIMAL)

    def total(res: JointResult) -> float:
        return res.objective + float(res.extras.get("plugin_cost", 0.0))

    final = exact
    if heuristic.status.has_solution and (
        not exact.status.has_solution or total(heuristic) <= total(exact)
    ):
        final = heuristic  # the heuristic's assignment is optimal (to SCIP's tolerance)
    total_j = total(final)
    h_total = total(heuristic)
    info.update(
        {
            "miqp_objective": miqp_value,
            "lower_bound": lower,
            "gap": (h_total - lower) / max(abs(h_total), 1e-300),
            "optimality_gap": (h_total - total_j) / max(abs(total_j), 1e-300),
            "nodes": int(model.getNNodes()),
            "scip_time": float(model.getSolvingTime()),
        }
    )
    extras = {**final.extras, **info}
    message = f"SCIP: {raw}; certified gap of the heuristic {info['gap']:.3g}"
    return audited(
        replace(
            final,
            status=status if final.status is Status.OPTIMAL else final.status,
            backend="global",
            iterations=1,
            solver_iterations=int(model.getNNodes()),
            setup_time=setup_time,
            solve_time=miqp_time + exact.solve_time,
            message=message,
            extras=extras,
        )
    )
