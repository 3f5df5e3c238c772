"""The layout's rules (docs/layout.md): only dac_ros/ros/ imports rclpy, and the library has no import circles,
counting the imports inside functions too."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every module named by an import anywhere in the file (for `from a import b`: a, and a.b)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return out


def _library() -> dict[str, Path]:
    return {_module_name(p): p for p in (ROOT / "dac_ros").rglob("*.py")}


def test_only_dac_ros_ros_imports_rclpy():
    files = [
        *(ROOT / "dac_ros").rglob("*.py"),
        *(ROOT / "sim_node").rglob("*.py"),
        *(ROOT / "learner_node").rglob("*.py"),
    ]
    offenders = [
        str(p.relative_to(ROOT))
        for p in files
        if "build" not in p.parts
        and not p.is_relative_to(ROOT / "dac_ros" / "ros")
        and any(m == "rclpy" or m.startswith("rclpy.") for m in _imports(p))
    ]
    assert len(files) > 50 and offenders == []


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_the_cycle_finder_finds_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_the_library_has_no_import_circles():
    mods = _library()
    graph = {m: {t for t in _imports(p) if t in mods and t != m} for m, p in mods.items()}
    assert sum(map(len, graph.values())) > 100  # the graph was read
    assert _cycles(graph) == []
