"""Checks of scalar and sequence arguments, shared by every package of the library.

Each check returns the value in its canonical type or raises :class:`~us_core.errors.InputError`
naming the argument, the value received and what is valid. Array inputs (trajectories, paths,
polygons) are checked where they are built, in :mod:`us_core.inputs`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from us_core.errors import InputError

__all__ = [
    "check_bool",
    "check_integer",
    "check_number",
    "check_numbers",
    "check_positive",
    "check_window_degree",
]


def _range(low: float | None, high: float | None, strict: bool) -> str:
    parts = []
    if low is not None:
        parts.append(f"{'>' if strict else '>='} {low}")
    if high is not None:
        parts.append(f"<= {high}")
    return (" " + " and ".join(parts)) if parts else ""


def check_number(
    name: str,
    value: object,
    *,
    low: float | None = None,
    high: float | None = None,
    strict: bool = False,
    index: int | None = None,
) -> float:
    """``value`` as a finite float in ``[low, high]`` (``low`` excluded when ``strict``).

    Raises
    ------
    InputError
        Naming ``name`` (and ``index``), for a non-number (bools included), NaN, inf or a value
        out of range.

    Examples
    --------
    >>> check_number("dt", 0.1, low=0.0, strict=True)
    0.1
    >>> check_number("dt", 0, low=0.0, strict=True)
    Traceback (most recent call last):
    ...
    us_core.errors.InputError: dt: must be > 0.0, got 0
    """
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise InputError(name, f"must be a number, got {value!r}", index)
    v = float(value)
    if not math.isfinite(v):
        raise InputError(name, f"must be finite, got {value!r}", index)
    if (low is not None and (v <= low if strict else v < low)) or (high is not None and v > high):
        raise InputError(name, f"must be{_range(low, high, strict)}, got {value!r}", index)
    return v


def check_positive(name: str, value: object) -> float:
    """``value`` as a finite float > 0."""
    return check_number(name, value, low=0.0, strict=True)


def check_integer(
    name: str, value: object, *, low: int | None = None, index: int | None = None
) -> int:
    """``value`` as an int (numpy integers included, bools and floats not), ``>= low``."""
    if (
        isinstance(value, bool)
        or not isinstance(value, int | np.integer)
        or (low is not None and value < low)
    ):
        bound = "" if low is None else f" >= {low}"
        raise InputError(name, f"must be an integer{bound}, got {value!r}", index)
    return int(value)


def check_bool(name: str, value: object) -> bool:
    """``value`` as a bool; only True, False and numpy bools are accepted."""
    if not isinstance(value, bool | np.bool_):
        raise InputError(name, f"must be True or False, got {value!r}")
    return bool(value)


def check_numbers(
    name: str,
    values: Iterable[Any],
    *,
    low: float | None = None,
    strict: bool = False,
    allow_empty: bool = False,
) -> tuple[float, ...]:
    """Each entry of ``values`` checked by :func:`check_number` (the error names its index)."""
    if isinstance(values, str) or not isinstance(values, Iterable):
        raise InputError(name, f"must be a sequence of numbers, got {values!r}")
    out = tuple(
        check_number(name, v, low=low, strict=strict, index=i) for i, v in enumerate(values)
    )
    if not out and not allow_empty:
        raise InputError(name, "must not be empty")
    return out


def check_window_degree(
    name: str, value: object, *, degrees: tuple[int, ...] = (1, 2)
) -> tuple[float, int]:
    """``value`` as a ``(window, degree)`` pair of a local polynomial fit.

    The window [s] is checked by :func:`check_number` (> 0) and the degree by
    :func:`check_integer`, one of ``degrees``; the errors name ``name`` with the index of the
    entry (0 the window, 1 the degree).

    Examples
    --------
    >>> check_window_degree("speed_fit", (1, 2))
    (1.0, 2)
    >>> check_window_degree("speed_fit", (1.0, 3))
    Traceback (most recent call last):
    ...
    us_core.errors.InputError: speed_fit[1]: must be 1 or 2, got 3
    """
    pair: Any = value
    try:
        window, degree = pair
    except (TypeError, ValueError):
        raise InputError(name, f"must be (window [s], degree), got {value!r}") from None
    w = check_number(name, window, low=0.0, strict=True, index=0)
    d = check_integer(name, degree, index=1)
    if d not in degrees:
        raise InputError(name, f"must be {' or '.join(map(str, degrees))}, got {degree!r}", 1)
    return w, d
