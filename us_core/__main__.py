"""``python -m us_core``: stitch one built-in scene and print what the method did.

The scene: a car approaching an intersection at 10 m/s whose learned trajectory goes straight
while the goal lane turns left (the paper's case study). Prints the breakaway T, the λ_t
schedule, the path length and the objective of both solvers. The comparison of methods on many
scenarios is ``python -m compare``.
"""

from __future__ import annotations

import argparse

import numpy as np

from us_core import ActorShape, GaussianTrajectory, GoalPath, StitchParams, stitch


def demo_scene() -> tuple[GaussianTrajectory, GoalPath, ActorShape]:
    """Straight learned trajectory, left-turning goal lane (radius 12 m after 30 m)."""
    t = np.arange(1, 61) * 0.1
    means = np.c_[10.0 * t, 0.02 * t**2]
    sd_long, sd_lat = 0.2 + 0.35 * t, 0.1 + 0.15 * t
    cov = np.zeros((60, 2, 2))
    cov[:, 0, 0], cov[:, 1, 1] = sd_long**2, sd_lat**2
    ang = np.linspace(-np.pi / 2, 0, 12)
    turn = np.c_[30 + 12 * np.cos(ang), 12 + 12 * np.sin(ang)]
    goal = np.vstack(([[-10.0, 0.0], [0.0, 0.0]], turn, [[42.0, 60.0]]))
    return GaussianTrajectory(means, cov), GoalPath(goal), ActorShape(4.5, 1.9)


def main(argv: list[str] | None = None) -> int:
    """Run the demo; ``--method`` picks one solver, default both."""
    parser = argparse.ArgumentParser(prog="python -m us_core", description=__doc__)
    parser.add_argument(
        "--method",
        choices=["alternating", "exact", "both"],
        default="both",
        help="which per-waypoint solver to run (default: both)",
    )
    args = parser.parse_args(argv)
    traj, goal, shape = demo_scene()
    methods = ["alternating", "exact"] if args.method == "both" else [args.method]
    for method in methods:
        r = stitch(traj, goal, shape=shape, params=StitchParams(), method=method)
        length = float(np.linalg.norm(np.diff(r.path, axis=0), axis=1).sum())
        print(
            f"method={method}: breakaway T={r.breakaway} of H={traj.horizon} "
            f"({r.breakaway * traj.dt:.1f} s), path length {length:.1f} m "
            f"over {len(r.path)} points, objective {r.total_objective:.3f}, "
            f"{r.elapsed * 1e3:.2f} ms"
        )
        after = r.lambdas[r.breakaway : r.breakaway + 5].round(2).tolist()
        print(
            f"  lambda_t: {r.lambdas[0]:.2f} up to T, then {after} ... {r.lambdas[-1]:.1f} at t=H"
        )
        print(
            f"  y_H = ({r.prefix[-1, 0]:.2f}, {r.prefix[-1, 1]:.2f}) m, "
            f"mu_H = ({traj.means[-1, 0]:.2f}, {traj.means[-1, 1]:.2f}) m"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
