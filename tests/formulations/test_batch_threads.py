"""The batch on threads: any thread count, any order, several callers at once, one call each.

Each part of a threaded batch runs its actors' stitch, problems and batched solve on its own
thread; every result must still be the single call's bit for bit (sign bits included), whether
the actor takes the common compiled outcome or falls back to the general path.
"""

from __future__ import annotations

import sys
import threading
from typing import Any

import pytest

from benchmarks.scenes import KINDS, make_scene
from formulations import Status, solve_joint, solve_joint_batch
from tests.formulations.test_batch import KERNELS, _identical, _mixed, _monotone_scenes, _refusing
from us_core import ActorShape, InputError

THREADS = (1, 2, 3)


def _singles(scs: list[Any], shapes: list[Any], polygons: list[Any], anchors: list[Any],
             **kw: Any) -> list[Any]:  # fmt: skip
    """One ``solve_joint`` per actor."""
    return [
        solve_joint(
            sc.trajectory,
            sc.goal,
            polygons[i],
            shape=shapes[i],
            anchor=anchors[i],
            backend="banded",
            **kw,
        )  # fmt: skip
        for i, sc in enumerate(scs)
    ]


@pytest.mark.parametrize("kernel", KERNELS)
def test_every_thread_count_and_order_gives_the_single_calls(kernel: str) -> None:
    """Mixed horizons (1 to 60), paths (2 to 90 segments), footprints, with and without anchors."""
    scs, shapes, polygons, anchors = _mixed(23)
    kw = {"smoothness": 1.0, "kernel": kernel}
    singles = _singles(scs, shapes, polygons, anchors, **kw)
    assert all(r.status is Status.OPTIMAL for r in singles), [r.message for r in singles]
    args = ([sc.trajectory for sc in scs], [sc.goal for sc in scs], polygons)
    compared = 0
    for threads in THREADS:
        out = solve_joint_batch(*args, shapes=shapes, anchors=anchors, threads=threads, **kw)
        for a, b in zip(out, singles, strict=True):
            _identical(a, b)
            compared += 1
        # The actors in reverse order: the same results, reversed.
        back = solve_joint_batch(
            *(list(reversed(x)) for x in args), shapes=shapes[::-1], anchors=anchors[::-1],
            threads=threads, **kw,
        )  # fmt: skip
        for a, b in zip(back, singles[::-1], strict=True):
            _identical(a, b)
            compared += 1
    assert compared == 2 * len(THREADS) * len(scs)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("caps", [{"max_rounds": 1}, {"max_iter": 1}])
def test_capped_actors_among_good_ones_on_threads(kernel: str, caps: dict[str, int]) -> None:
    """Loops stopped by a cap take the general path; the others the common one, on any part."""
    scs = [make_scene(KINDS[i % 4], 100 + i, (60, 45, 1)[i % 3], (90, 2)[i % 2]) for i in range(11)]
    anchors = [sc.anchor if i % 3 else None for i, sc in enumerate(scs)]
    nones: list[Any] = [None] * len(scs)
    singles = _singles(scs, nones, nones, anchors, smoothness=1.0, kernel=kernel, **caps)
    statuses = {r.status for r in singles}
    assert Status.MAX_ITERATIONS in statuses and Status.OPTIMAL in statuses
    for threads in THREADS:
        out = solve_joint_batch(
            [sc.trajectory for sc in scs], [sc.goal for sc in scs], smoothness=1.0,
            anchors=anchors, threads=threads, kernel=kernel, **caps,
        )  # fmt: skip
        for a, b in zip(out, singles, strict=True):
            _identical(a, b)


@pytest.mark.parametrize("kernel", KERNELS)
def test_a_monotone_batch_on_threads(kernel: str) -> None:
    """Monotone progress (no compiled loop: the general path of every actor) on 2 and 3 threads."""
    scs = _monotone_scenes()
    args = ([sc.trajectory for sc in scs], [sc.goal for sc in scs])
    kw = {"smoothness": 1.0, "anchors": [sc.anchor for sc in scs], "monotone": True}
    serial = solve_joint_batch(*args, kernel=kernel, **kw)
    assert all(r.status is Status.OPTIMAL for r in serial), [r.message for r in serial]
    assert all(r.problem is not None and r.problem.monotone for r in serial)
    for threads in (2, 3):
        for a, b in zip(solve_joint_batch(*args, threads=threads, kernel=kernel, **kw), serial,
                        strict=True):  # fmt: skip
            _identical(a, b)


@pytest.mark.skipif("numba" not in KERNELS, reason="the compiled loop needs numba")
@pytest.mark.parametrize("threads", [2, 3])
def test_a_refused_actor_on_a_part_runs_alone(
    monkeypatch: pytest.MonkeyPatch, threads: int
) -> None:
    """An actor whose compiled outcome is refused runs alone, on whichever part it is."""
    scs, shapes, polygons, anchors = _mixed(10)
    refuse = {id(sc.goal) for sc in scs[2::4]}
    seen = _refusing(monkeypatch, refuse)
    args = ([sc.trajectory for sc in scs], [sc.goal for sc in scs], polygons)
    out = solve_joint_batch(*args, shapes=shapes, smoothness=1.0, anchors=anchors, threads=threads)
    assert len(seen) == len(scs) and sum(seen) == len(refuse)
    for a, b in zip(out, _singles(scs, shapes, polygons, anchors, smoothness=1.0), strict=True):
        assert b.status is Status.OPTIMAL, b.message
        _identical(a, b)


def test_several_callers_at_once() -> None:
    """Three outer threads, each a threaded batch of its own actors, all at the same time."""
    scs, shapes, polygons, anchors = _mixed(18)
    singles = _singles(scs, shapes, polygons, anchors, smoothness=1.0)
    picks = [list(range(0, 18, 2)), list(range(17, -1, -3)), list(range(5, 16))]
    outs: dict[int, list[Any]] = {}
    errors: list[BaseException] = []
    barrier = threading.Barrier(len(picks))

    def caller(j: int) -> None:
        rows = picks[j]
        try:
            barrier.wait()
            for _ in range(2):
                outs[j] = solve_joint_batch(
                    [scs[i].trajectory for i in rows], [scs[i].goal for i in rows],
                    [polygons[i] for i in rows], shapes=[shapes[i] for i in rows],
                    smoothness=1.0, anchors=[anchors[i] for i in rows], threads=2 + j % 2,
                )  # fmt: skip
        except BaseException as e:  # reported below, on the test's thread
            errors.append(e)

    workers = [threading.Thread(target=caller, args=(j,)) for j in range(len(picks))]
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # the GIL changes hands as often as it can
    try:
        for t in workers:
            t.start()
        for t in workers:
            t.join()
    finally:
        sys.setswitchinterval(old)
    assert not errors, errors
    for j, rows in enumerate(picks):
        assert len(outs[j]) == len(rows)
        for i, res in zip(rows, outs[j], strict=True):
            _identical(res, singles[i])


def test_bad_input_on_threads_names_the_actor_of_the_whole_batch() -> None:
    scs = [make_scene("random", 1 + i, 8, 10) for i in range(7)]
    trajs = [sc.trajectory for sc in scs]
    shapes: list[Any] = [ActorShape(4.5, 1.9)] * 7
    shapes[5] = "car"
    for threads in THREADS:
        with pytest.raises(InputError, match=r"^shapes\[5\].*ActorShape"):
            solve_joint_batch(trajs, scs[0].goal, shapes=shapes, threads=threads)
        bad = [sc.goal for sc in scs]
        bad[6] = scs[6].goal.points  # type: ignore[call-overload]
        with pytest.raises(InputError, match=r"^goals\[6\]"):
            solve_joint_batch(trajs, bad, threads=threads)
