"""The banded back-end: exact against osqp, cvxpy, closed forms and the monotone DP.

Every claim is checked by a second method: J against the other back-ends on the benchmark's
scenes, against the sum of the exact per-waypoint optima without smoothness (CONTRACT §3) and
against the exact monotone dynamic program; the solution against the dense gradient of the QP
of :mod:`formulations.build` (stationarity and the signs at the bounds and order pairs). Then
warm starts, statuses, input errors and threads. Both kernels (numba when installed, numpy).
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import us_core
from benchmarks.bench_formulations import scenes as benchmark_scenes
from benchmarks.scenes import KINDS, make_scene
from formulations import JointResult, Status, banded, build, refine, solve_joint
from formulations.monotone import solve_monotone
from formulations.options import parse
from formulations.problem import JointProblem, prepare
from tests.formulations.test_monotone import FOLDING, LANES, MOTIONS, make
from tests.tolerances import TOL
from us_core import InputError, StitchParams
from us_core import _kernels as us_kernels

KERNELS = ["numpy"] + (["numba"] if banded.kernel_in_use() == "numba" else [])


def _solve(problem: JointProblem, kernel: str, **options: Any) -> JointResult:
    return banded.solve(problem, parse("banded", {"kernel": kernel, **options}, banded.OPTIONS))


def _monotone(problem: JointProblem) -> JointProblem:
    return dataclasses.replace(problem, monotone=True)


def _constraints(res: JointResult) -> banded.Order:
    p = res.problem
    assert p is not None
    arc = None
    if p.monotone and p.anchor is not None:
        arc = p.anchor_arc
    return banded.order_constraints(
        p.goal, res.segments, p.lambdas, monotone=p.monotone, anchor_arc=arc
    )


def _qp(res: JointResult) -> tuple[build.QPData, np.ndarray]:
    """The QP of the result's assignment and the result's x in its order (local frame)."""
    p = res.problem
    assert p is not None
    a, d = p.segment_arrays(res.segments)
    terms = [
        build.prior_term(p.means, p.precisions),
        build.goal_term(p.lambdas, a, d),
        build.smoothness_term(p.horizon, p.smoothness, p.anchor_local),
    ]
    x = np.concatenate(((res.prefix - p.origin).ravel(), res.taus))
    return build.assemble(terms), x


def _check_kkt(res: JointResult) -> None:
    """KKT of the result's QP by the dense gradient (a second computation of the optimum)."""
    qp, x = _qp(res)
    h = qp.horizon
    grad = qp.full_hessian() @ x + qp.q
    tol = TOL["banded_kkt_rel"] * max(1.0, np.abs(qp.q).max(), np.abs(qp.P.data).max())
    order = _constraints(res)
    tau, g = res.taus, grad[2 * h :]
    live = ~order.inert
    assert np.abs(grad[: 2 * h]).max() <= tol
    assert (tau >= order.lower - TOL["rounding"]).all() and (tau <= order.upper).all()
    # Groups of τ's tied by order pairs (τ_s = τ_u); a lone τ is a group of one.
    label = np.arange(h)
    for s, u in order.pairs:
        if tau[u] - tau[s] <= TOL["rounding"]:
            label[label == label[u]] = label[s]
    for lab in np.unique(label[live]):
        members = np.flatnonzero((label == lab) & live)
        _check_group(g[members], tau[members[0]], order.lower[members], order.upper[members], tol)


def _check_group(g: np.ndarray, value: float, lo: np.ndarray, hi: np.ndarray, tol: float) -> None:
    """KKT of a run of τ's tied at ``value`` by order pairs, from its gradient ``g``.

    With partial sums S_k of g, stationarity reads ν_k = L_k − U_k − S_k for the pairs'
    multipliers ν ≥ 0, L and U the running sums of the lower and upper bounds' multipliers
    (≥ 0, only on members at that bound), and S_m = L_m − U_m. Such multipliers exist exactly
    when the conditions below hold (the bound multipliers placed as late or early as allowed).
    """
    s = np.cumsum(g)
    at_lo = value <= lo + TOL["rounding"]
    at_up = value >= hi - TOL["rounding"]
    if at_lo.any() and at_up.any():
        return  # pinned (equal bounds): any gradient is balanced by the bounds
    if at_up.any():
        last = int(np.flatnonzero(at_up)[-1])
        assert (s[:last] <= tol).all() and (s[last:] <= s[-1] + tol).all() and s[-1] <= tol
    elif at_lo.any():
        first = int(np.flatnonzero(at_lo)[0])
        assert (s[:first] <= tol).all() and (s <= s[-1] + tol).all() and s[-1] >= -tol
    else:
        assert abs(s[-1]) <= tol and (s[:-1] <= tol).all()


def _audit(res: JointResult) -> None:
    assert res.status is Status.OPTIMAL, res.message
    assert res.backend == "banded"
    r = res.residuals()
    assert r.objective_error <= TOL["objective_error"]
    assert r.tau_bounds == 0.0 and r.goal_points <= TOL["feasible_abs"]
    assert r.order == 0.0
    assert r.max_violation() <= TOL["feasible_abs"]
    assert res.setup_time > 0 and res.solve_time > 0
    _check_kkt(res)


# --- the same J as the other back-ends --------------------------------------------------------


@pytest.mark.parametrize("kernel", KERNELS)
def test_same_j_as_osqp_and_cvxpy_on_every_benchmark_scene(kernel: str) -> None:
    w = 1.0
    for sc in benchmark_scenes(24):
        res = solve_joint(
            sc.trajectory, sc.goal, smoothness=w, anchor=sc.anchor, backend="banded", kernel=kernel
        )
        _audit(res)
        assert res.extras["kernel"] == kernel
        for other in ("osqp", "cvxpy"):
            ref = solve_joint(sc.trajectory, sc.goal, smoothness=w, anchor=sc.anchor, backend=other)
            assert ref.status is Status.OPTIMAL, ref.message
            assert res.objective == pytest.approx(ref.objective, rel=TOL["banded_rel"])


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("kind", KINDS)
def test_without_smoothness_j_is_the_sum_of_the_exact_optima(kernel: str, kind: str) -> None:
    for seed in range(3):
        sc = make_scene(kind, seed)
        res = solve_joint(sc.trajectory, sc.goal, backend="banded", kernel=kernel)
        _audit(res)
        exact = us_core.stitch(sc.trajectory, sc.goal, method="exact")
        alternating = us_core.stitch(sc.trajectory, sc.goal, method="alternating")
        assert res.objective == pytest.approx(exact.objective.sum(), rel=TOL["closed_form"])
        assert res.objective <= alternating.objective.sum() * (1 + TOL["order_rel"])
        scale = 1.0 + np.abs(sc.goal.points).max()
        assert np.abs(res.prefix - exact.prefix).max() <= TOL["closed_form"] * scale


@settings(max_examples=25, deadline=None)
@given(
    kind=st.sampled_from(KINDS),
    seed=st.integers(0, 10_000),
    horizon=st.integers(1, 40),
    segments=st.integers(1, 50),
    w=st.sampled_from([0.0, 0.1, 1.0, 30.0]),
    anchored=st.booleans(),
    kernel=st.sampled_from(KERNELS),
)
def test_exact_against_osqp_and_the_dense_gradient(
    kind: str, seed: int, horizon: int, segments: int, w: float, anchored: bool, kernel: str
) -> None:
    sc = make_scene(kind, seed, horizon, segments)
    anchor = sc.anchor if anchored else None
    res = solve_joint(
        sc.trajectory, sc.goal, smoothness=w, anchor=anchor, backend="banded", kernel=kernel
    )
    _audit(res)
    ref = solve_joint(sc.trajectory, sc.goal, smoothness=w, anchor=anchor, backend="osqp")
    assert ref.status is Status.OPTIMAL, ref.message
    assert res.objective == pytest.approx(ref.objective, rel=TOL["banded_rel"])


@pytest.mark.skipif(len(KERNELS) < 2, reason="numba is not installed or is disabled")
@pytest.mark.parametrize("monotone", [False, True])
def test_the_kernels_agree(monotone: bool) -> None:
    for i in range(8):
        sc = make_scene(KINDS[i % 4], 40 + i, 60, 90)
        p = prepare(sc.trajectory, sc.goal, smoothness=float(i % 3), anchor=sc.anchor)
        if monotone:
            p = _monotone(p)
        a, b = _solve(p, "numpy"), _solve(p, "numba")
        assert a.status is b.status is Status.OPTIMAL
        assert np.array_equal(a.segments, b.segments) and a.iterations == b.iterations
        assert b.objective == pytest.approx(a.objective, rel=TOL["numba"])
        scale = 1.0 + np.abs(sc.goal.points).max()
        assert np.abs(a.prefix - b.prefix).max() <= TOL["numba"] * scale


# --- the compiled loop ------------------------------------------------------------------------

compiled_loop = pytest.mark.skipif(
    "numba" not in KERNELS, reason="the compiled loop needs the 'fast' extra (numba)"
)


@compiled_loop
def test_the_compiled_projection_is_us_cores() -> None:
    from formulations import _banded_loop_numba as lp
    from us_core.geometry import project_indices

    rng = np.random.default_rng(7)
    for i in range(40):
        sc = make_scene(KINDS[i % 4], 900 + i, 30, 12 + i)
        g = sc.goal
        rows = [a[0] for a in g.packed.kernel_arrays[:5]]
        origin = sc.trajectory.means[0].copy()
        # Means, points near them, vertices and midpoints (ties between two segments).
        picks = rng.integers(0, g.points.shape[0] - 1, 30)
        for pts in (
            sc.trajectory.means,
            sc.trajectory.means + rng.normal(0.0, 3.0, (30, 2)),
            g.points[picks],
            0.5 * (g.points[picks] + g.points[picks + 1]),
        ):
            seg, tau = np.empty(30, np.int64), np.empty(30)
            k = g.num_segments
            project: Any = lp.project  # numba dispatchers
            boxes: Any = lp.boxes
            box = boxes(*rows[:4], k)
            project(pts - origin, origin, *rows, k, box, seg, tau, np.empty(k), np.empty(k))
            want_seg, want_tau = project_indices(g, np.ascontiguousarray(pts - origin) + origin)
            np.testing.assert_array_equal(seg, want_seg)
            np.testing.assert_array_equal(tau, want_tau)


@compiled_loop
def test_the_compiled_loop_is_the_python_loop(monkeypatch) -> None:
    """The loop as one compiled call against the same loop in Python with the same kernel."""
    problems = []
    for i in range(24):
        sc = make_scene(KINDS[i % 4], 300 + i, 30, 40)
        problems.append(
            prepare(
                sc.trajectory, sc.goal, smoothness=float(i % 3), anchor=sc.anchor if i % 2 else None
            )
        )
    real = banded._solve_compiled
    ran: list[bool] = []

    def spy(*args: Any) -> JointResult | None:
        out = real(*args)
        ran.append(out is not None)
        return out

    monkeypatch.setattr(banded, "_solve_compiled", spy)
    fast = [_solve(p, "numba") for p in problems]
    assert all(ran) and len(ran) == len(problems)
    monkeypatch.setattr(banded, "_solve_compiled", lambda *args: None)  # the Python loop
    slow = [_solve(p, "numba") for p in problems]
    for a, b in zip(fast, slow, strict=True):
        assert a.status is b.status is Status.OPTIMAL, (a.message, b.message)
        # J is summed by the kernel: the same to rounding (a round whose J ties the last one
        # to rounding may then be kept or not, with the same J).
        assert a.objective == pytest.approx(b.objective, rel=TOL["numba"])
        assert a.solver_objective == pytest.approx(b.solver_objective, rel=TOL["numba"])
        assert a.residuals().objective_error <= TOL["objective_error"]
        assert a.extras["kernel"] == "numba"
        _check_kkt(a)


@pytest.mark.parametrize("steps", [None, 1])
def test_the_numpy_loop_is_the_python_loop(monkeypatch, steps: int | None) -> None:
    """The loop in y alone (formulations.banded_loop) against the Python loop, both numpy.

    ``steps=1``: one active-set step per round, then projected Newton on the whole QP (the
    loop's fallback) in most rounds.
    """
    from formulations import banded_loop

    if steps is not None:
        monkeypatch.setattr(banded_loop, "_STEPS", steps)
    problems = []
    for i in range(24):
        sc = make_scene(KINDS[i % 4], 500 + i, (30, 8, 60)[i % 3], (40, 12, 90)[i % 3])
        anchor = sc.anchor if i % 2 else None
        problems.append(prepare(sc.trajectory, sc.goal, smoothness=float(i % 3), anchor=anchor))
    fast = [_solve(p, "numpy") for p in problems]
    monkeypatch.setattr(banded, "_solve_numpy_loop", lambda *args: None)  # the Python loop
    slow = [_solve(p, "numpy") for p in problems]
    fell_back = 0
    for a, b in zip(fast, slow, strict=True):
        assert a.status is b.status is Status.OPTIMAL, (a.message, b.message)
        assert a.objective == pytest.approx(b.objective, rel=TOL["exact_loop_rel"])
        assert a.solver_objective == pytest.approx(b.solver_objective, rel=TOL["exact_loop_rel"])
        assert a.residuals().objective_error <= TOL["objective_error"]
        assert a.extras["kernel"] == b.extras["kernel"] == "numpy"
        _check_kkt(a)
        fell_back += a.solver_iterations > a.iterations * (steps or banded_loop._STEPS)
    if steps == 1:
        assert fell_back > 0  # projected Newton ran


def test_the_numpy_loop_keeps_the_compiled_loops_codes() -> None:
    from formulations import banded_loop

    assert banded_loop._STEPS == 10 and banded_loop._KKT_TOL == refine._KKT_TOL
    if "numba" in KERNELS:
        from formulations import _banded_loop_numba as lp

        codes = ("CONVERGED", "FAILED_FIRST", "FAILED_LATER", "RAISED", "CAPPED")
        assert [getattr(lp, c) for c in codes] == [getattr(banded_loop, c) for c in codes]
        assert lp._STEPS == banded_loop._STEPS


# --- monotone progress -------------------------------------------------------------------------


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("lane", FOLDING)
@pytest.mark.parametrize("motion", MOTIONS)
def test_monotone_without_smoothness_is_the_exact_dp(kernel: str, lane: str, motion: str) -> None:
    for seed in range(3):
        sc = make(lane, motion, seed, horizon=30, segments=30)
        p = _monotone(prepare(sc.trajectory, sc.goal, anchor=sc.anchor if seed % 2 else None))
        res = _solve(p, kernel)
        _audit(res)
        dp = solve_monotone(p)
        assert res.objective == pytest.approx(dp.objective, rel=TOL["banded_rel"])
        assert (np.diff(res.arcs) >= 0.0).all()


def _reference(res: JointResult) -> tuple[float, float]:
    """The result's QP with its τ bounds and order pairs, by Clarabel at tight tolerances.

    Returns J and the scale of its error: the QP's constant, which the quadratic and linear
    parts cancel down to J (Clarabel's tolerances apply to those parts).
    """
    qp, _ = _qp(res)
    h = qp.horizon
    order = _constraints(res)
    x = cp.Variable(qp.P.shape[0])
    full = qp.full_hessian().toarray()
    cons = [x[2 * h :] >= order.lower, x[2 * h :] <= order.upper]
    cons += [x[2 * h + u] >= x[2 * h + s] for s, u in order.pairs]
    prob = cp.Problem(
        cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(0.5 * (full + full.T))) + qp.q @ x), cons
    )
    tight = TOL["reference_solver"]
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=tight, tol_gap_rel=tight, tol_feas=tight)
    return float(prob.value) + qp.constant, max(1.0, abs(qp.constant))


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("motion", ["stop", "between", "reverse"])
def test_monotone_with_smoothness_is_the_optimum_of_its_assignment(
    kernel: str, motion: str
) -> None:
    pairs_active = 0
    for seed, lane in enumerate(LANES):
        sc = make(lane, motion, seed, horizon=30, segments=20)
        p = _monotone(prepare(sc.trajectory, sc.goal, smoothness=2.0, anchor=sc.anchor))
        res = _solve(p, kernel)
        _audit(res)
        assert (np.diff(res.arcs) >= 0.0).all()
        ref, scale = _reference(res)
        assert abs(res.objective - ref) <= TOL["reference_rel"] * scale
        pairs_active += int(res.extras["primal"])
    # The family is not vacuous: the order pairs bind somewhere.
    assert pairs_active > 0


@settings(max_examples=30, deadline=None)
@given(
    lane=st.sampled_from(LANES),
    motion=st.sampled_from(MOTIONS),
    seed=st.integers(0, 10_000),
    horizon=st.integers(1, 30),
    segments=st.integers(1, 30),
    w=st.sampled_from([0.0, 0.5, 5.0]),
    anchored=st.booleans(),
    lambda0=st.sampled_from([0.0, 0.55, 5.0]),
    kernel=st.sampled_from(KERNELS),
)
def test_monotone_results_keep_the_order(
    lane: str,
    motion: str,
    seed: int,
    horizon: int,
    segments: int,
    w: float,
    anchored: bool,
    lambda0: float,
    kernel: str,
) -> None:
    sc = make(lane, motion, seed, horizon, segments)
    p = prepare(
        sc.trajectory,
        sc.goal,
        smoothness=w,
        anchor=sc.anchor if anchored else None,
        params=StitchParams(lambda0=lambda0),
    )
    res = _solve(_monotone(p), kernel)
    _audit(res)
    assert (np.diff(res.arcs) >= 0.0).all() and (np.diff(res.segments) >= 0).all()
    if anchored:
        assert p.anchor_arc is not None and res.arcs[0] >= p.anchor_arc
    if w == 0.0:
        assert res.objective == pytest.approx(solve_monotone(p).objective, rel=TOL["banded_rel"])


def test_an_assignment_out_of_order_admits_no_monotone_point() -> None:
    sc = make("hairpin", "reverse", 0, horizon=6, segments=10)
    s = banded.BandedJointSolver(6)
    tr = sc.trajectory
    lam = np.ones(6)
    s.setup(tr.means, tr.covariances, lam, sc.goal, [5, 5, 4, 4, 3, 3], monotone=True)
    out = s.solve()
    assert out.status is Status.INFEASIBLE and np.isnan(out.prefix).all()
    assert out.message == "goal points out of order: segment 4 at waypoint 3 after segment 5"
    s.update(monotone=False)
    assert s.solve().status is Status.OPTIMAL
    # The anchor's projection lies beyond the first goal point's segment.
    s.setup(
        tr.means, tr.covariances, lam, sc.goal, [0] * 6, anchor=sc.goal.points[3], monotone=True
    )
    out = s.solve()
    assert out.status is Status.INFEASIBLE
    assert "waypoint 1 on segment 0 lies before the anchor" in out.message


# --- warm starts -------------------------------------------------------------------------------


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("monotone", [False, True])
def test_warm_re_solve_equals_a_cold_solve(kernel: str, monotone: bool) -> None:
    sc = (
        make("hairpin", "reverse", 3, horizon=40, segments=12)
        if monotone
        else make_scene("random", 4, horizon=40, segments=40)
    )
    p = prepare(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor)
    if monotone:
        p = _monotone(p)
    seg = banded._start(p)[0]
    tr = sc.trajectory
    kw = {"smoothness": 1.0, "anchor": sc.anchor, "monotone": monotone}
    s = banded.BandedJointSolver(40, kernel=kernel)
    s.setup(tr.means, tr.covariances, p.lambdas, sc.goal, seg, **kw)
    first = s.solve()
    assert first.status is Status.OPTIMAL
    assert first.primal == monotone  # the order pairs bind in the reversing scene
    rng = np.random.default_rng(1)
    for _ in range(3):
        means = tr.means + rng.normal(0, 0.05, tr.means.shape)
        cov = tr.covariances * rng.uniform(0.9, 1.1)
        s.update(means=means, covariances=cov)
        warm = s.solve()
        fresh = banded.BandedJointSolver(40, kernel=kernel)
        fresh.setup(means, cov, p.lambdas, sc.goal, seg, **kw)
        cold = fresh.solve()
        assert warm.status is Status.OPTIMAL and cold.status is Status.OPTIMAL
        np.testing.assert_allclose(warm.prefix, cold.prefix, rtol=0, atol=TOL["solution_abs"])
        np.testing.assert_allclose(warm.taus, cold.taus, rtol=0, atol=TOL["solution_abs"])
        assert warm.objective == pytest.approx(cold.objective, rel=TOL["rounding"])
    # An unchanged active set is re-solved in one iteration from the last working set.
    s.update(means=means + 1e-9)
    assert s.solve().iterations == 1


def test_the_solver_rejects_bad_use() -> None:
    sc = make_scene("random", 4, horizon=8, segments=10)
    s = banded.BandedJointSolver(8)
    with pytest.raises(InputError, match="update.*setup"):
        s.update(means=sc.trajectory.means)
    with pytest.raises(InputError, match="solve.*setup"):
        s.solve()
    tr = sc.trajectory
    s.setup(tr.means, tr.covariances, np.ones(8), sc.goal, np.zeros(8, int))
    with pytest.raises(InputError, match="update.*unknown key.*speed.*valid: means"):
        s.update(speed=3.0)
    with pytest.raises(InputError, match="segments"):
        s.update(segments=np.full(8, 999))
    with pytest.raises(InputError, match="monotone"):
        s.update(monotone="yes")
    with pytest.raises(InputError, match="lambdas"):
        s.update(lambdas=-np.ones(8))
    with pytest.raises(InputError, match="warm_start"):
        s.warm_start(tr.means[:3], np.zeros(3))
    with pytest.raises(InputError, match="horizon"):
        banded.BandedJointSolver(0)
    with pytest.raises(InputError, match="kernel.*unknown 'fast'"):
        banded.BandedJointSolver(8, kernel="fast")


# --- statuses and options ----------------------------------------------------------------------


@pytest.mark.parametrize("kernel", KERNELS)
def test_a_failed_factorisation_is_a_solver_error(kernel: str, monkeypatch) -> None:
    sc = make_scene("random", 2, horizon=10, segments=12)
    s = banded.BandedJointSolver(10, kernel=kernel)
    tr = sc.trajectory
    s.setup(tr.means, tr.covariances, np.ones(10), sc.goal, np.zeros(10, int), smoothness=1.0)
    # A precision that is not positive definite: the banded Cholesky must fail, not guess.
    p00, p01, p11 = s._data["covariances"]
    s._data["covariances"] = (-p00, p01, p11)
    s._rebuild({"prior"})
    out = s.solve()
    assert out.status is Status.SOLVER_ERROR and out.message == "the banded factorisation failed"
    assert np.isnan(out.prefix).all() and np.isnan(out.objective)
    # Through solve_joint: a failed LAPACK factorisation ends as an error with NaN arrays.
    monkeypatch.setattr(refine, "_PBTRF", lambda ab, lower: (ab, 1))
    res = solve_joint(sc.trajectory, sc.goal, smoothness=1.0, backend="banded", kernel="numpy")
    assert res.status is Status.SOLVER_ERROR and not res.status.has_solution
    assert np.isnan(res.prefix).all() and np.isnan(res.path).all()


def test_an_active_set_still_changing_at_the_cap_is_max_iterations() -> None:
    sc = make_scene("leaves_lane", 5)  # needs many active-set steps from the exact start
    res = solve_joint(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, backend="banded")
    assert res.status is Status.OPTIMAL and res.solver_iterations > res.iterations
    capped = solve_joint(
        sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, backend="banded", max_iter=1
    )
    assert capped.status is Status.MAX_ITERATIONS
    assert "active set still changing" in capped.message
    # The capped iterate is feasible and no better than the optimum of its own assignment.
    assert capped.residuals().max_violation() <= TOL["feasible_abs"]
    exact = banded.BandedJointSolver(sc.trajectory.horizon)
    exact.setup_problem(capped.problem, capped.segments)
    best = exact.solve()
    assert best.status is Status.OPTIMAL
    assert capped.objective >= best.objective * (1 - TOL["rounding"])


def test_options_and_capabilities(monkeypatch) -> None:
    sc = make_scene("random", 1, horizon=8, segments=10)
    with pytest.raises(InputError, match="kernel.*unknown 'gpu'"):
        solve_joint(sc.trajectory, sc.goal, backend="banded", kernel="gpu")
    with pytest.raises(InputError, match="max_iter"):
        solve_joint(sc.trajectory, sc.goal, backend="banded", max_iter=0)
    with pytest.raises(InputError, match="eps_abs.*not an option of back-end 'banded'"):
        solve_joint(sc.trajectory, sc.goal, backend="banded", eps_abs=1e-3)
    turned = solve_joint(sc.trajectory, sc.goal, backend="banded", turn_radius=8.0)
    assert turned.status.has_solution and not turned.residuals().violations(), turned.message
    assert turned.extras["turn_mode"] == "convex"  # the convex mode (test_turn_radius_family)
    with pytest.raises(InputError, match="scp_tol.*> 0"):
        solve_joint(sc.trajectory, sc.goal, backend="banded", turn_radius=8.0, scp_tol=0.0)
    with pytest.raises(InputError, match="plugins.*'banded' takes no plug-ins"):
        solve_joint(sc.trajectory, sc.goal, backend="banded", plugins=[lambda y, g, c: []])
    monkeypatch.setattr(us_kernels, "USE_NUMBA", False)
    assert banded.kernel_in_use() == "numpy"
    with pytest.raises(InputError, match="kernel.*numba is not installed or is disabled"):
        solve_joint(sc.trajectory, sc.goal, backend="banded", kernel="numba")
    res = solve_joint(sc.trajectory, sc.goal, backend="banded")
    assert res.status is Status.OPTIMAL and res.extras["kernel"] == "numpy"


# --- threads -----------------------------------------------------------------------------------


@pytest.fixture
def interleave() -> Iterator[None]:
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    yield
    sys.setswitchinterval(old)


def _same(a: JointResult, b: JointResult) -> bool:
    return (
        a.status is b.status
        and np.array_equal(a.prefix, b.prefix, equal_nan=True)
        and np.array_equal(a.goal_points, b.goal_points, equal_nan=True)
        and np.array_equal(a.segments, b.segments)
        and np.array_equal(a.objective, b.objective, equal_nan=True)
        and a.iterations == b.iterations
        and a.solver_iterations == b.solver_iterations
    )


@pytest.mark.parametrize("kernel", KERNELS)
def test_four_threads_equal_the_serial_solves(kernel: str, interleave: None) -> None:
    problems = []
    for i in range(50):
        sc = make_scene(KINDS[i % 4], 500 + i, (8, 12, 16, 12, 60)[i % 5], 12 + i % 30)
        p = prepare(sc.trajectory, sc.goal, smoothness=float(i % 3), anchor=sc.anchor)
        problems.append(_monotone(p) if i % 4 == 3 else p)
    serial = [_solve(p, kernel) for p in problems]
    assert all(r.status is Status.OPTIMAL for r in serial), [r.message for r in serial]
    orders = [np.random.default_rng(k).permutation(len(problems)) for k in range(4)]
    with ThreadPoolExecutor(4) as pool:
        done = list(
            pool.map(
                lambda order: [(int(i), _solve(problems[int(i)], kernel)) for i in order], orders
            )
        )
    assert sum(not _same(r, serial[i]) for batch in done for i, r in batch) == 0
