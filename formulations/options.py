"""Keyword options of the back-ends, checked at the boundary.

Each back-end declares its options as a mapping name → :class:`Option` (a default and a check);
:func:`parse` rejects an unknown name with an :class:`~us_core.InputError` naming it and listing
the valid ones, and checks every value. The checks are those of :mod:`us_core.validation`; this
module adds only the ones that take a parameter (a bound, a list of valid strings).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from formulations import build
from us_core import GoalPath, InputError
from us_core.validation import check_bool, check_integer, check_number, check_positive

__all__ = [
    "COMMON",
    "SMOOTHNESS_LIMIT",
    "check_smoothness",
    "OSQP_QP",
    "Option",
    "check_keys",
    "check_update",
    "integer",
    "non_negative",
    "one_of",
    "parse",
]

#: The largest smoothness weight w: past it J loses digits to the rounding of w·‖Δ²y‖² (at
#: w = 1e12 the back-ends' optima differed by 2e-5 relative, each OPTIMAL; at 1e8 by 1e-12).
SMOOTHNESS_LIMIT = 1e8


def check_smoothness(value: object, index: int | None = None) -> float:
    """W as a float in [0, :data:`SMOOTHNESS_LIMIT`]; an InputError naming ``smoothness``."""
    return check_number("smoothness", value, low=0.0, high=SMOOTHNESS_LIMIT, index=index)


@dataclass(frozen=True)
class Option:
    """A default value and a check ``check(name, value) -> value`` raising InputError."""

    default: Any
    check: Callable[[str, Any], Any]
    doc: str = ""


def integer(minimum: int) -> Callable[[str, Any], int]:
    """The check of an integer ≥ ``minimum`` (:func:`us_core.validation.check_integer`)."""
    return functools.partial(check_integer, low=minimum)


def non_negative(name: str, value: Any) -> float:
    """A finite number ≥ 0 (:func:`us_core.validation.check_number`)."""
    return check_number(name, value, low=0.0)


def one_of(*valid: str) -> Callable[[str, Any], str]:
    """One of the given strings (case-insensitive; returned as given in ``valid``)."""

    def check(name: str, value: Any) -> str:
        if isinstance(value, str):
            for v in valid:
                if value.lower() == v.lower():
                    return v
        raise InputError(name, f"unknown {value!r}; valid: {', '.join(valid)}")

    return check


#: Options of every back-end.
COMMON: dict[str, Option] = {
    "max_rounds": Option(
        50, integer(1), "cap on solve → reassign rounds (1 keeps the starting assignment)"
    ),
}


#: Options of the back-ends that solve the QP with OSQP (``osqp``, ``casadi``): its tolerances
#: and iteration cap, and the exact polish of :mod:`formulations.refine`. The defaults keep the
#: facts of CONTRACT §3 at 1e-6 relative.
OSQP_QP: dict[str, Option] = {
    "eps_abs": Option(1e-5, check_positive, "OSQP absolute tolerance"),
    "eps_rel": Option(1e-5, check_positive, "OSQP relative tolerance"),
    "max_iter": Option(4000, integer(1), "OSQP iteration cap per QP solve"),
    "refine": Option(True, check_bool, "exact active-set polish (formulations.refine)"),
}


def parse(backend: str, given: Mapping[str, Any], spec: Mapping[str, Option]) -> dict[str, Any]:
    """Defaults updated with the checked ``given`` options; unknown names are an InputError."""
    full = {**COMMON, **spec}
    out = {k: o.default for k, o in full.items()}
    for name, value in given.items():
        if name not in full:
            raise InputError(
                name,
                f"is not an option of back-end {backend!r}; valid: {', '.join(sorted(full))}",
            )
        out[name] = full[name].check(name, value)
    return out


def check_keys(name: str, given: Mapping[str, Any], valid: Sequence[str]) -> None:
    """An InputError naming ``name`` when ``given`` has keys outside ``valid`` (listed)."""
    unknown = sorted(set(given) - set(valid))
    if unknown:
        raise InputError(name, f"unknown key(s) {', '.join(unknown)}; valid: {', '.join(valid)}")


def check_update(key: str, value: Any, h: int) -> Any:
    """One input of a stateful solver's ``setup``/``update`` at horizon ``h``, checked.

    Means (H, 2) and lambdas (H,) finite (lambdas ≥ 0), covariances (H, 2, 2) finite (returned
    as their precision entries, :func:`formulations.build.precision_entries`), a GoalPath,
    integer segments (H,), smoothness ≥ 0, an anchor (2,) or None, monotone a bool. The callers
    reject unknown keys first.
    """
    if key == "means":
        a = np.asarray(value, dtype=float)
        if a.shape != (h, 2) or not np.isfinite(a).all():
            raise InputError("means", f"must be finite with shape ({h}, 2), got {a.shape}")
        return a
    if key == "covariances":
        a = np.asarray(value, dtype=float)
        if a.shape != (h, 2, 2) or not np.isfinite(a).all():
            raise InputError("covariances", f"must be finite with shape ({h}, 2, 2), got {a.shape}")
        return build.precision_entries(a)
    if key == "lambdas":
        a = np.asarray(value, dtype=float)
        if a.shape != (h,) or not np.isfinite(a).all() or (a < 0).any():
            raise InputError("lambdas", f"must be finite, >= 0, shape ({h},), got {a.shape}")
        return a
    if key == "goal":
        if not isinstance(value, GoalPath):
            raise InputError("goal", f"must be a GoalPath, got {type(value).__name__}")
        return value
    if key == "segments":
        a = np.asarray(value)
        if a.shape != (h,) or not np.issubdtype(a.dtype, np.integer):
            raise InputError("segments", f"must be integers with shape ({h},), got {a.shape}")
        return a.astype(np.int64)
    if key == "smoothness":
        return check_smoothness(value)
    if key == "anchor":
        if value is None:
            return None
        a = np.asarray(value, dtype=float)
        if a.shape != (2,) or not np.isfinite(a).all():
            raise InputError("anchor", f"must be a finite point (2,) or None, got {a.shape}")
        return a
    if key == "monotone":
        return check_bool("monotone", value)
    raise InputError("update", f"unknown key {key!r}")
