"""The paper's method, each part checked by a second method (CONTRACT §2)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.tolerances import TOL
from tests.us_core.conftest import random_scene, u_turn
from tests.us_core.test_geometry import dense
from us_core import (
    ActorShape,
    GaussianTrajectory,
    GoalPath,
    StitchParams,
    breakaway,
    compatibility_scores,
    footprints,
    lambda_schedule,
    posterior_covariances,
    solve_alternating,
    solve_exact,
    stitch,
    stitch_batch,
    waypoint_objective,
)
from us_core.extension import extension
from us_core.geometry import lateral_offset, normal_at, point_at, project


def brute_force_exact(traj: GaussianTrajectory, goal: GoalPath, lam: np.ndarray) -> np.ndarray:
    """Min over y of F_t by dense sampling of g on the path (spacing 1 mm), closed form in y."""
    g = dense(goal)
    out = np.empty(traj.horizon)
    for t in range(traj.horizon):
        mu, cov, la = traj.means[t], traj.covariances[t], lam[t]
        if la == 0:
            out[t] = 0.0
            continue
        w = np.linalg.inv(cov + np.eye(2) / la)
        d = g - mu
        out[t] = np.einsum("si,ij,sj->s", d, w, d).min()
    return out


@pytest.mark.parametrize("seed", range(6))
def test_exact_against_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    traj, goal = random_scene(rng, h=12, k=8)
    lam = rng.uniform(0, 3, traj.horizon)
    lam[0] = 0.0
    sol = solve_exact(traj, goal, lam)
    f_exact = waypoint_objective(traj, goal, lam, sol.prefix)
    brute = brute_force_exact(traj, goal, lam)
    assert (f_exact <= brute + TOL["brute_force_abs"]).all()
    np.testing.assert_allclose(
        f_exact, brute, rtol=TOL["brute_force_rel"], atol=TOL["brute_force_abs"]
    )
    # The exact y is the closed form for its g, and g is the closest point of G to y.
    np.testing.assert_allclose(
        project(goal, sol.prefix).distances[1:],
        np.linalg.norm(sol.prefix - sol.goal_points, axis=1)[1:],
        atol=TOL["closed_form"],
    )
    alt = solve_alternating(traj, goal, lam, 10)
    f_alt = waypoint_objective(traj, goal, lam, alt.prefix)
    assert (f_exact <= f_alt + TOL["objective_order"] * (1 + f_alt)).all()


def test_closed_form_is_the_product_of_gaussians(rng: np.random.Generator) -> None:
    traj, goal = random_scene(rng)
    lam = rng.uniform(0.01, 5, traj.horizon)
    sol = solve_exact(traj, goal, lam)
    for t in range(traj.horizon):
        p = np.linalg.inv(traj.covariances[t])
        y = np.linalg.solve(p + lam[t] * np.eye(2), p @ traj.means[t] + lam[t] * sol.goal_points[t])
        np.testing.assert_allclose(
            sol.prefix[t], y, rtol=TOL["closed_form"], atol=TOL["closed_form"]
        )
    post = posterior_covariances(traj, lam)
    want = np.linalg.inv(np.linalg.inv(traj.covariances) + lam[:, None, None] * np.eye(2))
    np.testing.assert_allclose(post, want, rtol=TOL["closed_form"], atol=TOL["rounding"])


@pytest.mark.parametrize("seed", range(5))
def test_alternating_objective_never_increases(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    traj, goal = random_scene(rng, h=15, k=10)
    if seed == 4:
        traj, goal = u_turn()
    lam = rng.uniform(0.1, 5, traj.horizon)
    prev = waypoint_objective(traj, goal, lam, traj.means)
    for m in range(1, 12):
        f = waypoint_objective(traj, goal, lam, solve_alternating(traj, goal, lam, m).prefix)
        assert (f <= prev + TOL["objective_order"] * (1 + prev)).all()
        prev = f


def test_alternating_is_the_papers_iteration(rng: np.random.Generator) -> None:
    traj, goal = random_scene(rng, h=8)
    lam = rng.uniform(0.1, 2, traj.horizon)
    y = traj.means.copy()
    for _ in range(4):
        g = project(goal, y).points
        y = np.array(
            [
                np.linalg.solve(np.linalg.inv(s) + la * np.eye(2), np.linalg.inv(s) @ m + la * gg)
                for s, m, la, gg in zip(traj.covariances, traj.means, lam, g, strict=True)
            ]
        )
    sol = solve_alternating(traj, goal, lam, 4)
    np.testing.assert_allclose(sol.prefix, y, atol=TOL["closed_form"])
    np.testing.assert_allclose(sol.goal_points, g, atol=TOL["closed_form"])


def test_scores_against_brute_force(rng: np.random.Generator) -> None:
    for _ in range(5):
        traj, goal = random_scene(rng, h=10)
        shape = ActorShape(4.0, 1.8)
        polys = footprints(traj, shape)
        samples = dense(goal)
        line = goal.as_linestring()
        for proj in ("mahalanobis", "euclidean"):
            s = compatibility_scores(traj, goal, shape=shape, projection=proj)
            for t in range(traj.horizon):
                if shapely.intersects(shapely.Polygon(polys[t]), line):
                    assert s[t] == 1.0
                    continue
                p = np.linalg.inv(traj.covariances[t])
                if proj == "mahalanobis":
                    d = samples[None] - polys[t][:, None]
                    d2 = np.einsum("vsi,ij,vsj->vs", d, p, d).min()
                else:
                    e = project(goal, polys[t]).points - polys[t]
                    d2 = np.einsum("vi,ij,vj->v", e, p, e).min()
                np.testing.assert_allclose(
                    s[t], np.exp(-d2 / 2), rtol=TOL["sampled_score_rel"], atol=TOL["rounding"]
                )
        # Mahalanobis D² is a minimum over all of G, so never below the Euclidean shortcut's S.
        sm = compatibility_scores(traj, goal, shape=shape)
        se = compatibility_scores(traj, goal, shape=shape, projection="euclidean")
        assert (sm >= se - TOL["rounding"]).all()


def test_breakaway_is_the_last_compatible_waypoint() -> None:
    assert breakaway([0.9, 0.2, 0.6, 0.1], 0.5) == 3
    assert breakaway([0.1, 0.2], 0.5) == 0
    assert breakaway([1.0, 1.0], 1.0) == 2


def test_schedule_closed_form(rng: np.random.Generator) -> None:
    traj, goal = random_scene(rng, h=10)
    params = StitchParams(lambda0=0.3, c=2.0)
    lam = lambda_schedule(traj, goal, 4, params)
    pull = np.einsum("hij,hj->hi", traj.precisions, traj.means - project(goal, traj.means).points)
    t = np.arange(1, 11)
    want = np.where(t <= 4, 0.3, 0.3 + (t - 4) * np.linalg.norm(pull, axis=1) / 2.0)
    np.testing.assert_allclose(lam, want, rtol=TOL["rounding"])
    custom = StitchParams(lambda0=0.3, c=2.0, decay=lambda t, big_t: np.exp(-(t - big_t) / 3.0))
    lam2 = lambda_schedule(traj, goal, 4, custom)
    want2 = np.where(
        t <= 4, 0.3, 0.3 + np.linalg.norm(pull, axis=1) / (2.0 * np.exp(-(t - 4) / 3.0))
    )
    np.testing.assert_allclose(lam2, want2, rtol=TOL["rounding"])


def test_extension_lands_on_the_path_and_keeps_the_side() -> None:
    goal = GoalPath([[0, 0], [30, 0], [30, 40]])
    for side in (+1, -1):
        params = StitchParams(sample_distance=1.5, decay_distance=10.0)  # J = 6
        y = np.array([[5.0, 0.7 * side], [8.0, 2.0 * side]])
        from us_core import full_path

        path = full_path(y, goal, params)
        ext = path[2:8]
        j = np.arange(1, 7)
        np.testing.assert_allclose(ext[:, 0], 8 + 1.5 * j)
        np.testing.assert_allclose(ext[:, 1], 2.0 * side * (1 - j / 6))
        assert (np.sign(ext[:-1, 1]) == side).all()
        assert ext[-1, 1] == 0.0
        np.testing.assert_array_equal(path[8:], [[30, 0], [30, 40]])


def test_extension_across_a_vertex_and_past_the_end() -> None:
    goal = GoalPath([[0, 0], [10, 0], [10, 10]])
    params = StitchParams(sample_distance=1.0, decay_distance=4.0)
    path = full_path_of([[8.0, 1.0]], goal, params)
    # σ_H = 8; samples at 9, 10 (vertex: the later segment's normal, -x), 11, 12.
    np.testing.assert_allclose(path[1:5], [[9, 0.75], [10 - 0.5, 0], [10 - 0.25, 1], [10, 2]])
    np.testing.assert_array_equal(path[5:], [[10, 10]])
    # Near the end, right of the path (e = -0.5, n = -x): only σ = 19.5 fits, then the end.
    path = full_path_of([[10.5, 8.5]], goal, params)
    np.testing.assert_allclose(path[1:], [[10 + 0.5 * 0.75, 9.5], [10, 10]])


def full_path_of(prefix: list, goal: GoalPath, params: StitchParams) -> np.ndarray:
    from us_core import full_path

    return full_path(np.array(prefix), goal, params)


def test_stitch_fields_are_consistent(rng: np.random.Generator) -> None:
    traj, goal = random_scene(rng, h=20)
    for method in ("alternating", "exact"):
        r = stitch(traj, goal, shape=ActorShape(4.5, 1.9), method=method)
        assert r.prefix.shape == (20, 2) and r.covariances.shape == (20, 2, 2)
        np.testing.assert_array_equal(r.path[:20], r.prefix)
        np.testing.assert_allclose(
            r.objective, waypoint_objective(traj, goal, r.lambdas, r.prefix), rtol=TOL["rounding"]
        )
        assert r.breakaway == breakaway(r.scores, 0.5)
        np.testing.assert_allclose(
            r.lambdas, lambda_schedule(traj, goal, r.breakaway), rtol=TOL["rounding"]
        )
        np.testing.assert_allclose(point_at(goal, r.arcs), r.goal_points, atol=TOL["closed_form"])
        assert r.iterations == (10 if method == "alternating" else 1) and r.elapsed > 0
        with pytest.raises(AttributeError):
            r.breakaway = 3  # type: ignore[misc]


@pytest.mark.parametrize("method", ["alternating", "exact"])
def test_u_turn(method: str) -> None:
    traj, goal = u_turn()
    r = stitch(traj, goal, shape=ActorShape(4.5, 1.9), method=method)
    assert np.isfinite(r.path).all()
    # The exact method never does worse than the alternating one on any waypoint.
    other = stitch(traj, goal, shape=ActorShape(4.5, 1.9), method="exact")
    assert (other.objective <= r.objective + TOL["objective_order"] * (1 + r.objective)).all()


def rotation(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


@settings(max_examples=25, deadline=None)
@given(
    st.integers(0, 10_000),
    st.floats(-np.pi, np.pi),
    st.floats(-2000, 2000),
    st.floats(-2000, 2000),
    st.sampled_from(["alternating", "exact"]),
)
def test_rigid_motion_moves_the_result(
    seed: int, theta: float, dx: float, dy: float, method: str
) -> None:
    traj, goal = random_scene(np.random.default_rng(seed), h=10, k=6)
    rot, shift = rotation(theta), np.array([dx, dy])
    traj2 = GaussianTrajectory(traj.means @ rot.T + shift, rot @ traj.covariances @ rot.T)
    goal2 = GoalPath(goal.points @ rot.T + shift)
    shape = ActorShape(4.5, 1.9)
    a = stitch(traj, goal, shape=shape, method=method)
    b = stitch(traj2, goal2, shape=shape, method=method)
    assert a.breakaway == b.breakaway
    np.testing.assert_allclose(b.prefix, a.prefix @ rot.T + shift, atol=TOL["rigid_motion"])
    np.testing.assert_allclose(
        b.objective, a.objective, rtol=TOL["rigid_motion"], atol=TOL["rigid_objective_abs"]
    )
    np.testing.assert_allclose(b.covariances, rot @ a.covariances @ rot.T, atol=TOL["closed_form"])


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from(["alternating", "exact"]))
def test_lambda_limits(seed: int, method: str) -> None:
    traj, goal = random_scene(np.random.default_rng(seed), h=8, k=6)
    # λ → ∞ (and T = H: alpha tiny keeps λ_t = λ0 everywhere): y on the path.
    big = stitch(traj, goal, params=StitchParams(lambda0=1e9, alpha=1e-300), method=method)
    assert big.breakaway == traj.horizon
    assert (project(goal, big.prefix).distances < TOL["on_path"]).all()
    # λ = 0 everywhere: y = μ.
    zero = stitch(traj, goal, params=StitchParams(lambda0=0.0, alpha=1e-300), method=method)
    np.testing.assert_array_equal(zero.prefix, traj.means)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from(["alternating", "exact"]), st.booleans())
def test_batch_equals_one_call_each(seed: int, method: str, mixed: bool) -> None:
    rng = np.random.default_rng(seed)
    scenes = [
        random_scene(rng, h=int(rng.integers(1, 15)), k=int(rng.integers(1, 10))) for _ in range(5)
    ]
    trajs = [s[0] for s in scenes]
    goals = [s[1] for s in scenes]
    shapes = [ActorShape(4.5, 1.9), None, ActorShape(2.0, 1.0), None, ActorShape(4.5, 1.9)]
    polys: list = [None] * 5
    if mixed:
        polys[1] = footprints(trajs[1], ActorShape(3.0, 3.0))[:, :3]  # triangles
        shapes[1] = None
    batch = stitch_batch(trajs, goals, polys, shapes=shapes, method=method)
    for i in range(5):
        one = stitch(trajs[i], goals[i], polys[i], shape=shapes[i], method=method)
        for name in (
            "prefix",
            "goal_points",
            "segments",
            "scores",
            "lambdas",
            "objective",
            "covariances",
            "path",
            "steps",
        ):
            got, want = getattr(batch[i], name), getattr(one, name)
            np.testing.assert_allclose(got, want, rtol=TOL["rounding"], atol=TOL["rounding"])
        assert batch[i].breakaway == one.breakaway


@settings(max_examples=30, deadline=None)
@given(
    st.integers(0, 10_000),
    st.floats(-1.5, 1.5).filter(lambda e: abs(e) > 1e-3),
    st.floats(0.3, 3.0),
    st.floats(2.0, 15.0),
)
def test_extension_property(seed: int, offset: float, s: float, d: float) -> None:
    # A long gently wiggling path; y_H at a signed offset from a point in its first part.
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.uniform(3, 6, 30))
    goal = GoalPath(np.c_[x, rng.normal(0, 0.3, 30)])
    params = StitchParams(sample_distance=min(s, d), decay_distance=d)
    sigma = float(rng.uniform(0, 0.3 * goal.length))
    y_h = point_at(goal, sigma)[0] + offset * normal_at(goal, sigma)[0]
    e = float(lateral_offset(goal, y_h)[0])
    ext = extension(goal, y_h, params)
    assert len(ext) == params.extension_samples  # the path is long enough for all J samples
    # The J-th sample lies on the path; every other keeps the side of the offset.
    assert project(goal, ext[-1]).distances[0] < TOL["closed_form"]
    lat = lateral_offset(goal, ext[:-1])
    assert (np.sign(lat[np.abs(lat) > TOL["closed_form"]]) == np.sign(e)).all()


@pytest.mark.parametrize("method", ["alternating", "exact"])
def test_the_closed_form_keeps_its_digits_on_an_ill_conditioned_covariance(method: str) -> None:
    # Σ of eigenvalues 1e6 and 1e-5 m² (condition 1e11, valid input), λ = 5.4e6: λΣg is ~3e14
    # beside μ ~ 60 m in (I + λΣ)⁻¹(μ + λΣg), and y came out 0.6 mm from the minimiser of F_t
    # for its own g_t (the monotone dynamic program's J then sat 3e-6 above OSQP's).
    # y = g + (I + λΣ)⁻¹(μ − g) is the same formula without the cancellation.
    c, s = np.cos(0.7), np.sin(0.7)
    rot = np.array([[c, -s], [s, c]])
    cov = (rot @ np.diag([1e6, 1e-5]) @ rot.T)[None]
    traj = GaussianTrajectory([[55.0, 10.075]], cov)
    goal = GoalPath([[0, 0], [30, 0], [60, 20], [100, 20]])
    res = stitch(traj, goal, params=StitchParams(lambda0=5.4e6), method=method)
    ld = np.longdouble
    m = np.eye(2, dtype=ld) + ld(res.lambdas[0]) * cov[0].astype(ld)
    inv = np.array([[m[1, 1], -m[0, 1]], [-m[1, 0], m[0, 0]]]) / (
        m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    )
    g = res.goal_points[0].astype(ld)
    want = (g + inv @ (traj.means[0].astype(ld) - g)).astype(float)
    assert np.hypot(*(res.prefix[0] - want)) <= TOL["ill_conditioned_abs"]
