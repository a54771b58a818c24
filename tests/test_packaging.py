"""The three ways amr-hil is imported: the editable install (this test run), the test runner from
the repository, and a built wheel installed elsewhere, where `amr-hil run --lockstep` works."""

from __future__ import annotations

import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest
from helpers.paths import ROOT

import amr_hil_drivers
import amr_hil_firmware_sim

pytestmark = pytest.mark.slow


def test_the_editable_install_maps_the_unique_names_to_the_top_level_folders() -> None:
    assert Path(amr_hil_drivers.__file__).parent == ROOT / "drivers"
    assert Path(amr_hil_firmware_sim.__file__).parent == ROOT / "firmware_sim"


def test_a_wheel_installs_elsewhere_and_runs_the_lockstep_path(tmp_path: Path) -> None:
    dist = tmp_path / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
         "--wheel-dir", str(dist), str(ROOT)],
        check=True, cwd=tmp_path,
    )  # fmt: skip
    (wheel,) = dist.glob("amr_hil-*.whl")
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    python = env_dir / "bin" / "python"
    subprocess.run([python, "-m", "pip", "install", "--quiet", "--no-deps", str(wheel)], check=True)
    # The dependencies come from this environment's site-packages, added as a plain path: its
    # .pth files (the editable install's finder among them) are not run there.
    site = Path(sysconfig.get_paths()["purelib"])
    purelib = "import sysconfig; print(sysconfig.get_paths()['purelib'])"
    fresh_site = Path(subprocess.check_output([python, "-c", purelib], text=True).strip())
    (fresh_site / "deps.pth").write_text(f"{site}\n")
    where = subprocess.check_output(
        [python, "-c", "import amr_hil, amr_hil_drivers, amr_hil_firmware_sim as f; "
         "print(amr_hil.__file__); print(amr_hil_drivers.__file__); print(f.__file__)"],
        text=True, cwd=tmp_path,
    ).split()  # fmt: skip
    assert all(Path(w).is_relative_to(fresh_site) for w in where), where
    run = subprocess.run(
        [env_dir / "bin" / "amr-hil", "run", "--lockstep", "--log", str(tmp_path / "run.mcap")],
        capture_output=True, text=True, cwd=tmp_path, timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    assert "path complete" in run.stdout + run.stderr
    assert (tmp_path / "run.mcap").stat().st_size > 0
