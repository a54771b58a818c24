"""The layers of docs/architecture.md: what imports what, checked on the source with ``ast``.

``drivers/`` (imported as ``amr_hil_drivers``) and ``firmware_sim/`` (``amr_hil_firmware_sim``)
are libraries of their own: they never import the application ``amr_hil``; the emulated board
builds on the driver, never the other way round; no module imports itself round a cycle.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from helpers.paths import ROOT

PACKAGES = {"amr_hil": ROOT / "amr_hil", "amr_hil_drivers": ROOT / "drivers",
            "amr_hil_firmware_sim": ROOT / "firmware_sim"}  # fmt: skip
OLD_NAMES = ("drivers", "firmware_sim")


def _modules() -> dict[str, Path]:
    found = {}
    for package, folder in PACKAGES.items():
        for file in sorted(folder.rglob("*.py")):
            parts = list(file.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join([package, *parts])] = file
    return found


MODULES = _modules()


def _imports(name: str, file: Path) -> set[str]:
    """Every module ``name`` imports anywhere (top level or inside functions), absolute names."""
    out: set[str] = set()
    package = name if file.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(file.read_text(), str(file))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            out.add(base)
            out.update(f"{base}.{alias.name}" for alias in node.names)
    return out


def _project_imports(name: str) -> set[str]:
    """Project modules ``name`` imports; an edge to one of its own ancestor packages is left out
    (``from amr_hil.log import topics`` inside ``amr_hil.log.reader`` runs while that package
    is already importing, and names the sibling ``topics``, which is kept)."""
    return {
        m
        for m in _imports(name, MODULES[name])
        if m in MODULES and not name.startswith(m + ".")
    }


def test_the_walk_sees_every_package() -> None:
    assert {"amr_hil.loop", "amr_hil_drivers.board", "amr_hil_firmware_sim.chip"} <= set(MODULES)


@pytest.mark.parametrize(
    "name", [m for m in MODULES if not m.startswith("amr_hil.") and m != "amr_hil"]
)
def test_the_driver_and_the_emulated_board_never_import_the_application(name: str) -> None:
    bad = sorted(m for m in _imports(name, MODULES[name]) if m == "amr_hil" or
                 m.startswith("amr_hil."))  # fmt: skip
    assert not bad, f"{MODULES[name].relative_to(ROOT)} imports {bad}"


@pytest.mark.parametrize("name", [m for m in MODULES if m.startswith("amr_hil_drivers")])
def test_the_driver_never_imports_the_emulated_board(name: str) -> None:
    bad = sorted(m for m in _imports(name, MODULES[name]) if m.startswith("amr_hil_firmware_sim"))
    assert not bad, f"{MODULES[name].relative_to(ROOT)} imports {bad}"


@pytest.mark.parametrize("name", sorted(MODULES))
def test_nothing_imports_the_folders_by_their_generic_names(name: str) -> None:
    bad = sorted(m for m in _imports(name, MODULES[name]) if m.split(".")[0] in OLD_NAMES)
    assert not bad, f"{MODULES[name].relative_to(ROOT)} imports {bad}"


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` (depth-first, deterministic), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for name in sorted(graph):
        if name not in state and (found := visit(name)):
            return found
    return None


def test_there_is_no_import_cycle() -> None:
    graph = {name: _project_imports(name) - {name} for name in MODULES}
    cycle = _find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_the_cycle_check_sees_cycles_and_real_edges() -> None:
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": set()}) is None
    assert "amr_hil_drivers.messages" in _project_imports("amr_hil_drivers.board")


def test_every_package_folder_is_installed() -> None:
    """pyproject's explicit package list (package-dir maps the names) names every package."""
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(tool["packages"])
    packages = {name for name, file in MODULES.items() if file.name == "__init__.py"}
    assert listed == packages | {"amr_hil_data"}
    assert tool["package-dir"] == {"amr_hil_drivers": "drivers",
                                   "amr_hil_firmware_sim": "firmware_sim",
                                   "amr_hil_data": "config"}  # fmt: skip
    assert (ROOT / "config" / "__init__.py").is_file()


_FRESH = """
import json, sys
import {module}
print(json.dumps(sorted(sys.modules)))
"""


def _fresh_modules(module: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", _FRESH.format(module=module)],
        capture_output=True, text=True, check=True, cwd="/",
    )  # fmt: skip
    import json

    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_importing_the_board_driver_loads_nothing_of_the_application_nor_a_transport() -> None:
    loaded = _fresh_modules("amr_hil_drivers.board")
    assert "amr_hil_drivers.board" in loaded
    app = sorted(m for m in loaded if m == "amr_hil" or m.startswith("amr_hil."))
    assert not app, app
    assert "serial" not in loaded and "can" not in loaded, "transports load only when opened"


@pytest.mark.slow  # a fresh interpreter
def test_importing_the_emulated_board_loads_nothing_of_the_application() -> None:
    loaded = _fresh_modules("amr_hil_firmware_sim.lockstep")
    app = sorted(m for m in loaded if m == "amr_hil" or m.startswith("amr_hil."))
    assert not app, app
