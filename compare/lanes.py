"""Goal paths from a lane graph: candidates, the oracle and compatible choices, mode choice by DTW.

A *candidate goal path* is a polyline that follows the lane graph from the actor's lane
(CONTRACT §4):

1. **Start lanes** are the lanes whose centerline passes within ``max_distance`` (default 3.5 m,
   about a lane width) of the actor's position, with the centerline tangent at the projection
   within ``max_heading`` (default 45°) of the actor's heading. A lane whose projection is clamped
   to its end while it has successors is not a start lane (the actor is on a successor already),
   nor is one clamped to its start while one of its predecessors is a start lane (the
   predecessor's path covers it).
2. From each start lane (nearest first) the successors are followed depth first, every branch,
   until the length ahead of the actor's projection reaches ``min_length`` (the whole last lane is
   kept, so a path "reaches past" it) or the graph ends (a dead end at the edge of a cropped map
   is kept as it is). A lane is never visited twice on one path. At most ``max_candidates``
   paths are returned.
3. The path starts ``back_distance`` (default 5 m) behind the actor's projection: on the start
   lane, continued into a predecessor when the start lane is shorter, else extended straight
   back along the first segment.
4. **Lane changes** the map allows (``LaneGraph.lane_changes``: AV2's left and right
   neighbours across a dashed or missing marking, lanelet2's routing-graph ``left`` and
   ``right`` relations) give at most ``max_lane_changes`` (default 4) more paths: from the
   nearest start lane, or a lane of its first path that begins within the change length, to a
   neighbour heading the actor's way (within ``max_heading``) that is not a start lane itself
   (that one has its own paths). Such a path follows the first path of the start lane up to the
   actor's projection, then blends into the neighbour's path (followed as in 2.) over the
   change length ``lane_change_length`` (default half of ``min_length``, at least 10 m: about
   3.5 s at the actor's speed) with the weight w(u) = 3u² − 2u³ of the way u ∈ [0, 1], so it
   leaves the lane and joins the neighbour tangentially.

``min_length`` defaults to :func:`goal_length`: ``max(30, 6·v_peak + 10)`` m with
``v_peak = v + 2·max(a, 0)``, the distance of the 6 s horizon at the speed reached after the 2 s
of held acceleration of the evaluation's speed profile, plus the 10 m extension distance d.

The choice of the goal among the candidates is either the paper's **oracle**
(:func:`choose_oracle`: smallest mean distance of the ground truth to the path, within 100 m) or,
without looking at the future, the **most compatible** path (:func:`choose_compatible`: the
largest breakaway T of the contract's compatibility score, ties broken by the mean score). With
several modes of the learned model, :func:`choose_mode` takes the one closest to the goal path by
dynamic time warping (:func:`dtw_distance`), as the paper does.

The polyline projection is :func:`us_core.geometry.project_polyline` (re-exported here); the
lane graph itself is :class:`compare.scenario.LaneGraph`, built by the loaders.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from compare.dtw import dtw_batch
from compare.scenario import LaneGraph, Modes, Scenario
from us_core import ActorShape, GaussianTrajectory, GoalPath, StitchParams
from us_core.compatibility import breakaway, compatibility_scores
from us_core.errors import InputError
from us_core.geometry import Projection, project_polyline, project_segments
from us_core.inputs import as_points
from us_core.validation import check_integer, check_number, check_positive

__all__ = [
    "BACK_DISTANCE",
    "LANE_CHANGE_MIN_LENGTH",
    "LANE_CHANGE_SHARE",
    "MAX_CANDIDATES",
    "MAX_LANE_CHANGES",
    "MAX_DISTANCE",
    "MAX_HEADING",
    "ORACLE_MAX_DISTANCE",
    "assign_goals",
    "candidate_goal_paths",
    "choose_compatible",
    "choose_mode",
    "choose_oracle",
    "dtw_distance",
    "goal_length",
    "lanes_near",
    "mean_distance",
    "project_polyline",
    "resample_polyline",
]

FloatArray = NDArray[np.float64]

#: Distance gate [m] from the actor's position to a start lane's centerline.
MAX_DISTANCE = 3.5
#: Heading gate [rad] between the actor's heading and the lane tangent at the projection.
MAX_HEADING = math.radians(45.0)
#: Bound on the number of candidate paths (lane changes besides).
MAX_CANDIDATES = 16
#: Bound on the number of lane-change candidates.
MAX_LANE_CHANGES = 4
#: Shortest lane change [m]; by default a change takes half the length a path must reach.
LANE_CHANGE_MIN_LENGTH = 10.0
LANE_CHANGE_SHARE = 0.5
#: How far behind the actor's projection a candidate path starts [m].
BACK_DISTANCE = 5.0
#: The oracle only considers candidates within this mean distance of the ground truth [m].
ORACLE_MAX_DISTANCE = 100.0
# Successor polylines whose first point is this close to the path's last point drop it [m].
_JOIN_DISTANCE = 0.05


# --------------------------------------------------------------------------------------------
# Polyline helpers (vectorised over points)
# --------------------------------------------------------------------------------------------


def _polyline(name: str, value: ArrayLike) -> FloatArray:
    a = np.asarray(value, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 2:
        raise InputError(name, f"must be a polyline of shape (n, 2) with n >= 2, got {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(name, "contains NaN or inf")
    return a


def _arcs(polyline: FloatArray) -> FloatArray:
    step = np.hypot(*np.diff(polyline, axis=0).T)
    return np.concatenate(([0.0], np.cumsum(step)))


#: The result of :func:`project_polyline` (points, arcs, segments, taus, distances).
PolylineProjection = Projection


def mean_distance(polyline: ArrayLike, points: ArrayLike) -> float:
    """Mean Euclidean distance [m] from ``points`` to the polyline (the oracle's criterion).

    Computed by GEOS (shapely), in C; :func:`project_polyline` gives the same distances.
    """
    line = _polyline("polyline", polyline)
    q = as_points("points", points)
    return float(np.mean(shapely.distance(shapely.linestrings(line), shapely.points(q))))


def _point_at(line: FloatArray, arcs: FloatArray, s: FloatArray) -> FloatArray:
    s = np.clip(s, 0.0, arcs[-1])
    return np.column_stack([np.interp(s, arcs, line[:, 0]), np.interp(s, arcs, line[:, 1])])


def resample_polyline(
    polyline: ArrayLike, spacing: float = 1.0, *, start: float = 0.0, stop: float | None = None
) -> FloatArray:
    """Points every ``spacing`` metres of arc length from ``start`` to ``stop`` (both included).

    The last point is the one at ``stop`` (default: the end), so the spacing of the last step is
    at most ``spacing``.

    Examples
    --------
    >>> resample_polyline([[0, 0], [2.5, 0]], 1.0)[:, 0].tolist()
    [0.0, 1.0, 2.0, 2.5]
    """
    line = _polyline("polyline", polyline)
    spacing = check_positive("spacing", spacing)
    arcs = _arcs(line)
    s0 = float(np.clip(start, 0.0, arcs[-1]))
    s1 = float(arcs[-1]) if stop is None else float(np.clip(stop, s0, arcs[-1]))
    s = np.arange(s0, s1, spacing)
    s = np.append(s, s1) if s.size == 0 or s1 - s[-1] > 1e-9 else s
    if s.size == 1:
        s = np.array([s0, s1])
    return _point_at(line, arcs, s)


def _cut(line: FloatArray, arcs: FloatArray, s0: float, s1: float) -> FloatArray:
    """The part of a polyline between arc lengths ``s0 < s1`` (vertices inside kept).

    Vertices within 1e-9 m of arc of either end are left out, so no point is doubled.
    """
    inside = (arcs > s0 + 1e-9) & (arcs < s1 - 1e-9)
    head = _point_at(line, arcs, np.array([s0]))
    tail = _point_at(line, arcs, np.array([s1]))
    return np.concatenate([head, line[inside], tail])


def _join(parts: Sequence[FloatArray]) -> FloatArray:
    out = [parts[0]]
    for p in parts[1:]:
        if np.hypot(*(p[0] - out[-1][-1])) < _JOIN_DISTANCE:
            p = p[1:]
        if len(p):
            out.append(p)
    return np.concatenate(out)


def _wrap(angle: FloatArray | float) -> Any:
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


# --------------------------------------------------------------------------------------------
# Lane index (built once per LaneGraph, cached)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _LaneIndex:
    ids: list[str]
    lines: list[FloatArray]
    arcs: list[FloatArray]
    seg_start: FloatArray  # (S, 2) all segments of all lanes
    seg_vec: FloatArray  # (S, 2)
    seg_lane: NDArray[np.int64]  # (S,)
    offsets: NDArray[np.int64]  # (L+1,) segment offsets
    successors: list[list[int]]
    predecessors: list[list[int]]
    changes: list[list[int]]  # lanes one permitted lane change away
    lo: FloatArray  # (L, 2) bounding boxes
    hi: FloatArray


_CACHE: weakref.WeakKeyDictionary[Any, _LaneIndex] = weakref.WeakKeyDictionary()


def _index(lanes: LaneGraph) -> _LaneIndex:
    try:
        return _CACHE[lanes]
    except (KeyError, TypeError):
        pass
    ids = [str(i) for i in lanes.centerlines]
    if not ids:
        raise InputError("lanes", "the lane graph has no lanes")
    pos = {lane: j for j, lane in enumerate(ids)}
    lines = []
    for lane in lanes.centerlines:
        line = np.asarray(lanes.centerlines[lane], dtype=float)
        if line.ndim != 2 or line.shape[1] != 2 or line.shape[0] < 2:
            raise InputError("lanes", f"centerline {lane!r} must be (n >= 2, 2), got {line.shape}")
        lines.append(line)
    succ: list[list[int]] = [[] for _ in ids]
    pred: list[list[int]] = [[] for _ in ids]
    for a, bs in lanes.successors.items():
        if str(a) not in pos:
            continue
        for b in bs:
            if str(b) in pos and pos[str(b)] not in succ[pos[str(a)]]:
                succ[pos[str(a)]].append(pos[str(b)])
                pred[pos[str(b)]].append(pos[str(a)])
    changes: list[list[int]] = [[] for _ in ids]
    for a, bs in lanes.lane_changes.items():
        if str(a) not in pos:
            continue
        for b in bs:
            j = pos.get(str(b))
            if j is not None and j != pos[str(a)] and j not in changes[pos[str(a)]]:
                changes[pos[str(a)]].append(j)
    counts = np.array([len(line) - 1 for line in lines], dtype=np.int64)
    offsets = np.concatenate(([0], np.cumsum(counts)))
    index = _LaneIndex(
        ids=ids,
        lines=lines,
        arcs=[_arcs(line) for line in lines],
        seg_start=np.concatenate([line[:-1] for line in lines]),
        seg_vec=np.concatenate([np.diff(line, axis=0) for line in lines]),
        seg_lane=np.repeat(np.arange(len(ids)), counts),
        offsets=offsets,
        successors=succ,
        predecessors=pred,
        changes=changes,
        lo=np.array([line.min(axis=0) for line in lines]),
        hi=np.array([line.max(axis=0) for line in lines]),
    )
    try:
        _CACHE[lanes] = index
    except TypeError:  # an object that cannot be weakly referenced: no caching
        pass
    return index


def lanes_near(lanes: LaneGraph, position: ArrayLike, radius: float) -> list[str]:
    """Ids of the lanes whose bounding box comes within ``radius`` metres of ``position``."""
    idx = _index(lanes)
    p = np.asarray(position, dtype=float).reshape(2)
    gap = np.maximum(np.maximum(idx.lo - p, p - idx.hi), 0.0)
    near = np.hypot(gap[:, 0], gap[:, 1]) <= radius
    return [idx.ids[j] for j in np.flatnonzero(near)]


# --------------------------------------------------------------------------------------------
# Candidates
# --------------------------------------------------------------------------------------------


def goal_length(
    speed: float,
    acceleration: float = 0.0,
    *,
    horizon: float = 6.0,
    extension: float = 10.0,
    minimum: float = 30.0,
) -> float:
    """Length [m] a goal path must reach ahead of the actor: ``max(minimum, T·v_peak + d)``.

    ``v_peak = v + 2·max(a, 0)`` is the speed after the 2 s of held acceleration of the
    evaluation's speed profile; ``T`` is the horizon [s] and ``d`` the extension distance [m].

    Examples
    --------
    >>> goal_length(10.0)
    70.0
    >>> goal_length(1.0)
    30.0
    """
    speed = check_number("speed", speed)
    acceleration = check_number("acceleration", acceleration)
    v_peak = max(speed, 0.0) + 2.0 * max(acceleration, 0.0)
    return float(max(minimum, horizon * v_peak + extension))


def _start_lanes(
    idx: _LaneIndex, p: FloatArray, heading: float, max_distance: float, max_heading: float
) -> list[tuple[int, float, float]]:
    """(lane, arc of the projection, distance) of the lanes passing both gates, nearest first."""
    vv = np.einsum("ij,ij->i", idx.seg_vec, idx.seg_vec)
    tau, d2 = project_segments(p, idx.seg_start, idx.seg_vec)
    # Zero-length segments have no tangent: they never decide a start lane.
    d = np.where(vv > 0, np.sqrt(d2), np.inf)
    # Per lane the smallest distance, then the first segment reaching it in the few lanes that
    # pass the distance gate.
    lane_min = np.minimum.reduceat(d, idx.offsets[:-1])
    out = []
    for lane in np.flatnonzero(lane_min <= max_distance).tolist():
        lo, hi = int(idx.offsets[lane]), int(idx.offsets[lane + 1])
        local = int(np.argmin(d[lo:hi]))
        k, nseg = lo + local, hi - lo
        at_end = local == nseg - 1 and tau[k] >= 1.0
        at_start = local == 0 and tau[k] <= 0.0
        if at_end and idx.successors[lane]:
            continue
        tangent = math.atan2(idx.seg_vec[k, 1], idx.seg_vec[k, 0])
        if abs(float(_wrap(heading - tangent))) > max_heading:
            continue
        arc = float(idx.arcs[lane][local] + tau[k] * math.sqrt(vv[k]))
        out.append((lane, arc, float(d[k]), at_start))
    accepted = {lane for lane, *_ in out}
    kept = [
        (lane, arc, dist)
        for lane, arc, dist, at_start in out
        if not (at_start and any(q in accepted for q in idx.predecessors[lane]))
    ]
    kept.sort(key=lambda x: (x[2], x[0]))
    return kept


def _behind(idx: _LaneIndex, lane: int, arc: float, back: float) -> list[FloatArray]:
    """Polyline parts covering ``back`` metres behind arc ``arc`` of ``lane`` (oldest first)."""
    parts: list[FloatArray] = []
    line, arcs = idx.lines[lane], idx.arcs[lane]
    if arc >= back:
        return [_cut(line, arcs, arc - back, arc)]
    parts.append(_cut(line, arcs, 0.0, arc) if arc > 0 else line[:1])
    need = back - arc
    visited = {lane}
    current = lane
    while need > 1e-9:
        preds = [q for q in idx.predecessors[current] if q not in visited]
        if not preds:
            # Straight back along the first segment of what we have.
            first = parts[0]
            direction = first[1] - first[0] if len(first) > 1 else line[1] - line[0]
            norm = math.hypot(*direction)
            if norm == 0:
                break
            parts.insert(0, (first[0] - direction / norm * need)[None, :])
            break
        current = preds[0]
        visited.add(current)
        pl, pa = idx.lines[current], idx.arcs[current]
        if pa[-1] >= need:
            parts.insert(0, _cut(pl, pa, pa[-1] - need, pa[-1]))
            need = 0.0
        else:
            parts.insert(0, pl)
            need -= float(pa[-1])
    return parts


def _sequences(
    idx: _LaneIndex, lane: int, arc: float, min_length: float, limit: int
) -> list[tuple[int, ...]]:
    """Lane sequences from ``lane`` (first) reaching ``min_length`` past arc ``arc``, depth first.

    At most ``limit``; a sequence stops at a dead end, and never holds a lane twice.
    """
    out: list[tuple[int, ...]] = []
    # The stack holds (lane sequence after the start lane, length ahead).
    stack: list[tuple[tuple[int, ...], float]] = [((), float(idx.arcs[lane][-1]) - arc)]
    while stack and len(out) < limit:
        seq, ahead = stack.pop()
        last = seq[-1] if seq else lane
        nxt = [q for q in idx.successors[last] if q != lane and q not in seq]
        if ahead >= min_length or not nxt:
            out.append((lane, *seq))
            continue
        for q in reversed(nxt):
            stack.append(((*seq, q), ahead + float(idx.arcs[q][-1])))
    return out


def _path(idx: _LaneIndex, seq: tuple[int, ...], arc: float, back: float) -> FloatArray:
    """The polyline of a lane sequence from ``back`` metres behind arc ``arc`` of its first."""
    lane = seq[0]
    line, arcs = idx.lines[lane], idx.arcs[lane]
    ahead0 = _cut(line, arcs, arc, float(arcs[-1])) if arc < arcs[-1] else line[-1:]
    return _join([*_behind(idx, lane, arc, back), ahead0, *(idx.lines[q] for q in seq[1:])])


def _blend(
    first: FloatArray, target: FloatArray, position: FloatArray, length: float, back: float
) -> FloatArray:
    """``first`` up to the projection of ``position``, then into ``target`` over ``length`` m.

    The way u ∈ [0, 1] along ``first`` is sampled every metre; each sample moves toward its
    projection on ``target`` by w(u) = 3u² − 2u³ (projections kept in order along ``target``),
    and ``target`` goes on from the last one. Where the blend bends toward the actor, its
    projection on the path moves ahead: the head is then cut so the path still starts ``back``
    metres behind it.
    """
    arcs = _arcs(first)
    s0 = float(project_polyline(first, position).arcs[0])
    length = min(length, float(arcs[-1]) - s0)
    steps = max(2, math.ceil(length) + 1)
    s = s0 + np.linspace(0.0, length, steps)
    on_first = _point_at(first, arcs, s)
    t_arcs = _arcs(target)
    onto = np.maximum.accumulate(project_polyline(target, on_first).arcs)
    u = np.linspace(0.0, 1.0, steps)
    w = (3.0 - 2.0 * u) * u * u
    mixed = (1.0 - w)[:, None] * on_first + w[:, None] * _point_at(target, t_arcs, onto)
    head = _cut(first, arcs, 0.0, s0) if s0 > 1e-9 else first[:1]
    end = float(t_arcs[-1])
    tail = _cut(target, t_arcs, float(onto[-1]), end) if onto[-1] < end else target[-1:]
    path = _join([head, mixed, tail])
    at = float(project_polyline(path, position).arcs[0])
    if at > back + 1e-9:
        total = _arcs(path)
        path = _cut(path, total, at - back, float(total[-1]))
    return path


def _lane_changes(
    idx: _LaneIndex,
    p: FloatArray,
    heading: float,
    starts: list[tuple[int, float, float]],
    *,
    min_length: float,
    max_heading: float,
    back_distance: float,
    change_length: float,
    limit: int,
) -> list[FloatArray]:
    """The lane-change candidates (rules in the module docstring, point 4)."""
    if limit <= 0 or not starts or not any(idx.changes):
        return []
    lane, arc, _ = starts[0]
    first_seq = _sequences(idx, lane, arc, min_length, 1)[0]
    first = _path(idx, first_seq, arc, back_distance)
    start_lanes = {q for q, _, _ in starts}
    # The lanes of the first path on which the change can begin: the start lane and those
    # starting within the change length ahead of the actor.
    near: list[int] = []
    ahead = -arc
    for q in first_seq:
        if ahead > change_length:
            break
        near.append(q)
        ahead += float(idx.arcs[q][-1])
    targets = [t for q in near for t in idx.changes[q] if t not in start_lanes]
    out: list[FloatArray] = []
    for t in dict.fromkeys(targets):
        lo, hi = int(idx.offsets[t]), int(idx.offsets[t + 1])
        vec = idx.seg_vec[lo:hi]
        vv = np.einsum("ij,ij->i", vec, vec)
        tau, d2 = project_segments(p, idx.seg_start[lo:hi], vec)
        local = int(np.argmin(np.where(vv > 0, d2, np.inf)))
        tangent = math.atan2(vec[local, 1], vec[local, 0])
        if abs(float(_wrap(heading - tangent))) > max_heading:
            continue  # a neighbour the other way, or across the actor's path
        t_arc = float(idx.arcs[t][local] + tau[local] * math.sqrt(vv[local]))
        for seq in _sequences(idx, t, t_arc, min_length, limit - len(out)):
            target = _path(idx, seq, t_arc, back_distance)
            out.append(_blend(first, target, p, change_length, back_distance))
        if len(out) >= limit:
            break
    return out


def candidate_goal_paths(
    lanes: LaneGraph,
    position: ArrayLike,
    heading: float,
    *,
    min_length: float,
    max_distance: float = MAX_DISTANCE,
    max_heading: float = MAX_HEADING,
    max_candidates: int = MAX_CANDIDATES,
    back_distance: float = BACK_DISTANCE,
    max_lane_changes: int = MAX_LANE_CHANGES,
    lane_change_length: float | None = None,
) -> list[FloatArray]:
    """Candidate goal paths from the lanes near the actor (rules in the module docstring).

    Parameters
    ----------
    lanes : LaneGraph
        Centerlines, successors and the lane changes the map allows.
    position : array_like, shape (2,)
        The actor's position at t = 0 [m].
    heading : float
        The actor's heading at t = 0 [rad].
    min_length : float
        Length [m] each path should reach ahead of the actor's projection (see
        :func:`goal_length`); shorter only at a dead end of the graph.
    max_distance : float
        Distance gate [m] for start lanes.
    max_heading : float
        Heading gate [rad] for start lanes (and for the neighbour of a lane change).
    max_candidates : int
        At most this many paths along the lanes (the nearest start lanes first, then depth
        first in the order of the successors).
    back_distance : float
        The path starts this far behind the actor's projection [m].
    max_lane_changes : int
        At most this many lane-change paths besides (0: none).
    lane_change_length : float, optional
        Length [m] of a lane change; default ``max(10, min_length / 2)``.

    Returns
    -------
    list of ndarray, shape (n, 2)
        The candidate paths, the lane changes last; empty when no lane passes the gates (the
        actor is off the map).

    Examples
    --------
    >>> from compare.scenario import LaneGraph
    >>> g = LaneGraph({"a": np.array([[0.0, 0], [50, 0]]), "b": np.array([[50.0, 0], [100, 0]])},
    ...               {"a": ["b"]})
    >>> [p[[0, -1]].tolist() for p in candidate_goal_paths(g, [10, 1], 0.0, min_length=60)]
    [[[5.0, 0.0], [100.0, 0.0]]]
    """
    p = np.asarray(position, dtype=float).reshape(-1)
    if p.shape != (2,) or not np.isfinite(p).all():
        raise InputError("position", f"must be a finite (2,) point, got {position!r}")
    heading = check_number("heading", heading)
    min_length, max_distance, max_heading, back_distance = (
        check_number(name, v, low=0.0)
        for name, v in (
            ("min_length", min_length),
            ("max_distance", max_distance),
            ("max_heading", max_heading),
            ("back_distance", back_distance),
        )
    )
    max_candidates = check_integer("max_candidates", max_candidates, low=1)
    max_lane_changes = check_integer("max_lane_changes", max_lane_changes, low=0)
    if lane_change_length is None:
        change = max(LANE_CHANGE_MIN_LENGTH, LANE_CHANGE_SHARE * min_length)
    else:
        change = check_positive("lane_change_length", lane_change_length)
    idx = _index(lanes)
    out: list[FloatArray] = []
    starts = _start_lanes(idx, p, heading, max_distance, max_heading)
    for lane, arc, _ in starts:
        for seq in _sequences(idx, lane, arc, min_length, max_candidates - len(out)):
            out.append(_path(idx, seq, arc, back_distance))
        if len(out) >= max_candidates:
            break
    out += _lane_changes(
        idx,
        p,
        heading,
        starts,
        min_length=min_length,
        max_heading=max_heading,
        back_distance=back_distance,
        change_length=change,
        limit=max_lane_changes,
    )
    return out


# --------------------------------------------------------------------------------------------
# Choices
# --------------------------------------------------------------------------------------------


def choose_oracle(
    candidates: Sequence[ArrayLike],
    future: ArrayLike,
    *,
    max_mean_distance: float = ORACLE_MAX_DISTANCE,
) -> int:
    """The paper's oracle: the candidate with the smallest mean distance to the ground truth.

    Parameters
    ----------
    candidates : sequence of array_like, shape (n, 2)
        Candidate goal paths.
    future : array_like, shape (F, 2)
        Ground-truth positions [m].
    max_mean_distance : float
        Only candidates within this mean distance [m] count (the paper's 100 m).

    Returns
    -------
    int
        Index of the chosen candidate (the first on ties).

    Raises
    ------
    InputError
        When there is no candidate, or none within ``max_mean_distance``.
    """
    gt = as_points("future", future)
    if len(candidates) == 0:
        raise InputError("candidates", "is empty; the oracle needs at least one candidate")
    dist = np.array(
        [mean_distance(_polyline(f"candidates[{i}]", c), gt) for i, c in enumerate(candidates)]
    )
    best = int(np.argmin(dist))
    if not dist[best] <= max_mean_distance:
        raise InputError(
            "candidates",
            f"no candidate within {max_mean_distance} m mean distance of the ground truth "
            f"(closest: {dist[best]:.1f} m over {len(candidates)} candidates)",
        )
    return best


def choose_compatible(
    candidates: Sequence[ArrayLike],
    trajectory: GaussianTrajectory,
    shape: ActorShape | None = None,
    params: StitchParams | None = None,
) -> int:
    """The candidate most compatible with the short-term trajectory (no ground truth needed).

    Ranks by the breakaway ``T = breakaway(S, alpha)`` of the contract's compatibility scores
    ``S = compatibility_scores(trajectory, goal, shape=shape, projection=params.projection)``,
    then by the mean score; the first candidate wins remaining ties.

    Parameters
    ----------
    candidates : sequence of array_like, shape (n, 2)
        Candidate goal paths.
    trajectory : GaussianTrajectory
        The short-term trajectory (one mode).
    shape : ActorShape, optional
        The actor's footprint (none: the point μ_t).
    params : StitchParams, optional
        Gives ``alpha`` and ``projection`` (default: the paper's).

    Returns
    -------
    int
        Index of the chosen candidate.
    """
    if len(candidates) == 0:
        raise InputError("candidates", "is empty; need at least one candidate")
    params = StitchParams() if params is None else params
    best, best_key = 0, (-1, -math.inf)
    for i, c in enumerate(candidates):
        goal = GoalPath(_polyline(f"candidates[{i}]", c))
        scores = np.asarray(
            compatibility_scores(trajectory, goal, shape=shape, projection=params.projection)
        )
        key = (int(breakaway(scores, params.alpha)), float(scores.mean()))
        if key > best_key:
            best, best_key = i, key
    return best


def dtw_distance(a: ArrayLike, b: ArrayLike, *, open_end: bool = False) -> float:
    """Dynamic time warping distance between two point sequences.

    ``D(i, j) = ‖a_i − b_j‖ + min(D(i−1, j), D(i, j−1), D(i−1, j−1))`` with ``D(0, 0) = ‖a_0 −
    b_0‖``; the result is ``D(n−1, m−1)``, or with ``open_end`` ``min_j D(n−1, j)`` (all of ``a``
    matched to a prefix of ``b``). O(n·m) work: compiled with numba when it is installed, else
    by anti-diagonals in n + m numpy steps (:mod:`compare.dtw`; both give the same floats).

    Parameters
    ----------
    a : array_like, shape (n, 2)
    b : array_like, shape (m, 2)
    open_end : bool
        Let ``a`` end anywhere along ``b``.

    Examples
    --------
    >>> dtw_distance([[0, 0], [1, 0]], [[0, 1], [0, 1], [1, 1]])
    3.0
    """
    x = as_points("a", a)
    y = as_points("b", b)
    if len(x) == 0 or len(y) == 0:
        raise InputError("a" if len(x) == 0 else "b", "must have at least one point")
    return float(dtw_batch(x[None], y, open_end)[0])


def choose_mode(
    modes: Modes | ArrayLike,
    goal: GoalPath | ArrayLike,
    *,
    start: ArrayLike | None = None,
    spacing: float = 1.0,
) -> int:
    """The mode closest to the goal path by dynamic time warping (the paper's choice).

    The goal path is resampled every ``spacing`` metres from the projection of ``start``
    (default: the mean of the modes' first waypoints) to its end, and each mode's means are
    compared with it by open-end DTW (:func:`dtw_distance`, all modes in one call): the whole
    mode against the part of the goal it covers, so a mode that stops early is not penalised for
    the path beyond it.

    Parameters
    ----------
    modes : Modes or array_like, shape (M, H, 2)
        The modes (their means).
    goal : GoalPath or array_like, shape (n, 2)
        The goal path.
    start : array_like, shape (2,), optional
        Where the comparison starts along the goal (typically the actor's position).
    spacing : float
        Resampling distance [m] of the goal path.

    Returns
    -------
    int
        Index of the closest mode (the first on ties).
    """
    means = np.asarray(modes.means if isinstance(modes, Modes) else modes, dtype=float)
    if means.ndim != 3 or means.shape[2] != 2 or means.shape[0] < 1 or means.shape[1] < 1:
        raise InputError("modes", f"means must have shape (M, H, 2), got {means.shape}")
    if not np.isfinite(means).all():
        raise InputError("modes", "means must be finite")
    line = _polyline("goal", goal.points if isinstance(goal, GoalPath) else goal)
    s = means[:, 0].mean(axis=0) if start is None else as_points("start", start)[0]
    s0 = float(project_polyline(line, s).arcs[0])
    ref = resample_polyline(line, spacing, start=s0)
    return int(np.argmin(dtw_batch(means, ref, open_end=True)))


def assign_goals(
    scenario: Scenario,
    choice: Literal["oracle", "compatibility"] = "oracle",
    *,
    recompute: bool = False,
    min_length: float | None = None,
    shape: ActorShape | None = None,
    params: StitchParams | None = None,
    **gates: Any,
) -> Scenario:
    """The scenario with candidates, ``goal_index`` and ``goal_choice`` set.

    Parameters
    ----------
    scenario : Scenario
        Candidates are computed from its lanes when it has none (or with ``recompute``).
    choice : {"oracle", "compatibility"}
        ``"oracle"``: :func:`choose_oracle` on the ground truth (the paper's).
        ``"compatibility"``: :func:`choose_compatible` with the most probable mode of
        ``scenario.modes`` (required) and the actor's footprint.
    recompute : bool
        Recompute the candidates even if the scenario has some.
    min_length : float, optional
        Passed to :func:`candidate_goal_paths`; default :func:`goal_length` of the current speed
        and acceleration.
    shape, params
        For the compatibility choice (default: the actor's ``ActorShape``, ``StitchParams()``).
    **gates
        ``max_distance``, ``max_heading``, ``max_candidates``, ``back_distance``.

    Raises
    ------
    InputError
        No candidate (off the map), none within 100 m for the oracle, no modes for the
        compatibility choice, or an unknown ``choice``.
    """
    if choice not in ("oracle", "compatibility"):
        raise InputError("choice", f"unknown {choice!r}; valid: 'oracle', 'compatibility'")
    h = scenario.history
    candidates = list(scenario.candidates)
    if recompute or not candidates:
        length = (
            goal_length(float(h.speed[-1]), float(h.acceleration[-1]))
            if min_length is None
            else min_length
        )
        candidates = candidate_goal_paths(
            scenario.lanes, h.xy[-1], float(h.heading[-1]), min_length=length, **gates
        )
    if not candidates:
        raise InputError("scenario", f"{scenario.key}: no candidate goal path (off the map)")
    if choice == "oracle":
        index = choose_oracle(candidates, scenario.future)
    else:
        if scenario.modes is None:
            raise InputError(
                "scenario", f"{scenario.key}: the compatibility choice needs modes; run a predictor"
            )
        mode = int(np.argmax(scenario.modes.probabilities))
        index = choose_compatible(
            candidates,
            scenario.modes.trajectory(mode),
            ActorShape(h.length, h.width) if shape is None else shape,
            params,
        )
    return scenario.replace(candidates=candidates, goal_index=index, goal_choice=choice)
