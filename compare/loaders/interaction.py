"""INTERACTION-format loader: track CSVs and lanelet2 OSM maps.

**Tracks** (``vehicle_tracks_*.csv``, or the prediction release's ``*_train.csv`` / ``*_val.csv``
with an extra ``case_id``): columns ``track_id``, ``frame_id``, ``timestamp_ms``,
``agent_type``, ``x``, ``y`` [m], ``vx``, ``vy`` [m/s], ``psi_rad`` [rad], ``length``,
``width`` [m], one row per actor and 100 ms frame. Agent types ``car`` (→ ``"vehicle"``),
``truck`` and ``bus`` are vehicles; anything else is skipped as not a vehicle. Pedestrian files
(``pedestrian_tracks_*.csv``, without heading or size) are not read.

**Maps** (lanelet2 OSM, latitude/longitude around the origin (0, 0)): loaded with
``lanelet2.io.load(path, lanelet2.projection.UtmProjector(lanelet2.io.Origin(0, 0)))``; every
lanelet a vehicle may drive (``traffic_rules.canPass`` under the German vehicle rules) is a lane,
in each direction it may be driven (``"<id>"`` along the lanelet, ``"<id>:inv"`` against it, for
two-way lanelets), with its ``centerline``; successors come from
``RoutingGraph(map, rules).following(lanelet)``, and the permitted lane changes from its
``left(lanelet)`` and ``right(lanelet)`` (lanelets merely adjacent across a solid line are not).

**Layouts**: the dataset root (``maps/<scene>.osm`` and
``recorded_trackfiles/<scene>/vehicle_tracks_*.csv``), a root with ``maps/`` and the prediction
release's ``train/``/``val/`` CSVs (``<scene>_train.csv`` → ``maps/<scene>.osm``), one scene
folder, or one CSV — with ``map_path`` or a map found by those rules. A scenario's id is
``"<scene>:<file stem>[:<case>]@<frame_id of t = 0>"``.

Example
-------
>>> scenarios, report = load_interaction("../shared/data/interaction_format")  # doctest: +SKIP
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from compare.lanes import BACK_DISTANCE, MAX_CANDIDATES, MAX_DISTANCE, MAX_HEADING
from compare.loaders.common import (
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

__all__ = ["TRACK_COLUMNS", "load_interaction", "read_lanelet2_map", "read_tracks"]

FloatArray = NDArray[np.float64]

TRACK_COLUMNS = (
    "track_id",
    "frame_id",
    "timestamp_ms",
    "agent_type",
    "x",
    "y",
    "vx",
    "vy",
    "psi_rad",
    "length",
    "width",
)
_VEHICLES = {"car": "vehicle", "truck": "truck", "bus": "bus"}
_SPLIT_SUFFIXES = ("_train", "_val", "_test", "_obs")


def read_lanelet2_map(path: str | Path, *, origin: tuple[float, float] = (0.0, 0.0)) -> LaneGraph:
    """Read a lanelet2 OSM map into a :class:`LaneGraph` (rules in the module docstring).

    Raises
    ------
    InputError
        The file is missing or not a lanelet2 map, or has no lanelet a vehicle may drive.
    """
    try:
        import lanelet2
        from lanelet2.projection import UtmProjector
    except ImportError as e:  # pragma: no cover - lanelet2 is a dependency of compare
        raise ImportError("reading INTERACTION maps needs the lanelet2 package") from e
    path = Path(path)
    if not path.is_file():
        raise InputError(str(path), "no such lanelet2 map file")
    try:
        lmap = lanelet2.io.load(str(path), UtmProjector(lanelet2.io.Origin(*origin)))
    except RuntimeError as e:
        raise InputError(str(path), f"cannot be read as a lanelet2 OSM map: {e}") from e
    rules = lanelet2.traffic_rules.create(
        lanelet2.traffic_rules.Locations.Germany, lanelet2.traffic_rules.Participants.Vehicle
    )
    graph = lanelet2.routing.RoutingGraph(lmap, rules)

    def name(ll: Any) -> str:
        return f"{ll.id}:inv" if ll.inverted() else str(ll.id)

    centerlines: dict[str, FloatArray] = {}
    successors: dict[str, list[str]] = {}
    changes: dict[str, list[str]] = {}
    for base in lmap.laneletLayer:
        for ll in (base, base.invert()):
            if not rules.canPass(ll):
                continue
            line = np.array([(p.x, p.y) for p in ll.centerline], dtype=float)
            if line.shape[0] < 2 or not np.isfinite(line).all():
                raise InputError(str(path), f"lanelet {base.id}: its centerline has < 2 points")
            centerlines[name(ll)] = line
            successors[name(ll)] = [name(f) for f in graph.following(ll)]
            # The lane changes the traffic rules allow (not merely adjacent lanelets).
            near = [graph.left(ll), graph.right(ll)]
            changes[name(ll)] = [name(n) for n in near if n is not None]
    if not centerlines:
        raise InputError(
            str(path), "has no lanelet a vehicle may drive (no relation with type=lanelet)"
        )
    successors = {k: [s for s in v if s in centerlines] for k, v in successors.items()}
    changes = {k: [s for s in v if s in centerlines] for k, v in changes.items()}
    return LaneGraph(centerlines, successors, {k: v for k, v in changes.items() if v})


def _column(path: Path, table: Any, name: str, numeric: bool = True) -> NDArray[Any]:
    col = table.column(name)
    if col.null_count:
        raise InputError(str(path), f"column {name!r} has {col.null_count} empty value(s)")
    a = col.to_numpy(zero_copy_only=False)
    if not numeric:
        return np.asarray(a).astype(str)
    try:
        out = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as e:
        raise InputError(str(path), f"column {name!r} is not numeric") from e
    if not np.isfinite(out).all():
        row = int(np.flatnonzero(~np.isfinite(out))[0])
        raise InputError(str(path), f"column {name!r} has NaN or inf (row {row})")
    return out


def read_tracks(path: str | Path) -> dict[str, list[Track]]:
    """Read one INTERACTION track CSV into 10 Hz runs, grouped by ``case_id`` (``""`` if none).

    Raises
    ------
    InputError
        Unreadable CSV, missing columns, no rows, non-numeric values, time steps that are not
        100 ms, positions or speeds that are not metres and m/s, headings that are not radians;
        the message names the file and the field.
    """
    import pyarrow as pa
    import pyarrow.csv as pacsv

    path = Path(path)
    try:
        table = pacsv.read_csv(
            path,
            convert_options=pacsv.ConvertOptions(
                column_types={"track_id": pa.string(), "agent_type": pa.string()}
            ),
        )
    except (OSError, pa.ArrowException) as e:
        raise InputError(str(path), f"cannot be read as CSV: {e}") from e
    missing = [c for c in TRACK_COLUMNS if c not in table.column_names]
    if missing:
        raise InputError(
            str(path),
            f"missing column(s) {', '.join(map(repr, missing))}; required: "
            f"{', '.join(TRACK_COLUMNS)}",
        )
    if table.num_rows == 0:
        raise InputError(str(path), "has no rows (empty tracks)")
    ids = _column(path, table, "track_id", numeric=False)
    types = _column(path, table, "agent_type", numeric=False)
    cases = (
        np.array([f"{c:g}" for c in _column(path, table, "case_id")])
        if "case_id" in table.column_names
        else np.full(len(ids), "")
    )
    frame = _column(path, table, "frame_id")
    t_ms = _column(path, table, "timestamp_ms")
    x, y = _column(path, table, "x"), _column(path, table, "y")
    vx, vy = _column(path, table, "vx"), _column(path, table, "vy")
    psi = _column(path, table, "psi_rad")
    length, width = _column(path, table, "length"), _column(path, table, "width")
    if np.abs(psi).max() > 2 * math.pi + 1e-6:
        raise InputError(
            str(path),
            f"column 'psi_rad' has values up to {np.abs(psi).max():.4g}; headings must be radians "
            "(degrees?)",
        )
    keys = np.char.add(np.char.add(cases, "\x00"), ids)
    _, inv = np.unique(keys, return_inverse=True)
    order = np.lexsort((t_ms, inv))
    times = t_ms[order] / 1000.0
    same = inv[order][1:] == inv[order][:-1]
    check_time_step(path, "timestamp_ms", np.diff(times)[same])
    runs = split_runs(inv[order], times)
    xy = np.column_stack([x, y])[order]
    vel = np.column_stack([vx, vy])[order]
    check_position_units(path, "x/y", xy, runs)
    check_velocity_units(path, "vx/vy", xy, vel, runs)
    out: dict[str, list[Track]] = {}
    for r in runs:
        rows = order[r]
        kind = types[rows[0]].strip().lower()
        out.setdefault(str(cases[rows[0]]), []).append(
            Track(
                actor_id=str(ids[rows[0]]),
                type=_VEHICLES.get(kind, kind),
                is_vehicle=kind in _VEHICLES,
                frames=frame[rows].astype(np.int64),
                xy=xy[r],
                heading=psi[rows],
                velocity=vel[r],
                length=float(np.median(length[rows])),
                width=float(np.median(width[rows])),
            )
        )
    return out


def _scene_of(csv: Path) -> str:
    if csv.parent.parent.name == "recorded_trackfiles":
        return csv.parent.name
    stem = csv.stem
    for suffix in _SPLIT_SUFFIXES:
        stem = stem.removesuffix(suffix)
    return stem


def _find_map(csv: Path) -> Path:
    scene = _scene_of(csv)
    tried = [
        csv.parent.parent.parent / "maps" / f"{scene}.osm",
        csv.parent.parent / "maps" / f"{scene}.osm",
        csv.parent / "maps" / f"{scene}.osm",
    ]
    for p in tried:
        if p.is_file():
            return p
    raise InputError(
        str(csv),
        f"no lanelet2 map found for scene {scene!r} (tried {', '.join(map(str, tried))}); "
        "pass map_path=",
    )


def _track_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    rec = path / "recorded_trackfiles"
    if rec.is_dir():
        return sorted(rec.glob("*/vehicle_tracks_*.csv"))
    found = sorted(path.glob("vehicle_tracks_*.csv"))
    if found:
        return found
    return sorted(
        p
        for p in path.rglob("*.csv")
        if "maps" not in p.parts and not p.name.startswith("pedestrian_tracks")
    )


def load_interaction(
    path: str | Path,
    *,
    map_path: str | Path | None = None,
    window_stride: int = 10,
    min_travel: float = 10.0,
    lane_radius: float | None = 150.0,
    max_distance: float = MAX_DISTANCE,
    max_heading: float = MAX_HEADING,
    max_candidates: int = MAX_CANDIDATES,
    back_distance: float = BACK_DISTANCE,
) -> tuple[list[Scenario], SkipReport]:
    """Load INTERACTION-format scenarios (layouts in the module docstring).

    Parameters
    ----------
    path : path-like
        The dataset root, a scene folder, or one track CSV.
    map_path : path-like, optional
        The lanelet2 map for every CSV (default: found from the layout).
    window_stride, min_travel, lane_radius, max_distance, max_heading, max_candidates, back_distance
        As :func:`compare.loaders.load_av2`.

    Returns
    -------
    scenarios : list of Scenario
    report : SkipReport

    Raises
    ------
    InputError
        No track file at ``path``, no map, or a bad file (named, with the field).
    """
    path = Path(path)
    if not path.exists():
        raise InputError("path", f"{path} does not exist")
    files = _track_files(path)
    if not files:
        raise InputError(
            str(path),
            "no INTERACTION track file (recorded_trackfiles/<scene>/vehicle_tracks_*.csv)",
        )
    maps: dict[Path, LaneGraph] = {}
    report = SkipReport()
    scenarios: list[Scenario] = []
    for csv in files:
        osm = Path(map_path) if map_path is not None else _find_map(csv)
        if osm not in maps:
            maps[osm] = read_lanelet2_map(osm)
        for case, tracks in read_tracks(csv).items():
            prefix = f"{_scene_of(csv)}:{csv.stem}" + (f":{case}" if case else "")
            scenarios += build_scenarios(
                tracks,
                maps[osm],
                source="interaction",
                scenario_prefix=prefix,
                origin=str(csv),
                report=report,
                stride=window_stride,
                min_travel=min_travel,
                lane_radius=lane_radius,
                max_distance=max_distance,
                max_heading=max_heading,
                max_candidates=max_candidates,
                back_distance=back_distance,
            )
    return scenarios, report
