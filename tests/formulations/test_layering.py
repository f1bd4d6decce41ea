"""formulations builds on us_core's public names only (no ``us_core._*`` module, no ``_name``).

Read from the source with ``ast``: every ``import us_core…`` / ``from us_core… import …`` of a
formulations module, and every attribute ``us_core.x.y`` it spells out.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2] / "formulations"


def _private_uses(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("us_core"):
            names = [a.name for a in node.names]
            if "._" in node.module or any(n.startswith("_") for n in names):
                found.append(f"{node.lineno}: from {node.module} import {', '.join(names)}")
        elif isinstance(node, ast.Import):
            found += [
                f"{node.lineno}: import {a.name}" for a in node.names if "us_core._" in a.name
            ]
        elif isinstance(node, ast.Attribute) and node.attr.startswith("_"):
            chain = ast.unparse(node)
            if chain.startswith("us_core."):
                found.append(f"{node.lineno}: {chain}")
    return found


@pytest.mark.parametrize("path", sorted(ROOT.glob("*.py")), ids=lambda p: p.name)
def test_formulations_uses_public_us_core_names_only(path: Path) -> None:
    assert _private_uses(path) == []


def test_the_check_finds_a_private_use(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text(
        "from us_core import _kernels\nfrom us_core._packed import X\nimport us_core\n"
        "us_core._kernels.USE_NUMBA\n"
    )
    assert [u.split(":")[0] for u in _private_uses(bad)] == ["1", "2", "4"]
