"""Calibration of the kinematic predictor's uncertainty: report and fit.

A short-term trajectory is *calibrated* when the ground truth falls inside its ellipses as often
as a 2-D Gaussian says: with ``D² = (x − μ_t)ᵀ Σ_t⁻¹ (x − μ_t)`` chi-square with 2 degrees of
freedom, ``P(D² ≤ 1) = 1 − exp(−1/2) ≈ 0.393`` (the 1σ ellipse) and ``P(D² ≤ 4) = 1 − exp(−2)
≈ 0.865`` (2σ). :func:`calibration_report` gives those fractions per horizon (1..6 s).

**Which mode.** A scenario has several modes; the report scores the mode whose means are closest
to the ground truth (smallest mean Euclidean distance over the waypoints every 0.5 s): the one
the evaluation picks when the goal is the oracle (the paper's choice of the mode closest to the
goal path). ``mode_selection="most-probable"`` scores the most probable mode instead.

**Fit** (:func:`fit_noise`, ``python -m compare.calibration``). The eleven parameters of
:class:`~compare.predictors.kinematic_model.PredictorNoise` are fitted, in logarithms, by
Nelder–Mead (restarted once from its result) on the calibration error
``Σ_h Σ_r (F_hr − P_r)²`` over the horizons h = 1..6 s and the levels r ∈ {1σ, 2σ}, with the
indicator ``D² ≤ r²`` smoothed to a logistic function of ``log D²`` (width 0.15) so that the
objective is continuous, plus two weak terms that only break ties: the mean log σ of the
ellipses (weight 1e-4, sharper is better) and a pull toward the starting values
:data:`INITIAL_NOISE` (1e-4 per squared log-ratio), so that directions the data do not
determine stay put. The state estimates of the histories do not
depend on the noise and are computed once; only the waypoints every 0.5 s are propagated.

Command line::

    python -m compare.calibration [--data SCENARIOS] [--out FIT.json]
                                  [--seed 0] [--count-per-kind 20] [--maxiter 1500]
                                  [--mode-selection closest]
                                  [--predictor kinematic|knn|MODEL.npz]
                                  [--split file|scene|time] [--eval-fraction 0.25]

fits on the synthetic suite (:func:`compare.synthetic.synthetic_suite` with the seed and count
given) unless ``--data`` names a scenario archive (:func:`compare.scenario.save_scenarios`) or a
data folder (:func:`compare.harness.load_scenario_set`), prints the report at the start and
after the fit and the fitted ``PredictorNoise(...)``, and writes them as JSON to ``--out``. It
is deterministic. ``--predictor knn`` instead fits the nearest-neighbour predictor
(:mod:`compare.predictors.knn`) on the training part of a ``--split`` of the data and prints its
accuracy and calibration on the held-out part (:mod:`compare.predictors.evaluate`: the closest
mode's coverage of the 1σ and 2σ ellipses, minADE, minFDE, the mode log-likelihood) beside the
kinematic predictor's; ``--predictor MODEL.npz`` scores a saved predictor on all of the data,
after the leakage guard.

The defaults of :class:`~compare.predictors.kinematic_model.PredictorNoise` are this command's
fit (seed 0, 20 scenes per kind, 140 scenarios), rounded to three digits; the calibration they
reach on the fit set, held-out seeds and real data is in ``BENCHMARKS.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

from compare.predictors.kinematic_model import KinematicPredictor, PredictorNoise
from compare.scenario import Modes, Scenario
from us_core.errors import InputError

__all__ = [
    "HORIZONS",
    "INITIAL_NOISE",
    "TARGET_1SIGMA",
    "TARGET_2SIGMA",
    "CalibrationFit",
    "CalibrationTable",
    "calibration_report",
    "fit_noise",
    "main",
    "mahalanobis_squared",
]

FloatArray = NDArray[np.float64]
ModeSelection = Literal["closest", "most-probable"]

#: Horizons of the report [s].
HORIZONS = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
#: P(D² ≤ 1) for a 2-D Gaussian.
TARGET_1SIGMA = 1.0 - math.exp(-0.5)
#: P(D² ≤ 4) for a 2-D Gaussian.
TARGET_2SIGMA = 1.0 - math.exp(-2.0)
_SMOOTH = 0.15  # width of the logistic step in log D²
#: Where :func:`fit_noise` starts by default (and what its weak prior pulls toward): round
#: values a little wide for 10 Hz tracking, so that the command line reproduces the defaults.
INITIAL_NOISE = PredictorNoise(
    position=0.1,
    heading=0.02,
    speed=0.2,
    yaw_rate=0.05,
    acceleration=0.3,
    yaw_rate_relative=0.1,
    acceleration_relative=0.3,
    mode_yaw_rate=0.05,
    mode_yaw_rate_relative=0.3,
    longitudinal=0.1,
    lateral=0.05,
)
_PRIOR = 1e-4  # weight of the pull toward the starting values
_SHARP = 1e-4  # weight of the sharpness term (mean log σ of the ellipses)
_SELECT_STEP = 0.5  # the closest mode is judged on the waypoints every 0.5 s


@dataclass(frozen=True, eq=False)
class CalibrationTable:
    """Fractions of the ground truth inside the 1σ and 2σ ellipses, per horizon.

    Attributes
    ----------
    horizons : tuple of float
        Horizons [s].
    inside_1sigma, inside_2sigma : ndarray, shape (len(horizons),)
        Fractions with ``D² ≤ 1`` and ``D² ≤ 4`` (targets :data:`TARGET_1SIGMA`,
        :data:`TARGET_2SIGMA`).
    count : int
        Number of scenarios.
    mode_selection : str
        ``"closest"`` or ``"most-probable"``.
    """

    horizons: tuple[float, ...]
    inside_1sigma: FloatArray
    inside_2sigma: FloatArray
    count: int
    mode_selection: str

    @property
    def error(self) -> float:
        """Root mean square deviation of the fractions from their targets."""
        d = np.concatenate([self.inside_1sigma - TARGET_1SIGMA, self.inside_2sigma - TARGET_2SIGMA])
        return float(np.sqrt(np.mean(d * d)))

    def to_markdown(self) -> str:
        """The table as Markdown (one column per horizon)."""
        head = "| horizon [s] | " + " | ".join(f"{h:g}" for h in self.horizons) + " |"
        rule = "|---" * (len(self.horizons) + 1) + "|"
        one = " | ".join(f"{x:.3f}" for x in self.inside_1sigma)
        two = " | ".join(f"{x:.3f}" for x in self.inside_2sigma)
        return "\n".join(
            [
                head,
                rule,
                f"| inside 1σ ({TARGET_1SIGMA:.3f}) | {one} |",
                f"| inside 2σ ({TARGET_2SIGMA:.3f}) | {two} |",
            ]
        )

    def as_dict(self) -> dict[str, object]:
        """JSON-ready contents."""
        return {
            "horizons": list(self.horizons),
            "inside_1sigma": self.inside_1sigma.tolist(),
            "inside_2sigma": self.inside_2sigma.tolist(),
            "count": self.count,
            "mode_selection": self.mode_selection,
            "error": self.error,
        }

    def __str__(self) -> str:
        return (
            f"calibration of {self.count} scenarios ({self.mode_selection} mode), "
            f"rms error {self.error:.3f}\n{self.to_markdown()}"
        )


def _stack_modes(modes: Sequence[Modes]) -> tuple[FloatArray, FloatArray, FloatArray]:
    shapes = {m.means.shape for m in modes}
    if len(shapes) != 1:
        raise InputError("modes", f"all scenarios need modes of one shape (M, H, 2), got {shapes}")
    return (
        np.stack([m.means for m in modes]),
        np.stack([m.covariances for m in modes]),
        np.stack([m.probabilities for m in modes]),
    )


def _select_every(dt: float, horizon: int) -> NDArray[np.int64]:
    """Waypoints every 0.5 s (all of them when dt does not divide 0.5 s)."""
    k = round(_SELECT_STEP / dt)
    if k < 1 or abs(k * dt - _SELECT_STEP) > 1e-9:
        return np.arange(horizon)
    return np.arange(k - 1, horizon, k)


def _d2(
    means: FloatArray,
    covs: FloatArray,
    probs: FloatArray,
    future: FloatArray,
    selection: str,
    select: NDArray[np.int64] | slice = slice(None),
) -> tuple[FloatArray, FloatArray]:
    """D² and log det Σ of the selected mode at every waypoint, (N, H) each.

    ``future`` is (N, H, 2); the closest mode is judged on the waypoints ``select`` (the 0.5 s
    grid).
    """
    diff = future[:, None] - means  # (N, M, H, 2)
    if selection == "closest":
        near = diff[:, :, select]
        pick = np.argmin(np.nanmean(np.hypot(near[..., 0], near[..., 1]), axis=2), axis=1)
    else:
        pick = np.argmax(probs, axis=1)
    rows = np.arange(means.shape[0])
    d = diff[rows, pick]
    c = covs[rows, pick]
    det = c[..., 0, 0] * c[..., 1, 1] - c[..., 0, 1] * c[..., 1, 0]
    d2 = (
        c[..., 1, 1] * d[..., 0] ** 2
        - 2.0 * c[..., 0, 1] * d[..., 0] * d[..., 1]
        + c[..., 0, 0] * d[..., 1] ** 2
    ) / det
    return d2, np.log(det)


def _check_selection(mode_selection: str) -> None:
    if mode_selection not in ("closest", "most-probable"):
        raise InputError(
            "mode_selection", f"unknown {mode_selection!r}; valid: 'closest', 'most-probable'"
        )


def _futures(scenarios: Sequence[Scenario], horizon: int) -> FloatArray:
    out = np.full((len(scenarios), horizon, 2), np.nan)
    for i, s in enumerate(scenarios):
        n = min(horizon, len(s.future))
        out[i, :n] = s.future[:n]
    return out


def mahalanobis_squared(
    scenarios: Sequence[Scenario],
    predictor: KinematicPredictor | None = None,
    *,
    mode_selection: ModeSelection = "closest",
) -> FloatArray:
    """Squared Mahalanobis distances of the ground truth under the selected mode.

    Parameters
    ----------
    scenarios : sequence of Scenario
        With ground truth; with modes when ``predictor`` is None.
    predictor : KinematicPredictor, optional
        Predicts the modes afresh from the histories; None uses ``scenario.modes``.
    mode_selection : {"closest", "most-probable"}
        Which mode is scored (module docstring).

    Returns
    -------
    ndarray, shape (N, H)
        D² at every waypoint; NaN where the ground truth is shorter than the horizon.
    """
    _check_selection(mode_selection)
    if len(scenarios) == 0:
        raise InputError("scenarios", "is empty; need at least one scenario")
    if predictor is None:
        missing = [s.key for s in scenarios if s.modes is None]
        if missing:
            raise InputError(
                "scenarios", f"{len(missing)} without modes (first {missing[0]}); pass a predictor"
            )
        modes = [s.modes for s in scenarios if s.modes is not None]
    else:
        modes = predictor.predict_many([s.history for s in scenarios])
    means, covs, probs = _stack_modes(modes)
    select = _select_every(float(modes[0].dt), means.shape[2])
    future = _futures(scenarios, means.shape[2])
    return _d2(means, covs, probs, future, mode_selection, select)[0]


def _table(
    d2: FloatArray, dt: float, horizons: Sequence[float], selection: str
) -> CalibrationTable:
    idx = np.rint(np.asarray(horizons) / dt).astype(int) - 1
    if (idx < 0).any() or (idx >= d2.shape[1]).any():
        raise InputError("horizons", f"must lie in (0, {d2.shape[1] * dt:g}] s, got {horizons!r}")
    sel = d2[:, idx]
    ok = np.isfinite(sel)
    with np.errstate(invalid="ignore"):
        one = np.where(ok, sel <= 1.0, False).sum(axis=0) / ok.sum(axis=0)
        two = np.where(ok, sel <= 4.0, False).sum(axis=0) / ok.sum(axis=0)
    return CalibrationTable(tuple(float(h) for h in horizons), one, two, d2.shape[0], selection)


def calibration_report(
    scenarios: Sequence[Scenario],
    predictor: KinematicPredictor | None = None,
    *,
    horizons: Sequence[float] = HORIZONS,
    mode_selection: ModeSelection = "closest",
) -> CalibrationTable:
    """Fraction of the ground truth inside the 1σ and 2σ ellipses per horizon.

    Parameters
    ----------
    scenarios : sequence of Scenario
        With ground truth (and modes, when ``predictor`` is None).
    predictor : KinematicPredictor, optional
        Predicts the modes from the histories; None scores ``scenario.modes`` (any model's, e.g.
        read by :func:`compare.model_file.read_model_output`).
    horizons : sequence of float
        Horizons [s], multiples of the time step.
    mode_selection : {"closest", "most-probable"}
        Which mode is scored (module docstring).

    Returns
    -------
    CalibrationTable

    Examples
    --------
    >>> from compare.synthetic import synthetic_suite
    >>> table = calibration_report(synthetic_suite(count_per_kind=2))
    >>> table.count, table.inside_1sigma.shape
    (14, (6,))
    """
    d2 = mahalanobis_squared(scenarios, predictor, mode_selection=mode_selection)
    dt = predictor.dt if predictor is not None else float(scenarios[0].dt)
    return _table(d2, dt, horizons, mode_selection)


@dataclass(frozen=True, eq=False)
class CalibrationFit:
    """Result of :func:`fit_noise`.

    The fitted noise, the report before and after, the smooth objective at the optimum, the
    number of objective evaluations and the optimiser's flag.
    """

    noise: PredictorNoise
    before: CalibrationTable
    after: CalibrationTable
    objective: float
    evaluations: int
    success: bool


def fit_noise(
    scenarios: Sequence[Scenario],
    *,
    initial: PredictorNoise = INITIAL_NOISE,
    template: KinematicPredictor | None = None,
    horizons: Sequence[float] = HORIZONS,
    mode_selection: ModeSelection = "closest",
    maxiter: int = 1500,
    restarts: int = 1,
) -> CalibrationFit:
    """Fit the :class:`~compare.predictors.kinematic_model.PredictorNoise` to a calibrated report.

    Minimises the smoothed calibration error of the module docstring by Nelder–Mead over the
    logarithms of the eleven parameters, starting from ``initial``.

    Parameters
    ----------
    scenarios : sequence of Scenario
        Histories and ground truth.
    initial : PredictorNoise
        Starting point (and the values the weak prior pulls toward).
    template : KinematicPredictor, optional
        The predictor whose options (fits, spread k, acceleration time, dt) are kept while its
        noise is fitted (default: ``KinematicPredictor(dt=scenarios[0].dt)``).
    horizons : sequence of float
        Horizons [s] of the objective and the report.
    mode_selection : {"closest", "most-probable"}
        Which mode is calibrated.
    maxiter : int
        Iteration limit of each Nelder–Mead run.
    restarts : int
        Further Nelder–Mead runs, each from the previous result.

    Returns
    -------
    CalibrationFit
    """
    _check_selection(mode_selection)
    if len(scenarios) == 0:
        raise InputError("scenarios", "is empty; need at least one scenario")

    model = KinematicPredictor(dt=scenarios[0].dt) if template is None else template

    def predictor(noise: PredictorNoise) -> KinematicPredictor:
        return model.with_noise(noise)

    base = predictor(initial)
    estimates = [base.estimate(s.history) for s in scenarios]
    state = np.stack([e.mean for e in estimates])
    # Only the waypoints every 0.5 s are needed: the mode choice and the horizons lie on them.
    grid = _select_every(base.dt, base.horizon)
    times = (grid + 1) * base.dt
    future = _futures(scenarios, base.horizon)[:, grid]
    steps = np.rint(np.asarray(horizons) / base.dt).astype(int) - 1
    if not np.isin(steps, grid).all():
        raise InputError("horizons", f"must be multiples of {_SELECT_STEP} s, got {horizons!r}")
    idx = np.searchsorted(grid, steps)
    names = [f.name for f in fields(PredictorNoise)]
    x0 = np.log([max(getattr(initial, n), 1e-6) for n in names])
    targets = np.array([TARGET_1SIGMA, TARGET_2SIGMA])
    levels = np.log([1.0, 4.0])

    def d2_for(noise: PredictorNoise) -> tuple[FloatArray, FloatArray]:
        pred = predictor(noise)
        covs = np.stack([e.covariance(noise) for e in estimates])
        spreads = np.array([e.mode_spread(noise) for e in estimates])
        mu, cov, prob = pred.propagate(state, covs, spreads, times=times)
        return _d2(mu, cov, np.broadcast_to(prob, (len(scenarios), 3)), future, mode_selection)

    def table(noise: PredictorNoise) -> CalibrationTable:
        d2 = np.full((len(scenarios), base.horizon), np.nan)
        d2[:, grid] = d2_for(noise)[0]
        return _table(d2, base.dt, horizons, mode_selection)

    evaluations = 0

    def objective(x: FloatArray) -> float:
        nonlocal evaluations
        evaluations += 1
        noise = PredictorNoise(**dict(zip(names, np.exp(x).tolist(), strict=True)))
        d2, logdet = d2_for(noise)
        logd = np.log(np.maximum(d2[:, idx], 1e-300))  # (N, h)
        ok = np.isfinite(logd)
        z = (levels[None, None, :] - logd[..., None]) / _SMOOTH
        soft = np.where(ok[..., None], 1.0 / (1.0 + np.exp(-np.clip(z, -50, 50))), 0.0)
        frac = soft.sum(axis=0) / ok.sum(axis=0)[:, None]
        sharp = float(np.nanmean(np.where(ok, logdet[:, idx], np.nan))) / 2.0
        return float(
            ((frac - targets) ** 2).sum() + _SHARP * sharp + _PRIOR * ((x - x0) ** 2).sum()
        )

    before = table(initial)
    # Nelder–Mead restarted from its result (a fresh simplex escapes a collapsed one).
    x = x0
    for _ in range(restarts + 1):
        res = minimize(
            objective,
            x,
            method="Nelder-Mead",
            options={"maxiter": int(maxiter), "xatol": 1e-3, "fatol": 1e-7},
        )
        x = res.x
    noise = PredictorNoise(**dict(zip(names, np.exp(res.x).tolist(), strict=True)))
    after = table(noise)
    return CalibrationFit(noise, before, after, float(res.fun), evaluations, bool(res.success))


def _evaluate_learned(args: argparse.Namespace, scenarios: list[Scenario], source: str) -> int:
    """``--predictor knn`` or a predictor file: its table beside the kinematic predictor's."""
    from compare.predictors import (
        KinematicModel,
        evaluate_predictor,
        fit_predictor,
        load_predictor,
        predictor_names,
        split_scenarios,
    )

    windows = [s.replace(modes=None) for s in scenarios]
    path = Path(args.predictor)
    if args.predictor in predictor_names() and not path.is_file():
        train, held = split_scenarios(
            windows, by=args.split, eval_fraction=args.eval_fraction, seed=args.seed
        )
        model = fit_predictor(args.predictor, train)
        where = f"fitted on {len(train)} windows, evaluated on {len(held)} ({args.split} split)"
    else:
        model = load_predictor(path)
        held = windows
        where = f"{path}, evaluated on all {len(held)} windows"
    results = [evaluate_predictor(model, held), evaluate_predictor(KinematicModel(), held)]
    print(f"data: {source} ({len(scenarios)} scenarios); {model.name}: {where}")
    for m in results:
        print(f"\n{m}\n")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(
            json.dumps(
                {
                    "data": source,
                    "predictor": model.describe(),
                    "evaluated": len(held),
                    "metrics": [m.as_dict() for m in results],
                },
                indent=2,
                default=float,
            )
        )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: fit the noise parameters (or score a learned predictor) and report."""
    parser = argparse.ArgumentParser(
        prog="python -m compare.calibration",
        description="Fit the kinematic predictor's noise so that the ground truth's "
        "Mahalanobis distances are calibrated; report the fraction inside 1σ / 2σ per horizon. "
        "With --predictor knn (or a predictor file), score that predictor on held-out windows "
        "beside the kinematic one instead.",
    )
    parser.add_argument(
        "--data",
        type=Path,
        help="scenarios: a .npz of saved scenarios, or an Argoverse 2 / INTERACTION-format "
        "folder (default: the synthetic suite)",
    )
    parser.add_argument("--out", type=Path, help="write the fit and the reports as JSON")
    parser.add_argument(
        "--seed", type=int, default=0, help="synthetic suite seed and split shuffle (default 0)"
    )
    parser.add_argument(
        "--count-per-kind", type=int, default=20, help="synthetic scenes per kind (default 20)"
    )
    parser.add_argument("--maxiter", type=int, default=1500, help="Nelder-Mead iterations")
    parser.add_argument("--mode-selection", choices=("closest", "most-probable"), default="closest")
    parser.add_argument(
        "--predictor",
        default="kinematic",
        help="kinematic (default: fit its noise), knn (fit on the training part of --split, "
        "score on the rest), or a predictor file (.npz, `us-compare train`) scored on all of "
        "--data, which must not overlap its training windows",
    )
    parser.add_argument(
        "--split",
        choices=("file", "scene", "time"),
        default="file",
        help="how --predictor knn holds windows out (default file: whole recordings)",
    )
    parser.add_argument(
        "--eval-fraction",
        type=float,
        default=0.25,
        help="share held out by --split (default 0.25)",
    )
    args = parser.parse_args(argv)
    try:
        if args.data is not None:
            from compare.harness import load_scenario_set

            scenarios = load_scenario_set(args.data).scenarios
            source = str(args.data)
        else:
            from compare.synthetic import synthetic_suite

            scenarios = synthetic_suite(
                args.seed, count_per_kind=args.count_per_kind, with_modes=False
            )
            source = f"synthetic_suite(seed={args.seed}, count_per_kind={args.count_per_kind})"
        if args.predictor != "kinematic":
            return _evaluate_learned(args, scenarios, source)
        fit = fit_noise(
            scenarios,
            maxiter=args.maxiter,
            mode_selection=args.mode_selection,
        )
    except InputError as e:
        parser.error(str(e))
    print(f"data: {source} ({len(scenarios)} scenarios)")
    print(f"start ({INITIAL_NOISE!r}):\n{fit.before}\n")
    print(f"after {fit.evaluations} evaluations (converged: {fit.success}):\n{fit.after}\n")
    print(repr(fit.noise))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(
            json.dumps(
                {
                    "data": source,
                    "noise": fit.noise.as_dict(),
                    "before": fit.before.as_dict(),
                    "after": fit.after.as_dict(),
                    "objective": fit.objective,
                    "evaluations": fit.evaluations,
                    "success": fit.success,
                },
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
