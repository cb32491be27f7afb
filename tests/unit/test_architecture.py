"""The import rules of docs/architecture.md, checked on the source tree."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PROJECT = {"shared", "robot_agent", "edge_server", "benchmarks", "edgefleet"}
ALLOWED = {
    "shared": {"shared"},
    "robot_agent": {"shared", "robot_agent"},
    "edge_server": {"shared", "edge_server"},
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
    return found


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_follow_the_architecture(package: str) -> None:
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for name in _imports(path) & PROJECT:
            if name not in ALLOWED[package]:
                bad.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not bad, "\n".join(bad)


def test_zenoh_is_only_used_behind_the_transport_seam() -> None:
    users = [
        str(p.relative_to(ROOT))
        for pkg in ("shared", "robot_agent", "edge_server")
        for p in (ROOT / pkg).rglob("*.py")
        if "zenoh" in _imports(p)
    ]
    assert all(u == "shared/transport.py" for u in users), users
