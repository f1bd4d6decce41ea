"""The output folder of a run: the table schemas, the streamed parts, the manifest, resuming.

Everything a reader of a run needs (the report included) lives here and nothing that runs a
method: what the columns mean, where the files are, how parts are written and gathered, and the
machine and versions a manifest states.

Layout of the folder
--------------------
``run.json`` (the manifest: settings, data, machine, versions), ``parts/results-NNNNNN.parquet``
and ``parts/ablation-NNNNNN.parquet`` (one pair per chunk of scenarios, written atomically as
chunks finish, so memory stays bounded), ``parts/latency-NNNNNN.parquet`` (the latency pass's
timed calls, :data:`LATENCY_SCHEMA`) with ``latency.json`` (how that pass ran: processes, cores,
load, the caches that survive between repeats), ``case_studies.npz`` (a few scenarios for the
report's panels) and, at the end, ``results.parquet`` and ``ablation.parquet`` (:func:`gather`,
which merges the latency columns into the results). A run into a folder that holds parts of the
same run (same fingerprint of the settings and scenario keys, :func:`check_resume`) skips the
scenario × method pairs already on disk (:func:`done`, :func:`latency_done`).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata
import json
import os
import platform
import shutil
import socket
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from compare.scenario import Scenario
from us_core.errors import InputError

__all__ = [
    "ABLATION_SCHEMA",
    "DETERMINISTIC_COLUMNS",
    "ERROR",
    "LATENCY_COLUMNS",
    "LATENCY_SCHEMA",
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
    "data_digest",
    "done",
    "environment",
    "gather",
    "keys_digest",
    "latency_done",
    "read_latency_info",
    "read_manifest",
    "read_table",
    "write_manifest",
    "write_latency_info",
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
        ("latency_ns", pa.list_(pa.int64())),  # timed calls (method + tracking), latency pass
        ("first_call_ns", pa.int64()),  # the first call in the latency process, else null
        ("solve_time", pa.float64()),  # [s] median of method_ns
        ("track_time", pa.float64()),  # [s] median of track_ns
        ("backend_setup_time", pa.float64()),  # [s] joint back-end set-up (compilation)
        ("backend_solve_time", pa.float64()),  # [s] joint back-end solves
        ("smoothness", pa.float64()),  # w_smooth of a joint method (null otherwise)
        ("turn_radius", pa.float64()),  # R [m] of a joint method (null: none or not joint)
        ("reference", pa.string()),  # "us_exact" / "global" / "" (no gap measured)
        ("reference_status", pa.string()),
        ("objective_gap", pa.float64()),  # objective − reference objective (certified only)
        ("objective_gap_rel", pa.float64()),  # ... / max(|reference objective|, 1)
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
        ("certificate_set", pa.string()),  # the certificate's candidate set ("all segments", …)
        ("certificate_method", pa.string()),  # "branch and bound", "scip", "closed form", …
        ("certificate_proven", pa.bool_()),  # its bound passed formulations' check (or is exact)
        ("certificate_nodes", pa.int64()),  # nodes of its search
        ("reference_time", pa.float64()),  # [s] one solve of the reference (not a latency)
        ("warnings", pa.string()),  # Python warnings raised by the method (null: none)
        ("worker", pa.string()),  # host:pid that ran it
        # --- Latency split, success audit and goal fit. The latency columns (method_ns,
        # track_ns and latency_ns, first_call_ns, run_time, solve_time, track_time above) come
        # from the latency pass (LATENCY_SCHEMA parts, merged in by gather); null for a
        # scenario the pass did not time.
        ("method_ns", pa.list_(pa.int64())),  # the method part of each timed call
        ("track_ns", pa.list_(pa.int64())),  # its tracking part (same calls, same order)
        ("mode_choice_ns", pa.int64()),  # the scenario's DTW mode choice, outside every timer
        ("mode_choice", pa.string()),  # "dtw", "only" (one mode), null: no modes used
        ("max_violation", pa.float64()),  # largest residual, recomputed outside the timer
        ("violations", pa.string()),  # residuals over tolerance, "name=value; …" ("": none)
        ("goal_fit", _FLOATS),  # [m] ground truth at 1..6 s to the goal path (per scenario)
        ("candidates", pa.int64()),  # candidate goal paths of the scenario
    ]
)

#: One row per timed scenario × method of the latency pass (``parts/latency-NNNNNN.parquet``;
#: :func:`gather` merges them into the results).
LATENCY_SCHEMA = pa.schema(
    [
        ("key", pa.string()),
        ("method", pa.string()),
        ("latency_ns", pa.list_(pa.int64())),  # method + tracking, per timed call
        ("method_ns", pa.list_(pa.int64())),
        ("track_ns", pa.list_(pa.int64())),
        ("first_call_ns", pa.int64()),  # the method's first call in the latency process
        ("run_time", pa.float64()),  # [s] medians
        ("solve_time", pa.float64()),
        ("track_time", pa.float64()),
        ("latency_error", pa.string()),  # why a method could not be timed ("" when it was)
    ]
)
#: The columns of the results that the latency pass fills.
LATENCY_COLUMNS = tuple(
    n for n in LATENCY_SCHEMA.names if n not in ("key", "method", "latency_error")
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
    "method_ns",
    "track_ns",
    "mode_choice_ns",
)
#: Columns that may differ between runs of the same settings: the times, which worker ran a
#: row, and the warnings (collected per process, so their repetition depends on the schedule).
VOLATILE_COLUMNS = (*TIMING_COLUMNS, "worker", "warnings")
#: Columns that the same data and settings reproduce exactly.
DETERMINISTIC_COLUMNS = tuple(n for n in RESULT_SCHEMA.names if n not in VOLATILE_COLUMNS)

#: Rows :func:`gather` holds in memory at a time (the results are sorted window by window).
SORT_LIMIT = 20_000

_SCHEMAS = {"results": RESULT_SCHEMA, "ablation": ABLATION_SCHEMA}
_OUR_FILES = (
    "run.json",
    "latency.json",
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
    with _atomic(path) as tmp:
        pq.write_table(table, tmp)


@contextlib.contextmanager
def _atomic(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path``, moved onto it at the end: the file is whole or absent.

    An exception or an interrupt on the way removes the temporary file.
    """
    tmp = path.with_name(path.name + ".tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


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

    def write_latency(self, rows: list[dict[str, Any]]) -> None:
        """Write the latency pass's rows of some scenarios (:data:`LATENCY_SCHEMA`)."""
        if rows:
            n = self.next
            self.next += 1
            _write_table(self.folder / f"latency-{n:06d}.parquet", rows, LATENCY_SCHEMA)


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


def latency_done(output: Path) -> set[tuple[str, str]]:
    """The (scenario key, method) pairs the latency pass has timed already."""
    pairs: set[tuple[str, str]] = set()
    for p in _parts(output, "latency"):
        t = pq.read_table(p, columns=["key", "method"])
        pairs.update(zip(t["key"].to_pylist(), t["method"].to_pylist(), strict=True))
    return pairs


def read_latency_info(output: str | Path) -> dict[str, Any]:
    """``latency.json``: how the latency pass ran (empty when there was none)."""
    path = Path(output) / "latency.json"
    return dict(json.loads(path.read_text())) if path.is_file() else {}


def write_latency_info(output: Path, info: dict[str, Any]) -> None:
    """Write ``latency.json`` atomically."""
    with _atomic(output / "latency.json") as tmp:
        tmp.write_text(json.dumps(info, indent=2, default=str))


def _latency_rows(output: Path) -> dict[tuple[str, str], dict[str, Any]]:
    """The latency pass's columns by (key, method); a later part wins over an earlier one."""
    found: dict[tuple[str, str], dict[str, Any]] = {}
    for p in _parts(output, "latency"):
        for r in pq.read_table(p, schema=LATENCY_SCHEMA).to_pylist():
            found[(r["key"], r["method"])] = {c: r[c] for c in LATENCY_COLUMNS}
    return found


def _with_latency(
    table: pa.Table, latency: dict[tuple[str, str], dict[str, Any]], schema: pa.Schema
) -> pa.Table:
    """``table`` with its latency columns taken from ``latency`` (null where it has none)."""
    if not latency or table.num_rows == 0:
        return table
    pairs = zip(table["key"].to_pylist(), table["method"].to_pylist(), strict=True)
    found = [latency.get(pair) for pair in pairs]
    for name in LATENCY_COLUMNS:
        i = table.schema.get_field_index(name)
        values = [None if f is None else f[name] for f in found]
        table = table.set_column(i, name, pa.array(values, type=schema.field(name).type))
    return table


def keys_digest(scenarios: Sequence[Scenario]) -> str:
    """SHA-256 of the scenario keys in order: a resumed run must hold the same scenarios."""
    h = hashlib.sha256()
    for s in scenarios:
        h.update(s.key.encode())
        h.update(b"\0")
    return h.hexdigest()


def data_digest(scenarios: Sequence[Scenario]) -> str:
    """SHA-256 of what fixes a scenario's numbers: state, ground truth, goals and modes.

    A resumed run must hold the same data, not only the same keys (another ``--model`` file
    gives other numbers for the same windows). The lane graph is left out: the candidate goal
    paths, which are in, are what the methods use of it.
    """
    h = hashlib.sha256()
    for s in scenarios:
        hist = s.history
        h.update(f"{s.key}\0{s.goal_index}\0{s.goal_choice}\0{s.dt!r}\0{hist.type}".encode())
        h.update(np.array([hist.length, hist.width], dtype=np.float64).tobytes())
        for a in (hist.xy, hist.heading, hist.speed, hist.acceleration, hist.yaw_rate, s.future):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
        for c in s.candidates:
            h.update(np.ascontiguousarray(c, dtype=np.float64).tobytes())
            h.update(b"|")
        if s.modes is not None:
            m = s.modes
            for a in (m.means, m.covariances, m.probabilities):
                h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
            h.update(f"{m.dt!r}\0{m.predictor}".encode())
        h.update(b"\n")
    return h.hexdigest()


def write_manifest(output: str | Path, manifest: dict[str, Any]) -> None:
    """Write ``run.json`` atomically (a killed run leaves the old manifest or the new one)."""
    path = Path(output) / "run.json"
    with _atomic(path) as tmp:
        tmp.write_text(json.dumps(manifest, indent=2, default=str))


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


def read_table(
    output: str | Path,
    kind: str,
    *,
    columns: Sequence[str] | None = None,
    keys: Sequence[str] | None = None,
) -> pa.Table:
    """``results.parquet`` or ``ablation.parquet`` (``kind``) of a folder, empty when absent.

    ``columns`` (default: all) and ``keys`` (the rows of these scenario keys only; default: all)
    bound what is held in memory: a report of 10,000 scenarios reads neither the trajectories
    nor the tracked paths of every row (three quarters of the table).
    """
    schema = _SCHEMAS[kind]
    names = list(schema.names if columns is None else columns)
    unknown = [c for c in names if c not in schema.names]
    if unknown:
        raise InputError("columns", f"not in the {kind} schema: {unknown!r}")
    path = Path(output) / f"{kind}.parquet"
    if not path.is_file():
        return pa.schema([schema.field(c) for c in names]).empty_table()
    where = None if keys is None else pc.field("key").isin(pa.array(list(keys), pa.string()))
    return pq.read_table(path, schema=schema, columns=names, filters=where)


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
    """Refuse to resume into ``output`` when its run has other settings, scenarios or modes.

    The scenarios' data, their modes included, are compared by ``data_sha256``
    (:func:`data_digest`): another predictor or another ``--model`` file is another run.

    Raises
    ------
    InputError
        Naming what differs (the fingerprint's keys, the scenarios, the short-term
        trajectories).
    """
    old = read_manifest(output)
    # Compared as the manifest stores them: JSON has lists where the settings have tuples.
    manifest = json.loads(json.dumps(manifest, default=str))
    diffs = [
        k for k in ("fingerprint", "keys_sha256", "scenarios") if old.get(k) != manifest.get(k)
    ]
    if "data_sha256" in old and old["data_sha256"] != manifest.get("data_sha256"):
        diffs.append("data_sha256")
    if not diffs:
        return
    detail = []
    if "fingerprint" in diffs:
        a, b = old.get("fingerprint", {}), manifest["fingerprint"]
        detail = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    if "keys_sha256" in diffs or "scenarios" in diffs:
        detail.append("the scenarios")
    elif "data_sha256" in diffs:
        detail.append("the scenarios' data or their short-term trajectories (the predictor)")
    raise InputError(
        "output",
        f"{output} holds results of a different run ({', '.join(detail)} differ); "
        "start afresh (fresh=True, --fresh) or choose another output folder",
    )


def gather(output: str | Path) -> tuple[int, int]:
    """Join the parts into ``results.parquet`` and ``ablation.parquet``, in bounded memory.

    Rows are sorted by scenario index (results then by the manifest's method order) and
    written window by window: a window is a range of scenario indices with at most
    :data:`SORT_LIMIT` rows (or one scenario), read from the parts that hold any of them.
    A part holds a few consecutive scenarios, so each is read about once.

    Returns
    -------
    (rows, errors) : tuple of int
        Result rows, and those with ``status="error"``.
    """
    out = Path(output)
    order = {m: i for i, m in enumerate(read_manifest(out).get("methods", []))}
    latency = _latency_rows(out)
    rows = errors = 0
    for kind, schema in _SCHEMAS.items():
        merge = latency if kind == "results" else {}
        parts = _parts(out, kind)
        spans: list[tuple[int, int, Path]] = []
        counts: dict[int, int] = {}
        for p in parts:
            index = pq.read_table(p, columns=["index"])["index"].to_numpy()
            if index.size:
                spans.append((int(index.min()), int(index.max()), p))
                values, n = np.unique(index, return_counts=True)
                for v, c in zip(values.tolist(), n.tolist(), strict=True):
                    counts[v] = counts.get(v, 0) + c
            if kind == "results":
                status = pq.read_table(p, columns=["status"])["status"]
                errors += int(pc.sum(pc.equal(status, ERROR)).as_py() or 0)
        total = sum(counts.values())
        target = out / f"{kind}.parquet"
        with _atomic(target) as tmp, pq.ParquetWriter(tmp, schema) as w:
            for lo, hi in _windows(counts):
                tables = [
                    pq.read_table(p, schema=schema) for a, b, p in spans if a <= hi and b >= lo
                ]
                table = pa.concat_tables(tables)
                idx = table["index"]
                table = table.filter(pc.and_(pc.greater_equal(idx, lo), pc.less_equal(idx, hi)))
                table = _with_latency(table, merge, schema)
                if kind == "results":
                    rank = [order.get(m, len(order)) for m in table["method"].to_pylist()]
                    table = table.append_column("_rank", pa.array(rank, pa.int64()))
                    table = table.sort_by([("index", "ascending"), ("_rank", "ascending")])
                    table = table.drop_columns(["_rank"])
                else:
                    table = table.sort_by([("index", "ascending")])
                w.write_table(table)
        if kind == "results":
            rows = total
    return rows, errors


def _windows(counts: dict[int, int]) -> list[tuple[int, int]]:
    """Ranges [lo, hi] of scenario indices with at most SORT_LIMIT rows each (or one index)."""
    out: list[tuple[int, int]] = []
    held = 0
    for v in sorted(counts):
        if out and held + counts[v] <= SORT_LIMIT:
            out[-1] = (out[-1][0], v)
            held += counts[v]
        else:
            out.append((v, v))
            held = counts[v]
    return out
