"""A run's short-term trajectories: which predictor gives them, on which windows, how calibrated.

:func:`attach` is what the harness calls once its scenarios are loaded. It gives every window the
modes of the chosen predictor and returns, beside the scenarios, what a report says about them:

- **which predictor.** ``predictor`` is

  - None: the scenarios keep the modes they carry (a saved archive's, a user's model file's)
    and those without modes get the kinematic predictor's (:class:`KinematicModel` with its
    default noise): the harness's default;
  - ``"kinematic"``: the kinematic predictor's modes for every window;
  - ``"knn"`` (any registered name but ``"kinematic"``): the learned predictor **cross-fitted**
    on the windows themselves (:func:`cross_fit`): the recordings are dealt to up to five folds
    and each fold's windows are predicted by a model fitted on the other folds, so every window
    is predicted by a model that never saw its recording;
  - a path to a predictor file (``us-compare train``, :meth:`Predictor.save`), or a fitted
    :class:`~compare.predictors.base.Predictor`: its modes, after the leakage guard
    (:func:`~compare.predictors.windows.check_no_leakage`) has accepted the windows — an
    evaluation window that overlaps a training window is refused.

- **what it is**: ``predictor_model``, one line (name, model, training data and size), and
  ``predictor_description``, its :meth:`~compare.predictors.base.Predictor.describe` (None for
  modes that came with the data);
- **how calibrated**, on the evaluated windows: ``calibration`` holds
  :func:`~compare.predictors.evaluate.evaluate_modes` of the modes used, and of the kinematic
  predictor's on the same windows when another predictor gave them (the shares of the ground
  truth inside the closest mode's 1σ and 2σ ellipses, minADE, minFDE, the log-likelihood of the
  mode probabilities, per horizon; every value a float or None).

Examples
--------
>>> from compare.synthetic import synthetic_suite
>>> scenarios, info = attach(synthetic_suite(count_per_kind=1, with_modes=False))
>>> info["predictor_model"].split(":")[0], info["calibration"]["windows"]
('kinematic', 7)
>>> [p["predictor"] for p in info["calibration"]["predictors"]]
['kinematic']
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from compare.predictors.base import Predictor, load_predictor, predictor_class, predictor_names
from compare.predictors.evaluate import HORIZONS, evaluate_modes
from compare.predictors.kinematic import KinematicModel
from compare.predictors.windows import check_no_leakage, window_span
from compare.scenario import Modes, Scenario
from us_core.errors import InputError
from us_core.validation import check_integer

__all__ = [
    "CROSS_FIT_FOLDS",
    "attach",
    "calibration_of",
    "cross_fit",
    "modes_digest",
    "resolve_predictor",
]

#: The most folds of :func:`cross_fit`.
CROSS_FIT_FOLDS = 5
#: Windows given to a predictor at a time, for bounded memory (the modes do not depend on it).
PREDICT_BATCH = 1024

PredictorSpec = str | Path | Predictor | None


def _message(e: InputError) -> str:
    """The text of ``e`` without its ``argument:`` prefix."""
    text = str(e)
    head = f"{e.argument}: "
    return text[len(head) :] if text.startswith(head) else text


def resolve_predictor(predictor: str | Path | Predictor) -> tuple[Predictor | str, str]:
    """A fitted predictor, or a registered name to cross-fit, and where it came from.

    Parameters
    ----------
    predictor : str, path-like or Predictor
        A registered name (:func:`~compare.predictors.base.predictor_names`), the path of a
        predictor file, or a predictor.

    Returns
    -------
    predictor : Predictor or str
        ``"kinematic"`` gives the default :class:`KinematicModel`; another name is returned as
        it is (:func:`attach` cross-fits it); a file is loaded.
    source : str
        ``"name"``, ``"object"`` or the file's path.

    Raises
    ------
    InputError
        Naming ``predictor``: neither a name nor a file, or a file that is not a predictor's.
    """
    if isinstance(predictor, Predictor):
        return predictor, "object"
    if not isinstance(predictor, str | Path):
        raise InputError(
            "predictor", f"must be a name, a path or a Predictor, got {type(predictor).__name__}"
        )
    text = str(predictor)
    path = Path(text).expanduser()
    if isinstance(predictor, str) and text in predictor_names() and not path.is_file():
        if text == KinematicModel.name:
            return KinematicModel(), "name"
        return text, "name"
    if not path.is_file():
        raise InputError(
            "predictor",
            f"{text!r} is neither a predictor name ({', '.join(predictor_names())}) nor a "
            "predictor file (.npz, written by `us-compare train`)",
        )
    try:
        return load_predictor(path), str(path)
    except InputError as e:
        raise InputError("predictor", _message(e)) from e


def cross_fit(
    name: str,
    scenarios: Sequence[Scenario],
    *,
    folds: int = CROSS_FIT_FOLDS,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
    **options: Any,
) -> tuple[list[Modes], dict[str, Any]]:
    """Predict every window by a model fitted on the windows of the other recordings.

    The recordings (:func:`~compare.predictors.windows.window_span`) are shuffled
    (``numpy.random.default_rng(seed)``) and dealt to ``min(folds, recordings)`` folds; the
    windows of each fold are predicted by ``predictor_class(name).fit`` on all the others, after
    the leakage guard.

    Parameters
    ----------
    name : str
        A registered predictor name.
    scenarios : sequence of Scenario
        The windows, with ground truth (the training folds read it).
    folds : int
        The most folds (>= 2).
    seed : int
        Seeds the shuffle of the recordings.
    progress : callable, optional
        Called as ``progress(done, total)`` after each fold.
    **options
        Passed to the fit.

    Returns
    -------
    modes : list of Modes
        One per scenario, in order.
    description : dict
        The last fold's :meth:`~compare.predictors.base.Predictor.describe`, its training data
        replaced by the cross-fitting's and ``folds`` added (recordings, training and evaluated
        windows of each).

    Raises
    ------
    InputError
        Naming ``predictor``: fewer than two recordings, or a fold's fit that fails (too little
        data in the other folds).
    """
    folds = check_integer("folds", folds, low=2)
    seed = check_integer("seed", seed, low=0)
    cls = predictor_class(name)
    recordings = [window_span(s)[0] for s in scenarios]
    unique = sorted(set(recordings))
    if len(unique) < 2:
        raise InputError(
            "predictor",
            f"cross-fitting {name!r} on the evaluated windows needs at least two recordings, "
            f"got {len(unique)}; fit a model on other data (`us-compare train`) and pass its file",
        )
    k = min(folds, len(unique))
    order = np.random.default_rng(seed).permutation(len(unique))
    fold_of = {unique[int(j)]: r % k for r, j in enumerate(order)}
    fold = np.array([fold_of[r] for r in recordings])
    out: list[Modes | None] = [None] * len(scenarios)
    record: list[dict[str, Any]] = []
    described: dict[str, Any] = {}
    for f in range(k):
        test_idx = np.flatnonzero(fold == f)
        train = [scenarios[int(i)] for i in np.flatnonzero(fold != f)]
        test = [scenarios[int(i)] for i in test_idx]
        try:
            model = cls.fit(train, **options)
            if model.training is not None:
                check_no_leakage(model.training, test)
            modes = model.predict_many(test)
        except InputError as e:
            raise InputError(
                "predictor",
                f"cross-fitting {name!r}, fold {f + 1} of {k} ({len(train)} training windows): {e}",
            ) from e
        for i, m in zip(test_idx, modes, strict=True):
            out[int(i)] = m
        record.append(
            {
                "recordings": sorted({recordings[int(i)] for i in test_idx}),
                "training_windows": len(train),
                "evaluated_windows": len(test),
            }
        )
        described = model.describe()
        if progress is not None:
            progress(f + 1, k)
    sizes = [r["training_windows"] for r in record]
    described["training_data"] = (
        f"cross-fitted on the evaluated data: its {len(unique)} recordings in {k} folds, each "
        f"fold predicted by a model fitted on the others ({min(sizes)}–{max(sizes)} windows "
        "each)"
    )
    described["training_windows"] = int(round(sum(sizes) / k))
    described["folds"] = record
    return [m for m in out if m is not None], described


def _clean(value: Any) -> Any:
    """JSON-ready: NaN and inf become None, numpy scalars Python numbers."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def calibration_of(
    scenarios: Sequence[Scenario], *, name: str, kinematic: bool = True
) -> dict[str, Any] | None:
    """The calibration block of :func:`attach` for the modes the scenarios carry.

    Parameters
    ----------
    scenarios : sequence of Scenario
        With modes and ground truth.
    name : str
        What the report calls the modes' predictor.
    kinematic : bool
        Also score the default kinematic predictor's modes on the same windows.

    Returns
    -------
    dict or None
        ``windows``, ``horizons`` and ``predictors`` (a list of
        :meth:`~compare.predictors.evaluate.PredictionMetrics.as_dict`, the modes used first);
        None when the modes cannot be scored together (horizons of different lengths, a horizon
        under 1 s).
    """
    with_modes = [s for s in scenarios if s.modes is not None]
    if not with_modes:
        return None
    modes = [s.modes for s in with_modes if s.modes is not None]
    steps = {m.means.shape[1] for m in modes}
    dt = float(modes[0].dt)
    if len(steps) != 1:
        return None
    length = steps.pop() * dt
    horizons = [h for h in HORIZONS if h <= length + 1e-9]
    if not horizons:
        return None
    metrics = [evaluate_modes(with_modes, modes, horizons=horizons, predictor=name)]
    if kinematic:
        kin = KinematicModel()
        if math.isclose(dt, kin.predictor.dt) and length <= kin.predictor.horizon * dt + 1e-9:
            kin_modes = kin.predict_many(with_modes)
            metrics.append(
                evaluate_modes(with_modes, kin_modes, horizons=horizons, predictor=kin.name)
            )
    return _clean(
        {
            "windows": len(with_modes),
            "horizons": list(horizons),
            "predictors": [m.as_dict() for m in metrics],
        }
    )


def modes_digest(scenarios: Sequence[Scenario]) -> str:
    """SHA-256 of every scenario's key and modes (means, covariances, probabilities, dt).

    Two runs whose windows carry other short-term trajectories (another predictor, another
    model file) have other digests: a run does not resume into the results of another.
    """
    h = hashlib.sha256()
    for s in scenarios:
        h.update(s.key.encode())
        h.update(b"\0")
        m = s.modes
        if m is None:
            continue
        for a in (m.means, m.covariances, m.probabilities, np.array([m.dt])):
            h.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
    return h.hexdigest()


def _one_line(d: dict[str, Any], source: str) -> str:
    where = f"; file {source}" if source not in ("name", "object") else ""
    return (
        f"{d['predictor']}: {d.get('model', d['predictor'])}; training data: "
        f"{d['training_data']} ({d['training_windows']} training windows){where}"
    )


def attach(
    scenarios: Sequence[Scenario],
    predictor: PredictorSpec = None,
    *,
    given: str = "given",
) -> tuple[list[Scenario], dict[str, Any]]:
    """Give the windows the modes of ``predictor`` (rules in the module docstring).

    Parameters
    ----------
    scenarios : sequence of Scenario
    predictor : str, path-like, Predictor or None
        None keeps the modes the windows carry (the kinematic predictor's where they have none);
        a registered name, a predictor file or a fitted predictor gives every window its modes.
    given : str
        What made the modes the windows carry (for the report; used when ``predictor`` is None
        and every window has modes).

    Returns
    -------
    scenarios : list of Scenario
        With modes.
    info : dict
        ``predictor`` (the modes' labels), ``modes_sha256`` (:func:`modes_digest`),
        ``predictor_model`` (one line), ``predictor_description`` (a dict or None) and
        ``calibration`` (a dict or None).

    Raises
    ------
    InputError
        Naming ``predictor``: an unknown name or a bad file, a model whose training windows
        overlap these windows, a cross-fit without enough data; or naming ``scenarios``: a
        window the predictor cannot take (NaN in its history, another time step, another map
        than a place-bound model's).
    """
    out = list(scenarios)
    if predictor is None:
        missing = [i for i, s in enumerate(out) if s.modes is None]
        described: dict[str, Any] | None = None
        model_line = given
        name = given
        if missing:
            kin = KinematicModel()
            predicted = _in_batches(kin, [out[i] for i in missing])
            for i, m in zip(missing, predicted, strict=True):
                out[i] = out[i].replace(modes=m)
            described = kin.describe()
            model_line = _one_line(described, "name")
            if len(missing) < len(out):
                model_line = f"{given}; {len(missing)} windows without modes: {model_line}"
            else:
                name = kin.name
        kinematic = name != KinematicModel.name
    else:
        model, source = resolve_predictor(predictor)
        if isinstance(model, str):
            modes, described = cross_fit(model, out)
        else:
            if model.training is not None:
                try:
                    check_no_leakage(model.training, out)
                except InputError as e:
                    what = source if source not in ("name", "object") else "the predictor"
                    raise InputError(
                        "predictor", f"{what} was trained on these data: {_message(e)}"
                    ) from e
            modes = _in_batches(model, out)
            described = model.describe()
        out = [s.replace(modes=m) for s, m in zip(out, modes, strict=True)]
        model_line = _one_line(described, source)
        name = str(described["predictor"])
        kinematic = name != KinematicModel.name
    labels = sorted({s.modes.predictor for s in out if s.modes is not None})
    info = {
        "predictor": ", ".join(labels),
        "modes_sha256": modes_digest(out),
        "predictor_model": model_line,
        "predictor_description": None if described is None else _clean(described),
        "calibration": calibration_of(out, name=name, kinematic=kinematic) if out else None,
    }
    return out, info


def _in_batches(model: Predictor, scenarios: Sequence[Scenario]) -> list[Modes]:
    """``model.predict_many`` over :data:`PREDICT_BATCH` windows at a time."""
    out: list[Modes] = []
    for start in range(0, len(scenarios), PREDICT_BATCH):
        out.extend(model.predict_many(scenarios[start : start + PREDICT_BATCH]))
    return out
