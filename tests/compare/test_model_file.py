"""File input for a user's own model: round trips and every bad file's error."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

from compare.model_file import (
    COLUMNS,
    attach_modes,
    read_model_output,
    write_model_output,
)
from compare.scenario import Modes, Scenario
from compare.synthetic import synthetic_suite
from us_core.errors import InputError


@pytest.fixture(scope="module")
def suite() -> list[Scenario]:
    return synthetic_suite(count_per_kind=1)


@pytest.fixture(scope="module")
def mapping(suite: list[Scenario]) -> dict[tuple[str, str], Modes]:
    out = {}
    for s in suite:
        assert s.modes is not None
        out[(s.scenario_id, s.actor_id)] = s.modes
    return out


def _small() -> dict[tuple[str, str], Modes]:
    """Two actors: one with two modes of 3 steps, one with one mode of 3 steps."""
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 2, 2))
    cov = np.einsum("hij,hkj->hik", a, a) + 0.1 * np.eye(2)
    return {
        ("s1", "7"): Modes(
            rng.normal(size=(2, 3, 2)) + 1000.0, np.stack([cov, 2 * cov]), np.array([0.3, 0.7])
        ),
        ("s2", "x"): Modes(rng.normal(size=(1, 3, 2)), cov[None], np.array([1.0])),
    }


def _rows(tmp_path: Path) -> dict[str, list[Any]]:
    """The small mapping's rows as columns of Python values (to be spoiled by a test)."""
    path = write_model_output(tmp_path / "good.parquet", _small())
    return pq.read_table(path).to_pydict()


def _write(tmp_path: Path, cols: dict[str, list[Any]], name: str) -> Path:
    path = tmp_path / name
    table = pa.table(cols)
    if path.suffix == ".csv":
        pacsv.write_csv(table, path)
    else:
        pq.write_table(table, path)
    return path


def _assert_same(a: dict[tuple[str, str], Modes], b: dict[tuple[str, str], Modes]) -> None:
    assert set(a) == set(b)
    for key in a:
        np.testing.assert_array_equal(a[key].means, b[key].means)
        np.testing.assert_array_equal(a[key].covariances, b[key].covariances)
        np.testing.assert_array_equal(a[key].probabilities, b[key].probabilities)
        assert a[key].dt == b[key].dt


@pytest.mark.parametrize("name", ["model.csv", "model.parquet", "model.pq"])
def test_round_trip_is_exact(
    tmp_path: Path, mapping: dict[tuple[str, str], Modes], name: str
) -> None:
    path = write_model_output(tmp_path / name, mapping)
    back = read_model_output(path)
    _assert_same(mapping, back)
    assert all(m.predictor == "learned" for m in back.values())


def test_schema_columns_and_rows(tmp_path: Path) -> None:
    path = write_model_output(tmp_path / "m.csv", _small())
    table = pacsv.read_csv(path)
    assert tuple(table.column_names) == COLUMNS
    assert table.num_rows == 2 * 3 + 3  # one row per waypoint of each mode


def test_rows_in_any_order_and_extra_columns(tmp_path: Path) -> None:
    cols = _rows(tmp_path)
    order = np.random.default_rng(1).permutation(len(cols["t"]))
    shuffled = {c: [v[i] for i in order] for c, v in cols.items()}
    shuffled["note"] = ["ignored"] * len(order)
    _assert_same(_small(), read_model_output(_write(tmp_path, shuffled, "shuffled.parquet")))


def test_numeric_ids_stay_strings(tmp_path: Path) -> None:
    # Actor "7" must not become the integer 7 in a CSV.
    back = read_model_output(write_model_output(tmp_path / "m.csv", _small()))
    assert ("s1", "7") in back


def test_attach_modes(suite: list[Scenario], mapping: dict[tuple[str, str], Modes]) -> None:
    plain = [s.replace(modes=None) for s in suite]
    attached = attach_modes(plain, mapping)
    for s, a in zip(suite, attached, strict=True):
        assert a.modes is mapping[(s.scenario_id, s.actor_id)]
    partial = {k: v for i, (k, v) in enumerate(mapping.items()) if i != 2}
    with pytest.raises(InputError, match=r"mapping\[2\]: no modes for scenario"):
        attach_modes(plain, partial)
    assert len(attach_modes(plain, partial, missing="drop")) == len(plain) - 1
    kept = attach_modes(plain, partial, missing="keep")
    assert kept[2].modes is None and kept[3].modes is not None
    other_dt = {
        k: Modes(v.means, v.covariances, v.probabilities, dt=0.2) for k, v in mapping.items()
    }
    with pytest.raises(InputError, match=r"mapping\[0\]: .*dt = 0.2 s differs"):
        attach_modes(plain, other_dt)
    with pytest.raises(InputError, match="missing: unknown 'ignore'"):
        attach_modes(plain, mapping, missing="ignore")


# --------------------------------------------------------------------------------------------
# Bad files: each error names the file, the column and the row
# --------------------------------------------------------------------------------------------


def test_missing_column(tmp_path: Path) -> None:
    cols = _rows(tmp_path)
    del cols["cov_yy"]
    path = _write(tmp_path, cols, "nocov.csv")
    with pytest.raises(InputError, match=r"^cov_yy: .*nocov\.csv: missing column\(s\) cov_yy"):
        read_model_output(path)


def test_nan_names_column_and_row(tmp_path: Path) -> None:
    cols = _rows(tmp_path)
    cols["mean_x"][4] = float("nan")
    path = _write(tmp_path, cols, "nan.parquet")
    with pytest.raises(
        InputError, match=r"^mean_x\[4\]: nan\.parquet: row 4 .*missing, NaN or inf"
    ):
        read_model_output(path)


def test_empty_cell_in_csv_names_line(tmp_path: Path) -> None:
    path = write_model_output(tmp_path / "m.csv", _small())
    lines = path.read_text().splitlines()
    fields = lines[3].split(",")  # data row 2
    fields[COLUMNS.index("mean_y")] = ""
    lines[3] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"^mean_y\[2\]: m\.csv: row 2 \(line 4; .*NaN"):
        read_model_output(path)


def test_text_in_a_number_column(tmp_path: Path) -> None:
    path = write_model_output(tmp_path / "m.csv", _small())
    lines = path.read_text().splitlines()
    fields = lines[6].split(",")  # data row 5
    fields[COLUMNS.index("cov_xy")] = "oops"
    lines[6] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"^cov_xy\[5\]: m\.csv: row 5 .*'oops' is not a number"):
        read_model_output(path)


@pytest.mark.parametrize(
    "column, value, match",
    [
        ("cov_xx", -1.0, r"^cov_xx\[1\]: .*row 1 .*not positive definite"),
        ("cov_yy", 0.0, r"^cov_yy\[1\]: .*row 1 .*not positive definite"),
        ("cov_xy", 1e6, r"^cov_xy\[1\]: .*row 1 .*not positive definite .*det = "),
    ],
)
def test_non_spd_covariance(tmp_path: Path, column: str, value: float, match: str) -> None:
    cols = _rows(tmp_path)
    cols[column][1] = value
    with pytest.raises(InputError, match=match):
        read_model_output(_write(tmp_path, cols, "spd.parquet"))


def test_t_not_a_multiple_of_dt(tmp_path: Path) -> None:
    cols = _rows(tmp_path)
    cols["t"][2] = 0.25
    with pytest.raises(
        InputError, match=r"^t\[2\]: .*row 2 .*0\.25 s is not a positive multiple of dt = 0\.1 s"
    ):
        read_model_output(_write(tmp_path, cols, "t.parquet"))
    cols["t"][2] = -0.3
    with pytest.raises(InputError, match=r"^t\[2\]: .*not a positive multiple"):
        read_model_output(_write(tmp_path, cols, "t.parquet"))
    # The same file is valid with its own step.
    cols = _rows(tmp_path)
    cols["t"] = [2 * t for t in cols["t"]]
    assert read_model_output(_write(tmp_path, cols, "t2.parquet"), dt=0.2)[("s2", "x")].dt == 0.2


def test_repeated_and_skipped_steps(tmp_path: Path) -> None:
    cols = _rows(tmp_path)
    cols["t"][1] = cols["t"][0]  # mode 0 of s1/7: t = 0.1, 0.1, 0.3
    with pytest.raises(InputError, match=r"^t\[\d\]: .*the mode repeats"):
        read_model_output(_write(tmp_path, cols, "rep.parquet"))
    cols = _rows(tmp_path)
    cols["t"][2] = 0.4  # t = 0.1, 0.2, 0.4
    with pytest.raises(InputError, match=r"^t\[2\]: .*the mode skips t = 0\.3 s"):
        read_model_output(_write(tmp_path, cols, "skip.parquet"))


def test_modes_with_differing_horizons(tmp_path: Path) -> None:
    cols = _rows(tmp_path)
    # Drop the last step of mode 1 of s1/7 (rows 3..5 are that mode).
    cols = {c: v[:5] + v[6:] for c, v in cols.items()}
    with pytest.raises(
        InputError,
        match=r"^t\[3\]: .*row 3 .*mode 1.*horizon 2 steps, the actor's first mode 3",
    ):
        read_model_output(_write(tmp_path, cols, "horizon.parquet"))


def test_probabilities_not_summing_to_one(tmp_path: Path) -> None:
    cols = _rows(tmp_path)
    cols["probability"][:3] = [0.31] * 3  # 0.31 + 0.7
    with pytest.raises(
        InputError, match=r"^probability\[0\]: .*row 0 .*sum to 1\.01.*within 1e-06"
    ):
        read_model_output(_write(tmp_path, cols, "sum.parquet"))
    cols["probability"][:3] = [0.3 + 5e-7] * 3  # within the tolerance
    read_model_output(_write(tmp_path, cols, "sum_ok.parquet"))


def test_probability_differs_within_a_mode(tmp_path: Path) -> None:
    cols = _rows(tmp_path)
    cols["probability"][1] = 0.31
    with pytest.raises(InputError, match=r"^probability\[1\]: .*0\.31 differs from 0\.3"):
        read_model_output(_write(tmp_path, cols, "within.parquet"))


@pytest.mark.parametrize(
    "column, value, match",
    [
        ("probability", 1.5, r"^probability\[0\]: .*1\.5 is outside \[0, 1\]"),
        ("mode", -1, r"^mode\[0\]: .*: -1 is not an integer >= 0"),
        ("mode", 0.5, r"^mode\[0\]: .*0\.5 is not an integer >= 0"),
    ],
)
def test_bad_values(tmp_path: Path, column: str, value: float, match: str) -> None:
    cols = _rows(tmp_path)
    cols[column] = [float(x) for x in cols[column]]
    cols[column][0] = value
    with pytest.raises(InputError, match=match):
        read_model_output(_write(tmp_path, cols, "bad.parquet"))


def test_empty_id(tmp_path: Path) -> None:
    cols = _rows(tmp_path)
    cols["actor"][3] = ""
    with pytest.raises(InputError, match=r"^actor\[3\]: ids\.parquet: row 3: empty id"):
        read_model_output(_write(tmp_path, cols, "ids.parquet"))


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"^path: no model output file at .*absent\.csv"):
        read_model_output(tmp_path / "absent.csv")
    with pytest.raises(InputError, match=r"^path: .*unknown file type '\.json'"):
        read_model_output(tmp_path / "model.json")
    junk = tmp_path / "junk.parquet"
    junk.write_bytes(b"not a parquet file")
    with pytest.raises(InputError, match=r"^path: .*junk\.parquet: cannot read it as parquet"):
        read_model_output(junk)
    empty = _write(tmp_path, {c: _rows(tmp_path)[c][:0] for c in COLUMNS}, "empty.parquet")
    with pytest.raises(InputError, match=r"^path: .*empty\.parquet: the table has no rows"):
        read_model_output(empty)
    with pytest.raises(InputError, match="dt: must be > 0"):
        read_model_output(empty, dt=0.0)
    with pytest.raises(InputError, match=r"mapping: \('a', 'b'\): must be Modes"):
        write_model_output(tmp_path / "w.csv", {("a", "b"): "modes"})  # type: ignore[dict-item]
