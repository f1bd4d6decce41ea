"""Extension of the stitched prefix along the goal path, and the full path (CONTRACT §2).

From y_H: p = Π_G(y_H) at arc σ_H on segment k with unit tangent u and left normal n, and the
signed offset e = ±‖y_H − p‖, positive where y_H lies left of u. With J = ⌊d/s⌋ the extension is
G(σ_H + j·s) + e·(1 − j/J)·n(σ_H + j·s) for j = 1..J, keeping the samples with σ ≤ the path
length (n of the segment holding σ, the later one at a vertex); then every vertex of G with arc
length beyond the last sample (beyond σ_H when no sample fits) follows. The offset shrinks
linearly and the J-th sample lies on G.

The projection and the points and normals at arc lengths are the kernels of
:mod:`us_core.geometry`; the prefix being extended comes from :mod:`us_core.solvers`.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from us_core import _kernels as K
from us_core._packed import FloatArray, IntArray
from us_core.errors import InputError
from us_core.inputs import GoalPath, StitchParams, as_points, check_params

__all__ = [
    "extension",
    "full_path",
    "full_path_checked",
    "full_paths_checked",
    "full_paths_packed",
]

# Samples a rounding error past the end still count as on the path.
_END_TOL = 1e-9


def extension_packed(
    last: FloatArray,
    goals: K.PackedGoals,
    params: StitchParams,
    projected: tuple[IntArray, FloatArray, FloatArray] | None = None,
) -> tuple[FloatArray, NDArray[np.bool_], FloatArray]:
    """Batched extension from the last prefix points (A, 2).

    ``projected``: their Euclidean projection (segments, τ's, squared distances, each (A, 1))
    when the caller has it (:func:`us_core._kernels.project_euclidean`).
    Returns the samples (A, J, 2), which of them lie on the path (A, J), and the arc length
    after which the rest of G follows (A,).
    """
    if projected is None:
        projected = K.project_euclidean(last[:, None, :], goals)
    seg, tau, d2 = projected
    # The point and arc of K.gather_points, the segment's vector gathered once for both.
    v = K.row_take(goals.vectors, seg)[:, 0]
    tau = tau[:, 0]
    p = K.row_take(goals.starts, seg)[:, 0] + tau[:, None] * v
    sigma = K.row_take(goals.seg_arcs, seg)[:, 0] + tau * K.row_take(goals.lengths, seg)[:, 0]
    rel = last - p
    side = np.sign(v[:, 0] * rel[:, 1] - v[:, 1] * rel[:, 0])
    e = side * np.sqrt(d2[:, 0])
    ahead, shrink_by = _sample_steps(params.extension_samples, params.sample_distance)
    arcs = sigma[:, None] + ahead
    on_path = arcs <= goals.total[:, None] + _END_TOL
    pts, normals = K.point_and_normal_at(goals, arcs)
    shrink = e[:, None] * shrink_by
    samples = pts + shrink[..., None] * normals
    count = on_path.sum(axis=1)
    after = np.where(count > 0, sigma + count * params.sample_distance, sigma)
    return samples, on_path, after


@functools.lru_cache(maxsize=8)
def _sample_steps(j_count: int, distance: float) -> tuple[FloatArray, FloatArray]:
    """j·s and 1 − j/J for j = 1..J, each (1, J), read-only (shared by every call)."""
    j = np.arange(1, j_count + 1, dtype=float)
    ahead = j[None, :] * distance
    shrink = (1.0 - j / j_count)[None, :]
    ahead.setflags(write=False)
    shrink.setflags(write=False)
    return ahead, shrink


def rest_start(vert_arcs: FloatArray, after: FloatArray) -> NDArray[np.int64]:
    """Index of the first vertex of G with arc length beyond ``after`` (A,), vertex arcs (A, M).

    Arc lengths never decrease along a path, so the vertices beyond ``after`` are the ones from
    this index on: the rest of G that follows the extension. Padding (+inf) is never counted.
    """
    return _before(vert_arcs, after[:, None]).sum(axis=1)


def _before(vert_arcs: FloatArray, after: Any) -> NDArray[np.bool_]:
    """Which vertices have arc length up to ``after`` (with the end's rounding): not the rest."""
    return np.asarray(vert_arcs <= after + _END_TOL)


def assemble_path(
    prefix: FloatArray, samples: FloatArray, goal: GoalPath, after: float
) -> FloatArray:
    """Prefix, extension samples, then the vertices of G with arc length beyond ``after``."""
    first = int(np.count_nonzero(_before(goal.arcs, after)))  # rest_start of one path
    return np.concatenate((prefix, samples, goal.points[first:]), axis=0)


def extension(
    goal: GoalPath, last_point: ArrayLike, params: StitchParams | None = None
) -> FloatArray:
    """The extension samples that lie on the path, from the last prefix point y_H; (J', 2).

    Examples
    --------
    >>> from us_core import GoalPath, StitchParams
    >>> ext = extension(GoalPath([[0, 0], [100, 0]]), [0.0, 2.0], StitchParams(decay_distance=4))
    >>> ext.round(3).tolist()
    [[1.0, 1.5], [2.0, 1.0], [3.0, 0.5], [4.0, 0.0]]
    """
    params = check_params(params)
    p = as_points("last_point", last_point)
    if p.shape[0] != 1:
        raise InputError("last_point", f"must be one point (2,), got {p.shape[0]} points")
    samples, on_path, _ = extension_packed(p, K.PackedGoals.pack([goal]), params)
    return samples[0][on_path[0]]


def full_path(prefix: ArrayLike, goal: GoalPath, params: StitchParams | None = None) -> FloatArray:
    """Path S: the prefix y_1..y_H, its extension, then the rest of G; shape (N, 2)."""
    params = check_params(params)
    return full_path_checked(as_points("prefix", prefix), goal, params)


def full_path_checked(prefix: FloatArray, goal: GoalPath, params: StitchParams) -> FloatArray:
    """:func:`full_path` of inputs the caller has checked, without checking them again.

    ``prefix`` a float64 array (H, 2), H ≥ 1, of finite coordinates within the limit of
    :func:`us_core.inputs.as_points` (as a loop that projected it has checked it); ``params``
    validated. The same numbers as :func:`full_path`.
    """
    y = prefix
    if K.USE_NUMBA and K._NB is not None:
        # The compiled pipeline's extension on the goal's own packed row (the same floats).
        samples, _, _, on, first = K._NB.extension_one(
            y[-1], goal.packed, params.extension_samples, params.sample_distance
        )
        # assemble_path's path, its rest counted by the kernel (the samples on G come first).
        return np.concatenate((y, samples[:on], goal.points[first:]), axis=0)
    samples, on_path, after = extension_packed(y[-1:], K.PackedGoals.pack([goal]), params)
    return assemble_path(y, samples[0][on_path[0]], goal, float(after[0]))


def full_paths_checked(
    prefixes: FloatArray,
    off: IntArray,
    goals: Sequence[GoalPath],
    params: StitchParams,
    rows: IntArray | None = None,
    packed: Any = None,
) -> list[FloatArray]:
    """:func:`full_path_checked` of many actors: the prefix ``prefixes[off[a]:off[a + 1]]``.

    One path for each actor a in ``rows`` (default all), in that order, on ``goals[a]``: the
    numbers of one :func:`full_path_checked` call each (one compiled call for all the paths
    when numba is in use). ``packed``:
    :func:`us_core.geometry.pack_goals` of ``goals``, when the caller has it. The prefixes
    are checked as :func:`full_path_checked` requires.
    """
    todo = np.arange(len(goals), dtype=np.int64) if rows is None else rows
    picked = todo.tolist()
    ends = off.tolist()
    many = K.many_kernels()
    if many is None:
        return [
            full_path_checked(prefixes[ends[a] : ends[a + 1]], goals[a], params) for a in picked
        ]
    if packed is None:
        packed = many.stack(goals)
    paths, poff = many.paths_rows(
        prefixes, off, todo, packed, params.extension_samples, params.sample_distance, _END_TOL
    )
    cuts = poff.tolist()
    return [paths[cuts[r] : cuts[r + 1]].copy() for r in range(len(picked))]


def full_paths_packed(
    prefixes: FloatArray,
    off: IntArray,
    actors: IntArray,
    packed: K.PackedGoals,
    rows: IntArray,
    unique: Sequence[GoalPath],
    params: StitchParams,
) -> list[FloatArray]:
    """:func:`full_paths_checked` on a batch's packed goals (numba only).

    Actor a's prefix ``prefixes[off[a]:off[a + 1]]`` on row ``rows[a]`` of ``packed``, the
    distinct paths ``unique`` packed (``us_core.stitch.StitchedBatch``), for a in ``actors``,
    in that order: the numbers of one :func:`full_path_checked` call each.
    """
    many = K.many_kernels()
    if many is None:
        raise RuntimeError("full_paths_packed needs the compiled kernels")
    vertices = np.concatenate([g.points for g in unique])
    voff = np.concatenate(([0], np.cumsum(packed.nseg + 1))).astype(np.int64)
    paths, poff = many.paths_batch(
        prefixes, off, actors, packed, rows, (vertices, voff), params.extension_samples,
        params.sample_distance, _END_TOL,
    )  # fmt: skip
    cuts = poff.tolist()
    return [paths[cuts[r] : cuts[r + 1]].copy() for r in range(actors.shape[0])]
