"""Bad input and missing back-ends: clear errors naming the argument, listing what is valid."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from benchmarks.scenes import make_scene
from formulations import (
    BackendUnavailableError,
    Status,
    available_backends,
    registry,
    solve_joint,
)
from us_core import ActorShape, GaussianTrajectory, GoalPath, InputError, StitchParams


@pytest.fixture(scope="module")
def sc():
    return make_scene("random", 0, horizon=10, segments=10)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"smoothness": -1.0}, "smoothness.*>= 0"),
        ({"smoothness": float("nan")}, "smoothness.*finite"),
        ({"smoothness": "1"}, "smoothness.*number"),
        ({"smoothness": 1.0000001e8}, "smoothness.*<= 100000000.0, got 100000010.0"),
        ({"smoothness": 1e8, "turn_radius": -1.0, "backend": "casadi"}, "turn_radius.*> 0"),
        ({"turn_radius": 0.0, "backend": "casadi"}, "turn_radius.*> 0"),
        ({"turn_radius": -3.0, "backend": "casadi"}, "turn_radius.*> 0"),
        (
            {"turn_radius": 5.0, "backend": "global"},
            "turn_radius.*'global' does not handle.*use one of: osqp, casadi, cvxpy, banded$",
        ),
        ({"turn_radius": 0.0, "backend": "banded"}, "turn_radius.*> 0"),
        ({"backend": "gurobi"}, "backend.*unknown 'gurobi'.*osqp, casadi, cvxpy, global"),
        ({"anchor": [1.0, 2.0, 3.0]}, "anchor"),
        ({"anchor": [np.nan, 0.0]}, r"anchor\[0\].*NaN"),
        ({"anchor": [0.0, np.inf]}, r"anchor\[1\].*NaN or inf"),  # the coordinate is named
        ({"anchor": [0.0, 1e12]}, r"anchor\[1\].*coordinate 1e\+12"),
        ({"params": "fast"}, "params"),
        (
            {"shape": ActorShape(4.5, 1.9), "polygons": np.zeros((10, 4, 2))},
            r"^polygons: give either polygons or shape, not both",
        ),
        ({"shape": "car"}, r"^shape: must be an ActorShape, got str"),
        ({"polygons": np.zeros((3, 4, 2))}, "polygons"),
        ({"plugins": 5, "backend": "cvxpy"}, "plugins.*sequence"),
        ({"tolerance": 1e-3}, "tolerance.*not an option of back-end 'osqp'.*eps_abs"),
        ({"backend": "cvxpy", "solver": "ECOS"}, "solver.*unknown 'ECOS'.*CLARABEL, OSQP"),
        ({"eps_abs": -1.0}, "eps_abs.*> 0"),
        ({"max_rounds": 0}, "max_rounds.*>= 1"),
        ({"backend": "casadi", "ipopt_tol": 0}, "ipopt_tol"),
        ({"backend": "global", "window": -1}, "window.*>= 0"),
        ({"backend": "global", "heuristic": 3}, "heuristic.*JointResult"),
        ({"monotone": "yes"}, "monotone.*True or False.*'yes'"),
        ({"monotone": 1, "backend": "global"}, "monotone.*True or False.*1"),
        ({"monotone": None, "backend": "cvxpy"}, "monotone.*True or False.*None"),
    ],
)
def test_bad_input_names_the_argument(sc, kwargs, match) -> None:
    polygons = kwargs.pop("polygons", None)
    with pytest.raises(InputError, match=match):
        solve_joint(sc.trajectory, sc.goal, polygons, **kwargs)


def test_the_smoothness_limit_holds_everywhere(sc) -> None:
    # SMOOTHNESS_LIMIT itself is valid; past it solve_joint, the batch, a stateful solver's
    # update and the harness's grid all name smoothness.
    from compare.harness.config import AblationGrid
    from formulations import banded, solve_joint_batch
    from formulations.options import SMOOTHNESS_LIMIT
    from formulations.problem import prepare

    res = solve_joint(sc.trajectory, sc.goal, smoothness=SMOOTHNESS_LIMIT)
    assert res.status is Status.OPTIMAL, res.message
    over = 2 * SMOOTHNESS_LIMIT
    with pytest.raises(InputError, match=r"^smoothness"):
        solve_joint_batch([sc.trajectory], [sc.goal], smoothness=over)
    solver = banded.BandedJointSolver(sc.trajectory.horizon)
    p = prepare(sc.trajectory, sc.goal)
    solver.setup_problem(p, p.start.segments, p.start_prefix, p.start.taus)
    with pytest.raises(InputError, match=r"^smoothness"):
        solver.update(smoothness=over)
    with pytest.raises(InputError, match=r"^smoothness\[1\]"):
        AblationGrid(smoothness=(1.0, over))


def test_bad_trajectory_and_goal(sc) -> None:
    with pytest.raises(InputError, match="trajectory.*GaussianTrajectory"):
        solve_joint(sc.trajectory.means, sc.goal)
    with pytest.raises(InputError, match="goal.*GoalPath"):
        solve_joint(sc.trajectory, sc.goal.points)
    # The inputs themselves are validated by us_core at construction.
    with pytest.raises(InputError, match=r"covariances\[2\].*positive definite"):
        cov = np.tile(np.eye(2), (4, 1, 1))
        cov[2] = -np.eye(2)
        GaussianTrajectory(np.zeros((4, 2)), cov)
    with pytest.raises(InputError, match="points"):
        GoalPath([[0.0, 0.0]])
    with pytest.raises(InputError, match="lambda0"):
        StitchParams(lambda0=-1.0)


def test_a_missing_package_lists_the_installed_back_ends(sc, monkeypatch) -> None:
    real = registry._package_available
    monkeypatch.setattr(registry, "_package_available", lambda p: p != "casadi" and real(p))
    assert available_backends() == ("osqp", "cvxpy", "global", "banded")
    with pytest.raises(
        BackendUnavailableError, match="'casadi'.*installed back-ends: osqp, cvxpy, global, banded"
    ) as e:
        solve_joint(sc.trajectory, sc.goal, backend="casadi")
    assert e.value.installed == ("osqp", "cvxpy", "global", "banded")
    assert isinstance(e.value, ImportError)


def test_a_broken_import_lists_the_others(sc, monkeypatch) -> None:
    def fail(name: str):
        if name == "formulations.osqp_":
            raise ImportError("libosqp.so: cannot open shared object file")
        return importlib.import_module(name)

    monkeypatch.setattr(registry, "_import_module", fail)
    with pytest.raises(
        BackendUnavailableError,
        match="'osqp'.*libosqp.*installed back-ends: casadi, cvxpy, global, banded",
    ) as e:
        solve_joint(sc.trajectory, sc.goal)
    assert isinstance(e.value.__cause__, ImportError)


def test_nothing_installed(monkeypatch) -> None:
    monkeypatch.setattr(registry, "_package_available", lambda p: False)
    assert available_backends() == ()
    with pytest.raises(BackendUnavailableError, match="installed back-ends: none"):
        registry.load("cvxpy")


def test_global_needs_pyscipopt_only_for_scip(sc, monkeypatch) -> None:
    # Branch and bound (the default without plug-ins) runs on osqp's heuristic: without
    # pyscipopt the back-end is listed and solves; SCIP asked for says which package is missing.
    real = registry._package_available
    monkeypatch.setattr(registry, "_package_available", lambda p: p != "pyscipopt" and real(p))
    assert available_backends() == ("osqp", "casadi", "cvxpy", "global", "banded")
    res = solve_joint(sc.trajectory, sc.goal, smoothness=1.0, backend="global")
    assert res.status is Status.OPTIMAL, res.message
    assert res.certificate is not None and res.certificate.is_global
    with pytest.raises(BackendUnavailableError, match="solver 'scip'.*pyscipopt not installed"):
        solve_joint(sc.trajectory, sc.goal, backend="global", solver="scip")
    with pytest.raises(BackendUnavailableError, match="plug-ins need solver 'scip'.*pyscipopt"):
        solve_joint(sc.trajectory, sc.goal, backend="global", plugins=[lambda y, g, c: []])
    monkeypatch.setattr(registry, "_package_available", lambda p: p != "osqp" and real(p))
    assert "global" not in available_backends()


#: Python with pyscipopt not installed as far as imports can tell (every finder finds nothing).
_WITHOUT_SCIP = """
import importlib.abc, sys
class Hide(importlib.abc.MetaPathFinder):
    def __init__(self, inner):
        self.inner = inner
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == "pyscipopt" or not hasattr(self.inner, "find_spec"):
            return None
        return self.inner.find_spec(name, path, target)
sys.meta_path[:] = [Hide(f) for f in sys.meta_path]
from benchmarks.scenes import make_scene
from formulations import available_backends, solve_joint
sc = make_scene("u_turn", 2, horizon=12, segments=12)
res = solve_joint(sc.trajectory, sc.goal, smoothness=1.0, anchor=sc.anchor, backend="global")
try:
    solve_joint(sc.trajectory, sc.goal, backend="global", solver="scip")
except ImportError as e:
    err = str(e)
print(repr((available_backends(), res.status.name, res.certificate.candidate_set,
            "pyscipopt" in sys.modules, err)))
"""


def test_global_solves_where_pyscipopt_cannot_be_imported() -> None:
    import ast
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", _WITHOUT_SCIP], capture_output=True, text=True, check=True
    )
    backends, status, candidates, loaded, err = ast.literal_eval(out.stdout.strip())
    assert "global" in backends and status == "OPTIMAL" and candidates == "all segments"
    assert not loaded and "pyscipopt not installed" in err


def test_capability_flags() -> None:
    flags = {
        name: (b.qp, b.nlp, b.integer, b.warm_start, b.plugins)
        for name, b in registry.BACKENDS.items()
    }
    assert flags["casadi"][1] and not flags["osqp"][1]
    assert flags["global"][2] and flags["cvxpy"][4]


def test_importing_formulations_loads_no_solver() -> None:
    import subprocess
    import sys

    code = (
        "import sys, formulations; "
        "heavy = ('osqp', 'casadi', 'cvxpy', 'pyscipopt', 'clarabel'); "
        "print([m for m in heavy if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
