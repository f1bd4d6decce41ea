"""The report's figures (PNG, matplotlib's Agg back-end), drawn from the summary and the results.

One function per figure and :func:`draw_figures`, which draws them all into a folder; the
numbers come from :mod:`compare.report.summary`, the captions and the pages that embed the
figures from :mod:`compare.report.render`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from numpy.typing import NDArray

from compare.methods import JOINT_PROGRAMS
from compare.report.summary import FIT_THRESHOLD, table_rows
from compare.scenario import Scenario

__all__ = ["FIGURES", "draw_figures"]

FloatArray = NDArray[np.float64]

#: Figure files, in report order.
FIGURES = (
    "cte_vs_horizon.png",
    "goal_fit.png",
    "ablation_lambda0_alpha.png",
    "ablation_smoothness_turn_radius.png",
    "latency.png",
    "objective_gap.png",
    "case_studies.png",
)

_STYLE = {
    "ballistic": ("#7f7f7f", ":", "x"),
    "pp": ("#8c564b", "--", "s"),
    "learned": ("#1f77b4", "-", "o"),
    "ls1": ("#c5b0d5", "-.", "v"),
    "ls3": ("#9467bd", "-.", "^"),
    "ls5": ("#5e3c99", "-.", "<"),
    "us_alternating": ("#d62728", "-", "D"),
    "us_exact": ("#ff7f0e", "--", "d"),
    "us_exact_timed": ("#ffbb78", ":", "d"),
}
_JOINT_COLORS = ("#2ca02c", "#17becf", "#bcbd22", "#e377c2", "#98df8a", "#393b79")


def _style(method: str) -> tuple[str, str, str]:
    """Colour, line style and marker of a method, the same in every figure."""
    if method in _STYLE:
        return _STYLE[method]
    k = sum(ord(c) for c in method)  # joint back-ends: a stable colour per name
    if method in JOINT_PROGRAMS:
        k = list(JOINT_PROGRAMS).index(method)
    return (_JOINT_COLORS[k % len(_JOINT_COLORS)], "-", "P")


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    fig.savefig(path, dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return path


def _fig_cte(summary: Mapping[str, Any], path: Path) -> Path | None:
    plt = _plt()
    subsets = summary["ranking"]["subsets"]
    h = summary["horizons"]
    panels = [("All scenarios", "all"), ("Left turns", "maneuver:left")]
    panels.append(("Right turns", "maneuver:right"))
    fig, axes = plt.subplots(1, 3, figsize=(13.5, 4.4), sharey=True)
    handles = []
    for ax, (title, key) in zip(axes, panels, strict=True):
        sub = subsets.get(key, {"n": 0, "methods": {}})
        for m, e in sub["methods"].items():
            y = [np.nan if v is None else v for v in e["mean"]]
            color, ls, marker = _style(m)
            (line,) = ax.plot(h, y, color=color, ls=ls, marker=marker, ms=4, lw=1.6, label=m)
            if ax is axes[0]:
                handles.append(line)
        ax.set_title(f"{title} (n = {sub['n']})")
        ax.set_xlabel("horizon [s]")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("mean cross-track error [m] (log)")
    if not handles:
        plt.close(fig)
        return None
    fig.legend(
        handles=handles,
        loc="lower center",
        ncol=min(len(handles), 7),
        frameon=False,
        bbox_to_anchor=(0.5, -0.16),
    )
    fig.suptitle(
        "Cross-track error against horizon, where every method succeeded (paper Figs. 3a and 4)"
    )
    return _save(fig, path)


def _fig_goal_fit(results: pa.Table, horizons: Sequence[float], path: Path) -> Path | None:
    """The share of scenarios whose ground truth at each horizon is within x of the goal."""
    plt = _plt()
    seen: dict[str, list[float]] = {}
    for r in table_rows(results, ("key", "goal_fit")):
        if r["goal_fit"] is not None and r["key"] not in seen:
            seen[r["key"]] = [np.nan if v is None else v for v in r["goal_fit"]]
    if not seen:
        return None
    fit = np.asarray(list(seen.values()), dtype=float)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12.5, 4.4))
    cmap = plt.get_cmap("viridis")
    top = max(float(np.nanpercentile(fit, 99)), 2.0 * FIT_THRESHOLD)
    for j, t in enumerate(horizons):
        v = np.sort(fit[:, j][np.isfinite(fit[:, j])])
        if not v.size:
            continue
        share = np.arange(1, v.size + 1) / v.size
        color = cmap(j / max(1, len(horizons) - 1))
        ax.step(v, share, where="post", color=color, lw=1.6, label=f"{t:g} s")
    ax.axvline(FIT_THRESHOLD, color="#d62728", ls="--", lw=1.2, label=f"{FIT_THRESHOLD:g} m")
    ax.set_xlim(0.0, top)
    ax.set_ylim(0.0, 1.0)
    ax.set_xlabel("distance of the ground truth to the goal path [m]")
    ax.set_ylabel("share of scenarios within")
    ax.grid(True, alpha=0.3)
    ax.legend(frameon=False, title="horizon", fontsize=8)
    ax.set_title(f"Goal fit per horizon (n = {fit.shape[0]} scenarios)")
    last = fit[:, -1][np.isfinite(fit[:, -1])]
    edges = np.linspace(0.0, top, 31)
    bx.hist(np.clip(last, 0.0, top), bins=edges, color="#1f77b4", alpha=0.8)
    bx.axvline(FIT_THRESHOLD, color="#d62728", ls="--", lw=1.2)
    within = float(np.mean(last <= FIT_THRESHOLD)) if last.size else float("nan")
    bx.set_title(f"At {horizons[-1]:g} s: {100 * within:.0f} % within {FIT_THRESHOLD:g} m")
    bx.set_xlabel(f"distance at {horizons[-1]:g} s [m] (larger values in the last bin)")
    bx.set_ylabel("scenarios")
    bx.grid(True, alpha=0.3)
    fig.suptitle("How well the goal path describes what the driver did")
    return _save(fig, path)


def _fig_grid(grid: Mapping[str, Any], a_name: str, b_name: str, path: Path, title: str) -> Path:
    plt = _plt()
    data = np.array([[np.nan if v is None else v for v in row] for row in grid["cte_mean"]])
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    im = ax.imshow(data, cmap="viridis_r", aspect="auto", origin="lower")
    fmt = {"turn_radius": lambda v: "none" if v is None else f"{v:g} m"}
    lab = {
        "lambda0": "λ0 [1/m²]",
        "alpha": "α",
        "smoothness": "w_smooth [1/m²]",
        "turn_radius": "turn radius R",
    }
    ax.set_yticks(
        range(len(grid[a_name])), [fmt.get(a_name, lambda v: f"{v:g}")(v) for v in grid[a_name]]
    )
    ax.set_xticks(
        range(len(grid[b_name])), [fmt.get(b_name, lambda v: f"{v:g}")(v) for v in grid[b_name]]
    )
    ax.set_ylabel(lab[a_name])
    ax.set_xlabel(lab[b_name])
    for i in range(data.shape[0]):
        for j in range(data.shape[1]):
            v = data[i, j]
            if not np.isfinite(v):
                ax.text(j, i, "–", ha="center", va="center", fontsize=8)
                continue
            r, g, b, _ = im.cmap(im.norm(v))
            dark = 0.299 * r + 0.587 * g + 0.114 * b < 0.5
            ax.text(
                j,
                i,
                f"{v:.3f}",
                ha="center",
                va="center",
                fontsize=8,
                color="white" if dark else "black",
            )
    fig.colorbar(im, ax=ax, label=f"mean cross-track error at {grid['horizon']:g} s [m]")
    ax.set_title(f"{title}\n{grid['method']}")
    return _save(fig, path)


def _fig_latency(results: pa.Table, order: Sequence[str], path: Path) -> Path | None:
    plt = _plt()
    rows = table_rows(results, ("method", "latency_ns", "method_ns", "track_ns"))
    parts = (
        ("method_ns", "method", "#1f77b4"),
        ("track_ns", "tracking", "#ff7f0e"),
        ("latency_ns", "sum", "#7f7f7f"),
    )
    data: dict[str, dict[str, list[float]]] = {m: {c: [] for c, _, _ in parts} for m in order}
    for r in rows:
        for c, _, _ in parts:
            if r[c]:
                data.setdefault(r["method"], {k: [] for k, _, _ in parts})[c].extend(
                    x * 1e-6 for x in r[c]
                )
    names = [m for m in data if data[m]["latency_ns"]]
    if not names:
        return None
    fig, ax = plt.subplots(figsize=(9.5, 0.75 * len(names) + 1.8))
    width = 0.26
    for k, (c, label, color) in enumerate(parts):
        pos = np.arange(len(names)) + (k - 1) * width
        values = [[max(x, 1e-4) for x in data[m][c]] or [np.nan] for m in names]
        bp = ax.boxplot(
            values,
            positions=pos,
            widths=width * 0.85,
            orientation="horizontal",
            whis=(1, 99),
            showfliers=True,
            patch_artist=True,
            flierprops={"markersize": 2, "alpha": 0.4},
        )
        for box in bp["boxes"]:
            box.set_facecolor(color)
            box.set_alpha(0.55)
        ax.plot([], [], color=color, lw=6, alpha=0.55, label=label)
    ax.set_yticks(range(len(names)), names)
    ax.invert_yaxis()
    ax.set_xscale("log")
    ax.set_xlabel("time per call [ms] (log; box: p25–p75, whiskers: p1–p99)")
    for i, m in enumerate(names):
        p50 = float(np.median(data[m]["latency_ns"]))
        ax.text(ax.get_xlim()[1], i, f" sum p50 {p50:.3g} ms", va="center", fontsize=8)
    ax.grid(True, axis="x", which="both", alpha=0.3)
    ax.legend(frameon=False, loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=3)
    ax.set_title("Latency per method: the method and its tracking timed apart (latency pass)")
    return _save(fig, path)


def _signed_bins(floor: float, top: float, per_decade: int = 4) -> FloatArray:
    """Bin edges symmetric about 0 for a symlog axis.

    Log steps over ±[floor, top], and one bin (−floor, floor) in the middle.
    """
    decades = math.log10(top / floor)
    pos = np.logspace(math.log10(floor), math.log10(top), int(round(decades * per_decade)) + 1)
    return np.concatenate([-pos[::-1], pos])


def _signed_hist(ax: Any, series: Mapping[str, Sequence[float]], colors: Sequence[str],
                 floor: float, top: float, xlabel: str) -> None:  # fmt: skip
    """Histograms of signed values on a symlog axis (|x| < floor in the middle bin)."""
    edges = _signed_bins(floor, top)
    for k, (name, vals) in enumerate(series.items()):
        v = np.clip(np.asarray(vals, float), -top, top)
        ax.hist(v, bins=edges, alpha=0.6, label=name, color=colors[k % len(colors)])
    ax.set_xscale("symlog", linthresh=floor)
    # A tick every third decade and at 0: every decade's label would overlap.
    lo, hi = round(math.log10(floor)), round(math.log10(top))
    exps = list(range(hi, lo, -3))  # the ticks nearest 0 would crowd its label
    names = ["1" if e == 0 else f"1e{e}" for e in exps]
    ticks = [-(10.0**e) for e in exps] + [0.0] + [10.0**e for e in exps[::-1]]
    ax.set_xticks(ticks, [f"−{n}" for n in names] + ["0"] + names[::-1])
    ax.tick_params(axis="x", labelsize=7)
    ax.axvline(0.0, color="#444", lw=0.8)
    ax.set_xlabel(xlabel, fontsize=9)
    ax.legend(frameon=False, fontsize=8)


def _fig_gaps(results: pa.Table, path: Path) -> Path | None:
    """Signed gaps to the reference, per scenario and per alternating waypoint.

    Left: the relative gap of each scenario, signed (a negative gap, the approximation below its
    reference, shows left of zero). Right: the per-waypoint gaps of the alternating method's
    waypoints that differ from the exact ones, split by CONTRACT §2's two labels.
    """
    plt = _plt()
    rows = table_rows(
        results,
        ("method", "reference", "objective_gap_rel", "waypoint_gaps", "waypoint_labels"),
    )
    series: dict[str, list[float]] = {}
    for r in rows:
        if r["reference"] and r["objective_gap_rel"] is not None:
            series.setdefault(f"{r['method']} vs {r['reference']}", []).append(
                r["objective_gap_rel"]
            )
    if not series:
        return None
    by_label: dict[str, list[float]] = {"not converged": [], "another stationary point": []}
    for r in rows:
        if r["waypoint_gaps"] is None or r["waypoint_labels"] is None:
            continue
        for gap, label in zip(r["waypoint_gaps"], r["waypoint_labels"], strict=True):
            if label in by_label:
                by_label[label].append(gap)
    fig, (left, right) = plt.subplots(1, 2, figsize=(13.5, 4.4))
    _signed_hist(
        left,
        {f"{name} (n = {len(v)} scenarios)": v for name, v in series.items()},
        ("#d62728", "#2ca02c", "#17becf", "#bcbd22"),
        1e-9,
        10.0,
        "relative objective gap (gap / reference), signed;\n|gap| < 1e-9 in the bin at 0",
    )
    left.set_ylabel("scenarios")
    left.set_title("Objective gap to the reference, per scenario")
    if any(by_label.values()):
        _signed_hist(
            right,
            {f"{name} (n = {len(v)} waypoints)": v for name, v in by_label.items()},
            ("#ff7f0e", "#9467bd"),
            1e-9,
            1e3,
            "F_t(alternating) − F_t(exact), signed, at the waypoints\nfarther than 1 mm from "
            "the exact y_t",
        )
        right.set_ylabel("waypoints")
    else:
        right.text(0.5, 0.5, "no alternating waypoint differs from the exact one by > 1 mm",
                   ha="center", va="center", transform=right.transAxes)  # fmt: skip
        right.set_axis_off()
    right.set_title("Alternating against exact: not converged or another stationary point")
    return _save(fig, path)


def _ellipse(cov: FloatArray, k: float, n: int = 48) -> FloatArray:
    w, v = np.linalg.eigh(cov)
    t = np.linspace(0, 2 * np.pi, n)
    circle = np.stack([np.cos(t), np.sin(t)], axis=1)
    return np.asarray((circle * (k * np.sqrt(np.maximum(w, 0.0)))) @ v.T)


def _fig_cases(
    scenarios: Sequence[Scenario], results: pa.Table, order: Sequence[str], path: Path
) -> Path | None:
    if not scenarios:
        return None
    plt = _plt()
    keys = [s.key for s in scenarios]
    sub = results.filter(pc.is_in(results["key"], value_set=pa.array(keys)))
    rows = table_rows(sub, ("key", "method", "trajectory", "mode", "status"))
    traj: dict[tuple[str, str], Any] = {(r["key"], r["method"]): r for r in rows}
    joint = next((m for m in order if m.startswith("joint_")), None)
    shown = [("pp", "PP"), ("us_alternating", "US"), ("us_exact", "US exact")]
    if joint is not None:
        shown.append((joint, f"joint ({joint[6:]})"))
    n = len(scenarios)
    cols = 2 if n > 1 else 1
    rows_n = math.ceil(n / cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(6.2 * cols, 5.4 * rows_n), squeeze=False)
    for ax, s in zip(axes.flat, scenarios, strict=False):
        p0 = s.position
        pts = [s.future, p0[None, :]]
        for line in s.lanes.centerlines.values():
            ax.plot(line[:, 0], line[:, 1], color="#cccccc", lw=1.0, zorder=1)
        goal = np.asarray(s.candidates[s.goal_index])
        ax.plot(
            goal[:, 0],
            goal[:, 1],
            color="#555555",
            lw=2.2,
            ls="--",
            zorder=2,
            label=f"goal lane ({s.goal_choice})",
        )
        learned = traj.get((s.key, "learned"))
        mode = None if learned is None else learned["mode"]
        if mode is None and s.modes is not None:
            mode = int(np.argmax(s.modes.probabilities))
        if s.modes is not None and mode is not None:
            mu = s.modes.means[mode]
            cov = s.modes.covariances[mode]
            ax.plot(mu[:, 0], mu[:, 1], color="#1f77b4", lw=1.4, zorder=4, label="learned (means)")
            for t in range(9, mu.shape[0], 10):
                e1 = _ellipse(cov[t], 1.0) + mu[t]
                e2 = _ellipse(cov[t], 2.0) + mu[t]
                ax.fill(e1[:, 0], e1[:, 1], color="#1f77b4", alpha=0.22, lw=0, zorder=3)
                ax.plot(e2[:, 0], e2[:, 1], color="#1f77b4", alpha=0.45, lw=0.7, ls=":", zorder=3)
            pts.append(mu)
        for m, label in shown:
            r = traj.get((s.key, m))
            if r is None or r["trajectory"] is None:
                continue
            xy = np.asarray(r["trajectory"], float)
            color, ls, _ = _style(m)
            ax.plot(xy[:, 0], xy[:, 1], color=color, ls=ls, lw=1.5, zorder=5, label=label)
            pts.append(xy)
        ax.plot(
            s.future[:, 0],
            s.future[:, 1],
            color="black",
            lw=3.2,
            alpha=0.55,
            zorder=4.5,
            label="ground truth",
        )
        ax.plot(*p0, marker="o", color="black", ms=6, zorder=7)
        allp = np.concatenate(pts)
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        centre, half = (lo + hi) / 2, 0.56 * float(np.max(hi - lo)) + 3.0
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_aspect("equal", adjustable="box")
        ax.set_title(f"{s.maneuver or 'scenario'}: {s.key}", fontsize=9)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(True, alpha=0.2)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(
        handles,
        labels,
        loc="lower center",
        ncol=min(len(labels), 7),
        frameon=False,
        bbox_to_anchor=(0.5, -0.03),
    )
    fig.suptitle(
        "Case studies (paper Fig. 5): the learned mode with its 1σ (filled) and 2σ (dotted) "
        "ellipses every 1 s"
    )
    fig.tight_layout(rect=(0, 0.03, 1, 0.97))
    return _save(fig, path)


def draw_figures(
    summary: Mapping[str, Any],
    results: pa.Table,
    cases: Sequence[Scenario] | None,
    folder: Path,
    *,
    case_results: pa.Table | None = None,
) -> list[Path]:
    """Draw every figure the run has data for into ``folder`` (its old PNGs removed).

    Parameters
    ----------
    summary : dict
        The run's summary (:func:`compare.report.summary.summarize`).
    results : pyarrow.Table
        The result rows (:data:`~compare.harness.store.RESULT_SCHEMA`).
    cases : sequence of Scenario, optional
        The case-study scenarios (None: no case-study panel).
    folder : Path
        Created if missing.
    case_results : pyarrow.Table, optional
        The rows of the case-study scenarios with their trajectories (default: ``results``,
        which then needs the ``trajectory`` column).

    Returns
    -------
    list of Path
        The figures drawn, in the order of :data:`FIGURES`.
    """
    folder.mkdir(exist_ok=True)
    for stale in folder.glob("*.png"):
        stale.unlink()
    order = list(summary["methods"])
    made: list[Path | None] = [_fig_cte(summary, folder / "cte_vs_horizon.png")]
    made.append(_fig_goal_fit(results, summary["goal_fit"]["horizons"], folder / "goal_fit.png"))
    ab = summary["ablation"]
    if "lambda0_alpha" in ab:
        made.append(
            _fig_grid(
                ab["lambda0_alpha"],
                "lambda0",
                "alpha",
                folder / "ablation_lambda0_alpha.png",
                "Ablation over (λ0, α)",
            )
        )
    if "smoothness_turn_radius" in ab:
        made.append(
            _fig_grid(
                ab["smoothness_turn_radius"],
                "smoothness",
                "turn_radius",
                folder / "ablation_smoothness_turn_radius.png",
                "Joint program: w_smooth × turn radius",
            )
        )
    made.append(_fig_latency(results, order, folder / "latency.png"))
    made.append(_fig_gaps(results, folder / "objective_gap.png"))
    if cases is not None:
        drawn = results if case_results is None else case_results
        made.append(_fig_cases(cases, drawn, order, folder / "case_studies.png"))
    drawn = [p for p in made if p is not None]
    drawn.sort(key=lambda p: FIGURES.index(p.name) if p.name in FIGURES else len(FIGURES))
    return drawn
