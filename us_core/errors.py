"""One exception base for the whole library, with subclasses that carry data.

The checks that raise :class:`InputError` live where the arguments arrive: scalars in
:mod:`us_core.validation`, arrays in :mod:`us_core.inputs`.
"""

from __future__ import annotations

__all__ = ["InputError", "StitchError"]


class StitchError(Exception):
    """Base of every error this library raises on purpose."""


class InputError(StitchError, ValueError):
    """Bad input: names the argument, the index (where one applies) and what is valid.

    Parameters
    ----------
    argument : str
        Name of the offending argument, e.g. ``"covariances"``.
    message : str
        What was received and what is valid.
    index : int or tuple of int, optional
        Position of the offending entry (a waypoint, a point, an actor).
    """

    def __init__(self, argument: str, message: str, index: int | tuple[int, ...] | None = None):
        self.argument = argument
        self.message = message
        self.index = index
        where = "" if index is None else f"[{index}]"
        super().__init__(f"{argument}{where}: {message}")

    def __reduce__(self) -> tuple[type[InputError], tuple[str, str, int | tuple[int, ...] | None]]:
        # Pickled whole (a worker's error reaches the driver as itself, not as a TypeError).
        return type(self), (self.argument, self.message, self.index)
