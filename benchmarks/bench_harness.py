"""Throughput of the comparison harness: scenarios per second per worker, per method.

Each method runs alone through :func:`compare.harness.run` over the built-in synthetic suite (56
scenarios) in one process, with one timed call per scenario and no warm-up, ablation, gaps or
latency pass (that pass runs in a fresh process of its own, whose start-up would dominate a
single method's figure): the harness's whole cost per scenario (goal choice, ``prepare`` with
the DTW mode choice, the method, pure pursuit, the cross-track errors, the streamed parquet
parts). Then every method together with the default settings but no ablation (the latency pass
included), on 1 and 2 local workers (spawned processes, so their start-up is in the wall
time), and optionally the README's main job
(``us-compare run`` with every default). Writes the ``harness`` section of BENCHMARKS.md.

Run: ``python -m benchmarks.bench_harness`` (``--quick``: 14 scenarios; ``--main-job``: also
time the default run).
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from benchmarks.common import machine, table, write_section
from compare import harness as R
from compare.methods import method_names


def _timed_run(
    scenarios: R.ScenarioSet, cfg: R.RunConfig, workers: int, folder: Path
) -> tuple[float, int, int]:
    shutil.rmtree(folder, ignore_errors=True)
    t0 = time.perf_counter()
    summary = R.run(scenarios, folder, cfg, workers=workers, progress=False, fresh=True)
    return time.perf_counter() - t0, summary.rows, summary.errors


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 variants per kind (14 scenarios)")
    ap.add_argument("--main-job", action="store_true", help="also time the default run")
    args = ap.parse_args()
    data = R.load_scenario_set(suite_size=2 if args.quick else None)
    n = len(data.scenarios)
    tmp = Path(tempfile.mkdtemp(prefix="bench-harness-"))
    try:
        warm = R.RunConfig(repeats=1, warmup=0, ablation=None, gaps=False, global_limit=0)
        R.run(data.scenarios[:2], tmp / "warm", warm, progress=False, fresh=True)  # imports
        rows = []
        for name in method_names():
            cfg = R.RunConfig(
                methods=(name,),
                repeats=1,
                warmup=0,
                ablation=None,
                gaps=False,
                global_limit=0,
                latency_limit=0,  # no latency pass: its fresh process would be most of it
            )
            wall, _, errors = _timed_run(data, cfg, 1, tmp / name)
            rows.append([name, f"{n / wall:.1f}", f"{1e3 * wall / n:.1f}", errors])
            print(f"{name:16s} {n / wall:7.1f} scenarios/s  ({errors} failed)")
        cfg = R.RunConfig(ablation=None, global_limit=0)
        whole = []
        for workers in (1, 2):
            wall, nrows, errors = _timed_run(data, cfg, workers, tmp / f"all-{workers}")
            whole.append(
                [
                    workers,
                    f"{wall:.1f}",
                    f"{n / wall:.2f}",
                    f"{n / wall / workers:.2f}",
                    f"{nrows - errors}/{nrows}",
                ]
            )
            print(f"all methods, {workers} worker(s): {wall:.1f} s, {n / wall:.2f} scenarios/s")
        body = [
            "## Comparison harness (`benchmarks/bench_harness.py`)",
            "",
            machine(),
            "",
            f"Built-in synthetic suite, {n} scenarios. Per method alone, one process, one timed "
            "call per scenario (no warm-up, ablation, gap measurement or latency pass, which "
            "runs in a fresh process of its own): the harness's whole "
            "cost per scenario — goal choice, `prepare` (validation, DTW mode choice), the "
            "method, pure pursuit, cross-track errors, streaming the parquet parts.",
            "",
            table(["method", "scenarios/s per worker", "ms per scenario", "failed"], rows),
            "",
            "Every method together, default latency settings (1 warm-up + up to 5 timed calls "
            "per scenario and method), the exact-vs-alternating gaps on, no ablation and no "
            "global certificate; workers are spawned processes (start-up included), and so is "
            "the latency pass's process:",
            "",
            table(
                ["workers", "wall [s]", "scenarios/s", "scenarios/s per worker", "results ok"],
                whole,
            ),
        ]
        if args.main_job:
            t0 = time.perf_counter()
            main_data = R.load_scenario_set()
            summary = R.run(
                main_data,
                tmp / "main",
                R.RunConfig(),
                workers=os.cpu_count() or 1,
                progress=False,
                fresh=True,
            )
            from compare.report import write_report

            write_report(tmp / "main")
            wall = time.perf_counter() - t0
            body += [
                "",
                "The README's main job (`us-compare run`, every default: "
                f"{len(main_data.scenarios)} scenarios, {len(summary.methods)} methods, "
                "ablation, gaps, global certificate "
                f"on 4 scenarios, report) on {os.cpu_count()} workers: {wall:.0f} s.",
            ]
            print(f"main job: {wall:.1f} s")
        write_section("harness", "\n".join(body))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
