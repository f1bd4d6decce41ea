"""A learned multimodal short-term predictor: nearest neighbours among the training windows.

The predictor has seen how drivers move from states and places like the query's: it retrieves
the training windows closest to the query in a feature space of the actor's frame, takes their
ground-truth futures, clusters them into up to three modes and gives each mode the mean and the
per-waypoint covariance of its cluster, shrunk toward the kinematic prediction
(:class:`~compare.predictors.kinematic_model.KinematicPredictor`) where the neighbours are few
or far and at the horizons where the kinematic model is the more accurate, with covariances
scaled per waypoint so that the ellipses are calibrated on held-out training windows. numpy and
scipy only.

Actor frame
-----------
Origin at the actor's position at t = 0, x axis along its heading ψ̂ at t = 0 (the state
estimate of :func:`compare.predictors.kinematic_model.fit_state`, which also gives the speed
v̂, acceleration â and yaw rate ω̂). Futures, features and modes are computed there; the modes
are rotated into the map frame at the end, so a prediction is invariant to rotating and
translating a scene (unless the place features are on).

Features
--------
Each standardised over the training windows (mean 0, standard deviation 1) and multiplied by
its group's weight (``weights``, default :data:`DEFAULT_WEIGHTS`):

``state`` (3)
    v̂, â, ω̂.
``history`` (4)
    The positions 1 s and 0.5 s before t = 0 in the actor frame: the shape of the last second
    (a turn under way, a lateral drift) beyond what three numbers say.
``lane`` (16)
    The local lane geometry, from the scenario's candidate goal paths
    (:attr:`~compare.scenario.Scenario.candidates`, built from the map and the state at t = 0
    only; the chosen goal, which the oracle picks from the future, is not used). Each candidate
    is moved into the actor frame and the actor projected onto it; the candidates of the
    actor's own lane are those whose distance at the projection is within 1 m of the nearest
    one's. Features: the actor's signed lateral offset from the nearest candidate (positive:
    the actor is left of it) and the candidate's direction at the projection relative to the
    actor's heading; the points 15, 35 and 60 m ahead of the projection (x, y in the actor
    frame; past a path's end, straight on along its last segment) of the own-lane candidate
    that turns most to the left and of the one that turns most to the right (by their
    direction 60 m ahead) — at an intersection, which turns the lane allows and where they
    begin, on a road its curvature; and the lateral positions of the nearest candidate lanes
    beside the actor's, on the left and on the right (±6 m where there is none): where a lane
    change can go. Without candidates the lane is a straight line through the actor along its
    heading, with no lane beside it.
``place`` (4, off unless ``weights["place"] > 0``)
    The position and heading (cos, sin) at t = 0 in the map frame: for a model of one site
    (one intersection recorded many times), where on the map the actor is. Such a model is
    bound to its map: predicting on a scene whose lanes are not the training map's raises an
    :class:`~us_core.errors.InputError` (the lanes within 30 m of the actor, sampled every 1 m
    from their starts, must fall at least half into the 2 m cells covered by the lanes within
    50 m of the training actors).

Prediction
----------
1. The k nearest training windows (``cKDTree``, Euclidean in the weighted standardised
   features) at distances d_i get the kernel weights ``w_i = exp(−d_i²/(2h²))``; the bandwidth
   h is the median distance of the k-th neighbour of held-out training windows (set by
   :meth:`KnnPredictor.fit`), so far neighbours weigh little.
2. Their futures, each in its own actor frame, are the samples. A neighbour's speed v_i
   differs from the query's: each sample point is moved along the neighbour's path (to first
   order: along the path's tangent there) by ``(v̂ − v_i)·τ(1 − exp(−t/τ))``, the distance a
   speed difference that fades with the time constant τ (``speed_memory``, default 2 s) carries
   by time t: the neighbour's path is kept, its timing follows the query's speed at first, and
   later the speed the road allows (drivers slow to the same speed in the same turn). On the
   training windows' held-out predictions (synthetic suite) τ = 2–4 s gives the smallest
   errors (3.28 m at 6 s, against 3.48 m for a difference that persists).
3. **Modes.** The samples (their waypoints every 0.5 s) are clustered by weighted k-means into
   up to M = 3 clusters, initialised without random numbers: the weighted mean, then twice the
   sample farthest (times its weight) from the centres so far; at most 15 Lloyd iterations,
   ties to the lower cluster. Then, while the closest pair of clusters has a separation
   ``max_t (m_a − m_b)ᵀ ((S_a + S_b)/2 + 0.01 I)⁻¹ (m_a − m_b)`` (over the 0.5 s grid) below
   ``separation`` (default 9: means within 3σ at every time), they are merged: a mode is only
   kept apart where the neighbours' futures really split. Empty clusters are dropped.
4. **Moments.** Cluster c of weight ``n_c = Σ w_i`` has the weighted mean ``m_c(t)`` and
   covariance ``S_c(t)``, inflated by ``(1 + 1/n_eff)`` (a new draw, not the mean, is predicted;
   ``n_eff = (Σw)²/Σw²``).
5. **Shrinkage.** With the kinematic mode nearest to m_c (mean distance on the 0.5 s grid;
   mean μ_k, covariance Σ_k) and the trust ``τ_c(t) = β_t·n_c/(n_c + n0)`` (``prior_strength``
   n0; β_t below)::

       μ_c = τ·m_c + (1 − τ)·μ_k
       Σ_c = τ·S_c + (1 − τ)·Σ_k + τ(1 − τ)·(m_c − μ_k)(m_c − μ_k)ᵀ

   (the moments of the mixture of the two), so few or far neighbours (small n_c) leave the
   kinematic prediction. β_t ∈ [0, 1] per waypoint is fitted on held-out training windows
   (step 7): the value on a grid of 0.05 with the smallest mean error of the best mode at t
   (ties to the larger). Where the kinematic model extrapolates the current state better than
   the neighbours (often the first second) β_t is small. The kinematic prior is propagated at
   0.1–0.4 s and every 0.5 s and interpolated by a cubic spline (the means, and the Cholesky
   factors of the covariances, so that they stay positive semidefinite): within 2 cm and 5 % of
   the full propagation at a quarter of its cost.
6. **Probabilities** ``p_c ∝ n_c + n0/M'`` over the M' modes kept.
7. **Calibration.** ``Σ_c(t) ← s_t²·(Σ_c(t) + f_t²·I)``, with (s_t, f_t) per waypoint fitted on
   held-out training windows so that the ground truth lies inside the 1σ and 2σ ellipses of
   the mode closest to it (:func:`compare.predictors.evaluate.closest_mode`) as often as a
   Gaussian says (39.3 % and 86.5 %): the pair with the smallest sum of the two squared
   deviations. The held-out windows are **cross-fitted**: whole tracks (chains of overlapping
   windows of one actor) are dealt to ``folds`` folds, and each window is predicted by the
   neighbours of the other folds; at most ``calibration_windows`` of them (evenly spread over
   the training set) are used, which bounds the fitting time.

Only the training windows' futures are read: a query's future is never looked at. Fitting and
prediction use no random numbers: the same windows and options give bit-identical arrays,
and a query gets the same modes alone or in any batch.

**Measured** (fitted on ``synthetic_suite`` seed 0, 200 scenes per kind; evaluated on seed 1,
100 per kind, :mod:`compare.predictors.evaluate`): the closest mode is off by 0.27 / 1.21 /
3.08 m at 1 / 3 / 6 s (the kinematic predictor: 0.51 / 3.68 / 13.21 m), minADE over the 6 s
1.33 m (4.70 m); its ellipses hold 0.40–0.43 of the ground truth at 1σ and 0.85–0.88 at 2σ
(targets 0.393 and 0.865; seeds 3 and 4 alike). On the Argoverse 2 sample (three logs, each
predicted by a model of the other two, 192 windows) the closest mode is off by 0.41 / 2.32 /
8.09 m (kinematic 0.38 / 2.59 / 9.33 m) and too sure beyond 1 s (0.70–0.80 inside 2σ): two
logs of another city are little to learn from. Fitting 40,000 windows takes about 15–30 s on
one core; a prediction about 0.8 ms per actor in batches (``benchmarks/bench_predictors.py``).

Examples
--------
>>> from compare.synthetic import synthetic_suite
>>> train = synthetic_suite(0, count_per_kind=6, with_modes=False)
>>> model = KnnPredictor.fit(train, neighbours=8)
>>> modes = model.predict(synthetic_suite(1, count_per_kind=1, with_modes=False)[0])
>>> modes.means.shape[1:], modes.predictor
((60, 2), 'knn')
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Self

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

from compare.predictors.base import Arrays, Predictor
from compare.predictors.evaluate import TARGET_1SIGMA, TARGET_2SIGMA, closest_mode
from compare.predictors.kinematic_model import KinematicPredictor, PredictorNoise
from compare.predictors.windows import TrainingWindows, window_span
from compare.scenario import Modes, Scenario
from us_core.errors import InputError
from us_core.validation import check_integer, check_number

__all__ = ["DEFAULT_WEIGHTS", "MIN_WINDOWS", "KnnPredictor"]

FloatArray = NDArray[np.float64]

#: Feature group weights (see the module docstring).
DEFAULT_WEIGHTS: dict[str, float] = {"state": 1.0, "history": 0.5, "lane": 1.0, "place": 0.0}
#: The fewest training windows :meth:`KnnPredictor.fit` accepts.
MIN_WINDOWS = 20
_AHEAD = (15.0, 35.0, 60.0)  # [m] lane samples ahead of the actor's projection
_GROUPS = {"state": 3, "history": 4, "lane": 4 + 4 * len(_AHEAD), "place": 4}
_BASE = _GROUPS["state"] + _GROUPS["history"] + _GROUPS["lane"]
_OWN_LANE = 1.0  # [m] own-lane candidates: within this of the nearest's distance
_NO_LANE = 6.0  # [m] the lateral position standing for "no lane beside the actor's"
_STRAIGHT = np.array([0.0, 0.0] + [v for a in _AHEAD for v in (a, 0.0)] * 2 + [_NO_LANE, -_NO_LANE])
_GRID = 0.5  # [s] clustering and mode-matching grid
_ITERATIONS = 15  # Lloyd iterations
_MERGE_FLOOR = 0.01  # [m²] variance floor of the merge test
_BLEND = np.linspace(1.0, 0.0, 21)  # candidate β, the larger first (ties to it)
_CHUNK = 256  # queries per batch
_FLOOR = 1e-6  # [m²] added to every variance
_CELL = 2.0  # [m] map cells of a place-bound model
_MAP_SAMPLE = 1.0  # [m] lane sampling of the map check
_MAP_TRAIN_RADIUS = 50.0  # [m] lanes around a training actor kept in the map cells
_MAP_QUERY_RADIUS = 30.0  # [m] lanes around a query checked against them
_MAP_SHARE = 0.5


# --------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------


def _check_scenarios(
    name: str, scenarios: Sequence[Scenario], dt: float | None, history: int, horizon: int | None
) -> float:
    """Check types, time steps, lengths and finiteness; returns the common dt."""
    if isinstance(scenarios, Scenario) or not isinstance(scenarios, Sequence):
        raise InputError(name, f"must be a sequence of Scenario, got {type(scenarios).__name__}")
    common = dt
    for i, s in enumerate(scenarios):
        if not isinstance(s, Scenario):
            raise InputError(name, f"must hold Scenario objects, got {type(s).__name__}", i)
        if common is None:
            common = float(s.dt)
        if not math.isclose(float(s.dt), common, rel_tol=1e-9):
            raise InputError(
                name,
                f"{s.key}: time step {s.dt:g} s, but the model's is {common:g} s (resample the "
                "data or fit a model at this rate)",
                i,
            )
        h = s.history
        for field in ("xy", "heading", "speed", "acceleration", "yaw_rate"):
            if not np.isfinite(np.asarray(getattr(h, field), dtype=float)).all():
                raise InputError(name, f"{s.key}: history.{field} contains NaN or inf", i)
        if len(h.xy) < history:
            raise InputError(
                name,
                f"{s.key}: {len(h.xy)} history states; the predictor needs at least {history} "
                f"(1 s at {common:g} s)",
                i,
            )
        if horizon is not None:
            future = np.asarray(s.future, dtype=float)
            if future.ndim != 2 or future.shape[1] != 2 or len(future) < horizon:
                raise InputError(
                    name,
                    f"{s.key}: a training window needs {horizon} future points (shape "
                    f"({horizon}, 2)), got {future.shape}",
                    i,
                )
            if not np.isfinite(future[:horizon]).all():
                raise InputError(name, f"{s.key}: future contains NaN or inf", i)
    return 0.1 if common is None else common


def _check_weights(weights: Mapping[str, float] | None) -> dict[str, float]:
    out = dict(DEFAULT_WEIGHTS)
    if weights is None:
        return out
    if not isinstance(weights, Mapping):
        raise InputError("weights", f"must be a mapping group -> weight, got {weights!r}")
    for k, v in weights.items():
        if k not in DEFAULT_WEIGHTS:
            raise InputError("weights", f"unknown group {k!r}; valid: {', '.join(DEFAULT_WEIGHTS)}")
        out[k] = check_number(f"weights[{k!r}]", v, low=0.0)
    if sum(out[k] for k in ("state", "history", "lane")) == 0:
        raise InputError("weights", "the state, history and lane weights are all zero")
    return out


# --------------------------------------------------------------------------------------------
# Frames and features
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Frames:
    """Per window: origin (N, 2), heading (N,), state (N, 3) = v, a, ω, kinematic estimates."""

    origin: FloatArray
    heading: FloatArray
    state: FloatArray
    estimates: FloatArray  # (N, 6) state means, for the kinematic prior
    covariances: FloatArray  # (N, 6, 6)
    spreads: FloatArray  # (N,)


def _frames(kin: KinematicPredictor, scenarios: Sequence[Scenario]) -> _Frames:
    """The kinematic state estimates of the windows, vectorised over them.

    The same estimate as :meth:`KinematicPredictor.estimate`
    (:func:`compare.predictors.kinematic_model.fit_state`: least squares polynomials of the last
    speeds and unwrapped headings) and the same state covariance and mode spread
    (:class:`compare.predictors.kinematic_model.StateEstimate`), computed for all windows with one
    history length at once; a test holds the two to 1e-12.
    """
    n = len(scenarios)
    mean = np.zeros((n, 6))
    fit_cov = np.zeros((n, 6, 6))
    by_length: dict[int, list[int]] = {}
    for i, s in enumerate(scenarios):
        by_length.setdefault(len(s.history.xy), []).append(i)
    (w_v, d_v), (w_h, d_h) = kin.speed_fit, kin.heading_fit
    for total, rows in by_length.items():
        idx = np.array(rows)
        n_v = int(min(total, max(2, round(w_v / kin.dt) + 1)))
        n_h = int(min(total, max(2, round(w_h / kin.dt) + 1)))
        heading = np.stack([np.asarray(scenarios[i].history.heading, float)[-n_h:] for i in rows])
        speed = np.stack([np.asarray(scenarios[i].history.speed, float)[-n_v:] for i in rows])
        psi, cov_psi = _poly_fits(np.unwrap(heading, axis=1), kin.dt, d_h)
        vel, cov_vel = _poly_fits(speed, kin.dt, d_v)
        mean[idx, :2] = np.stack([np.asarray(scenarios[i].history.xy, float)[-1] for i in rows])
        mean[idx, 2], mean[idx, 4] = psi[:, 0], psi[:, 1]
        mean[idx, 3], mean[idx, 5] = vel[:, 0], vel[:, 1]
        # (ψ, ω) are state entries 2 and 4; (v, a) are 3 and 5.
        turn, along = np.array([2, 4]), np.array([3, 5])
        fit_cov[np.ix_(idx, turn, turn)] = cov_psi
        fit_cov[np.ix_(idx, along, along)] = cov_vel
    noise = kin.noise
    var = np.tile(
        np.array(
            [
                noise.position,
                noise.position,
                noise.heading,
                noise.speed,
                noise.yaw_rate,
                noise.acceleration,
            ]
        )
        ** 2,
        (n, 1),
    )
    var[:, 4] += (noise.yaw_rate_relative * mean[:, 4]) ** 2
    var[:, 5] += (noise.acceleration_relative * mean[:, 5]) ** 2
    cov = fit_cov.copy()
    cov[:, :2, :2] = 0.0  # the position's share is σ_p² alone
    cov[:, np.arange(6), np.arange(6)] += var
    spreads = np.hypot(noise.mode_yaw_rate, noise.mode_yaw_rate_relative * mean[:, 4])
    return _Frames(
        origin=mean[:, :2].copy(),
        heading=mean[:, 2].copy(),
        state=mean[:, [3, 5, 4]].copy(),
        estimates=mean,
        covariances=cov,
        spreads=spreads,
    )


def _poly_fits(values: FloatArray, dt: float, degree: int) -> tuple[FloatArray, FloatArray]:
    """Least squares polynomials of (A, n) values at τ = (1−n..0)·dt, all rows at once.

    Per row: the value and slope at τ = 0 (A, 2) and their covariance (A, 2, 2), the residual
    variance times the first block of (XᵀX)⁻¹; the degree drops to n − 1 at most. Sums run
    along the last axis, row by row, so that a row's result does not depend on the others.
    """
    n = values.shape[1]
    deg = min(degree, n - 1)
    tau = (np.arange(n) - (n - 1)) * dt
    x = tau[:, None] ** np.arange(deg + 1)  # (n, deg + 1): columns 1, τ, τ²
    inv = np.linalg.inv(x.T @ x)
    xtv = (values[:, None, :] * x.T[None]).sum(axis=2)  # (A, deg + 1)
    b = (xtv[:, None, :] * inv[None]).sum(axis=2)
    fitted = (b[:, None, :] * x[None]).sum(axis=2)  # (A, n)
    dof = n - deg - 1
    var = ((values - fitted) ** 2).sum(axis=1) / dof if dof > 0 else np.zeros(len(values))
    return b[:, :2], var[:, None, None] * inv[None, :2, :2]


def _to_actor(points: FloatArray, origin: FloatArray, heading: float) -> FloatArray:
    c, s = math.cos(heading), math.sin(heading)
    d = points - origin
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


def _lane_features(
    candidates: Sequence[Sequence[FloatArray]], origin: FloatArray, heading: FloatArray
) -> FloatArray:
    """The lane features (B, L) of B windows (module docstring), vectorised over candidates.

    ``candidates[b]`` are window b's candidate paths; ``origin`` (B, 2) and ``heading`` (B,)
    its actor frame. Candidates with fewer than two points, NaN, or no segment longer than
    1e-9 m are ignored; a window without any keeps the straight lane.
    """
    out = np.tile(_STRAIGHT, (len(candidates), 1))
    lines: list[FloatArray] = []
    owners: list[int] = []
    for b, paths in enumerate(candidates):
        for path in paths:
            a = np.asarray(path, dtype=float)
            if a.ndim == 2 and a.shape[1] == 2 and len(a) >= 2 and np.isfinite(a).all():
                lines.append(a)
                owners.append(b)
    if not lines:
        return out
    owner = np.array(owners)
    n = len(lines)
    sizes = np.array([len(x) for x in lines])
    raw = np.concatenate(lines)
    of_point = np.repeat(owner, sizes)
    c, sn = np.cos(heading)[of_point], np.sin(heading)[of_point]
    d = raw - origin[of_point]
    pts = np.column_stack([c * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + c * d[:, 1]])
    pair = np.ones(len(pts) - 1, dtype=bool)
    pair[np.cumsum(sizes)[:-1] - 1] = False  # no segment across two candidates
    start = pts[:-1][pair]
    vec = np.diff(pts, axis=0)[pair]
    nseg = sizes - 1
    seg_off = np.concatenate(([0], np.cumsum(nseg)))
    seg_cand = np.repeat(np.arange(n), nseg)
    ll = np.hypot(vec[:, 0], vec[:, 1])
    ok = ll > 1e-9
    safe = np.where(ok, ll, 1.0)
    tau = np.clip(-(start * vec).sum(axis=1) / (safe * safe), 0.0, 1.0)
    foot = start + tau[:, None] * vec
    dist = np.where(ok, np.hypot(foot[:, 0], foot[:, 1]), np.inf)
    # The nearest segment of each candidate (the first of equals).
    dmin = np.minimum.reduceat(dist, seg_off[:-1])
    hits = np.flatnonzero(dist == dmin[seg_cand])
    _, first = np.unique(seg_cand[hits], return_index=True)
    best = hits[first]
    # Arc lengths per candidate (never summed across candidates or windows: a window's features
    # do not depend on the others in its batch).
    cum = np.concatenate(
        [np.cumsum(ll[a:b]) for a, b in zip(seg_off[:-1], seg_off[1:], strict=True)]
    )
    length = cum[seg_off[1:] - 1]
    s0 = cum[best] - ll[best] + tau[best] * ll[best]
    tangent = vec[best] / safe[best, None]
    rel = -foot[best]  # the actor (origin) relative to its projection
    lateral = tangent[:, 0] * rel[:, 1] - tangent[:, 1] * rel[:, 0]
    direction = np.arctan2(tangent[:, 1], tangent[:, 0])
    target = s0[:, None] + np.array(_AHEAD)  # (n, A)
    inside = np.minimum(target, length[:, None])
    k = np.stack(
        [
            a + np.searchsorted(cum[a:b], inside[j], side="left")
            for j, (a, b) in enumerate(zip(seg_off[:-1], seg_off[1:], strict=True))
        ]
    )
    k = np.minimum(k, seg_off[1:, None] - 1)
    u = np.clip((inside - (cum[k] - ll[k])) / safe[k], 0.0, 1.0)
    last = seg_off[1:] - 1
    last_dir = vec[last] / safe[last, None]
    samples = start[k] + u[..., None] * vec[k]
    samples = samples + np.maximum(target - length[:, None], 0.0)[..., None] * last_dir[:, None]
    ahead = vec[k[:, -1]]
    ahead_dir = np.arctan2(ahead[:, 1], ahead[:, 0])
    # Per window: the nearest candidate, its own lane's leftmost and rightmost, the lanes beside.
    index = np.arange(n)
    valid = np.isfinite(dmin)
    if not valid.any():
        return out
    nearest = _first_per_owner(index[valid], (dmin[valid],), owner[valid])
    windows = owner[nearest]
    near_of = np.full(len(candidates), -1)
    near_of[windows] = nearest
    own = valid & (dmin <= dmin[near_of[owner]] + _OWN_LANE) & (near_of[owner] >= 0)
    left = _first_per_owner(index[own], (-ahead_dir[own],), owner[own])
    right = _first_per_owner(index[own], (ahead_dir[own],), owner[own])
    across = -lateral
    base_across = across[near_of[owner]]
    beside_left = np.full(len(candidates), np.inf)
    beside_right = np.full(len(candidates), -np.inf)
    lm = valid & (across > base_across + _OWN_LANE)
    rm = valid & (across < base_across - _OWN_LANE)
    np.minimum.at(beside_left, owner[lm], across[lm])
    np.maximum.at(beside_right, owner[rm], across[rm])
    width = len(_AHEAD) * 2
    out[windows, 0] = lateral[nearest]
    out[windows, 1] = direction[nearest]
    out[owner[left], 2 : 2 + width] = samples[left].reshape(len(left), width)
    out[owner[right], 2 + width : 2 + 2 * width] = samples[right].reshape(len(right), width)
    out[windows, -2] = np.where(np.isfinite(beside_left[windows]), beside_left[windows], _NO_LANE)
    out[windows, -1] = np.where(
        np.isfinite(beside_right[windows]), beside_right[windows], -_NO_LANE
    )
    return out


def _first_per_owner(
    index: NDArray[np.int64], keys: tuple[FloatArray, ...], owner: NDArray[np.int64]
) -> NDArray[np.int64]:
    """Per owner, the entry of ``index`` with the smallest keys (ties: the smaller index)."""
    order = np.lexsort((index, *reversed(keys), owner))
    o = owner[order]
    head = np.concatenate(([True], o[1:] != o[:-1]))
    return index[order[head]]


def _raw_features(
    scenarios: Sequence[Scenario], frames: _Frames, dt: float, place: bool
) -> FloatArray:
    """Unscaled features (N, D): state, history, lane, and place when asked."""
    back = (round(1.0 / dt), round(0.5 / dt))
    n = len(scenarios)
    out = np.empty((n, _BASE + (_GROUPS["place"] if place else 0)))
    out[:, :3] = frames.state
    past = np.array(
        [[np.asarray(s.history.xy, dtype=float)[-1 - k] for k in back] for s in scenarios]
    ).reshape(n, 2, 2)
    c = np.cos(frames.heading)[:, None]
    sn = np.sin(frames.heading)[:, None]
    d = past - frames.origin[:, None]
    hist = np.stack([c * d[..., 0] + sn * d[..., 1], -sn * d[..., 0] + c * d[..., 1]], axis=-1)
    out[:, 3:7] = hist.reshape(n, 4)
    out[:, 7:_BASE] = _lane_features(
        [s.candidates for s in scenarios], frames.origin, frames.heading
    )
    if place:
        out[:, _BASE:] = np.column_stack(
            [frames.origin, np.cos(frames.heading), np.sin(frames.heading)]
        )
    return out


def _column_weights(weights: Mapping[str, float]) -> FloatArray:
    cols = [np.full(_GROUPS[g], weights[g]) for g in ("state", "history", "lane")]
    if weights["place"] > 0:
        cols.append(np.full(_GROUPS["place"], weights["place"]))
    return np.concatenate(cols)


# --------------------------------------------------------------------------------------------
# Map cells of a place-bound model
# --------------------------------------------------------------------------------------------


def _lane_samples(scenario: Scenario, radius: float) -> FloatArray:
    """Points every 1 m along every lane (from its start), those within ``radius``."""
    pts = []
    for line in scenario.lanes.centerlines.values():
        a = np.asarray(line, dtype=float)
        if a.ndim != 2 or a.shape[1] != 2 or len(a) < 2 or not np.isfinite(a).all():
            continue
        arcs = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(a, axis=0).T))))
        s = np.arange(0.0, arcs[-1] + 1e-9, _MAP_SAMPLE)
        pts.append(np.column_stack([np.interp(s, arcs, a[:, 0]), np.interp(s, arcs, a[:, 1])]))
    if not pts:
        return np.zeros((0, 2))
    p = np.concatenate(pts)
    return p[np.hypot(*(p - scenario.position).T) <= radius]


def _cells(points: FloatArray) -> NDArray[np.int64]:
    """Sorted unique codes of the 2 m cells holding ``points``."""
    ij = np.floor(points / _CELL).astype(np.int64)
    return np.unique(ij[:, 0] * np.int64(1 << 32) + ij[:, 1])


# --------------------------------------------------------------------------------------------
# The neighbour bank and the modes
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Bank:
    """Training windows as the prediction reads them (actor frames)."""

    features: FloatArray  # (N, D) weighted, standardised
    futures: FloatArray  # (N, H, 2)
    tangents: FloatArray  # (N, H, 2) unit tangents of the futures
    speeds: FloatArray  # (N,)
    tree: cKDTree

    @classmethod
    def build(cls, features: FloatArray, futures: FloatArray, speeds: FloatArray) -> _Bank:
        return cls(features, futures, _tangents(futures), speeds, cKDTree(features))


def _tangents(futures: FloatArray) -> FloatArray:
    """Unit tangents (N, H, 2) of the paths origin → futures (zero where a path stands)."""
    path = np.concatenate([np.zeros((futures.shape[0], 1, 2)), futures], axis=1)
    d = np.gradient(path, axis=1)[:, 1:]
    norm = np.hypot(d[..., 0], d[..., 1])
    return np.where(norm[..., None] > 1e-9, d / np.maximum(norm, 1e-12)[..., None], 0.0)


def _grid(dt: float, horizon: int) -> NDArray[np.int64]:
    """Waypoint indices every 0.5 s (every waypoint when dt does not divide 0.5 s)."""
    k = round(_GRID / dt)
    if k < 1 or abs(k * dt - _GRID) > 1e-9:
        return np.arange(horizon)
    return np.arange(k - 1, horizon, k)


def _prior_knots(dt: float, horizon: int) -> NDArray[np.int64]:
    """Waypoints where the kinematic prior is propagated: the first 0.5 s, then every 0.5 s."""
    grid = _grid(dt, horizon)
    return np.union1d(np.arange(min(int(grid[0]), horizon)), grid)


def _kmeans(x: FloatArray, w: FloatArray, modes: int) -> NDArray[np.int64]:
    """Weighted k-means of (B, k, D) samples: labels (B, k) (module docstring, step 3)."""
    b, k, _ = x.shape
    wsum = w.sum(axis=1, keepdims=True)
    centres = [(w[..., None] * x).sum(axis=1) / wsum]
    d2 = ((x - centres[0][:, None]) ** 2).sum(axis=2)
    for _ in range(1, min(modes, k)):
        far = np.argmax(w * d2, axis=1)
        c = x[np.arange(b), far]
        centres.append(c)
        d2 = np.minimum(d2, ((x - c[:, None]) ** 2).sum(axis=2))
    cen = np.stack(centres, axis=1)  # (B, M, D)
    labels = np.full((b, k), -1, dtype=np.int64)
    for _ in range(_ITERATIONS):
        dist = ((x[:, :, None, :] - cen[:, None, :, :]) ** 2).sum(axis=3)  # (B, k, M)
        new_labels = np.argmin(dist, axis=2)
        if np.array_equal(new_labels, labels):
            break  # converged everywhere: more iterations would change nothing
        labels = new_labels
        one = (labels[..., None] == np.arange(cen.shape[1])) * w[..., None]  # (B, k, M)
        mass = one.sum(axis=1)  # (B, M)
        new = (np.swapaxes(one, 1, 2) @ x) / np.maximum(mass, 1e-300)[..., None]
        cen = np.where(mass[..., None] > 0, new, cen)
    return labels


def _merge(
    labels: NDArray[np.int64], x: FloatArray, w: FloatArray, modes: int, tau: float
) -> NDArray[np.int64]:
    """Merge clusters closer than ``tau`` (module docstring, step 3); ``x`` is (B, k, G, 2)."""
    b = labels.shape[0]
    pairs = [(i, j) for i in range(modes) for j in range(i + 1, modes)]
    if not pairs:
        return labels
    src_of = np.array([j for _, j in pairs])
    dst_of = np.array([i for i, _ in pairs])
    g = x.shape[2]
    ref = (w[:, None, :] @ x.reshape(b, x.shape[1], -1)).reshape(b, g, 2) / w.sum(axis=1)[
        :, None, None
    ]
    xc = x - ref[:, None]
    prods = np.concatenate([xc, xc[..., :1] * xc, xc[..., 1:] * xc[..., 1:]], axis=-1)
    prods = prods.reshape(b, x.shape[1], g * 5)
    for _ in range(modes - 1):
        one = (labels[..., None] == np.arange(modes)) * w[..., None]  # (B, k, M)
        mass = one.sum(axis=1)
        safe = np.maximum(mass, 1e-300)[..., None, None]
        mom = (np.swapaxes(one, 1, 2) @ prods).reshape(b, modes, g, 5) / safe
        mean = mom[..., :2]
        cxx = mom[..., 2] - mean[..., 0] ** 2
        cxy = mom[..., 3] - mean[..., 0] * mean[..., 1]
        cyy = mom[..., 4] - mean[..., 1] ** 2
        sep = np.full((b, len(pairs)), np.inf)
        for p, (i, j) in enumerate(pairs):
            sa = 0.5 * (cxx[:, i] + cxx[:, j]) + _MERGE_FLOOR
            sc = 0.5 * (cyy[:, i] + cyy[:, j]) + _MERGE_FLOOR
            sb = 0.5 * (cxy[:, i] + cxy[:, j])
            d = mean[:, i] - mean[:, j]
            q = (sc * d[..., 0] ** 2 - 2 * sb * d[..., 0] * d[..., 1] + sa * d[..., 1] ** 2) / (
                sa * sc - sb * sb
            )
            both = (mass[:, i] > 0) & (mass[:, j] > 0)
            sep[:, p] = np.where(both, q.max(axis=1), np.inf)
        best = np.argmin(sep, axis=1)
        go = sep[np.arange(b), best] < tau
        if not go.any():
            break
        move = go[:, None] & (labels == src_of[best][:, None])
        labels = np.where(move, dst_of[best][:, None], labels)
    return labels


@dataclass(frozen=True)
class _Params:
    neighbours: int
    modes: int
    prior_strength: float
    separation: float
    speed_memory: float
    bandwidth: float


def _gain(t: FloatArray, memory: float) -> FloatArray:
    """∫₀ᵗ exp(−s/τ) ds = τ(1 − exp(−t/τ)): how far a speed difference carries by time t."""
    if memory == 0:
        return np.zeros_like(t)
    if math.isinf(memory):
        return t
    return memory * -np.expm1(-t / memory)


@dataclass(frozen=True, eq=False)
class _Parts:
    """The pieces of B predictions before the blend (actor frames)."""

    means: FloatArray  # (B, M, H, 2) cluster means
    covariances: FloatArray  # (B, M, H, 2, 2) inflated cluster covariances
    mass: FloatArray  # (B, M) cluster weights n_c (0: no cluster)
    prior_means: FloatArray  # (B, M, H, 2) the nearest kinematic mode's
    prior_covariances: FloatArray  # (B, M, H, 2, 2)
    kth: FloatArray  # (B,) distance of the k-th neighbour


def _kinematic_prior(
    kin: KinematicPredictor, frames: _Frames, rows: NDArray[np.int64]
) -> tuple[FloatArray, FloatArray]:
    """The kinematic modes in the actor frames, (B, 3, H, 2) and (B, 3, H, 2, 2)."""
    m = frames.estimates[rows].copy()
    m[:, :3] = 0.0  # the actor frame: origin and heading zero
    times = kin.times
    coarse = times[_prior_knots(kin.dt, kin.horizon)]
    if len(coarse) == len(times) or not math.isclose(float(coarse[-1]), float(times[-1])):
        mu, cov, _ = kin.propagate(m, frames.covariances[rows], frames.spreads[rows])
        return mu, cov
    mu, cov, _ = kin.propagate(m, frames.covariances[rows], frames.spreads[rows], times=coarse)
    spline = _interpolation(kin.dt, kin.horizon)
    # The means: the cubic spline through (0, 0) and the coarse means, as one linear map.
    means = spline[:, 1:] @ mu
    # The covariances: the same spline through their Cholesky factors (the standard deviations
    # grow smoothly, about linearly in t; the variances do not), and Σ = F·Fᵀ stays positive
    # semidefinite whatever the spline does.
    chol = np.linalg.cholesky(cov)
    sd0 = np.sqrt(frames.covariances[rows][:, 0, 0])  # the position's σ at t = 0
    c0 = sd0[:, None, None, None, None] * np.broadcast_to(np.eye(2), cov.shape[:2] + (1, 2, 2))
    stacked = np.concatenate([c0, chol], axis=2)
    factors = (spline @ stacked.reshape(stacked.shape[:3] + (4,))).reshape(means.shape[:3] + (2, 2))
    return means, factors @ np.swapaxes(factors, -1, -2)


@functools.lru_cache(maxsize=8)
def _interpolation(dt: float, horizon: int) -> FloatArray:
    """The cubic spline from t = 0 and the prior's knots to every waypoint, as a matrix.

    Shape (H, K + 1); read-only, shared by every call.
    """
    times = np.arange(1, horizon + 1) * dt
    knots = np.concatenate(([0.0], times[_prior_knots(dt, horizon)]))
    spline = CubicSpline(knots, np.eye(len(knots)), axis=0)(times)
    spline.setflags(write=False)
    return spline


def _parts(
    bank: _Bank,
    query: FloatArray,
    speed: FloatArray,
    prior: tuple[FloatArray, FloatArray],
    params: _Params,
    dt: float,
) -> _Parts:
    """Steps 1–4 of the module docstring, and the kinematic mode matched to each cluster."""
    b = len(query)
    k = min(params.neighbours, bank.features.shape[0])
    dist, idx = bank.tree.query(query, k=k)
    dist = np.asarray(dist, dtype=float).reshape(b, k)
    idx = np.asarray(idx, dtype=np.int64).reshape(b, k)
    # Floored so that far neighbours keep a (vanishing) weight: every cluster stays defined.
    w = np.exp(-0.5 * np.minimum((dist / params.bandwidth) ** 2, 1400.0))
    h = bank.futures.shape[1]
    t = np.arange(1, h + 1) * dt
    shift = (speed[:, None] - bank.speeds[idx])[..., None, None] * _gain(t, params.speed_memory)[
        None, None, :, None
    ]
    y = bank.futures[idx] + shift * bank.tangents[idx]  # (B, k, H, 2)
    grid = _grid(dt, h)
    m = params.modes
    labels = _kmeans(y[:, :, grid].reshape(b, k, -1), w, m)
    if params.separation > 0:
        labels = _merge(labels, y[:, :, grid], w, m, params.separation)
    one = (labels[..., None] == np.arange(m)) * w[..., None]  # (B, k, M)
    wm = np.swapaxes(one, 1, 2)  # (B, M, k)
    mass = one.sum(axis=1)  # (B, M)
    safe = np.maximum(mass, 1e-300)
    # Moments about the neighbours' weighted mean (small numbers: no cancellation): x, y,
    # xx, xy, yy per waypoint, all clusters in one product.
    ref = (w[:, None, :] @ y.reshape(b, k, h * 2)).reshape(b, h, 2) / w.sum(axis=1)[:, None, None]
    yc = y - ref[:, None]
    prods = np.concatenate([yc, yc[..., :1] * yc, yc[..., 1:] * yc[..., 1:]], axis=-1)
    mom = (wm @ prods.reshape(b, k, h * 5)).reshape(b, m, h, 5) / safe[..., None, None]
    mc = mom[..., :2]
    cov = np.empty((b, m, h, 2, 2))
    cov[..., 0, 0] = np.maximum(mom[..., 2] - mc[..., 0] ** 2, 0.0)  # rounding below 0
    cov[..., 1, 1] = np.maximum(mom[..., 4] - mc[..., 1] ** 2, 0.0)
    cov[..., 0, 1] = cov[..., 1, 0] = mom[..., 3] - mc[..., 0] * mc[..., 1]
    means = mc + ref[:, None]
    neff = mass**2 / np.maximum((wm**2).sum(axis=2), 1e-300)
    cov = cov * (1.0 + 1.0 / np.maximum(neff, 1e-12))[..., None, None, None]
    kmu, kcov = prior
    diff = means[:, :, None, grid] - kmu[:, None, :, grid]  # (B, M, 3, G, 2)
    near = np.argmin(np.hypot(diff[..., 0], diff[..., 1]).mean(axis=3), axis=2)  # (B, M)
    rows = np.arange(b)[:, None]
    return _Parts(means, cov, mass, kmu[rows, near], kcov[rows, near], dist[:, -1])


def _blend(
    parts: _Parts, beta: FloatArray, prior_strength: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Steps 5–6: means (B, M, H, 2), covariances (B, M, H, 2, 2), probabilities (B, M)."""
    lam = parts.mass / (parts.mass + prior_strength)  # (B, M)
    tau = (lam[..., None] * beta)[..., None]  # (B, M, H, 1)
    delta = parts.means - parts.prior_means
    means = parts.prior_means + tau * delta
    t2 = tau[..., None]
    outer = delta[..., :, None] * delta[..., None, :]
    covs = t2 * parts.covariances + (1.0 - t2) * parts.prior_covariances
    covs = covs + t2 * (1.0 - t2) * outer + _FLOOR * np.eye(2)
    alive = parts.mass > 0
    count = alive.sum(axis=1, keepdims=True)
    prob = np.where(alive, parts.mass + prior_strength / count, 0.0)
    return means, covs, prob / prob.sum(axis=1, keepdims=True)


def _fit_blend(parts: _Parts, future: FloatArray, prior_strength: float) -> FloatArray:
    """β per waypoint (step 5): the smallest mean error of the best mode at t, on a grid."""
    lam = (parts.mass / (parts.mass + prior_strength))[..., None, None]  # (N, M, 1, 1)
    delta = parts.means - parts.prior_means
    dead = parts.mass <= 0
    table = np.empty((len(_BLEND), future.shape[1]))
    for i, beta in enumerate(_BLEND):
        gap = parts.prior_means + (lam * beta) * delta - future[:, None]
        err = np.hypot(gap[..., 0], gap[..., 1])  # (N, M, H)
        err[dead] = np.inf
        table[i] = err.min(axis=1).mean(axis=0)
    return _BLEND[np.argmin(table, axis=0)]


def _rotate(
    means: FloatArray, covs: FloatArray, origin: FloatArray, heading: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Actor frame → map frame for (B, M, H, 2) means and (B, M, H, 2, 2) covariances."""
    c = np.cos(heading)[:, None, None]
    s = np.sin(heading)[:, None, None]
    x, y = means[..., 0], means[..., 1]
    mu = np.stack([c * x - s * y, s * x + c * y], axis=-1) + origin[:, None, None, :]
    a, b, d = covs[..., 0, 0], covs[..., 0, 1], covs[..., 1, 1]
    cc, ss, cs = c * c, s * s, c * s
    xx = cc * a - 2 * cs * b + ss * d
    yy = ss * a + 2 * cs * b + cc * d
    xy = cs * (a - d) + (cc - ss) * b
    cov = np.stack([np.stack([xx, xy], -1), np.stack([xy, yy], -1)], -2)
    return mu, cov


def _fit_calibration(future: FloatArray, means: FloatArray, covs: FloatArray) -> FloatArray:
    """Per waypoint (s_t², f_t²) so that ``s²·(Σ + f²·I)`` has the Gaussian's coverages.

    ``future``, ``means`` (N, H, 2) and ``covs`` (N, H, 2, 2) are the ground truth and the
    closest modes of held-out windows. For each f² on a grid (0, then 40 values from 0.3 % to
    10 times the median variance at that waypoint) the best s² follows from the sorted D²
    (the coverage of ``D²/s² ≤ r²``, s² on a logarithmic grid from 10⁻³ to 10³); the pair with
    the smallest sum of the two squared deviations wins (the smallest f², then s², among equals).
    """
    n, h = future.shape[:2]
    scales = np.geomspace(1e-3, 1e3, 1201)
    out = np.zeros((h, 2))
    d = future - means
    for t in range(h):
        c = covs[:, t]
        typical = float(np.median(0.5 * (c[:, 0, 0] + c[:, 1, 1])))
        floors = np.concatenate(([0.0], typical * np.geomspace(3e-3, 10.0, 40)))
        a = c[None, :, 0, 0] + floors[:, None]
        b = np.broadcast_to(c[None, :, 0, 1], a.shape)
        e = c[None, :, 1, 1] + floors[:, None]
        dx, dy = d[None, :, t, 0], d[None, :, t, 1]
        d2 = np.sort((e * dx * dx - 2 * b * dx * dy + a * dy * dy) / (a * e - b * b), axis=1)
        f1 = np.stack([np.searchsorted(row, scales, side="right") for row in d2]) / n
        f2 = np.stack([np.searchsorted(row, 4.0 * scales, side="right") for row in d2]) / n
        err = (f1 - TARGET_1SIGMA) ** 2 + (f2 - TARGET_2SIGMA) ** 2  # (F, S)
        j, i = np.unravel_index(int(np.argmin(err)), err.shape)
        out[t] = scales[i], floors[j]
    return out


def _calibrate(covs: FloatArray, calibration: FloatArray) -> FloatArray:
    """Apply (s², f²) per waypoint to (..., H, 2, 2) covariances."""
    s2 = calibration[:, 0, None, None]
    f2 = calibration[:, 1, None, None]
    return s2 * (covs + f2 * np.eye(2))


def _mahalanobis(future: FloatArray, means: FloatArray, covs: FloatArray) -> FloatArray:
    """D² of (..., 2) points under (..., 2) means and (..., 2, 2) covariances."""
    d = future - means
    a, b, c = covs[..., 0, 0], covs[..., 0, 1], covs[..., 1, 1]
    return (c * d[..., 0] ** 2 - 2 * b * d[..., 0] * d[..., 1] + a * d[..., 1] ** 2) / (
        a * c - b * b
    )


def _tracks(scenarios: Sequence[Scenario]) -> list[str]:
    """Cross-fitting groups: chains of overlapping windows of one actor of one recording."""
    spans = [window_span(s) for s in scenarios]
    order = sorted(
        range(len(scenarios)),
        key=lambda i: (spans[i][0], scenarios[i].actor_id, spans[i][1] or 0, i),
    )
    labels = [""] * len(scenarios)
    previous: tuple[str, str] | None = None
    end = 0
    chain = 0
    for i in order:
        recording, first, last = spans[i]
        track = (recording, scenarios[i].actor_id)
        if first is None or last is None:  # no span: the whole recording of this actor
            labels[i] = f"{recording}/{track[1]}"
            previous = None
            continue
        if track != previous or first > end:
            chain += 1
            end = last
        end = max(end, last)
        previous = track
        labels[i] = f"{recording}/{track[1]}#{chain}"
    return labels


def _horizon_rows(dt: float, horizon: int) -> list[int]:
    """Waypoint indices of the whole seconds 1 s, 2 s, … within the horizon."""
    step = max(1, round(1.0 / dt))
    return list(range(step - 1, horizon, step))


def _describe_data(train: Sequence[Scenario]) -> str:
    sources: dict[str, int] = {}
    for s in train:
        sources[s.source] = sources.get(s.source, 0) + 1
    recordings = len({window_span(s)[0] for s in train})
    parts = ", ".join(f"{v} {k}" for k, v in sorted(sources.items()))
    return f"{len(train)} windows ({parts}) from {recordings} recordings"


# --------------------------------------------------------------------------------------------
# The predictor
# --------------------------------------------------------------------------------------------


class KnnPredictor(Predictor):
    """Nearest-neighbour multimodal predictor (the model is in the module docstring).

    Build it with :meth:`fit` (or :meth:`~compare.predictors.base.Predictor.load`); the
    constructor takes a fitted state.

    Attributes
    ----------
    params : dict
        ``neighbours``, ``modes``, ``prior_strength``, ``separation`` and the fitted
        ``bandwidth``.
    weights : dict
        Feature group weights.
    blend : ndarray, shape (H,)
        β per waypoint.
    calibration : ndarray, shape (H, 2)
        (s², f²) per waypoint.
    training : TrainingWindows
        The windows it was fitted on.
    held_out : dict
        The cross-fitted calibration on the training windows: coverages at 1, 2, … s.
    """

    name = "knn"
    version = 1

    def __init__(
        self,
        *,
        features: FloatArray,
        futures: FloatArray,
        speeds: FloatArray,
        centre: FloatArray,
        scale: FloatArray,
        weights: Mapping[str, float],
        params: Mapping[str, Any],
        blend: FloatArray,
        calibration: FloatArray,
        dt: float,
        kinematic: KinematicPredictor,
        training: TrainingWindows,
        description: str,
        held_out: Mapping[str, Any],
        map_cells: NDArray[np.int64] | None = None,
        label: str = "knn",
    ) -> None:
        self.weights = _check_weights(weights)
        self._params = _Params(
            neighbours=int(params["neighbours"]),
            modes=int(params["modes"]),
            prior_strength=float(params["prior_strength"]),
            separation=float(params["separation"]),
            speed_memory=float(params["speed_memory"]),
            bandwidth=float(params["bandwidth"]),
        )
        self.centre = np.asarray(centre, dtype=np.float64)
        self.scale = np.asarray(scale, dtype=np.float64)
        self.blend = np.asarray(blend, dtype=np.float64)
        self.calibration = np.asarray(calibration, dtype=np.float64)
        self.dt = float(dt)
        self.kinematic = kinematic
        self.training = training
        self.description = description
        self.held_out = dict(held_out)
        self.map_cells = map_cells
        self.label = label
        self._bank = _Bank.build(
            np.asarray(features, dtype=np.float64),
            np.asarray(futures, dtype=np.float64),
            np.asarray(speeds, dtype=np.float64),
        )
        h = self._bank.futures.shape[1]
        if self.blend.shape != (h,) or self.calibration.shape != (h, 2):
            raise InputError("blend", f"must have shapes ({h},) and ({h}, 2)")

    @property
    def params(self) -> dict[str, Any]:
        """The options and the fitted bandwidth."""
        p = self._params
        return {
            "neighbours": p.neighbours,
            "modes": p.modes,
            "prior_strength": p.prior_strength,
            "separation": p.separation,
            "speed_memory": p.speed_memory,
            "bandwidth": p.bandwidth,
        }

    @property
    def horizon(self) -> int:
        """Number of waypoints H."""
        return int(self._bank.futures.shape[1])

    @property
    def place_bound(self) -> bool:
        """Whether the model uses the map-frame place features (and is bound to its map)."""
        return self.weights["place"] > 0

    # ----------------------------------------------------------------------------------------
    # Fitting
    # ----------------------------------------------------------------------------------------

    @classmethod
    def fit(
        cls,
        train: Sequence[Scenario],
        *,
        neighbours: int = 32,
        modes: int = 3,
        prior_strength: float = 0.25,
        separation: float = 9.0,
        speed_memory: float = 2.0,
        weights: Mapping[str, float] | None = None,
        folds: int = 5,
        calibration_windows: int = 5000,
        horizon: int = 60,
        kinematic: KinematicPredictor | None = None,
        description: str | None = None,
        label: str = "knn",
        progress: Callable[[str, int, int], None] | None = None,
        **unknown: Any,
    ) -> Self:
        """Fit on the training windows ``train``.

        Parameters
        ----------
        train : sequence of Scenario
            Training windows with ground truth: at least :data:`MIN_WINDOWS`, from at least
            two tracks, each with at least ``horizon`` future points and 1 s of history.
        neighbours : int
            k, the neighbours retrieved per query (>= 1; at most the training windows).
        modes : int
            M, the most modes per prediction (1, 2 or 3).
        prior_strength : float
            n0 > 0 [effective neighbours]: the weight of the kinematic prediction.
        separation : float
            Clusters closer than this (squared Mahalanobis distance of their means) merge;
            0 keeps all M.
        speed_memory : float
            τ >= 0 [s] of the speed correction (``math.inf``: the difference persists; 0: no
            correction).
        weights : mapping, optional
            Feature group weights (``state``, ``history``, ``lane``, ``place``), default
            :data:`DEFAULT_WEIGHTS`.
        folds : int
            Folds of the cross-fitting (>= 2; fewer when there are fewer tracks).
        calibration_windows : int
            At most this many held-out windows fit β and the calibration (>= 10).
        horizon : int
            H, the waypoints predicted.
        kinematic : KinematicPredictor, optional
            The prior (default ``KinematicPredictor(horizon=H, dt=dt of the data)``).
        description : str, optional
            The training data, in words, for :meth:`describe` (default: counted from the
            windows).
        label : str
            ``Modes.predictor`` of the predictions.
        progress : callable, optional
            Called as ``progress(stage, done, total)`` while fitting (stages ``"features"``
            and ``"calibration"``).

        Raises
        ------
        InputError
            No or too few windows, NaN in a history or a future, a future shorter than the
            horizon, mixed time steps, windows of one track only, a bad option.
        """
        if unknown:
            raise InputError(
                "options", f"unknown option(s) {', '.join(sorted(unknown))} for the knn predictor"
            )
        neighbours = check_integer("neighbours", neighbours, low=1)
        modes = check_integer("modes", modes, low=1)
        if modes > 3:
            raise InputError("modes", f"must be 1, 2 or 3, got {modes}")
        prior = check_number("prior_strength", prior_strength, low=0.0, strict=True)
        separation = check_number("separation", separation, low=0.0)
        if not (isinstance(speed_memory, int | float) and speed_memory == math.inf):
            speed_memory = check_number("speed_memory", speed_memory, low=0.0)
        folds = check_integer("folds", folds, low=2)
        cap = check_integer("calibration_windows", calibration_windows, low=10)
        horizon = check_integer("horizon", horizon, low=1)
        w = _check_weights(weights)
        if isinstance(train, Scenario) or not isinstance(train, Sequence) or len(train) == 0:
            raise InputError("train", "no training windows; fit needs scenarios with ground truth")
        first = train[0]
        if not isinstance(first, Scenario):
            raise InputError("train", f"must hold Scenario objects, got {type(first).__name__}", 0)
        dt = _check_scenarios("train", train, None, round(1.0 / first.dt) + 1, horizon)
        if len(train) < MIN_WINDOWS:
            raise InputError(
                "train",
                f"too little data: {len(train)} windows; the knn predictor needs at least "
                f"{MIN_WINDOWS}",
            )
        kin = KinematicPredictor(horizon=horizon, dt=dt) if kinematic is None else kinematic
        if not isinstance(kin, KinematicPredictor):
            raise InputError("kinematic", f"must be a KinematicPredictor, got {kin!r}")
        if kin.horizon != horizon or not math.isclose(kin.dt, dt):
            raise InputError("kinematic", f"must have horizon {horizon} and dt {dt:g}, got {kin!r}")
        groups = _tracks(train)
        unique = sorted(set(groups))
        if len(unique) < 2:
            raise InputError(
                "train",
                f"all {len(train)} windows come from one track ({unique[0]}); the cross-fitted "
                "calibration needs windows of at least two tracks",
            )
        report = progress if progress is not None else _silent
        n = len(train)
        report("features", 0, n)
        frames = _frames(kin, train)
        raw = _raw_features(train, frames, dt, w["place"] > 0)
        report("features", n, n)
        centre = raw.mean(axis=0)
        spread = raw.std(axis=0)
        scale = np.where(spread > 1e-9, spread, 1.0)
        z = (raw - centre) / scale * _column_weights(w)
        futures = np.empty((n, horizon, 2))
        for i, s in enumerate(train):
            future = np.asarray(s.future, dtype=float)[:horizon]
            futures[i] = _to_actor(future, frames.origin[i], float(frames.heading[i]))
        speeds = frames.state[:, 0].copy()
        # Cross-fitting: whole tracks to folds, dealt in a fixed shuffled order of the tracks.
        k_folds = min(folds, len(unique))
        order = np.random.default_rng(0).permutation(len(unique))
        fold_of = {unique[int(j)]: r % k_folds for r, j in enumerate(order)}
        fold = np.array([fold_of[g] for g in groups])
        chosen = np.unique(np.linspace(0, n - 1, min(n, cap)).round().astype(np.int64))
        banks = []
        kth = np.empty(len(chosen))
        for f in range(k_folds):
            inside = np.flatnonzero(fold != f)
            held = np.flatnonzero(fold[chosen] == f)  # positions in ``chosen``
            bank = _Bank.build(z[inside], futures[inside], speeds[inside])
            banks.append((bank, held))
            if len(held):
                dist, _ = bank.tree.query(z[chosen[held]], k=min(neighbours, len(inside)))
                kth[held] = np.asarray(dist, dtype=float).reshape(len(held), -1)[:, -1]
        bandwidth = float(np.median(kth))
        if not (math.isfinite(bandwidth) and bandwidth > 0):
            bandwidth = 1.0  # every held-out window coincides with its neighbours
        params = _Params(neighbours, modes, prior, separation, float(speed_memory), bandwidth)
        pieces: list[tuple[NDArray[np.int64], _Parts]] = []
        done = 0
        for bank, held in banks:
            for a in range(0, len(held), _CHUNK):
                pos = held[a : a + _CHUNK]
                rows = chosen[pos]
                prior_modes = _kinematic_prior(kin, frames, rows)
                pieces.append((pos, _parts(bank, z[rows], speeds[rows], prior_modes, params, dt)))
                done += len(pos)
                report("calibration", done, len(chosen))
        parts = _gather(pieces, len(chosen))
        target = futures[chosen]
        blend = _fit_blend(parts, target, prior)
        means, covs, probs = _blend(parts, blend, prior)
        pick = closest_mode(means, target, probs, dt=dt)
        r = np.arange(len(chosen))
        calibration = _fit_calibration(target, means[r, pick], covs[r, pick])
        after = _mahalanobis(target, means[r, pick], _calibrate(covs[r, pick], calibration))
        rows_s = _horizon_rows(dt, horizon)
        held_out = {
            "windows": int(len(chosen)),
            "folds": int(k_folds),
            "horizons": [round((j + 1) * dt, 9) for j in rows_s],
            "inside_1sigma": [float(np.mean(after[:, j] <= 1.0)) for j in rows_s],
            "inside_2sigma": [float(np.mean(after[:, j] <= 4.0)) for j in rows_s],
        }
        cells = None
        if w["place"] > 0:
            cells = _cells(np.concatenate([_lane_samples(s, _MAP_TRAIN_RADIUS) for s in train]))
        return cls(
            features=z,
            futures=futures,
            speeds=speeds,
            centre=centre,
            scale=scale,
            weights=w,
            params={
                "neighbours": neighbours,
                "modes": modes,
                "prior_strength": prior,
                "separation": separation,
                "speed_memory": float(speed_memory),
                "bandwidth": bandwidth,
            },
            blend=blend,
            calibration=calibration,
            dt=dt,
            kinematic=kin,
            training=TrainingWindows.from_scenarios(train),
            description=description if description is not None else _describe_data(train),
            held_out=held_out,
            map_cells=cells,
            label=label,
        )

    # ----------------------------------------------------------------------------------------
    # Prediction
    # ----------------------------------------------------------------------------------------

    def predict_many(self, scenarios: Sequence[Scenario]) -> list[Modes]:
        """The modes of every scenario (the model in the module docstring), map frame.

        Raises
        ------
        InputError
            A history with NaN or inf or shorter than 1 s, another time step than the model's,
            or (for a place-bound model) a scene off the training map.
        """
        _check_scenarios("scenarios", scenarios, self.dt, round(1.0 / self.dt) + 1, None)
        if len(scenarios) == 0:
            return []
        if self.map_cells is not None:
            for i, s in enumerate(scenarios):
                self._check_map(s, i)
        frames = _frames(self.kinematic, scenarios)
        raw = _raw_features(scenarios, frames, self.dt, self.place_bound)
        z = (raw - self.centre) / self.scale * _column_weights(self.weights)
        out: list[Modes] = []
        p = self._params
        for a in range(0, len(scenarios), _CHUNK):
            rows = np.arange(a, min(a + _CHUNK, len(scenarios)))
            prior_modes = _kinematic_prior(self.kinematic, frames, rows)
            parts = _parts(self._bank, z[rows], frames.state[rows, 0], prior_modes, p, self.dt)
            mu, cov, prob = _blend(parts, self.blend, p.prior_strength)
            cov = _calibrate(cov, self.calibration)
            mu, cov = _rotate(mu, cov, frames.origin[rows], frames.heading[rows])
            for r in range(len(rows)):
                keep = prob[r] > 0
                out.append(
                    Modes(
                        mu[r][keep], cov[r][keep], prob[r][keep], dt=self.dt, predictor=self.label
                    )
                )
        return out

    def _check_map(self, scenario: Scenario, index: int) -> None:
        cells = self.map_cells
        if cells is None:
            return
        pts = _lane_samples(scenario, _MAP_QUERY_RADIUS)
        share = float(np.isin(_cells_of(pts), cells).mean()) if len(pts) else 0.0
        if share < _MAP_SHARE:
            raise InputError(
                "scenarios",
                f"{scenario.key}: its lanes are not on the map this place-bound model was "
                f"trained on (only {share:.0%} of the lanes within {_MAP_QUERY_RADIUS:g} m lie "
                "on it); fit a model without place features (weights['place'] = 0) to predict "
                "on other maps",
                index,
            )

    # ----------------------------------------------------------------------------------------
    # Description and files
    # ----------------------------------------------------------------------------------------

    def describe(self) -> dict[str, Any]:
        """Name, training data and size, parameters, and the held-out calibration."""
        rows = _horizon_rows(self.dt, self.horizon)
        return {
            "predictor": self.name,
            "model": "nearest neighbours in the actor frame (compare.predictors.knn)",
            "training_data": self.description,
            "training_windows": 0 if self.training is None else len(self.training),
            "parameters": {
                **self.params,
                "weights": dict(self.weights),
                "horizon": self.horizon,
                "dt": self.dt,
                "place_bound": self.place_bound,
                "kinematic_prior": repr(self.kinematic),
            },
            "blend": {
                "horizons": [round((j + 1) * self.dt, 9) for j in rows],
                "beta": self.blend[rows].tolist(),
                "scale": np.sqrt(self.calibration[rows, 0]).tolist(),
                "floor": np.sqrt(self.calibration[rows, 1]).tolist(),
            },
            "held_out": self.held_out,
        }

    def _to_arrays(self) -> Arrays:
        k = self.kinematic
        meta = {
            "params": self.params,
            "weights": self.weights,
            "dt": self.dt,
            "description": self.description,
            "held_out": self.held_out,
            "label": self.label,
            "kinematic": {
                "noise": k.noise.as_dict(),
                "horizon": k.horizon,
                "dt": k.dt,
                "turn_rate_spread": k.turn_rate_spread,
                "speed_fit": list(k.speed_fit),
                "heading_fit": list(k.heading_fit),
                "acceleration_time": k.acceleration_time,
                "label": k.label,
            },
        }
        arrays: Arrays = {
            "meta": np.array(json.dumps(meta)),
            "features": self._bank.features,
            "futures": self._bank.futures,
            "speeds": self._bank.speeds,
            "centre": self.centre,
            "scale": self.scale,
            "blend": self.blend,
            "calibration": self.calibration,
        }
        if self.map_cells is not None:
            arrays["map_cells"] = self.map_cells
        if self.training is not None:
            arrays.update(self.training.to_arrays())
        return arrays

    @classmethod
    def _from_arrays(cls, arrays: Mapping[str, NDArray[Any]]) -> Self:
        try:
            meta = json.loads(str(arrays["meta"]))
            k = meta["kinematic"]
            kin = KinematicPredictor(
                PredictorNoise(**k["noise"]),
                horizon=int(k["horizon"]),
                dt=float(k["dt"]),
                turn_rate_spread=float(k["turn_rate_spread"]),
                speed_fit=(float(k["speed_fit"][0]), int(k["speed_fit"][1])),
                heading_fit=(float(k["heading_fit"][0]), int(k["heading_fit"][1])),
                acceleration_time=float(k["acceleration_time"]),
                label=str(k["label"]),
            )
            cells = arrays.get("map_cells")
            return cls(
                features=arrays["features"],
                futures=arrays["futures"],
                speeds=arrays["speeds"],
                centre=arrays["centre"],
                scale=arrays["scale"],
                weights=meta["weights"],
                params=meta["params"],
                blend=arrays["blend"],
                calibration=arrays["calibration"],
                dt=float(meta["dt"]),
                kinematic=kin,
                training=TrainingWindows.from_arrays(arrays),
                description=str(meta["description"]),
                held_out=meta["held_out"],
                map_cells=None if cells is None else np.asarray(cells, dtype=np.int64),
                label=str(meta["label"]),
            )
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise InputError("path", f"a malformed knn predictor file: {e!r}") from e


def _silent(stage: str, done: int, total: int) -> None:
    """The default progress callback: nothing."""


def _cells_of(points: FloatArray) -> NDArray[np.int64]:
    ij = np.floor(points / _CELL).astype(np.int64)
    return ij[:, 0] * np.int64(1 << 32) + ij[:, 1]


def _gather(pieces: Sequence[tuple[NDArray[np.int64], _Parts]], n: int) -> _Parts:
    """Reassemble the parts of the chunks (positions, parts) in position order."""
    first = pieces[0][1]

    def put(name: str) -> FloatArray:
        sample = getattr(first, name)
        out = np.zeros((n,) + sample.shape[1:])
        for pos, part in pieces:
            out[pos] = getattr(part, name)
        return out

    return _Parts(
        *(
            put(f)
            for f in ("means", "covariances", "mass", "prior_means", "prior_covariances", "kth")
        )
    )
