"""``us-compare``: the comparison harness on the command line.

Here are the commands, their options and exit statuses; the settings are checked, and the run
carried out, by :mod:`compare.harness`, and the report written by :mod:`compare.report`.

Subcommands:

- ``us-compare run``: run the methods over a scenario set (default: the built-in synthetic
  suite) and write the report (``./report`` by default);
- ``us-compare report``: re-render the report from the results of a run;
- ``us-compare list``: the methods, the joint back-ends installed and the data formats.

Exit status: 0 when the report is written and some result succeeded, 1 when nothing succeeded
or work was lost (a crashed worker; run again to resume), 2 for bad arguments (one line on
stderr, no traceback), 130 when interrupted (run again to resume).

The console script ``us-compare`` is :func:`main`; ``python -m compare`` is the same.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click

from us_core import StitchParams
from us_core.errors import InputError, StitchError

__all__ = ["cli", "main"]

PROG = "us-compare"


def _fail(message: str) -> None:
    click.echo(f"{PROG}: error: {message}", err=True)


def _floats(text: str, name: str) -> tuple[float, ...]:
    try:
        values = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise InputError(name, f"must be comma-separated numbers, got {text!r}") from None
    if not values:
        raise InputError(name, f"must list at least one number, got {text!r}")
    return values


def _radii(text: str) -> tuple[float | None, ...]:
    out: list[float | None] = []
    for x in text.split(","):
        x = x.strip().lower()
        if not x:
            continue
        if x in ("none", "off", "0"):
            out.append(None)
        else:
            out.append(_floats(x, "--ablation-turn-radius")[0])
    if not out:
        raise InputError("--ablation-turn-radius", f"must list radii or none, got {text!r}")
    return tuple(out)


def _method_list(methods: str, exclude: str) -> tuple[str, ...] | None:
    from compare.methods import registry

    names = [m.strip() for m in methods.split(",") if m.strip()]
    dropped = {m.strip() for m in exclude.split(",") if m.strip()}
    available = list(registry())
    unknown = sorted(dropped - set(available))
    if unknown:
        raise InputError(
            "--exclude", f"unknown {', '.join(unknown)}; available: {', '.join(available)}"
        )
    if not names or names == ["all"]:
        if not dropped:
            return None
        names = available
    kept = tuple(m for m in names if m not in dropped)
    if not kept:
        raise InputError("--methods", "no method left to run")
    return kept


_DATA_HELP = (
    "Scenarios to run on: an Argoverse 2 folder (motion-forecasting scenarios or sensor logs), "
    "an INTERACTION-format folder (recorded_trackfiles/ + maps/), a file in one, or a .npz of "
    "saved scenarios. Default: the built-in synthetic suite (56 scenes like the paper's case "
    "studies)."
)


@click.group(
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
    epilog="Exit status: 0 report written, 1 nothing succeeded or work lost (run again to "
    "resume), 2 bad arguments, 130 interrupted (run again to resume).",
)
@click.version_option(package_name="us-stitch", prog_name=PROG)
def cli() -> None:
    """Compare uncertainty-aware stitching with its baselines and the joint program.

    Accuracy (cross-track error) and latency of the paper's method (Yalamanchi et al., IEEE IV
    2020), its baselines and the joint program of the formulations package, in one report.
    """


@cli.command("run")
@click.option("--data", type=click.Path(path_type=Path), default=None, help=_DATA_HELP)
@click.option(
    "--format",
    "data_format",
    type=click.Choice(["auto", "av2", "interaction", "npz"]),
    default="auto",
    show_default=True,
    help="Format of --data (auto: from the folder's files).",
)
@click.option(
    "--model",
    type=click.Path(path_type=Path),
    default=None,
    help="Your own model's short-term trajectories (parquet or CSV; schema in "
    "compare/model_file.py) for the scenarios of --data: they replace the built-in predictor's, "
    "and scenarios the file does not cover are left out.",
)
@click.option(
    "--suite-size",
    type=click.IntRange(min=1),
    default=None,
    help="Variants per kind of the synthetic suite (7 kinds; default 8, 56 scenarios).",
)
@click.option(
    "--limit", type=click.IntRange(min=1), default=None, help="Run the first N scenarios only."
)
@click.option(
    "--methods",
    default="all",
    show_default=True,
    help="Comma-separated methods to run (see `us-compare list`), or all.",
)
@click.option("--exclude", default="", help="Comma-separated methods to leave out.")
@click.option(
    "--horizons",
    default="1,2,3,4,5,6",
    show_default=True,
    help="Horizons [s] of the cross-track error, multiples of 0.1 s up to 6 s.",
)
@click.option(
    "--lambda0",
    type=float,
    default=StitchParams.lambda0,
    show_default=True,
    help="λ0 [1/m²]: base weight of the goal term.",
)
@click.option(
    "--alpha",
    type=float,
    default=StitchParams.alpha,
    show_default=True,
    help="α: compatibility threshold of the breakaway, in (0, 1].",
)
@click.option(
    "--iterations",
    type=int,
    default=StitchParams.iterations,
    show_default=True,
    help="M: iterations of the alternating method.",
)
@click.option(
    "--projection",
    type=click.Choice(["mahalanobis", "euclidean"]),
    default=StitchParams.projection,
    show_default=True,
    help="Distance of the compatibility score (euclidean: the paper's onboard shortcut).",
)
@click.option(
    "--smoothness",
    type=float,
    default=None,
    help="w_smooth [1/m²] of the joint program (default: the methods' default, 1.0).",
)
@click.option(
    "--turn-radius",
    type=float,
    default=None,
    help="Turn radius R [m] of the joint program, for back-ends that handle one (casadi); "
    "default: the actor's (5 m, 10 m for large vehicles). The QP back-ends (osqp, cvxpy) "
    "solve without one.",
)
@click.option(
    "--goal-choice",
    type=click.Choice(["oracle", "compatibility"]),
    default="oracle",
    show_default=True,
    help="The goal lane: the oracle (the candidate closest to the ground truth, as the paper) "
    "or the most compatible candidate (no ground truth used).",
)
@click.option(
    "--seed",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Seed of the synthetic suite; the same seed gives the same numbers.",
)
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=None,
    help="Local worker processes (default: the number of CPUs; 1 runs in this process).",
)
@click.option(
    "--scheduler",
    default=None,
    metavar="ADDRESS",
    help="Send the work to a Dask cluster at this scheduler address (e.g. tcp://host:8786) "
    "instead of local processes; the workers need this package installed.",
)
@click.option(
    "--output",
    "-o",
    type=click.Path(path_type=Path, file_okay=False),
    default=Path("report"),
    show_default=True,
    help="Output folder (the report, results.parquet, summary.json, the streamed parts).",
)
@click.option(
    "--fresh",
    is_flag=True,
    help="Delete an earlier run's results in --output first (default: resume it, skipping "
    "the scenario × method pairs already on disk).",
)
@click.option(
    "--ablation/--no-ablation",
    default=True,
    show_default=True,
    help="Run the ablation grids: (λ0, α) of the paper's method (when us_alternating runs) "
    "and (w_smooth, R) of the joint program (when a joint method runs).",
)
@click.option(
    "--ablation-limit",
    type=click.IntRange(min=1),
    default=None,
    help="Run the ablation on the first N scenarios only (default: all).",
)
@click.option(
    "--ablation-lambda0",
    default="0.05,0.15,0.3,0.55,1,2",
    show_default=True,
    help="λ0 values of the ablation grid.",
)
@click.option(
    "--ablation-alpha",
    default="0.1,0.3,0.5,0.7,0.9",
    show_default=True,
    help="α values of the ablation grid.",
)
@click.option(
    "--ablation-smoothness",
    default="0,1,10",
    show_default=True,
    help="w_smooth values of the joint ablation grid.",
)
@click.option(
    "--ablation-turn-radius",
    default="none,5,10",
    show_default=True,
    help="Turn radii [m] of the joint ablation grid (none: no limit).",
)
@click.option(
    "--repeats",
    type=click.IntRange(min=1),
    default=5,
    show_default=True,
    help="Timed calls of each method per scenario (latency p50/p95/p99 over all of them).",
)
@click.option(
    "--warmup",
    type=click.IntRange(min=0),
    default=1,
    show_default=True,
    help="Untimed calls before the timed ones.",
)
@click.option(
    "--latency-budget",
    type=click.FloatRange(min=0, min_open=True),
    default=0.2,
    show_default=True,
    help="Stop repeating a method on a scenario after this many seconds of timed calls.",
)
@click.option(
    "--gaps/--no-gaps",
    default=True,
    show_default=True,
    help="Measure the alternating method's gap to the exact per-waypoint optimum.",
)
@click.option(
    "--global-limit",
    type=click.IntRange(min=0),
    default=4,
    show_default=True,
    help="Certify the joint heuristics with the global (MIQP) back-end on the first N "
    "scenarios (slow; 0: off).",
)
@click.option(
    "--chunk-size",
    type=click.IntRange(min=1),
    default=4,
    show_default=True,
    help="Scenarios per task and per streamed part file.",
)
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
def run_command(**o: Any) -> int:
    """Run the methods over a scenario set and write the report."""
    from compare import harness
    from compare.report import write_report

    start = time.perf_counter()
    params = StitchParams(
        lambda0=o["lambda0"],
        alpha=o["alpha"],
        iterations=o["iterations"],
        projection=o["projection"],
    )
    grid = None
    if o["ablation"]:
        grid = harness.AblationGrid(
            lambda0=_floats(o["ablation_lambda0"], "--ablation-lambda0"),
            alpha=_floats(o["ablation_alpha"], "--ablation-alpha"),
            smoothness=_floats(o["ablation_smoothness"], "--ablation-smoothness"),
            turn_radius=_radii(o["ablation_turn_radius"]),
        )
    config = harness.RunConfig(
        methods=_method_list(o["methods"], o["exclude"]),
        horizons=_floats(o["horizons"], "--horizons"),
        params=params,
        smoothness=o["smoothness"],
        turn_radius=o["turn_radius"],
        goal_choice=o["goal_choice"],
        seed=o["seed"],
        repeats=o["repeats"],
        warmup=o["warmup"],
        latency_budget=o["latency_budget"],
        gaps=o["gaps"],
        global_limit=o["global_limit"],
        ablation=grid,
        ablation_limit=o["ablation_limit"],
        chunk_size=o["chunk_size"],
    )
    names = config.method_names()  # bad names fail here, before any loading
    if o["data"] is not None and o["suite_size"] is not None:
        raise InputError("--suite-size", "applies to the synthetic suite only, not with --data")
    data = harness.load_scenario_set(
        o["data"],
        kind=o["data_format"],
        seed=o["seed"],
        suite_size=o["suite_size"],
        limit=o["limit"],
        model=o["model"],
    )
    workers = o["workers"] or os.cpu_count() or 1
    if not o["quiet"]:
        where = o["scheduler"] or (f"{workers} local workers" if workers > 1 else "1 process")
        click.echo(
            f"{PROG}: {data.info['description']}: {len(data.scenarios)} scenarios × "
            f"{len(names)} methods on {where} → {o['output']}/",
            err=True,
        )
    summary = harness.run(
        data,
        o["output"],
        config,
        workers=workers,
        scheduler=o["scheduler"],
        fresh=o["fresh"],
        progress=not o["quiet"],
    )
    paths = write_report(o["output"])
    return _finish(summary, paths, time.perf_counter() - start)


def _headline(summary_json: Path) -> tuple[str, int]:
    import json

    s = json.loads(summary_json.read_text())
    h = s["horizons"]
    methods = s["methods"]
    ok = sum(m["succeeded"] for m in methods.values())
    ranked = s["ranking"]["subsets"]["all"]["methods"]  # where every method succeeded
    cte = {
        name: m["mean"][-1] for name, m in ranked.items() if m["mean"] and m["mean"][-1] is not None
    }
    parts = []
    if cte:
        best = min(cte, key=lambda k: cte[k])
        parts.append(f"best CTE at {h[-1]:g} s: {best} {cte[best]:.2f} m")
        if "us_alternating" in cte and best != "us_alternating":
            parts.append(f"us_alternating {cte['us_alternating']:.2f} m")
    return ", ".join(parts), ok


def _finish(summary: Any, paths: dict[str, Path], elapsed: float) -> int:
    headline, ok = _headline(paths["summary"])
    resumed = f" ({summary.skipped} already on disk)" if summary.skipped else ""
    line = (
        f"{PROG}: {summary.scenarios} scenarios × {len(summary.methods)} methods in "
        f"{elapsed:.1f} s{resumed}: {ok}/{summary.rows} results ok, {summary.errors} failed"
        f"{'; ' + headline if headline else ''}; report: {paths['html']}"
    )
    click.echo(line)
    return 0 if ok > 0 else 1


@cli.command("report")
@click.option(
    "--output",
    "-o",
    type=click.Path(path_type=Path, file_okay=False),
    default=Path("report"),
    show_default=True,
    help="The output folder of a run (it holds run.json and the results).",
)
@click.option("--no-figures", is_flag=True, help="Tables only (faster).")
def report_command(output: Path, no_figures: bool) -> int:
    """Re-render the report (summary.json, report.html, report.md, figures) from the results."""
    from compare.report import write_report

    if not output.is_dir():
        raise InputError("--output", f"{output} is not a folder")
    paths = write_report(output, figures=not no_figures)
    headline, ok = _headline(paths["summary"])
    click.echo(f"{PROG}: report re-rendered: {ok} results ok; {headline}; {paths['html']}")
    return 0 if ok > 0 else 1


@cli.command("list")
def list_command() -> int:
    """List the methods, the joint back-ends (installed or not) and the data formats."""
    from compare.harness.run import DATA_FORMATS
    from compare.methods import registry
    from formulations import registry as backends

    methods = registry()
    width = max(len(m) for m in methods)
    click.echo("Methods (--methods):")
    for name, m in methods.items():
        click.echo(f"  {name:<{width}}  {m.description}")
    click.echo("")
    click.echo("Joint back-ends (formulations):")
    installed = set(backends.available_backends())
    for name, b in backends.BACKENDS.items():
        caps = [c for c in ("qp", "nlp", "integer", "warm_start", "plugins") if getattr(b, c)]
        state = "installed" if name in installed else "missing: pip install " + " ".join(b.requires)
        click.echo(f"  {name:<8} {state:<10} [{', '.join(caps)}]  {b.description}")
    click.echo("  (global certifies the joint heuristics' gap: --global-limit)")
    click.echo("")
    click.echo("Data formats (--data):")
    for name, text in DATA_FORMATS.items():
        click.echo(f"  {name:<12} {text}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (the console script's entry point)."""
    from compare.harness import HarnessError

    try:
        rv = cli.main(
            args=list(argv) if argv is not None else None, prog_name=PROG, standalone_mode=False
        )
    except click.exceptions.Exit as e:
        return int(e.exit_code)
    except (click.Abort, KeyboardInterrupt):
        _fail("interrupted; the results on disk are kept: run the same command again to resume")
        return 130
    except click.ClickException as e:
        _fail(e.format_message().replace("\n", " "))
        return int(e.exit_code) if e.exit_code else 2
    except HarnessError as e:
        _fail(str(e))
        return 1
    except (InputError, StitchError, FileNotFoundError, NotADirectoryError) as e:
        _fail(str(e).replace("\n", " "))
        return 2
    return rv if isinstance(rv, int) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
