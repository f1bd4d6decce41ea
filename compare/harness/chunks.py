"""Chunks of work: what is left to run on each scenario, and one chunk run in any process.

Here are :class:`ChunkTask` and :class:`ChunkResult` (what goes to a worker and comes back),
:func:`run_chunk` (the rows of a chunk's scenarios, gaps, global certificates and ablation),
the resume plan and the case studies. Executing the chunks and writing them is
:mod:`compare.harness.run`; one row and its timing is :mod:`compare.harness.timing`.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from compare.harness import executors, store
from compare.harness.ablation import ablation_rows
from compare.harness.config import RunConfig
from compare.harness.references import alternating_gap, global_gap, global_indices
from compare.harness.timing import WORKER, error_row, message, method_row, mode_choice, with_goal
from compare.methods import Method, Prepared, registry
from compare.scenario import Scenario

__all__ = ["CASE_STUDY_MANEUVERS", "ChunkResult", "ChunkTask", "run_chunk"]

#: Maneuver classes shown as case studies, in this order (the first scenario of each).
CASE_STUDY_MANEUVERS = ("left", "right", "u-turn", "lane-change")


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
            s = with_goal(original, cfg)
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
                    picked.append(with_goal(s, cfg))
                except Exception:  # shown only if usable; its rows say why
                    continue
                break
    if not picked and scenarios:
        try:
            picked = [with_goal(scenarios[0], cfg)]
        except Exception:
            picked = []
    return picked
