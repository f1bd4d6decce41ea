"""The ``certificate`` section of BENCHMARKS.md: the global optimum at full size.

``python -m benchmarks.bench_formulations --certificate``: the ``global`` back-end's branch and
bound (H = 60, smoothness w = 1 with the anchor, all segments), with and without monotone
progress, on the synthetic suite's scenes and the Argoverse 2 windows of ``--data`` (default
``$US_SHARED_DATA/av2``, else ``<repo>/../shared/data/av2``).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.bench_formulations import W, fmt
from benchmarks.common import machine, table, write_section
from formulations import Status
from formulations.problem import JointProblem, prepare

CERTIFICATE_TARGET = "p50 ≤ 1 s, p95 ≤ 5 s"


def av2_folder() -> Path:
    """``$US_SHARED_DATA/av2`` if the variable is set, else ``<repo>/../shared/data/av2``."""
    env = os.environ.get("US_SHARED_DATA")
    root = Path(env) if env else Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
    return root / "av2"


def certificate_problems(
    source: str, limit: int | None = None, data: Path | None = None
) -> list[tuple[str, JointProblem]]:
    """Joint problems (w = 1, anchored) of the synthetic suite or the AV2 windows.

    Each scenario is prepared as the ``joint_osqp`` method of :mod:`compare.methods` prepares it
    (the learned mode closest to the goal, the actor's footprint, its position as the anchor).
    """
    from compare.harness import load_scenario_set
    from compare.methods import get_method

    folder = None if source == "suite" else str(data or av2_folder())
    scenarios = load_scenario_set(folder, limit=limit).scenarios
    method = get_method("joint_osqp")
    out = []
    for sc in scenarios:
        st = method.prepare(sc)
        assert st.trajectory is not None
        p = prepare(
            st.trajectory, st.goal, shape=st.shape, params=st.params, smoothness=W,
            anchor=st.position,
        )  # fmt: skip
        out.append((str(getattr(sc, "key", sc.scenario_id)), p))
    return out


def bench_certificate(
    problems: list[tuple[str, JointProblem]], monotone: bool, time_limit: float
) -> dict[str, Any]:
    """Certify every problem with the branch and bound of ``global``; times, nodes, gaps."""
    from dataclasses import replace

    from formulations import global_
    from formulations.options import parse

    opts = parse("global", {"solver": "bnb", "time_limit": time_limit}, global_.OPTIONS)
    times, nodes, gaps, statuses, slowest = [], [], [], [], []
    for key, p in problems:
        q = replace(p, monotone=monotone)
        t0 = time.perf_counter()
        res = global_.solve(q, dict(opts))
        elapsed = time.perf_counter() - t0
        cert = res.certificate
        assert cert is not None
        times.append(elapsed)
        nodes.append(cert.nodes)
        gaps.append(cert.gap)
        statuses.append(res.status)
        slowest.append((elapsed, key, cert.nodes, cert.gap, res.status.name))
    slowest.sort(reverse=True)
    return {
        "times": np.array(times),
        "nodes": np.array(nodes),
        "gaps": np.array(gaps),
        "optimal": sum(s is Status.OPTIMAL for s in statuses),
        "n": len(problems),
        "slowest": slowest[:5],
    }


def certificate_main(args: argparse.Namespace) -> None:
    """The certificate section (``--certificate``)."""
    load_before = os.getloadavg()
    t_cal = time.perf_counter()
    sum(i * i for i in range(2_000_000))
    calibration = time.perf_counter() - t_cal
    data = Path(args.data) if getattr(args, "data", None) else None
    sources = {
        "suite": certificate_problems("suite"),
        "av2": certificate_problems("av2", data=data),
    }
    if args.quick:
        sources = {k: v[:: max(1, len(v) // 8)] for k, v in sources.items()}
    rows, notes = [], []
    for name, problems in sources.items():
        label = "synthetic suite" if name == "suite" else "AV2 windows"
        for monotone in (False, True):
            out = bench_certificate(problems, monotone, args.time_limit)
            t, nd = out["times"], out["nodes"]
            what = f"{label}, {'monotone' if monotone else 'free'}"
            rows.append(
                [
                    what,
                    f"{out['n']}",
                    fmt(float(np.median(t)) * 1e6),
                    fmt(float(np.percentile(t, 95)) * 1e6),
                    fmt(float(t.max()) * 1e6),
                    f"{np.median(nd):.0f} / {np.percentile(nd, 95):.0f} / {nd.max()}",
                    f"{out['optimal']}/{out['n']}",
                    f"{np.nanmax(out['gaps']):.1e}",
                    CERTIFICATE_TARGET,
                ]
            )
            print(rows[-1], flush=True)
            slow = "; ".join(
                f"{k} {e:.2f} s, {n} nodes, gap {g:.1e} ({st})" for e, k, n, g, st in out["slowest"]
            )
            notes.append(f"- {what}, slowest: {slow}")
    load_after = os.getloadavg()
    header = [
        "scenes, progress",
        "n",
        "p50",
        "p95",
        "max",
        "nodes p50 / p95 / max",
        "OPTIMAL / runs",
        "largest gap",
        "target",
    ]
    text = table(header, rows)
    print(text)
    print("\n".join(notes))
    body = "\n\n".join(
        [
            "## Global certificate at full size (`benchmarks/bench_formulations.py --certificate`)",
            machine(),
            f"Load average (1 min) before / after: {load_before[0]:.2f} / {load_after[0]:.2f} on "
            f"{os.cpu_count()} cores: the machine was shared and loaded by other jobs. A pure "
            f"Python loop of 2e6 squares took {calibration:.2f} s in this run (a measure of how "
            "loaded the core was, to compare between runs).",
            "The `global` back-end's branch and bound (`solver='bnb'`, rtol 1e-8, all segments) "
            f"at H = 60, smoothness w = {W} with the anchor, per scene from the joint problem to "
            "the certified result: the `osqp` heuristic, the exact re-solve of its assignment, "
            "the tree. The problem's preparation by `us_core` (scores, λ, exact start) is not "
            f"timed. Time limit {args.time_limit:.0f} s per scene; a scene that reaches it keeps "
            "its proven (larger) gap and status TIME_LIMIT.",
            text,
            "\n".join(notes),
        ]
    )
    if not args.no_write:
        write_section("certificate", body)
