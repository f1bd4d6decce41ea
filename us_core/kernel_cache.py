"""A guard on numba's on-disk cache: a change to any source beside a kernel recompiles it.

Numba stamps a cached kernel with its own file only, so a kernel keeps the compiled code of the
kernels it calls from other files, and the constants it read from other modules, after those
change (a ``git pull`` in an editable install: a silent wrong answer). :func:`fresh` keeps one
stamp of all the ``.py`` files of a kernel's folder in that folder's ``__pycache__``; when the
sources change it removes the folder's cache index files (``*.nbi``), and every kernel there is
compiled once more. Only the index goes: a process reading it at that moment takes numba's own
path of a missing index and compiles. A cache numba keeps elsewhere (``NUMBA_CACHE_DIR``, or a
folder it cannot write) is not guarded.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

__all__ = ["STAMP", "fresh"]

#: The stamp's file name in ``__pycache__``.
STAMP = "numba-sources.sha256"


def _digest(folder: Path) -> str:
    h = hashlib.sha256()
    for path in sorted(folder.glob("*.py")):
        h.update(path.name.encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def fresh(module_file: str) -> bool:
    """Drop the cache index of ``module_file``'s folder if its sources changed; True if dropped.

    Call it at the top of a module of ``cache=True`` kernels, before any of them runs. Once per
    folder and process; a folder that cannot be read or written is left as it is (False).
    """
    return _fresh(Path(module_file).resolve().parent)


@functools.cache
def _fresh(folder: Path) -> bool:
    cache = folder / "__pycache__"
    stamp = cache / STAMP
    try:
        digest = _digest(folder)
        if stamp.is_file() and stamp.read_text().strip() == digest:
            return False
        dropped = False
        for index in cache.glob("*.nbi"):
            index.unlink(missing_ok=True)
            dropped = True
        cache.mkdir(exist_ok=True)
        tmp = cache / f"{STAMP}.{os.getpid()}"
        tmp.write_text(digest + "\n")
        os.replace(tmp, stamp)
        return dropped
    except OSError:
        return False
