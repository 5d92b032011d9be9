"""The import graph of `fgslam`, `factors` and `mapping` has no cycle, the libraries stay below fgslam, and
only `fgslam batch` loads Ray.

Every `import` / `from ... import` statement counts, at module level or inside a function (a lazy import
hides a cycle from Python, not from the structure). An import of `a.b.c` executes the `__init__` of
`a.b` too, so it also counts as an import of every package above `a.b.c` that does not already contain
the importing module (`fgslam.tracking.x` importing `fgslam.data.base` imports `fgslam.data` too).
`from pkg import name` imports `pkg.name` when that is a module, else `pkg`.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("fgslam", "factors", "mapping")
LIBRARIES = ("factors", "mapping")        # reusable on their own: never import fgslam


def _modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module of PACKAGES (a package is its `__init__.py`)."""
    modules = {}
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def _imported(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules of PACKAGES that the statements of module `name` (file `path`) import."""
    package = name if _is_package(path) else name.rpartition(".")[0]
    found: set[str] = set()

    def add(target: str) -> None:
        while target and target not in modules:        # `import a.b.attr` or a third-party module
            target = target.rpartition(".")[0]
        if target:
            found.add(target)

    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            for alias in node.names:
                submodule = f"{source}.{alias.name}"
                add(submodule if submodule in modules else source)
    edges = set()
    for target in found:
        parts = target.split(".")
        for depth in range(1, len(parts) + 1):
            ancestor = ".".join(parts[:depth])
            if ancestor == target or not (name == ancestor or name.startswith(ancestor + ".")):
                edges.add(ancestor)
    edges.discard(name)
    return edges


def import_graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imported(name, path, modules) for name, path in modules.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of `graph` as [a, b, ..., a], or None (depth-first search, deterministic order)."""
    state: dict[str, int] = {}          # 1: on the current path, 2: finished
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state:
                cycle = visit(nxt)
                if cycle:
                    return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            cycle = visit(node)
            if cycle:
                return cycle
    return None


def test_the_walk_sees_lazy_relative_and_package_imports():
    graph = import_graph()
    assert "fgslam.session" in graph["fgslam.pipeline"]                 # imported inside `run` or at the top
    assert "factors.dense_flow" in graph["factors"]                      # `from .dense_flow import ...`
    assert "fgslam.flow" in graph["fgslam.data.rolling_shutter"]         # the package above fgslam.flow.dis
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


def test_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_factors_and_mapping_never_import_fgslam():
    wrong = sorted(f"{name} imports {target}" for name, targets in import_graph().items()
                   if name.split(".")[0] in LIBRARIES for target in targets if target.split(".")[0] == "fgslam")
    assert not wrong, "; ".join(wrong)


def _imports_top_level(path: Path, top: str) -> bool:
    """Whether the file has an `import top...` / `from top... import` statement anywhere."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names = [alias.name for alias in node.names] if isinstance(node, ast.Import) else (
            [node.module] if isinstance(node, ast.ImportFrom) and not node.level and node.module else [])
        if any(name == top or name.startswith(top + ".") for name in names):
            return True
    return False


def test_only_the_batch_engine_imports_ray():
    importers = sorted(name for name, path in _modules().items() if _imports_top_level(path, "ray"))
    assert importers == ["fgslam.batch.engine"]


def test_the_single_run_cli_loads_no_ray():
    code = ("import sys; import fgslam.cli, fgslam.pipeline, fgslam.session, fgslam.batch; "
            "sys.exit('ray' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO).returncode == 0
