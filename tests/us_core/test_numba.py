"""The compiled kernels (extra ``fast``): in use when installed, and the numpy path's numbers."""

from __future__ import annotations

import importlib.util
import os
import sys
from typing import Any

import numpy as np
import pytest

from tests.tolerances import TOL
from tests.us_core.conftest import random_scene, u_turn
from us_core import ActorShape, GaussianTrajectory, GoalPath, StitchParams, stitch, stitch_batch
from us_core import _kernels as K
from us_core.extension import full_path_checked, full_paths_checked
from us_core.geometry import pack_goals, project, project_indices, project_indices_many

FIELDS = ("prefix", "goal_points", "scores", "lambdas", "objective", "covariances", "path", "steps")
# Installed is what the finder sees, not what imports: a numba that fails to import is a
# broken install and must fail the test below, not skip it.
NUMBA_INSTALLED = importlib.util.find_spec("numba") is not None
DISABLED = os.environ.get("US_CORE_DISABLE_NUMBA", "") not in ("", "0")
compiled = pytest.mark.skipif(
    not NUMBA_INSTALLED or DISABLED,
    reason="the compiled path needs the 'fast' extra (numba) and no US_CORE_DISABLE_NUMBA",
)


@compiled
def test_compiled_path_is_used_when_numba_is_installed(monkeypatch: pytest.MonkeyPatch) -> None:
    assert K.USE_NUMBA, "numba is installed, so the compiled kernels must be in use"
    assert K._NB is sys.modules["us_core._numba"]

    def numpy_path(*args: object, **kwargs: object) -> None:
        raise AssertionError("the numpy kernel ran although numba is installed")

    monkeypatch.setattr(K, "project_euclidean_np", numpy_path)
    proj = project(GoalPath([[0, 0], [10, 0]]), [[3.0, 4.0]])
    np.testing.assert_array_equal(proj.points, [[3.0, 0.0]])


def test_only_numba_missing_falls_back_to_numpy(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("US_CORE_DISABLE_NUMBA", raising=False)
    monkeypatch.delitem(sys.modules, "us_core._numba", raising=False)
    monkeypatch.setitem(sys.modules, "numba", None)  # import numba -> ModuleNotFoundError
    assert K._load_numba() is None


def test_a_broken_compiled_module_raises(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("US_CORE_DISABLE_NUMBA", raising=False)
    monkeypatch.setitem(sys.modules, "us_core._numba", None)  # our module fails to import
    with pytest.raises(ModuleNotFoundError, match="us_core._numba"):
        K._load_numba()


def test_the_environment_variable_disables_numba(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("US_CORE_DISABLE_NUMBA", "1")
    assert K._load_numba() is None


@compiled
@pytest.mark.parametrize("method", ["alternating", "exact"])
@pytest.mark.parametrize("projection", ["mahalanobis", "euclidean"])
def test_numba_matches_numpy(monkeypatch: pytest.MonkeyPatch, method: str, projection: str) -> None:
    rng = np.random.default_rng(7)
    scenes = [
        random_scene(rng, h=int(rng.integers(1, 40)), k=int(rng.integers(1, 60)), offset=1000.0)
        for _ in range(12)
    ] + [u_turn()]
    trajs, goals = [s[0] for s in scenes], [s[1] for s in scenes]
    params = StitchParams(projection=projection)
    shapes = [ActorShape(4.5, 1.9) if i % 2 else None for i in range(len(trajs))]
    monkeypatch.setattr(K, "USE_NUMBA", True)
    fast = stitch_batch(trajs, goals, shapes=shapes, params=params, method=method)
    monkeypatch.setattr(K, "USE_NUMBA", False)
    slow = stitch_batch(trajs, goals, shapes=shapes, params=params, method=method)
    for a, b in zip(fast, slow, strict=True):
        assert a.breakaway == b.breakaway
        np.testing.assert_array_equal(a.segments, b.segments)
        for name in FIELDS:
            np.testing.assert_allclose(
                getattr(a, name), getattr(b, name), rtol=TOL["numba"], atol=TOL["numba"]
            )


def test_threaded_batch_equals_serial_calls_exactly() -> None:
    # A batch of >= 8 actors runs the compiled stages on threads; one actor runs serially.
    rng = np.random.default_rng(11)
    scenes = [random_scene(rng, h=20, k=30, offset=500.0) for _ in range(12)]
    for method in ("alternating", "exact"):
        batch = stitch_batch([s[0] for s in scenes], [s[1] for s in scenes],
                             shapes=ActorShape(4.5, 1.9), method=method)  # fmt: skip
        for (traj, goal), b in zip(scenes, batch, strict=True):
            one = stitch_batch([traj], [goal], shapes=ActorShape(4.5, 1.9), method=method)[0]
            for name in FIELDS:
                np.testing.assert_array_equal(getattr(b, name), getattr(one, name))


@compiled
def test_one_compilation_serves_every_layout() -> None:
    # A compiled kernel gets one signature per combination of argument types, and a type
    # includes the layout (C, F, any) and whether the array is read-only: each new one would cost
    # a fresh compilation of ~20 s. Every layout below must reach the same one.
    from us_core import _numba as nb
    from us_core import compatibility_scores, continue_alternating, footprints
    from us_core.geometry import project_mahalanobis

    rng = np.random.default_rng(5)
    traj, goal = random_scene(rng, h=12, k=9)
    fortran = GaussianTrajectory(
        np.asfortranarray(traj.means), np.asfortranarray(traj.covariances.transpose(2, 1, 0)).T
    )
    assert fortran.means.flags.f_contiguous and not fortran.means.flags.c_contiguous
    two_point = GoalPath(np.asfortranarray([[0.0, 0.0], [30.0, 1.0]]))
    many = [
        random_scene(rng, h=int(rng.integers(1, 20)), k=int(rng.integers(1, 12)))
        for _ in "abcdefghi"
    ]
    trajs, goals = [s[0] for s in many], [s[1] for s in many]
    for method in ("alternating", "exact"):
        for tr, g in ((traj, goal), (fortran, two_point), (fortran, goal)):
            polys = np.asfortranarray(footprints(tr, ActorShape(2.0, 1.0)))
            for projection in ("mahalanobis", "euclidean"):
                params = StitchParams(projection=projection)
                for poly, shape in ((None, None), (None, ActorShape(4.5, 1.9)), (polys, None)):
                    res = stitch(tr, g, poly, shape=shape, params=params, method=method)
        stitch_batch(trajs, goals, shapes=ActorShape(4.5, 1.9), method=method)  # threads
        stitch_batch([fortran] * 9, two_point, method=method)
    compatibility_scores(fortran, two_point, footprints(fortran, ActorShape(4.5, 1.9)))
    compatibility_scores(traj, goal, np.asfortranarray(footprints(traj, ActorShape(4.5, 1.9))))
    project(two_point, np.asfortranarray(rng.normal(size=(5, 2))))
    project(goal, [1.0, 2.0])
    project_mahalanobis(two_point, np.asfortranarray(rng.normal(size=(5, 2))), np.eye(2))
    continue_alternating(fortran, two_point, res.lambdas, np.asfortranarray(res.prefix))
    continue_alternating(traj, goal, res.lambdas, res.prefix, max_steps=3)
    kernels: dict[str, Any] = {
        "_project": nb._project,
        "_min_mahal": nb._min_mahal,
        "_continue": nb._continue,
        "stage_scores": nb.stage_scores,
        "stage_scores_parallel": nb.stage_scores_parallel,
        "stage_solve": nb.stage_solve,
        "stage_solve_parallel": nb.stage_solve_parallel,
    }
    counts = {name: len(k.signatures) for name, k in kernels.items()}
    assert counts == dict.fromkeys(kernels, 1), counts


@compiled
def test_serial_and_threaded_stages_are_cached_apart() -> None:
    """The cache of numba does not tell parallel=True from serial compilations of one function.

    The threaded stage kernels are the same body under names of their own, so each compilation
    has its own cache entry (a serial call must not load the threaded one).
    """
    nb = K._NB
    assert nb is not None
    for serial, threaded in (
        (nb.stage_scores, nb.stage_scores_parallel),
        (nb.stage_solve, nb.stage_solve_parallel),
    ):
        assert serial.py_func.__qualname__ != threaded.py_func.__qualname__
        assert serial.py_func.__code__.co_code == threaded.py_func.__code__.co_code
        assert not serial.targetoptions.get("parallel") and threaded.targetoptions["parallel"]


@compiled
def test_the_compiled_full_path_is_the_numpy_one(monkeypatch: pytest.MonkeyPatch) -> None:
    from us_core import full_path
    from us_core.extension import full_path_checked

    rng = np.random.default_rng(3)
    for i in range(30):
        traj, goal = random_scene(rng) if i % 3 else u_turn()
        params = StitchParams(decay_distance=float(rng.uniform(2.0, 40.0)))
        y = traj.means + rng.normal(0.0, 2.0, traj.means.shape)
        fast = full_path(y, goal, params)
        np.testing.assert_array_equal(full_path_checked(y, goal, params), fast)
        monkeypatch.setattr(K, "USE_NUMBA", False)
        slow = full_path(y, goal, params)
        np.testing.assert_array_equal(full_path_checked(y, goal, params), slow)
        monkeypatch.setattr(K, "USE_NUMBA", True)
        np.testing.assert_array_equal(fast, slow)


@pytest.mark.parametrize("numba", [pytest.param(True, marks=compiled), False])
def test_batched_projection_and_paths_are_one_call_each(
    monkeypatch: pytest.MonkeyPatch, numba: bool
) -> None:
    """project_indices_many and full_paths_checked: the numbers of one call per actor, bit for bit.

    Goals of 1 to 59 segments (padded rows in the compiled kernels), some actors left out,
    a shared goal object, and the numpy path (no compiled kernels) as well.
    """
    monkeypatch.setattr(K, "USE_NUMBA", numba)
    rng = np.random.default_rng(11)
    scenes = [
        random_scene(rng, h=int(rng.integers(1, 40)), k=int(rng.integers(1, 60)), offset=1000.0)
        for _ in range(10)
    ] + [u_turn()]
    goals = [s[1] for s in scenes] + [scenes[0][1]]
    prefixes = [s[0].means for s in scenes] + [scenes[3][0].means]
    off = np.concatenate(([0], np.cumsum([len(p) for p in prefixes]))).astype(np.int64)
    points = np.concatenate(prefixes)
    rows = np.array([a for a in range(len(goals)) if a % 4 != 1], dtype=np.int64)
    params = StitchParams()
    packed = pack_goals(goals)
    assert (packed is None) is not numba
    seg, tau = project_indices_many(goals, points, off, rows, packed)
    paths = full_paths_checked(points, off, goals, params, rows, packed)
    assert len(paths) == rows.size
    for r, a in enumerate(rows.tolist()):
        lo, hi = off[a], off[a + 1]
        one_seg, one_tau = project_indices(goals[a], points[lo:hi])
        np.testing.assert_array_equal(seg[lo:hi], one_seg)
        assert np.array_equal(tau[lo:hi], one_tau) and np.array_equal(
            np.signbit(tau[lo:hi]), np.signbit(one_tau)
        )
        one_path = full_path_checked(points[lo:hi], goals[a], params)
        assert paths[r].shape == one_path.shape and np.array_equal(paths[r], one_path)
    for a in range(len(goals)):
        if a not in rows:  # left out: zeros
            assert not seg[off[a] : off[a + 1]].any() and not tau[off[a] : off[a + 1]].any()
    # Without ``packed`` or ``rows``: the goals packed anew, every actor.
    seg_all, _ = project_indices_many(goals, points, off)
    assert np.array_equal(
        seg_all[off[rows[0]] : off[rows[0] + 1]], seg[off[rows[0]] : off[rows[0] + 1]]
    )
    assert len(full_paths_checked(points, off, goals, params)) == len(goals)


@compiled
def test_one_actor_call_equals_its_batch_of_one_and_leaves_the_shared_arrays_alone() -> None:
    # stitch() of one actor without a footprint builds its result from row 0 directly, with
    # footprint arrays made once per horizon and shared by every call: the batch of one's
    # numbers, types and shapes, and the shared arrays as they were made (the kernels only
    # read them).
    from us_core.stitch import _no_footprints

    rng = np.random.default_rng(23)
    for h, k in ((1, 1), (7, 3), (40, 90)):
        traj, goal = random_scene(rng, h=h, k=k, offset=800.0)
        for method in ("alternating", "exact"):
            one = stitch(traj, goal, method=method)
            batch = stitch_batch([traj], [goal], method=method)[0]
            for name, value in one.__dict__.items():
                if name == "elapsed":
                    continue
                other = getattr(batch, name)
                assert type(value) is type(other), name
                np.testing.assert_array_equal(value, other, err_msg=name)
        row, footprints, hs = _no_footprints(h)
        assert row.tolist() == [0] and hs.tolist() == [h]
        assert all(not np.any(a) for a in footprints)
