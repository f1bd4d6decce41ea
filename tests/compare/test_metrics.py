"""Cross-track error and maneuver classes (compare.metrics, CONTRACT §4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from compare.metrics import cross_track_error, heading_change, maneuver_class
from us_core.errors import InputError

T = np.arange(1, 61) * 0.1


def _rot(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _arc(radius: float, turn: float, speed: float = 8.0) -> np.ndarray:
    """60 points along a circle from the origin heading +x, turning by ``turn`` rad in total."""
    if turn == 0.0:
        return np.c_[speed * T, np.zeros(60)]
    th = np.linspace(0.0, abs(turn), 61)[1:]
    return np.c_[radius * np.sin(th), math.copysign(radius, turn) * (1.0 - np.cos(th))]


# --- cross-track error --------------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(
    curvature=st.floats(-0.1, 0.1),
    speed=st.floats(1.0, 15.0),
    angle=st.floats(-math.pi, math.pi),
)
def test_cross_track_error_is_zero_for_ground_truth(
    curvature: float, speed: float, angle: float
) -> None:
    s = speed * T
    psi = curvature * s
    gt = np.c_[np.cumsum(speed * 0.1 * np.cos(psi)), np.cumsum(speed * 0.1 * np.sin(psi))]
    gt = gt @ _rot(angle).T
    np.testing.assert_allclose(cross_track_error(gt, gt, origin=(0.0, 0.0)), 0.0, atol=1e-9)
    np.testing.assert_allclose(cross_track_error(gt, gt), 0.0, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(
    offset=st.floats(-5.0, 5.0),
    ahead=st.floats(-80.0, 80.0),
    angle=st.floats(-math.pi, math.pi),
)
def test_cross_track_error_of_shifted_straight_copy(
    offset: float, ahead: float, angle: float
) -> None:
    # Shifted sideways by `offset` and along by `ahead`: past either end the track is extended,
    # so the error stays |offset| at every horizon.
    rot = _rot(angle)
    origin = np.array([3.0, -2.0])
    gt = np.c_[10.0 * T, np.zeros(60)] @ rot.T + origin
    pred = np.c_[10.0 * T + ahead, np.full(60, offset)] @ rot.T + origin
    err = cross_track_error(pred, gt, origin=origin)
    np.testing.assert_allclose(err, abs(offset), atol=1e-9)


def test_cross_track_error_past_the_end_uses_the_end_heading() -> None:
    # GT: 10 m along +x, a quarter circle of radius 20 to the left, 10 m straight up to
    # (30, 30). A prediction past the end, 1.5 m to its right, scores its lateral 1.5 m, not
    # the distance to the end point; one behind the start scores its lateral offset too.
    th = np.linspace(0.0, math.pi / 2, 31)[1:]
    gt = np.concatenate(
        [
            np.c_[np.linspace(1.0, 10.0, 10), np.zeros(10)],
            np.c_[10 + 20 * np.sin(th), 20 - 20 * np.cos(th)],
            np.c_[np.full(20, 30.0), np.linspace(20.5, 30.0, 20)],
        ]
    )
    past = np.c_[np.full(60, 31.5), np.linspace(31.0, 90.0, 60)]
    np.testing.assert_allclose(cross_track_error(past, gt, origin=(0, 0)), 1.5, atol=1e-9)
    behind = np.c_[np.linspace(-1.0, -10.0, 60), np.full(60, 2.0)]
    np.testing.assert_allclose(cross_track_error(behind, gt, origin=(0, 0)), 2.0, atol=1e-9)
    # Near the end but projecting inside: the plain distance to the polyline.
    inside = np.tile([31.5, 25.0], (60, 1))
    np.testing.assert_allclose(cross_track_error(inside, gt, origin=(0, 0)), 1.5, atol=1e-9)
    # Without the end extension the end point would be much further away.
    assert np.hypot(*(past[-1] - gt[-1])) > 50.0


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
)
def test_cross_track_error_matches_shapely_away_from_the_ends(seed: int) -> None:
    rng = np.random.default_rng(seed)
    psi = np.cumsum(rng.normal(0.0, 0.05, 60))
    gt = np.cumsum(np.c_[np.cos(psi), np.sin(psi)], axis=0)
    pred = gt + rng.normal(0.0, 2.0, (60, 2))
    line = shapely.linestrings(np.concatenate([[[0.0, 0.0]], gt]))
    pts = shapely.points(pred[9::10])
    along = shapely.line_locate_point(line, pts)
    interior = (along > 1e-6) & (along < shapely.length(line) - 1e-6)
    err = cross_track_error(pred, gt, origin=(0.0, 0.0))
    np.testing.assert_allclose(err[interior], shapely.distance(pts, line)[interior], atol=1e-9)
    # At an end the extended track can only be closer.
    assert (err <= shapely.distance(pts, line) + 1e-9).all()


def test_cross_track_error_stationary_and_horizons() -> None:
    still = np.zeros((60, 2))
    pred = np.c_[T, np.zeros(60)]
    np.testing.assert_allclose(cross_track_error(pred, still, origin=(0, 0)), [1, 2, 3, 4, 5, 6])
    err = cross_track_error(pred + [0, 1], pred, horizons=[0.5, 3.0])
    np.testing.assert_allclose(err, [1.0, 1.0])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"horizons": [0.25]}, "horizons.*multiples of dt"),
        ({"horizons": [7.0]}, "predicted: has 60 points"),
        ({"horizons": []}, "horizons: must be a non-empty"),
        ({"dt": 0.0}, "dt: must be > 0"),
        ({"origin": (0, 0, 0)}, "origin: must have shape"),
    ],
)
def test_cross_track_error_rejects_bad_input(kwargs: dict, match: str) -> None:
    gt = np.c_[T, np.zeros(60)]
    with pytest.raises(InputError, match=match):
        cross_track_error(gt, gt, **kwargs)


def test_cross_track_error_rejects_nan() -> None:
    gt = np.c_[T, np.zeros(60)]
    bad = gt.copy()
    bad[3, 0] = np.nan
    with pytest.raises(InputError, match=r"predicted\[3\]: contains NaN"):
        cross_track_error(bad, gt)


# --- maneuver classes ---------------------------------------------------------------------


def _lane_change(shift: float, speed: float = 10.0) -> np.ndarray:
    x = speed * T
    return np.c_[x, shift / (1.0 + np.exp(-(x - 30.0) / 5.0))]


@pytest.mark.parametrize(
    ("future", "expected"),
    [
        (_arc(20.0, math.pi / 2), "left"),
        (_arc(20.0, -math.pi / 2), "right"),
        (_arc(15.0, math.radians(45.0)), "left"),
        (_arc(6.0, math.pi), "u-turn"),
        (_arc(6.0, -math.radians(170.0)), "u-turn"),
        (_arc(0.0, 0.0), "straight"),
        (_arc(150.0, math.radians(20.0)), "straight"),  # a gently curving road
        (_lane_change(3.5), "lane-change"),
        (_lane_change(-3.5), "lane-change"),
        (_lane_change(1.0), "straight"),
        (np.zeros((60, 2)), "straight"),  # stationary
    ],
)
@pytest.mark.parametrize("angle", [0.0, 2.0, -2.9])
def test_maneuver_class_on_synthetic_arcs(future: np.ndarray, expected: str, angle: float) -> None:
    rot = _rot(angle)
    hist = np.c_[np.linspace(-20.0, 0.0, 21), np.zeros(21)] @ rot.T + [5.0, 7.0]
    heading = np.full(21, angle)
    assert maneuver_class(hist, heading, future @ rot.T + [5.0, 7.0]) == expected


def test_heading_change_is_unwrapped() -> None:
    # A 200° left turn is +200°, not −160°.
    fut = _arc(6.0, math.radians(200.0))
    assert heading_change([0.0], fut, (0.0, 0.0)) == pytest.approx(math.radians(200.0), abs=0.1)
    # The current heading counts from any branch of the angle.
    assert heading_change([2 * math.pi], fut, (0.0, 0.0)) == pytest.approx(
        math.radians(200.0), abs=0.1
    )


def test_maneuver_class_rejects_bad_input() -> None:
    with pytest.raises(InputError, match="history_xy: must have shape"):
        maneuver_class(np.zeros((3, 3)), [0.0], np.zeros((60, 2)))
    with pytest.raises(InputError, match="history_heading"):
        maneuver_class(np.zeros((3, 2)), [], np.zeros((60, 2)))


def test_box_jitter_at_a_stop_is_not_a_u_turn() -> None:
    # Drives 20 m east, stops, and its box jitters 0.6 m backwards at the very end.
    from compare.metrics import maneuver_class

    hist = np.c_[np.linspace(-20, 0, 21), np.zeros(21)]
    fut = np.c_[np.minimum(np.linspace(0.5, 30, 60), 20.0), np.zeros(60)]
    fut[-1, 0] = 19.4
    assert maneuver_class(hist, np.zeros(21), fut) == "straight"
    # A genuine U-turn (10 m east, then a half circle of radius 6 m to the left) still is one.
    ang = np.linspace(-np.pi / 2, np.pi / 2, 40)
    east = np.c_[np.linspace(0.5, 10, 20), np.zeros(20)]
    uturn = np.vstack((east, np.c_[10 + 6 * np.cos(ang), 6 + 6 * np.sin(ang)]))
    assert maneuver_class(hist, np.zeros(21), uturn) == "u-turn"
