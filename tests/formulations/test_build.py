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
