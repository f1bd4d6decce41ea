"""The comparison runner: every chosen method over a scenario set, streamed to disk (issue 5).

:func:`run` takes a scenario set (:func:`load_scenario_set`: the built-in synthetic suite, an
Argoverse 2 or INTERACTION-format folder, or a saved ``.npz``) and a :class:`RunConfig`, and
records, per scenario × method, one row of :data:`RESULT_SCHEMA`: the 6 s trajectory and the
tracked path, cross-track errors at the horizons, objective, status, iterations, and the times.

How latency is measured
-----------------------
For each scenario and method, :meth:`~compare.methods.Method.prepare` runs first, outside any
timer (its time is kept as ``setup_time``: validating inputs, choosing the mode by DTW). Then
``warmup`` calls of :meth:`~compare.methods.Method.run` whose times are dropped, and up to
``repeats`` calls each timed alone with :func:`time.perf_counter_ns` (``latency_ns``), stopping
early once ``latency_budget`` seconds of samples are taken (at least one sample is). The very
first call of a method in a worker process (cold caches, lazily imported back-ends, compiled
kernels loaded) is kept apart as ``first_call_ns``, and a joint back-end's own problem building
and compilation as ``backend_setup_time``: one-off costs are reported apart from the p50 / p95 /
p99, which are taken over all samples of a method. Several workers on a small machine share its
cores, so the report says how many ran.

Exact against approximate
-------------------------
On the ``us_alternating`` row: the per-waypoint gap ``F_t(alternating) − F_t(exact)``
(``waypoint_gaps``, from :func:`us_core.stitch` with both methods on the same prepared state),
its sum (``objective_gap``) and relative value, the largest distance between the two prefixes
(``prefix_distance``, [m]) and whether it exceeds :data:`DIFFERENT_MINIMUM` = 1 mm
(``different_minimum``: the alternating method stopped in another local minimum), and the
cross-track errors of the exact solution tracked the same way (``reference_cte``), so that the
report can say what the gap costs. On ``joint_<backend>`` rows, the same against the
``global`` back-end of :mod:`formulations` (the assignment as binaries: a certificate). The
MIQP takes seconds even on small problems, so it runs on ``global_limit`` scenarios spread over
the set, on the first ``global_waypoints`` waypoints (both the heuristic and ``global`` solve
that shorter program): ``objective_gap`` when SCIP proves optimality, and always ``gap_bound``
(the heuristic's J minus the MIQP's lower bound, a certified upper bound on the gap).

Ablation
--------
With an :class:`AblationGrid`, every scenario (or the first ``ablation_limit``) is also run for
each (λ0, α) of the grid with the paper's method (the paper's Figure 3b), and for each
(w_smooth, turn radius) with a joint back-end; one row of :data:`ABLATION_SCHEMA` per cell.

Output folder
-------------
``run.json`` (the manifest: settings, data, machine, versions), ``parts/results-NNNNNN.parquet``
and ``parts/ablation-NNNNNN.parquet`` (one pair per chunk of scenarios, written atomically as
chunks finish, so memory stays bounded), ``case_studies.npz`` (a few scenarios for the report's
panels) and, at the end, ``results.parquet`` and ``ablation.parquet`` (:func:`gather`). A run
into a folder that holds parts of the same run (same :meth:`RunConfig.fingerprint` and scenario
keys) skips the scenario × method pairs already on disk: an interrupted run resumes where it
stopped. A failed scenario or method is a row with ``status="error"`` and its ``error``; the run
goes on.

Parallel
--------
``workers=1`` runs in this process; ``workers=N`` uses a local process pool
(:class:`concurrent.futures.ProcessPoolExecutor`, ``spawn``); ``scheduler=ADDRESS`` (or a
:class:`distributed.Client`) sends the same chunks to a Dask cluster. Each scenario's numbers
depend on the scenario and the settings only, so every way gives the same numbers.

Examples
--------
>>> import tempfile
>>> from compare.synthetic import synthetic_suite
>>> scenarios = synthetic_suite(count_per_kind=1)[:2]
>>> cfg = RunConfig(methods=("pp", "us_exact"), repeats=2, ablation=None)
>>> summary = run(scenarios, tempfile.mkdtemp(), cfg, progress=False)
>>> summary.rows, summary.errors
(4, 0)
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import importlib
import importlib.metadata
import json
import math
import multiprocessing
import os
import platform
import shutil
import socket
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from compare.methods import JOINT_BACKENDS, Method, Prepared, joint_turn_radius, registry
from compare.methods import handles_turn_radius as backend_handles_turn_radius
from compare.metrics import HORIZONS, cross_track_error
from compare.scenario import Scenario, load_scenarios, save_scenarios
from us_core import StitchParams, stitch
from us_core.errors import InputError, StitchError

__all__ = [
    "ABLATION_SCHEMA",
    "DETERMINISTIC_COLUMNS",
    "DIFFERENT_MINIMUM",
    "OK_STATUSES",
    "RESULT_SCHEMA",
    "TIMING_COLUMNS",
    "VOLATILE_COLUMNS",
    "AblationGrid",
    "ChunkResult",
    "ChunkTask",
    "HarnessError",
    "RunConfig",
    "RunSummary",
    "ScenarioSet",
    "environment",
    "gather",
    "global_indices",
    "load_scenario_set",
    "read_manifest",
    "run",
    "run_chunk",
]

FloatArray = NDArray[np.float64]

#: Two prefixes farther apart than this [m] at some waypoint are different local minima.
DIFFERENT_MINIMUM = 1e-3
#: Statuses that count as a success (methods say ``"ok"``, the joint back-ends ``"optimal"``).
OK_STATUSES = frozenset({"ok", "optimal"})
#: Status of a row whose method or scenario failed.
ERROR = "error"
#: Manifest format version.
MANIFEST_VERSION = 1
#: Packages whose versions a report states.
PACKAGES = (
    "us-stitch",
    "numpy",
    "scipy",
    "shapely",
    "numba",
    "osqp",
    "casadi",
    "cvxpy",
    "clarabel",
    "pyscipopt",
    "pyarrow",
    "matplotlib",
    "dask",
    "distributed",
    "lanelet2",
)
#: Seconds to wait for a Dask scheduler before giving up.
DASK_CONNECT_TIMEOUT = 10.0
#: Maneuver classes shown as case studies, in this order (the first scenario of each).
CASE_STUDY_MANEUVERS = ("left", "right", "u-turn", "lane-change")

_POINTS = pa.list_(pa.list_(pa.float64(), 2))
_FLOATS = pa.list_(pa.float64())

#: One row per scenario × method (``results.parquet`` and the result parts).
RESULT_SCHEMA = pa.schema(
    [
        ("index", pa.int64()),  # position of the scenario in the set
        ("key", pa.string()),  # scenario_id/actor_id
        ("scenario_id", pa.string()),
        ("actor_id", pa.string()),
        ("source", pa.string()),
        ("maneuver", pa.string()),
        ("goal_choice", pa.string()),
        ("predictor", pa.string()),
        ("method", pa.string()),
        ("status", pa.string()),  # "ok", a back-end's status, or "error"
        ("success", pa.bool_()),  # status in OK_STATUSES
        ("error", pa.string()),  # "" when none
        ("cte", _FLOATS),  # cross-track error [m] per horizon (null on error)
        ("trajectory", _POINTS),  # (60, 2) predicted positions [m]
        ("path", _POINTS),  # the tracked path (null for ballistic)
        ("objective", pa.float64()),  # Σ F_t (US), J (joint), NaN otherwise
        ("iterations", pa.int64()),
        ("mode", pa.int64()),  # learned mode used (null when none)
        ("breakaway", pa.int64()),  # T of the stitching methods, n/dt of LS(n)
        ("setup_time", pa.float64()),  # [s] prepare(), outside the timer
        ("run_time", pa.float64()),  # [s] median of latency_ns
        ("latency_ns", pa.list_(pa.int64())),  # timed run() calls
        ("first_call_ns", pa.int64()),  # the first call in a worker process (cold), else null
        ("solve_time", pa.float64()),  # [s] solver part of the last run()
        ("track_time", pa.float64()),  # [s] pure-pursuit part of the last run()
        ("backend_setup_time", pa.float64()),  # [s] joint back-end set-up (compilation)
        ("backend_solve_time", pa.float64()),  # [s] joint back-end solves
        ("smoothness", pa.float64()),  # w_smooth of a joint method (null otherwise)
        ("turn_radius", pa.float64()),  # R [m] of a joint method (null: none or not joint)
        ("reference", pa.string()),  # "us_exact" / "global" / "" (no gap measured)
        ("reference_status", pa.string()),
        ("objective_gap", pa.float64()),  # objective − reference objective (certified only)
        ("objective_gap_rel", pa.float64()),  # ... / max(|reference objective|, 1e-12)
        ("waypoint_gaps", _FLOATS),  # per waypoint (alternating vs exact only)
        ("prefix_distance", pa.float64()),  # [m] max over waypoints of ‖y − y_ref‖
        ("different_waypoints", pa.int64()),  # waypoints farther than DIFFERENT_MINIMUM
        ("different_minimum", pa.bool_()),
        ("reference_cte", _FLOATS),  # cross-track error of the reference, tracked the same way
        ("compared_cte", _FLOATS),  # ... and of the approximation compared with it
        ("reference_waypoints", pa.int64()),  # waypoints of the compared problem
        ("gap_bound", pa.float64()),  # certified bound on the gap (objective − lower bound)
        ("reference_time", pa.float64()),  # [s] one solve of the reference (not a latency)
        ("warnings", pa.string()),  # Python warnings raised by the method (null: none)
        ("worker", pa.string()),  # host:pid that ran it
    ]
)

#: One row per scenario × ablation cell (``ablation.parquet``).
ABLATION_SCHEMA = pa.schema(
    [
        ("index", pa.int64()),
        ("key", pa.string()),
        ("maneuver", pa.string()),
        ("grid", pa.string()),  # "lambda0_alpha" or "smoothness_turn_radius"
        ("method", pa.string()),
        ("lambda0", pa.float64()),
        ("alpha", pa.float64()),
        ("smoothness", pa.float64()),  # null when the method has none
        ("turn_radius", pa.float64()),  # null: no turn-radius limit (or not a joint method)
        ("status", pa.string()),
        ("success", pa.bool_()),
        ("error", pa.string()),
        ("cte", _FLOATS),
        ("objective", pa.float64()),
    ]
)

#: Columns that hold times: they differ between runs; every other column is reproducible.
TIMING_COLUMNS = (
    "setup_time",
    "run_time",
    "latency_ns",
    "first_call_ns",
    "solve_time",
    "track_time",
    "backend_setup_time",
    "backend_solve_time",
    "reference_time",
)
#: Columns that may differ between runs of the same settings: the times, which worker ran a
#: row, and the warnings (collected per process, so their repetition depends on the schedule).
VOLATILE_COLUMNS = (*TIMING_COLUMNS, "worker", "warnings")
#: Columns that the same data and settings reproduce exactly.
DETERMINISTIC_COLUMNS = tuple(n for n in RESULT_SCHEMA.names if n not in VOLATILE_COLUMNS)


class HarnessError(StitchError):
    """The run could not complete (chunks lost to a crashed worker or a lost cluster)."""


# --------------------------------------------------------------------------------------------
# Settings
# --------------------------------------------------------------------------------------------


def _floats(name: str, values: Iterable[Any], *, low: float, strict: bool) -> tuple[float, ...]:
    out = []
    for i, v in enumerate(values):
        if (
            isinstance(v, bool)
            or not isinstance(v, int | float | np.floating)
            or not math.isfinite(v)
        ):
            raise InputError(name, f"must hold finite numbers, got {v!r}", i)
        if v < low or (strict and v == low):
            raise InputError(name, f"must be {'>' if strict else '>='} {low}, got {v!r}", i)
        out.append(float(v))
    if not out:
        raise InputError(name, "must not be empty")
    return tuple(out)


def _float(name: str, value: Any, *, low: float, strict: bool) -> float:
    try:
        return _floats(name, [value], low=low, strict=strict)[0]
    except InputError as e:
        raise InputError(name, str(e).split(": ", 1)[1]) from None


def _integer(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise InputError(name, f"must be an integer >= {low}, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class AblationGrid:
    """The parameter grids of the ablation.

    Parameters
    ----------
    lambda0, alpha : tuple of float
        The (λ0 [1/m²], α) grid of the paper's method (its Figure 3b).
    method : str
        The method run on the (λ0, α) grid (default the paper's, ``"us_alternating"``).
    smoothness : tuple of float
        w_smooth values [1/m²] of the joint program.
    turn_radius : tuple of float or None
        Turn radii R [m] of the joint program; None is no limit.
    joint_method : str or None
        The joint method run on the (w_smooth, R) grid; None: the first ``joint_*`` method of the
        run (the grid is left out when the run has none).
    """

    lambda0: tuple[float, ...] = (0.05, 0.15, 0.3, 0.55, 1.0, 2.0)
    alpha: tuple[float, ...] = (0.1, 0.3, 0.5, 0.7, 0.9)
    method: str = "us_alternating"
    smoothness: tuple[float, ...] = (0.0, 1.0, 10.0)
    turn_radius: tuple[float | None, ...] = (None, 5.0, 10.0)
    joint_method: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "lambda0", _floats("lambda0", self.lambda0, low=0, strict=False))
        alpha = _floats("alpha", self.alpha, low=0, strict=True)
        bad = [i for i, a in enumerate(alpha) if a > 1]
        if bad:
            raise InputError("alpha", f"must be in (0, 1], got {alpha[bad[0]]!r}", bad[0])
        object.__setattr__(self, "alpha", alpha)
        object.__setattr__(
            self, "smoothness", _floats("smoothness", self.smoothness, low=0, strict=False)
        )
        radii = tuple(self.turn_radius)
        if not radii:
            raise InputError("turn_radius", "must not be empty (None is no limit)")
        for i, r in enumerate(radii):
            if r is not None:
                try:
                    _float("turn_radius", r, low=0, strict=True)
                except InputError as e:
                    raise InputError("turn_radius", str(e).split(": ", 1)[1], i) from None
        object.__setattr__(
            self, "turn_radius", tuple(None if r is None else float(r) for r in radii)
        )

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return dataclasses.asdict(self)


def _params_dict(p: StitchParams) -> dict[str, Any]:
    d = dataclasses.asdict(p)
    d["decay"] = None if p.decay is None else getattr(p.decay, "__qualname__", repr(p.decay))
    return d


@dataclass(frozen=True)
class RunConfig:
    """Settings of a run.

    Parameters
    ----------
    methods : tuple of str, optional
        Method names (:func:`compare.methods.registry`); None: all available.
    horizons : tuple of float
        Horizons [s] of the cross-track error, multiples of 0.1 s up to 6 s.
    params : StitchParams
        Parameters of the stitching methods (the paper's defaults).
    smoothness : float, optional
        w_smooth of the joint methods (None: :data:`compare.methods.JOINT_SMOOTHNESS`).
    turn_radius : float, optional
        Turn radius R [m] of the joint methods (None: the actor's, 5 m or 10 m).
    goal_choice : {"oracle", "compatibility"}
        The goal path: the oracle (closest to the ground truth, the paper's) or the most
        compatible candidate; scenarios whose choice differs are re-assigned.
    seed : int
        Seed of the built-in suite (recorded; the run itself draws no random numbers).
    repeats, warmup : int
        Timed and untimed calls of each method per scenario.
    latency_budget : float
        Stop repeating once this many seconds of samples are taken [s].
    gaps : bool
        Measure the gap of the alternating method to the exact optimum.
    global_limit : int
        Scenarios (spread evenly over the set, :func:`global_indices`) on which the ``global``
        back-end certifies the joint heuristics; 0 turns it off.
    global_waypoints, global_window, global_time_limit : int, int, float
        The certified problem: the first this many waypoints, this many candidate segments
        either side of the heuristic's, and SCIP's time limit [s].
    ablation : AblationGrid or None
        The ablation grids; None turns the ablation off.
    ablation_limit : int, optional
        Run the ablation on the first this many scenarios only (None: all).
    chunk_size : int
        Scenarios per task (and per part file).
    """

    methods: tuple[str, ...] | None = None
    horizons: tuple[float, ...] = HORIZONS
    params: StitchParams = field(default_factory=StitchParams)
    smoothness: float | None = None
    turn_radius: float | None = None
    goal_choice: str = "oracle"
    seed: int = 0
    repeats: int = 5
    warmup: int = 1
    latency_budget: float = 0.2
    gaps: bool = True
    global_limit: int = 4
    global_waypoints: int = 20
    global_window: int = 2
    global_time_limit: float = 5.0
    ablation: AblationGrid | None = field(default_factory=AblationGrid)
    ablation_limit: int | None = None
    chunk_size: int = 4

    def __post_init__(self) -> None:
        h = _floats("horizons", self.horizons, low=0, strict=True)
        steps = [round(x / 0.1) for x in h]
        bad = [i for i, (x, s) in enumerate(zip(h, steps, strict=True)) if abs(x - s * 0.1) > 1e-9]
        if bad or max(h) > 6.0 + 1e-9:
            i = bad[0] if bad else h.index(max(h))
            raise InputError("horizons", f"must be multiples of 0.1 s in (0, 6] s, got {h[i]!r}", i)
        object.__setattr__(self, "horizons", h)
        if not isinstance(self.params, StitchParams):
            raise InputError("params", f"must be StitchParams, got {type(self.params).__name__}")
        if self.smoothness is not None:
            object.__setattr__(
                self, "smoothness", _float("smoothness", self.smoothness, low=0, strict=False)
            )
        if self.turn_radius is not None:
            object.__setattr__(
                self,
                "turn_radius",
                _float("turn_radius", self.turn_radius, low=0, strict=True),
            )
        if self.goal_choice not in ("oracle", "compatibility"):
            raise InputError(
                "goal_choice", f"unknown {self.goal_choice!r}; valid: oracle, compatibility"
            )
        object.__setattr__(self, "seed", _integer("seed", self.seed, 0))
        object.__setattr__(self, "repeats", _integer("repeats", self.repeats, 1))
        object.__setattr__(self, "warmup", _integer("warmup", self.warmup, 0))
        object.__setattr__(self, "global_limit", _integer("global_limit", self.global_limit, 0))
        object.__setattr__(
            self, "global_waypoints", _integer("global_waypoints", self.global_waypoints, 1)
        )
        object.__setattr__(self, "global_window", _integer("global_window", self.global_window, 0))
        object.__setattr__(
            self,
            "global_time_limit",
            _float("global_time_limit", self.global_time_limit, low=0, strict=True),
        )
        object.__setattr__(self, "chunk_size", _integer("chunk_size", self.chunk_size, 1))
        if self.ablation_limit is not None:
            object.__setattr__(
                self, "ablation_limit", _integer("ablation_limit", self.ablation_limit, 1)
            )
        object.__setattr__(
            self,
            "latency_budget",
            _float("latency_budget", self.latency_budget, low=0, strict=True),
        )
        if self.ablation is not None and not isinstance(self.ablation, AblationGrid):
            raise InputError("ablation", f"must be an AblationGrid or None, got {self.ablation!r}")
        if self.methods is not None:
            if isinstance(self.methods, str):
                raise InputError("methods", f"must be a sequence of names, got {self.methods!r}")
            names = tuple(self.methods)
            if not names:
                raise InputError("methods", "must not be empty (None: all available)")
            object.__setattr__(self, "methods", names)

    def method_names(self) -> list[str]:
        """The run's methods, checked against the registry.

        Raises
        ------
        InputError
            An unknown method, or a joint back-end that is not installed.
        """
        available = registry()
        if self.methods is None:
            return list(available)
        out: list[str] = []
        for name in self.methods:
            if name not in available:
                if name.startswith("joint_") and name[6:] in JOINT_BACKENDS + ("global",):
                    installed = [n for n in available if n.startswith("joint_")]
                    raise InputError(
                        "methods",
                        f"{name}: back-end {name[6:]!r} is not installed or not usable here; "
                        f"installed joint methods: {', '.join(installed) or 'none'}",
                    )
                raise InputError("methods", f"unknown {name!r}; available: {', '.join(available)}")
            if name not in out:
                out.append(name)
        return out

    def ablation_plan(self, methods: Sequence[str]) -> dict[str, dict[str, Any]]:
        """The ablation grids as they will run: method and values of each (empty: none).

        ``"lambda0_alpha"`` runs :attr:`AblationGrid.method` when it is one of ``methods``;
        ``"smoothness_turn_radius"`` runs :attr:`AblationGrid.joint_method`, by default the first
        joint method of the run that handles a turn radius (else the first joint method, with no
        turn-radius limit only).
        """
        grid = self.ablation
        if grid is None:
            return {}
        available = registry()
        if grid.method not in available:
            raise InputError(
                "ablation.method", f"unknown {grid.method!r}; available: {', '.join(available)}"
            )
        plan: dict[str, dict[str, Any]] = {}
        if grid.method in methods:
            plan["lambda0_alpha"] = {
                "method": grid.method,
                "lambda0": list(grid.lambda0),
                "alpha": list(grid.alpha),
            }
        joint = grid.joint_method
        if joint is None:
            joints = [m for m in methods if m.startswith("joint_")]
            capable = [m for m in joints if handles_turn_radius(m)]
            wants_radius = any(r is not None for r in grid.turn_radius)
            joint = next(iter((capable if wants_radius else []) + joints), None)
        elif joint not in available:
            raise InputError(
                "ablation.joint_method",
                f"{joint!r} is not available; available: {', '.join(available)}",
            )
        if joint is not None:
            radii = list(grid.turn_radius) if handles_turn_radius(joint) else [None]
            plan["smoothness_turn_radius"] = {
                "method": joint,
                "smoothness": list(grid.smoothness),
                "turn_radius": radii,
            }
        return plan

    def fingerprint(self) -> dict[str, Any]:
        """The settings that determine the numbers (not methods, repeats or workers)."""
        return {
            "horizons": list(self.horizons),
            "params": _params_dict(self.params),
            "smoothness": self.smoothness,
            "turn_radius": self.turn_radius,
            "goal_choice": self.goal_choice,
            "seed": self.seed,
            "gaps": self.gaps,
            "global_limit": self.global_limit,
            "global_waypoints": self.global_waypoints,
            "global_window": self.global_window,
            "global_time_limit": self.global_time_limit,
            "ablation": None if self.ablation is None else self.ablation.as_dict(),
            "ablation_limit": self.ablation_limit,
        }

    def as_dict(self) -> dict[str, Any]:
        """All settings, JSON-ready."""
        d = self.fingerprint()
        d.update(
            methods=None if self.methods is None else list(self.methods),
            repeats=self.repeats,
            warmup=self.warmup,
            latency_budget=self.latency_budget,
            chunk_size=self.chunk_size,
        )
        return d


# --------------------------------------------------------------------------------------------
# Scenario sets
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ScenarioSet:
    """Scenarios and what they are.

    Attributes
    ----------
    scenarios : list of Scenario
    info : dict
        ``kind`` (``"synthetic"``, ``"av2"``, ``"interaction"``, ``"npz"`` or ``"given"``),
        ``path``, ``description``, ``scenarios``, ``skipped`` (the loader's summary),
        ``predictor`` (what reports call it, ``"learned"``) and ``predictor_model``.
    """

    scenarios: list[Scenario]
    info: dict[str, Any]


#: Data formats :func:`load_scenario_set` reads.
DATA_FORMATS = {
    "synthetic": "the built-in synthetic suite (default, no path)",
    "av2": "Argoverse 2: motion-forecasting scenario folders (scenario_*.parquet + "
    "log_map_archive_*.json) or sensor logs (annotations.feather + city_SE3_egovehicle.feather "
    "+ map/)",
    "interaction": "INTERACTION format: recorded_trackfiles/<scene>/vehicle_tracks_*.csv + "
    "maps/<scene>.osm (lanelet2)",
    "npz": "scenarios saved by compare.scenario.save_scenarios (.npz)",
}


def _detect(path: Path) -> str:
    if path.is_file():
        if path.suffix == ".npz":
            return "npz"
        if path.suffix in (".parquet", ".feather", ".json"):
            return "av2"
        if path.suffix == ".csv":
            return "interaction"
        raise InputError("data", f"{path}: unknown file type; valid: .npz, or a data folder")
    if any(path.rglob("scenario_*.parquet")) or any(path.rglob("annotations.feather")):
        return "av2"
    if any(path.rglob("*.osm")) or any(path.rglob("vehicle_tracks_*.csv")):
        return "interaction"
    raise InputError(
        "data",
        f"{path}: no Argoverse 2 (scenario_*.parquet, annotations.feather) or INTERACTION "
        "(vehicle_tracks_*.csv, *.osm) data found",
    )


def load_scenario_set(
    data: str | Path | None = None,
    *,
    kind: str = "auto",
    seed: int = 0,
    suite_size: int | None = None,
    limit: int | None = None,
    model: str | Path | None = None,
) -> ScenarioSet:
    """The scenarios of a run, with short-term trajectories.

    Parameters
    ----------
    data : path-like, optional
        An Argoverse 2 or INTERACTION-format folder (or file in one), or a ``.npz`` of saved
        scenarios; None: the built-in synthetic suite.
    kind : {"auto", "synthetic", "av2", "interaction", "npz"}
        The format (``"auto"``: from the path, :data:`DATA_FORMATS`).
    seed : int
        Seed of the synthetic suite.
    suite_size : int, optional
        Variants per kind of the synthetic suite (default 8, 56 scenarios).
    limit : int, optional
        Keep the first this many scenarios.
    model : path-like, optional
        A file of a user's model output (schema in :mod:`compare.model_file`): its modes
        replace the scenarios' own, and scenarios it does not cover are left out.

    Returns
    -------
    ScenarioSet
        Scenarios without modes get them from :class:`compare.predictor.KinematicPredictor`.

    Raises
    ------
    InputError
        A missing path, an unknown format, no scenario, or a bad file (named by the loader).
    """
    kinds = ("auto", *DATA_FORMATS)
    if kind not in kinds:
        raise InputError("kind", f"unknown {kind!r}; valid: {', '.join(kinds)}")
    if limit is not None:
        limit = _integer("limit", limit, 1)
    skipped = None
    if data is None or kind == "synthetic":
        if data is not None:
            raise InputError("data", "the synthetic suite takes no path")
        from compare.synthetic import synthetic_suite

        if suite_size is None:
            scenarios = synthetic_suite(seed)
        else:
            scenarios = synthetic_suite(seed, count_per_kind=_integer("suite_size", suite_size, 1))
        kind, where = "synthetic", ""
        description = f"built-in synthetic suite (seed {seed}, {len(scenarios)} scenarios)"
    else:
        path = Path(data).expanduser()
        if not path.exists():
            raise InputError("data", f"{path} does not exist")
        if kind == "auto":
            kind = _detect(path)
        where = str(path.resolve())
        if kind == "npz":
            scenarios = load_scenarios(path)
            description = f"saved scenarios {path.name}"
        else:
            loaders = importlib.import_module("compare.loaders")
            load = loaders.load_av2 if kind == "av2" else loaders.load_interaction
            scenarios, report = load(path)
            skipped = report.summary()
            name = "Argoverse 2" if kind == "av2" else "INTERACTION-format"
            description = f"{name} data in {path}"
    model_name = "given"
    if model is not None:
        from compare.model_file import attach_modes, read_model_output

        before = len(scenarios)
        scenarios = attach_modes(scenarios, read_model_output(model), missing="drop")
        model_name = f"{Path(model).name} ({len(scenarios)} of {before} scenarios covered)"
    if limit is not None:
        scenarios = scenarios[:limit]
    if not scenarios:
        extra = f" ({skipped})" if skipped else ""
        raise InputError("data", f"no scenario in {where or kind}{extra}")
    missing = [i for i, s in enumerate(scenarios) if s.modes is None]
    if missing:
        model_name = "ctra-ut (compare.predictor.KinematicPredictor)"
    if missing:
        from compare.predictor import KinematicPredictor

        pred = KinematicPredictor()
        modes = pred.predict_many([scenarios[i].history for i in missing])
        for i, m in zip(missing, modes, strict=True):
            scenarios[i] = scenarios[i].replace(modes=m)
    if kind == "synthetic" and model is None:
        model_name = "ctra-ut (compare.predictor.KinematicPredictor)"
    labels = sorted({s.modes.predictor for s in scenarios if s.modes is not None})
    info = {
        "kind": kind,
        "path": where,
        "description": description,
        "scenarios": len(scenarios),
        "skipped": skipped,
        "predictor": ", ".join(labels),
        "predictor_model": model_name,
        "maneuvers": _counts(s.maneuver or "unknown" for s in scenarios),
        "goal_choice_given": _counts(s.goal_choice for s in scenarios),
    }
    return ScenarioSet(list(scenarios), info)


def _counts(values: Iterable[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for v in values:
        out[v] = out.get(v, 0) + 1
    return dict(sorted(out.items()))


# --------------------------------------------------------------------------------------------
# One scenario
# --------------------------------------------------------------------------------------------

#: Methods already called in this process (their first call is the cold one).
_CALLED: set[str] = set()
_WORKER = f"{socket.gethostname()}:{os.getpid()}"


def _with_goal(scenario: Scenario, cfg: RunConfig) -> Scenario:
    if scenario.goal_choice == cfg.goal_choice:
        return scenario
    from compare.lanes import assign_goals

    return assign_goals(scenario, cfg.goal_choice, params=cfg.params)  # type: ignore[arg-type]


def handles_turn_radius(method: str) -> bool:
    """Whether a ``joint_<backend>`` method's back-end takes a turn radius (its ``nlp`` flag)."""
    return method.startswith("joint_") and backend_handles_turn_radius(method[len("joint_") :])


def _options(method: Method, cfg: RunConfig) -> dict[str, Any]:
    """Options of a method: w_smooth, and R for the back-ends that handle one.

    Without an R the methods use their default: the actor's minimum turn radius on an NLP
    back-end, none on the QPs (see :mod:`compare.methods`).
    """
    opts: dict[str, Any] = {}
    if "smoothness" in method.options and cfg.smoothness is not None:
        opts["smoothness"] = cfg.smoothness
    if cfg.turn_radius is not None and handles_turn_radius(method.name):
        opts["turn_radius"] = cfg.turn_radius
    return opts


def _message(e: BaseException) -> str:
    text = str(e) or type(e).__name__
    return text if isinstance(e, StitchError) else f"{type(e).__name__}: {text}"


def _cte(scenario: Scenario, traj: FloatArray, cfg: RunConfig) -> list[float]:
    return cross_track_error(
        traj, scenario.future, horizons=cfg.horizons, dt=scenario.dt, origin=scenario.position
    ).tolist()


def _base_row(index: int, s: Scenario, method: str) -> dict[str, Any]:
    return {
        "index": index,
        "key": s.key,
        "scenario_id": s.scenario_id,
        "actor_id": s.actor_id,
        "source": s.source,
        "maneuver": s.maneuver,
        "goal_choice": s.goal_choice,
        "predictor": None if s.modes is None else s.modes.predictor,
        "method": method,
        "worker": _WORKER,
        "reference": "",
        "error": "",
    }


def _error_row(index: int, s: Scenario, method: str, message: str) -> dict[str, Any]:
    row = _base_row(index, s, method)
    row.update(status=ERROR, success=False, error=message)
    return row


def _timed(method: Method, state: Prepared, cfg: RunConfig) -> tuple[Any, list[int], int | None]:
    first: int | None = None
    samples: list[int] = []
    out = None
    budget = cfg.latency_budget * 1e9
    for r in range(cfg.warmup + cfg.repeats):
        t0 = time.perf_counter_ns()
        out = method.run(state)
        elapsed = time.perf_counter_ns() - t0
        if r == 0 and method.name not in _CALLED:
            _CALLED.add(method.name)
            first = elapsed
        if r >= cfg.warmup:
            samples.append(elapsed)
            if sum(samples) >= budget:
                break
    return out, samples, first


def _number(value: Any) -> float | None:
    if value is None:
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def _method_row(
    index: int, s: Scenario, method: Method, cfg: RunConfig
) -> tuple[dict[str, Any], Prepared | None]:
    row = _base_row(index, s, method.name)
    t0 = time.perf_counter_ns()
    try:
        state = method.prepare(s, params=cfg.params, **_options(method, cfg))
    except Exception as e:
        row.update(status=ERROR, success=False, error=_message(e))
        return row, None
    row["setup_time"] = (time.perf_counter_ns() - t0) * 1e-9
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            out, samples, first = _timed(method, state, cfg)
        cte = _cte(s, out.trajectory, cfg)
    except Exception as e:
        row.update(status=ERROR, success=False, error=_message(e))
        return row, state
    if caught:
        messages = dict.fromkeys(f"{w.category.__name__}: {w.message}" for w in caught)
        row["warnings"] = "; ".join(messages)[:1000]
    extra = out.extra
    row.update(
        status=str(out.status),
        success=str(out.status) in OK_STATUSES,
        cte=cte,
        trajectory=np.asarray(out.trajectory).tolist(),
        path=None if out.path is None else np.asarray(out.path).tolist(),
        objective=float(out.objective),
        iterations=int(out.iterations),
        mode=extra.get("mode"),
        breakaway=extra.get("T"),
        run_time=float(np.median(samples)) * 1e-9,
        latency_ns=samples,
        first_call_ns=first,
        solve_time=_number(extra.get("solve_time")),
        track_time=_number(extra.get("track_time")),
        backend_setup_time=_number(extra.get("setup_time")),
        backend_solve_time=_number(extra.get("backend_solve_time")),
        smoothness=_number(extra.get("smoothness")),
        turn_radius=_number(extra.get("turn_radius")),
    )
    return row, state


def _alternating_gap(row: dict[str, Any], state: Prepared, s: Scenario, cfg: RunConfig) -> None:
    """Gap of the alternating method to the exact per-waypoint optimum, on ``row``."""
    if state.trajectory is None:
        return
    t0 = time.perf_counter()
    kw: dict[str, Any] = {"shape": state.shape, "params": state.params}
    try:
        alt = stitch(state.trajectory, state.goal, method="alternating", **kw)
        ex = stitch(state.trajectory, state.goal, method="exact", **kw)
        ref_traj = state.track(np.asarray(ex.path))
        ref_cte = _cte(s, ref_traj, cfg)
    except Exception as e:
        row.update(reference="us_exact", reference_status=ERROR, error=row["error"] or _message(e))
        return
    gaps = np.asarray(alt.objective) - np.asarray(ex.objective)
    dist = np.hypot(*(np.asarray(alt.prefix) - np.asarray(ex.prefix)).T)
    ref = float(np.sum(ex.objective))
    row.update(
        reference="us_exact",
        reference_status="ok",
        objective_gap=float(gaps.sum()),
        objective_gap_rel=float(gaps.sum()) / max(abs(ref), 1e-12),
        waypoint_gaps=gaps.tolist(),
        prefix_distance=float(dist.max()),
        different_waypoints=int(np.count_nonzero(dist > DIFFERENT_MINIMUM)),
        different_minimum=bool(dist.max() > DIFFERENT_MINIMUM),
        reference_cte=ref_cte,
        compared_cte=row["cte"],
        reference_waypoints=int(gaps.shape[0]),
        gap_bound=float(gaps.sum()),
        reference_time=time.perf_counter() - t0,
    )


def global_indices(n: int, limit: int) -> set[int]:
    """Indices of the scenarios the ``global`` back-end certifies.

    ``limit`` of the ``n`` scenarios, spread evenly, the first one included.
    """
    if limit <= 0 or n <= 0:
        return set()
    if limit >= n:
        return set(range(n))
    return {i * n // limit for i in range(limit)}


def _global_gap(
    rows: Sequence[tuple[dict[str, Any], Prepared | None]], s: Scenario, cfg: RunConfig
) -> None:
    """Certify each joint heuristic with the ``global`` back-end, on their rows.

    The MIQP is small only on short horizons, so both the heuristic's back-end and ``global``
    solve the program on the first ``cfg.global_waypoints`` waypoints (same w_smooth, anchor,
    λ schedule); the row gets the gap between them, the certified bound (heuristic minus the
    MIQP's lower bound) and the cross-track errors of both solutions tracked the same way.
    Rows with a turn radius are not compared (the MIQP has none).
    """
    formulations = importlib.import_module("formulations")
    from compare.methods import JOINT_SMOOTHNESS
    from us_core import GaussianTrajectory

    solved: dict[float, tuple[Any, str, list[float] | None, float, str]] = {}
    for row, state in rows:
        if state is None or state.trajectory is None or row["status"] == ERROR:
            continue
        row["reference"] = "global"
        smooth = state.options.get("smoothness")
        smooth = JOINT_SMOOTHNESS if smooth is None else float(smooth)
        if joint_turn_radius(state, row["method"][len("joint_") :]) is not None:
            row["reference_status"] = "not compared: the global back-end has no turn radius"
            continue
        h = min(cfg.global_waypoints, state.trajectory.horizon)
        short = GaussianTrajectory(
            np.asarray(state.trajectory.means)[:h],
            np.asarray(state.trajectory.covariances)[:h],
            dt=state.trajectory.dt,
        )
        common: dict[str, Any] = {
            "shape": state.shape,
            "params": state.params,
            "smoothness": smooth,
            "anchor": state.position,
        }
        if smooth not in solved:
            t0 = time.perf_counter()
            try:
                res = formulations.solve_joint(
                    short,
                    state.goal,
                    backend="global",
                    window=cfg.global_window,
                    time_limit=cfg.global_time_limit,
                    **common,
                )
                status = str(getattr(res.status, "value", res.status))
                cte = None
                if res.status.has_solution and np.isfinite(np.asarray(res.path)).all():
                    cte = _cte(s, state.track(np.asarray(res.path, dtype=float)), cfg)
                solved[smooth] = (res, status, cte, time.perf_counter() - t0, "")
            except Exception as e:
                solved[smooth] = (None, ERROR, None, time.perf_counter() - t0, _message(e))
        res, status, ref_cte, elapsed, err = solved[smooth]
        row.update(reference_status=status, reference_time=elapsed, reference_waypoints=h)
        if res is None or ref_cte is None:
            row["reference_status"] = f"{ERROR}: {err}"[:500] if err else status
            continue
        backend = row["method"][len("joint_") :]
        try:
            heur = formulations.solve_joint(short, state.goal, backend=backend, **common)
        except Exception as e:
            row["reference_status"] = f"{ERROR}: heuristic on {h} waypoints: {_message(e)}"[:500]
            continue
        if not heur.status.has_solution:
            row["reference_status"] = f"heuristic on {h} waypoints: {heur.status.value}"
            continue
        lower = _number(res.extras.get("lower_bound"))
        dist = np.hypot(*(np.asarray(heur.prefix) - np.asarray(res.prefix)).T)
        gap = float(heur.objective) - float(res.objective)
        row.update(
            gap_bound=None if lower is None else float(heur.objective) - lower,
            prefix_distance=float(dist.max()),
            different_waypoints=int(np.count_nonzero(dist > DIFFERENT_MINIMUM)),
            different_minimum=bool(dist.max() > DIFFERENT_MINIMUM),
            reference_cte=ref_cte,
            compared_cte=_cte(s, state.track(np.asarray(heur.path, dtype=float)), cfg),
        )
        if res.status.ok:  # a certified optimum; otherwise only the bound is
            row.update(
                objective_gap=gap,
                objective_gap_rel=gap / max(abs(float(res.objective)), 1e-12),
            )


_Cell = tuple[dict[str, Any], dict[str, Any], StitchParams]


def _ablation_cells(
    cfg: RunConfig, plan: Mapping[str, Mapping[str, Any]]
) -> list[tuple[str, str, list[_Cell]]]:
    jobs: list[tuple[str, str, list[_Cell]]] = []
    cells: list[_Cell]
    if "lambda0_alpha" in plan:
        p = plan["lambda0_alpha"]
        cells = [
            (
                {"lambda0": lam, "alpha": a, "smoothness": None, "turn_radius": None},
                {},
                dataclasses.replace(cfg.params, lambda0=lam, alpha=a),
            )
            for lam in p["lambda0"]
            for a in p["alpha"]
        ]
        jobs.append(("lambda0_alpha", str(p["method"]), cells))
    if "smoothness_turn_radius" in plan:
        p = plan["smoothness_turn_radius"]
        base = {"lambda0": cfg.params.lambda0, "alpha": cfg.params.alpha}
        cells = [
            (
                {**base, "smoothness": w, "turn_radius": r},
                {"smoothness": w, "turn_radius": r},
                cfg.params,
            )
            for w in p["smoothness"]
            for r in p["turn_radius"]
        ]
        jobs.append(("smoothness_turn_radius", str(p["method"]), cells))
    return jobs


def _ablation_rows(
    index: int,
    s: Scenario,
    cfg: RunConfig,
    methods: Mapping[str, Method],
    plan: Mapping[str, Mapping[str, Any]],
) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for grid_name, name, cells in _ablation_cells(cfg, plan):
        head = {"index": index, "key": s.key, "maneuver": s.maneuver, "grid": grid_name}
        method = methods.get(name)
        base: Prepared | None = None
        prep_error = f"method {name!r} is not available here" if method is None else ""
        if method is not None:
            try:
                base = method.prepare(s, params=cfg.params, **_options(method, cfg))
            except Exception as e:
                prep_error = _message(e)
        for values, options, params in cells:
            row = {**head, "method": name, **values, "error": prep_error}
            if method is None or base is None:
                row.update(status=ERROR, success=False)
                out.append(row)
                continue
            state = dataclasses.replace(base, params=params, options={**base.options, **options})
            try:
                res = method.run(state)
                row.update(
                    status=str(res.status),
                    success=str(res.status) in OK_STATUSES,
                    cte=_cte(s, res.trajectory, cfg),
                    objective=float(res.objective),
                )
            except Exception as e:
                row.update(status=ERROR, success=False, error=_message(e))
            out.append(row)
    return out


@dataclass(frozen=True, eq=False)
class ChunkTask:
    """One unit of work: some scenarios and what remains to run on each.

    Attributes
    ----------
    chunk : int
        Sequence number (part files are named by the writer, not by it).
    items : list of (int, Scenario, tuple of str, bool, bool)
        ``(index, scenario, methods to run, run the ablation, run the global back-end)``.
    config : RunConfig
    plan : dict
        The ablation grids (:meth:`RunConfig.ablation_plan`).
    """

    chunk: int
    items: list[tuple[int, Scenario, tuple[str, ...], bool, bool]]
    config: RunConfig
    plan: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class ChunkResult:
    """What a :class:`ChunkTask` gives back: its rows and how long it took [s]."""

    chunk: int
    rows: list[dict[str, Any]]
    ablation: list[dict[str, Any]]
    scenarios: int
    elapsed: float
    worker: str


_QUIET_LOCK = threading.Lock()
_QUIET_STATE: dict[str, int] = {"depth": 0, "saved": -1}


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Send file descriptor 1 to /dev/null while solvers run (OSQP, SCIP print there).

    Re-entrant across threads (a Dask worker runs several chunks at once): the first one in
    redirects, the last one out restores.
    """
    with _QUIET_LOCK:
        if _QUIET_STATE["depth"] == 0:
            try:
                sys.stdout.flush()
                saved = os.dup(1)
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, 1)
                os.close(devnull)
                _QUIET_STATE["saved"] = saved
            except (OSError, ValueError, AttributeError):  # no real fd 1 (e.g. captured)
                _QUIET_STATE["saved"] = -1
        _QUIET_STATE["depth"] += 1
    try:
        yield
    finally:
        with _QUIET_LOCK:
            _QUIET_STATE["depth"] -= 1
            if _QUIET_STATE["depth"] == 0 and _QUIET_STATE["saved"] >= 0:
                os.dup2(_QUIET_STATE["saved"], 1)
                os.close(_QUIET_STATE["saved"])
                _QUIET_STATE["saved"] = -1


def run_chunk(task: ChunkTask) -> ChunkResult:
    """Run a chunk (in any process: it needs only its arguments); never raises for a scenario.

    Solvers' prints to stdout are dropped while it runs, and Python warnings raised by a method
    are kept on its row (``warnings``) instead of being printed.
    """
    with _quiet_stdout(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return _run_chunk(task)


def _run_chunk(task: ChunkTask) -> ChunkResult:
    t0 = time.perf_counter()
    cfg = task.config
    available = registry()
    rows: list[dict[str, Any]] = []
    ablation: list[dict[str, Any]] = []
    for index, original, names, do_ablation, do_global in task.items:
        try:
            s = _with_goal(original, cfg)
        except Exception as e:
            msg = f"goal choice {cfg.goal_choice}: {_message(e)}"
            rows += [_error_row(index, original, n, msg) for n in names]
            continue
        done: list[tuple[dict[str, Any], Prepared | None]] = []
        for name in names:
            method = available.get(name)
            if method is None:
                rows.append(_error_row(index, s, name, f"method {name!r} is not available here"))
                continue
            try:
                row, state = _method_row(index, s, method, cfg)
                if name == "us_alternating" and cfg.gaps and state is not None:
                    if row["status"] != ERROR:
                        _alternating_gap(row, state, s, cfg)
            except Exception as e:  # a bug of the harness must not stop the run either
                row, state = _error_row(index, s, name, _message(e)), None
            rows.append(row)
            done.append((row, state))
        if do_global:
            joint = [(r, st) for r, st in done if r["method"].startswith("joint_")]
            if joint:
                try:
                    _global_gap(joint, s, cfg)
                except Exception as e:
                    for r, _ in joint:
                        r.update(reference="global", reference_status=f"{ERROR}: {_message(e)}")
        if do_ablation:
            try:
                ablation += _ablation_rows(index, s, cfg, available, task.plan)
            except Exception as e:
                ablation.append(
                    {
                        "index": index,
                        "key": s.key,
                        "maneuver": s.maneuver,
                        "grid": "",
                        "method": "",
                        "status": ERROR,
                        "success": False,
                        "error": _message(e),
                    }
                )
    return ChunkResult(
        task.chunk, rows, ablation, len(task.items), time.perf_counter() - t0, _WORKER
    )


# --------------------------------------------------------------------------------------------
# The output folder
# --------------------------------------------------------------------------------------------

_OUR_FILES = (
    "run.json",
    "results.parquet",
    "ablation.parquet",
    "summary.json",
    "report.html",
    "report.md",
    "case_studies.npz",
)


def _parts(output: Path, kind: str) -> list[Path]:
    return sorted((output / "parts").glob(f"{kind}-*.parquet"))


def _write_table(path: Path, rows: list[dict[str, Any]], schema: pa.Schema) -> None:
    table = pa.Table.from_pylist(rows, schema=schema)
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)  # atomic: a part is whole or absent


class _PartWriter:
    def __init__(self, output: Path):
        self.folder = output / "parts"
        self.folder.mkdir(parents=True, exist_ok=True)
        for stale in self.folder.glob("*.tmp"):
            stale.unlink()
        numbers = [int(p.stem.split("-")[1]) for p in self.folder.glob("*-*.parquet")]
        self.next = max(numbers, default=-1) + 1

    def write(self, result: ChunkResult) -> None:
        n = self.next
        self.next += 1
        # Ablation first: the results part marks the scenario as done.
        if result.ablation:
            _write_table(
                self.folder / f"ablation-{n:06d}.parquet", result.ablation, ABLATION_SCHEMA
            )
        if result.rows:
            _write_table(self.folder / f"results-{n:06d}.parquet", result.rows, RESULT_SCHEMA)


def _done(output: Path) -> tuple[set[tuple[str, str]], set[str]]:
    pairs: set[tuple[str, str]] = set()
    for p in _parts(output, "results"):
        t = pq.read_table(p, columns=["key", "method"])
        pairs.update(zip(t["key"].to_pylist(), t["method"].to_pylist(), strict=True))
    keys: set[str] = set()
    for p in _parts(output, "ablation"):
        keys.update(pq.read_table(p, columns=["key"])["key"].to_pylist())
    return pairs, keys


def _keys_digest(scenarios: Sequence[Scenario]) -> str:
    h = hashlib.sha256()
    for s in scenarios:
        h.update(s.key.encode())
        h.update(b"\0")
    return h.hexdigest()


def read_manifest(output: str | Path) -> dict[str, Any]:
    """The ``run.json`` of an output folder.

    Raises
    ------
    InputError
        When there is none.
    """
    path = Path(output) / "run.json"
    if not path.is_file():
        raise InputError("output", f"no run in {Path(output)} (run.json is missing)")
    return dict(json.loads(path.read_text()))


def environment(workers: int = 1, scheduler: str | None = None) -> dict[str, Any]:
    """The machine and the package versions, as reports state them."""
    versions: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "python": sys.version.split()[0],
            "host": socket.gethostname(),
            "workers": workers,
            "scheduler": scheduler or ("local process pool" if workers > 1 else "this process"),
        },
        "versions": versions,
    }


def _clear(output: Path) -> None:
    for name in _OUR_FILES:
        (output / name).unlink(missing_ok=True)
    for folder in ("parts", "figures"):
        if (output / folder).is_dir():
            shutil.rmtree(output / folder)


def _check_resume(output: Path, manifest: dict[str, Any]) -> None:
    old = read_manifest(output)
    diffs = [
        k for k in ("fingerprint", "keys_sha256", "scenarios") if old.get(k) != manifest.get(k)
    ]
    if not diffs:
        return
    detail = []
    if "fingerprint" in diffs:
        a, b = old.get("fingerprint", {}), manifest["fingerprint"]
        detail = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    if "keys_sha256" in diffs or "scenarios" in diffs:
        detail.append("the scenarios")
    raise InputError(
        "output",
        f"{output} holds results of a different run ({', '.join(detail)} differ); "
        "start afresh (fresh=True, --fresh) or choose another output folder",
    )


def _case_studies(scenarios: Sequence[Scenario], cfg: RunConfig) -> list[Scenario]:
    picked: list[Scenario] = []
    for maneuver in CASE_STUDY_MANEUVERS:
        for s in scenarios:
            if s.maneuver == maneuver and s.modes is not None:
                try:
                    picked.append(_with_goal(s, cfg))
                except Exception:  # shown only if usable; its rows say why
                    continue
                break
    if not picked and scenarios:
        try:
            picked = [_with_goal(scenarios[0], cfg)]
        except Exception:
            picked = []
    return picked


# --------------------------------------------------------------------------------------------
# Executing the chunks
# --------------------------------------------------------------------------------------------


def _serial(tasks: Iterator[ChunkTask]) -> Iterator[tuple[ChunkTask, ChunkResult | BaseException]]:
    for task in tasks:
        yield task, run_chunk(task)


def _pool(
    tasks: Iterator[ChunkTask], workers: int
) -> Iterator[tuple[ChunkTask, ChunkResult | BaseException]]:
    ctx = multiprocessing.get_context("spawn")  # like a cluster worker: no state inherited
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    pending: dict[Future[ChunkResult], ChunkTask] = {}

    def fill() -> None:  # at most 2 chunks per worker in flight: bounded memory
        while len(pending) < 2 * workers:
            task = next(tasks, None)
            if task is None:
                return
            pending[pool.submit(run_chunk, task)] = task

    try:
        fill()
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                task = pending.pop(f)
                exc = f.exception()
                yield task, (exc if exc is not None else f.result())
            fill()
    finally:
        for f in pending:
            f.cancel()
        pool.shutdown(wait=True, cancel_futures=True)


def _dask(
    tasks: Iterator[ChunkTask], scheduler: Any
) -> Iterator[tuple[ChunkTask, ChunkResult | BaseException]]:
    try:
        distributed = importlib.import_module("distributed")
    except ImportError as e:
        raise InputError(
            "scheduler", "needs dask.distributed: pip install 'dask[distributed]'"
        ) from e
    own = not isinstance(scheduler, distributed.Client)
    try:
        client = (
            distributed.Client(scheduler, timeout=f"{DASK_CONNECT_TIMEOUT}s") if own else scheduler
        )
    except (OSError, TimeoutError) as e:
        raise InputError("scheduler", f"cannot reach a Dask scheduler at {scheduler}: {e}") from e
    try:
        n = max(1, sum(client.nthreads().values()))
        pending: dict[Any, ChunkTask] = {}
        queue = distributed.as_completed()
        tasks = iter(tasks)

        def submit_next() -> bool:
            task = next(tasks, None)
            if task is None:
                return False
            fut = client.submit(run_chunk, task, pure=False)
            pending[fut] = task
            queue.add(fut)
            return True

        for _ in range(2 * n):
            if not submit_next():
                break
        for fut in queue:
            task = pending.pop(fut)
            try:
                result: ChunkResult | BaseException = fut.result()
            except Exception as e:
                result = e
            fut.release()
            yield task, result
            submit_next()
    finally:
        if own:
            client.close()


# --------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunSummary:
    """What :func:`run` did.

    Attributes
    ----------
    output : Path
    scenarios : int
        In the set.
    skipped : int
        Already on disk (a resumed run).
    ran : int
        Scenarios run now.
    rows, errors : int
        Result rows on disk in all, and those with ``status="error"``.
    elapsed : float
        Wall time [s].
    workers : int
    scheduler : str or None
    methods : tuple of str
    """

    output: Path
    scenarios: int
    skipped: int
    ran: int
    rows: int
    errors: int
    elapsed: float
    workers: int
    scheduler: str | None
    methods: tuple[str, ...]


def _tasks(
    items: list[tuple[int, Scenario, tuple[str, ...], bool, bool]],
    cfg: RunConfig,
    plan: Mapping[str, Mapping[str, Any]],
) -> Iterator[ChunkTask]:
    for n, start in enumerate(range(0, len(items), cfg.chunk_size)):
        yield ChunkTask(n, items[start : start + cfg.chunk_size], cfg, plan)


def run(
    scenarios: ScenarioSet | Sequence[Scenario],
    output: str | Path,
    config: RunConfig | None = None,
    *,
    workers: int = 1,
    scheduler: Any = None,
    fresh: bool = False,
    progress: bool = True,
    callback: Callable[[ChunkResult], None] | None = None,
) -> RunSummary:
    """Run the methods of ``config`` over ``scenarios``, streaming rows to ``output``.

    Parameters
    ----------
    scenarios : ScenarioSet or sequence of Scenario
        The set (keys ``scenario_id/actor_id`` must be unique).
    output : path-like
        The output folder (created); see the module docstring.
    config : RunConfig, optional
        Default ``RunConfig()``.
    workers : int
        Local processes (1: this process).
    scheduler : str or distributed.Client, optional
        A Dask scheduler address (or client): the chunks go to that cluster instead.
    fresh : bool
        Delete the results of an earlier run in ``output`` first; otherwise a run of the same
        settings resumes and a different one is an error.
    progress : bool
        Show a progress bar with an ETA (tqdm, on stderr).
    callback : callable, optional
        Called with each :class:`ChunkResult` after it is written.

    Returns
    -------
    RunSummary

    Raises
    ------
    InputError
        Bad settings, duplicate scenario keys, or ``output`` holding a different run.
    HarnessError
        Chunks were lost (a worker crashed); the rows on disk are kept and a new run resumes.
    """
    start = time.perf_counter()
    cfg = RunConfig() if config is None else config
    if not isinstance(cfg, RunConfig):
        raise InputError("config", f"must be a RunConfig, got {type(cfg).__name__}")
    workers = _integer("workers", workers, 1)
    if isinstance(scenarios, ScenarioSet):
        info, items_in = dict(scenarios.info), list(scenarios.scenarios)
    else:
        items_in = list(scenarios)
        info = {"kind": "given", "path": "", "description": f"{len(items_in)} given scenarios"}
        info["scenarios"] = len(items_in)
        labels = sorted({s.modes.predictor for s in items_in if s.modes is not None})
        info.update(predictor=", ".join(labels), predictor_model="given", skipped=None)
    if not items_in:
        raise InputError("scenarios", "is empty")
    keys = [s.key for s in items_in]
    if len(set(keys)) != len(keys):
        dup = next(k for k in keys if keys.count(k) > 1)
        raise InputError("scenarios", f"keys must be unique; {dup!r} appears more than once")
    names = cfg.method_names()
    plan = cfg.ablation_plan(names)
    sched_name = None if scheduler is None else str(getattr(scheduler, "scheduler", scheduler))
    if sched_name is not None and not isinstance(scheduler, str):
        addr = getattr(getattr(scheduler, "scheduler", None), "address", None)
        sched_name = str(addr or "dask client")
    out = Path(output)
    manifest = {
        "version": MANIFEST_VERSION,
        "fingerprint": cfg.fingerprint(),
        "config": cfg.as_dict(),
        "methods": names,
        "descriptions": {n: registry()[n].description for n in names},
        "ablation": plan,
        "scenarios": len(items_in),
        "keys_sha256": _keys_digest(items_in),
        "data": info,
        **environment(workers, sched_name),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    if fresh:
        _clear(out)
    elif (out / "run.json").is_file():
        _check_resume(out, manifest)
        old = read_manifest(out)
        manifest["methods"] = list(dict.fromkeys(old.get("methods", []) + names))
        manifest["descriptions"] = {**old.get("descriptions", {}), **manifest["descriptions"]}
    out.mkdir(parents=True, exist_ok=True)
    (out / "run.json").write_text(json.dumps(manifest, indent=2, default=str))
    if not (out / "case_studies.npz").is_file():
        picked = _case_studies(items_in, cfg)
        if picked:
            save_scenarios(out / "case_studies.npz", picked)

    done_pairs, done_ablation = _done(out)
    ab_limit = len(items_in) if cfg.ablation_limit is None else cfg.ablation_limit
    has_ablation = bool(plan)
    has_joint = any(n.startswith("joint_") for n in names)
    certify = global_indices(len(items_in), cfg.global_limit) if has_joint else set()
    todo: list[tuple[int, Scenario, tuple[str, ...], bool, bool]] = []
    for i, s in enumerate(items_in):
        missing = tuple(n for n in names if (s.key, n) not in done_pairs)
        ablate = has_ablation and i < ab_limit and s.key not in done_ablation
        if missing or ablate:
            glob = i in certify
            todo.append(
                (i, s, missing, ablate, glob and any(m.startswith("joint_") for m in missing))
            )
    skipped = len(items_in) - len(todo)

    writer = _PartWriter(out)
    lost: list[str] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(
            total=len(items_in),
            initial=skipped,
            unit="scenario",
            desc="us-compare",
            file=sys.stderr,
            dynamic_ncols=True,
        )
    tasks = _tasks(todo, cfg, plan)
    if scheduler is not None:
        stream = _dask(tasks, scheduler)
    elif workers > 1 and len(todo) > cfg.chunk_size:
        stream = _pool(tasks, workers)
    else:
        stream = _serial(tasks)
    try:
        for task, result in stream:
            if isinstance(result, BaseException):
                lost.append(f"chunk {task.chunk}: {_message(result)}")
            else:
                writer.write(result)
                if callback is not None:
                    callback(result)
            if bar is not None:
                bar.update(len(task.items))
    finally:
        close = getattr(stream, "close", None)
        if close is not None:
            close()
        if bar is not None:
            bar.close()
    rows, errors = gather(out)
    if lost:
        raise HarnessError(
            f"{len(lost)} chunk(s) lost ({lost[0]}); the rows on disk are kept, run again to resume"
        )
    return RunSummary(
        output=out,
        scenarios=len(items_in),
        skipped=skipped,
        ran=len(todo),
        rows=rows,
        errors=errors,
        elapsed=time.perf_counter() - start,
        workers=workers,
        scheduler=sched_name,
        methods=tuple(names),
    )


#: Results with at most this many rows are sorted by (scenario, method) when gathered.
SORT_LIMIT = 200_000


def gather(output: str | Path) -> tuple[int, int]:
    """Join the parts into ``results.parquet`` and ``ablation.parquet``.

    Parts are streamed one at a time (bounded memory); when the results have at most
    :data:`SORT_LIMIT` rows they are sorted by scenario index and the manifest's method order.

    Returns
    -------
    (rows, errors) : tuple of int
        Result rows, and those with ``status="error"``.
    """
    out = Path(output)
    order = {m: i for i, m in enumerate(read_manifest(out).get("methods", []))}
    rows = errors = 0
    for kind, schema in (("results", RESULT_SCHEMA), ("ablation", ABLATION_SCHEMA)):
        parts = _parts(out, kind)
        target = out / f"{kind}.parquet"
        tmp = target.with_name(target.name + ".tmp")
        total = sum(pq.ParquetFile(p).metadata.num_rows for p in parts)
        if total <= SORT_LIMIT:
            tables = [pq.read_table(p, schema=schema) for p in parts]
            table = pa.concat_tables(tables) if tables else schema.empty_table()
            if kind == "results" and table.num_rows:
                rank = [order.get(m, len(order)) for m in table["method"].to_pylist()]
                table = table.append_column("_rank", pa.array(rank, pa.int64()))
                table = table.sort_by([("index", "ascending"), ("_rank", "ascending")])
                table = table.drop_columns(["_rank"])
            elif table.num_rows:
                table = table.sort_by([("index", "ascending")])
            pq.write_table(table, tmp)
        else:
            with pq.ParquetWriter(tmp, schema) as w:
                for p in sorted(
                    parts, key=lambda q: pq.read_table(q, columns=["index"])["index"][0].as_py()
                ):
                    w.write_table(pq.read_table(p, schema=schema))
        os.replace(tmp, target)
        if kind == "results":
            rows = total
            for p in parts:
                st = pq.read_table(p, columns=["status"])["status"].to_pylist()
                errors += sum(1 for x in st if x == ERROR)
    return rows, errors
