"""A scenario: one actor at one moment, with everything the evaluation needs (CONTRACT §4).

A :class:`Scenario` holds the actor's past states at 10 Hz (the last one is the current state at
t = 0), its ground-truth future, the lane graph around it, its candidate goal paths with the one
chosen, and its short-term uncertainty-aware trajectory as one or more modes of Gaussians.

File format (``.npz``, :func:`save_scenarios` / :func:`load_scenarios`): one archive holds many
scenarios; every array of scenario ``i`` is stored under the key ``"{i}/{name}"`` and the
scalars and strings under ``"{i}/meta"`` as a JSON string. Lanes are stored as one concatenated
``(P, 2)`` array of centerline points with ``(L+1,)`` offsets, the lane ids as a string array,
successors and the permitted lane changes as ``(E, 2)`` index pairs; candidate goal paths
likewise as points plus offsets.
Loading rebuilds exactly the saved arrays, so a run can be repeated bit for bit.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from us_core import GaussianTrajectory, GoalPath
from us_core.errors import InputError

__all__ = [
    "ActorHistory",
    "LaneGraph",
    "Modes",
    "Scenario",
    "load_scenarios",
    "save_scenarios",
]

FloatArray = NDArray[np.float64]
FORMAT_VERSION = 1


@dataclass(frozen=True, eq=False)
class ActorHistory:
    """Past states at ``dt`` spacing, oldest first; the last row is the state at t = 0.

    Attributes are arrays of shape (N,) except ``xy`` (N, 2): position [m], heading [rad],
    speed [m/s], acceleration [m/s²], yaw rate [rad/s]; plus the footprint ``length`` and
    ``width`` [m] and the actor ``type`` (e.g. ``"vehicle"``, ``"bus"``, ``"truck"``).
    """

    xy: FloatArray
    heading: FloatArray
    speed: FloatArray
    acceleration: FloatArray
    yaw_rate: FloatArray
    length: float = 4.5
    width: float = 1.9
    type: str = "vehicle"

    def __post_init__(self) -> None:
        xy = np.asarray(self.xy, dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] < 2:
            raise InputError("history.xy", f"must have shape (N, 2) with N >= 2, got {xy.shape}")
        n = xy.shape[0]
        object.__setattr__(self, "xy", xy)
        for name in ("heading", "speed", "acceleration", "yaw_rate"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (n,):
                raise InputError(f"history.{name}", f"must have shape ({n},), got {a.shape}")
            object.__setattr__(self, name, a)
        for name in ("xy", "heading", "speed", "acceleration", "yaw_rate"):
            if not np.isfinite(getattr(self, name)).all():
                raise InputError(f"history.{name}", "contains NaN or inf")

    @property
    def is_large(self) -> bool:
        """Large vehicles (bus, truck) get the 10 m minimum turn radius of pure pursuit."""
        large = {"bus", "truck", "large_vehicle", "trailer"}
        return self.type.lower() in large or self.length > 7.5


@dataclass(frozen=True, eq=False)
class LaneGraph:
    """Lane centerlines (polylines [m]) and their successors, keyed by lane id (a string).

    ``lane_changes`` maps a lane to the lanes beside it that the map allows changing to (AV2's
    neighbours across a dashed or missing marking, lanelet2's left and right relations).
    """

    centerlines: Mapping[str, FloatArray]
    successors: Mapping[str, Sequence[str]] = field(default_factory=dict)
    lane_changes: Mapping[str, Sequence[str]] = field(default_factory=dict)

    def lane_ids(self) -> list[str]:
        """Lane ids in a stable order."""
        return list(self.centerlines)


@dataclass(frozen=True, eq=False)
class Modes:
    """The short-term trajectory: M modes of H Gaussians, with probabilities summing to 1."""

    means: FloatArray  # (M, H, 2)
    covariances: FloatArray  # (M, H, 2, 2)
    probabilities: FloatArray  # (M,)
    dt: float = 0.1
    predictor: str = "learned"

    def __post_init__(self) -> None:
        means = np.asarray(self.means, dtype=float)
        cov = np.asarray(self.covariances, dtype=float)
        prob = np.asarray(self.probabilities, dtype=float)
        if means.ndim != 3 or means.shape[2] != 2:
            raise InputError("modes.means", f"must have shape (M, H, 2), got {means.shape}")
        if cov.shape != means.shape + (2,):
            raise InputError(
                "modes.covariances", f"must have shape {means.shape + (2,)}, got {cov.shape}"
            )
        if prob.shape != (means.shape[0],) or (prob < 0).any() or not np.isfinite(prob).all():
            raise InputError("modes.probabilities", f"must be ({means.shape[0]},) and >= 0")
        object.__setattr__(self, "means", means)
        object.__setattr__(self, "covariances", cov)
        object.__setattr__(self, "probabilities", prob)

    def trajectory(self, mode: int) -> GaussianTrajectory:
        """Mode ``mode`` as a validated :class:`~us_core.GaussianTrajectory`."""
        return GaussianTrajectory(self.means[mode], self.covariances[mode], dt=self.dt)

    @property
    def count(self) -> int:
        """Number of modes M."""
        return int(self.means.shape[0])


@dataclass(frozen=True, eq=False)
class Scenario:
    """One actor at one moment.

    Attributes
    ----------
    scenario_id, actor_id : str
        Where it comes from (unique together within a scenario set).
    source : str
        ``"synthetic"``, ``"av2"``, ``"interaction"`` or ``"file"``.
    history : ActorHistory
        Past states at 10 Hz, at least 2 s; the last one is t = 0.
    future : ndarray, shape (F, 2)
        Ground-truth positions at t = dt, 2·dt, … (F = 60 for 6 s).
    lanes : LaneGraph
        The lane graph around the actor.
    candidates : list of ndarray
        Candidate goal paths (polylines), from the lane graph.
    goal_index : int
        The chosen candidate.
    goal_choice : str
        How it was chosen: ``"oracle"`` (closest to the ground truth, the paper's) or
        ``"compatibility"`` (most compatible with the short-term trajectory).
    modes : Modes or None
        The short-term trajectory; None until a predictor has run.
    maneuver : str
        Maneuver class of the ground truth (left, right, u-turn, straight, lane-change), or "".
    """

    scenario_id: str
    actor_id: str
    source: str
    history: ActorHistory
    future: FloatArray
    lanes: LaneGraph
    candidates: list[FloatArray]
    goal_index: int = 0
    goal_choice: str = "oracle"
    modes: Modes | None = None
    maneuver: str = ""
    dt: float = 0.1

    @property
    def key(self) -> str:
        """``"{scenario_id}/{actor_id}"``, unique within a set."""
        return f"{self.scenario_id}/{self.actor_id}"

    @property
    def goal(self) -> GoalPath:
        """The chosen goal path."""
        return GoalPath(self.candidates[self.goal_index])

    @property
    def position(self) -> FloatArray:
        """Position at t = 0 [m]."""
        return self.history.xy[-1]

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed."""
        from dataclasses import replace

        return replace(self, **changes)


def _pack_polylines(lines: Sequence[FloatArray]) -> tuple[FloatArray, NDArray[np.int64]]:
    offsets = np.zeros(len(lines) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(line) for line in lines])
    points = np.concatenate([np.asarray(x, float) for x in lines]) if lines else np.zeros((0, 2))
    return points, offsets


def _unpack_polylines(points: FloatArray, offsets: NDArray[np.int64]) -> list[FloatArray]:
    return [points[offsets[i] : offsets[i + 1]] for i in range(len(offsets) - 1)]


def save_scenarios(path: str | Path, scenarios: Iterable[Scenario]) -> Path:
    """Write scenarios to one ``.npz`` archive (format in the module docstring)."""
    path = Path(path)
    arrays: dict[str, Any] = {"format_version": np.array(FORMAT_VERSION)}
    n = 0
    for i, s in enumerate(scenarios):
        n += 1
        p = f"{i}/"
        h = s.history
        meta = {
            "scenario_id": s.scenario_id,
            "actor_id": s.actor_id,
            "source": s.source,
            "goal_index": int(s.goal_index),
            "goal_choice": s.goal_choice,
            "maneuver": s.maneuver,
            "dt": float(s.dt),
            "length": float(h.length),
            "width": float(h.width),
            "type": h.type,
            "predictor": None if s.modes is None else s.modes.predictor,
        }
        arrays[p + "meta"] = np.array(json.dumps(meta))
        for name in ("xy", "heading", "speed", "acceleration", "yaw_rate"):
            arrays[p + "history_" + name] = getattr(h, name)
        arrays[p + "future"] = np.asarray(s.future, float)
        ids = s.lanes.lane_ids()
        index = {lane: j for j, lane in enumerate(ids)}
        arrays[p + "lane_ids"] = np.array(ids, dtype=str)
        pts, off = _pack_polylines([s.lanes.centerlines[lane] for lane in ids])
        arrays[p + "lane_points"], arrays[p + "lane_offsets"] = pts, off
        edges = [
            (index[a], index[b])
            for a, succ in s.lanes.successors.items()
            for b in succ
            if a in index and b in index
        ]
        arrays[p + "lane_successors"] = np.array(edges, dtype=np.int64).reshape(-1, 2)
        changes = [
            (index[a], index[b])
            for a, near in s.lanes.lane_changes.items()
            for b in near
            if a in index and b in index
        ]
        arrays[p + "lane_changes"] = np.array(changes, dtype=np.int64).reshape(-1, 2)
        pts, off = _pack_polylines(s.candidates)
        arrays[p + "candidate_points"], arrays[p + "candidate_offsets"] = pts, off
        if s.modes is not None:
            arrays[p + "modes_means"] = s.modes.means
            arrays[p + "modes_covariances"] = s.modes.covariances
            arrays[p + "modes_probabilities"] = s.modes.probabilities
    arrays["count"] = np.array(n)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return path


def load_scenarios(path: str | Path) -> list[Scenario]:
    """Read scenarios written by :func:`save_scenarios`."""
    path = Path(path)
    if not path.is_file():
        raise InputError("path", f"no scenario file at {path}")
    with np.load(path, allow_pickle=False) as z:
        if "count" not in z or "format_version" not in z:
            raise InputError("path", f"{path} is not a scenario archive (no count/format_version)")
        if int(z["format_version"]) != FORMAT_VERSION:
            version = int(z["format_version"])
            raise InputError("path", f"{path}: unsupported format_version {version}")
        out = []
        for i in range(int(z["count"])):
            p = f"{i}/"
            meta = json.loads(str(z[p + "meta"]))
            history = ActorHistory(
                xy=z[p + "history_xy"],
                heading=z[p + "history_heading"],
                speed=z[p + "history_speed"],
                acceleration=z[p + "history_acceleration"],
                yaw_rate=z[p + "history_yaw_rate"],
                length=meta["length"],
                width=meta["width"],
                type=meta["type"],
            )
            ids = [str(x) for x in z[p + "lane_ids"]]
            lines = _unpack_polylines(z[p + "lane_points"], z[p + "lane_offsets"])
            successors: dict[str, list[str]] = {lane: [] for lane in ids}
            for a, b in z[p + "lane_successors"]:
                successors[ids[a]].append(ids[b])
            changes: dict[str, list[str]] = {}
            if p + "lane_changes" in z:  # archives written before lane changes have none
                for a, b in z[p + "lane_changes"]:
                    changes.setdefault(ids[a], []).append(ids[b])
            modes = None
            if p + "modes_means" in z:
                modes = Modes(
                    z[p + "modes_means"],
                    z[p + "modes_covariances"],
                    z[p + "modes_probabilities"],
                    dt=meta["dt"],
                    predictor=meta["predictor"] or "learned",
                )
            out.append(
                Scenario(
                    scenario_id=meta["scenario_id"],
                    actor_id=meta["actor_id"],
                    source=meta["source"],
                    history=history,
                    future=z[p + "future"],
                    lanes=LaneGraph(dict(zip(ids, lines, strict=True)), successors, changes),
                    candidates=_unpack_polylines(
                        z[p + "candidate_points"], z[p + "candidate_offsets"]
                    ),
                    goal_index=meta["goal_index"],
                    goal_choice=meta["goal_choice"],
                    modes=modes,
                    maneuver=meta["maneuver"],
                    dt=meta["dt"],
                )
            )
    return out
