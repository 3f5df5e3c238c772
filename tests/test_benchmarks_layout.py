"""benchmarks/ by kind: speed/, diagnostics/ and soak/ hold the scripts, harness.py what they share, and no
script imports another (benchmarks/README.md)."""

from __future__ import annotations

import ast
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"
KINDS = ("speed", "diagnostics", "soak")


def scripts() -> list[Path]:
    return sorted(p for kind in KINDS for p in (BENCHMARKS / kind).glob("*.py"))


def imported(path: Path) -> set[str]:
    """The top-level names of the modules `path` imports (at any depth of its code)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


def test_every_script_sits_in_the_folder_of_its_kind():
    assert sorted(p.name for p in BENCHMARKS.glob("*.py")) == ["harness.py"]
    assert {p.name for p in (BENCHMARKS / "speed").glob("*.py")} == {
        p.name for p in (BENCHMARKS / "speed").glob("bench_*.py")
    }
    names = {p.name for p in (BENCHMARKS / "diagnostics").glob("*.py")}
    assert names and all(n.startswith("diagnose_") or n == "compare_curves.py" for n in names)
    assert [p.name for p in (BENCHMARKS / "soak").glob("*.py")] == ["soak.py"]


def test_no_script_imports_another_and_the_harness_imports_none():
    names = {p.stem for p in scripts()}
    assert len(names) == len(scripts())  # one stem per script across the folders
    for path in [*scripts(), BENCHMARKS / "harness.py"]:
        assert not imported(path) & names, f"{path.relative_to(BENCHMARKS)} imports a script"


def test_every_name_a_script_takes_from_the_harness_is_there():
    tree = ast.parse((BENCHMARKS / "harness.py").read_text())
    defined = {n.name for n in tree.body if isinstance(n, ast.FunctionDef | ast.ClassDef)}
    defined |= {t.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets if isinstance(t, ast.Name)}
    for path in scripts():  # the imports inside functions too: they run only on a real run, never on --help
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module == "harness":
                missing = {a.name for a in node.names} - defined
                assert not missing, f"{path.relative_to(BENCHMARKS)}: {sorted(missing)} not in harness.py"
