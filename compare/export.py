"""The windows of a scenario set as one Parquet file: what a user's model predicts on.

``us-compare export`` writes, one row per window (a :class:`~compare.scenario.Scenario`: one
actor at one moment), everything the evaluation uses: the keys a model output file must carry
(``scenario``, ``actor``: :mod:`compare.model_file`), the 2 s history, the candidate goal paths
and the one chosen, the lanes around the actor and the 6 s ground truth. A model reads the
history (and, if it wants, the lanes), predicts, and writes its output keyed by ``scenario`` and
``actor``; ``us-compare run --data <the same data> --model <its output>`` (or ``--data`` this
file itself) scores exactly those windows. Reading the file back rebuilds the scenarios bit for
bit, so a run on it gives the numbers of a run on the original data.

Schema
------
=======================  =========================  ===============================================
column                   type                       meaning
=======================  =========================  ===============================================
scenario, actor          string                     the keys of a model output row
key                      string                     ``"{scenario}/{actor}"``
source                   string                     ``"av2"``, ``"interaction"``, ``"synthetic"``, …
maneuver                 string                     maneuver class of the ground truth (or "")
dt                       double                     time step [s]
actor_type               string                     e.g. ``"vehicle"``, ``"bus"``, ``"truck"``
length, width            double                     footprint [m]
history_t                list<double>               times [s], −2.0 … 0.0 (the last is t = 0)
history_x, history_y     list<double>               positions [m], map frame
history_heading          list<double>               [rad]
history_speed            list<double>               [m/s]
history_acceleration     list<double>               [m/s²]
history_yaw_rate         list<double>               [rad/s]
future_t                 list<double>               times [s], dt … 6.0
future_x, future_y       list<double>               ground truth [m], to score: never a model input
candidates               list<list<list<double>>>   candidate goal paths, each a list of [x, y]
goal_index               int64                      the chosen candidate
goal_choice              string                     ``"oracle"`` or ``"compatibility"``
lane_ids                 list<string>               the lanes around the actor
lane_centerlines         list<list<list<double>>>   their centerlines, each a list of [x, y]
lane_successors          list<list<string>>         the successors of each lane (ids)
=======================  =========================  ===============================================

The file's schema metadata holds ``us_stitch.windows`` (the format version) and the loader's
description and options, so that ``--data windows.parquet`` is recognised.

Examples
--------
>>> import tempfile, pathlib
>>> from compare.synthetic import synthetic_suite
>>> scenarios = synthetic_suite(count_per_kind=1)[:2]
>>> path = write_windows(pathlib.Path(tempfile.mkdtemp()) / "windows.parquet", scenarios)
>>> [s.key for s in read_windows(path)] == [s.key for s in scenarios]
True
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from compare.scenario import ActorHistory, LaneGraph, Scenario
from us_core.errors import InputError

__all__ = [
    "FORMAT_KEY",
    "FORMAT_VERSION",
    "WINDOW_SCHEMA",
    "is_windows_file",
    "read_windows",
    "write_windows",
]

FloatArray = NDArray[np.float64]

#: Schema metadata key that marks a windows file; its value is :data:`FORMAT_VERSION`.
FORMAT_KEY = b"us_stitch.windows"
FORMAT_VERSION = "1"
#: Windows written per Parquet row group (memory stays bounded for large sets).
_BATCH = 512

_FLOATS = pa.list_(pa.float64())
_LINES = pa.list_(pa.list_(pa.list_(pa.float64(), 2)))
_HISTORY = ("heading", "speed", "acceleration", "yaw_rate")

#: One row per window.
WINDOW_SCHEMA = pa.schema(
    [
        ("scenario", pa.string()),
        ("actor", pa.string()),
        ("key", pa.string()),
        ("source", pa.string()),
        ("maneuver", pa.string()),
        ("dt", pa.float64()),
        ("actor_type", pa.string()),
        ("length", pa.float64()),
        ("width", pa.float64()),
        ("history_t", _FLOATS),
        ("history_x", _FLOATS),
        ("history_y", _FLOATS),
        *((f"history_{n}", _FLOATS) for n in _HISTORY),
        ("future_t", _FLOATS),
        ("future_x", _FLOATS),
        ("future_y", _FLOATS),
        ("candidates", _LINES),
        ("goal_index", pa.int64()),
        ("goal_choice", pa.string()),
        ("lane_ids", pa.list_(pa.string())),
        ("lane_centerlines", _LINES),
        ("lane_successors", pa.list_(pa.list_(pa.string()))),
    ]
)


def _row(s: Scenario) -> dict[str, Any]:
    h = s.history
    n = h.xy.shape[0]
    future = np.asarray(s.future, dtype=np.float64)
    ids = s.lanes.lane_ids()
    row: dict[str, Any] = {
        "scenario": s.scenario_id,
        "actor": s.actor_id,
        "key": s.key,
        "source": s.source,
        "maneuver": s.maneuver,
        "dt": float(s.dt),
        "actor_type": h.type,
        "length": float(h.length),
        "width": float(h.width),
        "history_t": np.round(np.arange(-(n - 1), 1) * s.dt, 9).tolist(),
        "history_x": h.xy[:, 0].tolist(),
        "history_y": h.xy[:, 1].tolist(),
        "future_t": np.round(np.arange(1, future.shape[0] + 1) * s.dt, 9).tolist(),
        "future_x": future[:, 0].tolist(),
        "future_y": future[:, 1].tolist(),
        "candidates": [np.asarray(c, dtype=np.float64).tolist() for c in s.candidates],
        "goal_index": int(s.goal_index),
        "goal_choice": s.goal_choice,
        "lane_ids": ids,
        "lane_centerlines": [np.asarray(s.lanes.centerlines[i]).tolist() for i in ids],
        "lane_successors": [[str(x) for x in s.lanes.successors.get(i, ())] for i in ids],
    }
    for name in _HISTORY:
        row[f"history_{name}"] = np.asarray(getattr(h, name)).tolist()
    return row


def write_windows(
    path: str | Path,
    scenarios: Iterable[Scenario],
    *,
    description: str = "",
    options: Mapping[str, Any] | None = None,
) -> Path:
    """Write the windows of ``scenarios`` to a Parquet file (schema in the module docstring).

    Parameters
    ----------
    path : path-like
        The file (``.parquet``); written whole or not at all.
    scenarios : iterable of Scenario
    description : str
        Where the windows come from (kept in the file's metadata).
    options : mapping, optional
        The loader options that made them (kept in the metadata, JSON).

    Returns
    -------
    Path
    """
    path = Path(path)
    if path.suffix.lower() not in (".parquet", ".pq"):
        raise InputError("output", f"{path}: must end in .parquet or .pq")
    meta = {
        FORMAT_KEY: FORMAT_VERSION.encode(),
        b"us_stitch.description": description.encode(),
        b"us_stitch.options": json.dumps(dict(options or {}), default=str).encode(),
    }
    schema = WINDOW_SCHEMA.with_metadata(meta)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    batch: list[dict[str, Any]] = []
    with pq.ParquetWriter(tmp, schema) as w:
        for s in scenarios:
            batch.append(_row(s))
            if len(batch) == _BATCH:
                w.write_table(pa.Table.from_pylist(batch, schema=schema))
                batch = []
        if batch:
            w.write_table(pa.Table.from_pylist(batch, schema=schema))
    tmp.replace(path)
    return path


def is_windows_file(path: str | Path) -> bool:
    """Whether ``path`` is a Parquet file written by :func:`write_windows`."""
    path = Path(path)
    if not path.is_file() or path.suffix.lower() not in (".parquet", ".pq"):
        return False
    try:
        meta = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowException):
        return False
    return FORMAT_KEY in meta


def _points(value: Any, column: str, row: int, path: Path) -> FloatArray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 2 or not np.isfinite(a).all():
        raise InputError(
            column, f"{path.name}: row {row}: must be at least two finite [x, y] points", row
        )
    return a


def read_windows(path: str | Path) -> list[Scenario]:
    """The scenarios of a windows file (without modes: a predictor or ``--model`` adds them).

    Raises
    ------
    InputError
        Not a windows file, a newer format, a missing column, or a row that does not make a
        scenario (the message names the column and the row).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("data", f"no windows file at {path}")
    try:
        pf = pq.ParquetFile(path)
    except (OSError, pa.ArrowException) as e:
        raise InputError("data", f"{path}: cannot read it as Parquet: {e}") from e
    meta = pf.schema_arrow.metadata or {}
    if FORMAT_KEY not in meta:
        raise InputError("data", f"{path}: not a windows file of `us-compare export`")
    if meta[FORMAT_KEY].decode() != FORMAT_VERSION:
        version = meta[FORMAT_KEY].decode()
        raise InputError("data", f"{path}: windows format {version!r}; this version reads 1")
    missing = [n for n in WINDOW_SCHEMA.names if n not in pf.schema_arrow.names]
    if missing:
        raise InputError(missing[0], f"{path}: missing column(s) {', '.join(missing)}")
    out: list[Scenario] = []
    row = 0
    for batch in pf.iter_batches(batch_size=_BATCH, columns=list(WINDOW_SCHEMA.names)):
        for r in batch.to_pylist():
            out.append(_scenario(r, row, path))
            row += 1
    return out


def _scenario(r: Mapping[str, Any], row: int, path: Path) -> Scenario:
    try:
        history = ActorHistory(
            xy=np.column_stack([r["history_x"], r["history_y"]]).astype(np.float64),
            **{n: np.asarray(r[f"history_{n}"], dtype=np.float64) for n in _HISTORY},
            length=float(r["length"]),
            width=float(r["width"]),
            type=str(r["actor_type"]),
        )
    except (InputError, TypeError, ValueError) as e:
        raise InputError("history", f"{path.name}: row {row}: {e}", row) from e
    future = np.column_stack([r["future_x"], r["future_y"]]).astype(np.float64)
    candidates = [_points(c, "candidates", row, path) for c in r["candidates"] or ()]
    goal = int(r["goal_index"])
    if candidates and not 0 <= goal < len(candidates):
        raise InputError(
            "goal_index", f"{path.name}: row {row}: {goal} for {len(candidates)} candidates", row
        )
    ids: Sequence[str] = r["lane_ids"] or ()
    lines = r["lane_centerlines"] or ()
    succ = r["lane_successors"] or ()
    if not len(ids) == len(lines) == len(succ):
        raise InputError(
            "lane_ids",
            f"{path.name}: row {row}: lane_ids, lane_centerlines and "
            "lane_successors must have the same length",
            row,
        )
    lanes = LaneGraph(
        {i: _points(c, "lane_centerlines", row, path) for i, c in zip(ids, lines, strict=True)},
        {i: list(s or ()) for i, s in zip(ids, succ, strict=True)},
    )
    return Scenario(
        scenario_id=str(r["scenario"]),
        actor_id=str(r["actor"]),
        source=str(r["source"]),
        history=history,
        future=future,
        lanes=lanes,
        candidates=candidates,
        goal_index=goal,
        goal_choice=str(r["goal_choice"]),
        modes=None,
        maneuver=str(r["maneuver"] or ""),
        dt=float(r["dt"]),
    )
