"""The comparison's methods on a hand-made scenario (compare.methods, CONTRACT §4)."""

from __future__ import annotations

import enum
import math
import types
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

import formulations
from compare import method_base
from compare import methods as M
from compare.scenario import ActorHistory, LaneGraph, Modes, Scenario
from us_core import GoalPath, stitch
from us_core.errors import InputError
from us_core.tracking import pure_pursuit, retime, speed_profile

T = np.arange(1, 61) * 0.1
SPEED = 10.0


def _left_turn(n: int = 40) -> np.ndarray:
    """Lane: 15 m straight along +x, then a quarter circle of radius 20 to the left, then +y."""
    th = np.linspace(0.0, math.pi / 2, n)[1:]
    return np.concatenate(
        [
            np.c_[np.linspace(-20.0, 15.0, 36), np.zeros(36)],
            np.c_[15.0 + 20.0 * np.sin(th), 20.0 - 20.0 * np.cos(th)],
            np.c_[np.full(40, 35.0), np.linspace(21.0, 60.0, 40)],
        ]
    )


def _straight() -> np.ndarray:
    return np.c_[np.linspace(-20.0, 120.0, 141), np.zeros(141)]


def _modes() -> Modes:
    """Two modes: straight on at 10 m/s (p = 0.7), and a left turn onto the turning lane."""
    straight = np.c_[SPEED * T, np.zeros(60)]
    turn = retime(_left_turn()[20:], SPEED, 0.0, times=T, origin=(0.0, 0.0)) + [0.0, 0.3]
    sd = 0.2 + 0.3 * T
    cov = np.zeros((60, 2, 2))
    cov[:, 0, 0] = sd**2
    cov[:, 1, 1] = (0.6 * sd) ** 2
    return Modes(np.stack([straight, turn]), np.stack([cov, cov]), np.array([0.7, 0.3]))


def _scenario(goal_index: int = 0, *, kind: str = "vehicle", modes: bool = True) -> Scenario:
    hx = np.linspace(-20.0, 0.0, 21)
    history = ActorHistory(
        xy=np.c_[hx, np.zeros(21)],
        heading=np.zeros(21),
        speed=np.full(21, SPEED),
        acceleration=np.zeros(21),
        yaw_rate=np.zeros(21),
        length=12.0 if kind == "bus" else 4.5,
        width=2.5 if kind == "bus" else 1.9,
        type=kind,
    )
    lanes = LaneGraph({"straight": _straight(), "left": _left_turn()}, {})
    return Scenario(
        scenario_id="hand",
        actor_id="a1",
        source="synthetic",
        history=history,
        future=np.c_[SPEED * T, np.zeros(60)],
        lanes=lanes,
        candidates=[_straight(), _left_turn()],
        goal_index=goal_index,
        modes=_modes() if modes else None,
    )


# --- every method -------------------------------------------------------------------------


@pytest.mark.parametrize("goal_index", [0, 1])
@pytest.mark.parametrize("name", M.method_names())
def test_every_method_returns_60_finite_points(name: str, goal_index: int) -> None:
    scenario = _scenario(goal_index)
    method = M.get_method(name)
    out = method(scenario)
    assert out.trajectory.shape == (60, 2)
    assert np.isfinite(out.trajectory).all()
    assert isinstance(out.status, str) and isinstance(out.iterations, int)
    assert out.extra["solve_time"] >= 0 and out.extra["track_time"] >= 0
    if method.has_objective:
        assert math.isfinite(out.objective)
    else:
        assert math.isnan(out.objective)
    # The actor moves forward from where it is: the first point is about one step ahead.
    assert np.hypot(*(out.trajectory[0] - scenario.position)) == pytest.approx(SPEED * 0.1, 0.1)


def test_prepare_then_run_is_repeatable() -> None:
    method = M.get_method("us_exact")
    state = method.prepare(_scenario(1))
    a, b = method.run(state), method.run(state)
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    assert a.objective == b.objective


# --- each method against a second computation ---------------------------------------------


def test_ballistic_is_the_speed_profile_along_the_heading() -> None:
    s = _scenario().replace(
        history=ActorHistory(
            xy=np.c_[np.zeros(5), np.linspace(-4.0, 0.0, 5)] + [3.0, 4.0],
            heading=np.full(5, math.pi / 2),
            speed=np.full(5, 4.0),
            acceleration=np.full(5, 1.5),
            yaw_rate=np.zeros(5),
        )
    )
    out = M.METHODS["ballistic"](s)
    dist = speed_profile(4.0, 1.5, T).distance
    np.testing.assert_allclose(out.trajectory, np.c_[np.full(60, 3.0), 4.0 + dist], atol=1e-12)
    assert out.path is None


def test_pp_and_learned_match_their_building_blocks() -> None:
    s = _scenario(1)
    pp = M.METHODS["pp"](s)
    ref = pure_pursuit(_left_turn(), (0.0, 0.0), 0.0, SPEED, 0.0)
    np.testing.assert_allclose(pp.trajectory, ref.xy)
    learned = M.METHODS["learned"](s)
    assert learned.extra["mode"] == 1 and learned.extra["mode_choice"] == "dtw"
    expect = retime(_modes().means[1], SPEED, 0.0, times=T, origin=(0.0, 0.0))
    np.testing.assert_allclose(learned.trajectory, expect)


def test_mode_choice_follows_the_goal() -> None:
    # Straight goal: the straight mode; turning goal: the turning one.
    assert M.METHODS["learned"](_scenario(0)).extra["mode"] == 0
    assert M.METHODS["us_exact"](_scenario(1)).extra["mode"] == 1


def test_the_mode_is_chosen_once_per_scenario_and_never_cached(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls: list[int] = []
    real = method_base.choose_mode

    def counting(*args: Any, **kwargs: Any) -> int:
        calls.append(1)
        return real(*args, **kwargs)

    # The mode choice lives with the method type (compare.method_base).
    monkeypatch.setattr(method_base, "choose_mode", counting)
    s = _scenario(1)
    choice = M.choose_scenario_mode(s)
    assert (choice.mode, choice.how, len(calls)) == (1, "dtw", 1) and choice.time_ns > 0
    for name in ("learned", "ls3", "us_exact", "us_exact_timed"):
        state = M.get_method(name).prepare(s, choice=choice)
        assert (state.mode, state.mode_choice) == (1, "dtw")
    assert len(calls) == 1  # a given choice is used as it is
    M.get_method("learned").prepare(s)
    M.get_method("learned").prepare(s)
    assert len(calls) == 3  # without one, each prepare chooses again: nothing is cached
    # The choice is the scenario's, whatever it says: mode 0 on the turning goal.
    forced = M.get_method("learned").prepare(s, choice=M.ModeChoice(0, "dtw"))
    assert forced.mode == 0
    with pytest.raises(M.MethodError, match="mode 5 of 2 modes"):
        M.get_method("learned").prepare(s, choice=M.ModeChoice(5, "dtw"))
    single = s.replace(modes=Modes(s.modes.means[:1], s.modes.covariances[:1], np.ones(1)))  # type: ignore[union-attr]
    assert M.choose_scenario_mode(single).how == "only" and len(calls) == 3


@pytest.mark.parametrize("name", ["ballistic", "pp", "learned", "ls3", "us_exact"])
def test_run_is_solve_then_track(name: str) -> None:
    method = M.get_method(name)
    state = method.prepare(_scenario(1))
    solution = method.solve(state)
    out = method.run(state)
    np.testing.assert_array_equal(method.track(state, solution).trajectory, out.trajectory)
    if method.tracking == "pure_pursuit":
        np.testing.assert_array_equal(out.trajectory, state.track(solution.path))
    if name == "ballistic":
        assert solution.path is None and solution.trajectory is not None


def test_us_exact_timed_is_the_stitched_prefix_at_t_dt() -> None:
    s = _scenario(1)
    timed = M.get_method("us_exact_timed")
    state = timed.prepare(s)
    assert state.trajectory is not None
    res = stitch(state.trajectory, state.goal, shape=state.shape, method="exact")
    out = timed.run(state)
    np.testing.assert_array_equal(out.trajectory, res.prefix)
    np.testing.assert_array_equal(out.path, res.path)
    tracked = M.get_method("us_exact").run(state)
    assert out.objective == tracked.objective
    assert not np.allclose(out.trajectory, tracked.trajectory)


def test_us_exact_timed_goes_on_along_the_path_after_a_short_prefix() -> None:
    s = _scenario(0)
    assert s.modes is not None
    short = Modes(s.modes.means[:, :30], s.modes.covariances[:, :30], s.modes.probabilities)
    s = s.replace(modes=short)
    out = M.get_method("us_exact_timed")(s)
    state = M.get_method("us_exact_timed").prepare(s)
    assert state.trajectory is not None
    res = stitch(state.trajectory, state.goal, shape=state.shape, method="exact")
    np.testing.assert_array_equal(out.trajectory[:30], res.prefix)
    step = np.hypot(*np.diff(out.trajectory[29:], axis=0).T)
    last = float(np.hypot(*(res.prefix[-1] - res.prefix[-2])))
    np.testing.assert_allclose(step, last, rtol=1e-9)  # the prefix's last speed, carried on
    # ... along the stitched path (the straight goal here): its lateral offset stays small.
    assert np.abs(out.trajectory[30:, 1]).max() < np.abs(res.prefix[-1, 1]) + 1e-9


@pytest.mark.parametrize(("name", "steps"), [("ls1", 10), ("ls3", 30), ("ls5", 50)])
def test_ls_keeps_n_seconds_of_means_then_the_goal(name: str, steps: int) -> None:
    s = _scenario(1)
    out = M.METHODS[name](s)
    assert out.extra["T"] == steps
    assert out.path is not None
    np.testing.assert_array_equal(out.path[:steps], s.modes.means[1][:steps])  # type: ignore[union-attr]
    # It ends on the goal: the tail of its path is the goal's tail.
    np.testing.assert_allclose(out.path[-1], _left_turn()[-1])


def test_us_exact_objective_is_never_above_alternating() -> None:
    for goal_index in (0, 1):
        s = _scenario(goal_index)
        alt = M.METHODS["us_alternating"](s)
        exact = M.METHODS["us_exact"](s)
        assert exact.objective <= alt.objective + 1e-9 * max(1.0, abs(alt.objective))
        assert alt.iterations == 10 and exact.iterations >= 1
        assert 0 <= exact.extra["T"] <= 60


def test_large_vehicles_get_the_10_m_turn_radius() -> None:
    bus = _scenario(1, kind="bus")
    state = M.METHODS["pp"].prepare(bus)
    assert state.min_turn_radius == M.LARGE_TURN_RADIUS
    assert M.METHODS["pp"].prepare(_scenario(1)).min_turn_radius == M.TURN_RADIUS
    # A hairpin that a car can follow and a bus cannot: the bus's path stays wider.
    hairpin = np.concatenate(
        [
            np.c_[np.linspace(0.0, 5.0, 6), np.zeros(6)],
            np.c_[
                5.0 + 6.0 * np.sin(np.linspace(0, np.pi, 40)[1:]),
                6.0 - 6.0 * np.cos(np.linspace(0, np.pi, 40)[1:]),
            ],
            np.c_[np.linspace(4.0, -60.0, 30), np.full(30, 12.0)],
        ]
    )
    bus_xy = state.track(hairpin)
    turns = np.abs(np.diff(np.unwrap(np.arctan2(*np.diff(bus_xy, axis=0).T[::-1]))))
    steps = np.hypot(*np.diff(bus_xy, axis=0).T)
    mean_step = 0.5 * (steps[:-1] + steps[1:])  # chords of an arc turn by κ times this
    assert (turns <= mean_step / M.LARGE_TURN_RADIUS * 1.01 + 1e-9).all()
    car_xy = M.METHODS["pp"].prepare(_scenario(1)).track(hairpin)
    car_turns = np.abs(np.diff(np.unwrap(np.arctan2(*np.diff(car_xy, axis=0).T[::-1]))))
    assert car_turns.max() > 1.5 * turns.max()


# --- errors -------------------------------------------------------------------------------


def test_methods_needing_modes_fail_clearly_without_them() -> None:
    s = _scenario(modes=False)
    assert np.isfinite(M.METHODS["pp"](s).trajectory).all()
    for name in ("learned", "ls3", "us_exact"):
        with pytest.raises(M.MethodError, match=rf"{name} on hand/a1: .*scenario.modes.*is None"):
            M.METHODS[name](s)


def test_unknown_method_and_option() -> None:
    with pytest.raises(InputError, match="unknown 'rasternet'; available: ballistic, pp"):
        M.get_method("rasternet")
    with pytest.raises(InputError, match="us_exact does not take .*smoothness"):
        M.METHODS["us_exact"].prepare(_scenario(), smoothness=1.0)
    with pytest.raises(InputError, match="params: must be StitchParams"):
        M.METHODS["pp"].prepare(_scenario(), params={"lambda0": 1.0})


def test_bad_goal_is_a_method_error() -> None:
    s = _scenario().replace(candidates=[np.zeros((3, 2))])
    with pytest.raises(M.MethodError, match="pp on hand/a1: cannot prepare: points"):
        M.METHODS["pp"](s)


# --- the joint back-ends, through a stand-in formulations module --------------------------


class _Status(enum.Enum):
    OK = "ok"
    FAILED = "solver error"


@dataclass
class _Result:
    path: np.ndarray
    objective: float
    status: _Status
    iterations: int
    setup_time: float = 0.0
    solve_time: float = 0.0

    violation: float = 0.0

    def residuals(self) -> types.SimpleNamespace:
        over = {"tau_bounds": self.violation} if self.violation > 1e-6 else {}
        return types.SimpleNamespace(max_violation=lambda: self.violation, violations=lambda: over)


def _fake_formulations(
    status: _Status,
    path: np.ndarray | None = None,
    *,
    violation: float = 0.0,
) -> types.ModuleType:
    mod = types.ModuleType("formulations")
    calls: list[dict] = []

    def available_backends() -> list[str]:
        return ["osqp", "global"]

    def solve(trajectory, goal, **kwargs):
        calls.append(kwargs)
        if path is None:
            raise RuntimeError("solver exploded")
        return _Result(path, 12.5, status, 7, violation=violation)

    def solve_joint(trajectory, goal, *, monotone=False, **kwargs):
        return solve(trajectory, goal, monotone=monotone, **kwargs)

    mod.available_backends = available_backends  # type: ignore[attr-defined]
    mod.solve_joint = solve_joint  # type: ignore[attr-defined]
    mod.registry = formulations.registry  # type: ignore[attr-defined]
    mod.calls = calls  # type: ignore[attr-defined]
    return mod


def test_joint_methods_registered_for_available_backends(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = _fake_formulations(_Status.OK, _left_turn())
    monkeypatch.setattr(M, "formulations", fake)
    names = M.method_names()
    assert "joint_osqp" in names and "joint_casadi" not in names and "joint_global" not in names
    bus = _scenario(1, kind="bus")
    out = M.get_method("joint_osqp")(bus, smoothness=0.5)
    assert out.status == "ok" and out.objective == 12.5 and out.iterations == 7
    np.testing.assert_allclose(out.trajectory, M.METHODS["pp"](bus).trajectory)
    kwargs = fake.calls[-1]
    assert kwargs["backend"] == "osqp" and kwargs["smoothness"] == 0.5
    assert kwargs["turn_radius"] is None  # a QP back-end: no turn radius unless asked
    np.testing.assert_array_equal(kwargs["anchor"], bus.position)


def test_joint_programs_say_what_they_solve() -> None:
    # The real back-ends: only the _r program gets the actor's minimum radius (10 m for a bus).
    bus = _scenario(1, kind="bus")
    with_radius = M.get_method("joint_casadi_r")
    nlp = with_radius(bus)
    assert nlp.extra["turn_radius"] == M.LARGE_TURN_RADIUS and nlp.status == "optimal"
    audit = with_radius.audit(with_radius.prepare(bus), nlp)
    assert audit.ok and audit.max_violation is not None and audit.max_violation <= 1e-6
    assert "turn radius" in with_radius.description and "casadi" in with_radius.description
    for name in ("joint_casadi", "joint_osqp"):
        out = M.get_method(name)(bus)
        assert out.extra["turn_radius"] is None and out.status == "optimal", name
        assert "turn radius" not in M.get_method(name).description
    # One table declares them: a name's program decides its back-end and constraints.
    assert {p.backend for p in M.JOINT_PROGRAMS.values()} >= {"osqp", "casadi", "cvxpy"}
    assert all(
        name.endswith("_r") == p.turn_radius and ("_mono" in name) == p.monotone
        for name, p in M.JOINT_PROGRAMS.items()
    )


def test_monotone_programs_ask_solve_joint_for_monotone(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    mono = _fake_formulations(_Status.OK, _left_turn())
    monkeypatch.setattr(M, "formulations", mono)
    assert "joint_osqp_mono" in M.method_names()
    # casadi is not installed in the fake: its programs are not registered.
    assert "joint_casadi_mono_r" not in M.method_names()
    M.get_method("joint_osqp_mono")(_scenario(1))
    assert mono.calls[-1]["monotone"] is True and mono.calls[-1]["backend"] == "osqp"
    M.get_method("joint_osqp")(_scenario(1))
    assert mono.calls[-1]["monotone"] is False  # the plain program never asks for it


def test_a_result_over_tolerance_fails_its_audit(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(M, "formulations", _fake_formulations(_Status.OK, _left_turn()))
    method = M.get_method("joint_osqp")
    state = method.prepare(_scenario(1))
    assert method.audit(state, method.run(state)).ok
    bad = _fake_formulations(_Status.OK, _left_turn(), violation=0.3)
    monkeypatch.setattr(M, "formulations", bad)
    audit = method.audit(state, method.run(state))
    assert not audit.ok and audit.max_violation == 0.3 and audit.violations == {"tau_bounds": 0.3}


def test_joint_failures_are_method_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(M, "formulations", _fake_formulations(_Status.OK))
    with pytest.raises(M.MethodError, match="joint_osqp on hand/a1: RuntimeError: solver exploded"):
        M.get_method("joint_osqp")(_scenario())
    bad = np.full((5, 2), np.nan)
    monkeypatch.setattr(M, "formulations", _fake_formulations(_Status.FAILED, bad))
    with pytest.raises(M.MethodError, match="returned no usable path .status solver error"):
        M.get_method("joint_osqp")(_scenario())


def test_registry_without_installed_backends(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(M.formulations, "available_backends", lambda: ())
    assert M.method_names() == list(M.METHODS)
    assert GoalPath(_straight()).length == pytest.approx(140.0)


def test_learned_keeps_a_standstill_prediction() -> None:
    # A model that predicts the actor stays put while it is still rolling: nothing to retime.
    s = _scenario()
    assert s.modes is not None
    still = np.broadcast_to(s.position, s.modes.means.shape).copy()
    s = s.replace(modes=s.modes.__class__(still, s.modes.covariances, s.modes.probabilities))
    out = M.get_method("learned")(s)
    np.testing.assert_allclose(out.trajectory, np.tile(s.position, (60, 1)))
