"""Goal paths from a lane graph: candidates on hand-made graphs, oracle, compatibility, DTW."""

from __future__ import annotations

import dataclasses
import itertools
import math
from functools import cache

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from compare.lanes import (
    assign_goals,
    candidate_goal_paths,
    choose_compatible,
    choose_mode,
    choose_oracle,
    dtw_distance,
    goal_length,
    mean_distance,
    project_polyline,
    resample_polyline,
)
from compare.scenario import ActorHistory, LaneGraph, Modes, Scenario
from us_core import GaussianTrajectory, InputError

R_TURN = 20.0


def _arc(center, radius, a0, a1, n=40):
    a = np.linspace(a0, a1, n)
    return np.c_[center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)]


def _fork() -> LaneGraph:
    """Lane a (0,0)→(50,0) forks into b (to (150,0)) and c (a left quarter turn, then north)."""
    a = np.c_[np.linspace(0, 50, 11), np.zeros(11)]
    b = np.c_[np.linspace(50, 150, 21), np.zeros(21)]
    turn = _arc((50, R_TURN), R_TURN, -np.pi / 2, 0.0)
    c = np.vstack([turn, np.c_[np.full(8, 70.0), np.linspace(R_TURN + 10, 100, 8)]])
    return LaneGraph({"a": a, "b": b, "c": c}, {"a": ["b", "c"]})


def _length(p: np.ndarray) -> float:
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


def _future_along(path: np.ndarray, start_arc: float, speed: float = 10.0) -> np.ndarray:
    arcs = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))))
    s = start_arc + speed * 0.1 * np.arange(1, 61)
    return np.c_[np.interp(s, arcs, path[:, 0]), np.interp(s, arcs, path[:, 1])]


# ---------------------------------------------------------------------------------------------
# Candidates
# ---------------------------------------------------------------------------------------------


def test_fork_gives_both_branches_starting_behind_the_actor():
    g = _fork()
    paths = candidate_goal_paths(g, [20.0, 0.5], 0.0, min_length=70.0)
    assert len(paths) == 2
    ends = sorted(tuple(np.round(p[-1], 6)) for p in paths)
    assert ends == [(70.0, 100.0), (150.0, 0.0)]
    for p in paths:
        # 5 m behind the projection (20, 0) of the actor, and following lane a exactly.
        np.testing.assert_allclose(p[0], [15.0, 0.0], atol=1e-12)
        assert p[p[:, 0] <= 50.0 + 1e-9].shape[0] >= 7
        ahead = _length(p) - 5.0
        assert ahead >= 70.0
        # No duplicated junction vertex: every step is a real segment.
        assert np.hypot(*np.diff(p, axis=0).T).min() > 1e-6


def test_short_min_length_stops_on_the_start_lane():
    g = _fork()
    (p,) = candidate_goal_paths(g, [20.0, 0.0], 0.0, min_length=25.0)
    np.testing.assert_allclose(p[[0, -1]], [[15.0, 0.0], [50.0, 0.0]])


def test_actor_at_a_junction_is_on_the_successors_not_on_both():
    g = _fork()
    # Just past the end of a: the projection on a clamps to its end, which has successors.
    paths = candidate_goal_paths(g, [50.5, 0.0], 0.0, min_length=60.0)
    assert len(paths) == 2
    for p in paths:
        np.testing.assert_allclose(p[0], [45.5, 0.0], atol=1e-3)  # 5 m back, into lane a


def test_start_extends_into_predecessor_or_straight_back():
    a = np.array([[0.0, 0.0], [40.0, 0.0]])
    alone = LaneGraph({"a": a})
    (p,) = candidate_goal_paths(alone, [2.0, 0.0], 0.0, min_length=10.0)
    np.testing.assert_allclose(p[0], [-3.0, 0.0])
    bent = np.array([[-20.0, -20.0], [-1.0, -1.0], [0.0, 0.0]])  # arrives diagonally
    g = LaneGraph({"p": bent, "a": a}, {"p": ["a"]})
    (q,) = candidate_goal_paths(g, [2.0, 0.0], 0.0, min_length=10.0)
    # 2 m back on a, then 3 m back along the predecessor: all of its last segment (√2 m) and
    # 3 − √2 m of the one before, which runs along the diagonal.
    back = 3.0 - math.sqrt(2.0)
    np.testing.assert_allclose(q[0], [-1.0 - back / math.sqrt(2.0)] * 2, atol=1e-12)
    np.testing.assert_allclose(q[1:3], [[-1.0, -1.0], [0.0, 0.0]])
    assert _length(q) == pytest.approx(5.0 + 38.0)


@pytest.mark.parametrize(
    ("position", "heading", "options", "count"),
    [
        ([20.0, 3.4], 0.0, {}, 2),
        ([20.0, 3.6], 0.0, {}, 0),
        ([20.0, 3.6], 0.0, {"max_distance": 4.0}, 2),
        ([20.0, 0.0], math.radians(44.0), {}, 2),
        ([20.0, 0.0], math.radians(-46.0), {}, 0),
        ([20.0, 0.0], math.pi, {}, 0),
        ([20.0, 0.0], math.pi, {"max_heading": math.pi}, 2),
    ],
)
def test_distance_and_heading_gates(position, heading, options, count):
    assert len(candidate_goal_paths(_fork(), position, heading, min_length=70, **options)) == count


def test_max_candidates_bounds_a_binary_tree_depth_first():
    lanes, succ = {}, {}
    for depth in range(5):
        for code in itertools.product("LR", repeat=depth):
            name = "".join(code) or "root"
            y = sum((1 if c == "L" else -1) * 2.0 ** (3 - i) for i, c in enumerate(code))
            lanes[name] = np.array([[10.0 * depth, y], [10.0 * depth + 10.0, y]])
            if depth < 4:
                succ[name] = ["".join(code) + "L", "".join(code) + "R"]
    g = LaneGraph(lanes, succ)
    every = candidate_goal_paths(g, [1.0, 0.0], 0.0, min_length=100.0, max_candidates=100)
    assert len(every) == 16  # all leaves of depth 4
    assert len({tuple(p[-1]) for p in every}) == 16
    some = candidate_goal_paths(g, [1.0, 0.0], 0.0, min_length=100.0, max_candidates=5)
    assert len(some) == 5
    for p, q in zip(some, every[:5], strict=True):  # the same first five, in order
        np.testing.assert_array_equal(p, q)


def test_cycle_terminates_without_repeating_a_lane():
    a = np.array([[0.0, 0.0], [10.0, 0.0]])
    b = np.array([[10.0, 0.0], [10.0, 10.0], [0.0, 10.0], [0.0, 0.0]])
    g = LaneGraph({"a": a, "b": b}, {"a": ["b"], "b": ["a"]})
    (p,) = candidate_goal_paths(g, [1.0, 0.0], 0.0, min_length=1000.0)
    # 5 m back (1 m on a, 4 m at the end of its predecessor b), a from x = 1, then b once.
    assert _length(p) == pytest.approx(5.0 + 9.0 + 30.0)


def test_chain_of_short_lanes_stops_once_long_enough():
    lanes = {f"l{i}": np.array([[10.0 * i, 0.0], [10.0 * i + 10.0, 0.0]]) for i in range(10)}
    g = LaneGraph(lanes, {f"l{i}": [f"l{i + 1}"] for i in range(9)})
    (p,) = candidate_goal_paths(g, [3.0, 0.0], 0.0, min_length=35.0)
    # 7 m left on l0, then l1..l3 (37 m ≥ 35); the whole last lane is kept.
    np.testing.assert_allclose(p[[0, -1]], [[-2.0, 0.0], [40.0, 0.0]])


@settings(max_examples=25, deadline=None)
@given(
    st.floats(-np.pi, np.pi),
    st.floats(-1e3, 1e3),
    st.floats(-1e3, 1e3),
)
def test_candidates_move_with_the_scene(angle, dx, dy):
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])

    def move(p):
        return p @ rot.T + [dx, dy]

    g = _fork()
    moved = LaneGraph({k: move(v) for k, v in g.centerlines.items()}, g.successors)
    ref = candidate_goal_paths(g, [20.0, 0.5], 0.3, min_length=70.0)
    got = candidate_goal_paths(moved, move(np.array([20.0, 0.5])), 0.3 + angle, min_length=70.0)
    assert len(got) == len(ref) == 2
    for p, q in zip(got, ref, strict=True):
        np.testing.assert_allclose(p, move(q), atol=1e-8)


def test_bad_arguments_are_named():
    g = _fork()
    with pytest.raises(InputError, match="position"):
        candidate_goal_paths(g, [np.nan, 0.0], 0.0, min_length=10)
    with pytest.raises(InputError, match="min_length"):
        candidate_goal_paths(g, [0.0, 0.0], 0.0, min_length=-1)
    with pytest.raises(InputError, match="max_candidates"):
        candidate_goal_paths(g, [0.0, 0.0], 0.0, min_length=10, max_candidates=0)
    with pytest.raises(InputError, match="no lanes"):
        candidate_goal_paths(LaneGraph({}), [0.0, 0.0], 0.0, min_length=10)


# ---------------------------------------------------------------------------------------------
# Lane changes
# ---------------------------------------------------------------------------------------------


def _two_lanes(gap: float = 4.0, **changes: list[str]) -> LaneGraph:
    """Lanes a (y = 0) and b (y = gap), both along +x from 0 to 200 m."""
    x = np.linspace(0.0, 200.0, 41)
    lanes = {"a": np.c_[x, np.zeros_like(x)], "b": np.c_[x, np.full_like(x, gap)]}
    return LaneGraph(lanes, {}, changes)


def test_a_lane_change_blends_into_the_neighbour():
    g = _two_lanes(a=["b"])
    paths = candidate_goal_paths(g, [20.0, 0.0], 0.0, min_length=70.0)
    assert len(paths) == 2  # lane a, then the change to b (b is 4 m away: no start lane)
    stay, change = paths
    np.testing.assert_allclose(stay[[0, -1]], [[15.0, 0.0], [200.0, 0.0]])
    # Starts 5 m behind the actor on lane a, ends on lane b.
    np.testing.assert_allclose(change[0], [15.0, 0.0])
    assert project_polyline(change, [20.0, 0.0]).arcs[0] == pytest.approx(5.0, abs=1e-9)
    np.testing.assert_allclose(change[-1], [200.0, 4.0])
    # Second computation: over the change length max(10, 70 / 2) = 35 m the offset is
    # 4·w(u), w(u) = 3u² − 2u³ of the way u = (x − 20) / 35.
    x = np.array([20.0, 27.0, 37.5, 48.0, 55.0, 90.0])
    u = np.clip((x - 20.0) / 35.0, 0.0, 1.0)
    along = shapely.LineString(change)
    ys = [shapely.intersection(along, shapely.LineString([(v, -1), (v, 5)])).y for v in x]
    np.testing.assert_allclose(ys, 4.0 * (3.0 - 2.0 * u) * u * u, atol=1e-9)
    assert (np.diff(change[:, 1]) >= -1e-12).all() and (np.diff(change[:, 0]) > 0).all()
    shorter = candidate_goal_paths(g, [20.0, 0.0], 0.0, min_length=70.0, lane_change_length=10)
    assert shapely.LineString(shorter[1]).distance(shapely.Point(30.0, 4.0)) < 1e-9


@pytest.mark.parametrize(
    ("graph", "position", "options"),
    [
        (_two_lanes(), [20.0, 0.0], {}),  # the map allows none
        (_two_lanes(a=["b"]), [20.0, 0.0], {"max_lane_changes": 0}),
        (_two_lanes(3.0, a=["b"]), [20.0, 0.0], {}),  # b is a start lane: its own path
    ],
)
def test_no_lane_change_where_the_map_or_the_gates_give_none(graph, position, options):
    paths = candidate_goal_paths(graph, position, 0.0, min_length=70.0, **options)
    gap = graph.centerlines["b"][0, 1]
    assert len(paths) == (2 if gap < 3.5 else 1)
    assert all(abs(p[-1, 1] - p[0, 1]) < 1e-9 for p in paths)  # nobody crosses lanes


def test_a_neighbour_the_other_way_is_no_lane_change():
    g = _two_lanes(a=["b"])
    back = LaneGraph({"a": g.centerlines["a"], "b": g.centerlines["b"][::-1]}, {}, {"a": ["b"]})
    assert len(candidate_goal_paths(g, [20.0, 0.0], 0.0, min_length=70.0)) == 2
    assert len(candidate_goal_paths(back, [20.0, 0.0], 0.0, min_length=70.0)) == 1


def test_lane_changes_are_bounded_and_follow_the_neighbours_branches():
    x = np.linspace(0.0, 100.0, 21)
    lanes = {"a": np.c_[x, np.zeros_like(x)]}
    succ: dict[str, list[str]] = {}
    for k, y in enumerate((4.0, -4.0)):  # a neighbour each side, each forking in three
        name = f"n{k}"
        lanes[name] = np.c_[x, np.full_like(x, y)]
        succ[name] = []
        for j, turn in enumerate((-0.3, 0.0, 0.3)):
            tail = np.c_[100.0 + x, y + np.tan(turn) * x]
            lanes[f"{name}.{j}"] = tail
            succ[name].append(f"{name}.{j}")
    g = LaneGraph(lanes, succ, {"a": ["n0", "n1"]})
    every = candidate_goal_paths(g, [10.0, 0.0], 0.0, min_length=150.0, max_lane_changes=10)
    assert len(every) == 1 + 6
    ends = {tuple(np.round(p[-1], 6)) for p in every[1:]}
    assert len(ends) == 6  # each branch of each neighbour once
    some = candidate_goal_paths(g, [10.0, 0.0], 0.0, min_length=150.0)
    assert len(some) == 1 + 4  # MAX_LANE_CHANGES
    for p, q in zip(some, every, strict=False):
        np.testing.assert_array_equal(p, q)


def test_a_lane_change_can_begin_on_the_next_lane():
    # The relation holds on a2 only, which begins 10 m ahead of the actor (within 35 m).
    a1 = np.array([[0.0, 0.0], [30.0, 0.0]])
    a2 = np.array([[30.0, 0.0], [200.0, 0.0]])
    b = np.array([[30.0, 4.0], [200.0, 4.0]])
    g = LaneGraph({"a1": a1, "a2": a2, "b": b}, {"a1": ["a2"]}, {"a2": ["b"]})
    paths = candidate_goal_paths(g, [20.0, 0.0], 0.0, min_length=70.0)
    assert len(paths) == 2
    np.testing.assert_allclose(paths[1][[0, -1]], [[15.0, 0.0], [200.0, 4.0]])
    far = candidate_goal_paths(g, [20.0, 0.0], 0.0, min_length=70.0, lane_change_length=5.0)
    assert len(far) == 1  # a2 begins beyond a 5 m change


def test_lane_changes_survive_the_file_format(tmp_path):
    from compare.scenario import load_scenarios, save_scenarios

    g = _two_lanes(a=["b"], b=["a"])
    s = _scenario_on(g)
    (back,) = load_scenarios(save_scenarios(tmp_path / "s.npz", [s]))
    assert dict(back.lanes.lane_changes) == {"a": ["b"], "b": ["a"]}


def _scenario_on(lanes: LaneGraph) -> Scenario:
    t = np.arange(1, 61) * 0.1
    return Scenario(
        "lc",
        "a",
        "synthetic",
        ActorHistory(
            np.c_[np.linspace(-20.0, 0.0, 21) + 20.0, np.zeros(21)],
            np.zeros(21),
            np.full(21, 10.0),
            np.zeros(21),
            np.zeros(21),
        ),
        np.c_[20.0 + 10.0 * t, np.zeros(60)],
        lanes,
        [],
    )


@pytest.fixture(scope="module")
def av2_left_log(shared_data):
    from compare.loaders import load_av2

    return load_av2(shared_data / "av2" / "sensor" / "val" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede")


def test_av2_lane_changes_follow_the_markings(shared_data):
    import json

    from compare.loaders import read_av2_map
    from compare.loaders.av2 import CROSSABLE_MARKS

    for path in sorted((shared_data / "av2").rglob("log_map_archive_*.json")):
        lanes = read_av2_map(path)
        raw = json.loads(path.read_text())["lane_segments"]
        raw = raw if isinstance(raw, dict) else {str(x["id"]): x for x in raw}
        assert lanes.lane_changes, path.name  # every sample map allows some
        for lane, near in lanes.lane_changes.items():
            seg = raw[lane]
            for other in near:
                side = "left" if str(seg.get("left_neighbor_id")) == other else "right"
                assert str(seg[f"{side}_neighbor_id"]) == other
                mark = seg[f"{side}_lane_mark_type"]
                assert mark in CROSSABLE_MARKS or (mark == "NONE" and not seg["is_intersection"])
                # A neighbour lies beside the lane: its centreline 2–6 m from the lane's middle.
                line = lanes.centerlines[lane]
                mid = line[len(line) // 2]
                d = shapely.distance(
                    shapely.LineString(lanes.centerlines[other]), shapely.Point(mid)
                )
                assert 1.5 < d < 6.5, (lane, other, d)


def test_av2_oracle_takes_the_lane_change_the_driver_made(av2_left_log):
    scenarios, _ = av2_left_log
    by_key = {s.key: s for s in scenarios}
    s = by_key["7fab2350-7eaf-3b7e-a39d-6937a4c1bede@25/cd7bdca6-7602-4cf9-a16e-ba135684c5f2"]
    h = s.history
    length = goal_length(float(h.speed[-1]), float(h.acceleration[-1]))
    lanes_only = candidate_goal_paths(
        s.lanes, h.xy[-1], float(h.heading[-1]), min_length=length, max_lane_changes=0
    )
    assert len(s.candidates) > len(lanes_only) and s.goal_index >= len(lanes_only)

    def fit(path):  # the ground truth at 6 s to the path
        return shapely.distance(shapely.LineString(path), shapely.Point(s.future[-1]))

    assert fit(s.candidates[s.goal_index]) < 0.5 < 2.5 < min(fit(p) for p in lanes_only)
    from compare.lanes import MAX_CANDIDATES, MAX_LANE_CHANGES

    for other in scenarios:  # bounded: few candidates anywhere
        assert len(other.candidates) <= MAX_CANDIDATES + MAX_LANE_CHANGES


def test_goal_length_closed_form():
    assert goal_length(10.0) == 70.0
    assert goal_length(10.0, 1.5) == pytest.approx(6 * 13.0 + 10)
    assert goal_length(10.0, -3.0) == 70.0
    assert goal_length(0.5) == 30.0
    assert goal_length(5.0, horizon=3.0, extension=0.0, minimum=0.0) == 15.0


# ---------------------------------------------------------------------------------------------
# Geometry helpers against shapely
# ---------------------------------------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50)), min_size=2, max_size=8),
    st.lists(st.tuples(st.floats(-80, 80), st.floats(-80, 80)), min_size=1, max_size=6),
)
def test_projection_matches_shapely(line, points):
    line = np.array(line)
    if _length(line) < 1e-3:
        return
    pts = np.array(points)
    proj = project_polyline(line, pts)
    ls = shapely.LineString(line)
    ref = shapely.distance(ls, shapely.points(pts))
    np.testing.assert_allclose(proj.distances, ref, atol=1e-7)
    np.testing.assert_allclose(
        np.hypot(*(proj.points - pts).T), proj.distances, atol=1e-9
    )  # the foot realises the distance
    assert mean_distance(line, pts) == pytest.approx(float(ref.mean()), abs=1e-7)


def test_resample_spacing_and_ends():
    line = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.5]])
    r = resample_polyline(line, 1.0)
    step = np.hypot(*np.diff(r, axis=0).T)
    np.testing.assert_allclose(r[[0, -1]], line[[0, -1]])
    assert np.all(step <= 1.0 + 1e-12) and len(r) == 9  # 7.5 m: 0..7 and 7.5
    part = resample_polyline(line, 0.5, start=2.0, stop=4.0)
    np.testing.assert_allclose(part[[0, -1]], [[2.0, 0.0], [3.0, 1.0]])


# ---------------------------------------------------------------------------------------------
# Oracle
# ---------------------------------------------------------------------------------------------


def test_oracle_picks_the_branch_the_ground_truth_takes():
    g = _fork()
    paths = candidate_goal_paths(g, [20.0, 0.0], 0.0, min_length=70.0)
    turning = int(np.argmax([p[-1, 1] for p in paths]))
    rng = np.random.default_rng(0)
    for target in range(2):
        future = _future_along(paths[target], 5.0) + rng.normal(0, 0.3, (60, 2))
        assert choose_oracle(paths, future) == target
    # Second method: mean distance by shapely.
    future = _future_along(paths[turning], 5.0)
    ref = [shapely.distance(shapely.LineString(p), shapely.points(future)).mean() for p in paths]
    assert choose_oracle(paths, future) == int(np.argmin(ref)) == turning


def test_oracle_fails_clearly_beyond_100_m():
    paths = candidate_goal_paths(_fork(), [20.0, 0.0], 0.0, min_length=70.0)
    far = np.c_[np.linspace(0, 60, 60), np.full(60, 500.0)]
    with pytest.raises(InputError, match=r"no candidate within 100(\.0)? m"):
        choose_oracle(paths, far)
    assert choose_oracle(paths, far, max_mean_distance=1e4) in (0, 1)
    with pytest.raises(InputError, match="empty"):
        choose_oracle([], far)


# ---------------------------------------------------------------------------------------------
# Compatibility choice
# ---------------------------------------------------------------------------------------------


def _trajectory(means: np.ndarray, sigma: float = 0.5) -> GaussianTrajectory:
    return GaussianTrajectory(means, np.tile(np.eye(2) * sigma**2, (len(means), 1, 1)))


def test_compatible_choice_follows_the_short_term_trajectory():
    g = _fork()
    paths = candidate_goal_paths(g, [20.0, 0.0], 0.0, min_length=70.0)
    turning = int(np.argmax([p[-1, 1] for p in paths]))
    for target in range(2):
        traj = _trajectory(_future_along(paths[target], 5.0, speed=8.0))
        assert choose_compatible(paths, traj) == target
    # Early, before the fork, both are compatible: the mean score breaks the tie towards the one
    # the trajectory bends to.
    bend = _future_along(paths[turning], 5.0, speed=8.0)
    assert choose_compatible(paths, _trajectory(bend[:40])) == turning


# ---------------------------------------------------------------------------------------------
# DTW
# ---------------------------------------------------------------------------------------------


def _dtw_recursive(a: np.ndarray, b: np.ndarray) -> float:
    @cache
    def d(i: int, j: int) -> float:
        c = float(np.hypot(*(a[i] - b[j])))
        if i == 0 and j == 0:
            return c
        prev = []
        if i > 0:
            prev.append(d(i - 1, j))
        if j > 0:
            prev.append(d(i, j - 1))
        if i > 0 and j > 0:
            prev.append(d(i - 1, j - 1))
        return c + min(prev)

    return d(len(a) - 1, len(b) - 1)


def _dtw_all_paths(a: np.ndarray, b: np.ndarray) -> float:
    """Enumerate every monotone warping path from (0, 0) to (n-1, m-1)."""
    n, m = len(a), len(b)
    best = math.inf

    def walk(i: int, j: int, total: float) -> None:
        nonlocal best
        total += float(np.hypot(*(a[i] - b[j])))
        if (i, j) == (n - 1, m - 1):
            best = min(best, total)
            return
        for di, dj in ((1, 0), (0, 1), (1, 1)):
            if i + di < n and j + dj < m:
                walk(i + di, j + dj, total)

    walk(0, 0, 0.0)
    return best


_seq = st.lists(st.tuples(st.floats(-10, 10), st.floats(-10, 10)), min_size=1, max_size=12)


@settings(max_examples=25, deadline=None)
@given(_seq, _seq)
def test_dtw_matches_the_recursion(a, b):
    a, b = np.array(a), np.array(b)
    assert dtw_distance(a, b) == pytest.approx(_dtw_recursive(a, b), rel=1e-12, abs=1e-12)
    assert dtw_distance(a, b) == pytest.approx(dtw_distance(b, a), rel=1e-12, abs=1e-12)
    # Open end: all of a against the best prefix of b.
    prefixes = min(_dtw_recursive(a, b[: j + 1]) for j in range(len(b)))
    assert dtw_distance(a, b, open_end=True) == pytest.approx(prefixes, rel=1e-12, abs=1e-12)


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=1, max_size=4),
    st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=1, max_size=4),
)
def test_dtw_matches_exhaustive_paths(a, b):
    a, b = np.array(a), np.array(b)
    assert dtw_distance(a, b) == pytest.approx(_dtw_all_paths(a, b), rel=1e-12, abs=1e-12)


def test_dtw_of_identical_sequences_is_zero():
    a = np.random.default_rng(1).normal(size=(30, 2))
    assert dtw_distance(a, a) == 0.0
    # Repeating points costs nothing in DTW.
    assert dtw_distance(a, np.repeat(a, 3, axis=0)) == 0.0


def test_choose_mode_by_dtw():
    g = _fork()
    paths = candidate_goal_paths(g, [20.0, 0.0], 0.0, min_length=70.0)
    turning = int(np.argmax([p[-1, 1] for p in paths]))
    straight = 1 - turning
    left = _future_along(paths[turning], 5.0, speed=8.0)
    ahead = _future_along(paths[straight], 5.0, speed=8.0)
    right = np.c_[ahead[:, 0], -0.02 * (ahead[:, 0] - 20.0) ** 2]  # bends away to the right
    modes = np.stack([ahead, left, right])
    assert choose_mode(modes, paths[turning]) == 1
    assert choose_mode(modes, paths[straight]) == 0
    # A mode that stops early on the goal still beats one that leaves it (open-end DTW).
    slow = _future_along(paths[turning], 5.0, speed=2.0)
    assert choose_mode(np.stack([ahead, slow]), paths[turning]) == 1
    wrapped = Modes(modes, np.tile(np.eye(2), (3, 60, 1, 1)), np.full(3, 1 / 3))
    assert choose_mode(wrapped, paths[turning], start=[20.0, 0.0]) == 1
    with pytest.raises(InputError, match="modes"):
        choose_mode(np.zeros((3, 2)), paths[0])


# ---------------------------------------------------------------------------------------------
# assign_goals
# ---------------------------------------------------------------------------------------------


def _scenario(target_turn: bool) -> Scenario:
    g = _fork()
    paths = candidate_goal_paths(g, [20.0, 0.0], 0.0, min_length=70.0)
    turning = int(np.argmax([p[-1, 1] for p in paths]))
    future = _future_along(paths[turning if target_turn else 1 - turning], 5.0)
    xs = np.linspace(0.0, 20.0, 21)
    history = ActorHistory(
        xy=np.c_[xs, np.zeros(21)],
        heading=np.zeros(21),
        speed=np.full(21, 10.0),
        acceleration=np.zeros(21),
        yaw_rate=np.zeros(21),
    )
    return Scenario("fork", "car", "synthetic", history, future, g, [])


def test_assign_goals_oracle_and_compatibility():
    s = _scenario(target_turn=True)
    out = assign_goals(s, "oracle")
    assert len(out.candidates) == 2 and out.goal_choice == "oracle"
    assert out.goal.points[-1, 1] == pytest.approx(100.0)  # the turning branch
    with pytest.raises(InputError, match="needs modes"):
        assign_goals(s, "compatibility")
    straight = _future_along(out.candidates[1 - out.goal_index], 5.0, speed=8.0)
    modes = Modes(straight[None], np.tile(np.eye(2) * 0.25, (1, 60, 1, 1)), np.ones(1))
    comp = assign_goals(out.replace(modes=modes), "compatibility")
    assert comp.goal_choice == "compatibility"
    assert comp.goal_index == 1 - out.goal_index  # follows the trajectory, not the future
    with pytest.raises(InputError, match="choice"):
        assign_goals(s, "nearest")
    off = s.replace(history=dataclasses.replace(s.history, xy=s.history.xy + [0.0, 50.0]))
    with pytest.raises(InputError, match="off the map"):
        assign_goals(off)
