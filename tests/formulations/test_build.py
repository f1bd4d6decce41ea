"""The pure build module: blocks summed per cost term, checked against the formula."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import us_core
from benchmarks.scenes import make_scene
from formulations import build
from tests.tolerances import TOL


def _random_terms(rng: np.random.Generator, h: int, anchored: bool, w: float):
    means = rng.normal(0, 20, (h, 2))
    a = rng.normal(0, 1, (h, 2, 2))
    prec = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(2)
    lam = rng.uniform(0, 5, h)
    starts = rng.normal(0, 20, (h, 2))
    vectors = rng.normal(0, 3, (h, 2))
    anchor = rng.normal(0, 5, 2) if anchored else None
    terms = [
        build.prior_term(means, prec),
        build.goal_term(lam, starts, vectors),
        build.smoothness_term(h, w, anchor),
    ]
    return terms, (means, prec, lam, starts, vectors, anchor)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    h=st.integers(1, 9),
    anchored=st.booleans(),
    w=st.sampled_from([0.0, 0.3, 4.0]),
)
def test_assembled_qp_equals_the_formula(seed: int, h: int, anchored: bool, w: float) -> None:
    rng = np.random.default_rng(seed)
    terms, (means, prec, lam, starts, vectors, anchor) = _random_terms(rng, h, anchored, w)
    qp = build.assemble(terms)
    y = rng.normal(0, 20, (h, 2))
    tau = rng.uniform(-0.5, 1.5, h)
    x = np.concatenate((y.ravel(), tau))
    g = starts + tau[:, None] * vectors
    direct = build.objective(y, g, means, prec, lam, smoothness=w, anchor=anchor)
    assert qp.objective(x) == pytest.approx(direct, rel=TOL["build_rel"], abs=TOL["build_abs"])
    # Each term's block alone gives its own part of J (the blocks are summed).
    parts = [
        build.objective(y, g, means, prec, np.zeros(h)),
        build.objective(y, g, np.zeros((h, 2)), np.zeros((h, 2, 2)), lam),
        build.objective(
            y, g, np.zeros((h, 2)), np.zeros((h, 2, 2)), np.zeros(h), smoothness=w, anchor=anchor
        ),
    ]
    for term, part in zip(terms, parts, strict=True):
        alone = build.assemble([term])
        assert alone.objective(x) == pytest.approx(part, rel=TOL["build_rel"], abs=TOL["build_abs"])


def test_pattern_depends_on_the_horizon_only() -> None:
    rng = np.random.default_rng(3)
    h = 7
    p1 = build.Pattern(3 * h, _random_terms(rng, h, False, 0.0)[0])
    p2 = build.Pattern(3 * h, _random_terms(rng, h, True, 2.0)[0])
    terms, _ = _random_terms(rng, h, True, 1.0)
    zero_lam = build.goal_term(np.zeros(h), np.zeros((h, 2)), np.zeros((h, 2)))
    p3 = build.Pattern(3 * h, [terms[0], zero_lam, terms[2]])
    for p in (p2, p3):
        assert np.array_equal(p.indices, p1.indices)
        assert np.array_equal(p.indptr, p1.indptr)
    # Explicit zeros are kept: the assembled P has the full pattern even with w = 0, λ = 0.
    qp = build.assemble([terms[0], zero_lam, build.smoothness_term(h, 0.0, None)])
    assert qp.P.nnz == p1.nnz
    upper = qp.P.tocoo()
    assert (upper.row <= upper.col).all()


def test_unconstrained_optimum_is_the_exact_per_waypoint_solution() -> None:
    # w = 0 and every exact τ strictly inside its segment: the QP's stationary point (a dense
    # linear solve) is us_core's exact solution, a second method for the blocks.
    sc = make_scene("random", 11, horizon=20, segments=12)
    res = us_core.stitch(sc.trajectory, sc.goal, method="exact")
    goal = sc.goal
    tau = (res.arcs - goal.arcs[res.segments]) / goal.lengths[res.segments]
    assert ((tau > TOL["interior_abs"]) & (tau < 1 - TOL["interior_abs"])).all()
    origin = sc.trajectory.means[0]
    terms = [
        build.prior_term(sc.trajectory.means - origin, sc.trajectory.precisions),
        build.goal_term(
            res.lambdas, goal.starts[res.segments] - origin, goal.vectors[res.segments]
        ),
        build.smoothness_term(20, 0.0, None),
    ]
    qp = build.assemble(terms)
    x = np.linalg.solve(qp.full_hessian().toarray(), -qp.q)
    np.testing.assert_allclose(x[:40].reshape(20, 2) + origin, res.prefix, atol=TOL["solution_abs"])
    np.testing.assert_allclose(x[40:], tau, atol=TOL["solution_abs"])


def test_smoothness_edges() -> None:
    one = build.smoothness_term(1, 2.0, np.array([1.0, 2.0]))
    assert one.values.size == 0 and one.constant == 0.0
    # H = 2 with an anchor: the single row y_0 − 2y_1 + y_2.
    two = build.smoothness_term(2, 2.0, np.array([1.0, 2.0]))
    y = np.array([[0.5, 0.0], [3.0, 1.0]])
    x = np.concatenate((y.ravel(), np.zeros(2)))
    qp = build.assemble([two])
    r = np.array([1.0, 2.0]) - 2 * y[0] + y[1]
    assert qp.objective(x) == pytest.approx(2.0 * r @ r, rel=TOL["build_rel"])
    with pytest.raises(ValueError, match="at least one term"):
        build.assemble([])


def test_precision_factors() -> None:
    rng = np.random.default_rng(5)
    a = rng.normal(0, 1, (10, 2, 2))
    prec = a @ np.swapaxes(a, 1, 2) + 0.01 * np.eye(2)
    fac = build.precision_factors(prec)
    np.testing.assert_allclose(
        np.swapaxes(fac, 1, 2) @ fac, prec, rtol=TOL["rounding"], atol=TOL["rounding"]
    )
    assert (fac[:, 1, 0] == 0).all()


# --- monotone progress: the order rows of an assignment ------------------------------------------


def test_order_rows_are_the_differences_of_consecutive_taus() -> None:
    h = 6
    rows = build.order_rows(h)
    x = np.random.default_rng(3).normal(size=build.num_variables(h))
    tau = x[build.tau_index(h)]
    np.testing.assert_array_equal(rows @ x, tau[:-1] - tau[1:])
    assert not rows.data.flags.writeable  # cached and shared


def test_order_bounds_of_an_assignment() -> None:
    k = np.array([3, 3, 4, 4, 4, 7])
    o = build.order_bounds(k, anchor=(3, 0.4))
    np.testing.assert_array_equal(o.same, [True, False, True, True, False])
    np.testing.assert_array_equal(o.upper, [0.0, np.inf, 0.0, 0.0, np.inf])
    np.testing.assert_array_equal(o.tau_lower, [0.4, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(o.tau_upper, np.ones(6))
    # The anchor's segment before k_1: no bound on τ_1; no anchor: none either.
    np.testing.assert_array_equal(build.order_bounds(k, anchor=(2, 0.9)).tau_lower, np.zeros(6))
    np.testing.assert_array_equal(build.order_bounds(k).tau_lower, np.zeros(6))


@pytest.mark.parametrize(
    ("segments", "anchor", "match"),
    [
        ([0, 1, 0], None, r"^segments: out of order: k_2 = 1 > k_3 = 0"),
        ([2, 2, 3], (3, 0.0), r"^segments: out of order: k_1 = 2 is before the anchor's segment 3"),
    ],
)
def test_order_bounds_refuse_an_assignment_out_of_order(segments, anchor, match) -> None:
    with pytest.raises(us_core.InputError, match=match):
        build.order_bounds(np.array(segments), anchor)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), h=st.integers(1, 12))
def test_order_rows_hold_exactly_when_the_arcs_advance(seed: int, h: int) -> None:
    # A second method: the arcs σ_t = σ_{k_t} + τ_t·L_{k_t} of the goal points themselves.
    rng = np.random.default_rng(seed)
    goal = us_core.GoalPath(np.cumsum(rng.uniform(0.5, 3.0, (8, 2)), axis=0))
    k = np.sort(rng.integers(0, goal.num_segments, h))
    tau = rng.uniform(0, 1, h)
    k0 = int(rng.integers(0, k[0] + 1))
    tau0 = float(rng.uniform(0, 1))
    o = build.order_bounds(k, anchor=(k0, tau0))
    a, lo, up = build.constraint_rows(h, o)
    x = np.concatenate((np.zeros(2 * h), tau))
    ax = a @ x
    rows_hold = bool(((ax >= lo - 1e-15) & (ax <= up + 1e-15)).all())
    arcs = goal.arcs[k] + tau * goal.lengths[k]
    s0 = goal.arcs[k0] + tau0 * goal.lengths[k0]
    advance = bool((np.diff(np.r_[s0, arcs]) >= 0).all())
    assert rows_hold == advance
    assert (o.violation(tau) == 0.0) == advance
    # The projection puts any τ's in order, and changes none that already are.
    fixed = o.project(tau)
    assert o.violation(fixed) == 0.0
    if advance:
        np.testing.assert_array_equal(fixed, tau)


def test_constraint_rows_have_a_pattern_of_the_horizon_alone() -> None:
    h = 7
    a1 = build.constraint_rows(h, build.order_bounds(np.zeros(h, int)))[0]
    a2 = build.constraint_rows(h, build.order_bounds(np.arange(h)))[0]
    assert a1.shape == (2 * h - 1, 3 * h)
    np.testing.assert_array_equal(a1.indices, a2.indices)
    np.testing.assert_array_equal(a1.indptr, a2.indptr)
    a0, lo0, up0 = build.constraint_rows(h, None)  # without monotone progress: the τ bounds
    assert a0.shape == (h, 3 * h) and (lo0 == 0).all() and (up0 == 1).all()


def test_clip_is_np_clip_to_the_bit() -> None:
    # build.clip (np.clip's ufunc, for the hot loops) must give np.clip's floats, signed zeros
    # and bounds that cross included.
    rng = np.random.default_rng(3)
    values = np.array([-0.0, 0.0, 1.0, -1e-17, 1.0 + 2e-16, 0.5, 2.0, -0.3])
    for n in (1, 7, 60, 181):
        x = rng.choice(values, n) * rng.choice([1.0, -1.0], n)
        lo = rng.choice([0.0, -0.0, 0.3, 1.0], n)
        hi = rng.choice([1.0, 0.0, -0.0, 0.7], n)
        assert build.clip(x, lo, hi).tobytes() == np.clip(x, lo, hi).tobytes()
        assert build.clip(x, 0.0, 1.0).tobytes() == np.clip(x, 0.0, 1.0).tobytes()


def test_csr_product_is_scipys_product_to_the_bit() -> None:
    # build.CsrProduct (scipy's kernel without a matrix or its dispatch) gives matrix @ x.
    import scipy.sparse as sp

    rng = np.random.default_rng(4)
    for n in (3, 60, 180):
        a = sp.csr_matrix(rng.normal(0, 1e3, (n, n)) * (rng.random((n, n)) < 0.1))
        prod = build.CsrProduct(a.indices, a.indptr, n)
        prod.data = a.data
        for x in (rng.normal(0, 1e3, n), rng.normal(0, 1e3, 2 * n)[::2], np.zeros(n)):
            assert prod.matvec(x).tobytes() == np.asarray(a @ x).tobytes()
        ints = np.arange(n)
        np.testing.assert_array_equal(prod.matvec(ints), a @ ints)
