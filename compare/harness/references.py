"""The gaps of the approximate methods to a reference: the exact optimum and the global optimum.

Each function here adds the reference columns of :data:`~compare.harness.store.RESULT_SCHEMA`
to rows that :mod:`compare.harness.timing` made; which scenarios get a reference is decided by
the run (:func:`global_indices`).

On the ``us_alternating`` row: the per-waypoint gap ``F_t(alternating) − F_t(exact)``
(``waypoint_gaps``, from :func:`us_core.stitch` with both methods on the same prepared state),
its sum (``objective_gap``) and relative value (over max(|J_ref|, 1): a J of rounding size
makes no relative gap of solver noise), the largest distance between the two prefixes
(``prefix_distance``, [m]), how many waypoints are farther apart than
:data:`~compare.harness.store.SAME_POINT` = 1 mm (``different_waypoints``, ``differs``), and
why, per CONTRACT §2 (:func:`convergence_labels`): each such waypoint is *not converged* when
the same iteration, continued from y^M (:func:`us_core.continue_alternating`: at most 10⁵
steps, until a step is below 1e-12 m), reaches the exact y_t within 1 mm, and sits at *another
stationary point* otherwise (``waypoint_labels``, ``not_converged``, ``stationary_points``,
with the alternating method's last steps, ``last_steps``). Also the cross-track errors of the
exact solution tracked the same way (``reference_cte``), so that the report can say what the
gap costs. On ``joint_<backend>`` rows, the same against the ``global`` back-end of
:mod:`formulations` (the assignment searched by branch and bound: a certificate). It runs on
``global_limit`` scenarios spread over the set, on the first ``global_waypoints`` waypoints
(default: all 60; both the heuristic and ``global`` solve that program) over
``global_window`` candidate segments either side of the heuristic's (default None: all
segments, the only set called global):
``objective_gap`` when the optimum is proven, and ``gap_bound`` (the heuristic's J minus the
certificate's proven lower bound, an upper bound on the gap) with the certificate's candidate
set, method, nodes and whether its bound passed the check (``certificate_*``).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

import formulations
from compare.harness.config import RunConfig
from compare.harness.store import ERROR, SAME_POINT, WAYPOINT_LABELS
from compare.harness.timing import message, scenario_cte
from compare.methods import JOINT_PROGRAMS, JOINT_SMOOTHNESS, Prepared, joint_turn_radius
from compare.scenario import Scenario
from us_core import GaussianTrajectory, StitchResult, continue_alternating, stitch

__all__ = ["alternating_gap", "convergence_labels", "global_gap", "global_indices"]


def _distance(prefix: ArrayLike, reference: ArrayLike) -> dict[str, Any]:
    """How far a prefix is from the reference's: largest distance [m], and where it differs."""
    dist = np.hypot(*(np.asarray(prefix) - np.asarray(reference)).T)
    return {
        "prefix_distance": float(dist.max()),
        "different_waypoints": int(np.count_nonzero(dist > SAME_POINT)),
        "differs": bool(dist.max() > SAME_POINT),
    }


def convergence_labels(
    trajectory: GaussianTrajectory, goal: Any, alternating: StitchResult, exact: StitchResult
) -> dict[str, Any]:
    """Label each waypoint of an alternating result against the exact one (CONTRACT §2).

    ``"optimum"`` within :data:`~compare.harness.store.SAME_POINT` = 1 mm of the exact y_t;
    otherwise ``"not converged"`` when :func:`us_core.continue_alternating` from y^M (the
    contract's 10⁵ steps and 1e-12 m) ends within 1 mm of it, else ``"another stationary
    point"``. Only the differing waypoints are continued (each waypoint's iteration is its own).

    Returns
    -------
    dict
        The row's convergence columns: ``last_steps``, ``waypoint_labels``, ``not_converged``,
        ``stationary_points``, ``continuation_steps`` (the most steps a waypoint took) and
        ``continuation_capped`` (waypoints at another stationary point whose continuation
        stopped at the 10⁵ steps, still moving: the contract's rule labels them so, though a
        slower iteration might yet get there).
    """
    optimum, slow, other = WAYPOINT_LABELS
    far = np.hypot(*(alternating.prefix - exact.prefix).T) > SAME_POINT
    labels = np.full(far.shape, optimum, dtype=object)
    steps = capped = 0
    if far.any():
        idx = np.flatnonzero(far)
        sub = GaussianTrajectory(
            np.asarray(trajectory.means)[idx],
            np.asarray(trajectory.covariances)[idx],
            dt=trajectory.dt,
        )
        cont = continue_alternating(sub, goal, alternating.lambdas[idx], alternating.prefix[idx])
        reached = np.hypot(*(cont.prefix - exact.prefix[idx]).T) <= SAME_POINT
        labels[idx] = np.where(reached, slow, other)
        steps = int(cont.steps.max())
        capped = int(np.count_nonzero(~cont.stopped & ~reached))
    return {
        "last_steps": np.asarray(alternating.steps, dtype=float).tolist(),
        "waypoint_labels": labels.tolist(),
        "not_converged": int(np.count_nonzero(labels == slow)),
        "stationary_points": int(np.count_nonzero(labels == other)),
        "continuation_steps": steps,
        "continuation_capped": capped,
    }


def alternating_gap(row: dict[str, Any], state: Prepared, s: Scenario, cfg: RunConfig) -> None:
    """Gap of the alternating method to the exact per-waypoint optimum, on ``row``."""
    if state.trajectory is None:
        return
    t0 = time.perf_counter()
    kw: dict[str, Any] = {"shape": state.shape, "params": state.params}
    try:
        alt = stitch(state.trajectory, state.goal, method="alternating", **kw)
        ex = stitch(state.trajectory, state.goal, method="exact", **kw)
        labels = convergence_labels(state.trajectory, state.goal, alt, ex)
        ref_traj = state.track(np.asarray(ex.path))
        ref_cte = scenario_cte(s, ref_traj, cfg)
    except Exception as e:
        row.update(reference="us_exact", reference_status=ERROR, error=row["error"] or message(e))
        return
    gaps = np.asarray(alt.objective) - np.asarray(ex.objective)
    ref = float(np.sum(ex.objective))
    row.update(
        reference="us_exact",
        reference_status="ok",
        objective_gap=float(gaps.sum()),
        objective_gap_rel=float(gaps.sum()) / max(abs(ref), 1.0),
        waypoint_gaps=gaps.tolist(),
        **_distance(alt.prefix, ex.prefix),
        **labels,
        reference_cte=ref_cte,
        compared_cte=row["cte"],
        reference_waypoints=int(gaps.shape[0]),
        gap_bound=float(gaps.sum()),
        # The exact optimum is the closed form's least over every segment (CONTRACT §2): a
        # proven optimum over all segments, so its bound is the gap itself.
        certificate_set="all segments",
        certificate_method="closed form",
        certificate_proven=True,
        reference_time=time.perf_counter() - t0,
    )


def global_indices(n: int, limit: int) -> set[int]:
    """Indices of the scenarios the ``global`` back-end certifies.

    ``limit`` of the ``n`` scenarios, spread evenly, the first one included.
    """
    if limit <= 0 or n <= 0:
        return set()
    if limit >= n:
        return set(range(n))
    return {i * n // limit for i in range(limit)}


def global_gap(
    rows: Sequence[tuple[dict[str, Any], Prepared | None]], s: Scenario, cfg: RunConfig
) -> None:
    """Certify each joint heuristic with the ``global`` back-end, on their rows.

    Both the heuristic's back-end and ``global`` solve the program on the first
    ``cfg.global_waypoints`` waypoints (same w_smooth, anchor, λ schedule) over the candidate
    set ``cfg.global_window``; the row gets the gap between them, the certified bound (heuristic
    minus the certificate's proven lower bound), the certificate's candidate set, and the
    cross-track errors of both solutions tracked the same way. Rows with a turn radius are not
    compared (the global back-end has none); a monotone program is
    certified under monotone progress. The back-end is the method's program's
    (:data:`compare.methods.JOINT_PROGRAMS`).
    """
    solved: dict[tuple[float, bool], tuple[Any, str, list[float] | None, float, str]] = {}
    for row, state in rows:
        if state is None or state.trajectory is None or row["status"] == ERROR:
            continue
        row["reference"] = "global"
        program = JOINT_PROGRAMS.get(row["method"])
        if program is None:
            row["reference_status"] = "not compared: not a joint program of compare.methods"
            continue
        smooth = state.options.get("smoothness")
        smooth = JOINT_SMOOTHNESS if smooth is None else float(smooth)
        if joint_turn_radius(state) is not None:
            row["reference_status"] = "not compared: the global back-end has no turn radius"
            continue
        h = min(cfg.global_waypoints, state.trajectory.horizon)
        short = GaussianTrajectory(
            np.asarray(state.trajectory.means)[:h],
            np.asarray(state.trajectory.covariances)[:h],
            dt=state.trajectory.dt,
        )
        common: dict[str, Any] = {
            "shape": state.shape,
            "params": state.params,
            "smoothness": smooth,
            "anchor": state.position,
            "monotone": program.monotone,
        }
        key = (smooth, program.monotone)
        if key not in solved:
            t0 = time.perf_counter()
            try:
                res = formulations.solve_joint(
                    short,
                    state.goal,
                    backend="global",
                    window=cfg.global_window,
                    time_limit=cfg.global_time_limit,
                    **common,
                )
                status = str(getattr(res.status, "value", res.status))
                cte = None
                if res.status.has_solution and np.isfinite(np.asarray(res.path)).all():
                    cte = scenario_cte(s, state.track(np.asarray(res.path, dtype=float)), cfg)
                solved[key] = (res, status, cte, time.perf_counter() - t0, "")
            except Exception as e:
                solved[key] = (None, ERROR, None, time.perf_counter() - t0, message(e))
        res, status, ref_cte, elapsed, err = solved[key]
        row.update(reference_status=status, reference_time=elapsed, reference_waypoints=h)
        if res is None or ref_cte is None:
            row["reference_status"] = f"{ERROR}: {err}"[:500] if err else status
            continue
        try:
            heur = formulations.solve_joint(short, state.goal, backend=program.backend, **common)
        except Exception as e:
            row["reference_status"] = f"{ERROR}: heuristic on {h} waypoints: {message(e)}"[:500]
            continue
        if not heur.status.has_solution:
            row["reference_status"] = f"heuristic on {h} waypoints: {heur.status.value}"
            continue
        cert = res.certificate
        lower = cert.lower_bound if cert is not None and cert.proven else None
        gap = float(heur.objective) - float(res.objective)
        row.update(
            gap_bound=None if lower is None else float(heur.objective) - lower,
            certificate_set=None if cert is None else cert.candidate_set,
            certificate_method=None if cert is None else cert.method,
            certificate_proven=None if cert is None else bool(cert.proven),
            certificate_nodes=None if cert is None else int(cert.nodes),
            **_distance(heur.prefix, res.prefix),
            reference_cte=ref_cte,
            compared_cte=scenario_cte(s, state.track(np.asarray(heur.path, dtype=float)), cfg),
        )
        if res.status.ok:  # a certified optimum; otherwise only the bound is
            row.update(
                objective_gap=gap,
                objective_gap_rel=gap / max(abs(float(res.objective)), 1.0),
            )
