"""The output folder of a run: the table schemas, the streamed parts, the manifest, resuming.

Everything a reader of a run needs (the report included) lives here and nothing that runs a
method: what the columns mean, where the files are, how parts are written and gathered, and the
machine and versions a manifest states.

Layout of the folder
--------------------
``run.json`` (the manifest: settings, data, machine, versions), ``parts/results-NNNNNN.parquet``
and ``parts/ablation-NNNNNN.parquet`` (one pair per chunk of scenarios, written atomically as
chunks finish, so memory stays bounded), ``case_studies.npz`` (a few scenarios for the report's
panels) and, at the end, ``results.parquet`` and ``ablation.parquet`` (:func:`gather`). A run
into a folder that holds parts of the same run (same fingerprint of the settings and scenario
keys, :func:`check_resume`) skips the scenario × method pairs already on disk (:func:`done`).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import platform
import shutil
import socket
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from compare.scenario import Scenario
from us_core.errors import InputError

__all__ = [
    "ABLATION_SCHEMA",
    "DETERMINISTIC_COLUMNS",
    "ERROR",
    "MANIFEST_VERSION",
    "OK_STATUSES",
    "RESULT_SCHEMA",
    "SAME_POINT",
    "SORT_LIMIT",
    "TIMING_COLUMNS",
    "VOLATILE_COLUMNS",
    "WAYPOINT_LABELS",
    "PartWriter",
    "check_resume",
    "clear",
    "done",
    "environment",
    "gather",
    "keys_digest",
    "read_manifest",
    "read_table",
]

#: Two prefixes farther apart than this [m] at some waypoint differ (CONTRACT §2's 1 mm); whether
#: the alternating method had not converged or sits at another stationary point is its own
#: column.
SAME_POINT = 1e-3
#: Labels of the alternating method's waypoints against the exact optimum (CONTRACT §2): within
#: SAME_POINT of it; farther, but the continued iteration reaches it; farther, and it does not.
WAYPOINT_LABELS = ("optimum", "not converged", "another stationary point")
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
        ("different_waypoints", pa.int64()),  # waypoints farther than SAME_POINT
        ("differs", pa.bool_()),  # some waypoint farther than SAME_POINT from the reference's
        # -- Convergence of us_alternating against us_exact (CONTRACT §2; null on other rows):
        ("last_steps", _FLOATS),  # [m] ‖y^M − y^{M−1}‖ per waypoint
        ("waypoint_labels", pa.list_(pa.string())),  # per waypoint, one of WAYPOINT_LABELS
        ("not_converged", pa.int64()),  # waypoints "not converged"
        ("stationary_points", pa.int64()),  # waypoints at "another stationary point"
        ("continuation_steps", pa.int64()),  # most steps the continuation took at a waypoint
        ("continuation_capped", pa.int64()),  # ... of them, stopped by the 10⁵-step cap
        # -- end of the convergence columns.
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

#: Results with at most this many rows are sorted by (scenario, method) when gathered.
SORT_LIMIT = 200_000

_SCHEMAS = {"results": RESULT_SCHEMA, "ablation": ABLATION_SCHEMA}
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


class PartWriter:
    """Writes the rows of each finished chunk as the next pair of part files.

    Parameters
    ----------
    output : Path
        The output folder; ``parts/`` is created, and half-written parts of an interrupted run
        (``*.tmp``) are removed. Numbering continues after the parts already there.
    """

    def __init__(self, output: Path):
        self.folder = output / "parts"
        self.folder.mkdir(parents=True, exist_ok=True)
        for stale in self.folder.glob("*.tmp"):
            stale.unlink()
        numbers = [int(p.stem.split("-")[1]) for p in self.folder.glob("*-*.parquet")]
        self.next = max(numbers, default=-1) + 1

    def write(self, rows: list[dict[str, Any]], ablation: list[dict[str, Any]]) -> None:
        """Write one chunk's result rows and ablation rows (either may be empty)."""
        n = self.next
        self.next += 1
        # Ablation first: the results part marks the scenario as done.
        if ablation:
            _write_table(self.folder / f"ablation-{n:06d}.parquet", ablation, ABLATION_SCHEMA)
        if rows:
            _write_table(self.folder / f"results-{n:06d}.parquet", rows, RESULT_SCHEMA)


def done(output: Path) -> tuple[set[tuple[str, str]], set[str]]:
    """The (scenario key, method) pairs with a result part, and the keys with ablation parts."""
    pairs: set[tuple[str, str]] = set()
    for p in _parts(output, "results"):
        t = pq.read_table(p, columns=["key", "method"])
        pairs.update(zip(t["key"].to_pylist(), t["method"].to_pylist(), strict=True))
    keys: set[str] = set()
    for p in _parts(output, "ablation"):
        keys.update(pq.read_table(p, columns=["key"])["key"].to_pylist())
    return pairs, keys


def keys_digest(scenarios: Sequence[Scenario]) -> str:
    """SHA-256 of the scenario keys in order: a resumed run must hold the same scenarios."""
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


def read_table(output: str | Path, kind: str) -> pa.Table:
    """``results.parquet`` or ``ablation.parquet`` (``kind``) of a folder, empty when absent."""
    schema = _SCHEMAS[kind]
    path = Path(output) / f"{kind}.parquet"
    return pq.read_table(path, schema=schema) if path.is_file() else schema.empty_table()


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


def clear(output: Path) -> None:
    """Delete what a run and its report wrote in ``output`` (nothing else)."""
    for name in _OUR_FILES:
        (output / name).unlink(missing_ok=True)
    for folder in ("parts", "figures"):
        if (output / folder).is_dir():
            shutil.rmtree(output / folder)


def check_resume(output: Path, manifest: dict[str, Any]) -> None:
    """Refuse to resume into ``output`` when its run has other settings or scenarios.

    Raises
    ------
    InputError
        Naming what differs (the fingerprint's keys, or the scenarios).
    """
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
    for kind, schema in _SCHEMAS.items():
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
