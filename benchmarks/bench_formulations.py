"""Time the joint program's back-ends beside the raw solver calls of the same problems.

H = 60 waypoints, K ≈ 90 segments (the scenes of ``benchmarks/scenes.py``, as in the tests: random,
U-turn, sparse segments, a trajectory leaving the lane, all near map coordinates x ≈ 1000 m),
smoothness w = 1 with the anchor y_0. For every back-end the wrapper's time is printed beside the
raw solver call on the very same data in the same run:

- ``osqp``: cold = solver object built, set up and solved once (from the exact per-waypoint
  start); warm re-solve = ``update(means, covariances)`` of the next frame (means moved by
  2 cm, covariances scaled by ±2 %) and ``solve()`` with the warm start, with and without the
  exact polish; raw = ``osqp.OSQP.update`` + ``warm_start`` + ``solve`` with the QP data
  prepared beforehand.
- ``cvxpy``: the DPP problem's first compile, then update + re-solve; raw = Clarabel's
  ``solve_via_data`` on the same canonical data.
- ``casadi``: the turn-radius NLP's first round, started from the same frame's QP solution;
  raw = the compiled ``casadi.Function`` call alone; convergence = IPOPT ``Solve_Succeeded``.
- ``global``: 20 waypoints, 30 segments, every segment a candidate: SCIP's time to the
  certified optimum (SCIP's own solving time as the raw figure) and the certified gap.

``--certificate`` runs the certificate section instead: the ``global`` back-end's branch and
bound at full size (H = 60, smoothness w = 1 with the anchor, all segments), with and without
monotone progress, on the synthetic suite's scenes and the Argoverse 2 windows of ``--data``
(default ``<repo>/../shared/data/av2``; the compare loaders, the learned mode each method
uses): time from the joint problem to the certified result (the ``osqp`` heuristic included,
the problem's preparation by ``us_core`` not), nodes, the proven gap. It writes the
``certificate`` section.

- ``banded``: ``solve_joint(backend="banded")`` end to end (exact stitch start, reassignment
  rounds, audited result) with the numba kernel and on the numpy path (``K.USE_NUMBA`` off for
  us_core too), beside ``solve_joint(backend="osqp")`` on the same scenes in the same run (the
  ratio column) in two ways: the scenes' calls in a row, as a stack calls it for a frame's
  actors, in passes that alternate with osqp's pass over the same scenes (the row with the
  target); and each call right after osqp's on the same scene, whose work then fills the
  caches (a call between other work: 1.5–2× slower on this machine); the split of its p50
  into setup (the exact stitch and the solver's set-up), the banded solves and the rest (the
  loop's projections and J, the path and the audit, in :mod:`formulations.reassign`); the
  stateful warm re-solve beside OSQP's; and ``solve_joint_batch`` per actor at 100 actors
  beside osqp's batch. The rows with a target are measured twice: as the calls come, and
  again at the host's quiet speed (:meth:`benchmarks.common.HostProbe.at_quiet_speed`;
  ``--quiet-wait`` bounds that pass).

A solve counts only if its status is ``OPTIMAL`` (raw: the solver's own success). Writes its
table into the ``formulations`` section of BENCHMARKS.md, the banded table into ``banded``.

Run from the repository root: ``python -m benchmarks.bench_formulations`` (``--quick`` for a
short smoke run, ``--no-write`` to leave BENCHMARKS.md alone, ``--banded`` for the banded
table alone, ``--dp`` for the exact monotone DP's section alone: :mod:`benchmarks.bench_dp`;
``--certificate`` for the certificate's: :mod:`benchmarks.bench_certificate`).
"""

from __future__ import annotations

import argparse
import importlib.metadata
import math
import os
import time
from functools import partial
from typing import Any

import numpy as np

from benchmarks.common import (
    PROBE_QUIET_LIMIT_US,
    HostProbe,
    machine,
    quiet,
    quiet_pass,
    table,
    write_section,
)
from benchmarks.scenes import KINDS, Scene, make_scene
from formulations import Status, build, solve_joint
from formulations.problem import JointProblem, prepare

H = 60
K = 90
W = 1.0
RADIUS = {"random": 8.0, "u_turn": 9.0, "sparse": 12.0, "leaves_lane": 6.0}
TARGETS = {
    "osqp warm": "≤ 150 µs",
    "osqp cold": "≤ 650 µs",
    "cvxpy re-solve": "≤ 3 ms",
    "casadi NLP": "p50 ≤ 15 ms, converged on all",
}


MISSED = """Where a target is missed, and why:

- *osqp warm re-solve ≤ 150 µs*: met only for a change of the means with P kept and without
  the exact polish. The raw OSQP call itself takes 75 µs (P kept) to 130–210 µs (a new P
  after a covariance change, i.e. a refactorisation; eps 1e-3 / 1e-5) on this machine; the
  wrapper adds ≈ 40–60 µs of numpy (the changed terms rebuilt, the gradient at the
  reference) and the exact polish ≈ 90–110 µs (one banded KKT solve and the KKT checks, in
  numpy; the factor is reused when P and the active set are unchanged). The polish turns
  OSQP's answer into a verified KKT point, exact to rounding; without it J was within 1.5e-7
  (eps 1e-5) and 1.3e-6 (eps 1e-3) of it on these scenes, one round, thanks to the solve in
  δ = x − x_ref. It is on by default; `OsqpJointSolver(refine=False)` is the fast path.
- *osqp cold ≤ 650 µs*: the raw OSQP setup + solve alone is at the target here; the wrapper
  adds the term building and the polish (≈ 0.5 ms in all).
- *global*: no target; SCIP branch and bound on 600 binaries, with cvxpy's cone form of the
  quadratic, takes seconds (SCIP's own solving time is the raw column)."""


def stats(seconds: list[float] | np.ndarray) -> tuple[float, float]:
    """Median and p95 [µs]."""
    us = np.asarray(seconds) * 1e6
    return float(np.median(us)), float(np.percentile(us, 95))


def fmt(v: float) -> str:
    if v >= 1e5:
        return f"{v / 1e6:.2f} s"
    if v >= 1e3:
        return f"{v / 1e3:.2f} ms"
    return f"{v:.0f} µs"


def scenes(count: int, horizon: int = H, segments: int = K) -> list[Scene]:
    return [make_scene(KINDS[i % 4], 100 + i, horizon, segments) for i in range(count)]


def _frame(p: JointProblem, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    tr = p.trajectory
    return tr.means + rng.normal(0, 0.02, tr.means.shape), tr.covariances * (
        1 + rng.uniform(-0.02, 0.02)
    )


def _row(
    name: str, data: list[float], raw: list[float] | None, runs: str, target: str
) -> list[str]:
    a, b = stats(data)
    ra, rb = stats(raw) if raw else (math.nan, math.nan)
    raw_cells = [fmt(ra), fmt(rb)] if raw else ["–", "–"]
    return [name, fmt(a), fmt(b), *raw_cells, runs, target]


def _osqp_solver(p: JointProblem, sc: Scene, refine: bool, eps: float = 1e-5) -> Any:
    from formulations.osqp_ import OsqpJointSolver

    s = OsqpJointSolver(H, refine=refine, eps_abs=eps, eps_rel=eps)
    tr = sc.trajectory
    s.setup(
        tr.means,
        tr.covariances,
        p.lambdas,
        sc.goal,
        p.start.segments,
        smoothness=W,
        anchor=sc.anchor,
        prefix=p.stitched.prefix,
        taus=p.start.taus,
    )
    return s


def _osqp_warm(
    p: JointProblem,
    sc: Scene,
    frames: list[tuple[np.ndarray, np.ndarray]],
    eps: float,
    means_only: bool = False,
) -> dict[str, tuple[list[float], int]]:
    """Warm re-solves of the frames: wrapper with and without the polish, and raw OSQP.

    With ``means_only`` the covariances stay: P and its factorisation are kept.
    """
    import osqp

    def change(m: np.ndarray, c: np.ndarray) -> dict[str, np.ndarray]:
        return {"means": m} if means_only else {"means": m, "covariances": c}

    out: dict[str, tuple[list[float], int]] = {}
    for refine, key in ((True, "polish"), (False, "plain")):
        s = _osqp_solver(p, sc, refine, eps)
        s.solve()
        times, good = [], 0
        for m, c in frames:
            t0 = time.perf_counter()
            s.update(**change(m, c))
            sol = s.solve()
            times.append(time.perf_counter() - t0)
            good += sol.status is Status.OPTIMAL
        out[key] = (times, good)
    s = _osqp_solver(p, sc, False, eps)
    s.solve()
    pm, qd, lo, up = s.step_data()
    raw = osqp.OSQP()
    raw.setup(pm, qd, build.tau_bounds(H)[0], lo, up, **s.settings)
    raw.solve(raise_error=False)
    zero = np.zeros(3 * H)
    times, good = [], 0
    for m, c in frames:
        s.update(**change(m, c))
        pm, qd, lo, up = s.step_data()  # the very data the wrapper sends, built untimed
        px = pm.data
        t0 = time.perf_counter()
        if means_only:
            raw.update(q=qd, l=lo, u=up)
        else:
            raw.update(q=qd, l=lo, u=up, Px=px)
        raw.warm_start(x=zero)
        res = raw.solve(raise_error=False)
        times.append(time.perf_counter() - t0)
        good += res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        s.solve()  # keep the wrapper's reference in step with the frames
    out["raw"] = (times, good)
    return out


def bench_osqp(scs: list[Scene], repeats: int) -> list[list[str]]:
    import osqp

    cold: list[float] = []
    cold_raw: list[float] = []
    loop: list[float] = []
    ok_cold = 0
    warm: dict[tuple[tuple[float, bool], str], list[float]] = {}
    good: dict[tuple[tuple[float, bool], str], int] = {}
    n_warm = 0
    for i, sc in enumerate(scs):
        p = prepare(sc.trajectory, sc.goal, smoothness=W, anchor=sc.anchor)
        t0 = time.perf_counter()
        sol = _osqp_solver(p, sc, True).solve()
        cold.append(time.perf_counter() - t0)
        ok_cold += sol.status is Status.OPTIMAL
        # Raw cold: OSQP set up on the same QP data and solved (the data built beforehand).
        s0 = _osqp_solver(p, sc, False)
        pm, qd, lo, up = s0.step_data()
        amat, _, _ = build.tau_bounds(H)
        t0 = time.perf_counter()
        r = osqp.OSQP()
        r.setup(pm, qd, amat, lo, up, **s0.settings)
        r.solve(raise_error=False)
        cold_raw.append(time.perf_counter() - t0)
        # Warm re-solves of the next frames: the same frames for every variant.
        rng = np.random.default_rng(i)
        frames = [_frame(p, rng) for _ in range(repeats)]
        n_warm += len(frames)
        for eps, means_only in ((1e-5, False), (1e-3, False), (1e-3, True)):
            variant = (eps, means_only)
            for key, (times, ok) in _osqp_warm(p, sc, frames, eps, means_only).items():
                warm.setdefault((variant, key), []).extend(times)
                good[variant, key] = good.get((variant, key), 0) + ok
        t0 = time.perf_counter()
        solve_joint(sc.trajectory, sc.goal, smoothness=W, anchor=sc.anchor)
        loop.append(time.perf_counter() - t0)
    n = len(scs)
    rows = [_row("osqp cold setup+solve", cold, cold_raw, f"{ok_cold}/{n}", TARGETS["osqp cold"])]
    for variant in ((1e-5, False), (1e-3, False), (1e-3, True)):
        eps, means_only = variant
        raw_ok = good[variant, "raw"]
        what = "means only (P kept)" if means_only else "means + covariances"
        for key, label in (("polish", "exact polish"), ("plain", "no polish")):
            rows.append(
                _row(
                    f"osqp warm re-solve, {what}, eps {eps:g}, {label}",
                    warm[variant, key],
                    warm[variant, "raw"],
                    f"{good[variant, key]}/{n_warm} (raw solved {raw_ok})",
                    TARGETS["osqp warm"],
                )
            )
    rows.append(_row("osqp `solve_joint` (stitch + reassignment loop)", loop, None, f"{n}", "–"))
    return rows


def bench_cvxpy(scs: list[Scene], repeats: int) -> list[list[str]]:
    import cvxpy as cp

    from formulations.cvxpy_ import _SETTINGS, CvxpyJointSolver

    compile_times: list[float] = []
    resolve: list[float] = []
    raw_times: list[float] = []
    good = total = 0
    for i, sc in enumerate(scs):
        p = prepare(sc.trajectory, sc.goal, smoothness=W, anchor=sc.anchor)
        s = CvxpyJointSolver(H)
        s.update(
            means=sc.trajectory.means,
            covariances=sc.trajectory.covariances,
            lambdas=p.lambdas,
            goal=sc.goal,
            segments=p.start.segments,
            smoothness=W,
            anchor=sc.anchor,
        )
        t0 = time.perf_counter()
        s.solve()
        compile_times.append(time.perf_counter() - t0)
        rng = np.random.default_rng(i)
        for _ in range(repeats):
            m, c = _frame(p, rng)
            t0 = time.perf_counter()
            s.update(means=m, covariances=c)
            sol = s.solve()
            resolve.append(time.perf_counter() - t0)
            good += sol.status is Status.OPTIMAL
            total += 1
            # Raw: Clarabel alone on the canonical data of the same parameter values.
            data, chain, _ = s.problem.get_problem_data(cp.CLARABEL)
            opts = dict(_SETTINGS["CLARABEL"])
            t0 = time.perf_counter()
            chain.solver.solve_via_data(data, False, False, opts)
            raw_times.append(time.perf_counter() - t0)
    return [
        _row(
            "cvxpy DPP re-solve (update + solve, Clarabel)",
            resolve,
            raw_times,
            f"{good}/{total}",
            TARGETS["cvxpy re-solve"],
        ),
        _row("cvxpy first solve (DPP compile)", compile_times, None, f"{len(scs)}", "apart"),
    ]


def bench_casadi(scs: list[Scene]) -> tuple[list[list[str]], float]:
    from formulations import casadi_, reassign, turning
    from formulations.options import COMMON, parse

    wrapper: list[float] = []
    raw_times: list[float] = []
    whole: list[float] = []
    converged = optimal = 0
    opts = parse("casadi", {}, casadi_.OPTIONS)
    for sc in scs:
        radius = RADIUS[sc.kind]
        p = prepare(sc.trajectory, sc.goal, smoothness=W, anchor=sc.anchor, turn_radius=radius)
        qp = casadi_._QPData(p)
        fn = casadi_.qp_function(H, opts["eps_abs"], opts["eps_rel"], opts["max_iter"])
        out = reassign.run(
            p, casadi_._qp_round(qp, fn, True), max_rounds=COMMON["max_rounds"].default
        )
        chain = np.vstack((sc.anchor - p.origin, out.prefix))
        kept = tuple(int(k) for k in turning.kept_indices(chain))
        solve_nlp = casadi_._nlp_round(qp, p, opts, kept)  # compiled (cached) outside the timer
        t0 = time.perf_counter()
        rnd = solve_nlp(out.segments, out.prefix, out.taus)
        wrapper.append(time.perf_counter() - t0)
        raw_times.append(float(rnd.extras["ipopt_call_time"]))
        converged += rnd.extras["nlp_status"] == "Solve_Succeeded"
        optimal += rnd.status is Status.OPTIMAL
        t0 = time.perf_counter()
        solve_joint(
            sc.trajectory,
            sc.goal,
            smoothness=W,
            anchor=sc.anchor,
            backend="casadi",
            turn_radius=radius,
        )
        whole.append(time.perf_counter() - t0)
    n = len(scs)
    rows = [
        _row(
            "casadi turn-radius NLP, first round from the QP",
            wrapper,
            raw_times,
            f"{optimal}/{n}",
            TARGETS["casadi NLP"],
        ),
        _row("casadi `solve_joint` with R (QP loop + NLP loop)", whole, None, f"{n}", "–"),
    ]
    return rows, converged / n


def bench_global(count: int) -> list[list[str]]:
    times: list[float] = []
    raw_times: list[float] = []
    gaps: list[float] = []
    found: list[float] = []
    good = 0
    for i in range(count):
        sc = make_scene(KINDS[i % 4], 200 + i, 20, 30)
        t0 = time.perf_counter()
        res = solve_joint(
            sc.trajectory,
            sc.goal,
            smoothness=W,
            anchor=sc.anchor,
            backend="global",
            window=None,
            solver="scip",
        )
        times.append(time.perf_counter() - t0)
        raw_times.append(float(res.extras.get("scip_time", math.nan)))
        gaps.append(float(res.extras.get("gap", math.nan)))
        found.append(float(res.extras.get("optimality_gap", math.nan)))
        good += res.status is Status.OPTIMAL
    name = (
        f"global MIQP to the certified optimum, H = 20, K = 30, every segment a candidate "
        f"(certified gap of the cvxpy heuristic: max {np.nanmax(gaps):.1e}; J improved by "
        f"max {np.nanmax(found):.1e})"
    )
    return [_row(name, times, raw_times, f"{good}/{count}", "reported")]


BANDED_TARGETS = {
    "numba": "p50 ≤ 200 µs",
    "numpy": "p50 ≤ 1 ms",
    "batch": "≤ 100 µs per actor",
}


def _solve(sc: Scene, backend: str) -> Any:
    """``solve_joint`` of a scene as the banded table times it (w = W, anchored)."""
    return solve_joint(sc.trajectory, sc.goal, smoothness=W, anchor=sc.anchor, backend=backend)


def _pair(first: Any, second: Any) -> tuple[float, float, float, Any]:
    """``first`` then ``second``: the first's wall and CPU time, the second's wall, the result.

    CPU time is the process's (every thread of a batch counted), which a loaded machine
    inflates less than wall time.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    result = first()
    cpu = time.process_time() - c0
    wall = time.perf_counter() - t0
    t0 = time.perf_counter()
    second()
    return wall, cpu, time.perf_counter() - t0, result


def _alternate(
    first: Any, second: Any, repeats: int
) -> tuple[list[float], list[float], list[float], list[Any]]:
    """:func:`_pair` ``repeats`` times after two untimed: the columns of its figures.

    Alternating the two keeps a loaded machine's slow spells from favouring either.
    """
    for _ in range(2):
        first(), second()
    got = [_pair(first, second) for _ in range(repeats)]
    wall, cpu, other, results = (list(c) for c in zip(*got, strict=True))
    return wall, cpu, other, results


def _passes(
    calls: list[Any], refs: list[Any], repeats: int
) -> tuple[list[float], list[float], list[float], list[Any]]:
    """``repeats`` passes of ``calls`` in a row, each beside a pass of ``refs`` (after two untimed).

    A pass runs every call once, one after the other (as a frame's actors come), and the
    reference pass the same scenes on the other back-end; which pass goes first alternates.
    The columns of :func:`_alternate`: call i's figures with ``refs[i]``'s wall time.
    """
    for _ in range(2):
        _pass_pair(calls, refs, 0)
    got = [g for r in range(repeats) for g in _pass_pair(calls, refs, r)]
    wall, cpu, other, results = (list(c) for c in zip(*got, strict=True))
    return wall, cpu, other, results


def _pass_pair(calls: list[Any], refs: list[Any], turn: int) -> list[tuple[Any, ...]]:
    """One pass of ``calls`` and one of ``refs``, the refs first on odd ``turn``.

    Per call i: its wall and CPU time, ``refs[i]``'s wall time and its result.
    """
    ref_wall: list[float] = []

    def reference() -> None:
        for ref in refs:
            t0 = time.perf_counter()
            ref()
            ref_wall.append(time.perf_counter() - t0)

    if turn % 2:
        reference()
    mine = []
    for call in calls:
        t0, c0 = time.perf_counter(), time.process_time()
        result = call()
        mine.append((time.perf_counter() - t0, time.process_time() - c0, result))
    if not turn % 2:
        reference()
    return [(w, c, o, r) for (w, c, r), o in zip(mine, ref_wall, strict=True)]


def _quiet_cell(probe: HostProbe, pairs: list[Any], per: int = 1, beside: bool = True) -> str:
    """The p50 of :func:`_pair` calls at the quiet host's speed, its osqp ratio and count.

    Also of :func:`_pass_pair` passes (each a list of its calls' figures). ``beside``: the
    calls' second figure is osqp's (else no ratio: the batch's quiet pass runs it alone).
    """
    came = quiet_pass(probe, pairs)
    got = [g for c in came for g in (c if isinstance(c, list) else [c])]
    if not came:
        return "–"
    p50 = 1e6 * float(np.median([g[0] for g in got])) / per  # µs, as fmt takes them
    ref = 1e6 * float(np.median([g[2] for g in got])) / per
    ratio = f"{p50 / ref:.2f}, " if beside and ref > 0.0 else ""  # beside: osqp ran there
    unit = "" if len(got) == len(came) else f" calls in {len(came)}/{len(pairs)} passes"
    return f"{fmt(p50)} ({ratio}{len(got)}{unit or f'/{len(pairs)}'})"


def _banded_row(
    name: str,
    data: list[float],
    cpu: list[float] | None,
    ref: list[float] | None,
    runs: str,
    target: str,
    at_quiet: str = "",
) -> list[str]:
    a, b = stats(data)
    cells = [name, fmt(a), fmt(b), fmt(stats(cpu)[0]) if cpu else "–"]
    if ref:
        ra, rb = stats(ref)
        cells += [fmt(ra), fmt(rb), f"{a / ra:.2f}"]
    else:
        cells += ["–", "–", "–"]
    return [*cells, runs, at_quiet, target]


def _bench_batch(
    many: list[Scene], threads: int, repeats: int, path: str, probe: HostProbe
) -> list[str]:
    """``solve_joint_batch`` per actor, alternately on banded and on osqp."""
    from formulations import solve_joint_batch

    trajs = [sc.trajectory for sc in many]
    goals = [sc.goal for sc in many]
    anchors = [sc.anchor for sc in many]

    def batch(backend: str = "banded") -> Any:
        return solve_joint_batch(
            trajs, goals, smoothness=W, anchors=anchors, backend=backend, threads=threads
        )

    per, cpu, ref, results = _alternate(batch, lambda: batch("osqp"), repeats)
    good = sum(r.status is Status.OPTIMAL for out in results for r in out)
    n = len(many)
    target = path == "numba"
    # At the quiet host's speed: the banded batch alone, 10 calls (osqp's takes ~0.3 s).
    alone = [partial(_pair, batch, lambda: None) for _ in range(10)] if target else []
    return _banded_row(
        f"`solve_joint_batch` per actor, {n} actors, {threads} thread(s), {path} "
        "(osqp columns: osqp's batch)",
        [t / n for t in per],
        [t / n for t in cpu],
        [t / n for t in ref],
        f"{good}/{n * len(per)}",
        BANDED_TARGETS["batch"] if target else "–",
        _quiet_cell(probe, alone, n, beside=False) if target else "",
    )


def bench_banded(
    scs: list[Scene], repeats: int, actors: int, quiet_wait: float = 300.0
) -> list[list[str]]:
    """The banded back-end end to end, its split, warm re-solves and the batch, beside osqp."""
    from formulations.banded import BandedJointSolver
    from us_core import _kernels as K

    rows: list[list[str]] = []
    many = scenes(actors)
    paths = (["numba"] if K._NB is not None else []) + ["numpy"]
    probe = HostProbe(quiet_wait)
    for path in paths:
        K.USE_NUMBA = path == "numba"
        calls = [partial(_solve, sc, "banded") for sc in scs]
        refs = [partial(_solve, sc, "osqp") for sc in scs]
        wall, cpu, ref, results = _passes(calls, refs, repeats)
        # The passes again, for the quiet host's pass.
        again = [partial(_pass_pair, calls, refs, r) for r in range(repeats)]
        ok = sum(res.status is Status.OPTIMAL for res in results)
        setup = [res.setup_time for res in results]
        solves = [res.solve_time for res in results]
        rest = [t - res.setup_time - res.solve_time for t, res in zip(wall, results, strict=True)]
        rounds = [res.iterations for res in results]
        n = len(wall)
        label = "numba kernel" if path == "numba" else "numpy path (us_core on numpy too)"
        rows.append(
            _banded_row(
                f'`solve_joint(backend="banded")` end to end, {label}: the scenes\' calls in '
                'a row, as a frame\'s actors (osqp columns: `solve_joint(backend="osqp")`, '
                "the same pass)",
                wall,
                cpu,
                ref,
                f"{ok}/{n}",
                BANDED_TARGETS[path],
                _quiet_cell(probe, again),
            )
        )
        # Each call right after osqp's on the same scene: the caches hold osqp's work.
        c_wall: list[float] = []
        c_cpu: list[float] = []
        c_ref: list[float] = []
        c_results: list[Any] = []
        for call, ref_call in zip(calls, refs, strict=True):
            got = _alternate(call, ref_call, repeats)
            for column, part in zip((c_wall, c_cpu, c_ref, c_results), got, strict=True):
                column += part
        c_ok = sum(res.status is Status.OPTIMAL for res in c_results)
        r50 = float(np.median(rounds))
        rows.append(
            _banded_row("… of which setup: exact stitch + solver set-up", setup, None, None, "", "")
        )
        rows.append(
            _banded_row(
                f"… of which the banded solves ({r50:.0f} rounds p50)", solves, None, None, "", ""
            )
        )
        rows.append(
            _banded_row(
                "… of which the rest: the loop's projections and J, path, audit",
                rest,
                None,
                None,
                "",
                "",
            )
        )
        rows.append(
            _banded_row(
                f'`solve_joint(backend="banded")` end to end, {label}: each call right after '
                '`solve_joint(backend="osqp")` on the same scene, whose work the caches then '
                "hold (osqp columns: that call)",
                c_wall,
                c_cpu,
                c_ref,
                f"{c_ok}/{len(c_wall)}",
                "–",
            )
        )
        # One QP solve from the exact start (the first round's), and warm re-solves of the
        # next frames: the stateful solvers side by side.
        cold: list[float] = []
        cold_ref: list[float] = []
        warm: list[float] = []
        warm_ref: list[float] = []
        good = total = good_cold = 0
        for i, sc in enumerate(scs):
            p = prepare(sc.trajectory, sc.goal, smoothness=W, anchor=sc.anchor)
            tr = sc.trajectory
            s = BandedJointSolver(H)
            s.setup(
                tr.means, tr.covariances, p.lambdas, sc.goal, p.start.segments,
                smoothness=W, anchor=sc.anchor, prefix=p.stitched.prefix, taus=p.start.taus,
            )  # fmt: skip
            o = _osqp_solver(p, sc, True)
            for _ in range(repeats):
                t0 = time.perf_counter()
                s.warm_start(p.stitched.prefix, p.start.taus)
                good_cold += s.solve().status is Status.OPTIMAL
                cold.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                o.warm_start(p.stitched.prefix, p.start.taus)
                o.solve()
                cold_ref.append(time.perf_counter() - t0)
            s.solve()
            o = _osqp_solver(p, sc, True)
            o.solve()
            rng = np.random.default_rng(i)
            for _ in range(repeats):
                m, c = _frame(p, rng)
                t0 = time.perf_counter()
                s.update(means=m, covariances=c)
                sol = s.solve()
                warm.append(time.perf_counter() - t0)
                good += sol.status is Status.OPTIMAL
                total += 1
                t0 = time.perf_counter()
                o.update(means=m, covariances=c)
                o.solve()
                warm_ref.append(time.perf_counter() - t0)
        rows.append(
            _banded_row(
                "banded QP solve from the exact start (osqp columns: the same, exact polish)",
                cold,
                None,
                cold_ref,
                f"{good_cold}/{len(cold)}",
                "–",
            )
        )
        rows.append(
            _banded_row(
                "banded warm re-solve, means + covariances (osqp columns: exact polish, eps 1e-5)",
                warm,
                None,
                warm_ref,
                f"{good}/{total}",
                "–",
            )
        )
        for threads in (1, 2):
            rows.append(_bench_batch(many, threads, max(2, repeats // 3), path, probe))
    K.USE_NUMBA = K._NB is not None
    return rows


BANDED_HEADER = [
    "banded call",
    "p50",
    "p95",
    "CPU p50",
    "osqp p50",
    "osqp p95",
    "p50 ratio",
    "OPTIMAL / runs",
    f"p50 at the quiet host's speed (osqp ratio, calls; probe ≤ {PROBE_QUIET_LIMIT_US:.0f} µs)",
    "target",
]


def banded_section(
    rows: list[list[str]], load: tuple[float, float], n_scenes: int, repeats: int
) -> str:
    calm = quiet(load[0])
    return "\n\n".join(
        [
            "## Joint program, banded back-end (`benchmarks/bench_formulations.py`)",
            machine(),
            f"Load average (1 min) before / after: {load[0]:.2f} / {load[1]:.2f}; the machine was "
            f"{calm}. CPU p50 is the process's CPU time (all its threads), which the load "
            "inflates less than wall time.",
            f"{n_scenes} scenes (H = {H}, K = {K}, x ≈ 1000 m), smoothness w = {W} with the "
            f"anchor, {repeats} calls per scene and path in each of two ways: in {repeats} "
            "passes over the scenes, the calls of a pass in a row (as a stack calls it for a "
            "frame's actors: the rows with the target), each pass beside osqp's pass over the "
            "same scenes (which goes first alternates); and each call right after osqp's call "
            "on the same scene, whose work then fills the caches. The stateful solvers' rows "
            "alternate call by call with osqp's; the batch runs on the scenes of the same "
            "generator.",
            "The quiet host's column runs a target's calls again at the host's quiet speed "
            "(`benchmarks.common.HostProbe.at_quiet_speed`): in blocks of about 0.5 s between two "
            f"host probes, kept only when both read ≤ {PROBE_QUIET_LIMIT_US:.0f} µs, else run "
            "again later; the count is the calls kept (of all; the batch: 10 calls, osqp's batch "
            "not beside it; the passes: the calls kept, in how many passes of all). The other "
            "columns are the calls as they came, at the host's speed of the moment.",
            table(BANDED_HEADER, rows),
        ]
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="few scenes and repeats")
    ap.add_argument("--no-write", action="store_true", help="do not touch BENCHMARKS.md")
    ap.add_argument("--banded", action="store_true", help="the banded back-end's table alone")
    ap.add_argument("--certificate", action="store_true", help="the certificate section only")
    ap.add_argument("--time-limit", type=float, default=30.0, help="per certificate [s]")
    ap.add_argument(
        "--data",
        help="the AV2 folder of --certificate (default $US_SHARED_DATA/av2, else "
        "<repo>/../shared/data/av2)",
    )
    ap.add_argument("--dp", action="store_true", help="the exact monotone DP's section only")
    ap.add_argument(
        "--quiet-wait",
        type=float,
        default=300.0,
        help="seconds the banded table's quiet-host passes may take in all, waiting for the host "
        "to run at its quiet speed included (0: none; their cells are then –)",
    )
    args = ap.parse_args()
    if args.certificate:
        from benchmarks.bench_certificate import certificate_main

        certificate_main(args)
        return
    n_scenes, repeats, n_global = (4, 5, 1) if args.quick else (24, 30, 4)
    if args.dp:
        from benchmarks.bench_dp import dp_main

        dp_main(args, scenes(n_scenes), repeats)
        return
    actors = 20 if args.quick else 100
    load_before = os.getloadavg()
    scs = scenes(n_scenes)
    banded_rows = bench_banded(scs, repeats, actors, args.quiet_wait)
    banded_text = banded_section(
        banded_rows, (load_before[0], os.getloadavg()[0]), n_scenes, repeats
    )
    print(table(BANDED_HEADER, banded_rows))
    if not args.no_write:
        write_section("banded", banded_text)
    if args.banded:
        return
    load_before = os.getloadavg()
    rows = bench_osqp(scs, repeats)
    rows += bench_cvxpy(scs, max(3, repeats // 3))
    cas_rows, converged = bench_casadi(scs)
    rows += cas_rows
    rows += bench_global(n_global)
    load_after = os.getloadavg()
    header = ["back-end / call", "p50", "p95", "raw p50", "raw p95", "OPTIMAL / runs", "target"]
    text = table(header, rows)
    print(text)
    print(f"IPOPT converged on {100 * converged:.0f} % of the NLP scenes")
    scip = importlib.metadata.version("pyscipopt")
    # This run itself keeps one of the two cores busy (load ≈ 1).
    calm = quiet(load_before[0])
    body = "\n\n".join(
        [
            "## Joint program (`benchmarks/bench_formulations.py`)",
            machine() + f" pyscipopt {scip}.",
            f"Load average (1 min) before / after: {load_before[0]:.2f} / {load_after[0]:.2f}; "
            f"the machine was {calm} (this run keeps one of the 2 cores busy).",
            f"{n_scenes} scenes (random, U-turn, sparse segments, leaving the lane; "
            f"H = {H}, K = {K}, x ≈ 1000 m), smoothness w = {W} with the anchor; {repeats} warm "
            "frames per scene for OSQP. Wrapper times beside the raw solver call on the same "
            "data in the same run.",
            text,
            f"IPOPT converged (Solve_Succeeded) on {100 * converged:.0f} % of the NLP scenes.",
            MISSED,
        ]
    )
    if not args.no_write:
        write_section("formulations", body)


if __name__ == "__main__":
    main()
