"""``us-compare``: the comparison harness on the command line.

Here are the commands, their options and exit statuses; the settings are checked, and the run
carried out, by :mod:`compare.harness`, and the report written by :mod:`compare.report`.

Subcommands:

- ``us-compare run``: run the methods over a scenario set (default: the built-in synthetic
  suite) and write the report (``./report`` by default);
- ``us-compare train``: fit a short-term predictor on a data set's windows and write it to a
  file, which ``us-compare run --predictor FILE`` then uses;
- ``us-compare report``: re-render the report from the results of a run;
- ``us-compare export``: write the windows a model predicts on (:mod:`compare.export`), to be
  given back as ``run --model`` (:mod:`compare.model_file`);
- ``us-compare list``: the methods (plug-ins included), the joint back-ends installed and the
  data formats.

An error names the option it is about (``--horizons[0]: must be multiples of 0.1 s …``) and
is found before anything in the output folder changes (``--fresh`` included).

Exit status: 0 when the report is written and some result succeeded, 1 when nothing succeeded
or work was lost (a crashed worker; run again to resume), 2 for bad arguments (one line on
stderr, no traceback), 130 when interrupted by Ctrl-C, at once, whatever solver runs, with the
parts written kept (run again to resume).

The console script ``us-compare`` is :func:`main`; ``python -m compare`` is the same.
"""

from __future__ import annotations

import contextlib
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

    if not methods.strip():
        raise InputError("--methods", "is empty; valid: names from `us-compare list`, or all")
    names = [m.strip() for m in methods.split(",") if m.strip()]
    dropped = {m.strip() for m in exclude.split(",") if m.strip()}
    available = list(registry())
    unknown = sorted(dropped - set(available))
    if unknown:
        raise InputError(
            "--exclude", f"unknown {', '.join(unknown)}; available: {', '.join(available)}"
        )
    if names == ["all"]:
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


def _data_options(command: Any) -> Any:
    """The options that choose the scenarios: shared by ``run`` and ``export``."""
    options = [
        click.option("--data", type=click.Path(path_type=Path), default=None, help=_DATA_HELP),
        click.option(
            "--format",
            "data_format",
            type=click.Choice(["auto", "av2", "interaction", "windows", "npz"]),
            default="auto",
            show_default=True,
            help="Format of --data (auto: from the folder's files; windows: a file of "
            "`us-compare export`).",
        ),
        click.option(
            "--suite-size",
            type=click.IntRange(min=1),
            default=None,
            help="Variants per kind of the synthetic suite (7 kinds; default 8, 56 scenarios).",
        ),
        click.option(
            "--limit",
            type=click.IntRange(min=1),
            default=None,
            help="Keep the first N scenarios only.",
        ),
        click.option(
            "--seed",
            type=click.IntRange(min=0),
            default=0,
            show_default=True,
            help="Seed of the synthetic suite; the same seed gives the same numbers.",
        ),
        click.option(
            "--window-stride",
            type=click.IntRange(min=1),
            default=None,
            help="Real data: samples between the t = 0 of consecutive windows of one track "
            "(default 10, one window per second).",
        ),
        click.option(
            "--min-travel",
            type=click.FloatRange(min=0),
            default=None,
            help="Real data: keep a window when the actor travels at least this far in its "
            "8 s [m] (default 10).",
        ),
        click.option(
            "--lane-radius",
            default=None,
            metavar="M|none",
            help="Real data: keep the lanes within this distance of the actor with each "
            "window [m] (default 150; none: the whole map).",
        ),
        click.option(
            "--max-distance",
            type=click.FloatRange(min=0, min_open=True),
            default=None,
            help="Real data: a candidate goal path starts on a lane within this distance of "
            "the actor [m] (default 3.5).",
        ),
        click.option(
            "--max-heading",
            type=click.FloatRange(min=0, max=180),
            default=None,
            help="Real data: ... whose direction is within this angle of the actor's heading "
            "[degrees] (default 45).",
        ),
        click.option(
            "--max-candidates",
            type=click.IntRange(min=1),
            default=None,
            help="Real data: at most this many candidate goal paths per window (default 16).",
        ),
        click.option(
            "--back-distance",
            type=click.FloatRange(min=0),
            default=None,
            help="Real data: a candidate goal path starts this far behind the actor [m] "
            "(default 5).",
        ),
        click.option(
            "--include-ego/--no-include-ego",
            default=None,
            help="Argoverse 2 sensor logs: make the ego vehicle a track too (default: yes).",
        ),
        click.option(
            "--map",
            "map_path",
            type=click.Path(path_type=Path, dir_okay=False),
            default=None,
            help="INTERACTION data: the lanelet2 map of every track file (default: found from "
            "the layout, maps/<scene>.osm).",
        ),
    ]
    for option in reversed(options):
        command = option(command)
    return command


def _loader_options(o: dict[str, Any]) -> dict[str, Any]:
    """The loader options given on the command line (those left out keep their defaults)."""
    import math

    names = (
        "window_stride",
        "min_travel",
        "max_distance",
        "max_candidates",
        "back_distance",
        "include_ego",
        "map_path",
    )
    out = {n: o[n] for n in names if o[n] is not None}
    if o["max_heading"] is not None:
        out["max_heading"] = math.radians(o["max_heading"])
    radius = o["lane_radius"]
    if radius is not None:
        if radius.strip().lower() == "none":
            out["lane_radius"] = None
        else:
            out["lane_radius"] = _floats(radius, "--lane-radius")[0]
            if not out["lane_radius"] > 0:
                raise InputError("--lane-radius", f"must be > 0 [m] or none, got {radius!r}")
    return out


def _load(o: dict[str, Any], *, model: Path | None = None, predict: bool = True) -> Any:
    from compare import harness

    if o["data"] is not None and o["suite_size"] is not None:
        raise InputError("--suite-size", "applies to the synthetic suite only, not with --data")
    return harness.load_scenario_set(
        o["data"],
        kind=o["data_format"],
        seed=o["seed"],
        suite_size=o["suite_size"],
        limit=o["limit"],
        model=model,
        loader_options=_loader_options(o),
        predict=predict,
        predictor=o.get("predictor"),
    )


@cli.command("run")
@_data_options
@click.option(
    "--model",
    type=click.Path(path_type=Path),
    default=None,
    help="Your own model's short-term trajectories (parquet or CSV; schema in "
    "compare/model_file.py), keyed by the windows `us-compare export` writes for the same "
    "--data and options: they replace the built-in predictor's; windows without a model row "
    "are left out (the run says how many), keys that no window has are an error.",
)
@click.option(
    "--predictor",
    default=None,
    metavar="NAME|FILE",
    help="The short-term predictor whose trajectories are stitched: kinematic (the default: "
    "constant turn rate and acceleration, unscented-transform covariances), knn (nearest "
    "neighbours, cross-fitted on --data: each recording's windows predicted by a model fitted "
    "on the other recordings), or a model file written by `us-compare train` (.npz), refused "
    "when its training windows overlap those of --data. Not with --model.",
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
    "--c",
    "c",
    type=float,
    default=StitchParams.c,
    show_default=True,
    help="c [m]: how fast the goal weight grows after the breakaway, "
    "λ_t = λ0 + (t − T)·‖Σ_t⁻¹(μ_t − Π_G(μ_t))‖ / c.",
)
@click.option(
    "--sample-distance",
    type=float,
    default=StitchParams.sample_distance,
    show_default=True,
    help="s [m]: spacing of the extension's points beyond the last waypoint, in (0, d].",
)
@click.option(
    "--decay-distance",
    type=float,
    default=StitchParams.decay_distance,
    show_default=True,
    help="d [m]: length over which the extension's offset from the goal decays to zero.",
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
    "instead of local processes, or `local` for a Dask LocalCluster of --workers processes × "
    "--threads-per-worker threads started here; the workers need this package installed.",
)
@click.option(
    "--threads-per-worker",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Threads of each worker of `--scheduler local`.",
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
    from compare.harness import executors
    from compare.report import write_report

    start = time.perf_counter()
    params = StitchParams(
        lambda0=o["lambda0"],
        alpha=o["alpha"],
        iterations=o["iterations"],
        projection=o["projection"],
        c=o["c"],
        sample_distance=o["sample_distance"],
        decay_distance=o["decay_distance"],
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
    workers = o["workers"] or os.cpu_count() or 1
    with contextlib.ExitStack() as stack:
        scheduler = None
        if o["scheduler"] is not None:  # reached before the data is loaded: fail fast
            scheduler = stack.enter_context(
                executors.dask_client(
                    o["scheduler"], workers=workers, threads=o["threads_per_worker"]
                )
            )
        data = _load(o, model=o["model"])
        if not o["quiet"] and data.info["model_missing"]:
            click.echo(
                f"{PROG}: {data.info['model_missing']} window(s) have no row in {o['model']} "
                "and are left out",
                err=True,
            )
        if not o["quiet"]:
            if o["scheduler"] == executors.LOCAL_CLUSTER:
                where = f"a Dask LocalCluster ({workers} × {o['threads_per_worker']} threads)"
            elif o["scheduler"] is not None:
                where = f"Dask at {o['scheduler']}"
            else:
                where = f"{workers} local workers" if workers > 1 else "1 process"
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
            scheduler=scheduler,
            fresh=o["fresh"],
            progress=not o["quiet"],
        )
        del data  # the report reads the results from disk: the scenarios' memory is free for it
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
    from compare.harness.executors import peak_rss

    headline, ok = _headline(paths["summary"])
    resumed = f" ({summary.skipped} already on disk)" if summary.skipped else ""
    memory = summary.peak_rss
    rss = f"peak RSS {peak_rss() / (1 << 20):.0f} MiB"
    if memory.get("worker_max_mb") and len(memory.get("per_worker_mb", {})) > 1:
        rss += f" (workers up to {memory['worker_max_mb']:.0f} MiB)"
    line = (
        f"{PROG}: {summary.scenarios} scenarios × {len(summary.methods)} methods in "
        f"{elapsed:.1f} s{resumed}: {ok}/{summary.rows} results ok, {summary.errors} failed"
        f"{'; ' + headline if headline else ''}; {rss}; report: {paths['html']}"
    )
    click.echo(line)
    return 0 if ok > 0 else 1


@cli.command("train")
@click.option(
    "--data",
    type=click.Path(path_type=Path),
    default=None,
    help="Training scenarios, in any format `run --data` reads (an Argoverse 2 or "
    "INTERACTION-format folder, a file in one, a .npz of saved scenarios). Default: the "
    "built-in synthetic suite.",
)
@click.option(
    "--format",
    "data_format",
    type=click.Choice(["auto", "av2", "interaction", "npz"]),
    default="auto",
    show_default=True,
    help="Format of --data (auto: from the folder's files).",
)
@click.option(
    "--suite-size",
    type=click.IntRange(min=1),
    default=None,
    help="Variants per kind of the synthetic suite (7 kinds; default 8, 56 scenarios).",
)
@click.option(
    "--seed",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Seed of the synthetic suite and of the split's shuffle.",
)
@click.option(
    "--limit", type=click.IntRange(min=1), default=None, help="Use the first N scenarios only."
)
@click.option(
    "--predictor",
    default="knn",
    show_default=True,
    help="What to fit: knn (nearest neighbours in the actor frame, modes by clustering, "
    "covariances calibrated on held-out training windows) or kinematic (the CTRA model, its "
    "noise fitted by Nelder-Mead: about a minute per 140 windows).",
)
@click.option(
    "--split",
    type=click.Choice(["file", "scene", "time"]),
    default=None,
    help="Hold out part of --data and report the fitted predictor's accuracy and calibration "
    "on it beside the kinematic one's: whole recordings (file), whole chains of overlapping "
    "windows (scene) or the end of every recording (time). The model is fitted on the rest. "
    "Default: fit on everything.",
)
@click.option(
    "--eval-fraction",
    type=click.FloatRange(min=0, max=1, min_open=True, max_open=True),
    default=None,
    help="Share of the recordings, scenes or frames that --split holds out (default 0.25).",
)
@click.option(
    "--neighbours",
    type=click.IntRange(min=1),
    default=None,
    help="knn: neighbours retrieved per prediction (default 32).",
)
@click.option(
    "--place-weight",
    type=click.FloatRange(min=0),
    default=None,
    help="knn: weight of the position and heading on the map among the features (default 0). "
    "Above 0 the model learns a site (one intersection recorded many times) and refuses to "
    "predict on another map.",
)
@click.option(
    "--output",
    "-o",
    type=click.Path(path_type=Path, dir_okay=False),
    required=True,
    help="The model file to write (.npz); `us-compare run --predictor FILE` reads it.",
)
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
def train_command(**o: Any) -> int:
    """Fit a short-term predictor on the windows of --data and write it to a file."""
    from compare import harness
    from compare.predictors import (
        KinematicModel,
        evaluate_predictor,
        predictor_class,
        split_scenarios,
    )

    start = time.perf_counter()
    name = o["predictor"]
    try:
        cls = predictor_class(name)
    except InputError as e:
        raise InputError("--predictor", str(e).partition(": ")[2]) from None
    options: dict[str, Any] = {}
    knn_only = {"--neighbours": o["neighbours"], "--place-weight": o["place_weight"]}
    if name == "knn":
        if o["neighbours"] is not None:
            options["neighbours"] = o["neighbours"]
        if o["place_weight"] is not None:
            options["weights"] = {"place": o["place_weight"]}
    else:
        given = [k for k, v in knn_only.items() if v is not None]
        if given:
            raise InputError(given[0], f"applies to the knn predictor, not {name!r}")
        options["calibrate"] = True
    if o["split"] is None and o["eval_fraction"] is not None:
        raise InputError("--eval-fraction", "applies with --split only")
    if o["data"] is not None and o["suite_size"] is not None:
        raise InputError("--suite-size", "applies to the synthetic suite only, not with --data")
    data = harness.load_scenario_set(
        o["data"],
        kind=o["data_format"],
        seed=o["seed"],
        suite_size=o["suite_size"],
        limit=o["limit"],
        predict=False,
    )
    windows = [s.replace(modes=None) for s in data.scenarios]
    held: list[Any] = []
    if o["split"] is not None:
        fraction = 0.25 if o["eval_fraction"] is None else o["eval_fraction"]
        try:
            windows, held = split_scenarios(
                windows, by=o["split"], eval_fraction=fraction, seed=o["seed"]
            )
        except InputError as e:
            raise InputError("--split", str(e).partition(": ")[2]) from None
    if not o["quiet"]:
        click.echo(
            f"{PROG}: fitting {name} on {len(windows)} windows of {data.info['description']}"
            + (f" ({len(held)} held out)" if held else ""),
            err=True,
        )
    bars: dict[str, Any] = {}
    if name == "knn" and not o["quiet"]:
        from tqdm.auto import tqdm

        def progress(stage: str, done: int, total: int) -> None:
            bar = bars.get(stage)
            if bar is None:
                for other in bars.values():
                    other.close()
                bar = bars[stage] = tqdm(
                    total=total, desc=stage, unit="window", file=sys.stderr, dynamic_ncols=True
                )
            bar.update(done - bar.n)

        options["progress"] = progress
    try:
        model = cls.fit(windows, **options)
    except InputError as e:
        if e.argument != "train":
            raise
        where = "its training part (after --split): " if held else ""
        raise InputError("--data", f"{where}{str(e).partition(': ')[2]}") from None
    finally:
        for bar in bars.values():
            bar.close()
    path = model.save(o["output"])
    if held:
        click.echo(f"held out: {len(held)} windows ({o['split']} split)")
        for fitted in (model, KinematicModel()):
            click.echo("\n" + evaluate_predictor(fitted, held).to_markdown() + "\n")
    d = model.describe()
    click.echo(
        f"{PROG}: {d['predictor']} predictor fitted in {time.perf_counter() - start:.1f} s on "
        f"{d['training_data']}; model: {path}"
    )
    return 0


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


@cli.command("export")
@_data_options
@click.option(
    "--output",
    "-o",
    type=click.Path(path_type=Path, dir_okay=False),
    default=Path("windows.parquet"),
    show_default=True,
    help="The windows file to write (.parquet; schema in compare/export.py).",
)
@click.option("--quiet", "-q", is_flag=True, help="No summary line.")
def export_command(**o: Any) -> int:
    """Write the windows a model predicts on: keys, histories, lanes, goals, ground truth.

    One row per window (one actor at one moment) of the data and loader options given, as
    `us-compare run` builds them. Run your model on the histories and write its output keyed by
    the columns scenario and actor (compare/model_file.py); then `us-compare run` with the same
    --data and options (or --data this file) and --model your output scores exactly these
    windows.
    """
    from compare.export import write_windows

    if o["output"].suffix.lower() not in (".parquet", ".pq"):
        raise InputError("--output", f"{o['output']}: must end in .parquet or .pq")
    data = _load(o, predict=False)
    path = write_windows(
        o["output"],
        data.scenarios,
        description=data.info["description"],
        options=data.info["loader_options"],
    )
    if not o["quiet"]:
        skipped = f" (loader: {data.info['skipped']})" if data.info["skipped"] else ""
        click.echo(
            f"{PROG}: {len(data.scenarios)} windows of {data.info['description']}{skipped} → "
            f"{path}; model output keyed by (scenario, actor): compare/model_file.py"
        )
    return 0


@cli.command("list")
def list_command() -> int:
    """List the methods, the joint back-ends (installed or not) and the data formats."""
    from compare.harness.run import DATA_FORMATS
    from compare.methods import registry
    from compare.plugins import load_errors
    from formulations import registry as backends

    methods = registry()
    width = max(len(m) for m in methods)
    click.echo("Methods (--methods):")
    for name, m in methods.items():
        click.echo(f"  {name:<{width}}  {m.description}")
    for name, why in load_errors().items():
        click.echo(f"  ({name}: a plug-in left out, {why})")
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


def _option_names() -> dict[str, str]:
    """Parameter name → its long option (``"sample_distance"`` → ``"--sample-distance"``)."""
    out: dict[str, str] = {}
    for command in cli.commands.values():
        for param in command.params:
            if isinstance(param, click.Option) and param.name:
                out.setdefault(param.name, max(param.opts, key=len))
    out.setdefault("threads_per_worker", "--threads-per-worker")
    return out


def _with_option(e: InputError) -> str:
    """The error's text, naming the command-line option where its argument is one."""
    text = str(e)
    option = _option_names().get(e.argument)
    if option is not None and text.startswith(e.argument):
        return option + text[len(e.argument) :]
    return text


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
    except InputError as e:
        _fail(_with_option(e).replace("\n", " "))
        return 2
    except (StitchError, FileNotFoundError, NotADirectoryError) as e:
        _fail(str(e).replace("\n", " "))
        return 2
    return rv if isinstance(rv, int) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
