"""A learned multimodal short-term predictor: nearest neighbours among the training windows.

Here are :class:`KnnPredictor` (fitting, cross-fitting, prediction, files) and the model it
implements; the features and input checks live in :mod:`compare.predictors.knn_features`, the
neighbour bank, modes and calibration in :mod:`compare.predictors.knn_modes`.

The predictor has seen how drivers move from states and places like the query's: it retrieves
the training windows closest to the query in a feature space of the actor's frame, takes their
ground-truth futures, clusters them into up to three modes and gives each mode the mean and the
per-waypoint covariance of its cluster, shrunk toward the kinematic prediction
(:class:`~compare.predictors.kinematic_model.KinematicPredictor`) where the neighbours are few
or far and at the horizons where the kinematic model is the more accurate, with covariances
scaled per waypoint so that the ellipses are calibrated on held-out training windows. numpy and
scipy; with numba (the ``fast`` extra) the kinematic prior's propagation, the state fits and the
blend run as compiled twins (:mod:`compare.predictors._numba`) that give the same bits.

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

import json
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Self

import numpy as np
from numpy.typing import NDArray

from compare.predictors.base import Arrays, Predictor
from compare.predictors.evaluate import closest_mode
from compare.predictors.kinematic_model import _NB, KinematicPredictor, PredictorNoise
from compare.predictors.knn_features import (
    DEFAULT_WEIGHTS,
    _cells,
    _cells_of,
    _check_scenarios,
    _check_weights,
    _column_weights,
    _Frames,
    _frames,
    _lane_samples,
    _raw_features,
    _to_actor,
)
from compare.predictors.knn_modes import (
    _FLOOR,
    _Bank,
    _blend,
    _calibrate,
    _fit_blend,
    _fit_calibration,
    _gather,
    _kinematic_prior,
    _mahalanobis,
    _Params,
    _Parts,
    _parts,
    _rotate,
)
from compare.predictors.windows import TrainingWindows, window_span
from compare.scenario import Modes, Scenario
from us_core.errors import InputError
from us_core.validation import check_integer, check_number

__all__ = ["DEFAULT_WEIGHTS", "MIN_WINDOWS", "KnnPredictor"]

FloatArray = NDArray[np.float64]

#: The fewest training windows :meth:`KnnPredictor.fit` accepts.
MIN_WINDOWS = 20
_CHUNK = 256  # queries per batch
_MAP_TRAIN_RADIUS = 50.0  # [m] lanes around a training actor kept in the map cells
_MAP_QUERY_RADIUS = 30.0  # [m] lanes around a query checked against them
_MAP_SHARE = 0.5


# --------------------------------------------------------------------------------------------
# Cross-fitting groups and descriptions
# --------------------------------------------------------------------------------------------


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
                dist, _ = bank.query(z[chosen[held]], min(neighbours, len(inside)))
                kth[held] = dist[:, -1]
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
            mu, cov, prob = _finish(
                parts, self.blend, p.prior_strength, self.calibration, frames, rows
            )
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


def _finish(
    parts: _Parts,
    blend: FloatArray,
    prior_strength: float,
    calibration: FloatArray,
    frames: _Frames,
    rows: NDArray[np.int64],
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Steps 5–7 and the map frame: means, covariances and probabilities of B predictions.

    With numba, one compiled loop (:func:`compare.predictors._numba.finish_modes`, the same
    operations as :func:`_blend`, :func:`_calibrate` and :func:`_rotate`, so the same bits).
    """
    if _NB is not None:
        result: tuple[FloatArray, FloatArray, FloatArray] = _NB.finish_modes(
            np.ascontiguousarray(parts.means),
            np.ascontiguousarray(parts.covariances),
            np.ascontiguousarray(parts.mass),
            np.ascontiguousarray(parts.prior_means),
            np.ascontiguousarray(parts.prior_covariances),
            np.array(blend, dtype=np.float64),
            float(prior_strength),
            _FLOOR,
            np.array(calibration, dtype=np.float64),
            np.array(frames.origin[rows], dtype=np.float64),
            np.array(frames.heading[rows], dtype=np.float64),
        )
        return result
    mu, cov, prob = _blend(parts, blend, prior_strength)
    cov = _calibrate(cov, calibration)
    mu, cov = _rotate(mu, cov, frames.origin[rows], frames.heading[rows])
    return mu, cov, prob


def _silent(stage: str, done: int, total: int) -> None:
    """The default progress callback: nothing."""
