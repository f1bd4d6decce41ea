"""Shared fixtures of the compare tests: where the real data lives.

The data is never copied into the repository: it is read from ``<repo>/../shared/data``, or from
the folder named by the environment variable ``US_SHARED_DATA``. When it is missing the tests
that need it fail (they do not skip), with a message saying where it was looked for.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def shared_data_path() -> Path:
    """``$US_SHARED_DATA`` if set, else ``<repo>/../shared/data`` (not checked)."""
    env = os.environ.get("US_SHARED_DATA")
    return Path(env) if env else REPO / ".." / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real-data folder; fails the test clearly when it is missing."""
    path = shared_data_path()
    if not path.is_dir():
        pytest.fail(
            f"the shared real data is missing: {path} is not a folder. Put the data in "
            "<repo>/../shared/data (av2/, interaction_format/) or set US_SHARED_DATA to its path."
        )
    return path.resolve()
