"""A large mixed batch equals one call per actor, on the numpy and the compiled path.

Large enough that the numpy pipeline runs in many chunks of actors and that the compiled one
reads shared and distinct goal rows (actors on one ``GoalPath`` object share a row).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from tests.us_core.conftest import random_scene
from us_core import ActorShape, GaussianTrajectory, GoalPath, stitch, stitch_batch
from us_core import _kernels as K
from us_core._packed import CHUNK_ELEMENTS
from us_core.compatibility import footprints
from us_core.errors import InputError
from us_core.stitch import stitch_batch_parts

FIELDS = (
    "prefix",
    "goal_points",
    "segments",
    "arcs",
    "scores",
    "lambdas",
    "objective",
    "covariances",
    "extension",
    "path",
    "steps",
)
ACTORS = 300


def _mixed_batch(
    rng: np.random.Generator,
) -> tuple[
    list[GaussianTrajectory], list[GoalPath], list[np.ndarray | None], list[ActorShape | None]
]:
    """Actors of horizons 1..60 on paths of 1..120 segments near map coordinates.

    A third of them share one path object; footprints are rectangles, triangles or points.
    """
    shared = random_scene(rng, h=1, k=80, offset=1000.0)[1]
    trajs: list[GaussianTrajectory] = []
    goals: list[GoalPath] = []
    polys: list[np.ndarray | None] = []
    shapes: list[ActorShape | None] = []
    for i in range(ACTORS):
        traj, goal = random_scene(
            rng, h=int(rng.integers(1, 61)), k=int(rng.integers(1, 121)), offset=1000.0
        )
        trajs.append(traj)
        goals.append(shared if i % 3 == 0 else goal)
        kind = i % 4
        shapes.append(ActorShape(4.5, 1.9) if kind == 1 else None)
        polys.append(footprints(traj, ActorShape(3.0, 3.0))[:, :3] if kind == 2 else None)
    return trajs, goals, polys, shapes


@pytest.mark.parametrize("numba", [True, False], ids=["compiled", "numpy"])
@pytest.mark.parametrize("method", ["exact", "alternating"])
def test_large_mixed_batch_equals_one_call_each_bit_for_bit(
    monkeypatch: pytest.MonkeyPatch, numba: bool, method: str
) -> None:
    if numba and not K.USE_NUMBA:
        pytest.skip(reason="the compiled path needs numba")
    monkeypatch.setattr(K, "USE_NUMBA", numba)
    trajs, goals, polys, shapes = _mixed_batch(np.random.default_rng(314))
    # The numpy path runs this batch in many chunks (the bound is per chunk, not per batch).
    assert ACTORS * 60 * 120 * 4 > 10 * CHUNK_ELEMENTS
    batch = stitch_batch(trajs, goals, polys, shapes=shapes, method=method)
    assert len(batch) == ACTORS
    for i in range(ACTORS):
        one = stitch(trajs[i], goals[i], polys[i], shape=shapes[i], method=method)
        assert batch[i].breakaway == one.breakaway
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(batch[i], name), getattr(one, name), name)


@pytest.mark.parametrize("threads", [1, 2, None])
def test_the_thread_count_changes_no_number(threads: int | None) -> None:
    trajs, goals, polys, shapes = _mixed_batch(np.random.default_rng(2718))
    serial = [
        stitch(t, g, p, shape=s) for t, g, p, s in zip(trajs, goals, polys, shapes, strict=True)
    ]
    batch = stitch_batch(trajs, goals, polys, shapes=shapes, threads=threads)
    for one, many in zip(serial, batch, strict=True):
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(many, name), getattr(one, name), name)


def test_threads_must_be_a_positive_integer() -> None:
    trajs, goals, polys, shapes = _mixed_batch(np.random.default_rng(1))
    for bad in (0, -1, 1.5, "2"):
        with pytest.raises(InputError, match="threads"):
            stitch_batch(trajs[:2], goals[:2], polys[:2], shapes=shapes[:2], threads=bad)


def test_the_parts_of_a_batch_on_threads_are_the_batch() -> None:
    """stitch_batch_parts: contiguous parts, run on threads at once, give stitch_batch's bits."""
    trajs, goals, polys, shapes = _mixed_batch(np.random.default_rng(99))
    trajs, goals, polys, shapes = trajs[:41], goals[:41], polys[:41], shapes[:41]
    whole = stitch_batch(trajs, goals, polys, shapes=shapes, method="exact", threads=1)
    for parts in (1, 2, 3, 50):
        runs = stitch_batch_parts(parts, trajs, goals, polys, shapes=shapes, method="exact")
        assert len(runs) == min(parts, len(trajs))
        with ThreadPoolExecutor(len(runs)) as pool:
            done = list(pool.map(lambda run: run(), runs))
        sizes = [len(d) for d in done]
        assert sum(sizes) == len(trajs) and max(sizes) - min(sizes) <= 1
        got = [r for d in done for r in d]
        for one, many in zip(whole, got, strict=True):
            assert one.breakaway == many.breakaway
            for name in FIELDS:
                x, y = getattr(one, name), getattr(many, name)
                assert x.dtype == y.dtype and x.shape == y.shape, name
                assert x.tobytes() == y.tobytes(), name  # the signs of zeros too
    assert stitch_batch_parts(2, [], goals[0]) == []


def test_bad_input_to_the_parts_names_the_actor_of_the_whole_batch() -> None:
    trajs, goals, polys, shapes = _mixed_batch(np.random.default_rng(5))
    bad = list(shapes[:9])
    bad[7] = "car"  # type: ignore[call-overload]
    with pytest.raises(InputError, match=r"^shapes\[7\].*ActorShape"):
        stitch_batch_parts(3, trajs[:9], goals[:9], shapes=bad)
    with pytest.raises(InputError, match=r"^shapes\[7\].*ActorShape"):
        stitch_batch(trajs[:9], goals[:9], shapes=bad)
    with pytest.raises(InputError, match="parts"):
        stitch_batch_parts(0, trajs[:2], goals[:2])
    with pytest.raises(InputError, match="method"):
        stitch_batch_parts(2, trajs[:2], goals[:2], method="fast")


def test_the_compiled_boxes_of_a_pack_are_numpys_bit_for_bit(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """PackedGoals.boxes of many paths (compiled with numba) against numpy's, zero signs too."""
    if not K.USE_NUMBA:
        pytest.skip(reason="the compiled boxes need numba")
    from us_core._packed import PackedGoals

    rng = np.random.default_rng(7)
    goals = _mixed_batch(rng)[1][:60]
    goals += [
        GoalPath([[0.0, 0.0], [-0.0, 1.0], [1.0, 1.0], [-1.0, 0.0]]),
        GoalPath([[-0.0, -0.0], [-0.0, 2.0], [0.0, -3.0]]),
    ]
    for _ in range(100):  # small integer paths with signed zeros: ties of ±0 in the boxes
        pts = rng.integers(-2, 3, size=(int(rng.integers(2, 30)), 2)) * rng.choice([1.0, -0.0], 2)
        kept = [pts[0]]
        for q in pts[1:]:
            if np.any(q != kept[-1]):
                kept.append(q)
        if len(kept) >= 2:
            goals.append(GoalPath(np.array(kept)))
    compiled = PackedGoals.pack(goals).boxes
    monkeypatch.setattr(K, "USE_NUMBA", False)
    reference = PackedGoals.pack(goals).boxes
    assert compiled.shape == reference.shape and np.signbit(reference).any()
    assert compiled.tobytes() == reference.tobytes()
