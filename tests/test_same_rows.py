"""The scale check's comparison (benchmarks.same_rows): equal runs pass, one changed cell fails."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from benchmarks.same_rows import compare_runs, main
from compare import harness as R
from compare.synthetic import synthetic_suite


def test_a_subset_run_equals_the_larger_run_and_a_changed_cell_is_found(tmp_path: Path) -> None:
    cfg = R.RunConfig(methods=("ballistic", "pp"), repeats=1, warmup=0, global_limit=0)
    R.run(synthetic_suite(count_per_kind=2), tmp_path / "large", cfg, progress=False)
    R.run(synthetic_suite(count_per_kind=1), tmp_path / "small", cfg, progress=False)
    res = compare_runs(tmp_path / "small", tmp_path / "large")
    # The subset's scenarios are numbered anew, so index is not compared; all else is equal.
    assert (res["pairs"], res["compared"], res["missing"], res["same_set"]) == (14, 14, 0, False)
    assert res["differing_cells"] == {}
    assert main([str(tmp_path / "small"), str(tmp_path / "large")]) == 0
    path = tmp_path / "large" / "results.parquet"
    table = pq.read_table(path)
    cte = table.column("cte").to_pylist()
    row = (
        table.column("key")
        .to_pylist()
        .index(pq.read_table(tmp_path / "small" / "results.parquet")["key"][0].as_py())
    )
    cte[row] = [x + 1e-12 for x in cte[row]]
    i = table.schema.get_field_index("cte")
    pq.write_table(
        table.set_column(i, table.schema.field(i), pa.array(cte, table.schema.field(i).type)), path
    )
    res = compare_runs(tmp_path / "small", tmp_path / "large")
    assert res["differing_cells"] == {"cte": 1} and len(res["first_differences"]) == 1
    assert main([str(tmp_path / "small"), str(tmp_path / "large")]) == 1
    # The same set: index compared too.
    assert compare_runs(tmp_path / "small", tmp_path / "small")["same_set"] is True
