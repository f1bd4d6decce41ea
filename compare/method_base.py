"""The types of a method: :class:`Method` (prepare, solve, track, audit) and what it passes on.

Here are the method type, its prepared state, solution, output and audit, the scenario's mode
choice, :class:`MethodError` and the tracking constants. The built-in methods are in
:mod:`compare.builtin_methods`, the joint programs and the registry in :mod:`compare.methods`.

Every method is a :class:`Method` with three steps, so that a harness can time the method and
the tracking apart and audit the result outside both timers:

- ``prepare(scenario, *, params=None, choice=None, **options) -> Prepared``: everything that
  is not the method itself — validating the goal path and the chosen mode as ``us_core``
  inputs, the actor's state at t = 0 and its turn radius. The mode is the scenario's
  :class:`ModeChoice` (:func:`choose_scenario_mode`: dynamic time warping to the goal,
  :func:`compare.lanes.choose_mode`, the paper's choice); a harness computes it once per
  scenario, outside every method's timer, and passes it as ``choice`` (without one, ``prepare``
  computes it; nothing is cached between calls);
- ``solve(state) -> Solution``: the method proper (a stitched path, a solver's result, …);
- ``track(state, solution) -> MethodOutput``: the trajectory at t = 0.1 … 6.0 s — pure pursuit
  of the solution's path for the tracked methods, the speed profile for ``learned``, nothing for
  the methods whose solution is a trajectory already (``ballistic``, ``us_exact_timed``).

``run(state)`` is ``track(state, solve(state))`` and calling a method,
``compare.methods.METHODS["pp"](scenario)``, prepares and runs. :meth:`Method.audit`
recomputes a result's residuals from its own arrays (a joint back-end's constraint violations,
the distance of the goal points of US from the goal path): a harness calls it after the timed
calls.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from compare.lanes import choose_mode
from compare.scenario import Scenario
from us_core import ActorShape, GaussianTrajectory, GoalPath, StitchParams
from us_core.errors import InputError, StitchError
from us_core.tracking import MERGE_DISTANCE, pure_pursuit, retime

__all__ = [
    "BASELINES",
    "HORIZON_STEPS",
    "LARGE_TURN_RADIUS",
    "LOOKAHEAD",
    "SUBSTEPS",
    "TRACKINGS",
    "TURN_RADIUS",
    "Audit",
    "AuditFunction",
    "JointProgram",
    "Method",
    "MethodError",
    "MethodOutput",
    "ModeChoice",
    "Prepared",
    "Solution",
    "SolveFunction",
    "choose_scenario_mode",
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

#: The baselines of CONTRACT §4: the report measures every method against the best of them.
BASELINES = ("ballistic", "pp", "learned", "ls1", "ls3", "ls5")
#: How the result's trajectory is made from its solution (see the module docstring).
TRACKINGS = ("pure_pursuit", "retime", "none")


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
class Solution:
    """What a method's :meth:`Method.solve` gives, before tracking.

    Attributes
    ----------
    path : ndarray, shape (N, 2), or None
        The path to track (the goal, the stitched path, …); for ``learned`` the means to
        retime; None for ballistic.
    objective : float
        The stitching objective (Σ_t F_t for US, J for the joint program), NaN for the others.
    status : str
        ``"ok"``, or a back-end's status.
    iterations : int
        Solver iterations (0 where there is no solver).
    trajectory : ndarray, shape (60, 2), or None
        The trajectory itself, for the methods that are not tracked.
    result : object
        The solver's own result (a :class:`us_core.StitchResult` or a
        :class:`formulations.JointResult`), for :meth:`Method.audit`.
    extra : dict
        Method-specific facts (the breakaway ``"T"``, a back-end's times, …).
    """

    path: FloatArray | None
    objective: float = math.nan
    status: str = "ok"
    iterations: int = 0
    trajectory: FloatArray | None = None
    result: Any = field(default=None, repr=False)
    extra: dict[str, Any] = field(default_factory=dict)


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
        :meth:`Method.run`, the ``"mode"`` used and how it was chosen (``"mode_choice"``), the
        breakaway ``"T"``, …
    result : object
        The solver's own result (see :class:`Solution`).
    """

    trajectory: FloatArray
    path: FloatArray | None
    objective: float
    status: str
    iterations: int
    extra: dict[str, Any] = field(default_factory=dict)
    result: Any = field(default=None, repr=False)


@dataclass(frozen=True)
class Audit:
    """A result's residuals, recomputed from its own arrays outside the timed calls.

    Attributes
    ----------
    max_violation : float or None
        The largest residual (a joint program's constraint violation, the largest distance [m]
        of the goal points g_t of US from the goal path); None for the methods with no
        constraint to check.
    violations : dict
        The residuals over their tolerance, name → value (empty: the result passes).
    """

    max_violation: float | None = None
    violations: Mapping[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when no residual is over its tolerance."""
        return not self.violations


@dataclass(frozen=True)
class ModeChoice:
    """The learned mode a scenario's methods use, chosen once per scenario.

    Attributes
    ----------
    mode : int
        Index into ``scenario.modes``.
    how : str
        ``"dtw"`` (the mode closest to the goal path by dynamic time warping, the paper's
        choice) or ``"only"`` (a single mode: nothing to choose).
    time_ns : int
        How long the choice took [ns] (outside every method's timer).
    """

    mode: int
    how: str
    time_ns: int = 0


def choose_scenario_mode(scenario: Scenario) -> ModeChoice:
    """The scenario's mode for every method that uses the learned trajectory, timed.

    Raises
    ------
    InputError
        When the scenario has no modes.
    """
    t0 = time.perf_counter_ns()
    modes = scenario.modes
    if modes is None:
        raise InputError("scenario.modes", "is None; run a predictor (or load modes) first")
    if modes.count == 1:
        return ModeChoice(0, "only", time.perf_counter_ns() - t0)
    mode = int(choose_mode(modes, scenario.goal, start=scenario.position))
    return ModeChoice(mode, "dtw", time.perf_counter_ns() - t0)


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
        How it was chosen (:attr:`ModeChoice.how`).
    options : dict
        Method options (``smoothness`` and ``turn_radius`` of the joint methods).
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


SolveFunction = Callable[[Prepared], Solution]
AuditFunction = Callable[[Prepared, Any], Audit]


def _no_audit(state: Prepared, result: Any) -> Audit:
    return Audit()


@dataclass(frozen=True, eq=False)
class Method:
    """One method of the comparison.

    Attributes
    ----------
    name : str
        Registry name.
    description : str
        One line for reports: what the method computes (for a joint method, its program).
    solve_function : callable
        ``Prepared -> Solution``, the method proper.
    tracking : {"pure_pursuit", "retime", "none"}
        How :meth:`track` turns the solution into the trajectory.
    uses_modes : bool
        Whether it needs ``scenario.modes``.
    has_objective : bool
        Whether ``objective`` is meaningful (the stitching methods).
    options : tuple of str
        Keyword options :meth:`prepare` accepts besides ``params`` and ``choice``.
    audit_function : callable
        ``(Prepared, solver result) -> Audit``, the residuals of a result.
    program : JointProgram or None
        The joint program a joint method solves.
    """

    name: str
    description: str
    solve_function: SolveFunction = field(repr=False)
    tracking: str = "pure_pursuit"
    uses_modes: bool = True
    has_objective: bool = False
    options: tuple[str, ...] = ()
    audit_function: AuditFunction = field(default=_no_audit, repr=False)
    program: JointProgram | None = None

    def __post_init__(self) -> None:
        if self.tracking not in TRACKINGS:
            raise InputError("tracking", f"unknown {self.tracking!r}; valid: {TRACKINGS}")

    @property
    def is_baseline(self) -> bool:
        """Whether it is one of the baselines of CONTRACT §4 (:data:`BASELINES`)."""
        return self.name in BASELINES

    def prepare(
        self,
        scenario: Scenario,
        *,
        params: StitchParams | None = None,
        choice: ModeChoice | None = None,
        **options: Any,
    ) -> Prepared:
        """Build everything :meth:`run` needs, outside any timer.

        Parameters
        ----------
        scenario : Scenario
        params : StitchParams, optional
            The paper's defaults when omitted.
        choice : ModeChoice, optional
            The scenario's mode (:func:`choose_scenario_mode`); computed here when omitted.
        **options
            The method's options (:attr:`options`).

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
        if choice is not None and not isinstance(choice, ModeChoice):
            raise InputError("choice", f"must be a ModeChoice or None, got {choice!r}")
        key = getattr(scenario, "key", "?")
        try:
            h = scenario.history
            dt = float(scenario.dt)
            goal = scenario.goal
            trajectory: GaussianTrajectory | None = None
            mode: int | None = None
            how = ""
            if self.uses_modes:
                if choice is None:
                    choice = choose_scenario_mode(scenario)
                modes = scenario.modes
                if modes is None:
                    raise InputError("scenario.modes", "is None; run a predictor first")
                if not 0 <= choice.mode < modes.count:
                    raise InputError("choice", f"mode {choice.mode} of {modes.count} modes")
                trajectory, mode, how = modes.trajectory(choice.mode), choice.mode, choice.how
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
                mode_choice=how,
                options=dict(options),
            )
        except (StitchError, ValueError, IndexError, TypeError) as e:
            raise MethodError(self.name, key, f"cannot prepare: {e}") from e

    def solve(self, state: Prepared) -> Solution:
        """The method proper on a prepared state (the part a harness times as the method).

        Raises
        ------
        MethodError
            If the method fails.
        """
        try:
            return self.solve_function(state)
        except MethodError:
            raise
        except Exception as e:  # any failure of a back-end is the method's failure
            raise MethodError(self.name, state.key, f"{type(e).__name__}: {e}") from e

    def track(self, state: Prepared, solution: Solution) -> MethodOutput:
        """The trajectory of a solution (the part a harness times as the tracking).

        Raises
        ------
        MethodError
            If tracking fails or gives anything but 60 finite points.
        """
        try:
            traj = self._trajectory(state, solution)
        except MethodError:
            raise
        except Exception as e:
            raise MethodError(self.name, state.key, f"tracking: {type(e).__name__}: {e}") from e
        if traj.shape != (HORIZON_STEPS, 2) or not np.isfinite(traj).all():
            raise MethodError(
                self.name,
                state.key,
                f"returned a trajectory of shape {traj.shape} with non-finite values; "
                f"valid: ({HORIZON_STEPS}, 2) finite",
            )
        extra = dict(solution.extra)
        if state.mode is not None:
            extra.setdefault("mode", state.mode)
            extra.setdefault("mode_choice", state.mode_choice)
        return MethodOutput(
            traj,
            solution.path,
            solution.objective,
            solution.status,
            solution.iterations,
            extra,
            solution.result,
        )

    def _trajectory(self, state: Prepared, solution: Solution) -> FloatArray:
        if self.tracking == "none":
            if solution.trajectory is None:
                raise MethodError(self.name, state.key, "gave no trajectory")
            return np.asarray(solution.trajectory, dtype=np.float64)
        if solution.path is None:
            raise MethodError(self.name, state.key, "gave no path to track")
        if self.tracking == "retime":
            return _retimed(state, np.asarray(solution.path))
        return state.track(np.asarray(solution.path))

    def run(self, state: Prepared) -> MethodOutput:
        """Solve and track; ``extra`` gets the ``solve_time`` and ``track_time`` [s]."""
        t0 = time.perf_counter()
        solution = self.solve(state)
        t1 = time.perf_counter()
        out = self.track(state, solution)
        out.extra.update(solve_time=t1 - t0, track_time=time.perf_counter() - t1)
        return out

    def audit(self, state: Prepared, out: MethodOutput | Solution) -> Audit:
        """The residuals of a result, from its own arrays (never inside a timed call)."""
        try:
            return self.audit_function(state, out.result)
        except Exception as e:  # an audit that cannot run is a failed audit
            return Audit(math.nan, {f"audit ({type(e).__name__}: {e})"[:200]: math.nan})

    def __call__(
        self,
        scenario: Scenario,
        *,
        params: StitchParams | None = None,
        choice: ModeChoice | None = None,
        **options: Any,
    ) -> MethodOutput:
        """Prepare and run in one call."""
        return self.run(self.prepare(scenario, params=params, choice=choice, **options))


def _trajectory_of(state: Prepared) -> GaussianTrajectory:
    if state.trajectory is None:
        raise MethodError(state.method, state.key, "needs the learned trajectory")
    return state.trajectory


def _retimed(state: Prepared, means: FloatArray) -> FloatArray:
    steps = np.diff(np.vstack((state.position, means)), axis=0)
    if np.hypot(steps[:, 0], steps[:, 1]).max() < MERGE_DISTANCE:
        # The model predicts a standstill: there is no path to retime along, keep its means.
        return np.array(means[:HORIZON_STEPS], dtype=np.float64)
    return retime(means, state.speed, state.acceleration, times=state.times, origin=state.position)


@dataclass(frozen=True)
class JointProgram:
    """The program a joint method solves (CONTRACT §3) and the back-end that solves it.

    Every joint method is smooth (w_smooth = :data:`compare.methods.JOINT_SMOOTHNESS`, or the
    ``smoothness`` option) with the actor's current position y_0 anchored; the programs are
    declared in :data:`compare.methods.JOINT_PROGRAMS`.

    Attributes
    ----------
    backend : str
        The :func:`formulations.solve_joint` back-end.
    monotone : bool
        Monotone progress of the goal points along G (``monotone=True``).
    turn_radius : bool
        The actor's minimum turn radius (5 m, 10 m for large vehicles; or the ``turn_radius``
        option) as a hard constraint.
    """

    backend: str
    monotone: bool = False
    turn_radius: bool = False

    def describe(self) -> str:
        """The program in words, e.g. ``'smooth + monotone, on osqp'``."""
        parts = ["smooth", *(["monotone"] if self.monotone else [])]
        parts += ["turn radius"] if self.turn_radius else []
        return f"{' + '.join(parts)}, on {self.backend}"
