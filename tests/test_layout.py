"""The folder layout is the architecture (docs/INTERFACES.md): launch/ holds entry points and may import
anything; agent/, world/ and comms/ never import launch/, and only comms/ imports Zenoh."""

from __future__ import annotations

import ast
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIBRARIES = ("agent", "world", "comms")


def imported_modules(path: Path) -> set[str]:
    """Every module a file imports, at any depth (function-local imports and code strings run by
    benchmarks in subprocesses included: those are imports of the project too)."""
    return imported_modules_of_source(path.read_text())


def imported_modules_of_source(source: str) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and "import " in node.value:
            try:
                names |= imported_modules_of_source(textwrap.dedent(node.value))
            except SyntaxError:
                pass  # prose that mentions "import", not code
    return names


def library_files() -> list[Path]:
    return [p for package in LIBRARIES for p in sorted((ROOT / package).rglob("*.py"))]


def test_the_scan_sees_imports_in_code_strings() -> None:
    assert imported_modules_of_source("import json\nfrom launch.zygote import preload\n") == {
        "json",
        "launch.zygote",
    }


@pytest.mark.parametrize("path", library_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_nothing_below_launch_imports_launch(path: Path) -> None:
    bad = sorted(m for m in imported_modules(path) if m == "launch" or m.startswith("launch."))
    assert not bad, f"{path.relative_to(ROOT)} imports {bad}: launch/ holds entry points, not libraries"


@pytest.mark.parametrize("path", library_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_only_comms_imports_zenoh(path: Path) -> None:
    if path.relative_to(ROOT).parts[0] == "comms":
        return
    bad = sorted(m for m in imported_modules(path) if m == "zenoh" or m.startswith("zenoh."))
    assert not bad, f"{path.relative_to(ROOT)} imports zenoh: only comms/ may"
