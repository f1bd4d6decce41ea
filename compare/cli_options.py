"""The options of ``us-compare``: value parsers, the data and run option blocks, data loading.

Here are the shared pieces of the commands: the comma-separated value parsers, the options that
choose the scenarios (``run``, ``export``), the option block of ``run`` and the loading of the
scenario set from the options. The commands are in :mod:`compare.cli_commands`, the group and
the error handling in :mod:`compare.cli`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from us_core import StitchParams
from us_core.errors import InputError

PROG = "us-compare"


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
    """The loader options given on the command line (those left out keep their defaults).

    A command without the loader options (``train``) gives none.
    """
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
    out = {n: o[n] for n in names if o.get(n) is not None}
    if o.get("max_heading") is not None:
        out["max_heading"] = math.radians(o["max_heading"])
    radius = o.get("lane_radius")
    if radius is not None:
        if radius.strip().lower() == "none":
            out["lane_radius"] = None
        else:
            out["lane_radius"] = _floats(radius, "--lane-radius")[0]
            if not out["lane_radius"] > 0:
                raise InputError("--lane-radius", f"must be > 0 [m] or none, got {radius!r}")
    return out


def _load(o: dict[str, Any], *, model: Path | None = None, predict: bool = True) -> Any:
    """The scenario set of the data options; ``predict=False``: without short-term modes."""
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
        predictor=o.get("predictor") if predict else None,
    )


def _run_options(command: Any) -> Any:
    """The options of ``run`` besides the data options, in the order ``--help`` shows them."""
    options = [
        click.option(
            "--model",
            type=click.Path(path_type=Path),
            default=None,
            help="Your own model's short-term trajectories (parquet or CSV; schema in "
            "compare/model_file.py), keyed by the windows `us-compare export` writes for the "
            "same --data and options: they replace the built-in predictor's; windows without "
            "a model row are left out (the run says how many), keys that no window has are "
            "an error.",
        ),
        click.option(
            "--predictor",
            default=None,
            metavar="NAME|FILE",
            help="The short-term predictor whose trajectories are stitched: kinematic (the "
            "default: constant turn rate and acceleration, unscented-transform covariances), "
            "knn (nearest neighbours, cross-fitted on --data: each recording's windows "
            "predicted by a model fitted on the other recordings), or a model file written "
            "by `us-compare train` (.npz), refused when its training windows overlap those "
            "of --data. Not with --model.",
        ),
        click.option(
            "--methods",
            default="all",
            show_default=True,
            help="Comma-separated methods to run (see `us-compare list`), or all.",
        ),
        click.option("--exclude", default="", help="Comma-separated methods to leave out."),
        click.option(
            "--horizons",
            default="1,2,3,4,5,6",
            show_default=True,
            help="Horizons [s] of the cross-track error, multiples of 0.1 s up to 6 s.",
        ),
        click.option(
            "--lambda0",
            type=float,
            default=StitchParams.lambda0,
            show_default=True,
            help="λ0 [1/m²]: base weight of the goal term.",
        ),
        click.option(
            "--alpha",
            type=float,
            default=StitchParams.alpha,
            show_default=True,
            help="α: compatibility threshold of the breakaway, in (0, 1].",
        ),
        click.option(
            "--iterations",
            type=int,
            default=StitchParams.iterations,
            show_default=True,
            help="M: iterations of the alternating method.",
        ),
        click.option(
            "--projection",
            type=click.Choice(["mahalanobis", "euclidean"]),
            default=StitchParams.projection,
            show_default=True,
            help="Distance of the compatibility score (euclidean: the paper's onboard shortcut).",
        ),
        click.option(
            "--c",
            "c",
            type=float,
            default=StitchParams.c,
            show_default=True,
            help="c [m]: how fast the goal weight grows after the breakaway, "
            "λ_t = λ0 + (t − T)·‖Σ_t⁻¹(μ_t − Π_G(μ_t))‖ / c.",
        ),
        click.option(
            "--sample-distance",
            type=float,
            default=StitchParams.sample_distance,
            show_default=True,
            help="s [m]: spacing of the extension's points beyond the last waypoint, in (0, d].",
        ),
        click.option(
            "--decay-distance",
            type=float,
            default=StitchParams.decay_distance,
            show_default=True,
            help="d [m]: length over which the extension's offset from the goal decays to zero.",
        ),
        click.option(
            "--smoothness",
            type=float,
            default=None,
            help="w_smooth [1/m²] of the joint program (default: the methods' default, 1.0).",
        ),
        click.option(
            "--turn-radius",
            type=float,
            default=None,
            help="Turn radius R [m] (> 0) that the joint methods with a turn-radius constraint "
            "impose (the _r methods, e.g. joint_casadi_r), one R for every vehicle; default: each "
            "actor's minimum turn radius, 5 m (10 m for large vehicles). Not used by the other "
            "methods, by the pure pursuit that tracks every path (it keeps the actor's minimum) "
            "or by the ablation grid (--ablation-turn-radius).",
        ),
        click.option(
            "--goal-choice",
            type=click.Choice(["oracle", "compatibility"]),
            default="oracle",
            show_default=True,
            help="The goal lane: the oracle (the candidate closest to the ground truth, as the "
            "paper) or the most compatible candidate (no ground truth used).",
        ),
        click.option(
            "--workers",
            type=click.IntRange(min=1),
            default=None,
            help="Local worker processes (default: the number of CPUs; 1 runs in this process).",
        ),
        click.option(
            "--scheduler",
            default=None,
            metavar="ADDRESS",
            help="Send the work to a Dask cluster at this scheduler address (e.g. "
            "tcp://host:8786) instead of local processes, or `local` for a Dask LocalCluster "
            "of --workers processes × --threads-per-worker threads started here; the workers "
            "need this package installed.",
        ),
        click.option(
            "--threads-per-worker",
            type=click.IntRange(min=1),
            default=1,
            show_default=True,
            help="Threads of each worker of `--scheduler local`.",
        ),
        click.option(
            "--output",
            "-o",
            type=click.Path(path_type=Path, file_okay=False),
            default=Path("report"),
            show_default=True,
            help="Output folder (the report, results.parquet, summary.json, the streamed parts).",
        ),
        click.option(
            "--fresh",
            is_flag=True,
            help="Delete an earlier run's results in --output first (default: resume it, skipping "
            "the scenario × method pairs already on disk).",
        ),
        click.option(
            "--ablation/--no-ablation",
            default=True,
            show_default=True,
            help="Run the ablation grids: (λ0, α) of the paper's method (when us_alternating runs) "
            "and (w_smooth, R) of the joint program (when a joint method runs).",
        ),
        click.option(
            "--ablation-limit",
            type=click.IntRange(min=1),
            default=None,
            help="Run the ablation on the first N scenarios only (default: all).",
        ),
        click.option(
            "--ablation-lambda0",
            default="0.05,0.15,0.3,0.55,1,2",
            show_default=True,
            help="λ0 values of the ablation grid.",
        ),
        click.option(
            "--ablation-alpha",
            default="0.1,0.3,0.5,0.7,0.9",
            show_default=True,
            help="α values of the ablation grid.",
        ),
        click.option(
            "--ablation-smoothness",
            default="0,1,10",
            show_default=True,
            help="w_smooth values of the joint ablation grid.",
        ),
        click.option(
            "--ablation-turn-radius",
            default="none,5,10",
            show_default=True,
            help="Turn radii [m] of the joint ablation grid (none: no limit).",
        ),
        click.option(
            "--repeats",
            type=click.IntRange(min=1),
            default=5,
            show_default=True,
            help="Timed calls of each method per scenario (latency p50/p95/p99 over all of them).",
        ),
        click.option(
            "--warmup",
            type=click.IntRange(min=0),
            default=1,
            show_default=True,
            help="Untimed calls before the timed ones.",
        ),
        click.option(
            "--latency-budget",
            type=click.FloatRange(min=0, min_open=True),
            default=0.2,
            show_default=True,
            help="Stop repeating a method on a scenario after this many seconds of timed calls.",
        ),
        click.option(
            "--latency-limit",
            type=click.IntRange(min=0),
            default=200,  # RunConfig's (a test holds the two equal)
            show_default=True,
            help="Scenarios timed in the latency pass, spread evenly over the set (the first "
            "included; all of them when the set is smaller); 0 turns the latency pass off.",
        ),
        click.option(
            "--latency-fresh/--no-latency-fresh",
            default=True,  # RunConfig's
            show_default=True,
            help="Time the latency pass in a freshly started process once the accuracy pass is "
            "done (first calls cold, nothing else of the run busy); --no-latency-fresh times it "
            "in this process (faster; first calls warmed by the accuracy pass).",
        ),
        click.option(
            "--gaps/--no-gaps",
            default=True,
            show_default=True,
            help="Measure the alternating method's gap to the exact per-waypoint optimum.",
        ),
        click.option(
            "--global-limit",
            type=click.IntRange(min=0),
            default=4,
            show_default=True,
            help="Certify the joint heuristics with the global back-end (branch and bound over "
            "every goal assignment) on N scenarios spread evenly over the set, the first "
            "included (slow; 0: off).",
        ),
        click.option(
            "--chunk-size",
            type=click.IntRange(min=1),
            default=4,
            show_default=True,
            help="Scenarios per task and per streamed part file.",
        ),
        click.option("--quiet", "-q", is_flag=True, help="No progress bar."),
    ]
    for option in reversed(options):
        command = option(command)
    return command
