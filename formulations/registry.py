"""One explicit registry of the back-ends, with capability flags and lazy imports.

A back-end's module (and so its solver package) is imported only when it is asked for.
:func:`available_backends` looks the packages up without importing them. Asking for a back-end
whose package is missing raises :class:`BackendUnavailableError`, which lists the installed ones;
an unknown name is an :class:`~us_core.InputError` listing the valid ones.
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass
from types import ModuleType

from us_core import InputError, StitchError

__all__ = [
    "BACKENDS",
    "Backend",
    "BackendUnavailableError",
    "available_backends",
    "get",
    "load",
    "require",
]


@dataclass(frozen=True, kw_only=True)
class Backend:
    """A back-end: its module, the packages it needs and what it can do.

    Every field is a keyword; a capability not named is off.

    Attributes
    ----------
    name : str
        The name :func:`formulations.solve_joint` takes as ``backend``.
    module : str
        The module holding ``OPTIONS`` and ``solve`` (imported on first use).
    requires : tuple of str
        The packages it imports.
    description : str
        One line for listings.
    qp : bool
        Solves the convex QP with the assignment fixed.
    nlp : bool
        Solves the turn radius as a nonlinear program (IPOPT).
    turn_radius : bool
        Handles the turn radius R (``solve_joint(turn_radius=R)``): as an NLP or by the convex
        steps of :mod:`formulations.turn_convex`.
    integer : bool
        Solves the assignment as binary variables (global optimum).
    warm_start : bool
        Re-solves a set-up problem faster after an update.
    plugins : bool
        Accepts user plug-in constraints and cost terms.
    monotone : bool
        Keeps monotone progress of the goal points (``solve_joint(monotone=True)``).
    """

    name: str
    module: str
    requires: tuple[str, ...]
    description: str
    qp: bool = False
    nlp: bool = False
    turn_radius: bool = False
    integer: bool = False
    warm_start: bool = False
    plugins: bool = False
    monotone: bool = False


BACKENDS: dict[str, Backend] = {
    "osqp": Backend(
        name="osqp",
        module="formulations.osqp_",
        monotone=True,
        turn_radius=True,
        requires=("osqp",),
        qp=True,
        warm_start=True,
        description="sparse QP straight into OSQP, set up once per horizon, warm re-solves",
    ),
    "casadi": Backend(
        name="casadi",
        module="formulations.casadi_",
        monotone=True,
        requires=("casadi",),
        qp=True,
        nlp=True,
        turn_radius=True,
        warm_start=True,
        description="CasADi qpsol (osqp plugin); turn radius as an IPOPT NLP started from the QP",
    ),
    "cvxpy": Backend(
        name="cvxpy",
        module="formulations.cvxpy_",
        monotone=True,
        turn_radius=True,
        requires=("cvxpy",),
        qp=True,
        warm_start=True,
        plugins=True,
        description="DPP-parameterised cvxpy problem compiled once (Clarabel or OSQP), plug-ins",
    ),
    "global": Backend(
        name="global",
        module="formulations.global_",
        requires=("osqp",),  # solver="scip": global_.SCIP_REQUIRES
        integer=True,
        plugins=True,
        monotone=True,
        description="branch and bound over every assignment (or SCIP's MIQP): certified gap",
    ),
    "banded": Backend(
        name="banded",
        module="formulations.banded",
        monotone=True,
        turn_radius=True,
        requires=("scipy",),  # its turn-radius mode: clarabel (turn_convex.qp_step)
        qp=True,
        warm_start=True,
        description="exact banded Cholesky + active set on the τ bounds and order (numba or scipy);"
        " turn radius by convex steps",
    ),
}


class BackendUnavailableError(StitchError, ImportError):
    """A known back-end whose solver package is not installed (or fails to import).

    Attributes
    ----------
    backend : str
    installed : tuple of str
        The back-ends that are available.
    """

    def __init__(self, backend: str, reason: str, installed: tuple[str, ...]):
        self.backend = backend
        self.installed = installed
        listed = ", ".join(installed) if installed else "none"
        super().__init__(
            f"back-end {backend!r} is not available ({reason}); installed back-ends: {listed}"
        )


def _package_available(package: str) -> bool:
    """True when ``package`` can be found (it is not imported)."""
    return importlib.util.find_spec(package) is not None


# Indirection so that tests can simulate a broken or missing package.
_import_module = importlib.import_module


def _missing(spec: Backend) -> list[str]:
    return [p for p in spec.requires if not _package_available(p)]


def available_backends() -> tuple[str, ...]:
    """Names of the back-ends whose packages are installed, in registry order."""
    return tuple(name for name, spec in BACKENDS.items() if not _missing(spec))


def get(name: str) -> Backend:
    """The registry entry of ``name``; an unknown name is an InputError listing the valid ones."""
    if not isinstance(name, str) or name not in BACKENDS:
        raise InputError("backend", f"unknown {name!r}; valid: {', '.join(BACKENDS)}")
    return BACKENDS[name]


# What a back-end without the capability of an argument does not do (for require's error).
_LACKS = {
    "monotone": "does not keep monotone progress",
    "turn_radius": "does not handle a turn radius",
    "plugins": "takes no plug-ins",
}


def require(spec: Backend, capability: str, asked: bool) -> None:
    """Refuse an argument the back-end cannot take (its capability flag off).

    An InputError naming ``capability`` when it is ``asked`` of a back-end without that flag;
    the message lists the back-ends that have it. ``capability`` is a flag of
    :class:`Backend` named as the argument of :func:`formulations.solve_joint` that asks for
    it: ``monotone``, ``turn_radius`` or ``plugins``.
    """
    if not asked or getattr(spec, capability):
        return
    capable = [b.name for b in BACKENDS.values() if getattr(b, capability)]
    raise InputError(
        capability,
        f"back-end {spec.name!r} {_LACKS[capability]}; use one of: {', '.join(capable)}",
    )


def load(name: str) -> ModuleType:
    """Import the back-end's module (and so its solver package) on first use."""
    spec = get(name)
    missing = _missing(spec)
    if missing:
        raise BackendUnavailableError(
            name, f"package {', '.join(missing)} not installed", available_backends()
        )
    try:
        return _import_module(spec.module)
    except ImportError as e:
        installed = tuple(b for b in available_backends() if b != name)
        raise BackendUnavailableError(name, f"import failed: {e}", installed) from e
