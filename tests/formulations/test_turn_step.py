"""The compiled interior point of the convex turn-radius steps (formulations.turn_step).

Checked against Clarabel on random steps of the turn family (H = 30): iterates near the
R-free start pulled feasible, perturbed, each linearised and solved in a random trust region;
the kernel alone (no fallback) must solve every one, meet the rows, and agree with Clarabel.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from benchmarks.scenes import turn_family
from formulations import turn_convex, turn_step, turning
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
def problems() -> tuple[JointProblem, ...]:
    return tuple(
        prepare(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, turn_radius=RADII[i % 3])
        for i, sc in enumerate(turn_family(12, horizon=H))
    )


def random_steps(seed: int) -> list[tuple[JointProblem, np.ndarray, np.ndarray, float]]:
    """(problem, segments, x_ref, trust) of random steps, the linearisation made by the test."""
    rng = np.random.default_rng(seed)
    out = []
    for problem in problems():
        start = problem.start
        y = turn_convex.feasible_start(problem, problem.start_prefix)
        for _ in range(4):
            moved = y + rng.normal(scale=rng.choice([0.0, 0.05, 0.3]), size=y.shape)
            tau = np.clip(start.taus + rng.normal(scale=0.05, size=H), 0.0, 1.0)
            x_ref = np.concatenate((moved.ravel(), tau))
            out.append((problem, start.segments, x_ref, float(rng.uniform(0.02, 3.0))))
    return out


def step_objective(problem: JointProblem, segments: np.ndarray, x: np.ndarray) -> float:
    y = x[: 2 * H].reshape(H, 2)
    return problem.local_objective(y, problem.goal_points_local(segments, x[2 * H :]))


@needs_kernel
@pytest.mark.parametrize("seed", [0, 1])
def test_the_kernel_solves_random_steps_as_clarabel_does(seed: int) -> None:
    for problem, segments, x_ref, trust in random_steps(seed):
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
        j, j_c = step_objective(problem, segments, x), step_objective(problem, segments, x_c)
        # Never worse than Clarabel's beyond the two solvers' tolerances, and the same x.
        assert j <= j_c + TOL["turn_step_rel"] * max(1.0, abs(j_c))
        assert np.abs(x - x_c).max() <= TOL["turn_step_x_abs"]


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


@needs_kernel
def test_the_envelope_cholesky_is_numpys() -> None:
    # P + AᵀWA of a stop: the dropped points' box rows span their run (the envelope holds
    # them, rows of other lengths beside); factor and solve against numpy's dense ones.
    nb = turn_step.kernel()
    assert nb is not None
    stop = next(p for p in problems() if _has_run(p))
    y = turn_convex.feasible_start(stop, stop.start_prefix)
    chain = np.vstack((stop.anchor_local, y))
    lin = turn_convex.linearise(chain, True, stop.turn_radius)
    assert lin.dropped.size and (np.diff(lin.triplets[0]) >= 0).all()  # sorted, as appended
    new = turn_step.interleave(H)
    rows, cols, vals = lin.triplets
    a = turn_step._csr(rows, new[cols], vals, lin.shape[0])
    rng = np.random.default_rng(3)
    half = rng.normal(size=(3 * H, 3 * H)) * (
        np.abs(np.subtract.outer(*[np.arange(3 * H)] * 2)) <= 3
    )
    dense_p = half @ half.T + np.eye(3 * H)
    nz = np.nonzero(dense_p)
    p = turn_step._csr(nz[0], nz[1], dense_p[nz], 3 * H)
    first, ptr = nb._envelope(p[0], p[1], a[0], a[1])
    assert (ptr[1:] - ptr[:-1]).max() > 12  # wider than the band of the other rows
    w = rng.uniform(0.1, 10.0, size=lin.shape[0])
    # Bounds on three coordinates (one twice), on the diagonal.
    bi, bv = np.array([0, 7, 7, 3 * H - 1]), np.array([1.0, -2.0, 0.5, 3.0])
    wb = rng.uniform(0.1, 10.0, size=bi.shape[0])
    env = np.empty(ptr[-1])
    spot, where, product = nb._scatter(*a, first, ptr)
    prior = nb._prior(*p, first, ptr)
    nb._normal(env, prior, spot, where, product, w, ptr[1:] - 1, bi, bv * bv, wb)
    g = np.zeros((lin.shape[0], 3 * H))
    np.add.at(g, (rows, new[cols]), vals)
    normal = dense_p + g.T @ np.diag(w) @ g + nb._REGULARISATION * np.eye(3 * H)
    np.add.at(normal, (bi, bi), wb * bv * bv)
    inv = np.empty(3 * H)
    assert nb._factor(env, first, ptr, inv)
    lower = np.zeros_like(normal)
    for i in range(3 * H):
        lower[i, first[i] : i + 1] = env[ptr[i] : ptr[i + 1]]
    scale = np.abs(normal).max()
    assert np.abs(lower - np.linalg.cholesky(normal)).max() <= TOL["turn_envelope_rel"] * scale
    np.testing.assert_allclose(inv, 1.0 / np.diag(lower), rtol=1e-15)
    r = rng.normal(size=3 * H)
    x = r.copy()
    nb._solve(env, first, ptr, inv, x)
    assert np.abs(normal @ x - r).max() <= TOL["turn_envelope_rel"] * scale * np.abs(x).max()


def _has_run(problem: JointProblem) -> bool:
    """Whether the feasible start drops a run of points (a stop)."""
    y = turn_convex.feasible_start(problem, problem.start_prefix)
    chain = np.vstack((problem.anchor_local, y))
    return len(chain) - len(turning.kept_indices(chain)) >= 3
