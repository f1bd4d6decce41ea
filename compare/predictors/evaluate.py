"""Accuracy and calibration of a predictor's modes against the ground truth, per horizon.

For each scenario with ground truth x_t and modes m = 1..M (means μ_mt, covariances Σ_mt,
probabilities p_m), at the horizons h (default 1..6 s):

- **closest mode** m*: the mode whose means are nearest the ground truth on average over the
  waypoints every 0.5 s (Euclidean), as :mod:`compare.calibration` scores it: the mode the
  evaluation picks when the goal is the oracle. One choice per scenario, for all horizons;
- ``closest_error[h]``: mean ‖μ_m*h − x_h‖ [m];
- ``min_ade[h]``, ``min_fde[h]``: mean over scenarios of min over modes of the average
  displacement over the waypoints up to h, and of the displacement at h [m];
- ``inside_1sigma[h]``, ``inside_2sigma[h]``: the share of scenarios whose x_h lies in the
  closest mode's 1σ / 2σ ellipse, ``D² = (x − μ)ᵀΣ⁻¹(x − μ) ≤ 1`` / ``≤ 4``. A calibrated
  predictor has :data:`TARGET_1SIGMA` = 1 − e^(−1/2) ≈ 0.393 and :data:`TARGET_2SIGMA` =
  1 − e^(−2) ≈ 0.865; this is what the calibration targets;
- ``any_1sigma[h]``, ``any_2sigma[h]``: the share inside the ellipse of at least one mode (over
  all modes; at least the closest mode's share, and no calibration target);
- ``mode_log_likelihood``: mean log p_m* (the probability the predictor gave the closest mode;
  0 is best, log(1/M) is uninformed);
- ``mixture_nll[h]``: mean −log Σ_m p_m·N(x_h; μ_mh, Σ_mh) [log(1/m²)], the negative
  log-likelihood of the ground truth under the whole mixture.

Scenarios whose ground truth is shorter than a horizon do not count at that horizon.

Examples
--------
>>> from compare.synthetic import synthetic_suite
>>> from compare.predictors import fit_predictor
>>> suite = synthetic_suite(count_per_kind=2, with_modes=False)
>>> m = evaluate_predictor(fit_predictor("kinematic", []), suite)
>>> m.count, m.horizons
(14, (1.0, 2.0, 3.0, 4.0, 5.0, 6.0))
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from compare.scenario import Modes, Scenario
from us_core.errors import InputError

if TYPE_CHECKING:
    from compare.predictors.base import Predictor

__all__ = [
    "HORIZONS",
    "TARGET_1SIGMA",
    "TARGET_2SIGMA",
    "PredictionMetrics",
    "closest_mode",
    "evaluate_modes",
    "evaluate_predictor",
]

FloatArray = NDArray[np.float64]

#: Horizons of the metrics [s].
HORIZONS = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
#: P(D² ≤ 1) for a 2-D Gaussian.
TARGET_1SIGMA = 1.0 - math.exp(-0.5)
#: P(D² ≤ 4) for a 2-D Gaussian.
TARGET_2SIGMA = 1.0 - math.exp(-2.0)
_SELECT_STEP = 0.5  # [s] the closest mode is judged on the waypoints every 0.5 s


def closest_mode(
    means: FloatArray, future: FloatArray, probabilities: FloatArray | None = None, *, dt: float
) -> NDArray[np.int64]:
    """Index of the mode nearest the ground truth per scenario (module docstring).

    Parameters
    ----------
    means : ndarray, shape (N, M, H, 2)
    future : ndarray, shape (N, H, 2)
        Ground truth; NaN rows (a shorter future) are ignored.
    probabilities : ndarray, shape (N, M), optional
        Modes with probability 0 (padding) are never chosen.
    dt : float
        Waypoint spacing [s].

    Returns
    -------
    ndarray of int, shape (N,)
    """
    horizon = means.shape[2]
    k = round(_SELECT_STEP / dt)
    if k < 1 or abs(k * dt - _SELECT_STEP) > 1e-9:
        grid = np.arange(horizon)
    else:
        grid = np.arange(k - 1, horizon, k)
    diff = future[:, None, grid] - means[:, :, grid]
    with np.errstate(invalid="ignore"):
        dist = np.nanmean(np.hypot(diff[..., 0], diff[..., 1]), axis=2)  # (N, M)
    dist = np.where(np.isfinite(dist), dist, np.inf)
    if probabilities is not None:
        dist = np.where(probabilities > 0, dist, np.inf)
    return np.argmin(dist, axis=1)


@dataclass(frozen=True, eq=False)
class PredictionMetrics:
    """Accuracy and calibration per horizon (definitions in the module docstring).

    Arrays have shape ``(len(horizons),)``; ``count`` is the number of scenarios, ``counts``
    the number with ground truth at each horizon, ``predictor`` the name in the report.
    """

    predictor: str
    horizons: tuple[float, ...]
    count: int
    counts: NDArray[np.int64]
    closest_error: FloatArray
    min_ade: FloatArray
    min_fde: FloatArray
    inside_1sigma: FloatArray
    inside_2sigma: FloatArray
    any_1sigma: FloatArray
    any_2sigma: FloatArray
    mixture_nll: FloatArray
    mode_log_likelihood: float

    @property
    def calibration_error(self) -> float:
        """Root mean square deviation of the closest mode's coverages from their targets."""
        d = np.concatenate([self.inside_1sigma - TARGET_1SIGMA, self.inside_2sigma - TARGET_2SIGMA])
        return float(np.sqrt(np.nanmean(d * d)))

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready contents."""
        out: dict[str, Any] = {
            "predictor": self.predictor,
            "horizons": list(self.horizons),
            "count": self.count,
            "counts": self.counts.tolist(),
            "mode_log_likelihood": self.mode_log_likelihood,
            "calibration_error": self.calibration_error,
        }
        for name in (
            "closest_error",
            "min_ade",
            "min_fde",
            "inside_1sigma",
            "inside_2sigma",
            "any_1sigma",
            "any_2sigma",
            "mixture_nll",
        ):
            out[name] = getattr(self, name).tolist()
        return out

    def to_markdown(self) -> str:
        """The metrics as a Markdown table, one column per horizon."""
        head = "| " + self.predictor + " | " + " | ".join(f"{h:g} s" for h in self.horizons) + " |"
        rule = "|---" * (len(self.horizons) + 1) + "|"
        rows = [
            ("closest mode error [m]", self.closest_error, "{:.2f}"),
            ("minADE [m]", self.min_ade, "{:.2f}"),
            ("minFDE [m]", self.min_fde, "{:.2f}"),
            (f"closest mode inside 1σ ({TARGET_1SIGMA:.3f})", self.inside_1sigma, "{:.3f}"),
            (f"closest mode inside 2σ ({TARGET_2SIGMA:.3f})", self.inside_2sigma, "{:.3f}"),
            ("any mode inside 1σ", self.any_1sigma, "{:.3f}"),
            ("any mode inside 2σ", self.any_2sigma, "{:.3f}"),
            ("mixture NLL", self.mixture_nll, "{:.2f}"),
        ]
        lines = [head, rule]
        for label, values, fmt in rows:
            lines.append(f"| {label} | " + " | ".join(fmt.format(v) for v in values) + " |")
        lines.append(
            f"\n{self.count} scenarios; log-likelihood of the closest mode's probability "
            f"{self.mode_log_likelihood:.3f}"
        )
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.to_markdown()


def _stack(modes: Sequence[Modes]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Means (N, M, H, 2), covariances, probabilities (N, M), padded to the most modes."""
    horizons = {m.means.shape[1] for m in modes}
    if len(horizons) != 1:
        raise InputError("modes", f"all modes need one horizon H, got {sorted(horizons)}")
    h = horizons.pop()
    top = max(m.count for m in modes)
    n = len(modes)
    means = np.zeros((n, top, h, 2))
    covs = np.broadcast_to(np.eye(2), (n, top, h, 2, 2)).copy()
    probs = np.zeros((n, top))
    for i, m in enumerate(modes):
        means[i, : m.count] = m.means
        covs[i, : m.count] = m.covariances
        probs[i, : m.count] = m.probabilities
    return means, covs, probs


def evaluate_modes(
    scenarios: Sequence[Scenario],
    modes: Sequence[Modes] | None = None,
    *,
    horizons: Sequence[float] = HORIZONS,
    predictor: str = "",
) -> PredictionMetrics:
    """The metrics of ``modes`` (default: each ``scenario.modes``) against the ground truth.

    Parameters
    ----------
    scenarios : sequence of Scenario
        With ground truth.
    modes : sequence of Modes, optional
        One per scenario, in the map frame; None takes ``scenario.modes``.
    horizons : sequence of float
        Horizons [s], multiples of the time step within the modes' horizon.
    predictor : str
        The name in the table (default: the modes' ``predictor`` labels).

    Returns
    -------
    PredictionMetrics
    """
    if len(scenarios) == 0:
        raise InputError("scenarios", "is empty; need at least one scenario with ground truth")
    if modes is None:
        missing = [s.key for s in scenarios if s.modes is None]
        if missing:
            raise InputError("scenarios", f"{len(missing)} without modes (first {missing[0]})")
        modes = [s.modes for s in scenarios if s.modes is not None]
    if len(modes) != len(scenarios):
        raise InputError("modes", f"need one per scenario ({len(scenarios)}), got {len(modes)}")
    dt = float(modes[0].dt)
    means, covs, probs = _stack(modes)
    n, _, h, _ = means.shape
    idx = np.rint(np.asarray(horizons, dtype=float) / dt).astype(int) - 1
    if len(idx) == 0 or (idx < 0).any() or (idx >= h).any():
        raise InputError("horizons", f"must lie in (0, {h * dt:g}] s, got {tuple(horizons)!r}")
    future = np.full((n, h, 2), np.nan)
    for i, s in enumerate(scenarios):
        f = np.asarray(s.future, dtype=float)[:h]
        future[i, : len(f)] = f
    pick = closest_mode(means, future, probs, dt=dt)
    rows = np.arange(n)
    gap = means - future[:, None]
    err = np.hypot(gap[..., 0], gap[..., 1])  # (N, M, H)
    err = np.where(probs[..., None] > 0, err, np.inf)
    valid = np.isfinite(future[..., 0])  # (N, H)
    a, b, c = covs[..., 0, 0], covs[..., 0, 1], covs[..., 1, 1]
    det = a * c - b * b
    d = future[:, None] - means
    d2 = (c * d[..., 0] ** 2 - 2 * b * d[..., 0] * d[..., 1] + a * d[..., 1] ** 2) / det
    d2 = np.where(probs[..., None] > 0, d2, np.inf)  # (N, M, H)
    logpdf = -0.5 * d2 - math.log(2 * math.pi) - 0.5 * np.log(det)
    with np.errstate(divide="ignore"):
        logmix = np.log(np.where(probs > 0, probs, 1.0))[..., None] + logpdf
    logmix = np.where(probs[..., None] > 0, logmix, -np.inf)
    top = logmix.max(axis=1)
    mix = top + np.log(np.exp(logmix - top[:, None]).sum(axis=1))  # (N, H)
    cum = np.cumsum(np.where(np.isfinite(err), err, 0.0), axis=2) / np.arange(1, h + 1)
    cum = np.where(probs[..., None] > 0, cum, np.inf)
    out: dict[str, list[float]] = {
        k: []
        for k in (
            "closest_error",
            "min_ade",
            "min_fde",
            "inside_1sigma",
            "inside_2sigma",
            "any_1sigma",
            "any_2sigma",
            "mixture_nll",
        )
    }
    counts = []
    for j in idx:
        ok = valid[:, : j + 1].all(axis=1)
        counts.append(int(ok.sum()))
        if not ok.any():
            for k in out:
                out[k].append(math.nan)
            continue
        e_closest = err[rows, pick, j][ok]
        d2c = d2[rows, pick, j][ok]
        out["closest_error"].append(float(e_closest.mean()))
        out["min_ade"].append(float(cum[:, :, j].min(axis=1)[ok].mean()))
        out["min_fde"].append(float(err[:, :, j].min(axis=1)[ok].mean()))
        out["inside_1sigma"].append(float((d2c <= 1.0).mean()))
        out["inside_2sigma"].append(float((d2c <= 4.0).mean()))
        out["any_1sigma"].append(float((d2[:, :, j].min(axis=1)[ok] <= 1.0).mean()))
        out["any_2sigma"].append(float((d2[:, :, j].min(axis=1)[ok] <= 4.0).mean()))
        out["mixture_nll"].append(float(-mix[ok, j].mean()))
    label = predictor or ", ".join(sorted({m.predictor for m in modes}))
    return PredictionMetrics(
        predictor=label,
        horizons=tuple(float(x) for x in horizons),
        count=n,
        counts=np.array(counts, dtype=np.int64),
        mode_log_likelihood=float(np.log(probs[rows, pick]).mean()),
        **{k: np.array(v) for k, v in out.items()},
    )


def evaluate_predictor(
    predictor: Predictor,
    scenarios: Sequence[Scenario],
    *,
    horizons: Sequence[float] = HORIZONS,
    guard: bool = True,
) -> PredictionMetrics:
    """Predict ``scenarios`` with ``predictor`` and score the modes (:func:`evaluate_modes`).

    With ``guard`` (the default) the evaluation windows must not overlap the predictor's
    training windows (:func:`~compare.predictors.windows.check_no_leakage`).
    """
    from compare.predictors.windows import check_no_leakage

    if guard and predictor.training is not None:
        check_no_leakage(predictor.training, scenarios)
    modes = predictor.predict_many(scenarios)
    return evaluate_modes(scenarios, modes, horizons=horizons, predictor=predictor.name)
