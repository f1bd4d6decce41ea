"""The report's pages, ``report.html`` and ``report.md``, and :func:`write_report`.

The HTML page is self-contained (its CSS, the figures as base64 and a check script inline).
The tables and the "about this run" lines are built once from the summary and rendered both
ways; the numbers come from :mod:`compare.report.summary`, the figures from
:mod:`compare.report.figures`, the run's files from :mod:`compare.harness.store`.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from compare.harness import store
from compare.metrics import GROUND_TRUTH
from compare.report.calibration import tables as calibration_tables
from compare.report.figures import draw_figures
from compare.report.schema import validate_summary
from compare.report.summary import summarize
from compare.scenario import load_scenarios
from us_core.errors import InputError

__all__ = ["write_report"]


def _fmt(v: Any) -> str:
    """A number for a table: three significant digits, fixed decimals, e-notation when tiny."""
    if v is None:
        return "–"
    if isinstance(v, float):
        a = abs(v)
        if v == 0:
            return "0"
        if a < 1e-3 or a >= 1e5:
            return f"{v:.2e}"
        decimals = 0 if a >= 100 else 1 if a >= 10 else 2 if a >= 1 else 3
        return f"{v:.{decimals}f}"
    return str(v)


def _ci(delta: Mapping[str, Any] | None, j: int) -> str:
    """``mean [low, high]`` of a difference at horizon index ``j``."""
    if delta is None or delta["mean"][j] is None:
        return "–"
    return f"{_fmt(delta['mean'][j])} [{_fmt(delta['low'][j])}, {_fmt(delta['high'][j])}]"


def _share(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:.0f} %"


def _accuracy(
    tid: str, title: str, subset: Mapping[str, Any], summary: Mapping[str, Any]
) -> tuple[str, str, list[str], list[list[str]]]:
    """A subset's headline table: accuracy at the last horizon against the best baseline."""
    h = summary["horizons"]
    last = f"{h[-1]:g} s"
    best = subset["best_baseline"][-1] if subset["best_baseline"] else None
    t2, t5 = summary["ranking"]["miss_thresholds"]
    head = [
        "method",
        f"mean at {last}",
        "median",
        "p90",
        f"> {t2:g} m",
        f"> {t5:g} m",
        f"Δ mean vs {best or 'best baseline'} [95 % CI]",
    ]
    rows = [
        [
            m,
            _fmt(e["mean"][-1]),
            _fmt(e["median"][-1]),
            _fmt(e["p90"][-1]),
            _share(e["above"][0]),
            _share(e["above"][1]),
            _ci(e["delta"], -1),
        ]
        for m, e in subset["methods"].items()
    ]
    if not rows:
        rows = [["(no scenario)", *["–"] * (len(head) - 1)]]
    return (tid, f"{title} (n = {subset['n']}) [m]", head, rows)


def _tables(summary: Mapping[str, Any]) -> list[tuple[str, str, list[str], list[list[str]]]]:
    """(id, title, header, rows) of every table; both reports render them."""
    h = summary["horizons"]
    methods = summary["methods"]
    ranking = summary["ranking"]
    subsets = ranking["subsets"]
    out = []
    rows = []
    for m, s in methods.items():
        not_ok = sum(s["not_ok"].values())
        statuses = ", ".join(f"{k} {v}" for k, v in s["not_ok"].items())
        rows.append(
            [
                m,
                s["role"],
                s["description"],
                str(s["rows"]),
                str(s["succeeded"]),
                f"{not_ok} ({statuses})" if not_ok else "0",
                str(s["over_tolerance"]),
                str(s["failed"]),
                _share(s["success_rate"]),
            ]
        )
    out.append(
        (
            "methods",
            "Methods and their success (status OK and residuals under tolerance)",
            [
                "method",
                "role",
                "what it is",
                "rows",
                "succeeded",
                "status not OK",
                "residuals over tolerance",
                "errors",
                "success",
            ],
            rows,
        )
    )
    left_out = [f"{m} failed on {k}" for m, k in ranking["excluded_by"].items() if k] + [
        f"{m} not ranked ({why})" for m, why in ranking["unranked"].items()
    ]
    common = (
        f"Accuracy at {h[-1]:g} s on the {ranking['common']} of {ranking['scenarios']} "
        "scenarios where every method succeeded"
        + (f"; left out: {', '.join(left_out)}" if left_out else "")
    )
    out.append(_accuracy("cte", common, subsets["all"], summary))
    head = ["method", *[f"{x:g} s" for x in h]]
    for tid, stat in (("cte-mean", "mean"), ("cte-median", "median")):
        rows = [[m, *[_fmt(v) for v in e[stat]]] for m, e in subsets["all"]["methods"].items()]
        title = (
            f"{stat.capitalize()} cross-track error [m] by horizon, common subset "
            f"(n = {subsets['all']['n']})"
        )
        out.append((tid, title, head, rows))
    best = subsets["all"]["best_baseline"]
    rows = [
        [m, *[_ci(e["delta"], j) for j in range(len(h))]]
        for m, e in subsets["all"]["methods"].items()
    ]
    out.append(
        (
            "delta",
            "Difference to the best baseline at each horizon [m]: mean [95 % paired bootstrap "
            f"interval] (n = {subsets['all']['n']})",
            ["method", *[f"{x:g} s (vs {b})" for x, b in zip(h, best, strict=False)]],
            rows,
        )
    )
    classes = [k for k in subsets if k.startswith("maneuver:")]
    if classes:
        rows = [
            [
                m,
                *[
                    _fmt(subsets[k]["methods"][m]["mean"][-1])
                    if m in subsets[k]["methods"]
                    else "–"
                    for k in classes
                ],
            ]
            for m in ranking["methods"]
        ]
        out.append(
            (
                "maneuver",
                f"Mean cross-track error [m] at {h[-1]:g} s by maneuver class (common subset)",
                [
                    "method",
                    *[f"{subsets[k]['label']} (n = {subsets[k]['n']})" for k in classes],
                ],
                rows,
            )
        )
    fit = summary["goal_fit"]
    if fit["count"]:
        fh = fit["horizons"]
        rows = [[stat, *[_fmt(v) for v in fit[stat]]] for stat in ("mean", "median", "p90")]
        cand = fit["candidates"]
        out.append(
            (
                "goal-fit",
                f"Goal fit: distance [m] of the ground truth to the goal path ({fit['count']} "
                f"scenarios; {_share(fit['within'])} within {fit['threshold']:g} m at 6 s; "
                f"candidate goal paths per scenario: median {_fmt(cand['median'])}, "
                f"max {cand['max']})",
                ["statistic", *[f"{x:g} s" for x in fh]],
                rows,
            )
        )
        out.append(
            (
                "goal-fit-maneuver",
                "Goal fit at 6 s by maneuver class",
                ["class", "scenarios", "median [m]", f"within {fit['threshold']:g} m"],
                [
                    [c, str(v["count"]), _fmt(v["median"]), _share(v["within"])]
                    for c, v in fit["by_maneuver"].items()
                ],
            )
        )
        for key, tid, what in (
            ("fit:within", "fit-within", "the goal path fits the drive"),
            ("fit:beyond", "fit-beyond", "the goal path does not fit the drive"),
        ):
            sub = subsets[key]
            out.append(_accuracy(tid, f"Accuracy where {what}: {sub['label']}", sub, summary))
    rows = []
    for m, s in methods.items():
        lat = s["latency_ms"]
        parts = [lat["method"], lat["tracking"], lat["total"]]
        rows.append(
            [
                m,
                f"{lat['samples']} ({lat['scenarios']})",
                *[_fmt(p[q]) for p in parts for q in ("p50", "p95", "p99")],
                _fmt(s["first_call_ms"]["median"]),
                _fmt(s["setup_ms"]["median"]),
                "–" if s["backend_setup_ms"] is None else _fmt(s["backend_setup_ms"]["median"]),
            ]
        )
    mc = summary["latency"]["mode_choice_ms"]
    if mc["scenarios"]:
        how = ", ".join(f"{k} {v}" for k, v in mc["how"].items())
        rows.append(
            [
                f"mode choice ({how}), once per scenario",
                f"{mc['scenarios']} scenarios",
                _fmt(mc["p50"]),
                _fmt(mc["p95"]),
                _fmt(mc["p99"]),
                *["–"] * 9,
            ]
        )
    out.append(
        (
            "latency",
            "Latency [ms] per call: the method and its tracking timed apart, and their sum; "
            "one-off costs apart",
            [
                "method",
                "calls (scenarios)",
                "method p50",
                "method p95",
                "method p99",
                "tracking p50",
                "tracking p95",
                "tracking p99",
                "sum p50",
                "sum p95",
                "sum p99",
                "first call",
                "prepare (median)",
                "back-end setup (median)",
            ],
            rows,
        )
    )
    caches = summary["latency"]["pass"].get("caches", [])
    if caches:
        out.append(
            (
                "caches",
                "What survives from one timed call to the next",
                ["what", "where", "what it holds"],
                [[c["what"], c["where"], c["holds"]] for c in caches],
            )
        )
    gaps = summary["gaps"]
    if gaps:
        rows = []
        mid_i = len(h) // 2 - 1 if len(h) > 1 else 0
        for m, g in gaps.items():
            og, rel, dm, dist, conv = (
                g["objective_gap"],
                g["objective_gap_rel"],
                g["differs"],
                g["distance_m"],
                g["convergence"],
            )
            delta = g["cte_delta"]["mean"]

            rows.append(
                [
                    f"{m} vs {g['reference']}",
                    ", ".join(str(w) for w in g["waypoints"]) or "–",
                    str(g["compared"]),
                    _fmt(og["mean"]),
                    _fmt(og["max"]),
                    _fmt(g["gap_bound"]["max"]),
                    _certificate_cell(g.get("certificates") or {}),
                    _fmt(rel["median"]),
                    _fmt(rel["max"]),
                    f"{dm['count']} ({100 * (dm['rate'] or 0):.0f} %)",
                    _label_cell(conv, "not_converged"),
                    _label_cell(conv, "another_stationary_point")
                    + (
                        f"; {conv['capped']} at the 10⁵-step cap" if conv and conv["capped"] else ""
                    ),
                    _fmt(dist["median"]),
                    _fmt(dist["max"]),
                    _fmt(delta[mid_i]),
                    _fmt(delta[-1]),
                    "; ".join(f"{k}: {v}" for k, v in g["not_compared"].items()) or "–",
                ]
            )
        out.append(
            (
                "gaps",
                "Exact against approximate (gap = objective − reference's)",
                [
                    "method vs reference",
                    "waypoints",
                    "certified scenarios",
                    "mean gap",
                    "max gap",
                    "max certified bound",
                    "certified over",
                    "median rel. gap",
                    "max rel. gap",
                    f"scenarios that differ (> {store.SAME_POINT * 1e3:g} mm)",
                    "not converged",
                    "another stationary point",
                    "median distance [m]",
                    "max distance [m]",
                    f"Δ CTE at {h[mid_i]:g} s [m]",
                    f"Δ CTE at {h[-1]:g} s [m]",
                    "not compared",
                ],
                rows,
            )
        )
    out += calibration_tables(summary)
    errs = [(m, e) for m, s in methods.items() for e in s["errors"]]
    if errs:
        out.append(
            (
                "errors",
                "Failures (most frequent messages per method)",
                ["method", "count", "message"],
                [[m, str(e["count"]), e["message"]] for m, e in errs],
            )
        )
    return out


def _success_text() -> str:
    return (
        "a row succeeds when its status is OK and its residuals, recomputed from its own arrays "
        "after the timed calls, are under tolerance (a joint program's constraints; the goal "
        "points of US on the goal path)"
    )


def _tables_text(summary: Mapping[str, Any]) -> str:
    r = summary["ranking"]
    b = r["bootstrap"]
    return (
        f"every ranking table compares the methods on the scenarios where all of them "
        f"succeeded (n in each title; {r['common']} of {r['scenarios']} here); differences to "
        f"the best baseline (the baseline with the lowest mean at that horizon) carry a "
        f"{b['kind']} interval at {100 * b['level']:g} % ({b['resamples']} resamples, seed "
        f"{b['seed']})"
    )


def _latency_text(summary: Mapping[str, Any]) -> str:
    p = summary["latency"]["pass"]
    settings = summary["settings"]
    if not p:
        return "no latency pass in this run (latency_limit = 0): no times are reported"
    load = p.get("load_average") or {}

    def la(v: Any) -> str:
        return "–" if v is None else f"{v:.2f}"

    where = "a freshly started process" if p.get("fresh_process") else "the run's own process"
    return (
        f"a separate pass after the accuracy pass, on {p.get('scenarios')} scenarios spread "
        f"over the set, in {where}: {p.get('processes')} busy process of this run on a machine "
        f"with {p.get('cpu_count')} cores (1-minute load average {la(load.get('start'))} at the "
        f"start, {la(load.get('end'))} at the end, {la(load.get('max'))} at most: every program "
        f"on the machine counts in it); per scenario and method, its first call in the process "
        f"apart ({p.get('first_calls')}), {settings.get('warmup')} warm-up and up to "
        f"{settings.get('repeats')} timed calls (budget {settings.get('latency_budget')} s), the "
        "method and its tracking timed apart with time.perf_counter_ns; preparation and the "
        "mode choice (once per scenario) outside both timers; what survives between calls is "
        "in the table of caches" + (f". {p['error']}" if p.get("error") else "")
    )


def _certificate_cell(certificates: dict[str, Any]) -> str:
    """The candidate sets of a reference's certificates: how many, proven, and by what."""
    if not certificates:
        return "–"
    parts = []
    for name, c in certificates.items():
        label = f"{name} (global)" if name == "all segments" else name
        how = ", ".join(f"{m} {n}" for m, n in c["methods"].items())
        parts.append(f"{label}: {c['proven']} of {c['count']} proven ({how})")
    return "; ".join(parts)


def _label_cell(convergence: Mapping[str, Any] | None, label: str) -> str:
    """A convergence label's counts (CONTRACT §2), or "–" where there is none (joint rows)."""
    if convergence is None:
        return "–"
    c = convergence[label]
    return f"{c['waypoints']} waypoints in {c['scenarios']} scenarios"


def _about(summary: Mapping[str, Any], manifest: Mapping[str, Any]) -> list[tuple[str, str]]:
    d = summary["data"]
    p = summary["params"]
    mach = summary["machine"]
    versions = ", ".join(f"{k} {v}" for k, v in summary["versions"].items() if v)
    goal = summary["goal_choice"]
    goal_text = (
        "oracle — the candidate lane path closest to the ground truth (the paper's choice; "
        "it uses the future, so it is an upper bound on what a real goal choice gives)"
        if goal == "oracle"
        else "compatibility — the candidate most compatible with the learned trajectory "
        "(no ground truth used)"
    )
    settings = summary["settings"]
    smooth = settings.get("smoothness")
    radius = settings.get("turn_radius")
    # The loader's line says what it kept, then what it skipped (LoadReport.summary).
    skipped = f"; the loader kept {d['skipped']}" if d.get("skipped") else ""
    where = d["path"] if d["path"] and d["path"] not in d["description"] else ""
    radius_text = (
        "the actor's (5 m / 10 m) in the programs with one (the _r methods)"
        if radius is None
        else f"{radius:g} m in the programs with one (the _r methods)"
    )
    maneuvers = ", ".join(f"{k} {v}" for k, v in d["maneuvers"].items())
    return [
        (
            "Data",
            f"{d['description']}{' at ' + where if where else ''}: "
            f"{d['scenarios']} scenarios ({maneuvers}){skipped}",
        ),
        ("Predictor", f'"{summary["predictor"]["label"]}" — {summary["predictor"]["model"]}'),
        ("Goal choice", goal_text),
        ("Scoring", GROUND_TRUTH),
        (
            "Parameters",
            f"λ0 = {p['lambda0']:g} 1/m², α = {p['alpha']:g}, M = {p['iterations']}, "
            f"c = {p['c']:g} m, projection {p['projection']}; joint: w_smooth = "
            f"{'method default' if smooth is None else smooth}, turn radius = "
            f"{radius_text}",
        ),
        ("Success", _success_text()),
        ("Tables", _tables_text(summary)),
        ("Latency", _latency_text(summary)),
        (
            "Machine",
            f"{mach.get('platform')}, {mach.get('processor')}, {mach.get('cpu_count')} "
            f"CPUs, Python {mach.get('python')}; {mach.get('workers')} worker(s) via "
            f"{mach.get('scheduler')}{_memory_text(mach.get('peak_rss'))}",
        ),
        ("Versions", versions),
        ("Seed", str(summary["seed"])),
    ]


def _memory_text(peak: Mapping[str, Any] | None) -> str:
    """The accuracy pass's peak resident memory, as the manifest states it ("" without one)."""
    if not peak:
        return ""
    per = peak.get("per_worker_mb") or {}
    workers = ", ".join(f"{w} {mb:.0f} MiB" for w, mb in per.items())
    return (
        f"; peak RSS: driver {peak.get('driver_mb', 0):.0f} MiB, workers up to "
        f"{peak.get('worker_max_mb', 0):.0f} MiB" + (f" ({workers})" if workers else "")
    )


_CHECK_SCRIPT = """
<script>
(function () {
  var errors = [];
  window.addEventListener('error', function (e) { errors.push(String(e.message)); });
  window.addEventListener('load', function () {
    var imgs = document.images, ok = 0;
    for (var i = 0; i < imgs.length; i++) {
      if (imgs[i].complete && imgs[i].naturalWidth > 0) { ok++; }
    }
    var b = document.body;
    b.setAttribute('data-images', ok + '/' + imgs.length);
    b.setAttribute('data-js-errors', String(errors.length));
    var good = ok === imgs.length && errors.length === 0;
    b.setAttribute('data-report-check', good ? 'ok' : 'failed');
  });
})();
</script>
"""

_CSS = """
body { font-family: system-ui, -apple-system, Segoe UI, Roboto, sans-serif; margin: 2em auto;
       max-width: 1200px; padding: 0 1em; color: #222; }
h1 { font-size: 1.6em; } h2 { margin-top: 1.8em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.9em; }
th, td { border: 1px solid #ddd; padding: 3px 8px; text-align: right; }
th:first-child, td:first-child, .t-caches td, .t-errors td, .t-methods td:nth-child(3) {
  text-align: left; }
th { background: #f4f4f4; }
dl { display: grid; grid-template-columns: max-content auto; gap: 4px 16px; }
dt { font-weight: 600; } dd { margin: 0; }
img { max-width: 100%; height: auto; display: block; margin: 0.6em 0; }
.note { color: #555; font-size: 0.9em; }
"""

_CAPTIONS = {
    "cte_vs_horizon.png": "Mean cross-track error against horizon per method on the common "
    "subset (every method succeeded): all scenarios, left turns, right turns (the paper's "
    "Figures 3a and 4).",
    "goal_fit.png": "Goal fit: the distance of the ground truth at 1..6 s to the goal path, per "
    "scenario (the share of scenarios within each distance), with the 1.5 m line that splits "
    "the ranking tables.",
    "ablation_lambda0_alpha.png": "Ablation over (λ0, α) of the paper's method: mean "
    "cross-track error at the last horizon (the paper's Figure 3b).",
    "ablation_smoothness_turn_radius.png": "Ablation of the joint program over w_smooth and "
    "the turn radius R.",
    "latency.png": "Latency per call of each method (the method, its tracking, and their "
    "sum), from the latency pass; preparation and the mode choice outside the timers, first "
    "calls apart.",
    "objective_gap.png": "Signed objective gap of each approximate method to its reference (the "
    "exact per-waypoint optimum, or the global back-end's certified optimum): relative, per "
    "scenario (left), and per waypoint of the alternating method, split into the waypoints "
    "that were not converged and "
    "those at another stationary point (right; CONTRACT §2). Negative gaps would show left of "
    "zero.",
    "case_studies.png": "Case studies: lanes, goal lane, learned mode with its 1σ and 2σ "
    "ellipses, PP, US, the joint program and the ground truth (the paper's Figure 5).",
}


def _html(summary: Mapping[str, Any], manifest: Mapping[str, Any], figures: Sequence[Path]) -> str:
    e = html.escape
    parts = [
        '<!doctype html><html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        "<title>us-compare report</title>",
        f'<style>{_CSS}</style></head><body data-report-check="pending">',
        "<h1>Uncertainty-aware stitching: comparison report</h1>",
        '<p class="note">Accuracy (cross-track error) and latency of the paper\'s method (US), '
        "its baselines and the joint program, after Yalamanchi et al., IEEE IV 2020.</p>",
        "<h2>About this run</h2><dl>",
    ]
    for k, v in _about(summary, manifest):
        parts.append(f"<dt>{e(k)}</dt><dd>{e(v)}</dd>")
    parts.append("</dl>")
    figs = {p.name: p for p in figures}
    tables = _tables(summary)
    placement = {
        "cte-mean": ["cte_vs_horizon.png"],
        "goal-fit-maneuver": ["goal_fit.png"],
        "latency": ["latency.png"],
        "gaps": ["objective_gap.png"],
    }
    for tid, title, head, rows in tables:
        parts.append(f'<h2 id="{tid}">{e(title)}</h2><table class="t-{tid}"><tr>')
        parts += [f"<th>{e(x)}</th>" for x in head]
        parts.append("</tr>")
        for r in rows:
            parts.append("<tr>" + "".join(f"<td>{e(x)}</td>" for x in r) + "</tr>")
        parts.append("</table>")
        for name in placement.get(tid, []):
            if name in figs:
                parts.append(_img(figs[name]))
    ab = [
        n
        for n in ("ablation_lambda0_alpha.png", "ablation_smoothness_turn_radius.png")
        if n in figs
    ]
    if ab:
        parts.append('<h2 id="ablation">Ablation</h2>')
        parts += [_img(figs[n]) for n in ab]
    if "case_studies.png" in figs:
        parts.append('<h2 id="cases">Case studies</h2>')
        parts.append(_img(figs["case_studies.png"]))
    parts.append(
        '<h2>Files</h2><p class="note">results.parquet (one row per scenario × method), '
        "ablation.parquet, summary.json (schema in compare/report/schema.py), run.json (the "
        "settings), figures/*.png, parts/ (the streamed chunks).</p>"
    )
    parts.append(f'<p class="note">Generated {e(summary["generated"])} by us-compare.</p>')
    parts.append(_CHECK_SCRIPT)
    parts.append("</body></html>")
    return "\n".join(parts)


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    cap = html.escape(_CAPTIONS.get(path.name, path.name))
    return (
        f'<figure><img alt="{cap}" src="data:image/png;base64,{data}">'
        f'<figcaption class="note">{cap}</figcaption></figure>'
    )


def _markdown(
    summary: Mapping[str, Any], manifest: Mapping[str, Any], figures: Sequence[Path]
) -> str:
    lines = ["# Uncertainty-aware stitching: comparison report", ""]
    for k, v in _about(summary, manifest):
        lines.append(f"- **{k}**: {v}")
    lines.append("")
    for _, title, head, rows in _tables(summary):
        lines += [
            f"## {title}",
            "",
            "| " + " | ".join(head) + " |",
            "|" + "|".join("---" for _ in head) + "|",
        ]
        lines += ["| " + " | ".join(x.replace("|", "\\|") for x in r) + " |" for r in rows]
        lines.append("")
    lines.append("## Figures")
    lines.append("")
    for p in figures:
        lines += [
            f"![{_CAPTIONS.get(p.name, p.name)}](figures/{p.name})",
            "",
            f"*{_CAPTIONS.get(p.name, p.name)}*",
            "",
        ]
    return "\n".join(lines)


#: The result columns the report reads for every row: all but the trajectories and paths.
REPORT_COLUMNS = tuple(n for n in store.RESULT_SCHEMA.names if n not in ("trajectory", "path"))
#: ... and for the case-study scenarios only, to draw them.
CASE_COLUMNS = ("key", "method", "trajectory", "mode", "status")


def write_report(output: str | Path, *, figures: bool = True) -> dict[str, Path]:
    """Write (or re-render) the report of the run in ``output``.

    Parameters
    ----------
    output : path-like
        A folder written by :func:`compare.harness.run`.
    figures : bool
        Draw the figures (False: tables only).

    Returns
    -------
    dict
        ``"summary"``, ``"html"``, ``"markdown"``, ``"results"`` and ``"figures/<name>"`` paths.

    Raises
    ------
    InputError
        No run in ``output``, or no result rows in it.
    """
    out = Path(output)
    manifest = store.read_manifest(out)
    if (out / "parts").is_dir():
        store.gather(out)
    # Every column but the trajectories and tracked paths (3/4 of the table, 360 MB at 10,000
    # scenarios): only the case-study figure draws them, for its few scenarios.
    results = store.read_table(out, "results", columns=REPORT_COLUMNS)
    if results.num_rows == 0:
        raise InputError("output", f"{out} holds no result rows yet; run `us-compare run` first")
    ablation = store.read_table(out, "ablation")
    summary = summarize(results, ablation, manifest, store.read_latency_info(out))
    validate_summary(summary)
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2, allow_nan=False))
    tmp.replace(out / "summary.json")
    paths: dict[str, Path] = {"summary": out / "summary.json", "results": out / "results.parquet"}
    drawn: list[Path] = []
    if figures:
        cases_file = out / "case_studies.npz"
        cases = load_scenarios(cases_file) if cases_file.is_file() else None
        case_rows = None
        if cases:
            case_rows = store.read_table(
                out, "results", columns=CASE_COLUMNS, keys=[s.key for s in cases]
            )
        drawn = draw_figures(summary, results, cases, out / "figures", case_results=case_rows)
        paths.update({f"figures/{p.name}": p for p in drawn})
    (out / "report.html").write_text(_html(summary, manifest, drawn), encoding="utf-8")
    (out / "report.md").write_text(_markdown(summary, manifest, drawn), encoding="utf-8")
    paths["html"] = out / "report.html"
    paths["markdown"] = out / "report.md"
    return paths
