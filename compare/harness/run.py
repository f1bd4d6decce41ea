"""A run: every chosen method over a scenario set, streamed to an output folder.

Here are :func:`run`, which ties the settings, the chunks, the executors and the store
together, and its :class:`RunSummary`. The scenario sets are :mod:`compare.harness.data`, the
chunks of work :mod:`compare.harness.chunks` (both re-exported here); what one row holds and how
it is timed, the references, the ablation and the folder's layout live in the other sibling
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
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from compare.harness import executors, store
from compare.harness.chunks import (
    CASE_STUDY_MANEUVERS,
    ChunkResult,
    ChunkTask,
    _case_studies,
    _Item,
    _tasks,
    _todo,
    run_chunk,
)
from compare.harness.config import RunConfig
from compare.harness.data import DATA_FORMATS, LOADER_OPTIONS, ScenarioSet, load_scenario_set
from compare.harness.timing import latency_pass, message
from compare.methods import registry
from compare.scenario import Scenario, save_scenarios
from us_core.errors import InputError, StitchError
from us_core.validation import check_integer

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


class HarnessError(StitchError):
    """The run could not complete (chunks lost to a crashed worker or a lost cluster)."""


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
