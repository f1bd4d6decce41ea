"""The knn predictor's inputs and features: window checks, actor frames, feature vectors, map cells.

Here are the checks of the windows and the weights, the kinematic state estimates of many
windows at once, the state, history, lane and place features, and the map cells of a
place-bound model. The neighbour bank, the modes and the calibration are in
:mod:`compare.predictors.knn_modes`; the predictor itself in :mod:`compare.predictors.knn`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from compare.predictors.kinematic_model import _NB, KinematicPredictor
from compare.scenario import Scenario
from us_core.errors import InputError
from us_core.validation import check_number

__all__ = ["DEFAULT_WEIGHTS"]

FloatArray = NDArray[np.float64]

#: Feature group weights (see :mod:`compare.predictors.knn`).
DEFAULT_WEIGHTS: dict[str, float] = {"state": 1.0, "history": 0.5, "lane": 1.0, "place": 0.0}
_AHEAD = (15.0, 35.0, 60.0)  # [m] lane samples ahead of the actor's projection
_AHEAD_ARRAY = np.array(_AHEAD)
_GROUPS = {"state": 3, "history": 4, "lane": 4 + 4 * len(_AHEAD), "place": 4}
_BASE = _GROUPS["state"] + _GROUPS["history"] + _GROUPS["lane"]
_OWN_LANE = 1.0  # [m] own-lane candidates: within this of the nearest's distance
_NO_LANE = 6.0  # [m] the lateral position standing for "no lane beside the actor's"
_STRAIGHT = np.array([0.0, 0.0] + [v for a in _AHEAD for v in (a, 0.0)] * 2 + [_NO_LANE, -_NO_LANE])
_CELL = 2.0  # [m] map cells of a place-bound model
_MAP_SAMPLE = 1.0  # [m] lane sampling of the map check
_ROWS = 2048  # candidates per block of the lane features' per-candidate rows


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
        if _NB is not None:  # the compiled twin: the same operations, the same bits
            psi, cov_psi = _NB.poly_fit_rows(
                _NB.unwrap_rows(heading), *_design(n_h, kin.dt, min(d_h, n_h - 1))
            )
            vel, cov_vel = _NB.poly_fit_rows(speed, *_design(n_v, kin.dt, min(d_v, n_v - 1)))
        else:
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
    var = noise.state_variances(mean)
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
    x, inv = _design(n, dt, deg)
    xtv = (values[:, None, :] * x.T[None]).sum(axis=2)  # (A, deg + 1)
    b = (xtv[:, None, :] * inv[None]).sum(axis=2)
    fitted = (b[:, None, :] * x[None]).sum(axis=2)  # (A, n)
    dof = n - deg - 1
    var = ((values - fitted) ** 2).sum(axis=1) / dof if dof > 0 else np.zeros(len(values))
    return b[:, :2], var[:, None, None] * inv[None, :2, :2]


@functools.lru_cache(maxsize=16)
def _design(n: int, dt: float, deg: int) -> tuple[FloatArray, FloatArray]:
    """The design matrix (n, deg + 1) at τ = (1−n..0)·dt and (XᵀX)⁻¹ (read-only, cached)."""
    tau = (np.arange(n) - (n - 1)) * dt
    x = tau[:, None] ** np.arange(deg + 1)  # (n, deg + 1): columns 1, τ, τ²
    inv = np.linalg.inv(x.T @ x)
    x.setflags(write=False)
    inv.setflags(write=False)
    return x, inv


def _to_actor(points: FloatArray, origin: FloatArray, heading: float) -> FloatArray:
    c, s = math.cos(heading), math.sin(heading)
    d = points - origin
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


def _lane_features(
    candidates: Sequence[Sequence[FloatArray]], origin: FloatArray, heading: FloatArray
) -> FloatArray:
    """The lane features (B, L) of B windows (:mod:`compare.predictors.knn`), vectorised.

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
    if _NB is not None:  # the compiled twin: the same operations, the same bits
        start, vec, seg_off = _NB.lane_segments(raw, sizes, owner, origin, heading)
        ll = np.hypot(vec[:, 0], vec[:, 1])
        tau, foot = _NB.lane_feet(start, vec, ll)
        dmin, lateral, tangent, samples, far = _NB.lane_along(
            start, vec, ll, tau, foot, np.hypot(foot[:, 0], foot[:, 1]), seg_off, _AHEAD_ARRAY
        )
        direction = np.arctan2(tangent[:, 1], tangent[:, 0])
        ahead_dir = np.arctan2(far[:, 1], far[:, 0])
        _NB.lane_choose(
            out, owner, dmin, lateral, direction, samples, ahead_dir, _OWN_LANE, _NO_LANE
        )
        return out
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
    hits = np.flatnonzero(dist == dmin[seg_cand])  # every candidate has one (inf == inf)
    owners_of_hits = seg_cand[hits]  # non-decreasing
    first = np.flatnonzero(np.concatenate(([True], owners_of_hits[1:] != owners_of_hits[:-1])))
    best = hits[first]
    # Arc lengths per candidate (never summed across candidates or windows: a window's features
    # do not depend on the others in its batch): one row per candidate, padded after its end
    # (cumsum runs along each row in order, the same sums as one candidate at a time).
    slot = np.arange(seg_cand.size) - seg_off[seg_cand]  # the segment's place in its candidate
    cum = _per_candidate(ll, seg_off, seg_cand, slot, 0.0, lambda rows, a, b: np.cumsum(rows, 1))
    length = cum[seg_off[1:] - 1]
    s0 = cum[best] - ll[best] + tau[best] * ll[best]
    tangent = vec[best] / safe[best, None]
    rel = -foot[best]  # the actor (origin) relative to its projection
    lateral = tangent[:, 0] * rel[:, 1] - tangent[:, 1] * rel[:, 0]
    direction = np.arctan2(tangent[:, 1], tangent[:, 0])
    target = s0[:, None] + np.array(_AHEAD)  # (n, A)
    inside = np.minimum(target, length[:, None])
    # searchsorted(side="left") in each candidate's (non-decreasing) arc lengths: how many of
    # them lie below the target, the padding (inf) never.
    k = seg_off[:-1, None] + _per_candidate(
        cum,
        seg_off,
        seg_cand,
        slot,
        np.inf,
        lambda rows, a, b: (rows[:, None, :] < inside[a:b, :, None]).sum(axis=2),
        flat=False,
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


def _per_candidate(
    values: FloatArray,
    seg_off: NDArray[np.int64],
    seg_cand: NDArray[np.int64],
    slot: NDArray[np.int64],
    pad: float,
    apply: Callable[[FloatArray, int, int], NDArray[Any]],
    *,
    flat: bool = True,
) -> NDArray[Any]:
    """``apply`` to the per-segment ``values`` laid out one row per candidate.

    Blocks of :data:`_ROWS` candidates: ``rows`` (candidates, most segments), padded with
    ``pad`` after each candidate's end, and ``apply(rows, a, b)`` for candidates a..b. With
    ``flat``, the result is read back per segment (like ``values``); otherwise it is one row per
    candidate. Row-wise numpy operations (cumsum along a row) give the same bits as one
    candidate at a time, at a fraction of the calls.
    """
    n = len(seg_off) - 1
    parts = []
    for a in range(0, n, _ROWS):
        b = min(a + _ROWS, n)
        lo, hi = seg_off[a], seg_off[b]
        cand = seg_cand[lo:hi] - a
        rows = np.full((b - a, int(slot[lo:hi].max()) + 1), pad)
        rows[cand, slot[lo:hi]] = values[lo:hi]
        out = apply(rows, a, b)
        parts.append(out[cand, slot[lo:hi]] if flat else out)
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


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


def _cells_of(points: FloatArray) -> NDArray[np.int64]:
    ij = np.floor(points / _CELL).astype(np.int64)
    return ij[:, 0] * np.int64(1 << 32) + ij[:, 1]
