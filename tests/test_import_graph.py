"""The package's import graph has no cycle.

Every ``import`` / ``from ... import`` anywhere in a module counts (at module level, inside a
function, under ``TYPE_CHECKING``): ``from pkg import name`` is an edge to ``pkg.name`` where that
is a module of the package, else to ``pkg``. A cycle means two modules that can only be read,
tested or moved together.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "torchrl_gdq"


def module_files(package: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` file under ``package``."""
    out = {}
    for path in sorted(package.rglob("*.py")):
        parts = list(path.relative_to(package.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def import_graph(package: Path) -> dict[str, set[str]]:
    """Module -> the modules of the package it imports."""
    files = module_files(package)

    def resolve(name: str) -> str | None:
        while name and name not in files:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for module, path in files.items():
        here = module if path.name == "__init__.py" else module.rpartition(".")[0]
        targets = []
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets += [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parent = here.split(".")[: len(here.split(".")) - node.level + 1]
                    base = ".".join(parent + ([base] if base else []))
                targets += [f"{base}.{alias.name}" for alias in node.names]
        resolved = {resolve(t) for t in targets if t.split(".")[0] == package.name}
        graph[module] = {t for t in resolved if t is not None and t != module}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle ``[a, b, ..., a]`` of ``graph``, or ``None`` (depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_package_has_no_import_cycle():
    graph = import_graph(PACKAGE)
    assert "torchrl_gdq.envs.navigation" in graph and "torchrl_gdq.train.trainer" in graph
    assert "torchrl_gdq.envs.render" in graph["torchrl_gdq.envs.navigation"]
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


@pytest.mark.parametrize(
    ("files", "cycle"),
    [
        ({"a.py": "from p import b\n", "b.py": "def f():\n    from p.a import x\n"}, True),
        (
            {
                "a.py": "from . import b\n",
                "b.py": "from typing import TYPE_CHECKING\n"
                "if TYPE_CHECKING:\n    from .a import A\n",
            },
            True,
        ),
        ({"a.py": "from p import b\n", "b.py": "import torch\n"}, False),
    ],
)
def test_the_check_finds_a_cycle_where_there_is_one(tmp_path, files, cycle):
    package = tmp_path / "p"
    package.mkdir()
    (package / "__init__.py").write_text("")
    for name, text in files.items():
        (package / name).write_text(text)
    found = find_cycle(import_graph(package))
    assert (found is not None) == cycle
    if cycle:
        assert found[0] == found[-1] and {"p.a", "p.b"} <= set(found)
