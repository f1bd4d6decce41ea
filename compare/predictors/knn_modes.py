"""The knn predictor's modes: the neighbour bank, clustering, shrinkage and calibration.

Here are the steps 1–7 of :mod:`compare.predictors.knn` on arrays: the training windows as a
k-d tree, the weighted k-means and merge of the neighbours' futures, the kinematic prior, the
blend toward it and the per-waypoint calibration. Features and input checks are in
:mod:`compare.predictors.knn_features`; fitting and files in :mod:`compare.predictors.knn`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

from compare.predictors.evaluate import TARGET_1SIGMA, TARGET_2SIGMA
from compare.predictors.kinematic_model import KinematicPredictor
from compare.predictors.knn_features import _Frames

__all__: list[str] = []

FloatArray = NDArray[np.float64]

_GRID = 0.5  # [s] clustering and mode-matching grid
_ITERATIONS = 15  # Lloyd iterations
_MERGE_FLOOR = 0.01  # [m²] variance floor of the merge test
_BLEND = np.linspace(1.0, 0.0, 21)  # candidate β, the larger first (ties to it)
_FLOOR = 1e-6  # [m²] added to every variance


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
        # Sliding-midpoint splits (balanced_tree=False): the same exact neighbours, found in
        # about 3/4 of the time of median splits in these 20-odd dimensions (fewer cache misses).
        tree = cKDTree(features, balanced_tree=False)
        return cls(features, futures, _tangents(futures), speeds, tree)

    def query(self, points: FloatArray, k: int) -> tuple[FloatArray, NDArray[np.int64]]:
        """The k nearest windows of each point: distances and indices (B, k).

        Nearest first; equal distances in the order of the windows (whatever the tree).
        """
        dist, idx = self.tree.query(points, k=k)
        dist = np.asarray(dist, dtype=float).reshape(len(points), k)
        idx = np.asarray(idx, dtype=np.int64).reshape(len(points), k)
        if k > 1 and (dist[:, 1:] == dist[:, :-1]).any():
            order = np.lexsort((idx, dist), axis=-1)
            dist = np.take_along_axis(dist, order, axis=1)
            idx = np.take_along_axis(idx, order, axis=1)
        return dist, idx


def _tangents(futures: FloatArray) -> FloatArray:
    """Unit tangents (N, H, 2) of the paths origin → futures (zero where a path stands)."""
    path = np.concatenate([np.zeros((futures.shape[0], 1, 2)), futures], axis=1)
    d = np.gradient(path, axis=1)[:, 1:]
    norm = np.hypot(d[..., 0], d[..., 1])
    return np.where(norm[..., None] > 1e-9, d / np.maximum(norm, 1e-12)[..., None], 0.0)


def _frozen(a: NDArray[Any]) -> NDArray[Any]:
    """``a`` made read-only: a cached constant, shared by every call."""
    a.setflags(write=False)
    return a


@functools.lru_cache(maxsize=8)
def _grid(dt: float, horizon: int) -> NDArray[np.int64]:
    """Waypoint indices every 0.5 s (every waypoint when dt does not divide 0.5 s); read-only."""
    k = round(_GRID / dt)
    if k < 1 or abs(k * dt - _GRID) > 1e-9:
        return _frozen(np.arange(horizon))
    return _frozen(np.arange(k - 1, horizon, k))


@functools.lru_cache(maxsize=8)
def _prior_knots(dt: float, horizon: int) -> NDArray[np.int64]:
    """Waypoints where the kinematic prior is propagated: the first 0.5 s, then every 0.5 s."""
    grid = _grid(dt, horizon)
    return _frozen(np.union1d(np.arange(min(int(grid[0]), horizon)), grid))


@functools.lru_cache(maxsize=8)
def _prior_times(dt: float, horizon: int) -> FloatArray | None:
    """The times [s] of :func:`_prior_knots`, or None when they are every waypoint's."""
    times = np.arange(1, horizon + 1, dtype=np.float64) * dt  # KinematicPredictor.times
    coarse = times[_prior_knots(dt, horizon)]
    if len(coarse) == len(times) or not math.isclose(float(coarse[-1]), float(times[-1])):
        return None
    return _frozen(coarse)


def _kmeans(x: FloatArray, w: FloatArray, modes: int) -> NDArray[np.int64]:
    """Weighted k-means of (B, k, D) samples: labels (B, k) (the model's step 3)."""
    b, k, d = x.shape
    m = min(modes, k)
    cen = np.empty((b, m, d))  # (B, M, D)
    cen[:, 0] = (w[..., None] * x).sum(axis=1) / w.sum(axis=1, keepdims=True)
    d2 = ((x - cen[:, :1]) ** 2).sum(axis=2)
    rows = np.arange(b)
    for c in range(1, m):
        far = np.argmax(w * d2, axis=1)
        cen[:, c] = x[rows, far]
        d2 = np.minimum(d2, ((x - cen[:, c, None]) ** 2).sum(axis=2))
    labels = np.full((b, k), -1, dtype=np.int64)
    clusters = np.arange(m)
    for _ in range(_ITERATIONS):
        dist = ((x[:, :, None, :] - cen[:, None, :, :]) ** 2).sum(axis=3)  # (B, k, M)
        new_labels = np.argmin(dist, axis=2)
        if (new_labels == labels).all():
            break  # converged everywhere: more iterations would change nothing
        labels = new_labels
        one = (labels[..., None] == clusters) * w[..., None]  # (B, k, M)
        mass = one.sum(axis=1)  # (B, M)
        new = (np.swapaxes(one, 1, 2) @ x) / np.maximum(mass, 1e-300)[..., None]
        cen = np.where(mass[..., None] > 0, new, cen)
    return labels


@functools.lru_cache(maxsize=4)
def _pairs(modes: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The cluster pairs (i < j) of ``modes`` clusters, as two read-only index arrays."""
    pairs = [(i, j) for i in range(modes) for j in range(i + 1, modes)]
    return _frozen(np.array([i for i, _ in pairs], dtype=np.int64)), _frozen(
        np.array([j for _, j in pairs], dtype=np.int64)
    )


def _merge(
    labels: NDArray[np.int64], x: FloatArray, w: FloatArray, modes: int, tau: float
) -> NDArray[np.int64]:
    """Merge clusters closer than ``tau`` (the model's step 3); ``x`` is (B, k, G, 2).

    Each round tests all pairs at once and merges, per prediction, the closest pair below
    ``tau`` (ties to the first pair in the order (0, 1), (0, 2), …, (1, 2), …).
    """
    b = labels.shape[0]
    dst_of, src_of = _pairs(modes)
    if not len(dst_of):
        return labels
    g = x.shape[2]
    ref = (w[:, None, :] @ x.reshape(b, x.shape[1], -1)).reshape(b, g, 2) / w.sum(axis=1)[
        :, None, None
    ]
    xc = x - ref[:, None]
    prods = np.concatenate([xc, xc[..., :1] * xc, xc[..., 1:] * xc[..., 1:]], axis=-1)
    prods = prods.reshape(b, x.shape[1], g * 5)
    clusters = np.arange(modes)
    rows = np.arange(b)
    for _ in range(modes - 1):
        one = (labels[..., None] == clusters) * w[..., None]  # (B, k, M)
        mass = one.sum(axis=1)
        safe = np.maximum(mass, 1e-300)[..., None, None]
        mom = (np.swapaxes(one, 1, 2) @ prods).reshape(b, modes, g, 5) / safe
        mean = mom[..., :2]
        cxx = mom[..., 2] - mean[..., 0] ** 2
        cxy = mom[..., 3] - mean[..., 0] * mean[..., 1]
        cyy = mom[..., 4] - mean[..., 1] ** 2
        # All pairs at once, (B, P, G): the same operations per pair as one at a time.
        sa = 0.5 * (cxx[:, dst_of] + cxx[:, src_of]) + _MERGE_FLOOR
        sc = 0.5 * (cyy[:, dst_of] + cyy[:, src_of]) + _MERGE_FLOOR
        sb = 0.5 * (cxy[:, dst_of] + cxy[:, src_of])
        d = mean[:, dst_of] - mean[:, src_of]
        q = (sc * d[..., 0] ** 2 - 2 * sb * d[..., 0] * d[..., 1] + sa * d[..., 1] ** 2) / (
            sa * sc - sb * sb
        )
        both = (mass[:, dst_of] > 0) & (mass[:, src_of] > 0)
        sep = np.where(both, q.max(axis=2), np.inf)  # (B, P)
        best = np.argmin(sep, axis=1)
        go = sep[rows, best] < tau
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
    m = frames.estimates[rows]  # a copy (fancy indexing)
    m[:, :3] = 0.0  # the actor frame: origin and heading zero
    p0 = frames.covariances[rows]
    coarse = _prior_times(kin.dt, kin.horizon)
    if coarse is None:
        mu, cov, _ = kin.propagate(m, p0, frames.spreads[rows])
        return mu, cov
    mu, cov, _ = kin.propagate(m, p0, frames.spreads[rows], times=coarse)
    spline = _interpolation(kin.dt, kin.horizon)
    # The means: the cubic spline through (0, 0) and the coarse means, as one linear map.
    means = spline[:, 1:] @ mu
    # The covariances: the same spline through their Cholesky factors (the standard deviations
    # grow smoothly, about linearly in t; the variances do not), and Σ = F·Fᵀ stays positive
    # semidefinite whatever the spline does. Knot 0 is σ_p·I (the position's σ at t = 0), the
    # others the Cholesky factors of the coarse covariances, written out for 2 × 2 as LAPACK's
    # potrf computes them (l10 = a10·(1/l00), the same bits as numpy.linalg.cholesky).
    b, modes, knots = cov.shape[:3]
    stacked = np.zeros((b, modes, knots + 1, 2, 2))
    sd0 = np.sqrt(p0[:, 0, 0])[:, None]
    stacked[:, :, 0, 0, 0] = stacked[:, :, 0, 1, 1] = sd0
    l00 = np.sqrt(cov[..., 0, 0])
    l10 = cov[..., 1, 0] * (1.0 / l00)
    stacked[:, :, 1:, 0, 0] = l00
    stacked[:, :, 1:, 1, 0] = l10
    stacked[:, :, 1:, 1, 1] = np.sqrt(cov[..., 1, 1] - l10 * l10)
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
    """Steps 1–4 of the model (:mod:`compare.predictors.knn`), and each cluster's kinematic mode."""
    b = len(query)
    k = min(params.neighbours, bank.features.shape[0])
    dist, idx = bank.query(query, k)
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
