"""Scenario sets of a run: the built-in suite, real data folders, saved or exported windows.

Here are :func:`load_scenario_set` and :class:`ScenarioSet` (the scenarios, with a model's or a
predictor's modes, and what they are), the data formats and the loader options it passes on.
The loaders themselves are :mod:`compare.loaders`; running the set is :mod:`compare.harness.run`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from compare.scenario import Scenario, load_scenarios
from us_core.errors import InputError
from us_core.validation import check_bool, check_integer

__all__ = ["DATA_FORMATS", "LOADER_OPTIONS", "ScenarioSet", "load_scenario_set"]


@dataclass(frozen=True, eq=False)
class ScenarioSet:
    """Scenarios and what they are.

    Attributes
    ----------
    scenarios : list of Scenario
    info : dict
        ``kind`` (``"synthetic"``, ``"av2"``, ``"interaction"``, ``"npz"`` or ``"given"``),
        ``path``, ``description``, ``scenarios``, ``skipped`` (the loader's summary),
        ``predictor`` (what reports call it, ``"learned"``) and ``predictor_model``.
    """

    scenarios: list[Scenario]
    info: dict[str, Any]


#: Data formats :func:`load_scenario_set` reads.
DATA_FORMATS = {
    "synthetic": "the built-in synthetic suite (default, no path)",
    "av2": "Argoverse 2: motion-forecasting scenario folders (scenario_*.parquet + "
    "log_map_archive_*.json) or sensor logs (annotations.feather + city_SE3_egovehicle.feather "
    "+ map/)",
    "interaction": "INTERACTION format: recorded_trackfiles/<scene>/vehicle_tracks_*.csv + "
    "maps/<scene>.osm (lanelet2)",
    "windows": "windows written by `us-compare export` (.parquet; compare.export)",
    "npz": "scenarios saved by compare.scenario.save_scenarios (.npz)",
}

#: Options of the real-data loaders (:func:`compare.loaders.load_av2`,
#: :func:`compare.loaders.load_interaction`) that :func:`load_scenario_set` passes on, and the
#: formats that take each.
LOADER_OPTIONS = {
    "window_stride": ("av2", "interaction"),
    "min_travel": ("av2", "interaction"),
    "lane_radius": ("av2", "interaction"),
    "max_distance": ("av2", "interaction"),
    "max_heading": ("av2", "interaction"),
    "max_candidates": ("av2", "interaction"),
    "back_distance": ("av2", "interaction"),
    "include_ego": ("av2",),
    "map_path": ("interaction",),
}


def _detect(path: Path) -> str:
    from compare.export import is_windows_file

    if path.is_file():
        if path.suffix == ".npz":
            return "npz"
        if is_windows_file(path):
            return "windows"
        if path.suffix in (".parquet", ".feather", ".json"):
            return "av2"
        if path.suffix == ".csv":
            return "interaction"
        raise InputError(
            "data", f"{path}: unknown file type; valid: .npz, a windows .parquet, or a data folder"
        )
    if any(path.rglob("scenario_*.parquet")) or any(path.rglob("annotations.feather")):
        return "av2"
    if any(path.rglob("*.osm")) or any(path.rglob("vehicle_tracks_*.csv")):
        return "interaction"
    raise InputError(
        "data",
        f"{path}: no Argoverse 2 (scenario_*.parquet, annotations.feather) or INTERACTION "
        "(vehicle_tracks_*.csv, *.osm) data found",
    )


def _loader_options(kind: str, options: Mapping[str, Any] | None) -> dict[str, Any]:
    given = dict(options or {})
    unknown = sorted(set(given) - set(LOADER_OPTIONS))
    if unknown:
        raise InputError(
            "loader_options", f"unknown {', '.join(unknown)}; valid: {', '.join(LOADER_OPTIONS)}"
        )
    for name in given:
        if kind not in LOADER_OPTIONS[name]:
            takes = " and ".join(LOADER_OPTIONS[name])
            raise InputError(name, f"applies to {takes} data only, not to {kind}")
    return given


def load_scenario_set(
    data: str | Path | None = None,
    *,
    kind: str = "auto",
    seed: int = 0,
    suite_size: int | None = None,
    limit: int | None = None,
    model: str | Path | None = None,
    loader_options: Mapping[str, Any] | None = None,
    predict: bool = True,
    predictor: Any = None,
) -> ScenarioSet:
    """The scenarios of a run, with short-term trajectories.

    Parameters
    ----------
    data : path-like, optional
        An Argoverse 2 or INTERACTION-format folder (or file in one), a windows file of
        :mod:`compare.export`, or a ``.npz`` of saved scenarios; None: the built-in synthetic
        suite.
    kind : {"auto", "synthetic", "av2", "interaction", "windows", "npz"}
        The format (``"auto"``: from the path, :data:`DATA_FORMATS`).
    seed : int
        Seed of the synthetic suite.
    suite_size : int, optional
        Variants per kind of the synthetic suite (default 8, 56 scenarios).
    limit : int, optional
        Keep the first this many scenarios.
    model : path-like, optional
        A file of a user's model output (schema in :mod:`compare.model_file`), keyed by the
        windows of this data (``us-compare export``): its modes replace the scenarios' own, and
        the windows it has no row for are left out (``info["model_missing"]`` counts them).
    loader_options : mapping, optional
        Options of the real-data loaders (:data:`LOADER_OPTIONS`), e.g. ``window_stride``,
        ``min_travel``, ``lane_radius``.
    predict : bool
        Give the scenarios short-term trajectories (False: leave those without modes None, as
        an export does).
    predictor : str, path-like or Predictor, optional
        The short-term predictor of every scenario (:func:`compare.predictors.attach`):
        ``"kinematic"``, a registered name to cross-fit on the data (``"knn"``), a predictor
        file (refused when its training windows overlap these) or a fitted predictor. None:
        the scenarios keep their own modes, and get the kinematic predictor's where they have
        none. Not with ``model``.

    Returns
    -------
    ScenarioSet
        With modes; ``info`` names the predictor and holds its calibration on these scenarios.

    Raises
    ------
    InputError
        A missing path, an unknown format, a loader option for a format that has none, no
        scenario, a bad file (named by the loader), or a model file with keys that no window
        has (named ``model``).
    """
    # The loaders, the suite and the predictor are imported here, not with the module: they pull
    # in scipy.signal, and the worker processes that import this module never load data.
    from compare import loaders
    from compare.export import read_windows
    from compare.predictors import attach
    from compare.synthetic import synthetic_suite

    kinds = ("auto", *DATA_FORMATS)
    if kind not in kinds:
        raise InputError("kind", f"unknown {kind!r}; valid: {', '.join(kinds)}")
    if limit is not None:
        limit = check_integer("limit", limit, low=1)
    if model is not None and predictor is not None:
        raise InputError("predictor", "not with model: both give the trajectories; pass one")
    predict = check_bool("predict", predict)
    skipped = None
    options: dict[str, Any] = {}
    if data is None or kind == "synthetic":
        if data is not None:
            raise InputError("data", "the synthetic suite takes no path")
        options = _loader_options("synthetic", loader_options)
        if suite_size is None:
            scenarios = synthetic_suite(seed, with_modes=False)
        else:
            scenarios = synthetic_suite(
                seed,
                count_per_kind=check_integer("suite_size", suite_size, low=1),
                with_modes=False,
            )
        kind, where = "synthetic", ""
        description = f"built-in synthetic suite (seed {seed}, {len(scenarios)} scenarios)"
    else:
        if suite_size is not None:
            raise InputError("suite_size", "applies to the synthetic suite only, not with data")
        path = Path(data).expanduser()
        if not path.exists():
            raise InputError("data", f"{path} does not exist")
        if kind == "auto":
            kind = _detect(path)
        options = _loader_options(kind, loader_options)
        where = str(path.resolve())
        if kind == "npz":
            scenarios = load_scenarios(path)
            description = f"saved scenarios {path.name}"
        elif kind == "windows":
            scenarios = read_windows(path)
            description = f"exported windows {path.name}"
        else:
            load = loaders.load_av2 if kind == "av2" else loaders.load_interaction
            scenarios, report = load(path, **options)
            skipped = report.summary()
            name = "Argoverse 2" if kind == "av2" else "INTERACTION-format"
            description = f"{name} data in {path}"
    model_name = "given"
    missing_model = 0
    if model is not None:
        scenarios, missing_model, model_name = _with_model(scenarios, model)
    if limit is not None:
        scenarios = scenarios[:limit]
    if not scenarios:
        extra = f" ({skipped})" if skipped else ""
        raise InputError("data", f"no scenario in {where or kind}{extra}")
    labels = sorted({s.modes.predictor for s in scenarios if s.modes is not None})
    predicted: dict[str, Any] = {"predictor": ", ".join(labels), "predictor_model": model_name}
    if predict:
        scenarios, predicted = attach(scenarios, predictor, given=model_name)
    info = {
        "kind": kind,
        "path": where,
        "description": description,
        "scenarios": len(scenarios),
        "skipped": skipped,
        "loader_options": options,
        "model_missing": missing_model,
        **predicted,
        "maneuvers": _counts(s.maneuver or "unknown" for s in scenarios),
        "goal_choice_given": _counts(s.goal_choice for s in scenarios),
    }
    return ScenarioSet(list(scenarios), info)


def _with_model(
    scenarios: Sequence[Scenario], model: str | Path
) -> tuple[list[Scenario], int, str]:
    """The windows with the model's modes, how many lack a model row, and the model's name.

    Raises
    ------
    InputError
        ``model``: a bad file (the reader's message), or keys that no window has.
    """
    from compare.model_file import attach_modes, read_model_output

    path = Path(model)
    if not path.is_file():
        raise InputError("model", f"no model output file at {path}")
    try:
        mapping = read_model_output(path)
    except InputError as e:
        raise InputError("model", str(e)) from e
    windows = {(s.scenario_id, s.actor_id) for s in scenarios}
    stray = [k for k in mapping if k not in windows]
    if stray:
        raise InputError(
            "model",
            f"{path.name}: {len(stray)} of its {len(mapping)} (scenario, actor) keys match no "
            f"window, e.g. scenario {stray[0][0]!r}, actor {stray[0][1]!r}; a model file is "
            "keyed by the windows `us-compare export` writes for the same data and loader "
            "options",
        )
    try:
        kept = attach_modes(scenarios, mapping, missing="drop")
    except InputError as e:
        raise InputError("model", str(e)) from e
    lacking = len(scenarios) - len(kept)
    name = f"{path.name} ({len(kept)} of {len(scenarios)} windows; {lacking} without a model row)"
    return kept, lacking, name


def _counts(values: Iterable[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for v in values:
        out[v] = out.get(v, 0) + 1
    return dict(sorted(out.items()))
