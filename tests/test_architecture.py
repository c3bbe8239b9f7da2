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
