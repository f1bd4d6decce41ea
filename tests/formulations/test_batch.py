"""The batch entry point: every result is the single call's, bit for bit, from any thread."""

from __future__ import annotations

import dataclasses
import functools
import sys
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from benchmarks.scenes import KINDS, Scene, make_scene, turn_family
from formulations import (
    JointResult,
    Status,
    banded,
    banded_many,
    solve_joint,
    solve_joint_batch,
)
from formulations.options import parse
from formulations.problem import prepare
from tests.formulations.test_monotone import Scene as MonotoneScene
from tests.formulations.test_monotone import make
from us_core import ActorShape, GoalPath, InputError

KERNELS = ["numpy"] + (["numba"] if banded.kernel_in_use() == "numba" else [])


def _same_bits(a: Any, b: Any) -> bool:
    """Equal bit for bit: dtype, shape and bytes (the sign of a zero, NaN payloads)."""
    x, y = np.asarray(a), np.asarray(b)
    return x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()


def _whole(obj: Any) -> None:
    """``obj`` holds its dataclass's fields (the hot paths set them without __init__).

    Nothing else, but the values its cached properties have kept.
    """
    names = {f.name for f in dataclasses.fields(obj)}
    kept = set(vars(obj)) - names
    assert names <= set(vars(obj)), (type(obj).__name__, names - set(vars(obj)))
    assert all(isinstance(getattr(type(obj), k, None), functools.cached_property) for k in kept)


def _identical(a: JointResult, b: JointResult) -> None:
    """Every array and figure of two results (and their problems') bit for bit, times aside."""
    for r in (a, b):
        assert r.problem is not None
        for obj in (r, r.problem, r.problem.stitched):
            _whole(obj)
    assert a.status is b.status and a.backend == b.backend
    for name in ("prefix", "goal_points", "segments", "taus", "path", "lambdas"):
        assert _same_bits(getattr(a, name), getattr(b, name)), name
    assert _same_bits(a.objective, b.objective)
    assert _same_bits(a.solver_objective, b.solver_objective)
    assert (a.iterations, a.solver_iterations, a.breakaway) == (
        b.iterations,
        b.solver_iterations,
        b.breakaway,
    )
    assert _same_bits(a.history, b.history) and a.message == b.message
    assert a.extras.keys() == b.extras.keys()
    for k, v in a.extras.items():
        w = b.extras[k]
        assert type(v) is type(w), k
        assert _same_bits(v, w) if isinstance(v, float) else v == w, k
    pa, pb = a.problem, b.problem
    assert pa is not None and pb is not None
    for name in ("means", "precisions", "lambdas", "origin"):
        assert _same_bits(getattr(pa, name), getattr(pb, name)), name
    sa, sb = pa.stitched, pb.stitched
    assert sa.breakaway == sb.breakaway
    for name in ("prefix", "segments", "arcs", "scores", "objective", "extension", "path"):
        assert _same_bits(getattr(sa, name), getattr(sb, name)), name


def _mixed(count: int) -> tuple[list[Scene], list[Any], list[Any], list[Any]]:
    """Scenes of every kind with mixed horizons and paths, footprints and anchors."""
    scs = [
        make_scene(KINDS[i % 4], 300 + i, (60, 30, 45, 1, 8)[i % 5], (90, 40, 2)[i % 3])
        for i in range(count)
    ]
    shapes = [ActorShape(4.5, 1.9) if i % 3 == 1 else None for i in range(count)]
    polygons: list[Any] = [None] * count
    for i in range(0, count, 7):
        h = scs[i].trajectory.horizon
        square = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
        polygons[i] = scs[i].trajectory.means[:, None, :] + square[None] * 0.5
        shapes[i] = None
        assert polygons[i].shape == (h, 4, 2)
    anchors = [sc.anchor if i % 2 else None for i, sc in enumerate(scs)]
    return scs, shapes, polygons, anchors


def _monotone_scenes() -> list[MonotoneScene]:
    """Four monotone-progress scenes of test_monotone (hairpin, loop, S-curve, curve)."""
    return [
        make(lane, motion, seed, horizon=(20, 35)[seed % 2], segments=15)
        for seed, (lane, motion) in enumerate(
            [("hairpin", "reverse"), ("loop", "between"), ("s_curve", "stop"), ("curve", "cut")]
        )
    ]


def _refusing(monkeypatch: pytest.MonkeyPatch, refuse: set[int]) -> list[bool]:
    """us_core's batch projection made to disagree for the goals in ``refuse`` (by id).

    Returns the list it appends to: for each actor checked, whether it was refused.
    """
    real = banded_many.project_check
    seen: list[bool] = []

    def some(where, points, off, rows, seeds):
        seg = real(where, points, off, rows, seeds)
        for a in rows.tolist():
            seen.append(id(where.goals[a]) in refuse)
            if seen[-1]:
                seg[off[a] : off[a + 1]] += 1  # another assignment: refused
        return seg

    monkeypatch.setattr(banded_many, "project_check", some)
    return seen


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("w", [0.0, 1.0])
def test_a_batch_is_one_call_each(kernel: str, w: float) -> None:
    scs, shapes, polygons, anchors = _mixed(22)
    out = solve_joint_batch(
        [sc.trajectory for sc in scs],
        [sc.goal for sc in scs],
        polygons,
        shapes=shapes,
        smoothness=w,
        anchors=anchors,
        kernel=kernel,
    )
    assert len(out) == len(scs)
    for i, sc in enumerate(scs):
        one = solve_joint(
            sc.trajectory,
            sc.goal,
            polygons[i],
            shape=shapes[i],
            smoothness=w,
            anchor=anchors[i],
            backend="banded",
            kernel=kernel,
        )
        assert one.status is Status.OPTIMAL, one.message
        _identical(out[i], one)
        assert out[i].setup_time > 0


@pytest.mark.parametrize("kernel", KERNELS)
def test_a_monotone_batch_is_one_solve_each(kernel: str) -> None:
    scs = _monotone_scenes()
    out = solve_joint_batch(
        [sc.trajectory for sc in scs],
        [sc.goal for sc in scs],
        smoothness=1.0,
        anchors=[sc.anchor for sc in scs],
        monotone=True,
        kernel=kernel,
    )
    opts = parse("banded", {"kernel": kernel}, banded.OPTIONS)
    for sc, res in zip(scs, out, strict=True):
        p = prepare(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor)
        one = banded.solve(dataclasses.replace(p, monotone=True), opts)
        assert one.status is Status.OPTIMAL, one.message
        _identical(res, one)
        assert res.residuals().order == 0.0 and res.problem is not None
        assert res.problem.monotone


@pytest.fixture
def interleave() -> Iterator[None]:
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    yield
    sys.setswitchinterval(old)


@pytest.mark.parametrize("kernel", KERNELS)
def test_threads_give_the_serial_results(kernel: str, interleave: None) -> None:
    scs, shapes, polygons, anchors = _mixed(40)
    args = ([sc.trajectory for sc in scs], [sc.goal for sc in scs], polygons)
    kw = {"shapes": shapes, "smoothness": 1.0, "anchors": anchors, "kernel": kernel}
    serial = solve_joint_batch(*args, **kw)
    for threads in (2, 4):
        for a, b in zip(serial, solve_joint_batch(*args, threads=threads, **kw), strict=True):
            _identical(a, b)


@pytest.mark.skipif("numba" not in KERNELS, reason="the compiled loop needs numba")
def test_an_actor_the_compiled_loop_hands_back_runs_alone(monkeypatch) -> None:
    """A refused compiled outcome (a tie us_core broke otherwise) runs that actor alone.

    In its own call, as its single call does; the other actors keep their batched results.
    """
    scs, shapes, polygons, anchors = _mixed(9)
    refuse = {id(sc.goal) for sc in scs[1::3]}
    seen = _refusing(monkeypatch, refuse)
    args = ([sc.trajectory for sc in scs], [sc.goal for sc in scs], polygons)
    out = solve_joint_batch(*args, shapes=shapes, smoothness=1.0, anchors=anchors)
    # Every actor's batched outcome checked once; the refused ones then ran alone.
    assert len(seen) == len(scs) and sum(seen) == len(refuse)
    for i, sc in enumerate(scs):
        one = solve_joint(
            sc.trajectory, sc.goal, polygons[i], shape=shapes[i], smoothness=1.0,
            anchor=anchors[i], backend="banded",
        )  # fmt: skip
        assert one.status is Status.OPTIMAL, one.message
        _identical(out[i], one)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("caps", [{"max_rounds": 1}, {"max_iter": 1}])
def test_capped_loops_in_a_batch_are_one_call_each(kernel: str, caps: dict[str, int]) -> None:
    """Loops stopped by a cap (not the batch's common outcome) give the single calls' results."""
    scs = [make_scene(KINDS[i % 4], 100 + i, (60, 45)[i % 2], 90) for i in range(12)]
    anchors = [sc.anchor if i % 3 else None for i, sc in enumerate(scs)]
    out = solve_joint_batch(
        [sc.trajectory for sc in scs],
        [sc.goal for sc in scs],
        smoothness=1.0,
        anchors=anchors,
        kernel=kernel,
        **caps,
    )
    statuses = []
    for i, sc in enumerate(scs):
        one = solve_joint(
            sc.trajectory, sc.goal, smoothness=1.0, anchor=anchors[i], backend="banded",
            kernel=kernel, **caps,
        )  # fmt: skip
        _identical(out[i], one)
        statuses.append(one.status)
    assert Status.MAX_ITERATIONS in statuses and Status.OPTIMAL in statuses


def test_other_back_ends_and_shared_inputs() -> None:
    scs = [make_scene("random", 10 + i, 20, 30) for i in range(3)]
    goal = scs[0].goal
    out = solve_joint_batch(
        [sc.trajectory for sc in scs],
        goal,
        shapes=ActorShape(4.5, 1.9),
        smoothness=0.5,
        backend="osqp",
        eps_abs=1e-6,
    )
    for sc, res in zip(scs, out, strict=True):
        one = solve_joint(
            sc.trajectory,
            goal,
            shape=ActorShape(4.5, 1.9),
            smoothness=0.5,
            backend="osqp",
            eps_abs=1e-6,
        )
        _identical(res, one)
    assert solve_joint_batch([], goal) == []


# Extras that time a stage of the call (they differ between any two calls).
_TIMINGS = ("turn_time",)


@pytest.mark.parametrize("kernel", KERNELS)
def test_a_batch_with_a_turn_radius_is_one_call_each(kernel: str, interleave: None) -> None:
    # Each actor alone through the back-end's solve: its R-free loop, then the convex mode.
    scs = turn_family(12, horizon=30)
    radius = 8.0
    args = ([sc.trajectory for sc in scs], [sc.goal for sc in scs])
    kw = {"smoothness": 1.0, "kernel": kernel}
    anchors = [sc.anchor for sc in scs]
    out = solve_joint_batch(*args, anchors=anchors, turn_radius=radius, **kw)
    threaded = solve_joint_batch(*args, anchors=anchors, turn_radius=radius, threads=3, **kw)
    for sc, res, par in zip(scs, out, threaded, strict=True):
        one = solve_joint(
            sc.trajectory, sc.goal, anchor=sc.anchor, turn_radius=radius, backend="banded", **kw
        )
        assert res.status.has_solution and not res.residuals().violations(), res.message
        for r in (res, par):
            _identical(_untimed(r), _untimed(one))
            assert r.extras["turn_mode"] == "convex" and r.problem is not None
            assert r.problem.turn_radius == radius
    assert sum(r.extras["turn_active"] for r in out) >= len(out) // 2


def _untimed(r: JointResult) -> JointResult:
    """``r`` without the extras that time a stage, and arrays in extras as tuples."""
    extras = {
        k: tuple(v.tolist()) if isinstance(v, np.ndarray) else v
        for k, v in r.extras.items()
        if k not in _TIMINGS
    }
    return dataclasses.replace(r, extras=extras)


def test_bad_input_names_the_argument() -> None:
    sc = make_scene("random", 1, 8, 10)
    trajs = [sc.trajectory, sc.trajectory]
    with pytest.raises(InputError, match="anchors.*3 entries for 2 trajectories"):
        solve_joint_batch(trajs, sc.goal, anchors=[sc.anchor] * 3)
    with pytest.raises(InputError, match=r"anchors\[1\].*one point"):
        solve_joint_batch(trajs, sc.goal, anchors=[None, np.zeros((2, 2))])
    with pytest.raises(InputError, match="anchors"):
        solve_joint_batch(trajs, sc.goal, anchors=[None, [np.nan, 0.0]])
    with pytest.raises(InputError, match="anchors.*sequence"):
        solve_joint_batch(trajs, sc.goal, anchors=3.0)
    with pytest.raises(InputError, match="threads"):
        solve_joint_batch(trajs, sc.goal, threads=0)
    with pytest.raises(InputError, match="smoothness"):
        solve_joint_batch(trajs, sc.goal, smoothness=-1.0)
    with pytest.raises(InputError, match="monotone"):
        solve_joint_batch(trajs, sc.goal, monotone="yes")
    with pytest.raises(InputError, match="turn_radius.*> 0"):
        solve_joint_batch(trajs, sc.goal, turn_radius=0.0)
    with pytest.raises(InputError, match="turn_radius.*finite"):
        solve_joint_batch(trajs, sc.goal, turn_radius=float("nan"))
    with pytest.raises(InputError, match="turn_radius.*'global' does not handle.*banded"):
        solve_joint_batch(trajs, sc.goal, turn_radius=8.0, backend="global")
    with pytest.raises(InputError, match="backend.*unknown 'fast'"):
        solve_joint_batch(trajs, sc.goal, backend="fast")
    with pytest.raises(InputError, match="tolerance.*not an option of back-end 'banded'"):
        solve_joint_batch(trajs, sc.goal, tolerance=1e-3)
    with pytest.raises(InputError, match=r"goals.*1 entries for 2"):
        solve_joint_batch(trajs, [sc.goal])
    with pytest.raises(InputError, match=r"trajectories\[1\].*GaussianTrajectory"):
        solve_joint_batch([sc.trajectory, sc.goal], sc.goal)  # type: ignore[list-item]
    with pytest.raises(InputError, match="goals"):
        solve_joint_batch(trajs, [sc.goal, GoalPath([[0, 0], [1, 0]]).points])  # type: ignore[list-item]


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [2e9, 0.0]])
def test_a_bad_anchor_names_its_actor(bad: list[float]) -> None:
    # The second actor's anchor is bad: the error said anchors[0] (the coordinate's index, as
    # for the one point of solve_joint), which names the first actor.
    sc = make_scene("random", 1, 8, 10)
    with pytest.raises(InputError, match=r"^anchors\[1\]"):
        solve_joint_batch([sc.trajectory] * 2, sc.goal, anchors=[[0.0, 0.0], bad])
