"""The ``amrsim://`` pyserial URL handler: the one registration line that the docs and amr-hil's
own error give works in a fresh Python (pyserial has no entry points)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from helpers.paths import AMR_HIL, ROOT

from amr_hil_drivers.serial_link import AMRSIM_HANDLER_LINE


def _python(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, check=True)  # fmt: skip
    return done.stdout.strip()


@pytest.mark.slow  # two fresh interpreters
def test_the_registration_line_is_all_a_fresh_python_needs() -> None:
    probe = (
        "import serial\n"
        "try:\n"
        "    serial.serial_for_url('amrsim://nobody')\n"
        "except Exception as err:\n"
        "    print(type(err).__name__, err)\n"
    )
    before = _python(probe)
    assert before == "ValueError invalid URL, protocol 'amrsim' not known"
    after = _python(probe.replace("import serial\n", f"import serial\n{AMRSIM_HANDLER_LINE}\n"))
    assert after.startswith("UnknownBoardError amrsim://nobody: no lockstep board registered")


@pytest.mark.realtime
def test_amr_hil_says_the_line_when_the_handler_is_not_registered() -> None:
    done = subprocess.run(
        [*AMR_HIL, "run", "--port", "amrsim://x", "--duration", "1"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 2
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith("amr-hil run: error: cannot open serial port 'amrsim://x'")
    assert AMRSIM_HANDLER_LINE in line and "--lockstep" in line


def test_the_docs_give_the_same_line() -> None:
    assert AMRSIM_HANDLER_LINE in (ROOT / "docs" / "architecture.md").read_text()
