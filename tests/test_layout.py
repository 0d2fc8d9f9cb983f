"""The folder layout is the architecture (docs/INTERFACES.md): launch/ holds entry points and may import
anything; agent/, world/ and comms/ never import launch/, agent/ and world/ never import each other, and
only comms/ imports Zenoh."""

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


# --- the import graph ----------------------------------------------------------------------------

PROJECT = ("agent", "world", "comms", "launch")
# The packages by floor, lowest first: a package imports only from its own floor or below. The world
# and the agents share a floor and never import each other (SIDE_BY_SIDE): what both need is in comms/.
FLOORS = {"comms": 0, "world": 1, "agent": 1, "launch": 2}
SIDE_BY_SIDE = (("agent", "world"), ("world", "agent"))


def project_files() -> list[Path]:
    return [p for package in PROJECT for p in sorted((ROOT / package).rglob("*.py"))]


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """Project module -> the project modules it imports (a `from package import module` counts as the
    module when it is one, else as the package)."""
    modules = {module_name(p): p for p in project_files()}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        targets = set()
        for m in imported_modules(path):
            while m and m not in modules:
                m = m.rpartition(".")[0]
            if m and m != name:
                targets.add(m)
        graph[name] = targets
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_cycle_finder_finds_a_cycle() -> None:
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_module_imports_itself_round_a_circle() -> None:
    found = cycles(import_graph())
    assert not found, f"import cycles: {found}"


def test_packages_import_only_from_their_floor_or_below() -> None:
    upward = set()
    for path in project_files():
        here = path.relative_to(ROOT).parts[0]
        for m in imported_modules(path):
            there = m.split(".")[0]
            if there in FLOORS and FLOORS[there] > FLOORS[here]:
                upward.add((str(path.relative_to(ROOT)), m))
    floors = " < ".join(
        "/".join(sorted(p for p, f in FLOORS.items() if f == floor)) for floor in sorted(set(FLOORS.values()))
    )
    assert not upward, f"imports that run up a floor ({floors}): {sorted(upward)}"


@pytest.mark.parametrize(("here", "there"), SIDE_BY_SIDE, ids=lambda name: name)
def test_the_world_and_the_agents_do_not_import_each_other(here: str, there: str) -> None:
    """A drone's process and the simulator meet only on the wire: the scenario file's format, the
    obstacles' geometry and the trajectory type they share stand in comms/."""
    sideways = sorted(
        (str(path.relative_to(ROOT)), m)
        for path in sorted((ROOT / here).rglob("*.py"))
        for m in imported_modules(path)
        if m == there or m.startswith(f"{there}.")
    )
    assert not sideways, f"{here}/ imports {there}/: {sideways}"


@pytest.mark.parametrize("path", project_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_module_edits_the_import_path(path: Path) -> None:
    """The project is installed (`pip install -e .`): scripts import it as any user's code would."""
    tree = ast.parse(path.read_text())
    edits = [
        node.lineno
        for node in ast.walk(tree)
        if isinstance(node, ast.Attribute)
        and node.attr == "path"
        and isinstance(node.value, ast.Name)
        and node.value.id == "sys"
    ]
    assert not edits, f"{path.relative_to(ROOT)} touches sys.path (lines {edits})"


# --- front ends stay thin ------------------------------------------------------------------------

# Every launch/*.py is a command line over the libraries (launch/run/ for a swarm run): at most this
# many lines. A front end that grows past it moves its machinery into a module of its own.
FRONT_END_MAX_LINES = 600
# The front ends still over the ceiling, each held at its size when the ceiling came in: they may only
# shrink, and leave this list once under FRONT_END_MAX_LINES.
FRONT_ENDS_TO_SHRINK: dict[str, int] = {}


def front_ends() -> list[Path]:
    return sorted((ROOT / "launch").glob("*.py"))


@pytest.mark.parametrize("path", front_ends(), ids=lambda p: str(p.relative_to(ROOT)))
def test_front_ends_stay_under_their_line_ceiling(path: Path) -> None:
    name = str(path.relative_to(ROOT))
    lines = len(path.read_text().splitlines())
    ceiling = FRONT_ENDS_TO_SHRINK.get(name, FRONT_END_MAX_LINES)
    assert lines <= ceiling, f"{name} has {lines} lines, over its ceiling of {ceiling}: move code to a module"
    if name in FRONT_ENDS_TO_SHRINK:
        assert lines > FRONT_END_MAX_LINES, (
            f"{name} is down to {lines} lines: drop it from FRONT_ENDS_TO_SHRINK"
        )


def test_the_shrink_list_names_front_ends_that_exist() -> None:
    gone = sorted(set(FRONT_ENDS_TO_SHRINK) - {str(p.relative_to(ROOT)) for p in front_ends()})
    assert not gone, f"FRONT_ENDS_TO_SHRINK names files that are gone: {gone}"


# --- benchmarks in one home ----------------------------------------------------------------------

# Every benchmark module lives in launch/benchmarks/, run through launch/bench.py (docs/benchmarks.md).
BENCHMARKS_HOME = ROOT / "launch" / "benchmarks"
BENCH_ENTRY_POINT = ROOT / "launch" / "bench.py"
# Benchmark modules still outside the home, each waiting on its folder's rework: they may only leave
# this list (and must then be gone from their old place).
BENCHMARKS_TO_MOVE: set[str] = set()


def test_benchmark_modules_live_only_under_launch_benchmarks() -> None:
    stray = {
        str(p.relative_to(ROOT))
        for p in project_files()
        if "bench" in p.name and p != BENCH_ENTRY_POINT and BENCHMARKS_HOME not in p.parents
    }
    unexpected = sorted(stray - BENCHMARKS_TO_MOVE)
    assert not unexpected, f"benchmark modules outside launch/benchmarks/: {unexpected}"


def test_the_benchmarks_to_move_list_names_files_still_to_move() -> None:
    moved = sorted(name for name in BENCHMARKS_TO_MOVE if not (ROOT / name).is_file())
    assert not moved, f"BENCHMARKS_TO_MOVE names files that are gone: {moved}"
