"""The library's import graph has no cycle, and the library never imports recipe code."""
from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "edail_trl"


def module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path) -> set[str]:
    """The ``edail_trl`` modules that ``path`` imports at module level (function-level, lazy imports are
    how a module breaks a cycle on purpose, so they do not count)."""
    out: set[str] = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("edail_trl"):
            out.add(node.module)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("edail_trl"))
    return out


def test_library_imports_have_no_cycle() -> None:
    graph = {module_name(p): imports_of(p) for p in SRC.rglob("*.py")}
    graph = {m: {d for d in deps if d in graph and d != m and not m.startswith(d + ".")} for m, deps in graph.items()}
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph[m]):
            assert state.get(d) != 1, "import cycle: " + " -> ".join([*path, m, d])
            if d not in state:
                visit(d, [*path, m])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])


def test_library_never_imports_recipe_code() -> None:
    for path in SRC.rglob("*.py"):
        text = path.read_text()
        assert "edail_common" not in text.replace("``edail_common``", ""), path


RECIPES = SRC.parents[1] / "recipes"


def test_probes_import_no_other_probe() -> None:
    """Probes share code through edail_common and the library only (recipes/probes/__init__.py)."""
    probes = sorted((RECIPES / "probes").glob("*.py"))
    assert len(probes) > 5
    for path in probes:
        for node in ast.walk(ast.parse(path.read_text())):
            names = [node.module or ""] if isinstance(node, ast.ImportFrom) else \
                [a.name for a in node.names] if isinstance(node, ast.Import) else []
            assert not any(n.split(".")[0] == "probes" for n in names), (path, names)


def test_no_sys_path_edits_in_recipes_or_tests() -> None:
    """Recipe scripts import their neighbours because Python puts a script's folder on the path (probes run
    through recipes/probe.py); tests get recipes/ and benchmarks/ from pytest's ``pythonpath``
    (pyproject.toml). Only the benchmark scripts, which live beside recipes/, add it."""
    root = SRC.parents[1]
    for path in [*RECIPES.rglob("*.py"), *(root / "tests").glob("*.py")]:
        if path.name != "test_import_graph.py":
            assert "sys.path.insert" not in path.read_text(), path
