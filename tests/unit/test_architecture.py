"""The import rules of docs/architecture.md, checked on the source tree: what each package may import,
Zenoh only behind the transport seam, no import cycle (TYPE_CHECKING imports included), and no edge
module that takes the whole server."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.support.imports import cycles, graph
from tests.support.paths import ROOT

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
    assert users and all(u.startswith("shared/transport/zenoh") for u in users), users


def test_no_import_cycles_including_type_checking_imports() -> None:
    found = cycles(graph(ROOT, sorted(PROJECT)))
    assert not found, "import cycles:\n" + "\n".join(" ↔ ".join(c) for c in found)


def test_the_cycle_check_finds_a_cycle_closed_under_type_checking(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "server.py").write_text("from pkg.part import helper\n")
    (pkg / "part.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.server import Server\n"
        "def helper():\n    from pkg import server  # inside a function: lazy, not an edge\n"
    )
    (pkg / "lazy.py").write_text("def f():\n    from pkg.server import Server\n")
    assert cycles(graph(tmp_path, ["pkg"])) == [["pkg.part", "pkg.server"]]


def test_no_module_of_the_edge_imports_the_server() -> None:
    users = [
        mod
        for mod, targets in graph(ROOT, ["edge_server"]).items()
        if "edge_server.server" in targets and mod not in ("edge_server.server", "edge_server.edge_cli")
    ]
    assert not users, f"these edge modules import the server class: {users}"


MAX_FILE_LINES = 400
MAX_FUNCTION_LINES = 80  # the hard limit; the aim is about 60
LONG_FILES: dict[str, str] = {}  # path -> why it may be longer than MAX_FILE_LINES


def _sources() -> list[Path]:
    return [p for pkg in sorted(PROJECT) for p in sorted((ROOT / pkg).rglob("*.py"))]


def test_no_source_file_is_longer_than_400_lines_without_a_reason() -> None:
    long = {
        str(p.relative_to(ROOT)): n
        for p in _sources()
        if (n := len(p.read_text().splitlines())) > MAX_FILE_LINES
    }
    assert set(long) <= set(LONG_FILES), f"over {MAX_FILE_LINES} lines, with no reason in LONG_FILES: {long}"


def test_no_function_is_longer_than_80_lines() -> None:
    long = [
        f"{p.relative_to(ROOT)}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for p in _sources()
        for node in ast.walk(ast.parse(p.read_text(), filename=str(p)))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno is not None
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert not long, "\n".join(long)
