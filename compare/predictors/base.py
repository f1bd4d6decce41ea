"""The predictor interface: fit on training windows, predict a scenario's modes, save and load.

Every short-term predictor of the harness is a :class:`Predictor`:

- ``Predictor.fit(train, **options)`` (a class method) returns a fitted predictor; it reads
  the histories, maps and ground-truth futures of the training windows only;
- ``predict(scenario)`` and ``predict_many(scenarios)`` return
  :class:`~compare.scenario.Modes` (M modes of H Gaussian waypoints, map frame) from each
  scenario's history and map, never from its future;
- ``describe()`` is what a report prints: the predictor's name, its training data, the number
  of training windows and its parameters;
- ``save(path)`` writes one ``.npz`` file; ``Predictor.load(path)`` (or :func:`load_predictor`,
  which picks the class from the file) reads it back, bit for bit: the loaded predictor gives
  identical predictions;
- ``training`` holds the identities of the training windows
  (:class:`~compare.predictors.windows.TrainingWindows`, None for a predictor fitted on no
  data), which :func:`~compare.predictors.windows.check_no_leakage` compares with an
  evaluation set.

**File format.** A NumPy ``.npz`` archive (no pickles) with a JSON string ``header`` —
``{"format": "us-stitch-predictor", "predictor": <name>, "version": <int>}`` — beside the
predictor's own arrays. Loading refuses, with an :class:`~us_core.errors.InputError` naming
``path``, a file that is not a predictor file, the file of another predictor, or another
version.

**Registry.** :data:`PREDICTORS` maps a name (what the command line takes) to the module and
class, imported on first use.

Examples
--------
>>> from compare.synthetic import synthetic_suite
>>> model = fit_predictor("kinematic", [])
>>> modes = model.predict(synthetic_suite(count_per_kind=1)[0])
>>> modes.means.shape, model.describe()["predictor"]
((3, 60, 2), 'kinematic')
"""

from __future__ import annotations

import importlib
import json
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np
from numpy.typing import NDArray

from compare.predictors.windows import TrainingWindows
from compare.scenario import Modes, Scenario
from us_core.errors import InputError

__all__ = [
    "FILE_FORMAT",
    "PREDICTORS",
    "Predictor",
    "fit_predictor",
    "load_predictor",
    "predictor_class",
    "predictor_names",
]

#: The ``format`` field of a predictor file's header.
FILE_FORMAT = "us-stitch-predictor"
#: Predictor name → (module, class), imported on first use.
PREDICTORS: dict[str, tuple[str, str]] = {
    "kinematic": ("compare.predictors.kinematic", "KinematicModel"),
    "knn": ("compare.predictors.knn", "KnnPredictor"),
}

Arrays = dict[str, NDArray[Any]]


class Predictor(ABC):
    """A short-term predictor: fitted on training windows, predicting modes per scenario.

    Subclasses set :attr:`name` and :attr:`version`, and implement :meth:`fit`,
    :meth:`predict_many`, :meth:`describe`, :meth:`_to_arrays` and :meth:`_from_arrays`.
    """

    #: The registry name.
    name: ClassVar[str]
    #: Version of the subclass's file contents; a file of another version is refused.
    version: ClassVar[int] = 1
    #: The training windows' identities (None: fitted on no data).
    training: TrainingWindows | None = None

    @classmethod
    @abstractmethod
    def fit(cls, train: Sequence[Scenario], **options: Any) -> Self:
        """A predictor fitted on the windows ``train`` (their histories, maps and futures)."""

    @abstractmethod
    def predict_many(self, scenarios: Sequence[Scenario]) -> list[Modes]:
        """The modes of every scenario, from its history and map only."""

    def predict(self, scenario: Scenario) -> Modes:
        """The modes of one scenario (:meth:`predict_many` of one)."""
        return self.predict_many([scenario])[0]

    @abstractmethod
    def describe(self) -> dict[str, Any]:
        """JSON-ready description for a report.

        At least ``predictor`` (the name), ``training_data`` (a sentence), ``training_windows``
        (an int) and ``parameters`` (a dict).
        """

    @abstractmethod
    def _to_arrays(self) -> Arrays:
        """The predictor's state as arrays (no object arrays)."""

    @classmethod
    @abstractmethod
    def _from_arrays(cls, arrays: Mapping[str, NDArray[Any]]) -> Self:
        """Rebuild from :meth:`_to_arrays`."""

    def save(self, path: str | Path) -> Path:
        """Write the predictor to ``path`` (``.npz``, format in the module docstring)."""
        path = Path(path)
        header = {"format": FILE_FORMAT, "predictor": self.name, "version": self.version}
        arrays = self._to_arrays()
        if "header" in arrays:
            raise InputError("arrays", "'header' is reserved")  # a bug of the subclass
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("wb") as f:
            arrays["header"] = np.array(json.dumps(header))
            np.savez_compressed(f, **arrays)  # type: ignore[arg-type]  # numpy's stub: allow_pickle
        return path

    @classmethod
    def load(cls, path: str | Path) -> Self:
        """Read a predictor written by :meth:`save`; refuses a file of another kind or version."""
        header, arrays = _read(path)
        if header["predictor"] != cls.name:
            raise InputError(
                "path",
                f"{path} holds a {header['predictor']!r} predictor, not {cls.name!r} "
                "(compare.predictors.load_predictor reads any kind)",
            )
        if header["version"] != cls.version:
            raise InputError(
                "path",
                f"{path}: {cls.name!r} predictor file version {header['version']!r}; this "
                f"library reads version {cls.version} (refit the predictor)",
            )
        return cls._from_arrays(arrays)


def _read(path: str | Path) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
    path = Path(path)
    if not path.is_file():
        raise InputError("path", f"no predictor file at {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise InputError("path", f"{path} cannot be read as a .npz archive: {e}") from e
    try:
        header = json.loads(str(arrays.pop("header")))
        ok = isinstance(header, dict) and header.get("format") == FILE_FORMAT
    except (KeyError, ValueError):
        ok = False
    if not ok:
        raise InputError(
            "path", f"{path} is not a predictor file (no {FILE_FORMAT!r} header; a scenario file?)"
        )
    if not isinstance(header.get("predictor"), str) or not isinstance(header.get("version"), int):
        raise InputError("path", f"{path}: the header lacks 'predictor' or 'version'")
    return header, arrays


def predictor_names() -> tuple[str, ...]:
    """The registered predictor names."""
    return tuple(PREDICTORS)


def predictor_class(name: str) -> type[Predictor]:
    """The predictor class registered as ``name``.

    Raises
    ------
    InputError
        An unknown name; the message lists the known ones.
    """
    try:
        module, attr = PREDICTORS[name]
    except (KeyError, TypeError):
        raise InputError(
            "predictor", f"unknown {name!r}; valid: {', '.join(predictor_names())}"
        ) from None
    cls = getattr(importlib.import_module(module), attr)
    if not (isinstance(cls, type) and issubclass(cls, Predictor)):
        raise TypeError(f"{module}.{attr} is not a Predictor")  # a broken registry entry
    return cls


def fit_predictor(name: str, train: Sequence[Scenario], **options: Any) -> Predictor:
    """``predictor_class(name).fit(train, **options)``."""
    return predictor_class(name).fit(train, **options)


def load_predictor(path: str | Path) -> Predictor:
    """Read any predictor file written by :meth:`Predictor.save` (the class from its header)."""
    header, _ = _read(path)
    return predictor_class(header["predictor"]).load(path)
