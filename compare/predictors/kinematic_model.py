"""A kinematic short-term predictor with honest uncertainty: the learned model's place.

No trained network is available here, so the short-term uncertainty-aware trajectory comes from
a constant turn rate and acceleration (CTRA) model whose uncertainty is propagated by an unscented
transform and whose noise parameters are fitted on data (:mod:`compare.calibration`). Reports
call it ``"learned"``; its own name is :attr:`KinematicPredictor.name` (``"ctra-ut"``).

Model
-----
**State** at t = 0: ``s = (x, y, ψ, v, ω, a)``, position [m], heading [rad], speed [m/s], yaw
rate [rad/s] and acceleration [m/s²].

**Estimate** from the end of the history (sampled at ``dt``), by least squares polynomials at
the times τ ≤ 0 before now (:func:`fit_state`):

- speed: a line ``v(τ) = v0 + a·τ`` over the last 1 s (``speed_fit=(1.0, 1)``);
- heading: a parabola ``ψ(τ) = ψ0 + ω·τ + ½·j·τ²`` over the last 1.5 s (``heading_fit=(1.5,
  2)``) on the unwrapped headings; its value and slope at τ = 0 are ψ0 and ω. A line would
  report the turn rate of the middle of its window, late by half a window when a turn begins
  or ends; the parabola has no such lag and its extra noise is small over 1.5 s. The history's
  own ``acceleration`` and ``yaw_rate`` columns are not used (they
  are derivatives the loaders estimate the same way);
- the position is the last state's.

The **state covariance** P0 is block diagonal: ``σ_p² I`` for the position, and for (ψ, ω) and
(v, a) each the regression's covariance ``s²(XᵀX)⁻¹`` of value and slope at τ = 0 (``s²`` the
residual variance, zero for an exact fit) plus the variance floors of :class:`PredictorNoise`
(heading, yaw rate; speed, acceleration), plus
``(c_ω·ω̂)²`` and ``(c_a·â)²`` on the yaw rate and the acceleration: a "constant" turn rate or
acceleration is the least sure where it is largest (turns end, braking stops), which keeps the
errors of turning and of straight driving on one Mahalanobis scale.

**Motion** (closed form, complex plane ``z = x + iy``). The turn rate is constant; the
acceleration acts for ``acceleration_time`` T_a (default 2 s, as the evaluation's speed profile
holds it), then the speed stays; the speed is clamped at zero (a braking vehicle stops, it does
not reverse). With ``t1 = min(t, T_a)`` and ``[s1, s2]`` the part of ``[0, t1]`` where
``v0 + a·s > 0``::

    z(t) = z0 + exp(iψ0) · [v0·(F1(s2) − F1(s1)) + a·(F2(s2) − F2(s1))
                            + max(v0 + a·t1, 0)·(F1(t) − F1(t1))]
    F1(s) = ∫₀ˢ exp(iωu) du = s·e1(ωs),      e1(x) = exp(ix/2)·sin(x/2)/(x/2)
    F2(s) = ∫₀ˢ u·exp(iωu) du = s²·g(ωs),    g(x) = (x sin x + cos x − 1)/x² + i(sin x − x cos x)/x²

with the series of ``g`` for ``|x| < 0.05`` (error below 1e-12 relative) — one vectorised
evaluation for all sigma points, modes and waypoints (:func:`ctra_positions`;
``acceleration_time=math.inf`` is plain CTRA).

**Unscented transform.** The position enters linearly and is uncorrelated with the rest, so its
share ``σ_p² I`` of every waypoint covariance is exact; the UT proper runs over the four
nonlinear components ``(ψ, v, ω, a)``: 2·4 + 1 sigma points ``m ± 2·Lᵢ`` (``L`` the Cholesky
factor of their 4×4 covariance, κ = 0: weight 0 for the centre, 1/8 for the others). A mode's
mean is the central prediction ``f(m)`` (the CTRA path of the estimated state, so a straight
history predicts its straight line at its speed), and its covariance is the UT's weighted second
moment of the sigma points about that mean, ``Σᵢ wᵢ (f(Xᵢ) − f(m))(f(Xᵢ) − f(m))ᵀ``: the UT
covariance plus the outer product of the UT mean's offset from ``f(m)``, so the Mahalanobis
distance measures the error of the mean that is reported. Non-negative weights make it positive
semidefinite, so every waypoint covariance is at least ``σ_p² I``: symmetric positive definite.

**Process noise.** What the CTRA model leaves out (changes of acceleration and of turn rate) is a
white acceleration along and across the mode's heading ``ψ_m(t) = ψ0 + ω_m·t``, with densities
``q_lon`` and ``q_lat`` [m²/s³]; it adds the position covariance of a Wiener-velocity model::

    Q(t) = R(ψ_m(t)) · diag(q_lon, q_lat) · R(ψ_m(t))ᵀ · t³/3

**Modes.** The covariance carries the uncertainty of the *estimate*; whether the turn rate
*persists* (a turn ends, a straight drive starts to turn) is carried by three modes with turn
rates ``ω_m = ω̂ + k·σ_m·(−1, 0, +1)`` (low / mid / high), where
``σ_m = sqrt(σ_m0² + (c_m·ω̂)²)`` (``mode_yaw_rate``, ``mode_yaw_rate_relative``) and
``k = turn_rate_spread`` (default √3), with probabilities ``(1/(2k²), 1 − 1/k², 1/(2k²))``: the
three-point mixture of turn rates has the mean and the variance of N(ω̂, σ_m²), and for k = √3
it is the three-point Gauss–Hermite rule (it also matches the fourth moment). Each mode is the
UT of the same P0 centred at its turn rate; :mod:`compare.calibration` calibrates the mode
closest to the ground truth, the one the evaluation picks when the goal is the oracle.

The accuracy of its modes on the synthetic suite is in ``BENCHMARKS.md``.

Examples
--------
>>> import numpy as np
>>> from compare.scenario import ActorHistory
>>> t = np.arange(-20, 1) * 0.1
>>> h = ActorHistory(np.c_[10 * t, 0 * t], 0 * t, 10 + 0 * t, 0 * t, 0 * t)
>>> modes = KinematicPredictor().predict(h)
>>> modes.means.shape, modes.predictor
((3, 60, 2), 'learned')
>>> np.round(modes.means[1, -1], 1)
array([60.,  0.])
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from types import ModuleType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from compare.scenario import ActorHistory, Modes
from us_core.errors import InputError
from us_core.validation import check_integer, check_number, check_positive, check_window_degree

__all__ = [
    "DEFAULT_NOISE",
    "KinematicPredictor",
    "PredictorNoise",
    "StateEstimate",
    "ctra_positions",
    "fit_state",
]

FloatArray = NDArray[np.float64]

#: Order of the state vector.
STATE = ("x", "y", "heading", "speed", "yaw_rate", "acceleration")
# Indices of the nonlinear components (ψ, v, ω, a) in the state.
_NONLINEAR = np.array([2, 3, 4, 5])
# Below this |ωs| the series of g is used (its truncation error is below 1e-12 relative there).
_SERIES = 0.05
# Sigma point spread sqrt(n + κ) with n = 4, κ = 0, and the weights of the 2n points.
_SPREAD = 2.0
_WEIGHT = 1.0 / 8.0
# numpy.sinc's stand-in for a zero argument.
_EPS = float(np.finfo(np.float64).eps)
# The modes' turn-rate offsets in units of k·σ_m (low, mid, high).
_MODE_SIGNS = np.array([-1.0, 0.0, 1.0])
_MODE_SIGNS.setflags(write=False)


def _load_numba() -> ModuleType | None:
    """The compiled propagation, or None where :mod:`us_core` keeps its numpy kernels.

    The same rule as :data:`us_core._kernels.USE_NUMBA`: numba installed and not disabled by
    ``US_CORE_DISABLE_NUMBA=1``.
    """
    from us_core._kernels import USE_NUMBA

    return importlib.import_module("compare.predictors._numba") if USE_NUMBA else None


_NB = _load_numba()


@dataclass(frozen=True)
class PredictorNoise:
    """Noise parameters of :class:`KinematicPredictor` (standard deviations and densities).

    The defaults are fitted by ``python -m compare.calibration`` on the synthetic suite
    (:func:`compare.synthetic.synthetic_suite`, seed 0, 20 scenes per kind); see that module
    for the fit and ``BENCHMARKS.md`` for the calibration it reaches.

    Attributes
    ----------
    position : float
        Standard deviation of the current position [m], > 0.
    heading : float
        Floor of the heading's standard deviation [rad], > 0.
    speed : float
        Floor of the speed's standard deviation [m/s], > 0.
    yaw_rate : float
        Floor of the yaw rate's standard deviation [rad/s], > 0.
    acceleration : float
        Floor of the acceleration's standard deviation [m/s²], > 0.
    yaw_rate_relative : float
        Share c_ω of the estimated turn rate added to its standard deviation, >= 0.
    acceleration_relative : float
        Share c_a of the estimated acceleration added to its standard deviation, >= 0
        (braking stops, acceleration ends).
    mode_yaw_rate : float
        Floor σ_m0 of the turn-rate spread of the modes [rad/s], >= 0.
    mode_yaw_rate_relative : float
        Share c_m of the estimated turn rate in the modes' spread, >= 0 (turns end: the
        outer modes of a vehicle in a turn reach toward straight and toward a tighter turn).
    longitudinal : float
        Density q_lon of the white acceleration along the heading [m²/s³], >= 0.
    lateral : float
        Density q_lat of the white acceleration across the heading [m²/s³], >= 0.
    """

    position: float = 0.0252
    heading: float = 0.00367
    speed: float = 0.0752
    yaw_rate: float = 0.0257
    acceleration: float = 1.00
    yaw_rate_relative: float = 0.0546
    acceleration_relative: float = 0.664
    mode_yaw_rate: float = 0.182
    mode_yaw_rate_relative: float = 0.407
    longitudinal: float = 0.803
    lateral: float = 0.172

    def __post_init__(self) -> None:
        for f in fields(self):
            positive = f.name in ("position", "heading", "speed", "yaw_rate", "acceleration")
            value = check_number(f"noise.{f.name}", getattr(self, f.name), low=0.0, strict=positive)
            object.__setattr__(self, f.name, value)

    def as_dict(self) -> dict[str, float]:
        """The parameters by name."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    def state_variances(self, mean: FloatArray) -> FloatArray:
        """The noise's variances of the CTRA state, shape of ``mean`` ((6,) or (n, 6)).

        The floors squared, plus ``(c_ω·ω̂)²`` on the yaw rate and ``(c_a·â)²`` on the
        acceleration of each state ``mean``.
        """
        floors = np.array(
            [
                self.position,
                self.position,
                self.heading,
                self.speed,
                self.yaw_rate,
                self.acceleration,
            ]
        )
        var = np.tile(floors**2, (*mean.shape[:-1], 1))
        var[..., 4] += (self.yaw_rate_relative * mean[..., 4]) ** 2
        var[..., 5] += (self.acceleration_relative * mean[..., 5]) ** 2
        return var


#: The fitted noise parameters (see :mod:`compare.calibration`).
DEFAULT_NOISE = PredictorNoise()


@dataclass(frozen=True, eq=False)
class StateEstimate:
    """A CTRA state estimate.

    ``mean (6,)`` in the order of ``STATE`` and the regression's covariance
    ``fit_covariance (6, 6)`` (the noise floors are added by the predictor).
    """

    mean: FloatArray
    fit_covariance: FloatArray

    def covariance(self, noise: PredictorNoise) -> FloatArray:
        """State covariance P0.

        The fit's covariance plus the floors of ``noise`` and the relative terms ``(c_ω·ω̂)²``
        and ``(c_a·â)²``.
        """
        var = noise.state_variances(self.mean)
        p = self.fit_covariance.copy()
        p[:2, :2] = 0.0  # the position's share is σ_p² alone
        return p + np.diag(var)

    def mode_spread(self, noise: PredictorNoise) -> float:
        """The modes' turn-rate spread σ_m = sqrt(σ_m0² + (c_m·ω̂)²) [rad/s]."""
        return math.hypot(noise.mode_yaw_rate, noise.mode_yaw_rate_relative * float(self.mean[4]))


def _poly_fit(values: FloatArray, dt: float, degree: int) -> tuple[FloatArray, FloatArray]:
    """Least squares polynomial at τ = (1−n..0)·dt: (value and slope at τ = 0, their covariance).

    The degree drops to what the n points support (n − 1 at most).
    """
    n = values.shape[0]
    deg = min(degree, n - 1)
    tau = (np.arange(n) - (n - 1)) * dt
    x = tau[:, None] ** np.arange(deg + 1)  # columns 1, τ, τ²
    inv = np.linalg.inv(x.T @ x)
    b = inv @ (x.T @ values)
    dof = n - deg - 1
    var = float(((values - x @ b) ** 2).sum()) / dof if dof > 0 else 0.0
    # The value and the slope at τ = 0 are b0 and b1.
    return b[:2], var * inv[:2, :2]


def fit_state(
    history: ActorHistory,
    *,
    dt: float = 0.1,
    speed_fit: tuple[float, int] = (1.0, 1),
    heading_fit: tuple[float, int] = (1.5, 2),
) -> StateEstimate:
    """Estimate the CTRA state at t = 0 from the end of ``history``.

    Parameters
    ----------
    history : ActorHistory
        Past states at ``dt`` spacing; the last one is t = 0.
    dt : float
        Spacing of the history [s].
    speed_fit, heading_fit : (float, int)
        Window [s] and degree (1: line, 2: parabola) of the least squares polynomials fitted to
        the last speeds and the last unwrapped headings; their value and slope at τ = 0 are
        (v, a) and (ψ, ω). A window holds ``round(window/dt) + 1`` states (at least 2, at most
        the history); the degree drops to what the states support.

    Returns
    -------
    StateEstimate
        Mean ``(x, y, ψ, v, ω, a)`` and the covariance of the two fits.
    """
    if not isinstance(history, ActorHistory):
        raise InputError("history", f"must be an ActorHistory, got {type(history).__name__}")
    (w_v, d_v), (w_h, d_h) = (
        check_window_degree("speed_fit", speed_fit),
        check_window_degree("heading_fit", heading_fit),
    )
    total = history.xy.shape[0]
    n_v = int(min(total, max(2, round(w_v / dt) + 1)))
    n_h = int(min(total, max(2, round(w_h / dt) + 1)))
    psi, cov_psi = _poly_fit(np.unwrap(history.heading[-n_h:]), dt, d_h)
    vel, cov_vel = _poly_fit(history.speed[-n_v:], dt, d_v)
    mean = np.array([*history.xy[-1], psi[0], vel[0], psi[1], vel[1]])
    cov = np.zeros((6, 6))
    # (ψ, ω) are state entries 2 and 4; (v, a) are 3 and 5.
    cov[np.ix_([2, 4], [2, 4])] = cov_psi
    cov[np.ix_([3, 5], [3, 5])] = cov_vel
    return StateEstimate(mean, cov)


def _e1(x: FloatArray) -> NDArray[np.complex128]:
    """∫₀¹ exp(ixu) du, stable at x = 0.

    ``exp(ix/2)·sinc(x/2π)``, the sinc written out as :func:`numpy.sinc` computes it (the same
    operations, so the same bits, without its call overhead).
    """
    y = np.pi * (x / (2.0 * np.pi))
    y = np.where(y, y, _EPS)
    return np.exp(0.5j * x) * (np.sin(y) / y)


def _g(x: FloatArray) -> NDArray[np.complex128]:
    """∫₀¹ u·exp(ixu) du, by the series for |x| < 0.05 and the closed form elsewhere."""
    small = np.abs(x) < _SERIES
    xs = np.where(small, 1.0, x)
    sin, cos = np.sin(xs), np.cos(xs)
    closed = ((xs * sin + cos - 1.0) + 1j * (sin - xs * cos)) / (xs * xs)
    x2 = x * x
    series = (0.5 - x2 / 8.0 + x2 * x2 / 144.0) + 1j * x * (1 / 3 - x2 / 30.0 + x2 * x2 / 840.0)
    return np.where(small, series, closed)


def _displacement(
    psi: FloatArray,
    v: FloatArray,
    omega: FloatArray,
    a: FloatArray,
    t: FloatArray,
    hold: float = math.inf,
) -> NDArray[np.complex128]:
    """Displacement z(t) − z0 as a complex number (all arguments broadcast).

    The acceleration acts for ``hold`` seconds, then the speed stays; the speed never goes
    below zero. ``e1`` and ``g`` are evaluated once each on their arguments stacked (the same
    values as one call per argument, at a fraction of the calls).
    """
    t1 = np.minimum(t, hold)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # ±inf clips fine
        root = np.where(a != 0, -v / np.where(a != 0, a, 1.0), np.inf)
    # [s1, s2]: where v + a·s > 0 within [0, t1].
    s1 = np.where(a > 0, np.clip(root, 0.0, t1), 0.0)
    s2 = np.where(a < 0, np.clip(root, 0.0, t1), np.where((a == 0) & (v <= 0), 0.0, t1))
    held = math.isfinite(hold)
    shape = np.broadcast_shapes(s1.shape, s2.shape, np.shape(omega), np.shape(t))
    args = np.empty((4 if held else 2, *shape))
    np.multiply(omega, s2, out=args[0])
    np.multiply(omega, s1, out=args[1])
    if held:
        np.multiply(omega, t, out=args[2])
        np.multiply(omega, t1, out=args[3])
    e = _e1(args)
    g = _g(args[:2])
    f1 = s2 * e[0] - s1 * e[1]
    f2 = s2 * s2 * g[0] - s1 * s1 * g[1]
    z = v * f1 + a * f2
    if held:
        # Constant speed v(t1) on [t1, t].
        v1 = np.maximum(v + a * t1, 0.0)
        z = z + v1 * (t * e[2] - t1 * e[3])
    return np.exp(1j * psi) * z


def _duration(name: str, value: object) -> float:
    """A duration >= 0 [s], where inf means "always" (checked by ``check_number`` otherwise)."""
    if isinstance(value, int | float | np.floating) and value == math.inf:
        return math.inf
    return check_number(name, value, low=0.0)


def ctra_positions(
    states: ArrayLike, times: ArrayLike, *, acceleration_time: float = math.inf
) -> FloatArray:
    """Positions of the CTRA model at the given times.

    The turn rate is constant; the acceleration acts for ``acceleration_time`` seconds, then the
    speed stays constant; the speed never goes below zero (a braking vehicle stops).

    Parameters
    ----------
    states : array_like, shape (..., 6)
        States ``(x, y, ψ, v, ω, a)``.
    times : array_like, shape (H,)
        Times t >= 0 [s].
    acceleration_time : float
        How long the acceleration acts [s] (default: throughout).

    Returns
    -------
    ndarray, shape (..., H, 2)

    Examples
    --------
    >>> p = ctra_positions([0.0, 0.0, 0.0, 10.0, 0.1, 0.0], [np.pi / 0.1])
    >>> np.round(p, 6).tolist()  # half a circle of radius v/ω = 100 m
    [[0.0, 200.0]]
    >>> # 10 m/s + 1 m/s² for 2 s (22 m), then 12 m/s for 2 s (24 m)
    >>> ctra_positions([0.0, 0.0, 0.0, 10.0, 0.0, 1.0], [4.0], acceleration_time=2.0).tolist()
    [[46.0, 0.0]]
    """
    s = np.asarray(states, dtype=float)
    t = np.asarray(times, dtype=float)
    if s.shape[-1:] != (6,):
        raise InputError("states", f"must have shape (..., 6), got {s.shape}")
    if t.ndim != 1 or (t < 0).any() or not np.isfinite(t).all():
        raise InputError("times", f"must be a 1-D array of finite times >= 0, got shape {t.shape}")
    hold = _duration("acceleration_time", acceleration_time)
    e = s[..., None, :]
    z = _displacement(e[..., 2], e[..., 3], e[..., 4], e[..., 5], t, hold)
    return np.stack([s[..., None, 0] + z.real, s[..., None, 1] + z.imag], axis=-1)


class KinematicPredictor:
    """CTRA predictor with unscented-transform covariances and three turn-rate modes.

    The model is in the module docstring.

    Parameters
    ----------
    noise : PredictorNoise
        Noise parameters (default: the fitted :data:`DEFAULT_NOISE`).
    horizon : int
        Number of waypoints H (default 60, 6 s at 10 Hz).
    dt : float
        Time step [s] of the waypoints and of the history.
    turn_rate_spread : float
        k >= 1: the outer modes' turn rates are ω̂ ± k·σ_m (default √3, Gauss–Hermite).
    speed_fit, heading_fit : (float, int)
        Window [s] and polynomial degree (1 or 2) of the speed and heading fits
        (:func:`fit_state`); defaults (1.0, 1) and (1.5, 2).
    acceleration_time : float
        How long the estimated acceleration acts [s] (default 2 s, as the evaluation's speed
        profile holds it; ``math.inf``: the whole horizon, plain CTRA).
    label : str
        The predictor name written into :class:`~compare.scenario.Modes` (reports say
        "learned").

    Attributes
    ----------
    name : str
        The model's own name, ``"ctra-ut"``.
    """

    name = "ctra-ut"

    def __init__(
        self,
        noise: PredictorNoise = DEFAULT_NOISE,
        *,
        horizon: int = 60,
        dt: float = 0.1,
        turn_rate_spread: float = math.sqrt(3.0),
        speed_fit: tuple[float, int] = (1.0, 1),
        heading_fit: tuple[float, int] = (1.5, 2),
        acceleration_time: float = 2.0,
        label: str = "learned",
    ) -> None:
        if not isinstance(noise, PredictorNoise):
            raise InputError("noise", f"must be a PredictorNoise, got {type(noise).__name__}")
        self.horizon = check_integer("horizon", horizon, low=1)
        self.dt = check_positive("dt", dt)
        self.speed_fit = check_window_degree("speed_fit", speed_fit)
        self.heading_fit = check_window_degree("heading_fit", heading_fit)
        self.turn_rate_spread = check_number("turn_rate_spread", turn_rate_spread)
        if turn_rate_spread < 1.0:
            raise InputError(
                "turn_rate_spread",
                f"must be >= 1 so that the mode probabilities are >= 0, got {turn_rate_spread!r}",
            )
        self.noise = noise
        self.acceleration_time = _duration("acceleration_time", acceleration_time)
        self.label = label

    def __repr__(self) -> str:
        return (
            f"KinematicPredictor({self.noise!r}, horizon={self.horizon}, dt={self.dt}, "
            f"turn_rate_spread={self.turn_rate_spread:.6g}, speed_fit={self.speed_fit}, "
            f"heading_fit={self.heading_fit}, acceleration_time={self.acceleration_time})"
        )

    def with_noise(self, noise: PredictorNoise) -> KinematicPredictor:
        """The same predictor with other noise parameters."""
        return KinematicPredictor(
            noise,
            horizon=self.horizon,
            dt=self.dt,
            turn_rate_spread=self.turn_rate_spread,
            speed_fit=self.speed_fit,
            heading_fit=self.heading_fit,
            acceleration_time=self.acceleration_time,
            label=self.label,
        )

    @property
    def times(self) -> FloatArray:
        """Waypoint times t·dt, t = 1..H [s]."""
        return np.arange(1, self.horizon + 1, dtype=np.float64) * self.dt

    @property
    def probabilities(self) -> FloatArray:
        """Mode probabilities (low, mid, high turn rate)."""
        k2 = self.turn_rate_spread**2
        return np.array([0.5 / k2, 1.0 - 1.0 / k2, 0.5 / k2])

    def estimate(self, history: ActorHistory) -> StateEstimate:
        """The state estimate of ``history`` (:func:`fit_state` with these fits and dt)."""
        return fit_state(
            history, dt=self.dt, speed_fit=self.speed_fit, heading_fit=self.heading_fit
        )

    def propagate(
        self,
        means: ArrayLike,
        covariances: ArrayLike,
        spreads: ArrayLike,
        *,
        times: ArrayLike | None = None,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Propagate state estimates to the three modes, vectorised over actors.

        Parameters
        ----------
        means : array_like, shape (A, 6)
            State means ``(x, y, ψ, v, ω, a)``.
        covariances : array_like, shape (A, 6, 6)
            State covariances P0 (symmetric positive definite, position block ``σ² I`` and
            uncorrelated with the rest, as :meth:`StateEstimate.covariance` builds them).
        spreads : array_like, shape (A,)
            The modes' turn-rate spreads σ_m [rad/s] (:meth:`StateEstimate.mode_spread`).
        times : array_like, shape (T,), optional
            Times [s] to predict at instead of the waypoints' ``t·dt`` (then H = T).

        Returns
        -------
        means : ndarray, shape (A, 3, H, 2)
        covariances : ndarray, shape (A, 3, H, 2, 2)
        probabilities : ndarray, shape (3,)

        Notes
        -----
        With numba (the ``fast`` extra) the sigma points are propagated by the compiled twin in
        :mod:`compare.predictors._numba`: the same operations, the same bits.
        """
        m = np.asarray(means, dtype=float)
        p = np.asarray(covariances, dtype=float)
        if m.ndim != 2 or m.shape[1] != 6 or p.shape != (m.shape[0], 6, 6):
            raise InputError(
                "means", f"must be (A, 6) with covariances (A, 6, 6), got {m.shape}, {p.shape}"
            )
        t = self.times if times is None else np.asarray(times, dtype=float).reshape(-1)
        sub = p[:, _NONLINEAR][:, :, _NONLINEAR]
        try:
            chol = np.linalg.cholesky(sub)
        except np.linalg.LinAlgError as e:
            raise InputError(
                "covariances", "the (ψ, v, ω, a) block is not positive definite"
            ) from e
        # Sigma points of the nonlinear part, (A, 8, 4): m ± 2·L[:, :, i] (the centre has weight 0).
        cols = np.swapaxes(chol, 1, 2) * _SPREAD
        offsets = np.concatenate([cols, -cols], axis=1)
        sm = np.asarray(spreads, dtype=float).reshape(-1)
        if sm.shape != (m.shape[0],) or not (np.isfinite(sm) & (sm >= 0)).all():
            raise InputError("spreads", f"must be ({m.shape[0]},) finite and >= 0, got {sm!r}")
        shift = self.turn_rate_spread * sm[:, None] * _MODE_SIGNS  # (A, 3)
        grow = t**3 / 3.0
        ql, qt = self.noise.longitudinal * grow, self.noise.lateral * grow
        if _NB is not None:  # the compiled twin: the same operations, the same bits
            out, cov = _NB.propagate_moments(
                np.ascontiguousarray(m),
                np.ascontiguousarray(chol),
                shift,
                np.array(t, dtype=np.float64),  # writable: one compiled type for every caller
                float(self.acceleration_time),
                np.ascontiguousarray(p[:, 0, 0]),
                ql,
                qt,
                _SPREAD,
                _WEIGHT,
            )
            return out, cov, self.probabilities
        # The 8 sigma points and, as a ninth, their centre (the mode's central prediction): one
        # evaluation of the motion for all of them, (A, 3, 9, 4).
        centre = np.empty((m.shape[0], 3, 9, 4))
        centre[:, :, :8] = (m[:, None, _NONLINEAR] + offsets)[:, None]
        centre[:, :, 8] = m[:, None, _NONLINEAR]
        centre[..., 2] += shift[:, :, None]
        psi, v, om, a = (centre[..., k, None] for k in range(4))  # (A, 3, 9, 1)
        z = _displacement(psi, v, om, a, t, self.acceleration_time)  # (A, 3, 9, H)
        mean_z = z[:, :, 8]  # (A, 3, H)
        # Second moment about the central prediction (UT covariance + bias²), see the docstring.
        dev = z[:, :, :8] - mean_z[:, :, None, :]
        dx, dy = dev.real, dev.imag
        cxx = _WEIGHT * np.einsum("amsh,amsh->amh", dx, dx)
        cxy = _WEIGHT * np.einsum("amsh,amsh->amh", dx, dy)
        cyy = _WEIGHT * np.einsum("amsh,amsh->amh", dy, dy)
        # Position share (exact) and process noise along / across the mode's heading.
        var_p = p[:, 0, 0][:, None, None]
        heading = (m[:, 2, None] + 0.0)[:, :, None] + (m[:, 4, None] + shift)[:, :, None] * t
        c, s = np.cos(heading), np.sin(heading)
        cxx = cxx + var_p + ql * c * c + qt * s * s
        cyy = cyy + var_p + ql * s * s + qt * c * c
        cxy = cxy + (ql - qt) * c * s
        cov = np.empty(cxx.shape + (2, 2))
        cov[..., 0, 0], cov[..., 1, 1] = cxx, cyy
        cov[..., 0, 1] = cov[..., 1, 0] = cxy
        out = np.stack([m[:, None, None, 0] + mean_z.real, m[:, None, None, 1] + mean_z.imag], -1)
        return out, cov, self.probabilities

    def predict_many(self, histories: Sequence[ActorHistory]) -> list[Modes]:
        """:meth:`predict` for many actors, the propagation vectorised over them."""
        if len(histories) == 0:
            return []
        est = [self.estimate(h) for h in histories]
        means = np.stack([e.mean for e in est])
        covs = np.stack([e.covariance(self.noise) for e in est])
        spreads = np.array([e.mode_spread(self.noise) for e in est])
        mu, cov, prob = self.propagate(means, covs, spreads)
        return [
            Modes(mu[i], cov[i], prob, dt=self.dt, predictor=self.label) for i in range(len(est))
        ]

    def predict(self, history: ActorHistory) -> Modes:
        """Three modes (low / mid / high turn rate) of H Gaussian waypoints.

        Parameters
        ----------
        history : ActorHistory
            Past states at ``dt`` spacing (at least two); the last one is t = 0.

        Returns
        -------
        Modes
            ``means (3, H, 2)``, ``covariances (3, H, 2, 2)`` (symmetric positive definite),
            ``probabilities (3,)``, ``predictor`` = ``label`` ("learned").
        """
        return self.predict_many([history])[0]
