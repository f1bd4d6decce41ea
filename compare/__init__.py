"""The evaluation: scenarios, real-data loaders, goal paths, baselines, metrics and the harness.

The protocol is ``CONTRACT.md`` §4, after the paper: every method's 6 s trajectory is scored by
its cross-track error to the ground truth at 1..6 s.
"""
