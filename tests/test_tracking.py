"""Speed profile, pure pursuit and retiming (us_core.tracking, CONTRACT §4)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from us_core.errors import InputError
from us_core.tracking import pure_pursuit, retime, speed_profile

TIMES = np.arange(1, 61) * 0.1


def _integrate_profile(
    v0: float, a0: float, t_end: float, h: float = 1e-4
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Brute force: step the acceleration law and the clamp with a tiny step (midpoint rule)."""
    n = round(t_end / h)
    t = np.arange(n + 1) * h
    v = np.empty(n + 1)
    x = np.empty(n + 1)
    v[0] = min(max(v0, 0.0), 15.0)
    x[0] = 0.0
    s = math.copysign(1.0, a0)
    for i in range(n):
        tm = (i + 0.5) * h
        a = a0 if tm <= 2.0 else s * max(abs(a0) - (tm - 2.0), 0.0)
        v[i + 1] = min(max(v[i] + a * h, 0.0), 15.0)
        x[i + 1] = x[i] + 0.5 * (v[i] + v[i + 1]) * h
    return t, v, x


def _circle(radius: float, turn: float = 1.0, n: int = 720) -> np.ndarray:
    """Return a circle through the origin heading +x, turning left (turn=1) or right (-1)."""
    th = np.linspace(0.0, 2.0 * np.pi, n + 1)
    return np.c_[radius * np.sin(th), turn * radius * (1.0 - np.cos(th))]


# --- speed profile ------------------------------------------------------------------------


def test_speed_profile_hand_values() -> None:
    # 2 s at 1 m/s², then 1 s of jerk 1: v = 12 + u - u²/2, x = 22 + 12u + u²/2 - u³/6.
    prof = speed_profile(10.0, 1.0, [0.0, 2.0, 2.5, 3.0, 6.0])
    np.testing.assert_allclose(prof.speed, [10.0, 12.0, 12.375, 12.5, 12.5])
    x25 = 22 + 12 * 0.5 + 0.125 - 0.125 / 6
    np.testing.assert_allclose(prof.distance, [0.0, 22.0, x25, 22 + 12.5 - 1 / 6, 71.0 + 5 / 6])


@settings(max_examples=25, deadline=None)
@given(
    v0=st.floats(-1.0, 18.0),
    a0=st.floats(-4.0, 4.0),
)
def test_speed_profile_matches_numerical_integration(v0: float, a0: float) -> None:
    t, v, x = _integrate_profile(v0, a0, 6.0)
    prof = speed_profile(v0, a0, t[::500])
    np.testing.assert_allclose(prof.speed, v[::500], atol=1e-3)
    np.testing.assert_allclose(prof.distance, x[::500], atol=2e-3)
    assert (prof.speed >= 0).all() and (prof.speed <= 15).all()


def test_speed_profile_clamps_and_saturates() -> None:
    stop = speed_profile(3.0, -2.0, [1.0, 1.5, 2.0, 6.0])
    np.testing.assert_allclose(stop.speed, [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(stop.distance, [2.0, 2.25, 2.25, 2.25])
    fast = speed_profile(14.0, 2.0, [0.5, 1.0, 6.0])
    np.testing.assert_allclose(fast.speed, [15.0, 15.0, 15.0])
    np.testing.assert_allclose(fast.distance, [7.25, 14.75, 89.75])
    # Shapes follow the times; no acceleration is constant speed.
    assert speed_profile(5.0, 0.0, np.zeros((2, 3))).speed.shape == (2, 3)
    np.testing.assert_allclose(speed_profile(5.0, 0.0, TIMES).distance, 5.0 * TIMES)


def test_speed_profile_reaches_bound_in_jerk_phase() -> None:
    # v(2) = 14, then v = 14 + 2u - u²/2 hits 15 at u = 2 - sqrt(2).
    u = 2.0 - math.sqrt(2.0)
    prof = speed_profile(10.0, 2.0, [2.0 + u, 6.0])
    np.testing.assert_allclose(prof.speed, [15.0, 15.0], atol=1e-12)
    xc = 24.0 + 14 * u + u * u - u**3 / 6
    np.testing.assert_allclose(prof.distance[1], xc + 15.0 * (4.0 - u))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"jerk": 0.0}, "jerk: must be > 0"),
        ({"hold": -1.0}, "hold: must be >= 0"),
        ({"v_max": float("nan")}, "v_max: must be finite"),
    ],
)
def test_speed_profile_rejects_bad_parameters(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(InputError, match=match):
        speed_profile(1.0, 0.0, TIMES, **kwargs)


def test_speed_profile_rejects_bad_times() -> None:
    with pytest.raises(InputError, match="times: must be >= 0"):
        speed_profile(1.0, 0.0, [-0.1, 1.0])
    with pytest.raises(InputError, match="times: contains NaN"):
        speed_profile(1.0, 0.0, [np.nan])
    with pytest.raises(InputError, match="v0: must be a number"):
        speed_profile("fast", 0.0, TIMES)


# --- pure pursuit -------------------------------------------------------------------------


@pytest.mark.parametrize("radius", [20.0, 50.0])
@pytest.mark.parametrize("turn", [1.0, -1.0])
def test_pure_pursuit_follows_circle(radius: float, turn: float) -> None:
    # Start 1 m outside the circle, on its tangent heading.
    circle = _circle(radius, turn)
    tr = pure_pursuit(circle, (0.0, -turn * 1.0), 0.0, 10.0, 0.0)
    centre = np.array([0.0, turn * radius])
    err = np.abs(np.hypot(*(tr.xy - centre).T) - radius)
    assert err[0] > 0.5  # it did start off the circle
    assert err[30:].max() < 0.1  # settled after 3 s
    # The heading turns the right way at the circle's curvature, and the speed is the profile's.
    rate = np.diff(tr.heading)[30:] / np.diff(speed_profile(10.0, 0.0, TIMES).distance)[30:]
    np.testing.assert_allclose(rate, turn / radius, rtol=0.02)
    np.testing.assert_allclose(tr.speed, 10.0)


@pytest.mark.parametrize(("radius", "min_turn"), [(3.0, 5.0), (6.0, 10.0)])
def test_pure_pursuit_respects_turn_radius(radius: float, min_turn: float) -> None:
    tr = pure_pursuit(_circle(radius), (0.0, 0.0), 0.0, 6.0, 0.5, min_turn_radius=min_turn)
    assert np.abs(tr.curvature).max() <= 1.0 / min_turn + 1e-12
    assert np.isclose(np.abs(tr.curvature).max(), 1.0 / min_turn)  # it does saturate
    # Second check, from the output alone: heading change over distance travelled.
    dist = np.diff(np.concatenate(([0.0], speed_profile(6.0, 0.5, TIMES).distance)))
    dpsi = np.abs(np.diff(np.concatenate(([0.0], tr.heading))))
    assert (dpsi <= dist / min_turn + 1e-9).all()
    # Menger curvature of consecutive output points, a third view.
    a, b, c = tr.xy[:-2], tr.xy[1:-1], tr.xy[2:]
    area2 = np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
    menger = 2 * area2 / (np.hypot(*(b - a).T) * np.hypot(*(c - b).T) * np.hypot(*(c - a).T))
    assert menger.max() <= 1.0 / min_turn * 1.001


def test_pure_pursuit_straight_path_speed_and_extension() -> None:
    # A 10 m path: beyond its end the lookahead runs on along the last segment.
    tr = pure_pursuit([[0.0, 0.0], [10.0, 0.0]], (0.0, 0.0), 0.0, 8.0, 1.0)
    prof = speed_profile(8.0, 1.0, TIMES)
    np.testing.assert_allclose(tr.xy[:, 0], prof.distance, atol=1e-9)
    np.testing.assert_allclose(tr.xy[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(tr.speed, prof.speed)
    np.testing.assert_allclose(tr.times, TIMES)


def test_pure_pursuit_converges_to_extension_past_end() -> None:
    # Starting 2 m to the side of a short diagonal path, it ends on the path's extension line.
    u = np.array([1.0, 1.0]) / math.sqrt(2.0)
    n = np.array([-u[1], u[0]])
    tr = pure_pursuit(np.stack([np.zeros(2), 5.0 * u]), 2.0 * n, math.pi / 4, 10.0, 0.0)
    lateral = tr.xy @ n
    assert abs(lateral[0]) > 1.0
    assert np.abs(lateral[-20:]).max() < 0.02
    assert (tr.xy[-1] @ u) > 50.0


def test_pure_pursuit_starts_beyond_the_end_and_at_the_start_of_a_loop() -> None:
    # Already past the end of the path: the projection runs on along the last segment, so the
    # tracker steers back onto that line ahead of it, never back to the end point.
    tr = pure_pursuit([[0.0, 0.0], [10.0, 0.0]], (15.0, 1.0), 0.0, 10.0, 0.0)
    assert (np.diff(tr.xy[:, 0]) > 0).all() and tr.xy[0, 0] > 15.0
    assert abs(tr.xy[-1, 1]) < 0.05
    # A closed loop: the start (arc 0) and the end share a point; the smaller arc wins, so the
    # actor follows the first side instead of running off the end.
    loop = [[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0], [0.0, 0.0]]
    tr = pure_pursuit(loop, (0.0, 0.0), 0.0, 5.0, 0.0, horizon=2.0)
    np.testing.assert_allclose(tr.xy[:, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(tr.xy[-1, 0], 10.0, atol=1e-9)


def test_pure_pursuit_follows_u_turn() -> None:
    # 10 m out, a half circle of radius 8 to the left, 40 m back: progress must stay monotone.
    th = np.linspace(0.0, np.pi, 61)
    path = np.concatenate(
        [
            np.c_[np.linspace(0.0, 10.0, 11), np.zeros(11)],
            np.c_[10.0 + 8.0 * np.sin(th), 8.0 - 8.0 * np.cos(th)][1:],
            np.c_[np.linspace(9.0, -30.0, 40), np.full(40, 16.0)],
        ]
    )
    tr = pure_pursuit(path, (0.0, 0.0), 0.0, 8.0, 0.0)
    assert tr.heading[-1] == pytest.approx(math.pi, abs=0.1)
    assert tr.xy[-1, 1] == pytest.approx(16.0, abs=0.3)
    assert tr.xy[-1, 0] < 0.0  # well on the way back
    # A U-turn the actor can follow is followed, never cut short by a recovery.
    assert tr.recoveries == 0 and (np.diff(tr.progress) >= 0).all()


def _hook() -> np.ndarray:
    """2 m straight back right after the start, 1 m to the left, then on along y = 1."""
    return np.array([[0.0, 0.0], [-2.0, 0.0], [-2.0, 1.0], [80.0, 1.0]])


def _curved_hook() -> np.ndarray:
    """2 m back and curving left right after the start, then on along a gentle line."""
    x = np.linspace(-2.0, 80.0, 80)
    return np.concatenate([[[0.0, 0.0], [-1.0, 0.2]], np.c_[x, 0.6 + 0.02 * (x + 2.0)]])


def _fold() -> np.ndarray:
    """8 m out, a 180° fold 10 m straight back (1 m to the left), then on along y = 1."""
    return np.array([[0.0, 0.0], [8.0, 0.0], [-2.0, 1.0], [80.0, 1.0]])


def _round_fold() -> np.ndarray:
    """8 m out, a half circle of radius 0.5 m back, 5 m back, then on along y = 1."""
    th = np.linspace(-np.pi / 2, np.pi / 2, 13)
    bend = np.c_[8.0 + 0.5 * np.cos(th), 0.5 + 0.5 * np.sin(th)]
    return np.concatenate([[[0.0, 0.0]], bend, [[3.0, 1.0], [3.5, 1.0], [80.0, 1.0]]])


def _stacked() -> np.ndarray:
    """A zig-zag of 30 points stacked within ±0.3 m of the start (≈ 12 m of arc), then on."""
    rng = np.random.default_rng(2)
    cluster = rng.uniform(-0.3, 0.3, (30, 2))
    return np.concatenate([[[0.0, 0.0]], cluster, np.c_[np.linspace(1, 80, 80), np.full(80, 0.5)]])


@pytest.mark.parametrize(
    "tail",
    [
        # 25 points stacked within 0.3 m, stepping back and sideways by millimetres (a
        # prediction that slows down): the last step has no direction of its own.
        np.c_[30.0 - 0.012 * np.arange(1, 26), 0.0012 * np.arange(1, 26)],
        # A 2 m hook back at the very end.
        np.array([[28.0, 0.5]]),
    ],
)
def test_pure_pursuit_runs_on_past_a_tail_that_turns_back(tail: np.ndarray) -> None:
    # Past the end the path runs on along its direction over the last lookahead (the chord
    # from its last point 5 m or more from the end), not backwards along its last step: the
    # tracker used to turn round and loop. Criterion: heading within 0.35 rad of +x, never
    # moving backwards, and past the end within 1 m of that ray.
    path = np.concatenate([np.c_[np.linspace(0.0, 30.0, 31), np.zeros(31)], tail])
    tr = pure_pursuit(path, (0.0, 0.0), 0.0, 10.0, 0.0)
    assert np.abs(tr.heading).max() < 0.35 and (np.diff(tr.xy[:, 0]) > 0).all()
    assert tr.xy[-1, 0] > 59.0 and (np.diff(tr.progress) >= 0).all()
    back = path[np.flatnonzero(np.hypot(*(path - path[-1]).T) >= 5.0)[-1]]
    ray = shapely.LineString([path[-1], path[-1] + 100.0 * (path[-1] - back)])
    beyond = tr.xy[tr.xy[:, 0] > 35.0]
    assert shapely.distance(shapely.points(beyond), ray).max() < 1.0


@pytest.mark.parametrize("make", [_hook, _curved_hook, _fold, _round_fold, _stacked])
@pytest.mark.parametrize("speed", [3.0, 10.0, 15.0])
def test_pure_pursuit_recovers_from_folds_and_hooks(
    make: Callable[[], np.ndarray], speed: float
) -> None:
    # The path ahead is its last part, heading +x. Criterion of "recovers and never loops":
    # the heading stays within 0.5 rad of the path's direction and turns by at most 1 rad in
    # all (a loop turns by 2π); the actor never moves backwards; its progress along the path
    # never decreases; it stays within 1.5 m of the path ahead and spends the last second
    # within 0.5 m of it.
    path = make()
    tr = pure_pursuit(path, (0.0, 0.0), 0.0, speed, 0.0)
    assert tr.recoveries >= 1  # the fold would have trapped it
    assert np.abs(tr.heading).max() < 0.5
    assert np.abs(np.diff(np.concatenate(([0.0], tr.heading)))).sum() < 1.0
    assert (np.diff(tr.xy[:, 0]) > 0).all() and (np.diff(tr.progress) >= 0).all()
    # The path ahead: the line of its last leg (every builder ends on a straight line).
    u = (path[-1] - path[-2]) / np.linalg.norm(path[-1] - path[-2])
    ahead = shapely.LineString([path[-1] - 200.0 * u, path[-1] + 200.0 * u])
    gaps = shapely.distance(shapely.points(tr.xy), ahead)
    assert gaps.max() < 1.5
    assert gaps[-10:].max() < 0.5


@settings(max_examples=15, deadline=None)
@given(
    angle=st.floats(-math.pi, math.pi),
    shift=st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
)
def test_pure_pursuit_is_invariant_to_rigid_motion(
    angle: float, shift: tuple[float, float]
) -> None:
    th = np.linspace(0.0, np.pi / 2, 40)
    path = np.concatenate(
        [
            np.c_[np.linspace(-5, 10, 16), np.zeros(16)][:-1],
            np.c_[10 + 15 * np.sin(th), 15 - 15 * np.cos(th)],
        ]
    )
    base = pure_pursuit(path, (0.0, -1.0), 0.1, 7.0, 0.5)
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    t = np.array(shift)
    moved = pure_pursuit(path @ rot.T + t, rot @ [0.0, -1.0] + t, 0.1 + angle, 7.0, 0.5)
    np.testing.assert_allclose(moved.xy, base.xy @ rot.T + t, atol=1e-6)
    np.testing.assert_allclose(moved.heading, base.heading + angle, atol=1e-9)


def test_pure_pursuit_stationary_and_substeps() -> None:
    tr = pure_pursuit([[0.0, 0.0], [10.0, 0.0]], (1.0, 1.0), 0.3, 0.0, 0.0)
    np.testing.assert_allclose(tr.xy, np.tile([1.0, 1.0], (60, 1)))
    one = pure_pursuit(_circle(20.0), (0.0, 0.0), 0.0, 10.0, 0.0, substeps=1)
    ten = pure_pursuit(_circle(20.0), (0.0, 0.0), 0.0, 10.0, 0.0, substeps=10)
    assert one.curvature.shape == (60,) and ten.curvature.shape == (600,)
    np.testing.assert_allclose(one.xy, ten.xy, atol=0.05)


@pytest.mark.parametrize(
    ("args", "kwargs", "match"),
    [
        (([[0.0, 0.0], [0.0, 0.0]], (0, 0), 0.0, 1.0, 0.0), {}, "path: needs at least two"),
        (([[0.0, 0.0], [1.0, 0.0]], (0, 0, 0), 0.0, 1.0, 0.0), {}, r"position: must have shape"),
        (([[0.0, 0.0], [1.0, 0.0]], (0, 0), 0.0, 1.0, 0.0), {"substeps": 0}, "substeps"),
        (([[0.0, 0.0], [1.0, 0.0]], (0, 0), 0.0, 1.0, 0.0), {"horizon": 0.25}, "multiple of dt"),
        (([[0.0, 0.0], [1.0, 0.0]], (0, 0), 0.0, 1.0, 0.0), {"lookahead": 0}, "lookahead"),
        (([[0.0, 0.0], [np.nan, 0.0]], (0, 0), 0.0, 1.0, 0.0), {}, "path.*NaN"),
        (([[0.0, 0.0], [1.0, 0.0]], (0, 0), float("inf"), 1.0, 0.0), {}, "heading"),
    ],
)
def test_pure_pursuit_rejects_bad_input(args: tuple, kwargs: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        pure_pursuit(*args, **kwargs)


# --- retiming -----------------------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(
    steps=st.lists(st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0)), min_size=1, max_size=20),
    v0=st.floats(0.0, 15.0),
    a0=st.floats(-3.0, 3.0),
)
def test_retime_preserves_path(steps: list[tuple[float, float]], v0: float, a0: float) -> None:
    pts = np.concatenate([[[0.0, 0.0]], np.cumsum(np.array(steps), axis=0)])
    seg = np.hypot(*np.diff(pts, axis=0).T)
    if seg.sum() < 1e-3 or seg[-1] < 1e-3:
        return  # no direction to extend along: covered by the error test
    out = retime(pts, v0, a0, times=TIMES)
    dist = speed_profile(v0, a0, TIMES).distance
    length = float(seg.sum())
    # Second method: shapely, on the polyline extended far along its last segment.
    u = (pts[-1] - pts[-2]) / seg[-1]
    line = shapely.linestrings(np.concatenate([pts, [pts[-1] + u * (dist.max() + 1.0)]]))
    gaps = shapely.distance(shapely.points(out), line)
    assert gaps.max() < 1e-7
    inside = dist <= length
    # Arc length along the polyline (first occurrence) cannot exceed the profile's distance and
    # equals it when the polyline does not cross or touch itself, judged on a 1 nm grid (a fold
    # back 1e-56 m beside itself is "simple" in exact arithmetic, but its points lie on both
    # legs for the locate of the second method).
    if shapely.is_simple(shapely.set_precision(line, 1e-9)):
        along = shapely.line_locate_point(line, shapely.points(out))
        np.testing.assert_allclose(along, dist, atol=1e-6)
    np.testing.assert_allclose(
        np.linalg.norm(out[~inside] - pts[-1], axis=1), dist[~inside] - length, atol=1e-7
    )


def test_retime_with_origin_and_duplicates() -> None:
    means = np.array([[1.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 3.0]])
    out = retime(means, 1.0, 0.0, times=[0.5, 2.0, 4.0, 7.0], origin=(0.0, 0.0))
    np.testing.assert_allclose(out, [[0.5, 0.0], [2.0, 0.0], [2.0, 2.0], [2.0, 5.0]])


def test_retime_rejects_zero_length_path_only_when_moving() -> None:
    still = retime([[1.0, 2.0], [1.0, 2.0]], 0.0, 0.0, times=TIMES)
    np.testing.assert_allclose(still, np.tile([1.0, 2.0], (60, 1)))
    with pytest.raises(InputError, match="xy: has zero length"):
        retime([[1.0, 2.0], [1.0, 2.0]], 3.0, 0.0, times=TIMES)
    with pytest.raises(InputError, match=r"times: must have shape \(m,\)"):
        retime([[0.0, 0.0], [1.0, 0.0]], 3.0, 0.0, times=np.zeros((2, 2)))
