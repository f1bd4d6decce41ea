"""``casadi`` with a turn radius: its R-free start, its NLP's written-out derivatives, the cache.

The R-free loop before the NLP comes from the exact ``banded`` back-end by default
(``turn_qp="banded"``) and must be the optimum of casadi's own loop; the NLP's gradient,
Jacobian and Hessian of the Lagrangian (J's parts written out, :func:`casadi_._derivatives`)
must be CasADi's derivatives of the same functions; an NLP taken from the per-thread cache must
give what a freshly built one gives, from any thread; the NLP started from multipliers estimated
at the convex start (``nlp_duals``) must end where the one started from none does, in no more
IPOPT iterations.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import pytest

from benchmarks.scenes import turn_scene
from formulations import (
    JointResult,
    Status,
    available_backends,
    build,
    casadi_,
    nlp_duals,
    solve_joint,
)
from tests.tolerances import TOL
from us_core import InputError

pytestmark = pytest.mark.skipif(
    "casadi" not in available_backends(), reason="casadi is not installed"
)

H = 30


def _solve(kind: str, seed: int, radius: float, **options: Any) -> JointResult:
    sc = turn_scene(kind, seed, H)
    kw = {"smoothness": 1.0, "anchor": sc.anchor, "backend": "casadi", "turn_radius": radius}
    return solve_joint(sc.trajectory, sc.goal, **kw, **options)


@pytest.mark.parametrize(
    ("kind", "seed", "radius"),
    [("u_turn", 0, 5.0), ("tight_turn", 1, 8.0), ("stop", 2, 12.0), ("breakaway", 3, 8.0)],
)
def test_the_banded_r_free_start_is_the_optimum_of_casadis_own_loop(
    kind: str, seed: int, radius: float
) -> None:
    fast = _solve(kind, seed, radius)
    own = _solve(kind, seed, radius, turn_qp="casadi")
    assert fast.extras["qp_solver"] == "banded"
    assert own.extras["qp_solver"] == "casadi"
    qp_fast, qp_own = fast.extras["qp_objective"], own.extras["qp_objective"]
    assert abs(qp_fast - qp_own) <= TOL["banded_rel"] * max(1.0, abs(qp_own))
    for res in (fast, own):
        assert res.status is Status.OPTIMAL
        assert not res.residuals().violations()


def test_a_bad_turn_qp_is_an_input_error_naming_it() -> None:
    with pytest.raises(InputError, match="turn_qp.*banded, casadi"):
        _solve("u_turn", 0, 5.0, turn_qp="osqp")


def test_the_r_free_loop_without_a_turn_radius_stays_qpsols() -> None:
    sc = turn_scene("sparse", 4, H)
    res = solve_joint(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, backend="casadi")
    assert res.status is Status.OPTIMAL
    assert "banded" not in res.message
    assert "qp_solver" not in res.extras


@pytest.mark.parametrize("monotone", [False, True])
def test_the_written_out_derivatives_are_casadis_own(monotone: bool) -> None:
    import casadi as ca

    h = 6
    pattern = build.pattern(h)
    n = pattern.n
    rng = np.random.default_rng(7)
    x = ca.SX.sym("x", n)
    pdata = ca.SX.sym("P", pattern.nnz)
    q = ca.SX.sym("q", n)
    r = ca.SX.sym("r")
    p = ca.vertcat(pdata, q, r)
    f = casadi_._quadratic(pattern, x, pdata, q)
    pts = ca.reshape(x[: 2 * h], 2, h)
    a, b = pts[:, 1:-1] - pts[:, :-2], pts[:, 2:] - pts[:, 1:-1]
    rows = [ca.sum1(a * b).T / ca.sqrt(ca.sum1(a * a) * ca.sum1(b * b) + 1e-12).T]
    rows.append(r * ca.sum1(a * a).T)
    if monotone:
        rows += casadi_._order_rows(h, x)
    g = ca.vertcat(*rows)
    given = casadi_._derivatives(pattern, x, p, f, g, pdata, q)
    lam_f, lam_g = ca.SX.sym("lf"), ca.SX.sym("lg", g.shape[0])
    lagrangian = lam_f * f + ca.dot(lam_g, g)
    hess = ca.Function("h", [x, p, lam_f, lam_g], [ca.triu(ca.hessian(lagrangian, x)[0])])
    grad = ca.Function("g", [x, p], [ca.gradient(f, x)])
    jac = ca.Function("j", [x, p], [ca.jacobian(g, x)])
    for _ in range(3):
        xv = rng.normal(size=n)
        pv = np.concatenate((rng.normal(size=pattern.nnz), rng.normal(size=n), [0.3]))
        lf, lg = float(rng.normal()), rng.normal(size=g.shape[0])
        scale = 1.0 + float(np.abs(pv).max()) * (1.0 + float(np.abs(xv).max())) ** 2
        got = np.array(given["hess_lag"](xv, pv, lf, lg))
        want = np.array(hess(xv, pv, lf, lg))
        assert np.abs(got - want).max() <= TOL["closed_form"] * scale
        assert np.abs(np.array(given["grad_f"](xv, pv)[1]) - np.array(grad(xv, pv))).max() <= (
            TOL["closed_form"] * scale
        )
        assert np.abs(np.array(given["jac_g"](xv, pv)[1]) - np.array(jac(xv, pv))).max() <= (
            TOL["closed_form"] * scale
        )


@pytest.mark.parametrize(
    ("anchored", "fine", "monotone"), [(True, False, False), (False, True, True)]
)
def test_ipopt_is_given_the_derivatives_of_the_nlp_it_solves(
    anchored: bool, fine: bool, monotone: bool
) -> None:
    import casadi as ca

    h = 7
    chain = h + (1 if anchored else 0)
    kept = tuple(i for i in range(chain) if i not in (2, 3))  # two points dropped
    fn = casadi_.nlp_function(h, anchored, kept, 1e-8, 50, monotone, fine)[0]
    oracle = fn.oracle()
    n, m = oracle.size1_in(0), oracle.size1_out(1)
    x, p = ca.SX.sym("x", n), ca.SX.sym("p", oracle.size1_in(1))
    f, g = oracle(x, p)
    lam_f, lam_g = ca.SX.sym("lf"), ca.SX.sym("lg", m)
    lagrangian = lam_f * f + ca.dot(lam_g, g)
    want = ca.Function("h", [x, p, lam_f, lam_g], [ca.triu(ca.hessian(lagrangian, x)[0])])
    used = fn.get_function("nlp_hess_l")
    rng = np.random.default_rng(3)
    for _ in range(3):
        xv, pv = rng.normal(size=n), rng.normal(size=oracle.size1_in(1))
        pv[-1] = 0.05  # 1/(2R)
        lf, lg = float(rng.normal()), rng.normal(size=m)
        a, b = np.array(used(xv, pv, lf, lg)), np.array(want(xv, pv, lf, lg))
        assert np.abs(a - b).max() <= TOL["closed_form"] * (1.0 + np.abs(b).max())


def _same(a: JointResult, b: JointResult) -> bool:
    return (
        a.status is b.status
        and np.array_equal(a.prefix, b.prefix)
        and np.array_equal(a.segments, b.segments)
        and a.objective == b.objective
    )


def test_a_cached_nlp_gives_what_a_fresh_one_gives_from_any_thread() -> None:
    # Stops: coincident waypoints, so each scene's NLP keeps a thinning of its own.
    cases = [("stop", s, r) for s in range(3) for r in (5.0, 8.0)]
    fresh = [_solve(*c) for c in cases]  # first call of each thinning: built here
    again = [_solve(*c) for c in cases]  # the same NLPs from this thread's cache
    assert any(r.extras["kept_points"] < H + 1 for r in fresh)  # a thinning in play
    for a, b in zip(fresh, again, strict=True):
        assert a.status is Status.OPTIMAL
        assert _same(a, b)

    def twice(order: list[int]) -> list[tuple[int, JointResult]]:
        # Each thread builds its own NLPs on its first pass and reuses them on the second.
        return [(i, _solve(*cases[i])) for _ in range(2) for i in order]

    orders = [list(np.random.default_rng(k).permutation(len(cases))) for k in range(4)]
    with ThreadPoolExecutor(4) as pool:
        done = list(pool.map(twice, orders))
    assert all(_same(res, fresh[i]) for batch in done for i, res in batch)


_WARM_CASES = [
    ("u_turn", 0, 5.0),
    ("tight_turn", 1, 8.0),
    ("stop", 2, 12.0),
    ("breakaway", 3, 8.0),
    ("sparse", 4, 5.0),
    ("u_turn", 5, 12.0),
]


def test_the_nlp_from_estimated_multipliers_ends_where_the_cold_one_does() -> None:
    warm = [_solve(*c) for c in _WARM_CASES]
    cold = [_solve(*c, nlp_duals=False) for c in _WARM_CASES]
    for a, b in zip(warm, cold, strict=True):
        assert a.status is Status.OPTIMAL
        assert b.status is Status.OPTIMAL
        assert not a.residuals().violations()
        # The estimate fitted its start (else that start goes to the cold variant) ...
        assert a.extras["nlp_dual_fit"] <= casadi_._POOR_FIT
        assert np.isnan(b.extras["nlp_dual_fit"])
        # ... and IPOPT ended at the same point, to its tolerance.
        assert abs(a.objective - b.objective) <= TOL["nlp_warm_rel"] * max(1.0, abs(b.objective))
        assert np.abs(a.prefix - b.prefix).max() <= TOL["nlp_warm_abs"]
    its_warm = sum(r.extras["nlp_iterations"] for r in warm)
    its_cold = sum(r.extras["nlp_iterations"] for r in cold)
    assert its_warm <= its_cold


def test_the_multiplier_estimate_finds_the_active_rows_and_their_signs() -> None:
    import casadi as ca

    # Rows g = x: row 0 at its upper bound, row 1 at its lower one, row 2 inactive (1 from its
    # bound, over 2 % of its scale); x_2 at its upper bound. Stationarity ∇J + λ_g + λ_x = 0.
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 1)
    jac_g = ca.Function("jac_g", [x, p], [x, ca.jacobian(x, x)])
    inf = np.inf
    limits = {
        "lbg": np.array([-inf, 0.0, -inf]),
        "ubg": np.array([0.0, inf, 0.0]),
        "lbx": np.full(3, -inf),
        "ubx": np.array([inf, inf, -1.0]),
    }
    x0 = np.array([0.0, 0.0, -1.0])

    def estimate(at: np.ndarray, grad: list[float]) -> tuple[np.ndarray, np.ndarray, float]:
        return nlp_duals.dual_start(jac_g, at, np.zeros(1), np.array(grad), limits, np.ones(3))

    lam_g, lam_x, fit = estimate(x0, [-1.0, 2.0, -0.5])
    assert np.abs(lam_g - [1.0, -2.0, 0.0]).max() <= TOL["rounding"]
    assert np.abs(lam_x - [0.0, 0.0, 0.5]).max() <= TOL["rounding"]
    assert fit <= TOL["rounding"]
    # A gradient that pushes out of the active rows has no multipliers of the right sign:
    # none, and the whole gradient left over.
    lam_g, lam_x, fit = estimate(x0, [1.0, -2.0, 0.5])
    assert not lam_g.any() and not lam_x.any()
    assert abs(fit - 1.0) <= TOL["rounding"]  # ‖∇J‖ = √5.25 > 1
    # Nothing active: no multipliers (and no empty least-squares problem).
    lam_g, lam_x, fit = estimate(np.array([-1.0, 1.0, -2.0]), [0.3, 0.4, 0.0])
    assert not lam_g.any() and not lam_x.any()
    assert abs(fit - 0.5) <= TOL["rounding"]  # ‖∇J‖ = 0.5, relative to max(1, ‖∇J‖)
