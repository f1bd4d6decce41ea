"""The kinematic predictor behind the :class:`~compare.predictors.base.Predictor` interface.

:class:`KinematicModel` wraps :class:`compare.predictors.kinematic_model.KinematicPredictor`
(constant turn rate and acceleration, unscented-transform covariances, three turn-rate modes).
Its :meth:`~KinematicModel.fit` is the identity by default (the noise parameters stay
:data:`compare.predictors.kinematic_model.DEFAULT_NOISE`, fitted on the synthetic suite, seed 0,
20 scenes per kind) or, with ``calibrate=True``, fits the noise on the training windows by
:func:`compare.calibration.fit_noise` (Nelder–Mead; about a minute for 140 windows on one
core). It predicts from the history alone; the map is not used.

Examples
--------
>>> from compare.synthetic import synthetic_suite
>>> model = KinematicModel.fit([])
>>> model.describe()["training_windows"]
0
>>> model.predict(synthetic_suite(count_per_kind=1)[0]).count
3
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any, Self

import numpy as np
from numpy.typing import NDArray

from compare.predictors.base import Arrays, Predictor
from compare.predictors.kinematic_model import DEFAULT_NOISE, KinematicPredictor, PredictorNoise
from compare.predictors.windows import TrainingWindows
from compare.scenario import Modes, Scenario
from us_core.errors import InputError
from us_core.validation import check_bool, check_integer

__all__ = ["KinematicModel"]

_DEFAULT_DATA = (
    "not fitted: the default noise of compare.predictors.kinematic_model (fitted on the "
    "synthetic suite, seed 0, 20 scenes per kind)"
)


class KinematicModel(Predictor):
    """The CTRA predictor with unscented-transform covariances, as a :class:`Predictor`.

    Parameters
    ----------
    predictor : KinematicPredictor, optional
        The wrapped predictor (default ``KinematicPredictor()``).
    training : TrainingWindows, optional
        The windows its noise was fitted on (None: not fitted here).
    description : str
        The training data, in words.
    """

    name = "kinematic"
    version = 1

    def __init__(
        self,
        predictor: KinematicPredictor | None = None,
        *,
        training: TrainingWindows | None = None,
        description: str = _DEFAULT_DATA,
    ) -> None:
        pred = KinematicPredictor() if predictor is None else predictor
        if not isinstance(pred, KinematicPredictor):
            raise InputError("predictor", f"must be a KinematicPredictor, got {pred!r}")
        self.predictor = pred
        self.training = training
        self.description = description

    @classmethod
    def fit(
        cls,
        train: Sequence[Scenario],
        *,
        calibrate: bool = False,
        template: KinematicPredictor | None = None,
        maxiter: int = 1500,
        **unknown: Any,
    ) -> Self:
        """The kinematic predictor, its noise fitted on ``train`` when ``calibrate``.

        Parameters
        ----------
        train : sequence of Scenario
            Training windows (with ground truth when ``calibrate``; ignored otherwise).
        calibrate : bool
            Fit the noise parameters (:func:`compare.calibration.fit_noise`).
        template : KinematicPredictor, optional
            Options (fits, spread, horizon, dt) to keep (default ``KinematicPredictor()``).
        maxiter : int
            Nelder–Mead iterations of the fit.
        """
        if unknown:
            raise InputError(
                "options",
                f"unknown option(s) {', '.join(sorted(unknown))} for the kinematic predictor",
            )
        calibrate = check_bool("calibrate", calibrate)
        maxiter = check_integer("maxiter", maxiter, low=1)
        base = KinematicPredictor() if template is None else template
        if not isinstance(base, KinematicPredictor):
            raise InputError("template", f"must be a KinematicPredictor, got {base!r}")
        if not calibrate:
            return cls(base)
        if isinstance(train, Scenario) or not isinstance(train, Sequence) or len(train) == 0:
            raise InputError("train", "no training windows; calibrating needs scenarios")
        from compare.calibration import fit_noise

        fit = fit_noise(train, template=base, maxiter=maxiter)
        return cls(
            base.with_noise(fit.noise),
            training=TrainingWindows.from_scenarios(train),
            description=f"noise fitted on {len(train)} windows (compare.calibration.fit_noise)",
        )

    def predict_many(self, scenarios: Sequence[Scenario]) -> list[Modes]:
        """Three modes per scenario, from its history (:meth:`KinematicPredictor.predict_many`)."""
        if isinstance(scenarios, Scenario) or not isinstance(scenarios, Sequence):
            raise InputError("scenarios", f"must be a sequence of Scenario, got {scenarios!r}")
        for i, s in enumerate(scenarios):
            if not isinstance(s, Scenario):
                raise InputError("scenarios", f"must hold Scenario objects, got {s!r}", i)
            if not math.isclose(float(s.dt), self.predictor.dt, rel_tol=1e-9):
                raise InputError(
                    "scenarios",
                    f"{s.key}: time step {s.dt:g} s, the predictor's is {self.predictor.dt:g} s",
                    i,
                )
            for field in ("xy", "heading", "speed", "acceleration", "yaw_rate"):
                if not np.isfinite(np.asarray(getattr(s.history, field), dtype=float)).all():
                    raise InputError(
                        "scenarios", f"{s.key}: history.{field} contains NaN or inf", i
                    )
        return self.predictor.predict_many([s.history for s in scenarios])

    def describe(self) -> dict[str, Any]:
        """Name, training data, size and the noise parameters."""
        p = self.predictor
        return {
            "predictor": self.name,
            "model": f"{p.name} (compare.predictors.kinematic_model.KinematicPredictor)",
            "training_data": self.description,
            "training_windows": 0 if self.training is None else len(self.training),
            "parameters": {
                "noise": p.noise.as_dict(),
                "horizon": p.horizon,
                "dt": p.dt,
                "turn_rate_spread": p.turn_rate_spread,
                "speed_fit": list(p.speed_fit),
                "heading_fit": list(p.heading_fit),
                "acceleration_time": p.acceleration_time,
                "default_noise": p.noise == DEFAULT_NOISE,
            },
        }

    def _to_arrays(self) -> Arrays:
        p = self.predictor
        meta = {
            "noise": p.noise.as_dict(),
            "horizon": p.horizon,
            "dt": p.dt,
            "turn_rate_spread": p.turn_rate_spread,
            "speed_fit": list(p.speed_fit),
            "heading_fit": list(p.heading_fit),
            "acceleration_time": p.acceleration_time,
            "label": p.label,
            "description": self.description,
        }
        arrays: Arrays = {"meta": np.array(json.dumps(meta))}
        if self.training is not None:
            arrays.update(self.training.to_arrays())
        return arrays

    @classmethod
    def _from_arrays(cls, arrays: Mapping[str, NDArray[Any]]) -> Self:
        try:
            m = json.loads(str(arrays["meta"]))
            pred = KinematicPredictor(
                PredictorNoise(**m["noise"]),
                horizon=int(m["horizon"]),
                dt=float(m["dt"]),
                turn_rate_spread=float(m["turn_rate_spread"]),
                speed_fit=(float(m["speed_fit"][0]), int(m["speed_fit"][1])),
                heading_fit=(float(m["heading_fit"][0]), int(m["heading_fit"][1])),
                acceleration_time=float(m["acceleration_time"]),
                label=str(m["label"]),
            )
            training = TrainingWindows.from_arrays(arrays) if "windows_keys" in arrays else None
            return cls(pred, training=training, description=str(m["description"]))
        except (KeyError, TypeError, ValueError) as e:
            raise InputError("path", f"a malformed kinematic predictor file ({e!r})") from e
