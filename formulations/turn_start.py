"""The checks and feasible starts of the convex turn-radius mode (:mod:`formulations.turn_convex`).

The turn-radius check of an iterate's chain with :data:`ACCEPT_TOL` (with its rows in the same
compiled call), the pursuit of a chain within the turn limit (:func:`pursue`, :func:`walk`) and
the starts built from it (:func:`feasible_start`, :func:`start_from`); J of an assignment
(:class:`Objective`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formulations import build, caching, turn_rows, turning
from formulations.problem import JointProblem
from formulations.result import TURN_RADIUS_TOL
from formulations.turn_rows import MARGIN, Linearisation, allowance, predecessors

__all__ = [
    "ACCEPT_TOL",
    "LOOKS",
    "Objective",
    "feasible_start",
    "passes",
    "pursue",
    "pursuits",
    "start_from",
    "walk",
    "walked",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: An iterate is accepted when κ_max·R ≤ 1 + ACCEPT_TOL: half the contract's 1 %, so that the
#: audit of the returned arrays (in world coordinates) passes with room for rounding.
ACCEPT_TOL = 0.5 * TURN_RADIUS_TOL


def _chain(problem: JointProblem, prefix: FloatArray) -> FloatArray:
    """The chain the check measures: (y_0, y_1..y_H) where anchored, else y_1..y_H (local)."""
    if problem.anchor is None:
        return prefix
    chain = np.empty((prefix.shape[0] + 1, 2))  # np.vstack((y0, prefix)) without its layers
    chain[0] = problem.anchor - problem.origin
    chain[1:] = prefix
    return chain


def passes(problem: JointProblem, prefix: FloatArray) -> tuple[bool, float]:
    """Whether a local prefix passes the turn-radius check with :data:`ACCEPT_TOL`, and κ_max."""
    return _passes(problem, _chain(problem, prefix))


def _assess(problem: JointProblem, chain: FloatArray) -> tuple[bool, Linearisation | None]:
    """:func:`_passes` of a chain, and its rows (:func:`turn_rows.assess`: None without numba)."""
    radius = problem.turn_radius
    assert radius is not None
    kappa, lin = turn_rows.assess(chain, problem.anchor is not None, radius)
    return kappa * radius <= 1.0 + ACCEPT_TOL, lin


def _passes(problem: JointProblem, chain: FloatArray) -> tuple[bool, float]:
    """:func:`passes` of a prefix's chain (:func:`_chain`); κ_max NaN where it is not finite."""
    radius = problem.turn_radius
    assert radius is not None
    kappa = turn_rows.curvature(chain)
    return kappa * radius <= 1.0 + ACCEPT_TOL, kappa


class Objective:
    """J of one assignment from local arrays, its segments' arrays and the problem's held.

    ``problem.local_objective(y, problem.goal_points_local(segments, τ))``: its floats without
    numba, else :mod:`formulations._turn_objective_numba`'s (the same up to rounding).
    """

    def __init__(self, problem: JointProblem, segments: IntArray, fixed: Any = None) -> None:
        self.a, self.d = problem.segment_arrays(segments)
        y0 = problem.anchor_local
        self.fixed = fixed or (
            problem.means,
            problem.precisions,
            problem.lambdas,
            float(problem.smoothness),
            y0,
            np.zeros(0) if y0 is None else y0,
            caching.compiled("_turn_objective_numba"),
        )

    def moved(self, problem: JointProblem, segments: IntArray) -> Objective:
        """The same for another assignment."""
        return Objective(problem, segments, self.fixed)

    def __call__(self, y: FloatArray, tau: FloatArray) -> float:
        """J at a local prefix y and the assignment's τ."""
        means, precisions, lambdas, w, y0, head, nb = self.fixed
        if nb is not None:
            return float(nb.objective(y, self.a, self.d, tau, means, precisions, lambdas, w, head))
        goal = self.a + tau[:, None] * self.d
        return build.objective(y, goal, means, precisions, lambdas, smoothness=w, anchor=y0)


def pursue(problem: JointProblem, prefix: FloatArray, look: int = 0) -> FloatArray | None:
    """The chain walked with the turn limit, pursuing ``prefix`` (local); None if it fails.

    Along the kept points of the check's thinning, with the same step lengths: each step
    heads for the kept point ``look`` steps beyond its own end (``look = 0``: the given step's
    own heading; more: towards a point ahead, which keeps the chain near the given one after
    a turn it cannot follow), turning by at most the allowance (at R·(1 + 2·margin)); dropped
    points sit on their kept predecessor. So the thinning is the same and every curvature is at
    most 1/R, unless rounding defeats it: the result is checked, None when it fails.
    """
    return pursuits(problem, prefix, (look,))[0]


def pursuits(
    problem: JointProblem, prefix: FloatArray, looks: tuple[int, ...]
) -> list[FloatArray | None]:
    """:func:`pursue` with each look-ahead of ``looks`` (the thinning and steps found once)."""
    radius = problem.turn_radius
    assert radius is not None
    walks = walked(_chain(problem, prefix), radius * (1.0 + 2.0 * MARGIN), looks)
    return [
        (out if problem.anchor is None else out[1:]) if _passes(problem, out)[0] else None
        for out in walks
    ]


def walked(chain: FloatArray, radius: float, looks: tuple[int, ...]) -> list[FloatArray]:
    """The walked chains of :func:`pursuits` (before the check) at R·(1 + 2·margin) = ``radius``.

    Compiled where numba is (:mod:`formulations._turn_walk_numba`), numpy's arctan2 and arcsin
    between the compiled parts: the same floats as :func:`_pursued`'s numpy alone.
    """
    nb = caching.compiled("_turn_walk_numba")
    if nb is None:
        return [_pursued(chain, radius, look) for look in looks]
    kept, ref, step, length, ratio = nb.prepare(chain, turning.MIN_STEP, radius)
    if kept.shape[0] < 2:
        return [np.repeat(chain[:1], chain.shape[0], axis=0) for _ in looks]
    heading = np.arctan2(step[:, 1], step[:, 0])
    limit = 2.0 * np.arcsin(ratio)
    return [nb.walked(chain, kept, ref, length, heading, limit, look) for look in looks]


def _pursued(chain: FloatArray, radius: float, look: int) -> FloatArray:
    """One walked chain of :func:`walked` with numpy alone."""
    kept = turn_rows.kept_indices(chain)
    out = np.repeat(chain[:1], chain.shape[0], axis=0)
    if kept.shape[0] >= 2:
        ref = chain[kept]
        step = np.diff(ref, axis=0)
        length = np.hypot(step[:, 0], step[:, 1])
        heading = np.arctan2(step[:, 1], step[:, 0])
        limit = allowance(0.5 * (length[:-1] + length[1:]), radius)
        out[kept] = walk(ref, length, heading, limit, look)
        dropped, pred = predecessors(kept, chain.shape[0])
        out[dropped] = out[pred]
    return out


def walk(
    ref: FloatArray, length: FloatArray, heading: FloatArray, limit: FloatArray, look: int
) -> FloatArray:
    """The walk of :func:`pursue` over kept points ``ref`` (compiled in ``_turn_walk_numba``).

    Step t has length ``length[t]`` and heads for ``heading[t]`` (``look`` > 0: for the kept
    point ``look`` steps beyond its end), turning by at most ``limit[t − 1]``.
    """
    m = length.shape[0]
    new = ref.copy()
    phi = 0.0
    two_pi = 2.0 * math.pi
    for t in range(m):  # sequential by nature; H is small
        want = heading[t]
        if look:
            k = min(t + 1 + look, m)
            d0, d1 = ref[k, 0] - new[t, 0], ref[k, 1] - new[t, 1]
            if d0 * d0 + d1 * d1 > 1e-12:
                want = math.atan2(d1, d0)
        if t == 0:
            phi = want
        else:
            turn = want - phi
            turn -= two_pi * float(np.rint(turn / two_pi))
            phi += min(max(turn, -limit[t - 1]), limit[t - 1])
        new[t + 1, 0] = new[t, 0] + length[t] * math.cos(phi)
        new[t + 1, 1] = new[t, 1] + length[t] * math.sin(phi)
    return new


#: The look-aheads :func:`feasible_start` tries.
LOOKS = (0, 1, 2, 3, 5, 8, 12, 20)


def feasible_start(problem: JointProblem, prefix: FloatArray) -> FloatArray:
    """A prefix near ``prefix`` that passes the check (local frame).

    The best (least J, goal points projected) of :func:`pursue` with the look-aheads
    :data:`LOOKS`; if rounding defeats them all, the chain straight along its first kept step
    with the same step lengths (κ = 0).
    """
    best, best_j = None, math.inf
    seeds = None  # the last look's segments seed the next projection (the same numbers)
    for y in pursuits(problem, prefix, LOOKS):
        if y is not None:
            segments, taus = problem.reassigned(y + problem.origin, seeds)
            seeds = None if problem.monotone else segments
            j = Objective(problem, segments)(y, taus)
            if j < best_j:
                best, best_j = y, j
    if best is not None:
        return best
    chain = _chain(problem, prefix)
    kept = turn_rows.kept_indices(chain)
    first = chain[kept[1]] - chain[kept[0]] if kept.shape[0] >= 2 else np.array([1.0, 0.0])
    unit = first / max(float(np.hypot(*first)), 1e-300)
    step = np.hypot(*np.diff(chain, axis=0).T)
    out = chain[0] + np.concatenate(([0.0], np.cumsum(step)))[:, None] * unit
    return out if problem.anchor_local is None else out[1:]


def start_from(problem: JointProblem, prefix: FloatArray) -> FloatArray:
    """The feasible start of the convex loop for a prefix over the limit.

    :func:`pursue` without look-ahead (it keeps the given chain's shape), else
    :func:`feasible_start`. Measured on the turn family (H = 30, 200 scenes, before the trust
    region's update of :func:`scp`): the least-J start of :func:`feasible_start` ended more
    than 5 % above the NLP's J on 13 scenes, this one on 4; :func:`refine_outcome` tries this
    one where the other ends far above the R-free J.
    """
    first = pursue(problem, prefix, 0)
    return feasible_start(problem, prefix) if first is None else first
