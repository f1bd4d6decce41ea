"""The settings of a run: :class:`RunConfig`, the ablation's :class:`AblationGrid`, their checks.

Here are the settings, what they mean and which of them fix the numbers (the fingerprint), and
the options each method gets from them. Running, timing and storing live in the other modules
of :mod:`compare.harness`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import formulations
from compare.methods import JOINT_PROGRAMS, Method, registry
from compare.methods import handles_turn_radius as backend_handles_turn_radius
from compare.metrics import HORIZONS
from formulations.options import check_smoothness
from us_core import StitchParams
from us_core.errors import InputError
from us_core.validation import (
    check_bool,
    check_integer,
    check_number,
    check_numbers,
    check_positive,
)

__all__ = [
    "AblationGrid",
    "RunConfig",
    "handles_turn_radius",
    "imposes_turn_radius",
    "latency_indices",
    "method_options",
]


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
        object.__setattr__(self, "lambda0", check_numbers("lambda0", self.lambda0, low=0))
        alpha = check_numbers("alpha", self.alpha, low=0, strict=True)
        bad = [i for i, a in enumerate(alpha) if a > 1]
        if bad:  # the wording of StitchParams' own check
            raise InputError("alpha", f"must be in (0, 1], got {alpha[bad[0]]!r}", bad[0])
        object.__setattr__(self, "alpha", alpha)
        weights = check_numbers("smoothness", self.smoothness, low=0)
        for i, w in enumerate(weights):  # the joint program's own limit
            check_smoothness(w, i)
        object.__setattr__(self, "smoothness", weights)
        radii = tuple(self.turn_radius)
        if not radii:
            raise InputError("turn_radius", "must not be empty (None is no limit)")
        object.__setattr__(
            self,
            "turn_radius",
            tuple(
                None if r is None else check_number("turn_radius", r, low=0, strict=True, index=i)
                for i, r in enumerate(radii)
            ),
        )

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return dataclasses.asdict(self)


def _params_dict(p: StitchParams) -> dict[str, Any]:
    d = dataclasses.asdict(p)
    d["decay"] = None if p.decay is None else getattr(p.decay, "__qualname__", repr(p.decay))
    return d


def handles_turn_radius(method: str) -> bool:
    """Whether a joint method's back-end can impose a turn radius (its ``turn_radius`` flag).

    The method's program (:data:`compare.methods.JOINT_PROGRAMS`) names the back-end; False for
    a method that is not a joint one.
    """
    program = JOINT_PROGRAMS.get(method)
    return program is not None and backend_handles_turn_radius(program.backend)


def imposes_turn_radius(method: str) -> bool:
    """Whether a joint method's program has the turn radius (the ``_r`` methods)."""
    program = JOINT_PROGRAMS.get(method)
    return program is not None and program.turn_radius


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
        Turn radius R [m] of the joint methods whose program has one (the ``_r`` methods;
        None: the actor's, 5 m or 10 m).
    goal_choice : {"oracle", "compatibility"}
        The goal path: the oracle (closest to the ground truth, the paper's) or the most
        compatible candidate; scenarios whose choice differs are re-assigned.
    seed : int
        Seed of the built-in suite (recorded; the run itself draws no random numbers).
    repeats, warmup : int
        Timed and untimed calls of each method per scenario in the latency pass.
    latency_budget : float
        Stop repeating once this many seconds of samples are taken [s].
    latency_limit : int
        Scenarios (spread evenly over the set, :func:`latency_indices`) timed in the latency
        pass (:mod:`compare.harness.timing`); 0 turns the pass off.
    latency_fresh : bool
        Time in a freshly started process (True: first calls are cold, and nothing else of the
        run is busy), or in this one after the accuracy pass (False: faster; first calls warm).
    gaps : bool
        Measure the gap of the alternating method to the exact optimum.
    global_limit : int
        Scenarios (spread evenly over the set, :func:`~compare.harness.references.global_indices`)
        on which the ``global`` back-end certifies the joint heuristics; 0 turns it off.
    global_waypoints, global_window, global_time_limit : int, int or None, float
        The certified problem: the first this many waypoints (default 60: the whole prefix),
        this many candidate segments either side of the heuristic's (default None: all
        segments, a global certificate), and the search's time limit [s].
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
    latency_limit: int = 200
    latency_fresh: bool = True
    gaps: bool = True
    global_limit: int = 4
    global_waypoints: int = 60
    global_window: int | None = None
    global_time_limit: float = 5.0
    ablation: AblationGrid | None = field(default_factory=AblationGrid)
    ablation_limit: int | None = None
    chunk_size: int = 4

    def __post_init__(self) -> None:
        h = check_numbers("horizons", self.horizons, low=0, strict=True)
        steps = [round(x / 0.1) for x in h]
        bad = [i for i, (x, s) in enumerate(zip(h, steps, strict=True)) if abs(x - s * 0.1) > 1e-9]
        if bad or max(h) > 6.0 + 1e-9:
            i = bad[0] if bad else h.index(max(h))
            raise InputError("horizons", f"must be multiples of 0.1 s in (0, 6] s, got {h[i]!r}", i)
        object.__setattr__(self, "horizons", h)
        if not isinstance(self.params, StitchParams):
            raise InputError("params", f"must be StitchParams, got {type(self.params).__name__}")
        checked: dict[str, Any] = {
            "seed": check_integer("seed", self.seed, low=0),
            "repeats": check_integer("repeats", self.repeats, low=1),
            "warmup": check_integer("warmup", self.warmup, low=0),
            "latency_budget": check_positive("latency_budget", self.latency_budget),
            "latency_limit": check_integer("latency_limit", self.latency_limit, low=0),
            "latency_fresh": check_bool("latency_fresh", self.latency_fresh),
            "gaps": check_bool("gaps", self.gaps),
            "global_limit": check_integer("global_limit", self.global_limit, low=0),
            "global_waypoints": check_integer("global_waypoints", self.global_waypoints, low=1),
            "global_window": None
            if self.global_window is None
            else check_integer("global_window", self.global_window, low=0),
            "global_time_limit": check_positive("global_time_limit", self.global_time_limit),
            "chunk_size": check_integer("chunk_size", self.chunk_size, low=1),
        }
        if self.smoothness is not None:
            checked["smoothness"] = check_smoothness(self.smoothness)
        if self.turn_radius is not None:
            checked["turn_radius"] = check_positive("turn_radius", self.turn_radius)
        if self.ablation_limit is not None:
            checked["ablation_limit"] = check_integer("ablation_limit", self.ablation_limit, low=1)
        for name, value in checked.items():
            object.__setattr__(self, name, value)
        if self.goal_choice not in ("oracle", "compatibility"):
            raise InputError(
                "goal_choice", f"unknown {self.goal_choice!r}; valid: oracle, compatibility"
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
                program = JOINT_PROGRAMS.get(name)
                if program is not None:
                    installed = [n for n in available if n in JOINT_PROGRAMS]
                    raise InputError(
                        "methods",
                        f"{name}: back-end {program.backend!r} is not installed or not usable "
                        f"here; installed joint methods: {', '.join(installed) or 'none'}",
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
            joints = [m for m in methods if m in JOINT_PROGRAMS]
            # The exact NLP first where it runs: the QP back-ends' convex mode is a restriction.
            capable = sorted(
                (m for m in joints if handles_turn_radius(m)),
                key=lambda m: not formulations.registry.BACKENDS[JOINT_PROGRAMS[m].backend].nlp,
            )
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
            latency_limit=self.latency_limit,
            latency_fresh=self.latency_fresh,
            chunk_size=self.chunk_size,
        )
        return d


def method_options(method: Method, cfg: RunConfig) -> dict[str, Any]:
    """Options of a method under ``cfg``: w_smooth, and R for the programs that have one.

    Without an R the ``_r`` methods use the actor's minimum turn radius; the others have none
    (see :data:`compare.methods.JOINT_PROGRAMS`).
    """
    opts: dict[str, Any] = {}
    if "smoothness" in method.options and cfg.smoothness is not None:
        opts["smoothness"] = cfg.smoothness
    if cfg.turn_radius is not None and imposes_turn_radius(method.name):
        opts["turn_radius"] = cfg.turn_radius
    return opts


def latency_indices(n: int, limit: int) -> list[int]:
    """Indices of the ``limit`` of ``n`` scenarios the latency pass times, spread evenly.

    The first scenario is always one of them; all of them when ``limit >= n``.

    Examples
    --------
    >>> latency_indices(10, 3)
    [0, 3, 6]
    """
    if limit <= 0 or n <= 0:
        return []
    if limit >= n:
        return list(range(n))
    return [i * n // limit for i in range(limit)]
