"""The built-in synthetic suite: deterministic, every maneuver present, scenes as designed."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from compare.lanes import choose_oracle, mean_distance, project_polyline
from compare.metrics import MANEUVERS, heading_change
from compare.scenario import Scenario, load_scenarios, save_scenarios
from compare.synthetic import COUNT_PER_KIND, KINDS, synthetic_suite
from us_core.errors import InputError


@pytest.fixture(scope="module")
def suite() -> list[Scenario]:
    return synthetic_suite()


def _kind(s: Scenario) -> str:
    return s.scenario_id.split("-", 2)[2].rsplit("-", 1)[0]


def _arrays(s: Scenario) -> list[np.ndarray]:
    h = s.history
    out = [h.xy, h.heading, h.speed, h.acceleration, h.yaw_rate, s.future]
    out += [s.lanes.centerlines[k] for k in s.lanes.lane_ids()] + list(s.candidates)
    assert s.modes is not None
    return out + [s.modes.means, s.modes.covariances, s.modes.probabilities]


def test_same_seed_gives_identical_arrays(suite: list[Scenario]) -> None:
    again = synthetic_suite()
    assert [s.key for s in again] == [s.key for s in suite]
    for a, b in zip(suite, again, strict=True):
        for x, y in zip(_arrays(a), _arrays(b), strict=True):
            np.testing.assert_array_equal(x, y)
        assert (a.goal_index, a.maneuver, a.lanes.successors) == (
            b.goal_index,
            b.maneuver,
            b.lanes.successors,
        )


def test_other_seed_differs(suite: list[Scenario]) -> None:
    other = synthetic_suite(1)
    assert not np.array_equal(other[0].future, suite[0].future)


def test_a_scene_does_not_depend_on_the_count(suite: list[Scenario]) -> None:
    few = synthetic_suite(count_per_kind=2, kinds=["u-turn", "left-turn"])
    by_key = {s.key: s for s in suite}
    assert [s.key for s in few] == [
        "synthetic-0-u-turn-00/a0",
        "synthetic-0-u-turn-01/a0",
        "synthetic-0-left-turn-00/a0",
        "synthetic-0-left-turn-01/a0",
    ]
    for s in few:
        np.testing.assert_array_equal(s.future, by_key[s.key].future)
        np.testing.assert_array_equal(s.history.xy, by_key[s.key].history.xy)


def test_size_kinds_and_maneuvers(suite: list[Scenario]) -> None:
    assert len(suite) == len(KINDS) * COUNT_PER_KIND == 56
    assert Counter(_kind(s) for s in suite) == {k: COUNT_PER_KIND for k in KINDS}
    assert set(MANEUVERS) <= {s.maneuver for s in suite}  # every maneuver class is present
    assert len({s.key for s in suite}) == len(suite)
    for s in suite:
        assert s.source == "synthetic" and s.goal_choice == "oracle" and s.dt == 0.1
        assert s.history.xy.shape == (21, 2) and s.future.shape == (60, 2)
        assert s.modes is not None and s.modes.predictor == "learned"
        assert s.modes.means.shape == (3, 60, 2)


def test_designed_kinds_carry_their_maneuver(suite: list[Scenario]) -> None:
    expected = {"left-turn": "left", "right-turn": "right", "u-turn": "u-turn"}
    expected |= {"straight": "straight", "lane-change": "lane-change"}
    for s in suite:
        kind = _kind(s)
        if kind in expected:
            assert s.maneuver == expected[kind], s.key
        variant = int(s.scenario_id.rsplit("-", 1)[1])
        if kind == "approach-turn":
            assert s.maneuver == ("left" if variant % 2 == 0 else "right"), s.key
        if kind == "leave-lane" and variant % 2 == 1:
            assert s.maneuver == "right", s.key  # into a driveway


def test_oracle_goal_and_alternatives(suite: list[Scenario]) -> None:
    for s in suite:
        assert s.goal_index == choose_oracle(s.candidates, s.future)
        dist = [mean_distance(c, s.future) for c in s.candidates]
        assert dist[s.goal_index] == min(dist)
        if _kind(s) in ("left-turn", "right-turn", "approach-turn", "u-turn", "lane-change"):
            assert len(s.candidates) >= 2, s.key  # the choice of goal is meaningful
        if _kind(s) != "leave-lane":
            # The actor follows its goal (leaving the lane is the exception by design; a lane
            # change spends part of the horizon between the lanes).
            bound = 2.0 if _kind(s) == "lane-change" else 1.0
            assert dist[s.goal_index] < bound, s.key


def test_approach_goes_straight_short_term_while_the_goal_turns(suite: list[Scenario]) -> None:
    for s in suite:
        if _kind(s) != "approach-turn":
            continue
        assert s.modes is not None
        mid = s.modes.means[1]
        short = heading_change(s.history.heading, mid, s.history.xy[-1])
        assert abs(short) < math.radians(30), s.key
        # The goal path turns by about 90° after the intersection.
        goal = s.candidates[s.goal_index]
        end = goal[-1] - goal[-2]
        turn = math.remainder(math.atan2(end[1], end[0]) - s.history.heading[-1], 2 * math.pi)
        assert abs(turn) > math.radians(60), s.key


def test_drivers_cut_corners(suite: list[Scenario]) -> None:
    # Second method: the signed offset of the ground truth from its goal path where the path
    # curves points to the inside of the turn (left of the path in left turns).
    for s in suite:
        kind = _kind(s)
        if kind not in ("left-turn", "right-turn"):
            continue
        goal = s.candidates[s.goal_index]
        proj = project_polyline(goal, s.future)
        seg = goal[proj.segments + 1] - goal[proj.segments]
        rel = s.future - proj.points
        signed = (seg[:, 0] * rel[:, 1] - seg[:, 1] * rel[:, 0]) / np.hypot(*seg.T)
        heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        curving = np.abs(np.gradient(heading)) > 0.01
        assert curving.sum() >= 10, s.key
        inside = signed[curving].mean() * (1 if kind == "left-turn" else -1)
        assert inside > 0.1, s.key


def test_history_is_consistent_with_its_positions(suite: list[Scenario]) -> None:
    # The speeds come from noisy velocities, the positions from noisy positions: the chord
    # speed over 1 s agrees with the mean speed within the noise (measured up to 0.33 m/s).
    for s in suite:
        chord = np.hypot(*(s.history.xy[10:] - s.history.xy[:-10]).T) / (10 * s.dt)
        mean = np.convolve(s.history.speed, np.ones(11) / 11, mode="valid")
        assert np.abs(chord - mean).max() < 0.5, s.key
        # The future continues from the present: the first step matches the current speed.
        first = np.hypot(*(s.future[0] - s.history.xy[-1])) / s.dt
        assert abs(first - s.history.speed[-1]) < 0.25 * s.history.speed[-1] + 1.0, s.key


def test_map_like_coordinates(suite: list[Scenario]) -> None:
    far = [s for s in suite if np.abs(s.history.xy[-1]).min() > 800.0]
    near = [s for s in suite if np.abs(s.history.xy[-1]).max() < 200.0]
    assert len(far) >= 20 and len(near) >= 20
    headings = np.array([s.history.heading[-1] for s in suite])
    # Rotated scenes: headings are spread over all directions, not along the axes.
    assert np.ptp(np.mod(headings, 2 * np.pi)) > 5.0


def test_trucks_are_large(suite: list[Scenario]) -> None:
    large = [s for s in suite if s.history.is_large]
    assert large and all(_kind(s) == "straight" for s in large)


def test_save_load_round_trip(tmp_path: Path) -> None:
    few = synthetic_suite(count_per_kind=1)
    back = load_scenarios(save_scenarios(tmp_path / "suite.npz", few))
    for a, b in zip(few, back, strict=True):
        for x, y in zip(_arrays(a), _arrays(b), strict=True):
            np.testing.assert_array_equal(x, y)


def test_without_modes_and_bad_arguments() -> None:
    assert all(s.modes is None for s in synthetic_suite(count_per_kind=1, with_modes=False))
    with pytest.raises(InputError, match="seed: must be an integer >= 0, got -1"):
        synthetic_suite(-1)
    with pytest.raises(InputError, match="count_per_kind: must be an integer >= 1, got 0"):
        synthetic_suite(count_per_kind=0)
    with pytest.raises(InputError, match="kinds: unknown \\['roundabout'\\]"):
        synthetic_suite(kinds=["roundabout"])
