"""Dependencies: every library the code imports is declared; rerun-sdk only where it has wheels,
and the stack (run, replay without --rerun) works without it."""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from importlib.metadata import distributions, packages_distributions
from pathlib import Path

import pytest
from helpers.paths import ROOT
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

FOLDERS = ("amr_hil", "drivers", "firmware_sim")
OURS = {"amr_hil", "amr_hil_drivers", "amr_hil_firmware_sim", "amr_hil_data"}


def _project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def _requirements() -> dict[str, Requirement]:
    project = _project()
    reqs = [Requirement(text) for text in project["dependencies"]]
    reqs += [Requirement(t) for extra in project["optional-dependencies"].values() for t in extra]
    return {canonicalize_name(r.name): r for r in reqs}


def _imported_top_levels() -> set[str]:
    names: set[str] = set()
    for folder in FOLDERS:
        for file in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(file.read_text(), str(file))):
                if isinstance(node, ast.Import):
                    names |= {alias.name.split(".")[0] for alias in node.names}
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names.add(node.module.split(".")[0])
    return names - set(sys.stdlib_module_names) - OURS


def _owners_by_files(module: str) -> set[str]:
    """Distributions that install ``module/__init__.py`` somewhere (rerun-sdk puts its package
    under rerun_sdk/ with a .pth file, which ``packages_distributions`` does not see)."""
    return {
        canonicalize_name(d.metadata["Name"])
        for d in distributions()
        if any(str(f).endswith(f"{module}/__init__.py") for f in d.files or ())
    }


def test_every_imported_library_is_declared() -> None:
    declared = _requirements()
    dists = packages_distributions()
    for module in sorted(_imported_top_levels()):
        owners = {canonicalize_name(d) for d in dists.get(module, [])} or _owners_by_files(module)
        assert owners & declared.keys(), f"{module} (from {owners or '?'}) is not declared"
    for name in ("zstandard", "lz4", "protobuf", "foxglove-schemas-protobuf",
                 "mcap-protobuf-support"):  # fmt: skip
        assert name in {canonicalize_name(t.split(">")[0]) for t in _project()["dependencies"]}


def test_rerun_is_installed_only_where_it_has_wheels() -> None:
    (rerun,) = [Requirement(t) for t in _project()["dependencies"] if t.startswith("rerun-sdk")]
    assert rerun.marker is not None
    for machine in ("x86_64", "AMD64", "aarch64", "arm64"):
        assert rerun.marker.evaluate({"platform_machine": machine}), machine
    for machine in ("armv7l", "armv6l", "i686", "riscv64"):
        assert not rerun.marker.evaluate({"platform_machine": machine}), machine
    extra = [Requirement(t) for t in _project()["optional-dependencies"]["rerun"]]
    assert [r.name for r in extra] == ["rerun-sdk"] and extra[0].specifier == rerun.specifier


def _without_rerun(*argv: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """``amr-hil ARGV`` in a Python where ``import rerun`` fails, as where it is not installed."""
    code = (
        "import sys\n"
        "sys.modules['rerun'] = None\n"
        "from amr_hil.cli import main\n"
        f"sys.exit(main({list(argv)!r}))\n"
    )
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True,
                          timeout=300)  # fmt: skip


@pytest.mark.slow
def test_the_stack_runs_without_rerun_and_rerun_says_how_to_get_it(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    run = _without_rerun("run", "--lockstep", "--path", str(ROOT / "config/paths/paper_3_1.toml"),
                         "--log", str(log), cwd=ROOT)  # fmt: skip
    assert run.returncode == 0, run.stderr
    replay = _without_rerun("replay", str(log), "--no-progress", "--json", cwd=ROOT)
    assert replay.returncode == 0, replay.stderr
    export = _without_rerun("replay", str(log), "--rerun", str(tmp_path / "r.rrd"), cwd=ROOT)
    assert export.returncode == 2 and export.stdout == ""
    (line,) = export.stderr.strip().splitlines()
    assert line.startswith("amr-hil replay: error: --rerun and --spawn need rerun-sdk")
    assert "pip install 'amr-hil[rerun]'" in line and "32-bit ARM" in line
