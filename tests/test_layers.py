"""The import layers (issue 32): no circle among the project's modules, and each layer imports only those below it.

catalog (facts) <- degrade <- conditions <- plugins <- models, perception, wrappers, envs <- agents; the command line
(``uno_gym.cli``) is reached only through the console entry. Every module under ``uno_gym/``, ``envs/`` and
``agents/`` is parsed (imports at module level and inside functions; relative imports resolved) and named by
pyproject's ``package-dir`` mapping. A module path in a string (the CLI's command table) is not an import."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DIRS = {"uno_gym": "uno_gym", "envs": "uno_gym.envs", "agents": "uno_gym.agents"}
"""Folder -> package, as ``[tool.setuptools] package-dir`` maps them."""


def _modules() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for folder, package in PACKAGE_DIRS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([package, *parts])] = path
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The project module an import of ``name`` executes last (its longest prefix that is a module)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def imports_of(module: str) -> dict[str, int]:
    """The project modules ``module`` imports (anywhere in its file) -> the first line importing each."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: dict[str, int] = {}
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        targets: list[str | None] = []
        if isinstance(node, ast.Import):
            targets = [_resolve(a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            # ``from pkg import name``: the submodule pkg.name where there is one, else pkg itself
            targets = [f"{source}.{a.name}" if f"{source}.{a.name}" in MODULES else _resolve(source) for a in node.names]
        for target in targets:
            if target is not None and target != module:
                found.setdefault(target, node.lineno)
    return found


GRAPH = {m: imports_of(m) for m in MODULES}


def _cycle() -> list[str] | None:
    """One import circle (its path, first module repeated at the end), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for t in sorted(GRAPH[m]):
            if state.get(t) == 1:
                return [*stack[stack.index(t):], t]
            if t not in state and (found := visit(t)):
                return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(MODULES):
        if m not in state and (found := visit(m)):
            return found
    return None


def _where(a: str, b: str) -> str:
    return f"{MODULES[a].relative_to(ROOT)}:{GRAPH[a][b]}"


def test_every_folder_is_parsed():
    for needed in ("uno_gym", "uno_gym.catalog", "uno_gym.cli", "uno_gym.conditions", "uno_gym.plugins",
                   "uno_gym.envs", "uno_gym.agents.policy.load"):
        assert needed in MODULES, needed
    assert GRAPH["uno_gym.envs"], "the envs package's imports were not found"


def test_no_import_cycle():
    cycle = _cycle()
    assert cycle is None, "import cycle: " + " -> ".join(cycle) + "\n" + "\n".join(
        f"  {a} imports {b} at {_where(a, b)}" for a, b in zip(cycle, cycle[1:]))


def test_catalog_imports_no_project_module():
    assert not GRAPH["uno_gym.catalog"], "uno_gym.catalog (facts only) imports " + ", ".join(
        f"{t} at {_where('uno_gym.catalog', t)}" for t in GRAPH["uno_gym.catalog"])


LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("uno_gym.degrade", ("uno_gym.conditions", "uno_gym.plugins")),
    ("uno_gym.conditions", ("uno_gym.plugins",)),
)
"""A package -> the packages above it that it must not import."""


@pytest.mark.parametrize(("lower", "uppers"), LAYERS)
def test_lower_layers_do_not_import_upper_ones(lower, uppers):
    bad = [f"{m} imports {t} at {_where(m, t)}" for m in MODULES if m == lower or m.startswith(lower + ".")
           for t in GRAPH[m] if any(t == u or t.startswith(u + ".") for u in uppers)]
    assert not bad, "\n".join(bad)


def test_nothing_under_uno_gym_imports_agents():
    bad = [f"{m} imports {t} at {_where(m, t)}" for m in MODULES if not m.startswith("uno_gym.agents")
           for t in GRAPH[m] if t.startswith("uno_gym.agents")]
    assert not bad, "the package must not import uno_gym.agents (name a module in a string, as the CLI does):\n" + \
        "\n".join(bad)


def test_only_the_console_entry_imports_the_cli():
    bad = [f"{m} imports uno_gym.cli at {_where(m, 'uno_gym.cli')}" for m in MODULES if "uno_gym.cli" in GRAPH[m]]
    assert not bad, "\n".join(bad)
    assert 'uno-gym = "uno_gym.cli:main"' in (ROOT / "pyproject.toml").read_text()


def test_command_table_names_existing_modules():
    """The CLI's table names each command's module as a string (no import): each names a module of the project."""
    from uno_gym.cli import COMMANDS

    missing = [c.module for c in COMMANDS if c.module not in MODULES]
    assert not missing, f"the command table names modules that do not exist: {missing}"


def test_moved_modules_point_at_modules():
    """Results record plugin module paths (``"plugins"``); the ones recorded before the study code moved into rooms
    load through ``catalog.MOVED_MODULES``, whose every target is a module."""
    from uno_gym import catalog

    assert all(old not in MODULES and new in MODULES for old, new in catalog.MOVED_MODULES.items())
    recorded = {ref for p in (ROOT / "docs" / "results").rglob("results.json")
                for ref in (json.loads(p.read_text()).get("plugins") or [])
                if ref.startswith("uno_gym.agents.")}
    assert all(r.partition(":")[0] in MODULES or r.partition(":")[0] in catalog.MOVED_MODULES for r in recorded), recorded
