"""The package layering: no import cycle between the packages, the library never imports the CLI."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import ssmpc

ROOT = Path(ssmpc.__file__).resolve().parent


def _package_imports() -> dict[str, dict[str, list[str]]]:
    """``{package: {imported package: [file:line, ...]}}`` over every import, including those in functions."""
    edges: dict[str, dict[str, list[str]]] = defaultdict(lambda: defaultdict(list))
    for path in ROOT.rglob("*.py"):
        parts = path.relative_to(ROOT).parts
        if len(parts) == 1:  # ssmpc/__init__.py, ssmpc/io.py: the top level
            continue
        package = parts[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            else:
                continue
            for name in names:
                pieces = name.split(".")
                if pieces[0] == "ssmpc" and len(pieces) > 1 and pieces[1] != package:
                    edges[package][pieces[1]].append(f"{path.relative_to(ROOT)}:{node.lineno}")
    return edges


def test_the_library_never_imports_the_cli() -> None:
    edges = _package_imports()
    offenders = {p: e["cli"] for p, e in edges.items() if "cli" in e}
    assert not offenders, f"library modules import ssmpc.cli: {offenders}"


def test_no_import_cycle_between_packages() -> None:
    edges = _package_imports()

    def reaches(start: str, goal: str) -> list[str] | None:
        stack, seen = [(start, [start])], {start}
        while stack:
            node, path = stack.pop()
            for nxt in edges.get(node, {}):
                if nxt == goal:
                    return [*path, nxt]
                if nxt not in seen:
                    seen.add(nxt)
                    stack.append((nxt, [*path, nxt]))
        return None

    cycles = []
    for package, targets in edges.items():
        for target in targets:
            back = reaches(target, package)
            if back:
                cycles.append(f"{package} -> {' -> '.join(back)} (first edge at {targets[target][0]})")
    assert not cycles, "import cycles between packages:\n" + "\n".join(cycles)


def _private_imports() -> list[str]:
    """Underscore names one ssmpc module takes from another (``from ssmpc.a import _x`` or
    ``import ssmpc.a as m; m._x``); dunders such as ``__version__`` are public."""

    def private(name: str) -> bool:
        return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))

    found = []
    for path in ROOT.rglob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        here = f"{path.relative_to(ROOT)}"
        modules: set[str] = set()  # local names bound to ssmpc modules
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "ssmpc":
                for alias in node.names:
                    if private(alias.name):
                        found.append(f"{here}:{node.lineno} imports {node.module}.{alias.name}")
                    else:
                        modules.add(alias.asname or alias.name)
            elif isinstance(node, ast.ImportFrom) and node.level > 0:
                names = [a.name for a in node.names if private(a.name)]
                found += [f"{here}:{node.lineno} imports .{node.module}.{name}" for name in names]
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.split(".")[0] == "ssmpc":
                        modules.add(alias.asname or alias.name.split(".")[0])
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and private(node.attr):
                base = node.value
                while isinstance(base, ast.Attribute):
                    base = base.value
                if isinstance(base, ast.Name) and base.id in modules and base.id[:1].islower():
                    found.append(f"{here}:{node.lineno} uses {ast.unparse(node)}")
    return found


def test_no_private_name_crosses_modules() -> None:
    """Module-level private names (``from ssmpc.x import _y``, ``x._y``) stay in their module. Not
    covered: private attributes of objects (``control.rti_split`` is the SQP solver's companion and
    reads its buffers; the SSM's plots call its chart)."""
    found = _private_imports()
    assert not found, "private names used outside their module:\n" + "\n".join(found)
