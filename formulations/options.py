"""Keyword options of the back-ends, checked at the boundary.

Each back-end declares its options as a mapping name → :class:`Option` (a default and a check);
:func:`parse` rejects an unknown name with an :class:`~us_core.InputError` naming it and listing
the valid ones, and checks every value.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from us_core import InputError

__all__ = ["COMMON", "Option", "boolean", "integer", "one_of", "parse", "positive"]


@dataclass(frozen=True)
class Option:
    """A default value and a check ``check(name, value) -> value`` raising InputError."""

    default: Any
    check: Callable[[str, Any], Any]
    doc: str = ""


def positive(name: str, value: Any) -> float:
    """A finite number > 0."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise InputError(name, f"must be a number > 0, got {value!r}")
    if not math.isfinite(value) or value <= 0:
        raise InputError(name, f"must be finite and > 0, got {value!r}")
    return float(value)


def integer(minimum: int) -> Callable[[str, Any], int]:
    """An integer ≥ ``minimum``."""

    def check(name: str, value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
            raise InputError(name, f"must be an integer >= {minimum}, got {value!r}")
        return int(value)

    return check


def boolean(name: str, value: Any) -> bool:
    """True or False."""
    if not isinstance(value, bool | np.bool_):
        raise InputError(name, f"must be True or False, got {value!r}")
    return bool(value)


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
