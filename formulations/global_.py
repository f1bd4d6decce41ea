"""Back-end ``global``: the joint program's optimum over the goal assignment, with a certificate.

The result is the best J found, never above the heuristic's, with a :class:`Certificate`
(``result.certificate``): a proven lower bound on J over a candidate set of assignments, its
gap ``(J − lower_bound) / J``, the nodes and the time. ``window=None`` (the default) certifies
over every segment of every waypoint ("all segments", the only certificate called global);
``window=k`` over the k segments either side of the heuristic's assignment ("window ±k").
The status is ``OPTIMAL`` when the certificate is proven and its gap is at most ``rtol`` (or,
by branch and bound, J − lower_bound at most :data:`formulations.branch_bound.ATOL`, for J ≈ 0);
``TIME_LIMIT`` or ``MAX_ITERATIONS`` (a node limit) when the search stopped first (the arrays
are then the best feasible point found and the certificate the bound proven so far);
``OPTIMAL_INACCURATE`` when a claimed bound failed its check (above a feasible J: it proves
nothing and is reported as such).

Two solvers (option ``solver``):

- ``"bnb"``: branch and bound over the assignment with closed-form bounds
  (:mod:`formulations.branch_bound`: the tangent plane of the smoothness makes J separable,
  each waypoint's part is the exact per-waypoint problem, or under monotone progress an exact
  dynamic program), started from the ``osqp`` heuristic. No solver tolerance enters its bound.
  With w_smooth = 0 the bound is exact at once: the certificate of the exact per-waypoint
  optimum, or under monotone progress of the exact monotone optimum
  (:func:`formulations.monotone.solve_monotone`).
- ``"scip"``: the assignment as binary variables (an MIQP through cvxpy and SCIP), an
  independent check on small problems and the solver for plug-ins. For each waypoint the
  candidate segments get binaries z_tk with Σ_k z_tk = 1 and w_tk with 0 ≤ w_tk ≤ z_tk, and
  g_t = Σ_k (z_tk·a_k + w_tk·(b_k − a_k)) (the convex-hull formulation of "g_t on one of the
  segments"); under monotone progress σ(g_t) = Σ_k (z_tk·σ_k + w_tk·L_k) is non-decreasing.
  Every squared term carries its weight inside the square (the cone t ≥ ‖x‖² then has the
  scale of its share of J: with a weight outside, SCIP's feasibility tolerance on the cone is
  multiplied by it and its bound can land above the optimum), and the objective is divided by
  the heuristic's J. SCIP runs in a child process (``python -m formulations.global_``): a crash
  of the native library ends that process and comes back as ``SOLVER_ERROR``, never reaching
  the caller's. Its lower bound is checked against the J of the re-solved assignment
  (:func:`formulations.result.check_certificate`).

``"auto"`` (the default) takes ``"bnb"`` without plug-ins and ``"scip"`` with them. Branch and bound
needs osqp only (the registry's requirement); ``"scip"`` needs cvxpy and pyscipopt
(:data:`SCIP_REQUIRES`), and without them raises ``BackendUnavailableError`` naming them. Both stop
at ``time_limit`` or ``node_limit`` (reported in the certificate and the status), so the outcome
depends on the wall clock only when the time limit is what stops them. ``extras`` keeps the figures
of the heuristic: ``heuristic_objective``, ``gap`` (the certified gap of the heuristic, (J_heuristic
− lower_bound) / J_heuristic) and ``optimality_gap`` ((J_heuristic − J) / J), and ``lower_bound``
(the certificate's), all with plug-in costs added to the J's.

Examples
--------
>>> import numpy as np
>>> from us_core import GaussianTrajectory, GoalPath
>>> from formulations import solve_joint
>>> t = np.arange(1, 31) * 0.1
>>> traj = GaussianTrajectory(np.c_[8 * t, 0.3 * t**2], np.tile(np.eye(2), (30, 1, 1)))
>>> goal = GoalPath([[0, 0], [10, 0], [14, 3], [30, 3]])
>>> res = solve_joint(traj, goal, smoothness=1.0, backend="global")
>>> res.status.name, res.certificate.candidate_set, res.certificate.is_global
('OPTIMAL', 'all segments', True)
>>> bool(res.certificate.gap <= 1e-8)
True
"""

from __future__ import annotations

import math
import os
import pickle
import signal
import subprocess
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formulations import branch_bound as bb
from formulations import options as opt
from formulations import reassign, registry
from formulations.problem import JointProblem
from formulations.result import (
    GLOBAL,
    Certificate,
    JointResult,
    Status,
    audited,
    check_certificate,
)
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
    "solver": opt.Option(
        "auto", opt.one_of("auto", "bnb", "scip"), "branch and bound, SCIP, or auto"
    ),
    "window": opt.Option(None, _window, "candidate segments either side (None: all segments)"),
    "rtol": opt.Option(1e-8, check_positive, "relative gap at which the search stops"),
    "time_limit": opt.Option(60.0, check_positive, "time limit of the search [s]"),
    "node_limit": opt.Option(100_000, opt.integer(1), "node limit of the search"),
    "feastol": opt.Option(1e-6, check_positive, "SCIP feasibility tolerance (its default)"),
    "ascent": opt.Option(0, opt.integer(0), "tangent-point steps per branch-and-bound node"),
    "heuristic": opt.Option(None, _heuristic, "a JointResult to certify (default: computed)"),
}

_SCIP_STATUS = {
    "optimal": Status.OPTIMAL,
    "gaplimit": Status.OPTIMAL,
    "timelimit": Status.TIME_LIMIT,
    "nodelimit": Status.MAX_ITERATIONS,
    "totalnodelimit": Status.MAX_ITERATIONS,
    "infeasible": Status.INFEASIBLE,
}

# A bound above a feasible J by more than this (relative to max(1, J)) is no certificate. The
# branch-and-bound bound is a closed form lowered by its rounding allowance; SCIP's holds to
# its feasibility tolerance, scaled by the objective's normalisation.
_BNB_CHECK = 1e-9
# The child process's command; tests point it at a process that crashes.
_WORKER = (sys.executable, "-m", "formulations.global_")


def candidate_windows(segments: IntArray, num_segments: int, half: int | None) -> IntArray:
    """Candidate segments (H, W) per waypoint: ``half`` either side, shifted into 0..K−1."""
    k = num_segments
    if half is None or 2 * half + 1 >= k:
        return np.tile(np.arange(k, dtype=np.int64), (segments.shape[0], 1))
    width = 2 * half + 1
    first = np.clip(segments - half, 0, k - width)
    return (first[:, None] + np.arange(width)[None, :]).astype(np.int64)


def _candidate_set(half: int | None, num_segments: int) -> str:
    if half is None or 2 * half + 1 >= num_segments:
        return GLOBAL
    return f"window ±{half}"


def _total(res: JointResult) -> float:
    """J plus the plug-in costs."""
    return res.objective + float(res.extras.get("plugin_cost", 0.0))


def _order_ok(problem: JointProblem, res: JointResult) -> bool:
    """A heuristic result usable as a start: a solution, monotone where the problem is."""
    if not res.status.has_solution:
        return False
    return not problem.monotone or res.residuals().order <= 1e-9


def _heuristic_result(problem: JointProblem, options: dict[str, Any], solver: str) -> JointResult:
    given = options["heuristic"]
    if given is not None:
        if given.prefix.shape != (problem.horizon, 2):
            raise InputError(
                "heuristic", f"has horizon {given.prefix.shape[0]}, expected {problem.horizon}"
            )
        return given
    rounds = {"max_rounds": options["max_rounds"]}
    if solver == "bnb":
        try:
            from formulations import osqp_
        except ImportError:  # osqp missing (the registry requires it): cvxpy's heuristic
            pass
        else:
            return osqp_.solve(problem, opt.parse("osqp", rounds, osqp_.OPTIONS))
    from formulations import cvxpy_

    return cvxpy_.solve(problem, {"solver": "CLARABEL", **rounds})


def solve(problem: JointProblem, options: dict[str, Any]) -> JointResult:
    """The heuristic, then branch and bound or SCIP over the candidate set (module docstring)."""
    start = time.perf_counter()
    if problem.turn_radius is not None:
        raise InputError("turn_radius", "the global back-end does not handle a turn radius")
    solver = options["solver"]
    if solver == "auto":
        solver = "scip" if problem.plugins else "bnb"
    if solver == "bnb" and problem.plugins:
        raise InputError(
            "plugins", "branch and bound takes no plug-ins; use solver='scip' (or 'auto')"
        )
    if solver == "scip":
        _check_scip(problem)
    heuristic = _heuristic_result(problem, options, solver)
    if solver == "scip":
        return _solve_scip(problem, options, heuristic, start)
    return _solve_bnb(problem, options, heuristic, start)


#: The packages of ``solver="scip"`` (the registry's ``requires`` are those of the default path,
#: branch and bound, whose heuristic is ``osqp``'s).
SCIP_REQUIRES = ("cvxpy", "pyscipopt")


def _check_scip(problem: JointProblem) -> None:
    """A clear error naming the missing packages when SCIP is asked for and not installed."""
    missing = [p for p in SCIP_REQUIRES if not registry._package_available(p)]
    if missing:
        why = "plug-ins need solver 'scip'" if problem.plugins else "solver 'scip'"
        raise registry.BackendUnavailableError(
            "global",
            f"{why}: package {', '.join(missing)} not installed (pip install "
            f"{' '.join(missing)}); solver 'bnb' (the default without plug-ins) needs neither",
            registry.available_backends(),
        )


# -- branch and bound -----------------------------------------------------------------------------


def _usable(chain: bb.Chain, res: JointResult) -> bool:
    """An assignment branch and bound can start from (it re-solves it exactly, in order)."""
    if not res.status.has_solution:
        return False
    seg = res.segments
    if not chain.monotone:
        return True
    return bool((np.diff(seg) >= 0).all() and seg[0] >= chain.first_segment)


def _starts(problem: JointProblem, chain: bb.Chain, heuristic: JointResult) -> list[bb.Local]:
    """Feasible starting points: the heuristic's (re-solved exactly) and a w = 0 optimum.

    The w = 0 optimum is the exact monotone one under monotone progress, else the exact
    per-waypoint one (when the heuristic has no solution, or w = 0).
    """
    out: list[bb.Local] = []
    if _usable(chain, heuristic):
        out.append(bb.local_search(chain, heuristic.segments, heuristic.taus))
    if problem.monotone:
        from formulations.monotone import solve_monotone

        flat = solve_monotone(replace(problem, smoothness=0.0, turn_radius=None, plugins=()))
        out.append(bb.local_search(chain, flat.segments, flat.taus))
    elif not out or problem.smoothness == 0.0:
        first = problem.start
        out.append(bb.local_search(chain, first.segments, first.taus))
    return out


def _solve_bnb(
    problem: JointProblem, options: dict[str, Any], heuristic: JointResult, start: float
) -> JointResult:
    chain = bb.Chain.of(problem)
    starts = _starts(problem, chain, heuristic)
    incumbent = min(starts, key=lambda s: s.objective)
    half = options["window"]
    base = heuristic.segments if _usable(chain, heuristic) else incumbent.segments
    root = chain.root(base, half)
    if not chain.allows(*root, incumbent.segments):
        # The window is around the heuristic's assignment, which is then inside it.
        inside = [s for s in starts if chain.allows(*root, s.segments)]
        incumbent = min(inside, key=lambda s: s.objective) if inside else incumbent
    setup_time = time.perf_counter() - start
    out = bb.branch_and_bound(
        chain,
        incumbent,
        root=root,
        rtol=options["rtol"],
        node_limit=options["node_limit"],
        time_limit=options["time_limit"],
        ascent=options["ascent"],
    )
    if problem.smoothness == 0.0:
        method = "monotone dp" if problem.monotone else "per-waypoint exact"
    else:
        method = "branch and bound"
    best = out.best
    stop = {"closed": "", "node limit": "node limit", "time limit": "time limit"}[out.stop]
    cert = check_certificate(
        out.lower_bound,
        best.objective,
        candidate_set=_candidate_set(half, chain.num_segments),
        nodes=out.nodes,
        time=out.time,
        method=method,
        tolerance=_BNB_CHECK,
        message=f"stopped at the {stop}" if stop else "",
    )
    if not cert.proven:
        status, note = Status.OPTIMAL_INACCURATE, cert.message
    elif cert.closes(options["rtol"]):
        status, note = Status.OPTIMAL, "certified"
    elif cert.closes(options["rtol"], bb.ATOL):
        diff = cert.objective - cert.lower_bound
        status, note = Status.OPTIMAL, f"certified to J − L = {diff:.2g} ≤ {bb.ATOL:g} absolute"
    elif out.stop == "time limit":
        status, note = Status.TIME_LIMIT, "stopped at the time limit"
    elif out.stop == "node limit":
        status, note = Status.MAX_ITERATIONS, "stopped at the node limit"
    else:
        status, note = Status.OPTIMAL_INACCURATE, "the bound stalled above rtol"
    message = f"{method}: {note}; {out.nodes} node(s), gap {cert.gap:.3g} over {cert.candidate_set}"
    last = reassign.Round(
        status, best.prefix, best.taus, out.nodes, out.time, message, reported=best.objective
    )
    outcome = reassign.LoopOutcome(
        status,
        best.segments,
        best.taus,
        best.prefix,
        best.objective,
        (best.objective,),
        1,
        out.nodes,
        out.time,
        message,
        True,
        last,
    )
    info = _heuristic_info(heuristic, cert)
    info.update({"solver": "bnb", "root_bound": out.root_bound, "stop": out.stop})
    res = reassign.finish(problem, outcome, "global", setup_time, info)
    return replace(res, certificate=cert, iterations=1, solver_iterations=out.nodes)


def _heuristic_info(heuristic: JointResult, cert: Certificate) -> dict[str, Any]:
    h_total = _total(heuristic) if heuristic.status.has_solution else math.nan
    return {
        "heuristic_objective": h_total,
        "heuristic_status": heuristic.status.value,
        "lower_bound": cert.lower_bound,
        "gap": (h_total - cert.lower_bound) / max(abs(h_total), 1e-300),
        "optimality_gap": (h_total - cert.objective) / max(abs(cert.objective), 1e-300),
        "candidate_set": cert.candidate_set,
    }


# -- SCIP ---------------------------------------------------------------------------------------


def _miqp(
    problem: JointProblem, windows: IntArray, scale: float, *, relaxed: bool = False
) -> tuple[Any, Any]:
    """The MIQP over the candidate windows, its objective divided by ``scale``, and z.

    ``relaxed`` makes z continuous in [0, 1]: the continuous relaxation, every assignment at
    once.
    """
    import cvxpy as cp

    from formulations import build, cvxpy_

    h, width = windows.shape
    goal = problem.goal
    a = goal.starts[windows] - problem.origin  # (H, W, 2)
    d = goal.vectors[windows]
    y = cp.Variable((h, 2), name="y")
    z = cp.Variable((h, width), boolean=not relaxed, name="z")
    w = cp.Variable((h, width), name="w")
    gx = cp.sum(cp.multiply(z, a[..., 0]) + cp.multiply(w, d[..., 0]), axis=1)
    gy = cp.sum(cp.multiply(z, a[..., 1]) + cp.multiply(w, d[..., 1]), axis=1)
    root = 1.0 / math.sqrt(scale)
    fac = build.precision_factors(problem.precisions) * root
    c = np.einsum("tij,tj->ti", fac, problem.means)
    cost = cp.sum_squares(
        cp.multiply(fac[:, 0, 0], y[:, 0]) + cp.multiply(fac[:, 0, 1], y[:, 1]) - c[:, 0]
    )
    cost += cp.sum_squares(cp.multiply(fac[:, 1, 1], y[:, 1]) - c[:, 1])
    s = np.sqrt(problem.lambdas) * root
    cost += cp.sum_squares(cp.multiply(s, y[:, 0] - gx)) + cp.sum_squares(
        cp.multiply(s, y[:, 1] - gy)
    )
    sw = math.sqrt(problem.smoothness) * root
    if sw > 0:
        chain = y if problem.anchor_local is None else cp.vstack([problem.anchor_local[None, :], y])
        if chain.shape[0] >= 3:
            cost += cp.sum_squares(sw * (chain[:-2] - 2 * chain[1:-1] + chain[2:]))
    constraints = [cp.sum(z, axis=1) == 1, w >= 0, w <= z]
    if relaxed:
        constraints.append(z <= 1)
    if problem.monotone:
        arcs = goal.arcs[windows]
        lengths = goal.lengths[windows]
        sigma = cp.sum(cp.multiply(z, arcs) + cp.multiply(w, lengths), axis=1)
        if h >= 2:
            constraints.append(sigma[1:] >= sigma[:-1])
        if problem.anchor is not None:
            from us_core.geometry import project

            constraints.append(sigma[0] >= float(project(goal, problem.anchor).arcs[0]))
    g_local = cp.hstack([cp.reshape(gx, (h, 1), order="C"), cp.reshape(gy, (h, 1), order="C")])
    ctx = cvxpy_.problem_context(problem, y, g_local, None)
    plug_constraints, plug_costs = cvxpy_.apply_plugins(problem.plugins, ctx, problem.origin)
    extra = cp.sum(cp.hstack(plug_costs)) if plug_costs else 0.0
    miqp = cp.Problem(cp.Minimize(cost + extra / scale), constraints + plug_constraints)
    if not miqp.is_dcp():
        raise InputError("plugins", "the plug-ins make the problem non-convex (not DCP)")
    return miqp, z


def _run_worker(payload: dict[str, Any], wall: float) -> dict[str, Any]:
    """Run SCIP on cvxpy's problem data in a child process; its crash is reported, not raised."""
    env = dict(os.environ)
    package_root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join(
        [package_root] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    )
    data = pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)
    try:
        proc = subprocess.run(
            list(_WORKER), input=data, capture_output=True, timeout=wall, env=env, check=False
        )
    except subprocess.TimeoutExpired:
        return {
            "error": f"SCIP's process did not stop at its time limit (killed after {wall:.0f} s)"
        }
    if proc.returncode != 0:
        code = proc.returncode
        how = f"exit code {code}"
        if code < 0:
            try:
                how = f"signal {-code} ({signal.Signals(-code).name})"
            except ValueError:
                how = f"signal {-code}"
        tail = proc.stderr.decode(errors="replace").strip().splitlines()[-3:]
        return {"error": f"SCIP's process ended with {how}: {' | '.join(tail)}".rstrip(": ")}
    try:
        out: dict[str, Any] = pickle.loads(proc.stdout)
    except Exception as e:  # a truncated or foreign output is the worker's failure
        return {"error": f"SCIP's process returned no result ({type(e).__name__})"}
    return out


def _worker_main() -> None:
    """The child process: read cvxpy's SCIP data from stdin, solve, write the figures out."""
    out_stream = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # anything SCIP prints goes to stderr, the result alone to stdout
    payload = pickle.loads(sys.stdin.buffer.read())
    from cvxpy.reductions.solvers.conic_solvers.scip_conif import SCIP

    solution: Any = SCIP().solve_via_data(payload["data"], False, False, payload["options"])
    model = solution["model"]
    result = {
        "status": str(model.getStatus()),
        "primal": solution.get("primal"),
        "primal_bound": float(model.getPrimalbound()),
        "dual_bound": float(model.getDualbound()),
        "nodes": int(model.getNNodes()),
        "scip_time": float(model.getSolvingTime()),
        "has_solution": max(model.getNSols(), model.getNCountedSols()) > 0,
    }
    out_stream.write(pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))
    out_stream.flush()


def _solve_scip(
    problem: JointProblem, options: dict[str, Any], heuristic: JointResult, start: float
) -> JointResult:
    import cvxpy as cp
    from cvxpy import settings as cvxpy_settings

    half = options["window"]
    good = _order_ok(problem, heuristic)
    base = heuristic.segments if good else problem.start.segments
    windows = candidate_windows(base, problem.goal.num_segments, half)
    candidate_set = _candidate_set(half, problem.goal.num_segments)
    scale = max(_total(heuristic), 1e-6) if good else 1.0
    miqp, z = _miqp(problem, windows, scale)
    data, chain, inverse = miqp.get_problem_data(cp.SCIP)
    offset = float(inverse[-1][cvxpy_settings.OFFSET])
    setup_time = time.perf_counter() - start
    info: dict[str, Any] = {
        "solver": "scip",
        "heuristic_objective": _total(heuristic) if heuristic.status.has_solution else math.nan,
        "heuristic_status": heuristic.status.value,
        "window": half,
        "candidates": int(windows.shape[1]),
        "candidate_set": candidate_set,
    }
    t0 = time.perf_counter()
    if heuristic.status is Status.INFEASIBLE:
        relaxed = _relaxed_status(_miqp(problem, windows, scale, relaxed=True)[0])
        if relaxed in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            message = (
                "infeasible: the continuous relaxation (every assignment at once) is "
                f"infeasible (Clarabel: {relaxed}), so is every assignment"
            )
            return _failed(problem, Status.INFEASIBLE, base, t0, setup_time, message, info)
    params = {
        "limits/gap": options["rtol"],
        "limits/time": options["time_limit"],
        "limits/nodes": options["node_limit"],
        "numerics/feastol": options["feastol"],
    }
    send = {k: v for k, v in data.items() if k != "param_prob"}
    got = _run_worker(
        {"data": send, "options": {"scip_params": params}}, options["time_limit"] + 60.0
    )
    miqp_time = time.perf_counter() - t0
    if "error" in got:
        return _failed(problem, Status.SOLVER_ERROR, base, t0, setup_time, got["error"], info)
    raw = got["status"]
    status = _SCIP_STATUS.get(raw, Status.SOLVER_ERROR)
    info.update({"scip_status": raw, "nodes": got["nodes"], "scip_time": got["scip_time"]})
    if not got["has_solution"] or got["primal"] is None or not status.has_solution:
        if status.has_solution:
            status = Status.SOLVER_ERROR
        message = f"SCIP: {raw} without a feasible point; the heuristic: {heuristic.message}"
        return _failed(problem, status, base, t0, setup_time, message, info)
    solution = {
        "status": cp.OPTIMAL_INACCURATE if raw != "optimal" else cp.OPTIMAL,
        "primal": np.asarray(got["primal"]),
        "value": got["primal_bound"],
        cvxpy_settings.SOLVE_TIME: got["scip_time"],
        cvxpy_settings.NUM_ITERS: 0,
    }
    with warnings.catch_warnings():
        # cvxpy warns of an inaccurate solution at SCIP's limits; the status says it here.
        warnings.simplefilter("ignore", UserWarning)
        miqp.unpack_results(solution, chain, inverse)
    # SCIP's objective is cᵀx of cvxpy's data; J = scale·(cᵀx + offset). Its dual bound holds
    # over the candidate set (to its tolerances), so scale·(dual + offset) bounds J from below.
    lower = scale * (got["dual_bound"] + offset)
    chosen = windows[np.arange(problem.horizon), np.argmax(z.value, axis=1)]
    exact = _resolve(problem, chosen)
    final = exact
    if good and (not exact.status.has_solution or _total(heuristic) <= _total(exact)):
        final = heuristic  # the heuristic's assignment is as good (to SCIP's tolerance)
    total_j = _total(final)
    # SCIP's bound holds to its feasibility tolerance on the normalised cones.
    tolerance = 10.0 * options["feastol"] * max(1.0, scale) / max(1.0, abs(total_j))
    cert = check_certificate(
        lower,
        total_j,
        candidate_set=candidate_set,
        nodes=got["nodes"],
        time=miqp_time,
        method="scip",
        tolerance=max(tolerance, 10.0 * options["feastol"]),
        message=f"SCIP: {raw}",
    )
    if not cert.proven:
        status = Status.OPTIMAL_INACCURATE
    elif status is Status.OPTIMAL and not cert.closes(max(options["rtol"], cert.tolerance)):
        status = Status.OPTIMAL_INACCURATE
    info.update(_heuristic_info(heuristic, cert))
    info["miqp_objective"] = scale * (got["primal_bound"] + offset)
    extras = {**final.extras, **info}
    message = f"SCIP: {raw}; gap {cert.gap:.3g} over {candidate_set}"
    if not cert.proven:
        message = f"{message}; {cert.message}"
    return audited(
        replace(
            final,
            status=status if final.status.has_solution else final.status,
            backend="global",
            iterations=1,
            solver_iterations=got["nodes"],
            setup_time=setup_time,
            solve_time=miqp_time + exact.solve_time,
            message=message,
            extras=extras,
            certificate=cert,
        )
    )


def _resolve(problem: JointProblem, segments: IntArray) -> JointResult:
    """The exact re-solve of one assignment (one round: the certificate is for it)."""
    if problem.plugins:
        from formulations import cvxpy_

        exact = cvxpy_.solve(problem, {"solver": "CLARABEL", "max_rounds": 1}, segments=segments)
        if exact.status is Status.MAX_ITERATIONS:
            # One round by design: the assignment "changes" only through ties at vertices.
            exact = replace(exact, status=Status.OPTIMAL)
        return exact
    t0 = time.perf_counter()
    chain = bb.Chain.of(problem)
    local = bb.solve_assignment(chain, segments, np.full(problem.horizon, 0.5))
    last = reassign.Round(
        Status.OPTIMAL,
        local.prefix,
        local.taus,
        local.iterations,
        0.0,
        "",
        reported=local.objective,
    )
    outcome = reassign.LoopOutcome(
        Status.OPTIMAL,
        segments,
        local.taus,
        local.prefix,
        local.objective,
        (local.objective,),
        1,
        local.iterations,
        time.perf_counter() - t0,
        "the assignment re-solved exactly",
        True,
        last,
    )
    return reassign.finish(problem, outcome, "global", 0.0)


def _relaxed_status(relaxation: Any) -> str:
    """Clarabel's status on the continuous relaxation."""
    import cvxpy as cp

    try:
        relaxation.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as e:
        return f"solver error: {e}"
    return str(relaxation.status)


def _failed(
    problem: JointProblem,
    status: Status,
    segments: IntArray,
    t0: float,
    setup_time: float,
    message: str,
    info: dict[str, Any],
) -> JointResult:
    outcome = reassign.LoopOutcome.failed(
        status,
        segments,
        rounds=1,
        solver_iterations=0,
        solve_time=time.perf_counter() - t0,
        message=message,
    )
    return reassign.finish(problem, outcome, "global", setup_time, info)


if __name__ == "__main__":
    _worker_main()
