"""The comparison report: summary.json, report.html, report.md and figures of a run.

:func:`write_report` reads a run's output folder (:mod:`compare.harness.store`: the manifest
and the gathered parts, never the code that ran them) and writes

- ``results.parquet`` — one row per scenario × method
  (:data:`~compare.harness.store.RESULT_SCHEMA`), and ``ablation.parquet``
  (:data:`~compare.harness.store.ABLATION_SCHEMA`), gathered from the parts;
- ``summary.json`` — the numbers (:mod:`compare.report.summary`), in the schema of
  :mod:`compare.report.schema` (:data:`SCHEMA`, checked by :func:`validate_summary` before it is
  written);
- ``figures/*.png`` (:mod:`compare.report.figures`) — cross-track error against horizon per
  method on the scenarios where every method succeeded (all, left turns, right turns: the
  paper's Figures 3a and 4), the goal fit (how far the ground truth runs from the goal path),
  the (λ0, α) ablation heat map (Figure 3b) and the (w_smooth, R) one, latency distributions
  per method (the method, its tracking and their sum), the objective-gap histogram and
  case-study panels (lanes, the learned trajectory with its 1σ / 2σ ellipses, PP, US, joint,
  ground truth: Figure 5);
- ``report.html`` — self-contained (figures embedded as base64 PNG) — and ``report.md``
  (:mod:`compare.report.render`).

Both reports state the data, the predictor (called "learned"), the goal choice (oracle or not),
the machine and the package versions, and give the predictor's calibration on the evaluated
windows beside the kinematic predictor's (:mod:`compare.report.calibration`).
"""

from compare.report.figures import FIGURES
from compare.report.render import write_report
from compare.report.schema import SCHEMA, SCHEMA_VERSION, validate_summary
from compare.report.summary import summarize

__all__ = [
    "FIGURES",
    "SCHEMA",
    "SCHEMA_VERSION",
    "summarize",
    "validate_summary",
    "write_report",
]
