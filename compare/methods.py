"""The methods of the comparison: each turns a scenario into a 6 s trajectory (CONTRACT §4).

Here are the joint programs, their methods and the registry of every method, with the method
types (:mod:`compare.method_base`: :class:`Method` and its three steps, prepare, solve and
track) and the built-in methods (:mod:`compare.builtin_methods`) re-exported; timing them,
measuring their gaps and storing their rows is :mod:`compare.harness`, scoring their
trajectories :mod:`compare.metrics`.

The built-in methods (the baselines of CONTRACT §4 first, :data:`BASELINES`):

========================  =====================================================================
``ballistic``             the current state rolled out along its heading with the speed profile
``pp``                    pure pursuit on the goal path
``learned``               the chosen mode's means, retimed with the speed profile
``ls1``, ``ls3``, ``ls5`` LS(n): the means up to T = ⌊n/dt⌋, then the extension of §2 from μ_T
                          and the rest of the goal (:func:`us_core.full_path`), tracked by pure
                          pursuit
``us_alternating``        :func:`us_core.stitch` (the paper's alternating method), its path tracked
``us_exact``              :func:`us_core.stitch` with ``method="exact"``, its path tracked
``us_exact_timed``        the same stitched prefix y_t taken as the trajectory itself, y_t at
                          t·dt (untracked: what the tracker costs is ``us_exact`` minus this)
========================  =====================================================================

The joint methods are declared once, in :data:`JOINT_PROGRAMS`: each name says its program —
``joint_<backend>`` the smooth program (w_smooth > 0, y_0 anchored), ``_mono`` with monotone
progress along the goal, ``_r`` with the actor's turn radius (5 m, 10 m for large vehicles) as a
hard constraint. A program is registered when its back-end is installed and can solve it
(:func:`joint_methods`).

Pure pursuit, the speed profile and retiming are those of :mod:`us_core.tracking`: lookahead
5 m, turn radius at least 5 m (10 m for large vehicles, ``scenario.history.is_large``), two
steps per 0.1 s. A method that fails raises :class:`MethodError` naming the method and the
scenario; a joint back-end's status is reported as it is, for the harness to judge.

Examples
--------
>>> sorted(METHODS)[:3]
['ballistic', 'learned', 'ls1']
>>> JOINT_PROGRAMS["joint_casadi_r"].describe()
'smooth + turn radius, on casadi'
"""

from __future__ import annotations

from typing import Any

import numpy as np

import formulations
from compare.builtin_methods import METHODS
from compare.method_base import (
    BASELINES,
    HORIZON_STEPS,
    LARGE_TURN_RADIUS,
    LOOKAHEAD,
    SUBSTEPS,
    TRACKINGS,
    TURN_RADIUS,
    Audit,
    AuditFunction,
    JointProgram,
    Method,
    MethodError,
    MethodOutput,
    ModeChoice,
    Prepared,
    Solution,
    SolveFunction,
    _trajectory_of,
    choose_scenario_mode,
)
from us_core.errors import InputError

__all__ = [
    "BASELINES",
    "HORIZON_STEPS",
    "JOINT_PROGRAMS",
    "JOINT_SMOOTHNESS",
    "LARGE_TURN_RADIUS",
    "LOOKAHEAD",
    "METHODS",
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
    "choose_scenario_mode",
    "get_method",
    "handles_turn_radius",
    "joint_methods",
    "joint_turn_radius",
    "method_names",
    "registry",
]

#: Default w_smooth of the joint methods (dimension of Σ⁻¹, 1/m², like λ0); override with
#: the ``smoothness`` option.
JOINT_SMOOTHNESS = 1.0


def _audit_joint(state: Prepared, result: Any) -> Audit:
    """A joint result's :meth:`formulations.JointResult.residuals`, over their tolerances."""
    r = result.residuals()
    return Audit(float(r.max_violation()), dict(r.violations()))


# --------------------------------------------------------------------------------------------
# The joint programs
# --------------------------------------------------------------------------------------------


#: Every joint method, by name: the name says the program (declared here once).
JOINT_PROGRAMS: dict[str, JointProgram] = {
    "joint_osqp": JointProgram("osqp"),
    "joint_cvxpy": JointProgram("cvxpy"),
    "joint_casadi": JointProgram("casadi"),
    "joint_casadi_r": JointProgram("casadi", turn_radius=True),
    "joint_osqp_mono": JointProgram("osqp", monotone=True),
    "joint_casadi_mono_r": JointProgram("casadi", monotone=True, turn_radius=True),
    "joint_osqp_mono_r": JointProgram("osqp", monotone=True, turn_radius=True),
    "joint_banded": JointProgram("banded"),
}


def handles_turn_radius(backend: str) -> bool:
    """Whether a joint back-end imposes a turn radius (its registry ``turn_radius`` flag).

    casadi as an IPOPT NLP, osqp, cvxpy and banded by their convex mode
    (:mod:`formulations.turn_convex`).

    False for a name the registry of :mod:`formulations` does not know.
    """
    spec = formulations.registry.BACKENDS.get(backend)
    return spec is not None and bool(spec.turn_radius)


def joint_turn_radius(state: Prepared) -> float | None:
    """Turn radius R [m] of a joint method's solve (None: no limit).

    The ``turn_radius`` option where given (None in it is no limit), else the actor's minimum
    turn radius for a program with a turn radius (:attr:`JointProgram.turn_radius`), else none;
    the method's program is found by ``state.method``.
    """
    if "turn_radius" in state.options:
        radius = state.options["turn_radius"]
        return None if radius is None else float(radius)
    program = JOINT_PROGRAMS.get(state.method)
    return state.min_turn_radius if program is not None and program.turn_radius else None


def _joint(program: JointProgram) -> SolveFunction:
    def solve(state: Prepared) -> Solution:
        trajectory = _trajectory_of(state)
        smoothness = float(state.options.get("smoothness", JOINT_SMOOTHNESS))
        turn_radius = joint_turn_radius(state)
        res = formulations.solve_joint(
            trajectory,
            state.goal,
            shape=state.shape,
            params=state.params,
            smoothness=smoothness,
            turn_radius=turn_radius,
            anchor=state.position,
            backend=program.backend,
            monotone=program.monotone,
        )
        status = str(res.status.value)
        path = np.asarray(res.path, dtype=np.float64)
        if path.ndim != 2 or path.shape[1] != 2 or path.shape[0] < 2 or not np.isfinite(path).all():
            raise MethodError(
                state.method,
                state.key,
                f"back-end {program.backend} returned no usable path "
                f"(status {status}, path shape {path.shape})",
            )
        return Solution(
            path,
            objective=float(res.objective),
            status=status,
            iterations=int(res.iterations),
            result=res,
            extra={
                "backend": program.backend,
                "monotone": program.monotone,
                "smoothness": smoothness,
                "turn_radius": turn_radius,
                "setup_time": res.setup_time,
                "backend_solve_time": res.solve_time,
            },
        )

    return solve


def joint_methods() -> dict[str, Method]:
    """The joint methods of :data:`JOINT_PROGRAMS` that can run here.

    A program is left out when its back-end is not installed, or when it asks for a turn
    radius and the back-end cannot impose one.
    """
    installed = set(formulations.available_backends())
    return {
        name: Method(
            name,
            f"joint program ({p.describe()}), tracked",
            _joint(p),
            has_objective=True,
            options=("smoothness", "turn_radius"),
            audit_function=_audit_joint,
            program=p,
        )
        for name, p in JOINT_PROGRAMS.items()
        if p.backend in installed and (not p.turn_radius or handles_turn_radius(p.backend))
    }


def registry() -> dict[str, Method]:
    """All methods available here: built-ins, installed joint back-ends, installed plug-ins.

    Plug-ins are the methods that installed packages declare in the entry-point group
    ``us_stitch.methods`` (:mod:`compare.plugins`).
    """
    from compare.plugins import load_entry_point_methods

    return {**METHODS, **joint_methods(), **load_entry_point_methods()}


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
