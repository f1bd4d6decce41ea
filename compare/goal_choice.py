"""The choice of a scenario's goal among its candidate paths: the oracle or the most compatible.

Here are :func:`choose_oracle` (the paper's: closest to the ground truth),
:func:`choose_compatible` (no ground truth: the compatibility score) and :func:`assign_goals`,
which sets a scenario's candidates and goal. The candidates are built by
:mod:`compare.goal_paths`; the mode choice by DTW is :func:`compare.lanes.choose_mode`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from compare.goal_paths import candidate_goal_paths, goal_length
from compare.polylines import _polyline, mean_distance
from compare.scenario import Scenario
from us_core import ActorShape, GaussianTrajectory, GoalPath, StitchParams
from us_core.compatibility import breakaway, compatibility_scores
from us_core.errors import InputError
from us_core.inputs import as_points

__all__ = ["ORACLE_MAX_DISTANCE", "assign_goals", "choose_compatible", "choose_oracle"]

#: The oracle only considers candidates within this mean distance of the ground truth [m].
ORACLE_MAX_DISTANCE = 100.0


def choose_oracle(
    candidates: Sequence[ArrayLike],
    future: ArrayLike,
    *,
    max_mean_distance: float = ORACLE_MAX_DISTANCE,
) -> int:
    """The paper's oracle: the candidate with the smallest mean distance to the ground truth.

    Parameters
    ----------
    candidates : sequence of array_like, shape (n, 2)
        Candidate goal paths.
    future : array_like, shape (F, 2)
        Ground-truth positions [m].
    max_mean_distance : float
        Only candidates within this mean distance [m] count (the paper's 100 m).

    Returns
    -------
    int
        Index of the chosen candidate (the first on ties).

    Raises
    ------
    InputError
        When there is no candidate, or none within ``max_mean_distance``.
    """
    gt = as_points("future", future)
    if len(candidates) == 0:
        raise InputError("candidates", "is empty; the oracle needs at least one candidate")
    dist = np.array(
        [mean_distance(_polyline(f"candidates[{i}]", c), gt) for i, c in enumerate(candidates)]
    )
    best = int(np.argmin(dist))
    if not dist[best] <= max_mean_distance:
        raise InputError(
            "candidates",
            f"no candidate within {max_mean_distance} m mean distance of the ground truth "
            f"(closest: {dist[best]:.1f} m over {len(candidates)} candidates)",
        )
    return best


def choose_compatible(
    candidates: Sequence[ArrayLike],
    trajectory: GaussianTrajectory,
    shape: ActorShape | None = None,
    params: StitchParams | None = None,
) -> int:
    """The candidate most compatible with the short-term trajectory (no ground truth needed).

    Ranks by the breakaway ``T = breakaway(S, alpha)`` of the contract's compatibility scores
    ``S = compatibility_scores(trajectory, goal, shape=shape, projection=params.projection)``,
    then by the mean score; the first candidate wins remaining ties.

    Parameters
    ----------
    candidates : sequence of array_like, shape (n, 2)
        Candidate goal paths.
    trajectory : GaussianTrajectory
        The short-term trajectory (one mode).
    shape : ActorShape, optional
        The actor's footprint (none: the point μ_t).
    params : StitchParams, optional
        Gives ``alpha`` and ``projection`` (default: the paper's).

    Returns
    -------
    int
        Index of the chosen candidate.
    """
    if len(candidates) == 0:
        raise InputError("candidates", "is empty; need at least one candidate")
    params = StitchParams() if params is None else params
    best, best_key = 0, (-1, -math.inf)
    for i, c in enumerate(candidates):
        goal = GoalPath(_polyline(f"candidates[{i}]", c))
        scores = np.asarray(
            compatibility_scores(trajectory, goal, shape=shape, projection=params.projection)
        )
        key = (int(breakaway(scores, params.alpha)), float(scores.mean()))
        if key > best_key:
            best, best_key = i, key
    return best


def assign_goals(
    scenario: Scenario,
    choice: Literal["oracle", "compatibility"] = "oracle",
    *,
    recompute: bool = False,
    min_length: float | None = None,
    shape: ActorShape | None = None,
    params: StitchParams | None = None,
    **gates: Any,
) -> Scenario:
    """The scenario with candidates, ``goal_index`` and ``goal_choice`` set.

    Parameters
    ----------
    scenario : Scenario
        Candidates are computed from its lanes when it has none (or with ``recompute``).
    choice : {"oracle", "compatibility"}
        ``"oracle"``: :func:`choose_oracle` on the ground truth (the paper's).
        ``"compatibility"``: :func:`choose_compatible` with the most probable mode of
        ``scenario.modes`` (required) and the actor's footprint.
    recompute : bool
        Recompute the candidates even if the scenario has some.
    min_length : float, optional
        Passed to :func:`candidate_goal_paths`; default :func:`goal_length` of the current speed
        and acceleration.
    shape, params
        For the compatibility choice (default: the actor's ``ActorShape``, ``StitchParams()``).
    **gates
        ``max_distance``, ``max_heading``, ``max_candidates``, ``back_distance``.

    Raises
    ------
    InputError
        No candidate (off the map), none within 100 m for the oracle, no modes for the
        compatibility choice, or an unknown ``choice``.
    """
    if choice not in ("oracle", "compatibility"):
        raise InputError("choice", f"unknown {choice!r}; valid: 'oracle', 'compatibility'")
    h = scenario.history
    candidates = list(scenario.candidates)
    if recompute or not candidates:
        length = (
            goal_length(float(h.speed[-1]), float(h.acceleration[-1]))
            if min_length is None
            else min_length
        )
        candidates = candidate_goal_paths(
            scenario.lanes, h.xy[-1], float(h.heading[-1]), min_length=length, **gates
        )
    if not candidates:
        raise InputError("scenario", f"{scenario.key}: no candidate goal path (off the map)")
    if choice == "oracle":
        index = choose_oracle(candidates, scenario.future)
    else:
        if scenario.modes is None:
            raise InputError(
                "scenario", f"{scenario.key}: the compatibility choice needs modes; run a predictor"
            )
        mode = int(np.argmax(scenario.modes.probabilities))
        index = choose_compatible(
            candidates,
            scenario.modes.trajectory(mode),
            ActorShape(h.length, h.width) if shape is None else shape,
            params,
        )
    return scenario.replace(candidates=candidates, goal_index=index, goal_choice=choice)
