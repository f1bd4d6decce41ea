"""Whether two runs give the same numbers: their results row by row on the scenarios both have.

Compares the deterministic columns of ``results.parquet`` (:data:`compare.harness.store.
DETERMINISTIC_COLUMNS`: everything but the times, the worker and the warnings) of two run
folders, bit for bit (NaN equal to NaN), on the scenario × method pairs of the smaller run; the
larger run is read only for those keys. ``index`` (the scenario's position in its set) is left
out when the sets differ, since a subset numbers its scenarios anew. Used for the scale check in
BENCHMARKS.md: a serial run of a small suite against a Dask run of a large one of the same seed
(the synthetic suite's scenario (kind, variant) is the same whatever the suite size).

Run: ``python -m benchmarks.same_rows SMALL_RUN LARGE_RUN``; exit status 1 when a value differs.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import pyarrow.compute as pc
import pyarrow.parquet as pq

from compare.harness.store import DETERMINISTIC_COLUMNS, read_manifest


def _plain(v: Any) -> Any:
    """``v`` with every NaN (nested in lists too) as None, so that == compares it."""
    if isinstance(v, float) and math.isnan(v):
        return None
    if isinstance(v, list):
        return [_plain(x) for x in v]
    return v


def _rows(path: Path, columns: list[str], keys: Any = None) -> dict[tuple[str, str], list[Any]]:
    file = pq.ParquetFile(path)
    out: dict[tuple[str, str], list[Any]] = {}
    for batch in file.iter_batches(batch_size=2048, columns=columns):
        if keys is not None:
            batch = batch.filter(pc.is_in(batch.column("key"), value_set=keys))
        for r in batch.to_pylist():
            out[(r["key"], r["method"])] = [_plain(r[c]) for c in columns]
    return out


def compare_runs(small: Path, large: Path) -> dict[str, Any]:
    """Counts of the comparison: pairs compared, pairs missing from ``large``, differing cells."""
    keys = pq.read_table(small / "results.parquet", columns=["key"]).column("key").unique()
    digest = [read_manifest(run)["keys_sha256"] for run in (small, large)]
    same_set = digest[0] == digest[1]
    columns = [c for c in DETERMINISTIC_COLUMNS if c != "index" or same_set]
    a = _rows(small / "results.parquet", columns)
    b = _rows(large / "results.parquet", columns, keys)
    missing = sorted(set(a) - set(b))
    differ: dict[str, int] = {}
    first: list[str] = []
    for pair, va in a.items():
        vb = b.get(pair)
        if vb is None:
            continue
        for c, x, y in zip(columns, va, vb, strict=True):
            if x != y:
                differ[c] = differ.get(c, 0) + 1
                if len(first) < 5:
                    first.append(f"{pair} {c}: {str(x)[:80]} != {str(y)[:80]}")
    return {
        "pairs": len(a),
        "scenarios": len(keys),
        "compared": len(a) - len(missing),
        "missing": len(missing),
        "columns": len(columns),
        "same_set": same_set,
        "differing_cells": differ,
        "first_differences": first,
    }


def main(argv: list[str] | None = None) -> int:
    """Print the comparison; 1 when a pair is missing or a value differs."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("small", type=Path, help="run folder whose pairs are compared")
    ap.add_argument("large", type=Path, help="run folder read for those pairs only")
    args = ap.parse_args(argv)
    res = compare_runs(args.small, args.large)
    print(
        f"{res['compared']} scenario × method pairs of {res['scenarios']} scenarios compared on "
        f"{res['columns']} deterministic columns; {res['missing']} missing; differing cells: "
        f"{res['differing_cells'] or 'none'}"
    )
    for line in res["first_differences"]:
        print("  " + line)
    return 1 if res["missing"] or res["differing_cells"] else 0


if __name__ == "__main__":
    sys.exit(main())
