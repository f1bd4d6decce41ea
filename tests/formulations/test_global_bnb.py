"""Branch and bound over the goal assignment, checked by second methods.

Brute force over every assignment of tiny problems (each one's QP solved by cvxpy/Clarabel, not
by the module under test), the tangent-plane bound against feasible points, the monotone
dynamic program against a dense grid, the active-set QP against Clarabel, and the w = 0
certificates against the closed forms of ``us_core`` and :mod:`formulations.monotone`.
"""

from __future__ import annotations

import itertools
from dataclasses import replace
from typing import Any

import cvxpy as cp
import numpy as np
import pytest
from numpy.typing import NDArray

import us_core
from benchmarks.scenes import KINDS, make_scene
from formulations import Status, bb_bound, bb_local, branch_bound, global_
from formulations import options as opt
from formulations.monotone import solve_monotone
from formulations.problem import JointProblem, prepare
from tests.tolerances import TOL as SHARED
from us_core import GaussianTrajectory, GoalPath, InputError

FloatArray = NDArray[np.float64]

#: Every tolerance of these tests, with what it bounds and why it is that size.
TOL = {
    # Clarabel's QP per assignment (gap and feasibility 1e-10) against the exact active-set
    # solution and the branch-and-bound optimum: relative J.
    "qp_rel": 1e-7,
    # A proven bound may sit above the optimum by rounding only (its allowance is subtracted):
    # relative to max(1, J).
    "bound_rel": 1e-9,
    # The default gap at which branch and bound stops (global_.OPTIONS["rtol"]).
    "rtol": 1e-8,
    # The dynamic program against a grid of step 1/4000 per segment: the grid's minimum is
    # above the exact one by at most this (relative), and never below it beyond rounding.
    "grid_rel": 1e-4,
    "rounding_rel": 1e-9,
    # Compiled and numpy dynamic programs: same arithmetic, float64 rounding.
    "twin_rel": 1e-9,
    # Feasibility of returned arrays: τ bounds, order [m].
    "feasible_abs": 1e-9,
    # The bound where it is exact, against J: its rounding allowance (a few hundred ε of the
    # terms' magnitudes, coordinates of tens of metres) and the exact QP's rounding, relative.
    "tight_rel": 1e-10,
}


def _options(**given: Any) -> dict[str, Any]:
    return opt.parse("global", given, global_.OPTIONS)


#: Tiny goal paths (3–4 segments) that fold, turn or run straight, so that brute force over
#: every assignment stays small and non-convexity is present.
TINY_LANES = (
    [[0.0, 0.0], [6.0, 0.0], [6.0, 4.0], [0.0, 4.0]],  # hairpin
    [[0.0, 0.0], [4.0, 0.0], [7.0, 2.0], [8.0, 6.0], [8.0, 12.0]],  # turn
    [[0.0, 0.0], [3.0, 0.2], [6.0, -0.2], [9.0, 0.1]],  # jittered straight
)


def _problem(
    seed: int, horizon: int, segments: int, *, smooth: float, anchor: bool, monotone: bool
) -> JointProblem:
    """A tiny scene: a lane of ``TINY_LANES`` (at most ``segments`` segments), a drive along it."""
    rng = np.random.default_rng(seed)
    pts = np.array(TINY_LANES[seed % len(TINY_LANES)])[: segments + 1]
    t = np.arange(1, horizon + 1) * 0.5
    speed = rng.uniform(2.0, 5.0)
    means = np.c_[speed * t, rng.uniform(-1.0, 3.0) * t / t[-1]] + rng.normal(0, 0.3, (horizon, 2))
    cov = np.einsum("t,ij->tij", 0.2 + 0.5 * t, np.eye(2))
    traj = GaussianTrajectory(means + [1000.0, -500.0], cov)
    goal = GoalPath(pts + [1000.0, -500.0])
    y0 = np.array([1000.0, -500.0]) if anchor else None
    p = prepare(traj, goal, smoothness=smooth, anchor=y0)
    return replace(p, monotone=monotone)


class _ClarabelQP:
    """J of one assignment by cvxpy/Clarabel (τ bounds, and order when monotone).

    One DPP problem per joint problem, so that each assignment is only new parameter values.
    """

    def __init__(self, problem: JointProblem):
        h = problem.horizon
        self.problem = problem
        self.a = cp.Parameter((h, 2))
        self.d = cp.Parameter((h, 2))
        self.arc = cp.Parameter(h)
        self.length = cp.Parameter(h, nonneg=True)
        y = cp.Variable((h, 2))
        tau = cp.Variable(h)
        fac = np.linalg.cholesky(problem.precisions).transpose(0, 2, 1)  # LᵀL = Σ⁻¹
        cost = 0
        for t in range(h):
            cost += cp.sum_squares(fac[t] @ (y[t] - problem.means[t]))
            gt = self.a[t] + tau[t] * self.d[t]
            cost += problem.lambdas[t] * cp.sum_squares(y[t] - gt)
        chain = y if problem.anchor_local is None else cp.vstack([problem.anchor_local[None], y])
        if problem.smoothness > 0 and chain.shape[0] >= 3:
            cost += problem.smoothness * cp.sum_squares(chain[:-2] - 2 * chain[1:-1] + chain[2:])
        cons = [tau >= 0, tau <= 1]
        if problem.monotone:
            arcs = self.arc + cp.multiply(tau, self.length)
            if h >= 2:
                cons.append(arcs[1:] >= arcs[:-1])
            if problem.anchor is not None:
                first = float(us_core.geometry.project(problem.goal, problem.anchor).arcs[0])
                cons.append(arcs[0] >= first)
        self.qp = cp.Problem(cp.Minimize(cost), cons)

    def __call__(self, segments: NDArray[np.int64]) -> float:
        goal = self.problem.goal
        self.a.value = goal.starts[segments] - self.problem.origin
        self.d.value = goal.vectors[segments]
        self.arc.value = goal.arcs[segments]
        self.length.value = goal.lengths[segments]
        self.qp.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
        if self.qp.status == cp.INFEASIBLE:
            return np.inf  # an assignment before the anchor's projection
        assert self.qp.status == cp.OPTIMAL
        return float(self.qp.value)


def _brute_force(problem: JointProblem) -> float:
    """The least J over every assignment (non-decreasing ones under monotone progress)."""
    k = problem.goal.num_segments
    qp = _ClarabelQP(problem)
    best = np.inf
    for combo in itertools.product(range(k), repeat=problem.horizon):
        seg = np.array(combo, dtype=np.int64)
        if problem.monotone and (np.diff(seg) < 0).any():
            continue
        best = min(best, qp(seg))
    return best


TINY = [
    (seed, h, k, smooth, anchor, monotone)
    for seed, (h, k) in enumerate([(2, 4), (3, 3), (4, 3), (4, 4), (5, 3), (3, 4)])
    for smooth, anchor in ((1.0, True), (30.0, False))
    for monotone in (False, True)
]


@pytest.mark.parametrize(("seed", "h", "k", "smooth", "anchor", "monotone"), TINY)
def test_branch_and_bound_equals_brute_force_on_tiny_problems(
    seed: int, h: int, k: int, smooth: float, anchor: bool, monotone: bool
) -> None:
    p = _problem(seed, h, k, smooth=smooth, anchor=anchor, monotone=monotone)
    brute = _brute_force(p)
    res = global_.solve(p, _options(solver="bnb"))
    cert = res.certificate
    assert res.status is Status.OPTIMAL, res.message
    assert cert is not None and cert.proven and cert.is_global and cert.method == "branch and bound"
    assert res.objective == pytest.approx(brute, rel=TOL["qp_rel"])
    assert cert.lower_bound <= brute * (1 + TOL["qp_rel"])
    assert cert.gap <= TOL["rtol"]
    r = res.residuals()
    assert r.max_violation() <= TOL["feasible_abs"] and r.order <= TOL["feasible_abs"]


@pytest.mark.parametrize("monotone", [False, True])
@pytest.mark.parametrize("kind", KINDS)
def test_the_tangent_bound_is_below_every_feasible_point(kind: str, monotone: bool) -> None:
    sc = make_scene(kind, 11, 12, 9)
    p = replace(
        prepare(sc.trajectory, sc.goal, smoothness=2.0, anchor=sc.anchor), monotone=monotone
    )
    chain = branch_bound.Chain.of(p)
    lo, hi = chain.root()
    rng = np.random.default_rng(5)
    h, k = p.horizon, p.goal.num_segments
    for _ in range(40):
        yhat = p.means + rng.normal(0, 3.0, p.means.shape)
        bound = branch_bound.node_bound(chain, yhat, lo, hi).value
        seg = np.sort(rng.integers(0, k, h)) if monotone else rng.integers(0, k, h)
        tau = rng.uniform(0, 1, h)
        if monotone:
            seg = np.maximum(seg, chain.first_segment)
            tau = np.maximum.accumulate(np.where(np.diff(seg, prepend=-1) == 0, tau, 0.0))
            tau = bb_local._ordered(chain, seg, tau)
        y = p.means + rng.normal(0, 1.0, p.means.shape)
        j = p.local_objective(y, p.goal_points_local(seg, tau))
        assert bound <= j * (1 + TOL["bound_rel"])
        # The prefix that is best for these goal points is feasible too, with a lower J.
        best_y = chain.prefix_for(chain.goal_points(seg, tau))
        assert bound <= chain.objective(best_y, chain.goal_points(seg, tau)) + TOL["bound_rel"]


def test_the_tangent_bound_is_exact_at_a_robust_local_optimum() -> None:
    # A gentle curve followed closely: no waypoint gains by another segment, so L(y*) = J(y*).
    t = np.arange(1, 41) * 0.1
    traj = GaussianTrajectory(np.c_[8 * t, 0.2 * t], np.tile(0.3 * np.eye(2), (40, 1, 1)))
    goal = GoalPath(np.c_[np.linspace(-5, 60, 30), 0.02 * np.linspace(-5, 60, 30)])
    p = prepare(traj, goal, smoothness=1.0, anchor=[0.0, 0.0])
    chain = branch_bound.Chain.of(p)
    local = branch_bound.local_search(chain, p.start.segments, p.start.taus)
    b = branch_bound.node_bound(chain, local.prefix, *chain.root())
    assert b.value == pytest.approx(local.objective, rel=TOL["tight_rel"])
    assert b.value <= local.objective


def test_the_active_set_qp_equals_clarabel() -> None:
    rng = np.random.default_rng(2)
    for trial in range(30):
        n = int(rng.integers(1, 25))
        m = rng.normal(size=(n, n))
        quad = m @ m.T + 0.1 * np.eye(n)
        lin = rng.normal(0, 3, n)
        lower = np.where(rng.uniform(size=n) < 0.3, rng.uniform(0, 0.5, n), 0.0)
        links = rng.uniform(size=max(n - 1, 0)) < 0.5
        # Linked variables share their bounds (they sit on one segment).
        for i in range(n - 1):
            if links[i]:
                lower[i + 1] = lower[i]
        start = np.clip(rng.uniform(0, 1, n), lower, 1.0)
        for i in range(n - 1):
            if links[i] and start[i + 1] < start[i]:
                start[i + 1] = start[i]
        x, _ = bb_local._active_set(quad, lin, lower, np.ones(n), links, start)
        x_np, _ = bb_local._active_set_np(quad, lin, lower, np.ones(n), links, start, 500)
        assert np.allclose(x, x_np, rtol=0, atol=1e-9), trial  # the compiled twin
        v = cp.Variable(n)
        cons = [v >= lower, v <= 1] + [v[i] <= v[i + 1] for i in range(n - 1) if links[i]]
        ref = cp.Problem(cp.Minimize(0.5 * cp.quad_form(v, cp.psd_wrap(quad)) + lin @ v), cons)
        ref.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
        val = 0.5 * x @ quad @ x + lin @ x
        assert val <= ref.value + 1e-8 * max(1.0, abs(ref.value)), trial
        assert (x >= lower - 1e-12).all() and (x <= 1 + 1e-12).all()
        assert all(x[i] <= x[i + 1] + 1e-12 for i in range(n - 1) if links[i])


def _grid_minimum(
    coef: tuple[FloatArray, ...], lo: Any, hi: Any, first: tuple[int, float]
) -> float:
    r, q, u = coef
    h, k = r.shape
    # The grid holds σ_0 itself, so that only the grid's spacing separates it from the optimum.
    taus = np.union1d(np.linspace(0.0, 1.0, 4001), [first[1]])
    seg = np.repeat(np.arange(k), taus.size)
    tau = np.tile(taus, k)
    sigma = seg + tau
    values = None
    for t in range(h):
        at = r[t, seg] + q[t, seg] * (tau - u[t, seg]) ** 2
        ok = (seg >= lo[t]) & (seg <= hi[t]) & (sigma >= first[0] + first[1])
        at = np.where(ok, at, np.inf)
        values = at if values is None else at + np.minimum.accumulate(values)
    assert values is not None
    return float(values.min())


def test_the_monotone_program_equals_a_dense_grid_and_its_twin() -> None:
    rng = np.random.default_rng(7)
    for trial in range(60):
        h, k = int(rng.integers(1, 7)), int(rng.integers(1, 6))
        # Continuous pieces, as the program's callers give: one quadratic in σ per waypoint,
        # restricted to the segments, in vertex form r + q·(τ − u)².
        centre, curv = rng.uniform(0, k, h), rng.uniform(0.0, 3.0, h)
        kk = np.arange(k)
        q = np.tile(curv[:, None], (1, k))
        u = centre[:, None] - kk[None, :]
        r = np.tile(rng.uniform(0, 1, (h, 1)), (1, k))
        lo = np.maximum.accumulate(np.sort(rng.integers(0, k, h)))
        hi = np.maximum(np.sort(rng.integers(0, k, h)), lo)
        hi = np.minimum.accumulate(hi[::-1])[::-1]
        lo = np.minimum(lo, hi)
        first = (int(lo[0]), float(rng.uniform(0, 1)) if trial % 2 else 0.0)
        coef = (r, q, u)
        value, seg, tau = branch_bound.monotone_minimum_np(coef, lo, hi, first)
        twin, seg2, tau2 = branch_bound.monotone_minimum(coef, lo, hi, first)
        grid = _grid_minimum(coef, lo, hi, first)
        assert value <= grid * (1 + TOL["rounding_rel"]) + TOL["rounding_rel"]
        assert grid <= value + TOL["grid_rel"] * max(1.0, value)
        assert twin == pytest.approx(value, rel=TOL["twin_rel"], abs=TOL["twin_rel"])
        idx = np.arange(h)
        for s, t in ((seg, tau), (seg2, tau2)):
            at = float((r[idx, s] + q[idx, s] * (t - u[idx, s]) ** 2).sum())
            assert at == pytest.approx(value, rel=TOL["twin_rel"], abs=TOL["twin_rel"])
            assert (np.diff(s + t) >= -1e-12).all() and (s >= lo).all() and (s <= hi).all()


@pytest.mark.parametrize("kind", KINDS)
def test_without_smoothness_the_certificate_is_the_exact_optimum(kind: str) -> None:
    sc = make_scene(kind, 3, 30, 20)
    p = prepare(sc.trajectory, sc.goal)
    res = global_.solve(p, _options())
    exact = us_core.stitch(sc.trajectory, sc.goal, method="exact").objective.sum()
    cert = res.certificate
    assert res.status is Status.OPTIMAL and cert is not None
    assert cert.method == "per-waypoint exact" and cert.nodes == 1 and cert.is_global
    assert res.objective == pytest.approx(exact, rel=1e-9)
    assert cert.lower_bound <= res.objective and cert.gap <= TOL["rtol"]


@pytest.mark.parametrize("kind", KINDS)
def test_without_smoothness_the_monotone_certificate_is_the_dp(kind: str) -> None:
    sc = make_scene(kind, 4, 30, 20)
    p = replace(prepare(sc.trajectory, sc.goal, anchor=sc.anchor), monotone=True)
    res = global_.solve(p, _options())
    dp = solve_monotone(p)
    cert = res.certificate
    assert res.status is Status.OPTIMAL and cert is not None
    assert cert.method == "monotone dp" and cert.nodes == 1
    assert res.objective == pytest.approx(dp.objective, rel=1e-9)
    assert cert.lower_bound <= res.objective and cert.gap <= TOL["rtol"]
    assert res.residuals().order <= TOL["feasible_abs"]


@pytest.mark.parametrize("kind", KINDS)
def test_monotone_progress_orders_the_goal_points_and_costs_something(kind: str) -> None:
    sc = make_scene(kind, 8, 24, 16)
    p = prepare(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor)
    free = global_.solve(p, _options())
    mono = global_.solve(replace(p, monotone=True), _options())
    assert free.status is Status.OPTIMAL and mono.status is Status.OPTIMAL, mono.message
    assert mono.residuals().order <= TOL["feasible_abs"]
    assert free.certificate is not None
    assert mono.objective >= free.certificate.lower_bound * (1 - TOL["bound_rel"])
    arcs = np.concatenate((us_core.geometry.project(p.goal, p.anchor).arcs, mono.arcs))
    assert (np.diff(arcs) >= -TOL["feasible_abs"]).all()


@pytest.mark.parametrize("compiled", [True, False])
def test_without_smoothness_a_small_monotone_j_is_certified_optimal(
    compiled: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Found by the thread test's scenes: sparse segments (30–170 m), H = 16, w = 0, monotone,
    # J = 0.0209. With the terms as c0 + c1·τ + c2·τ² (c0 ~ 1e4·J on the 170 m segment) the
    # bound's rounding allowance was 2.8e-10, gap 1.3e-8 > rtol; in vertex form it is 1e-13.
    if compiled and bb_bound.kernels() is None:
        pytest.skip(reason="numba is not installed")
    if not compiled:
        monkeypatch.setattr(bb_bound, "_KERNELS", None)
    sc = make_scene("sparse", 542, 16, 12)
    p = replace(prepare(sc.trajectory, sc.goal), monotone=True)
    res = global_.solve(p, _options())
    cert = res.certificate
    assert cert is not None and cert.proven and cert.nodes == 1
    assert res.objective == pytest.approx(solve_monotone(p).objective, rel=TOL["rounding_rel"])
    assert res.status is Status.OPTIMAL, res.message
    assert cert.lower_bound <= res.objective and cert.gap <= SHARED["dp_gap_rel"]


def test_a_window_is_no_global_certificate() -> None:
    sc = make_scene("random", 9, 20, 30)
    p = prepare(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor)
    res = global_.solve(p, _options(window=2))
    cert = res.certificate
    assert res.status is Status.OPTIMAL and cert is not None
    assert cert.candidate_set == "window ±2" and not cert.is_global and cert.proven
    full = global_.solve(p, _options())
    assert full.certificate is not None and full.certificate.is_global
    assert full.objective <= res.objective * (1 + TOL["bound_rel"])


def arc_scene(horizon: int = 40, *, monotone: bool = False) -> JointProblem:
    """A slow drive inside a semicircular lane of 29 short segments, σ growing to 6 m.

    The points may slide along the arc, so the bound at the root is not exact and branching is
    needed (nine nodes).
    """
    ang = np.linspace(-np.pi / 2, np.pi / 2, 30)
    lane = np.vstack(
        (
            np.c_[np.linspace(-10, 0, 4)[:-1], np.full(3, -6.0)],
            np.c_[6.0 * np.cos(ang), 6.0 * np.sin(ang)],
            np.c_[np.linspace(0, -30, 5)[1:], np.full(4, 6.0)],
        )
    )
    t = np.arange(1, horizon + 1) * 0.1
    phi = -np.pi / 2 + 1.5 * t / 5.0
    means = np.c_[5.0 * np.cos(phi), 5.0 * np.sin(phi)]
    sig = 0.05 + 5.95 * (t / t[-1]) ** 2
    traj = GaussianTrajectory(means, np.einsum("t,ij->tij", sig**2, np.eye(2)))
    p = prepare(traj, GoalPath(lane), smoothness=1.0, anchor=[0.0, -5.0])
    return replace(p, monotone=monotone)


@pytest.mark.parametrize("monotone", [False, True])
def test_the_node_limit_stops_with_a_proven_partial_gap(monotone: bool) -> None:
    p = arc_scene(monotone=monotone)
    full = global_.solve(p, _options())
    assert full.status is Status.OPTIMAL and full.certificate is not None
    assert full.certificate.nodes > 1
    cut = global_.solve(p, _options(node_limit=1))
    cert = cut.certificate
    assert cut.status is Status.MAX_ITERATIONS and cert is not None
    assert cert.proven and cert.nodes == 1 and "node limit" in cut.message
    assert cert.lower_bound <= full.objective * (1 + TOL["bound_rel"])
    assert cert.gap > TOL["rtol"]
    assert cut.residuals().max_violation() <= TOL["feasible_abs"]
    # The outcome of a node limit does not depend on the clock: the same call, the same answer.
    again = global_.solve(p, _options(node_limit=1))
    assert again.certificate is not None
    assert again.objective == cut.objective and again.certificate.lower_bound == cert.lower_bound


def test_a_time_limit_is_reported_as_such() -> None:
    # A limit no search meets: the root is evaluated, then the clock stops it.
    res = global_.solve(arc_scene(), _options(time_limit=1e-9))
    assert res.status is Status.TIME_LIMIT and res.certificate is not None
    assert res.certificate.proven and "time limit" in res.message


def test_bad_options_are_input_errors() -> None:
    sc = make_scene("random", 1, 5, 5)
    from formulations import solve_joint

    for kw, match in (
        ({"solver": "gurobi"}, "solver.*unknown 'gurobi'.*auto, bnb, scip"),
        ({"rtol": 0.0}, "rtol"),
        ({"node_limit": 0}, "node_limit"),
        ({"window": -1}, "window"),
    ):
        with pytest.raises(InputError, match=match):
            solve_joint(sc.trajectory, sc.goal, backend="global", **kw)
    p = prepare(sc.trajectory, sc.goal, smoothness=1.0)
    with pytest.raises(InputError, match="turn_radius"):
        global_.solve(replace(p, turn_radius=8.0), _options())
    with pytest.raises(InputError, match="plugins.*solver='scip'"):
        solve_joint(
            sc.trajectory,
            sc.goal,
            backend="global",
            solver="bnb",
            plugins=[lambda y, g, ctx: y[:, 0] >= -1e6],
        )


@pytest.mark.parametrize("monotone", [False, True])
def test_the_compiled_kernels_equal_the_numpy_path(
    monkeypatch: pytest.MonkeyPatch, monotone: bool
) -> None:
    sc = make_scene("u_turn", 2, 30, 30)
    p = replace(
        prepare(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor), monotone=monotone
    )
    chain = branch_bound.Chain.of(p)
    rng = np.random.default_rng(3)
    k = chain.num_segments
    cases = []
    for _ in range(10):
        lo = np.sort(rng.integers(0, k // 2, p.horizon))
        hi = np.maximum(lo, np.sort(rng.integers(k // 2, k, p.horizon)))
        lo, hi = chain.propagate(lo, hi)
        cases.append((p.means + rng.normal(0, 2.0, p.means.shape), lo, hi))
    if bb_bound.kernels() is None:
        pytest.skip(reason="numba is not installed")

    def run() -> list[Any]:
        out = []
        for yhat, lo, hi in cases:
            b = branch_bound.node_bound(chain, yhat, lo, hi)
            out.append((b.value, b.segments, b.taus, bb_local._reassign(chain, yhat, lo, hi)))
        return out

    compiled = run()
    monkeypatch.setattr(bb_bound, "_KERNELS", None)
    reference = run()
    for (v1, s1, t1, (r1, q1)), (v2, s2, t2, (r2, q2)) in zip(compiled, reference, strict=True):
        assert v1 == pytest.approx(v2, rel=TOL["twin_rel"], abs=TOL["twin_rel"])
        assert np.array_equal(s1, s2) and np.allclose(t1, t2, rtol=0, atol=1e-9)
        assert np.array_equal(r1, r2) and np.allclose(q1, q2, rtol=0, atol=1e-9)
