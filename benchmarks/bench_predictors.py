"""Speed of the learned predictor: training on 40,000 windows, prediction per actor.

**Training windows.** Building 40,000 synthetic scenes takes minutes, so the windows are made
from fewer (``--scenes``, default 2,100: :func:`compare.synthetic.synthetic_suite`, seed 0)
by copies: each copy moves the whole scene by a random rigid motion (the predictor's features
are invariant to it) and adds tracker noise to the history (positions 0.05 m, headings 0.01 rad,
speeds 0.1 m/s, accelerations 0.2 m/s², yaw rates 0.01 rad/s), so no two windows have the same
features. The copies are made outside the timer. The copies of one scene keep its scenario and
actor ids, so the cross-fitting treats them as one track (they go to one fold together).

**Timed.** ``KnnPredictor.fit`` on all the windows, once (``--repeats`` more), wall time; then
on the queries (``synthetic_suite`` seed 1, ``--queries`` scenes): ``predict`` of one actor at a
time (p50 / p95 over the calls) and ``predict_many`` of all of them (the time per actor, p50 /
p95 over ``--batches`` repeats), beside the kinematic predictor's; wall time
(``perf_counter``) and the process's CPU time (``process_time``). One process, one thread of
our own (numpy as installed). The load average before and after is reported: the machine's
two cores are shared, and a busy machine slows every figure.

Writes the ``predictors`` section of BENCHMARKS.md (``--no-write``: print only; ``--quick``
never writes).

Run: ``python -m benchmarks.bench_predictors`` (``--quick``: 4,000 windows, 70 queries).
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from benchmarks.common import machine, table, write_section
from compare.predictors import KinematicModel, KnnPredictor
from compare.scenario import ActorHistory, LaneGraph, Scenario
from compare.synthetic import KINDS, synthetic_suite


def _jitter(s: Scenario, rng: np.random.Generator) -> Scenario:
    """A copy of ``s`` moved by a random rigid motion, with noise on its history."""
    theta = rng.uniform(-math.pi, math.pi)
    c, sn = math.cos(theta), math.sin(theta)
    rot = np.array([[c, -sn], [sn, c]])
    shift = rng.uniform(-500.0, 500.0, size=2)

    def move(p: np.ndarray) -> np.ndarray:
        return np.asarray(p, dtype=float) @ rot.T + shift

    h = s.history
    n = len(h.xy)
    history = ActorHistory(
        xy=move(h.xy) + rng.normal(0.0, 0.05, size=(n, 2)),
        heading=h.heading + theta + rng.normal(0.0, 0.01, size=n),
        speed=np.maximum(h.speed + rng.normal(0.0, 0.1, size=n), 0.0),
        acceleration=h.acceleration + rng.normal(0.0, 0.2, size=n),
        yaw_rate=h.yaw_rate + rng.normal(0.0, 0.01, size=n),
        length=h.length,
        width=h.width,
        type=h.type,
    )
    lanes = LaneGraph({k: move(v) for k, v in s.lanes.centerlines.items()}, s.lanes.successors)
    return s.replace(
        history=history,
        future=move(s.future),
        lanes=lanes,
        candidates=[move(p) for p in s.candidates],
        modes=None,
    )


def training_windows(count: int, scenes: int, seed: int = 0) -> list[Scenario]:
    """``count`` windows from ``scenes`` synthetic scenes (module docstring)."""
    per_kind = max(1, math.ceil(scenes / len(KINDS)))
    base = synthetic_suite(seed, count_per_kind=per_kind, with_modes=False)
    rng = np.random.default_rng(12345)
    out = list(base)
    while len(out) < count:
        out.extend(_jitter(s, rng) for s in base[: count - len(out)])
    return out[:count]


def _ms(values: np.ndarray) -> tuple[str, str]:
    return f"{np.percentile(values, 50) * 1e3:.3f}", f"{np.percentile(values, 95) * 1e3:.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=40_000, help="training windows")
    ap.add_argument("--scenes", type=int, default=2_100, help="synthetic scenes copied")
    ap.add_argument("--queries", type=int, default=280, help="query scenes (seed 1)")
    ap.add_argument("--repeats", type=int, default=1, help="timed fits")
    ap.add_argument("--batches", type=int, default=5, help="timed predict_many calls")
    ap.add_argument("--quick", action="store_true", help="4,000 windows, 70 queries (no write)")
    ap.add_argument("--no-write", action="store_true", help="print only, leave BENCHMARKS.md")
    args = ap.parse_args()
    if args.quick:
        args.windows, args.scenes, args.queries = 4_000, 700, 70
    t0 = time.perf_counter()
    train = training_windows(args.windows, args.scenes)
    queries = synthetic_suite(
        1, count_per_kind=max(1, math.ceil(args.queries / len(KINDS))), with_modes=False
    )
    print(
        f"built {len(train)} windows and {len(queries)} queries in {time.perf_counter() - t0:.0f} s"
    )

    load_before = os.getloadavg()
    fits = []
    model = None
    for _ in range(max(1, args.repeats)):
        t0, c0 = time.perf_counter(), time.process_time()
        model = KnnPredictor.fit(train)
        fits.append((time.perf_counter() - t0, time.process_time() - c0))
    assert model is not None
    kinematic = KinematicModel.fit([])
    rows = []
    for name, pred in (("knn", model), ("kinematic", kinematic)):
        pred.predict_many(queries[:8])  # warm-up
        single, single_cpu = [], []
        for q in queries:
            t0, c0 = time.perf_counter_ns(), time.process_time_ns()
            pred.predict(q)
            single.append((time.perf_counter_ns() - t0) * 1e-9)
            single_cpu.append((time.process_time_ns() - c0) * 1e-9)
        batch, batch_cpu = [], []
        for _ in range(max(1, args.batches)):
            t0, c0 = time.perf_counter_ns(), time.process_time_ns()
            pred.predict_many(queries)
            batch.append((time.perf_counter_ns() - t0) * 1e-9 / len(queries))
            batch_cpu.append((time.process_time_ns() - c0) * 1e-9 / len(queries))
        rows.append(
            (
                name,
                *_ms(np.array(single)),
                _ms(np.array(single_cpu))[0],
                *_ms(np.array(batch)),
                _ms(np.array(batch_cpu))[0],
            )
        )
    load_after = os.getloadavg()
    fit_line = (
        f"`KnnPredictor.fit` on {len(train)} windows ({args.scenes} synthetic scenes and their "
        "moved, noisy copies): "
        + ", ".join(f"{wall:.1f} s wall ({cpu:.1f} s CPU)" for wall, cpu in fits)
        + f" (target ≤ 60 s on 2 cores; {model.held_out['windows']} cross-fitted held-out "
        "windows calibrate it)."
    )
    speed = table(
        [
            "predictor",
            "predict, one actor p50 [ms]",
            "p95 [ms]",
            "CPU p50 [ms]",
            f"predict_many ({len(queries)}), per actor p50 [ms]",
            "p95 [ms]",
            "CPU p50 [ms]",
        ],
        rows,
    )
    body = "\n\n".join(
        [
            "## Short-term predictors (`benchmarks/bench_predictors.py`)",
            machine(),
            f"Load average (1 min) before / after the timed part: {load_before[0]:.2f} / "
            f"{load_after[0]:.2f} (this run keeps one of the 2 cores busy; more is other work). "
            "Wall times beside the process's CPU time (all its threads): on a shared machine "
            "the CPU time is the figure that does not depend on the other jobs.",
            fit_line,
            f"Prediction on {len(queries)} held-out scenes (synthetic suite, seed 1), one actor "
            f"at a time and in one batch ({args.batches} repeats); target ≤ 1 ms per actor:",
            speed,
        ]
    )
    print(body)
    if not (args.quick or args.no_write):
        write_section("predictors", body)


if __name__ == "__main__":
    main()
