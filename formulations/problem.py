"""The joint problem of one actor, validated and moved to a local frame (CONTRACT §3).

:func:`prepare` runs ``us_core.stitch(..., method="exact")`` once: it gives the paper's scores,
breakaway and λ_t, and the exact per-waypoint solution, whose goal assignment starts every
back-end. Nothing of ``us_core`` is re-implemented here.

Local frame: every back-end solves in coordinates centred on the actor (the anchor y_0 when
given, else the first mean μ_1). In raw map coordinates (x ≈ 1000 m) the constant and linear
parts of the QP dwarf its curvature, and a first-order solver's relative tolerances then leave
J far off; J is invariant under the translation, so nothing else changes.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

import us_core
from formulations.build import Order, clip, objective, order_bounds
from formulations.options import check_smoothness
from us_core import ActorShape, GaussianTrajectory, GoalPath, InputError, StitchParams
from us_core.geometry import Projection, project, project_indices, project_indices_seeded
from us_core.inputs import COORDINATE_LIMIT, as_points
from us_core.validation import check_bool, check_positive

if TYPE_CHECKING:
    from formulations.monotone import MonotoneSolution, Ordered

__all__ = [
    "Assignment",
    "JointProblem",
    "check_anchor",
    "from_stitch",
    "from_stitch_many",
    "prepare",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class Assignment:
    """Goal points on assigned segments: g_t = a_k + τ_t(b_k − a_k), world coordinates."""

    segments: IntArray
    taus: FloatArray
    goal_points: FloatArray


@dataclass(frozen=True, eq=False)
class JointProblem:
    """One actor's joint program, with the local-frame arrays every back-end uses.

    Attributes
    ----------
    trajectory, goal, params
        The validated inputs (world coordinates).
    smoothness : float
        0 ≤ w ≤ ``options.SMOOTHNESS_LIMIT``.
    turn_radius : float or None
        R > 0 [m].
    anchor : (2,) or None
        y_0, world coordinates.
    origin : (2,)
        Centre of the local frame: the anchor, else μ_1.
    means : (H, 2)
        μ_t − origin.
    covariances, precisions : (H, 2, 2)
    lambdas : (H,)
        λ_t of the paper's schedule.
    stitched : us_core.StitchResult
        The exact per-waypoint solution (the starting point).
    plugins : tuple of callables
        The user's plug-in constraints and cost terms (see :mod:`formulations.cvxpy_`).
    monotone : bool
        Whether the goal points must advance along G: σ(g_1) ≤ … ≤ σ(g_H), after σ(Π_G(y_0))
        where anchored. Then the start is the exact monotone optimum without smoothness
        (:mod:`formulations.monotone`), the reassignment keeps the order
        (:meth:`reassign`), and the order is audited.
    """

    trajectory: GaussianTrajectory
    goal: GoalPath
    params: StitchParams
    smoothness: float
    turn_radius: float | None
    anchor: FloatArray | None
    origin: FloatArray
    means: FloatArray
    covariances: FloatArray
    precisions: FloatArray
    lambdas: FloatArray
    stitched: us_core.StitchResult
    plugins: tuple[Callable[..., Any], ...] = ()
    monotone: bool = False

    @property
    def horizon(self) -> int:
        """H."""
        return self.trajectory.horizon

    @property
    def anchor_local(self) -> FloatArray | None:
        """y_0 − origin (the zero vector) or None."""
        return None if self.anchor is None else self.anchor - self.origin

    @functools.cached_property
    def anchor_position(self) -> tuple[int, float] | None:
        """(k_0, τ_0) of Π_G(y_0), or None without an anchor.

        A point on an interior vertex is on the later segment (τ_0 = 0); under monotone
        progress an assignment is in order when k_1 ≥ k_0.
        """
        if self.anchor is None:
            return None
        from formulations.monotone import anchor_position

        k0, tau0, _ = anchor_position(self.goal, self.anchor)
        return k0, tau0

    @functools.cached_property
    def anchor_arc(self) -> float | None:
        """σ(Π_G(y_0)) [m] (the Euclidean projection, ties to the smallest arc), or None."""
        return None if self.anchor is None else float(project(self.goal, self.anchor).arcs[0])

    @functools.cached_property
    def monotone_start(self) -> MonotoneSolution:
        """The exact monotone optimum without smoothness and turn radius (the monotone start).

        With w_smooth = 0 and no turn radius it is the answer; otherwise a point in order
        from which the reassignment loop goes on.
        """
        from formulations.monotone import _solve

        return _solve(self)

    @property
    def start(self) -> Assignment:
        """The starting assignment: the exact per-waypoint one, or the exact monotone one."""
        if self.monotone:
            m = self.monotone_start
            return Assignment(m.segments, m.taus, m.goal_points)
        s = self.stitched
        seg = s.segments
        tau = clip((s.arcs - self.goal.arcs[seg]) / self.goal.lengths[seg], 0.0, 1.0)
        return Assignment(seg, tau, s.goal_points)

    @property
    def start_prefix(self) -> FloatArray:
        """The prefix of :attr:`start`, local frame."""
        if self.monotone:
            return self.monotone_start.prefix - self.origin
        return self.stitched.prefix - self.origin

    def segment_arrays(self, segments: IntArray) -> tuple[FloatArray, FloatArray]:
        """Local starts a_k − origin and vectors d_k of the assigned segments, (H, 2) each."""
        return self.goal.starts[segments] - self.origin, self.goal.vectors[segments]

    def goal_points_local(self, segments: IntArray, taus: FloatArray) -> FloatArray:
        """g_t − origin for an assignment."""
        a, d = self.segment_arrays(segments)
        return a + taus[:, None] * d

    def reassign(self, prefix: FloatArray) -> Projection:
        """Best goal points for a fixed prefix (world coordinates), in order when monotone.

        With y fixed, J's goal part Σ λ_t‖y_t − g_t‖² is separable and least at the Euclidean
        projection g_t = Π_G(y_t) (ties to the smallest arc), so this step never raises J.
        Under monotone progress the least goal points in order are the exact dynamic program
        of :func:`formulations.monotone.ordered_projection`: never out of order, and never
        raising J either (the current goal points are one choice in order). ``values`` are
        the squared distances ‖y_t − g_t‖².
        """
        if not self.monotone:
            return project(self.goal, prefix)
        y = np.asarray(prefix, dtype=float)
        o = self._ordered(y)
        points = self.goal.starts[o.segments] + o.taus[:, None] * self.goal.vectors[o.segments]
        values = np.einsum("ti,ti->t", y - points, y - points)
        return Projection(points, o.arcs, o.segments, o.taus, values)

    def reassigned(
        self, prefix: FloatArray, seeds: IntArray | None = None
    ) -> tuple[IntArray, FloatArray]:
        """The segments and τ's of :meth:`reassign` (the reassignment loop's step), alone.

        The same numbers without the points, arcs and distances that the loop does not use
        (the projection kernel of :func:`us_core.geometry.project`, its input checked alike).
        ``seeds``: segments for the compiled search to try first (the assignment to check;
        without monotone progress), which find the same numbers sooner.
        """
        if self.monotone:
            o = self._ordered(np.asarray(prefix, dtype=float))
            return o.segments, o.taus
        y = np.asarray(prefix)
        if not (
            y.dtype == np.float64
            and y.shape == (self.horizon, 2)
            and np.abs(y).max(initial=0.0) <= COORDINATE_LIMIT
        ):
            y = as_points("points", prefix)  # what project() checks (and its error)
        if seeds is not None:
            return project_indices_seeded(self.goal, y, seeds)
        return project_indices(self.goal, y)

    def _ordered(self, prefix: FloatArray) -> Ordered:
        """:func:`formulations.monotone.ordered_projection` of a world prefix."""
        from formulations.monotone import ordered_projection

        at = self.anchor_position
        anchor = (0, 0.0, None) if at is None else (at[0], at[1], self.anchor_arc)
        return ordered_projection(self.goal, prefix, self.lambdas, anchor)

    def order(self, segments: IntArray) -> Order | None:
        """The order rows of an assignment under monotone progress (None without)."""
        if not self.monotone:
            return None
        return order_bounds(segments, self.anchor_position)

    def local_objective(self, prefix_local: FloatArray, goal_local: FloatArray) -> float:
        """J from local-frame arrays."""
        return objective(
            prefix_local,
            goal_local,
            self.means,
            self.precisions,
            self.lambdas,
            smoothness=self.smoothness,
            anchor=self.anchor_local,
        )


def check_anchor(name: str, value: ArrayLike, index: int | None = None) -> FloatArray:
    """y_0 as a finite point (2,); an InputError naming ``name`` (and the actor) otherwise."""
    try:
        y0 = us_core.inputs.as_points(name, value)
    except InputError as e:
        if index is None:
            raise
        # as_points names the coordinate; in a batch the actor's index is the one to name.
        where = "" if e.index is None else f" (coordinate {e.index})"
        raise InputError(name, e.message + where, index) from None
    if y0.shape[0] != 1:
        raise InputError(name, f"must be one point (2,), got {y0.shape[0]} points", index)
    return y0[0]


def prepare(
    trajectory: GaussianTrajectory,
    goal: GoalPath,
    polygons: ArrayLike | None = None,
    *,
    shape: ActorShape | None = None,
    params: StitchParams | None = None,
    smoothness: float = 0.0,
    turn_radius: float | None = None,
    anchor: ArrayLike | None = None,
    plugins: tuple[Callable[..., Any], ...] = (),
    monotone: bool = False,
) -> JointProblem:
    """Validate the inputs and build the :class:`JointProblem` (see the module docstring).

    Raises
    ------
    InputError
        As ``us_core.stitch`` for the trajectory, goal, footprints and params; and for
        ``smoothness`` < 0, ``turn_radius`` ≤ 0, an ``anchor`` that is not a finite point and
        ``monotone`` not a bool.
    """
    w = check_smoothness(smoothness)
    ordered = check_bool("monotone", monotone)
    radius = None if turn_radius is None else check_positive("turn_radius", turn_radius)
    y0 = None
    if anchor is not None:
        y0 = check_anchor("anchor", anchor)
    if not isinstance(trajectory, GaussianTrajectory):
        raise InputError(
            "trajectory", f"must be a GaussianTrajectory, got {type(trajectory).__name__}"
        )
    if not isinstance(goal, GoalPath):
        raise InputError("goal", f"must be a GoalPath, got {type(goal).__name__}")
    params = us_core.inputs.DEFAULT_PARAMS if params is None else params
    stitched = us_core.stitch(
        trajectory, goal, polygons, shape=shape, params=params, method="exact"
    )
    return from_stitch(
        trajectory,
        goal,
        params,
        stitched,
        smoothness=w,
        turn_radius=radius,
        anchor=y0,
        plugins=tuple(plugins),
        monotone=ordered,
    )


def from_stitch(
    trajectory: GaussianTrajectory,
    goal: GoalPath,
    params: StitchParams,
    stitched: us_core.StitchResult,
    *,
    smoothness: float,
    turn_radius: float | None,
    anchor: FloatArray | None,
    plugins: tuple[Callable[..., Any], ...],
    monotone: bool,
) -> JointProblem:
    """The :class:`JointProblem` of checked inputs and their exact stitch (the local frame)."""
    origin = (anchor if anchor is not None else trajectory.means[0]).copy()
    return _problem(
        trajectory, goal, params, smoothness, turn_radius, anchor, origin,
        trajectory.means - origin, stitched, plugins, monotone,
    )  # fmt: skip


def from_stitch_many(
    trajectories: list[GaussianTrajectory],
    goals: list[GoalPath],
    params: StitchParams,
    stitched: list[us_core.StitchResult],
    *,
    smoothness: float,
    turn_radius: float | None,
    anchors: list[FloatArray | None],
    monotone: bool,
    means: FloatArray | None = None,
) -> list[JointProblem]:
    """:func:`from_stitch` of many actors (no plug-ins), their origins and local means at once.

    ``means``: the actors' means padded into one (A, H, 2) array (``us_core``'s batch's), else
    each trajectory's. The same floats as one :func:`from_stitch` each (origin and μ_t − origin
    by the same operations), the arrays views of one array per batch.
    """
    origins = np.array(
        [a if a is not None else tr.means[0] for a, tr in zip(anchors, trajectories, strict=True)],
        dtype=float,
    )
    if means is None:
        local = [tr.means - o for tr, o in zip(trajectories, origins, strict=True)]
    else:
        padded = means - origins[:, None, :]
        local = [padded[i, : tr.horizon] for i, tr in enumerate(trajectories)]
    return [
        _problem(tr, g, params, smoothness, turn_radius, a, o, m, s, (), monotone)
        for tr, g, a, o, m, s in zip(
            trajectories, goals, anchors, origins, local, stitched, strict=True
        )
    ]


def _problem(
    trajectory: GaussianTrajectory,
    goal: GoalPath,
    params: StitchParams,
    smoothness: float,
    turn_radius: float | None,
    anchor: FloatArray | None,
    origin: FloatArray,
    means: FloatArray,
    stitched: us_core.StitchResult,
    plugins: tuple[Callable[..., Any], ...],
    monotone: bool,
) -> JointProblem:
    """``JointProblem(...)`` of these fields, set at once.

    Not by the dataclass constructor's 14 guarded assignments (about 2 µs of a problem).
    """
    new = object.__new__(JointProblem)
    new.__dict__.update(
        {
            "trajectory": trajectory,
            "goal": goal,
            "params": params,
            "smoothness": smoothness,
            "turn_radius": turn_radius,
            "anchor": anchor,
            "origin": origin,
            "means": means,
            "covariances": trajectory.covariances,
            "precisions": trajectory.precisions,
            "lambdas": stitched.lambdas,
            "stitched": stitched,
            "plugins": plugins,
            "monotone": monotone,
        }
    )
    return new
