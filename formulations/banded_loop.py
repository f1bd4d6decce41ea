"""The ``banded`` back-end's reassignment loop without numba: τ eliminated, y alone, in numpy.

:func:`run_loop` is the loop of :mod:`formulations._banded_loop_numba` (no monotone progress)
as vectorised numpy over the waypoints and LAPACK's banded Cholesky (``pbtrf``/``pbtrs``,
bandwidth 5 in y alone), reassigning by us_core's own projection; its outcome has the compiled
loop's layout, which :func:`formulations.banded_compiled.loop_result` turns into the result.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formulations import build, reassign
from formulations import refine as refine_
from formulations.problem import JointProblem

__all__ = ["CAPPED", "CONVERGED", "FAILED_FIRST", "FAILED_LATER", "RAISED", "run_loop"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: How the loop stopped (the first field of :func:`run_loop`'s outcome), as the compiled loop.
CONVERGED, FAILED_FIRST, FAILED_LATER, RAISED, CAPPED = 0, 1, 2, 3, 4
# A round's code: KKT at rounding level, still changing at max_iter, a failed factorisation
# (formulations._banded_numba's), or not done within the round's active-set steps.
_OK, _CAP, _FAILED, _OPEN = 0, 1, 2, -1
# Active-set steps of a round in y alone before projected Newton on the whole QP takes over.
_STEPS = 10
# A τ whose 2λ‖d‖² is below this does not enter J (it stays where it starts).
_INERT = 1e-300
_KKT_TOL = 1e-10
_YBAND = 5
_FLIP = np.array([1.0, -1.0])
# A free τ's violation, max(−τ, τ − 1): the lines (a, b) of _Round._kkt.
_FREE_LINES = np.array([-1.0, 0.0, 1.0, -1.0])
_NONE = np.zeros(0)
# The regions of a τ (its code in the tables of _Round): at 0, free, at 1, not in J (λ = 0).
_R_LOWER, _R_FREE, _R_UPPER, _R_INERT = 0, 1, 2, 3
# Region of a step's τ by a binary search (side="right"): below 0, in [0, 1], above 1 ...
_STEP_EDGES = np.array([0.0, np.nextafter(1.0, 2.0)])
# ... and of a τ in [0, 1] at a round's start: 0, inside, 1.
_START_EDGES = np.array([np.nextafter(0.0, 1.0), 1.0])


@functools.lru_cache(maxsize=32)
def _smooth_band(h: int, w: float, anchored: bool) -> FloatArray:
    """2w DᵀD of the second differences of y_1..y_H (after the anchor) in y's band storage.

    (6, 2H), Fortran order, read-only: entry [5 + i − j, j] couples y entries i ≤ j (the
    per-waypoint order y_tx, y_ty: waypoints t and t + o are 2o apart).
    """
    chain = np.zeros((3, h))  # (DᵀD)[t, t + o] at [o, t]
    coef = (1.0, -2.0, 1.0)
    if h >= 3:
        r = np.arange(h - 2)
        for i in range(3):
            for j in range(i, 3):
                np.add.at(chain[j - i], r + i, coef[i] * coef[j])
    if anchored and h >= 2:
        # Row y_0 − 2y_1 + y_2 with y_0 fixed: (−2, 1) on the first two waypoints.
        chain[0, 0] += 4.0
        chain[0, 1] += 1.0
        chain[1, 0] += -2.0
    out = np.zeros((_YBAND + 1, 2 * h), order="F")
    w2 = 2.0 * w
    for o, row in ((0, 5), (1, 3), (2, 1)):
        band = w2 * chain[o, : h - o]
        out[row, 2 * o :: 2] = band
        out[row, 2 * o + 1 :: 2] = band
    out.setflags(write=False)
    return out


def _base(problem: JointProblem) -> tuple[FloatArray, FloatArray]:
    """The y-part of the QP without the goal term and its right-hand side, the same each round.

    2P + 2w DᵀD in LAPACK's upper band storage mb[5 + i − j, j] (per-waypoint order y_tx,
    y_ty; Fortran order), and 2Pm (plus the anchor's term). P is symmetric to the bit (as
    ``GaussianTrajectory`` makes it).
    """
    h = problem.horizon
    prec = problem.precisions
    w = problem.smoothness
    anchor = problem.anchor_local
    mb = _smooth_band(h, w, anchor is not None).copy(order="F")
    mb[5] += 2.0 * prec.reshape(h, 4)[:, ::3].ravel()  # (p00, p11) per waypoint
    mb[4, 1::2] += 2.0 * prec[:, 0, 1]
    ry = 2.0 * np.einsum("tij,tj->ti", prec, problem.means).ravel()
    if w != 0.0 and anchor is not None and h >= 2:
        ry[0:2] += 4.0 * w * anchor
        ry[2:4] -= 2.0 * w * anchor
    return mb, ry


class _Round:
    """One assignment's arrays in y alone, and its primal-dual active-set steps (:meth:`run`).

    ``fixed`` is the problem's part that no assignment changes (:func:`_fixed`).
    """

    def __init__(self, fixed: _Fixed, starts: FloatArray, vectors: FloatArray) -> None:
        self.fixed = fixed
        h = fixed.h
        l2 = fixed.l2
        self.starts, self.vectors = starts, vectors
        dd = np.einsum("ti,ti->t", vectors, vectors)
        self.inv_dd = 1.0 / dd
        self.l2dd = l2 * dd
        self.inert = self.l2dd <= _INERT
        self.some_inert = bool(self.inert.any())
        self._scale = math.nan  # the KKT test's, when a step needs it (:meth:`_kkt`)
        self._lines: FloatArray | None = None
        # Per waypoint and region (_R_LOWER, _R_FREE, _R_UPPER, _R_INERT), the band's rows 4
        # and 5 in the waypoint's two columns (the base plus the goal block), and its
        # right-hand side, at [4t + region]: fixed.band's copy with the free τ's entries. A
        # free τ leaves 2λ n nᵀ (n = (d_y, −d_x)/‖d‖) and 2Pm + 2λ n nᵀ a.
        c = l2 / dd
        cv = c[:, None] * vectors
        normal = vectors[:, ::-1] * _FLIP  # (d_y, −d_x)
        e = c * np.einsum("ti,ti->t", normal, starts)
        band = fixed.band.copy()  # [row 4 or 5, t, region, coordinate]
        band[0, :, _R_FREE, 1] = fixed.mb4y - cv[:, 0] * vectors[:, 1]
        band[1, :, _R_FREE] = fixed.mb5 + (cv * vectors)[:, ::-1]
        rhs = np.empty((h, 4, 2))
        rhs[:, _R_FREE] = fixed.ry2 + e[:, None] * normal
        self.at0 = fixed.ry2 + fixed.l2c * starts
        rhs[:, _R_LOWER] = self.at0
        np.add(self.at0, fixed.l2c * vectors, out=rhs[:, _R_UPPER])
        self.rhs3 = rhs
        self.band, self.rhs = band.reshape(2, 4 * h, 2), rhs.reshape(4 * h, 2)

    @property
    def scale(self) -> float:
        """The largest entry of the QP's data, the KKT test's scale (the compiled loop's)."""
        if math.isnan(self._scale):
            f = self.fixed
            da = np.einsum("ti,ti->t", self.vectors, self.starts)
            self._scale = max(
                f.scale,
                float(np.abs(f.l2c * self.vectors).max(initial=0.0)),
                float(self.l2dd.max(initial=0.0)),
                float(np.abs(self.at0).max(initial=0.0)),
                float(np.abs(f.l2 * da).max(initial=0.0)),
            )
        return self._scale

    def fixed_at(self, fixv: FloatArray) -> None:
        """The right-hand side of the inert waypoints, their τ held at ``fixv``."""
        f = self.fixed
        self.rhs3[:, _R_INERT] = f.ry2 + f.l2c * (self.starts + fixv[:, None] * self.vectors)

    def run(
        self, region: IntArray, fixv: FloatArray, limit: int
    ) -> tuple[int, int, float, FloatArray, FloatArray]:
        """Primal-dual active-set steps from ``region`` (updated in place) until KKT holds.

        Returns (code: _OK, _FAILED, or _OPEN after ``limit`` steps), steps, kkt, y (2H,) and
        τ (H,) of the last step.
        """
        f = self.fixed
        h = f.h
        kkt = math.inf
        y = tt = _NONE
        for it in range(1, limit + 1):
            at = np.add(f.rows4, region)
            fb = f.mb.copy(order="F")
            fb[4:] = self.band.take(at, axis=1).reshape(2, 2 * h)
            u, info = refine_._PBTRF(fb, lower=0)
            if info == 0:
                rhs = self.rhs.take(at, axis=0).ravel()
                y, info = refine_._PBTRS(u, rhs, lower=0, overwrite_b=1)
            if info != 0:
                return _FAILED, it, math.nan, np.full(2 * h, np.nan), np.full(h, np.nan)
            tt = np.einsum("ti,ti->t", np.asarray(y).reshape(h, 2) - self.starts, self.vectors)
            tt *= self.inv_dd
            # The next active set: τ below 0 at 0, above 1 at 1 (the inert ones stay).
            new = np.searchsorted(_STEP_EDGES, tt, side="right")
            if self.some_inert:
                new[self.inert] = _R_INERT
            if (new == region).all():
                # Every free τ in [0, 1] and every fixed one pushing outward: KKT holds exactly.
                kkt = 0.0
                taus = build.clip(tt, 0.0, 1.0)
                if self.some_inert:
                    taus[self.inert] = fixv[self.inert]
                return _OK, it, kkt, y, taus
            kkt = self._kkt(region, tt)
            done = kkt <= _KKT_TOL
            if not done and it < limit:
                region[:] = new
                continue
            at_end = region * 0.5  # 0 at _R_LOWER, 1 at _R_UPPER
            taus = np.where(
                region == _R_FREE,
                build.clip(tt, 0.0, 1.0),
                np.where(region == _R_INERT, fixv, at_end),
            )
            return (_OK if done else _OPEN), it, kkt, y, taus
        return _OPEN, 0, kkt, y, tt

    def _kkt(self, region: IntArray, tt: FloatArray) -> float:
        """The largest KKT violation of the step's τ (unconstrained) for the active set.

        A free τ's distance outside [0, 1]; at a bound, the wrong-signed multiplier over the
        scale, 2λ‖d‖²·τ (at 0) or 2λ‖d‖²·(1 − τ) (at 1) (the compiled loop's measure, its
        products in another order): the larger of two lines a·τ + b per region and waypoint.
        """
        if self._lines is None:
            c = self.l2dd / self.scale
            lines = np.zeros((self.fixed.h, 4, 4))
            lines[:, _R_FREE] = _FREE_LINES
            lines[:, _R_LOWER, 0] = lines[:, _R_LOWER, 2] = c
            lines[:, _R_UPPER, 0] = lines[:, _R_UPPER, 2] = -c
            lines[:, _R_UPPER, 1] = lines[:, _R_UPPER, 3] = c
            self._lines = lines.reshape(-1, 4)
        ab = self._lines.take(np.add(self.fixed.rows4, region), axis=0)
        viol = np.maximum(tt * ab[:, 0] + ab[:, 1], tt * ab[:, 2] + ab[:, 3])
        return max(0.0, float(viol.max(initial=0.0)))


@dataclass(frozen=True, eq=False)
class _Fixed:
    """The parts of a problem's rounds that no assignment changes (:func:`_fixed`)."""

    h: int
    mb: FloatArray  # the band without the goal term, Fortran order
    ry: FloatArray
    ry2: FloatArray  # ry as (H, 2)
    l2: FloatArray  # 2λ
    l2c: FloatArray  # 2λ as (H, 1)
    mb4y: FloatArray  # the band's entries that the goal block adds to: (y_tx, y_ty) ...
    mb5: FloatArray  # ... and the diagonal, (H, 2)
    scale: float
    band: FloatArray  # (2, H, 4, 2): the fixed regions' band rows 4 and 5 (:class:`_Round`)
    rows4: IntArray  # 4t: where waypoint t's regions start in the tables of :class:`_Round`


def _fixed(problem: JointProblem) -> _Fixed:
    """The base of the band and what the rounds' tables share."""
    h = problem.horizon
    mb, ry = _base(problem)
    l2 = 2.0 * problem.lambdas
    l2c = l2[:, None]
    mb4y = mb[4, 1::2]
    mb5 = mb[5].reshape(h, 2)
    diag = mb5 + l2c  # the diagonal with τ fixed: 2λ on both coordinates
    scale = max(1.0, float(np.abs(mb[:_YBAND]).max(initial=0.0)), float(np.abs(diag).max()))
    band = np.zeros((2, h, 4, 2))
    for r in (_R_LOWER, _R_UPPER, _R_INERT):
        band[0, :, r, 1] = mb4y
        band[1, :, r] = diag
    ry2 = ry.reshape(h, 2)
    return _Fixed(h, mb, ry, ry2, l2, l2c, mb4y, mb5, scale, band, 4 * np.arange(h))


def _regions(taus: FloatArray) -> IntArray:
    """_R_LOWER at 0, _R_FREE inside (0, 1), _R_UPPER at 1 (τ's in [0, 1])."""
    return np.searchsorted(_START_EDGES, taus, side="right")


def _newton(
    problem: JointProblem,
    seg: IntArray,
    warm: FloatArray,
    fixv: FloatArray,
    max_iter: int,
) -> tuple[int, int, float, FloatArray, FloatArray]:
    """Projected Newton on the whole QP from (warm, fixv) (the compiled loop's fallback).

    Returns (code, iterations, kkt, prefix (H, 2) local, τ).
    """
    from formulations.banded import BandedJointSolver
    from formulations.result import Status

    solver = BandedJointSolver(problem.horizon, kernel="numpy", max_iter=max_iter)
    solver.setup_problem(problem, seg, warm, fixv)
    sol = solver.solve()
    code = _OK if sol.status is Status.OPTIMAL else _CAP
    if sol.status is Status.SOLVER_ERROR:
        code = _FAILED
    h = problem.horizon
    return code, sol.iterations, sol.kkt, sol.x[: 2 * h].reshape(h, 2), build.clip(sol.taus, 0, 1)


def _reported(
    fixed: _Fixed,
    problem: JointProblem,
    starts: FloatArray,
    vectors: FloatArray,
    prefix: FloatArray,
    taus: FloatArray,
) -> float:
    """The QP's own ½xᵀPx + qᵀx + c at (prefix, τ), from its parts (the compiled loop's).

    ½yᵀMy of the band M without the goal term, the goal term λ(‖y‖² − 2g·y + ‖g‖²) with
    g = a + τd, the linear term −(2Pm + anchor)·y and the constant mᵀPm (+ w‖y_0‖²).
    """
    y = prefix.ravel()
    mb = fixed.mb
    s = 0.5 * mb[5] * y
    for o in range(1, _YBAND + 1):
        s[o:] += mb[5 - o, o:] * y[:-o]
    obj = float(np.dot(s, y))
    # λ‖y − g‖² expanded, g = a + τd: λ(‖y‖² − 2g·y + ‖g‖²).
    g = starts + taus[:, None] * vectors
    terms = np.einsum("ti,ti->t", prefix, prefix - 2.0 * g) + np.einsum("ti,ti->t", g, g)
    obj += float(np.dot(problem.lambdas, terms)) - float(np.dot(fixed.ry, y))
    m = problem.means
    obj += float(np.einsum("ti,tij,tj->", m, problem.precisions, m))
    anchor = problem.anchor_local
    if anchor is not None and problem.horizon >= 2:
        obj += problem.smoothness * float(np.dot(anchor, anchor))
    return obj


def run_loop(problem: JointProblem, max_rounds: int, max_iter: int) -> tuple[Any, ...]:
    """The reassignment loop of a problem without monotone progress, from its exact start.

    Returns the compiled ``run_loop``'s tuple: (stop, rounds, solver iterations, history, best
    round, its code, kkt, primal, QP objective, segments, τ, prefix, goal points (local), the
    last round's kkt and primal, J of a round that raised it). The last assignment is us_core's
    projection of the best prefix whenever the loop converged (it is what stopped it).
    """
    h = problem.horizon
    first = problem.start
    path = problem.goal
    fixed = _fixed(problem)
    seg = first.segments
    tau = first.taus
    warm = problem.start_prefix
    region = _regions(tau)
    history: list[float] = []
    best: tuple[Any, ...] | None = None
    best_total = math.inf
    kkt = raised = math.nan
    iterations = rounds = 0
    stop = CAPPED
    limit = max(1, min(_STEPS, max_iter))
    fixed_before = False  # some waypoint inert in the last round (region 3)
    for r in range(1, max_rounds + 1):
        starts = path.starts.take(seg, axis=0)  # problem.segment_arrays(seg), by take
        starts -= problem.origin
        vectors = path.vectors.take(seg, axis=0)
        fixv = tau  # in [0, 1]: the projection's, or the start's
        rnd = _Round(fixed, starts, vectors)
        if rnd.some_inert or fixed_before:
            region = np.where(rnd.inert, _R_INERT, np.where(region == _R_INERT, _R_FREE, region))
            rnd.fixed_at(fixv)
        fixed_before = rnd.some_inert
        code, its, kkt, y, taus = rnd.run(region, fixv, limit)
        prefix = y.reshape(h, 2)
        if code == _OPEN and its == max_iter:
            code = _CAP
        elif code == _OPEN:
            code, extra, kkt, prefix, taus = _newton(problem, seg, warm, fixv, max_iter)
            its += extra
            region = np.where(rnd.inert, _R_INERT, _regions(taus))
        rounds = r
        iterations += its
        if code == _FAILED or not math.isfinite(float(prefix.sum()) + float(taus.sum())):
            stop = FAILED_FIRST if best is None else FAILED_LATER
            break
        goal = starts + taus[:, None] * vectors
        j = problem.local_objective(prefix, goal)
        if best is not None and j > best_total:
            stop, raised = RAISED, j
            break
        history.append(j)
        best = (r, code, kkt, seg, starts, vectors, taus, prefix, goal)
        best_total = j
        new_seg, new_tau = problem.reassigned(prefix + problem.origin)
        if reassign.same_assignment(new_seg, seg):
            stop = CONVERGED
            break
        # The next round starts from this one's active set where the segment stays, and
        # from the projection's τ (at an end: at that bound) where it changes.
        region = np.where(new_seg != seg, _regions(new_tau), region)
        seg, tau, warm = new_seg, new_tau, prefix
    if best is None:
        nan2 = np.full((h, 2), np.nan)
        return (
            stop, rounds, iterations, np.zeros(0), 0, 0, math.nan, False, math.nan,
            seg.copy(), np.full(h, np.nan), nan2, nan2.copy(), kkt, False, raised,
        )  # fmt: skip
    b_round, b_code, b_kkt, b_seg, b_starts, b_vectors, b_taus, b_prefix, b_goal = best
    reported = _reported(fixed, problem, b_starts, b_vectors, b_prefix, b_taus)
    return (
        stop, rounds, iterations, np.array(history), b_round, b_code, b_kkt, False, reported,
        b_seg, b_taus, b_prefix, b_goal, kkt, False, raised,
    )  # fmt: skip
