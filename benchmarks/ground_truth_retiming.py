"""The cross-track errors of a finished run against the ground truth as recorded and retimed.

CONTRACT §4 says ground truth and learned trajectories are retimed with the same speed profile;
:mod:`compare.metrics` keeps the recorded ground-truth track instead and says why. This script
measures what the choice changes: for every row of a run's ``results.parquet`` with a
trajectory, the cross-track error against the recorded track (what the run stored, checked
here) and against the ground truth retimed with the actor's speed profile
(:func:`us_core.tracking.retime` of the future positions from the current one, at
t = 0.1 … 6 s). Prints, per method, the mean, median and 90th percentile at 6 s, the shares
above 2 m and 5 m, the rows that change by more than 1 cm and the ranking by the mean, and how
often the retimed track is cut short or extended. The figures are in BENCHMARKS.md.

Run: ``python -m benchmarks.ground_truth_retiming --run FOLDER [--data PATH]`` (``--data``
omitted: the built-in suite, as ``us-compare run`` without ``--data``).
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from compare.harness import load_scenario_set
from compare.metrics import cross_track_error
from compare.scenario import Scenario
from us_core.errors import InputError
from us_core.tracking import retime

FloatArray = np.ndarray[Any, np.dtype[np.float64]]


def retimed_future(s: Scenario) -> FloatArray | None:
    """The ground truth retimed with the actor's speed profile (None: it does not move)."""
    h = s.history
    times = np.arange(1, s.future.shape[0] + 1) * s.dt
    try:
        return retime(
            s.future, float(h.speed[-1]), float(h.acceleration[-1]), times=times, origin=s.position
        )
    except InputError:  # a track of zero length: nothing to retime along
        return None


def _length(s: Scenario, pts: FloatArray) -> float:
    steps = np.diff(np.vstack([s.position, pts]), axis=0)
    return float(np.hypot(steps[:, 0], steps[:, 1]).sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="output folder of a finished us-compare run")
    ap.add_argument("--data", default=None, help="the run's --data (default: built-in suite)")
    args = ap.parse_args()
    scenarios = {s.key: s for s in load_scenario_set(args.data).scenarios}
    rows = pq.read_table(
        f"{args.run}/results.parquet", columns=["key", "method", "trajectory", "cte"]
    ).to_pylist()
    retimed = {k: retimed_future(s) for k, s in scenarios.items()}
    both: dict[str, list[tuple[FloatArray, FloatArray]]] = {}
    for r in rows:
        if r["trajectory"] is None:
            continue
        s = scenarios[r["key"]]
        pred = np.asarray(r["trajectory"], dtype=float)
        raw = cross_track_error(pred, s.future, dt=s.dt, origin=s.position)
        if not np.allclose(raw, r["cte"], atol=1e-9):
            raise SystemExit(f"{r['key']} {r['method']}: the run's CTE is not recomputed here")
        g = retimed[r["key"]]
        ret = raw if g is None else cross_track_error(pred, g, dt=s.dt, origin=s.position)
        both.setdefault(r["method"], []).append((raw, ret))
    moved = [(s, g) for k, s in scenarios.items() if (g := retimed[k]) is not None]
    diff = np.array([_length(s, g) - _length(s, s.future) for s, g in moved])
    print(
        f"{len(scenarios)} scenarios; retimed track shorter than recorded (cut) in "
        f"{int((diff < -0.01).sum())}, longer (extended) in {int((diff > 0.01).sum())}, "
        f"median |difference| {np.median(np.abs(diff)):.1f} m; not moving (kept): "
        f"{len(scenarios) - len(moved)}\n"
    )
    print("| method | mean 6 s | median 6 s | p90 6 s | > 2 m | > 5 m | rows changed > 1 cm |")
    print("|---|---|---|---|---|---|---|")
    means: dict[str, tuple[float, float]] = {}
    for m, pairs in both.items():
        a = np.array([p[0][-1] for p in pairs])
        b = np.array([p[1][-1] for p in pairs])
        means[m] = (float(a.mean()), float(b.mean()))

        def cell(f: Any, a: FloatArray = a, b: FloatArray = b) -> str:
            return f"{f(a):.3g} → {f(b):.3g}"

        print(
            f"| {m} | {cell(np.mean)} | {cell(np.median)} | "
            f"{cell(lambda x: np.percentile(x, 90))} | "
            f"{cell(lambda x: 100 * (x > 2).mean())} % | {cell(lambda x: 100 * (x > 5).mean())} % "
            f"| {int((np.abs(a - b) > 0.01).sum())}/{len(a)} |"
        )
    print(
        "\nranking by the mean at 6 s, recorded:",
        ", ".join(sorted(means, key=lambda m: means[m][0])),
    )
    print(
        "ranking by the mean at 6 s, retimed: ", ", ".join(sorted(means, key=lambda m: means[m][1]))
    )


if __name__ == "__main__":
    main()
