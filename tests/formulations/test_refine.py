"""Exact polish of the τ-bounded QP against an interior-point solver and the KKT conditions."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from benchmarks.scenes import KINDS, make_scene
from formulations import Status, banded, build, refine, solve_joint
from formulations.problem import prepare
from tests.tolerances import TOL
from us_core import GaussianTrajectory


def _qp(kind: str, seed: int, w: float, lam_zero: bool = False):
    sc = make_scene(kind, seed, horizon=30, segments=40)
    p = prepare(sc.trajectory, sc.goal, smoothness=w, anchor=sc.anchor)
    lam = p.lambdas.copy()
    if lam_zero:
        lam[:5] = 0.0
    a, d = p.segment_arrays(p.start.segments)
    terms = [
        build.prior_term(p.means, p.precisions),
        build.goal_term(lam, a, d),
        build.smoothness_term(p.horizon, w, p.anchor_local),
    ]
    return build.Pattern(build.num_variables(p.horizon), terms), build.assemble(terms)


def _reference(qp: build.QPData) -> float:
    x = cp.Variable(qp.P.shape[0])
    h = qp.horizon
    full = qp.full_hessian().toarray()
    full = 0.5 * (full + full.T)
    prob = cp.Problem(
        cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(full)) + qp.q @ x),
        [x[2 * h :] >= 0, x[2 * h :] <= 1],
    )
    prob.solve(
        solver=cp.CLARABEL,
        tol_gap_abs=TOL["reference_solver"],
        tol_gap_rel=TOL["reference_solver"],
        tol_feas=TOL["reference_solver"],
    )
    return float(prob.value) + qp.constant


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("start", ["zeros", "clipped_free"])
def test_refine_reaches_the_optimum(kind: str, start: str) -> None:
    pattern, qp = _qp(kind, 2, w=2.0)
    kkt = refine.BandedKKT(pattern)
    n = pattern.n
    if start == "zeros":
        x0 = np.zeros(n)
    else:
        x0 = np.linalg.solve(qp.full_hessian().toarray(), -qp.q)  # ignores the bounds
    out = kkt.refine(qp.P.data, qp.q, x0)
    assert out.ok
    h = qp.horizon
    tau = out.x[2 * h :]
    assert (tau >= 0).all() and (tau <= 1).all()
    # KKT by a second computation: the gradient (dense) vanishes on y and free τ, and points
    # outward at active bounds.
    grad = qp.full_hessian() @ out.x + qp.q
    scale = max(1.0, np.abs(qp.q).max())
    assert np.abs(grad[: 2 * h]).max() <= TOL["kkt_rel"] * scale
    free = (tau > 0) & (tau < 1)
    assert np.abs(grad[2 * h :][free]).max(initial=0.0) <= TOL["kkt_rel"] * scale
    assert (grad[2 * h :][tau == 0] >= -TOL["kkt_rel"] * scale).all()
    assert (grad[2 * h :][tau == 1] <= TOL["kkt_rel"] * scale).all()
    assert qp.objective(out.x) == pytest.approx(_reference(qp), rel=TOL["reference_rel"])


def test_projected_newton_from_a_poor_guess_and_inert_tau() -> None:
    # Without duals to seed the primal-dual steps, projected Newton finds the active set.
    pattern, qp = _qp("random", 3, w=5.0, lam_zero=True)
    kkt = refine.BandedKKT(pattern)
    out = kkt.refine(qp.P.data, qp.q, np.full(pattern.n, 0.5), max_iter=1)
    assert out.ok and out.iterations > 1
    assert qp.objective(out.x) == pytest.approx(_reference(qp), rel=TOL["reference_rel"])
    # τ of waypoints with λ = 0 is left where it was (it does not enter J).
    np.testing.assert_allclose(out.x[2 * qp.horizon :][:5], 0.5)


def test_gradient_matches_the_dense_product() -> None:
    pattern, qp = _qp("random", 0, w=1.0)
    kkt = refine.BandedKKT(pattern)
    x = np.random.default_rng(0).normal(size=pattern.n)
    np.testing.assert_allclose(
        kkt.gradient_original(qp.P.data, qp.q, x),
        qp.full_hessian() @ x + qp.q,
        rtol=TOL["rounding"],
        atol=TOL["rounding"] * np.abs(qp.q).max(),
    )


def test_order_pairs_and_general_bounds_against_the_reference() -> None:
    pattern, qp = _qp("sparse", 1, w=1.0)
    h = qp.horizon
    kkt = refine.BandedKKT(pattern)
    lo = np.zeros(h)
    lo[0] = 0.4
    pairs = np.stack((np.arange(h - 1), np.arange(1, h)), axis=1)
    out = kkt.refine(qp.P.data, qp.q, np.zeros(pattern.n), lower=lo, pairs=pairs)
    assert out.ok and not out.error and out.working is not None
    tau = out.x[2 * h :]
    assert (tau >= lo).all() and (np.diff(tau) >= 0).all() and out.working.pairs.any()
    x = cp.Variable(pattern.n)
    full = qp.full_hessian().toarray()
    cons = [x[2 * h :] >= lo, x[2 * h :] <= 1, x[2 * h + 1 :] >= x[2 * h : -1]]
    prob = cp.Problem(
        cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(0.5 * (full + full.T))) + qp.q @ x), cons
    )
    tight = TOL["reference_solver"]
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=tight, tol_gap_rel=tight, tol_feas=tight)
    ref = float(prob.value) + qp.constant
    assert qp.objective(out.x) <= ref + TOL["reference_rel"] * max(1.0, abs(qp.constant))
    # The working set it returns re-solves the same problem in one iteration.
    again = kkt.refine(qp.P.data, qp.q, out.x, lower=lo, pairs=pairs, working=out.working)
    assert again.ok and again.iterations == 1
    np.testing.assert_allclose(again.x, out.x, rtol=0, atol=TOL["solution_abs"])


def test_a_failed_factorisation_is_reported(monkeypatch) -> None:
    pattern, qp = _qp("random", 0, w=1.0)
    kkt = refine.BandedKKT(pattern)
    monkeypatch.setattr(refine, "_PBTRF", lambda ab, lower: (ab, 1))
    out = kkt.refine(qp.P.data, qp.q, np.zeros(pattern.n))
    assert not out.ok and out.error == "the banded factorisation failed"


# --- the polish under monotone progress ----------------------------------------------------------


def _ordered_reference(qp: build.QPData, order: build.Order) -> float:
    x = cp.Variable(qp.P.shape[0])
    h = qp.horizon
    full = qp.full_hessian().toarray()
    full = 0.5 * (full + full.T)
    tau = x[2 * h :]
    cons = [tau >= order.tau_lower, tau <= order.tau_upper]
    if h >= 2 and order.same.any():
        same = np.flatnonzero(order.same)
        cons.append(tau[same] <= tau[same + 1])
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(full)) + qp.q @ x), cons)
    prob.solve(
        solver=cp.CLARABEL,
        tol_gap_abs=TOL["reference_solver"],
        tol_gap_rel=TOL["reference_solver"],
        tol_feas=TOL["reference_solver"],
    )
    return float(prob.value) + qp.constant


def _ordered_qp(kind: str, seed: int, w: float, lam_zero: bool = False):
    """A joint QP with a monotone assignment: the exact monotone one, some segments merged.

    The trajectory is driven backwards (its waypoints in reverse order), so that the order
    binds: the goal points must advance while the means retreat.
    """
    sc = make_scene(kind, seed, horizon=30, segments=40)
    tr = sc.trajectory
    back = GaussianTrajectory(tr.means[::-1].copy(), tr.covariances[::-1].copy())
    p = prepare(back, sc.goal, smoothness=w, anchor=sc.anchor, monotone=True)
    seg = p.start.segments.copy()
    seg[5:12] = seg[5]  # a longer run on one segment: more order rows bind
    seg = np.maximum.accumulate(seg)
    lam = p.lambdas.copy()
    if lam_zero:
        lam[3:8] = 0.0
    a, d = p.segment_arrays(seg)
    terms = [
        build.prior_term(p.means, p.precisions),
        build.goal_term(lam, a, d),
        build.smoothness_term(p.horizon, w, p.anchor_local),
    ]
    order = p.order(seg)
    assert order is not None
    return build.Pattern(build.num_variables(p.horizon), terms), build.assemble(terms), order


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("w", [0.0, 2.0])
@pytest.mark.parametrize("start", ["zeros", "reversed", "unconstrained"])
def test_ordered_refine_reaches_the_optimum(kind: str, w: float, start: str) -> None:
    pattern, qp, order = _ordered_qp(kind, 2, w)
    n, h = pattern.n, qp.horizon
    if start == "zeros":
        x0 = np.zeros(n)
    elif start == "reversed":  # τ's decreasing: every row violated
        x0 = np.concatenate((np.zeros(2 * h), np.linspace(1, 0, h)))
    else:
        x0 = np.linalg.solve(qp.full_hessian().toarray(), -qp.q)  # ignores every constraint
    out = refine.banded_kkt(h).refine_ordered(qp.P.data, qp.q, x0, order)
    assert out.ok, out
    tau = out.x[2 * h :]
    assert order.violation(tau) == 0.0
    # KKT by a second computation: the dense gradient vanishes on y, and the objective equals
    # an interior-point solve of the same constrained QP.
    grad = qp.full_hessian() @ out.x + qp.q
    scale = max(1.0, np.abs(qp.q).max())
    assert np.abs(grad[: 2 * h]).max() <= TOL["kkt_rel"] * scale
    assert qp.objective(out.x) == pytest.approx(
        _ordered_reference(qp, order), rel=TOL["reference_rel"]
    )


def test_the_order_binds_in_these_qps() -> None:
    # Not the box-bounded polish in disguise: where the order binds, J is above the box optimum.
    raised = 0
    for kind in KINDS:
        pattern, qp, order = _ordered_qp(kind, 2, 2.0)
        h = qp.horizon
        x0 = np.zeros(pattern.n)
        ordered = refine.banded_kkt(h).refine_ordered(qp.P.data, qp.q, x0, order)
        boxed = refine.BandedKKT(pattern).refine(qp.P.data, qp.q, x0)
        assert ordered.ok and boxed.ok
        assert qp.objective(ordered.x) >= qp.objective(boxed.x) * (1 - TOL["reference_rel"])
        raised += qp.objective(ordered.x) > qp.objective(boxed.x) * (1 + 1e-6)
    assert raised == len(KINDS)


def test_ordered_refine_with_inert_taus() -> None:
    # τ's with λ_t = 0 do not enter J: they are left out and set to the least value in order.
    pattern, qp, order = _ordered_qp("u_turn", 1, w=1.0, lam_zero=True)
    h = qp.horizon
    out = refine.banded_kkt(h).refine_ordered(qp.P.data, qp.q, np.zeros(pattern.n), order)
    assert out.ok
    tau = out.x[2 * h :]
    assert order.violation(tau) == 0.0
    for t in range(3, 8):
        low = order.tau_lower[t]
        expect = max(low, tau[t - 1]) if t > 0 and order.same[t - 1] else low
        assert tau[t] == expect
    assert qp.objective(out.x) == pytest.approx(
        _ordered_reference(qp, order), rel=TOL["reference_rel"]
    )


def test_ordered_refine_reports_failure_rather_than_guess() -> None:
    pattern, qp, order = _ordered_qp("random", 3, w=5.0)
    h = qp.horizon
    x0 = np.concatenate((np.zeros(2 * h), np.linspace(1, 0, h)))
    out = refine.banded_kkt(h).refine_ordered(qp.P.data, qp.q, x0, order, max_iter=1)
    full = refine.banded_kkt(h).refine_ordered(qp.P.data, qp.q, x0, order)
    assert full.ok and full.iterations > 1  # one step is not enough from there ...
    assert not out.ok and out.iterations == 1  # ... and the capped run says so


@pytest.mark.skipif(
    banded.kernel_in_use() != "numba", reason="the compiled polish needs the 'fast' extra (numba)"
)
def test_the_osqp_polish_compiled_is_the_numpy_polish(monkeypatch: pytest.MonkeyPatch) -> None:
    from formulations.osqp_ import OsqpJointSolver

    real = OsqpJointSolver._polish_compiled
    ran: list[bool] = []

    def spy(self: OsqpJointSolver, x: np.ndarray, y: np.ndarray | None) -> refine.Refined | None:
        out = real(self, x, y)
        ran.append(out is not None and out.ok)
        return out

    for i in range(8):
        sc = make_scene(KINDS[i % 4], 40 + i, horizon=30, segments=40)
        kw = {"smoothness": float(i % 3), "anchor": sc.anchor if i % 2 else None}
        monkeypatch.setattr(OsqpJointSolver, "_polish_compiled", spy)
        fast = solve_joint(sc.trajectory, sc.goal, backend="osqp", **kw)
        monkeypatch.setattr(OsqpJointSolver, "_polish_compiled", lambda self, x, y: None)
        slow = solve_joint(sc.trajectory, sc.goal, backend="osqp", **kw)
        assert fast.status is slow.status is Status.OPTIMAL, (fast.message, slow.message)
        assert fast.objective == pytest.approx(slow.objective, rel=TOL["numba"])
        assert fast.residuals().objective_error <= TOL["objective_error"]
    assert ran and all(ran)
