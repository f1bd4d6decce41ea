"""A run: every chosen method over a scenario set, streamed to an output folder.

Here are the scenario sets (:func:`load_scenario_set`), the chunks of work and :func:`run`,
which ties the settings, the rows, the executors and the store together. What one row holds
and how it is timed, the references, the ablation and the folder's layout live in the sibling
modules of :mod:`compare.harness`.

:func:`run` takes a scenario set (the built-in synthetic suite, an Argoverse 2 or
INTERACTION-format folder, or a saved ``.npz``) and a :class:`~compare.harness.config.RunConfig`,
and records, per scenario × method, one row of :data:`~compare.harness.store.RESULT_SCHEMA`: the
6 s trajectory and the tracked path, cross-track errors at the horizons, objective, status,
iterations, and the times. A failed scenario or method is a row with ``status="error"`` and its
``error``; the run goes on, and an interrupted run resumes where it stopped.

Parallel
--------
``workers=1`` runs in this process; ``workers=N`` uses a local process pool
(:class:`concurrent.futures.ProcessPoolExecutor`, ``spawn``); ``scheduler=ADDRESS`` (or a
:class:`distributed.Client`) sends the same chunks to a Dask cluster, and ``scheduler="local"``
to a ``distributed.LocalCluster`` started here. Each scenario's numbers depend on the scenario
and the settings only, so every way gives the same numbers.

Scale
-----
At most two chunks per worker are in flight and each is written as a part file when it
finishes, so the memory of a run does not grow with the number of scenarios beyond the
scenario set itself; :func:`compare.harness.store.gather` joins the parts window by window.
The manifest states the peak resident memory of this process and of every worker
(``machine.peak_rss``). A run killed at any point leaves whole parts only and resumes from them
to the numbers of an uninterrupted run.

Examples
--------
>>> import tempfile
>>> from compare.harness import RunConfig
>>> from compare.synthetic import synthetic_suite
>>> scenarios = synthetic_suite(count_per_kind=1)[:2]
>>> cfg = RunConfig(methods=("pp", "us_exact"), repeats=2, ablation=None)
>>> summary = run(scenarios, tempfile.mkdtemp(), cfg, progress=False)
>>> summary.rows, summary.errors
(4, 0)
"""

from __future__ import annotations

import contextlib
import sys
import time
import warnings
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from compare.harness import executors, store
from compare.harness.ablation import ablation_rows
from compare.harness.config import RunConfig
from compare.harness.references import alternating_gap, global_gap, global_indices
from compare.harness.timing import (
    WORKER,
    error_row,
    latency_pass,
    message,
    method_row,
    mode_choice,
)
from compare.lanes import assign_goals
from compare.methods import Method, Prepared, registry
from compare.scenario import Scenario, load_scenarios, save_scenarios
from us_core.errors import InputError, StitchError
from us_core.validation import check_bool, check_integer

__all__ = [
    "CASE_STUDY_MANEUVERS",
    "DATA_FORMATS",
    "LOADER_OPTIONS",
    "ChunkResult",
    "ChunkTask",
    "HarnessError",
    "RunSummary",
    "ScenarioSet",
    "load_scenario_set",
    "run",
    "run_chunk",
]

#: Maneuver classes shown as case studies, in this order (the first scenario of each).
CASE_STUDY_MANEUVERS = ("left", "right", "u-turn", "lane-change")


class HarnessError(StitchError):
    """The run could not complete (chunks lost to a crashed worker or a lost cluster)."""


# --------------------------------------------------------------------------------------------
# Scenario sets
# --------------------------------------------------------------------------------------------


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
        raise InputError("predictor", "and model both give the trajectories; pass one of them")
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


# --------------------------------------------------------------------------------------------
# Chunks of work
# --------------------------------------------------------------------------------------------


def _with_goal(scenario: Scenario, cfg: RunConfig) -> Scenario:
    if scenario.goal_choice == cfg.goal_choice:
        return scenario
    return assign_goals(scenario, cfg.goal_choice, params=cfg.params)  # type: ignore[arg-type]


#: What a chunk does on one scenario: (index, scenario, methods, ablation?, global?).
_Item = tuple[int, Scenario, tuple[str, ...], bool, bool]


@dataclass(frozen=True, eq=False)
class ChunkTask:
    """One unit of work: some scenarios and what remains to run on each.

    Attributes
    ----------
    chunk : int
        Sequence number (part files are named by the writer, not by it).
    items : list of (int, Scenario, tuple of str, bool, bool)
        ``(index, scenario, methods to run, run the ablation, run the global back-end)``.
    config : RunConfig
    plan : dict
        The ablation grids (:meth:`RunConfig.ablation_plan`).
    """

    chunk: int
    items: list[_Item]
    config: RunConfig
    plan: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class ChunkResult:
    """What a :class:`ChunkTask` gives back: its rows, how long it took [s], where it ran.

    ``peak_rss`` is the peak resident set size [bytes] of the process that ran it, when it
    finished (:func:`compare.harness.executors.peak_rss`).
    """

    chunk: int
    rows: list[dict[str, Any]]
    ablation: list[dict[str, Any]]
    scenarios: int
    elapsed: float
    worker: str
    peak_rss: int = 0


def run_chunk(task: ChunkTask) -> ChunkResult:
    """Run a chunk (in any process: it needs only its arguments); never raises for a scenario.

    Solvers' prints to stdout are dropped while it runs, and Python warnings raised by a method
    are kept on its row (``warnings``) instead of being printed.
    """
    with executors.quiet_stdout(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return _run_chunk(task)


def _scenario_rows(
    index: int, s: Scenario, names: Sequence[str], cfg: RunConfig, available: Mapping[str, Method]
) -> tuple[list[dict[str, Any]], list[tuple[dict[str, Any], Prepared | None]]]:
    """The rows of the methods ``names`` on ``s``; and those that ran, with their states."""
    rows: list[dict[str, Any]] = []
    ran: list[tuple[dict[str, Any], Prepared | None]] = []
    choice = mode_choice(s)  # once per scenario, outside every method's timer
    for name in names:
        executors.check_stop()  # an interrupted serial run stops between methods
        method = available.get(name)
        if method is None:
            rows.append(error_row(index, s, name, f"method {name!r} is not available here"))
            continue
        try:
            row, state = method_row(index, s, method, cfg, choice=choice)
            if name == "us_alternating" and cfg.gaps and state is not None:
                if row["status"] != store.ERROR:
                    alternating_gap(row, state, s, cfg)
        except Exception as e:  # a bug of the harness must not stop the run either
            row, state = error_row(index, s, name, message(e)), None
        rows.append(row)
        ran.append((row, state))
    return rows, ran


def _run_chunk(task: ChunkTask) -> ChunkResult:
    t0 = time.perf_counter()
    cfg = task.config
    available = registry()
    rows: list[dict[str, Any]] = []
    ablation: list[dict[str, Any]] = []
    for index, original, names, do_ablation, do_global in task.items:
        executors.check_stop()
        try:
            s = _with_goal(original, cfg)
        except Exception as e:
            text = f"goal choice {cfg.goal_choice}: {message(e)}"
            rows += [error_row(index, original, n, text) for n in names]
            continue
        scenario_rows, ran = _scenario_rows(index, s, names, cfg, available)
        rows += scenario_rows
        joint = [(r, st) for r, st in ran if r["method"].startswith("joint_")]
        if do_global and joint:
            try:
                global_gap(joint, s, cfg)
            except Exception as e:
                for r, _ in joint:
                    r.update(reference="global", reference_status=f"{store.ERROR}: {message(e)}")
        if do_ablation:
            ablation += ablation_rows(index, s, cfg, available, task.plan)
    elapsed = time.perf_counter() - t0
    return ChunkResult(
        task.chunk, rows, ablation, len(task.items), elapsed, WORKER, executors.peak_rss()
    )


def _todo(
    out: Path,
    scenarios: Sequence[Scenario],
    names: Sequence[str],
    plan: Mapping[str, Any],
    cfg: RunConfig,
) -> list[_Item]:
    """What is left to run on each scenario, given the parts already in ``out``."""
    done_pairs, done_ablation = store.done(out)
    ab_limit = len(scenarios) if cfg.ablation_limit is None else cfg.ablation_limit
    has_ablation = bool(plan)
    has_joint = any(n.startswith("joint_") for n in names)
    certify = global_indices(len(scenarios), cfg.global_limit) if has_joint else set()
    todo: list[_Item] = []
    for i, s in enumerate(scenarios):
        missing = tuple(n for n in names if (s.key, n) not in done_pairs)
        ablate = has_ablation and i < ab_limit and s.key not in done_ablation
        if missing or ablate:
            glob = i in certify
            todo.append(
                (i, s, missing, ablate, glob and any(m.startswith("joint_") for m in missing))
            )
    return todo


def _tasks(
    items: list[_Item],
    cfg: RunConfig,
    plan: Mapping[str, Mapping[str, Any]],
) -> Iterator[ChunkTask]:
    for n, start in enumerate(range(0, len(items), cfg.chunk_size)):
        yield ChunkTask(n, items[start : start + cfg.chunk_size], cfg, plan)


def _case_studies(scenarios: Sequence[Scenario], cfg: RunConfig) -> list[Scenario]:
    picked: list[Scenario] = []
    for maneuver in CASE_STUDY_MANEUVERS:
        for s in scenarios:
            if s.maneuver == maneuver and s.modes is not None:
                try:
                    picked.append(_with_goal(s, cfg))
                except Exception:  # shown only if usable; its rows say why
                    continue
                break
    if not picked and scenarios:
        try:
            picked = [_with_goal(scenarios[0], cfg)]
        except Exception:
            picked = []
    return picked


# --------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunSummary:
    """What :func:`run` did.

    Attributes
    ----------
    output : Path
    scenarios : int
        In the set.
    skipped : int
        Already on disk (a resumed run).
    ran : int
        Scenarios run now.
    rows, errors : int
        Result rows on disk in all, and those with ``status="error"``.
    elapsed : float
        Wall time [s].
    workers : int
        Local processes, or the workers of the Dask cluster.
    scheduler : str or None
    methods : tuple of str
    peak_rss : dict
        Peak resident set sizes [MiB]: ``driver_mb`` (this process), ``worker_max_mb`` and
        ``per_worker_mb`` (by ``host:pid``; this process too when it ran chunks).
    """

    output: Path
    scenarios: int
    skipped: int
    ran: int
    rows: int
    errors: int
    elapsed: float
    workers: int
    scheduler: str | None
    methods: tuple[str, ...]
    peak_rss: dict[str, Any] = field(default_factory=dict)


def run(
    scenarios: ScenarioSet | Sequence[Scenario],
    output: str | Path,
    config: RunConfig | None = None,
    *,
    workers: int = 1,
    scheduler: Any = None,
    threads_per_worker: int = 1,
    fresh: bool = False,
    progress: bool = True,
    callback: Callable[[ChunkResult], None] | None = None,
) -> RunSummary:
    """Run the methods of ``config`` over ``scenarios``, streaming rows to ``output``.

    Parameters
    ----------
    scenarios : ScenarioSet or sequence of Scenario
        The set (keys ``scenario_id/actor_id`` must be unique).
    output : path-like
        The output folder (created); its layout is in :mod:`compare.harness.store`.
    config : RunConfig, optional
        Default ``RunConfig()``.
    workers : int
        Local processes (1: this process); with ``scheduler="local"``, the Dask workers.
    scheduler : str or distributed.Client, optional
        A Dask scheduler address (or client), or ``"local"`` for a ``distributed.LocalCluster``
        of ``workers`` processes started here: the chunks go to that cluster instead. It is
        reached before anything in ``output`` is touched.
    threads_per_worker : int
        Threads of each worker of a ``"local"`` cluster.
    fresh : bool
        Delete the results of an earlier run in ``output`` first; otherwise a run of the same
        settings resumes and a different one is an error.
    progress : bool
        Show a progress bar with an ETA (tqdm, on stderr).
    callback : callable, optional
        Called with each :class:`ChunkResult` after it is written.

    Returns
    -------
    RunSummary

    Raises
    ------
    InputError
        Bad settings, duplicate scenario keys, an unreachable scheduler, or ``output`` holding a
        different run.
    HarnessError
        Chunks were lost (a worker crashed); the rows on disk are kept and a new run resumes.
    KeyboardInterrupt
        On Ctrl-C, at once (:mod:`compare.harness.executors`); the parts written are kept, the
        manifest states the peak memory so far, and a new run resumes.
    """
    start = time.perf_counter()
    cfg = RunConfig() if config is None else config
    if not isinstance(cfg, RunConfig):
        raise InputError("config", f"must be a RunConfig, got {type(cfg).__name__}")
    workers = check_integer("workers", workers, low=1)
    threads_per_worker = check_integer("threads_per_worker", threads_per_worker, low=1)
    if isinstance(scenarios, ScenarioSet):
        info, items_in = dict(scenarios.info), list(scenarios.scenarios)
    else:
        items_in = list(scenarios)
        info = {"kind": "given", "path": "", "description": f"{len(items_in)} given scenarios"}
        info["scenarios"] = len(items_in)
        labels = sorted({s.modes.predictor for s in items_in if s.modes is not None})
        info.update(predictor=", ".join(labels), predictor_model="given", skipped=None)
    if not items_in:
        raise InputError("scenarios", "is empty")
    keys = [s.key for s in items_in]
    if len(set(keys)) != len(keys):
        dup = next(k for k, n in Counter(keys).items() if n > 1)
        raise InputError("scenarios", f"keys must be unique; {dup!r} appears more than once")
    names = cfg.method_names()
    plan = cfg.ablation_plan(names)
    out = Path(output)
    with contextlib.ExitStack() as stack:
        client = None
        if scheduler is not None:
            # Reached first: a wrong address must not cost an earlier run's results (--fresh).
            client = stack.enter_context(
                executors.dask_client(scheduler, workers=workers, threads=threads_per_worker)
            )
        sched_name, where = _scheduler_names(scheduler, client)
        n_workers = workers if client is None else len(client.nthreads())
        manifest = {
            "version": store.MANIFEST_VERSION,
            "fingerprint": cfg.fingerprint(),
            "config": cfg.as_dict(),
            "methods": names,
            "descriptions": {n: registry()[n].description for n in names},
            "ablation": plan,
            "scenarios": len(items_in),
            "keys_sha256": store.keys_digest(items_in),
            "data_sha256": store.data_digest(items_in),
            "data": info,
            **store.environment(n_workers, where),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        if fresh:
            store.clear(out)
        elif (out / "run.json").is_file():
            store.check_resume(out, manifest)
            old = store.read_manifest(out)
            manifest["methods"] = list(dict.fromkeys(old.get("methods", []) + names))
            manifest["descriptions"] = {**old.get("descriptions", {}), **manifest["descriptions"]}
        out.mkdir(parents=True, exist_ok=True)
        store.write_manifest(out, manifest)
        if not (out / "case_studies.npz").is_file():
            picked = _case_studies(items_in, cfg)
            if picked:
                save_scenarios(out / "case_studies.npz", picked)

        todo = _todo(out, items_in, names, plan, cfg)
        skipped = len(items_in) - len(todo)
        lost, memory = _stream(
            out,
            todo,
            cfg,
            plan,
            manifest,
            skipped,
            len(items_in),
            workers=workers if client is None else 1,
            client=client,
            progress=progress,
            callback=callback,
        )
    latency_pass(out, items_in, names, cfg, progress=progress)  # alone: the pool is shut down
    rows, errors = store.gather(out)
    if lost:
        raise HarnessError(
            f"{len(lost)} chunk(s) lost ({lost[0]}); the rows on disk are kept, run again to resume"
        )
    return RunSummary(
        output=out,
        scenarios=len(items_in),
        skipped=skipped,
        ran=len(todo),
        rows=rows,
        errors=errors,
        elapsed=time.perf_counter() - start,
        workers=n_workers,
        scheduler=sched_name,
        methods=tuple(names),
        peak_rss=memory,
    )


def _scheduler_names(scheduler: Any, client: Any) -> tuple[str | None, str | None]:
    """What the summary calls the scheduler, and what the manifest says ran the chunks."""
    if scheduler is None:
        return None, None
    if isinstance(scheduler, str):
        name = scheduler
    else:
        name = str(getattr(getattr(scheduler, "scheduler", None), "address", None) or "dask client")
    threads = client.nthreads()
    per = "/".join(map(str, sorted(set(threads.values()))))
    cluster = type(getattr(client, "cluster", None)).__name__
    local = scheduler == executors.LOCAL_CLUSTER or cluster == "LocalCluster"
    kind = "Dask LocalCluster" if local else f"Dask at {name}"
    return name, f"{kind}: {len(threads)} worker(s) × {per} thread(s)"


def _stream(
    out: Path,
    todo: list[_Item],
    cfg: RunConfig,
    plan: Mapping[str, Mapping[str, Any]],
    manifest: dict[str, Any],
    skipped: int,
    total: int,
    *,
    workers: int,
    client: Any,
    progress: bool,
    callback: Callable[[ChunkResult], None] | None,
) -> tuple[list[str], dict[str, Any]]:
    """Run the chunks of ``todo`` and write each as it finishes; the lost ones, the memory.

    The peak memory of this process and of each worker is written into the manifest at the end,
    an interruption included.
    """
    writer = store.PartWriter(out)
    lost: list[str] = []
    workers_rss: dict[str, int] = {}
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(
            total=total,
            initial=skipped,
            unit="scenario",
            desc="us-compare",
            file=sys.stderr,
            dynamic_ncols=True,
        )
    stream = executors.execute(
        run_chunk,
        _tasks(todo, cfg, plan),
        workers=workers if len(todo) > cfg.chunk_size else 1,  # one chunk: no pool to start
        scheduler=client,
    )
    try:
        for task, result in stream:
            if isinstance(result, BaseException):
                lost.append(f"chunk {task.chunk}: {message(result)}")
            else:
                writer.write(result.rows, result.ablation)
                workers_rss[result.worker] = max(workers_rss.get(result.worker, 0), result.peak_rss)
                if callback is not None:
                    callback(result)
            if bar is not None:
                bar.update(len(task.items))
    finally:
        close = getattr(stream, "close", None)
        if close is not None:
            close()
        if bar is not None:
            bar.close()
        mib = 1 << 20
        memory = {
            "driver_mb": round(executors.peak_rss() / mib, 1),
            "worker_max_mb": round(max(workers_rss.values(), default=0) / mib, 1),
            "per_worker_mb": {w: round(b / mib, 1) for w, b in sorted(workers_rss.items())},
        }
        manifest["machine"]["peak_rss"] = memory
        store.write_manifest(out, manifest)
    return lost, memory
