"""File input for a user's own short-term model: any learned model's output plugs in.

Schema
------
One table, Parquet (``.parquet``, ``.pq``) or CSV (``.csv``, with a header row), one row per
waypoint of one mode of one actor:

=============  ========  ======================================================================
column         type      meaning
=============  ========  ======================================================================
scenario       string    scenario id (:attr:`compare.scenario.Scenario.scenario_id`)
actor          string    actor id (:attr:`compare.scenario.Scenario.actor_id`)
mode           integer   mode index >= 0 (modes are ordered by it)
probability    float     the mode's probability in [0, 1]; the same on every row of the mode,
                         and the modes of an actor sum to 1 (within 1e-6)
t              float     time after the current state [s]: ``k·dt`` for k = 1..H, each once
mean_x         float     mean position [m], map frame
mean_y         float
cov_xx         float     covariance [m²]: ``[[cov_xx, cov_xy], [cov_xy, cov_yy]]``, symmetric
cov_xy         float     positive definite (``cov_xx > 0``, ``cov_yy > 0``,
cov_yy         float     ``cov_xx·cov_yy − cov_xy² > 0``)
=============  ========  ======================================================================

All modes of an actor have the same horizon H; rows may come in any order; extra columns are
ignored. Every violation is an :class:`~us_core.errors.InputError` whose message names the file,
the column and the row (the 0-based index of the data row; in a CSV file the line is row + 2),
e.g. ``cov_xx[3]: model.csv: row 3 (line 5; scenario 's', actor 'a', mode 0, t = 0.4 s): the
covariance is not positive definite ...``.

Examples
--------
>>> import numpy as np, tempfile, pathlib
>>> from compare.scenario import Modes
>>> modes = Modes(np.zeros((1, 2, 2)), np.tile(np.eye(2), (1, 2, 1, 1)), np.ones(1))
>>> path = pathlib.Path(tempfile.mkdtemp()) / "model.csv"
>>> _ = write_model_output(path, {("s1", "a7"): modes})
>>> read_model_output(path)[("s1", "a7")].means.shape
(1, 2, 2)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from compare.scenario import Modes, Scenario
from us_core.errors import InputError
from us_core.validation import check_positive

__all__ = [
    "COLUMNS",
    "PROBABILITY_TOLERANCE",
    "attach_modes",
    "read_model_output",
    "write_model_output",
]

FloatArray = NDArray[np.float64]
Key = tuple[str, str]

#: The required columns, in the order :func:`write_model_output` writes them.
COLUMNS = (
    "scenario",
    "actor",
    "mode",
    "probability",
    "t",
    "mean_x",
    "mean_y",
    "cov_xx",
    "cov_xy",
    "cov_yy",
)
#: The mode probabilities of an actor must sum to 1 within this.
PROBABILITY_TOLERANCE = 1e-6
_NUMERIC = COLUMNS[2:]
_PARQUET = (".parquet", ".pq")
_CSV = (".csv",)
# t/dt must be within this of an integer.
_STEP_TOLERANCE = 1e-6


def _format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in _PARQUET:
        return "parquet"
    if suffix in _CSV:
        return "csv"
    raise InputError(
        "path", f"{path}: unknown file type {path.suffix!r}; valid: .parquet, .pq, .csv"
    )


def _read_table(path: Path) -> Any:
    import pyarrow as pa

    kind = _format(path)
    if not path.is_file():
        raise InputError("path", f"no model output file at {path}")
    try:
        if kind == "parquet":
            import pyarrow.parquet as pq

            return pq.read_table(path)
        import pyarrow.csv as pacsv

        types = {"scenario": pa.string(), "actor": pa.string()}
        return pacsv.read_csv(path, convert_options=pacsv.ConvertOptions(column_types=types))
    except (pa.ArrowInvalid, pa.ArrowTypeError, OSError) as e:
        raise InputError("path", f"{path}: cannot read it as {kind}: {e}") from e


class _Rows:
    """Error messages that name the file, the column and the row."""

    def __init__(self, path: Path, kind: str, scenario: Any, actor: Any) -> None:
        self.path, self.kind = path, kind
        self.scenario, self.actor = scenario, actor
        self.mode: FloatArray | None = None
        self.t: FloatArray | None = None

    def where(self, row: int) -> str:
        parts = [f"line {row + 2}"] if self.kind == "csv" else []
        parts.append(f"scenario {self.scenario[row]!r}, actor {self.actor[row]!r}")
        if self.mode is not None and self.t is not None:
            parts.append(f"mode {self.mode[row]:g}, t = {self.t[row]:g} s")
        return f"{self.path.name}: row {row} ({'; '.join(parts)})"

    def error(self, column: str, row: int, message: str) -> InputError:
        return InputError(column, f"{self.where(row)}: {message} [file {self.path}]", int(row))


def _strings(table: Any, column: str, path: Path) -> NDArray[np.object_]:
    import pyarrow as pa

    col = table.column(column)
    if not pa.types.is_string(col.type) and not pa.types.is_large_string(col.type):
        if pa.types.is_integer(col.type):
            col = col.cast(pa.string())
        else:
            raise InputError(column, f"{path}: must be strings (ids), got type {col.type}")
    values = np.asarray(col.to_pylist(), dtype=object)
    bad = np.flatnonzero(np.array([v is None or v == "" for v in values], dtype=bool))
    if bad.size:
        r = int(bad[0])
        raise InputError(column, f"{path.name}: row {r}: empty id [file {path}]", r)
    return values


def _numbers(table: Any, column: str, rows: _Rows) -> FloatArray:
    import pyarrow as pa

    col = table.column(column)
    try:
        values = col.cast(pa.float64()).to_numpy(zero_copy_only=False)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, pa.ArrowTypeError):
        for r, v in enumerate(col.to_pylist()):
            try:
                float(v)
            except (TypeError, ValueError):
                raise rows.error(column, r, f"{v!r} is not a number") from None
        raise InputError(column, f"{rows.path}: must be numbers, got type {col.type}") from None
    values = np.asarray(values, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise rows.error(column, int(bad[0]), "missing, NaN or inf; valid: finite numbers")
    return values


def read_model_output(
    path: str | Path, *, dt: float = 0.1, predictor: str = "learned"
) -> dict[Key, Modes]:
    """Read and validate a model output file (schema in the module docstring).

    Parameters
    ----------
    path : str or Path
        A ``.parquet``/``.pq`` or ``.csv`` file.
    dt : float
        The time step [s]: every ``t`` must be ``k·dt``, k = 1..H.
    predictor : str
        Name stored in the modes (reports call any model "learned").

    Returns
    -------
    dict
        ``(scenario_id, actor_id) -> Modes`` with the modes ordered by their index.

    Raises
    ------
    InputError
        Unreadable file, missing column, empty table, NaN, a non-integer or negative mode, a
        probability outside [0, 1] or differing within a mode or not summing to 1 per actor,
        ``t`` not a positive multiple of ``dt``, a missing or repeated step, modes with
        differing horizons, a covariance that is not positive definite.
    """
    dt = check_positive("dt", dt)
    path = Path(path)
    kind = _format(path)
    table = _read_table(path)
    missing = [c for c in COLUMNS if c not in table.column_names]
    if missing:
        raise InputError(
            missing[0],
            f"{path}: missing column(s) {', '.join(missing)}; required: {', '.join(COLUMNS)}",
        )
    if table.num_rows == 0:
        raise InputError("path", f"{path}: the table has no rows")
    scenario = _strings(table, "scenario", path)
    actor = _strings(table, "actor", path)
    rows = _Rows(path, kind, scenario, actor)
    num = {c: _numbers(table, c, rows) for c in _NUMERIC}
    mode, prob, t = num["mode"], num["probability"], num["t"]
    bad = np.flatnonzero((mode < 0) | (mode != np.round(mode)))
    if bad.size:
        r = int(bad[0])
        raise rows.error("mode", r, f"{float(mode[r]):g} is not an integer >= 0")
    rows.mode, rows.t = mode, t
    bad = np.flatnonzero((prob < 0) | (prob > 1))
    if bad.size:
        r = int(bad[0])
        raise rows.error("probability", r, f"{float(prob[r])!r} is outside [0, 1]")
    step = t / dt
    k = np.rint(step)
    bad = np.flatnonzero((np.abs(step - k) > _STEP_TOLERANCE * np.maximum(1.0, k)) | (k < 1))
    if bad.size:
        r = int(bad[0])
        raise rows.error("t", r, f"{float(t[r])!r} s is not a positive multiple of dt = {dt:g} s")
    cxx, cxy, cyy = num["cov_xx"], num["cov_xy"], num["cov_yy"]
    det = cxx * cyy - cxy * cxy
    bad = np.flatnonzero((cxx <= 0) | (cyy <= 0) | (det <= 0))
    if bad.size:
        r = int(bad[0])
        column = "cov_xx" if cxx[r] <= 0 else "cov_yy" if cyy[r] <= 0 else "cov_xy"
        raise rows.error(
            column,
            r,
            f"the covariance is not positive definite (cov_xx = {cxx[r]:.6g}, "
            f"cov_xy = {cxy[r]:.6g}, cov_yy = {cyy[r]:.6g}, det = {det[r]:.6g}); valid: "
            "cov_xx > 0, cov_yy > 0, cov_xx·cov_yy − cov_xy² > 0",
        )
    return _assemble(rows, num, k.astype(np.int64), float(dt), predictor)


def _assemble(
    rows: _Rows,
    num: Mapping[str, FloatArray],
    k: NDArray[np.int64],
    dt: float,
    predictor: str,
) -> dict[Key, Modes]:
    """Group the validated rows into modes; check steps, horizons and probabilities."""
    keys = np.char.add(
        np.char.add(rows.scenario.astype(str), "\x1f"), rows.actor.astype(str)
    )  # one string per actor
    _, actor_code = np.unique(keys, return_inverse=True)
    mode = num["mode"].astype(np.int64)
    order = np.lexsort((k, mode, actor_code))
    a, m, s = actor_code[order], mode[order], k[order]
    n = order.size
    new_mode = np.ones(n, dtype=bool)
    new_mode[1:] = (a[1:] != a[:-1]) | (m[1:] != m[:-1])
    mode_start = np.flatnonzero(new_mode)
    mode_id = np.cumsum(new_mode) - 1
    # Within a mode, the steps are 1, 2, …, H.
    expected = np.arange(n) - mode_start[mode_id] + 1
    bad = np.flatnonzero(s != expected)
    if bad.size:
        j = int(bad[0])
        r = int(order[j])
        what = "repeats" if s[j] < expected[j] else f"skips t = {expected[j] * dt:g} s"
        raise rows.error(
            "t", r, f"the mode {what}; valid: each of t = dt, 2·dt, …, H·dt exactly once"
        )
    prob = num["probability"][order]
    bad = np.flatnonzero(prob != prob[mode_start[mode_id]])
    if bad.size:
        r = int(order[bad[0]])
        first = float(prob[mode_start[mode_id[bad[0]]]])
        raise rows.error(
            "probability",
            r,
            f"{float(prob[bad[0]])!r} differs from {first!r} on the mode's first row; "
            "valid: one probability per mode",
        )
    length = np.diff(np.append(mode_start, n))  # H of each mode
    mode_actor = a[mode_start]
    new_actor = np.ones(mode_start.size, dtype=bool)
    new_actor[1:] = mode_actor[1:] != mode_actor[:-1]
    actor_start = np.flatnonzero(new_actor)
    actor_of_mode = np.cumsum(new_actor) - 1
    bad = np.flatnonzero(length != length[actor_start[actor_of_mode]])
    if bad.size:
        i = int(bad[0])
        r = int(order[mode_start[i]])
        h0 = int(length[actor_start[actor_of_mode[i]]])
        raise rows.error(
            "t",
            r,
            f"this mode has horizon {int(length[i])} steps, the actor's first mode {h0}; "
            "valid: all modes of an actor have the same horizon",
        )
    total = np.add.reduceat(prob[mode_start], actor_start)
    bad = np.flatnonzero(np.abs(total - 1.0) > PROBABILITY_TOLERANCE)
    if bad.size:
        i = int(bad[0])
        r = int(order[mode_start[actor_start[i]]])
        raise rows.error(
            "probability",
            r,
            f"the actor's mode probabilities sum to {float(total[i])!r}; valid: 1 within "
            f"{PROBABILITY_TOLERANCE:g}",
        )
    mx, my = num["mean_x"][order], num["mean_y"][order]
    cxx, cxy, cyy = num["cov_xx"][order], num["cov_xy"][order], num["cov_yy"][order]
    out: dict[Key, Modes] = {}
    bounds = np.append(mode_start[actor_start], n)  # row ranges of the actors
    modes_per_actor = np.diff(np.append(actor_start, mode_start.size))
    for i in range(actor_start.size):
        lo, hi = int(bounds[i]), int(bounds[i + 1])
        n_modes = int(modes_per_actor[i])
        h = (hi - lo) // n_modes
        means = np.column_stack([mx[lo:hi], my[lo:hi]]).reshape(n_modes, h, 2)
        cov = np.empty((hi - lo, 2, 2))
        cov[:, 0, 0], cov[:, 1, 1] = cxx[lo:hi], cyy[lo:hi]
        cov[:, 0, 1] = cov[:, 1, 0] = cxy[lo:hi]
        probs = prob[lo:hi].reshape(n_modes, h)[:, 0]
        r = int(order[lo])
        key = (str(rows.scenario[r]), str(rows.actor[r]))
        out[key] = Modes(means, cov.reshape(n_modes, h, 2, 2), probs, dt=dt, predictor=predictor)
    return out


def write_model_output(path: str | Path, mapping: Mapping[Key, Modes]) -> Path:
    """Write modes in the schema of the module docstring (Parquet or CSV by the suffix).

    Parameters
    ----------
    path : str or Path
        ``.parquet``/``.pq`` or ``.csv``.
    mapping : mapping
        ``(scenario_id, actor_id) -> Modes``; the times are ``k·modes.dt``.

    Returns
    -------
    Path
    """
    import pyarrow as pa

    path = Path(path)
    kind = _format(path)
    cols: dict[str, list[Any]] = {c: [] for c in COLUMNS}
    for (scenario, actor), modes in mapping.items():
        if not isinstance(modes, Modes):
            raise InputError(
                "mapping", f"({scenario!r}, {actor!r}): must be Modes, got {type(modes).__name__}"
            )
        m, h = modes.means.shape[:2]
        cols["scenario"].append(np.full(m * h, str(scenario), dtype=object))
        cols["actor"].append(np.full(m * h, str(actor), dtype=object))
        cols["mode"].append(np.repeat(np.arange(m, dtype=np.int64), h))
        cols["probability"].append(np.repeat(modes.probabilities, h))
        cols["t"].append(np.tile(np.arange(1, h + 1) * modes.dt, m))
        cols["mean_x"].append(modes.means[..., 0].ravel())
        cols["mean_y"].append(modes.means[..., 1].ravel())
        cols["cov_xx"].append(modes.covariances[..., 0, 0].ravel())
        cols["cov_xy"].append(modes.covariances[..., 0, 1].ravel())
        cols["cov_yy"].append(modes.covariances[..., 1, 1].ravel())
    arrays = {}
    for c in COLUMNS:
        values = np.concatenate(cols[c]) if cols[c] else np.array([])
        if c in ("scenario", "actor"):
            arrays[c] = pa.array(values.tolist(), type=pa.string())
        elif c == "mode":
            arrays[c] = pa.array(values.astype(np.int64))
        else:
            arrays[c] = pa.array(values.astype(np.float64))
    table = pa.table(arrays)
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "parquet":
        import pyarrow.parquet as pq

        pq.write_table(table, path)
    else:
        import pyarrow.csv as pacsv

        pacsv.write_csv(table, path)
    return path


def attach_modes(
    scenarios: Sequence[Scenario],
    mapping: Mapping[Key, Modes],
    *,
    missing: Literal["error", "keep", "drop"] = "error",
) -> list[Scenario]:
    """Scenarios with their modes replaced by those of ``mapping``.

    Parameters
    ----------
    scenarios : sequence of Scenario
    mapping : mapping
        ``(scenario_id, actor_id) -> Modes``, e.g. from :func:`read_model_output`.
    missing : {"error", "keep", "drop"}
        A scenario without an entry: raise, keep it as it is, or leave it out.

    Returns
    -------
    list of Scenario

    Raises
    ------
    InputError
        A scenario without modes (``missing="error"``), or modes whose time step differs from
        the scenario's.
    """
    if missing not in ("error", "keep", "drop"):
        raise InputError("missing", f"unknown {missing!r}; valid: 'error', 'keep', 'drop'")
    out = []
    for i, s in enumerate(scenarios):
        modes = mapping.get((s.scenario_id, s.actor_id))
        if modes is None:
            if missing == "error":
                raise InputError(
                    "mapping", f"no modes for scenario {s.scenario_id!r}, actor {s.actor_id!r}", i
                )
            if missing == "keep":
                out.append(s)
            continue
        if abs(modes.dt - s.dt) > 1e-9:
            raise InputError(
                "mapping",
                f"scenario {s.key}: the modes' dt = {modes.dt:g} s differs from the scenario's "
                f"{s.dt:g} s",
                i,
            )
        out.append(s.replace(modes=modes))
    return out
