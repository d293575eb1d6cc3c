"""The package's layers hold: the import-linter contracts of pyproject.toml, no cycle between
packages (every import, also inside functions), and no import of another package's private
module."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import exohil

SRC = Path(exohil.__file__).resolve().parent


def _imports():
    """(importing module, imported name, line) for every ``import exohil...`` in the package,
    at any depth of the syntax tree."""
    out = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC.parent).with_suffix("")
        mod = ".".join(rel.parts)
        if mod.endswith(".__init__"):
            mod = mod[: -len(".__init__")]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            out += [(mod, n, node.lineno) for n in names if n.split(".")[0] == "exohil"]
    return out


def _package(mod: str) -> str:
    """The package a module belongs to: ``exohil.control._params`` -> ``exohil.control``;
    ``exohil.learning.anomaly._vae`` -> ``exohil.learning.anomaly``; base modules
    (``exohil.units``) are their own."""
    parts = mod.split(".")
    for k in range(len(parts), 0, -1):
        p = SRC.parent.joinpath(*parts[:k])
        if p.is_dir():
            return ".".join(parts[:k])
    return mod


def _exists(mod: str) -> bool:
    p = SRC.parent.joinpath(*mod.split("."))
    return p.is_dir() or p.with_suffix(".py").is_file()


def _is_package(mod: str) -> bool:
    return SRC.parent.joinpath(*mod.split(".")).is_dir()


def test_import_linter_contracts_are_kept():
    lint = pytest.importorskip("importlinter.cli", reason="import-linter is a dev extra")
    root = Path(__file__).resolve().parents[1]
    if not (root / "pyproject.toml").is_file():
        pytest.skip("no pyproject.toml beside the tests (an installed copy)")
    import os
    cwd = os.getcwd()
    try:
        os.chdir(root)
        assert lint.lint_imports(config_filename="pyproject.toml") == 0
    finally:
        os.chdir(cwd)


def test_no_import_of_another_package_private_module():
    bad = []
    for mod, name, line in _imports():
        parts = name.split(".")
        for i, x in enumerate(parts):
            if x.startswith("_") and not x.startswith("__"):
                owner = ".".join(parts[:i])
                here = mod if _is_package(mod) else mod.rsplit(".", 1)[0]
                if not (here == owner or here.startswith(owner + ".")):
                    bad.append(f"{mod}:{line} imports {name}")
                break
    assert not bad, "\n".join(bad)


def test_the_package_graph_has_no_cycle():
    edges: dict[str, set[str]] = {}
    for mod, name, _ in _imports():
        if mod == "exohil.__main__":
            continue
        a = _package(mod) if _is_package(_package(mod)) else mod
        # the imported name may be a module or a name inside one
        target = name
        while target.count(".") and not _exists(target):
            target = target.rsplit(".", 1)[0]
        b = _package(target) if _is_package(_package(target)) else target
        if b == "exohil" or a == "exohil":
            continue
        if a != b and not a.startswith(b + ".") and not b.startswith(a + "."):
            edges.setdefault(a, set()).add(b)
    # depth-first search for a back edge
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(edges.get(n, ())):
            if state.get(m) == 1:
                cyc = stack[stack.index(m):] + [m]
                raise AssertionError("import cycle: " + " -> ".join(cyc))
            if m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(edges):
        if n not in state:
            visit(n)
    assert edges, "no package imports found: the test is not looking at the package"
