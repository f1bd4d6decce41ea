"""Projections and path geometry against brute force and shapely."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.tolerances import TOL
from us_core import GoalPath, InputError
from us_core.geometry import (
    lateral_offset,
    normal_at,
    point_at,
    project,
    project_mahalanobis,
    project_polyline,
    project_segments,
    tangent_at,
    thin,
)


def dense(goal: GoalPath, step: float = 1e-3) -> np.ndarray:
    """Samples every ``step`` metres plus every vertex (a clamped minimiser sits on one)."""
    s = np.linspace(0, goal.length, int(goal.length / step) + 2)
    return np.vstack((point_at(goal, s), goal.points))


def test_euclidean_projection_matches_shapely(rng: np.random.Generator) -> None:
    for _ in range(20):
        pts = np.cumsum(rng.normal(0, 5, (8, 2)), axis=0)
        goal = GoalPath(pts)
        q = rng.normal(0, 15, (50, 2)) + pts.mean(axis=0)
        proj = project(goal, q)
        line = goal.as_linestring()
        dist = shapely.distance(shapely.points(q), line)
        np.testing.assert_allclose(proj.distances, dist, atol=TOL["closed_form"])
        # The returned point is on the path at the returned arc length.
        np.testing.assert_allclose(point_at(goal, proj.arcs), proj.points, atol=TOL["closed_form"])


def test_projection_ties_go_to_smallest_arc() -> None:
    # A point equidistant from two parallel legs of a U: the first leg (smaller arc) wins.
    goal = GoalPath([[0, 0], [10, 0], [10, 2], [0, 2]])
    proj = project(goal, [5.0, 1.0])
    assert proj.segments[0] == 0
    np.testing.assert_allclose(proj.points[0], [5, 0])
    # A point on the bisector of a corner: both segments give the vertex; arc 10 either way.
    proj = project(GoalPath([[0, 0], [10, 0], [10, 10]]), [11.0, -1.0])
    np.testing.assert_allclose(proj.arcs, [10.0])
    assert proj.segments[0] == 0


def test_mahalanobis_projection_matches_dense_sampling(rng: np.random.Generator) -> None:
    for _ in range(10):
        pts = np.cumsum(rng.normal(0, 4, (6, 2)), axis=0)
        goal = GoalPath(pts)
        samples = dense(goal, 2e-3)
        q = rng.normal(0, 8, (5, 2)) + pts.mean(axis=0)
        a = rng.normal(0, 1, (5, 2, 2))
        w = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(2)
        proj = project_mahalanobis(goal, q, w)
        d = samples[None] - q[:, None]
        brute = np.einsum("nsi,nij,nsj->ns", d, w, d).min(axis=1)
        assert (proj.values <= brute + TOL["rounding"]).all()
        np.testing.assert_allclose(
            proj.values, brute, rtol=TOL["brute_force_rel"], atol=TOL["brute_force_sq_abs"]
        )
        # Identity weight: the Euclidean projection.
        identity = project_mahalanobis(goal, q, np.eye(2)).values
        np.testing.assert_allclose(identity, project(goal, q).values, rtol=TOL["rounding"])


def test_point_normal_tangent_at_vertices() -> None:
    goal = GoalPath([[0, 0], [10, 0], [10, 10]])
    np.testing.assert_allclose(
        point_at(goal, [0, 5, 10, 15, 20, 25]),
        [[0, 0], [5, 0], [10, 0], [10, 5], [10, 10], [10, 10]],
    )
    # At the vertex (σ = 10) the later segment's normal; left of +y is -x.
    np.testing.assert_allclose(normal_at(goal, [5, 10]), [[0, 1], [-1, 0]])
    np.testing.assert_allclose(tangent_at(goal, [5, 10]), [[1, 0], [0, 1]])


def test_lateral_offset_sign() -> None:
    goal = GoalPath([[0, 0], [10, 0]])
    np.testing.assert_allclose(lateral_offset(goal, [[3, 2], [3, -1.5], [4, 0]]), [2, -1.5, 0])


@settings(max_examples=30, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50)), min_size=2, max_size=8),
    st.tuples(st.floats(-60, 60), st.floats(-60, 60)),
)
def test_projection_is_no_farther_than_any_vertex(pts: list, q: tuple) -> None:
    p = np.array(pts)
    if np.ptp(p, axis=0).max() < TOL["degenerate_abs"]:
        return
    goal = GoalPath(p)
    proj = project(goal, q)
    vertex_d2 = ((goal.points - np.array(q)) ** 2).sum(axis=1).min()
    assert proj.values[0] <= vertex_d2 + TOL["closed_form"]


def test_polyline_projection_matches_shapely_and_the_goal_path(rng: np.random.Generator) -> None:
    for _ in range(20):
        pts = np.cumsum(rng.normal(0, 5, (8, 2)), axis=0)
        q = rng.normal(0, 15, (50, 2)) + pts.mean(axis=0)
        proj = project_polyline(pts, q)
        dist = shapely.distance(shapely.points(q), shapely.linestrings(pts))
        np.testing.assert_allclose(proj.distances, dist, atol=TOL["closed_form"])
        np.testing.assert_allclose(np.hypot(*(proj.points - q).T), proj.distances, atol=1e-9)
        # Same closest points and arcs as the goal-path kernels on the same vertices (at a
        # vertex the segment may differ: the kernels count values within 1e-12 as tied).
        ref = project(GoalPath(pts), q)
        np.testing.assert_allclose(proj.points, ref.points, atol=TOL["closed_form"])
        np.testing.assert_allclose(proj.arcs, ref.arcs, atol=TOL["closed_form"])


def test_polyline_projection_of_one_point_ties_and_repeated_vertices() -> None:
    # One point (2,) gives arrays of one; of two equally near legs the first (smaller arc) wins.
    proj = project_polyline([[0, 0], [10, 0], [10, 2], [0, 2]], [5.0, 1.0])
    assert proj.points.shape == (1, 2) and proj.segments.tolist() == [0]
    np.testing.assert_allclose(proj.points, [[5, 0]])
    # A repeated vertex is a zero-length segment: allowed, and it counts as its point.
    proj = project_polyline([[0, 0], [4, 0], [4, 0], [4, 3]], [[6.0, 0.5], [1.0, -1.0]])
    np.testing.assert_allclose(proj.points, [[4, 0.5], [1, 0]])
    np.testing.assert_allclose(proj.arcs, [4.5, 1.0])
    np.testing.assert_array_equal(proj.segments, [2, 0])
    with pytest.raises(InputError, match="polyline"):
        project_polyline([[0, 0]], [1, 1])


def test_segment_projection_broadcasts_like_a_loop(rng: np.random.Generator) -> None:
    q = rng.normal(0, 5, (6, 2))
    a = rng.normal(0, 5, (4, 2))
    v = rng.normal(0, 3, (4, 2))
    v[1] = 0.0  # a zero vector: tau 0, the distance to its point
    tau, d2 = project_segments(q[:, None], a, v)
    assert tau.shape == d2.shape == (6, 4)
    for i in range(6):
        for k in range(4):
            t, e = project_segments(q[i], a[k], v[k])
            assert tau[i, k] == t and d2[i, k] == e
            # Against the closest of many points along the segment.
            s = np.linspace(0.0, 1.0, 2001)
            brute = (((a[k] + s[:, None] * v[k]) - q[i]) ** 2).sum(axis=1)
            assert brute.min() >= e - 1e-9 and brute.min() <= e + 1e-4 * (1 + e)
    np.testing.assert_array_equal(tau[:, 1], 0.0)
    np.testing.assert_allclose(d2[:, 1], ((q - a[1]) ** 2).sum(axis=1))
    with pytest.raises(InputError, match="vectors"):
        project_segments(q, a, [1.0, 2.0, 3.0])


def _walk(points: np.ndarray, d: float) -> list[int]:
    """The thinning, written the plain way: compare each point with the last kept one."""
    kept = [0]
    for i in range(1, len(points)):
        if np.hypot(*(points[i] - points[kept[-1]])) >= d:
            kept.append(i)
    return kept


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=1, max_size=30),
    st.floats(0.0, 2.0),
)
def test_thinning_is_the_walk_from_the_last_kept_point(steps: list, d: float) -> None:
    pts = np.cumsum(np.array(steps), axis=0)
    kept = thin(pts, d)
    assert kept.tolist() == _walk(pts, d)
    # Kept points are at least d apart in order; each dropped one is within d of the kept one
    # before it.
    gaps = np.hypot(*np.diff(pts[kept], axis=0).T)
    assert (gaps >= d).all()
    for i in sorted(set(range(len(pts))) - set(kept.tolist())):
        last = kept[kept < i].max()
        assert np.hypot(*(pts[i] - pts[last])) < d


def test_thinning_edge_cases() -> None:
    assert thin(np.zeros((0, 2)), 1.0).tolist() == []
    assert thin([[1.0, 2.0]], 1.0).tolist() == [0]
    # Every step long enough: all kept; a run of short steps thins to d apart.
    assert thin([[0, 0], [1, 0], [2, 0]], 1.0).tolist() == [0, 1, 2]
    assert thin([[0, 0], [0.4, 0], [0.8, 0], [1.2, 0]], 1.0).tolist() == [0, 3]
    # A NaN point is never far enough.
    assert thin([[0, 0], [np.nan, 0], [2, 0]], 1.0).tolist() == [0, 2]
    with pytest.raises(InputError, match="min_distance"):
        thin([[0, 0], [1, 0]], -1.0)
    with pytest.raises(InputError, match="points"):
        thin([0.0, 1.0], 1.0)
