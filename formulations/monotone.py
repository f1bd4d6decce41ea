"""The exact monotone optimum of the joint program without smoothness or turn radius (CONTRACT §3).

With w_smooth = 0 and no turn radius, J separates over the waypoints once the goal points are
chosen: minimising over y_t for a fixed goal point g = G(σ) leaves

    h_t(σ) = min_y (y − μ_t)ᵀΣ_t⁻¹(y − μ_t) + λ_t‖y − g‖² = (g − μ_t)ᵀW_t(g − μ_t),
    W_t = (Σ_t + I/λ_t)⁻¹ = λ_t(I + λ_tΣ_t)⁻¹        (W_t = 0 for λ_t = 0),

and on segment k, g = a_k + τ(b_k − a_k) with τ ∈ [0, 1], h_t is the convex quadratic
r + q·(τ − u)² with q = dᵀW_td, u = −dᵀW_t(a_k − μ_t)/q and r = h_t(u) (vertex form,
:func:`vertex_quadratics`), d = b_k − a_k. *Monotone progress* asks σ_1 ≤ σ_2 ≤ … ≤ σ_H, and
σ(Π_G(y_0)) ≤ σ_1 when an anchor y_0 is given, so the monotone optimum is the dynamic program

    V_1(σ) = h_1(σ) on [σ_0, L],    V_t(σ) = h_t(σ) + min_{σ_0 ≤ σ' ≤ σ} V_{t−1}(σ'),
    J* = min_σ V_H(σ),

with σ_0 = 0 without an anchor and L the path length.

Exact representation
--------------------
Every V_t is held exactly as a continuous piecewise-quadratic function: a sorted list of pieces,
each on an interval [τ_lo, τ_hi] of one segment k with coefficients (r, q, u) of r + q·(τ − u)²,
q ≥ 0 (a constant where q = 0). Nothing is sampled. The vertex form keeps every number of the
size of the values: the expanded c0 = (a_k − μ_t)ᵀW_t(a_k − μ_t) is of the size of
‖a_k − μ_t‖², 10⁴ times J beside a long segment, and adding such terms over H stages cancels
all but a few digits of a small J; a sum of vertex forms adds terms ≥ 0 only
(:func:`add_vertex`). The running minimum of such a function is again piecewise quadratic: on
a piece, with P the least value of all earlier pieces and v the piece's own least point (its
vertex clamped to the interval), it is the constant P up to the point x where the piece first
falls below P, the piece itself on [x, v], and the constant q(v) on [v, τ_hi] (the whole piece
is the constant P when it never falls below P); x = u − √((P − r)/q), the smaller root of
q(τ) = P. Adjacent pieces of one segment with equal coefficients are merged, zero-width pieces
dropped, and adding h_t keeps the pieces (they never straddle a vertex), so each stage costs
O(pieces) numpy operations with no loop over pieces. Where a record runs on into the next
piece, that piece's crossing is its left end exactly (the function is continuous), so rounding
never splits off slivers.

Backtracking: σ_H is the least point of V_H (the first piece's, on ties). Each piece of the
running minimum remembers where its value is attained, the least point of an earlier piece for
a constant part and the point itself where the minimum is the function, so σ_{t−1}, the
smallest least point of V_{t−1} over σ' ≤ σ_t, is read off in O(1) per stage. Then
y_t = (Σ_t⁻¹ + λ_tI)⁻¹(Σ_t⁻¹μ_t + λ_tg_t) and J is recomputed from the arrays.

Piece counts: stage t holds the segments after σ_0 plus the breakpoints its running minima have
kept. Following a lane each stage adds one, K + t − 1 pieces at stage t (149 at H = 60, K = 90);
:attr:`MonotoneSolution.pieces` reports the total and :attr:`MonotoneSolution.max_pieces` the
largest stage.

Conventions
-----------
- A goal point exactly on an interior vertex is reported on the later segment with τ = 0 (the
  contract's convention for the normal at a vertex); the path's end point is on the last segment
  with τ = 1. Segments are then non-decreasing, τ non-decreasing within a segment, and the arcs
  σ_t = σ_k + τ_t·L_k non-decreasing exactly (no rounding can reorder them).
- A waypoint with λ_t = 0 costs nothing for any goal point (y_t = μ_t); the tie rule gives it its
  predecessor's goal point (σ_0, or the path's start without an anchor, for leading ones).
- σ_0 is the Euclidean projection of the anchor (ties to the smallest arc, as
  :func:`us_core.geometry.project`); an anchor projecting onto the path's end forces every
  σ_t = L.

Examples
--------
>>> import numpy as np
>>> from us_core import GaussianTrajectory, GoalPath
>>> t = np.arange(1, 31) * 0.1
>>> traj = GaussianTrajectory(np.c_[8 * t, 0.5 + 0 * t], np.tile(np.eye(2), (30, 1, 1)))
>>> sol = monotone_exact(traj, GoalPath([[0, 0], [10, 0], [30, 0]]))
>>> bool(np.all(np.diff(sol.arcs) >= 0)), sol.prefix.shape
(True, (30, 2))
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formulations.build import objective
from formulations.problem import JointProblem, prepare
from us_core import ActorShape, GaussianTrajectory, GoalPath, InputError, StitchParams
from us_core.geometry import project
from us_core.solvers import closed_form

__all__ = [
    "USE_NUMBA",
    "MonotoneSolution",
    "Ordered",
    "add_vertex",
    "anchor_position",
    "dynamic_program",
    "monotone_exact",
    "ordered_projection",
    "segment_quadratics",
    "solve_monotone",
    "vertex_quadratics",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class MonotoneSolution:
    """The exact monotone optimum of one actor's joint program (w_smooth = 0, no turn radius).

    Attributes
    ----------
    prefix : (H, 2)
        y_t, world coordinates [m].
    goal_points : (H, 2)
        g_t = a_k + τ_t(b_k − a_k), world coordinates [m].
    segments : (H,) int
        k_t, non-decreasing.
    taus : (H,)
        τ_t ∈ [0, 1], non-decreasing within a segment.
    arcs : (H,)
        σ_t = σ_{k_t} + τ_t·L_{k_t} [m], non-decreasing.
    objective : float
        J recomputed from ``prefix`` and ``goal_points`` by the formula of CONTRACT §3.
    dp_objective : float
        min V_H, the dynamic program's value (equal to ``objective`` up to rounding).
    anchor_arc : float or None
        σ_0 = σ(Π_G(y_0)) when an anchor is given [m].
    pieces : int
        Quadratic pieces over all stages V_1..V_H.
    max_pieces : int
        Pieces of the largest stage.
    """

    prefix: FloatArray
    goal_points: FloatArray
    segments: IntArray
    taus: FloatArray
    arcs: FloatArray
    objective: float
    dp_objective: float
    anchor_arc: float | None
    pieces: int
    max_pieces: int


def _least(p: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Each piece's smallest least point v in [lo, hi] and its value; ``p`` (5, n), vertex form."""
    lo, hi, r, q, u = p
    v = np.where(q > 0.0, np.clip(u, lo, hi), lo)
    return v, r + q * (v - u) ** 2


def add_vertex(
    r: FloatArray, q: FloatArray, u: FloatArray, r2: FloatArray, q2: FloatArray, u2: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The sum of r + q·(τ − u)² and r2 + q2·(τ − u2)² in vertex form (all terms ≥ 0).

    q' = q + q2, u' = (q·u + q2·u2)/q', r' = r + r2 + (q·q2/q')·(u − u2)²; where one of the
    two is a constant (q = 0) the vertex is the other's exactly.
    """
    qs = q + q2
    pos = qs > 0.0
    safe = np.where(pos, qs, 1.0)
    us = np.where(q2 == 0.0, u, np.where(q == 0.0, u2, (q * u + q2 * u2) / safe))
    rs = r + r2 + np.where(pos, (q * q2 / safe) * (u - u2) ** 2, 0.0)
    return rs, qs, us


def goal_weights(lambdas: FloatArray, covariances: FloatArray) -> FloatArray:
    """W_t = (Σ_t + I/λ_t)⁻¹ = λ_t(I + λ_tΣ_t)⁻¹ as rows (w00, w01, w11), (H, 3); 0 for λ_t = 0.

    (I + λΣ)⁻¹ in closed form, times λ.
    """
    lam = lambdas
    cov = covariances
    m00 = 1.0 + lam * cov[:, 0, 0]
    m11 = 1.0 + lam * cov[:, 1, 1]
    m01 = 0.5 * lam * (cov[:, 0, 1] + cov[:, 1, 0])
    scale = lam / (m00 * m11 - m01 * m01)
    return np.stack((scale * m11, -scale * m01, scale * m00), axis=1)


def vertex_quadratics(
    weights: FloatArray, centres: FloatArray, starts: FloatArray, vectors: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The quadratics (a_k + τd_k − c_t)ᵀW_t(a_k + τd_k − c_t) as r + q·(τ − u)²: r, q, u (H, K).

    ``weights`` (H, 3) holds (w00, w01, w11) per waypoint (:func:`goal_weights`), ``starts``
    and ``vectors`` (K, 2) the segments' a_k and d_k in the frame of the centres c_t (H, 2).
    q = dᵀW_td is the curvature, u = −dᵀW_t(a_k − c_t)/q the vertex (in τ, on the segment's
    line, possibly outside [0, 1]) and r = ρᵀW_tρ with ρ = a_k + u·d_k − c_t the value there,
    computed as the quadratic form of the residual ρ. Unlike c0 = (a_k − c_t)ᵀW_t(a_k − c_t),
    of the size of ‖a_k − c_t‖² (10⁴ times J on a long segment), every number is of the size
    of h near its minimum, so nothing cancels when the dynamic program adds them. Where q = 0
    (λ_t = 0) h is 0: r = q = u = 0.
    """
    w00, w01, w11 = (weights[:, i : i + 1] for i in range(3))
    dx, dy = vectors.T  # (K,)
    ex = starts[:, 0] - centres[:, :1]  # (H, K)
    ey = starts[:, 1] - centres[:, 1:]
    wdx = w00 * dx + w01 * dy
    wdy = w01 * dx + w11 * dy
    q = dx * wdx + dy * wdy
    u = np.zeros_like(q)
    np.divide(-(ex * wdx + ey * wdy), q, out=u, where=q > 0.0)
    rx = ex + u * dx
    ry = ey + u * dy
    r = w00 * rx * rx + 2.0 * w01 * rx * ry + w11 * ry * ry
    return r, q, u


def segment_quadratics(problem: JointProblem) -> tuple[FloatArray, FloatArray, FloatArray]:
    """h_t on every segment in vertex form, local frame: r, q, u of shape (H, K).

    h_t(a_k + τd_k) = r[t, k] + q[t, k]·(τ − u[t, k])² with W_t = λ_t(I + λ_tΣ_t)⁻¹
    (:func:`vertex_quadratics`); all zero where λ_t = 0.
    """
    weights = goal_weights(problem.lambdas, problem.covariances)
    starts = problem.goal.starts - problem.origin
    return vertex_quadratics(weights, problem.means, starts, problem.goal.vectors)


def _prefix_min(seg: IntArray, p: FloatArray) -> tuple[IntArray, FloatArray, FloatArray]:
    """The running minimum σ ↦ min over σ' ≤ σ of f, exactly, as pieces (module docstring).

    Parameters
    ----------
    seg : (n,) int
        Segment of each piece of f.
    p : (5, n)
        Rows τ_lo, τ_hi, r, q, u of f's pieces (vertex form), sorted along the path and
        contiguous.

    Returns
    -------
    seg, p
        The running minimum's pieces, in the same form.
    marks : (3, m)
        For each of its pieces, where the minimum is attained, for the backtracking: the
        index of f's piece holding the least point and that point's τ (the first for a
        constant piece; −1 where the minimum is f itself there), and the index of f's piece
        the piece comes from.
    """
    n = p.shape[1]
    lo, hi, r, q, u = p
    v, m = _least(p)
    prev = np.empty(n)
    prev[0] = np.inf
    np.minimum.accumulate(m[:-1], out=prev[1:])
    new = m < prev  # the piece sets a new record somewhere
    idx = np.arange(n, dtype=float)
    record = np.maximum.accumulate(np.where(new, idx, 0.0))
    before = np.empty(n)  # the record an earlier piece set (P's least point)
    before[0] = 0.0
    before[1:] = record[:-1]
    excess = r + q * (lo - u) ** 2 - prev  # ≥ 0 up to rounding, −inf on the first piece
    # Where the previous piece's record reaches its right end, the running minimum is attained
    # at this piece's left end (f is continuous), so the excess is 0: taking it as computed
    # would split off slivers of rounding width.
    follows = np.zeros(n, dtype=bool)
    follows[1:] = new[:-1] & (v[:-1] == hi[:-1])
    # The crossing x = u − √((P − r)/q) where the piece starts above P (so q > 0).
    rising = new & (excess > 0.0) & ~follows
    with np.errstate(divide="ignore", invalid="ignore"):
        drop = np.sqrt(np.where(rising, np.maximum(prev - r, 0.0) / q, 0.0))
    x = np.where(new, np.where(rising, np.clip(u - drop, lo, v), lo), hi)
    vb = np.where(new, v, hi)
    zero = np.zeros(n)
    none = np.full(n, -1.0)
    # Each piece of f gives [lo, x] at the earlier minimum P, [x, v] f itself, [v, hi] at q(v).
    parts = np.array(
        [
            [lo, x, vb],
            [x, vb, hi],
            [prev, r, m],
            [zero, q, zero],
            [zero, u, zero],
            [before, none, idx],
            [v[before.astype(np.int64)], zero, v],
            [idx, idx, idx],
        ]
    )
    parts = parts.transpose(0, 2, 1).reshape(8, 3 * n)
    segs = np.repeat(seg, 3)
    keep = parts[1] > parts[0]
    parts, segs = parts[:, keep], segs[keep]
    # Merge runs of one segment with equal coefficients (the constant runs of the minimum;
    # equal constants come from the same record, so their marks agree).
    k = segs.shape[0]
    start = np.ones(k, dtype=bool)
    start[1:] = (segs[1:] != segs[:-1]) | (parts[2:5, 1:] != parts[2:5, :-1]).any(axis=0)
    first = np.flatnonzero(start)
    out = parts[:, first]
    last = np.empty_like(first)
    last[:-1] = first[1:] - 1
    last[-1] = k - 1
    out[1] = parts[1, last]
    return segs[first], out[:5], out[5:]


def _check_problem(problem: object) -> JointProblem:
    if not isinstance(problem, JointProblem):
        raise InputError("problem", f"must be a JointProblem, got {type(problem).__name__}")
    if problem.smoothness != 0.0:
        raise InputError(
            "problem",
            f"the exact monotone solver needs smoothness 0, got {problem.smoothness!r}",
        )
    if problem.turn_radius is not None:
        raise InputError(
            "problem",
            f"the exact monotone solver takes no turn radius, got {problem.turn_radius!r}",
        )
    return problem


def anchor_position(goal: GoalPath, anchor: FloatArray | None) -> tuple[int, float, float | None]:
    """Where the order starts: (k_0, τ_0, σ_0) of Π_G(y_0), or (0, 0, None) without an anchor.

    σ_0 is the Euclidean projection's arc (ties to the smallest arc); a projection onto an
    interior vertex is reported on the later segment with τ_0 = 0 (the convention of the goal
    points), so an assignment is in order exactly when k_1 ≥ k_0.
    """
    if anchor is None:
        return 0, 0.0, None
    proj = project(goal, anchor)
    k0, tau0 = int(proj.segments[0]), float(proj.taus[0])
    if tau0 >= 1.0 and k0 < goal.num_segments - 1:
        k0, tau0 = k0 + 1, 0.0
    return k0, tau0, float(proj.arcs[0])


def _stages_numpy(
    coef: FloatArray, k0: int, tau0: float
) -> tuple[IntArray, FloatArray, float, IntArray]:
    """The dynamic program on h_t given by ``coef`` (H, 3, K): σ_t (as k_t, τ_t), min J, pieces.

    ``coef`` holds r, q, u of h_t's vertex form on every segment.

    The order starts at (k_0, τ_0) with τ_0 < 1. ``pieces`` (H,) counts the pieces of V_t.
    """
    h, _, nseg = coef.shape
    seg = np.arange(k0, nseg, dtype=np.int64)
    p = np.vstack((np.zeros(seg.shape[0]), np.ones(seg.shape[0]), coef[0][:, k0:]))
    p[0, 0] = tau0
    stage_segs, stage_marks = [seg], []
    for t in range(1, h):
        seg, p, marks = _prefix_min(seg, p)
        p[2:] = add_vertex(*p[2:], *coef[t][:, seg])
        stage_segs.append(seg)
        stage_marks.append(marks)
    v, m = _least(p)
    i = int(np.argmin(m))
    k, tau, value = int(seg[i]), float(v[i]), float(m[i])
    segs = np.empty(h, dtype=np.int64)
    taus = np.empty(h)
    segs[-1], taus[-1] = k, tau
    for t in range(h - 1, 0, -1):
        rec, rec_tau, src = stage_marks[t - 1][:, i]
        if rec >= 0.0:
            i = int(rec)
            k, tau = int(stage_segs[t - 1][i]), float(rec_tau)
        else:
            i = int(src)
        segs[t - 1], taus[t - 1] = k, tau
    counts = np.array([s.shape[0] for s in stage_segs], dtype=np.int64)
    return segs, taus, value, counts


def _load_numba() -> Any:
    """The compiled stages (:mod:`formulations._monotone_numba`), or None.

    None when numba is missing or ``US_CORE_DISABLE_NUMBA`` is set (as in ``us_core``).
    """
    if os.environ.get("US_CORE_DISABLE_NUMBA", "") not in ("", "0"):
        return None
    try:
        from formulations import _monotone_numba
    except ImportError:
        return None
    return _monotone_numba


_NB = _load_numba()
#: True when the dynamic program runs compiled (numba installed and not disabled by
#: ``US_CORE_DISABLE_NUMBA=1``); both paths give the same numbers to rounding.
USE_NUMBA: bool = _NB is not None


@dataclass(frozen=True, eq=False)
class Ordered:
    """The least monotone choice of goal points for per-segment quadratics h_t (world coords).

    ``segments`` non-decreasing, ``taus`` non-decreasing within a segment, a point on an
    interior vertex on the later segment with τ = 0; ``value`` is min Σ h_t(σ_t) as the
    program computed it; ``counts`` (H,) the pieces of each stage.
    """

    segments: IntArray
    taus: FloatArray
    arcs: FloatArray
    value: float
    counts: IntArray


def dynamic_program(
    goal: GoalPath, coef: FloatArray, anchor: tuple[int, float, float | None]
) -> Ordered:
    """Minimise Σ_t h_t(σ_t) over σ_0 ≤ σ_1 ≤ … ≤ σ_H exactly (the module docstring).

    Parameters
    ----------
    goal : GoalPath
    coef : (H, 3, K)
        r, q, u of h_t(a_k + τd_k) = r + q·(τ − u)² on every segment (q ≥ 0), the vertex
        form of :func:`vertex_quadratics`.
    anchor : (k_0, τ_0, σ_0)
        From :func:`anchor_position`.
    """
    nseg = goal.num_segments
    h = coef.shape[0]
    k0, tau0, _ = anchor
    if tau0 >= 1.0:
        # σ_0 is the path's end: the only monotone choice is σ_t = L for every waypoint.
        segs = np.full(h, nseg - 1, dtype=np.int64)
        taus = np.ones(h)
        counts = np.ones(h, dtype=np.int64)
        r, q, u = coef[:, 0, -1], coef[:, 1, -1], coef[:, 2, -1]
        value = float((r + q * (1.0 - u) ** 2).sum())
    elif USE_NUMBA and _NB is not None:
        segs, taus, value, counts = _NB.stages(np.ascontiguousarray(coef), k0, tau0)
    else:
        segs, taus, value, counts = _stages_numpy(coef, k0, tau0)
    # A point on an interior vertex goes to the later segment (τ = 0).
    at_end = (taus >= 1.0) & (segs < nseg - 1)
    segs = np.where(at_end, segs + 1, segs)
    taus = np.where(at_end, 0.0, np.clip(taus, 0.0, 1.0))
    arcs = goal.arcs[segs] + taus * goal.lengths[segs]
    return Ordered(segs, taus, arcs, float(value), counts)


def ordered_projection(
    goal: GoalPath,
    prefix: FloatArray,
    lambdas: FloatArray,
    anchor: tuple[int, float, float | None],
) -> Ordered:
    """The goal points in order that are least in Σ_t λ_t‖y_t − g_t‖² for a fixed prefix.

    With y fixed, J's goal part under monotone progress is this program: h_t(σ) =
    λ_t‖y_t − G(σ)‖², the same dynamic program with W_t = λ_tI around y_t. It is the
    reassignment of the joint program under monotone progress: the current goal points are
    one monotone choice, so the least one never raises J. ``prefix`` in world coordinates.
    """
    lam = np.asarray(lambdas, dtype=float)
    weights = np.stack((lam, np.zeros_like(lam), lam), axis=1)
    coef = vertex_quadratics(weights, np.asarray(prefix, dtype=float), goal.starts, goal.vectors)
    return dynamic_program(goal, np.stack(coef, axis=1), anchor)


def _solve(problem: JointProblem) -> MonotoneSolution:
    """:func:`solve_monotone` without the checks (smoothness and turn radius are ignored)."""
    goal = problem.goal
    coef = np.stack(segment_quadratics(problem), axis=1)  # (H, 3, K)
    anchor = anchor_position(goal, problem.anchor)
    ordered = dynamic_program(goal, coef, anchor)
    segs, taus = ordered.segments, ordered.taus
    goal_local = problem.goal_points_local(segs, taus)
    prefix_local = closed_form(problem.means, problem.covariances, problem.lambdas, goal_local)
    j = objective(prefix_local, goal_local, problem.means, problem.precisions, problem.lambdas)
    return MonotoneSolution(
        prefix=prefix_local + problem.origin,
        goal_points=goal_local + problem.origin,
        segments=segs,
        taus=taus,
        arcs=ordered.arcs,
        objective=j,
        dp_objective=ordered.value,
        anchor_arc=anchor[2],
        pieces=int(ordered.counts.sum()),
        max_pieces=int(ordered.counts.max()),
    )


def solve_monotone(problem: JointProblem) -> MonotoneSolution:
    """Exact minimiser of J over monotone goal points (see the module docstring).

    Parameters
    ----------
    problem : JointProblem
        From :func:`formulations.problem.prepare`, with ``smoothness`` 0 and no turn radius.

    Returns
    -------
    MonotoneSolution

    Raises
    ------
    InputError
        ``problem`` is not a :class:`JointProblem`, or has a smoothness weight or a turn radius.
    """
    return _solve(_check_problem(problem))


def monotone_exact(
    trajectory: GaussianTrajectory,
    goal: GoalPath,
    polygons: ArrayLike | None = None,
    *,
    shape: ActorShape | None = None,
    params: StitchParams | None = None,
    anchor: ArrayLike | None = None,
) -> MonotoneSolution:
    """The exact monotone optimum of one actor: :func:`prepare` then :func:`solve_monotone`.

    The joint problem is built with w_smooth = 0 and no turn radius.

    Parameters
    ----------
    trajectory, goal, polygons, shape, params
        As :func:`formulations.solve_joint`.
    anchor : (2,), optional
        y_0: the goal points start at or after σ(Π_G(y_0)).

    Raises
    ------
    InputError
        As :func:`formulations.problem.prepare` (trajectory, goal, footprints, params, anchor).
    """
    problem = prepare(trajectory, goal, polygons, shape=shape, params=params, anchor=anchor)
    return solve_monotone(problem)
