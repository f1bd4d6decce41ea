"""The compiled kernels (extra ``fast``) give the numpy path's numbers to 1e-9."""

from __future__ import annotations

import os

import numpy as np
import pytest

from tests.tolerances import TOL
from tests.us_core.conftest import random_scene, u_turn
from us_core import ActorShape, StitchParams, stitch_batch
from us_core import _kernels as K

pytest.importorskip("numba", reason="the optional compiled path needs the 'fast' extra (numba)")

FIELDS = ("prefix", "goal_points", "scores", "lambdas", "objective", "covariances", "path")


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


@pytest.mark.skipif(
    os.environ.get("US_CORE_DISABLE_NUMBA", "") not in ("", "0"),
    reason="US_CORE_DISABLE_NUMBA turns the compiled path off on purpose",
)
def test_numba_is_used_when_installed() -> None:
    assert K.USE_NUMBA, "numba is installed, so the compiled kernels must be in use"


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
