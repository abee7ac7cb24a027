"""The package's layout: sub-packages by role, one import direction, small files; and the
tests laid out like the packages (tests/<package>/test_<module>.py, unique basenames).

The import graph is built from the sources (the repository's ``torqueopt_cli/`` and its
``methods/``, installed as ``torqueopt_cli.methods``), every import counted, those made
inside functions too. Run this file alone to see the graph's figures
(``pytest tests/docs/test_layout.py -s``).
"""

from __future__ import annotations

import ast
import re
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = "torqueopt_cli"

#: The layers, from the top: a module may import from its own layer's package and from
#: the layers below it, never from one above. Packages sharing a line are independent
#: (none imports another). ``torqueopt_cli/__init__.py`` stands above them all.
LAYERS = (
    ("cli",),
    ("api",),
    ("sweep", "paper", "docgen"),
    ("figures",),
    ("report",),
    ("runner",),
    ("store", "simulation"),
    ("methods", "core"),
    ("runtime", "exceptions"),
)

#: The only modules at the package's top: its face and the exceptions everything raises.
TOP_LEVEL = {"torqueopt_cli", "torqueopt_cli.exceptions"}

MAX_LINES = 800

#: Where a function-level import of the package's own modules is allowed, for start-up time
#: alone: in the CLI's commands, which import the API when they run (``torqueopt --help``
#: starts fast), and of the numba kernels' modules, which import numba and set up its cache
#: folder only for a run that compiles (``import torqueopt_cli.api`` imports no numba).
#: Each says so in a comment naming start-up, on its line or the three above.
LAZY_SOURCES = re.compile(r"^torqueopt_cli\.cli(\.|$)")
KERNEL_MODULES = {"torqueopt_cli.simulation.kernels", "torqueopt_cli.methods.compiled"}
LAZY_COMMENT = re.compile(r"start-up", re.IGNORECASE)


def _sources() -> dict[str, Path]:
    found = {}
    for folder, base in ((ROOT / PACKAGE, PACKAGE), (ROOT / "methods", f"{PACKAGE}.methods")):
        for path in sorted(folder.rglob("*.py")):
            rel = path.relative_to(folder).with_suffix("").parts
            if rel[-1] == "__init__":
                rel = rel[:-1]
            found[".".join((base, *rel))] = path
    return found


MODULES = _sources()


def _resolve(module: str, is_package: bool, node: ast.ImportFrom | ast.Import) -> list[str]:
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if node.level:
        parts = module.split(".")
        if not is_package:
            parts = parts[:-1]
        parts = parts[: len(parts) - (node.level - 1)]
        base = ".".join(parts + ([node.module] if node.module else []))
    else:
        base = node.module or ""
    out = []
    for alias in node.names:
        candidate = f"{base}.{alias.name}"
        out.append(candidate if candidate in MODULES else base)
    return out


def _owner(name: str) -> str | None:
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


class Import:
    def __init__(self, source: str, target: str, line: int, lazy: bool, text: list[str]):
        self.source, self.target, self.line, self.lazy = source, target, line, lazy
        near = text[max(0, line - 4) : line]
        self.commented = any(LAZY_COMMENT.search(t) for t in near)

    def __repr__(self) -> str:
        kind = "function-level " if self.lazy else ""
        return f"{self.source}:{self.line} {kind}import of {self.target}"


def _imports() -> list[Import]:
    found = []
    for module, path in MODULES.items():
        text = path.read_text(encoding="utf-8")
        lines = text.splitlines()
        is_package = path.name == "__init__.py"

        def visit(node, lazy, module=module, lines=lines, is_package=is_package):
            for child in ast.iter_child_nodes(node):
                if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                    continue  # annotations only: no import at run time
                if isinstance(child, ast.Import | ast.ImportFrom):
                    for name in _resolve(module, is_package, child):
                        target = _owner(name) if name.split(".")[0] == PACKAGE else None
                        if target and target != module:
                            found.append(Import(module, target, child.lineno, lazy, lines))
                inner = lazy or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
                visit(child, inner)

        visit(ast.parse(text), False)
    return found


IMPORTS = _imports()


def _package(module: str) -> str | None:
    """The role package a module belongs to (``core``, ``store``, …), None for the root."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def _rank(package: str) -> int:
    for i, line in enumerate(LAYERS):
        if package in line:
            return i
    raise AssertionError(f"{package!r} is in no layer of tests/docs/test_layout.py")


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on.add(node)
        for nxt in sorted(edges.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                top = stack.pop()
                on.discard(top)
                component.append(top)
                if top == node:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for node in sorted(MODULES):
        if node not in index:
            visit(node)
    return out


def test_every_role_package_is_in_a_layer():
    packages = {_package(m) for m, p in MODULES.items() if p.name == "__init__.py"} - {None}
    for package in packages:
        _rank(package)


def test_only_the_face_and_the_exceptions_at_the_top():
    top = {m for m, p in MODULES.items() if m.count(".") == 1 and p.name != "__init__.py"}
    assert top | {PACKAGE} == TOP_LEVEL


def test_imports_run_down_the_layers():
    wrong = []
    for imp in IMPORTS:
        src, dst = _package(imp.source), _package(imp.target)
        if src is None:
            continue  # the package's face may re-export from anywhere
        if dst is None:
            wrong.append(f"{imp}: the package's face, which imports everything")
        elif src != dst and (_rank(dst) < _rank(src) or _rank(dst) == _rank(src)):
            wrong.append(f"{imp}: {src} may not import {dst} (tests/docs/test_layout.py LAYERS)")
    assert wrong == []


def test_no_import_circles():
    edges = defaultdict(set)
    for imp in IMPORTS:
        edges[imp.source].add(imp.target)
    assert _cycles(edges) == []


def test_own_imports_at_the_top_of_files():
    lazy = [imp for imp in IMPORTS if imp.lazy]
    allowed = [i for i in lazy if LAZY_SOURCES.match(i.source) or i.target in KERNEL_MODULES]
    misplaced = [imp for imp in lazy if imp not in allowed]
    unexplained = [imp for imp in allowed if not imp.commented]
    assert misplaced == [], "import at the top of the file"
    assert unexplained == [], "say why (start-up) in a comment on the line or above"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_file_over_the_limit(module):
    lines = MODULES[module].read_text(encoding="utf-8").count("\n")
    assert lines <= MAX_LINES, f"{MODULES[module].relative_to(ROOT)}: {lines} lines"


#: The tests' folders: one per role package of LAYERS (the exceptions' tests in runtime/, the
#: same bottom layer), and docs/ for the README, the docs, this layout and the packaging.
TEST_FOLDERS = {p for layer in LAYERS for p in layer if p != "exceptions"} | {"docs"}


def test_tests_are_laid_out_like_the_packages():
    # Default (prepend) import mode and no __init__.py: a test module's name is its basename,
    # and `from conftest import` finds tests/conftest.py, so basenames must be unique and a
    # conftest.py below tests/ would replace it in sys.modules.
    tests = ROOT / "tests"
    files = sorted(tests.rglob("test_*.py"))
    names = defaultdict(list)
    for path in files:
        names[path.name].append(str(path.relative_to(tests)))
    assert {n: p for n, p in names.items() if len(p) > 1} == {}, "one basename, one file"
    assert sorted(tests.rglob("__init__.py")) == []
    assert [p for p in tests.rglob("conftest.py") if p.parent != tests] == []
    misplaced = [
        str(p.relative_to(tests))
        for p in files
        if p.parent.parent != tests or p.parent.name not in TEST_FOLDERS
    ]
    assert misplaced == [], f"every test file in one of {sorted(TEST_FOLDERS)}"


def figures() -> str:
    """The graph's figures, for a closing note: ``python tests/docs/test_layout.py``."""
    edges = defaultdict(set)
    for imp in IMPORTS:
        edges[imp.source].add(imp.target)
    sizes = {m: p.read_text(encoding="utf-8").count("\n") for m, p in MODULES.items()}
    largest = max(sizes, key=sizes.get)
    top = [m for m, p in MODULES.items() if m.count(".") == 1 and p.name != "__init__.py"]
    return (
        f"modules {len(MODULES)}, at the top {len(top)}, imports {len(IMPORTS)} "
        f"({sum(i.lazy for i in IMPORTS)} in functions), circles {len(_cycles(edges))}, "
        f"largest {largest} ({sizes[largest]} lines)"
    )


if __name__ == "__main__":
    print(figures())
