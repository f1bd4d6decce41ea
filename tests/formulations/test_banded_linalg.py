"""The banded kernels' linear algebra and projection against dense numpy and us_core (numba).

A factor kept across solves, or recomputed from a column on, is the new factor bit for bit; the
solves and P·x agree with dense numpy to rounding and with each other exactly; the loop's
projection is us_core's.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from benchmarks.scenes import KINDS, make_scene
from formulations import banded, banded_compiled
from formulations.problem import prepare
from tests.tolerances import TOL
from us_core.geometry import project_indices

pytestmark = pytest.mark.skipif(
    banded.kernel_in_use() != "numba", reason="the compiled kernels need numba"
)


def _kernels() -> tuple[Any, Any, Any]:
    from formulations import _banded_linalg_numba as la
    from formulations import _banded_loop_numba as lp
    from formulations import _banded_numba as nb

    return la, nb, lp


def _band(seed: int, w: float = 1.0, anchored: bool = True) -> tuple[Any, Any, Any]:
    """P, q of a benchmark scene's QP at its start assignment (ab storage) and P dense."""
    _, nb, _ = _kernels()
    sc = make_scene(KINDS[seed % 4], 100 + seed, 60, 90)
    p = prepare(sc.trajectory, sc.goal, smoothness=w, anchor=sc.anchor if anchored else None)
    means, prec, lam, anchor, has_anchor, origin, _, _, seg0, _, _ = banded_compiled.loop_inputs(p)
    p01 = 0.5 * (prec[:, 0, 1] + prec[:, 1, 0])
    starts = p.goal.starts[seg0] - origin
    ab, q, _ = nb.assemble(
        means, prec[:, 0, 0].copy(), p01, prec[:, 1, 1].copy(), lam, starts,
        p.goal.vectors[seg0].copy(), w, anchor, has_anchor,
    )  # fmt: skip
    n = ab.shape[1]
    dense = np.zeros((n, n))
    for j in range(n):
        for o in range(7):
            i = j - 6 + o
            if i >= 0:
                dense[i, j] = dense[j, i] = ab[o, j]
    return ab, q, dense


def _fixed(rng: np.random.Generator, n: int, share: float) -> np.ndarray:
    fixed = np.zeros(n, dtype=bool)
    fixed[2::3] = rng.random(n // 3) < share  # τ's at a bound
    return fixed


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("w", [0.0, 1.0])
def test_a_kept_factor_is_the_new_factor_bit_for_bit(seed: int, w: float) -> None:
    la, _, _ = _kernels()
    rng = np.random.default_rng(seed)
    ab, _, _ = _band(seed, w)
    n = ab.shape[1]
    kept = la.factor_state(n)
    for _ in range(6):
        # A new P from some column on (τ_t rescaled: P stays positive definite), or the same P.
        other = ab.copy()
        if rng.random() < 0.5:
            j, c = 3 * int(rng.integers(n // 3)) + 2, 1.0 + rng.random()
            other[4:6, j] *= c
            other[6, j] *= c * c
        fixed = _fixed(rng, n, rng.random())
        la.keep(other, kept)
        assert la.refactor(other, fixed, kept)
        ub, inv = np.empty((n, 7)), np.empty(n)
        assert la.factor(other, fixed, ub, inv)
        assert np.array_equal(kept[0], ub) and np.array_equal(kept[1], inv)
        assert kept[4][0] == n


@pytest.mark.parametrize("seed", range(4))
def test_solves_and_products_against_dense_numpy(seed: int) -> None:
    la, _, _ = _kernels()
    rng = np.random.default_rng(seed)
    ab, q, dense = _band(seed)
    n = ab.shape[1]
    x = rng.standard_normal(n)
    out = np.empty(n)
    la.matvec(ab, x, out)
    assert np.allclose(out, dense @ x, rtol=TOL["rounding"], atol=TOL["rounding"])
    fixed = _fixed(rng, n, 0.4)
    ub, inv = np.empty((n, 7)), np.empty(n)
    assert la.factor(ab, fixed, ub, inv)
    # Two sets of fixed values (0 and 1 at the bounds): the fixed-set solve is the minimiser
    # of ½xᵀPx + qᵀx with those entries pinned, i.e. the free rows of P x + q vanish.
    values = [np.where(rng.random(n) < 0.5, 0.0, 1.0) for _ in range(2)]
    xs = [np.empty(n), np.empty(n)]
    tmp = np.empty(n)
    assert la.solve_fixed2(ab, ub, inv, q, fixed, values[0], xs[0], values[1], xs[1], tmp)
    for v, xv in zip(values, xs, strict=True):
        alone = np.empty(n)
        assert la.solve_fixed(ab, ub, inv, q, fixed, v, alone, tmp)
        assert np.array_equal(alone, xv)
        assert np.array_equal(xv[fixed], v[fixed])
        free = ~fixed
        gradient = dense @ xv + q
        assert np.abs(gradient[free]).max() <= TOL["closed_form"] * np.abs(q).max()
    # The two-right-hand-side solve is the one-sided solve of each.
    b, c = rng.standard_normal(n), rng.standard_normal(n)
    b1, c1 = b.copy(), c.copy()
    la.trisolve(ub, inv, b1)
    la.trisolve(ub, inv, c1)
    la.trisolve2(ub, inv, b, c)
    assert np.array_equal(b, b1) and np.array_equal(c, c1)


@pytest.mark.parametrize("seed", range(8))
def test_the_loops_projection_is_us_cores(seed: int) -> None:
    _, _, lp = _kernels()
    rng = np.random.default_rng(seed)
    sc = make_scene(KINDS[seed % 4], 200 + seed, 60, 90)
    goal = sc.goal
    rows = [a[0] for a in goal.packed.kernel_arrays[:5]]
    k = goal.num_segments
    box = lp.boxes(*rows[:4], k)
    # Points near the path, some on its vertices (ties between two segments).
    points = goal.points[rng.integers(len(goal.points), size=60)] + rng.normal(0.0, 3.0, (60, 2))
    points[::7] = goal.points[rng.integers(len(goal.points), size=len(points[::7]))]
    seg, taus = np.empty(60, dtype=np.int64), np.empty(60)
    lp.project(points, np.zeros(2), *rows, k, box, seg, taus, np.empty(k), np.empty(k))
    ref_seg, ref_tau = project_indices(goal, points)
    assert np.array_equal(seg, ref_seg)
    assert np.allclose(taus, ref_tau, rtol=0.0, atol=TOL["closed_form"])
