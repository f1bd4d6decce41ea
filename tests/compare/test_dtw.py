"""The DTW kernels (compare.dtw) against the anti-diagonal numpy loop they replaced, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from compare import dtw
from compare.lanes import choose_mode, dtw_distance, resample_polyline
from compare.synthetic import synthetic_suite
from us_core.errors import InputError
from us_core.geometry import project_polyline


def _dtw_reference(x: np.ndarray, y: np.ndarray, open_end: bool) -> float:
    """The implementation of dtw_distance before compare.dtw (kept as the slow reference)."""
    n, m = len(x), len(y)
    cost = np.hypot(x[:, None, 0] - y[None, :, 0], x[:, None, 1] - y[None, :, 1])
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for k in range(2, n + m + 1):  # cells (i, j), 1-based, with i + j = k
        i = np.arange(max(1, k - m), min(n, k - 1) + 1)
        j = k - i
        prev = np.minimum(np.minimum(acc[i - 1, j], acc[i, j - 1]), acc[i - 1, j - 1])
        acc[i, j] = cost[i - 1, j - 1] + prev
    return float(acc[n, 1:].min() if open_end else acc[n, m])


_coord = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


def _points(max_size: int) -> st.SearchStrategy[np.ndarray]:
    return st.integers(1, max_size).flatmap(lambda n: arrays(np.float64, (n, 2), elements=_coord))


def _kernels() -> list[object]:
    out: list[object] = [dtw.dtw_batch_np]
    if dtw.USE_NUMBA:
        out.append(dtw.dtw_batch)
    return out


@settings(max_examples=200, deadline=None)
@given(
    st.integers(1, 4).flatmap(
        lambda k: st.integers(1, 25).flatmap(
            lambda n: arrays(np.float64, (k, n, 2), elements=_coord)
        )
    ),
    _points(40),
    st.booleans(),
)
def test_kernels_equal_the_reference_bit_for_bit(x, y, open_end):
    want = np.array([_dtw_reference(xi, y, open_end) for xi in x])
    for kernel in _kernels():
        got = kernel(x, y, open_end)  # type: ignore[operator]
        assert got.shape == want.shape
        # 0 ulp: the same hypot, the same sums, exact minima.
        assert got.tobytes() == want.tobytes(), kernel
    assert dtw_distance(x[0], y, open_end=open_end) == want[0]


def test_the_compiled_kernel_is_used_when_numba_is_installed():
    pytest.importorskip("numba")
    if not dtw.USE_NUMBA:
        pytest.skip(reason="US_CORE_DISABLE_NUMBA is set: the numpy path is the one in use")
    assert dtw._dtw_rows_nb is not None
    x = np.random.default_rng(3).normal(size=(2, 7, 2))
    y = np.random.default_rng(4).normal(size=(9, 2))
    # A read-only, Fortran-ordered input reaches the same compiled code.
    xf = np.asfortranarray(x)
    xf.flags.writeable = False
    for open_end in (False, True):
        ref = dtw.dtw_batch_np(x, y, open_end)
        assert dtw.dtw_batch(xf, y, open_end).tobytes() == ref.tobytes()


def test_the_mode_choice_is_unchanged_on_the_built_in_suite():
    suite = synthetic_suite(0)
    for s in suite:
        assert s.modes is not None
        line = s.goal.points
        s0 = float(project_polyline(line, s.position).arcs[0])
        ref = resample_polyline(line, 1.0, start=s0)
        costs = np.array([_dtw_reference(mu, ref, True) for mu in s.modes.means])
        for kernel in _kernels():
            got = kernel(np.asarray(s.modes.means), ref, True)  # type: ignore[operator]
            assert got.tobytes() == costs.tobytes(), (s.key, kernel)
        assert choose_mode(s.modes, s.goal, start=s.position) == int(np.argmin(costs))


def test_choose_mode_refuses_non_finite_means():
    modes = np.zeros((2, 5, 2))
    modes[1, 3, 0] = np.nan
    with pytest.raises(InputError, match="modes.*finite"):
        choose_mode(modes, [[0.0, 0.0], [10.0, 0.0]])
