"""The comparison harness: every chosen method over a scenario set, streamed to disk.

This package holds the run and what it writes; the methods, the metrics and the scenarios are
in the rest of :mod:`compare`, the report that reads a run in :mod:`compare.report`.

- :mod:`~compare.harness.config`: :class:`RunConfig` and :class:`AblationGrid`, the settings;
- :mod:`~compare.harness.timing`: a method's row (mode choice once per scenario, prepare, run,
  audit, goal fit) and the latency pass (the method and its tracking timed apart, first calls
  apart, in one process of its own);
- :mod:`~compare.harness.references`: the gaps to the exact optimum and the global optimum;
- :mod:`~compare.harness.ablation`: the parameter grids, one row per cell;
- :mod:`~compare.harness.store`: the schemas, the parts, the manifest, resuming, gathering;
- :mod:`~compare.harness.executors`: this process, a local process pool, or Dask;
- :mod:`~compare.harness.data`: scenario sets (the suite, real data, saved or exported windows);
- :mod:`~compare.harness.chunks`: chunks of work, what is left to run, one chunk in any process;
- :mod:`~compare.harness.run`: :func:`run`, the chunks executed and streamed to the store.
"""

from compare.harness.config import AblationGrid, RunConfig
from compare.harness.references import global_indices
from compare.harness.run import (
    ChunkResult,
    ChunkTask,
    HarnessError,
    RunSummary,
    ScenarioSet,
    load_scenario_set,
    run,
    run_chunk,
)
from compare.harness.store import (
    ABLATION_SCHEMA,
    DETERMINISTIC_COLUMNS,
    OK_STATUSES,
    RESULT_SCHEMA,
    SAME_POINT,
    TIMING_COLUMNS,
    VOLATILE_COLUMNS,
    WAYPOINT_LABELS,
    environment,
    gather,
    read_manifest,
)

__all__ = [
    "ABLATION_SCHEMA",
    "DETERMINISTIC_COLUMNS",
    "OK_STATUSES",
    "RESULT_SCHEMA",
    "SAME_POINT",
    "TIMING_COLUMNS",
    "VOLATILE_COLUMNS",
    "WAYPOINT_LABELS",
    "AblationGrid",
    "ChunkResult",
    "ChunkTask",
    "HarnessError",
    "RunConfig",
    "RunSummary",
    "ScenarioSet",
    "environment",
    "gather",
    "global_indices",
    "load_scenario_set",
    "read_manifest",
    "run",
    "run_chunk",
]
