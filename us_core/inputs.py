"""Inputs of the stitching method, validated at the boundary (CONTRACT §1).

Every constructor checks its arguments and raises :class:`~us_core.errors.InputError` (a
``ValueError``) that names the argument, the index and what is valid. Arrays are copied and made
read-only, so a validated object cannot be changed behind the solver's back.

Finite is not enough: values that are finite but extreme overflow or vanish inside the solvers
(λΣ of 1e320, a weight matrix of zeros). So the inputs have documented limits, wide enough for
any real scene and narrow enough that every intermediate stays finite and non-zero in float64:
coordinates (means, goal points, footprints, shape sizes) at most :data:`COORDINATE_LIMIT` =
1e9 m in magnitude, covariance eigenvalues in :data:`VARIANCE_RANGE` = [1e-12, 1e12] m² with a
condition number at most :data:`CONDITION_LIMIT` = 1e12 (beyond it the 2×2 inverses and their
Cholesky factors lose all digits in float64),
``lambda0`` at most :data:`LAMBDA0_LIMIT` = 1e12 1/m², ``c`` at least :data:`C_MIN` = 1e-6 m,
at most :data:`EXTENSION_SAMPLES_LIMIT` = 10⁵ extension samples J = ⌊d/s⌋, and a custom decay
giving λ_t at most :data:`LAMBDA_LIMIT` = 1e40 1/m² (the default decay stays far below it
within the other limits: λ_t ≤ 1e12 + H·(2·1e9·1e12)/1e-6). With λ ≤ 1e40 and
Σ ≤ 1e12 m², det(I + λΣ) ≤ 1e105, far from overflow. Scalar checks are
:mod:`us_core.validation`'s (``check_number`` is re-exported here); a goal path's packed segment
layout is :mod:`us_core._packed`'s.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from us_core._kernels import thin_indices
from us_core._packed import FloatArray, PackedGoals
from us_core.errors import InputError
from us_core.validation import check_integer, check_number, check_positive

__all__ = [
    "CONDITION_LIMIT",
    "COORDINATE_LIMIT",
    "C_MIN",
    "DEFAULT_PARAMS",
    "EXTENSION_SAMPLES_LIMIT",
    "LAMBDA0_LIMIT",
    "LAMBDA_LIMIT",
    "PROJECTIONS",
    "VARIANCE_RANGE",
    "ActorShape",
    "DecayFunction",
    "GaussianTrajectory",
    "GoalPath",
    "StitchParams",
    "as_points",
    "check_number",
    "check_params",
    "validate_polygons",
]

#: The decay f of the schedule: ``f(t, T) -> array``, called with two int arrays of equal length,
#: the waypoint numbers ``t > T`` (1-based) and the breakaway ``T`` of each (actors of a batch
#: differ); it must return one positive value per entry. The default is ``1 / (t - T)``.
DecayFunction = Callable[[NDArray[np.int64], NDArray[np.int64]], ArrayLike]

#: Valid values of ``StitchParams.projection``.
PROJECTIONS = ("mahalanobis", "euclidean")

#: Largest magnitude of a coordinate [m] (means, goal points, footprints, shape sizes).
COORDINATE_LIMIT = 1e9
#: Range of the eigenvalues of a waypoint covariance [m²].
VARIANCE_RANGE = (1e-12, 1e12)
#: Largest ratio of the two eigenvalues of a waypoint covariance (its condition number).
CONDITION_LIMIT = 1e12
#: Largest λ0 [1/m²].
LAMBDA0_LIMIT = 1e12
#: Smallest c [m].
C_MIN = 1e-6
#: Most extension samples J = ⌊d/s⌋.
EXTENSION_SAMPLES_LIMIT = 100_000
#: Largest λ_t [1/m²] a custom decay may give.
LAMBDA_LIMIT = 1e40

_SYMMETRY_RTOL = 1e-9
_MERGE_DISTANCE = 1e-9


def _frozen(a: FloatArray) -> FloatArray:
    a.setflags(write=False)
    return a


def _float_array(name: str, value: Any) -> FloatArray:
    """``value`` as a new float64 array; complex or boolean arrays are no coordinates.

    numpy would drop an imaginary part with only a warning and read booleans as 0 and 1.
    """
    try:
        kind = np.asarray(value).dtype.kind
        if kind in "cb":
            what = "complex" if kind == "c" else "boolean"
            raise InputError(name, f"must be an array of real numbers, got {what} values")
        return np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        if isinstance(e, InputError):
            raise
        raise InputError(name, f"must be an array of numbers, got {type(value).__name__}") from e


def _check_finite(name: str, a: FloatArray) -> None:
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise InputError(name, "contains NaN or inf; valid: finite numbers", int(bad[0]))


def _check_coordinates(name: str, a: FloatArray) -> None:
    """Finite coordinates of magnitude at most :data:`COORDINATE_LIMIT` (first axis: index)."""
    if np.abs(a).max(initial=0.0) <= COORDINATE_LIMIT:
        return  # one pass for valid input: a NaN or inf fails the comparison, and is named below
    _check_finite(name, a)
    big = np.abs(a) > COORDINATE_LIMIT
    if big.any():
        bad = tuple(int(i) for i in np.argwhere(big)[0])
        raise InputError(
            name,
            f"has a coordinate {a[bad]:.3g} m; valid: magnitude <= {COORDINATE_LIMIT:g} m",
            bad[0],
        )


def _reject_first(name: str, bad: NDArray[np.bool_], message: Callable[[int], str]) -> None:
    """Raise for the first waypoint ``i`` where ``bad`` holds, with ``message(i)``."""
    rows = np.flatnonzero(bad)
    if rows.size:
        i = int(rows[0])
        raise InputError(name, message(i), i)


def as_points(name: str, value: ArrayLike) -> FloatArray:
    """Return ``value`` as an ``(N, 2)`` float array, accepting a single point ``(2,)``."""
    a = _float_array(name, value)
    if a.ndim == 1 and a.shape[0] == 2:
        x, y = a.tolist()  # one point, checked in floats (a NaN fails the comparisons)
        if not (abs(x) <= COORDINATE_LIMIT and abs(y) <= COORDINATE_LIMIT):
            _check_coordinates(name, a)  # the error's index names the coordinate
        return a[None, :]
    if a.ndim != 2 or a.shape[1] != 2:
        raise InputError(name, f"must have shape (N, 2) or (2,), got {a.shape}")
    _check_coordinates(name, a)
    return a


@dataclass(frozen=True, eq=False, init=False)
class GaussianTrajectory:
    """The learned short-term trajectory: one 2-D Gaussian per waypoint.

    Waypoint ``t = 1..H`` lies ``t * dt`` seconds after the current time; array index ``i = t-1``.

    Parameters
    ----------
    means : array_like, shape (H, 2)
        Waypoint means μ_t [m], each coordinate of magnitude at most 1e9.
    covariances : array_like, shape (H, 2, 2)
        Waypoint covariances Σ_t [m²], symmetric positive definite with eigenvalues in
        [1e-12, 1e12] m² and a condition number at most 1e12. A matrix symmetric to 1e-9
        relative is symmetrised; anything else is an error naming the waypoint.
    dt : float
        Time step [s], > 0.
    headings : array_like, shape (H,), optional
        Headings ψ_t [rad] used to place an :class:`ActorShape` footprint.

    Examples
    --------
    >>> import numpy as np
    >>> means = np.c_[np.arange(1.0, 4.0), np.zeros(3)]
    >>> traj = GaussianTrajectory(means, np.tile(np.eye(2), (3, 1, 1)))
    >>> traj.horizon
    3
    """

    means: FloatArray
    covariances: FloatArray
    dt: float
    headings: FloatArray | None
    precisions: FloatArray = field(repr=False)

    def __init__(
        self,
        means: ArrayLike,
        covariances: ArrayLike,
        dt: float = 0.1,
        headings: ArrayLike | None = None,
    ) -> None:
        means = _float_array("means", means)
        if means.ndim != 2 or means.shape[1] != 2 or means.shape[0] < 1:
            raise InputError("means", f"must have shape (H, 2) with H >= 1, got {means.shape}")
        _check_coordinates("means", means)
        h = means.shape[0]
        cov = _float_array("covariances", covariances)
        if cov.shape != (h, 2, 2):
            raise InputError(
                "covariances",
                f"must have shape (H, 2, 2) = ({h}, 2, 2) to match means, got {cov.shape}",
            )
        if not np.isfinite(cov).all():
            i = int(np.argwhere(~np.isfinite(cov))[0][0])
            raise InputError("covariances", "contains NaN or inf", i)
        low, high = VARIANCE_RANGE
        # |Σ_ij| <= the largest eigenvalue for a positive definite Σ: reject before det overflows.
        peak = np.abs(cov).max(axis=(1, 2))
        _reject_first(
            "covariances",
            peak > high,
            lambda i: (
                f"has an entry of {peak[i]:.3g} m²; valid: eigenvalues within "
                f"[{low:g}, {high:g}] m²"
            ),
        )
        asym = np.abs(cov[:, 0, 1] - cov[:, 1, 0])
        _reject_first(
            "covariances",
            asym > _SYMMETRY_RTOL * np.maximum(peak, np.finfo(float).tiny),
            lambda i: f"is not symmetric (|Σ01 - Σ10| = {asym[i]:.3g}); valid: Σ = Σᵀ",
        )
        off = 0.5 * (cov[:, 0, 1] + cov[:, 1, 0])
        cov[:, 0, 1] = off
        cov[:, 1, 0] = off
        det = cov[:, 0, 0] * cov[:, 1, 1] - off * off
        _reject_first(
            "covariances",
            (cov[:, 0, 0] <= 0) | (det <= 0),
            lambda i: (
                f"is not positive definite (Σ00 = {cov[i, 0, 0]:.3g}, det = {det[i]:.3g}); "
                "valid: symmetric with positive eigenvalues"
            ),
        )
        # Eigenvalues of the symmetric 2×2 matrices; the least as det / largest (no cancellation).
        lmax = 0.5 * (cov[:, 0, 0] + cov[:, 1, 1]) + np.hypot(
            0.5 * (cov[:, 0, 0] - cov[:, 1, 1]), off
        )
        lmin = det / lmax
        _reject_first(
            "covariances",
            (lmin < low) | (lmax > high) | (lmax > CONDITION_LIMIT * lmin),
            lambda i: (
                f"has eigenvalues {lmin[i]:.3g} and {lmax[i]:.3g} m²; valid: within "
                f"[{low:g}, {high:g}] m², the largest at most {CONDITION_LIMIT:g} times the least"
            ),
        )
        dt = check_positive("dt", dt)
        psi = None
        if headings is not None:
            psi = _float_array("headings", headings)
            if psi.shape != (h,):
                raise InputError("headings", f"must have shape (H,) = ({h},), got {psi.shape}")
            _check_finite("headings", psi)
            psi = _frozen(psi)
        prec = np.empty_like(cov)
        prec[:, 0, 0] = cov[:, 1, 1] / det
        prec[:, 1, 1] = cov[:, 0, 0] / det
        prec[:, 0, 1] = prec[:, 1, 0] = -off / det
        object.__setattr__(self, "means", _frozen(means))
        object.__setattr__(self, "covariances", _frozen(cov))
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "headings", psi)
        object.__setattr__(self, "precisions", _frozen(prec))

    @property
    def horizon(self) -> int:
        """Number of waypoints H."""
        return int(self.means.shape[0])

    @property
    def times(self) -> FloatArray:
        """Times t·dt of the waypoints [s], shape (H,)."""
        return np.arange(1, self.horizon + 1, dtype=np.float64) * self.dt


@dataclass(frozen=True, eq=False, init=False)
class GoalPath:
    """The goal lane path G as a polyline; arc length σ runs from 0 to :attr:`length`.

    Consecutive points closer than 1e-9 m are merged (the first of a run is kept).

    Parameters
    ----------
    points : array_like, shape (K+1, 2)
        Polyline vertices [m]; at least two distinct points.

    Examples
    --------
    >>> GoalPath([[0, 0], [3, 4]]).length
    5.0
    """

    points: FloatArray
    starts: FloatArray = field(repr=False)
    vectors: FloatArray = field(repr=False)
    lengths: FloatArray = field(repr=False)
    arcs: FloatArray = field(repr=False)

    def __init__(self, points: ArrayLike) -> None:
        pts = _float_array("points", points)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise InputError("points", f"must have shape (K+1, 2), got {pts.shape}")
        _check_coordinates("points", pts)
        # A run of close points is merged into its first point, measured from the kept one.
        kept = thin_indices(pts, _MERGE_DISTANCE)
        if kept.shape[0] < pts.shape[0]:
            pts = pts[kept]
        if pts.shape[0] < 2:
            raise InputError(
                "points", "needs at least two distinct points (closer than 1e-9 m are merged)"
            )
        vec = np.diff(pts, axis=0)
        lengths = np.hypot(vec[:, 0], vec[:, 1])
        arcs = np.concatenate(([0.0], np.cumsum(lengths)))
        object.__setattr__(self, "points", _frozen(pts))
        object.__setattr__(self, "starts", _frozen(pts[:-1].copy()))
        object.__setattr__(self, "vectors", _frozen(vec))
        object.__setattr__(self, "lengths", _frozen(lengths))
        object.__setattr__(self, "arcs", _frozen(arcs))

    @classmethod
    def from_linestring(cls, line: Any) -> GoalPath:
        """Build from a shapely ``LineString`` (its 2-D coordinates)."""
        import shapely

        if not isinstance(line, shapely.LineString):
            raise InputError("line", f"must be a shapely LineString, got {type(line).__name__}")
        return cls(shapely.get_coordinates(line))

    def as_linestring(self) -> Any:
        """The path as a new shapely ``LineString``."""
        import shapely

        return shapely.linestrings(self.points)

    @cached_property
    def packed(self) -> PackedGoals:
        """The path as the kernels' batch of one, built once."""
        return PackedGoals.single(self)

    @cached_property
    def prepared_line(self) -> Any:
        """The path as a prepared shapely ``LineString``, built once (for fast predicates)."""
        import shapely

        line = shapely.linestrings(self.points)
        shapely.prepare(line)
        return line

    @property
    def num_segments(self) -> int:
        """Number of segments K."""
        return int(self.vectors.shape[0])

    @property
    def length(self) -> float:
        """Total arc length [m]."""
        return float(self.arcs[-1])


@dataclass(frozen=True)
class ActorShape:
    """A rectangular footprint of ``length`` × ``width`` [m] centred on μ_t along heading ψ_t."""

    length: float
    width: float

    def __post_init__(self) -> None:
        for name in ("length", "width"):
            v = check_number(name, getattr(self, name), low=0.0, strict=True, high=COORDINATE_LIMIT)
            object.__setattr__(self, name, v)


@dataclass(frozen=True)
class StitchParams:
    """Parameters of the method, with the paper's defaults (CONTRACT §1).

    Parameters
    ----------
    lambda0 : float
        Base weight λ0 [1/m²] of the goal term, in [0, 1e12].
    iterations : int
        Alternating iterations M, ≥ 1.
    alpha : float
        Compatibility threshold of the breakaway, in (0, 1].
    c : float
        Scale c [m] of the growth of λ_t after the breakaway, ≥ 1e-6.
    sample_distance : float
        Extension sampling distance s [m], in (0, decay_distance], with at most 10⁵ samples
        J = ⌊d/s⌋.
    decay_distance : float
        Distance d [m] over which the extension offset shrinks to zero.
    projection : {"mahalanobis", "euclidean"}
        Distance of a footprint vertex to the path in the compatibility score.
    decay : callable, optional
        f(t, T) of the schedule, called with the waypoint numbers t > T; default 1/(t − T).
    """

    lambda0: float = 0.55
    iterations: int = 10
    alpha: float = 0.5
    c: float = 1.0
    sample_distance: float = 1.0
    decay_distance: float = 10.0
    projection: Literal["mahalanobis", "euclidean"] = "mahalanobis"
    decay: DecayFunction | None = None

    def __post_init__(self) -> None:
        for name in ("lambda0", "alpha", "c", "sample_distance", "decay_distance"):
            object.__setattr__(self, name, check_number(name, getattr(self, name)))
        if self.lambda0 < 0:
            raise InputError("lambda0", f"must be >= 0 [1/m²], got {self.lambda0!r}")
        if self.lambda0 > LAMBDA0_LIMIT:
            raise InputError(
                "lambda0", f"must be <= {LAMBDA0_LIMIT:g} [1/m²], got {self.lambda0!r}"
            )
        if not 0 < self.alpha <= 1:
            raise InputError("alpha", f"must be in (0, 1], got {self.alpha!r}")
        if self.c <= 0:
            raise InputError("c", f"must be > 0 [m], got {self.c!r}")
        if self.c < C_MIN:
            raise InputError("c", f"must be >= {C_MIN:g} [m], got {self.c!r}")
        object.__setattr__(self, "iterations", check_integer("iterations", self.iterations, low=1))
        if self.decay_distance <= 0:
            raise InputError("decay_distance", f"must be > 0 [m], got {self.decay_distance!r}")
        if not 0 < self.sample_distance <= self.decay_distance:
            raise InputError(
                "sample_distance",
                f"must be in (0, decay_distance = {self.decay_distance}] [m], "
                f"got {self.sample_distance!r}",
            )
        if self.extension_samples > EXTENSION_SAMPLES_LIMIT:
            raise InputError(
                "sample_distance",
                f"gives {self.extension_samples} extension samples d/s; valid: at most "
                f"{EXTENSION_SAMPLES_LIMIT} (s >= decay_distance / {EXTENSION_SAMPLES_LIMIT})",
            )
        if self.projection not in PROJECTIONS:
            raise InputError(
                "projection", f"unknown {self.projection!r}; valid: {', '.join(PROJECTIONS)}"
            )
        if self.decay is not None and not callable(self.decay):
            raise InputError("decay", f"must be a callable f(t, T) or None, got {self.decay!r}")

    @property
    def extension_samples(self) -> int:
        """J = ⌊d/s⌋, robust to the rounding of d/s (e.g. 0.3/0.1)."""
        return int(math.floor(self.decay_distance / self.sample_distance + 1e-9))


#: The paper's defaults, checked once (frozen, so one instance serves every call).
DEFAULT_PARAMS = StitchParams()


def check_params(params: StitchParams | None) -> StitchParams:
    """``params`` itself, or the paper's defaults for None; anything else is an error."""
    if params is None:
        return DEFAULT_PARAMS
    if not isinstance(params, StitchParams):
        raise InputError("params", f"must be StitchParams, got {type(params).__name__}")
    return params


def validate_polygons(polygons: ArrayLike, horizon: int) -> FloatArray:
    """Check explicit footprints: shape ``(H, V, 2)`` with V ≥ 3 and finite coordinates."""
    p = _float_array("polygons", polygons)
    if p.ndim != 3 or p.shape[2] != 2 or p.shape[1] < 3:
        raise InputError("polygons", f"must have shape (H, V, 2) with V >= 3, got {p.shape}")
    if p.shape[0] != horizon:
        raise InputError(
            "polygons", f"has {p.shape[0]} footprints but means has H = {horizon} waypoints"
        )
    if not np.isfinite(p).all():
        i = int(np.argwhere(~np.isfinite(p))[0][0])
        raise InputError("polygons", "contains NaN or inf", i)
    _check_coordinates("polygons", p)
    return p
