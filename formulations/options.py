"""Keyword options of the back-ends, checked at the boundary.

Each back-end declares its options as a mapping name → :class:`Option` (a default and a check);
:func:`parse` rejects an unknown name with an :class:`~us_core.InputError` naming it and listing
the valid ones, and checks every value. The checks are those of :mod:`us_core.validation`; this
module adds only the ones that take a parameter (a bound, a list of valid strings).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from us_core import InputError
from us_core.validation import check_bool, check_integer, check_number, check_positive

__all__ = ["COMMON", "OSQP_QP", "Option", "integer", "non_negative", "one_of", "parse"]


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
