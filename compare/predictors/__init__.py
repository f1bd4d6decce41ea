"""Short-term predictors behind one interface: the kinematic model and a learned one.

- :mod:`compare.predictors.base`: the :class:`Predictor` interface (``fit``, ``predict``,
  ``describe``, ``save``/``load``) and the name → class registry;
- :mod:`compare.predictors.kinematic_model`: :class:`KinematicPredictor`, constant turn rate and
  acceleration with unscented-transform covariances (the state estimate, the propagation);
- :mod:`compare.predictors.kinematic`: :class:`KinematicModel`, that predictor behind the
  interface;
- :mod:`compare.predictors.knn`: :class:`KnnPredictor`, nearest-neighbour retrieval among the
  training windows, modes by clustering, covariances calibrated on held-out windows;
  its features in :mod:`~compare.predictors.knn_features`, its modes and calibration in
  :mod:`~compare.predictors.knn_modes`;
- :mod:`compare.predictors.windows`: window identities, the leakage guard and the splits;
- :mod:`compare.predictors.evaluate`: accuracy and calibration per horizon;
- :mod:`compare.predictors.attach`: a run's modes from a chosen predictor (a name, a file), the
  leakage guard applied, and their calibration on the evaluated windows.
"""

from compare.predictors.attach import (
    attach,
    calibration_of,
    cross_fit,
    modes_digest,
    resolve_predictor,
)
from compare.predictors.base import (
    PREDICTORS,
    Predictor,
    fit_predictor,
    load_predictor,
    predictor_class,
    predictor_names,
)
from compare.predictors.evaluate import (
    HORIZONS,
    TARGET_1SIGMA,
    TARGET_2SIGMA,
    PredictionMetrics,
    closest_mode,
    evaluate_modes,
    evaluate_predictor,
)
from compare.predictors.kinematic import KinematicModel
from compare.predictors.knn import KnnPredictor
from compare.predictors.windows import (
    TrainingWindows,
    check_no_leakage,
    split_scenarios,
    window_span,
)

__all__ = [
    "HORIZONS",
    "PREDICTORS",
    "TARGET_1SIGMA",
    "TARGET_2SIGMA",
    "KinematicModel",
    "KnnPredictor",
    "PredictionMetrics",
    "Predictor",
    "TrainingWindows",
    "attach",
    "calibration_of",
    "check_no_leakage",
    "cross_fit",
    "closest_mode",
    "evaluate_modes",
    "evaluate_predictor",
    "fit_predictor",
    "load_predictor",
    "modes_digest",
    "predictor_class",
    "predictor_names",
    "resolve_predictor",
    "split_scenarios",
    "window_span",
]
