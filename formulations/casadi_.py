"""Back-end ``casadi``: the QP through ``qpsol`` (osqp plugin), the turn radius through IPOPT.

Both are compiled once per shape and thread into ``casadi.Function`` objects whose parameters
are the numeric data of :mod:`formulations.build` (P's nonzeros and q), so the program is the
same as the other back-ends' and a repeated solve is one call. A Function keeps solver memory
and ``stats()`` of its last call, so threads never share one (:mod:`formulations.caching`).

- **QP** (no turn radius): solved for the step δ = x − x_ref from the round's warm start (as
  :mod:`formulations.osqp_`), then polished exactly by :mod:`formulations.refine`.
- **Turn radius R** (hard): first the R-free reassignment loop (the exact one of the ``banded``
  back-end, the same optimum as this back-end's polished QP in a fraction of its time, where it
  converges without monotone progress; else this back-end's, and always with ``turn_qp="casadi"``);
  then the NLP, started from the convex mode of :mod:`formulations.turn_convex` (feasible and
  within a few % of the NLP's J; ``nlp_start="qp"``: from the QP solution, infeasible), again in
  reassignment rounds. IPOPT keeps a start's active bounds (bound_push 1e-8), so from the convex
  start it needs ~10 iterations, not ~55; given multipliers that fit the start as well
  (:func:`~formulations.nlp_duals.dual_start`: a nonnegative least-squares fit of stationarity over
  the rows active there) and the monotone μ from 1e-9 (the warm variant of :func:`nlp_function`, at
  most 30 iterations, else the cold one from the same start as before), a median of 4. The
  constraint is the check of :mod:`formulations.turning` written smoothly: the chain (y_0 where
  given, then y_1..y_H) is thinned as the check does at the start, and the NLP keeps that thinning
  — every kept step ≥ 1.01·0.05 m, every dropped point within 0.99·0.05 m of its kept predecessor —
  so the check sees exactly the NLP's points. At each interior kept point, with steps a and b, ‖â −
  b̂‖² ≤ ((‖a‖ + ‖b‖)/(2R))², i.e. 2·sin(θ/2) ≤ mean step / R. The lower bound on the kept steps
  guards against vanishing steps: with the curvature form alone IPOPT may put waypoints on top of
  each other, a kink that form does not see. A result is ``OPTIMAL`` only if the measured curvature
  is ≤ 1/R within 1 %. For radii over 50.5 m (:func:`is_fine`) the rows take a sine form relative
  to their limit (:func:`nlp_function`): the squared form is degenerate on the near-straight chains
  a huge R asks for (IPOPT ended in restoration failures even from a straight chain). Where IPOPT
  ends without a verified solution (also after the straight-chain restart), the convex mode
  replaces it (option ``convex_fallback``); its iterates all pass the check. IPOPT is given J's
  gradient and Hessian written out (P·x + q and P) and differentiates the rows only, which makes
  the NLP of a new thinning ~25 % cheaper to build.
- **Monotone progress**: the order rows τ_t − τ_{t+1} join the QP's and the NLP's constraints,
  with bounds per assignment (:func:`formulations.build.order_bounds`); the QP's polish is
  :meth:`formulations.refine.BandedKKT.refine_ordered`, and τ's a solver met only to its
  tolerance are put in order exactly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from formulations import banded, build, nlp_duals, reassign, turn_convex, turning
from formulations import options as opt
from formulations import refine as refine_
from formulations.caching import per_thread_cache
from formulations.problem import JointProblem
from formulations.result import (
    OSQP_SIGINT_LOCK,
    TURN_RADIUS_TOL,
    JointResult,
    Status,
    give_back_interrupt,
)
from us_core.validation import check_bool, check_positive

__all__ = ["OPTIONS", "nlp_function", "qp_function", "solve"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Options of this back-end (beside ``max_rounds``): the QP's, then the turn-radius NLP's.
OPTIONS: dict[str, opt.Option] = {
    **opt.OSQP_QP,
    "ipopt_tol": opt.Option(1e-8, check_positive, "IPOPT tolerance (turn-radius NLP)"),
    "ipopt_max_iter": opt.Option(500, opt.integer(1), "IPOPT iteration cap per NLP solve"),
    "nlp_rounds": opt.Option(100, opt.integer(1), "cap on NLP solve → reassign rounds"),
    "convex_fallback": opt.Option(
        True, check_bool, "the convex turn-radius mode where IPOPT finds no solution"
    ),
    "nlp_start": opt.Option(
        "convex",
        opt.one_of("qp", "convex"),
        "the NLP's start: the convex mode's solution (default) or the QP's",
    ),
    "nlp_duals": opt.Option(
        True,
        check_bool,
        "IPOPT's first call from multipliers estimated at its start (else from none)",
    ),
    "turn_qp": opt.Option(
        "banded",
        opt.one_of("banded", "casadi"),
        "with a turn radius, the R-free loop before the NLP: the exact banded one, or qpsol's",
    ),
    **turn_convex.OPTIONS,
}

# Thinning kept by the NLP, with margins on both sides of the check's 0.05 m.
_KEEP_MARGIN = 1.01
_DROP_MARGIN = 0.99
# ... the squared bounds of those rows: kept steps from below, dropped points from above.
_STEP_BOUNDS = ((_KEEP_MARGIN * turning.MIN_STEP) ** 2, (_DROP_MARGIN * turning.MIN_STEP) ** 2)
# Smooths ‖a‖ = sqrt(a·a + ε²) so that no iterate divides by zero.
_EPS2 = 1e-12
# IPOPT's bound_push and bound_frac (default 1e-2). On the turn family (H = 60, 60 first
# NLP calls from the convex start) 1e-8 took the median from 55 iterations (11 at the cap) to
# 10 (none at it); from the QP's solution it changes little (70 → 58).
_BOUND_PUSH = 1e-8
# The warm variant's (nlp_function) first μ and its pushes of the start and its multipliers.
_WARM_MU = 1e-9
# The warm variant's iteration cap: past it, the start goes to the cold variant. On the
# family's 600 runs (H = 60) the warm attempts that converge take a median of 4; uncapped, the
# few that did not went on to IPOPT's cap of 500 (one to a J 22 % higher, then restarted).
_WARM_ITER = 30
# A multiplier estimate whose stationarity residual is over this share of ‖∇J‖ (that explains
# under a tenth of it) is not used: that start goes to the cold variant without multipliers
# (nlp_duals.dual_start). On the family 8 % of the first calls fit worse than 0.1, 1 % worse
# than 0.7, none worse than 0.88; sending those over 0.1 to the cold variant (a second IPOPT
# set-up per thinning) took the CPU p50 from 0.85x to 0.92x main's.
_POOR_FIT = 0.9
# The stages of the CPU split in a turn-radius result's extras (``<stage>_cpu``, see solve).
_CPU_SPLIT = ("qp", "nlp_start", "nlp_build", "nlp", "fallback")
# Below this limit of a squared-form curvature row the sine form is used (see is_fine).
_TURN_FLOOR = 1e-6

_QP_STATUS = {
    "solved": Status.OPTIMAL,
    "solved inaccurate": Status.OPTIMAL_INACCURATE,
    "primal infeasible": Status.INFEASIBLE,
    "primal infeasible inaccurate": Status.INFEASIBLE,
    "maximum iterations reached": Status.MAX_ITERATIONS,
    "run time limit reached": Status.TIME_LIMIT,
}
# What CasADi's OSQP interface says when osqp_solve returns non-zero: with a set-up workspace,
# that happens only when OSQP's own SIGINT handler took a Ctrl-C during the solve.
_OSQP_INTERRUPTED = "Problem in osqp_solve"
_NLP_STATUS = {
    "Solve_Succeeded": Status.OPTIMAL,
    "Solved_To_Acceptable_Level": Status.OPTIMAL_INACCURATE,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Maximum_Iterations_Exceeded": Status.MAX_ITERATIONS,
    "Maximum_CpuTime_Exceeded": Status.TIME_LIMIT,
    "Maximum_WallTime_Exceeded": Status.TIME_LIMIT,
}


def _call(fn: ca.Function, *, osqp: bool = False, **args: Any) -> dict[str, Any]:
    """``fn(**args)``; a Ctrl-C that CasADi's OSQP took is delivered again (its error stays).

    ``osqp``: ``fn`` solves with OSQP, which sets its own SIGINT handler for the solve: the call
    holds :data:`~formulations.result.OSQP_SIGINT_LOCK`. NumPy arguments are handed over as
    ``DM``s (the same numbers): CasADi's Python wrapper tries its overloads on NumPy arrays
    first (an IPOPT call of H = 60 that takes one iteration: 1.8 ms of CPU with DMs, 3.3 ms
    with arrays, the conversion 0.26 ms).
    """
    args = {k: ca.DM(v) if isinstance(v, np.ndarray) else v for k, v in args.items()}
    try:
        if osqp:
            with OSQP_SIGINT_LOCK:
                return fn(**args)
        return fn(**args)
    except RuntimeError as e:
        if _OSQP_INTERRUPTED in str(e):
            give_back_interrupt()
        raise


def _quadratic(pattern: build.Pattern, x: ca.SX, pdata: ca.SX, q: ca.SX) -> ca.SX:
    """½xᵀPx + qᵀx with P's upper triangle given by its nonzeros ``pdata``.

    One product per nonzero, Σ_k w_k·P_k·x_i·x_j (w = ½ on the diagonal), on index vectors:
    CasADi builds its derivatives in about half the time of ``bilin`` on a sparse matrix
    (H = 60: the QP function in ~12 ms instead of ~25; the NLP's rows cost the rest).
    """
    rows = pattern.indices
    cols = np.repeat(np.arange(pattern.n), np.diff(pattern.indptr))
    weight = np.where(rows == cols, 0.5, 1.0)
    return ca.dot(pdata * weight, x[rows.tolist()] * x[cols.tolist()]) + ca.dot(q, x)


def _order_rows(horizon: int, x: ca.SX) -> list[ca.SX]:
    """τ_t − τ_{t+1}, t = 1..H−1 (:func:`formulations.build.order_rows`), as expressions."""
    return [x[2 * horizon + t] - x[2 * horizon + t + 1] for t in range(horizon - 1)]


@per_thread_cache(maxsize=16)
def qp_function(
    horizon: int, eps_abs: float, eps_rel: float, max_iter: int, monotone: bool = False
) -> ca.Function:
    """``qpsol`` (osqp plugin) for min ½δᵀPδ + qᵀδ, bounds on δ; p = [P nonzeros, q].

    Under monotone progress the rows g = (τ_t − τ_{t+1})_t of the order come with it (their
    bounds set per assignment).
    """
    pattern = build.pattern(horizon)
    n = pattern.n
    x = ca.SX.sym("x", n)
    pdata = ca.SX.sym("P", pattern.nnz)
    q = ca.SX.sym("q", n)
    f = _quadratic(pattern, x, pdata, q)
    rows = _order_rows(horizon, x) if monotone else []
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
    qp: dict[str, Any] = {"x": x, "p": ca.vertcat(pdata, q), "f": f}
    if rows:
        qp["g"] = ca.vertcat(*rows)
    return ca.qpsol("joint_qp", "osqp", qp, settings)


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
    horizon: int,
    anchored: bool,
    kept: tuple[int, ...],
    tol: float,
    max_iter: int,
    monotone: bool = False,
    fine: bool = False,
    warm: bool = False,
) -> tuple[ca.Function, int, int, int]:
    """IPOPT for the turn-radius NLP of one horizon and one thinning of the chain.

    The NLP is :func:`_nlp_parts`' (shared by both variants). IPOPT's adaptive μ (and no
    multipliers given: none) for a start without multipliers; with ``warm``, for a start with
    multipliers that fit it (:func:`~formulations.nlp_duals.dual_start`, or the last round's),
    the monotone μ from 1e-9 with the start and its multipliers pushed only 1e-9 into their
    bounds: on 120 first NLP calls of the turn family (H = 60, scenes 20-59, from the convex
    start with the estimated multipliers) a median of 4 iterations and 3.2 ms of CPU against 9
    and 5.9 ms cold (adaptive μ, estimated multipliers: 6 and 4.5 ms), x within 4.1e-5 m, J
    within 3e-11 relative. (Measured without the sub-ms estimate.)
    """
    nlp, derivatives, counts = _nlp_parts(horizon, anchored, kept, monotone, fine)
    ipopt: dict[str, Any] = {
        "print_level": 0,
        "sb": "yes",
        "tol": tol,
        "constr_viol_tol": 1e-9,
        "max_iter": max_iter,
        "warm_start_init_point": "yes",
        # Keep a (feasible, near-optimal) start where it is: pushed 1e-2 into the interior
        # of its active bounds, IPOPT walks away from it (see _BOUND_PUSH).
        "bound_push": _BOUND_PUSH,
        "bound_frac": _BOUND_PUSH,
    }
    if warm:  # the monotone μ from _WARM_MU; the start and its multipliers pushed as little
        pushes = ("mu_init", "warm_start_bound_push", "warm_start_mult_bound_push")
        ipopt.update({"mu_strategy": "monotone"}, **dict.fromkeys(pushes, _WARM_MU))
    else:
        ipopt.update(
            mu_strategy="adaptive",
            # The adaptive μ's globalisation by the KKT error, and a coarser search of its
            # quality function (σ and the function to 10 %, not 1 % and 0): on 180 first NLP
            # calls of the turn family (H = 60, from the convex start) a median of 8 iterations
            # instead of 10, CPU p50 0.90x and mean 0.84x, the same J (within 1e-4 relative).
            adaptive_mu_globalization="kkt-error",
            quality_function_section_sigma_tol=0.1,
            quality_function_section_qf_tol=0.1,
        )
    settings: dict[str, Any] = {"ipopt": ipopt, "print_time": False, "error_on_fail": False}
    settings.update(derivatives)
    return ca.nlpsol("joint_nlp", "ipopt", nlp, settings), *counts


@per_thread_cache(maxsize=32)
def _nlp_parts(
    horizon: int, anchored: bool, kept: tuple[int, ...], monotone: bool, fine: bool
) -> tuple[dict[str, ca.SX], dict[str, ca.Function], tuple[int, int, int]]:
    """The turn-radius NLP of :func:`nlp_function`: its expressions, derivatives, row counts.

    Parameters p = [P nonzeros, q, y_0 (2), 1/(2R)]; the chain is (y_0, y_1..y_H) when
    ``anchored`` (chain index 0 is y_0), else y_1..y_H. Returns the NLP (x, p, f, g), its
    derivatives (:func:`_derivatives`) and the counts of kept-step, dropped-point and
    curvature rows (in that order in g; with ``fine`` as many rows â·b̂ ≥ 0 follow; under
    monotone progress the H − 1 order rows τ_t − τ_{t+1} close it); :func:`turn_bounds`
    gives their bounds. Each curvature row is
    ‖â − b̂‖² − ((‖a‖ + ‖b‖)/(2R))² ≤ 0, i.e. 2·sin(θ/2) ≤ mean step / R. With ``fine`` (a
    radius so large that this row's limit can fall below 1e-6, :func:`is_fine`) it is the
    sine form instead: with u = (‖a‖ + ‖b‖)/(4R) the check is θ ≤ 2·asin(u), which (for
    u² ≤ ½, and safely beyond) is â·b̂ ≥ 0 and −1 ≤ (â × b̂)/(2u·√(1 − min(u², ½))) ≤ 1. The
    squared form's gradient vanishes on a straight chain, so near the thin feasible set of a
    huge R its rows are degenerate and IPOPT fails (restoration failure, even from a straight
    start); the sine form's gradient does not vanish, and the row is relative to its limit
    (IPOPT's absolute 1e-9 is a relative one there). The rows are built on whole index
    vectors, not point by point (a few ms, not tens, for a new thinning).
    """
    pattern = build.pattern(horizon)
    n = pattern.n
    h = horizon
    x = ca.SX.sym("x", n)
    pdata = ca.SX.sym("P", pattern.nnz)
    q = ca.SX.sym("q", n)
    y0 = ca.SX.sym("y0", 2)
    half_inv_r = ca.SX.sym("half_inv_r")
    pairs, dropped, triples = _chain_indices(kept, (1 if anchored else 0) + h)
    points = ca.reshape(x[: 2 * h], 2, h)  # column t − 1 is y_t
    chain = ca.horzcat(y0, points) if anchored else points

    def steps(index: Sequence[tuple[int, ...]], first: int, second: int) -> ca.SX:
        return chain[:, [ij[second] for ij in index]] - chain[:, [ij[first] for ij in index]]

    def sq(d: ca.SX) -> ca.SX:
        return ca.sum1(d * d).T

    g = [sq(steps(pairs, 0, 1)), sq(steps(dropped, 1, 0))] if pairs or dropped else []
    if triples:
        a, b = steps(triples, 0, 1), steps(triples, 1, 2)
        la = ca.sqrt(ca.sum1(a * a) + _EPS2)
        lb = ca.sqrt(ca.sum1(b * b) + _EPS2)
        cos = ca.sum1(a * b) / (la * lb)
        if fine:
            u = 0.5 * (la + lb) * half_inv_r
            sine = 2.0 * u * ca.sqrt(1.0 - ca.fmin(u * u, 0.5))
            cross = (a[0, :] * b[1, :] - a[1, :] * b[0, :]) / (la * lb)
            g += [(cross / sine).T, cos.T]
        else:
            g.append((2.0 - 2.0 * cos - ((la + lb) * half_inv_r) ** 2).T)
    if monotone:
        g += _order_rows(horizon, x)
    f = _quadratic(pattern, x, pdata, q)
    p = ca.vertcat(pdata, q, y0, half_inv_r)
    rows = ca.vertcat(*g)
    nlp = {"x": x, "p": p, "f": f, "g": rows}
    derivatives = _derivatives(pattern, x, p, f, rows, pdata, q)
    return nlp, derivatives, (len(pairs), len(dropped), len(triples))


def _derivatives(
    pattern: build.Pattern, x: ca.SX, p: ca.SX, f: ca.SX, g: ca.SX, pdata: ca.SX, q: ca.SX
) -> dict[str, ca.Function]:
    """``nlpsol``'s ``grad_f``, ``jac_g`` and ``hess_lag``, J's parts written out, not derived.

    J's Hessian is P (its upper triangle is ``pdata`` on the pattern) and its gradient P·x + q;
    only the rows are differentiated. On the turn family (H = 60, 192 new thinnings) a new
    thinning's NLP took a mean 37 ms of CPU to build instead of 48 (the Hessian of the rows
    is most of what is left); IPOPT sees the same numbers up to the order of the sums (of 100
    calls, 4 took a different number of iterations, x within 1.5e-8).
    """
    n = pattern.n
    upper = ca.SX(ca.Sparsity(n, n, pattern.indptr.tolist(), pattern.indices.tolist()), pdata)
    full = upper + ca.triu(upper, False).T
    lam_f = ca.SX.sym("lam_f")
    lam_g = ca.SX.sym("lam_g", g.shape[0])
    hess = ca.triu(lam_f * upper + ca.hessian(ca.dot(lam_g, g), x)[0])
    return {
        "grad_f": ca.Function("nlp_grad_f", [x, p], [f, full @ x + q]),
        "jac_g": ca.Function("nlp_jac_g", [x, p], [g, ca.jacobian(g, x)]),
        "hess_lag": ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [hess]),
    }


def turn_bounds(n_keep: int, n_drop: int, n_turn: int, fine: bool) -> tuple[FloatArray, FloatArray]:
    """Lower and upper bounds of :func:`nlp_function`'s rows before the order rows."""
    keep, drop = _STEP_BOUNDS
    low = [np.full(n_keep, keep), np.zeros(n_drop)]
    high = [np.full(n_keep, np.inf), np.full(n_drop, drop)]
    if fine:  # −1 ≤ sine ratio ≤ 1, cos ≥ 0
        low += [np.full(n_turn, -1.0), np.zeros(n_turn)]
        high += [np.ones(n_turn), np.full(n_turn, np.inf)]
    else:
        low.append(np.full(n_turn, -np.inf))
        high.append(np.zeros(n_turn))
    return np.concatenate(low), np.concatenate(high)


def is_fine(radius: float) -> bool:
    """Whether a curvature row's limit ((‖a‖ + ‖b‖)/(2R))² can fall below 1e-6 (R > 50.5 m).

    The limit is least at the least kept steps; below 1e-6 IPOPT's absolute tolerances and
    the cancellation in 2 − 2·cos θ are no longer small beside it, and the rows are written
    in the sine form (:func:`nlp_function`).
    """
    least = (2.0 * _KEEP_MARGIN * turning.MIN_STEP / (2.0 * radius)) ** 2
    return least < _TURN_FLOOR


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
    problem = qp.problem

    def solve_fixed(segments: IntArray, warm: FloatArray, taus: FloatArray) -> reassign.Round:
        t0 = time.perf_counter()
        px, q, c = qp.data(segments)
        order = problem.order(segments)
        ref = np.concatenate((warm.ravel(), np.clip(taus, 0.0, 1.0)))
        qd = qp.kkt.gradient_original(px, q, ref)
        lbx = np.full(3 * h, -np.inf)
        ubx = np.full(3 * h, np.inf)
        tau_ref = ref[2 * h :]
        args: dict[str, Any] = {"p": np.concatenate((px, qd)), "x0": np.zeros(3 * h)}
        if order is None:
            lbx[2 * h :] = -tau_ref
            ubx[2 * h :] = 1.0 - tau_ref
        else:
            lbx[2 * h :] = order.tau_lower - tau_ref
            ubx[2 * h :] = order.tau_upper - tau_ref
            if h >= 2:
                args["lbg"] = np.full(h - 1, -np.inf)
                args["ubg"] = order.upper - (tau_ref[:-1] - tau_ref[1:])
        out = _call(fn, osqp=True, lbx=lbx, ubx=ubx, **args)
        stats = fn.stats()
        raw = str(stats.get("return_status", "unknown"))
        status = _QP_STATUS.get(raw, Status.SOLVER_ERROR)
        x = ref + np.asarray(out["x"], dtype=float).ravel()
        # qpsol's f is J at ref + δ less J(ref) = ½ refᵀ(P ref + 2q) + c.
        reported = float(out["f"]) + 0.5 * float(ref @ (qd + q)) + c
        message = "" if status is Status.OPTIMAL else f"casadi osqp: {raw}"
        polished = False
        if use_refine and np.isfinite(x).all():
            if order is None:
                ref_out = qp.kkt.refine(px, q, x)
            else:
                ref_out = qp.kkt.refine_ordered(px, q, x, order)
            polished = ref_out.ok
            if ref_out.ok:
                x, status, message = ref_out.x, Status.OPTIMAL, ""
                grad = qp.kkt.gradient_original(px, q, x)
                reported = 0.5 * float(x @ (grad + q)) + c
            elif status is Status.OPTIMAL:
                status = Status.OPTIMAL_INACCURATE  # solved to OSQP's tolerance only
                message = "casadi osqp: solved, exact polish failed"
        if order is not None and not polished and np.isfinite(x).all():
            # OSQP meets the order rows only to its tolerance: put its τ's in order exactly.
            x = x.copy()
            x[2 * h :] = order.project(x[2 * h :])
            grad = qp.kkt.gradient_original(px, q, x)
            reported = 0.5 * float(x @ (grad + q)) + c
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
    rows = problem.monotone and h >= 2
    fine = is_fine(radius)
    tol, cap = options["ipopt_tol"], options["ipopt_max_iter"]
    dual = options["nlp_duals"]
    # A start with multipliers that fit it goes to the warm variant (see nlp_function) first,
    # with at most _WARM_ITER iterations; where that ends without a verified optimum, and for
    # the straight chain, the cold one (built when first needed) takes the start as it would
    # without the warm attempt.
    fn_warm, n_keep, n_drop, n_turn = nlp_function(
        h, anchored, kept, tol, min(cap, _WARM_ITER) if dual else cap, rows, fine, warm=dual
    )
    lbg_turn, ubg_turn = turn_bounds(n_keep, n_drop, n_turn, fine)
    y0 = np.zeros(2) if problem.anchor_local is None else problem.anchor_local
    state: dict[str, Any] = {"lam_g": None, "lam_x": None, "fit": math.nan}
    jac_g = fn_warm.get_function("nlp_jac_g") if dual else None

    def cold() -> ca.Function:
        return nlp_function(h, anchored, kept, tol, cap, rows, fine)[0] if dual else fn_warm

    triples = np.array(_chain_indices(kept, anchored + h)[2], dtype=np.int64).reshape(-1, 3)

    def bounds(segments: IntArray) -> dict[str, FloatArray]:
        """Variable and row bounds of an assignment (the order rows under monotone progress)."""
        order = problem.order(segments)
        lbx = np.full(3 * h, -np.inf)
        ubx = np.full(3 * h, np.inf)
        lbx[2 * h :] = 0.0 if order is None else order.tau_lower
        ubx[2 * h :] = 1.0
        lbg, ubg = lbg_turn, ubg_turn
        if rows and order is not None:
            lbg = np.concatenate((lbg, np.full(h - 1, -np.inf)))
            ubg = np.concatenate((ubg, order.upper))
        return {"lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}

    def attempt(
        fn: ca.Function,
        x0: FloatArray,
        p: FloatArray,
        c: float,
        duals: tuple[FloatArray, FloatArray] | None,
        limits: dict[str, FloatArray],
        order: build.Order | None,
    ) -> dict[str, Any]:
        args: dict[str, Any] = {"p": p, "x0": x0, **limits}
        if duals is not None:
            args["lam_g0"], args["lam_x0"] = duals
        t_call = time.perf_counter()
        out = _call(fn, **args)
        t_call = time.perf_counter() - t_call
        stats = fn.stats()
        raw = str(stats.get("return_status", "unknown"))
        status = _NLP_STATUS.get(raw, Status.SOLVER_ERROR)
        x = np.asarray(out["x"], dtype=float).ravel()
        if order is not None and np.isfinite(x).all():
            # IPOPT meets the rows only to its tolerance: put its τ's in order exactly.
            x[2 * h :] = order.project(x[2 * h :])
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
        limits = bounds(segments)
        order = problem.order(segments)
        tau0 = np.clip(taus, limits["lbx"][2 * h :], 1.0)
        x0 = np.concatenate((warm.ravel(), tau0))
        previous = None if state["lam_g"] is None else (state["lam_g"], state["lam_x"])
        duals = previous
        if duals is None and jac_g is not None:
            # The first round: multipliers that fit the start (the convex mode's, near the
            # NLP's optimum), not IPOPT's default of none (see nlp_duals.dual_start).
            chain = warm if not anchored else np.vstack((y0, warm))
            counts = (n_keep, n_drop, n_turn)
            scale = nlp_duals.row_scales(
                chain, triples, counts, _STEP_BOUNDS, fine, 0.5 / radius, h - 1 if rows else 0
            )
            grad = qp.kkt.gradient_original(px, q, x0)
            lam_g, lam_x, fit = nlp_duals.dual_start(jac_g, x0, p, grad, limits, scale)
            state["fit"] = fit
            duals = (lam_g, lam_x) if fit <= _POOR_FIT else None
        iters, t_call, restarted = 0, 0.0, False
        res = None
        if dual and duals is not None:
            res = attempt(fn_warm, x0, p, c, duals, limits, order)
            iters, t_call = res["iters"], res["time"]
            if res["status"] is not Status.OPTIMAL:
                res = None  # no verified optimum within _WARM_ITER: the cold variant's turn
        if res is None:
            res = attempt(cold(), x0, p, c, previous, limits, order)
            iters += res["iters"]
            t_call += res["time"]
        if res["status"] is not Status.OPTIMAL:
            # From the warm start IPOPT may fail to untie a reversal (restoration failure, an
            # iteration cap at a kink); a straight chain with the same thinning is feasible by
            # construction, so it is tried whenever the first attempt is not a verified optimum.
            straight = _straight_chain(warm, y0 if anchored else None, kept)
            x_straight = np.concatenate((straight.ravel(), tau0))
            again = attempt(cold(), x_straight, p, c, None, limits, order)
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
                # the first round's multiplier estimate: its relative residual (NaN: none)
                "nlp_dual_fit": state["fit"],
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


def _banded_outcome(problem: JointProblem, options: dict[str, Any]) -> reassign.LoopOutcome | None:
    """With a turn radius, the R-free loop's outcome from the ``banded`` back-end, or None.

    That loop is only the convex mode's start (:func:`turn_convex.nlp_start`), and the banded
    back-end computes the same exact optimum of each round as this one's polished OSQP (on the
    turn family, H = 60: the same assignments, J within 1e-15 relative) in a compiled call
    of ~0.2 ms against ~1.5 ms. Taken only when it is ``OPTIMAL`` with a stationary assignment
    and the problem is not monotone; else None, and the loop is this back-end's own
    (``turn_qp="casadi"`` always). Without a turn radius the QP is always ``qpsol``'s.
    """
    if problem.turn_radius is None or problem.monotone or options["turn_qp"] != "banded":
        return None
    res = banded.solve(
        replace(problem, turn_radius=None),  # audited R-free: the radius would fail it
        opt.parse("banded", {"max_rounds": options["max_rounds"]}, banded.OPTIONS),
    )
    if res.status is not Status.OPTIMAL or not res.extras.get("converged", False):
        return None
    goal_local = res.goal_points - problem.origin
    return reassign.LoopOutcome(
        res.status,
        res.segments,
        res.taus,
        res.prefix - problem.origin,
        res.objective,
        res.history,
        res.iterations,
        res.solver_iterations,
        res.solve_time,
        f"banded: {res.message}",
        True,
        None,
        goal_local,
    )


def solve(problem: JointProblem, options: dict[str, Any]) -> JointResult:
    """QP reassignment loop, then (with a turn radius) the NLP loop from the convex mode's."""
    start = time.perf_counter()
    cpu = [time.thread_time()]  # this thread's CPU time at each stage's end (see below)
    h = problem.horizon
    qp = _QPData(problem)
    outcome = _banded_outcome(problem, options)
    qp_solver = "casadi" if outcome is None else "banded"
    setup_time = time.perf_counter() - start
    if outcome is None:
        fn = qp_function(
            h,
            options["eps_abs"],
            options["eps_rel"],
            options["max_iter"],
            problem.monotone and h >= 2,
        )
        setup_time = time.perf_counter() - start
        outcome = reassign.run(
            problem, _qp_round(qp, fn, options["refine"]), max_rounds=options["max_rounds"]
        )
    if problem.turn_radius is None or not outcome.status.has_solution:
        return reassign.finish(problem, outcome, "casadi", setup_time)
    qp_j = outcome.objective
    cpu.append(time.thread_time())
    t1 = time.perf_counter()
    first = turn_convex.nlp_start(problem, outcome, options)  # the convex mode's, or the QP's
    t2 = time.perf_counter()
    cpu.append(time.thread_time())
    chain = first.prefix
    if problem.anchor_local is not None:
        chain = np.vstack((problem.anchor_local, chain))
    kept = tuple(int(i) for i in turning.kept_indices(chain))
    solve_nlp = _nlp_round(qp, problem, options, kept)  # builds the NLP for a new thinning
    t3 = time.perf_counter()
    cpu.append(time.thread_time())
    setup_time += t3 - t1
    nlp = reassign.run(
        problem,
        solve_nlp,
        max_rounds=options["nlp_rounds"],
        segments=first.segments,
        taus=first.taus,
        prefix=first.prefix,
    )
    t4 = time.perf_counter()
    cpu.append(time.thread_time())
    if options["convex_fallback"]:  # where IPOPT found nothing (formulations.turn_convex)
        nlp = turn_convex.fallback(problem, outcome, nlp, options, first)
    cpu.append(time.thread_time())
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
            "qp_solver": qp_solver,  # where the R-free loop came from (_banded_outcome)
            "nlp_rounds": nlp.rounds,
            "nlp_iterations": nlp.solver_iterations,
            "nlp_solve_time": nlp.solve_time,
            # where the time went [s, wall]: the NLP's start (the convex mode), the NLP's
            # construction (nonzero for a thinning new to this thread), the fallback
            "nlp_start_time": t2 - t1,
            "nlp_build_time": t3 - t2,
            "fallback_time": time.perf_counter() - t4,
            "kept_points": len(kept),
            # the same split in this thread's CPU time [s] (time.thread_time: the machine's
            # load and other threads aside), from the call's start: the QP loop (with the
            # QP's set-up), the NLP's start, its construction, the NLP rounds, the fallback
            **{f"{k}_cpu": b - a for k, a, b in zip(_CPU_SPLIT, cpu[:-1], cpu[1:], strict=True)},
        },
    )
