"""The packed goal layout shared by the numpy and compiled kernels, and their constants.

:class:`PackedGoals` holds the goal paths of ``A`` actors as padded ``(A, K)`` segment arrays,
with the structure-of-arrays views and bounding boxes the kernels read. A leaf module: it imports
numpy only, so :mod:`us_core.inputs`, :mod:`us_core._kernels` and :mod:`us_core._numba` all build
on it without importing each other. The kernels themselves live in those two modules.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "CHUNK",
    "CHUNK_ELEMENTS",
    "PARALLEL_ACTORS",
    "TIE_ATOL",
    "TIE_RTOL",
    "FloatArray",
    "IntArray",
    "PackedGoals",
    "Polyline",
    "distinct",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# Ties between segments: a candidate within this of the least value counts as tied, and the one
# with the smallest arc length wins. Relative part for large values, absolute part (m²) for ~0.
TIE_RTOL = 1e-12
TIE_ATOL = 1e-20
#: Segments per bounding box in the compiled kernels' pruning.
CHUNK = 8
#: Bound on the elements of one numpy temporary (actors × waypoints × vertices × segments): a
#: larger batch runs the numpy pipeline in chunks of actors of about equal size. Sized for the
#: allocator as much as for the cache (about 2 MB per temporary): with 400,000 elements (3.2
#: MB) the chunks of a 1000-actor batch took new pages for their temporaries (some 1,300 page
#: faults a chunk at K = 90) and an actor cost 1.05–1.6× one of a 10-actor batch at K = 50, 90
#: and 200; with 250,000, no page faults, 0.98–1.08×, and a 10-actor batch at K ≤ 90 is still
#: one chunk. Smaller chunks pay the pipeline's fixed cost of some 40 array calls more often
#: (200,000 splits that batch: 1.05–1.14× slower; BENCHMARKS.md, the us_core batch rows).
CHUNK_ELEMENTS = 250_000
#: Batches of at least this many actors run the compiled stages on threads.
PARALLEL_ACTORS = 8


class Polyline(Protocol):
    """The segment arrays of one path (what :class:`us_core.GoalPath` provides)."""

    @property
    def starts(self) -> FloatArray:
        """Segment start points (K, 2)."""

    @property
    def vectors(self) -> FloatArray:
        """Segment vectors b − a (K, 2)."""

    @property
    def lengths(self) -> FloatArray:
        """Segment lengths (K,)."""

    @property
    def arcs(self) -> FloatArray:
        """Arc length at each vertex (K+1,)."""


def distinct(goals: Sequence[Polyline]) -> tuple[list[Polyline], IntArray]:
    """The distinct paths (by identity, in order of first use) and each actor's row among them.

    Actors that share a path object (many actors on one lane) share its row, so a batch packs
    and reads each path once.
    """
    if len(goals) == 1:
        return [goals[0]], np.zeros(1, dtype=np.int64)
    first: dict[int, int] = {}
    unique: list[Polyline] = []
    rows = []
    for g in goals:
        r = first.setdefault(id(g), len(unique))
        if r == len(unique):
            unique.append(g)
        rows.append(r)
    return unique, np.array(rows, dtype=np.int64)


@dataclass(frozen=True, eq=False)
class PackedGoals:
    """Goal paths of ``A`` actors padded to the longest one's ``K`` segments."""

    starts: FloatArray  # (A, K, 2) segment start points
    vectors: FloatArray  # (A, K, 2) segment vectors b - a
    len2: FloatArray  # (A, K) squared lengths (1 on padding, never 0)
    lengths: FloatArray  # (A, K)
    seg_arcs: FloatArray  # (A, K) arc length at each segment start
    vert_arcs: FloatArray  # (A, K+1) arc length at each vertex, +inf on padding
    nseg: IntArray  # (A,) number of real segments
    total: FloatArray  # (A,) path length
    valid: NDArray[np.bool_]  # (A, K)

    @cached_property
    def all_valid(self) -> bool:
        """Whether no segment is padding (the kernels then skip masking)."""
        return bool(self.valid.all())

    @cached_property
    def soa(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """Start x, y, vector x, y and 1/length² as contiguous (A, 1, K) arrays (numpy path)."""

        def col(x: FloatArray) -> FloatArray:
            return np.ascontiguousarray(x)[:, None, :]

        return (
            col(self.starts[..., 0]),
            col(self.starts[..., 1]),
            col(self.vectors[..., 0]),
            col(self.vectors[..., 1]),
            col(1.0 / self.len2),
        )

    @cached_property
    def kernel_arrays(self) -> tuple[NDArray[Any], ...]:
        """What the compiled kernels read, each a C-contiguous array of its own, built once.

        Start x, y, vector x, y and 1/length² (A, K), the boxes (A, C, 4), the segment counts
        (A,), then the lengths and segment arcs (A, K), the vertex arcs (A, K+1) and the path
        lengths (A,). One layout for every path, so one compilation of each kernel serves all.
        The copies are writable only because numba's dispatcher types writable arrays on its
        fast path; the kernels only read them and nothing else gets them.
        """

        def copy(x: NDArray[Any], dtype: type) -> NDArray[Any]:
            return np.array(x, dtype=dtype, order="C")

        tail = (self.lengths, self.seg_arcs, self.vert_arcs, self.total)
        return (
            *(copy(x[:, 0, :], np.float64) for x in self.soa),
            copy(self.boxes, np.float64),
            copy(self.nseg, np.int64),
            *(copy(x, np.float64) for x in tail),
        )

    @cached_property
    def kernel_rows(self) -> tuple[NDArray[Any], ...]:
        """Row 0 of each of :attr:`kernel_arrays` (views): one path's arrays, for stacking."""
        return tuple(x[0] for x in self.kernel_arrays)

    @cached_property
    def boxes(self) -> FloatArray:
        """Bounding boxes (A, C, 4) = (min x, min y, max x, max y) of runs of ``CHUNK`` segments.

        The compiled kernels skip a run whose box is farther than the best candidate so far
        (an exact pruning: no point of a run is nearer than its box).
        """
        a, k = self.lengths.shape
        if a > 1 and k > 0:
            from us_core import _kernels as K  # imports this module

            if K.USE_NUMBA and K._NB is not None:
                from us_core._many_numba import boxes

                out: FloatArray = boxes(
                    K._NB.kernel_array(self.starts),
                    K._NB.kernel_array(self.vectors),
                    K._NB.kernel_array(self.valid, np.bool_),
                )
                return out
        c = -(-k // CHUNK)
        pad = c * CHUNK - k
        ends = self.starts + self.vectors
        lo = np.minimum(self.starts, ends)
        hi = np.maximum(self.starts, ends)
        valid = self.valid[..., None]
        lo = np.where(valid, lo, np.inf)
        hi = np.where(valid, hi, -np.inf)
        lo = np.pad(lo, ((0, 0), (0, pad), (0, 0)), constant_values=np.inf)
        hi = np.pad(hi, ((0, 0), (0, pad), (0, 0)), constant_values=-np.inf)
        lo = lo.reshape(a, c, CHUNK, 2).min(axis=2)
        hi = hi.reshape(a, c, CHUNK, 2).max(axis=2)
        return np.ascontiguousarray(np.concatenate((lo, hi), axis=-1))

    @classmethod
    def single(cls, g: Polyline) -> PackedGoals:
        """One path as a batch of one (views of its arrays); cached as ``GoalPath.packed``."""
        k = g.vectors.shape[0]
        return cls(
            starts=g.starts[None],
            vectors=g.vectors[None],
            len2=(g.lengths * g.lengths)[None],
            lengths=g.lengths[None],
            seg_arcs=g.arcs[None, :-1],
            vert_arcs=g.arcs[None],
            nseg=np.array([k], dtype=np.int64),
            total=np.array([float(g.arcs[-1])]),
            valid=np.ones((1, k), dtype=bool),
        )

    @classmethod
    def pack(cls, goals: Sequence[Polyline]) -> PackedGoals:
        """Pack goal paths (one per actor); a single path is its cached ``packed`` batch."""
        a = len(goals)
        if a == 1:
            cached: PackedGoals | None = getattr(goals[0], "packed", None)
            return cls.single(goals[0]) if cached is None else cached
        nseg = np.array([g.vectors.shape[0] for g in goals], dtype=np.int64)
        k = int(nseg.max())
        starts = np.zeros((a, k, 2))
        # Padding: unit segments along x (finite arithmetic), masked out by ``valid``.
        vectors = np.zeros((a, k, 2))
        vectors[..., 0] = 1.0
        lengths = np.ones((a, k))
        vert = np.full((a, k + 1), np.inf)
        valid = np.arange(k)[None, :] < nseg[:, None]
        # Each path's arrays in its row, all at once: a boolean mask fills rows in order (on
        # (A, 2K) views of the points, where numpy's masked assignment is fast).
        pairs = np.arange(2 * k)[None, :] < 2 * nseg[:, None]
        starts.reshape(a, 2 * k)[pairs] = np.concatenate([g.starts for g in goals]).ravel()
        vectors.reshape(a, 2 * k)[pairs] = np.concatenate([g.vectors for g in goals]).ravel()
        lengths[valid] = np.concatenate([g.lengths for g in goals])
        vert[np.arange(k + 1)[None, :] <= nseg[:, None]] = np.concatenate([g.arcs for g in goals])
        return cls(
            starts=starts,
            vectors=vectors,
            len2=lengths * lengths,
            lengths=lengths,
            seg_arcs=vert[:, :-1],
            vert_arcs=vert,
            nseg=nseg,
            total=vert[np.arange(a), nseg],  # each path's last vertex arc
            valid=valid,
        )
