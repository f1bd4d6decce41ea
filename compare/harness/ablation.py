"""The ablation: one scenario run over each cell of the grids, one row of ``ABLATION_SCHEMA`` each.

The grids themselves (:class:`~compare.harness.config.AblationGrid`) and which method runs on
each (:meth:`~compare.harness.config.RunConfig.ablation_plan`) are settings; here they are
run. Cells are not timed.

With an :class:`~compare.harness.config.AblationGrid`, every scenario (or the first
``ablation_limit``) is also run for each (λ0, α) of the grid with the paper's method (the
paper's Figure 3b), and for each (w_smooth, turn radius) with a joint back-end.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from compare.harness.config import RunConfig, method_options
from compare.harness.store import ERROR, OK_STATUSES
from compare.harness.timing import message, scenario_cte
from compare.methods import Method, Prepared
from compare.scenario import Scenario
from us_core import StitchParams

__all__ = ["ablation_rows"]

_Cell = tuple[dict[str, Any], dict[str, Any], StitchParams]


def _ablation_cells(
    cfg: RunConfig, plan: Mapping[str, Mapping[str, Any]]
) -> list[tuple[str, str, list[_Cell]]]:
    """(grid, method, cells) of the plan; a cell is (its columns, method options, params)."""
    jobs: list[tuple[str, str, list[_Cell]]] = []
    cells: list[_Cell]
    if "lambda0_alpha" in plan:
        p = plan["lambda0_alpha"]
        cells = [
            (
                {"lambda0": lam, "alpha": a, "smoothness": None, "turn_radius": None},
                {},
                dataclasses.replace(cfg.params, lambda0=lam, alpha=a),
            )
            for lam in p["lambda0"]
            for a in p["alpha"]
        ]
        jobs.append(("lambda0_alpha", str(p["method"]), cells))
    if "smoothness_turn_radius" in plan:
        p = plan["smoothness_turn_radius"]
        base = {"lambda0": cfg.params.lambda0, "alpha": cfg.params.alpha}
        cells = [
            (
                {**base, "smoothness": w, "turn_radius": r},
                {"smoothness": w, "turn_radius": r},
                cfg.params,
            )
            for w in p["smoothness"]
            for r in p["turn_radius"]
        ]
        jobs.append(("smoothness_turn_radius", str(p["method"]), cells))
    return jobs


def _grid_rows(
    index: int,
    s: Scenario,
    cfg: RunConfig,
    grid: str,
    name: str,
    method: Method | None,
    cells: list[_Cell],
) -> list[dict[str, Any]]:
    """The rows of one grid's cells, run with ``method`` (None: not available here)."""
    out: list[dict[str, Any]] = []
    head = {"index": index, "key": s.key, "maneuver": s.maneuver, "grid": grid}
    base: Prepared | None = None
    prep_error = f"method {name!r} is not available here" if method is None else ""
    if method is not None:
        try:
            base = method.prepare(s, params=cfg.params, **method_options(method, cfg))
        except Exception as e:
            prep_error = message(e)
    for values, options, params in cells:
        row = {**head, "method": name, **values, "error": prep_error}
        if method is None or base is None:
            row.update(status=ERROR, success=False)
            out.append(row)
            continue
        state = dataclasses.replace(base, params=params, options={**base.options, **options})
        try:
            res = method.run(state)
            row.update(
                status=str(res.status),
                success=str(res.status) in OK_STATUSES and method.audit(state, res).ok,
                cte=scenario_cte(s, res.trajectory, cfg),
                objective=float(res.objective),
            )
        except Exception as e:
            row.update(status=ERROR, success=False, error=message(e))
        out.append(row)
    return out


def ablation_rows(
    index: int,
    s: Scenario,
    cfg: RunConfig,
    methods: Mapping[str, Method],
    plan: Mapping[str, Mapping[str, Any]],
) -> list[dict[str, Any]]:
    """The ablation rows of scenario ``s`` (position ``index``) for ``plan``; never raises.

    A cell whose method fails is a row with ``status="error"``; a failure of the harness itself
    is one such row for the scenario, with no grid.
    """
    try:
        return [
            row
            for grid, name, cells in _ablation_cells(cfg, plan)
            for row in _grid_rows(index, s, cfg, grid, name, methods.get(name), cells)
        ]
    except Exception as e:
        return [
            {
                "index": index,
                "key": s.key,
                "maneuver": s.maneuver,
                "grid": "",
                "method": "",
                "status": ERROR,
                "success": False,
                "error": message(e),
            }
        ]
