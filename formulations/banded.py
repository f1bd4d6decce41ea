"""Back-end ``banded``: the joint QP solved exactly by a banded Cholesky and an active set.

With the goal assignment fixed, the QP of :mod:`formulations.build` in (y, τ) has one 3×3 block
per waypoint and couplings to the next two waypoints only (the second differences), so in the
per-waypoint order (y_tx, y_ty, τ_t) its Hessian P is banded with bandwidth 6 and n = 3H. Its
only inequalities are bounds on τ (and, under monotone progress, order pairs), so the optimum
is a finite active-set computation with banded factorisations, exact to rounding — no solver
tolerance:

- τ bounds lo_t ≤ τ_t ≤ hi_t (0 and 1; under monotone progress with an anchor, τ of the first
  waypoint that enters J is at least where the anchor projects, σ(Π_G(y_0)) ≤ σ(g_1));
- under monotone progress (``problem.monotone``), the pairs τ_s ≤ τ_u of consecutive waypoints
  that enter J (λ > 0) on one segment, for an assignment with non-decreasing segments (an
  assignment out of order admits no monotone point and is reported ``INFEASIBLE``);
- bounds only: projected Newton from the start (the fixed τ's as identity rows of the banded
  matrix), which frees and fixes many bounds per step and ends with an exact KKT check; a warm
  re-solve of :class:`BandedJointSolver` first takes primal-dual steps seeded by the last
  solve's duals (one factorisation when the active set did not change);
- with order pairs: the primal active-set method from the start made feasible, the active
  pairs as equalities in the range space (a dense Schur complement of their size beside the
  banded factor). All of it is :mod:`formulations.refine`, whose polish of OSQP's answer is
  the same computation;
- the numpy path is :meth:`formulations.refine.BandedKKT.refine` (LAPACK ``pbtrf``/``pbtrs``
  through scipy); with the ``fast`` extra (numba) the whole solve, assembly included, is one
  compiled call (:mod:`formulations._banded_numba`), unless ``US_CORE_DISABLE_NUMBA=1`` or the
  ``kernel`` option says otherwise. Both give the same optimum (to rounding). Without monotone
  progress the whole reassignment loop is then one compiled call too
  (:mod:`formulations._banded_loop_numba`: the solves, J and the projections), its last
  assignment checked by us_core's projection; on the numpy path that loop (τ eliminated,
  y alone, bandwidth 5) is :mod:`formulations.banded_loop`, vectorised over the waypoints,
  reassigning by us_core's projection itself.
- with a turn radius R (``solve_joint(turn_radius=R)``), the exact R-free loop above (the
  compiled one where it runs, else the Python loop, monotone progress included) starts the
  convex mode of :mod:`formulations.turn_convex`, as ``osqp``'s does: linearised heading rows in
  a trust region, each step solved by the compiled interior point of
  :mod:`formulations.turn_step` (Clarabel where it does not finish, and without numba), every
  accepted iterate checked. It needs the package clarabel.

:class:`BandedJointSolver` is the stateful fast path (setup → update → solve): a re-solve after
a change of means or covariances starts from the previous solution and its working set, so an
unchanged active set costs one factorisation and one check. :func:`solve` runs the shared
reassignment loop (:mod:`formulations.reassign`) with one solver.

Statuses: ``OPTIMAL`` when the KKT conditions hold to 1e-10 relative; ``MAX_ITERATIONS`` when
the active set is still changing at ``max_iter`` (the iterate is feasible, not optimal);
``SOLVER_ERROR`` when a factorisation fails (P not positive definite: NaN arrays, never a
path); ``INFEASIBLE`` for an assignment out of order under monotone progress. J is recomputed
from the arrays; ``solver_objective`` is the QP's ½xᵀPx + qᵀx + c at the solution.

Threads: a solver object holds all the buffers it writes; the layouts and patterns it reads are
cached read-only, the compiled kernel allocates per call and releases the GIL.

Examples
--------
>>> import numpy as np
>>> from us_core import GaussianTrajectory, GoalPath
>>> from formulations import solve_joint
>>> t = np.arange(1, 61) * 0.1
>>> traj = GaussianTrajectory(np.c_[10 * t, 0.2 * t**2], np.tile(np.eye(2), (60, 1, 1)))
>>> res = solve_joint(traj, GoalPath([[0, 0], [100, 0]]), smoothness=1.0, backend="banded")
>>> res.status.name, res.backend, bool(res.residuals().objective_error < 1e-9)
('OPTIMAL', 'banded', True)
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, replace
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formulations import banded_compiled, build, caching, reassign, turn_convex
from formulations import options as opt
from formulations import refine as refine_
from formulations.problem import JointProblem
from formulations.result import JointResult, Status, with_setup_time
from formulations.stateful import StatefulSolver
from us_core import GoalPath, InputError
from us_core.geometry import project
from us_core.stitch import StitchedBatch
from us_core.validation import check_integer

__all__ = [
    "OPTIONS",
    "BandedJointSolver",
    "BandedSolution",
    "Order",
    "kernel_in_use",
    "order_constraints",
    "solve",
    "solve_batch",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

_KERNELS = ("auto", "numba", "numpy")

#: Options of this back-end (beside ``max_rounds``); the convex turn-radius mode's too.
OPTIONS: dict[str, opt.Option] = {
    "kernel": opt.Option(
        "auto",
        opt.one_of(*_KERNELS),
        "compiled kernel (numba, when installed and not disabled) or numpy/scipy",
    ),
    "max_iter": opt.Option(
        500, opt.integer(1), "cap on the primal active-set iterations of one QP solve"
    ),
    **turn_convex.OPTIONS,
}

# Primal-dual steps of a warm re-solve before projected Newton takes over (they finish in one
# when the active set is unchanged, and can cycle otherwise).
_PDAS_STEPS = 3
# A bound on τ beyond [0, 1] by less than this is rounding (the anchor's projection on a vertex).
_ARC_TOL = 1e-12


def _numba() -> ModuleType | None:
    """The compiled kernels, or None without numba (or with ``US_CORE_DISABLE_NUMBA=1``)."""
    return caching.compiled("_banded_numba")


def kernel_in_use(kernel: str = "auto") -> str:
    """The kernel a solve with this ``kernel`` option runs: ``"numba"`` or ``"numpy"``.

    Raises
    ------
    InputError
        ``kernel="numba"`` when numba is not installed or is disabled.
    """
    if not (isinstance(kernel, str) and kernel in _KERNELS):  # any case is valid too
        kernel = opt.one_of(*_KERNELS)("kernel", kernel)
    return _in_use(kernel)


def _in_use(kernel: str) -> str:
    """:func:`kernel_in_use` of a ``kernel`` option already checked (by ``opt.parse``)."""
    if kernel == "numpy":
        return "numpy"
    if _numba() is not None:
        return "numba"
    if kernel == "numba":
        raise InputError("kernel", "numba is not installed or is disabled by US_CORE_DISABLE_NUMBA")
    return "numpy"


@dataclass(frozen=True, eq=False)
class Order:
    """The τ constraints of one assignment: bounds, order pairs and where λ = 0.

    ``error`` is non-empty when the assignment admits no point (out of order under monotone
    progress); the arrays are then the defaults.
    """

    lower: FloatArray
    upper: FloatArray
    pairs: IntArray
    inert: BoolArray
    anchor_arc: float | None
    error: str = ""

    @functools.cached_property
    def s(self) -> IntArray:
        """First waypoint of each pair, contiguous."""
        return np.ascontiguousarray(self.pairs[:, 0])

    @functools.cached_property
    def u(self) -> IntArray:
        """Second waypoint of each pair, contiguous."""
        return np.ascontiguousarray(self.pairs[:, 1])


def order_constraints(
    goal: GoalPath,
    segments: IntArray,
    lambdas: FloatArray,
    *,
    monotone: bool,
    anchor_arc: float | None,
) -> Order:
    """The τ bounds and order pairs that monotone progress imposes on an assignment.

    Without ``monotone``: 0 ≤ τ ≤ 1 and no pairs. With it, σ(g_1) ≤ … ≤ σ(g_H) (after
    ``anchor_arc`` = σ(Π_G(y_0)) when given) holds for an assignment exactly when its segments
    do not decrease, and then reads τ_s ≤ τ_u for consecutive waypoints s < u that enter J
    (λ > 0) on one segment, plus the anchor's bound on the first of them. A waypoint with
    λ = 0 costs nothing wherever its goal point is; it is placed afterwards
    (:meth:`BandedJointSolver.solve`) between its neighbours.

    Examples
    --------
    >>> g = GoalPath([[0, 0], [10, 0], [20, 0]])
    >>> o = order_constraints(g, np.array([0, 0, 1]), np.ones(3), monotone=True, anchor_arc=4.0)
    >>> o.lower.tolist(), o.pairs.tolist()
    ([0.4, 0.0, 0.0], [[0, 1]])
    >>> order_constraints(g, np.array([1, 0, 1]), np.ones(3), monotone=True, anchor_arc=None).error
    'goal points out of order: segment 0 at waypoint 2 after segment 1'
    """
    h = segments.shape[0]
    lower, upper = np.zeros(h), np.ones(h)
    inert = lambdas <= 0.0
    none = np.zeros((0, 2), dtype=np.int64)
    if not monotone:
        return Order(lower, upper, none, inert, anchor_arc)
    back = np.flatnonzero(np.diff(segments) < 0)
    if back.size:
        t = int(back[0]) + 1
        msg = (
            f"goal points out of order: segment {int(segments[t])} at waypoint {t + 1} after "
            f"segment {int(segments[t - 1])}"
        )
        return Order(lower, upper, none, inert, anchor_arc, msg)
    live = np.flatnonzero(~inert)
    same = segments[live[:-1]] == segments[live[1:]]
    pairs = np.stack((live[:-1][same], live[1:][same]), axis=1).astype(np.int64)
    if anchor_arc is not None and h:
        # Waypoints up to the first that enters J must reach the anchor's arc on their segment.
        upto = int(live[0]) if live.size else h - 1
        k = segments[: upto + 1]
        need = (anchor_arc - goal.arcs[k]) / goal.lengths[k]
        if (need > 1.0 + _ARC_TOL).any():
            t = int(np.flatnonzero(need > 1.0 + _ARC_TOL)[0])
            msg = (
                f"goal point of waypoint {t + 1} on segment {int(k[t])} lies before the "
                f"anchor's projection (arc {anchor_arc:.6g} m)"
            )
            return Order(lower, upper, none, inert, anchor_arc, msg)
        if live.size:
            lower[upto] = _tau_from(goal, int(k[-1]), anchor_arc)
    return Order(lower, upper, pairs, inert, anchor_arc)


def _tau_from(goal: GoalPath, k: int, arc: float) -> float:
    """The least τ ∈ [0, 1] on segment k whose arc σ_k + τ·L_k, as computed, is ≥ ``arc``."""
    arc0, length = float(goal.arcs[k]), float(goal.lengths[k])
    tau = min(max((arc - arc0) / length, 0.0), 1.0)
    while tau < 1.0 and arc0 + tau * length < arc:
        tau = float(np.nextafter(tau, 2.0))  # rounding must not put it before the arc
    return tau


def _place_inert(order: Order, goal: GoalPath, segments: IntArray, taus: FloatArray) -> None:
    """Put the goal points of waypoints with λ = 0 in order between their neighbours."""
    prev_seg, prev_tau = -1, 0.0
    for t in range(segments.shape[0]):
        k = int(segments[t])
        if not order.inert[t]:
            prev_seg, prev_tau = k, float(taus[t])
        elif prev_seg == k:
            taus[t] = prev_tau
        elif prev_seg < 0 and order.anchor_arc is not None:
            taus[t] = _tau_from(goal, k, order.anchor_arc)
        else:
            taus[t] = 0.0


@dataclass(frozen=True, eq=False)
class BandedSolution:
    """One QP solve with the assignment fixed.

    Attributes
    ----------
    prefix : (H, 2)
        y_t, world coordinates (NaN without a solution).
    taus : (H,)
    status : Status
    iterations : int
        Active-set iterations (each one banded factorisation at most).
    solve_time : float
    x : (3H,)
        The solution in :mod:`formulations.build`'s order, local frame.
    objective : float
        The QP's ½xᵀPx + qᵀx + c at x: J as this solver computes it (NaN without a solution).
    kkt : float
        Largest KKT violation found, relative (≤ 1e-10 for ``OPTIMAL``).
    message : str
    kernel : str
        ``"numba"`` or ``"numpy"``.
    primal : bool
        Whether the primal active-set method ran (order pairs, or cycling steps).
    """

    prefix: FloatArray
    taus: FloatArray
    status: Status
    iterations: int
    solve_time: float
    x: FloatArray
    objective: float
    kkt: float
    message: str
    kernel: str
    primal: bool


class BandedJointSolver(StatefulSolver):
    """The joint QP of one horizon by banded active sets, with warm re-solves.

    Parameters
    ----------
    horizon : int
        H.
    kernel : {"auto", "numba", "numpy"}
        The compiled kernel when numba is available (``"auto"``), or the numpy/scipy path.
    max_iter : int
        Cap on the primal active-set iterations of one solve.

    :meth:`setup` takes ``monotone`` (monotone progress, default False) beside the inputs of
    :meth:`formulations.stateful.StatefulSolver.setup`.

    Examples
    --------
    >>> import numpy as np
    >>> from us_core import GoalPath
    >>> s = BandedJointSolver(5)
    >>> means = np.c_[np.arange(1.0, 6.0), np.ones(5)]  # y = 1 beside the goal y = 0
    >>> s.setup(means, np.tile(np.eye(2), (5, 1, 1)), np.ones(5), GoalPath([[0, 0], [10, 0]]),
    ...         np.zeros(5, int))
    >>> round(float(s.solve().prefix[0, 1]), 12)  # (1·1 + 1·0) / (1 + 1)
    0.5
    >>> s.update(lambdas=np.full(5, 3.0))
    >>> round(float(s.solve().prefix[0, 1]), 12)
    0.25
    """

    UPDATE_KEYS = (*StatefulSolver.UPDATE_KEYS, "monotone")

    def __init__(self, horizon: int, *, kernel: str = "auto", max_iter: int = 500):
        self.horizon = check_integer("horizon", horizon, low=1)
        self.kernel = kernel_in_use(kernel)
        self.max_iter = check_integer("max_iter", max_iter, low=1)
        self._data: dict[str, Any] = {}
        self._order: Order | None = None
        self._x0: FloatArray = np.zeros(0)
        # Warm start: the last solution's duals and working set, valid while the constraints
        # (assignment, anchor, monotone) are those it was solved with.
        self._duals: FloatArray | None = None
        self._working: refine_.Working | None = None
        # Local-frame arrays of the current inputs (what the kernels take).
        self._origin_: FloatArray = np.zeros(2)
        self._means: FloatArray = np.zeros((0, 2))
        self._starts: FloatArray = np.zeros((0, 2))
        self._vectors: FloatArray = np.zeros((0, 2))
        self._anchor: FloatArray = np.zeros(2)
        self._arc: float | None = None
        # The numpy path's QP terms (formulations.build) and its banded KKT object.
        self._kkt: refine_.BandedKKT | None = None
        self._pattern: build.Pattern | None = None
        self._terms: list[build.Term] = []
        self._term_px: list[FloatArray] = []
        self._qp: tuple[FloatArray, FloatArray, float] = (np.zeros(0), np.zeros(0), 0.0)
        self.setup_time = 0.0

    # -- inputs ---------------------------------------------------------------------------
    def _anchor_arc(self) -> float | None:
        d = self._data
        if not d["monotone"] or d["anchor"] is None:
            return None
        return float(project(d["goal"], d["anchor"]).arcs[0])

    def assign(self, segments: IntArray) -> None:
        """:meth:`update` of the segments alone, unchecked (the reassignment loop's step).

        ``segments`` must be int64 indices of the goal's segments, as a projection gives them.
        """
        self._data["segments"] = segments
        self._rebuild({"goal", "order"} if self._data["monotone"] else {"goal"}, check=False)
        self._duals = self._working = None

    def _rebuild(self, which: set[str], check: bool = True) -> None:
        """The local arrays and terms of the changed inputs, and the τ constraints.

        ``which`` holds ``"origin"`` (the frame moved: everything local), ``"prior"``,
        ``"goal"``, ``"smoothness"``, ``"arc"`` (the anchor's arc on G) and ``"order"``;
        ``check=False`` trusts the segments (indices of the goal's segments).
        """
        d = self._data
        seg = d["segments"]
        goal: GoalPath = d["goal"]
        if check and (seg.min() < 0 or seg.max() >= goal.num_segments):
            raise InputError("segments", f"must be in 0..{goal.num_segments - 1}")
        if "origin" in which:
            anchor = d["anchor"]
            self._origin_ = np.array(anchor if anchor is not None else d["means"][0], dtype=float)
            which |= {"prior", "goal", "smoothness"}
        origin = self._origin_
        if "prior" in which:
            self._means = d["means"] - origin
        if "goal" in which:
            self._starts = goal.starts[seg] - origin
            self._vectors = goal.vectors[seg]
        if "smoothness" in which:
            self._anchor = np.zeros(2) if d["anchor"] is None else d["anchor"] - origin
        if "arc" in which:
            self._arc = self._anchor_arc()
        if "order" in which:
            self._order = order_constraints(
                goal, seg, d["lambdas"], monotone=d["monotone"], anchor_arc=self._arc
            )
        if self.kernel != "numpy" or self._pattern is None:
            return
        h = self.horizon
        terms, px = self._terms, self._term_px
        if "prior" in which:
            terms[0] = build.prior_term_parts(self._means, *d["covariances"])
            px[0] = self._pattern.term_data(0, terms[0].values)
        if "goal" in which:
            terms[1] = build.goal_term(d["lambdas"], self._starts, self._vectors)
            px[1] = self._pattern.term_data(1, terms[1].values)
        if "smoothness" in which:
            # The local anchor is the origin, y_0 − y_0 = (+0, +0): the cached term.
            anchored = d["anchor"] is not None
            terms[2] = build.centred_smoothness_term(h, d["smoothness"], anchored)
            px[2] = build.smoothness_data(h, d["smoothness"], anchored)
        # The QP of the current terms, summed once for the solves until the next change.
        self._qp = (
            px[0] + px[1] + px[2],
            terms[0].linear + terms[1].linear + terms[2].linear,
            terms[0].constant + terms[1].constant + terms[2].constant,
        )

    def _load(self, data: dict[str, Any], y: FloatArray | None, taus: FloatArray | None) -> None:
        """Take checked inputs and a start point (local frame; default y = μ, τ = ½)."""
        self._data = data
        h = self.horizon
        if self.kernel == "numpy":
            # Per-solver buffers on the shared read-only layout and pattern of the horizon.
            self._pattern = build.pattern(h)
            self._kkt = refine_.banded_kkt(h)
            none = np.zeros(0, np.int64)
            empty = build.Term("", none, none, np.zeros(0), np.zeros(0), 0.0)
            self._terms = [empty, empty, empty]
            self._term_px = [np.zeros(0)] * 3
        self._rebuild({"origin", "arc", "order"})
        if y is None or taus is None:
            self._x0 = np.concatenate((self._means.ravel(), np.full(h, 0.5)))
        else:
            self._x0 = np.concatenate((y.ravel(), build.clip(taus, 0.0, 1.0)))
        self._duals = self._working = None

    # -- the fast path ----------------------------------------------------------------------
    def _setup(
        self, data: dict[str, Any], prefix: ArrayLike | None, taus: ArrayLike | None
    ) -> None:
        """:meth:`setup`'s own part: ``monotone`` defaults to False, the start point (μ, ½)."""
        data.setdefault("monotone", False)
        self._load(data, None, None)
        if prefix is not None and taus is not None:
            self.warm_start(prefix, taus)

    def setup_problem(
        self,
        problem: JointProblem,
        segments: IntArray,
        prefix: FloatArray | None = None,
        taus: FloatArray | None = None,
    ) -> None:
        """:meth:`setup` from a prepared :class:`JointProblem` (its inputs are checked already).

        ``prefix`` is in the problem's local frame (the frame this solver uses too).
        """
        start = time.perf_counter()
        prec = problem.precisions
        data = {
            "means": problem.trajectory.means,
            "covariances": (prec[:, 0, 0], 0.5 * (prec[:, 0, 1] + prec[:, 1, 0]), prec[:, 1, 1]),
            "lambdas": problem.lambdas,
            "goal": problem.goal,
            "segments": opt.check_update("segments", segments, self.horizon),
            "smoothness": problem.smoothness,
            "anchor": problem.anchor,
            "monotone": problem.monotone,
        }
        self._load(data, prefix, taus)
        self.setup_time = time.perf_counter() - start

    def update(self, **changes: Any) -> None:
        """Change inputs (keys of :attr:`UPDATE_KEYS`; any other is an InputError).

        The next solve starts from the last solution; its working set and duals are kept when
        the constraints did not change (``means``, ``covariances``, ``smoothness``, and
        ``lambdas`` that keep every λ_t > 0 where it was).
        """
        if not self._data:
            raise InputError("update", "call setup() before update()")
        checked = self.checked("update", changes)
        old_origin = self._origin_
        old_inert = None if self._order is None else self._order.inert
        self._data.update(checked)
        which: set[str] = set()
        if checked.keys() & {"means", "anchor"}:
            which.add("origin")
        if checked.keys() & {"means", "covariances"}:
            which.add("prior")
        if checked.keys() & {"lambdas", "goal", "segments"}:
            which.add("goal")
        if checked.keys() & {"smoothness", "anchor"}:
            which.add("smoothness")
        if checked.keys() & {"goal", "anchor", "monotone"}:
            which |= {"arc", "order"}
        if checked.keys() & {"lambdas", "segments"}:
            which.add("order")
        self._rebuild(which)
        shift = self._origin_ - old_origin
        if shift.any():
            # Keep the start point where it is in world coordinates.
            self._x0[: 2 * self.horizon] -= np.tile(shift, self.horizon)
        same_inert = old_inert is not None and np.array_equal(
            old_inert, self._data["lambdas"] <= 0.0
        )
        if checked.keys() & {"goal", "segments", "anchor", "monotone"} or not same_inert:
            self._duals = self._working = None

    def warm_start(self, prefix: ArrayLike, taus: ArrayLike) -> None:
        """Start the next solve from a prefix (world coordinates) and τ's, active set afresh."""
        if not self._data:
            raise InputError("warm_start", "call setup() before warm_start()")
        h = self.horizon
        y = np.asarray(prefix, dtype=float) - self._origin_
        t = np.asarray(taus, dtype=float)
        if y.shape != (h, 2) or t.shape != (h,) or not np.isfinite(y).all():
            raise InputError("warm_start", f"needs a finite prefix ({h}, 2) and taus ({h},)")
        if not np.isfinite(t).all():
            raise InputError("warm_start", "needs finite taus")
        self.warm_start_local(y, t)

    def warm_start_local(self, prefix: FloatArray, taus: FloatArray) -> None:
        """:meth:`warm_start` in the solver's local frame (centred on the anchor, else μ_1)."""
        self._x0 = np.concatenate((prefix.ravel(), build.clip(taus, 0.0, 1.0)))
        self._duals = self._working = None

    @property
    def origin(self) -> FloatArray:
        """The centre of the local frame (world): the anchor, else μ_1."""
        return self._origin_.copy()

    def solve(self) -> BandedSolution:
        """Solve exactly from the start point; the solution starts the next solve."""
        if not self._data or self._order is None:
            raise InputError("solve", "call setup() before solve()")
        start = time.perf_counter()
        h = self.horizon
        order = self._order
        if order.error:
            return self._failed(Status.INFEASIBLE, order.error, 0, math.nan, False, start)
        if self.kernel == "numba":
            x, code, iters, kkt, duals, work, objective, primal = self._solve_numba(order)
        else:
            x, code, iters, kkt, duals, work, objective, primal = self._solve_numpy(order)
        if code == 2 or not np.isfinite(x).all():
            return self._failed(
                Status.SOLVER_ERROR, "the banded factorisation failed", iters, kkt, primal, start
            )
        status, message = Status.OPTIMAL, ""
        if code == 1:
            status = Status.MAX_ITERATIONS
            message = f"active set still changing after max_iter = {self.max_iter} iterations"
        taus = build.clip(x[2 * h :], order.lower, order.upper)
        if self._data["monotone"] and order.inert.any():
            _place_inert(order, self._data["goal"], self._data["segments"], taus)
        x[2 * h :] = taus
        self._x0 = x.copy()  # the returned x stays the caller's
        self._duals, self._working = duals, work
        return BandedSolution(
            prefix=x[: 2 * h].reshape(h, 2) + self._origin_,
            taus=taus,
            status=status,
            iterations=iters,
            solve_time=time.perf_counter() - start,
            x=x,
            objective=objective,
            kkt=kkt,
            message=message,
            kernel=self.kernel,
            primal=primal,
        )

    def _failed(
        self, status: Status, message: str, iters: int, kkt: float, primal: bool, start: float
    ) -> BandedSolution:
        h = self.horizon
        return BandedSolution(
            np.full((h, 2), np.nan), np.full(h, np.nan), status, iters,
            time.perf_counter() - start, np.full(3 * h, np.nan), math.nan, kkt, message,
            self.kernel, primal,
        )  # fmt: skip

    def _solve_numpy(self, order: Order) -> tuple[Any, ...]:
        assert self._kkt is not None and self._pattern is not None
        px, q, constant = self._qp
        out = self._kkt.refine(
            px,
            q,
            self._x0,
            duals=self._duals,
            max_iter=_PDAS_STEPS,
            lower=order.lower,
            upper=order.upper,
            pairs=order.pairs,
            working=self._working,
            primal_iter=self.max_iter,
        )
        code = 2 if out.error else (0 if out.ok else 1)
        objective = math.nan
        if code != 2:
            g = out.gradient
            if g is None:
                g = self._kkt.gradient_original(px, q, out.x)
            objective = 0.5 * float(np.dot(out.x, g + q)) + constant  # x @ (g + q)
        work = out.working
        primal = work is not None and work.pairs.size > 0 and bool(work.pairs.any())
        return out.x, code, out.iterations, out.kkt, out.duals, out.working, objective, primal

    def _solve_numba(self, order: Order) -> tuple[Any, ...]:
        nb = _numba()
        assert nb is not None
        d = self._data
        p00, p01, p11 = d["covariances"]
        h = self.horizon
        m = order.pairs.shape[0]
        work = self._working
        warm = work is not None and work.pairs.shape == (m,)
        if work is not None and warm:
            wl, wu, wp = work.lower.copy(), work.upper.copy(), work.pairs.copy()
        else:
            wl, wu, wp = np.zeros(h, bool), np.zeros(h, bool), np.zeros(m, bool)
        has_duals = self._duals is not None
        duals = self._duals if self._duals is not None else np.zeros(h)
        x, code, iters, kkt, duals, objective, primal = nb.solve_qp(
            self._means, p00, p01, p11, d["lambdas"], self._starts, self._vectors,
            d["smoothness"], self._anchor, d["anchor"] is not None, self._x0, order.lower,
            order.upper, order.s, order.u, duals, has_duals, wl, wu, wp, warm, _PDAS_STEPS,
            self.max_iter,
        )  # fmt: skip
        work = refine_.Working(wl, wu, wp)
        return x, int(code), int(iters), float(kkt), duals, work, float(objective), bool(primal)


def _in_order(order: Order) -> bool:
    return not order.error


def _start(problem: JointProblem) -> tuple[IntArray, FloatArray, FloatArray]:
    """The loop's first assignment, τ's and prefix (local frame).

    The exact per-waypoint solution; under monotone progress, when that assignment is out of
    order, the exact monotone optimum without smoothness (:mod:`formulations.monotone`), which
    is the answer itself for w = 0.
    """
    first = problem.start
    if not problem.monotone:
        return first.segments, first.taus, problem.start_prefix
    anchor_arc = None
    if problem.anchor is not None:
        anchor_arc = float(project(problem.goal, problem.anchor).arcs[0])
    order = order_constraints(
        problem.goal, first.segments, problem.lambdas, monotone=True, anchor_arc=anchor_arc
    )
    if _in_order(order):
        return first.segments, first.taus, problem.start_prefix
    from formulations.monotone import solve_monotone

    sol = solve_monotone(replace(problem, smoothness=0.0, turn_radius=None))
    return sol.segments, sol.taus, sol.prefix - problem.origin


def _solve_compiled(
    problem: JointProblem, options: dict[str, Any], start: float
) -> JointResult | None:
    """The loop of :func:`solve` as one compiled call (no order pairs: not monotone).

    None when us_core's projection of the last prefix disagrees with the kernel's (a tie the
    two broke differently): :func:`solve` then runs the loop in Python.
    """
    return banded_compiled.solve_one(problem, options, start)


# The loop of solve() without numba and order pairs (never None; the tests replace it by one
# that is, to run the Python loop instead).
_solve_numpy_loop = banded_compiled.solve_numpy


def solve_batch(
    problems: list[JointProblem],
    options: dict[str, Any],
    setup_share: float = 0.0,
    stitched: StitchedBatch | None = None,
) -> list[JointResult]:
    """:func:`solve` of each problem, the compiled loops of all of them in one call.

    The same results as one :func:`solve` each (:func:`formulations.banded_compiled.solve_many`);
    problems under monotone progress, without the compiled kernel, or whose compiled outcome is
    refused, go through :func:`solve`. ``setup_time`` of each result adds ``setup_share``.
    ``stitched``: the problems' exact stitch as one run (``us_core.stitch.StitchedBatch``).
    """
    fast: list[JointResult | None] = [None] * len(problems)
    if kernel_in_use(options["kernel"]) == "numba":
        fast = banded_compiled.solve_many(problems, options, setup_share, stitched)
    final: list[JointResult] = []
    for p, r in zip(problems, fast, strict=True):
        if r is None:
            r = solve(p, options)
            r = with_setup_time(r, setup_share)
        final.append(r)
    return final


def solve(problem: JointProblem, options: dict[str, Any]) -> JointResult:
    """Run the reassignment loop with one :class:`BandedJointSolver` (module docstring).

    With the compiled kernel and no monotone progress, the whole loop is one compiled call
    (:mod:`formulations._banded_loop_numba`); J is then summed by that kernel (the formula of
    :func:`formulations.build.objective`, to rounding). With a turn radius, the loop's
    outcome (R-free, exact) starts the convex mode of :mod:`formulations.turn_convex`
    (:func:`~formulations.turn_convex.solve_after`, its steps those of ``osqp``'s mode).
    """
    start = time.perf_counter()
    kernel = _in_use(options["kernel"])
    if not problem.monotone and kernel == "numpy" and problem.turn_radius is None:
        loop_result = _solve_numpy_loop(problem, options, start)
        if loop_result is not None:
            return loop_result
    if not problem.monotone and kernel == "numba":
        if problem.turn_radius is None:
            fast = _solve_compiled(problem, options, start)
            if fast is not None:
                return fast
        else:
            loop = banded_compiled.outcome_one(problem, options, start)
            if loop is not None:
                return _turned(problem, loop[0], loop[1], options, kernel)
    solver = BandedJointSolver(problem.horizon, kernel=kernel, max_iter=options["max_iter"])
    seg0, tau0, prefix0 = _start(problem)
    solver.setup_problem(problem, seg0, prefix0, tau0)
    setup_time = time.perf_counter() - start
    current = [seg0]
    first = [True]

    def solve_fixed(segments: IntArray, warm: FloatArray, taus: FloatArray) -> reassign.Round:
        t0 = time.perf_counter()
        # The first round normally starts where setup_problem put the solver already.
        loaded = first[0] and warm is prefix0 and taus is tau0
        first[0] = False
        if segments.shape != current[0].shape or not (segments == current[0]).all():
            solver.assign(segments)
            current[0] = segments
            loaded = False
        if not loaded:
            solver.warm_start_local(warm, taus)
        sol = solver.solve()
        ok = sol.status.has_solution
        return reassign.Round(
            sol.status,
            sol.x[: 2 * problem.horizon].reshape(-1, 2) if ok else None,
            sol.taus if ok else None,
            sol.iterations,
            time.perf_counter() - t0,
            sol.message,
            extras={"kkt": sol.kkt, "primal": sol.primal},
            reported=sol.objective,
            # The solver's a_k − origin and d_k of these segments: problem.segment_arrays'.
            goal_points=solver._starts + sol.taus[:, None] * solver._vectors if ok else None,
        )

    outcome = reassign.run(
        problem,
        solve_fixed,
        max_rounds=options["max_rounds"],
        segments=seg0,
        taus=tau0,
        prefix=prefix0,
    )
    if problem.turn_radius is not None:
        return _turned(problem, outcome, setup_time, options, solver.kernel)
    return reassign.finish(problem, outcome, "banded", setup_time, {"kernel": solver.kernel})


def _turned(
    problem: JointProblem,
    outcome: reassign.LoopOutcome,
    setup_time: float,
    options: dict[str, Any],
    kernel: str,
) -> JointResult:
    """The convex turn-radius mode from the R-free loop's ``outcome``, as ``osqp`` runs it."""
    step_for = turn_convex.qp_step(problem, "banded")
    extras = {"kernel": kernel}
    return turn_convex.solve_after(
        problem, outcome, "banded", setup_time, step_for, options, extras
    )
