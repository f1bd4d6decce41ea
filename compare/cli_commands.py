"""The commands of ``us-compare``: run, train, report, export and list, with their summaries.

Here are the command functions and the one-line summaries they print; their shared options and
the loading of the data are in :mod:`compare.cli_options`, the group, the exit statuses and the
error handling in :mod:`compare.cli`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import Any

import click

from compare.cli_options import (
    PROG,
    _data_options,
    _floats,
    _load,
    _method_list,
    _radii,
    _run_options,
)
from us_core import StitchParams
from us_core.errors import InputError

__all__ = ["COMMANDS"]


#: The ablation grid's axes and the options of ``run`` that give them.
_GRID_OPTIONS = {
    "lambda0": "--ablation-lambda0",
    "alpha": "--ablation-alpha",
    "smoothness": "--ablation-smoothness",
    "turn_radius": "--ablation-turn-radius",
}


def _ablation_grid(o: dict[str, Any]) -> Any:
    """The ablation grid of the options; a bad value's error names its ``--ablation-*`` option.

    The grid's own checks name its fields (``lambda0``, ...), which are also the names of the
    run's own ``--lambda0``, ... options: the error would blame the wrong option.
    """
    from compare import harness

    try:
        return harness.AblationGrid(
            lambda0=_floats(o["ablation_lambda0"], "--ablation-lambda0"),
            alpha=_floats(o["ablation_alpha"], "--ablation-alpha"),
            smoothness=_floats(o["ablation_smoothness"], "--ablation-smoothness"),
            turn_radius=_radii(o["ablation_turn_radius"]),
        )
    except InputError as e:
        option = _GRID_OPTIONS.get(e.argument)
        if option is None:
            raise
        where = "" if e.index is None else f"[{e.index}]"
        raise InputError(option, str(e).removeprefix(f"{e.argument}{where}: "), e.index) from e


@click.command("run")
@_data_options
@_run_options
def run_command(**o: Any) -> int:
    """Run the methods over a scenario set and write the report."""
    from compare import harness
    from compare.harness import executors
    from compare.report import write_report

    start = time.perf_counter()
    if o["predictor"] is not None and o["model"] is not None:
        raise click.UsageError("--predictor and --model both give the trajectories; pass one")
    params = StitchParams(
        lambda0=o["lambda0"],
        alpha=o["alpha"],
        iterations=o["iterations"],
        projection=o["projection"],
        c=o["c"],
        sample_distance=o["sample_distance"],
        decay_distance=o["decay_distance"],
    )
    grid = _ablation_grid(o) if o["ablation"] else None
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
        latency_limit=o["latency_limit"],
        latency_fresh=o["latency_fresh"],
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


@click.command("train")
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
    data = _load(o, predict=False)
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


@click.command("report")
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


@click.command("export")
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


@click.command("list")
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
        # Every capability flag of the registry entry (its boolean fields), in their order.
        caps = [f.name for f in dataclasses.fields(b) if getattr(b, f.name) is True]
        state = "installed" if name in installed else "missing: pip install " + " ".join(b.requires)
        click.echo(f"  {name:<8} {state:<10} [{', '.join(caps)}]  {b.description}")
    click.echo("  (global certifies the joint heuristics' gap: --global-limit)")
    click.echo("")
    click.echo("Data formats (--data):")
    for name, text in DATA_FORMATS.items():
        click.echo(f"  {name:<12} {text}")
    return 0


#: The commands of the ``us-compare`` group.
COMMANDS = (run_command, train_command, report_command, export_command, list_command)
