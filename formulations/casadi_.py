"""Back-end ``casadi``: the QP through ``qpsol`` (osqp plugin), the turn radius through IPOPT.

Both are compiled once per shape and thread into ``casadi.Function`` objects whose parameters
are the numeric data of :mod:`formulations.build` (P's nonzeros and q), so the program is the
same as the other back-ends' and a repeated solve is one call. A Function keeps solver memory
and ``stats()`` of its last call, so threads never share one (:mod:`formulations.caching`).

- **QP** (no turn radius): solved for the step δ = x − x_ref from the round's warm start (as
  :mod:`formulations.osqp_`), then polished exactly by :mod:`formulations.refine`.
- **Turn radius R** (hard): first the QP reassignment loop; then the NLP, started from that
  QP solution of the same frame (closer to the constrained optimum than the per-waypoint
  solution, so IPOPT needs fewer iterations and ends in a worse local optimum less often),
  again in reassignment rounds. The constraint is the check of :mod:`formulations.turning`
  written smoothly: the chain (y_0 where given, then y_1..y_H) is thinned as the check does at
  the QP solution, and the NLP keeps that thinning — every kept step ≥ 1.01·0.05 m, every
  dropped point within 0.99·0.05 m of its kept predecessor — so the check sees exactly the
  NLP's points. At each interior kept point, with steps a and b,
  ‖â − b̂‖² ≤ ((‖a‖ + ‖b‖)/(2R))², i.e. 2·sin(θ/2) ≤ mean step / R. The lower bound on the
  kept steps guards against vanishing steps: with the curvature form alone IPOPT may put
  waypoints on top of each other, a kink that form does not see. A result is ``OPTIMAL`` only
  if the measured curvature is ≤ 1/R within 1 %.
"""

from __future__ import annotations

import math
import time
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from formulations import build, reassign, turning
from formulations import options as opt
from formulations import refine as refine_
from formulations.caching import per_thread_cache
from formulations.problem import JointProblem
from formulations.result import TURN_RADIUS_TOL, JointResult, Status
from us_core.validation import check_positive

__all__ = ["OPTIONS", "nlp_function", "qp_function", "solve"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Options of this back-end (beside ``max_rounds``): the QP's, then the turn-radius NLP's.
OPTIONS: dict[str, opt.Option] = {
    **opt.OSQP_QP,
    "ipopt_tol": opt.Option(1e-8, check_positive, "IPOPT tolerance (turn-radius NLP)"),
    "ipopt_max_iter": opt.Option(500, opt.integer(1), "IPOPT iteration cap per NLP solve"),
    "nlp_rounds": opt.Option(100, opt.integer(1), "cap on NLP solve → reassign rounds"),
}

# Thinning kept by the NLP, with margins on both sides of the check's 0.05 m.
_KEEP_MARGIN = 1.01
_DROP_MARGIN = 0.99
# Smooths ‖a‖ = sqrt(a·a + ε²) so that no iterate divides by zero.
_EPS2 = 1e-12

_QP_STATUS = {
    "solved": Status.OPTIMAL,
    "solved inaccurate": Status.OPTIMAL_INACCURATE,
    "primal infeasible": Status.INFEASIBLE,
    "primal infeasible inaccurate": Status.INFEASIBLE,
    "maximum iterations reached": Status.MAX_ITERATIONS,
    "run time limit reached": Status.TIME_LIMIT,
}
_NLP_STATUS = {
    "Solve_Succeeded": Status.OPTIMAL,
    "Solved_To_Acceptable_Level": Status.OPTIMAL_INACCURATE,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Maximum_Iterations_Exceeded": Status.MAX_ITERATIONS,
    "Maximum_CpuTime_Exceeded": Status.TIME_LIMIT,
    "Maximum_WallTime_Exceeded": Status.TIME_LIMIT,
}


def _quadratic(pattern: build.Pattern, x: ca.SX, pdata: ca.SX, q: ca.SX) -> ca.SX:
    """½xᵀPx + qᵀx with P's upper triangle given by its nonzeros ``pdata``."""
    sparsity = ca.Sparsity(pattern.n, pattern.n, pattern.indptr.tolist(), pattern.indices.tolist())
    upper = ca.SX(sparsity, pdata)
    diag = ca.diag(upper)
    return ca.bilin(upper, x, x) - 0.5 * ca.dot(diag, x * x) + ca.dot(q, x)


@per_thread_cache(maxsize=16)
def qp_function(horizon: int, eps_abs: float, eps_rel: float, max_iter: int) -> ca.Function:
    """``qpsol`` (osqp plugin) for min ½δᵀPδ + qᵀδ, bounds on δ; p = [P nonzeros, q]."""
    pattern = build.pattern(horizon)
    n = pattern.n
    x = ca.SX.sym("x", n)
    pdata = ca.SX.sym("P", pattern.nnz)
    q = ca.SX.sym("q", n)
    f = _quadratic(pattern, x, pdata, q)
    settings: dict[str, Any] = {
        "osqp": {
            "eps_abs": eps_abs,
            "eps_rel": eps_rel,
            "max_iter": max_iter,
            "polish": False,
            "verbose": False,
        },
        "error_on_fail": False,
    }
    return ca.qpsol("joint_qp", "osqp", {"x": x, "p": ca.vertcat(pdata, q), "f": f}, settings)


def _chain_indices(
    kept: tuple[int, ...], chain_len: int
) -> tuple[list[tuple[int, int]], list[tuple[int, int]], list[tuple[int, int, int]]]:
    """Kept pairs, dropped (point, kept predecessor) pairs and kept triples of the chain."""
    keep_set = set(kept)
    pairs = list(zip(kept[:-1], kept[1:], strict=True))
    dropped = []
    last = kept[0]
    for i in range(chain_len):
        if i in keep_set:
            last = i
        else:
            dropped.append((i, last))
    triples = list(zip(kept[:-2], kept[1:-1], kept[2:], strict=True))
    return pairs, dropped, triples


@per_thread_cache(maxsize=32)
def nlp_function(
    horizon: int, anchored: bool, kept: tuple[int, ...], tol: float, max_iter: int
) -> tuple[ca.Function, int, int, int]:
    """IPOPT for the turn-radius NLP of one horizon and one thinning of the chain.

    Parameters p = [P nonzeros, q, y_0 (2), 1/(2R)]; the chain is (y_0, y_1..y_H) when
    ``anchored`` (chain index 0 is y_0), else y_1..y_H. Returns the function and the counts of
    kept-step, dropped-point and curvature constraints (in that order in g).
    """
    pattern = build.pattern(horizon)
    n = pattern.n
    h = horizon
    x = ca.SX.sym("x", n)
    pdata = ca.SX.sym("P", pattern.nnz)
    q = ca.SX.sym("q", n)
    y0 = ca.SX.sym("y0", 2)
    half_inv_r = ca.SX.sym("half_inv_r")
    points = [ca.vertcat(x[2 * i], x[2 * i + 1]) for i in range(h)]
    chain = ([y0] if anchored else []) + points
    pairs, dropped, triples = _chain_indices(kept, len(chain))
    g = []
    for i, j in pairs:
        d = chain[j] - chain[i]
        g.append(ca.dot(d, d))
    for i, j in dropped:
        d = chain[i] - chain[j]
        g.append(ca.dot(d, d))
    for i, j, k in triples:
        a = chain[j] - chain[i]
        b = chain[k] - chain[j]
        la = ca.sqrt(ca.dot(a, a) + _EPS2)
        lb = ca.sqrt(ca.dot(b, b) + _EPS2)
        turn2 = 2.0 - 2.0 * ca.dot(a, b) / (la * lb)  # ‖â − b̂‖² = (2 sin(θ/2))²
        g.append(turn2 - ((la + lb) * half_inv_r) ** 2)
    f = _quadratic(pattern, x, pdata, q)
    nlp = {"x": x, "p": ca.vertcat(pdata, q, y0, half_inv_r), "f": f, "g": ca.vertcat(*g)}
    settings: dict[str, Any] = {
        "ipopt": {
            "print_level": 0,
            "sb": "yes",
            "tol": tol,
            "constr_viol_tol": 1e-9,
            "max_iter": max_iter,
            "mu_strategy": "adaptive",
            "warm_start_init_point": "yes",
        },
        "print_time": False,
        "error_on_fail": False,
    }
    return ca.nlpsol("joint_nlp", "ipopt", nlp, settings), len(pairs), len(dropped), len(triples)


class _QPData:
    """The numeric QP data of the current assignment (pattern order), rebuilt per round."""

    def __init__(self, problem: JointProblem):
        self.problem = problem
        self.h = problem.horizon
        self.pattern = build.pattern(self.h)
        self.kkt = refine_.banded_kkt(self.h)
        self.prior = build.prior_term(problem.means, problem.precisions)
        self.smooth = build.smoothness_term(self.h, problem.smoothness, problem.anchor_local)

    def data(self, segments: IntArray) -> tuple[FloatArray, FloatArray, float]:
        """P's nonzeros, q and the constant c of J = ½xᵀPx + qᵀx + c for an assignment."""
        a, d = self.problem.segment_arrays(segments)
        goal = build.goal_term(self.problem.lambdas, a, d)
        terms = [self.prior, goal, self.smooth]
        px = sum(
            (self.pattern.term_data(i, t.values) for i, t in enumerate(terms)),
            start=np.zeros(self.pattern.nnz),
        )
        q = self.prior.linear + goal.linear + self.smooth.linear
        return px, q, self.prior.constant + goal.constant + self.smooth.constant


def _qp_round(qp: _QPData, fn: ca.Function, use_refine: bool) -> reassign.SolveFixed:
    h = qp.h

    def solve_fixed(segments: IntArray, warm: FloatArray, taus: FloatArray) -> reassign.Round:
        t0 = time.perf_counter()
        px, q, c = qp.data(segments)
        ref = np.concatenate((warm.ravel(), np.clip(taus, 0.0, 1.0)))
        qd = qp.kkt.gradient_original(px, q, ref)
        lbx = np.full(3 * h, -np.inf)
        ubx = np.full(3 * h, np.inf)
        lbx[2 * h :] = -ref[2 * h :]
        ubx[2 * h :] = 1.0 - ref[2 * h :]
        out = fn(p=np.concatenate((px, qd)), lbx=lbx, ubx=ubx, x0=np.zeros(3 * h))
        stats = fn.stats()
        raw = str(stats.get("return_status", "unknown"))
        status = _QP_STATUS.get(raw, Status.SOLVER_ERROR)
        x = ref + np.asarray(out["x"], dtype=float).ravel()
        # qpsol's f is J at ref + δ less J(ref) = ½ refᵀ(P ref + 2q) + c.
        reported = float(out["f"]) + 0.5 * float(ref @ (qd + q)) + c
        message = "" if status is Status.OPTIMAL else f"casadi osqp: {raw}"
        if use_refine and np.isfinite(x).all():
            ref_out = qp.kkt.refine(px, q, x)
            if ref_out.ok:
                x, status, message = ref_out.x, Status.OPTIMAL, ""
                grad = qp.kkt.gradient_original(px, q, x)
                reported = 0.5 * float(x @ (grad + q)) + c
            elif status is Status.OPTIMAL:
                status = Status.OPTIMAL_INACCURATE  # solved to OSQP's tolerance only
                message = "casadi osqp: solved, exact polish failed"
        iters = int(stats.get("iter_count", -1))
        return reassign.Round(
            status,
            x[: 2 * h].reshape(h, 2),
            np.clip(x[2 * h :], 0.0, 1.0),
            max(iters, 0),
            time.perf_counter() - t0,
            message,
            reported=reported if status.has_solution else math.nan,
        )

    return solve_fixed


def _nlp_round(
    qp: _QPData, problem: JointProblem, options: dict[str, Any], kept: tuple[int, ...]
) -> reassign.SolveFixed:
    h = qp.h
    radius = problem.turn_radius
    assert radius is not None
    anchored = problem.anchor is not None
    fn, n_keep, n_drop, n_turn = nlp_function(
        h, anchored, kept, options["ipopt_tol"], options["ipopt_max_iter"]
    )
    lbg = np.concatenate(
        (
            np.full(n_keep, (_KEEP_MARGIN * turning.MIN_STEP) ** 2),
            np.zeros(n_drop),
            np.full(n_turn, -np.inf),
        )
    )
    ubg = np.concatenate(
        (
            np.full(n_keep, np.inf),
            np.full(n_drop, (_DROP_MARGIN * turning.MIN_STEP) ** 2),
            np.zeros(n_turn),
        )
    )
    lbx = np.full(3 * h, -np.inf)
    ubx = np.full(3 * h, np.inf)
    lbx[2 * h :] = 0.0
    ubx[2 * h :] = 1.0
    y0 = np.zeros(2) if problem.anchor_local is None else problem.anchor_local
    state: dict[str, Any] = {"lam_g": None, "lam_x": None}

    def attempt(x0: FloatArray, p: FloatArray, c: float, warm_duals: bool) -> dict[str, Any]:
        args: dict[str, Any] = {"p": p, "x0": x0, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
        if warm_duals and state["lam_g"] is not None:
            args["lam_g0"] = state["lam_g"]
            args["lam_x0"] = state["lam_x"]
        t_call = time.perf_counter()
        out = fn(**args)
        t_call = time.perf_counter() - t_call
        stats = fn.stats()
        raw = str(stats.get("return_status", "unknown"))
        status = _NLP_STATUS.get(raw, Status.SOLVER_ERROR)
        x = np.asarray(out["x"], dtype=float).ravel()
        prefix = x[: 2 * h].reshape(h, 2)
        message = "" if status is Status.OPTIMAL else f"IPOPT: {raw}"
        if not np.isfinite(x).all():
            status, message = Status.SOLVER_ERROR, f"IPOPT returned non-finite values ({raw})"
        elif status.has_solution:
            # IPOPT's word is not enough: an iterate that fails the contract's check is no
            # solution, whatever IPOPT said (it also "succeeds" at points over the limit).
            chain = prefix if problem.anchor_local is None else np.vstack((y0, prefix))
            kappa = turning.max_curvature(chain)
            if kappa * radius > 1.0 + TURN_RADIUS_TOL:
                status = Status.CONSTRAINT_VIOLATION
                message = (
                    f"IPOPT: {raw}, but the measured curvature {kappa:.6g} 1/m exceeds "
                    f"1/R = {1 / radius:.6g} by more than {100 * TURN_RADIUS_TOL:g} %"
                )
        return {
            "status": status,
            "x": x,
            "raw": raw,
            "message": message,
            "f": float(out["f"]) + c,
            "iters": int(stats.get("iter_count", 0)),
            "time": t_call,
            "duals": (out["lam_g"], out["lam_x"]),
        }

    def solve_fixed(segments: IntArray, warm: FloatArray, taus: FloatArray) -> reassign.Round:
        t0 = time.perf_counter()
        px, q, c = qp.data(segments)
        p = np.concatenate((px, q, y0, [0.5 / radius]))
        tau0 = np.clip(taus, 0.0, 1.0)
        res = attempt(np.concatenate((warm.ravel(), tau0)), p, c, True)
        iters, t_call, restarted = res["iters"], res["time"], False
        if res["status"] is not Status.OPTIMAL:
            # From the warm start IPOPT may fail to untie a reversal (restoration failure, an
            # iteration cap at a kink); a straight chain with the same thinning is feasible by
            # construction, so it is tried whenever the first attempt is not a verified optimum.
            straight = _straight_chain(warm, y0 if anchored else None, kept)
            again = attempt(np.concatenate((straight.ravel(), tau0)), p, c, False)
            iters += again["iters"]
            t_call += again["time"]
            if again["status"] is Status.OPTIMAL or not res["status"].has_solution:
                if not again["status"].has_solution:
                    again["message"] = (
                        f"{res['message']}; from a straight chain: {again['message']}"
                    )
                res, restarted = again, True
        state["lam_g"], state["lam_x"] = res["duals"]
        x = res["x"]
        return reassign.Round(
            res["status"],
            x[: 2 * h].reshape(h, 2),
            np.clip(x[2 * h :], 0.0, 1.0),
            iters,
            time.perf_counter() - t0,
            res["message"],
            extras={
                "nlp_status": res["raw"],
                "ipopt_call_time": t_call,
                "nlp_restarted": restarted,
            },
            reported=res["f"] if res["status"].has_solution else math.nan,
        )

    return solve_fixed


def _straight_chain(
    warm: FloatArray, anchor: FloatArray | None, kept: tuple[int, ...]
) -> FloatArray:
    """A prefix with the given thinning and no turn at all: a feasible start for the NLP.

    Kept points follow each other along the direction of the first kept step, at least
    1.02·(kept-step bound) apart; dropped points sit on their kept predecessor.
    """
    chain = warm if anchor is None else np.vstack((anchor, warm))
    step = np.diff(chain[list(kept)], axis=0)
    length = np.hypot(step[:, 0], step[:, 1]) if step.size else np.zeros(0)
    u = step[0] / length[0] if length.size and length[0] > 0 else np.array([1.0, 0.0])
    low = 1.02 * _KEEP_MARGIN * turning.MIN_STEP
    out = np.empty_like(chain)
    out[0] = chain[0]
    keep_set = set(kept)
    last = 0
    j = 0
    for i in range(1, chain.shape[0]):
        if i in keep_set:
            out[i] = out[last] + u * max(float(length[j]), low)
            last, j = i, j + 1
        else:
            out[i] = out[last]
    return out if anchor is None else out[1:]


def solve(problem: JointProblem, options: dict[str, Any]) -> JointResult:
    """QP reassignment loop, then (with a turn radius) the NLP loop from the QP solution."""
    start = time.perf_counter()
    h = problem.horizon
    qp = _QPData(problem)
    fn = qp_function(h, options["eps_abs"], options["eps_rel"], options["max_iter"])
    setup_time = time.perf_counter() - start
    outcome = reassign.run(
        problem, _qp_round(qp, fn, options["refine"]), max_rounds=options["max_rounds"]
    )
    if problem.turn_radius is None or not outcome.status.has_solution:
        return reassign.finish(problem, outcome, "casadi", setup_time)
    qp_j = outcome.objective
    t1 = time.perf_counter()
    chain = outcome.prefix
    if problem.anchor_local is not None:
        chain = np.vstack((problem.anchor_local, chain))
    kept = tuple(int(i) for i in turning.kept_indices(chain))
    solve_nlp = _nlp_round(qp, problem, options, kept)
    setup_time += time.perf_counter() - t1
    nlp = reassign.run(
        problem,
        solve_nlp,
        max_rounds=options["nlp_rounds"],
        segments=outcome.segments,
        taus=outcome.taus,
        prefix=outcome.prefix,
    )
    merged = reassign.LoopOutcome(
        nlp.status,
        nlp.segments,
        nlp.taus,
        nlp.prefix,
        nlp.objective,
        nlp.history,
        outcome.rounds + nlp.rounds,
        outcome.solver_iterations + nlp.solver_iterations,
        outcome.solve_time + nlp.solve_time,
        f"QP: {outcome.message}; NLP: {nlp.message}",
        nlp.converged,
        nlp.last,
    )
    return reassign.finish(
        problem,
        merged,
        "casadi",
        setup_time,
        {
            "qp_objective": qp_j,
            "qp_rounds": outcome.rounds,
            "nlp_rounds": nlp.rounds,
            "nlp_iterations": nlp.solver_iterations,
            "nlp_solve_time": nlp.solve_time,
            "kept_points": len(kept),
        },
    )
