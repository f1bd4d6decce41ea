"""Time the turn radius on every back-end on the seeded family of hard scenes (issue 9 §2).

The family is :func:`benchmarks.scenes.turn_family` (the scenes of
``tests/formulations/test_turn_radius_family.py``): U-turns and tight turns cut or overshot,
sparse lanes of 2–3 long segments, stops with coincident waypoints, lanes left at the
breakaway; smoothness w = 1 with the anchor, every scene with R = 5, 8 and 12 m. Back-ends:
``osqp``, ``banded`` and ``cvxpy`` in the convex mode of :mod:`formulations.turn_convex` (the
same steps after each one's own exact R-free loop), ``casadi`` with its IPOPT NLP. Each call
is ``solve_joint`` end to end, construction included (the exact start, the solver's set-up,
CasADi's NLP function for a new thinning, cvxpy's compile on its first call in the process;
one untimed call per back-end first, for the imports and JIT).
Wall time (``perf_counter``) and CPU time (``process_time``) per call. The host probe is read
between blocks of about 0.5 s of calls (:meth:`benchmarks.common.HostProbe.tagged`): a call
counts as *at the quiet host's speed* when both readings around its block are within
:data:`benchmarks.common.PROBE_QUIET_LIMIT_US`, and those calls' p50 is shown beside all calls'
(each call runs once: a first call's construction cannot be repeated).

A result *passes* when its status has a solution and its own arrays pass every check
(turn radius within 1 %); *honest* when it passes or has a non-solution status; *converged*
when its status is ``OPTIMAL``. The J gap
compares the convex mode's J with the NLP's where both pass (*within 5 %*: either side;
*≤ NLP + 5 %*: not above it by more, the NLP being a local method too).

Run from the repository root: ``python -m benchmarks.bench_turn_radius`` (``--horizon 30``
for the tests' horizon, ``--count N`` scenes, ``--quick`` for 10, ``--backends osqp,casadi``
for a subset, ``--no-write`` to leave BENCHMARKS.md alone). Writes the ``turn_radius``
section.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass

import numpy as np

from benchmarks.common import PROBE_QUIET_LIMIT_US, HostProbe, machine, quiet, table, write_section
from benchmarks.scenes import Scene, turn_family
from formulations import Status, solve_joint

BACKENDS = ("osqp", "banded", "cvxpy", "casadi")
RADII = (5.0, 8.0, 12.0)
W = 1.0
TARGETS = {
    "osqp": "p50 ≤ 5 ms",
    "banded": "p50 ≤ 5 ms",
    "cvxpy": "p50 ≤ 5 ms",
    "casadi": "p50 ≤ 15 ms",
}


@dataclass(frozen=True)
class Run:
    """One call: the scene's index, R, whether it passed / was honest / converged, J, times.

    ``quiet``: whether the host ran at its quiet speed around the call (:meth:`HostProbe.tagged`).
    """

    scene: int
    radius: float
    passed: bool
    honest: bool
    converged: bool
    objective: float
    wall: float
    cpu: float
    quiet: bool = False


def solve(sc: Scene, backend: str, radius: float) -> tuple[bool, bool, bool, float, float, float]:
    """One timed ``solve_joint``: passed, honest, converged, J, wall time and CPU time."""
    w0, c0 = time.perf_counter(), time.process_time()
    res = solve_joint(
        sc.trajectory, sc.goal, smoothness=W, anchor=sc.anchor, backend=backend, turn_radius=radius
    )
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    passed = res.status.has_solution and not res.residuals().violations()
    honest = passed or not res.status.has_solution
    return passed, honest, res.status is Status.OPTIMAL, res.objective, wall, cpu


def bench(scenes: list[Scene], backend: str, probe: HostProbe) -> list[Run]:
    solve(scenes[0], backend, RADII[0])  # imports, JIT, first compile
    keys = [(i, radius) for i in range(len(scenes)) for radius in RADII]
    calls = [lambda i=i, r=r: solve(scenes[i], backend, r) for i, r in keys]
    got, quiet_at = probe.tagged(calls)
    return [Run(i, r, *g, quiet=q) for (i, r), g, q in zip(keys, got, quiet_at, strict=True)]


def ms(seconds: list[float]) -> str:
    return f"{1e3 * float(np.median(seconds)):.1f} / {1e3 * float(np.percentile(seconds, 95)):.1f}"


def at_quiet(seconds: list[float]) -> str:
    """The wall p50 [ms] of the calls at the quiet host's speed and their count."""
    if not seconds:
        return "– (0)"
    return f"{1e3 * float(np.median(seconds)):.1f} ({len(seconds)})"


def rows_of(backend: str, runs: list[Run]) -> list[list[str]]:
    out = []
    for radius in (*RADII, None):
        sel = [r for r in runs if radius is None or r.radius == radius]
        out.append(
            [
                backend,
                "all" if radius is None else f"{radius:g}",
                str(len(sel)),
                f"{100 * np.mean([r.passed for r in sel]):.1f} %",
                f"{100 * np.mean([r.honest for r in sel]):.1f} %",
                f"{100 * np.mean([r.converged for r in sel]):.1f} %",
                ms([r.wall for r in sel]),
                ms([r.cpu for r in sel]),
                at_quiet([r.wall for r in sel if r.quiet]),
                TARGETS[backend] if radius is None else "",
            ]
        )
    return out


def gap_rows(results: dict[str, list[Run]]) -> list[list[str]]:
    nlp = {(r.scene, r.radius): r for r in results.get("casadi", [])}
    if not nlp:
        return []
    out = []
    for backend in (b for b in ("osqp", "banded", "cvxpy") if b in results):
        gaps = np.array(
            [
                (r.objective - nlp[r.scene, r.radius].objective)
                / max(1.0, abs(nlp[r.scene, r.radius].objective))
                for r in results[backend]
                if r.passed and nlp[r.scene, r.radius].passed
            ]
        )
        out.append(
            [
                f"{backend} − casadi",
                str(gaps.size),
                f"{np.median(gaps):.2e}",
                f"{gaps.max():.3g}",
                f"{gaps.min():.3g}",
                f"{100 * np.mean(np.abs(gaps) <= 0.05):.1f} %",
                f"{100 * np.mean(gaps <= 0.05):.1f} %",
            ]
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=200, help="scenes of the family")
    ap.add_argument("--horizon", type=int, default=60, help="H (the tests use 30)")
    ap.add_argument("--quick", action="store_true", help="10 scenes")
    ap.add_argument("--no-write", action="store_true", help="do not touch BENCHMARKS.md")
    ap.add_argument("--backends", default=",".join(BACKENDS), help="comma-separated subset")
    args = ap.parse_args()
    backends = [b for b in BACKENDS if b in args.backends.split(",")]
    count = 10 if args.quick else args.count
    scenes = turn_family(count, horizon=args.horizon)
    load_before = os.getloadavg()[0]
    probe = HostProbe()
    results = {b: bench(scenes, b, probe) for b in backends}
    load_after = os.getloadavg()[0]
    header = ["back-end", "R [m]", "runs", "pass", "honest", "converged", "wall p50 / p95 [ms]"]
    header += ["CPU p50 / p95 [ms]", "wall p50 at the quiet host's speed [ms] (runs)", "target"]
    main_table = table(header, [row for b in backends for row in rows_of(b, results[b])])
    gap_header = ["J gap (J − J_NLP) / max(1, J_NLP)", "scenes", "median", "max", "min"]
    gap_table = table([*gap_header, "within 5 %", "≤ NLP + 5 %"], gap_rows(results))
    print(main_table, gap_table, sep="\n\n")
    calm = quiet(load_before)
    body = "\n\n".join(
        [
            "## Turn radius on every back-end (`benchmarks/bench_turn_radius.py`)",
            machine(),
            f"Load average (1 min) before / after: {load_before:.2f} / {load_after:.2f}; the "
            f"machine was {calm} (this run keeps one of the 2 cores busy).",
            f"{count} scenes of `benchmarks.scenes.turn_family` (H = {args.horizon}; U-turns, "
            "tight turns, sparse lanes, stops, breakaways), each with R = 5, 8, 12 m, "
            f"smoothness w = {W:g} with the anchor; `solve_joint` end to end, construction "
            "included. *pass*: a solution status whose arrays pass every check; *honest*: "
            "passes or has a non-solution status (must be 100 %); *converged*: status OPTIMAL "
            "(issue 9: ≥ 98 %). *At the quiet host's speed*: the calls whose block of about "
            f"0.5 s had a host probe ≤ {PROBE_QUIET_LIMIT_US:.0f} µs before and after it "
            "(`benchmarks.common.HostProbe.tagged`; each call runs once, so these are the calls "
            "that happened to run while the host was quiet).",
            main_table,
            gap_table,
        ]
    )
    if not args.no_write:
        write_section("turn_radius", body)


if __name__ == "__main__":
    main()
