"""The exact monotone dynamic program (w_smooth = 0, no turn radius) beside the heuristic.

``python -m benchmarks.bench_formulations --dp``: :mod:`formulations.monotone` on the numba
kernel and on the numpy path, timed alternately with ``solve_joint(..., monotone=True,
smoothness=0, backend="osqp")`` on the same scene in the same run, and the check that both J's
agree to 1e-9 relative (issue 9). Writes the ``monotone`` section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from benchmarks.common import machine, quiet, table, write_section
from benchmarks.scenes import Scene
from formulations import Status, monotone, solve_joint
from formulations.problem import JointProblem, prepare

#: The issue's demand on the heuristic against the exact program: relative J.
AGREE_REL = 1e-9

HEADER = [
    "call",
    "p50",
    "p95",
    "CPU p50",
    "heuristic p50",
    "heuristic p95",
    "heuristic CPU p50",
    "p50 ratio",
    "CPU ratio",
    "runs",
]


def _pair(
    first: Callable[[], Any], second: Callable[[], Any], repeats: int
) -> tuple[np.ndarray, np.ndarray, Any, Any]:
    """Wall and CPU times [s] (rows: first, second) of the two called in turn, last results.

    Alternating keeps a loaded machine's slow spells from favouring either; CPU time (the
    process's) is inflated less by other jobs than wall time.
    """
    a, b = first(), second()
    wall = np.empty((2, repeats))
    cpu = np.empty((2, repeats))
    for i in range(repeats):
        for j, fn in enumerate((first, second)):
            t0, c0 = time.perf_counter(), time.process_time()
            out = fn()
            cpu[j, i] = time.process_time() - c0
            wall[j, i] = time.perf_counter() - t0
            a, b = (out, b) if j == 0 else (a, out)
    return wall, cpu, a, b


def _fmt(seconds: float) -> str:
    us = seconds * 1e6
    return f"{us / 1e3:.2f} ms" if us >= 1e3 else f"{us:.0f} µs"


def _row(name: str, wall: np.ndarray, cpu: np.ndarray, runs: str) -> list[str]:
    p50, p95 = np.median(wall, axis=1), np.percentile(wall, 95, axis=1)
    c50 = np.median(cpu, axis=1)
    cpu_ratio = f"{c50[0] / c50[1]:.2f}" if c50[1] > 0 else "–"
    return [
        name,
        _fmt(p50[0]),
        _fmt(p95[0]),
        _fmt(c50[0]),
        _fmt(p50[1]),
        _fmt(p95[1]),
        _fmt(c50[1]),
        f"{p50[0] / p50[1]:.2f}",
        cpu_ratio,
        runs,
    ]


def bench_dp(scs: list[Scene], repeats: int) -> tuple[list[list[str]], list[str]]:
    """Rows per path (numba, numpy) and the agreement notes."""
    from us_core import _kernels as K

    rows: list[list[str]] = []
    notes: list[str] = []
    paths = (["numba"] if monotone._NB is not None else []) + ["numpy"]
    js: dict[str, list[float]] = {}
    for path in paths:
        monotone.USE_NUMBA = K.USE_NUMBA = path == "numba"
        walls: dict[str, list[np.ndarray]] = {"dp": [], "exact": []}
        cpus: dict[str, list[np.ndarray]] = {"dp": [], "exact": []}
        rel, pieces, good = [], [], 0
        js[path] = []
        for sc in scs:
            problem = prepare(sc.trajectory, sc.goal, anchor=sc.anchor)

            def heuristic(sc: Scene = sc) -> Any:
                return solve_joint(
                    sc.trajectory, sc.goal, anchor=sc.anchor, smoothness=0.0, monotone=True,
                    backend="osqp",
                )  # fmt: skip

            def exact(sc: Scene = sc) -> Any:
                return monotone.monotone_exact(sc.trajectory, sc.goal, anchor=sc.anchor)

            def dp(p: JointProblem = problem) -> Any:
                return monotone.solve_monotone(p)

            w, c, sol, res = _pair(dp, heuristic, repeats)
            walls["dp"].append(w)
            cpus["dp"].append(c)
            w, c, _, _ = _pair(exact, heuristic, repeats)
            walls["exact"].append(w)
            cpus["exact"].append(c)
            good += res.status is Status.OPTIMAL
            rel.append(abs(res.objective - sol.objective) / abs(sol.objective))
            pieces.append(sol.max_pieces)
            js[path].append(sol.objective)
        n = len(scs)
        label = "numba kernel" if path == "numba" else "numpy path (us_core on numpy too)"
        runs = f"{n} scenes × {repeats}"
        for key, what in (
            ("dp", "`solve_monotone(problem)`: the DP, y and J"),
            ("exact", "`monotone_exact(...)`: prepare (us_core) + the DP"),
        ):
            wall, cpu = np.hstack(walls[key]), np.hstack(cpus[key])
            rows.append(_row(f"{what}, {label}", wall, cpu, runs))
        worst = max(rel)
        agree = sum(r <= AGREE_REL for r in rel)
        notes.append(
            f"- {path}: the heuristic's J equals the exact DP's to {AGREE_REL:g} relative on "
            f"{agree}/{n} scenes (largest relative difference {worst:.1e}; heuristic OPTIMAL "
            f"{good}/{n}); pieces of the largest stage p50 {np.median(pieces):.0f}, "
            f"max {max(pieces)}."
        )
        if agree < n or good < n:
            print(f"WARNING: {notes[-1]}", flush=True)
    monotone.USE_NUMBA = monotone._NB is not None
    K.USE_NUMBA = K._NB is not None
    if len(js) == 2:
        a, b = np.array(js["numba"]), np.array(js["numpy"])
        notes.append(
            f"- numba against numpy: largest relative J difference {np.max(np.abs(a - b) / b):.1e}."
        )
    return rows, notes


def dp_main(args: argparse.Namespace, scs: list[Scene], repeats: int) -> None:
    """The ``monotone`` section (``--dp``)."""
    load_before = os.getloadavg()
    rows, notes = bench_dp(scs, repeats)
    load_after = os.getloadavg()
    text = table(HEADER, rows)
    print(text)
    print("\n".join(notes))
    calm = quiet(load_before[0])
    h, k = scs[0].trajectory.horizon, scs[0].goal.num_segments
    body = "\n\n".join(
        [
            "## Joint program, the exact monotone DP (`benchmarks/bench_formulations.py --dp`)",
            machine(),
            f"Load average (1 min) before / after: {load_before[0]:.2f} / {load_after[0]:.2f} on "
            f"{os.cpu_count()} cores; the machine was {calm} (this run keeps one core busy). "
            "CPU columns are the process's CPU time, which the load inflates less than wall time.",
            f"{len(scs)} scenes of `benchmarks/scenes.py` (random, U-turn, sparse segments, "
            f"leaving the lane; H = {h}, K = {k}, x ≈ 1000 m), anchored, w_smooth = 0, no turn "
            "radius: the exact monotone optimum of `formulations.monotone`, each call timed "
            "in turn with the heuristic `solve_joint(..., monotone=True, smoothness=0, "
            'backend="osqp")` on the same scene (the heuristic columns; ratio = DP / heuristic). '
            "The heuristic starts from this DP's optimum and confirms it with its QP, so it "
            "includes one DP call.",
            text,
            "\n".join(notes),
        ]
    )
    if not args.no_write:
        write_section("monotone", body, after="formulations")
