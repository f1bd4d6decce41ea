"""Every bad input gives a clear error naming the argument; degenerate valid input works."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from tests.tolerances import TOL
from us_core import (
    ActorShape,
    GaussianTrajectory,
    GoalPath,
    InputError,
    StitchError,
    StitchParams,
    stitch,
    stitch_batch,
)

EYE = np.tile(np.eye(2), (3, 1, 1))
MEANS = np.c_[np.arange(1.0, 4.0), np.zeros(3)]
GOAL = GoalPath([[0, 0], [10, 0]])


def test_error_base() -> None:
    assert issubclass(InputError, ValueError) and issubclass(InputError, StitchError)


@pytest.mark.parametrize(
    ("means", "cov", "match"),
    [
        (np.c_[[1, np.nan, 3], [0, 0, 0]], EYE, r"means\[1\]: contains NaN or inf"),
        (np.c_[[1, np.inf, 3], [0, 0, 0]], EYE, r"means\[1\]"),
        (
            MEANS,
            np.where(np.arange(3)[:, None, None] == 2, np.nan, EYE),
            r"covariances\[2\]: contains NaN",
        ),
        (
            MEANS,
            np.array([np.eye(2), [[1, 0.5], [0, 1]], np.eye(2)]),
            r"covariances\[1\]: is not symmetric",
        ),
        (
            MEANS,
            np.array([np.eye(2), np.eye(2), [[1, 2], [2, 1]]]),
            r"covariances\[2\]: is not positive definite",
        ),
        (
            MEANS,
            np.array([np.eye(2), -np.eye(2), np.eye(2)]),
            r"covariances\[1\]: is not positive definite",
        ),
        (MEANS, EYE[:2], r"covariances: must have shape \(H, 2, 2\) = \(3, 2, 2\)"),
        (MEANS[:, :1], EYE, r"means: must have shape \(H, 2\)"),
        (np.zeros((0, 2)), EYE[:0], r"means: must have shape \(H, 2\) with H >= 1"),
    ],
)
def test_bad_trajectory(means: np.ndarray, cov: np.ndarray, match: str) -> None:
    with pytest.raises(InputError, match=match):
        GaussianTrajectory(means, cov)


def test_nearly_symmetric_is_symmetrised() -> None:
    cov = np.array([[[1.0, 0.3], [0.3 + 1e-12, 2.0]]])
    traj = GaussianTrajectory([[0.0, 0.0]], cov)
    assert traj.covariances[0, 0, 1] == traj.covariances[0, 1, 0]


@pytest.mark.parametrize(
    ("dt", "match"),
    [
        (0.0, "dt: must be > 0"),
        (-1, "dt"),
        (np.nan, "dt"),
        ("x", "dt: must be a number"),
    ],
)
def test_bad_dt(dt: object, match: str) -> None:
    with pytest.raises(InputError, match=match):
        GaussianTrajectory(MEANS, EYE, dt=dt)


def test_bad_headings() -> None:
    with pytest.raises(InputError, match=r"headings: must have shape \(H,\) = \(3,\)"):
        GaussianTrajectory(MEANS, EYE, headings=[0.0, 1.0])


@pytest.mark.parametrize(
    ("points", "match"),
    [
        ([[0, 0]], "at least two distinct points"),
        ([[1, 1], [1, 1 + 1e-12]], "at least two distinct points"),
        ([[0, 0], [np.nan, 1]], r"points\[1\]: contains NaN"),
        ([0, 1, 2], r"points: must have shape \(K\+1, 2\)"),
    ],
)
def test_bad_goal(points: list, match: str) -> None:
    with pytest.raises(InputError, match=match):
        GoalPath(points)


def test_goal_from_linestring_and_merging() -> None:
    g = GoalPath.from_linestring(shapely.LineString([(0, 0), (0, 0), (1, 0), (1, 1e-10), (2, 0)]))
    np.testing.assert_array_equal(g.points, [[0, 0], [1, 0], [2, 0]])
    with pytest.raises(InputError, match="line: must be a shapely LineString"):
        GoalPath.from_linestring([(0, 0), (1, 1)])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"lambda0": -0.1}, "lambda0: must be >= 0"),
        ({"alpha": 0.0}, r"alpha: must be in \(0, 1\]"),
        ({"alpha": 1.5}, r"alpha: must be in \(0, 1\]"),
        ({"c": 0.0}, "c: must be > 0"),
        ({"c": -1.0}, "c: must be > 0"),
        ({"iterations": 0}, "iterations: must be an integer >= 1"),
        ({"iterations": 2.5}, "iterations: must be an integer"),
        ({"sample_distance": 0.0}, r"sample_distance: must be in \(0, decay_distance"),
        ({"sample_distance": 11.0}, r"sample_distance: must be in \(0, decay_distance = 10.0\]"),
        (
            {"projection": "manhattan"},
            "projection: unknown 'manhattan'; valid: mahalanobis, euclidean",
        ),
        ({"lambda0": np.inf}, "lambda0: must be finite"),
        ({"decay": 3}, "decay: must be a callable"),
        ({"decay_distance": 0.0}, "decay_distance: must be > 0"),
    ],
)
def test_bad_params(kwargs: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        StitchParams(**kwargs)


def test_bad_method_and_polygons() -> None:
    traj = GaussianTrajectory(MEANS, EYE)
    with pytest.raises(InputError, match="method: unknown 'fast'; valid: alternating, exact"):
        stitch(traj, GOAL, method="fast")
    with pytest.raises(InputError, match=r"polygons: has 2 footprints but means has H = 3"):
        stitch(traj, GOAL, np.zeros((2, 4, 2)))
    with pytest.raises(InputError, match=r"polygons: must have shape \(H, V, 2\) with V >= 3"):
        stitch(traj, GOAL, np.zeros((3, 2, 2)))
    with pytest.raises(InputError, match=r"polygons\[1\]: contains NaN"):
        stitch(traj, GOAL, np.where(np.arange(3)[:, None, None] == 1, np.nan, np.zeros((3, 4, 2))))
    # One actor's errors name stitch's own arguments, without a batch index.
    with pytest.raises(InputError, match=r"^polygons: give either polygons or shape, not both"):
        stitch(traj, GOAL, np.zeros((3, 4, 2)), shape=ActorShape(4, 2))
    with pytest.raises(InputError, match=r"^shape: must be an ActorShape, got str"):
        stitch(traj, GOAL, shape="car")
    with pytest.raises(InputError, match=r"^trajectory: must be GaussianTrajectory, got ndarray"):
        stitch(MEANS, GOAL, shape=ActorShape(4, 2))
    with pytest.raises(InputError, match=r"^goal: must be a GoalPath, got list"):
        stitch(traj, [[0, 0], [1, 0]], shape=ActorShape(4, 2))
    with pytest.raises(InputError, match="width: must be > 0"):
        ActorShape(4.0, 0.0)
    with pytest.raises(InputError, match=r"goals: has 1 entries for 2 trajectories"):
        stitch_batch([traj, traj], [GOAL])
    with pytest.raises(InputError, match=r"trajectories\[0\]: must be GaussianTrajectory"):
        stitch_batch([MEANS], GOAL)


def test_bad_decay_output() -> None:
    traj = GaussianTrajectory(np.c_[np.arange(1.0, 4.0), [0, 5, 9]], EYE)
    params = StitchParams(decay=lambda t, big_t: -np.ones_like(t))
    with pytest.raises(InputError, match=r"decay: f\(t, T\) must return one finite value > 0"):
        stitch(traj, GOAL, params=params)


@pytest.mark.parametrize("method", ["alternating", "exact"])
def test_degenerate_but_valid(method: str) -> None:
    # H = 1 with a two-point path.
    one = GaussianTrajectory([[1.0, 1.0]], [np.eye(2)])
    r = stitch(one, GOAL, shape=ActorShape(4, 2), method=method)
    assert r.prefix.shape == (1, 2) and r.breakaway == 1
    # Duplicate consecutive points in the goal.
    g = GoalPath([[0, 0], [5, 0], [5, 0], [10, 0]])
    assert g.num_segments == 2
    assert np.isfinite(stitch(GaussianTrajectory(MEANS, EYE), g, method=method).path).all()
    # Footprint overlapping the path everywhere: T = H; nowhere (and far): T = 0.
    on = stitch(GaussianTrajectory(MEANS, EYE), GOAL, shape=ActorShape(4, 2), method=method)
    assert on.breakaway == 3 and (on.scores == 1).all()
    far = stitch(
        GaussianTrajectory(MEANS + [0, 50], EYE), GOAL, shape=ActorShape(4, 2), method=method
    )
    assert far.breakaway == 0 and (far.scores < TOL["vanishing_score"]).all()
    # λ0 = 0 with T = H: y = μ.
    r0 = stitch(
        GaussianTrajectory(MEANS + [0, 0.5], EYE),
        GOAL,
        params=StitchParams(lambda0=0),
        method=method,
    )
    assert r0.breakaway == 3
    np.testing.assert_array_equal(r0.prefix, MEANS + [0, 0.5])


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: StitchParams(lambda0=1e160), r"lambda0: must be <= 1e\+12"),
        (lambda: StitchParams(c=1e-300), r"c: must be >= 1e-06"),
        (
            lambda: StitchParams(sample_distance=1e-6),
            r"sample_distance: gives 10000000 extension samples",
        ),
        (
            lambda: GaussianTrajectory(MEANS, EYE * 1e200),
            r"covariances\[0\]: has an entry of 1e\+200 m²; valid: eigenvalues within",
        ),
        (
            lambda: GaussianTrajectory(MEANS, EYE * 1e-13),
            r"covariances\[0\]: has eigenvalues 1e-13 and 1e-13 m²",
        ),
        (
            lambda: GaussianTrajectory(MEANS, np.tile(np.diag([1e-6, 1e7]), (3, 1, 1))),
            r"covariances\[0\]: .* the largest at most 1e\+12 times the least",
        ),
        (lambda: GaussianTrajectory(MEANS + [0, 2e9], EYE), r"means\[0\]: has a coordinate 2e\+09"),
        (lambda: GoalPath([[0, 0], [1e10, 0]]), r"points\[1\]: has a coordinate 1e\+10 m"),
        (lambda: ActorShape(1e12, 2.0), r"length: must be > 0.0 and <= 1000000000.0"),
        (
            lambda: stitch(GaussianTrajectory(MEANS, EYE), GOAL, np.full((3, 4, 2), -5e9)),
            r"polygons\[0\]: has a coordinate -5e\+09",
        ),
    ],
)
def test_extreme_values_are_bounded(make: object, match: str) -> None:
    # Finite but extreme values would overflow inside the solvers (a raw ZeroDivisionError in
    # the compiled exact solver for λ0 = 1e160, NaN on the numpy path): each limit names its
    # argument at the boundary instead.
    with pytest.raises(InputError, match=match):
        make()  # type: ignore[operator]  # the parametrised callables


def test_a_decay_that_blows_lambda_up_is_named() -> None:
    traj = GaussianTrajectory(np.c_[np.arange(1.0, 4.0), [0, 5, 9]], EYE)
    params = StitchParams(decay=lambda t, big_t: np.full(t.shape, 1e-300))
    with pytest.raises(InputError, match=r"decay: f\(t, T\) gives λ_t = .* at most 1e\+40"):
        stitch(traj, GOAL, params=params)


@pytest.mark.parametrize("method", ["alternating", "exact"])
@pytest.mark.parametrize("projection", ["mahalanobis", "euclidean"])
def test_values_at_the_limits_give_finite_results(method: str, projection: str) -> None:
    # Every limit at once (both ends of the eigenvalues, the largest condition number, also
    # rotated a little inside the limits, λ0 and the smallest c, coordinates near 1e9 m): the
    # results are finite on whichever path runs.
    h = 6
    t = np.arange(1, h + 1, dtype=float)
    ill = np.array([[1e12, 0.0], [0.0, 1.0]])
    rot = np.array([[0.6, -0.8], [0.8, 0.6]])
    tilted = rot @ np.diag([5e11, 1.0]) @ rot.T
    covs = np.array([np.eye(2) * 1e-12, np.eye(2) * 1e12, ill, tilted, ill * 1e-12, ill])
    covs = 0.5 * (covs + np.swapaxes(covs, 1, 2))
    origin = np.array([1e9 - 200.0, -1e9 + 200.0])
    traj = GaussianTrajectory(origin + np.c_[10 * t, 0.5 * t**2], covs)
    goal = GoalPath(origin + [[0.0, 3.0], [30.0, 3.0], [60.0, 40.0]])
    params = StitchParams(lambda0=1e12, c=1e-6, projection=projection)
    for p in (params, StitchParams(lambda0=0.0, c=1e-6, projection=projection)):
        r = stitch(traj, goal, shape=ActorShape(4.5, 1.9), params=p, method=method)
        for name in ("prefix", "scores", "lambdas", "objective", "covariances", "path", "steps"):
            assert np.isfinite(getattr(r, name)).all(), name


def test_stitch_batch_rejects_what_is_not_a_sequence_of_trajectories() -> None:
    traj = GaussianTrajectory(MEANS, EYE)
    with pytest.raises(InputError, match="trajectories: must be a sequence of GaussianTrajectory"):
        stitch_batch(5, GOAL)
    with pytest.raises(InputError, match=r"got GaussianTrajectory \(stitch\(\) takes one\)"):
        stitch_batch(traj, GOAL)
    assert len(stitch_batch((tr for tr in [traj, traj]), GOAL)) == 2  # any iterable


@pytest.mark.parametrize(
    ("make", "name", "what"),
    [
        (lambda: GaussianTrajectory(MEANS + 1j, EYE), "means", "complex"),
        (lambda: GaussianTrajectory(MEANS, EYE + 0j), "covariances", "complex"),
        (lambda: GaussianTrajectory(np.ones((3, 2), bool), EYE), "means", "boolean"),
        (lambda: GoalPath(np.array([[0, 0], [10, 1j]])), "points", "complex"),
        (lambda: GaussianTrajectory(MEANS, EYE, headings=np.ones(3, bool)), "headings", "boolean"),
    ],
)
def test_complex_and_boolean_arrays_are_no_numbers(make: object, name: str, what: str) -> None:
    # numpy turns complex means into real ones with only a ComplexWarning (the imaginary part
    # dropped) and booleans into 0 and 1: both were accepted as coordinates.
    with pytest.raises(InputError, match=rf"^{name}: must be an array of real numbers.*{what}"):
        make()  # type: ignore[operator]


def test_an_input_error_pickles_whole() -> None:
    # A worker's error reaches the driver through pickle: it unpickled as a TypeError
    # (InputError.__init__ missing 'message') before.
    import pickle

    e = pickle.loads(pickle.dumps(InputError("anchors", "contains NaN", 3)))
    assert isinstance(e, InputError)
    assert (e.argument, e.message, e.index, str(e)) == (
        "anchors",
        "contains NaN",
        3,
        "anchors[3]: contains NaN",
    )
