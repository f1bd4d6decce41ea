"""The kinematic predictor: closed form, unscented transform against Monte Carlo, calibration."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from compare.calibration import (
    TARGET_1SIGMA,
    TARGET_2SIGMA,
    CalibrationTable,
    calibration_report,
    fit_noise,
    mahalanobis_squared,
    main,
)
from compare.predictors import kinematic_model
from compare.predictors.kinematic_model import (
    DEFAULT_NOISE,
    KinematicPredictor,
    PredictorNoise,
    ctra_positions,
    fit_state,
)
from compare.scenario import ActorHistory, Modes, save_scenarios
from compare.synthetic import synthetic_suite
from tests.tolerances import TOL
from us_core import GaussianTrajectory
from us_core.errors import InputError

# Honest bounds of the fractions inside 1σ / 2σ at every horizon (targets 0.393 / 0.865;
# measured on these two sets, see the docstring of compare.calibration: 0.379–0.579 and
# 0.750–0.893). The errors are heavier-tailed than a Gaussian's at 1–2 s, hence the upper
# bound of the 1σ fraction.
INSIDE_1SIGMA = (0.30, 0.62)
INSIDE_2SIGMA = (0.70, 0.95)


def _history(
    speed: float = 10.0,
    yaw_rate: float = 0.0,
    accel: float = 0.0,
    heading: float = 0.0,
    origin: tuple[float, float] = (0.0, 0.0),
    n: int = 21,
) -> ActorHistory:
    """An exact CTRA history ending at ``origin`` (positions from the closed form)."""
    tau = (np.arange(n) - (n - 1)) * 0.1
    # Run the model backwards: the state at τ has speed v + aτ and heading ψ + ωτ.
    start = [0.0, 0.0, heading + yaw_rate * tau[0], speed + accel * tau[0], yaw_rate, accel]
    pts = ctra_positions(start, tau - tau[0])
    xy = pts - pts[-1] + np.asarray(origin)
    return ActorHistory(
        xy,
        heading + yaw_rate * tau,
        speed + accel * tau,
        np.full(n, accel),
        np.full(n, yaw_rate),
    )


def _numeric_ctra(state: list[float], t_end: float, hold: float = math.inf) -> np.ndarray:
    """Composite Simpson integration of the CTRA velocity (the closed form's second method)."""
    x, y, psi, v, w, a = state
    n = 12000  # even
    s = np.linspace(0.0, t_end, n + 1)
    speed = np.maximum(v + a * np.minimum(s, hold), 0.0)
    vel = speed * np.exp(1j * (psi + w * s))
    h = t_end / n
    z = h / 3 * (vel[0] + vel[-1] + 4 * vel[1:-1:2].sum() + 2 * vel[2:-1:2].sum())
    return np.array([x + z.real, y + z.imag])


@pytest.mark.parametrize(
    "state, hold",
    [
        ([0.0, 0.0, 0.3, 8.0, 0.25, 0.6], math.inf),
        ([1000.0, -1000.0, -2.0, 12.0, -0.4, -1.5], math.inf),  # stops at 8 s: not reached
        ([5.0, 5.0, 1.0, 6.0, 0.6, -2.5], math.inf),  # stops at 2.4 s
        ([0.0, 0.0, 0.0, 10.0, 1e-9, 1.0], 2.0),  # ω ~ 0: the series branch
        ([0.0, 0.0, 0.0, 10.0, 0.03, 1.0], 2.0),  # |ω t| < 0.05 early: both branches
        ([0.0, 0.0, 2.0, 0.0, 0.2, -1.0], math.inf),  # standing still, braking
        ([0.0, 0.0, 2.0, -1.0, 0.2, 1.0], math.inf),  # negative speed: starts at 1 s
    ],
)
def test_ctra_closed_form_matches_numerical_integration(state: list[float], hold: float) -> None:
    got = np.asarray(ctra_positions(state, [6.0], acceleration_time=hold)[0])
    np.testing.assert_allclose(got, _numeric_ctra(state, 6.0, hold), atol=TOL["closed_form_m"])


def test_ctra_circle_and_stop() -> None:
    # A full circle of radius v/ω comes back to the start.
    p = ctra_positions([3.0, 4.0, 0.7, 5.0, 0.5, 0.0], [2 * np.pi / 0.5])
    np.testing.assert_allclose(p[0], [3.0, 4.0], atol=1e-9)
    # Braking from 10 m/s at 2 m/s² stops after 25 m and stays.
    p = ctra_positions([0.0, 0.0, 0.0, 10.0, 0.0, -2.0], [5.0, 6.0])
    np.testing.assert_allclose(p, [[25.0, 0.0], [25.0, 0.0]], atol=1e-9)


def test_straight_constant_velocity_history_predicts_straight_line() -> None:
    origin = (1012.5, -987.25)
    modes = KinematicPredictor().predict(_history(12.0, heading=0.4, origin=origin))
    t = np.arange(1, 61) * 0.1
    expected = np.asarray(origin) + 12.0 * t[:, None] * [math.cos(0.4), math.sin(0.4)]
    np.testing.assert_allclose(modes.means[1], expected, atol=1e-6)
    # The outer modes turn symmetrically left and right of the straight line.
    n = np.array([-math.sin(0.4), math.cos(0.4)])
    left = (modes.means[2] - expected) @ n
    right = (modes.means[0] - expected) @ n
    np.testing.assert_allclose(left, -right, atol=1e-6)
    assert left[-1] > 1.0
    np.testing.assert_allclose(modes.probabilities, [1 / 6, 2 / 3, 1 / 6])
    assert modes.predictor == "learned"
    assert modes.means.shape == (3, 60, 2) and modes.covariances.shape == (3, 60, 2, 2)


def test_fit_state_recovers_exact_ctra_state() -> None:
    h = _history(8.0, yaw_rate=0.3, accel=-0.5, heading=-1.0, origin=(50.0, 60.0))
    for degree in (1, 2):
        est = fit_state(h, speed_fit=(1.0, degree), heading_fit=(1.5, degree))
        np.testing.assert_allclose(est.mean, [50.0, 60.0, -1.0, 8.0, 0.3, -0.5], atol=1e-9)
        # Exact data: zero residuals, zero fit covariance.
        np.testing.assert_allclose(est.fit_covariance, 0.0, atol=1e-18)


def test_fit_state_quadratic_has_no_lag_when_turn_rate_ramps() -> None:
    tau = (np.arange(21) - 20) * 0.1
    omega0, ramp = 0.4, 0.5  # ω(τ) = ω0 + ramp·τ
    heading = omega0 * tau + 0.5 * ramp * tau**2
    xy = np.c_[tau, np.zeros(21)]
    h = ActorHistory(xy, heading, np.full(21, 5.0), np.zeros(21), omega0 + ramp * tau)
    assert fit_state(h, heading_fit=(1.5, 2)).mean[4] == pytest.approx(omega0, abs=1e-9)
    # The line's slope is the turn rate in the middle of its window.
    line = fit_state(h, heading_fit=(1.0, 1)).mean[4]
    assert line == pytest.approx(omega0 - 0.5 * ramp, abs=1e-9)


def _mc_second_moment(
    mean: np.ndarray, cov: np.ndarray, times: np.ndarray, hold: float, n: int, seed: int
) -> np.ndarray:
    rng = np.random.default_rng(seed)
    samples = mean + rng.standard_normal((n, 6)) @ np.linalg.cholesky(cov).T
    pts = ctra_positions(samples, times, acceleration_time=hold)
    d = pts - ctra_positions(mean, times, acceleration_time=hold)
    return np.einsum("nhi,nhj->hij", d, d) / n


@pytest.mark.parametrize(
    "sigmas, tol_2s, tol_all",
    [
        ([0.1, 0.1, 0.005, 0.05, 0.005, 0.05], "ut_small_rel", "ut_small_rel"),
        ([0.1, 0.1, 0.03, 0.3, 0.05, 0.4], "ut_moderate_rel_2s", "ut_moderate_rel"),
    ],
)
def test_unscented_transform_matches_monte_carlo(
    sigmas: list[float], tol_2s: str, tol_all: str
) -> None:
    # Without process noise the predictor's covariance is the UT's second moment of the CTRA
    # positions about the central prediction; Monte Carlo estimates the same quantity.
    noise = PredictorNoise(longitudinal=0.0, lateral=0.0)
    pred = KinematicPredictor(noise, turn_rate_spread=1.0)
    mean = np.array([1000.0, -500.0, 0.3, 8.0, 0.1, 0.5])
    cov = np.diag(np.square(sigmas))
    times = np.arange(1, 13) * 0.5  # every 0.5 s keeps the Monte Carlo arrays small
    mu, sigma, _ = pred.propagate(mean[None], cov[None], np.zeros(1), times=times)
    mc = _mc_second_moment(mean, cov, times, pred.acceleration_time, 200_000, seed=1)
    rel = np.linalg.norm(sigma[0, 1] - mc, axis=(1, 2)) / np.linalg.norm(mc, axis=(1, 2))
    assert rel[:4].max() < TOL[tol_2s]
    assert rel.max() < TOL[tol_all]
    np.testing.assert_allclose(
        mu[0, 1], ctra_positions(mean, times, acceleration_time=2.0), atol=1e-9
    )


def test_process_noise_is_added_along_and_across_the_heading() -> None:
    base = KinematicPredictor(PredictorNoise(longitudinal=0.0, lateral=0.0))
    noisy = KinematicPredictor(PredictorNoise(longitudinal=0.3, lateral=0.05))
    h = _history(10.0, heading=math.pi / 2)  # heading north: along = y, across = x
    d = noisy.predict(h).covariances[1] - base.predict(h).covariances[1]
    t = np.arange(1, 61) * 0.1
    np.testing.assert_allclose(d[:, 1, 1], 0.3 * t**3 / 3, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(d[:, 0, 0], 0.05 * t**3 / 3, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(d[:, 0, 1], 0.0, atol=1e-9)  # cos(π/2) = 6e-17, not 0


@settings(max_examples=25, deadline=None)
@given(
    speed=st.floats(0.0, 20.0),
    yaw_rate=st.floats(-0.8, 0.8),
    accel=st.floats(-3.0, 3.0),
    heading=st.floats(-math.pi, math.pi),
    noise_seed=st.integers(0, 2**16),
    scale=st.floats(0.0, 0.5),
)
def test_covariances_are_spd_everywhere(
    speed: float, yaw_rate: float, accel: float, heading: float, noise_seed: int, scale: float
) -> None:
    h = _history(speed, yaw_rate, accel, heading, origin=(1000.0, 2000.0))
    rng = np.random.default_rng(noise_seed)
    noisy = ActorHistory(
        h.xy + scale * rng.normal(size=h.xy.shape),
        h.heading + 0.1 * scale * rng.normal(size=21),
        np.maximum(h.speed + scale * rng.normal(size=21), 0.0),
        h.acceleration,
        h.yaw_rate,
    )
    modes = KinematicPredictor().predict(noisy)
    c = modes.covariances
    assert np.isfinite(modes.means).all() and np.isfinite(c).all()
    np.testing.assert_array_equal(c[..., 0, 1], c[..., 1, 0])
    eig = np.linalg.eigvalsh(c)
    assert (eig > 0).all()
    assert eig.min() >= DEFAULT_NOISE.position**2 * (1 - 1e-9)
    for m in range(modes.count):
        GaussianTrajectory(modes.means[m], c[m])  # the library's own SPD check
    assert modes.probabilities.sum() == pytest.approx(1.0)


@pytest.mark.skipif(kinematic_model._NB is None, reason="numba is not installed or is disabled")
@pytest.mark.parametrize("hold", [2.0, math.inf])
def test_compiled_propagation_gives_numpy_bits(
    monkeypatch: pytest.MonkeyPatch, hold: float
) -> None:
    # Braking to a stop, accelerating, a = 0 with v = 0, turn rates below and above the series
    # threshold of g, and the synthetic histories: the two paths agree to the last bit.
    pred = KinematicPredictor(acceleration_time=hold)
    suite = synthetic_suite(count_per_kind=2, with_modes=False)
    est = [pred.estimate(s.history) for s in suite]
    rng = np.random.default_rng(7)
    extra = np.column_stack(
        [
            rng.normal(0, 50, 60),
            rng.normal(0, 50, 60),
            rng.uniform(-math.pi, math.pi, 60),
            np.r_[np.zeros(10), rng.uniform(0, 20, 50)],
            np.r_[rng.normal(0, 0.005, 30), rng.normal(0, 0.5, 30)],
            np.r_[np.zeros(20), rng.normal(0, 3, 40)],
        ]
    )
    means = np.concatenate([np.stack([e.mean for e in est]), extra])
    covs = np.concatenate(
        [
            np.stack([e.covariance(pred.noise) for e in est]),
            np.broadcast_to(np.diag([0.01, 0.01, 1e-4, 0.04, 1e-4, 0.09]), (60, 6, 6)),
        ]
    )
    spreads = np.abs(rng.normal(0, 0.05, len(means)))
    compiled = pred.propagate(means, covs, spreads)
    monkeypatch.setattr(kinematic_model, "_NB", None)
    plain = pred.propagate(means, covs, spreads)
    np.testing.assert_array_equal(compiled[0], plain[0])
    np.testing.assert_array_equal(compiled[1], plain[1])


def test_predict_many_equals_one_by_one() -> None:
    suite = synthetic_suite(count_per_kind=1, with_modes=False)
    pred = KinematicPredictor()
    batch = pred.predict_many([s.history for s in suite])
    for s, b in zip(suite, batch, strict=True):
        one = pred.predict(s.history)
        np.testing.assert_allclose(b.means, one.means, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.covariances, one.covariances, rtol=1e-12, atol=1e-12)


def test_short_history_and_predictor_options() -> None:
    h = _history(5.0, 0.1, 0.0, n=2)
    modes = KinematicPredictor(horizon=30, dt=0.1).predict(h)
    assert modes.means.shape == (3, 30, 2)
    assert np.linalg.eigvalsh(modes.covariances).min() > 0
    k = KinematicPredictor(turn_rate_spread=2.0)
    np.testing.assert_allclose(k.probabilities, [0.125, 0.75, 0.125])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"horizon": 0}, "horizon: must be an integer >= 1"),
        ({"dt": 0.0}, "dt: must be > 0"),
        ({"turn_rate_spread": 0.5}, "turn_rate_spread: must be >= 1"),
        ({"heading_fit": (1.0, 3)}, r"heading_fit\[1\]: must be 1 or 2"),
        ({"speed_fit": (0.0, 1)}, r"speed_fit\[0\]: must be > 0"),
        ({"speed_fit": 1.0}, r"speed_fit: must be \(window \[s\], degree\)"),
        ({"acceleration_time": -1.0}, "acceleration_time: must be >= 0"),
        ({"noise": "loud"}, "noise: must be a PredictorNoise"),
    ],
)
def test_predictor_rejects_bad_options(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(InputError, match=match):
        KinematicPredictor(**kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"position": 0.0}, r"noise\.position: must be > 0"),
        ({"lateral": -1.0}, r"noise\.lateral: must be >= 0"),
        ({"heading": float("nan")}, r"noise\.heading: must be finite"),
        ({"speed": True}, r"noise\.speed: must be a number"),
    ],
)
def test_noise_rejects_bad_values(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(InputError, match=match):
        PredictorNoise(**kwargs)


def test_ctra_positions_rejects_bad_input() -> None:
    with pytest.raises(InputError, match=r"states: must have shape \(\.\.\., 6\)"):
        ctra_positions([0.0, 1.0], [1.0])
    with pytest.raises(InputError, match="times: must be a 1-D array of finite times >= 0"):
        ctra_positions([0.0] * 6, [-1.0])


# --------------------------------------------------------------------------------------------
# Calibration
# --------------------------------------------------------------------------------------------


def _check_bounds(table: CalibrationTable) -> None:
    lo1, hi1 = INSIDE_1SIGMA
    lo2, hi2 = INSIDE_2SIGMA
    one, two = table.inside_1sigma, table.inside_2sigma
    assert ((one >= lo1) & (one <= hi1)).all(), f"1σ fractions {one} outside [{lo1}, {hi1}]"
    assert ((two >= lo2) & (two <= hi2)).all(), f"2σ fractions {two} outside [{lo2}, {hi2}]"
    assert table.error <= TOL["calibration_rms"]


def test_calibration_on_the_default_suite_is_within_bounds() -> None:
    table = calibration_report(synthetic_suite())  # the modes the suite carries
    assert table.count == 56 and table.horizons == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    _check_bounds(table)


def test_calibration_held_out_is_within_bounds() -> None:
    # Seed 1 was not used by the fit (seed 0, 20 scenes per kind).
    suite = synthetic_suite(1, count_per_kind=20, with_modes=False)
    _check_bounds(calibration_report(suite, KinematicPredictor()))


def test_calibration_report_counts_by_brute_force() -> None:
    suite = synthetic_suite(count_per_kind=2)
    table = calibration_report(suite)
    # Second method: D² one scenario at a time with numpy.linalg.solve, mode by mean distance.
    inside1, inside2 = np.zeros(6), np.zeros(6)
    for s in suite:
        assert s.modes is not None
        dist = np.linalg.norm(s.modes.means - s.future, axis=2)[:, 4::5].mean(axis=1)
        m = int(np.argmin(dist))
        for j, i in enumerate(range(9, 60, 10)):
            r = s.future[i] - s.modes.means[m, i]
            d2 = r @ np.linalg.solve(s.modes.covariances[m, i], r)
            inside1[j] += d2 <= 1.0
            inside2[j] += d2 <= 4.0
    np.testing.assert_allclose(table.inside_1sigma, inside1 / len(suite))
    np.testing.assert_allclose(table.inside_2sigma, inside2 / len(suite))
    assert "inside 1σ (0.393)" in table.to_markdown()
    assert TARGET_1SIGMA == pytest.approx(0.3935, abs=1e-4)
    assert TARGET_2SIGMA == pytest.approx(0.8647, abs=1e-4)


def test_perfect_gaussian_model_is_calibrated() -> None:
    # Ground truth drawn from the predicted Gaussians themselves: the fractions approach the
    # chi-square targets (binomial error ~ 0.5/sqrt(N) with N = 2000).
    suite = synthetic_suite(count_per_kind=1)
    rng = np.random.default_rng(3)
    fake = []
    for _ in range(300):
        for s in suite:
            assert s.modes is not None
            mu, cov = s.modes.means[1], s.modes.covariances[1]
            chol = np.linalg.cholesky(cov)
            gt = mu + np.einsum("hij,hj->hi", chol, rng.normal(size=(60, 2)))
            fake.append(s.replace(future=gt, modes=Modes(mu[None], cov[None], np.ones(1))))
    d2 = mahalanobis_squared(fake)
    frac1 = (d2[:, 9::10] <= 1).mean(axis=0)
    frac2 = (d2[:, 9::10] <= 4).mean(axis=0)
    np.testing.assert_allclose(frac1, TARGET_1SIGMA, atol=0.04)
    np.testing.assert_allclose(frac2, TARGET_2SIGMA, atol=0.03)


def test_fit_noise_improves_a_miscalibrated_start() -> None:
    suite = synthetic_suite(count_per_kind=2, with_modes=False)
    start = PredictorNoise(
        position=0.5, heading=0.1, yaw_rate=0.2, longitudinal=5.0, lateral=2.0
    )  # far too wide
    fit = fit_noise(suite, initial=start, maxiter=150, restarts=0)
    assert fit.after.error < fit.before.error
    assert fit.evaluations > 0 and isinstance(fit.noise, PredictorNoise)


def test_calibration_rejects_bad_input() -> None:
    suite = synthetic_suite(count_per_kind=1, with_modes=False)
    with pytest.raises(InputError, match="scenarios: 7 without modes"):
        calibration_report(suite)
    with pytest.raises(InputError, match="scenarios: is empty"):
        calibration_report([])
    with pytest.raises(InputError, match="mode_selection: unknown 'best'"):
        calibration_report(suite, KinematicPredictor(), mode_selection="best")
    with pytest.raises(InputError, match=r"horizons: must lie in \(0, 6\] s"):
        calibration_report(suite, KinematicPredictor(), horizons=[7.0])


def test_command_line_fits_a_scenario_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = save_scenarios(tmp_path / "few.npz", synthetic_suite(count_per_kind=1, with_modes=False))
    out = tmp_path / "fit.json"
    assert main(["--data", str(data), "--out", str(out), "--maxiter", "20"]) == 0
    fit = json.loads(out.read_text())
    assert fit["data"] == str(data) and fit["after"]["count"] == 7
    assert set(fit["noise"]) == set(DEFAULT_NOISE.as_dict())
    PredictorNoise(**fit["noise"])
    assert "PredictorNoise(" in capsys.readouterr().out
