"""The import graph of ``src/zstl``, read from the source with ``ast`` (no module is imported).

Shared by the layering test and the test that ``dvc.yaml``'s deps cover each stage's code.
Every import counts, at module level or inside a function (the CLI and the stages import
lazily), and ``from zstl.pkg import name`` counts ``zstl.pkg.name`` where that is a module.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


@cache
def modules() -> dict[str, Path]:
    """Every module of the zstl package, by dotted name (a package by its ``__init__``)."""
    found = {}
    for path in sorted((SRC / "zstl").rglob("*.py")):
        parts = path.relative_to(SRC).with_suffix("").parts
        found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def _absolute(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


@cache
def imports(module: str, top_level_only: bool = False) -> frozenset[str]:
    """The zstl modules that ``module`` imports (with ``top_level_only``, those that importing it runs)."""
    path, known = modules()[module], modules()
    tree = ast.parse(path.read_text(), str(path))
    found: set[str] = set()
    for node in tree.body if top_level_only else ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name in known)
        elif isinstance(node, ast.ImportFrom):
            target = _absolute(node, module, path.name == "__init__.py")
            if target in known:
                found.update(f"{target}.{a.name}" if f"{target}.{a.name}" in known else target for a in node.names)
    return frozenset(found - {module})


def parents(module: str) -> set[str]:
    """The packages that importing ``module`` runs (``zstl``, ``zstl.sim``, ...)."""
    parts = module.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts))}


def closure(entries: set[str]) -> set[str]:
    """Every zstl module that running ``entries`` can import, their packages included.

    A package that is only imported on the way to one of its modules adds what its
    ``__init__`` imports at its top level: ``zstl.plan``'s lazy import of the planner is
    not run by a stage that imports ``zstl.sim``.
    """
    seen: set[str] = set()
    todo = [(module, False) for module in entries]
    while todo:
        module, as_parent = todo.pop()
        if (module, as_parent) in seen or (module, False) in seen:
            continue
        seen.add((module, as_parent))
        todo += [(m, False) for m in imports(module, top_level_only=as_parent)]
        todo += [(m, True) for m in parents(module)]
    return {module for module, _ in seen}
