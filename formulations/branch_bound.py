"""Branch and bound over the goal assignment: the joint program's global optimum, with a proof.

The joint program (CONTRACT §3) in the local frame is

    J(y, g) = Q(y) + Σ_t λ_t‖y_t − g_t‖²,   Q(y) = Σ_t (y_t − μ_t)ᵀΣ_t⁻¹(y_t − μ_t) + S(y),

with S(y) = w·Σ‖y_{t−1} − 2y_t + y_{t+1}‖² (y_0 the anchor where given) and each goal point g_t
on the goal path G (under monotone progress also σ(g_1) ≤ … ≤ σ(g_H), after σ(Π_G(y_0))). It
is non-convex only through the choice of the segment of each g_t.

The bound: the tangent plane of the smoothness
----------------------------------------------
S is a convex quadratic, so it lies above its tangent plane at any point ŷ:
S(y) ≥ S(ŷ) + sᵀ(y − ŷ) with s = ∇S(ŷ). Put in J, the tangent makes the minorant separable
over the waypoints, and completing the square,

    (y − μ)ᵀΣ⁻¹(y − μ) + sᵀy = (y − c)ᵀΣ⁻¹(y − c) + sᵀμ − ¼ sᵀΣs,   c = μ − ½Σs,

each waypoint's part is the paper's exact problem with the shifted mean c_t: minimised over y_t,
λ_t‖y_t − g‖² + (y_t − c_t)ᵀΣ_t⁻¹(y_t − c_t) = (g − c_t)ᵀW_t(g − c_t), W_t = (Σ_t + I/λ_t)⁻¹,
a convex quadratic h_t in τ on each segment. So, for every ŷ and every set C of goal
assignments,

    min_{(y, g) ∈ C} J ≥ L_C(ŷ) = S(ŷ) + sᵀ(μ − ŷ) − ¼ Σ_t s_tᵀΣ_t s_t + min_{g ∈ C} Σ_t h_t(g_t),

where the last minimum is separable (each g_t on its allowed segments, a clamped quadratic per
segment) or, under monotone progress, the dynamic program of :func:`monotone_minimum` over the
arc length (exact, pieces of quadratics, nothing sampled). ŷ is only a guess: the bound holds
for any ŷ, so no solver tolerance enters the certificate; only the rounding of its own closed
form does, and that is subtracted (:data:`ROUNDING`). At a KKT point y* of the QP with its
assignment fixed, each waypoint's minimum on its own segment is attained at (y*_t, g*_t), so
L(y*) = J(y*) − Σ_t δ_t with δ_t ≥ 0 what the best other segment gains for waypoint t: the
bound is exact unless some waypoint would rather jump. In one line: since
S(y) − S(ŷ) − sᵀ(y − ŷ) = w‖D(y − ŷ)‖² (D the second differences),
L_C(ŷ) = min_C [J − w‖D(y − ŷ)‖²] ≤ min_C J, and L is concave in ŷ (a minimum of functions
concave in ŷ). Its maximum is the relaxation that keeps S exact and replaces each waypoint's
prior and goal term by its convex envelope. That is never weaker than the convex-hull
relaxation (g_t anywhere in the hull of its allowed segments, the continuous relaxation of the
MIQP): at the hull relaxation's solution ŷ, each waypoint's hull minimum is attained at its
own point, and its segments lie in the hull, so L(ŷ) is at least the hull relaxation's value.
Where a waypoint's prior is weak (late waypoints, Σ of metres), the tangent lets it slide
along the lane at the cost of its prior alone, and branching resolves it.

The tree
--------
A node allows each waypoint t the segments lo_t..hi_t (under monotone progress the intervals
are propagated: lo non-decreasing, hi non-decreasing, and a node with lo_t > hi_t is empty).
Its bound is the best L of the node at its own local solution and at its parent's ŷ (a child's
allowed set is smaller, so the parent's bound holds too). The local solution is the
reassignment loop restricted to the node (exact QP with the assignment fixed, then each g_t to
its best allowed point, under monotone progress the best monotone points), started from the
parent's solution or, where that is not allowed, from the bound's own goal points. Every local
solution is a feasible point, so the best of them is the incumbent. A node whose bound is
≥ J_inc − max(rtol·J_inc, atol) is pruned; otherwise it branches on the waypoint with the
largest gain δ_t: the interval splits at the vertex midway between the waypoint's own segment
and the one its bound prefers. Nodes are taken best bound first. Optionally (``ascent``) a node
with a large gap first moves ŷ towards the QP solution of the assignment its bound picks
(L rises along that direction where the jumping waypoints' neighbours follow them).

Where time goes: per node, one or two bounds (O(H·K), or the dynamic program, O(H·pieces))
and, where the parent's solution is not allowed, a restricted reassignment loop (each round
one QP: the Schur complement in τ from the fixed inverse Hessian in y, then an active-set
solve). The dynamic program, the active-set QP, the restricted projection and the separable
minima have compiled twins (:mod:`formulations._bb_numba`, used where numba is installed; the
numpy versions stay the reference).

Proven gap: with L the least bound of the leaves (open or pruned; an empty node has none),
``gap = (J − L) / J`` for the returned J (0 for J = L = 0). It is a gap over the candidate set
the root allows: all segments, or a window around a given assignment. The search closes when
J − L ≤ max(rtol·J, :data:`ATOL`), the absolute part for a J ≈ 0 whose relative gap is noise.

Examples
--------
>>> import numpy as np
>>> from us_core import GaussianTrajectory, GoalPath
>>> from formulations.problem import prepare
>>> t = np.arange(1, 21) * 0.1
>>> traj = GaussianTrajectory(np.c_[8 * t, 0.3 * t**2], np.tile(np.eye(2), (20, 1, 1)))
>>> p = prepare(traj, GoalPath([[0, 0], [10, 0], [12, 3], [30, 3]]), smoothness=1.0)
>>> chain = Chain.of(p)
>>> out = branch_and_bound(chain, local_search(chain, p.start.segments, p.start.taus))
>>> out.proven, bool(out.gap <= 1e-8), out.nodes >= 1
(True, True, True)
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from formulations.bb_bound import (
    ROUNDING,
    Chain,
    NodeBound,
    monotone_minimum,
    monotone_minimum_np,
    node_bound,
)
from formulations.bb_local import Local, local_search, solve_assignment

__all__ = [
    "ATOL",
    "ROUNDING",
    "Chain",
    "Local",
    "NodeBound",
    "Outcome",
    "branch_and_bound",
    "local_search",
    "monotone_minimum",
    "monotone_minimum_np",
    "node_bound",
    "solve_assignment",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Absolute closing tolerance on J: a node is pruned, and a certificate closes, when the bound is
#: within max(rtol·J, ATOL) of J. J is a sum of squared Mahalanobis distances (1 = one σ), so
#: 1e-12 is far below any difference that matters, and above the rounding of a J ≈ 0.
ATOL = 1e-12


@dataclass(frozen=True, eq=False)
class Outcome:
    """What branch and bound found and proved.

    Attributes
    ----------
    best : Local
        The incumbent at the end (the least J found).
    lower_bound : float
        The least bound of the leaves (module docstring); a lower bound on J over the root's
        candidate set.
    gap : float
        (J − lower_bound) / J (0 when J = lower_bound = 0).
    nodes : int
        Nodes whose bound was evaluated (the root included).
    proven : bool
        False only if the bounds contradict a feasible J beyond rounding (a bug, never expected).
    complete : bool
        The tree was closed (every leaf pruned); False when a node or time limit stopped it.
    stop : str
        Why it stopped: ``"closed"``, ``"node limit"`` or ``"time limit"``.
    time : float
        Wall time [s].
    root_bound : float
        The root's bound (at the starting incumbent).
    """

    best: Local
    lower_bound: float
    gap: float
    nodes: int
    proven: bool
    complete: bool
    stop: str
    time: float
    root_bound: float


@dataclass(order=True)
class _Node:
    bound: float
    order: int
    lo: IntArray = field(compare=False)
    hi: IntArray = field(compare=False)
    local: Local = field(compare=False)
    split: tuple[int, int, bool] | None = field(compare=False)
    yhat: FloatArray = field(compare=False)


def relative_gap(objective: float, lower: float) -> float:
    """(J − L) / J, 0 when J − L ≤ 0 and J = 0."""
    diff = objective - lower
    if objective > 0.0:
        return diff / objective
    return 0.0 if diff <= 0.0 else math.inf


def branch_and_bound(
    chain: Chain,
    incumbent: Local,
    *,
    root: tuple[IntArray, IntArray] | None = None,
    rtol: float = 1e-8,
    atol: float = ATOL,
    node_limit: int = 20000,
    time_limit: float = 60.0,
    ascent: int = 0,
    ascent_gap: float = 1e-3,
) -> Outcome:
    """Best-bound-first branch and bound from a feasible incumbent (module docstring).

    Parameters
    ----------
    chain : Chain
    incumbent : Local
        A feasible point inside the root (the heuristic's solution).
    root : (lo, hi), optional
        The candidate set (default: every segment, :meth:`Chain.root`).
    rtol, atol : float
        A node is pruned when its bound is ≥ J_inc − max(rtol·J_inc, atol).
    node_limit, time_limit : int, float
        Stop after this many nodes or seconds; the bound then still holds, over the open
        nodes too.
    ascent, ascent_gap : int, float
        Steps of the tangent point (``ascend``) at a node whose relative gap is above
        ``ascent_gap``.
    """
    start = time.perf_counter()
    lo0, hi0 = chain.root() if root is None else chain.propagate(*root)
    best = incumbent
    order = 0
    nodes = 0
    pruned_min = math.inf

    def tolerance() -> float:
        return max(rtol * abs(best.objective), atol)

    def split_of(b: NodeBound, local: Local) -> tuple[int, int, bool] | None:
        """The waypoint to branch on, the split vertex and whether its own side is below."""
        if chain.monotone:
            gain = b.at(local.segments, local.taus) - b.terms
        else:
            gain = b.own_minima(local.segments) - b.terms
        gain = np.where(b.segments != local.segments, gain, -np.inf)
        t = int(np.argmax(gain))
        if not np.isfinite(gain[t]):
            return None
        k, kb = int(local.segments[t]), int(b.segments[t])
        j = (k + kb + 1) // 2
        return t, j, k < kb

    def ascend(b: NodeBound, lo: IntArray, hi: IntArray, steps: int) -> NodeBound:
        """Raise L by moving ŷ towards the QP solution of the bound's own assignment.

        L is concave in ŷ; the QP solution of the assignment that attains L is a point where
        the waypoints that jump have their neighbours follow, so a step towards it (halved
        until L rises) moves ŷ towards the best tangent point. Each QP solution is a feasible
        point of the node, and so a candidate incumbent.
        """
        nonlocal best
        for _ in range(steps):
            target = solve_assignment(chain, b.segments, b.taus)
            if target.objective < best.objective:
                best = target
            improved = False
            alpha = 1.0
            for _ in range(4):
                cand = node_bound(chain, b.yhat + alpha * (target.prefix - b.yhat), lo, hi)
                if cand.value > b.value:
                    b, improved = cand, True
                    break
                alpha *= 0.5
            if not improved:
                break
        return b

    def evaluate(lo: IntArray, hi: IntArray, parent: _Node | None) -> _Node | None:
        nonlocal best, nodes
        nodes += 1
        bound = -math.inf
        local: Local | None = None
        pb: NodeBound | None = None
        if parent is not None:
            bound = parent.bound
            inherits = chain.allows(lo, hi, parent.local.segments)
            if not inherits or parent.yhat is not parent.local.prefix:
                # The parent's tangent point bounds the child too (a smaller set); where it is
                # the inherited local solution's own prefix, the bound below is the same one.
                pb = node_bound(chain, parent.yhat, lo, hi)
                bound = max(bound, pb.value)
            if inherits:
                local = parent.local
            else:
                assert pb is not None
                seg, tau = pb.segments, pb.taus
                if not chain.monotone:
                    keep = (parent.local.segments >= lo) & (parent.local.segments <= hi)
                    seg = np.where(keep, parent.local.segments, seg)
                    tau = np.where(keep, parent.local.taus, tau)
                local = local_search(chain, seg, tau, lo, hi)
        else:
            local = incumbent
        if local.objective < best.objective:
            best = local
        at_local = node_bound(chain, local.prefix, lo, hi)
        b = pb if pb is not None and pb.value > at_local.value else at_local
        gap = relative_gap(best.objective, max(bound, b.value))
        if ascent > 0 and gap > max(rtol, ascent_gap):
            b = ascend(b, lo, hi, ascent)
        bound = max(bound, b.value)
        split = split_of(at_local, local) or split_of(b, local)
        return _Node(bound, 0, lo, hi, local, split, b.yhat)

    rootnode = evaluate(lo0, hi0, None)
    assert rootnode is not None
    root_bound = rootnode.bound
    heap: list[_Node] = [rootnode]
    stop = "closed"
    while heap:
        node = heap[0]
        if node.bound >= best.objective - tolerance():
            break  # every open node is pruned
        if nodes >= node_limit:
            stop = "node limit"
            break
        if time.perf_counter() - start > time_limit:
            stop = "time limit"
            break
        heapq.heappop(heap)
        if node.split is None:
            # Nothing to branch on: the bound is attained by the node's own assignment, so the
            # node's optimum is known to the bound's accuracy; keep its bound as a leaf.
            pruned_min = min(pruned_min, node.bound)
            continue
        t, j, own_below = node.split
        for below in (True, False):
            lo, hi = node.lo.copy(), node.hi.copy()
            if below:
                hi[t] = j - 1
            else:
                lo[t] = j
            lo, hi = chain.propagate(lo, hi)
            if (lo > hi).any():
                continue  # empty: no assignment is monotone there
            child = evaluate(lo, hi, node)
            if child is None:
                continue
            if child.bound >= best.objective - tolerance():
                pruned_min = min(pruned_min, child.bound)
                continue
            order += 1
            child.order = order
            heapq.heappush(heap, child)
    open_min = min((n.bound for n in heap), default=math.inf)
    lower = min(open_min, pruned_min)
    if not math.isfinite(lower):
        lower = root_bound if not heap else open_min
    proven = lower <= best.objective + 1e-12 * max(1.0, abs(best.objective))
    complete = stop == "closed"
    return Outcome(
        best=best,
        lower_bound=min(lower, best.objective) if proven else lower,
        gap=max(relative_gap(best.objective, lower), 0.0)
        if proven
        else relative_gap(best.objective, lower),
        nodes=nodes,
        proven=proven,
        complete=complete,
        stop=stop,
        time=time.perf_counter() - start,
        root_bound=root_bound,
    )
