"""Methods from other packages: the entry-point group ``us_stitch.methods``.

A package adds a method to the comparison by declaring an entry point in this group, in its
``pyproject.toml``::

    [project.entry-points."us_stitch.methods"]
    my_method = "my_package.methods:MY_METHOD"

The entry point's name is the method's name; its object is a :class:`compare.methods.Method`
of that name, or a callable without arguments that returns one. Once the package is installed,
:func:`compare.methods.registry` lists the method in every process: ``us-compare list``, the
``--methods`` option, and the worker processes of a local pool or a Dask cluster, which look
the method up by its name in their own registry (a method is never pickled to them, so every
worker must have the package installed, as it has this one).

A plug-in cannot replace a built-in method. One that fails to load is left out of the registry
with a warning that says why (:func:`load_errors` keeps the messages), so that a broken package
does not stop the other methods.
"""

from __future__ import annotations

import functools
import importlib.metadata
import warnings
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from compare.methods import Method

__all__ = ["GROUP", "load_entry_point_methods", "load_errors"]

#: The entry-point group of the comparison's methods.
GROUP = "us_stitch.methods"

_ERRORS: dict[str, str] = {}


def load_errors() -> dict[str, str]:
    """Entry-point name → why it was left out, for those that failed to load."""
    load_entry_point_methods()
    return dict(_ERRORS)


@functools.lru_cache(maxsize=1)
def load_entry_point_methods() -> dict[str, Method]:
    """The methods the installed packages declare in :data:`GROUP`, by name.

    Loaded once per process (call ``load_entry_point_methods.cache_clear()`` after installing
    a package into a running process).

    Returns
    -------
    dict
        ``name -> Method``, sorted by name.
    """
    from compare.methods import METHODS, Method

    _ERRORS.clear()
    out: dict[str, Method] = {}
    for ep in sorted(importlib.metadata.entry_points(group=GROUP), key=lambda e: e.name):
        try:
            if ep.name in METHODS or ep.name.startswith("joint_"):
                raise ValueError("the name of a built-in method")
            if ep.name in out:
                raise ValueError("declared twice")
            obj = ep.load()
            method = obj() if callable(obj) and not isinstance(obj, Method) else obj
            if not isinstance(method, Method):
                raise TypeError(
                    f"{ep.value} gives a {type(method).__name__}, not a Method (or a callable "
                    "that returns one)"
                )
            if method.name != ep.name:
                raise ValueError(f"{ep.value} is the method {method.name!r}")
        except Exception as e:
            text = f"{type(e).__name__}: {e}"
            _ERRORS[ep.name] = text
            warnings.warn(
                f"method {ep.name!r} of the entry points {GROUP!r} is left out: {text}",
                RuntimeWarning,
                stacklevel=2,
            )
            continue
        out[ep.name] = method
    return out
