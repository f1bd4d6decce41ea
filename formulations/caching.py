"""Caches of solver objects that a solve mutates, kept per thread; the compiled kernels.

A compiled cvxpy problem or a CasADi Function carries state that a call changes (parameter
values, solver memory, ``stats()``), so one object must never serve two threads at once. What a
solve only reads (patterns, layouts) is cached with ``functools.lru_cache`` where it is built.
:func:`compiled` imports a numba kernel module once, when numba is there and not disabled.
"""

from __future__ import annotations

import functools
import importlib
import threading
from collections.abc import Callable
from types import ModuleType
from typing import Any, ParamSpec, TypeVar

import us_core

__all__ = ["compiled", "per_thread_cache"]

P = ParamSpec("P")
R = TypeVar("R")


def per_thread_cache(maxsize: int) -> Callable[[Callable[P, R]], Callable[P, R]]:
    """Like ``functools.lru_cache(maxsize)``, but each thread has its own cache.

    The same thread gets the same object for the same arguments; another thread builds its own.

    Examples
    --------
    >>> import threading
    >>> @per_thread_cache(maxsize=4)
    ... def buffer(n):
    ...     return [0] * n
    >>> buffer(3) is buffer(3)
    True
    >>> other = []
    >>> t = threading.Thread(target=lambda: other.append(buffer(3)))
    >>> t.start(); t.join()
    >>> other[0] is buffer(3)
    False
    """

    def decorate(build: Callable[P, R]) -> Callable[P, R]:
        local = threading.local()

        def cache() -> Any:
            cached = getattr(local, "cached", None)
            if cached is None:
                cached = local.cached = functools.lru_cache(maxsize=maxsize)(build)
            return cached

        @functools.wraps(build)
        def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
            result: R = cache()(*args, **kwargs)
            return result

        return wrapper

    return decorate


def compiled(name: str) -> ModuleType | None:
    """The kernel module ``formulations.<name>`` (numba), or None without numba.

    None too while us_core's compiled kernels are off (:func:`us_core.compiled_kernels`:
    ``US_CORE_DISABLE_NUMBA=1``); the module is imported once, and holds no state.
    """
    if not us_core.compiled_kernels():
        return None
    return _import_kernel(name)


@functools.cache
def _import_kernel(name: str) -> ModuleType | None:
    try:
        return importlib.import_module(f"formulations.{name}")
    except ImportError:  # pragma: no cover - numba present for us_core but not importable
        return None
