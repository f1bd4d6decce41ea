"""Projections and path geometry against brute force and shapely."""

from __future__ import annotations

import numpy as np
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.tolerances import TOL
from us_core import GoalPath
from us_core.geometry import (
    lateral_offset,
    normal_at,
    point_at,
    project,
    project_mahalanobis,
    tangent_at,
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
