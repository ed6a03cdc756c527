"""The shape of the code: imports run down the layers, and dvc.yaml's deps are each stage's code.

Both read the source with ``ast`` (``imports.py``); nothing is imported but the CLI's parser.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

import imports
from zstl import cli

REPO = imports.SRC.parent

# The layers, lowest first. A module may import its own package and the layers below its
# own; the root package (``zstl.plan``) may import anything. Each package's docstring says so.
LAYERS = (
    "core",
    "schema",
    "config",
    "tracking",
    "sim",
    "data",
    "models",
    "training",
    "reporting",
    "inference",
    "evaluation",
    "stages",
    "cli",
)


def layer(module: str) -> str:
    """The layer of a module: the package (or top-level module) under ``zstl``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "zstl"


def upward_imports() -> list[str]:
    rank = {name: i for i, name in enumerate(LAYERS)}
    found = []
    for module in sorted(imports.modules()):
        if layer(module) == "zstl":
            continue
        for target in sorted(imports.imports(module)):
            if layer(target) != layer(module) and rank.get(layer(target), len(LAYERS)) > rank[layer(module)]:
                found.append(f"{module} -> {target}")
    return found


def test_every_module_belongs_to_a_layer() -> None:
    assert {layer(m) for m in imports.modules()} - {"zstl"} <= set(LAYERS)


def test_imports_only_run_down_the_layers() -> None:
    assert upward_imports() == []


def test_a_planted_upward_import_is_found(monkeypatch: pytest.MonkeyPatch) -> None:
    real = imports.imports
    planted = lambda m, top_level_only=False: real(m) | {"zstl.stages.plot"} if m == "zstl.sim.geometry" else real(m)
    monkeypatch.setattr(imports, "imports", planted)
    assert upward_imports() == ["zstl.sim.geometry -> zstl.stages.plot"]


def _cycle() -> list[str] | None:
    """One import cycle among the modules, or None."""
    state: dict[str, int] = {}  # 1 on the path, 2 done

    def visit(module: str, path: list[str]) -> list[str] | None:
        state[module] = 1
        for target in sorted(imports.imports(module)):
            if state.get(target) == 1:
                return path[path.index(target) :] + [target] if target in path else [module, target]
            if target not in state and (found := visit(target, path + [target])):
                return found
        state[module] = 2
        return None

    for module in sorted(imports.modules()):
        if module not in state and (found := visit(module, [module])):
            return found
    return None


def test_there_is_no_import_cycle() -> None:
    assert _cycle() is None


def _command_module(stage: dict) -> str:
    """The entry-point module of the ``zstl <command>`` that a dvc.yaml stage runs."""
    command = stage["cmd"].split()[1]
    sub = next(a for a in cli.build_parser()._actions if a.dest == "command")
    return sub.choices[command].get_default("func").module


def _source(module: str) -> str:
    return imports.modules()[module].relative_to(REPO).as_posix()


def code_deps(stage: str) -> list[str]:
    """The source a stage runs, as dvc.yaml lists it: a package's directory where the stage
    imports all of it (``__init__`` included), its files where it imports part of it."""
    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    needed = imports.closure({"zstl.cli", _command_module(stages[stage])})
    deps = set()
    for module in needed:
        package = ".".join(module.split(".")[:2])
        members = {m for m in imports.modules() if m == package or m.startswith(package + ".")}
        whole = imports.modules()[package].name == "__init__.py" and members <= needed
        deps.add(Path(_source(package)).parent.as_posix() if whole else _source(module))
    return sorted(deps)


@pytest.mark.parametrize("stage", list(yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]))
def test_each_stage_depends_on_exactly_the_code_it_runs(stage: str) -> None:
    listed = [d for d in yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"][stage]["deps"] if d.startswith("src/")]
    assert sorted(listed) == code_deps(stage), f"run: python benchmarks/dvc_code_deps.py (stage {stage})"
