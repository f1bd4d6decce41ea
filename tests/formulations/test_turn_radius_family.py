"""The turn radius on every back-end (issue 9 §2) on a seeded family of hard scenes.

The family is :func:`benchmarks.scenes.turn_family` (the benchmark's scenes too): 200 scenes,
40 of each kind (U-turns and tight turns cut or overshot, sparse lanes of 2–3 long segments,
stops with coincident waypoints, lanes left at the breakaway), at H = 30 waypoints (3 s: the
turn starts within the first 40 % of the travel; the benchmark also runs H = 60, which takes
too long for the suite on this machine), smoothness 1 with the anchor. Each scene is solved
once by each of ``osqp``, ``banded`` and ``cvxpy`` (the convex mode of
:mod:`formulations.turn_convex`) and ``casadi`` (the IPOPT NLP), with R cycling through 5, 8
and 12 m (67/67/66 scenes); ``cvxpy``
(the convex mode through cvxpy, about 4× the CPU time of ``osqp``'s) on every second scene (100,
20 of each kind, R cycling the same way), to keep the file near 90 s here. Every result is
checked: 100 % carry either a solution that passes the contract's check or a non-solution
status, ≥ 98 % pass with a solution status, J never rises along the loop, and the convex J is
compared with the NLP's where both pass, and ``banded``'s with ``osqp``'s (the same steps after
the same R-free optimum).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks.scenes import TURN_KINDS, Scene, make_scene, turn_family, turn_scene
from formulations import JointResult, Status, reassign, registry, solve_joint, turn_convex, turning
from formulations.problem import JointProblem, prepare
from tests.tolerances import TOL
from us_core import InputError

H = 30
COUNT = 200
RADII = (5.0, 8.0, 12.0)
BACKENDS = ("osqp", "banded", "cvxpy", "casadi")


@functools.cache
def family() -> tuple[tuple[Scene, float], ...]:
    """The family's scenes, each with its R."""
    return tuple((sc, RADII[i % 3]) for i, sc in enumerate(turn_family(COUNT, horizon=H)))


def scenes(backend: str) -> tuple[int, ...]:
    """The indices of the family's scenes a back-end solves here (see the module docstring)."""
    return tuple(range(0, COUNT, 2 if backend == "cvxpy" else 1))


@functools.cache
def results(backend: str) -> tuple[JointResult, ...]:
    cases = family()
    return tuple(
        solve_joint(
            sc.trajectory,
            sc.goal,
            smoothness=1.0,
            anchor=sc.anchor,
            backend=backend,
            turn_radius=radius,
        )
        for sc, radius in (cases[i] for i in scenes(backend))
    )


def _passes(r: JointResult) -> bool:
    """A solution status whose own arrays pass every check (turn radius within 1 %)."""
    return r.status.has_solution and not r.residuals().violations()


def test_the_family_is_hard() -> None:
    kinds = [sc.kind for sc, _ in family()]
    assert len(kinds) == COUNT and {k: kinds.count(k) for k in TURN_KINDS} == dict.fromkeys(
        TURN_KINDS, COUNT // len(TURN_KINDS)
    )
    # The R-free optimum breaks the radius on most scenes: the constraint is active there.
    active = [bool(r.extras["turn_active"]) for r in results("osqp")]
    assert sum(active) >= 0.8 * COUNT
    stops = [sc for sc, _ in family() if sc.kind == "stop"]
    assert all((np.diff(sc.trajectory.means, axis=0) == 0).all(axis=1).any() for sc in stops)


@pytest.mark.parametrize("backend", BACKENDS)
def test_every_result_passes_or_says_it_has_none(backend: str) -> None:
    res = results(backend)
    honest = [_passes(r) or not r.status.has_solution for r in res]
    assert all(honest), [i for i, ok in enumerate(honest) if not ok]
    solved = [_passes(r) for r in res]
    assert sum(solved) >= TOL["family_pass_share"] * len(res)
    radii = [family()[i][1] for i in scenes(backend)]
    for r, radius in zip(res, radii, strict=True):
        if r.status.has_solution:
            assert r.residuals().max_curvature * radius <= 1.0 + TOL["curvature_rel"]
        else:
            assert np.isnan(r.path).all()


@pytest.mark.parametrize("backend", BACKENDS)
def test_j_never_rises_along_the_loop(backend: str) -> None:
    for r in results(backend):
        assert r.status.has_solution and len(r.history) >= 1
        h = np.array(r.history)
        assert (np.diff(h) <= TOL["monotone_rel"] * np.maximum(1.0, np.abs(h[:-1]))).all()
        assert r.objective == pytest.approx(h[-1], rel=TOL["closed_form"])


@pytest.mark.parametrize("backend", ["osqp", "banded", "cvxpy"])
def test_the_convex_mode_is_near_the_nlp(backend: str) -> None:
    nlp = results("casadi")
    pairs = [
        (c.objective, nlp[i].objective)
        for c, i in zip(results(backend), scenes(backend), strict=True)
        if _passes(c) and _passes(nlp[i])
    ]
    assert len(pairs) >= TOL["family_pass_share"] * len(scenes(backend))
    gap = np.array([(c - n) / max(1.0, abs(n)) for c, n in pairs])
    assert np.median(np.abs(gap)) <= TOL["family_gap_median_rel"]
    assert (np.abs(gap) <= TOL["family_gap_rel"]).mean() >= TOL["family_gap_share"]


@pytest.mark.parametrize("backend", ["osqp", "banded"])
def test_the_convex_mode_converges_without_a_collapsed_trust_region(backend: str) -> None:
    # OPTIMAL_INACCURATE is the trust region falling under 0.1 mm; the model's stationarity
    # (formulations.turn_convex.scp) ends those runs now: measured 200 of 200 OPTIMAL here.
    statuses = [r.status for r in results(backend)]
    assert Status.OPTIMAL_INACCURATE not in statuses
    assert statuses.count(Status.OPTIMAL) >= TOL["family_pass_share"] * len(statuses)


def test_both_convex_modes_take_the_same_steps() -> None:
    # The same linearisation with the steps solved by Clarabel directly or through cvxpy.
    osqp = results("osqp")
    same = [
        abs(osqp[i].objective - b.objective) <= 1e-3 * max(1.0, abs(b.objective))
        for b, i in zip(results("cvxpy"), scenes("cvxpy"), strict=True)
    ]
    assert sum(same) >= 0.9 * len(same)


def _same_j(a: JointResult, b: JointResult) -> bool:
    return abs(b.objective - a.objective) <= TOL["convex_same_rel"] * max(1.0, abs(a.objective))


def test_banded_takes_osqps_steps() -> None:
    # The same R-free optimum (each back-end's exact loop: J to 1e-9), then the same convex
    # steps: the same J but where the start's rounding sends the (nonconvex) steps to another
    # local optimum (measured at H = 30: 1 run of 200, scene 192, 13 % above osqp's, where
    # cvxpy and the NLP end at banded's J too).
    osqp, banded = results("osqp"), results("banded")
    free = [
        abs(b.extras["qp_objective"] - a.extras["qp_objective"])
        <= TOL["exact_loop_rel"] * max(1.0, abs(a.extras["qp_objective"]))
        for a, b in zip(osqp, banded, strict=True)
    ]
    assert all(free), [i for i, ok in enumerate(free) if not ok]
    same = [_same_j(a, b) for a, b in zip(osqp, banded, strict=True)]
    assert sum(same) >= TOL["convex_same_share"] * len(same), [
        i for i, s in enumerate(same) if not s
    ]
    assert all(r.backend == "banded" and r.extras["turn_mode"] == "convex" for r in banded)
    assert [r.extras["turn_active"] for r in banded] == [r.extras["turn_active"] for r in osqp]


def test_bandeds_numpy_loop_starts_the_same_mode() -> None:
    # The Python loop with the numpy/scipy kernel (what runs without numba) on every fifth
    # scene: every result passes, J as the compiled loop's but where the rounding of the
    # start differs (measured on all 200: 4 runs over 1e-6, 2 of them over 0.5 %).
    picked = range(0, COUNT, 5)
    compiled = results("banded")
    same = []
    for i in picked:
        sc, radius = family()[i]
        kw = {"smoothness": 1.0, "anchor": sc.anchor, "turn_radius": radius}
        r = solve_joint(sc.trajectory, sc.goal, backend="banded", kernel="numpy", **kw)
        assert _passes(r) and r.extras["kernel"] == "numpy", (i, r.message)
        same.append(_same_j(compiled[i], r))
    assert sum(same) >= TOL["convex_same_share"] * len(same)


def test_the_capability_flag_and_its_error() -> None:
    capable = {b.name for b in registry.BACKENDS.values() if b.turn_radius}
    assert capable == {"osqp", "casadi", "cvxpy", "banded"}
    assert {b.name for b in registry.BACKENDS.values() if b.nlp} == {"casadi"}
    sc = make_scene("random", 0, horizon=5, segments=5)
    with pytest.raises(InputError, match="turn_radius.*'global'.*osqp, casadi, cvxpy, banded"):
        solve_joint(sc.trajectory, sc.goal, backend="global", turn_radius=8.0)


@pytest.mark.parametrize("backend", ["osqp", "banded", "cvxpy"])
@pytest.mark.parametrize(
    ("value", "match"),
    [
        (0.0, "turn_radius.*> 0"),
        (-5.0, "turn_radius.*> 0"),
        (math.inf, "turn_radius.*finite"),
        (math.nan, "turn_radius.*finite"),
        ("8", "turn_radius.*number"),
    ],
)
def test_bad_turn_radius_on_the_convex_mode(backend: str, value: object, match: str) -> None:
    sc = make_scene("random", 0, horizon=5, segments=5)
    with pytest.raises(InputError, match=match):
        solve_joint(sc.trajectory, sc.goal, backend=backend, turn_radius=value)


def test_plugins_combine_with_a_turn_radius() -> None:
    sc = turn_scene("tight_turn", 3, horizon=H)
    kw = {"smoothness": 1.0, "anchor": sc.anchor, "turn_radius": 8.0}
    free = solve_joint(sc.trajectory, sc.goal, backend="cvxpy", **kw)
    # Keep every waypoint within 2 m of its mean along the direction of travel at t = 0:
    # a corridor the radius-constrained prefix without it leaves.
    d = sc.trajectory.means[0] - sc.anchor
    d /= np.hypot(*d)
    along = (free.prefix - sc.trajectory.means) @ d
    assert np.abs(along).max() > 2.0

    def corridor(y, g, ctx):
        return [(y - ctx.means) @ d <= 2.0, (y - ctx.means) @ d >= -2.0]

    res = solve_joint(sc.trajectory, sc.goal, backend="cvxpy", plugins=[corridor], **kw)
    assert res.status.has_solution, res.message
    r = res.residuals()
    assert not r.violations() and r.plugins <= TOL["plugin_abs"]
    assert r.max_curvature * 8.0 <= 1.0 + TOL["curvature_rel"]
    assert np.abs((res.prefix - sc.trajectory.means) @ d).max() <= 2.0 + TOL["plugin_abs"]
    assert res.objective >= free.objective * (1 - TOL["turn_order_rel"])


@pytest.mark.parametrize("backend", ["osqp", "banded", "cvxpy"])
@pytest.mark.parametrize("kind", ["u_turn", "stop"])
def test_monotone_progress_with_a_turn_radius(backend: str, kind: str) -> None:
    sc = turn_scene(kind, 1, horizon=H)
    res = solve_joint(
        sc.trajectory,
        sc.goal,
        smoothness=1.0,
        anchor=sc.anchor,
        backend=backend,
        turn_radius=8.0,
        monotone=True,
    )
    assert res.status.has_solution, res.message
    r = res.residuals()
    assert not r.violations() and r.order <= TOL["feasible_abs"]
    assert r.max_curvature * 8.0 <= 1.0 + TOL["curvature_rel"]


def test_casadi_falls_back_to_the_convex_mode_where_ipopt_finds_nothing() -> None:
    sc = turn_scene("u_turn", 2, horizon=H)
    # From the QP's (infeasible) solution: one iteration from the convex mode's start stays
    # feasible, a solution with MAX_ITERATIONS.
    kw = {"smoothness": 1.0, "anchor": sc.anchor, "turn_radius": 8.0, "backend": "casadi"}
    kw["nlp_start"] = "qp"
    res = solve_joint(sc.trajectory, sc.goal, ipopt_max_iter=1, **kw)
    assert res.status.has_solution, res.message
    assert "the convex mode instead" in res.message
    assert not res.residuals().violations()
    assert res.residuals().max_curvature * 8.0 <= 1.0 + TOL["curvature_rel"]
    off = solve_joint(sc.trajectory, sc.goal, ipopt_max_iter=1, convex_fallback=False, **kw)
    assert not off.status.has_solution and "convex mode" not in off.message


def _chain_problem(radius: float):
    sc = make_scene("random", 0, horizon=8, segments=8)
    p = prepare(sc.trajectory, sc.goal, anchor=sc.anchor, turn_radius=8.0)
    return dataclasses.replace(p, turn_radius=radius)


_PROBLEMS = {r: _chain_problem(r) for r in RADII}


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.booleans()),
        min_size=8,
        max_size=8,
    ),
    st.sampled_from(RADII),
    st.sampled_from(turn_convex.LOOKS),
)
def test_the_starts_pass_the_check(steps: list, radius: float, look: int) -> None:
    # Any chain, with coincident points (a step of zero where the flag is set): the pursuit
    # passes the check or says it failed, and the feasible start always passes.
    p = _PROBLEMS[radius]
    d = np.array([[0.0, 0.0] if stop else [x, y] for x, y, stop in steps])
    prefix = np.cumsum(d, axis=0)
    chased = turn_convex.pursue(p, prefix, look)
    if chased is not None:
        assert turn_convex.passes(p, chased)[0]
    start = turn_convex.feasible_start(p, prefix)
    chain = np.vstack((np.zeros(2), start))
    assert turning.max_curvature(chain) * radius <= 1.0 + turn_convex.ACCEPT_TOL


@settings(max_examples=200, deadline=None)
@given(st.floats(0.06, 5.0), st.floats(0.06, 5.0), st.floats(0.0, 1.0), st.sampled_from(RADII))
def test_the_allowance_is_the_checks_limit(a: float, b: float, share: float, radius: float) -> None:
    # A turn by θ = share·allowance between steps of a and b metres has κ ≤ 1/R, with equality
    # at share 1 (below 2R of mean step): the allowance is exactly the check's limit.
    theta = share * float(turn_convex.allowance(0.5 * (a + b), radius))
    chain = np.array([[-a, 0.0], [0.0, 0.0], [b * math.cos(theta), b * math.sin(theta)]])
    kappa = turning.max_curvature(chain)
    assert kappa * radius <= 1.0 + TOL["closed_form"]
    if share == 1.0 and a + b < 4.0 * radius:
        assert kappa * radius == pytest.approx(1.0, rel=TOL["closed_form"])


def test_an_accepted_step_is_never_over_the_limit() -> None:
    # scp's contract: what it returns passes the check, and it refuses a start that does not.
    sc = turn_scene("u_turn", 4, horizon=H)
    p = prepare(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, turn_radius=5.0)
    qp = solve_joint(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor)
    y = qp.prefix - p.origin
    assert not turn_convex.passes(p, y)[0]
    seg, tau = qp.segments, qp.taus
    options = {"scp_iterations": 40, "scp_tol": 1e-6}
    with pytest.raises(ValueError, match="feasible start"):
        turn_convex.scp(p, seg, y, tau, turn_convex.clarabel_step(p)(seg), options)
    start = turn_convex.start_from(p, y)
    proj = p.reassign(start + p.origin)
    out = turn_convex.scp(
        p, proj.segments, start, proj.taus, turn_convex.clarabel_step(p)(proj.segments), options
    )
    assert out.status in (Status.OPTIMAL, Status.OPTIMAL_INACCURATE, Status.MAX_ITERATIONS)
    assert out.prefix is not None and turn_convex.passes(p, out.prefix)[0]
    j0 = p.local_objective(start, p.goal_points_local(proj.segments, proj.taus))
    assert out.reported <= j0


def test_casadi_starts_its_nlp_from_the_convex_mode_or_the_qp() -> None:
    sc = turn_scene("stop", 2, horizon=H)
    kw = {"smoothness": 1.0, "anchor": sc.anchor, "turn_radius": 5.0, "backend": "casadi"}
    res = solve_joint(sc.trajectory, sc.goal, nlp_start="convex", **kw)
    assert res.status is Status.OPTIMAL, res.message
    assert not res.residuals().violations()
    default = solve_joint(sc.trajectory, sc.goal, **kw)  # the convex start is the default
    assert default.objective == res.objective and default.status is res.status
    assert all(default.extras[k] >= 0 for k in ("nlp_start_time", "nlp_build_time"))
    # The CPU split of this thread: every stage once, none negative, together within the call.
    c0 = time.thread_time()
    timed = solve_joint(sc.trajectory, sc.goal, **kw)
    total = time.thread_time() - c0
    split = [timed.extras[f"{k}_cpu"] for k in ("qp", "nlp_start", "nlp_build", "nlp", "fallback")]
    assert min(split) >= 0.0 and sum(split) <= total
    assert timed.extras["nlp_start_cpu"] > 0.0 and timed.extras["nlp_cpu"] > 0.0
    qp_start = solve_joint(sc.trajectory, sc.goal, nlp_start="qp", **kw)
    assert qp_start.status.has_solution, qp_start.message
    assert not qp_start.residuals().violations()
    with pytest.raises(InputError, match="nlp_start.*qp, convex"):
        solve_joint(sc.trajectory, sc.goal, nlp_start="warm", **kw)


def _loop_from_start(
    radius: float, rival: tuple[np.ndarray, float] | None = None
) -> tuple[JointProblem, reassign.Round]:
    """A U-turn's convex loop (scp with its step solvers) from the pursuit start, and p."""
    sc = turn_scene("u_turn", 4, horizon=H)
    p = prepare(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, turn_radius=radius)
    qp = solve_joint(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor)
    start = turn_convex.start_from(p, qp.prefix - p.origin)
    proj = p.reassign(start + p.origin)
    step_for = turn_convex.fast_step(p)  # its own (the steps' warm starts are per instance)
    options = {"scp_iterations": 60, "scp_tol": 1e-5, "scp_assignments": 300}  # no max_rounds
    steps = step_for(proj.segments)
    out = turn_convex.scp(
        p, proj.segments, start, proj.taus, steps, options, step_for=step_for, rival=rival
    )
    return p, out


def test_a_second_loop_stops_where_it_joins_the_first() -> None:
    # The same loop again with the first run's end as its rival: the same iterates, so it
    # enters that end's basin (within 2 m, J within 5 %) and stops there, before the end.
    p, first = _loop_from_start(5.0)
    assert first.status is Status.OPTIMAL and first.prefix is not None
    j_end = first.extras["scp_history"][-1]
    _, again = _loop_from_start(5.0, (first.prefix, j_end))
    assert again.status is Status.OPTIMAL and again.extras["scp_stop"] == "joins the first loop"
    assert again.prefix is not None and turn_convex.passes(p, again.prefix)[0]
    j = again.extras["scp_history"][-1]
    assert j_end <= j <= j_end + 0.05 * max(1.0, abs(j_end))
    assert np.abs(again.prefix - first.prefix).max() <= 2.0
    assert again.iterations < first.iterations


def test_a_second_loop_stops_where_it_cannot_reach_the_first() -> None:
    # A rival far below: the loop ends once its gap exceeds 100 model decreases, within the
    # limit, and refine_outcome would keep the first loop (lower J) over it.
    p, first = _loop_from_start(8.0)
    assert first.prefix is not None
    far = (first.prefix + 10.0, 1e-3 * first.extras["scp_history"][-1])
    _, cut = _loop_from_start(8.0, far)
    assert cut.status is Status.OPTIMAL_INACCURATE
    assert cut.extras["scp_stop"] == "cannot reach the first loop's J"
    assert cut.prefix is not None and turn_convex.passes(p, cut.prefix)[0]
    assert cut.extras["scp_history"][-1] > far[1]
    assert cut.iterations <= first.iterations


def test_the_kept_loop_never_stopped_on_its_rival() -> None:
    # refine_outcome keeps the least J; a loop cut short by its rival is above the rival's J.
    for r in results("osqp"):
        # (the message names the kept loop's stop where the radius was imposed)
        assert not r.extras["turn_active"] or "; convex turn radius: " in r.message
        assert "joins the first loop" not in r.message
        assert "cannot reach the first loop" not in r.message
