"""Exact solves of the joint QP with the assignment fixed: banded KKT systems and active sets.

First-order solvers (OSQP's ADMM) stop at a tolerance; the facts of CONTRACT §3 want J to
1e-6 relative, which on the smoothed problem (its second differences make P ill-conditioned)
takes ADMM many iterations. OSQP's own polishing is judged by its residuals and prints a line
whenever no bound is active. The only inequalities of the joint QP are bounds on τ, so once the
active set is known the optimum is one linear solve away: fix the active τ's at their bounds,
solve the KKT system of the rest, check the signs. :meth:`BandedKKT.refine` finds the active
set from a guess and reports failure rather than guess:

- with multipliers to seed it (a solver's duals, or the last solve's), primal-dual active-set
  steps (Hintermüller, Ito & Kunisch 2002): the first solves with the active set they name, so
  a right guess costs one solve;
- otherwise, or when those steps cycle (they do on long runs of goal points at vertices, where
  whole blocks flip between the bounds), projected Newton (Bertsekas 1982): the ε-binding bounds
  fixed, a Newton step on the rest, a backtracking search along the projection arc; each step
  first tries the binding set exactly on its bounds and stops when that point satisfies KKT,
  so the answer is exact to rounding, and the iterates stay feasible.

General bounds and order (monotone progress, CONTRACT §3): ``refine`` also takes per-τ bounds
lo_t ≤ τ_t ≤ hi_t (the anchor's bound) and order pairs τ_s ≤ τ_u (two goal points on one
segment). With pairs, the primal active-set method (Nocedal & Wright, Alg. 16.3) from the guess
made feasible takes the pairs in its working set as equalities, solved by the range-space
method: with the banded factor of P (fixed variables as identity rows), Z = P⁻¹Cᵀ for the m
active pairs C (m more banded solves) and the dense m×m Schur complement CZ, so the band is
never widened. The working set is kept linearly independent (bounds and pairs form a forest on
the τ's and a ground node), and the result carries it (:class:`Working`) to warm-start the next
solve with the same constraints.

The variables are reordered per waypoint (y_tx, y_ty, τ_t), which makes P banded (bandwidth 6
with smoothness); the system is solved with LAPACK's banded Cholesky, whose factor is kept
for a re-solve with the same P and active set.

Under monotone progress the inequalities of :class:`formulations.build.Order` (the order rows
τ_t ≤ τ_{t+1} on one segment and the anchor's bound) are the same computation:
:meth:`BandedKKT.refine_ordered` turns them into bounds and pairs for :meth:`BandedKKT.refine`
(the polish of the ``osqp`` and ``casadi`` back-ends; ``banded`` builds its pairs itself).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.sparse
import scipy.sparse.linalg
from numpy.typing import NDArray

from formulations import build

__all__ = ["BandedKKT", "KKTLayout", "Refined", "Working", "banded_kkt", "layout"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# Bandwidth of P in the per-waypoint order: smoothness couples y_t and y_{t±2} (3·2 apart).
_BAND = 6
# KKT test: bound violation of free τ, and wrong-signed multipliers relative to the data.
_KKT_TOL = 1e-10
# A τ whose diagonal of P is below this (λ_t = 0) does not enter J and is kept where it is.
_INERT = 1e-300
# A τ this close to a bound (or two τ's of a pair this close) counts as on it in a working set.
_ON = 1e-12
# Projected Newton: the largest ε of the binding set [τ units], the Armijo fraction and the
# smallest step of the backtracking search.
_BINDING = 1e-2
_ARMIJO = 1e-4
_MIN_STEP = 1e-12


_PBTRF: Any = scipy.linalg.lapack.get_lapack_funcs("pbtrf", (np.zeros(1),))
_PBTRS: Any = scipy.linalg.lapack.get_lapack_funcs("pbtrs", (np.zeros(1),))


@dataclass(frozen=True, eq=False)
class Working:
    """A working set of the τ constraints: which bounds and order pairs hold as equalities.

    Attributes
    ----------
    lower, upper : (H,) bool
        τ_t at its lower / upper bound.
    pairs : (m,) bool
        Order pair i (τ_s ≤ τ_u) active.
    """

    lower: NDArray[np.bool_]
    upper: NDArray[np.bool_]
    pairs: NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class Refined:
    """Outcome of :meth:`BandedKKT.refine`: x (original order) and whether KKT holds.

    ``duals`` are the multipliers of the τ bounds in OSQP's sign (−∂J/∂τ net of the pairs:
    > 0 at an upper bound, < 0 at a lower one, 0 when free), ``working`` the final working set;
    both seed a re-solve with the same constraints. ``error`` is non-empty when a
    factorisation failed (x is then the guess, not a solve). ``gradient`` is P x + q at the
    returned x (original order) when the solve computed it there (None: not kept), the floats
    of :meth:`BandedKKT.gradient_original`.
    """

    x: FloatArray
    ok: bool
    iterations: int
    kkt: float
    duals: FloatArray | None = None
    working: Working | None = None
    error: str = ""
    gradient: FloatArray | None = None


@dataclass(frozen=True, eq=False)
class _Box:
    """One :meth:`BandedKKT.refine` call's data in the banded order.

    P's band, q, the τ's that do not enter J, the scale of the KKT test, the iteration cap and
    the τ bounds.
    """

    ab0: FloatArray
    qb: FloatArray
    inert: NDArray[np.bool_]
    scale: float
    cap: int
    lo: FloatArray
    hi: FloatArray

    def fields(self) -> tuple[Any, ...]:
        """(ab0, qb, inert, scale, cap, lo, hi)."""
        return self.ab0, self.qb, self.inert, self.scale, self.cap, self.lo, self.hi


#: The primal method's outcome: x (banded order), ok, iterations, kkt, duals, working, error.
_Primal = tuple[FloatArray, bool, int, float, FloatArray, Working, str]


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
    cross : (n, 2 BAND + 1)
        Both, ``row``'s −1 replaced by the flat position (BAND + 1)·n one past the band (a
        scratch entry of the buffer a factorisation zeroes them in).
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
    cross: IntArray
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
        cross = np.concatenate((col, np.where(row >= 0, row, (_BAND + 1) * n)), axis=1)
        _read_only(pos, flat, tau_b, col, row, cross, take, indices, indptr)
        return cls(n, h, pos, flat, tau_b, col, row, cross, take, indices, indptr)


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
        self._csr = build.CsrProduct(lay.indices, lay.indptr, lay.n)
        self._factor: tuple[FloatArray, IntArray, FloatArray] | None = None
        # P x + q (banded order) at the x (banded, by identity) that the last solve returned.
        self._gradient: tuple[FloatArray, FloatArray] | None = None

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
        return self._csr.matvec(x)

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
        lower: FloatArray | None = None,
        upper: FloatArray | None = None,
        pairs: IntArray | None = None,
        working: Working | None = None,
        primal_iter: int | None = None,
    ) -> Refined:
        """Exact minimiser of ½xᵀPx + qᵀx subject to lo ≤ τ ≤ hi (and pairs), from ``x0``.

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
        lower, upper : (H,), optional
            Bounds of τ (default 0 and 1), lower ≤ upper; a τ with equal bounds is fixed.
        pairs : (m, 2) int, optional
            Order constraints τ_s ≤ τ_u, one row (s, u) each, between τ's that enter J.
        working : Working, optional
            A working set of an earlier solve with the same constraints (``Refined.working``):
            with pairs, the primal method starts from it at x0 when it holds there.
        primal_iter : int, optional
            Cap on the primal method's iterations (default 8H).
        """
        pos = self.pos
        tb = self.tau_b
        h = self.h
        lo = np.zeros(h) if lower is None else np.asarray(lower, dtype=float)
        hi = np.ones(h) if upper is None else np.asarray(upper, dtype=float)
        pr = np.zeros((0, 2), dtype=np.int64) if pairs is None else np.asarray(pairs, np.int64)
        self._gradient = None
        ab0 = self.banded(data)
        ab0.setflags(write=False)  # shared by this call's solves and the factor cache
        self.load(data)
        qb = np.empty(self.n)
        qb[pos] = q
        xb = np.empty(self.n)
        xb[pos] = x0
        inert = ab0[_BAND, tb] <= _INERT
        big_q = float(np.maximum.reduce(np.abs(qb)))
        scale = max(1.0, big_q, float(np.maximum.reduce(np.abs(data), initial=0.0)))
        cap = 8 * h if primal_iter is None else primal_iter
        box = _Box(ab0, qb, inert, scale, cap, lo, hi)
        if pr.shape[0] and working is not None and working.pairs.shape == (pr.shape[0],):
            out = self._primal(box, xb, pr, working)
            return self._refined(out, 0)
        it = 0
        if duals is not None and duals.shape == (h,) and np.isfinite(duals).all():
            # Primal-dual steps seeded by the duals: the first one solves with the active set
            # they name, so a good guess (OSQP's, or the last solve's) finishes in one.
            tau = build.clip(xb[tb], lo, hi)
            pinned = (lo >= hi) & ~inert
            lam = np.where(inert, 0.0, duals)
            for it in range(1, max_iter + 1):
                # Active sets: τ + λ beyond a bound fixes τ there (λ = −∂J/∂τ, 0 when free).
                upper_set = (tau + lam > hi) & ~inert & ~pinned
                lower_set = (tau + lam < lo) & ~inert & ~pinned
                fixed = upper_set | lower_set | inert | pinned
                value = np.where(upper_set, hi, np.where(inert, tau, lo))
                xb = self._solve_fixed(ab0, qb, tb[fixed], value[fixed])
                if not np.isfinite(xb).all():
                    return Refined(x0, False, it, np.nan, error="the banded factorisation failed")
                tau = xb[tb]
                grad = (self.matvec(xb) + qb)[tb]
                lam = np.where(fixed & ~inert, -grad, 0.0)
                # KKT: free τ inside its bounds; λ ≥ 0 at upper bounds, ≤ 0 at lower ones.
                outside = np.where(fixed, 0.0, np.maximum(lo - tau, tau - hi))
                wrong = np.where(upper_set, -lam, np.where(lower_set, lam, 0.0)) / scale
                kkt = max(float(outside.max(initial=0.0)), float(wrong.max(initial=0.0)))
                if kkt <= _KKT_TOL:
                    xb[tb] = build.clip(tau, lo, hi)
                    work = Working(lower_set, upper_set, np.zeros(pr.shape[0], dtype=bool))
                    done = (xb, True, it, kkt, lam, work, "")
                    return self._refined(self._with_order(done, box, pr), 0)
            xb = np.empty(self.n)
            xb[pos] = x0
        # Projected Newton from the guess: it frees and fixes many bounds per step, where the
        # primal-dual steps can cycle (they do on long runs of goal points at vertices). It is
        # the bounds-only solve; with pairs it is used only after seeded primal-dual steps.
        if pr.shape[0]:
            # With order pairs, the primal method from the guess made feasible: its working set
            # (the bounds and ties there) is the best start; the bounds-only optimum breaks
            # the pairs by whole runs, which it then has to re-tie one by one.
            out = self._primal(box, xb, pr, None)
            return self._refined(out, it)
        out = self._newton(box, xb)
        if out[1]:
            out = self._with_order(out, box, pr)
        return self._refined(out, it)

    def refine_ordered(
        self,
        data: FloatArray,
        q: FloatArray,
        x0: FloatArray,
        order: build.Order,
        *,
        max_iter: int | None = None,
    ) -> Refined:
        """:meth:`refine` under the monotone order of an assignment, from the guess ``x0``.

        The rows τ_t ≤ τ_{t+1} where k_t = k_{t+1} become pairs between the τ's that enter J
        (λ_t > 0): consecutive ones on one run of a segment. A bound passes along a run
        (τ_t ≥ τ_{t−1} ≥ its bound), so each τ gets the largest lower bound of its run so far.
        τ's that do not enter J are set at the end to the least value their order allows.
        ``data``, ``q`` and ``x0`` as :meth:`refine`; ``order`` the monotone order of the
        assignment (:func:`formulations.build.order_bounds`); ``max_iter`` caps the active-set
        steps (default 8H).
        """
        h = self.h
        inert = self.banded(data)[_BAND, self.tau_b] <= _INERT
        lower = order.tau_lower.copy()
        for t in range(1, h):
            if order.same[t - 1]:
                lower[t] = max(lower[t], lower[t - 1])
        live = np.flatnonzero(~inert)
        run = np.concatenate(([0], np.cumsum(~order.same)))
        joined = run[live[1:]] == run[live[:-1]]
        pairs = np.stack((live[:-1][joined], live[1:][joined]), axis=1).astype(np.int64)
        out = self.refine(
            data, q, x0, lower=lower, upper=order.tau_upper, pairs=pairs, primal_iter=max_iter
        )
        if not out.ok or not inert.any():
            return out
        x = out.x.copy()
        tau = x[2 * h :]
        for t in np.flatnonzero(inert).tolist():
            low = float(order.tau_lower[t])
            tau[t] = max(low, tau[t - 1]) if t > 0 and order.same[t - 1] else low
        return replace(out, x=x)

    def _with_order(self, out: _Primal, box: _Box, pairs: IntArray) -> _Primal:
        """The bounds-only optimum ``out`` if it keeps every pair, else the primal method."""
        xb = out[0]
        tau = xb[self.tau_b]
        if not pairs.shape[0] or (tau[pairs[:, 1]] - tau[pairs[:, 0]]).min() >= -_ON:
            # Feasible with the pairs: it is the optimum with them (their multipliers are 0).
            return out
        more = self._primal(box, xb, pairs, None)
        x, ok, extra, kkt, duals, work, error = more
        return x, ok, out[2] + extra, kkt, duals, work, error

    def _newton(self, box: _Box, xb: FloatArray) -> _Primal:
        """Projected Newton on the τ bounds (Bertsekas 1982), ended by an exact KKT check.

        Each step: the ε-binding set B (τ within ε of a bound with the gradient pushing out,
        ε the size of the scaled projected gradient), the Newton step with B fixed, a
        diagonally scaled gradient step on B, and a backtracking search along the projection
        arc (Armijo). Before it, the candidate with B fixed exactly on its bounds is solved
        (the same factor) and returned when it satisfies KKT: the optimum, exact to rounding.
        The iterates stay feasible, so a capped run returns a feasible point.
        """
        ab0, qb, inert, scale, max_iter, lo, hi = box.fields()
        tb = self.tau_b
        h = self.h
        pinned = (lo >= hi) & ~inert
        held = inert | pinned
        free = ~held
        # Usually every τ is free: the masks by ``free`` then change nothing and are skipped.
        some_held = bool(held.any())
        dt = np.where(inert, 1.0, ab0[_BAND, tb]) if some_held else ab0[_BAND, tb]
        x = xb.copy()
        tau = build.clip(x[tb], lo, hi)
        if some_held:
            tau = np.where(pinned, lo, tau)
        x[tb] = tau
        px = self.matvec(x)
        j = 0.5 * float(np.dot(x, px)) + float(np.dot(qb, x))
        g = px + qb
        kkt = np.inf
        lam = np.zeros(h)
        lower_set = upper_set = np.zeros(h, dtype=bool)
        for it in range(1, max_iter + 1):
            gt = g[tb]
            width = tau - build.clip(tau - gt / dt, lo, hi)
            if some_held:
                width = np.where(free, width, 0.0)
            eps = min(_BINDING, float(np.maximum.reduce(np.abs(width, out=width), initial=0.0)))
            lower_set = (tau <= lo + eps) & (gt > 0)
            upper_set = (tau >= hi - eps) & (gt < 0)
            if some_held:
                lower_set &= free
                upper_set &= free
            binding = lower_set | upper_set
            fixed = binding | held
            fixed_b = tb[fixed]
            snap = tau.copy()  # lo on the lower set, hi on the upper one (disjoint sets)
            np.copyto(snap, lo, where=lower_set)
            np.copyto(snap, hi, where=upper_set)
            cand = self._solve_fixed(ab0, qb, fixed_b, snap[fixed])
            if not np.isfinite(cand).all():
                work = Working(lower_set, upper_set, np.zeros(0, dtype=bool))
                return x, False, it, np.nan, lam, work, "the banded factorisation failed"
            tn = cand[tb]
            gc = self.matvec(cand)
            gc += qb
            gn = gc[tb]
            outside = np.maximum(lo - tn, tn - hi)
            if some_held:
                outside = np.where(fixed, 0.0, outside)
            # (else each fixed τ is exactly its lo or hi, identity rows: an entry ≤ 0, as masked)
            wrong = np.where(lower_set, -gn, np.where(upper_set, gn, 0.0))
            wrong /= scale
            kkt = float(np.maximum.reduce(np.maximum(outside, wrong, out=outside), initial=0.0))
            if kkt <= _KKT_TOL:
                inside = build.clip(tn, lo, hi)
                if bool((inside == tn).all()):
                    self._gradient = (cand, gc)  # cand unchanged: gc is the gradient there
                else:
                    cand[tb] = inside
                lam = np.where(binding, -gn, 0.0)
                work = Working(lower_set, upper_set, np.zeros(0, dtype=bool))
                return cand, True, it, kkt, lam, work, ""
            target = cand
            if bool((snap != tau).any()):  # np.array_equal(snap, tau), without its layers
                target = self._solve_fixed(ab0, qb, fixed_b, tau[fixed])
            step = target - x
            step[tb[binding]] = -gt[binding] / dt[binding]
            alpha = 1.0
            while True:
                # x + 1·step is x + step to the bit: the full step skips the product.
                xn = x + step if alpha == 1.0 else x + alpha * step
                tn = build.clip(xn[tb], lo, hi)
                xn[tb] = np.where(free, tn, tau) if some_held else tn
                pn = self.matvec(xn)
                jn = 0.5 * float(np.dot(xn, pn)) + float(np.dot(qb, xn))
                if jn <= j - _ARMIJO * float(np.dot(g, x - xn)) or alpha < _MIN_STEP:
                    break
                alpha *= 0.5
            pn += qb
            x, j, g, tau = xn, jn, pn, xn[tb]
        work = Working(lower_set, upper_set, np.zeros(0, dtype=bool))
        return x, False, max_iter, kkt, lam, work, ""

    def _refined(self, out: _Primal, before: int) -> Refined:
        x, ok, extra, kkt, duals, work, error = out
        kept = self._gradient
        grad = kept[1][self.pos] if kept is not None and kept[0] is x else None
        return Refined(x[self.pos], ok, before + extra, kkt, duals, work, error, grad)

    def _primal(
        self, box: _Box, xb: FloatArray, pairs: IntArray, working: Working | None
    ) -> _Primal:
        """Primal active-set method (Nocedal & Wright, Alg. 16.3) on the bounds and pairs.

        Returns (x banded, ok, iterations, kkt, duals, working, error).
        """
        ab0, qb, inert, scale, max_iter, lo, hi = box.fields()
        tb = self.tau_b
        s_ix, u_ix = pairs[:, 0], pairs[:, 1]
        x = xb.copy()
        tau = _feasible(build.clip(x[tb], lo, hi), s_ix, u_ix)
        x[tb] = tau
        pinned = (lo >= hi) & ~inert
        at_lo, at_up, on_pair = _working_at(tau, lo, hi, inert, pinned, s_ix, u_ix, working)
        tau = np.where(at_lo, lo, np.where(at_up, hi, tau))
        x[tb] = tau
        kkt = np.inf
        duals = np.zeros(self.h)
        for it in range(1, max_iter + 1):
            fixed = at_lo | at_up | inert | pinned
            value = np.where(at_up, hi, np.where(at_lo | pinned, lo, tau))
            target, nu = self._solve_eqp(
                ab0, qb, tb[fixed], value[fixed], s_ix[on_pair], u_ix[on_pair]
            )
            if not np.isfinite(target).all():
                work = Working(at_lo, at_up, on_pair)
                return x, False, it, np.nan, duals, work, "the banded factorisation failed"
            step = target[tb] - tau
            # A constraint implied by the working set (a bound on a τ that active pairs tie to a
            # fixed one, a pair within a tied group) moves only by rounding: it cannot block.
            movable, split = ~fixed, np.ones(pairs.shape[0], dtype=bool)
            if on_pair.any():
                group = _groups(fixed, s_ix[on_pair], u_ix[on_pair])
                movable &= group >= 0
                # Within a group, or between two grounded ones (both −1), a pair is implied.
                split = (group[s_ix] != group[u_ix]) & ((group[s_ix] >= 0) | (group[u_ix] >= 0))
            # Largest step toward the target that keeps every free τ in its bounds and every
            # inactive pair in order.
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(
                    movable & (step < 0),
                    (lo - tau) / step,
                    np.where(movable & (step > 0), (hi - tau) / step, np.inf),
                )
                rate = step[u_ix] - step[s_ix]
                gap = tau[u_ix] - tau[s_ix]
                ratio_p = np.where(~on_pair & split & (rate < 0), gap / -rate, np.inf)
            k = int(np.argmin(ratio)) if ratio.size else 0
            kp = int(np.argmin(ratio_p)) if ratio_p.size else -1
            by_pair = kp >= 0 and ratio_p[kp] < ratio[k]
            alpha = min(1.0, max(0.0, float(ratio_p[kp] if by_pair else ratio[k])))
            x = x + alpha * (target - x)
            tau = x[tb]
            if alpha < 1.0:
                # A constraint blocks the step: add it to the working set.
                if by_pair:
                    on_pair[kp] = True
                    tau[u_ix[kp]] = tau[s_ix[kp]]
                elif step[k] < 0:
                    at_lo[k], tau[k] = True, lo[k]
                else:
                    at_up[k], tau[k] = True, hi[k]
                x[tb] = tau
                continue
            grad = (self.matvec(x) + qb)[tb]
            # Net of the active pairs' multipliers ν (∇J = Σ ν_i (e_u − e_s) + bound terms).
            net = grad.copy()
            if on_pair.any():
                np.subtract.at(net, u_ix[on_pair], nu)
                np.add.at(net, s_ix[on_pair], nu)
            duals = np.where(at_up | at_lo, -net, 0.0)
            # Multipliers must be ≥ 0: at a lower bound net ≥ 0, at an upper one net ≤ 0.
            wrong = np.where(at_lo, -net, 0.0) + np.where(at_up, net, 0.0)
            wrong_p = np.zeros(pairs.shape[0])
            wrong_p[on_pair] = -nu
            worst = float(np.maximum(wrong, 0.0).max(initial=0.0))
            worst_p = float(np.maximum(wrong_p, 0.0).max(initial=0.0))
            kkt = max(worst, worst_p) / scale
            if kkt <= _KKT_TOL:
                x[tb] = _feasible(build.clip(tau, lo, hi), s_ix, u_ix)  # pairs to the last bit
                return x, True, it, kkt, duals, Working(at_lo, at_up, on_pair), ""
            if worst_p > worst:
                on_pair[int(np.argmax(wrong_p))] = False
            else:
                j = int(np.argmax(wrong))
                at_lo[j] = at_up[j] = False
        return x, False, max_iter, kkt, duals, Working(at_lo, at_up, on_pair), ""

    def _solve_eqp(
        self,
        ab0: FloatArray,
        qb: FloatArray,
        fixed: IntArray,
        value: FloatArray,
        s_ix: IntArray,
        u_ix: IntArray,
    ) -> tuple[FloatArray, FloatArray]:
        """Minimise with ``fixed`` at ``value`` and τ_s = τ_u on the given pairs (range space).

        Returns x (banded order) and the pairs' multipliers ν (∇J = Σ ν_i (e_u − e_s) on the
        free variables); NaN when a factorisation fails.
        """
        x0 = self._solve_fixed(ab0, qb, fixed, value)
        m = s_ix.shape[0]
        if m == 0 or not np.isfinite(x0).all():
            return x0, np.zeros(m)
        factor = self._factor
        assert factor is not None  # set by the successful solve above
        tb = self.tau_b
        cols = np.zeros((self.n, m))
        idx = np.arange(m)
        cols[tb[u_ix], idx] = 1.0
        cols[tb[s_ix], idx] = -1.0
        cols[fixed] = 0.0
        z, info = _PBTRS(factor[2], cols, lower=0)
        if info != 0:
            return np.full(self.n, np.nan), np.zeros(m)
        z = np.asarray(z).reshape(self.n, m)
        schur = z[tb[u_ix]] - z[tb[s_ix]]
        rhs = x0[tb[s_ix]] - x0[tb[u_ix]]
        try:
            nu = scipy.linalg.cho_solve(scipy.linalg.cho_factor(schur), rhs)
        except np.linalg.LinAlgError:
            return np.full(self.n, np.nan), np.zeros(m)
        return x0 + z @ nu, nu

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
            # ab0 is read-only (refine makes it so): the same object has the same values.
            and (cached[0] is ab0 or np.array_equal(cached[0], ab0))
            and cached[1].shape == fixed.shape
            and bool((cached[1] == fixed).all())
        ):
            factor = cached[2]
        else:
            # The band and one scratch entry after it (where row entries past the end go).
            buf = np.empty(ab0.size + 1)
            ab = buf[:-1].reshape(ab0.shape)
            ab[...] = ab0
            if fixed.size:
                buf[self.layout.cross[fixed]] = 0.0  # the rows and columns of fixed variables
                ab[_BAND, fixed] = 1.0  # identity rows for the fixed variables
            factor, info = _PBTRF(ab, lower=0)
            if info != 0:
                self._factor = None
                return np.full(self.n, np.nan)  # not positive definite
            kept = ab0 if not ab0.flags.writeable else ab0.copy()
            self._factor = (kept, fixed.copy(), factor)
        # rhs is this call's own temporary: LAPACK may solve in it (no copy).
        x, info = _PBTRS(factor, rhs, lower=0, overwrite_b=1)
        return np.asarray(x) if info == 0 else np.full(self.n, np.nan)


def _feasible(tau: FloatArray, s_ix: IntArray, u_ix: IntArray) -> FloatArray:
    """τ within its bounds made to keep the pairs: each τ_u raised to its τ_s, in order.

    Pairs are chains along the horizon (s < u, sorted by s), so one pass is a running
    maximum; raising a τ within [lo, 1] keeps it there when its upper bound is 1.
    """
    out = tau.copy()
    for s, u in zip(s_ix.tolist(), u_ix.tolist(), strict=True):
        if out[u] < out[s]:
            out[u] = out[s]
    return out


def _groups(fixed: NDArray[np.bool_], s_ix: IntArray, u_ix: IntArray) -> IntArray:
    """Label of each τ's group under the active pairs (s_ix, u_ix); −1 for a grounded group.

    A group is grounded when one of its τ's is fixed: all of them are then fixed too.
    """
    h = fixed.shape[0]
    parent = list(range(h))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for s, u in zip(s_ix.tolist(), u_ix.tolist(), strict=True):
        a, b = root(s), root(u)
        if a != b:
            parent[a] = b
    label = np.array([root(i) for i in range(h)], dtype=np.int64)
    grounded = np.zeros(h, dtype=bool)
    grounded[label[fixed]] = True
    return np.where(grounded[label], -1, label)


def _working_at(
    tau: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    inert: NDArray[np.bool_],
    pinned: NDArray[np.bool_],
    s_ix: IntArray,
    u_ix: IntArray,
    given: Working | None,
) -> tuple[NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]:
    """A linearly independent working set active at τ: ``given`` where it holds, else derived.

    Bounds link a τ to a ground node and pairs link two τ's; the constraints are independent
    exactly when these links form a forest, so each candidate is kept only when it joins two
    components (union-find).
    """
    free = ~inert & ~pinned
    if given is not None and given.lower.shape == tau.shape:
        lo_set, up_set, pr_set = given.lower & free, given.upper & free, given.pairs.copy()
        holds = (
            np.all(np.abs(tau[lo_set] - lo[lo_set]) <= _ON)
            and np.all(np.abs(tau[up_set] - hi[up_set]) <= _ON)
            and np.all(np.abs(tau[u_ix[pr_set]] - tau[s_ix[pr_set]]) <= _ON)
        )
        if not holds:
            given = None
    if given is None:
        lo_set = free & (tau <= lo + _ON)
        up_set = free & (tau >= hi - _ON) & ~lo_set
        pr_set = np.abs(tau[u_ix] - tau[s_ix]) <= _ON
    h = tau.shape[0]
    parent = list(range(h + 1))  # node h: the ground (fixed values)

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    def join(i: int, j: int) -> bool:
        a, b = root(i), root(j)
        if a == b:
            return False
        parent[a] = b
        return True

    for i in np.flatnonzero(~free).tolist():
        join(i, h)
    lower_set = np.zeros(h, dtype=bool)
    upper_set = np.zeros(h, dtype=bool)
    for i in np.flatnonzero(lo_set | up_set).tolist():
        if join(i, h):
            lower_set[i], upper_set[i] = bool(lo_set[i]), bool(up_set[i] and not lo_set[i])
    pair_set = np.zeros(s_ix.shape[0], dtype=bool)
    for k in np.flatnonzero(pr_set).tolist():
        pair_set[k] = join(int(s_ix[k]), int(u_ix[k]))
    return lower_set, upper_set, pair_set


def banded_kkt(horizon: int) -> BandedKKT:
    """A new :class:`BandedKKT` for a horizon, on the cached layout of its pattern."""
    return BandedKKT(layout(horizon))
