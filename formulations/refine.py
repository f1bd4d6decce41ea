"""Exact polishing of a QP solution: a primal-dual active set on the τ bounds.

First-order solvers (OSQP's ADMM) stop at a tolerance; the facts of CONTRACT §3 want J to
1e-6 relative, which on the smoothed problem (its second differences make P ill-conditioned)
takes ADMM many iterations. OSQP's own polishing is judged by its residuals and prints a line
whenever no bound is active. The only inequalities of the joint QP are 0 ≤ τ_t ≤ 1, so once a
solver has (nearly) found the active set, the optimum is one linear solve away: fix the active
τ's at their bounds, solve the KKT system of the rest, check the signs. A primal-dual
active-set step (Hintermüller, Ito & Kunisch 2002) repairs a slightly wrong guess in a few
iterations, and the primal active-set method (Nocedal & Wright, Alg. 16.3) takes over if those
steps cycle; :meth:`BandedKKT.refine` reports failure rather than guess.

The variables are reordered per waypoint (y_tx, y_ty, τ_t), which makes P banded (bandwidth 6
with smoothness); the system is solved with LAPACK's banded Cholesky, whose factor is kept
for a re-solve with the same P and active set.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.sparse
from numpy.typing import NDArray

from formulations import build

__all__ = ["BandedKKT", "KKTLayout", "Refined", "banded_kkt", "layout"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# Bandwidth of P in the per-waypoint order: smoothness couples y_t and y_{t±2} (3·2 apart).
_BAND = 6
# KKT test: bound violation of free τ, and wrong-signed multipliers relative to the data.
_KKT_TOL = 1e-10
# A τ whose diagonal of P is below this (λ_t = 0) does not enter J and is kept where it is.
_INERT = 1e-300


_PBTRF: Any = scipy.linalg.lapack.get_lapack_funcs("pbtrf", (np.zeros(1),))
_PBTRS: Any = scipy.linalg.lapack.get_lapack_funcs("pbtrs", (np.zeros(1),))


@dataclass(frozen=True, eq=False)
class Refined:
    """Outcome of :meth:`BandedKKT.refine`: x (original order) and whether KKT holds."""

    x: FloatArray
    ok: bool
    iterations: int
    kkt: float


def _read_only(*arrays: NDArray[Any]) -> None:
    for a in arrays:
        a.setflags(write=False)


@dataclass(frozen=True, eq=False)
class KKTLayout:
    """Where the entries of P go in the banded and CSR forms, for one sparsity pattern.

    Index arrays only, all read-only: one layout is shared by every :class:`BandedKKT` of a
    horizon (and so by every thread), while the buffers a solve writes belong to the object.

    Attributes
    ----------
    n, h : int
        Number of variables 3H and H.
    pos : (n,)
        Banded position (per-waypoint order y_tx, y_ty, τ_t) of each original variable.
    flat : (nnz,)
        Flat position in solveh_banded's upper form of each entry of the pattern.
    tau_b : (H,)
        Banded positions of τ_1..τ_H.
    col, row : (n, BAND + 1), (n, BAND)
        Flat positions of the entries in column / row v of the banded matrix (−1: none).
    take, indices, indptr
        P (both triangles) as CSR in the banded order: ``data[take]`` are its values.
    """

    n: int
    h: int
    pos: IntArray
    flat: IntArray
    tau_b: IntArray
    col: IntArray
    row: IntArray
    take: IntArray
    indices: NDArray[np.int32 | np.int64]
    indptr: NDArray[np.int32 | np.int64]

    @classmethod
    def of(cls, pattern: build.Pattern) -> KKTLayout:
        """The layout of ``pattern``; a ValueError if P is not banded in the per-waypoint order."""
        n = pattern.n
        h = n // 3
        pos = np.empty(n, dtype=np.int64)
        pos[build.y_index(h).ravel()] = (3 * np.arange(h)[:, None] + np.arange(2)).ravel()
        pos[build.tau_index(h)] = 3 * np.arange(h) + 2
        rows = pattern.indices
        cols = np.repeat(np.arange(n), np.diff(pattern.indptr))
        i, j = pos[rows], pos[cols]
        lo, hi = np.minimum(i, j), np.maximum(i, j)
        if (hi - lo).max(initial=0) > _BAND:
            raise ValueError("P is not banded in the per-waypoint order")
        # solveh_banded's upper form: ab[BAND + i - j, j] = a[i, j] for i <= j.
        flat = (_BAND + lo - hi) * n + hi
        offs = np.arange(_BAND + 1)
        col = (_BAND - offs)[None, :] * n + np.arange(n)[:, None]  # a[v-o, v]
        row_j = np.arange(n)[:, None] + offs[None, 1:]  # a[v, v+o]
        row = np.where(row_j < n, (_BAND - offs[None, 1:]) * n + row_j, -1)
        # The CSR of both triangles, built on markers 1..nnz to find where each entry goes.
        marker = np.arange(1.0, rows.size + 1.0)
        off = i != j
        full = scipy.sparse.csr_matrix(
            (
                np.concatenate((marker, marker[off])),
                (np.concatenate((i, j[off])), np.concatenate((j, i[off]))),
            ),
            shape=(n, n),
        )
        full.sort_indices()
        take = (full.data - 1.0).astype(np.int64)
        indices, indptr = full.indices.copy(), full.indptr.copy()
        tau_b = pos[build.tau_index(h)]
        _read_only(pos, flat, tau_b, col, row, take, indices, indptr)
        return cls(n, h, pos, flat, tau_b, col, row, take, indices, indptr)


@functools.lru_cache(maxsize=16)
def layout(horizon: int) -> KKTLayout:
    """The :class:`KKTLayout` of :func:`formulations.build.pattern` for a horizon (cached)."""
    return KKTLayout.of(build.pattern(horizon))


class BandedKKT:
    """Banded solves of the joint QP's KKT system for one sparsity pattern.

    The object keeps the values of P for its products and the last banded factor: it belongs
    to one solver and one thread (two threads must not share one; :func:`banded_kkt` gives each
    caller its own, on the shared read-only :class:`KKTLayout`).

    Parameters
    ----------
    pattern : build.Pattern or KKTLayout
        The CSC pattern of P (upper triangle), in the order of :mod:`formulations.build`, or
        its layout.
    """

    def __init__(self, pattern: build.Pattern | KKTLayout):
        lay = pattern if isinstance(pattern, KKTLayout) else KKTLayout.of(pattern)
        self.layout = lay
        self.n = lay.n
        self.h = lay.h
        self.pos = lay.pos
        self.flat = lay.flat
        self.tau_b = lay.tau_b
        self._csr = scipy.sparse.csr_matrix(
            (np.zeros(lay.take.size), lay.indices, lay.indptr), shape=(lay.n, lay.n)
        )
        self._factor: tuple[FloatArray, IntArray, FloatArray] | None = None

    def banded(self, data: FloatArray) -> FloatArray:
        """P in solveh_banded's upper form, per-waypoint order."""
        ab = np.zeros((_BAND + 1, self.n))
        ab.reshape(-1)[self.flat] = data
        return ab

    def load(self, data: FloatArray) -> None:
        """Take P's data for the products :meth:`matvec`."""
        self._csr.data = data[self.layout.take]

    def matvec(self, x: FloatArray) -> FloatArray:
        """P x in the banded order, P as last given to :meth:`load`."""
        return np.asarray(self._csr @ x)

    def gradient_original(self, data: FloatArray, q: FloatArray, x: FloatArray) -> FloatArray:
        """P x + q with x, q and the result in the original order of :mod:`build`."""
        self.load(data)
        xb = np.empty(self.n)
        xb[self.pos] = x
        qb = np.empty(self.n)
        qb[self.pos] = q
        return (self.matvec(xb) + qb)[self.pos]

    def refine(
        self,
        data: FloatArray,
        q: FloatArray,
        x0: FloatArray,
        *,
        duals: FloatArray | None = None,
        max_iter: int = 10,
    ) -> Refined:
        """Exact minimiser of ½xᵀPx + qᵀx subject to 0 ≤ τ ≤ 1, from the guess ``x0``.

        Parameters
        ----------
        data : (nnz,)
            P's CSC data (upper triangle, the pattern's order).
        q, x0 : (n,)
            Linear part and a solver's solution, original order.
        duals : (H,), optional
            The solver's multipliers of the τ bounds (OSQP's y: > 0 at an upper bound, < 0 at
            a lower one, i.e. −∂J/∂τ); they seed the active sets instead of the gradient at x0.
        max_iter : int
            Primal-dual active-set steps before the primal active-set fallback.
        """
        pos = self.pos
        tb = self.tau_b
        ab0 = self.banded(data)
        self.load(data)
        qb = np.empty(self.n)
        qb[pos] = q
        xb = np.empty(self.n)
        xb[pos] = x0
        tau = np.clip(xb[tb], 0.0, 1.0)
        inert = ab0[_BAND, tb] <= _INERT
        if duals is not None and duals.shape == tau.shape and np.isfinite(duals).all():
            lam = np.where(inert, 0.0, duals)
        else:
            grad = (self.matvec(xb) + qb)[tb]
            lam = np.where((tau <= 1e-6) & (grad > 0), -grad, 0.0)
            lam = np.where((tau >= 1 - 1e-6) & (grad < 0), -grad, lam)
            lam[inert] = 0.0
        scale = max(1.0, float(np.abs(qb).max()), float(np.abs(data).max(initial=0.0)))
        kkt = np.inf
        for it in range(1, max_iter + 1):
            # Active sets: τ + λ beyond a bound fixes τ there (λ = −∂J/∂τ, 0 when free).
            upper = (tau + lam > 1.0) & ~inert
            lower = (tau + lam < 0.0) & ~inert
            fixed = upper | lower | inert
            value = np.where(upper, 1.0, np.where(inert, tau, 0.0))
            xb = self._solve_fixed(ab0, qb, tb[fixed], value[fixed])
            tau = xb[tb]
            grad = (self.matvec(xb) + qb)[tb]
            lam = np.where(fixed & ~inert, -grad, 0.0)
            # KKT: free τ inside [0, 1]; λ ≥ 0 at upper bounds, ≤ 0 at lower ones.
            outside = np.where(fixed, 0.0, np.maximum(-tau, tau - 1.0))
            wrong = np.where(upper, -lam, np.where(lower, lam, 0.0)) / scale
            kkt = max(float(outside.max(initial=0.0)), float(wrong.max(initial=0.0)))
            if kkt <= _KKT_TOL:
                xb[tb] = np.clip(tau, 0.0, 1.0)
                return Refined(xb[pos], True, it, kkt)
        # The primal-dual steps cycled: fall back to the primal active-set method from the
        # guess clipped into the bounds, which cannot cycle on this strictly convex QP.
        start = np.empty(self.n)
        start[pos] = x0
        xb, ok, extra, kkt = self._primal(ab0, qb, start, inert, scale, 8 * self.h)
        return Refined(xb[pos], ok, max_iter + extra, kkt)

    def _primal(
        self,
        ab0: FloatArray,
        qb: FloatArray,
        xb: FloatArray,
        inert: NDArray[np.bool_],
        scale: float,
        max_iter: int,
    ) -> tuple[FloatArray, bool, int, float]:
        """Primal active-set method (Nocedal & Wright, Alg. 16.3) on the τ bounds."""
        tb = self.tau_b
        x = xb.copy()
        tau = np.clip(x[tb], 0.0, 1.0)
        x[tb] = tau
        at_lo = (tau <= 1e-12) & ~inert
        at_up = (tau >= 1.0 - 1e-12) & ~inert & ~at_lo
        kkt = np.inf
        for it in range(1, max_iter + 1):
            fixed = at_lo | at_up | inert
            target = self._solve_fixed(ab0, qb, tb[fixed], tau[fixed])
            t_new = target[tb]
            step = t_new - tau
            # Largest step toward the target that keeps every free τ in [0, 1].
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(
                    ~fixed & (step < 0),
                    -tau / step,
                    np.where(~fixed & (step > 0), (1 - tau) / step, np.inf),
                )
            k = int(np.argmin(ratio))
            alpha = min(1.0, float(ratio[k]))
            x = x + alpha * (target - x)
            tau = x[tb]
            if alpha < 1.0:
                # A bound blocks the step: add it to the working set.
                if step[k] < 0:
                    at_lo[k], tau[k] = True, 0.0
                else:
                    at_up[k], tau[k] = True, 1.0
                x[tb] = tau
                continue
            grad = (self.matvec(x) + qb)[tb]
            # At a lower bound the gradient must be ≥ 0, at an upper bound ≤ 0.
            wrong = np.where(at_lo, -grad, 0.0) + np.where(at_up, grad, 0.0)
            kkt = float(np.maximum(wrong, 0.0).max(initial=0.0)) / scale
            if kkt <= _KKT_TOL:
                x[tb] = np.clip(tau, 0.0, 1.0)
                return x, True, it, kkt
            j = int(np.argmax(wrong))
            at_lo[j] = at_up[j] = False
        return x, False, max_iter, kkt

    def _solve_fixed(
        self, ab0: FloatArray, qb: FloatArray, fixed: IntArray, value: FloatArray
    ) -> FloatArray:
        """Minimise with the banded variables ``fixed`` held at ``value``, the rest free.

        The banded Cholesky factor of the last (P, fixed set) is kept: a re-solve after a
        change of means only, with the same active set, is two triangular solves.
        """
        xfix = np.zeros(self.n)
        xfix[fixed] = value
        rhs = -(self.matvec(xfix) + qb)  # moves the fixed columns to the right
        rhs[fixed] = value
        cached = self._factor
        if (
            cached is not None
            and np.array_equal(cached[0], ab0)
            and np.array_equal(cached[1], fixed)
        ):
            factor = cached[2]
        else:
            ab = ab0.copy()
            if fixed.size:
                flat = ab.reshape(-1)
                flat[self.layout.col[fixed].ravel()] = 0.0
                rpos = self.layout.row[fixed].ravel()
                flat[rpos[rpos >= 0]] = 0.0
                ab[_BAND, fixed] = 1.0  # identity rows for the fixed variables
            factor, info = _PBTRF(ab, lower=0)
            if info != 0:
                self._factor = None
                return np.full(self.n, np.nan)  # not positive definite
            self._factor = (ab0.copy(), fixed.copy(), factor)
        x, info = _PBTRS(factor, rhs, lower=0)
        return np.asarray(x) if info == 0 else np.full(self.n, np.nan)


def banded_kkt(horizon: int) -> BandedKKT:
    """A new :class:`BandedKKT` for a horizon, on the cached layout of its pattern."""
    return BandedKKT(layout(horizon))
