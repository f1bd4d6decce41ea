"""Time ``us_core.stitch`` (both methods) and ``stitch_batch`` against a per-waypoint loop.

H = 60 waypoints, K = 10, 50, 90, 200, 500 segments, 1, 10, 100, 1000 actors, rectangle
footprints, the whole pipeline (scores, schedule, solve, extension) per call. Prints median and
p95 per actor and the peak memory of a batch call, for the numpy path and, when numba is
installed, the compiled path, beside the plain loop of ``loop_baseline.py`` in the same run.
Writes the tables into the ``us_core`` section of BENCHMARKS.md. The compiled path's figures
with a target (K = 90) are also measured at the host's quiet speed
(:meth:`benchmarks.common.HostProbe.at_quiet_speed`; ``--quiet-wait`` bounds that pass).

Run: ``python -m benchmarks.bench_us_core`` (``--quick`` for a short smoke run).
"""

from __future__ import annotations

import argparse
import time
import tracemalloc
from collections.abc import Callable
from functools import partial

import numpy as np

from benchmarks.common import (
    PROBE_QUIET_LIMIT_US,
    HostProbe,
    machine,
    quiet_pass,
    table,
    timings,
    write_section,
)
from benchmarks.loop_baseline import stitch_loop
from us_core import ActorShape, GaussianTrajectory, GoalPath, StitchParams, stitch, stitch_batch
from us_core import _kernels as K

H = 60
SHAPE = ActorShape(4.5, 1.9)


def scene(k: int, rng: np.random.Generator) -> tuple[GaussianTrajectory, GoalPath]:
    """Build the paper's intersection case with K lane segments.

    The lane turns left (R = 40 m) after 35 m; the learned trajectory follows it for 3 s, then
    keeps going straight (breakaway near 5 s).
    """
    s = np.linspace(0.0, 150.0, k + 1)
    turn = np.clip(s - 35.0, 0.0, None) / 40.0
    straight = np.minimum(s, 35.0)
    pts = np.c_[straight + 40.0 * np.sin(turn), 40.0 * (1 - np.cos(turn))]
    goal = GoalPath(pts + [1000.0, 500.0])  # map-like coordinates
    t = np.arange(1, H + 1) * 0.1
    x = 10.0 * t
    lane_y = np.interp(x, pts[:, 0], pts[:, 1])
    y = np.where(t < 3.0, lane_y, np.interp(30.0, pts[:, 0], pts[:, 1]))
    means = np.c_[x, y] + rng.normal(0, 0.05, (H, 2)) + [1000.0, 500.0]
    sd = 0.2 + 0.3 * t
    cov = np.zeros((H, 2, 2))
    cov[:, 0, 0], cov[:, 1, 1] = sd**2, (0.5 * sd) ** 2
    return GaussianTrajectory(means, cov), goal


def stats(seconds: np.ndarray, per: int = 1) -> tuple[float, float]:
    """Median and p95 in microseconds per actor."""
    us = seconds / per * 1e6
    return float(np.median(us)), float(np.percentile(us, 95))


def fmt(v: float) -> str:
    return f"{v:.0f}" if v >= 100 else f"{v:.1f}"


def cpu_per_actor(fn: Callable[[], object], repeats: int, actors: int) -> float:
    """Median CPU time (``process_time``, all threads) per actor in µs, after one warm-up call.

    CPU time, not wall time: on a shared, loaded machine the wall time of a batch counts the
    other processes' turns too. With threads it adds up the threads' time.
    """
    fn()
    out = np.empty(repeats)
    for i in range(repeats):
        c0 = time.process_time()
        fn()
        out[i] = time.process_time() - c0
    return float(np.median(out)) / actors * 1e6


def wall(fn: Callable[[], object]) -> float:
    """One call's wall time [s]."""
    t0 = time.perf_counter_ns()
    fn()
    return (time.perf_counter_ns() - t0) * 1e-9


def at_quiet(probe: HostProbe, fn: Callable[[], object], calls: int, per: int = 1) -> float | None:
    """p50 [µs per actor] of ``calls`` calls at the host's quiet speed (None if none came)."""
    fn()
    got = quiet_pass(probe, [partial(wall, fn)] * calls)
    return stats(np.array(got), per)[0] if got else None


def size_ratios(
    trajs: list[GaussianTrajectory], goal: GoalPath, rounds: int = 6
) -> dict[int, float]:
    """CPU per actor of batches of 100 and 1000 actors over that of batches of 10.

    The sizes run in turn, each on the first 1000 actors (in batches of its size), ``rounds``
    times; the ratio is the median over the rounds of the ratios within a round, so the host's
    slow spells (seconds to minutes) fall on all sizes alike.
    """

    def per_actor(a: int) -> float:
        c0 = time.process_time()
        for lo in range(0, 1000, a):
            stitch_batch(trajs[lo : lo + a], goal, shapes=SHAPE, method="exact")
        return time.process_time() - c0

    per_actor(10), per_actor(1000)  # warm
    got = np.array([[per_actor(a) for a in (10, 100, 1000)] for _ in range(rounds)])
    return {a: float(np.median(got[:, j] / got[:, 0])) for j, a in ((1, 100), (2, 1000))}


def peak_mib(fn: Callable[[], object]) -> float:
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 2**20


def run(
    ks: list[int], actors: list[int], repeats: int, paths: list[str], quiet_wait: float = 300.0
) -> str:
    rng = np.random.default_rng(0)
    params = StitchParams()
    single_rows, batch_rows = [], []
    measured: dict[tuple[str, int, str], float] = {}
    quiet: dict[tuple[str, int, str], float | None] = {}  # the targets' figures, quiet host
    probe = HostProbe(quiet_wait)
    for k in ks:
        traj, goal = scene(k, rng)
        loop = {
            m: stats(
                timings(partial(stitch_loop, traj, goal, SHAPE, params, m), max(5, repeats // 10))
            )[0]
            for m in ("exact", "alternating")
        }
        for path in paths:
            K.USE_NUMBA = path == "numba"
            row = [path, k]
            for m in ("exact", "alternating"):
                one = partial(stitch, traj, goal, shape=SHAPE, method=m)
                p50, p95 = stats(timings(one, repeats))
                if path == "numba" and k == 90:
                    quiet[(path, k, m)] = at_quiet(probe, one, repeats)
                row += [fmt(p50), fmt(p95), fmt(loop[m]), f"{loop[m] / p50:.0f}×"]
                measured[(path, k, m)] = p50
                measured[(path, k, f"{m} speed-up")] = loop[m] / p50
            single_rows.append(row)
            print(" | ".join(map(str, row)), flush=True)
            for a in actors:
                trajs = [
                    GaussianTrajectory(traj.means + rng.normal(0, 0.3, (H, 2)), traj.covariances)
                    for _ in range(a)
                ]
                reps = max(3, repeats // a)
                call = partial(stitch_batch, trajs, goal, shapes=SHAPE, method="exact")
                p50, p95 = stats(timings(call, reps, warmup=1), per=a)
                cpu = cpu_per_actor(call, reps, a)
                mem = peak_mib(call)
                batch_rows.append([path, k, a, fmt(p50), fmt(p95), fmt(cpu), f"{mem:.1f}"])
                measured[(path, k, f"batch {a}")] = p50
                if path == "numba" and k == 90 and a == 100:
                    quiet[(path, k, f"batch {a}")] = at_quiet(probe, call, 30, a)
            if path == "numpy" and k == 90:
                trajs = [
                    GaussianTrajectory(traj.means + rng.normal(0, 0.3, (H, 2)), traj.covariances)
                    for _ in range(1000)
                ]
                for a, ratio in size_ratios(trajs, goal, 3 if repeats < 100 else 10).items():
                    measured[(path, k, f"batch {a} / batch 10")] = ratio
                print(" | ".join(map(str, batch_rows[-1])), flush=True)
    K.USE_NUMBA = K._NB is not None
    r = stitch(*scene(90, np.random.default_rng(0)), shape=SHAPE, method="exact")
    misses = int((r.scores < 1.0).sum())
    return "\n\n".join(
        [
            "## us_core: `stitch` and `stitch_batch`",
            machine(),
            f"Scene: H = {H}, the lane turns left (R = 40 m) after 35 m and the learned "
            f"trajectory goes straight after 3 s (breakaway T = {r.breakaway} at K = 90); "
            "rectangle footprints "
            "4.5 × 1.9 m; map coordinates (x ≈ 1000 m). Whole pipeline per call (scores, "
            "schedule, solve, extension, result). Times in µs: median and p95 over the repeats; "
            "the loop is `benchmarks/loop_baseline.py` (same numbers, one waypoint at a time), "
            "timed in the same run. CPU p50 is the process's CPU time per actor (all threads: "
            "the compiled batch runs on threads; less sensitive than wall time to other "
            "processes on a shared machine). Peak memory is tracemalloc's: numpy's allocations "
            "and the results; numba's runtime allocates the compiled kernels' arrays outside it.",
            "### One actor per call",
            table(
                [
                    "path",
                    "K",
                    "exact p50",
                    "exact p95",
                    "loop exact p50",
                    "speed-up",
                    "alternating p50",
                    "alternating p95",
                    "loop alternating p50",
                    "speed-up",
                ],
                single_rows,
            ),
            "### Batch (`stitch_batch`, exact), per actor",
            table(
                [
                    "path",
                    "K",
                    "actors",
                    "p50 µs/actor",
                    "p95 µs/actor",
                    "CPU p50 µs/actor",
                    "peak MiB (tracemalloc)",
                ],
                batch_rows,
            ),
            targets(measured, quiet, misses),
        ]
    )


#: The issue's targets at H = 60, K = 90: (path, measurement, bound, "max" or "min", why missed).
TARGETS = [
    (
        "numpy",
        "exact",
        1300.0,
        "max",
        "the numpy pipeline is ~40 small array calls; "
        "most of its time is the footprint-vertex scores of the footprints that miss the lane",
    ),
    (
        "numpy",
        "alternating",
        2000.0,
        "max",
        "M = 10 Euclidean projections of all waypoints on "
        "all segments, each a few (H × K) array passes",
    ),
    (
        "numpy",
        "exact speed-up",
        15.0,
        "min",
        "the loop baseline is itself vectorised across the "
        "segments (numpy per waypoint), so it is fast at K = 90, while the numpy pipeline pays a "
        "fixed cost of ~40 array calls; the compiled path clears the ratio many times over",
    ),
    ("numpy", "alternating speed-up", 15.0, "min", "as for exact"),
    (
        "numpy",
        "batch 100",
        300.0,
        "max",
        "the numpy kernels build (actors × waypoints × "
        "vertices × segments) temporaries, which at 100 actors leave the cache: memory-bound; "
        "the compiled path is the batch path",
    ),
    (
        "numpy",
        "batch 100 / batch 10",
        1.0,
        "max",
        "the chunks of a batch pay the pipeline's fixed cost each (CHUNK_ELEMENTS)",
    ),
    (
        "numpy",
        "batch 1000 / batch 10",
        1.0,
        "max",
        "the chunks of a batch pay the pipeline's fixed cost each (CHUNK_ELEMENTS)",
    ),
    (
        "numba",
        "exact",
        100.0,
        "max",
        "scores dominate: each footprint that misses the lane "
        "needs a Mahalanobis search over the segments for its 4 vertices (pruned by bounding "
        "boxes of runs of 8 segments); the rest is ~30 µs of Python around two compiled calls",
    ),
    ("numba", "alternating", 200.0, "max", "M = 10 pruned projections per waypoint"),
    (
        "numba",
        "batch 100",
        30.0,
        "max",
        "the compiled batch spreads the actors over the machine's 2 cores (numba prange, the "
        "same numbers as one call each); its figure follows the host's speed more than the "
        "code's (the machine line's probe runs this kernel on 1 thread): on 2026-12-24 the same "
        "code took 20.9 µs per actor at 13:57 UTC and 41.5 µs at 14:10. Most of an actor is "
        "the vertex scores of the footprints that miss the lane",
    ),
]


def _verdict(value: float | None, bound: float, kind: str) -> str:
    if value is None:
        return "–"
    return "met" if (value <= bound if kind == "max" else value >= bound) else "missed"


def _shown(value: float | None, unit: str) -> str:
    if value is None:
        return "–"
    return f"{value:.2f}{unit}" if unit == "×" else f"{value:.0f}{unit}"


def targets(
    measured: dict[tuple[str, int, str], float],
    quiet: dict[tuple[str, int, str], float | None],
    misses: int,
) -> str:
    """The targets table: measured value, at the quiet host's speed, bound, verdicts, why."""
    rows = []
    for path, what, bound, kind, why in TARGETS:
        value = measured.get((path, 90, what))
        if value is None:
            continue
        unit = "×" if "speed-up" in what or "/" in what else " µs"
        sign = "≤" if kind == "max" else "≥"
        at_quiet = quiet.get((path, 90, what))
        ok = "met" in (_verdict(value, bound, kind), _verdict(at_quiet, bound, kind))
        rows.append(
            [
                path,
                what,
                _shown(value, unit),
                _verdict(value, bound, kind),
                _shown(at_quiet, unit),
                _verdict(at_quiet, bound, kind),
                f"{sign} {bound:g}{unit}",
                "" if ok else why,
            ]
        )
    header = ["path", "measurement", "measured", "", "at the quiet host's speed", ""]
    return "\n\n".join([
        "### Against the issue's targets (K = 90, p50 per actor)",
        f"In this scene {misses} of {H} footprints miss the lane (their scores need the vertex "
        "distances); a trajectory that stays on its lane is cheaper. *At the quiet host's "
        "speed*: the compiled path's calls again, in blocks of about 0.5 s between two host "
        f"probes, kept only when both read ≤ {PROBE_QUIET_LIMIT_US:.0f} µs "
        "(`benchmarks.common.HostProbe.at_quiet_speed`; as many calls as the row above, the "
        "batch 30). *batch 100 / batch 10* and *batch 1000 / batch 10*: CPU per actor of the "
        "numpy batch at that size over its CPU per actor at 10 actors, the sizes run in turn "
        "on the same 1000 actors (`size_ratios`: the median of the rounds' ratios).",
        table([*header, "target", "why missed"], rows),
    ])  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few sizes and repeats (smoke run)")
    parser.add_argument("--no-write", action="store_true", help="print only, leave BENCHMARKS.md")
    parser.add_argument("--ks", type=int, nargs="+", help="segment counts K (default: all)")
    parser.add_argument("--actors", type=int, nargs="+", help="batch sizes (default: all)")
    parser.add_argument(
        "--quiet-wait",
        type=float,
        default=300.0,
        help="seconds the passes at the quiet host's speed may take in all, waiting for the "
        "host to be quiet included (0: none)",
    )
    args = parser.parse_args()
    paths = ["numpy"] + (["numba"] if K._NB is not None else [])
    ks, actors, repeats = [10, 50, 90, 200, 500], [1, 10, 100, 1000], 300
    if args.quick:
        ks, actors, repeats = [10, 90], [1, 10], 20
    body = run(args.ks or ks, args.actors or actors, repeats, paths, args.quiet_wait)
    print(body)
    if not args.no_write:
        write_section("us_core", body)


if __name__ == "__main__":
    main()
