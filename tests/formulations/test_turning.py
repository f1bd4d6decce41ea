"""The turn-radius check of CONTRACT §3 against closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from formulations import turning
from tests.tolerances import TOL


@settings(max_examples=25, deadline=None)
@given(
    radius=st.floats(0.5, 200.0),
    step=st.floats(0.01, 0.5),
    count=st.integers(3, 40),
    angle=st.floats(-np.pi, np.pi),
    shift=st.floats(-1e4, 1e4),
)
def test_exact_on_a_uniformly_sampled_circle(
    radius: float, step: float, count: int, angle: float, shift: float
) -> None:
    phi = angle + step * np.arange(count)
    pts = np.c_[radius * np.cos(phi), radius * np.sin(phi)] + shift
    chord = 2 * radius * np.sin(step / 2)
    assume(chord >= turning.MIN_STEP)  # thinner sampling is thinned: covered below
    k = turning.curvatures(pts)
    np.testing.assert_allclose(k, 1.0 / radius, rtol=TOL["circle_rel"])


def test_straight_line_and_short_chains() -> None:
    line = np.c_[np.linspace(0, 10, 11), np.zeros(11)]
    assert turning.max_curvature(line) == 0.0
    assert turning.max_curvature(line[:2]) == 0.0
    assert turning.curvatures(np.zeros((0, 2))).size == 0


def test_a_reversal_is_a_kink() -> None:
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.0]])
    assert turning.max_curvature(pts) == pytest.approx(2.0 / 0.75, rel=TOL["rounding"])


def test_coincident_points_cannot_hide_a_kink() -> None:
    # Drive to x = 1, stand still (points 1 mm apart), then go back: the thinning keeps the
    # points 0.05 m apart, so the reversal is measured.
    forward = np.c_[np.linspace(0, 1, 11), np.zeros(11)]
    still = np.c_[1.0 + 0.001 * np.arange(1, 6), np.zeros(5)]
    back = np.c_[np.linspace(0.9, 0.0, 10), np.zeros(10)]
    pts = np.vstack((forward, still, back))
    kept = turning.kept_indices(pts)
    assert set(range(11, 16)).isdisjoint(kept)
    assert turning.max_curvature(pts) == pytest.approx(2.0 / 0.1, rel=TOL["closed_form"])
    # Duplicating every point of a circle changes nothing.
    phi = 0.05 * np.arange(30)
    circle = np.c_[10 * np.cos(phi), 10 * np.sin(phi)]
    doubled = np.repeat(circle, 2, axis=0)
    single = turning.max_curvature(circle)
    assert turning.max_curvature(doubled) == pytest.approx(single, rel=TOL["rounding"])


def test_thinning_measures_from_the_last_kept_point() -> None:
    pts = np.c_[0.03 * np.arange(6), np.zeros(6)]  # 0, .03, .06, .09, .12, .15
    assert turning.kept_indices(pts).tolist() == [0, 2, 4]
