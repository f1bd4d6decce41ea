"""The evaluation: scenarios, real-data loaders, goal paths, baselines, metrics and the harness.

Scenarios and their loaders, goal paths (:mod:`compare.lanes`), the methods and the metrics are
modules here; the run is the package :mod:`compare.harness`, its report :mod:`compare.report`,
and the command line :mod:`compare.cli`. The paper's method itself is :mod:`us_core`.

The protocol is ``CONTRACT.md`` §4, after the paper: every method's 6 s trajectory is scored by
its cross-track error to the ground truth at 1..6 s.
"""
