"""Argoverse 2 loader: motion-forecasting scenarios and sensor logs, read with pyarrow only.

Two layouts are recognised (the ``av2`` package is not needed):

- **Motion forecasting**: a folder holding ``scenario_<id>.parquet`` (columns ``track_id``,
  ``object_type``, ``timestep``, ``position_x``, ``position_y``, ``heading``, ``velocity_x``,
  ``velocity_y``; optionally ``start_timestamp``, ``end_timestamp``, ``num_timestamps`` [ns] to
  check the 10 Hz rate) and ``log_map_archive_<id>.json`` (``lane_segments`` with an explicit
  ``centerline`` and ``successors``). Object types ``vehicle`` and ``bus`` are vehicles; the
  format has no box sizes, so vehicles get 4.5 m × 1.9 m and buses 12 m × 2.5 m.
- **Sensor logs**: a folder holding ``annotations.feather`` (cuboids: ``timestamp_ns``,
  ``track_uuid``, ``category``, ``length_m``, ``width_m``, quaternion ``qw, qx, qy, qz`` and
  ``tx_m, ty_m`` in the ego-vehicle frame), ``city_SE3_egovehicle.feather`` (the ego pose per
  timestamp, same quaternion and translation columns, city frame) and
  ``map/log_map_archive_*.json`` (lane boundaries without centerlines: the centerline is the
  average of the left and right boundaries, each resampled to the same number of points evenly
  spaced in arc length, about one per metre). A cuboid's city position is ``R_pose·t + t_pose``
  and its heading the direction of the x axis of ``R_pose·R_box``. The sweeps are the distinct
  annotation timestamps (10 Hz; a missing sweep breaks a track). The ego vehicle itself is a
  track too (``actor_id="ego"``; its pose is the ego frame's origin, the rear axle; 4.87 m ×
  1.85 m). Categories ``REGULAR_VEHICLE`` (→ ``"vehicle"``), ``LARGE_VEHICLE``, ``BUS``,
  ``SCHOOL_BUS``, ``ARTICULATED_BUS`` (→ ``"bus"``), ``BOX_TRUCK``, ``TRUCK``, ``TRUCK_CAB``
  (→ ``"truck"``) are vehicles; trailers (towed), two-wheelers and everything else are not.

Lanes of type ``VEHICLE`` and ``BUS`` make the lane graph. Windows, skips and goals follow
:mod:`compare.loaders.common`; a scenario's id is ``"<scenario or log id>@<timestep or sweep
index of t = 0>"``.

Example
-------
>>> scenarios, report = load_av2("../shared/data/av2")  # doctest: +SKIP
>>> print(report)  # doctest: +SKIP
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from compare.lanes import BACK_DISTANCE, MAX_CANDIDATES, MAX_DISTANCE, MAX_HEADING
from compare.loaders.common import (
    DT,
    SkipReport,
    Track,
    build_scenarios,
    check_position_units,
    check_time_step,
    check_velocity_units,
    split_runs,
)
from compare.scenario import LaneGraph, Scenario
from us_core.errors import InputError

__all__ = [
    "FORECASTING_COLUMNS",
    "SENSOR_ANNOTATION_COLUMNS",
    "SENSOR_POSE_COLUMNS",
    "load_av2",
    "load_av2_forecasting",
    "load_av2_sensor_log",
    "read_av2_map",
]

FloatArray = NDArray[np.float64]

FORECASTING_COLUMNS = (
    "track_id",
    "object_type",
    "timestep",
    "position_x",
    "position_y",
    "heading",
    "velocity_x",
    "velocity_y",
)
SENSOR_ANNOTATION_COLUMNS = (
    "timestamp_ns",
    "track_uuid",
    "category",
    "length_m",
    "width_m",
    "qw",
    "qx",
    "qy",
    "qz",
    "tx_m",
    "ty_m",
)
SENSOR_POSE_COLUMNS = ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m")

_FORECASTING_TYPES = {"vehicle": ("vehicle", 4.5, 1.9), "bus": ("bus", 12.0, 2.5)}
_SENSOR_TYPES = {
    "REGULAR_VEHICLE": "vehicle",
    "LARGE_VEHICLE": "large_vehicle",
    "BUS": "bus",
    "SCHOOL_BUS": "bus",
    "ARTICULATED_BUS": "bus",
    "BOX_TRUCK": "truck",
    "TRUCK": "truck",
    "TRUCK_CAB": "truck",
}
_EGO_SIZE = (4.87, 1.85)
_LANE_TYPES = ("VEHICLE", "BUS")
_RESAMPLE = 1.0  # [m] spacing of the boundary resampling
#: Lane markings a vehicle may cross to the neighbouring lane (the mixed ones from one side;
#: which side is not recorded, so both count). ``NONE`` counts outside intersections.
CROSSABLE_MARKS = frozenset(
    {
        "DASHED_WHITE",
        "DASHED_YELLOW",
        "DOUBLE_DASH_WHITE",
        "DOUBLE_DASH_YELLOW",
        "DASH_SOLID_WHITE",
        "DASH_SOLID_YELLOW",
        "SOLID_DASH_WHITE",
        "SOLID_DASH_YELLOW",
    }
)


# --------------------------------------------------------------------------------------------
# Reading helpers
# --------------------------------------------------------------------------------------------


def _read_table(path: Path, required: Sequence[str], kind: str) -> dict[str, NDArray[Any]]:
    import pyarrow as pa

    try:
        if kind == "parquet":
            import pyarrow.parquet as pq

            table = pq.read_table(path)
        else:
            import pyarrow.feather as pf

            table = pf.read_table(path)
    except (OSError, pa.ArrowException) as e:
        raise InputError(str(path), f"cannot be read as {kind}: {e}") from e
    missing = [c for c in required if c not in table.column_names]
    if missing:
        raise InputError(
            str(path),
            f"missing column(s) {', '.join(map(repr, missing))}; required: {', '.join(required)}",
        )
    if table.num_rows == 0:
        raise InputError(str(path), "has no rows (empty tracks)")
    out: dict[str, NDArray[Any]] = {}
    for c in table.column_names:
        col = table.column(c)
        if col.null_count:
            if c in required:
                raise InputError(str(path), f"column {c!r} has {col.null_count} missing value(s)")
            continue
        out[c] = col.to_numpy(zero_copy_only=False)
    return out


def _numeric(path: Path, d: dict[str, NDArray[Any]], name: str) -> FloatArray:
    try:
        a = np.asarray(d[name], dtype=float)
    except (TypeError, ValueError) as e:
        raise InputError(str(path), f"column {name!r} is not numeric") from e
    if not np.isfinite(a).all():
        row = int(np.flatnonzero(~np.isfinite(a))[0])
        raise InputError(str(path), f"column {name!r} has NaN or inf (row {row})")
    return a


def _check_heading_units(path: Path, name: str, heading: FloatArray) -> None:
    if np.abs(heading).max() > 2 * math.pi + 1e-6:
        raise InputError(
            str(path),
            f"column {name!r} has values up to {np.abs(heading).max():.4g}; headings must be "
            "radians in [-2π, 2π] (degrees?)",
        )


def _rotations(qw: FloatArray, qx: FloatArray, qy: FloatArray, qz: FloatArray) -> FloatArray:
    """Rotation matrices (N, 3, 3) of unit quaternions (normalised here)."""
    q = np.stack([qw, qx, qy, qz], axis=1)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def _resample_n(line: FloatArray, n: int) -> FloatArray:
    arcs = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(line, axis=0).T))))
    if arcs[-1] <= 0:
        return np.repeat(line[:1], n, axis=0)
    s = np.linspace(0.0, arcs[-1], n)
    return np.column_stack([np.interp(s, arcs, line[:, 0]), np.interp(s, arcs, line[:, 1])])


def _polyline_field(path: Path, lane: str, seg: dict[str, Any], name: str) -> FloatArray:
    if name not in seg:
        raise InputError(str(path), f"lane_segments[{lane}]: missing field {name!r}")
    try:
        pts = np.array([[p["x"], p["y"]] for p in seg[name]], dtype=float)
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(
            str(path), f"lane_segments[{lane}].{name}: must be a list of {{x, y}} points"
        ) from e
    if pts.ndim != 2 or len(pts) < 2 or not np.isfinite(pts).all():
        raise InputError(
            str(path), f"lane_segments[{lane}].{name}: needs at least two finite points"
        )
    return pts


def read_av2_map(path: str | Path, *, lane_types: Sequence[str] = _LANE_TYPES) -> LaneGraph:
    """Read an Argoverse 2 ``log_map_archive_*.json`` into a :class:`LaneGraph`.

    Centerlines are the explicit ``centerline`` where present, else the average of the left and
    right boundaries resampled to ``max(2, ⌈longer boundary / 1 m⌉ + 1)`` points each.
    Successors outside ``lane_types`` are dropped. A lane change to the ``left_neighbor_id``
    (``right_neighbor_id``) is allowed when the left (right) marking is one of
    :data:`CROSSABLE_MARKS`, or ``NONE`` outside an intersection.

    Raises
    ------
    InputError
        Unreadable JSON, no ``lane_segments``, a segment without boundaries, or no lane of the
        wanted types; the message names the file and the field.
    """
    path = Path(path)
    try:
        with path.open() as f:
            data = json.load(f)
    except (OSError, ValueError) as e:
        raise InputError(str(path), f"cannot be read as JSON: {e}") from e
    if not isinstance(data, dict) or not isinstance(data.get("lane_segments"), dict | list):
        raise InputError(str(path), "missing field 'lane_segments' (an Argoverse 2 map has one)")
    segs = data["lane_segments"]
    items = list(segs.values()) if isinstance(segs, dict) else list(segs)
    centerlines: dict[str, FloatArray] = {}
    successors: dict[str, list[str]] = {}
    changes: dict[str, list[str]] = {}
    for seg in items:
        if not isinstance(seg, dict) or "id" not in seg:
            raise InputError(str(path), "lane_segments: every segment needs an 'id'")
        lane = str(seg["id"])
        if str(seg.get("lane_type", "VEHICLE")) not in lane_types:
            continue
        if seg.get("centerline"):
            line = _polyline_field(path, lane, seg, "centerline")
        else:
            left = _polyline_field(path, lane, seg, "left_lane_boundary")
            right = _polyline_field(path, lane, seg, "right_lane_boundary")
            longest = max(float(np.hypot(*np.diff(b, axis=0).T).sum()) for b in (left, right))
            n = max(2, math.ceil(longest / _RESAMPLE) + 1)
            line = 0.5 * (_resample_n(left, n) + _resample_n(right, n))
        centerlines[lane] = line
        successors[lane] = [str(s) for s in seg.get("successors") or ()]
        for side in ("left", "right"):
            near = seg.get(f"{side}_neighbor_id")
            mark = str(seg.get(f"{side}_lane_mark_type") or "NONE")
            open_mark = mark == "NONE" and not seg.get("is_intersection")
            if near is not None and (mark in CROSSABLE_MARKS or open_mark):
                changes.setdefault(lane, []).append(str(near))
    if not centerlines:
        raise InputError(
            str(path), f"field 'lane_segments' has no lane of type {', '.join(lane_types)}"
        )
    successors = {k: [s for s in v if s in centerlines] for k, v in successors.items()}
    changes = {k: [s for s in v if s in centerlines] for k, v in changes.items()}
    return LaneGraph(centerlines, successors, {k: v for k, v in changes.items() if v})


def _one(folder: Path, pattern: str, what: str) -> Path:
    found = sorted(folder.glob(pattern))
    if not found:
        raise InputError(str(folder), f"no {what} ({pattern}) in this folder")
    return found[0]


# --------------------------------------------------------------------------------------------
# Motion forecasting
# --------------------------------------------------------------------------------------------


def _forecasting_tracks(path: Path) -> tuple[str, list[Track]]:
    d = _read_table(path, FORECASTING_COLUMNS, "parquet")
    x = _numeric(path, d, "position_x")
    y = _numeric(path, d, "position_y")
    heading = _numeric(path, d, "heading")
    vx = _numeric(path, d, "velocity_x")
    vy = _numeric(path, d, "velocity_y")
    step = _numeric(path, d, "timestep")
    if {"start_timestamp", "end_timestamp", "num_timestamps"} <= d.keys():
        n = float(d["num_timestamps"][0])
        if n > 1:
            span = float(d["end_timestamp"][0]) - float(d["start_timestamp"][0])
            check_time_step(path, "start_timestamp/end_timestamp", np.array([span / (n - 1) / 1e9]))
    _check_heading_units(path, "heading", heading)
    ids = np.asarray(d["track_id"]).astype(str)
    types = np.asarray(d["object_type"]).astype(str)
    codes, inv = np.unique(ids, return_inverse=True)
    order = np.lexsort((step, inv))
    times = step[order] * DT
    runs = split_runs(inv[order], times)
    xy = np.column_stack([x, y])[order]
    vel = np.column_stack([vx, vy])[order]
    check_position_units(path, "position_x/position_y", xy, runs)
    check_velocity_units(path, "velocity_x/velocity_y", xy, vel, runs)
    scenario = (
        str(d["scenario_id"][0]) if "scenario_id" in d else path.stem.removeprefix("scenario_")
    )
    tracks = []
    for r in runs:
        rows = order[r]
        kind = types[rows[0]]
        norm, length, width = _FORECASTING_TYPES.get(kind, (kind, 4.5, 1.9))
        tracks.append(
            Track(
                actor_id=str(ids[rows[0]]),
                type=norm,
                is_vehicle=kind in _FORECASTING_TYPES,
                frames=step[rows].astype(np.int64),
                xy=xy[r],
                heading=heading[rows],
                velocity=vel[r],
                length=length,
                width=width,
            )
        )
    return scenario, tracks


def load_av2_forecasting(
    folder: str | Path, *, report: SkipReport | None = None, **options: Any
) -> tuple[list[Scenario], SkipReport]:
    """Load one motion-forecasting scenario folder (``options`` as :func:`load_av2`)."""
    folder = Path(folder)
    report = SkipReport() if report is None else report
    parquet = _one(folder, "scenario_*.parquet", "scenario parquet")
    lane_types = options.pop("lane_types", _LANE_TYPES)
    lanes = read_av2_map(_one(folder, "log_map_archive_*.json", "map"), lane_types=lane_types)
    scenario, tracks = _forecasting_tracks(parquet)
    scenarios = build_scenarios(
        tracks,
        lanes,
        source="av2",
        scenario_prefix=scenario,
        origin=str(parquet),
        report=report,
        **options,
    )
    return scenarios, report


# --------------------------------------------------------------------------------------------
# Sensor logs
# --------------------------------------------------------------------------------------------


def _sensor_tracks(folder: Path, include_ego: bool) -> list[Track]:
    ann_path = folder / "annotations.feather"
    pose_path = folder / "city_SE3_egovehicle.feather"
    if not pose_path.is_file():
        raise InputError(str(folder), "no city_SE3_egovehicle.feather (ego poses) in this log")
    a = _read_table(ann_path, SENSOR_ANNOTATION_COLUMNS, "feather")
    p = _read_table(pose_path, SENSOR_POSE_COLUMNS, "feather")
    ts = np.asarray(a["timestamp_ns"], dtype=np.int64)
    sweeps, sweep_of = np.unique(ts, return_inverse=True)
    sweep_t = (sweeps - sweeps[0]) * 1e-9
    check_time_step(ann_path, "timestamp_ns", np.diff(sweep_t))
    pose_ts = np.asarray(p["timestamp_ns"], dtype=np.int64)
    porder = np.argsort(pose_ts, kind="stable")
    k = np.clip(np.searchsorted(pose_ts[porder], sweeps), 0, len(pose_ts) - 1)
    hit = pose_ts[porder][k] == sweeps
    if not hit.all():
        missing = int(sweeps[np.flatnonzero(~hit)[0]])
        raise InputError(
            str(pose_path), f"field 'timestamp_ns': no ego pose for annotation sweep {missing}"
        )
    prow = porder[k]  # pose row of each sweep
    r_pose = _rotations(*(_numeric(pose_path, p, c)[prow] for c in ("qw", "qx", "qy", "qz")))
    t_pose = np.column_stack([_numeric(pose_path, p, c)[prow] for c in ("tx_m", "ty_m")])
    tz = _numeric(pose_path, p, "tz_m")[prow] if "tz_m" in p else np.zeros(len(sweeps))
    t_pose3 = np.column_stack([t_pose, tz])
    r_box = _rotations(*(_numeric(ann_path, a, c) for c in ("qw", "qx", "qy", "qz")))
    t_box = np.column_stack(
        [
            _numeric(ann_path, a, "tx_m"),
            _numeric(ann_path, a, "ty_m"),
            _numeric(ann_path, a, "tz_m") if "tz_m" in a else np.zeros(len(ts)),
        ]
    )
    rp = r_pose[sweep_of]
    city = np.einsum("nij,nj->ni", rp, t_box) + t_pose3[sweep_of]
    r_city = np.einsum("nij,njk->nik", rp, r_box)
    heading = np.arctan2(r_city[:, 1, 0], r_city[:, 0, 0])
    length = _numeric(ann_path, a, "length_m")
    width = _numeric(ann_path, a, "width_m")
    uuid = np.asarray(a["track_uuid"]).astype(str)
    cats = np.asarray(a["category"]).astype(str)
    _, inv = np.unique(uuid, return_inverse=True)
    order = np.lexsort((sweep_of, inv))
    runs = split_runs(inv[order], sweep_t[sweep_of[order]])
    xy = city[order, :2]
    vehicle_runs = [r for r in runs if cats[order[r[0]]] in _SENSOR_TYPES]
    check_position_units(ann_path, "tx_m/ty_m", xy, vehicle_runs)
    tracks = []
    if include_ego:
        ego_heading = np.arctan2(r_pose[:, 1, 0], r_pose[:, 0, 0])
        for r in split_runs(np.zeros(len(sweeps)), sweep_t):
            tracks.append(
                Track(
                    actor_id="ego",
                    type="vehicle",
                    is_vehicle=True,
                    frames=r.astype(np.int64),
                    xy=t_pose[r],
                    heading=ego_heading[r],
                    length=_EGO_SIZE[0],
                    width=_EGO_SIZE[1],
                )
            )
    for r in runs:
        rows = order[r]
        cat = cats[rows[0]]
        tracks.append(
            Track(
                actor_id=str(uuid[rows[0]]),
                type=_SENSOR_TYPES.get(cat, cat.lower()),
                is_vehicle=cat in _SENSOR_TYPES,
                frames=sweep_of[rows].astype(np.int64),
                xy=xy[r],
                heading=heading[rows],
                length=float(np.median(length[rows])),
                width=float(np.median(width[rows])),
            )
        )
    return tracks


def load_av2_sensor_log(
    folder: str | Path,
    *,
    report: SkipReport | None = None,
    include_ego: bool = True,
    **options: Any,
) -> tuple[list[Scenario], SkipReport]:
    """Load one sensor log folder (``options`` as :func:`load_av2`)."""
    folder = Path(folder)
    report = SkipReport() if report is None else report
    if not (folder / "annotations.feather").is_file():
        raise InputError(str(folder), "no annotations.feather in this log")
    lane_types = options.pop("lane_types", _LANE_TYPES)
    lanes = read_av2_map(
        _one(folder / "map", "log_map_archive_*.json", "map"), lane_types=lane_types
    )
    tracks = _sensor_tracks(folder, include_ego)
    scenarios = build_scenarios(
        tracks,
        lanes,
        source="av2",
        scenario_prefix=folder.name,
        origin=str(folder),
        report=report,
        **options,
    )
    return scenarios, report


# --------------------------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------------------------


def _layout(folder: Path) -> str | None:
    if any(folder.glob("scenario_*.parquet")):
        return "forecasting"
    if (folder / "annotations.feather").is_file():
        return "sensor"
    return None


def load_av2(
    path: str | Path,
    *,
    window_stride: int = 10,
    min_travel: float = 10.0,
    include_ego: bool = True,
    lane_types: Sequence[str] = _LANE_TYPES,
    lane_radius: float | None = 150.0,
    max_distance: float = MAX_DISTANCE,
    max_heading: float = MAX_HEADING,
    max_candidates: int = MAX_CANDIDATES,
    back_distance: float = BACK_DISTANCE,
) -> tuple[list[Scenario], SkipReport]:
    """Load Argoverse 2 scenarios from one scenario or log folder, or a folder of many.

    Parameters
    ----------
    path : path-like
        A motion-forecasting scenario folder (``scenario_*.parquet``), a sensor log folder
        (``annotations.feather``), a file in one of them, or any folder containing such folders
        (searched recursively, in sorted order).
    window_stride : int
        Samples between consecutive windows of one track (10 = one window per second).
    min_travel : float
        A window is kept when the actor travels at least this far in its 8 s [m].
    include_ego : bool
        Make the ego vehicle of a sensor log a track too.
    lane_types : sequence of str
        Lane types of the lane graph.
    lane_radius : float or None
        Lanes kept with each scenario [m] around the actor (None: the whole map).
    max_distance, max_heading, max_candidates, back_distance
        Gates of :func:`compare.lanes.candidate_goal_paths`.

    Returns
    -------
    scenarios : list of Scenario
    report : SkipReport

    Raises
    ------
    InputError
        No Argoverse 2 data at ``path``, or a bad file (named, with the field).
    """
    path = Path(path)
    if not path.exists():
        raise InputError("path", f"{path} does not exist")
    root = path.parent if path.is_file() else path
    layout = _layout(root)
    if layout is None:
        folders = sorted(
            {q.parent for q in root.rglob("scenario_*.parquet")}
            | {q.parent for q in root.rglob("annotations.feather")}
        )
        if not folders:
            raise InputError(
                str(path),
                "no Argoverse 2 data: neither a scenario_*.parquet (motion forecasting) nor an "
                "annotations.feather (sensor log) was found",
            )
    else:
        folders = [root]
    options = {
        "stride": window_stride,
        "min_travel": min_travel,
        "lane_radius": lane_radius,
        "max_distance": max_distance,
        "max_heading": max_heading,
        "max_candidates": max_candidates,
        "back_distance": back_distance,
        "lane_types": lane_types,
    }
    report = SkipReport()
    scenarios: list[Scenario] = []
    for folder in folders:
        if _layout(folder) == "forecasting":
            found, _ = load_av2_forecasting(folder, report=report, **options)
        else:
            found, _ = load_av2_sensor_log(
                folder, report=report, include_ego=include_ego, **options
            )
        scenarios.extend(found)
    return scenarios, report
