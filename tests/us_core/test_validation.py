"""The scalar checks of us_core.validation: canonical values back, errors that name the argument."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from us_core import InputError
from us_core.validation import (
    check_bool,
    check_integer,
    check_number,
    check_numbers,
    check_positive,
    check_window_degree,
)


def test_accepted_values_come_back_in_their_canonical_type() -> None:
    assert check_number("x", np.float32(0.5)) == 0.5 and type(check_number("x", 2)) is float
    assert check_number("x", 1.0, low=1.0) == 1.0  # low is included unless strict
    assert check_positive("x", np.int64(3)) == 3.0
    assert check_integer("n", np.int32(4), low=4) == 4 and type(check_integer("n", 4)) is int
    assert check_bool("b", np.bool_(True)) is True
    assert check_numbers("xs", [1, 2.5]) == (1.0, 2.5)
    assert check_numbers("xs", [], allow_empty=True) == ()
    assert check_window_degree("fit", [0.5, np.int64(1)]) == (0.5, 1)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: check_number("dt", True), "dt: must be a number, got True"),
        (lambda: check_number("dt", "1"), "dt: must be a number"),
        (lambda: check_number("dt", math.nan), "dt: must be finite"),
        (lambda: check_number("dt", 0.0, low=0.0, strict=True), "dt: must be > 0.0, got 0.0"),
        (lambda: check_number("a", 2.0, high=1.0), "a: must be <= 1.0"),
        (lambda: check_number("a", 1.0, index=3, low=2.0), r"a\[3\]: must be >= 2.0"),
        (lambda: check_positive("width", -1), "width: must be > 0.0, got -1"),
        (lambda: check_integer("n", 2.0), "n: must be an integer, got 2.0"),
        (lambda: check_integer("n", False), "n: must be an integer, got False"),
        (lambda: check_integer("n", 0, low=1), "n: must be an integer >= 1, got 0"),
        (lambda: check_integer("n", 0, low=1, index=2), r"n\[2\]: must be an integer >= 1"),
        (lambda: check_bool("b", 1), "b: must be True or False, got 1"),
        (lambda: check_numbers("xs", "12"), "xs: must be a sequence of numbers"),
        (lambda: check_numbers("xs", [1.0, math.inf]), r"xs\[1\]: must be finite"),
        (lambda: check_numbers("xs", []), "xs: must not be empty"),
        (lambda: check_window_degree("fit", 1.0), r"fit: must be \(window \[s\], degree\)"),
        (lambda: check_window_degree("fit", (1.0, 2, 3)), r"fit: must be \(window"),
        (lambda: check_window_degree("fit", (0.0, 1)), r"fit\[0\]: must be > 0.0"),
        (lambda: check_window_degree("fit", (1.0, 1.0)), r"fit\[1\]: must be an integer"),
        (lambda: check_window_degree("fit", (1.0, 3)), r"fit\[1\]: must be 1 or 2, got 3"),
        (lambda: check_window_degree("fit", (1.0, 1), degrees=(2,)), r"fit\[1\]: must be 2"),
    ],
)
def test_rejections_name_the_argument(call: Callable[[], object], match: str) -> None:
    with pytest.raises(InputError, match=match):
        call()
