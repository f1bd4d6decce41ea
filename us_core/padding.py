"""The inputs of many actors padded into arrays: stacked trajectories and footprints.

What :mod:`us_core.stitch` runs its pipelines on: each actor's rows first, padding after (the
kernels drop the padding's results).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from us_core._packed import FloatArray
from us_core.compatibility import _headings_from_means, _rectangles
from us_core.inputs import ActorShape, GaussianTrajectory

__all__ = ["padded_footprints", "stack_trajectories"]


def stack_trajectories(
    trajs: list[GaussianTrajectory], hs: NDArray[np.int64]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Means, covariances and precisions padded to the longest horizon.

    Padding repeats the last waypoint with a unit covariance; its results are dropped.
    """
    if len(trajs) == 1:
        tr = trajs[0]
        return tr.means[None], tr.covariances[None], tr.precisions[None]
    a, h = len(trajs), int(hs.max())
    if int(hs.min()) == h:
        return (
            np.stack([tr.means for tr in trajs]),
            np.stack([tr.covariances for tr in trajs]),
            np.stack([tr.precisions for tr in trajs]),
        )
    means = np.empty((a, h, 2))
    cov = np.tile(np.eye(2), (a, h, 1, 1))
    prec = cov.copy()
    for i, tr in enumerate(trajs):
        n = tr.horizon
        means[i, :n] = tr.means
        means[i, n:] = tr.means[-1]
        cov[i, :n] = tr.covariances
        prec[i, :n] = tr.precisions
    return means, cov, prec


def padded_footprints(
    trajs: list[GaussianTrajectory],
    poly_list: Sequence[FloatArray | None],
    shape_list: Sequence[object],
    means: FloatArray,
    given_psi: FloatArray | None,
    h: int,
) -> FloatArray | None:
    """Footprints (A, H, V, 2) of all actors, or None when none has one.

    Rows of actors without a footprint hold their means at every vertex; footprints with fewer
    vertices than the most repeat their last vertex (same polygon, same best vertex). The
    inputs are :func:`_checked`'s: polygons validated, shapes ActorShapes, never both.
    """
    a = len(trajs)
    if all(p is None for p in poly_list) and all(s is None for s in shape_list):
        return None
    if a == 1:
        p, s = poly_list[0], shape_list[0]
        if p is not None:
            return p[None]
        assert isinstance(s, ActorShape)
        psi = given_psi if given_psi is not None else _headings_from_means(means)
        return _rectangles(means, psi, np.array([s.length]), np.array([s.width]))
    explicit = {i: p for i, p in enumerate(poly_list) if p is not None}
    v = max([4] + [q.shape[1] for q in explicit.values()])
    out = np.repeat(means[:, :, None, :], v, axis=2)
    rect_rows = [i for i, s in enumerate(shape_list) if s is not None]
    if rect_rows:
        if len({trajs[i].horizon for i in rect_rows}) == 1:
            psi = _headings_from_means(means[rect_rows])
        else:
            # Headings depend on each actor's own horizon (one-sided gradient at its end).
            psi = np.zeros((len(rect_rows), h))
            for j, i in enumerate(rect_rows):
                psi[j, : trajs[i].horizon] = _headings_from_means(trajs[i].means[None])[0]
        for j, i in enumerate(rect_rows):
            hd = trajs[i].headings
            if hd is not None:
                psi[j, : hd.shape[0]] = hd
        dims = np.array([[s.length, s.width] for s in shape_list if isinstance(s, ActorShape)])
        rects = _rectangles(means[rect_rows], psi, dims[:, 0], dims[:, 1])
        out[rect_rows, :, :4] = rects
        out[rect_rows, :, 4:] = rects[:, :, 3:4]
    for i, q in explicit.items():
        n, qv = q.shape[0], q.shape[1]
        out[i, :n, :qv] = q
        out[i, :n, qv:] = q[:, -1:]
        out[i, n:] = out[i, n - 1]
    return out
