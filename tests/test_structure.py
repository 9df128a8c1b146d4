"""The package's shape: no import cycles between its modules (an AST walk of every `import`: module
level, inside functions and under TYPE_CHECKING alike, so a cycle hidden in a lazy import counts
too), core code never imports a feature package, no block of code repeated in src/, and the type
checker is clean on src/."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
#: packages that add a feature on top of the core (the core must reach them only by import path
#: strings in a registry table, never by an import statement)
FEATURES = ("demospace.explore", "demospace.library", "demospace.robot", "demospace.search", "demospace.sweep",
            "demospace.images")
#: core modules: everything a model folder needs to be trained, loaded and decoded
CORE = ("demospace.config", "demospace.errors", "demospace.data", "demospace.models", "demospace.nn",
        "demospace.regularizers", "demospace.metrics", "demospace.training", "demospace.trained",
        "demospace.scoring", "demospace.latent_box", "demospace.io_atomic", "demospace.viz", "demospace.api",
        "demospace.evaluation", "demospace.sampling", "demospace.model_report")


def modules(root: Path = SRC) -> dict[str, Path]:
    out = {}
    for path in (root / "demospace").rglob("*.py"):
        parts = path.relative_to(root).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The package modules that `name` imports anywhere in its file."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([node.module] if node.module else []))
            for alias in node.names:  # `from pkg import submodule` imports the submodule
                found.add(f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base)
    return {m for m in found if m in known and m != name}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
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

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports(name, path, known) for name, path in known.items()}


def _within(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def test_the_cycle_finder_finds_a_cycle() -> None:
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles_in_src() -> None:
    assert cycles(_graph()) == []


def test_core_code_imports_no_feature_package() -> None:
    bad = sorted(f"{name} -> {dep}" for name, deps in _graph().items() if _within(name, CORE)
                 for dep in deps if _within(dep, FEATURES))
    assert bad == []


#: lines that repeat by nature (imports, closing brackets, bare keywords) and do not make a block a copy
_BOILERPLATE = (")", "]", "}", "else:", "try:", "pass", "return out")


def repeated_blocks(files: dict[str, str], size: int = 6) -> list[list[tuple[str, int]]]:
    """Places (file, line) where the same `size` consecutive code lines occur more than once,
    comparing stripped lines and skipping blanks, comments, imports and `_BOILERPLATE`."""
    index: dict[tuple[str, ...], list[tuple[str, int]]] = defaultdict(list)
    for name, text in files.items():
        lines = [(no, s.strip()) for no, s in enumerate(text.splitlines(), 1)]
        code = [(no, s) for no, s in lines if s and not s.startswith(("#", "import ", "from "))
                and s not in _BOILERPLATE]
        for k in range(len(code) - size + 1):
            index[tuple(s for _, s in code[k:k + size])].append((name, code[k][0]))
    return [places for places in index.values() if len(places) > 1]


def test_the_copy_finder_finds_a_copy() -> None:
    block = "".join(f"x{i} = f({i})\n" for i in range(6))
    assert repeated_blocks({"a.py": block, "b.py": "y = 1\n" + block}) == [[("a.py", 1), ("b.py", 2)]]
    assert repeated_blocks({"a.py": block.replace("f(3)", "g(3)"), "b.py": block}) == []


def test_no_block_of_six_lines_is_repeated_in_src() -> None:
    files = {str(p.relative_to(SRC)): p.read_text() for p in (SRC / "demospace").rglob("*.py")}
    assert repeated_blocks(files) == []


@pytest.mark.slow
def test_type_checker_is_clean_on_src() -> None:
    mypy = shutil.which("mypy", path=str(Path(sys.executable).parent))
    if mypy is None:
        pytest.skip("mypy is not installed (pip install -e '.[test]')")
    run = subprocess.run([mypy], cwd=SRC.parent, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-4000:]
