"""The ``osqp`` back-end's direct set-up: the P and A it hands OSQP are what OSQP makes of them."""

from __future__ import annotations

import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks.scenes import make_scene
from formulations import build, osqp_


def _random_pattern(rng: np.random.Generator, n: int) -> build.Pattern:
    """A Pattern of 1-3 random upper-triangle terms (duplicates, any order, the diagonal)."""
    terms = []
    for _ in range(int(rng.integers(1, 4))):
        k = int(rng.integers(1, 3 * n))
        a, b = rng.integers(0, n, k), rng.integers(0, n, k)
        rows, cols = np.minimum(a, b), np.maximum(a, b)
        terms.append(build.Term("t", rows, cols, rng.normal(size=k), np.zeros(n), 0.0))
    return build.Pattern(n, terms)


def _triu_of_full(upper: sp.csc_matrix) -> sp.csc_matrix:
    """``sparse.triu`` of the symmetric matrix whose upper triangle is ``upper``, sorted."""
    full = (upper + sp.triu(upper, 1).T).tocsc()
    out = sp.triu(full, format="csc")
    out.sort_indices()
    return out


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 40))
def test_upper_layout_is_triu_of_the_full_matrix(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    pattern = _random_pattern(rng, n)
    indices, indptr = osqp_.upper_layout(pattern)
    data = rng.uniform(0.5, 2.0, pattern.nnz)  # no zeros: triu keeps every entry
    want = _triu_of_full(pattern.matrix(data))
    assert indices.dtype == np.int32 and indptr.dtype == np.int32
    assert np.array_equal(indices, want.indices)
    assert np.array_equal(indptr, want.indptr)
    assert np.array_equal(data, want.data)  # the same values in the same order


@pytest.mark.parametrize("h", [1, 2, 3, 17, 60])
@pytest.mark.parametrize("monotone", [False, True])
def test_osqp_interface_would_pass_p_and_a_unchanged(h: int, monotone: bool) -> None:
    rng = np.random.default_rng(h)
    pattern = build.pattern(h)
    data = rng.uniform(0.5, 2.0, pattern.nnz)
    p, a = osqp_.upper_matrix(h, data), osqp_._rows(h, monotone)
    n, m = p.shape[0], a.shape[0]
    # What osqp.OSQP.setup would hand the extension (its checks and conversions).
    _, _, p_os, _, a_os, _, _ = osqp.OSQP()._infer_mnpqalu(
        P=pattern.matrix(data), q=np.zeros(n), A=a, l=np.zeros(m), u=np.ones(m)
    )
    for mine, theirs in ((p, p_os), (a, a_os)):
        assert mine.data.dtype == np.float64 and mine.indices.dtype == np.int32
        assert np.array_equal(mine.data, theirs.data)
        assert np.array_equal(mine.indices, theirs.indices)
        assert np.array_equal(mine.indptr, theirs.indptr)


def test_upper_layout_refuses_a_pattern_with_lower_entries() -> None:
    lower = build.Term("t", np.array([2, 0]), np.array([1, 0]), np.ones(2), np.zeros(3), 0.0)
    with pytest.raises(ValueError, match="upper triangle"):
        osqp_.upper_layout(build.Pattern(3, [lower]))


@pytest.mark.parametrize("monotone", [False, True])
@pytest.mark.parametrize("smoothness", [0.0, 1.0])
def test_direct_setup_solves_to_the_bit_as_osqps_setup(monotone: bool, smoothness: float) -> None:
    sc = make_scene("u_turn", 3, horizon=30)
    s = osqp_.OsqpJointSolver(30, monotone=monotone)
    tr = sc.trajectory
    segs = np.sort(np.random.default_rng(0).integers(0, sc.goal.num_segments, 30))
    s.setup(tr.means, tr.covariances, np.ones(30), sc.goal, segs, smoothness=smoothness)
    p, q, lo, up = s.step_data()
    a = osqp_._rows(30, monotone)
    out = []
    for direct in (True, False):
        if direct:
            mine = osqp_._Osqp(algebra="builtin")
            mine.setup_exact(osqp_.upper_matrix(30, p.data), q, a, lo, up, **s.settings)
            info, x, y = mine.solve_exact()
        else:
            theirs = osqp.OSQP(algebra="builtin")
            theirs.setup(p, q, a, lo, up, **s.settings)
            res = theirs.solve(raise_error=False)
            info, x, y = res.info, res.x, res.y
        got = (np.asarray(x).tobytes(), np.asarray(y).tobytes())
        out.append((info.status_val, info.iter, info.obj_val, *got))
    assert out[0][0] == osqp.SolverStatus.OSQP_SOLVED
    assert out[0] == out[1]


def test_another_osqp_release_gets_osqps_own_setup(monkeypatch: pytest.MonkeyPatch) -> None:
    # A release whose setup _Osqp does not repeat step by step: setup_exact hands over to
    # osqp's setup (its checks, its copies), observed by the call, with the same solution.
    sc = make_scene("sparse", 1, horizon=20)
    s = osqp_.OsqpJointSolver(20)
    tr = sc.trajectory
    s.setup(tr.means, tr.covariances, np.ones(20), sc.goal, np.zeros(20, dtype=int))
    p, q, lo, up = s.step_data()
    a = osqp_._rows(20, False)
    calls = []
    original = osqp.OSQP.setup

    def counted(self: osqp.OSQP, *args: object, **kwargs: object) -> None:
        calls.append(1)
        original(self, *args, **kwargs)

    monkeypatch.setattr(osqp.OSQP, "setup", counted)
    solutions = []
    for exact in (True, False):
        monkeypatch.setattr(osqp_, "_exact_release", lambda exact=exact: exact)
        mine = osqp_._Osqp(algebra="builtin")
        mine.setup_exact(osqp_.upper_matrix(20, p.data), q, a, lo, up, **s.settings)
        info, x, _ = mine.solve_exact()
        assert info.status_val == osqp.SolverStatus.OSQP_SOLVED
        solutions.append(np.asarray(x).tobytes())
    assert calls == [1]  # only the release that is not exact went through setup
    assert solutions[0] == solutions[1]
