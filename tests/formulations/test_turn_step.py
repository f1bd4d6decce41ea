"""The compiled interior point of the convex turn-radius steps (formulations.turn_step).

Checked against Clarabel on random steps of the turn family (H = 30): iterates near the
R-free start pulled feasible, perturbed, each linearised and solved in a random trust region;
the kernel alone (no fallback) must solve every one, meet the rows, and agree with Clarabel.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hst

from benchmarks.scenes import turn_family
from formulations import build, turn_convex, turn_step, turning
from formulations.problem import JointProblem, prepare
from formulations.result import Status
from tests.tolerances import TOL

pytest.importorskip("clarabel", reason="the reference steps are Clarabel's")
needs_kernel = pytest.mark.skipif(
    turn_step.kernel() is None,
    reason="the compiled step kernel needs numba (the fast extra), not US_CORE_DISABLE_NUMBA=1",
)

H = 30
RADII = (5.0, 8.0, 12.0)


@functools.cache
def problems(monotone: bool = False) -> tuple[JointProblem, ...]:
    return tuple(
        prepare(
            sc.trajectory,
            sc.goal,
            smoothness=1.0,
            anchor=sc.anchor,
            turn_radius=RADII[i % 3],
            monotone=monotone,
        )
        for i, sc in enumerate(turn_family(12, horizon=H))
    )


def random_steps(
    seed: int, monotone: bool = False
) -> list[tuple[JointProblem, np.ndarray, np.ndarray, float]]:
    """(problem, segments, x_ref, trust) of random steps, the linearisation made by the test.

    Under monotone progress τ_ref is in the order (its rows couple the τ's: none is
    eliminated before the kernel's Cholesky).
    """
    rng = np.random.default_rng(seed)
    out = []
    for problem in problems(monotone):
        start = problem.start
        order = problem.order(start.segments)
        y = turn_convex.feasible_start(problem, problem.start_prefix)
        for _ in range(4):
            moved = y + rng.normal(scale=rng.choice([0.0, 0.05, 0.3]), size=y.shape)
            tau = np.clip(start.taus + rng.normal(scale=0.05, size=H), 0.0, 1.0)
            tau = tau if order is None else order.project(tau)
            x_ref = np.concatenate((moved.ravel(), tau))
            out.append((problem, start.segments, x_ref, float(rng.uniform(0.02, 3.0))))
    return out


def step_objective(problem: JointProblem, segments: np.ndarray, x: np.ndarray) -> float:
    y = x[: 2 * H].reshape(H, 2)
    return problem.local_objective(y, problem.goal_points_local(segments, x[2 * H :]))


@needs_kernel
@pytest.mark.parametrize(("seed", "monotone"), [(0, False), (1, False), (2, True)])
def test_the_kernel_solves_random_steps_as_clarabel_does(seed: int, monotone: bool) -> None:
    for problem, segments, x_ref, trust in random_steps(seed, monotone):
        anchored = problem.anchor_local is not None
        y_ref = x_ref[: 2 * H].reshape(H, 2)
        chain = y_ref if not anchored else np.vstack((problem.anchor_local, y_ref))
        # relax: δy = 0 meets every row, so each step is feasible.
        lin = turn_convex.linearise(chain, anchored, problem.turn_radius, True)
        st, x, its = turn_step.ipm_step(problem, fallback=False)(segments).step(x_ref, lin, trust)
        st_c, x_c, _ = turn_convex.clarabel_step(problem)(segments).step(x_ref, lin, trust)
        assert st is Status.OPTIMAL and st_c is Status.OPTIMAL and its > 0
        assert x is not None and x_c is not None
        dy = x[: 2 * H] - x_ref[: 2 * H]
        scale = 1.0 + np.abs(lin.rhs).max()
        assert (lin.g @ dy <= lin.rhs + TOL["turn_step_feas_rel"] * scale).all()
        assert np.abs(dy).max() <= trust * (1.0 + TOL["turn_step_feas_rel"])
        tau = x[2 * H :]
        assert (tau >= -TOL["turn_step_feas_rel"]).all() and (tau <= 1.0 + 1e-7).all()
        a_tau, l_tau, u_tau = build.constraint_rows(H, problem.order(segments))
        at = a_tau @ x
        assert (at >= l_tau - 1e-7).all() and (at <= u_tau + 1e-7).all()  # the order rows too
        j, j_c = step_objective(problem, segments, x), step_objective(problem, segments, x_c)
        # Never worse than Clarabel's beyond the two solvers' tolerances, and the same x.
        assert j <= j_c + TOL["turn_step_rel"] * max(1.0, abs(j_c))
        assert np.abs(x - x_c).max() <= TOL["turn_step_x_abs"]


@needs_kernel
def test_a_step_the_trust_region_cannot_pull_back_is_infeasible_as_clarabel_says() -> None:
    # Chains over the limit, their rows not relaxed, in a small trust region: the kernel's
    # own certificate (no fallback) where Clarabel finds the step infeasible, else both solve.
    rng = np.random.default_rng(5)
    infeasible = 0
    for problem, segments, x_ref, _ in random_steps(6):
        moved = x_ref.copy()
        moved[: 2 * H] += rng.normal(scale=rng.choice([0.0, 0.5]), size=2 * H)
        chain = np.vstack((problem.anchor_local, moved[: 2 * H].reshape(H, 2)))
        lin = turn_convex.linearise(chain, True, problem.turn_radius)
        trust = float(rng.choice([1e-3, 2.0]))
        st, x, _ = turn_step.ipm_step(problem, fallback=False)(segments).step(moved, lin, trust)
        st_c, _, _ = turn_convex.clarabel_step(problem)(segments).step(moved, lin, trust)
        assert st is (Status.INFEASIBLE if st_c is Status.INFEASIBLE else Status.OPTIMAL)
        assert (x is None) is (st is Status.INFEASIBLE)
        infeasible += st is Status.INFEASIBLE
    assert 0 < infeasible < len(random_steps(6))


@needs_kernel
def test_the_plan_kept_in_the_box_gives_the_steps_of_the_plan_handed_back(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The steps of one solver per problem (its plan reused from step to step, and made again
    # where the rows' pattern changes), through the boxed kernel and through the kernel that
    # hands its plan back: the same floats, step by step.
    nb: Any = turn_step.kernel()
    assert nb is not None

    def run() -> list[tuple[Status, np.ndarray | None, int]]:
        out = []
        solvers: dict[int, object] = {}
        for problem, segments, x_ref, trust in random_steps(3):
            step_for = solvers.setdefault(id(problem), turn_step.ipm_step(problem, fallback=False))
            chain = np.vstack((problem.anchor_local, x_ref[: 2 * H].reshape(H, 2)))
            lin = turn_convex.linearise(chain, True, problem.turn_radius, True)
            out.append(step_for(segments).step(x_ref, lin, trust))  # type: ignore[operator]
        return out

    boxed = run()
    plans: dict[int, object] = {}

    class HandedBack:
        def __getattr__(self, name: str) -> object:
            return getattr(nb, name)

        def linearised_step_boxed(self, *args: object) -> tuple[object, ...]:
            *rest, box = args
            code, x, its, z, plan = nb.linearised_step(*rest, plans.get(id(box), nb.no_plan()))
            plans[id(box)] = plan
            return code, x, its, z

    monkeypatch.setattr(turn_step, "kernel", lambda: HandedBack())
    handed = run()
    assert len(plans) == len(problems())  # one box per solver, each kept for its steps
    for (st, x, its), (st_h, x_h, its_h) in zip(boxed, handed, strict=True):
        assert st is Status.OPTIMAL and st_h is Status.OPTIMAL and its == its_h
        assert x is not None and x_h is not None and np.array_equal(x, x_h)


@pytest.mark.parametrize("h", [1, 2, 7, 30, 60])
def test_the_goal_terms_entries_of_p_are_distinct(h: int) -> None:
    # ipm_step adds the goal term's values into P's data in place (p[to_goal] += values): the
    # floats of a bincount only where no two of its entries share a place.
    _, _, to_goal = turn_step._pattern_of(h)
    assert np.unique(to_goal).shape[0] == to_goal.shape[0] == 7 * h


def test_the_tau_bounds_without_scipy_are_the_general_rows() -> None:
    new = turn_step.interleave(H)
    fast = turn_step._box_rows(H, new)
    general = turn_step._fixed_rows(*build.tau_bounds(H), H, new)
    for got, want in zip((*fast[0], *fast[1]), (*general[0], *general[1]), strict=True):
        np.testing.assert_array_equal(got, want)


def test_without_the_kernel_the_steps_are_clarabels(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(turn_step, "kernel", lambda: None)
    problem, segments, x_ref, trust = random_steps(3)[0]
    chain = np.vstack((problem.anchor_local, x_ref[: 2 * H].reshape(H, 2)))
    lin = turn_convex.linearise(chain, True, problem.turn_radius, True)
    st, x, _ = turn_step.ipm_step(problem)(segments).step(x_ref, lin, trust)
    st_c, x_c, _ = turn_convex.clarabel_step(problem)(segments).step(x_ref, lin, trust)
    assert st is st_c is Status.OPTIMAL
    np.testing.assert_array_equal(x, x_c)


@needs_kernel
def test_a_step_the_kernel_gives_up_on_is_clarabels(monkeypatch: pytest.MonkeyPatch) -> None:
    problem, segments, x_ref, trust = random_steps(4)[1]
    chain = np.vstack((problem.anchor_local, x_ref[: 2 * H].reshape(H, 2)))
    lin = turn_convex.linearise(chain, True, problem.turn_radius, True)
    monkeypatch.setattr(turn_step, "_MAX_ITER", 1)  # the kernel stops after one iteration
    st, x, _ = turn_step.ipm_step(problem, fallback=False)(segments).step(x_ref, lin, trust)
    assert st is Status.SOLVER_ERROR and x is None
    st, x, _ = turn_step.ipm_step(problem)(segments).step(x_ref, lin, trust)
    st_c, x_c, _ = turn_convex.clarabel_step(problem)(segments).step(x_ref, lin, trust)
    assert st is st_c is Status.OPTIMAL
    np.testing.assert_array_equal(x, x_c)


def _dense(csr: tuple[np.ndarray, ...], shape: tuple[int, int]) -> np.ndarray:
    out = np.zeros(shape)
    rows = np.repeat(np.arange(shape[0]), np.diff(csr[0]))
    np.add.at(out, (rows, csr[1]), csr[2])
    return out


@needs_kernel
@pytest.mark.parametrize("band", [False, True])
def test_the_normal_matrix_and_its_factor_are_numpys(band: bool) -> None:
    # P + AᵀWA + bounds of a stop's step (the dropped points' box rows span their run: the
    # envelope holds them, rows of other lengths beside): J's P, where each τ couples to its
    # y_t alone and is eliminated first (a Schur complement), or a random band P that
    # couples the τ's (none eliminated). Factor and solve against numpy's dense ones.
    nb = turn_step.kernel()
    assert nb is not None
    stop = next(p for p in problems() if _has_run(p))
    y = turn_convex.feasible_start(stop, stop.start_prefix)
    lin = turn_convex.linearise(np.vstack((stop.anchor_local, y)), True, stop.turn_radius)
    assert lin.dropped.size and (np.diff(lin.triplets[0]) >= 0).all()  # sorted, as appended
    n, new = 3 * H, turn_step.interleave(H)
    rows, cols, vals = lin.triplets
    a = turn_step._csr(rows, new[cols], vals, lin.shape[0])
    rng = np.random.default_rng(3)
    if band:
        half = rng.normal(size=(n, n)) * (np.abs(np.subtract.outer(*[np.arange(n)] * 2)) <= 3)
        dense_p = half @ half.T + np.eye(n)
    else:
        full = turn_convex._step_data(stop, stop.start.segments)[1].toarray()
        dense_p = np.zeros((n, n))
        dense_p[np.ix_(new, new)] = full
    nz = np.nonzero(dense_p)
    p = turn_step._csr(nz[0], nz[1], dense_p[nz], n)
    w = rng.uniform(0.1, 10.0, size=lin.shape[0])
    # Bounds on four coordinates (one twice, one a τ), on the diagonal.
    bi, bv = np.array([0, 7, 7, n - 1]), np.array([1.0, -2.0, 0.5, 3.0])
    wb = rng.uniform(0.1, 10.0, size=bi.shape[0])
    plan = nb._plan(p[0], p[1], *a[:2], turn_step._taus(H))
    _, struct, schur, (spot, one, two, where), _, diagonal = plan
    leaf = struct[1]
    assert leaf.sum() == (0 if band else H)
    g = _dense(a, (lin.shape[0], n))
    normal = dense_p + g.T @ np.diag(w) @ g
    normal += nb._REGULARISATION * np.eye(n)
    np.add.at(normal, (bi, bi), wb * bv * bv)
    env = np.empty(struct[-1])
    product = a[2][one] * a[2][two]
    nb._normal(env, nb._prior(p[2], plan), spot, where, product, w, diagonal, bi, bv * bv, wb)
    nk = n - int(leaf.sum())
    inv, inv_leaf = np.empty(nk), np.empty(n - nk)
    assert nb._factor_all(env, struct, schur, inv, inv_leaf)
    # The kept variables' Schur complement, factored in its envelope.
    kept, gone = np.flatnonzero(~leaf), np.flatnonzero(leaf)
    schur_dense = normal[np.ix_(kept, kept)]
    if gone.size:
        schur_dense -= normal[np.ix_(kept, gone)] @ np.linalg.solve(
            normal[np.ix_(gone, gone)], normal[np.ix_(gone, kept)]
        )
    first, ptr = struct[3], struct[4]
    lower = np.zeros((nk, nk))
    for i in range(nk):
        lower[i, first[i] : i + 1] = env[ptr[i] : ptr[i + 1]]
    scale = np.abs(normal).max()
    reference = np.linalg.cholesky(schur_dense)
    assert np.abs(lower - reference).max() <= TOL["turn_envelope_rel"] * scale
    np.testing.assert_allclose(inv, 1.0 / np.diag(lower), rtol=1e-15)
    assert (ptr[1:] - ptr[:-1]).max() > 12  # wider than the band of the other rows
    r = rng.normal(size=n)
    x = r.copy()
    nb._solve_all(env, struct, inv, inv_leaf, x, np.empty(nk))
    assert np.abs(normal @ x - r).max() <= TOL["turn_envelope_rel"] * scale * np.abs(x).max()


def _random_qp(
    rng: np.random.Generator, h: int, rank: int, infeasible: str
) -> tuple[tuple[np.ndarray, ...], np.ndarray, tuple[np.ndarray, ...], np.ndarray]:
    """A random step-like QP in the interleaved order (P of ``rank``, a band).

    Rows over three waypoints, a box on every coordinate (one-variable rows); ``infeasible``:
    "box", a coordinate's rows contradict each other; "rows", a row of several and its
    opposite do.
    """
    n = 3 * h
    near = np.abs(np.subtract.outer(np.arange(n), np.arange(n))) <= 5
    half = rng.normal(size=(n, rank)) * near[:, :rank]
    dense_p = half @ half.T
    q = rng.normal(size=n)
    rows = []
    for t in range(h - 2):
        row = np.zeros(n)
        row[3 * t : 3 * t + 8] = rng.normal(size=8) * (rng.random(8) < 0.7)
        rows.append(row)
    box = rng.uniform(0.1, 2.0, size=n)
    eye = np.eye(n)
    dense_a = np.vstack([*rows, eye, -eye])
    b = np.concatenate((rng.uniform(-0.2, 1.0, size=h - 2), box, box))
    if infeasible == "box":  # x_0 ≥ box_0 + 1 beside x_0 ≤ box_0
        dense_a = np.vstack((dense_a, -eye[0]))
        b = np.append(b, -box[0] - 1.0)
    elif infeasible == "rows":  # r·x ≥ β + 0.1 beside r·x ≤ β
        row = np.zeros(n)
        row[: min(n, 8)] = rng.normal(size=min(n, 8))
        dense_a = np.vstack((dense_a, row, -row))
        b = np.append(b, [0.3, -0.4])
    nz_p, nz_a = np.nonzero(dense_p), np.nonzero(dense_a)
    p = turn_step._csr(nz_p[0], nz_p[1], dense_p[nz_p], n)
    a = turn_step._csr(nz_a[0], nz_a[1], dense_a[nz_a], dense_a.shape[0])
    return p, q, a, b


@needs_kernel
@settings(max_examples=40, deadline=None)
@given(
    seed=hst.integers(0, 2**31 - 1),
    h=hst.integers(2, 8),
    deficient=hst.booleans(),
    infeasible=hst.sampled_from(["", "box", "rows"]),
)
def test_the_kernel_solves_random_qps_as_clarabel_does(
    seed: int, h: int, deficient: bool, infeasible: str
) -> None:
    # A rank-deficient P (a flat optimum) or none at all, rows of one variable and of
    # several; an infeasible QP is INFEASIBLE, its duals a certificate, as Clarabel says.
    import clarabel
    import scipy.sparse as sp

    rng = np.random.default_rng(seed)
    n = 3 * h
    rank = (0 if h == 2 else n // 2) if deficient else n
    p, q, a, b = _random_qp(rng, h, rank, infeasible)
    code, x, _, z = turn_step.solve_interleaved(p, q, a, b)
    settings_c = clarabel.DefaultSettings()
    settings_c.verbose = False
    dense_p, dense_a = _dense(p, (n, n)), _dense(a, (b.shape[0], n))
    solver = clarabel.DefaultSolver(
        sp.csc_matrix(np.triu(dense_p)), q, sp.csc_matrix(dense_a), b,
        [clarabel.NonnegativeConeT(b.shape[0])], settings_c,
    )  # fmt: skip
    sol = solver.solve()
    nb = turn_step.kernel()
    assert nb is not None
    if infeasible:
        assert code == nb.INFEASIBLE and "Infeasible" in str(sol.status)
        return
    assert code == nb.OK and str(sol.status) == "Solved"
    scale = 1.0 + np.abs(b).max()
    assert (dense_a @ x <= b + TOL["turn_step_feas_rel"] * scale).all()
    assert (z >= 0.0).all()
    j = 0.5 * x @ dense_p @ x + q @ x
    j_c = 0.5 * np.asarray(sol.x) @ dense_p @ np.asarray(sol.x) + q @ np.asarray(sol.x)
    assert abs(j - j_c) <= TOL["turn_step_rel"] * max(1.0, abs(j_c))


def _has_run(problem: JointProblem) -> bool:
    """Whether the feasible start drops a run of points (a stop)."""
    y = turn_convex.feasible_start(problem, problem.start_prefix)
    chain = np.vstack((problem.anchor_local, y))
    return len(chain) - len(turning.kept_indices(chain)) >= 3


def _cvxpy_steps(problem: JointProblem):  # noqa: ANN202
    """The step solvers of cvxpy's mode for ``problem``, on a solver of its own (as solve's)."""
    pytest.importorskip("cvxpy")
    from formulations import cvxpy_, turn_cvxpy

    traj = problem.trajectory
    solver = cvxpy_.CvxpyJointSolver(problem.horizon, solver="CLARABEL")
    turn_cvxpy.cvxpy_rows(solver)
    solver.update(
        means=traj.means,
        covariances=traj.covariances,
        lambdas=problem.lambdas,
        goal=problem.goal,
        segments=problem.start.segments,
        smoothness=problem.smoothness,
        anchor=problem.anchor,
    )
    return turn_cvxpy.cvxpy_step(problem, solver)


def test_cvxpy_steps_of_one_assignment_stay_on_it_after_another_is_asked_for() -> None:
    # The convex mode asks for a new assignment's steps before it knows whether the switch is
    # taken; a refused switch goes on with the old steps, which share cvxpy's one problem.
    problem, segments, x_ref, trust = random_steps(3)[0]
    other = np.minimum(segments + 1, problem.goal.num_segments - 1)
    assert not np.array_equal(other, segments)
    anchored = problem.anchor_local is not None
    y_ref = x_ref[: 2 * H].reshape(H, 2)
    chain = y_ref if not anchored else np.vstack((problem.anchor_local, y_ref))
    lin = turn_convex.linearise(chain, anchored, problem.turn_radius, True)
    alone = _cvxpy_steps(problem)(segments).step(x_ref, lin, trust)
    step_for = _cvxpy_steps(problem)
    mine = step_for(segments)
    step_for(other)  # asked for, and (as the mode may) not taken
    st, x, _ = mine.step(x_ref, lin, trust)
    assert st is Status.OPTIMAL and alone[0] is Status.OPTIMAL
    assert x is not None and alone[1] is not None
    np.testing.assert_allclose(x, alone[1], atol=1e-9)
    other_x = step_for(other).step(x_ref, lin, trust)[1]
    assert other_x is not None and np.abs(other_x - x).max() > 1e-3  # the test can tell
