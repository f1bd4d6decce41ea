"""Monotone progress in the joint program: every back-end against the exact dynamic program.

With ``monotone=True``, ``smoothness=0`` and no turn radius each back-end must give the exact
monotone optimum of :mod:`formulations.monotone` (the reference, a second method: a dynamic
program, not a QP). With smoothness its J is bounded below by that optimum and above by J at the
optimum's arrays (the loop starts there and never raises J). On lanes that fold the goal points
never step backward, and the stitched path tracked by pure pursuit never loops, by this
criterion: the tracked heading's range (max − min of the unwrapped heading) stays within the
lane's own heading range plus π/2. A loop, a full circle of the tracker, adds 2π to the range
(checked on a path that has one).
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from benchmarks.scenes import make_scene
from formulations import JointResult, Status, build, solve_joint, turning
from formulations.monotone import monotone_exact
from formulations.problem import prepare
from tests.formulations.test_monotone import make
from tests.tolerances import TOL
from us_core import GaussianTrajectory, GoalPath, InputError, StitchParams
from us_core.tracking import pure_pursuit

BACKENDS = ("osqp", "casadi", "cvxpy")
# Scenes: the benchmark kinds (random, U-turn, sparse lane, leaving the lane) and the folding
# lanes of the exact solver's tests (hairpin, S-curve, a lane that loops across itself).
BENCH = [(kind, seed) for kind in ("random", "u_turn", "sparse", "leaves_lane") for seed in (0, 1)]
FOLDS = [
    ("hairpin", "cut", 0),
    ("hairpin", "between", 1),
    ("hairpin", "reverse", 2),
    ("s_curve", "follow", 3),
    ("s_curve", "between", 4),
    ("loop", "follow", 5),
    ("loop", "cut", 6),
    ("loop", "reverse", 7),
]


def _scene(name: str, seed: int, motion: str = "follow"):
    if name in ("hairpin", "s_curve", "loop"):
        return make(name, motion, seed, horizon=40, segments=40)
    return make_scene(name, seed, horizon=40, segments=60)


def _audit(res: JointResult) -> None:
    """A monotone solution: status, residuals, and its arcs in order from the anchor's."""
    assert res.status is Status.OPTIMAL, res.message
    assert res.monotone
    r = res.residuals()
    assert not r.violations(), r
    assert r.order <= TOL["order_abs"]
    assert (np.diff(res.arcs) >= 0).all()
    assert res.problem is not None
    if res.problem.anchor_arc is not None:
        assert res.arcs[0] >= res.problem.anchor_arc - TOL["order_abs"]


# --- smoothness 0: the exact monotone optimum ----------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("kind", "seed"), BENCH)
@pytest.mark.parametrize("anchored", [False, True])
def test_without_smoothness_every_backend_is_the_exact_monotone_optimum(
    backend: str, kind: str, seed: int, anchored: bool
) -> None:
    sc = _scene(kind, seed)
    anchor = sc.anchor if anchored else None
    ref = monotone_exact(sc.trajectory, sc.goal, anchor=anchor)
    res = solve_joint(sc.trajectory, sc.goal, anchor=anchor, monotone=True, backend=backend)
    _audit(res)
    assert res.objective == pytest.approx(ref.objective, rel=TOL["dp_exact_rel"])


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("lane", "motion", "seed"), FOLDS)
def test_on_folding_lanes_every_backend_is_the_exact_monotone_optimum(
    backend: str, lane: str, motion: str, seed: int
) -> None:
    sc = _scene(lane, seed, motion)
    ref = monotone_exact(sc.trajectory, sc.goal, anchor=sc.anchor)
    res = solve_joint(sc.trajectory, sc.goal, anchor=sc.anchor, monotone=True, backend=backend)
    _audit(res)
    assert res.objective == pytest.approx(ref.objective, rel=TOL["dp_exact_rel"])


scene_args = st.tuples(
    st.sampled_from(("straight", "curve", "hairpin", "s_curve", "loop")),
    st.sampled_from(("follow", "cut", "stop", "between", "reverse")),
    st.integers(0, 10_000),
    st.integers(1, 30),
    st.integers(1, 40),
)


@settings(max_examples=30, deadline=None)
@given(
    args=scene_args,
    backend=st.sampled_from(BACKENDS),
    anchored=st.booleans(),
    lambda0=st.sampled_from([0.0, 0.55, 5.0]),
)
# J = 3.7e-6 at H = 1: cvxpy 3.5e-12 above the DP (9e-7 relative), within Clarabel's gap.
@example(args=("curve", "stop", 110, 1, 1), backend="cvxpy", anchored=True, lambda0=0.55)
def test_hypothesis_every_backend_is_the_exact_monotone_optimum(
    args: tuple[str, str, int, int, int], backend: str, anchored: bool, lambda0: float
) -> None:
    lane, motion, seed, horizon, segments = args
    sc = make(lane, motion, seed, horizon, segments)
    anchor = sc.anchor if anchored else None
    params = StitchParams(lambda0=lambda0)
    ref = monotone_exact(sc.trajectory, sc.goal, params=params, anchor=anchor)
    res = solve_joint(
        sc.trajectory, sc.goal, params=params, anchor=anchor, monotone=True, backend=backend
    )
    _audit(res)
    floor = TOL["clarabel_abs"] if backend == "cvxpy" else 1e-12
    assert res.objective == pytest.approx(ref.objective, rel=TOL["dp_exact_rel"], abs=floor)


def test_the_start_is_the_exact_monotone_optimum() -> None:
    sc = _scene("u_turn", 2)
    p = prepare(sc.trajectory, sc.goal, anchor=sc.anchor, smoothness=3.0, monotone=True)
    ref = monotone_exact(sc.trajectory, sc.goal, anchor=sc.anchor)
    np.testing.assert_array_equal(p.start.segments, ref.segments)
    np.testing.assert_array_equal(p.start.taus, ref.taus)
    np.testing.assert_array_equal(p.start_prefix + p.origin, ref.prefix)
    # Without monotone progress: the exact per-waypoint start, as before.
    q = dataclasses.replace(p, monotone=False)
    np.testing.assert_array_equal(q.start.segments, p.stitched.segments)


# --- with smoothness ------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("kind", "seed"), BENCH[::2] + [("hairpin", 1), ("loop", 3)])
@pytest.mark.parametrize("w", [0.5, 10.0])
def test_with_smoothness_j_is_between_the_dp_and_its_arrays(
    backend: str, kind: str, seed: int, w: float
) -> None:
    sc = _scene(kind, seed, "cut")
    ref = monotone_exact(sc.trajectory, sc.goal, anchor=sc.anchor)
    res = solve_joint(
        sc.trajectory, sc.goal, anchor=sc.anchor, smoothness=w, monotone=True, backend=backend
    )
    _audit(res)
    assert res.problem is not None
    # J_w ≥ J_0 ≥ the monotone optimum of J_0; and the loop starts at that optimum's arrays.
    assert res.objective >= ref.objective * (1 - TOL["dp_exact_rel"])
    at_start = res.problem.local_objective(
        ref.prefix - res.problem.origin, ref.goal_points - res.problem.origin
    )
    assert res.objective <= at_start * (1 + TOL["monotone_rel"])
    steps = zip(res.history[:-1], res.history[1:], strict=True)
    assert all(a >= b * (1 - TOL["monotone_rel"]) for a, b in steps)


def test_with_smoothness_the_backends_agree_from_the_same_start() -> None:
    sc = _scene("u_turn", 0)
    out = [
        solve_joint(sc.trajectory, sc.goal, anchor=sc.anchor, smoothness=1.0, monotone=True,
                    backend=b)
        for b in BACKENDS
    ]  # fmt: skip
    for res in out:
        _audit(res)
    assert out[1].objective == pytest.approx(out[0].objective, rel=TOL["agree_rel"])
    assert out[2].objective == pytest.approx(out[0].objective, rel=TOL["agree_rel"])


# --- folding lanes: never a step back, never a loop -----------------------------------------------


@pytest.mark.parametrize("lane", ["hairpin", "s_curve", "loop"])
@pytest.mark.parametrize("motion", ["follow", "cut", "stop", "between", "reverse"])
def test_the_monotone_prefix_never_steps_backward(lane: str, motion: str) -> None:
    back = 0
    for seed in range(3):
        sc = make(lane, motion, seed, horizon=60, segments=60)
        kw = {"anchor": sc.anchor, "smoothness": 1.0}
        res = solve_joint(sc.trajectory, sc.goal, monotone=True, **kw)
        _audit(res)
        free = solve_joint(sc.trajectory, sc.goal, **kw)
        assert free.status is Status.OPTIMAL, free.message
        back += int((np.diff(free.arcs) < -1e-6).any())
    if motion in ("cut", "between", "reverse"):
        assert back > 0  # not vacuous: without the order the goal points do step back here


def _heading_range(points: np.ndarray) -> float:
    d = np.diff(points, axis=0)
    d = d[np.hypot(d[:, 0], d[:, 1]) > 1e-9]
    a = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    return float(a.max() - a.min())


def _tracked_range(path: np.ndarray, sc) -> float:
    """The heading range of pure pursuit along ``path`` (compare's settings) from y_0."""
    mu = sc.trajectory.means
    step = mu[0] - sc.anchor
    tr = pure_pursuit(
        path,
        sc.anchor,
        float(np.arctan2(step[1], step[0])),
        float(np.hypot(*step)) / sc.trajectory.dt,
        0.0,
        horizon=6.0,
        dt=0.1,
        lookahead=5.0,
        min_turn_radius=5.0,
        substeps=2,
    )
    return float(tr.heading.max() - tr.heading.min())


def test_the_loop_criterion_sees_a_loop() -> None:
    # The criterion can fail: a path with a circle of radius 12 m in it, tracked at 15 m/s,
    # makes the tracker go round it (a 6 m circle it cuts short: CONTRACT §4's tracker keeps
    # making progress, so only a loop wider than its lookahead traps it).
    goal = GoalPath(np.c_[np.linspace(0, 150, 76), np.zeros(76)])
    phi = np.linspace(-np.pi / 2, 1.5 * np.pi, 60)
    circle = np.c_[10 + 12 * np.cos(phi), 12 + 12 * np.sin(phi)]
    x = goal.points[:, 0]
    path = np.vstack((goal.points[x < 10], circle, goal.points[x > 10]))
    means = np.c_[np.arange(1, 11) * 1.5, np.zeros(10)]
    traj = GaussianTrajectory(means, np.tile(np.eye(2), (10, 1, 1)))
    sc = SimpleNamespace(trajectory=traj, anchor=np.zeros(2))
    bound = _heading_range(goal.points) + np.pi / 2
    assert _tracked_range(path, sc) > bound + np.pi
    assert _tracked_range(goal.points, sc) <= bound


@pytest.mark.parametrize(
    ("lane", "motion"),
    [
        (lane, motion)
        for lane in ("hairpin", "s_curve", "loop")
        for motion in ("follow", "cut", "stop")
    ]
    + [("u_turn", "bench")],
)
def test_the_tracked_monotone_path_never_loops(lane: str, motion: str) -> None:
    # The tracker starts from y_0 with the first step's heading and speed (compare's settings);
    # "between" and "reverse" scenes have no consistent initial state to track from.
    for seed in range(3):
        sc = (
            make_scene(lane, seed, 60, 90) if lane == "u_turn" else make(lane, motion, seed, 60, 60)
        )
        res = solve_joint(sc.trajectory, sc.goal, anchor=sc.anchor, smoothness=1.0, monotone=True)
        _audit(res)
        assert _tracked_range(res.path, sc) <= _heading_range(sc.goal.points) + np.pi / 2


# --- with a turn radius and with plug-ins ------------------------------------------------------


@pytest.mark.parametrize(
    ("kind", "seed"), [("u_turn", 0), ("u_turn", 1), ("random", 2), ("sparse", 0)]
)
def test_monotone_with_a_turn_radius(kind: str, seed: int) -> None:
    sc = make_scene(kind, seed, horizon=30, segments=40)
    kw = {"anchor": sc.anchor, "smoothness": 1.0, "backend": "casadi"}
    res = solve_joint(sc.trajectory, sc.goal, monotone=True, turn_radius=6.0, **kw)
    _audit(res)
    chain = np.vstack((sc.anchor, res.prefix))
    assert turning.max_curvature(chain) <= (1 + TOL["curvature_rel"]) / 6.0
    qp = solve_joint(sc.trajectory, sc.goal, monotone=True, **kw)
    _audit(qp)
    assert res.objective >= qp.objective * (1 - TOL["turn_order_rel"])


def test_monotone_with_plugins() -> None:
    sc = make_scene("u_turn", 3, horizon=30, segments=40)
    lo = float(sc.trajectory.means[:, 0].min()) - 1.0

    def corridor(y, g, ctx):
        return [y[:, 0] >= lo]

    res = solve_joint(
        sc.trajectory, sc.goal, anchor=sc.anchor, smoothness=1.0, monotone=True,
        backend="cvxpy", plugins=[corridor],
    )  # fmt: skip
    _audit(res)
    assert res.prefix[:, 0].min() >= lo - TOL["plugin_abs"]


# --- the loop keeps the order; bad input -------------------------------------------------------


def test_every_assignment_the_loop_tries_is_in_order(monkeypatch: pytest.MonkeyPatch) -> None:
    from formulations import reassign

    seen: list[np.ndarray] = []
    run = reassign.run

    def spy(problem, solve_fixed, **kw):
        def watched(segments, warm, taus):
            seen.append(np.asarray(segments).copy())
            build.order_bounds(segments, problem.anchor_position)  # raises when out of order
            return solve_fixed(segments, warm, taus)

        return run(problem, watched, **kw)

    monkeypatch.setattr(reassign, "run", spy)
    for lane, motion, seed in FOLDS:
        sc = _scene(lane, seed, motion)
        res = solve_joint(sc.trajectory, sc.goal, anchor=sc.anchor, smoothness=1.0, monotone=True)
        _audit(res)
    assert len(seen) > len(FOLDS)  # some scenes took more than one round


@pytest.mark.parametrize("value", ["yes", 1, 0, None, 1.0])
def test_monotone_must_be_a_bool(value: object) -> None:
    sc = make_scene("random", 0, horizon=5, segments=5)
    with pytest.raises(InputError, match="^monotone: must be True or False"):
        solve_joint(sc.trajectory, sc.goal, monotone=value)


def test_a_numpy_bool_is_a_bool() -> None:
    sc = make_scene("random", 0, horizon=5, segments=5)
    res = solve_joint(sc.trajectory, sc.goal, monotone=np.True_)
    _audit(res)


def test_a_backend_that_does_not_keep_the_order_says_so(monkeypatch: pytest.MonkeyPatch) -> None:
    from formulations import registry

    spec = registry.BACKENDS["osqp"]
    field = "monotone" if hasattr(spec, "monotone") else "qp"
    monkeypatch.setitem(registry.BACKENDS, "osqp", dataclasses.replace(spec, **{field: False}))
    sc = make_scene("random", 0, horizon=5, segments=5)
    with pytest.raises(InputError, match="^monotone: back-end 'osqp' does not keep"):
        solve_joint(sc.trajectory, sc.goal, monotone=True)
    solve_joint(sc.trajectory, sc.goal)  # without monotone progress it still solves


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("h", "k"), [(1, 1), (1, 4), (2, 1), (3, 2)])
def test_tiny_monotone_problems(backend: str, h: int, k: int) -> None:
    # A single waypoint (no order rows at all), two waypoints, a two-point goal path.
    means = np.c_[np.arange(h, 0, -1) * 1.0, np.ones(h)] + 1000.0  # driving backwards
    traj = GaussianTrajectory(means, np.tile(np.eye(2), (h, 1, 1)))
    goal = GoalPath(np.c_[np.linspace(0, 10, k + 1), np.zeros(k + 1)] + 1000.0)
    anchor = [1000.5, 1000.0]
    ref = monotone_exact(traj, goal, anchor=anchor)
    res = solve_joint(traj, goal, backend=backend, anchor=anchor, monotone=True)
    _audit(res)
    assert res.objective == pytest.approx(ref.objective, rel=TOL["dp_exact_rel"])
    for radius in [None, 20.0] if backend == "casadi" else [None]:
        smooth = solve_joint(
            traj, goal, backend=backend, smoothness=1.0, anchor=anchor, monotone=True,
            turn_radius=radius,
        )  # fmt: skip
        _audit(smooth)
