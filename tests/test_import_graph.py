"""The import graphs have no cycle: the library's, and the whole project's (library, recipes, benchmarks, with
imports inside functions counted); the library never imports recipe code; no module imports a script."""
from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "edail_trl"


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


def test_no_sys_path_edits() -> None:
    """Recipe scripts import their neighbours because Python puts a script's folder on the path (probes run
    through recipes/probe.py); benchmarks import the installed project (``edail_common`` and ``run_logs`` are
    installed with the library, pyproject.toml); tests get recipes/ and benchmarks/ from pytest's ``pythonpath``.
    The one exception is the reference harness's launcher, which puts the user's checkout of the authors' code
    (not an installable package) on the path."""
    root = SRC.parents[1]
    files = [*RECIPES.rglob("*.py"), *(root / "tests").glob("*.py"), *(root / "benchmarks").rglob("*.py")]
    assert len(files) > 60
    for path in files:
        if path.name not in ("test_import_graph.py", "refpatches.py"):
            edits = re.findall(r"sys\.path(?:\.insert|\.append|\.extend|\[[^\]]*\]\s*=|\s*[+]?=)", path.read_text())
            assert not edits, (path, edits)


def test_the_recipes_support_packages_import_from_anywhere(tmp_path: Path) -> None:
    """Installed with the library: a user's script in any folder (and every benchmark) imports them."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    code = "import edail_common, run_logs; print(edail_common.train.__name__, run_logs.read_rows.__name__)"
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["train", "read_rows"]
    tomllib = pytest.importorskip("tomllib", reason="reading pyproject.toml needs Python >= 3.11")
    include = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]["include"]
    assert sorted(include) == sorted(["edail_trl*", *(p.name for p in INSTALLED[1:])])  # the graph below models it


# ------------------------------------------------------------------------------------------ the whole project
ROOT = SRC.parents[1]
BENCHMARKS = ROOT / "benchmarks"
INSTALLED = (SRC.parent, RECIPES / "edail_common", RECIPES / "run_logs")  # the packages pyproject.toml installs
# where a module's imports are looked up: a script's folder is on the path first, then the installed project
SEARCH = {"src": [SRC.parent], "recipes": [RECIPES, *INSTALLED], "benchmarks": [BENCHMARKS, *INSTALLED],
          "reference_code": [BENCHMARKS / "reference_code", *INSTALLED]}


def project_files() -> dict[Path, list[Path]]:
    """Every project module (but the tests), with the folders its imports resolve in."""
    out = {p: SEARCH["src"] for p in SRC.rglob("*.py")}
    out |= {p: SEARCH["recipes"] for p in RECIPES.rglob("*.py")}
    out |= {p: SEARCH["benchmarks"] for p in BENCHMARKS.glob("*.py")}
    out |= {p: SEARCH["reference_code"] for p in (BENCHMARKS / "reference_code").rglob("*.py")}
    return out


def resolve(name: str, roots: list[Path]) -> Path | None:
    """The file that ``import name`` loads from the first of ``roots`` that has it (None: not project code)."""
    for root in roots:
        if root.parent == RECIPES:  # an installed package of recipes/: only its own name resolves there
            if name.split(".")[0] != root.name:
                continue
            root = RECIPES
        base = root.joinpath(*name.split("."))
        for candidate in (base.with_suffix(".py"), base / "__init__.py"):
            if candidate.is_file():
                return candidate
    return None


def all_imports(path: Path, roots: list[Path]) -> set[Path]:
    """The project files ``path`` imports anywhere in its body (module level and inside functions)."""
    package = path.parent
    out: set[Path] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names: list[tuple[str, list[Path]]] = []
        if isinstance(node, ast.Import):
            names = [(a.name, roots) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from the package's folder up
                base = package
                for _ in range(node.level - 1):
                    base = base.parent
                stem = [node.module] if node.module else []
                names = [(".".join([*stem, a.name]) if stem else a.name, [base]) for a in node.names]
                names += [(node.module, [base])] if node.module else []
            else:
                names = [(node.module, roots), *((f"{node.module}.{a.name}", roots) for a in node.names)]
        for name, where in names:
            found = resolve(name, where)
            if found is not None and found != path:
                out.add(found)
    return out


def project_graph() -> dict[Path, set[Path]]:
    files = project_files()
    graph = {p: all_imports(p, roots) for p, roots in files.items()}
    # a package's __init__ is imported with each of its modules: an edge to a package's own __init__ is not a cycle
    return {p: {d for d in deps if not (d.name == "__init__.py" and d.parent in p.parents)} for p, deps in graph.items()}


def test_the_project_has_no_import_cycle_not_even_inside_functions() -> None:
    """Library, recipes and benchmarks together, imports inside functions counted (the library's own graph is
    a part of it)."""
    graph = project_graph()
    state: dict[Path, int] = {}  # 1: on the current path, 2: done
    short = lambda p: str(p.relative_to(ROOT))  # noqa: E731

    def visit(m: Path, path: list[Path]) -> None:
        state[m] = 1
        for d in sorted(graph.get(m, ())):
            assert state.get(d) != 1, "import cycle: " + " -> ".join(map(short, [*path, m, d]))
            if d not in state:
                visit(d, [*path, m])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])


def is_script(path: Path) -> bool:
    """A command of recipes/ or benchmarks/ (the library's ``python -m`` modules are modules first)."""
    return SRC not in path.parents and 'if __name__ == "__main__"' in path.read_text()


def test_no_module_imports_a_script() -> None:
    """Scripts share code through support modules (``edail_common``, ``run_logs``, the library); a recipe's
    ``CONFIG`` is read through ``edail_common.entry.recipe_defaults``."""
    for path, deps in project_graph().items():
        scripts = sorted(str(d.relative_to(ROOT)) for d in deps if is_script(d))
        assert not scripts, f"{path.relative_to(ROOT)} imports the script(s) {scripts}"
