"""Caches of solver objects that a solve mutates, kept per thread.

A compiled cvxpy problem or a CasADi Function carries state that a call changes (parameter
values, solver memory, ``stats()``), so one object must never serve two threads at once. What a
solve only reads (patterns, layouts) is cached with ``functools.lru_cache`` where it is built.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable
from typing import Any, ParamSpec, TypeVar

__all__ = ["per_thread_cache"]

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
