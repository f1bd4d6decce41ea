"""The exact monotone solver: brute force, the per-waypoint optimum, rigid motions, edge cases.

Scenes are built here (not from the shared conftest) so that they can fold on purpose: hairpins,
U-turns, S-curves and a lane that loops across itself, with trajectories that follow the lane,
cut the corner, stop (coincident means), hover between two branches or reverse.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

import us_core
from formulations import monotone
from formulations.monotone import MonotoneSolution, monotone_exact, solve_monotone
from formulations.problem import JointProblem, prepare
from tests.tolerances import TOL
from us_core import ActorShape, GaussianTrajectory, GoalPath, InputError, StitchParams
from us_core.geometry import point_at, project

FloatArray = NDArray[np.float64]

LANES = ("straight", "curve", "hairpin", "s_curve", "loop")
FOLDING = ("hairpin", "s_curve", "loop")
MOTIONS = ("follow", "cut", "stop", "between", "reverse")
OFFSET = np.array([1234.5, -876.25])


# --- scenes -------------------------------------------------------------------------------------


def _rotation(angle: float) -> FloatArray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def _lane(kind: str, rng: np.random.Generator, segments: int) -> FloatArray:
    if kind == "straight":
        x = np.linspace(-5.0, 100.0, segments + 1)
        return np.c_[x, np.zeros_like(x)]
    if kind == "curve":
        s = np.linspace(0.0, 110.0, segments + 1)
        theta = rng.uniform(-0.01, 0.01) * s
        ds = s[1] - s[0]
        pts = np.c_[np.cumsum(np.cos(theta)) * ds, np.cumsum(np.sin(theta)) * ds]
        return pts - pts[0] - [5.0, 0.0]
    if kind == "hairpin":
        r = rng.uniform(1.5, 6.0)  # branches 3–12 m apart: a hairpin to a U-turn
        ang = np.linspace(-np.pi / 2, np.pi / 2, max(segments - 4, 4))
        arc = np.c_[20.0 + r * np.cos(ang), r * np.sin(ang)]
        return np.vstack(([[-5.0, -r], [8.0, -r]], arc, [[8.0, r], [-15.0, r]]))
    if kind == "s_curve":
        r = rng.uniform(2.0, 5.0)
        n = max(segments // 2 - 2, 3)
        a1 = np.linspace(-np.pi / 2, np.pi / 2, n)
        first = np.c_[15.0 + r * np.cos(a1), r * np.sin(a1)]
        a2 = np.linspace(np.pi / 2, 3 * np.pi / 2, n)
        second = np.c_[r * np.cos(a2), 2 * r + r * np.sin(a2)]
        return np.vstack(([[-5.0, -r]], first, second[1:], [[20.0, 3 * r]]))
    if kind == "loop":
        # A prolate cycloid: the lane loops and crosses itself.
        theta = np.linspace(0.0, 2.4 * np.pi, segments + 1)
        radius = rng.uniform(2.0, 4.0)
        b = radius * rng.uniform(1.3, 2.0)
        return np.c_[radius * theta - b * np.sin(theta), b * (1.0 - np.cos(theta))]
    raise ValueError(kind)


def _motion(kind: str, lane: FloatArray, rng: np.random.Generator, h: int) -> FloatArray:
    """Positions at t = 0..H (row 0 is the actor's current position)."""
    goal = GoalPath(lane)
    t = np.arange(h + 1) * 0.1
    speed = rng.uniform(3.0, 12.0)
    if kind == "follow":
        arcs = np.minimum(2.0 + speed * t, goal.length)
        lateral = rng.normal(0.0, 0.3) + rng.normal(0.0, 0.2, h + 1)
        return point_at(goal, arcs) + lateral[:, None] * us_core.geometry.normal_at(goal, arcs)
    if kind == "cut":
        # A chord across the lane's bend: from the start towards a point far along it.
        end = point_at(goal, [rng.uniform(0.6, 1.0) * goal.length])[0]
        start = lane[0] + [1.0, 0.0]
        w = np.minimum(speed * t / max(np.hypot(*(end - start)), 1e-9), 1.0)
        return start + w[:, None] * (end - start)
    if kind == "stop":
        # Drives a little, then stands still: trailing waypoints coincide.
        stop = rng.integers(0, h + 1)
        arcs = 2.0 + speed * np.minimum(t, t[stop])
        return point_at(goal, arcs) + [0.0, rng.uniform(-1.0, 1.0)]
    if kind == "between":
        # Hovers between two parts of the lane with noise: the per-waypoint optimum jumps.
        mid = 0.5 * (
            point_at(goal, [0.3 * goal.length])[0] + point_at(goal, [0.7 * goal.length])[0]
        )
        return mid + rng.normal(0.0, 0.8, (h + 1, 2))
    if kind == "reverse":
        arcs = np.maximum(0.7 * goal.length - speed * t, 0.0)
        return point_at(goal, arcs) + rng.normal(0.0, 0.2, (h + 1, 2))
    raise ValueError(kind)


def _covariances(rng: np.random.Generator, h: int) -> FloatArray:
    t = np.arange(1, h + 1) * 0.1
    sig = (0.1 + 0.5 * t) * rng.uniform(0.5, 1.5)
    a, b = sig**2 * rng.uniform(0.3, 3.0), sig**2
    rot = _rotation(rng.uniform(0.0, np.pi))
    diag = np.zeros((h, 2, 2))
    diag[:, 0, 0], diag[:, 1, 1] = a, b
    return rot @ diag @ rot.T


@dataclasses.dataclass(frozen=True)
class Scene:
    trajectory: GaussianTrajectory
    goal: GoalPath
    anchor: FloatArray


def make(
    lane: str, motion: str, seed: int, horizon: int = 12, segments: int = 24, angle: float = 0.3
) -> Scene:
    rng = np.random.default_rng(seed)
    pts = _lane(lane, rng, segments)
    path = _motion(motion, pts, rng, horizon)
    means = path[1:] + rng.normal(0.0, 0.02, (horizon, 2)) * (motion != "stop")
    rot = _rotation(angle)
    cov = _covariances(rng, horizon)
    return Scene(
        GaussianTrajectory(means @ rot.T + OFFSET, rot @ cov @ rot.T),
        GoalPath(pts @ rot.T + OFFSET),
        path[0] @ rot.T + OFFSET,
    )


def scatter(seed: int) -> Scene:
    """A short random polyline with means at random places along it, in no order of progress.

    Covariances of very different sizes: the per-waypoint optimum jumps back and forth, and the
    running minima of the dynamic program have constant parts before deeper valleys.
    """
    rng = np.random.default_rng(seed)
    k, h = int(rng.integers(2, 6)), int(rng.integers(4, 11))
    pts = np.cumsum(rng.normal(0.0, 10.0, (k + 1, 2)), axis=0) + OFFSET
    goal = GoalPath(pts)
    means = point_at(goal, rng.uniform(0.0, goal.length, h)) + rng.normal(0.0, 1.0, (h, 2))
    cov = np.eye(2) * np.exp(rng.uniform(-3.0, 1.5, (h, 1, 1)))
    return Scene(GaussianTrajectory(means, cov), goal, pts[0])


def moved(sc: Scene, angle: float, shift: FloatArray) -> Scene:
    """The scene rotated by ``angle`` about the origin and translated by ``shift``."""
    rot = _rotation(angle)
    tr = sc.trajectory
    return Scene(
        GaussianTrajectory(tr.means @ rot.T + shift, rot @ tr.covariances @ rot.T),
        GoalPath(sc.goal.points @ rot.T + shift),
        sc.anchor @ rot.T + shift,
    )


# --- checks -------------------------------------------------------------------------------------


def audit(sol: MonotoneSolution, problem: JointProblem) -> None:
    """Every structural promise of a solution, recomputed from its arrays."""
    goal = problem.goal
    h = problem.horizon
    assert sol.prefix.shape == (h, 2) and sol.goal_points.shape == (h, 2)
    assert sol.segments.shape == (h,) and sol.taus.shape == (h,) and sol.arcs.shape == (h,)
    k, tau = sol.segments, sol.taus
    assert ((k >= 0) & (k < goal.num_segments)).all()
    assert ((tau >= 0.0) & (tau <= 1.0)).all()
    # Order: segments non-decreasing, τ non-decreasing within a segment, arcs non-decreasing.
    assert (np.diff(k) >= 0).all()
    same = np.diff(k) == 0
    assert (np.diff(tau)[same] >= 0.0).all()
    assert (np.diff(sol.arcs) >= 0.0).all()
    # The vertex convention: τ = 1 only on the last segment.
    assert not ((tau == 1.0) & (k < goal.num_segments - 1)).any()
    on_seg = goal.starts[k] + tau[:, None] * goal.vectors[k]
    assert np.abs(on_seg - sol.goal_points).max() <= TOL["dp_feasible_abs"] * (
        1 + np.abs(on_seg).max()
    )
    assert np.allclose(sol.arcs, goal.arcs[k] + tau * goal.lengths[k], rtol=0, atol=1e-12)
    if problem.anchor is not None:
        proj = project(goal, problem.anchor)
        assert sol.anchor_arc == pytest.approx(float(proj.arcs[0]), abs=1e-12)
        assert sol.arcs[0] >= proj.arcs[0] - TOL["dp_feasible_abs"]
    else:
        assert sol.anchor_arc is None
    # y_t is the closed form for its g_t, and J is the formula at the arrays.
    lam = problem.lambdas
    for t in range(h):
        a = np.eye(2) + lam[t] * problem.covariances[t]
        rhs = problem.trajectory.means[t] + lam[t] * problem.covariances[t] @ sol.goal_points[t]
        y = np.linalg.solve(a, rhs)
        assert np.abs(y - sol.prefix[t]).max() <= TOL["dp_prefix_rel"] * (1 + np.abs(y).max())
    assert sol.objective == pytest.approx(
        _objective(problem, sol.prefix, sol.goal_points), rel=TOL["dp_exact_rel"], abs=1e-12
    )
    assert sol.dp_objective == pytest.approx(sol.objective, rel=TOL["dp_exact_rel"], abs=1e-10)
    assert sol.pieces >= h and sol.max_pieces >= 1


def _objective(problem: JointProblem, prefix: FloatArray, goal_points: FloatArray) -> float:
    d = prefix - problem.trajectory.means
    e = prefix - goal_points
    prior = np.einsum("ti,tij,tj->t", d, problem.precisions, d)
    return float(np.sum(prior + problem.lambdas * np.einsum("ti,ti->t", e, e)))


def _h_on_grid(problem: JointProblem, grid: FloatArray) -> FloatArray:
    """h_t(σ) = min_y F_t(y) for g = G(σ) on a grid, by the closed form in y (H, N)."""
    g = point_at(problem.goal, grid) - problem.origin
    out = np.empty((problem.horizon, grid.shape[0]))
    for t in range(problem.horizon):
        lam, cov, mu = problem.lambdas[t], problem.covariances[t], problem.means[t]
        rhs = mu + lam * g @ cov.T
        y = np.linalg.solve(np.eye(2) + lam * cov, rhs.T).T
        d = y - mu
        e = y - g
        out[t] = np.einsum("ni,ij,nj->n", d, problem.precisions[t], d) + lam * (e * e).sum(1)
    return out


def brute_force(problem: JointProblem) -> tuple[float, float]:
    """Monotone DP over a σ grid (spacing ≤ 1 mm, every vertex and σ_0 on it): J and spacing."""
    goal = problem.goal
    s0 = 0.0 if problem.anchor is None else float(project(goal, problem.anchor).arcs[0])
    n = int(np.ceil((goal.length - s0) / TOL["dp_grid_step"])) + 1
    grid = np.unique(np.r_[np.linspace(s0, goal.length, n), goal.arcs[goal.arcs >= s0]])
    h = _h_on_grid(problem, grid)
    v = h[0]
    for t in range(1, problem.horizon):
        v = h[t] + np.minimum.accumulate(v)
    step = float(np.diff(grid).max()) if grid.shape[0] > 1 else 0.0
    return float(v.min()), step


def _grid_bound(problem: JointProblem, sol: MonotoneSolution, step: float) -> float:
    """How far above the exact optimum the grid's optimum can be.

    Rounding every exact σ_t down to the grid keeps the order (σ_0 and the vertices are on the
    grid, so each σ_t stays on its segment), and on a segment h_t is a quadratic with
    |h_t'| ≤ 2‖W_t‖·‖g_t − μ_t‖ and h_t'' ≤ 2‖W_t‖, W_t = λ_t(I + λ_tΣ_t)⁻¹: each waypoint
    costs at most 2‖W_t‖‖g_t − μ_t‖δ + ‖W_t‖δ².
    """
    lam = problem.lambdas
    eig_min = np.linalg.eigvalsh(problem.covariances)[:, 0]
    w = lam / (1.0 + lam * eig_min)
    dist = np.hypot(*(sol.goal_points - problem.trajectory.means).T)
    return float(np.sum(2.0 * w * dist * step + w * step**2))


def solve(
    sc: Scene, *, anchored: bool = True, params: StitchParams | None = None
) -> tuple[MonotoneSolution, JointProblem]:
    anchor = sc.anchor if anchored else None
    problem = prepare(sc.trajectory, sc.goal, params=params, anchor=anchor)
    sol = solve_monotone(problem)
    audit(sol, problem)
    return sol, problem


def _scale(sc: Scene) -> float:
    return 1.0 + float(np.abs(sc.goal.points).max())


# --- against a second method --------------------------------------------------------------------

BRUTE = [
    (lane, motion, seed)
    for seed, (lane, motion) in enumerate(
        [
            ("straight", "follow"),
            ("curve", "stop"),
            ("hairpin", "cut"),
            ("hairpin", "between"),
            ("hairpin", "reverse"),
            ("s_curve", "follow"),
            ("s_curve", "between"),
            ("loop", "follow"),
            ("loop", "cut"),
            ("loop", "between"),
        ]
    )
]


@pytest.mark.parametrize(("lane", "motion", "seed"), BRUTE)
@pytest.mark.parametrize("anchored", [False, True])
def test_exact_against_brute_force_grid(lane: str, motion: str, seed: int, anchored: bool) -> None:
    sc = make(lane, motion, seed, horizon=8, segments=12)
    sol, problem = solve(sc, anchored=anchored)
    brute, step = brute_force(problem)
    assert step <= TOL["dp_grid_step"] * (1 + 1e-9)
    assert sol.objective <= brute + TOL["dp_brute_order_rel"] * max(1.0, brute)
    assert brute - sol.objective <= _grid_bound(problem, sol, step) + 1e-12 * max(1.0, brute)


@pytest.mark.parametrize("seed", range(30))
def test_exact_against_brute_force_on_scattered_means(seed: int) -> None:
    sol, problem = solve(scatter(seed), anchored=False)
    brute, step = brute_force(problem)
    assert sol.objective <= brute + TOL["dp_brute_order_rel"] * max(1.0, brute)
    assert brute - sol.objective <= _grid_bound(problem, sol, step) + 1e-12 * max(1.0, brute)


def test_brute_force_sees_the_order() -> None:
    # The grid DP is a second method only if the order binds: here the per-waypoint optimum
    # steps backward, the monotone J is strictly above it, and the grid agrees with the DP.
    sc = make("hairpin", "between", 3, horizon=8, segments=12)
    sol, problem = solve(sc, anchored=False)
    assert (np.diff(problem.stitched.arcs) < -1.0).any()
    unconstrained = float(problem.stitched.objective.sum())
    brute, step = brute_force(problem)
    gap = sol.objective - unconstrained
    assert gap > 0.1 * max(1.0, unconstrained)
    assert abs(brute - sol.objective) <= _grid_bound(problem, sol, step) + 1e-9 * brute
    assert brute - unconstrained > 0.5 * gap


@pytest.mark.parametrize(
    ("lane", "motion", "seed"),
    [("straight", "follow", s) for s in range(4)] + [("curve", "follow", s) for s in range(4)],
)
@pytest.mark.parametrize("anchored", [False, True])
def test_equals_the_per_waypoint_optimum_when_it_is_monotone(
    lane: str, motion: str, seed: int, anchored: bool
) -> None:
    sc = make(lane, motion, seed, horizon=60, segments=90)
    sol, problem = solve(sc, anchored=anchored)
    exact = us_core.stitch(sc.trajectory, sc.goal, method="exact")
    assert (np.diff(exact.arcs) >= 0).all()  # the premise: the lane is followed forward
    if anchored:
        assert exact.arcs[0] >= project(sc.goal, sc.anchor).arcs[0]
    assert sol.objective == pytest.approx(exact.objective.sum(), rel=TOL["dp_exact_rel"])
    tol = TOL["dp_prefix_rel"] * _scale(sc)
    assert np.abs(sol.prefix - exact.prefix).max() <= tol
    assert np.abs(sol.goal_points - exact.goal_points).max() <= tol
    # Following the lane, each stage adds about one breakpoint to the K segments' pieces.
    k = sc.goal.num_segments
    assert sol.max_pieces <= k + 2 * problem.horizon


# --- properties ---------------------------------------------------------------------------------

scene_args = st.tuples(
    st.sampled_from(LANES),
    st.sampled_from(MOTIONS),
    st.integers(0, 10_000),
    st.integers(1, 30),
    st.integers(1, 40),
)


@settings(max_examples=60, deadline=None)
@given(args=scene_args, anchored=st.booleans(), lambda0=st.sampled_from([0.0, 0.55, 5.0]))
def test_never_below_the_unconstrained_optimum(
    args: tuple[str, str, int, int, int], anchored: bool, lambda0: float
) -> None:
    lane, motion, seed, horizon, segments = args
    sc = make(lane, motion, seed, horizon, segments)
    sol, problem = solve(sc, anchored=anchored, params=StitchParams(lambda0=lambda0))
    unconstrained = float(problem.stitched.objective.sum())
    assert sol.objective >= unconstrained - TOL["dp_exact_rel"] * max(1.0, unconstrained)


@pytest.mark.parametrize("lane", FOLDING)
@pytest.mark.parametrize("motion", ["follow", "cut", "stop", "between", "reverse"])
def test_folding_lanes_never_step_backward(lane: str, motion: str) -> None:
    folds = 0
    for seed in range(6):
        sc = make(lane, motion, seed, horizon=40, segments=40)
        sol, problem = solve(sc, anchored=seed % 2 == 0)
        assert (np.diff(sol.arcs) >= 0.0).all()
        exact = problem.stitched
        folds += int((np.diff(exact.arcs) < 0).any())
        assert sol.objective >= exact.objective.sum() * (1 - TOL["dp_exact_rel"])
    if motion in ("between", "reverse"):
        # The family is not vacuous: there the per-waypoint optimum does step backward.
        assert folds > 0


@settings(max_examples=40, deadline=None)
@given(
    args=scene_args,
    angle=st.floats(-np.pi, np.pi),
    shift=st.tuples(st.floats(-5e4, 5e4), st.floats(-5e4, 5e4)),
    anchored=st.booleans(),
)
def test_invariant_to_rotating_and_translating_the_scene(
    args: tuple[str, str, int, int, int],
    angle: float,
    shift: tuple[float, float],
    anchored: bool,
) -> None:
    lane, motion, seed, horizon, segments = args
    sc = make(lane, motion, seed, horizon, segments)
    a, _ = solve(sc, anchored=anchored)
    sc2 = moved(sc, angle, np.array(shift))
    b, _ = solve(sc2, anchored=anchored)
    assert b.objective == pytest.approx(a.objective, rel=TOL["rigid_rel"], abs=1e-9)
    rot = _rotation(angle)
    assert np.abs(b.arcs - a.arcs).max() <= TOL["rigid_abs"]
    assert np.abs((b.prefix - shift) @ rot - a.prefix).max() <= TOL["rigid_abs"]
    assert np.abs((b.goal_points - shift) @ rot - a.goal_points).max() <= TOL["rigid_abs"]


# --- edge cases ---------------------------------------------------------------------------------


def test_single_waypoint_is_the_per_waypoint_optimum() -> None:
    sc = make("hairpin", "cut", 1, horizon=1, segments=10)
    sol, problem = solve(sc, anchored=False)
    exact = problem.stitched
    assert sol.objective == pytest.approx(exact.objective.sum(), rel=TOL["dp_exact_rel"])
    assert np.abs(sol.prefix - exact.prefix).max() <= TOL["dp_prefix_rel"] * _scale(sc)


def test_two_point_goal() -> None:
    sc = make("straight", "between", 5, horizon=10, segments=1)
    assert sc.goal.num_segments == 1
    sol, problem = solve(sc, anchored=True)
    brute, step = brute_force(problem)
    assert sol.objective <= brute + TOL["dp_brute_order_rel"] * max(1.0, brute)
    assert brute - sol.objective <= _grid_bound(problem, sol, step) + 1e-12 * max(1.0, brute)
    assert (sol.segments == 0).all()


def test_zero_lambda_waypoints_keep_their_means() -> None:
    # λ0 = 0 and a compatible start: λ_t = 0 up to the breakaway, positive after it.
    sc = make("curve", "cut", 2, horizon=20, segments=20)
    sol, problem = solve(sc, anchored=False, params=StitchParams(lambda0=0.0))
    zero = problem.lambdas == 0.0
    assert zero.any() and not zero.all()
    assert np.array_equal(sol.prefix[zero], sc.trajectory.means[zero])
    # The leading waypoints cost nothing anywhere: ties give them the path's start.
    lead = np.cumprod(zero).astype(bool)
    assert lead.any() and (sol.arcs[lead] == 0.0).all()
    brute, step = brute_force(problem)
    assert sol.objective <= brute + TOL["dp_brute_order_rel"] * max(1.0, brute)
    assert brute - sol.objective <= _grid_bound(problem, sol, step) + 1e-12 * max(1.0, brute)


@pytest.mark.parametrize("seed", range(6))
def test_interior_zero_lambda_shares_its_predecessors_goal_point(seed: int) -> None:
    sc = scatter(seed)
    problem = prepare(sc.trajectory, sc.goal)
    zero = np.random.default_rng(seed).random(problem.horizon) < 0.4
    zero[1] = True
    lam = np.where(zero, 0.0, problem.lambdas)
    problem = dataclasses.replace(problem, lambdas=lam)
    sol = solve_monotone(problem)
    audit(sol, problem)
    prev = np.r_[0.0, sol.arcs[:-1]]
    assert (sol.arcs[zero] == prev[zero]).all()
    assert np.array_equal(sol.prefix[zero], sc.trajectory.means[zero])
    brute, step = brute_force(problem)
    assert sol.objective <= brute + TOL["dp_brute_order_rel"] * max(1.0, brute)
    assert brute - sol.objective <= _grid_bound(problem, sol, step) + 1e-12 * max(1.0, brute)


def test_all_zero_lambdas_cost_nothing_and_take_the_first_point() -> None:
    sc = make("loop", "follow", 4, horizon=15, segments=30)
    params = StitchParams(lambda0=0.0, alpha=1e-12)  # every waypoint compatible: T = H
    sol, problem = solve(sc, anchored=True, params=params)
    assert (problem.lambdas == 0.0).all()
    assert sol.objective == 0.0 and np.array_equal(sol.prefix, sc.trajectory.means)
    # Ties go to the smallest arc the order allows: the anchor's projection.
    assert np.allclose(sol.arcs, project(sc.goal, sc.anchor).arcs[0], rtol=0, atol=1e-12)


def test_anchor_at_the_far_end_forces_every_goal_point_there() -> None:
    sc = make("hairpin", "cut", 7, horizon=10, segments=16)
    end = sc.goal.points[-1] + 5.0 * (sc.goal.points[-1] - sc.goal.points[-2]) / np.hypot(
        *(sc.goal.points[-1] - sc.goal.points[-2])
    )
    sol, problem = solve(dataclasses.replace(sc, anchor=end), anchored=True)
    k = sc.goal.num_segments - 1
    assert (sol.segments == k).all() and (sol.taus == 1.0).all()
    assert np.allclose(sol.arcs, sc.goal.length, rtol=0, atol=1e-12)
    assert np.allclose(sol.goal_points, sc.goal.points[-1], rtol=0, atol=1e-9)


def test_anchor_on_an_interior_vertex() -> None:
    sc = make("s_curve", "follow", 2, horizon=10, segments=20)
    vertex = sc.goal.points[5]
    sol, problem = solve(dataclasses.replace(sc, anchor=vertex), anchored=True)
    assert sol.arcs[0] >= sc.goal.arcs[5] - 1e-9
    brute, step = brute_force(problem)
    assert sol.objective <= brute + TOL["dp_brute_order_rel"] * max(1.0, brute)
    assert brute - sol.objective <= _grid_bound(problem, sol, step) + 1e-12 * max(1.0, brute)


def test_coincident_means() -> None:
    # A stopped actor on a hairpin: every mean is the same point, covariances still grow.
    sc = make("hairpin", "stop", 0, horizon=12, segments=20)
    means = np.repeat(sc.trajectory.means[:1], 12, axis=0)
    sc = dataclasses.replace(sc, trajectory=GaussianTrajectory(means, sc.trajectory.covariances))
    sol, problem = solve(sc, anchored=False)
    brute, step = brute_force(problem)
    assert sol.objective <= brute + TOL["dp_brute_order_rel"] * max(1.0, brute)
    assert brute - sol.objective <= _grid_bound(problem, sol, step) + 1e-12 * max(1.0, brute)


def test_goal_point_on_a_vertex_is_reported_on_the_later_segment() -> None:
    # The mean sits outside a right-angle corner: the goal point is the corner itself.
    goal = GoalPath([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    traj = GaussianTrajectory([[11.0, -1.0]], [np.eye(2)])
    sol = monotone_exact(traj, goal)
    assert sol.segments.tolist() == [1] and sol.taus.tolist() == [0.0]
    assert sol.goal_points.tolist() == [[10.0, 0.0]] and sol.arcs.tolist() == [10.0]


def test_monotone_exact_matches_solve_monotone() -> None:
    sc = make("s_curve", "cut", 9, horizon=20, segments=30)
    shape = ActorShape(4.5, 1.9)
    a = monotone_exact(sc.trajectory, sc.goal, shape=shape, anchor=sc.anchor)
    b = solve_monotone(prepare(sc.trajectory, sc.goal, shape=shape, anchor=sc.anchor))
    assert a.objective == b.objective and np.array_equal(a.prefix, b.prefix)


# --- bad input ----------------------------------------------------------------------------------


def test_bad_input_names_the_argument() -> None:
    sc = make("straight", "follow", 0, horizon=5, segments=5)
    with pytest.raises(InputError, match="^problem: must be a JointProblem"):
        solve_monotone("not a problem")
    with pytest.raises(InputError, match="^problem: .*smoothness 0"):
        solve_monotone(prepare(sc.trajectory, sc.goal, smoothness=1.0))
    with pytest.raises(InputError, match="^problem: .*no turn radius"):
        solve_monotone(prepare(sc.trajectory, sc.goal, turn_radius=8.0))
    with pytest.raises(InputError, match="^anchor"):
        monotone_exact(sc.trajectory, sc.goal, anchor=[np.nan, 0.0])
    with pytest.raises(InputError, match="^anchor"):
        monotone_exact(sc.trajectory, sc.goal, anchor=[[0.0, 0.0], [1.0, 1.0]])
    with pytest.raises(InputError, match="^trajectory"):
        monotone_exact(sc.trajectory.means, sc.goal)
    with pytest.raises(InputError, match="^goal"):
        monotone_exact(sc.trajectory, sc.goal.points)
    with pytest.raises(InputError, match="^params"):
        monotone_exact(sc.trajectory, sc.goal, params={"lambda0": 1.0})


# --- the compiled twin and the ordered projection -----------------------------------------------


@pytest.mark.parametrize("anchored", [False, True])
def test_numba_and_numpy_programs_agree(monkeypatch: pytest.MonkeyPatch, anchored: bool) -> None:
    pytest.importorskip("numba", reason="the compiled dynamic program needs numba")
    from formulations import _monotone_numba

    monkeypatch.setattr(monotone, "_NB", _monotone_numba)
    scenes = [make(lane, motion, s, horizon=40, segments=40) for s, (lane, motion) in
              enumerate(zip(LANES, MOTIONS, strict=True))]  # fmt: skip
    scenes += [scatter(s) for s in range(10)]
    for sc in scenes:
        problem = prepare(sc.trajectory, sc.goal, anchor=sc.anchor if anchored else None)
        monkeypatch.setattr(monotone, "USE_NUMBA", True)
        fast = solve_monotone(problem)
        monkeypatch.setattr(monotone, "USE_NUMBA", False)
        slow = solve_monotone(problem)
        assert fast.dp_objective == pytest.approx(slow.dp_objective, rel=TOL["dp_numba"])
        assert fast.objective == pytest.approx(slow.objective, rel=TOL["dp_numba"])
        np.testing.assert_array_equal(fast.segments, slow.segments)
        np.testing.assert_allclose(fast.taus, slow.taus, rtol=0, atol=TOL["dp_numba"])
        assert (fast.pieces, fast.max_pieces) == (slow.pieces, slow.max_pieces)


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize(("length", "offset"), [(1000.0, 1e-4), (3000.0, 1e-6), (5000.0, 1e-5)])
def test_a_small_j_beside_a_long_segment_is_the_dps_value(
    monkeypatch: pytest.MonkeyPatch, compiled: bool, length: float, offset: float
) -> None:
    # Waypoints within 0.1 mm of a lane kilometres long, far from its vertices: J is 1e-11 to
    # 1e-7, while (a_k − μ_t)ᵀW_t(a_k − μ_t) is 1e7 to 1e9. Summed as c0 + c1·τ + c2·τ² the
    # dynamic program's value was off by up to 2e-4 relative (negative at J = 1.6e-11); in
    # vertex form it is J to rounding, and J is the sum of the per-waypoint optima (monotone).
    if compiled:
        pytest.importorskip("numba", reason="the compiled dynamic program needs numba")
        from formulations import _monotone_numba

        monkeypatch.setattr(monotone, "_NB", _monotone_numba)
    monkeypatch.setattr(monotone, "USE_NUMBA", compiled)
    t = np.arange(1, 61) * 0.1
    means = np.c_[length / 2 + 8.0 * t, offset * np.sin(7.0 * t)] + OFFSET
    traj = GaussianTrajectory(means, np.tile(0.01 * np.eye(2), (60, 1, 1)))
    goal = GoalPath(np.array([[0.0, 0.0], [length, 0.0], [length, length]]) + OFFSET)
    sol, problem = solve(Scene(traj, goal, means[0] - [0.8, 0.0]), anchored=True)
    exact = float(problem.stitched.objective.sum())
    assert np.all(np.diff(problem.stitched.arcs) > 0)  # the exact optimum is in order
    assert sol.dp_objective == pytest.approx(sol.objective, rel=TOL["dp_exact_rel"])
    assert sol.objective == pytest.approx(exact, rel=TOL["dp_exact_rel"])


@pytest.mark.skipif(
    os.environ.get("US_CORE_DISABLE_NUMBA", "") not in ("", "0"),
    reason="US_CORE_DISABLE_NUMBA turns the compiled path off on purpose",
)
def test_numba_is_used_when_installed() -> None:
    pytest.importorskip("numba", reason="the compiled dynamic program needs numba")
    assert monotone.USE_NUMBA


def _ordered_brute_force(
    goal: GoalPath, prefix: FloatArray, lambdas: FloatArray, s0: float
) -> float:
    """Min Σ λ_t‖y_t − G(σ_t)‖² over a non-decreasing σ grid (spacing ≤ 1 mm)."""
    n = int(np.ceil((goal.length - s0) / TOL["dp_grid_step"])) + 1
    grid = np.unique(np.r_[np.linspace(s0, goal.length, n), goal.arcs[goal.arcs >= s0]])
    g = point_at(goal, grid)
    v = np.zeros(grid.shape[0])
    for t in range(prefix.shape[0]):
        cost = lambdas[t] * np.sum((g - prefix[t]) ** 2, axis=1)
        v = cost + (np.minimum.accumulate(v) if t else 0.0)
    return float(v.min())


@pytest.mark.parametrize(("lane", "motion", "seed"), BRUTE)
def test_the_ordered_projection_is_the_least_in_order(lane: str, motion: str, seed: int) -> None:
    # For a fixed prefix (the reassignment of the joint program under monotone progress).
    sc = make(lane, motion, seed, horizon=8, segments=12)
    problem = prepare(sc.trajectory, sc.goal, anchor=sc.anchor, monotone=True)
    y = problem.stitched.prefix
    proj = problem.reassign(y)
    assert (np.diff(proj.arcs) >= 0).all()
    assert proj.arcs[0] >= project(sc.goal, sc.anchor).arcs[0] - TOL["order_abs"]
    value = float(np.dot(problem.lambdas, proj.values))
    brute = _ordered_brute_force(sc.goal, y, problem.lambdas, float(problem.anchor_arc))
    w = problem.lambdas
    bound = float(np.sum(2 * w * np.sqrt(proj.values) * 1e-3 + w * 1e-6))
    assert value <= brute + TOL["dp_brute_order_rel"] * max(1.0, brute)
    assert brute - value <= bound + 1e-12 * max(1.0, brute)
    # Never above the goal points the per-waypoint start had, once they are put in order.
    start = problem.start
    assert value <= float(np.dot(w, np.sum((y - start.goal_points) ** 2, axis=1))) * (1 + 1e-12)
