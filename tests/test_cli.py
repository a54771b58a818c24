"""The ``amr-hil`` front end (amr_hil/cli.py): what reaches the user when things go wrong."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from helpers.paths import AMR_HIL, ROOT


@pytest.mark.slow
def test_a_reader_that_left_the_pipe_gets_no_traceback(tmp_path: Path) -> None:
    """``amr-hil replay LOG --json | head -0``: stdout's reader is gone before the output."""
    log = tmp_path / "sim.mcap"
    sim = [*AMR_HIL, "sim", "--path", "config/paths/paper_3_1.toml", "--log", str(log)]
    subprocess.run(sim, cwd=ROOT, check=True, capture_output=True, timeout=120)
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        done = subprocess.run(
            [*AMR_HIL, "replay", str(log), "--json"],
            cwd=ROOT,
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=120,
        )
    finally:
        os.close(write_end)
    assert done.returncode == 1
    assert done.stderr == ""


def _fresh(code: str) -> str:
    """Run ``code`` in a fresh interpreter without OPENBLAS_NUM_THREADS; its stdout."""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    done = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        env=env,
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    )
    return done.stdout.strip()


@pytest.mark.slow  # fresh interpreters
def test_help_imports_no_command_module_and_nothing_numeric() -> None:
    code = (
        "import contextlib, sys\n"
        "from amr_hil.cli import main\n"
        "with contextlib.suppress(SystemExit), contextlib.redirect_stdout(None):\n"
        "    main(['--help'])\n"
        "print(' '.join(sorted(m for m in sys.modules if m.startswith(('amr_hil', 'numpy',"
        " 'mcap', 'matplotlib')))))\n"
    )
    # amr_hil.errors holds the driver's error root too (USER_ERRORS): nothing else is loaded.
    assert _fresh(code).split() == [
        "amr_hil",
        "amr_hil.cli",
        "amr_hil.errors",
        "amr_hil_drivers",
        "amr_hil_drivers.errors",
    ]


@pytest.mark.slow  # fresh interpreters
def test_a_command_help_imports_that_command_module_only() -> None:
    code = (
        "import contextlib, sys\n"
        "from amr_hil.cli import main\n"
        "with contextlib.suppress(SystemExit), contextlib.redirect_stdout(None):\n"
        "    main(['replay', '--help'])\n"
        "print(' '.join(sorted(m for m in sys.modules if m.startswith('amr_hil.commands.'))))\n"
    )
    assert _fresh(code).split() == ["amr_hil.commands.replay"]


@pytest.mark.slow
def test_importing_amr_hil_leaves_the_environment_alone() -> None:
    code = (
        "import os, amr_hil.loop, amr_hil.replay.figures\n"
        "print(os.environ.get('OPENBLAS_NUM_THREADS'))"
    )
    assert _fresh(code) == "None"


@pytest.mark.slow  # fresh interpreters
def test_commands_on_the_emulated_board_get_one_blas_thread() -> None:
    code = (
        "import contextlib, os\n"
        "from amr_hil.cli import main\n"
        "with contextlib.suppress(SystemExit), contextlib.redirect_stdout(None):\n"
        "    main(['{}', '--help'])\n"
        "print(os.environ.get('OPENBLAS_NUM_THREADS'))\n"
    )
    assert _fresh(code.format("emulate")) == "1"
    assert _fresh(code.format("sweep")) == "1"
    assert _fresh(code.format("identify")) == "1"
    assert _fresh(code.format("summarize")) == "1"
    assert _fresh(code.format("replay")) == "None"


@pytest.mark.slow
def test_the_figures_leave_the_matplotlib_backend_alone(tmp_path: Path) -> None:
    """No backend is forced on import or use: the figures draw on their own canvas."""
    code = (
        "import matplotlib\n"
        "from amr_hil.replay import figures\n"
        "fig = figures.Figure()\n"
        "fig.subplots().plot([0, 1])\n"
        f"figures._save(fig, __import__('pathlib').Path({str(tmp_path / 'a.png')!r}))\n"
        "print(matplotlib.get_backend(), matplotlib.rcParams['backend'])\n"
    )
    env = {**os.environ, "MPLBACKEND": "svg"}
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, check=True,
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.stdout.split() == ["svg", "svg"]
    assert (tmp_path / "a.png").read_bytes()[:4] == b"\x89PNG"
