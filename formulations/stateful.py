"""The inputs of a stateful solver (setup → update → solve), checked once for every back-end.

:class:`StatefulSolver` holds what the warm-started solvers of ``osqp`` and ``banded`` share:
the signature of ``setup``, the checks of its inputs and of ``update``'s keys. The QP data each
solver builds from them, and its solves, live in the back-end's own module.
"""

from __future__ import annotations

import time
from typing import Any

from numpy.typing import ArrayLike

from formulations import options as opt
from us_core import GoalPath

__all__ = ["StatefulSolver"]


class StatefulSolver:
    """Base of a stateful solver of one horizon: checked inputs, then the subclass's set-up.

    A subclass sets :attr:`UPDATE_KEYS` and ``horizon`` and implements ``_setup(data, prefix,
    taus)``, which takes the checked inputs (:func:`formulations.options.check_update`) and
    the first start point.
    """

    UPDATE_KEYS: tuple[str, ...] = (
        "means",
        "covariances",
        "lambdas",
        "goal",
        "segments",
        "smoothness",
        "anchor",
    )
    horizon: int
    setup_time: float

    def setup(
        self,
        means: ArrayLike,
        covariances: ArrayLike,
        lambdas: ArrayLike,
        goal: GoalPath,
        segments: ArrayLike,
        *,
        smoothness: float = 0.0,
        anchor: ArrayLike | None = None,
        prefix: ArrayLike | None = None,
        taus: ArrayLike | None = None,
        **more: Any,
    ) -> None:
        """Take every input, checked, and set the solver up (the time is ``setup_time``).

        ``prefix`` (world coordinates) and ``taus`` are the first start point (default y = μ,
        τ = ½). ``more`` holds the solver's further keys of :attr:`UPDATE_KEYS` (``monotone``
        of :class:`~formulations.banded.BandedJointSolver`); any other is an InputError.
        """
        start = time.perf_counter()
        given = {
            "means": means,
            "covariances": covariances,
            "lambdas": lambdas,
            "goal": goal,
            "segments": segments,
            "smoothness": smoothness,
            "anchor": anchor,
            **more,
        }
        self._setup(self.checked("setup", given), prefix, taus)
        self.setup_time = time.perf_counter() - start

    def checked(self, name: str, inputs: dict[str, Any]) -> dict[str, Any]:
        """``inputs`` checked at this horizon; a key not in :attr:`UPDATE_KEYS` is an InputError."""
        opt.check_keys(name, inputs, self.UPDATE_KEYS)
        return {k: opt.check_update(k, v, self.horizon) for k, v in inputs.items()}

    def _setup(
        self, data: dict[str, Any], prefix: ArrayLike | None, taus: ArrayLike | None
    ) -> None:
        raise NotImplementedError
