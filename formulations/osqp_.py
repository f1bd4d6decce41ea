"""Back-end ``osqp``: the sparse QP of :mod:`formulations.build` straight into OSQP.

No modelling layer: :class:`OsqpJointSolver` sets OSQP up once per horizon H (the sparsity
pattern of P depends on H alone) and re-solves after :meth:`OsqpJointSolver.update` of means,
covariances, λ's, the assignment, the smoothness weight or the anchor, with a warm start.
Only the terms whose inputs changed are rebuilt, and only the changed OSQP data are sent (the
factorisation is kept when P does not change).

Accuracy, three measures that the facts of CONTRACT §3 need (the tests show them):

- the local frame (centred on the anchor, else μ_1, :mod:`formulations.problem`);
- the QP is solved for the step δ = x − x_ref from a reference point (the warm start: the exact
  per-waypoint solution, then the previous solution), so that OSQP's relative tolerances and
  its cost scaling refer to the gradient there rather than to the size of the coordinates (on
  the smoothed problem, whose P is ill-conditioned, the raw variables need far more iterations
  for the same J);
- an exact polish (:mod:`formulations.refine`, on by default): the active set of the τ bounds
  that OSQP found, one banded KKT solve, the KKT signs checked; ``OPTIMAL`` then means exact to
  rounding. With the ``fast`` extra the polish of the τ bounds is the compiled kernel of the
  ``banded`` back-end (:func:`formulations._banded_numba.solve_qp`, the same steps). When the
  polish cannot verify KKT the OSQP solution is kept as ``OPTIMAL_INACCURATE``. OSQP's own
  polishing is off: it prints a line whenever no bound is active, and it judges a point by its
  residuals, not by the KKT signs.

Under monotone progress (``monotone=True``) the constraint matrix also holds the order rows of
:func:`formulations.build.order_bounds` (their bounds follow the segments and the anchor), the
polish is :meth:`formulations.refine.BandedKKT.refine_ordered`, and a solution the polish cannot
verify has its τ's put in order exactly (:meth:`formulations.build.Order.project`).

J is never taken from OSQP: it is recomputed from the returned arrays.

OSQP is set up through :meth:`_Osqp.setup_exact`: P as the pattern's upper triangle with
sorted int32 indices (checked once per horizon, :func:`upper_layout`), A from :func:`_rows`,
handed to OSQP's extension without the interface's re-checks and copies (the same numbers).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from formulations import build, caching, reassign, turn_convex
from formulations import options as opt
from formulations import refine as refine_
from formulations.monotone import anchor_position
from formulations.problem import JointProblem
from formulations.result import OSQP_SIGINT_LOCK, JointResult, Status, give_back_interrupt
from formulations.stateful import StatefulSolver
from us_core import GoalPath, InputError
from us_core.validation import check_bool, check_integer

__all__ = ["OPTIONS", "OsqpJointSolver", "OsqpSolution", "solve"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Options of this back-end (beside ``max_rounds``).
OPTIONS: dict[str, opt.Option] = {
    **opt.OSQP_QP,
    "polishing": opt.Option(False, check_bool, "OSQP's own polishing"),
    "time_limit": opt.Option(0.0, opt.non_negative, "OSQP time limit per solve [s], 0: none"),
    **turn_convex.OPTIONS,
}

_STATUS = {
    osqp.SolverStatus.OSQP_SOLVED: Status.OPTIMAL,
    osqp.SolverStatus.OSQP_SOLVED_INACCURATE: Status.OPTIMAL_INACCURATE,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE: Status.INFEASIBLE,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE: Status.INFEASIBLE,
    osqp.SolverStatus.OSQP_MAX_ITER_REACHED: Status.MAX_ITERATIONS,
    osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED: Status.TIME_LIMIT,
}


# Primal-dual steps of the polish before projected Newton (refine.BandedKKT.refine's default).
_POLISH_STEPS = 10


@functools.cache
def _algebra() -> str:
    """OSQP's default linear-algebra back-end, looked up once per process.

    ``osqp.OSQP()`` without ``algebra`` looks it up on every construction by importing the
    optional ones (``osqp_cuda``, ``osqp_mkl``): a failed import searches ``sys.path`` each
    time, about 50 µs per solver set up.
    """
    return str(osqp.default_algebra())


def map_status(value: int) -> Status:
    """OSQP's status code as a :class:`Status`; anything unlisted is a solver error.

    An interrupted solve among them: :func:`formulations.result.give_back_interrupt` hands the
    signal back to the process.
    """
    return _STATUS.get(value, Status.SOLVER_ERROR)


@dataclass(frozen=True, eq=False)
class OsqpSolution:
    """One OSQP solve: prefix (world), τ, status and OSQP's own figures.

    ``refined`` is the number of active-set iterations of the exact polish when it succeeded,
    minus that number when it failed (the OSQP solution is then returned as it is), 0 if off.
    ``objective`` is J as the solver reports it: OSQP's ``obj_val`` of the step δ plus J at the
    reference, or, after the exact polish, the QP's ½xᵀPx + qᵀx + c at the polished x (NaN
    without a solution).
    """

    prefix: FloatArray
    taus: FloatArray
    status: Status
    raw_status: str
    iterations: int
    solve_time: float
    x: FloatArray
    refined: int = 0
    objective: float = math.nan


class _FullMatrix:
    """P x for the symmetric P given by its upper-triangle CSC data (a fixed pattern).

    The index arrays come from :func:`_full_layout` (cached, read-only, shared); the values a
    product writes live in this object, which belongs to one solver.
    """

    def __init__(self, horizon: int):
        take, indices, indptr, n = _full_layout(horizon)
        self._take = take
        self._matrix = build.CsrProduct(indices, indptr, n)
        self._source: FloatArray | None = None

    def matvec(self, data: FloatArray, x: FloatArray) -> FloatArray:
        """P x; ``data`` is spread into the CSR when it is another array than the last one.

        The solver replaces its P data by a new array whenever P changes (never in place).
        """
        if data is not self._source:
            self._matrix.data = data[self._take]
            self._source = data
        return self._matrix.matvec(x)


@functools.lru_cache(maxsize=16)
def _full_layout(horizon: int) -> tuple[IntArray, NDArray[Any], NDArray[Any], int]:
    """Where the pattern's data go in the CSR of both triangles: (take, indices, indptr, n)."""
    pattern = build.pattern(horizon)
    upper = pattern.matrix(np.arange(1.0, pattern.nnz + 1.0))
    full = (upper + sp.triu(upper, 1).T).tocsr()
    full.sort_indices()
    take = (full.data - 1.0).astype(np.int64)
    indices, indptr = full.indices.copy(), full.indptr.copy()
    for a in (take, indices, indptr):
        a.setflags(write=False)
    return take, indices, indptr, pattern.n


def upper_layout(pattern: build.Pattern) -> tuple[NDArray[np.int32], NDArray[np.int32]]:
    """A pattern's CSC indices and indptr as OSQP's int32 (read-only), checked for OSQP.

    Checked here (upper triangular, indices strictly increasing in each column), as OSQP's
    interface would check them on every set-up (:meth:`_Osqp.setup_exact`); ValueError if not.
    """
    indices, indptr = pattern.indices.astype(np.int32), pattern.indptr.astype(np.int32)
    cols = np.repeat(np.arange(pattern.n), np.diff(indptr))
    same_column = cols[1:] == cols[:-1]
    if (indices > cols).any() or not (np.diff(indices)[same_column] > 0).all():
        raise ValueError("the pattern is not an upper triangle with sorted indices")
    for a in (indices, indptr):
        a.setflags(write=False)
    return indices, indptr


@functools.lru_cache(maxsize=16)
def _upper_layout(horizon: int) -> tuple[NDArray[np.int32], NDArray[np.int32]]:
    """:func:`upper_layout` of the horizon's pattern (cached, shared)."""
    return upper_layout(build.pattern(horizon))


def upper_matrix(horizon: int, data: FloatArray) -> sp.csc_matrix:
    """P as OSQP takes it: the pattern's upper triangle, int32 indices sorted per column.

    Equal to :meth:`formulations.build.Pattern.matrix` (values, indices, order); the index
    arrays are :func:`_upper_layout`'s shared read-only ones.
    """
    indices, indptr = _upper_layout(horizon)
    n = build.num_variables(horizon)
    return sp.csc_matrix((data, indices, indptr), shape=(n, n), copy=False)


# The osqp releases whose ``setup`` _Osqp.setup_exact repeats step by step (checked against
# ``setup`` in tests/formulations/test_osqp_setup.py); any other release gets ``setup`` itself.
_EXACT_RELEASES = ("1.0.", "1.1.")


@functools.cache
def _exact_release() -> bool:
    """Whether the imported osqp is one of :data:`_EXACT_RELEASES` (no version: it is not)."""
    return str(getattr(osqp, "__version__", "")).startswith(_EXACT_RELEASES)


@functools.cache
def _infinity() -> float:
    """OSQP's OSQP_INFTY (its interface looks it up by import on every update)."""
    return float(osqp.constant("OSQP_INFTY"))


class _Osqp(osqp.OSQP):
    """``osqp.OSQP`` (osqp 1.x) with a set-up and a solve that skip the interface's re-checks.

    ``osqp.OSQP.setup`` extracts the lower triangle of P (``scipy.sparse.tril``), sorts P and A
    and copies both (``astype``) on every set-up, about 0.2 ms at H = 60; its ``solve`` copies
    every field of the info. :meth:`setup_exact` takes P from :func:`upper_matrix` and A from
    :func:`_rows` (both already upper / sorted CSC of OSQP's types) and hands them to the
    extension as they are: the C solver gets the same numbers as through ``setup``.
    """

    def constant(self, which: str) -> Any:
        if which == "OSQP_INFTY":
            return _infinity()
        return super().constant(which)

    def setup_exact(
        self,
        p: sp.csc_matrix,
        q: FloatArray,
        a: sp.csc_matrix,
        lo: FloatArray,
        up: FloatArray,
        **settings: Any,
    ) -> None:
        """``setup`` for P, A already in OSQP's form (float64 data, sorted int32 indices)."""
        exact = (np.float64, np.int32)
        if (
            not _exact_release()
            or (self._dtype, self._itype) != exact
            or any(
                (m.data.dtype, m.indices.dtype, m.indptr.dtype) != (exact[0], exact[1], exact[1])
                for m in (p, a)
            )
        ):
            self.setup(p, q, a, lo, up, **settings)  # another release or build: its own checks
            return
        inf = _infinity()
        lo, up = np.maximum(lo, -inf), np.minimum(up, inf)
        self._derivative_cache.update({"P": p, "q": q, "A": a, "l": lo, "u": up})
        self.m, self.n = a.shape[0], p.shape[0]
        self.settings = self.ext.OSQPSettings()
        self.ext.osqp_set_default_settings(self.settings)
        self.update_settings(**settings)
        self._solver = self.raises_error(
            self.ext.OSQPSolver,
            self.ext.CSC(p),
            q,
            self.ext.CSC(a),
            lo,
            up,
            self.m,
            self.n,
            self.settings,
        )
        if "rho" in settings:
            self._solver.update_rho(settings["rho"])

    def solve_exact(self) -> tuple[Any, FloatArray, FloatArray | None]:
        """Solve; (OSQP's info object, x, y), without the copies of ``solve``."""
        self._solver.solve()
        self._derivative_cache.pop("results", None)  # no derivatives of this solve
        info, solution = self._solver.info, self._solver.solution
        if info.status_val == osqp.SolverStatus.OSQP_NON_CVX:
            info.obj_val = np.nan  # as ``solve`` reports it
        return info, solution.x, solution.y


@functools.lru_cache(maxsize=32)
def _rows(horizon: int, monotone: bool) -> sp.csc_matrix:
    """The constraint matrix: the τ bounds [0 | I_H], and the order rows under monotone progress.

    :func:`formulations.build.constraint_rows`; read-only (OSQP copies it at setup).
    """
    order = build.order_bounds(np.zeros(horizon, np.int64)) if monotone else None
    a = build.constraint_rows(horizon, order)[0]
    for arr in (a.data, a.indices, a.indptr):
        arr.setflags(write=False)
    return a


class OsqpJointSolver(StatefulSolver):
    """The joint QP of one horizon, set up once and re-solved with warm starts.

    Parameters
    ----------
    horizon : int
        H; the sparsity pattern depends on it alone.
    refine : bool
        The exact polish of :mod:`formulations.refine` after each solve.
    monotone : bool
        Monotone progress: the rows of :func:`formulations.build.order_bounds` for the current
        segments and anchor (segments out of order are an InputError naming ``segments``).
    **settings
        OSQP settings (``eps_abs``, ``eps_rel``, ``max_iter``, ``polishing``, ...), passed on.

    Examples
    --------
    >>> import numpy as np
    >>> from us_core import GoalPath
    >>> h = 5
    >>> means = np.c_[np.arange(1.0, h + 1), np.full(h, 1.0)]
    >>> goal = GoalPath([[0, 0], [10, 0]])
    >>> s = OsqpJointSolver(h)
    >>> s.setup(means, np.tile(np.eye(2), (h, 1, 1)), np.ones(h), goal, np.zeros(h, int))
    >>> round(float(s.solve().prefix[0, 1]), 6)  # (1·1 + 1·0) / (1 + 1)
    0.5
    >>> s.update(lambdas=np.full(h, 3.0))
    >>> round(float(s.solve().prefix[0, 1]), 6)
    0.25
    """

    def __init__(
        self, horizon: int, *, refine: bool = True, monotone: bool = False, **settings: Any
    ):
        self.horizon = check_integer("horizon", horizon, low=1)
        self.refine = bool(refine)
        self.monotone = check_bool("monotone", monotone)
        self._order: build.Order | None = None
        self._anchor_at: tuple[int, float] | None = None
        self.settings: dict[str, Any] = {
            "eps_abs": 1e-5,
            "eps_rel": 1e-5,
            "max_iter": 4000,
            "polishing": False,
            "verbose": False,
            "warm_starting": True,
        }
        self.settings.update(settings)
        self._solver: Any = None
        self._n = build.num_variables(self.horizon)
        self._data: dict[str, Any] = {}
        self._terms: list[build.Term] = []
        self._pattern: build.Pattern | None = None
        self._full: _FullMatrix | None = None
        self._kkt: refine_.BandedKKT | None = None
        self._ref: FloatArray = np.zeros(0)
        self._p_dirty = False
        self._ref_dirty = False
        self._term_px: list[FloatArray] = []
        self._px: FloatArray = np.zeros(0)
        self._q: FloatArray = np.zeros(0)
        self.setup_time = 0.0

    # -- inputs ---------------------------------------------------------------------------
    def _full_matrix(self) -> _FullMatrix:
        if self._full is None:
            raise InputError("solve", "call setup() first")
        return self._full

    def _origin(self) -> FloatArray:
        anchor = self._data["anchor"]
        return np.asarray(anchor if anchor is not None else self._data["means"][0])

    def _build_terms(self, which: set[str], hessian: bool = True) -> None:
        """The terms in ``which``; ``hessian=False``: the prior's Hessian values are kept."""
        d = self._data
        origin = self._origin()
        seg = d["segments"]
        goal: GoalPath = d["goal"]
        if "prior" in which:
            keep = None if hessian else self._terms[0].values
            p00, p01, p11 = d["covariances"]
            self._terms[0] = build.prior_term_parts(d["means"] - origin, p00, p01, p11, keep)
        if "goal" in which:  # the segments (or the goal) changed, or the frame moved
            if seg.min() < 0 or seg.max() >= goal.num_segments:
                raise InputError("segments", f"must be in 0..{goal.num_segments - 1}")
            self._terms[1] = build.goal_term(
                d["lambdas"], goal.starts[seg] - origin, goal.vectors[seg]
            )
        if "smoothness" in which:
            anchor = None if d["anchor"] is None else d["anchor"] - origin
            self._terms[2] = build.smoothness_term(self.horizon, d["smoothness"], anchor)

    def _order_of(
        self, data: dict[str, Any], anchor_moved: bool
    ) -> tuple[build.Order, tuple[int, float] | None]:
        """The order rows of the segments in ``data`` and the anchor's place on G."""
        anchor_at = self._anchor_at
        if anchor_moved:
            k0, tau0, _ = anchor_position(data["goal"], data["anchor"])
            anchor_at = None if data["anchor"] is None else (k0, tau0)
        return build.order_bounds(data["segments"], anchor_at), anchor_at

    def _bounds(self, ref: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Bounds l − A·ref and u − A·ref of the rows for the step δ = x − ref."""
        h = self.horizon
        tau = ref[2 * h :]
        order = self._order
        if order is None:
            return -tau, 1.0 - tau
        lo = np.concatenate((order.tau_lower - tau, np.full(h - 1, -np.inf)))
        up = np.concatenate((order.tau_upper - tau, order.upper - (tau[:-1] - tau[1:])))
        return lo, up

    # -- the fast path ----------------------------------------------------------------------
    def _setup(
        self, data: dict[str, Any], prefix: ArrayLike | None, taus: ArrayLike | None
    ) -> None:
        """Build every term and set OSQP up (the one factorisation of the pattern).

        ``prefix`` and ``taus`` are the first reference point: give a good one. OSQP scales
        the cost by the size of q at setup, i.e. by the gradient at the reference, and a
        reference far from the optimum slows every later solve.
        """
        self._data = data
        none = np.zeros(0, np.int64)
        empty = build.Term("", none, none, np.zeros(0), np.zeros(0), 0.0)
        self._terms = [empty, empty, empty]
        if self.monotone:
            self._order, self._anchor_at = self._order_of(self._data, True)
        self._build_terms({"prior", "goal", "smoothness"})
        h = self.horizon
        # Per-solver buffers on shared read-only layouts: a solve writes only into its own.
        self._pattern = build.pattern(h)
        self._full = _FullMatrix(h)
        self._kkt = refine_.banded_kkt(h)
        rows = _rows(h, self.monotone)
        self._term_px = [self._pattern.term_data(i, t.values) for i, t in enumerate(self._terms)]
        self._px = self._term_px[0] + self._term_px[1] + self._term_px[2]
        self._q = self._terms[0].linear + self._terms[1].linear + self._terms[2].linear
        if prefix is None or taus is None:
            self._ref = np.concatenate(
                ((self._data["means"] - self._origin()).ravel(), np.full(h, 0.5))
            )
        else:
            self.warm_start(prefix, taus)
        qd = self._full_matrix().matvec(self._px, self._ref) + self._q
        lo, up = self._bounds(self._ref)
        self._solver = _Osqp(algebra=_algebra())
        self._solver.setup_exact(upper_matrix(h, self._px), qd, rows, lo, up, **self.settings)
        self._p_dirty = False
        self._ref_dirty = False

    def update(self, **changes: Any) -> None:
        """Change inputs; the QP data is rebuilt for the changed terms only.

        Keys: ``means``, ``covariances``, ``lambdas``, ``goal``, ``segments``, ``smoothness``,
        ``anchor``; any other key is an :class:`~us_core.InputError`. The factorisation is kept
        when P does not change (``means`` only).
        """
        if self._solver is None or self._pattern is None:
            raise InputError("update", "call setup() before update()")
        checked = self.checked("update", changes)
        merged = {**self._data, **checked}
        order, anchor_at = self._order, self._anchor_at
        if self.monotone and changes.keys() & {"segments", "goal", "anchor"}:
            # Checked before anything changes: an assignment out of order leaves the solver
            # as it was.
            order, anchor_at = self._order_of(merged, bool(changes.keys() & {"goal", "anchor"}))
        # The frame (the anchor, else μ_1) can move only with the anchor or the means.
        may_move = "anchor" in changes or ("means" in changes and merged["anchor"] is None)
        old_origin = self._origin() if may_move else None
        self._data = merged
        self._order, self._anchor_at = order, anchor_at
        shift = None if old_origin is None else self._origin() - old_origin
        moved = shift is not None and bool(shift.any())
        which: set[str] = set()
        if moved or "means" in changes or "covariances" in changes:
            which.add("prior")
        if moved or changes.keys() & {"lambdas", "goal", "segments"}:
            which.add("goal")
        if moved or changes.keys() & {"smoothness", "anchor"}:
            which.add("smoothness")
        self._build_terms(which, hessian="covariances" in changes)
        if moved and shift is not None:
            # Keep the reference prefix where it is in world coordinates.
            self._ref[: 2 * self.horizon] -= np.tile(shift, self.horizon)
        if changes.keys() & {"covariances", "lambdas", "goal", "segments", "smoothness", "anchor"}:
            for i, name in enumerate(("prior", "goal", "smoothness")):
                if name in which:
                    self._term_px[i] = self._pattern.term_data(i, self._terms[i].values)
            self._px = self._term_px[0] + self._term_px[1] + self._term_px[2]
            self._p_dirty = True
        self._q = self._terms[0].linear + self._terms[1].linear + self._terms[2].linear

    def warm_start(self, prefix: ArrayLike, taus: ArrayLike) -> None:
        """Take a prefix (world coordinates) and τ's as the reference point of the next solve.

        The QP is solved for the step δ = x − x_ref from the reference (OSQP's relative
        tolerances then refer to the gradient there, not to the size of the coordinates);
        after a solve, its solution becomes the reference, so a re-solve after an update
        starts where the last one ended.
        """
        h = self.horizon
        y = np.asarray(prefix, dtype=float) - self._origin()
        t = build.clip(np.asarray(taus, dtype=float), 0.0, 1.0)
        if y.shape != (h, 2) or t.shape != (h,):
            raise InputError("warm_start", f"needs prefix ({h}, 2) and taus ({h},)")
        self._ref = np.concatenate((y.ravel(), t))
        self._ref_dirty = True

    def solve(self) -> OsqpSolution:
        """Solve from the reference point; the solution becomes the next reference."""
        if self._solver is None:
            raise InputError("solve", "call setup() before solve()")
        start = time.perf_counter()
        h = self.horizon
        ref = self._ref
        qd = self._full_matrix().matvec(self._px, ref) + self._q
        lo, up = self._bounds(ref)
        if self._p_dirty:
            self._solver.update(q=qd, l=lo, u=up, Px=self._px)
        else:
            self._solver.update(q=qd, l=lo, u=up)
        self._p_dirty = False
        if self._ref_dirty:
            self._solver.warm_start(x=np.zeros(self._n))
            self._ref_dirty = False
        with OSQP_SIGINT_LOCK:
            info, res_x, res_y = self._solver.solve_exact()
        if info.status_val == osqp.SolverStatus.OSQP_SIGINT:
            give_back_interrupt()  # OSQP's handler took a Ctrl-C: the process's own runs now
        x = ref + np.asarray(res_x, dtype=float)
        status = map_status(info.status_val)
        constant = self._terms[0].constant + self._terms[1].constant + self._terms[2].constant
        # OSQP's obj_val is J at x = ref + δ less J(ref) = ½ refᵀ(P ref + 2q) + c.
        reported = float(info.obj_val) + 0.5 * float(ref @ (qd + self._q)) + constant
        refined = 0
        order = self._order
        if self.refine and self._kkt is not None and np.isfinite(x).all():
            if order is not None:
                out = self._kkt.refine_ordered(self._px, self._q, x, order)
            else:
                y = np.asarray(res_y, dtype=float) if res_y is not None else None
                out = self._polish_compiled(x, y) or self._kkt.refine(self._px, self._q, x, duals=y)
            refined = -out.iterations
            if out.ok:
                x, status, refined = out.x, Status.OPTIMAL, out.iterations
                px = self._full_matrix().matvec(self._px, x)
                reported = 0.5 * float(x @ px) + float(self._q @ x) + constant
            elif status is Status.OPTIMAL:
                status = Status.OPTIMAL_INACCURATE  # solved to OSQP's tolerance only
        if order is not None and refined <= 0 and np.isfinite(x).all():
            # OSQP meets the order rows only to its tolerance: put its τ's in order exactly.
            x = x.copy()
            x[2 * h :] = order.project(x[2 * h :])
            px = self._full_matrix().matvec(self._px, x)
            reported = 0.5 * float(x @ px) + float(self._q @ x) + constant
        if status.has_solution:
            self._ref = x
            # The solver's own iterate is δ; the next solve starts from δ = 0 at the new ref.
            self._solver.warm_start(x=np.zeros(self._n))
        elapsed = time.perf_counter() - start
        return OsqpSolution(
            prefix=x[: 2 * h].reshape(h, 2) + self._origin(),
            taus=build.clip(x[2 * h :], 0.0, 1.0),
            status=status,
            raw_status=str(info.status),
            iterations=int(info.iter),
            solve_time=elapsed,
            x=x,
            refined=refined,
            objective=reported if status.has_solution else math.nan,
        )

    def _polish_compiled(self, x: FloatArray, y: FloatArray | None) -> refine_.Refined | None:
        """:meth:`formulations.refine.BandedKKT.refine` of the τ bounds by the compiled kernel.

        The same steps (primal-dual from OSQP's duals, then projected Newton from ``x``) in
        :func:`formulations._banded_numba.solve_qp`, which assembles the QP itself; None
        without numba (the numpy polish runs).
        """
        nb = caching.compiled("_banded_numba")
        if nb is None:
            return None
        d, h, origin = self._data, self.horizon, self._origin()
        seg, goal, anchor = d["segments"], d["goal"], d["anchor"]
        p00, p01, p11 = d["covariances"]
        seeded = y is not None and y.shape == (h,) and bool(np.isfinite(y).all())
        none, flags = np.zeros(0, np.int64), np.zeros(h, bool)
        xo, code, iters, kkt, duals, _, _ = nb.solve_qp(
            d["means"] - origin, p00, p01, p11, d["lambdas"], goal.starts[seg] - origin,
            goal.vectors[seg], d["smoothness"], np.zeros(2) if anchor is None else anchor - origin,
            anchor is not None, x, np.zeros(h), np.ones(h), none, none,
            y if seeded and y is not None else np.zeros(h), seeded, flags, flags.copy(),
            np.zeros(0, bool), False, _POLISH_STEPS, 8 * h,
        )  # fmt: skip
        failed = int(code) == 2 or not np.isfinite(xo).all()
        return refine_.Refined(
            x if failed else xo, int(code) == 0 and not failed, int(iters), float(kkt),
            duals=duals, error="the banded factorisation failed" if failed else "",
        )  # fmt: skip

    def step_data(self) -> tuple[Any, FloatArray, FloatArray, FloatArray]:
        """P (upper CSC), q, l, u of the next solve's QP in δ = x − x_ref (for raw calls).

        The rows are :func:`formulations.build.constraint_rows` (τ bounds, then the order rows
        under monotone progress).
        """
        if self._pattern is None:
            raise InputError("step_data", "call setup() first")
        qd = self._full_matrix().matvec(self._px, self._ref) + self._q
        lo, up = self._bounds(self._ref)
        return self._pattern.matrix(self._px.copy()), qd, lo, up

    @property
    def raw(self) -> Any:
        """The underlying ``osqp.OSQP`` object."""
        return self._solver


def solve(problem: JointProblem, options: dict[str, Any]) -> JointResult:
    """Run the reassignment loop with one :class:`OsqpJointSolver` (see the module docstring)."""
    start = time.perf_counter()
    settings = {k: options[k] for k in ("eps_abs", "eps_rel", "max_iter", "polishing")}
    if options["time_limit"]:
        settings["time_limit"] = options["time_limit"]
    solver = OsqpJointSolver(
        problem.horizon, refine=options["refine"], monotone=problem.monotone, **settings
    )
    traj = problem.trajectory
    first = problem.start
    solver.setup(
        traj.means,
        traj.covariances,
        problem.lambdas,
        problem.goal,
        first.segments,
        smoothness=problem.smoothness,
        anchor=problem.anchor,
        prefix=problem.start_prefix + problem.origin,
        taus=first.taus,
    )
    setup_time = time.perf_counter() - start
    state = {"segments": first.segments}

    def solve_fixed(segments: IntArray, warm: FloatArray, taus: FloatArray) -> reassign.Round:
        t0 = time.perf_counter()
        if not np.array_equal(segments, state["segments"]):
            solver.update(segments=segments)
            state["segments"] = segments
        solver.warm_start(warm + problem.origin, taus)
        sol = solver.solve()
        elapsed = time.perf_counter() - t0
        return reassign.Round(
            sol.status,
            sol.prefix - problem.origin,
            sol.taus,
            sol.iterations,
            elapsed,
            "" if sol.status is Status.OPTIMAL else f"OSQP: {sol.raw_status}",
            reported=sol.objective,
        )

    outcome = reassign.run(problem, solve_fixed, max_rounds=options["max_rounds"])
    if problem.turn_radius is not None:  # the convex mode (formulations.turn_convex)
        step_for = turn_convex.qp_step(problem, "osqp")
        return turn_convex.solve_after(problem, outcome, "osqp", setup_time, step_for, options)
    return reassign.finish(problem, outcome, "osqp", setup_time)
