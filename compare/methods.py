"""The methods of the comparison: each turns a scenario into a 6 s trajectory (CONTRACT §4).

Here are the methods and their registry; timing them, measuring their gaps and storing their
rows is :mod:`compare.harness`, scoring their trajectories :mod:`compare.metrics`.

Every method is a :class:`Method` with two steps, so that a harness can time the work alone:

- ``prepare(scenario, *, params=None, **options) -> Prepared``: everything that is not the
  method itself — validating the goal path and the chosen mode as ``us_core`` inputs, choosing
  the mode (by dynamic time warping to the goal, :func:`compare.lanes.choose_mode`, the paper's
  choice), the actor's state at t = 0 and its turn radius;
- ``run(state) -> MethodOutput``: the method, ending with the trajectory at t = 0.1 … 6.0 s.

Calling a method, ``METHODS["pp"](scenario)``, does both. The methods:

========================  =====================================================================
``ballistic``             the current state rolled out along its heading with the speed profile
``pp``                    pure pursuit on the goal path
``learned``               the chosen mode's means, retimed with the speed profile
``ls1``, ``ls3``, ``ls5`` LS(n): the means up to T = ⌊n/dt⌋, then the extension of §2 from μ_T
                          and the rest of the goal (:func:`us_core.full_path`), tracked by pure
                          pursuit
``us_alternating``        :func:`us_core.stitch` (the paper's alternating method), its path tracked
``us_exact``              :func:`us_core.stitch` with ``method="exact"``, its path tracked
``joint_<backend>``       :func:`formulations.solve_joint` on each installed back-end, tracked
========================  =====================================================================

Pure pursuit, the speed profile and retiming are those of :mod:`us_core.tracking`: lookahead
5 m, turn radius at least 5 m (10 m for large vehicles, ``scenario.history.is_large``), two
steps per 0.1 s. A method that fails raises :class:`MethodError` naming the method and the
scenario; a joint back-end's status is reported as it is, for the harness to judge.

Examples
--------
>>> sorted(METHODS)[:3]
['ballistic', 'learned', 'ls1']
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

import formulations
from compare.lanes import choose_mode
from compare.scenario import Scenario
from us_core import ActorShape, GaussianTrajectory, GoalPath, StitchParams, full_path, stitch
from us_core.errors import InputError, StitchError
from us_core.tracking import MERGE_DISTANCE, pure_pursuit, retime, speed_profile

__all__ = [
    "HORIZON_STEPS",
    "JOINT_SMOOTHNESS",
    "LARGE_TURN_RADIUS",
    "LOOKAHEAD",
    "METHODS",
    "SUBSTEPS",
    "TURN_RADIUS",
    "Method",
    "MethodError",
    "MethodOutput",
    "Prepared",
    "get_method",
    "method_names",
    "registry",
]

FloatArray = NDArray[np.float64]

#: Output waypoints: t = dt … 60·dt (6 s at 10 Hz).
HORIZON_STEPS = 60
#: Pure-pursuit lookahead [m].
LOOKAHEAD = 5.0
#: Smallest turn radius of pure pursuit [m], and that of large vehicles.
TURN_RADIUS = 5.0
LARGE_TURN_RADIUS = 10.0
#: Integration steps of pure pursuit per dt.
SUBSTEPS = 2
#: Default w_smooth of the joint back-ends (dimension of Σ⁻¹, 1/m², like λ0); override with
#: the ``smoothness`` option. Their default turn radius is the actor's (5 m or 10 m).
JOINT_SMOOTHNESS = 1.0


class MethodError(StitchError):
    """A method could not produce a trajectory for a scenario.

    Parameters
    ----------
    method : str
        The method's name.
    scenario : str
        The scenario's key (``scenario_id/actor_id``).
    message : str
        What went wrong.
    """

    def __init__(self, method: str, scenario: str, message: str):
        self.method = method
        self.scenario = scenario
        super().__init__(f"{method} on {scenario}: {message}")


@dataclass(frozen=True, eq=False)
class MethodOutput:
    """What a method returns.

    Attributes
    ----------
    trajectory : ndarray, shape (60, 2)
        Positions [m] at t = 0.1 … 6.0 s.
    path : ndarray, shape (N, 2), or None
        The path that was tracked (the goal, the stitched path, …), None for ballistic.
    objective : float
        The stitching objective (Σ_t F_t for US, J for the joint program), NaN for the others.
    status : str
        ``"ok"``, or a back-end's status.
    iterations : int
        Solver iterations (0 where there is no solver).
    extra : dict
        Method-specific facts: ``"solve_time"`` and ``"track_time"`` [s] of the two parts of
        ``run``, the ``"mode"`` used and how it was chosen (``"mode_choice"``), the breakaway
        ``"T"``, …
    """

    trajectory: FloatArray
    path: FloatArray | None
    objective: float
    status: str
    iterations: int
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Prepared:
    """The state a method's :meth:`Method.run` works on, built by :meth:`Method.prepare`.

    Attributes
    ----------
    method, key : str
        The method's name and the scenario's key.
    position : ndarray, shape (2,)
        Position at t = 0 [m].
    heading, speed, acceleration : float
        State at t = 0 [rad, m/s, m/s²].
    min_turn_radius : float
        5 m, or 10 m for a large vehicle.
    times : ndarray, shape (60,)
        Output times [s].
    dt : float
        Time step [s].
    goal : GoalPath
        The chosen goal path.
    shape : ActorShape
        The actor's footprint.
    params : StitchParams
        Parameters of the stitching methods.
    trajectory : GaussianTrajectory or None
        The chosen mode (None for methods that do not use it).
    mode : int or None
        Its index.
    mode_choice : str
        How it was chosen: ``"dtw"`` (dynamic time warping to the goal, the paper's choice).
    options : dict
        Method options (e.g. ``smoothness`` and ``turn_radius`` of the joint back-ends).
    """

    method: str
    key: str
    position: FloatArray
    heading: float
    speed: float
    acceleration: float
    min_turn_radius: float
    times: FloatArray
    dt: float
    goal: GoalPath
    shape: ActorShape
    params: StitchParams
    trajectory: GaussianTrajectory | None = None
    mode: int | None = None
    mode_choice: str = ""
    options: Mapping[str, Any] = field(default_factory=dict)

    def track(self, path: FloatArray) -> FloatArray:
        """Pure pursuit of ``path`` from the state at t = 0, positions (60, 2)."""
        return pure_pursuit(
            path,
            self.position,
            self.heading,
            self.speed,
            self.acceleration,
            horizon=HORIZON_STEPS * self.dt,
            dt=self.dt,
            lookahead=LOOKAHEAD,
            min_turn_radius=self.min_turn_radius,
            substeps=SUBSTEPS,
        ).xy


RunFunction = Callable[[Prepared], MethodOutput]


@functools.lru_cache(maxsize=256)
def _choose_mode(scenario: Scenario) -> tuple[GaussianTrajectory, int, str]:
    """Return the mode closest to the goal by DTW (the paper's), its index and how chosen.

    Cached per scenario object (scenarios hash by identity): every method that uses the modes
    prepares from the same choice, and the DTW runs once per scenario.
    """
    modes = scenario.modes
    if modes is None:
        raise InputError("scenario.modes", "is None; run a predictor (or load modes) first")
    mode = int(choose_mode(modes, scenario.goal, start=scenario.position))
    return modes.trajectory(mode), mode, "dtw"


@dataclass(frozen=True, eq=False)
class Method:
    """One method of the comparison.

    Attributes
    ----------
    name : str
        Registry name.
    description : str
        One line for reports.
    uses_modes : bool
        Whether it needs ``scenario.modes``.
    has_objective : bool
        Whether ``objective`` is meaningful (the stitching methods).
    options : tuple of str
        Keyword options :meth:`prepare` accepts besides ``params``.
    """

    name: str
    description: str
    run_function: RunFunction = field(repr=False)
    uses_modes: bool = True
    has_objective: bool = False
    options: tuple[str, ...] = ()

    def prepare(
        self, scenario: Scenario, *, params: StitchParams | None = None, **options: Any
    ) -> Prepared:
        """Build everything :meth:`run` needs, outside any timer.

        Raises
        ------
        MethodError
            On a scenario the method cannot use (no modes, a bad goal path, …) or an unknown
            option.
        """
        unknown = sorted(set(options) - set(self.options))
        if unknown:
            valid = ", ".join(self.options) or "none"
            raise InputError("options", f"{self.name} does not take {unknown}; valid: {valid}")
        if params is None:
            params = StitchParams()
        elif not isinstance(params, StitchParams):
            raise InputError("params", f"must be StitchParams, got {type(params).__name__}")
        key = getattr(scenario, "key", "?")
        try:
            h = scenario.history
            dt = float(scenario.dt)
            goal = scenario.goal
            trajectory: GaussianTrajectory | None = None
            mode: int | None = None
            choice = ""
            if self.uses_modes:
                trajectory, mode, choice = _choose_mode(scenario)
            return Prepared(
                method=self.name,
                key=key,
                position=np.array(h.xy[-1], dtype=np.float64),
                heading=float(h.heading[-1]),
                speed=float(h.speed[-1]),
                acceleration=float(h.acceleration[-1]),
                min_turn_radius=LARGE_TURN_RADIUS if h.is_large else TURN_RADIUS,
                times=np.arange(1, HORIZON_STEPS + 1, dtype=np.float64) * dt,
                dt=dt,
                goal=goal,
                shape=ActorShape(h.length, h.width),
                params=params,
                trajectory=trajectory,
                mode=mode,
                mode_choice=choice,
                options=dict(options),
            )
        except (StitchError, ValueError, IndexError, TypeError) as e:
            raise MethodError(self.name, key, f"cannot prepare: {e}") from e

    def run(self, state: Prepared) -> MethodOutput:
        """Run the method on a prepared state (the part a harness times).

        Raises
        ------
        MethodError
            If the method fails or returns anything but 60 finite points.
        """
        try:
            out = self.run_function(state)
        except MethodError:
            raise
        except Exception as e:  # any failure of a back-end is the method's failure
            raise MethodError(self.name, state.key, f"{type(e).__name__}: {e}") from e
        traj = out.trajectory
        if traj.shape != (HORIZON_STEPS, 2) or not np.isfinite(traj).all():
            raise MethodError(
                self.name,
                state.key,
                f"returned a trajectory of shape {traj.shape} with non-finite values; "
                f"valid: ({HORIZON_STEPS}, 2) finite",
            )
        if state.mode is not None:
            out.extra.setdefault("mode", state.mode)
            out.extra.setdefault("mode_choice", state.mode_choice)
        return out

    def __call__(
        self, scenario: Scenario, *, params: StitchParams | None = None, **options: Any
    ) -> MethodOutput:
        """Prepare and run in one call."""
        return self.run(self.prepare(scenario, params=params, **options))


def _means(state: Prepared) -> FloatArray:
    if state.trajectory is None:
        raise MethodError(state.method, state.key, "needs the learned trajectory")
    return np.asarray(state.trajectory.means)


def _tracked(
    state: Prepared,
    path: FloatArray,
    solve_time: float,
    *,
    objective: float = math.nan,
    status: str = "ok",
    iterations: int = 0,
    **extra: Any,
) -> MethodOutput:
    t0 = time.perf_counter()
    traj = state.track(path)
    extra.update(solve_time=solve_time, track_time=time.perf_counter() - t0)
    return MethodOutput(traj, path, objective, status, iterations, extra)


def _ballistic(state: Prepared) -> MethodOutput:
    t0 = time.perf_counter()
    dist = speed_profile(state.speed, state.acceleration, state.times).distance
    u = np.array([math.cos(state.heading), math.sin(state.heading)])
    traj = state.position + dist[:, None] * u
    return MethodOutput(
        traj, None, math.nan, "ok", 0, {"solve_time": time.perf_counter() - t0, "track_time": 0.0}
    )


def _pp(state: Prepared) -> MethodOutput:
    return _tracked(state, np.asarray(state.goal.points), 0.0)


def _learned(state: Prepared) -> MethodOutput:
    t0 = time.perf_counter()
    means = _means(state)
    steps = np.diff(np.vstack((state.position, means)), axis=0)
    if np.hypot(steps[:, 0], steps[:, 1]).max() < MERGE_DISTANCE:
        # The model predicts a standstill: there is no path to retime along, keep its means.
        traj = means.copy()
    else:
        traj = retime(
            means, state.speed, state.acceleration, times=state.times, origin=state.position
        )
    extra = {"solve_time": time.perf_counter() - t0, "track_time": 0.0}
    return MethodOutput(traj, means, math.nan, "ok", 0, extra)


def _ls(seconds: float) -> RunFunction:
    def run(state: Prepared) -> MethodOutput:
        t0 = time.perf_counter()
        means = _means(state)
        last = min(int(math.floor(seconds / state.dt + 1e-9)), means.shape[0])
        path = full_path(means[:last], state.goal, state.params)
        return _tracked(state, path, time.perf_counter() - t0, T=last)

    return run


def _us(method: str) -> RunFunction:
    def run(state: Prepared) -> MethodOutput:
        if state.trajectory is None:
            raise MethodError(state.method, state.key, "needs the learned trajectory")
        t0 = time.perf_counter()
        res = stitch(
            state.trajectory, state.goal, shape=state.shape, params=state.params, method=method
        )
        solve = time.perf_counter() - t0
        return _tracked(
            state,
            np.asarray(res.path),
            solve,
            objective=float(np.sum(res.objective)),
            iterations=int(res.iterations),
            T=int(res.breakaway),
        )

    return run


def handles_turn_radius(backend: str) -> bool:
    """Whether a joint back-end imposes a turn radius (its registry ``nlp`` flag).

    False for a name the registry of :mod:`formulations` does not know.
    """
    spec = formulations.registry.BACKENDS.get(backend)
    return spec is not None and bool(spec.nlp)


def joint_turn_radius(state: Prepared, backend: str) -> float | None:
    """Turn radius R [m] of a joint method (None: no limit).

    The ``turn_radius`` option, else the actor's minimum turn radius where the back-end can
    impose it (an NLP) and none on the QP back-ends (which raise a clear error when asked).
    """
    default = state.min_turn_radius if handles_turn_radius(backend) else None
    radius = state.options.get("turn_radius", default)
    return None if radius is None else float(radius)


def _joint(backend: str) -> RunFunction:
    def run(state: Prepared) -> MethodOutput:
        if state.trajectory is None:
            raise MethodError(state.method, state.key, "needs the learned trajectory")
        smoothness = float(state.options.get("smoothness", JOINT_SMOOTHNESS))
        turn_radius = joint_turn_radius(state, backend)
        t0 = time.perf_counter()
        res = formulations.solve_joint(
            state.trajectory,
            state.goal,
            shape=state.shape,
            params=state.params,
            smoothness=smoothness,
            turn_radius=turn_radius,
            anchor=state.position,
            backend=backend,
        )
        solve = time.perf_counter() - t0
        status = res.status.value
        path = np.asarray(res.path, dtype=np.float64)
        if path.ndim != 2 or path.shape[1] != 2 or path.shape[0] < 2 or not np.isfinite(path).all():
            raise MethodError(
                state.method,
                state.key,
                f"back-end {backend} returned no usable path "
                f"(status {status}, path shape {path.shape})",
            )
        return _tracked(
            state,
            path,
            solve,
            objective=float(res.objective),
            status=str(status),
            iterations=int(res.iterations),
            backend=backend,
            smoothness=smoothness,
            turn_radius=turn_radius,
            setup_time=res.setup_time,
            backend_solve_time=res.solve_time,
            max_violation=float(res.residuals().max_violation()),
        )

    return run


#: The built-in methods (the joint back-ends are added by :func:`registry` when installed).
METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("ballistic", "current state along its heading", _ballistic, uses_modes=False),
        Method("pp", "pure pursuit on the goal", _pp, uses_modes=False),
        Method("learned", "learned means, retimed", _learned),
        Method("ls1", "LS(1): 1 s of means, then the goal", _ls(1.0)),
        Method("ls3", "LS(3): 3 s of means, then the goal", _ls(3.0)),
        Method("ls5", "LS(5): 5 s of means, then the goal", _ls(5.0)),
        Method(
            "us_alternating",
            "US, alternating (the paper's)",
            _us("alternating"),
            has_objective=True,
        ),
        Method("us_exact", "US, exact per-waypoint optimum", _us("exact"), has_objective=True),
    )
}

#: Joint back-ends that get a method when ``formulations.available_backends()`` lists them.
JOINT_BACKENDS = ("osqp", "casadi", "cvxpy")


def _joint_methods() -> dict[str, Method]:
    installed = set(formulations.available_backends())
    return {
        f"joint_{b}": Method(
            f"joint_{b}",
            f"joint program on {b}, tracked",
            _joint(b),
            has_objective=True,
            options=("smoothness", "turn_radius"),
        )
        for b in JOINT_BACKENDS
        if b in installed
    }


def registry() -> dict[str, Method]:
    """All methods available here: built-ins, installed joint back-ends, installed plug-ins.

    Plug-ins are the methods that installed packages declare in the entry-point group
    ``us_stitch.methods`` (:mod:`compare.plugins`).
    """
    from compare.plugins import load_entry_point_methods

    return {**METHODS, **_joint_methods(), **load_entry_point_methods()}


def method_names() -> list[str]:
    """Names of :func:`registry`, in report order."""
    return list(registry())


def get_method(name: str) -> Method:
    """The method called ``name``.

    Raises
    ------
    InputError
        If there is none; the message lists those available.
    """
    methods = registry()
    if name not in methods:
        raise InputError("method", f"unknown {name!r}; available: {', '.join(methods)}")
    return methods[name]
